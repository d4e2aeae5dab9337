"""The equal-budget ablation: one LSTM-PPO for the whole factory instead of four region models.

    python -m factorynav.baselines.lstm_ppo.train_global --run-dir runs/global --ship
    python -m factorynav.baselines.lstm_ppo.train_global --run-dir runs/global --ship-only

The step budget is not typed in: it is the sum of the env steps the shipped region models were
trained for (their `meta.json`, counting the runs a fine-tuned model started from), so the comparison stays fair when they are retrained. The run
uses the region runs' hyperparameters on `FactoryNav-Full-v0` (its training episodes already cross
the channels) and spends the whole budget — the held-out check picks the kept model but never
stops it early, since a shorter run would not be the same budget. A killed run is simply started
again and resumes from its last checkpoint. `--ship` copies the best model to
`models/global.pt`, which `factorynav reproduce` then scores on the full map beside the
distributed agent.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from factorynav.baselines.lstm_ppo.agent import MODELS_DIR
from factorynav.baselines.lstm_ppo.train import TrainConfig, train
from factorynav.baselines.lstm_ppo.train_regions import cumulative_env_steps, export_model, write_models_readme
from factorynav.tasks.episodes import FULL_TASK_ID

GLOBAL_SEED = 5  # the region runs use seeds 1-4


def region_budget(models_dir: Path = MODELS_DIR) -> int:
    """Env steps the shipped region models were trained for, together."""
    metas = sorted(models_dir.glob("region*/meta.json"))
    if not metas:
        raise FileNotFoundError(f"no shipped region models in {models_dir} (region*/meta.json): "
                                "train and ship them first (train_regions --ship)")
    return sum(cumulative_env_steps(json.loads(p.read_text())) for p in metas)


def global_config(run_dir: str, total_env_steps: int, **overrides) -> TrainConfig:
    # Evaluations on the full map are long episodes: check half as often as a region run does.
    return dataclasses.replace(TrainConfig(task=FULL_TASK_ID, seed=GLOBAL_SEED, total_env_steps=total_env_steps,
                                           eval_every=120, patience=1000, channel_curriculum=False,
                                           run_dir=run_dir), **overrides)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run-dir", default="runs/global")
    p.add_argument("--total-env-steps", type=int, default=None,
                   help="default: the shipped region models' env steps together")
    p.add_argument("--wandb-mode", default="offline", choices=("offline", "online", "disabled"))
    p.add_argument("--ship", action="store_true", help="afterwards copy the best model to models/global.pt")
    p.add_argument("--ship-only", action="store_true", help="only copy the finished run's best model")
    args = p.parse_args(argv)
    try:
        if not args.ship_only:
            budget = args.total_env_steps if args.total_env_steps is not None else region_budget()
            if budget <= 0:
                raise ValueError(f"--total-env-steps must be positive, got {budget}")
            print(f"global LSTM-PPO on {FULL_TASK_ID}: {budget:,} env steps", flush=True)
            train(global_config(args.run_dir, budget, wandb_mode=args.wandb_mode))
        if args.ship or args.ship_only:
            meta = export_model(Path(args.run_dir), "global", FULL_TASK_ID)
            print(f"shipped global: validation {meta['validation_success_at_best']:.0%} at "
                  f"{meta['env_steps_at_best']} env steps of {meta['env_steps_total']}", flush=True)
            print(f"wrote {write_models_readme()}")
    except (ValueError, FileNotFoundError) as e:
        print(f"train_global: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
