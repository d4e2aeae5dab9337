"""The evaluation protocol: one agent, one task and split, the task's fixed episodes.

    factorynav evaluate --agent oracle --task FactoryNav-Region1-v0 --split heldout --workers 2

* Episode i is reset with `seed + i` and `options={"episode_index": i}` and the agent with the same
  seed, so a given seed gives the same per-episode results whatever the worker count.
* Results are appended as they come, one JSON line per episode, after a header line that names the
  run (see `factorynav.benchmark.results`). A run killed at any point resumes where it stopped:
  finished episodes are kept, a half-written last line is dropped, nothing is evaluated twice.
* An agent that raises, or returns a malformed action, fails that episode with the error recorded;
  the run goes on and the summary counts it.
* No episode runs forever: past `episode_time_limit_s` of wall time (default 600 s) the episode
  fails with the limit recorded as its error and the run goes on. In a worker (`workers > 1`) an
  agent stuck even in native code is killed and its worker replaced. A worker that dies (kill -9,
  a segfault, an agent calling `os._exit`) has its episode retried once on a fresh worker, then
  recorded as an error naming the cause; workers that cannot build the agent stop the run with a
  message saying why. The run never waits on a dead process.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from factorynav.benchmark import metrics
from factorynav.benchmark.agents import Agent, Localization, PrivilegedState, build_agent
from factorynav.benchmark import results as results_io


DEFAULT_RESULTS_DIR = "outputs/results"  # writers default to outputs/; the shipped results are data in shipped/results


@dataclass
class EvalConfig:
    agent: str
    task: str
    split: str = "heldout"
    episodes: int | None = None  # the first N of the task's episodes (None: all)
    # None: the shipped episodes. A derived file (e.g. `factorynav validation-pool`) is for
    # selection and studies; its hash goes into the header, so its results never pass for the shipped.
    episodes_file: str | None = None
    seed: int = 0
    workers: int = 1
    ray_address: str | None = None  # shard episodes over Ray actors instead of local processes
    out: str | None = None  # results file (.jsonl); default results/<agent>/<task>-<split>-seed<seed>.jsonl
    agent_kwargs: dict = field(default_factory=dict)
    video_episodes: list[int] = field(default_factory=list)
    video_dir: str | None = None
    # The evaluator imports no recorder or logger: a caller passes them in (the CLI passes
    # factorynav.leaderboard's video writer and wandb logger). `video_recorder(out_dir, base_env)`
    # makes a recorder for each of `video_episodes` (it must pickle: workers build their own);
    # each of `reporters(header, records, summary)` runs once the results file is complete.
    video_recorder: Callable | None = None
    reporters: tuple[Callable, ...] = ()
    progress: bool = True
    episode_time_limit_s: float | None = 600.0  # wall clock per episode; None: no limit

    def results_path(self) -> Path:
        if self.out:
            return Path(self.out)
        safe = self.agent.replace(":", "_").replace("/", "_")
        episodes = f"-{Path(self.episodes_file).stem}" if self.episodes_file else ""
        return Path(DEFAULT_RESULTS_DIR) / safe / f"{self.task}-{self.split}{episodes}-seed{self.seed}.jsonl"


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


class EvaluationError(RuntimeError):
    """The evaluation itself cannot go on (workers that cannot start, an evaluator fault); says why."""


class EpisodeTimeLimit(BaseException):
    """Raised inside agent code when the episode's wall-clock limit passes. A BaseException, so an
    agent's own `except Exception` cannot swallow it."""


class _Watchdog:
    """The per-episode wall-clock limit around agent calls: SIGALRM interrupts an agent that sleeps or
    loops in Python (main thread only; elsewhere the limit is checked between steps). A timer that
    was already set (e.g. a test runner's own time-out) keeps its deadline and its handler."""

    def __init__(self, limit_s: float | None):
        self.limit = limit_s
        self.deadline = None if limit_s is None else time.monotonic() + limit_s
        self.armed = (limit_s is not None and hasattr(signal, "setitimer")
                      and threading.current_thread() is threading.main_thread())

    def __enter__(self):
        if self.armed:
            remaining, self._outer_interval = signal.getitimer(signal.ITIMER_REAL)
            self._outer = time.monotonic() + remaining if remaining > 0 else None
            self._old = signal.signal(signal.SIGALRM, self._on_alarm)
        return self

    def __exit__(self, *exc):
        if self.armed:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self._old)
            if self._outer is not None:  # give the outer timer back what is left of it
                signal.setitimer(signal.ITIMER_REAL, max(1e-3, self._outer - time.monotonic()), self._outer_interval)

    def _on_alarm(self, signum, frame):
        if time.monotonic() >= self.deadline:
            raise EpisodeTimeLimit()
        if self._outer is not None:  # the outer timer's turn: its handler, then ours again
            self._outer = None
            if callable(self._old):
                self._old(signum, frame)
            signal.setitimer(signal.ITIMER_REAL, max(1e-3, self.deadline - time.monotonic()))

    def expired(self) -> bool:
        return self.deadline is not None and time.monotonic() >= self.deadline

    def call(self, fn, *args):
        if self.deadline is None:
            return fn(*args)
        now = time.monotonic()
        left = self.deadline - now
        if left <= 0:
            raise EpisodeTimeLimit()
        if not self.armed:
            return fn(*args)
        if self._outer is not None:
            left = max(1e-3, min(left, self._outer - now))
        signal.setitimer(signal.ITIMER_REAL, left)
        try:
            return fn(*args)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)


def _time_limit_error(limit: float, steps: int, where: str) -> str:
    return f"wall-clock limit of {limit:g} s per episode exceeded after {steps} steps ({where})"


def run_episode(env, agent: Agent, index: int, seed: int, recorder=None, time_limit_s: float | None = None) -> dict:
    """Run one episode; never raises for the agent's faults (they become the record's `error`).

    `time_limit_s` bounds the episode's wall time: past it the episode stops with that error."""
    base = env.unwrapped
    t0 = time.perf_counter()
    with _Watchdog(time_limit_s) as watchdog:
        return _run_episode(env, base, agent, index, seed, recorder, watchdog, t0)


def _run_episode(env, base, agent, index, seed, recorder, watchdog, t0) -> dict:
    obs, info = env.reset(seed=seed + index, options={"episode_index": index})
    episode = base.current_episodes[0]
    rec = results_io.new_record(episode["episode_id"], index, episode["geodesic_distance"], info["distance_to_target"])
    error = None
    try:
        watchdog.call(agent.reset, seed + index)
    except EpisodeTimeLimit:
        error = _time_limit_error(watchdog.limit, 0, "in agent.reset")
    except Exception as e:
        error = f"agent.reset raised {type(e).__name__}: {e}"
    if recorder is not None:
        recorder.start(obs, info, episode)
    while error is None:
        try:
            action = _check_action(watchdog.call(agent.act, obs, _side_input(agent, base)))
        except EpisodeTimeLimit:
            error = _time_limit_error(watchdog.limit, rec["steps"], "in agent.act")
            break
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
        if watchdog.expired():
            error = _time_limit_error(watchdog.limit, rec["steps"], "between steps")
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

    torch.set_num_threads(1)
    # the agent first, before the simulator is even imported: an agent that cannot be built fails fast
    _W["agent"] = build_agent(cfg.agent, **cfg.agent_kwargs)
    from factorynav.tasks import make_env

    _W["env"] = make_env(cfg.task, split=cfg.split, episodes_path=cfg.episodes_file)
    _W["agent"].bind_task(cfg.task)
    _W["cfg"] = cfg


def _worker_run(index: int) -> dict:
    cfg = _W["cfg"]
    recorder = None
    if index in cfg.video_episodes:
        recorder = cfg.video_recorder(Path(cfg.video_dir or cfg.results_path().with_suffix("")), _W["env"].unwrapped)
    return run_episode(_W["env"], _W["agent"], index, cfg.seed, recorder,
                       time_limit_s=getattr(cfg, "episode_time_limit_s", None))


def _pool_worker(cfg: EvalConfig, sys_path: list[str], conn) -> None:
    """One worker process: build the env and agent, then run the episodes the parent sends."""
    # the parent's import path, so a module:Class importable there through a sys.path change is here too
    sys.path[:0] = [p for p in sys_path if p not in sys.path]
    try:
        _worker_init(cfg)
    except BaseException as e:
        conn.send(("init_error", f"{type(e).__name__}: {e}"))
        return
    conn.send(("ready", None))
    while True:
        index = conn.recv()
        if index is None:
            break
        try:
            rec = _worker_run(index)
        except BaseException:  # the env or the evaluator, not the agent (run_episode catches those)
            conn.send(("failed", (index, traceback.format_exc(limit=6))))
            return
        conn.send(("done", rec))
    _W["env"].close()


def _exit_cause(exitcode: int | None) -> str:
    if exitcode is None:
        return "vanished"
    if exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        why = {"SIGKILL": "kill -9 or the out-of-memory killer", "SIGSEGV": "a segmentation fault",
               "SIGABRT": "an abort in native code", "SIGBUS": "a bus error"}.get(name, "")
        return f"was killed by {name}" + (f" ({why})" if why else "")
    return f"exited with code {exitcode} (the agent or a library called os._exit/sys.exit, or a fatal error)"


def _failed_record(cfg: EvalConfig, index: int, error: str, wall_s: float) -> dict:
    """The record of an episode whose worker died or was killed: no progress is known (steps 0)."""
    import math

    from factorynav.tasks import episodes as episode_data

    ep = episode_data.episodes_for(cfg.task, cfg.split)[index]
    rec = results_io.new_record(ep["episode_id"], index, ep["geodesic_distance"], math.dist(ep["start"][:2], ep["target"][:2]))
    rec.update(wall_time_s=round(wall_s, 4), error=error)
    return rec


class _Slot:
    def __init__(self, proc, conn):
        self.proc, self.conn = proc, conn
        self.ready, self.index, self.started = False, None, 0.0


def _run_pool(cfg: EvalConfig, todo: list[int], emit, warn=None) -> None:
    """Run `todo` on `cfg.workers` worker processes, calling `emit(record)` as episodes finish.

    Never blocks on a dead worker: every wait has a timeout and watches the processes themselves."""
    from multiprocessing.connection import wait

    warn = warn or (lambda msg: print(f"warning: {msg}", file=sys.stderr, flush=True))
    ctx = mp.get_context("forkserver")
    limit = getattr(cfg, "episode_time_limit_s", None)
    grace = None if limit is None else max(1.0, min(30.0, 0.25 * limit))  # for the worker's own watchdog first
    pending, deaths, slots = deque(todo), {}, []
    startup_deaths, outstanding = 0, len(todo)

    def start():
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_pool_worker, args=(cfg, list(sys.path), child), daemon=True)
        proc.start()
        child.close()
        slots.append(_Slot(proc, parent))

    def retire(slot):
        slots.remove(slot)
        slot.conn.close()
        if slot.proc.is_alive():
            slot.proc.kill()
        slot.proc.join(timeout=10)

    def lost(slot, why: str, retry: bool):
        nonlocal outstanding
        i = slot.index
        deaths[i] = deaths.get(i, 0) + 1
        if retry and deaths[i] < 2:
            warn(f"the worker running episode {i} {why}; retrying the episode once on a new worker")
            pending.appendleft(i)
        else:
            again = " again on its retry" if deaths[i] > 1 else ""
            warn(f"the worker running episode {i} {why}{again}; the episode is recorded as an error")
            emit(_failed_record(cfg, i, f"worker process {why}{again} while running this episode",
                                time.monotonic() - slot.started))
            outstanding -= 1

    try:
        for _ in range(min(cfg.workers, len(todo))):
            start()
        while outstanding:
            for slot in slots:
                if slot.ready and slot.index is None and pending:
                    slot.index, slot.started = pending.popleft(), time.monotonic()
                    slot.conn.send(slot.index)
            timeout = 5.0
            if grace is not None:
                busy = [s.started + limit + grace - time.monotonic() for s in slots if s.index is not None]
                timeout = max(0.05, min([timeout] + busy))
            ready = wait([s.conn for s in slots] + [s.proc.sentinel for s in slots], timeout=timeout)
            for slot in list(slots):
                msg, gone = None, slot.proc.sentinel in ready
                if slot.conn in ready or gone:
                    try:
                        msg = slot.conn.recv() if slot.conn.poll() else None
                    except (EOFError, OSError):  # the worker's end closed: it is exiting or gone
                        gone = True
                if msg is not None:
                    kind, payload = msg
                    if kind == "init_error":
                        raise EvaluationError(
                            f"the worker processes could not build agent {cfg.agent!r} for {cfg.task}: {payload} "
                            "(this process could; a module reachable here but not in a fresh process, e.g. through "
                            "a sys.path change or a different working directory, must be installed or put on "
                            "PYTHONPATH; or run with --workers 1)")
                    if kind == "failed":
                        i, tb = payload
                        warn(f"episode {i} failed inside the evaluator:\n{tb}")
                        raise EvaluationError(f"episode {i} failed inside the evaluator, not the agent: "
                                              f"{tb.strip().splitlines()[-1]}")
                    if kind == "ready":
                        slot.ready = True
                    elif kind == "done":
                        emit(payload)
                        outstanding -= 1
                        slot.index = None
                    continue
                if gone:
                    slot.proc.join(timeout=10)
                    why = _exit_cause(slot.proc.exitcode)
                    if not slot.ready:
                        startup_deaths += 1
                        if startup_deaths > cfg.workers:
                            raise EvaluationError(f"worker processes keep dying while they start (the last {why}) "
                                                  f"before building the env and agent {cfg.agent!r}")
                    elif slot.index is not None:
                        lost(slot, why, retry=True)
                    retire(slot)
                    continue
                if grace is not None and slot.index is not None and \
                        time.monotonic() > slot.started + limit + grace:
                    lost(slot, f"was killed: the episode ran past its wall-clock limit of {limit:g} s "
                               f"(and {grace:g} s of grace) without returning", retry=False)
                    retire(slot)
            while outstanding and len(slots) < min(cfg.workers, outstanding):
                start()  # replace the workers that died or were killed
    finally:
        for slot in list(slots):
            if not slot.ready or slot.index is not None:  # still starting, or mid-episode: nothing to wait for
                retire(slot)
                continue
            try:
                slot.conn.send(None)
            except (BrokenPipeError, OSError):
                pass
        for slot in list(slots):
            slot.proc.join(timeout=5)
            retire(slot)


def evaluate(cfg: EvalConfig) -> dict:
    """Run (or resume) an evaluation; returns the summary of all episodes in the results file."""
    from factorynav.tasks import episodes as episode_data
    from factorynav.tasks.make import check_task_id

    check_task_id(cfg.task)
    episodes_file = cfg.episodes_file or episode_data.DEFAULT_EPISODES_PATH
    all_eps = episode_data.episodes_for(cfg.task, cfg.split, episodes_file)
    n = len(all_eps) if cfg.episodes is None else cfg.episodes
    if not 1 <= n <= len(all_eps):
        raise ValueError(f"episodes must be between 1 and {len(all_eps)} for {cfg.task}/{cfg.split}, got {n}")
    if cfg.workers < 1:
        raise ValueError(f"workers must be at least 1, got {cfg.workers}")
    bad_video = [i for i in cfg.video_episodes if not 0 <= i < n]
    if bad_video:
        raise ValueError(f"video episodes {bad_video} are outside the evaluated episodes 0..{n - 1}")
    if cfg.video_episodes and cfg.video_recorder is None:
        raise ValueError("video_episodes needs a video_recorder, e.g. factorynav.leaderboard.video.EpisodeVideo")
    probe = build_agent(cfg.agent, **cfg.agent_kwargs)  # fail fast, before any worker starts
    probe.bind_task(cfg.task)
    header = results_io.make_header(agent_name=probe.name, agent_spec=cfg.agent, agent_version=str(probe.version),
                                    privileged=bool(probe.privileged), localized=bool(probe.localized), checkpoint_hash=probe.checkpoint_hash,
                                    agent_kwargs=cfg.agent_kwargs, task=cfg.task, split=cfg.split,
                                    seed=cfg.seed, episodes_hash=episode_data.episodes_hash(episodes_file))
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
            def emit(rec):
                writer.write(rec)
                bar and bar.update(1)

            _run_pool(cfg, todo, emit)
    if bar:
        bar.close()
    run = results_io.read_run(path)
    records = [r for r in run.records if r["episode_index"] < n]
    summary = metrics.summarize(records)
    for report in cfg.reporters:
        report(run.header, records, summary)
    return summary


def format_summary(summary: dict) -> str:
    return (f"success {summary['success_rate']:.1%} [{summary['success_ci95_low']:.1%}, "
            f"{summary['success_ci95_high']:.1%}]  SPL {summary['spl']:.3f}  collisions {summary['collision_rate']:.1%}  "
            f"timeouts {summary['timeout_rate']:.1%}  errors {summary['errors']}  "
            f"mean steps {summary['mean_steps']:.1f}  ({summary['episodes']} episodes)")

