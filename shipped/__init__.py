"""The shipped artefacts (data, not code) and the one place that says where each of them lives.

    shipped/
      models/<recipe>/region<N>.pt        a recipe's region models (recipes: lstm_ppo, lstm_dagger),
      models/<recipe>/region<N>/          with their meta.json and training log; README.md per recipe
      models/region_classifier.pt         the region recogniser every distributed agent shares
      campaigns/<recipe>/<run>/           resumable state of unfinished training runs
      results/<agent>/<task>-<split>-seed<S>.jsonl     the leaderboard's evaluations
      leaderboard/                        LEADERBOARD.md, tables/, figures/, site/, videos/, made from results/

Everything else writes to `outputs/` unless told otherwise; `--ship` and `--out shipped/...` write here.
This module imports nothing, so every layer may ask it.
"""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parent
MODELS = ROOT / "models"
CAMPAIGNS = ROOT / "campaigns"
RESULTS = ROOT / "results"
LEADERBOARD = ROOT / "leaderboard"
REGION_CLASSIFIER = MODELS / "region_classifier.pt"


def models(recipe: str) -> Path:
    """The folder of a recipe's shipped models (it may not exist: a recipe that ships nothing yet)."""
    if not recipe or "/" in recipe or recipe.startswith("."):
        raise ValueError(f"a recipe is a plain name such as 'lstm_ppo', got {recipe!r}")
    return MODELS / recipe
