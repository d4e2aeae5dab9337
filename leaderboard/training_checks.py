"""How much of a training run's check-to-check swing the check's own size explains.

A run's training-time checks score the greedy policy on the same first N validation episodes
each time. With N = 50, a policy whose true success stays at p still reads differently from one
check to the next by about sqrt(p(1-p)/N) (7 points at p = 0.5), since a small change of the
weights flips some episodes either way. `check_noise` sets the checks' spread beside that
binomial spread: where they are alike the curve is a plateau read through noise, and its best
check is the top of that noise (the held-out score that follows it is lower). The checks are read
from a run's `log.jsonl`, the number of episodes per check from its `config.json` (a training or
campaign folder) or the command in its `meta.json` (a shipped model's folder).
"""

from __future__ import annotations

import json
import math
import statistics
from pathlib import Path

# the log keys of a check and the split each names (world-v1 PPO runs checked on held-out episodes)
CHECK_KEYS = {"validation_success": "validation", "heldout_success": "heldout"}


class CheckLogError(ValueError):
    pass


def read_checks(folder: str | Path, episodes: int | None = None) -> dict:
    """A run folder's checks: [(env steps, success)], the split they were made on and N, the
    episodes per check (`episodes`, or what the folder's config or command says)."""
    folder = Path(folder)
    log = folder / "log.jsonl"
    if not log.is_file():
        raise CheckLogError(f"{folder}: no log.jsonl; expected a training run folder, a campaign record "
                            "(log.jsonl, config.json) or a shipped model folder (log.jsonl, meta.json)")
    checks, splits = [], set()
    lines = log.read_text().splitlines()
    for i, line in enumerate(lines, 1):
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines):  # a run still writing its last row
                break
            raise CheckLogError(f"{log}:{i} is not a JSON row") from None
        if not isinstance(row, dict):
            continue
        for key, split in CHECK_KEYS.items():
            if row.get(key) is not None:
                if not isinstance(row.get("env_steps"), int):
                    raise CheckLogError(f"{log}:{i} has a check ({key}) but no env_steps count")
                checks.append((row["env_steps"], float(row[key])))
                splits.add(split)
    if len(splits) > 1:
        raise CheckLogError(f"{log} mixes checks on {sorted(splits)} episodes")
    return dict(checks=checks, split=splits.pop() if splits else None,
                episodes=episodes if episodes is not None else _episodes_per_check(folder))


def _episodes_per_check(folder: Path) -> int:
    # A resumed run's config.json is its last stretch's; meta.json lists every stretch's command, so
    # both are read and a disagreement is refused rather than one stretch's count used for all.
    counts = set()
    if (folder / "config.json").is_file():
        cfg = json.loads((folder / "config.json").read_text())
        counts |= {int(cfg[o]) for o in ("eval_episodes", "validation_episodes") if o in cfg}  # PPO's, DAgger's
    if (folder / "meta.json").is_file():
        meta = json.loads((folder / "meta.json").read_text())
        commands = meta.get("commands") or [meta.get("command", "")]  # DAgger: each stretch's command
        counts |= {_episodes_option(c) for c in commands} - {None}
    if len(counts) == 1:
        return counts.pop()
    if len(counts) > 1:
        raise CheckLogError(f"{folder}: its stretches checked on {sorted(counts)} episodes each; give --episodes "
                            "(read from config.json and every command in meta.json)")
    raise CheckLogError(f"{folder}: cannot tell the episodes per check (no config.json, no trainer's command "
                        "in meta.json); give --episodes")


def _episodes_option(command: str) -> int | None:
    """The episodes per check a trainer's command sets (None: not a FactoryNav trainer's command)."""
    from factorynav.baselines.dagger.train import DaggerConfig
    from factorynav.baselines.lstm_ppo.train import TrainConfig

    if "factorynav.baselines.dagger" in command:
        flag, default = "--validation-episodes", DaggerConfig().validation_episodes
    elif "factorynav.baselines.lstm_ppo" in command:
        flag, default = "--eval-episodes", TrainConfig().eval_episodes
    else:
        return None
    words = command.split()
    return int(words[words.index(flag) + 1]) if flag in words else default


def check_noise(checks: list[tuple[int, float]], episodes: int, after: int = 0) -> dict:
    """The checks made past `after` env steps: their mean and spread, the spread of successive
    differences over sqrt(2) (immune to a slow trend), the binomial spread of one check at their
    mean, and how far the best check stands above the mean in binomial spreads."""
    values = [s for step, s in checks if step > after]
    if len(values) < 3:
        raise CheckLogError(f"{len(values)} checks after {after:,} env steps; at least 3 are needed")
    if episodes < 1:
        raise CheckLogError(f"episodes per check must be >= 1, got {episodes}")
    mean = statistics.fmean(values)
    binomial = math.sqrt(mean * (1 - mean) / episodes)
    diffs = [b - a for a, b in zip(values, values[1:])]
    best = max(values)
    return dict(checks=len(values), mean=mean, sd=statistics.pstdev(values),
                successive_sd=statistics.pstdev(diffs) / math.sqrt(2), binomial_sd=binomial, best=best,
                best_over_mean=(best - mean) / binomial if binomial > 0 else float("nan"))


def _spreads(value: float) -> str:
    return "— (every check alike)" if math.isnan(value) else f"{value:.1f}"


def check_noise_table(folders: list[str], after: int = 0, episodes: int | None = None) -> str:
    """A Markdown table of `check_noise` for each folder."""
    lines = [f"checks made after {after:,} env steps", "",
             "| run | split | episodes per check | checks | mean | sd | successive sd | binomial sd | best | best − mean (binomial sds) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for folder in folders:
        run = read_checks(folder, episodes)
        n = check_noise(run["checks"], run["episodes"], after)
        lines.append(f"| {folder} | {run['split']} | {run['episodes']} | {n['checks']} | {n['mean']:.1%} | "
                     f"{n['sd']:.1%} | {n['successive_sd']:.1%} | {n['binomial_sd']:.1%} | {n['best']:.0%} | "
                     f"{_spreads(n['best_over_mean'])} |")
    return "\n".join(lines) + "\n"

