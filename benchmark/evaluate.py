"""The evaluation protocol: one agent, one task and split, the task's fixed episodes.

    factorynav evaluate --agent oracle --task FactoryNav-Region1-v0 --split heldout --workers 2

* Episode i is reset with `seed + i` and `options={"episode_index": i}` and the agent with the same
  seed, so a given seed gives the same per-episode results whatever the worker count.
* Results are appended as they come, one JSON line per episode, after a header line that names the
  run (see `factorynav.leaderboard.results`). A run killed at any point resumes where it stopped:
  finished episodes are kept, a half-written last line is dropped, nothing is evaluated twice.
* An agent that raises, or returns a malformed action, fails that episode with the error recorded;
  the run goes on and the summary counts it.
"""

from __future__ import annotations

import multiprocessing as mp
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from factorynav.benchmark import metrics
from factorynav.benchmark.agents import Agent, Localization, PrivilegedState, build_agent
from factorynav.leaderboard import results as results_io


@dataclass
class EvalConfig:
    agent: str
    task: str
    split: str = "heldout"
    episodes: int | None = None  # the first N of the task's episodes (None: all)
    seed: int = 0
    workers: int = 1
    ray_address: str | None = None  # shard episodes over Ray actors instead of local processes
    out: str | None = None  # results file (.jsonl); default results/<agent>/<task>-<split>-seed<seed>.jsonl
    agent_kwargs: dict = field(default_factory=dict)
    video_episodes: list[int] = field(default_factory=list)
    video_dir: str | None = None
    progress: bool = True
    wandb: bool = False
    wandb_project: str = "factorynav"
    wandb_entity: str | None = None
    wandb_mode: str = "offline"
    wandb_dir: str | None = None

    def results_path(self) -> Path:
        if self.out:
            return Path(self.out)
        safe = self.agent.replace(":", "_").replace("/", "_")
        return Path("results") / safe / f"{self.task}-{self.split}-seed{self.seed}.jsonl"


def _check_action(action) -> np.ndarray:
    try:
        a = np.asarray(action, dtype=np.float32)
    except (TypeError, ValueError):
        raise ValueError(f"malformed action {action!r}: expected 2 numbers [linear m/s, angular rad/s]") from None
    if a.shape != (2,):
        raise ValueError(f"malformed action with shape {a.shape}: expected shape (2,) [linear m/s, angular rad/s]")
    if not np.isfinite(a).all():
        raise ValueError(f"malformed action {a.tolist()}: contains NaN or inf")
    return a


def privileged_state(base_env) -> PrivilegedState:
    """What a privileged agent may see of a one-env FactoryNav env right now."""
    episode = base_env.current_episodes[0]
    return PrivilegedState(pose=tuple(base_env.robot_pose[0].tolist()), target=tuple(episode["target"]),
                           occupancy=base_env.occupancy, episode=episode)


def localization(base_env) -> Localization:
    return Localization(pose=tuple(base_env.robot_pose[0].tolist()), target=tuple(base_env.current_episodes[0]["target"]))


def _side_input(agent: Agent, base_env):
    return privileged_state(base_env) if agent.privileged else localization(base_env) if agent.localized else None


def run_episode(env, agent: Agent, index: int, seed: int, recorder=None) -> dict:
    """Run one episode; never raises for the agent's faults (they become the record's `error`)."""
    base = env.unwrapped
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed + index, options={"episode_index": index})
    episode = base.current_episodes[0]
    rec = dict(episode_id=episode["episode_id"], episode_index=index, success=False, collision=False,
               timeout=False, steps=0, path_length=0.0, geodesic_distance=float(episode["geodesic_distance"]),
               final_distance=round(float(info["distance_to_target"]), 4), spl=0.0, wall_time_s=0.0, error=None)
    error = None
    try:
        agent.reset(seed=seed + index)
    except Exception as e:
        error = f"agent.reset raised {type(e).__name__}: {e}"
    if recorder is not None:
        recorder.start(obs, info, episode)
    while error is None:
        try:
            action = _check_action(agent.act(obs, _side_input(agent, base)))
        except Exception as e:
            error = (f"{type(e).__name__}: {e}" if isinstance(e, ValueError) and "malformed action" in str(e)
                     else f"agent.act raised {type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}")
            break
        obs, reward, terminated, truncated, info = env.step(action)
        rec["steps"] += 1
        if recorder is not None:
            recorder.add(obs, info)
        if terminated or truncated:
            rec.update(success=bool(info["success"]), collision=bool(info["collision"]),
                       timeout=bool(truncated and not terminated))
            break
    # 0.1 mm: below that, PhysX's float32 contact solve differs with the process's history
    rec["path_length"] = round(float(info["path_length"]), 4)
    rec["final_distance"] = round(float(info["distance_to_target"]), 4)
    rec["error"] = error
    rec["spl"] = metrics.episode_spl(rec["success"], rec["geodesic_distance"], rec["path_length"])
    rec["wall_time_s"] = round(time.perf_counter() - t0, 4)
    if recorder is not None:
        recorder.finish(rec)
    return rec


# --- workers -----------------------------------------------------------------------------------
_W: dict = {}


def _worker_init(cfg: EvalConfig):
    import torch

    from factorynav.tasks import make_env

    torch.set_num_threads(1)
    _W["env"] = make_env(cfg.task, split=cfg.split)
    _W["agent"] = build_agent(cfg.agent, **cfg.agent_kwargs)
    _W["agent"].bind_task(cfg.task)
    _W["cfg"] = cfg


def _worker_run(index: int) -> dict:
    cfg = _W["cfg"]
    recorder = None
    if index in cfg.video_episodes:
        from factorynav.leaderboard.video import EpisodeVideo

        recorder = EpisodeVideo(Path(cfg.video_dir or cfg.results_path().with_suffix("")), _W["env"].unwrapped)
    return run_episode(_W["env"], _W["agent"], index, cfg.seed, recorder)


def evaluate(cfg: EvalConfig) -> dict:
    """Run (or resume) an evaluation; returns the summary of all episodes in the results file."""
    from factorynav.tasks import episodes as episode_data
    from factorynav.tasks.make import check_task_id

    check_task_id(cfg.task)
    all_eps = episode_data.episodes_for(cfg.task, cfg.split)
    n = len(all_eps) if cfg.episodes is None else cfg.episodes
    if not 1 <= n <= len(all_eps):
        raise ValueError(f"episodes must be between 1 and {len(all_eps)} for {cfg.task}/{cfg.split}, got {n}")
    if cfg.workers < 1:
        raise ValueError(f"workers must be at least 1, got {cfg.workers}")
    bad_video = [i for i in cfg.video_episodes if not 0 <= i < n]
    if bad_video:
        raise ValueError(f"video episodes {bad_video} are outside the evaluated episodes 0..{n - 1}")
    probe = build_agent(cfg.agent, **cfg.agent_kwargs)  # fail fast, before any worker starts
    probe.bind_task(cfg.task)
    header = results_io.make_header(agent_name=probe.name, agent_spec=cfg.agent, agent_version=str(probe.version),
                                    privileged=bool(probe.privileged), localized=bool(probe.localized), checkpoint_hash=probe.checkpoint_hash,
                                    agent_kwargs=cfg.agent_kwargs, task=cfg.task, split=cfg.split,
                                    seed=cfg.seed, episodes_hash=episode_data.episodes_hash())
    path = cfg.results_path()
    done = results_io.open_for_append(path, header)
    todo = [i for i in range(n) if i not in done]
    bar = None
    if cfg.progress and todo:
        from tqdm import tqdm

        bar = tqdm(total=n, initial=n - len(todo), desc=f"{probe.name} {cfg.task} {cfg.split}", unit="ep")
    with results_io.RecordWriter(path) as writer:
        if cfg.ray_address and todo:
            from factorynav.benchmark.ray_backend import evaluate_episodes

            for rec in evaluate_episodes(cfg, todo, cfg.ray_address):
                writer.write(rec)
                bar and bar.update(1)
        elif cfg.workers == 1 or len(todo) <= 1:
            if todo:
                _worker_init(cfg)
                try:
                    for i in todo:
                        writer.write(_worker_run(i))
                        bar and bar.update(1)
                finally:
                    _W["env"].close()
                    _W.clear()
        else:
            ctx = mp.get_context("forkserver")
            with ctx.Pool(min(cfg.workers, len(todo)), initializer=_worker_init, initargs=(cfg,)) as pool:
                for rec in pool.imap_unordered(_worker_run, todo):
                    writer.write(rec)
                    bar and bar.update(1)
    if bar:
        bar.close()
    run = results_io.read_run(path)
    records = [r for r in run.records if r["episode_index"] < n]
    summary = metrics.summarize(records)
    if cfg.wandb:
        from factorynav.leaderboard.wandb_log import log_evaluation

        log_evaluation(run.header, records, summary, project=cfg.wandb_project, entity=cfg.wandb_entity,
                       mode=cfg.wandb_mode, directory=cfg.wandb_dir)
    return summary


def format_summary(summary: dict) -> str:
    return (f"success {summary['success_rate']:.1%} [{summary['success_ci95_low']:.1%}, "
            f"{summary['success_ci95_high']:.1%}]  SPL {summary['spl']:.3f}  collisions {summary['collision_rate']:.1%}  "
            f"timeouts {summary['timeout_rate']:.1%}  errors {summary['errors']}  "
            f"mean steps {summary['mean_steps']:.1f}  ({summary['episodes']} episodes)")

