"""Top-down pictures of a results file's episodes: where the agent drove, and where it failed.

    factorynav draw-paths shipped/results/lstm_dagger/FactoryNav-Region1-v0-heldout-seed0.jsonl
    factorynav draw-paths FILE --episodes 3,17 --out outputs/paths.png

The agent is rebuilt from the file's header exactly as `factorynav verify` rebuilds it (same spec,
version, kwargs and weights) and re-runs each chosen episode with the benchmark's own `run_episode`,
its pose recorded every step. Evaluation is deterministic for a seed, so the path drawn is the one
the file scored; a re-run whose record differs from the file's is reported, not drawn as if it were.
Each panel shows the map around the episode, its shortest path, the agent's path and where it ended.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from factorynav.benchmark.results import validate_file
from factorynav.leaderboard.verify import VerifyError, compare, rebuild_agent

MAX_PANELS = 24  # one picture stays readable; draw more episodes in several calls


@dataclass
class DrivenEpisode:
    episode: dict  # the episodes file's entry (start, target, shortest path)
    record: dict  # the results file's record
    poses: np.ndarray  # (steps + 1, 3): x, y, yaw at reset and after every step
    diffs: list[str]  # how the re-run's record differs from the file's (empty: the same episode)


def outcome(record: dict) -> str:
    if record.get("error") is not None:
        return "agent error"
    if record["success"]:
        return "success"
    return "collision" if record["collision"] else "time-out" if record["timeout"] else "failure"


def choose(records: list[dict], episodes: list[int] | None) -> list[int]:
    """The episode indices to draw: those asked for (each must be in the file, at most MAX_PANELS),
    else the failed ones (the first MAX_PANELS of them)."""
    in_file = {r["episode_index"] for r in records}
    if episodes is not None:
        missing = sorted(set(episodes) - in_file)
        if missing:
            raise VerifyError(f"episodes {missing} are not in the file (it has {len(in_file)} episodes, indices "
                              f"{min(in_file)}..{max(in_file)})")
        chosen = list(dict.fromkeys(episodes))
        if len(chosen) > MAX_PANELS:
            raise VerifyError(f"{len(chosen)} episodes to draw, at most {MAX_PANELS} fit one picture")
        return chosen
    failed = sorted(r["episode_index"] for r in records if not r["success"])
    if not failed:
        raise VerifyError("every episode in the file succeeded: name some with --episodes")
    return failed[:MAX_PANELS]


class _PoseRecorder:
    """The evaluator's recorder hooks, keeping the base pose at reset and after every step."""

    def __init__(self, base_env):
        self.base, self.poses = base_env, []

    def start(self, obs, info, episode):
        self.poses = [self.base.robot_pose[0].tolist()]

    def add(self, obs, info):
        self.poses.append(self.base.robot_pose[0].tolist())

    def finish(self, record):
        pass


def drive(results_path: str | Path, episodes: list[int] | None = None) -> tuple[dict, list[DrivenEpisode], int]:
    """(header, driven episodes, the file's number of failed episodes) for the chosen episodes of a
    results file (default: its failures)."""
    import torch

    from factorynav.benchmark.evaluate import run_episode
    from factorynav.tasks import make_env

    run = validate_file(results_path)
    h = run.header
    by_index = {r["episode_index"]: r for r in run.records}
    chosen = choose(run.records, episodes)
    agent = rebuild_agent(h)
    torch.set_num_threads(1)
    env = make_env(h["task"], split=h["split"])
    base = env.unwrapped
    out = []
    try:
        for i in chosen:
            rec = _PoseRecorder(base)
            rerun = run_episode(env, agent, i, h["seed"], recorder=rec)
            out.append(DrivenEpisode(base.episodes[i], by_index[i], np.array(rec.poses), compare(by_index[i], rerun)))
    finally:
        env.close()
    return h, out, sum(not r["success"] for r in run.records)


def draw(header: dict, driven: list[DrivenEpisode], out: str | Path, columns: int = 4) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from factorynav.tasks.factory_plan import ROBOT_RADIUS
    from factorynav.tasks.map_render import map_image
    from factorynav.tasks.occupancy import occupancy_for

    occ = occupancy_for(0)
    img = map_image(occ)
    (x0, y0), (h, w), res = occ.grid.origin, occ.grid.shape, occ.grid.resolution
    cols = max(1, min(columns, len(driven)))
    rows = math.ceil(len(driven) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.4 * rows), squeeze=False)
    for ax in axes.ravel()[len(driven):]:
        ax.axis("off")
    for ax, d in zip(axes.ravel(), driven):
        ep, rec, p = d.episode, d.record, d.poses
        sp = np.asarray(ep["shortest_path"])
        ax.imshow(img, origin="lower", extent=(x0, x0 + w * res, y0, y0 + h * res), interpolation="nearest")
        ax.plot(sp[:, 0], sp[:, 1], "--", color="#1a9e1a", lw=1.2, label="shortest path")
        ax.plot(p[:, 0], p[:, 1], "-", color="#d62728", lw=1.4, label="agent")
        ax.plot(*ep["target"], marker="*", ms=15, color="#f5d90a", mec="black", ls="none", label="target")
        ax.plot(*ep["start"][:2], marker="o", ms=6, color="black", ls="none", label="start")
        end = outcome(rec)
        ax.add_patch(plt.Circle(p[-1, :2], ROBOT_RADIUS, fill=end != "success",
                                color="#d62728" if end == "collision" else "#1f3fbf", alpha=0.8, zorder=6))
        both = np.concatenate([p[:, :2], sp])
        lo, hi = both.min(0) - 1.5, both.max(0) + 1.5
        half = max(hi - lo) / 2  # square panels: the same scale on both axes
        mid = (lo + hi) / 2
        ax.set_xlim(mid[0] - half, mid[0] + half)
        ax.set_ylim(mid[1] - half, mid[1] + half)
        ax.set_aspect("equal")
        ax.tick_params(labelsize=7)
        title = f"{ep['episode_id']} → {ep['target_id']}\n{end}, {rec['steps']} steps, {rec['path_length']:.1f} m " \
                f"(shortest {ep['geodesic_distance']:.1f} m)"
        if d.diffs:
            title += "\nRE-RUN DIFFERS: " + d.diffs[0]
        ax.set_title(title, fontsize=8, color="black" if not d.diffs else "#d62728")
    axes.ravel()[0].legend(fontsize=7, loc="best")
    a = header["agent"]
    fig.suptitle(f"{a['name']} on {header['task']}/{header['split']} (seed {header['seed']})", fontsize=11)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out
