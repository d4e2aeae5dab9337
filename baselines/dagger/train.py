"""DAgger into the paper's local region network, top to bottom.

    python -m factorynav.baselines.dagger.train --task FactoryNav-Region1-v0 --run-dir runs/dagger/region1

The student is the unchanged Fig. 1 network (`LocalRegionNet`, unless `memory_beams`, see 2. below;
`--net-*` change its widths, not its layers; the task's observation only: it never sees the map, its
pose or a geodesic). The teacher is the privileged cost-to-go expert (`expert.py`), which labels
every state the student visits. Each round:

1. collect: episodes of the region's training curriculum (training targets, late starts, channel
   jobs; `lstm_ppo/curriculum.py`) driven by a per-step mixture, the expert with probability beta and
   the student otherwise (round 0: the expert alone; then `betas`, then 0), plus `check_episodes`
   driven by the student alone; every step is labelled by the expert, and all rounds are kept;
   with `relabel_targets` K, each collected path is also kept K times more, as if driven to another
   training target (its target coordinates, R(t-1) and the expert's labels recomputed from the
   recorded poses, cut where it would have arrived): more goals per picture, no env steps;
2. fit: `epochs_per_round` passes of behaviour cloning over the whole pool (at most
   `fit_samples_per_round` steps, so a round's cost stops growing with the pool), whole episodes from a
   zero LSTM state in `window`-step truncated-backprop windows, MSE between the student's squashed
   mean action and the label in normalised action units; with `ema_decay`, a Polyak average of the
   weights over fitting steps is the student that drives the next round, is validated and ships;
   with `camera_jitter`, each episode is fitted as a slightly shifted, re-tinted camera saw it;
   with `target_jitter`, its target input as if the target lay a little elsewhere (labels unchanged);
   with `embed_dropout`, a share of the picture features is dropped in each fitting step (never when driving);
   with `speed_expectile` below 0.5, the speed term as an expectile loss: faster than the label costs
   more than slower, so the student slows where like-looking states' labels disagree (`imitation_error`);
   with `aux_scan_weight`, a training-only head also predicts from the LSTM's output a short-range
   scan all round the robot (`ScanAuxiliary`), so the memory must keep what the camera no longer sees;
   with `memory_beams`, the student is given that scan instead, from the depth points it has seen
   (`depth_memory.MemoryScan`, the observation only; recorded in the pool): not Fig. 1 any more, so
   `ship()` keeps it out of `lstm_dagger`'s models;
3. validate: the greedy student on `validation_episodes` of the task's *validation* split, with the
   benchmark's own `run_episode`; the best validation success (ties: the better SPL) is kept as `best.pt` (the paper's rule
   "new-target success decides whether training goes on", on targets the scores never use), and the
   run stops after `patience` rounds without improvement or at `stop_at` validation success; with
   `keep_rounds`, the students of that many best-checked rounds stay in `rounds/`, for a choice on a
   larger validation pool after the run (`pool_selection`).

Collection and validation run in `workers` processes. After every round the run writes `last.pt`
(network, optimizer, counters, RNG state) and the round's data (`data/round_NN/`, memory-mapped when read) atomically; a
killed run resumes at the last finished round with the log cut back to it. A resume on a machine
without the data folder (only the committed checkpoint) continues with the rounds it finds (none:
an empty pool), says which are missing, and its log's `pool_steps` shows what each fit saw.
With `init_from` and `prior_pools` a new run starts from a finished student and fits on other runs'
pooled rounds beside its own (`warm_start.py`: the checks, and a budget that counts them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import multiprocessing as mp
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from factorynav.baselines.dagger.fitting import (HALF_RANGE, OBS_KEYS, SCAN_BEAMS, ScanAuxiliary, WeightAverage,
                                                 disagreement, fit, optimizer, recycle_dormant,
                                                 shrink_and_perturb)
from factorynav.baselines.dagger.pool_selection import keep_round
from factorynav.baselines.dagger.warm_start import borrowed_rounds, start_state
from factorynav.baselines.depth_memory import memory_for
from factorynav.baselines.lstm_ppo.model import MEMORY_KEY, SHAPE_LIMITS, LocalRegionNet, NetConfig, acting_step, preprocess
from factorynav.tasks.factory_plan import ROBOT_RADIUS
from factorynav.tasks.robot import ACTION_HIGH, ACTION_LOW

RELABELLED_KEYS = ("target", "prev_reward", "label")  # what another target changes in a recorded path
MAX_TARGET_JITTER = 1.2  # m: the episodes file's spacing between any two targets of any split


@dataclass
class DaggerConfig:
    task: str = "FactoryNav-Region1-v0"
    seed: int = 0
    rounds: int = 15
    expert_episodes: int = 300  # round 0: the expert drives
    episodes_per_round: int = 120  # later rounds: mixed control
    check_episodes: int = 50  # student-driven, training curriculum, labelled and kept
    betas: tuple[float, ...] = (0.5, 0.25)  # expert share of steps in rounds 1, 2, ...; 0 afterwards
    epochs_per_round: int = 3  # passes over the pool per round, up to fit_samples_per_round steps
    fit_samples_per_round: int = 300_000
    mirror: bool = False  # fit each episode, per pass, as is or as its left-right mirror image (`mirrored`)
    camera_jitter: float = 0.0  # > 0: fit each episode as seen by a jittered camera (shift, RGB gain; `jittered_frames`)
    target_jitter: float = 0.0  # m, > 0: fit each episode's target input as if its target were up to this far off (`jittered_targets`)
    speed_expectile: float = 0.5  # < 0.5: the speed term of the imitation loss is that expectile's (`imitation_error`); 0.5: plain MSE
    speed_expectile_from_round: int = 0  # the expectile starts with this round's fit (0: the first); plain before
    relabel_targets: int = 0  # per collected path, this many copies relabelled with other training targets
    extra_targets: int = 0  # a study, not the benchmark's protocol: this many targets beyond the 40 (`curriculum.extra_training_targets`)
    extra_starts: int = 0  # this many start poses beyond the region's 10, to the same training targets (`curriculum.extra_start_poses`)
    borrow_share: float = 0.0  # this share of the training episodes from the other regions' training targets (`curriculum.borrowed_episodes`)
    action_noise: float = 0.0  # DART: std (normalised action units) of noise on the command driven in mixed episodes
    ema_decay: float = 0.0  # > 0: a Polyak average of the weights over fitting steps drives, is validated and ships
    aux_scan_weight: float = 0.0  # > 0: weight of the auxiliary scan-prediction loss (training only; `ScanAuxiliary`)
    aux_scan_range: float = 3.0  # m: the scan's reach; farther reads as this far
    tight_weight: float = 0.0  # > 0: a step's imitation loss weighs up to 1 + this where the robot is tight by an obstacle (`fitting.tightness_weights`)
    tight_clearance: float = 0.6  # m: clearance (robot centre to nearest obstacle) below which a step counts as tight
    tight_from_round: int = 0  # the weighting starts with this round's fit (0: the first); the clearance is collected from round 0
    memory_beams: int = 0  # > 0: the student also reads an N-beam scan of remembered depth points (`NetConfig.memory_beams`)
    memory_reach: float = 3.0  # m: that scan's range (`NetConfig.memory_reach`)
    expert_min_clearance: float = 0.34  # the teacher's straight segments keep this much clearance (m)
    expert_slow_clearance: float = 0.0  # > 0: the teacher slows where its clearance is below this (m); 0: never
    expert_stop_heading_error: float = 0.7  # rad: the teacher's speed falls linearly to 0 as its heading error reaches this (turn, then go)
    fit_threads: int = 1  # 2 only on an idle machine: beside any other busy process OpenMP threads collapse (2,705 -> 371 samples/s measured)
    batch_episodes: int = 16
    window: int = 32
    lr: float = 5e-4
    weight_decay: float = 0.0  # > 0: AdamW's decoupled decay of the weight matrices (`fitting.optimizer`); 0: Adam
    recycle_dormant: float = 0.0  # > 0: before each round's fit after the first, CNN units this dormant (share of their layer's mean activation) are re-initialised (`fitting.recycle_dormant`)
    embed_dropout: float = 0.0  # > 0: the fit drops the RGB and depth embedding units at this rate (`fitting.dropped_pictures`); never when driving
    shrink_perturb: float = 0.0  # > 0: before each round's fit after the first, the weights move this share of the way to a fresh init (`fitting.shrink_and_perturb`)
    max_grad_norm: float = 1.0
    validation_episodes: int = 50
    keep_rounds: int = 0  # > 0: the weights of this many best-checked rounds stay in rounds/, for `pool_selection`
    patience: int = 4  # rounds without a better validation success before stopping
    stop_at: float = 0.98  # validation success that ends training (after min_rounds)
    min_rounds: int = 8
    workers: int = 2
    channel_share: float = 0.25
    torch_threads: int = 1
    max_episode_steps: int | None = None
    episodes_path: str | None = None  # default: the region's curriculum (training + channel jobs)
    total_env_steps: int | None = None  # stop once this many env steps are spent (an equal-budget run)
    init_from: str | None = None  # a DAgger student checkpoint a new run starts from, student-driven (`warm_start`)
    prior_pools: str = ""  # comma-separated folders of other runs of this task whose labelled rounds join the pool
    run_dir: str = "runs/dagger"
    wandb_mode: str = "offline"
    net: NetConfig = field(default_factory=NetConfig)

    def __post_init__(self):  # one option on the command line, the network's shape in every checkpoint
        if (self.memory_beams, self.memory_reach) != (self.net.memory_beams, self.net.memory_reach):
            self.net = dataclasses.replace(self.net, memory_beams=self.memory_beams, memory_reach=self.memory_reach)

    def beta(self, round_index: int) -> float:
        if self.init_from:  # a warm start: its student already drives
            return 0.0
        if round_index == 0:
            return 1.0
        return self.betas[round_index - 1] if round_index - 1 < len(self.betas) else 0.0


# --- worker processes: collection and validation ---------------------------------------------
_W: dict = {}


def _worker_init(cfg_dict: dict, episodes_path: str | None) -> None:
    torch.set_num_threads(1)
    from factorynav.baselines.dagger.expert import CostToGoExpert
    from factorynav.tasks import make_env

    cfg = config_from_dict(cfg_dict)
    kw = dict(max_episode_steps=cfg.max_episode_steps)
    _W.update(cfg=cfg, version=None, net=LocalRegionNet(cfg.net).eval(),
              train_env=make_env(cfg.task, split="train", episodes_path=episodes_path, **kw),
              val_env=make_env(cfg.task, split="validation", **kw))
    _W["expert"] = CostToGoExpert(_W["train_env"].unwrapped.occupancy, min_clearance=cfg.expert_min_clearance,
                                  slow_clearance=cfg.expert_slow_clearance or None,
                                  stop_heading_error=cfg.expert_stop_heading_error)
    _W["train_targets"] = sorted({tuple(e["target"]) for e in _W["train_env"].unwrapped.episodes})
    if cfg.aux_scan_weight > 0:
        from factorynav.tasks.lidar import GridLidar

        _W["scan"] = GridLidar(_W["train_env"].unwrapped.occupancy, beams=SCAN_BEAMS, max_range=cfg.aux_scan_range)


def _load_student(weights: str, version: int) -> LocalRegionNet:
    if _W["version"] != version:
        _W["net"].load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        _W["version"] = version
    return _W["net"]


def _collect_episode(job: dict) -> dict:
    """One training episode under mixed control, every step labelled by the expert."""
    env, expert = _W["train_env"], _W["expert"]
    base = env.unwrapped
    beta = job["beta"]
    net = _load_student(job["weights"], job["version"]) if beta < 1 else None
    rng = np.random.default_rng(job["seed"])
    obs, info = env.reset(seed=job["seed"], options={"episode_index": job["index"]})
    target = base.current_episodes[0]["target"]
    state = net.initial_state(1) if net is not None else None
    memory = memory_for(_W["net"])
    keys = (*OBS_KEYS, MEMORY_KEY) if memory is not None else OBS_KEYS
    steps: dict[str, list] = {k: [] for k in (*keys, "label")}
    poses = []
    student_steps = 0
    while True:
        x, y, yaw = base.robot_pose[0].tolist()
        poses.append((x, y, yaw))
        label = expert.action(x, y, yaw, target)
        action = label
        if memory is not None:  # every step, whoever drives: the pool fits on it
            obs = memory.add_to(obs)
        if net is not None:
            with acting_step():
                feat, state = net.unroll(preprocess({k: np.asarray(v)[None, None] for k, v in obs.items()}),
                                         torch.zeros(1, 1, dtype=torch.bool), state)
                student = net.heads(feat[0])[0].mean[0].numpy().astype(np.float32)
            if rng.random() >= beta:
                action, student_steps = student, student_steps + 1
        if job.get("noise", 0.0) > 0:  # drive off the path a little: the labels teach the way back
            action = np.clip(action + rng.normal(0.0, job["noise"], 2) * HALF_RANGE, ACTION_LOW, ACTION_HIGH)
            action = action.astype(np.float32)
        for k in keys:
            steps[k].append(np.asarray(obs[k]))
        steps["label"].append(label)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    arrays = {k: np.stack(v) for k, v in steps.items()}
    arrays["depth"] = arrays["depth"].astype(np.float16)
    arrays["pose"] = np.array(poses, dtype=np.float32)  # not observed: kept so a path can be relabelled
    if _W["cfg"].tight_weight > 0:  # not observed: where the loss weighs more
        arrays["clearance"] = base.occupancy.clearance_at(arrays["pose"][:, 0], arrays["pose"][:, 1]).astype(np.float16)
    if "scan" in _W:  # not observed either: the auxiliary loss's target, in [0, 1] of the scan's reach
        arrays["scan"] = (_W["scan"].scan(arrays["pose"]) / _W["scan"].max_range).astype(np.float16)
    others = [t for t in _W["train_targets"] if math.dist(t, target) > base.task.arrival_radius]
    picks = rng.permutation(len(others))[:job.get("relabel", 0)]
    relabels = [r for r in (relabelled(arrays["pose"], arrays["prev_velocity"], others[i], expert, base) for i in picks)
                if r is not None]
    return dict(arrays=arrays, relabels=relabels, success=bool(info["success"]), collision=bool(info["collision"]),
                steps=len(steps["label"]), student_steps=student_steps, check=job["check"])


MIN_RELABELLED_STEPS = 8  # a path that passes another target almost at once teaches little


def relabelled(poses: np.ndarray, prev_velocity: np.ndarray, target, expert, env) -> dict | None:
    """A recorded path as if it had been driven to `target`: the observation's target coordinates,
    R(t-1) (eq. 2 of the env, from the recorded poses and commands) and the expert's labels for that
    target, cut before the step where the robot would have arrived (that episode ends there). The
    pictures and V(t-1) do not depend on the target, so the copy keeps only these three arrays and its
    length; None when fewer than MIN_RELABELLED_STEPS remain."""
    from factorynav.tasks.nav_env import eq2_reward
    from factorynav.tasks.observations import target_polar

    if env.reward_mode not in ("dense", "normalized_dense"):
        raise ValueError(f"relabelling recomputes eq. (2); the env's reward mode is {env.reward_mode!r}")
    goal = np.tile(np.asarray(target, dtype=np.float64), (len(poses), 1))
    polar = target_polar(np, poses, goal)
    arrived = np.nonzero(polar[:, 0] < env.task.arrival_radius)[0]
    n = int(arrived[0]) if len(arrived) else len(poses)  # the step into the arrival circle ends the episode
    if n < MIN_RELABELLED_STEPS:
        return None
    no = np.zeros(n - 1, dtype=bool)  # a recorded path goes on after step t, so it neither collided nor arrived
    reward = eq2_reward(np, env.reward_config, polar[:n - 1, 0], polar[1:n, 0], prev_velocity[1:n], no, no)
    prev_reward = np.concatenate([[0.0], reward * env._reward_scale])[:, None]
    labels = np.stack([expert.action(x, y, yaw, target) for x, y, yaw in poses[:n]])
    return dict(length=n, target=polar[:n].astype(np.float32), prev_reward=prev_reward.astype(np.float32),
                label=labels.astype(np.float32))


def _validate_episode(job: dict) -> tuple[bool, float]:
    from factorynav.baselines.lstm_ppo.agent import LSTMPPOAgent
    from factorynav.benchmark.evaluate import run_episode

    agent = LSTMPPOAgent.from_network(_load_student(job["weights"], job["version"]))
    rec = run_episode(_W["val_env"], agent, job["index"], job["seed"])
    return bool(rec["success"]), float(rec["spl"])


def _validation_check(workers, weights: Path, version: int, cfg: DaggerConfig, n_val: int) -> tuple[float, float]:
    """(success, SPL) of the greedy student on the first `n_val` validation episodes."""
    out = workers.map(_validate_episode, [dict(index=i, seed=cfg.seed, weights=str(weights), version=version)
                                          for i in range(n_val)])
    return float(np.mean([o[0] for o in out])), float(np.mean([o[1] for o in out]))


def _better(val: float, spl: float, state: dict) -> bool:
    """Higher validation success wins; at equal success (a check at its ceiling) higher SPL does."""
    return (val, spl) > (state["best_validation"], state["best_validation_spl"])


# --- the pool of labelled data -----------------------------------------------------------------
def round_data(data_dir: Path, k: int) -> Path | None:
    """Round k's saved data: a folder of .npy arrays (read memory-mapped), or the older single .npz."""
    for path in (data_dir / f"round_{k:02d}", data_dir / f"round_{k:02d}.npz"):
        if path.exists():
            return path
    return None


def _save_round(path: Path, episodes: list[dict]) -> None:
    """One .npy per array in a folder that appears whole (written beside it, then renamed)."""
    lengths = np.array([e["steps"] for e in episodes])
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    np.save(tmp / "lengths.npy", lengths)
    for k in episodes[0]["arrays"]:
        np.save(tmp / f"{k}.npy", np.concatenate([e["arrays"][k] for e in episodes]))
    relabels = [(i, r) for i, e in enumerate(episodes) for r in e.get("relabels", ())]
    if relabels:  # a copy is its source episode's index, its length and its three target-dependent arrays
        np.save(tmp / "relabel_source.npy", np.array([i for i, _ in relabels]))
        np.save(tmp / "relabel_length.npy", np.array([r["length"] for _, r in relabels]))
        for k in RELABELLED_KEYS:
            np.save(tmp / f"relabel_{k}.npy", np.concatenate([r[k] for _, r in relabels]))
    shutil.rmtree(path, ignore_errors=True)
    os.replace(tmp, path)


def _load_round(path: Path) -> list[dict]:
    """A round's episodes. A folder is memory-mapped, so a pool of millions of steps (≈ 12 kB each)
    need not fit in memory; the older .npz rounds are read whole."""
    if path.is_dir():
        z = {f.stem: np.load(f, mmap_mode="r") for f in sorted(path.glob("*.npy"))}
    else:
        with np.load(path) as npz:
            z = {k: npz[k] for k in npz.files}
    cuts = np.cumsum(z["lengths"])[:-1]
    parts = {k: np.split(v, cuts) for k, v in z.items() if k != "lengths" and not k.startswith("relabel_")}
    episodes = [{k: parts[k][i] for k in parts} for i in range(len(cuts) + 1)]
    if "relabel_source" in z:  # the copies share their source's pictures (views of the same map)
        rcuts = np.cumsum(z["relabel_length"])[:-1]
        own = {k: np.split(z[f"relabel_{k}"], rcuts) for k in RELABELLED_KEYS}
        episodes += [{**{k: v[:n] for k, v in episodes[src].items()}, **{k: own[k][j] for k in RELABELLED_KEYS}}
                     for j, (src, n) in enumerate(zip(z["relabel_source"].tolist(), z["relabel_length"].tolist()))]
    return episodes


def fit_config(cfg: DaggerConfig, r: int) -> DaggerConfig:
    """The config round `r` fits with: a loss option that starts late (the tight weighting, the speed
    expectile) holds its plain value in the rounds before its start."""
    late = {"tight_weight": (cfg.tight_from_round, 0.0), "speed_expectile": (cfg.speed_expectile_from_round, 0.5)}
    return dataclasses.replace(cfg, **{k: plain for k, (start, plain) in late.items() if r < start})


# --- checkpoints -------------------------------------------------------------------------------
def _save(path: Path, payload: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def _payload(net, opt, cfg, state, rng, average=None, scan=None) -> dict:
    """`model` is always the student that acts (the average when there is one, so every reader of a
    checkpoint gets it); the fitted weights, when they differ, are `fit_model`, for a resume; the
    auxiliary scan head, when there is one, is `scan_head` (never shipped)."""
    extra = {} if average is None else dict(fit_model=net.state_dict(), averaged_updates=average.updates)
    if scan is not None:
        extra["scan_head"] = scan.state_dict()
    return dict(model=(net if average is None else average.net).state_dict(), **extra, optimizer=opt.state_dict(),
                config=dataclasses.asdict(cfg), update=state["round"], state=dict(state), rng=rng.bit_generator.state,
                torch_rng=torch.get_rng_state(), recipe="dagger")


def _training_episodes(cfg: DaggerConfig, run_dir: Path) -> str | None:
    if cfg.episodes_path:
        return cfg.episodes_path
    from factorynav.baselines.lstm_ppo import curriculum
    from factorynav.baselines.lstm_ppo.agent import task_region

    region = task_region(cfg.task)
    if region is None:
        return None
    path = run_dir / curriculum.curriculum_file_name(cfg.extra_targets, cfg.extra_starts, cfg.borrow_share)
    if not path.exists():
        curriculum.write(curriculum.region_curriculum(region, channel_share=cfg.channel_share,
                                                      extra_targets=cfg.extra_targets,
                                                      extra_starts=cfg.extra_starts,
                                                      borrow_share=cfg.borrow_share), path)
    return str(path)


def resume(last: Path, task: str, net, opt, rng: np.random.Generator, lr: float,
           scan: ScanAuxiliary | None = None) -> dict | None:
    """`last.pt` loaded into the network, optimizer, RNGs and the scan head if the run has one (None
    for a new run; a stretch that turns the head on starts a new one); the stretch trains at its own
    learning rate `lr` (a later stretch may lower it). Shared with refit.py."""
    from factorynav.baselines.lstm_ppo.train import resume_checkpoint

    try:
        ck = resume_checkpoint(last, task, net, opt)
    except ValueError as e:
        if "parameter group" not in str(e):
            raise
        raise ValueError(f"{last} was fitted with another optimizer than this stretch's (Adam with --weight-decay 0, "
                         f"AdamW otherwise): resume with the run's own --weight-decay (its config.json) or start "
                         f"a new --run-dir") from None
    if ck is None:
        return None
    optimizers = [opt]
    if scan is not None and "scan_head" in ck:
        scan.load_state_dict(ck["scan_head"])
        optimizers.append(scan.opt)
    for group in (g for o in optimizers for g in o.param_groups):
        group["lr"] = lr
    rng.bit_generator.state = ck["rng"]
    torch.set_rng_state(ck["torch_rng"])
    return ck


# --- the loop ----------------------------------------------------------------------------------
def train(cfg: DaggerConfig) -> dict:
    from factorynav.baselines.lstm_ppo.train import _wandb, truncate_log
    from factorynav.tasks.episodes import DEFAULT_EPISODES_PATH, episodes_for

    run_dir = Path(cfg.run_dir)
    (run_dir / "data").mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    net = LocalRegionNet(cfg.net).eval()
    opt = optimizer(net, cfg)
    state = dict(round=0, env_steps=0, expert_steps=0, student_steps=0, best_validation=-1.0, best_validation_spl=-1.0,
                 rounds_since_best=0, wall_s=0.0, done=False)
    last = run_dir / "last.pt"
    scan = ScanAuxiliary(cfg.net.lstm_hidden, cfg.aux_scan_weight, cfg.lr) if cfg.aux_scan_weight > 0 else None
    ck = resume(last, cfg.task, net, opt, rng, cfg.lr, scan)
    if ck is None and (cfg.init_from or cfg.prior_pools):
        state.update(start_state(cfg, net))
    # the average starts from the student that acted last; a run that had one fits on from its own weights
    average = None
    if cfg.ema_decay > 0:
        average = WeightAverage(net, cfg.ema_decay, (ck or {}).get("averaged_updates", 0))
        if ck is not None and "fit_model" in ck:
            net.load_state_dict(ck["fit_model"])
    acting = net if average is None else average.net
    if ck is not None:
        state.update(ck["state"])
        print(f"resumed from {last}: round {state['round']}, {state['env_steps']} env steps", flush=True)
    truncate_log(run_dir / "log.jsonl", state["round"], key="round")
    n_val = min(cfg.validation_episodes, len(episodes_for(cfg.task, "validation")))
    rescore = ck is not None and state.get("validation_episodes", 50) != n_val and (run_dir / "best.pt").exists()
    if not rescore and (_stopped_by_rule(state, cfg) or state["round"] >= cfg.rounds):
        print(f"{run_dir} is finished: {_finished_because(state, cfg)}", flush=True)
        return state
    pool: list[dict] = []
    missing = []
    for k in range(state.get("first_round", 0), state["round"]):  # a warm start has no rounds of its own before it
        f = round_data(run_dir / "data", k)
        if f is None:
            missing.append(k)
        else:
            pool += _load_round(f)
    if missing:  # DAgger's guarantee is for the whole aggregate: say plainly that this fit sees less
        print(f"resuming without the data of {len(missing)} of {state['round']} rounds ({missing}; "
              f"not in {run_dir / 'data'}): the pool restarts from what is there, and every log row from "
              f"here on counts it in pool_steps", flush=True)
    borrowed = borrowed_rounds(cfg)
    for f in borrowed:
        pool += _load_round(f)
    if borrowed:
        print(f"pool: {len(borrowed)} rounds borrowed from {cfg.prior_pools}; {len(pool)} episodes in all", flush=True)
    episodes_path = _training_episodes(cfg, run_dir)
    n_train = len(episodes_for(cfg.task, "train", episodes_path or DEFAULT_EPISODES_PATH))
    (run_dir / "config.json").write_text(json.dumps(dataclasses.asdict(cfg), indent=1))
    weights = run_dir / "student.pt"
    wb = _wandb(cfg, run_dir, recipe="dagger")
    ctx = mp.get_context("forkserver")
    with ctx.Pool(cfg.workers, initializer=_worker_init, initargs=(dataclasses.asdict(cfg), episodes_path)) as workers, \
            open(run_dir / "log.jsonl", "a") as log:
        state["validation_episodes"] = n_val
        if rescore:  # a stretch with a different validation count compares rounds on that count only
            t0 = time.perf_counter()
            state["best_validation"], state["best_validation_spl"] = _rescore_best(run_dir, workers, cfg, n_val)
            state["wall_s"] += time.perf_counter() - t0
            print(f"best.pt re-scored on {n_val} validation episodes: {state['best_validation']:.2f}", flush=True)
            if _stopped_by_rule(state, cfg):
                print(f"{run_dir} is finished: {_finished_because(state, cfg)}", flush=True)
                return state
        if state.get("initial_check"):  # a warm start's student is the bar its own rounds must pass
            torch.save(acting.state_dict(), weights)
            state["best_validation"], state["best_validation_spl"] = _validation_check(workers, weights, state["round"], cfg, n_val)
            state["initial_check"] = False
            _save(run_dir / "best.pt", _payload(net, opt, cfg, state, rng, average, scan))
            print(f"initial student ({cfg.init_from}) on {n_val} validation episodes: {state['best_validation']:.2f}", flush=True)
        while state["round"] < cfg.rounds:
            t0 = time.perf_counter()
            r = state["round"]
            torch.save(acting.state_dict(), weights)
            beta = cfg.beta(r)
            n_mixed = cfg.expert_episodes if r == 0 else cfg.episodes_per_round
            n_check = 0 if r == 0 else cfg.check_episodes
            seeds = rng.integers(0, 2**31, size=n_mixed + n_check)
            indices = rng.integers(0, n_train, size=n_mixed + n_check)
            jobs = [dict(index=int(i), seed=int(s), beta=beta if j < n_mixed else 0.0, check=j >= n_mixed,
                         weights=str(weights), version=r, relabel=cfg.relabel_targets,
                         noise=cfg.action_noise if j < n_mixed else 0.0)
                    for j, (i, s) in enumerate(zip(indices, seeds))]
            # 1. collect
            episodes = workers.map(_collect_episode, jobs, chunksize=4)
            t_collect = time.perf_counter() - t0
            saved = run_dir / "data" / f"round_{r:02d}"
            _save_round(saved, episodes)
            pool += _load_round(saved)  # memory-mapped, like the rest
            before = disagreement(acting, [e["arrays"] for e in episodes], cfg)
            # 2. fit
            t1 = time.perf_counter()
            torch.set_num_threads(cfg.fit_threads)
            fit_cfg = fit_config(cfg, r)
            if cfg.shrink_perturb > 0 and r > 0:
                shrink_and_perturb(net, cfg.shrink_perturb)
            recycled = recycle_dormant(net, pool, cfg.recycle_dormant, rng) if cfg.recycle_dormant > 0 and r > 0 else 0
            loss = fit(net, opt, pool, fit_cfg, rng, average, scan)
            torch.set_num_threads(cfg.torch_threads)
            t_fit = time.perf_counter() - t1
            # 3. validate on the validation split (never the scored held-out split)
            t2 = time.perf_counter()
            torch.save(acting.state_dict(), weights)
            val, val_spl = _validation_check(workers, weights, r + 1, cfg, n_val)
            t_val = time.perf_counter() - t2
            checks = [e for e in episodes if e["check"]]
            steps = sum(e["steps"] for e in episodes)
            relabelled_steps = sum(c["length"] for e in episodes for c in e["relabels"])
            student = sum(e["student_steps"] for e in episodes)
            state.update(round=r + 1, env_steps=state["env_steps"] + steps,
                         expert_steps=state["expert_steps"] + steps + relabelled_steps,
                         student_steps=state["student_steps"] + student,
                         wall_s=state["wall_s"] + time.perf_counter() - t0)
            if _better(val, val_spl, state):
                state.update(best_validation=val, best_validation_spl=val_spl, rounds_since_best=0)
                _save(run_dir / "best.pt", _payload(net, opt, cfg, state, rng, average, scan))
            else:
                state["rounds_since_best"] += 1
            if cfg.keep_rounds > 0:
                keep_round(run_dir / "rounds", dict(model=acting.state_dict(), config=dataclasses.asdict(cfg),
                                                    update=r + 1, state=dict(state), recipe="dagger"),
                           val, val_spl, n_val, cfg.keep_rounds)
            row = dict(round=r + 1, beta=beta, episodes=len(episodes), env_steps=state["env_steps"],
                       expert_labels=state["expert_steps"], relabelled_steps=relabelled_steps, pool_steps=int(sum(len(e["label"]) for e in pool)),
                       disagreement_before_fit=before, loss=loss, validation_success=val, validation_spl=val_spl,
                       check_success=(float(np.mean([e["success"] for e in checks])) if checks else None),
                       check_collision=(float(np.mean([e["collision"] for e in checks])) if checks else None),
                       mixed_success=float(np.mean([e["success"] for e in episodes if not e["check"]])),
                       collect_s=round(t_collect, 1), fit_s=round(t_fit, 1), validate_s=round(t_val, 1),
                       env_steps_per_s=round(steps / t_collect, 1), wall_s=round(state["wall_s"], 1))
            if cfg.tight_weight > 0:
                row["tight_weight"] = fit_cfg.tight_weight
            if cfg.recycle_dormant > 0:
                row["recycled_units"] = recycled
            if cfg.speed_expectile != 0.5:
                row["speed_expectile"] = fit_cfg.speed_expectile
            if scan is not None and scan.losses:
                row["scan_loss"] = float(np.mean(scan.losses))
            stop = _stopped_by_rule(state, cfg, val)
            state["done"] = stop or state["round"] >= cfg.rounds
            _save(last, _payload(net, opt, cfg, state, rng, average, scan))
            log.write(json.dumps(row) + "\n")
            log.flush()
            if wb:
                wb.log({k: v for k, v in row.items() if v is not None}, step=state["env_steps"])
            print(json.dumps(row), flush=True)
            if stop:
                print(f"stopping after round {r + 1}: validation success {val:.2f}, best "
                      f"{state['best_validation']:.2f}", flush=True)
                break
    if wb:
        wb.finish()
    return state


def _rescore_best(run_dir: Path, workers, cfg: DaggerConfig, n_val: int) -> tuple[float, float]:
    """Validation success and SPL of `best.pt` on the first `n_val` validation episodes; the
    checkpoint's own record is updated, so a later ship reports the count it was chosen on."""
    from factorynav.baselines.lstm_ppo.train import load_checkpoint

    best = load_checkpoint(run_dir / "best.pt")
    weights = run_dir / "best_weights.pt"
    torch.save(best["model"], weights)
    val, spl = _validation_check(workers, weights, -1 - best["update"], cfg, n_val)
    best["state"].update(best_validation=val, best_validation_spl=spl, validation_episodes=n_val)
    _save(run_dir / "best.pt", best)
    weights.unlink()
    return val, spl


def ship(run_dir: str | Path, models_dir: Path | None = None, best_name: str = "best.pt") -> dict:
    """Copy a finished run's best model (weights, config, counters; no optimizer) to
    `models_dir/region<N>.pt` (a full-map run: `global.pt`, the equal-budget ablation), its log and a
    meta.json (command, steps, expert labels, wall time). `best_name`: another checkpoint of the run
    to ship instead of `best.pt` (`pool_selection`'s `pool_best.pt`)."""
    from factorynav.baselines.dagger.agent import DAGGER_MODELS_DIR
    from factorynav.baselines.lstm_ppo.train import load_checkpoint
    from factorynav.benchmark.results import code_revision
    from factorynav.tasks.registration import TASKS

    run_dir, models_dir = Path(run_dir), Path(models_dir or DAGGER_MODELS_DIR)
    best, last = load_checkpoint(run_dir / best_name), load_checkpoint(run_dir / "last.pt")
    cfg = config_from_dict(best["config"])
    if cfg.net.memory_beams and models_dir.resolve() == Path(DAGGER_MODELS_DIR).resolve():
        raise ValueError(f"{run_dir}'s student reads a memory scan (memory_beams {cfg.net.memory_beams}), so it is not "
                         f"the Fig. 1 network that {models_dir} (`lstm_dagger`) holds; pass another models_dir to keep "
                         "it as a record, and evaluate it with `lstm_dagger` checkpoint=PATH")
    if cfg.extra_targets and models_dir.resolve() == Path(DAGGER_MODELS_DIR).resolve():
        raise ValueError(f"{run_dir} was trained on {cfg.extra_targets} targets beyond the training split "
                         "(--extra-targets, a study): the benchmark's models train on the training targets only; "
                         "pass another models_dir to keep it as a record")
    region = TASKS[cfg.task].region
    name = "global" if region is None else f"region{region}"
    kinds = {bool(json.loads(p.read_text()).get("memory_beams")) for p in models_dir.glob("*/meta.json") if p.parent.name != name}
    if kinds - {bool(cfg.net.memory_beams)}:
        raise ValueError(f"{models_dir} holds models of the other kind of network (memory input or not) than "
                         f"{run_dir}'s (memory_beams {cfg.net.memory_beams}); one agent's folder holds one kind")
    models_dir.mkdir(parents=True, exist_ok=True)
    torch.save(dict(model=best["model"], config=best["config"], update=best["update"], state=best["state"],
                    recipe="dagger"), models_dir / f"{name}.pt")
    logs = models_dir / name
    logs.mkdir(exist_ok=True)
    (logs / "log.jsonl").write_text((run_dir / "log.jsonl").read_text())
    st = last["state"]
    # the last stretch's options: task, seed, run dir and whatever differs from the defaults
    defaults = dataclasses.asdict(DaggerConfig())
    options = " ".join(f"--{k.replace('_', '-')} {','.join(map(str, v)) if isinstance(v, (list, tuple)) else v}"
                       for k, v in last["config"].items()
                       if k != "net" and (k in ("task", "seed", "run_dir") or v != defaults.get(k)))
    options += "".join(f" --net-{k.replace('_', '-')} {v}" for k, v in last["config"].get("net", {}).items()
                       if k in SHAPE_LIMITS and v != defaults["net"][k])
    if "refit" in st:  # a fresh student fitted on a finished run's pool (refit.py)
        from factorynav.baselines.dagger.refit import RefitConfig

        command = RefitConfig(**st["refit"]).command()
    else:
        command = f"python -m factorynav.baselines.dagger.train {options}"
    # a run resumed in stretches with other options keeps every stretch's command, first first
    # (`commands`; before 2026-12-21 `stretches`, the name PPO's meta gives its list of code revisions)
    previous = json.loads((logs / "meta.json").read_text()) if (logs / "meta.json").is_file() else {}
    same_run = (previous.get("task"), previous.get("seed")) == (cfg.task, cfg.seed)
    earlier = previous.get("commands") or previous.get("stretches") or [previous.get("command")]
    commands = [c for c in earlier if isinstance(c, str)] if same_run else []
    commands += [] if command in commands else [command]
    meta = dict(recipe="dagger", task=cfg.task, seed=cfg.seed, command=command, commands=commands,
                code_revision=code_revision(), best_round=best["update"],
                validation_success_at_best=best["state"]["best_validation"],
                validation_episodes_at_best=best["state"].get("validation_episodes", 50),
                env_steps_at_best=best["state"]["env_steps"], env_steps_total=st["env_steps"],
                expert_labels_total=st["expert_steps"], student_steps_total=st["student_steps"],
                **({"memory_beams": cfg.net.memory_beams} if cfg.net.memory_beams else {}),
                rounds_total=st["round"], wall_s_total=round(st["wall_s"], 1))
    if "selected_on" in best["state"]:
        meta["selected_on"] = best["state"]["selected_on"]
    if cfg.init_from or cfg.prior_pools:  # a warm start's lineage (`warm_start.py`)
        meta["warm_start"] = dict(init_from=cfg.init_from, init_from_sha256=best["state"].get("init_from_sha256"),
                                  prior_pools=[p for p in cfg.prior_pools.split(",") if p])
    if "refit" in st:
        meta.update(refit_source=st["refit"]["source"], refit_chunk_at_best=best["state"]["chunk"])
    (logs / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    write_models_readme(models_dir)
    return meta


def write_models_readme(models_dir: Path) -> Path:
    """models/README.md from the shipped models' meta.json (no typed-in numbers)."""
    metas = {p.parent.name: json.loads(p.read_text()) for p in sorted(Path(models_dir).glob("*/meta.json"))}
    memory = any(m.get("memory_beams") for m in metas.values())  # ship() keeps one kind of network per folder
    rows = [f"| {name} | {m['task']} | {m['seed']} | {m['rounds_total']} | {m['env_steps_total']:,} | "
            f"{m['expert_labels_total']:,} | {m['wall_s_total'] / 60:.0f} min | {m['best_round']} | "
            f"{m['validation_success_at_best']:.0%} ({m.get('validation_episodes_at_best', 50)} ep.) | `{(m['code_revision'] or '?')[:12]}` |" for name, m in metas.items()]
    # a model chosen after training says on what, and by which rule (`selected_on`)
    selection = [f"{name} was chosen on {m['selected_on']['episodes']} episodes of the "
                 f"validation pool (`{m['selected_on']['episodes_file']}`, hash `{m['selected_on']['episodes_hash'][:12]}`): "
                 f"{m['selected_on']['success']:.1%} success, SPL {m['selected_on']['spl']:.3f}; the rule: "
                 f"{m['selected_on']['rule']}." for name, m in metas.items() if m.get("selected_on")]
    # a warm start names the bytes it started from: the path may hold another model by now
    selection += [f"{name} is a warm start (`warm_start.py`): from the student whose checkpoint hashes to "
                  f"`{(w['init_from_sha256'] or '?')[:12]}` (`{w['init_from']}` when it ran), its pool joined by the labelled rounds of "
                  f"{', '.join(f'`{p}`' for p in w['prior_pools']) or 'no other run'}; the env steps and expert labels count theirs."
                  for name, m in metas.items() if (w := m.get("warm_start"))]
    selection += [""] if selection else []
    text = "\n".join([
        "# Shipped DAgger models" + (" with a memory input" if memory else ""), "",
        "Generated by `python -m factorynav.baselines.dagger.train --ship-only --task T --run-dir R`; do not edit.",
        "Each `region<N>.pt` is the best validation checkpoint of its run (weights, config and counters, no",
        "optimizer) of " + ("the Fig. 1 network with a memory input (the LSTM also reads a scan of the depth points "
                            "seen, `--memory-beams`)" if memory else "the unchanged Fig. 1 network") + "; `region<N>/` holds the run's `log.jsonl` (one row per",
        "round) and `meta.json`. Validation success is the training-time check on the first N (50 or 100) episodes",
        "of the task's validation split (targets disjoint from the training and held-out ones); the",
        "leaderboard scores the held-out split. Every env step of a DAgger run is labelled by the expert,",
        "so env steps and expert labels are equal; student steps are those the student drove. A run",
        "resumed in stretches with other options lists one command per stretch, first first.", "",
        "| model | task | seed | rounds | env steps | expert labels | wall time | best round | "
        "validation success at best | code |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---|", *rows, "", *selection, "Commands:", "",
        *[f"    {c}" for m in metas.values() for c in m.get("commands", [m["command"]])], ""])
    path = Path(models_dir) / "README.md"
    path.write_text(text)
    return path


def _stop_reason(state: dict, cfg: DaggerConfig, last_validation: float | None = None) -> str | None:
    """Why the paper's rule on validation success ends the run (None: it goes on): stop at
    `stop_at`, or after `patience` rounds without a better check (never before `min_rounds`), or
    when an equal-budget run has spent its env steps. The reason names the option that would let it go on."""
    val = state["best_validation"] if last_validation is None else last_validation
    if cfg.total_env_steps is not None and state["env_steps"] >= cfg.total_env_steps:
        return f"its budget of {cfg.total_env_steps} env steps is spent (--total-env-steps)"
    if state["round"] < cfg.min_rounds:
        return None
    if val >= cfg.stop_at:
        which = "best " if last_validation is None else "last "
        return f"its {which}validation success {val:.2f} reached --stop-at {cfg.stop_at}"
    if state["rounds_since_best"] >= cfg.patience:
        return (f"{state['rounds_since_best']} rounds without a better validation check, the --patience of "
                f"{cfg.patience}; a larger --patience lets it go on")
    return None


def _stopped_by_rule(state: dict, cfg: DaggerConfig, last_validation: float | None = None) -> bool:
    return _stop_reason(state, cfg, last_validation) is not None


def _finished_because(state: dict, cfg: DaggerConfig) -> str:
    """Why a resumed run has nothing to do, and which option would let it go on."""
    return _stop_reason(state, cfg) or f"all {cfg.rounds} rounds are done; a larger --rounds lets it go on"


def config_from_dict(d: dict) -> DaggerConfig:
    names = {f.name for f in dataclasses.fields(DaggerConfig)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"unknown DAgger options {unknown}; accepted: {sorted(names)}")
    d = dict(d)
    if isinstance(d.get("net"), dict):
        d["net"] = NetConfig(**d["net"])
    if "betas" in d:
        d["betas"] = tuple(float(b) for b in d["betas"])
    return DaggerConfig(**d)


def main(argv=None) -> None:
    from factorynav.baselines.lstm_ppo.train import _flag, add_net_options, pop_net_options

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    for f in dataclasses.fields(DaggerConfig):
        if f.name == "net":
            continue
        default = f.default
        if f.name == "betas":
            p.add_argument("--betas", type=lambda s: tuple(float(v) for v in s.split(",")), default=default,
                           metavar="B1,B2,...")
            continue
        kind = int if f.name in ("max_episode_steps", "total_env_steps") else str if default is None else _flag if isinstance(default, bool) else type(default)
        p.add_argument("--" + f.name.replace("_", "-"), type=kind, default=default, metavar=kind.__name__.strip("_").upper())
    add_net_options(p, list(SHAPE_LIMITS))  # the student's widths and depth; Fig. 1's layers either way
    p.add_argument("--ship", action="store_true", help="after training, copy the best model into the shipped models")
    p.add_argument("--ship-only", action="store_true", help="ship --run-dir's best model without training")
    args = vars(p.parse_args(argv))
    ship_after, ship_only = args.pop("ship"), args.pop("ship_only")
    try:
        net = pop_net_options(args, list(SHAPE_LIMITS))  # first: **args must no longer hold them
        cfg = DaggerConfig(**args, net=net)
    except ValueError as e:
        p.error(str(e))
    if cfg.keep_rounds < 0:
        p.error(f"--keep-rounds must be >= 0 (0: keep no round's student; 3: the three best-checked, for "
                f"`pool_selection`), got {cfg.keep_rounds}")
    if not cfg.action_noise >= 0:
        p.error(f"--action-noise must be >= 0 (a standard deviation in normalised action units), got {cfg.action_noise}")
    if not 0 <= cfg.ema_decay < 1:
        p.error(f"--ema-decay must be in [0, 1) (0: no averaging; 0.999 averages over about 1,000 fitting steps), got {cfg.ema_decay}")
    if not 0 <= cfg.camera_jitter < 1:
        p.error(f"--camera-jitter must be in [0, 1) (0: off; 0.2 scales RGB by 0.8-1.2 and shifts by up to one depth pixel), got {cfg.camera_jitter}")
    if not 0 <= cfg.target_jitter <= MAX_TARGET_JITTER:
        p.error(f"--target-jitter must be in [0, {MAX_TARGET_JITTER}] metres (0: off; above that one training target's "
                f"noise would reach the next one's, the splits' {MAX_TARGET_JITTER} m spacing), got {cfg.target_jitter}")
    if not 0 < cfg.speed_expectile < 1:
        p.error(f"--speed-expectile must be in (0, 1) (0.5: the plain squared error; 0.3: a command faster than "
                f"its label weighs 1.4, a slower one 0.6), got {cfg.speed_expectile}")
    if cfg.speed_expectile_from_round < 0:
        p.error(f"--speed-expectile-from-round must be a round number >= 0 (0: the expectile from the first fit), "
                f"got {cfg.speed_expectile_from_round}")
    if not cfg.weight_decay >= 0:
        p.error(f"--weight-decay must be >= 0 (0: Adam as before; 0.1 shrinks the weight matrices by lr * 0.1 "
                f"each fitting step), got {cfg.weight_decay}")
    if not 0 <= cfg.recycle_dormant < 1:
        p.error(f"--recycle-dormant must be in [0, 1) (0: off; 0.025 re-initialises CNN units whose mean activation "
                f"is at most 2.5 % of their layer's mean), got {cfg.recycle_dormant}")
    if not 0 < cfg.expert_stop_heading_error <= math.pi:
        p.error(f"--expert-stop-heading-error must be in (0, pi] radians (the heading error at which the teacher's "
                f"speed reaches 0; 0.7 as before, 0.35: it turns on the spot beyond 20 degrees), got {cfg.expert_stop_heading_error}")
    if not 0 <= cfg.embed_dropout < 1:
        p.error(f"--embed-dropout must be in [0, 1) (0: off; 0.2 drops a fifth of the picture features in each "
                f"fitting step, never when the student drives), got {cfg.embed_dropout}")
    if not 0 <= cfg.shrink_perturb < 1:
        p.error(f"--shrink-perturb must be in [0, 1) (0: off; 0.2 moves the weights a fifth of the way to a fresh "
                f"initialisation before each round's fit), got {cfg.shrink_perturb}")
    if not cfg.aux_scan_weight >= 0:
        p.error(f"--aux-scan-weight must be >= 0 (0: no auxiliary loss; 1 weighs it as one action unit's squared error), got {cfg.aux_scan_weight}")
    if not cfg.tight_weight >= 0:
        p.error(f"--tight-weight must be >= 0 (0: every step weighs alike; 3: a step touching an obstacle weighs 4), got {cfg.tight_weight}")
    if cfg.tight_from_round < 0:
        p.error(f"--tight-from-round must be a round number >= 0 (0: the weighting from the first fit), got {cfg.tight_from_round}")
    if not cfg.tight_clearance > ROBOT_RADIUS:
        p.error(f"--tight-clearance must exceed the robot's radius, {ROBOT_RADIUS} m (metres from the robot's "
                f"centre to the nearest obstacle), got {cfg.tight_clearance}")
    if not cfg.aux_scan_range > 0:
        p.error(f"--aux-scan-range must be > 0 (metres), got {cfg.aux_scan_range}")
    if (ship_after or ship_only) and cfg.extra_targets:
        p.error("--ship copies into the benchmark's models, which train on the training targets only; "
                "a run with --extra-targets is a study and is kept as a record (`ship(run_dir, models_dir)`)")
    from factorynav.baselines.lstm_ppo import curriculum

    try:
        curriculum.check_extra_options(cfg.task, cfg.episodes_path, cfg.extra_targets, cfg.extra_starts,
                                       cfg.borrow_share)
        if cfg.borrow_share and not ship_only:  # how many episodes there are to borrow is known once they are drawn
            _training_episodes(cfg, Path(cfg.run_dir))
    except ValueError as e:
        p.error(str(e))
    if not ship_only and (cfg.init_from or cfg.prior_pools) and not (Path(cfg.run_dir) / "last.pt").exists():
        try:  # a new warm-started run: its checkpoint and borrowed runs are checked before any worker starts
            first = start_state(cfg, LocalRegionNet(cfg.net))["round"]
            borrowed_rounds(cfg)
        except ValueError as e:
            p.error(str(e))
        if cfg.rounds <= first:
            p.error(f"--rounds counts from the initial student's round ({first}): ask for more than that, "
                    f"e.g. --rounds {first + 10}")
    if not ship_only:
        train(cfg)
    if ship_after or ship_only:
        print(json.dumps(ship(cfg.run_dir), indent=1))


if __name__ == "__main__":
    main()
