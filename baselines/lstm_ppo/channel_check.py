"""How well a region model does the distributed agent's jobs: reaching its region's channel sub-goals.

    python -m factorynav.baselines.lstm_ppo.channel_check --regions 2,3
    python -m factorynav.baselines.lstm_ppo.channel_check --regions 2 --checkpoint runs/ft/region2/parent.pt
    python -m factorynav.baselines.lstm_ppo.channel_check --regions 2,3 --sample   # the stochastic policy

Scores the greedy policy once on every distinct channel episode of the region's training
curriculum (curriculum.py): from each start pose and each channel entry pose to each channel
sub-goal. "transit" are the episodes from one channel's entry to another channel's sub-goal —
what a middle region's model must do on a full-map route. These are training episodes (no
held-out targets are involved), so this is a diagnosis, not a benchmark score.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def channel_episodes(region: int) -> tuple[dict, list[int], set[int]]:
    """The curriculum, the indices of its distinct channel episodes, and which of them are transits."""
    from factorynav.baselines.lstm_ppo import curriculum
    from factorynav.tasks import episodes as ep

    cur = curriculum.region_curriculum(region)
    train = cur["tasks"][ep.task_id_for_region(region)]["train"]
    entries = {tuple(p) for c in curriculum.region_channels(region) for p in curriculum.entry_poses(c, region)}
    picked = [i for i, e in enumerate(train) if "-sub-" in e["episode_id"] and e["episode_id"].endswith("-rep0")]
    transit = {i for i in picked if tuple(train[i]["start"]) in entries}
    return cur, picked, transit


def check_region(region: int, checkpoint: str | None = None, seed: int = 0, tmp_dir: str = "runs/channel_check",
                 sample: bool = False) -> dict:
    from factorynav.baselines.lstm_ppo import curriculum
    from factorynav.benchmark.agents import build_agent
    from factorynav.benchmark.evaluate import run_episode
    from factorynav.tasks import episodes as ep
    from factorynav.tasks import make_env

    cur, picked, transit = channel_episodes(region)
    task = ep.task_id_for_region(region)
    path = curriculum.write(cur, Path(tmp_dir) / f"region{region}_curriculum.json")
    agent = build_agent("lstm_ppo", sample=sample, **({"checkpoint": checkpoint} if checkpoint else {}))
    agent.bind_task(task)
    env = make_env(task, split="train", episodes_path=str(path))
    try:
        wins = {i: run_episode(env, agent, i, seed)["success"] for i in picked}
    finally:
        env.close()
    others = [i for i in picked if i not in transit]
    return dict(region=region, checkpoint=checkpoint or "shipped", policy="sampled" if sample else "greedy",
                from_starts=f"{sum(wins[i] for i in others)}/{len(others)}",
                transit=f"{sum(wins[i] for i in transit)}/{len(transit)}",
                all=f"{sum(wins.values())}/{len(wins)}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--regions", default="1,2,3,4")
    p.add_argument("--checkpoint", default=None, help="a checkpoint instead of the shipped model (one region)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sample", action="store_true", help="draw actions from the policy instead of its mean")
    args = p.parse_args(argv)
    from factorynav.tasks import factory_plan as fp

    try:
        regions = [int(r) for r in args.regions.split(",")]
    except ValueError:
        print(f"channel_check: error: --regions takes comma-separated region numbers, got {args.regions!r}",
              file=sys.stderr)
        return 2
    bad = [r for r in regions if r not in fp.REGION_BY_INDEX]
    if bad or (args.checkpoint and len(regions) != 1):
        print(f"channel_check: error: unknown regions {bad}; accepted: {sorted(fp.REGION_BY_INDEX)}" if bad else
              "channel_check: error: --checkpoint scores one region's model: give one region", file=sys.stderr)
        return 2
    for r in regions:
        print(json.dumps(check_region(r, args.checkpoint, args.seed, sample=args.sample)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
