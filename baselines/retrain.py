"""`factorynav retrain`: every shipped learned model from scratch, in the order they depend on each other.

1. the four region models (`lstm_ppo.train_regions`, local processes side by side, then shipped);
2. frames for the region classifier, driven by the oracle through full-map training episodes;
3. the region classifier on the new region models' embeddings (shipped);
4. the equal-budget global model (`lstm_ppo.train_global`, budget = step 1's env steps; shipped).

Each step is its own command (printed before it runs) and resumes where it stopped, so a killed
retrain is simply run again. It overwrites the shipped models: run it on a branch, then
`factorynav reproduce` to score what it made.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path


def retrain_steps(run_root: str = "runs", parallel: int = 4, region_env_steps: int = 350_000) -> list[tuple[str, list[str]]]:
    if parallel < 1:
        raise ValueError(f"parallel must be at least 1, got {parallel}")
    if region_env_steps <= 0:
        raise ValueError(f"region_env_steps must be positive, got {region_env_steps}")
    from factorynav.baselines.distributed.region_classifier import DEFAULT_CLASSIFIER

    root, py = Path(run_root), [sys.executable, "-m"]
    return [
        ("region models", py + ["factorynav.baselines.lstm_ppo.train_regions", "--run-root", str(root / "regions"),
                                "--parallel", str(parallel), "--total-env-steps", str(region_env_steps), "--ship"]),
        ("classifier frames", py + ["factorynav.baselines.distributed.region_classifier", "collect",
                                    "--out", str(root / "frames")]),
        ("region classifier", py + ["factorynav.baselines.distributed.region_classifier", "fit",
                                    "--frames", str(root / "frames"), "--out", str(DEFAULT_CLASSIFIER)]),
        ("global model", py + ["factorynav.baselines.lstm_ppo.train_global", "--run-dir", str(root / "global"),
                               "--ship"]),
    ]


def retrain(run_root: str = "runs", parallel: int = 4, region_env_steps: int = 350_000, dry_run: bool = False) -> dict:
    steps = retrain_steps(run_root, parallel, region_env_steps)
    wall = {}
    for name, cmd in steps:
        print(f"[retrain] {name}: {' '.join(cmd)}", flush=True)
        if dry_run:
            continue
        t0 = time.perf_counter()
        if subprocess.run(cmd).returncode:
            raise RuntimeError(f"retrain step '{name}' failed; fix it and run retrain again (finished work is kept)")
        wall[name] = round(time.perf_counter() - t0, 1)
        print(f"[retrain] {name}: {wall[name]:.0f} s", flush=True)
    return wall
