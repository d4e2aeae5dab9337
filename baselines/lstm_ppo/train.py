"""Recurrent PPO for the local region model, top to bottom in the spirit of CleanRL.

    python -m factorynav.baselines.lstm_ppo.train --task FactoryNav-Region1-v0 --total-env-steps 450000

A region task trains on the region's channel curriculum (curriculum.py: training targets plus
channel sub-goals) unless `--episodes-path` names other episodes. One update is five steps, each a
function below: collect a rollout (`collect_rollout`), GAE, the PPO update (`ppo_update`), the
validation check, the checkpoint. Every `eval_every` updates the greedy policy is scored on the
task's validation episodes (targets disjoint from training and held-out ones) with the benchmark's
own `run_episode`; as in the paper, new-target success decides whether training goes on: it stops
when that success has not improved for `patience` checks (after at least `min_env_steps`) or when
the step budget runs out, and `best.pt` is the model with the best check (logged as
`validation_success`). The scored held-out split is never touched here.
Training-episode success of
the last 100 episodes is logged beside it. `last.pt` is written every `checkpoint_every` updates
(atomically): a run killed with SIGKILL resumes from it with network, optimizer, counters, history,
the numpy and torch RNG states and the episode sampler restored, and `log.jsonl` cut back to the
checkpoint's update (rows written after it are written again, once). Training episodes are chosen by
`EpisodeSampler`, a function of (seed, env, episode number), so a resumed run starts the same
episodes in the same order; the episodes in progress at the checkpoint start again from their
beginning. Physics and the restarted episodes make the weights differ slightly from an
uninterrupted run's; the counters, the log rows and the sequence of training episodes do not.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from collections import deque
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import numpy as np
import torch

from factorynav.baselines.lstm_ppo.agent import LSTMPPOAgent, task_region
from factorynav.baselines.lstm_ppo.model import SHAPE_LIMITS, LocalRegionNet, NetConfig, acting_step, preprocess
from factorynav.baselines.lstm_ppo.recurrent_batches import (chunk_starts, compute_gae, gather, gather_state,
                                                   minibatches)
from factorynav.baselines.lstm_ppo.shaping import PotentialShaping, check_clearance_terms
from factorynav.benchmark.evaluate import run_episode  # imported up front: a long run must not pick up edits


@dataclass
class TrainConfig:
    task: str = "FactoryNav-Region1-v0"
    seed: int = 0
    num_envs: int = 2
    num_steps: int = 256  # rollout length per env and update
    seq_len: int = 32
    num_minibatches: int = 4
    update_epochs: int = 4
    total_env_steps: int = 600_000
    lr: float = 3e-4
    anneal_lr: bool = False  # lr falls linearly to 0 at total_env_steps (CleanRL's default; off in the shipped runs)
    target_kl: float | None = None  # stop an update's epochs once an epoch's mean approx. KL exceeds it
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    ent_coef: float = 0.0
    bootstrap_truncation: bool = True  # a time-limit cut is not a terminal state: add gamma * V(s_T) (Pardo et al. 2018)
    # training reward only: eq. (2) plus gamma*Phi(s') - Phi(s), Phi = c_r (d_euclid - d_geodesic)
    # (shaping.py); the observation's R(t-1) and the logged returns stay eq. (2)
    geodesic_shaping: bool = False
    # plus -w * max(0, m - gap) in Phi: closeness to obstacles costs at once (shaping.py); 0 = off
    clearance_shaping: float = 0.0
    clearance_margin: float = 0.5  # m of free space between the body and an obstacle
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    reward_scale: float = 0.1
    eval_every: int = 60  # updates (~30 k env steps)
    eval_episodes: int = 20
    patience: int = 6  # evaluations without held-out improvement before stopping
    min_env_steps: int = 150_000  # no early stop before this (a model at 0 % has nothing to keep)
    checkpoint_every: int = 5
    torch_threads: int = 1
    max_episode_steps: int | None = None
    episodes_path: str | None = None  # default: the region's channel curriculum (curriculum.py), held-out unchanged
    channel_curriculum: bool = True
    channel_share: float = 0.25  # of sampled training episodes that are channel jobs (curriculum.py)
    extra_starts: int = 0  # start poses beyond the region's 10, to the same training targets (curriculum.py)
    init_from: str | None = None  # start from another run's weights (e.g. region 1's best.pt); not its optimizer
    # Fine-tuning an imitation-learned model (init_from a DAgger model): its critic and log-std were
    # never trained, so first fit the value head alone on frozen features, and set the std explicitly.
    critic_warmup_updates: int = 0  # updates that train only the value head; the policy does not move
    fine_tune_log_std: float | None = None  # after init_from, the policy's log-std (None: keep the loaded one)
    run_dir: str = "runs/lstm_ppo"
    wandb_mode: str = "offline"
    net: NetConfig = field(default_factory=NetConfig)

    def __post_init__(self):
        if self.target_kl is not None and not self.target_kl > 0:
            raise ValueError(f"target_kl {self.target_kl}: a positive approx. KL (e.g. 0.02), or None for no limit")
        if self.anneal_lr and not self.total_env_steps > 0:
            raise ValueError(f"anneal_lr needs a positive total_env_steps, got {self.total_env_steps}")
        check_clearance_terms(self.clearance_shaping, self.clearance_margin)


def _save(path: Path, payload: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)  # a kill mid-save leaves the previous checkpoint intact


def load_checkpoint(path: str | Path) -> dict:
    from factorynav.baselines.safe_load import load_data

    path = Path(path)
    ck = load_data(path, "FactoryNav LSTM-PPO checkpoint")  # a checkpoint is data, never code
    missing = {"model", "config", "update"} - set(ck) if isinstance(ck, dict) else {"model"}
    if missing:
        raise ValueError(f"{path} is not a FactoryNav LSTM-PPO checkpoint (missing {sorted(missing)})")
    if not isinstance(ck["config"], dict):
        raise ValueError(f"{path} is not a FactoryNav LSTM-PPO checkpoint (its config is not a dict)")
    return ck


class EpisodeSampler:
    """Which training episode each env starts next: episode k of env n is a pure function of
    (seed, n, k), uniform over the episodes file, so the sequence survives a resume exactly."""

    def __init__(self, seed: int, num_episodes: int, num_envs: int, counts: list[int] | None = None):
        self.seed, self.num_episodes = int(seed), int(num_episodes)
        self.counts = list(counts) if counts is not None else [0] * num_envs
        if len(self.counts) != num_envs:
            raise ValueError(f"sampler state for {len(self.counts)} envs, this run has {num_envs}")

    def episode(self, env: int, k: int) -> int:
        return int(np.random.default_rng([self.seed, 7211, env, k]).integers(self.num_episodes))

    def next(self, env: int) -> tuple[int, int]:
        """(k, episode index) of env `env`'s next episode."""
        k = self.counts[env]
        self.counts[env] += 1
        return k, self.episode(env, k)


def _rng_state(rng: np.random.Generator) -> dict:
    """The numpy and torch RNG states as plain data and a tensor (loadable with weights_only=True)."""
    return dict(numpy=rng.bit_generator.state, torch=torch.get_rng_state())


def network_mismatch(ck: dict, net) -> str | None:
    """How a checkpoint's network shape differs from `net`'s (None when it fits), said as
    "holds a network of ...; this run asks for ..." for the caller's own advice to follow."""
    saved = dict(dataclasses.asdict(NetConfig()), **ck["config"].get("net", {}))
    shape = [*SHAPE_LIMITS, "memory_beams"]
    if all(saved[k] == getattr(net.cfg, k) for k in shape):
        return None
    return (f"holds a network of {', '.join(f'{k} {saved[k]}' for k in shape)}; this run asks for "
            f"{', '.join(f'{k} {getattr(net.cfg, k)}' for k in shape)}")


def resume_checkpoint(last: Path, task: str, net, opt) -> dict | None:
    """A run's `last.pt` loaded into `net` and `opt` (None when the run is new); refused when it
    belongs to another task. Shared by the PPO and DAgger trainers."""
    if not last.exists():
        return None
    ck = load_checkpoint(last)
    if ck["config"]["task"] != task:
        raise ValueError(f"{last} belongs to a run on {ck['config']['task']}, not {task}")
    mismatch = network_mismatch(ck, net)
    if mismatch:
        raise ValueError(f"{last} {mismatch}: resume with the run's own network options (its config.json) or start "
                         f"a new --run-dir")
    net.load_state_dict(ck["model"])
    opt.load_state_dict(ck["optimizer"])
    return ck


def _restore_rng(state: dict) -> np.random.Generator:
    rng = np.random.default_rng()
    rng.bit_generator.state = state["numpy"]
    torch.set_rng_state(state["torch"])
    return rng


# What runs checkpointed before the check's keys were named for its split call them. Those runs
# are on episodes v2 and checked validation episodes; the world-v1 runs, whose shipped records keep
# `heldout_success` (they did check held-out episodes), left no run folders to resume or export.
OLD_CHECK_KEYS = {"best_heldout": "best_validation", "heldout_success": "validation_success"}


def renamed(row: dict, rename: dict) -> dict:
    return {rename.get(k, k): v for k, v in row.items()}


def checkpoint_state(ck: dict) -> dict:
    """A PPO checkpoint's counters under today's key names (OLD_CHECK_KEYS)."""
    state = renamed(ck["state"], OLD_CHECK_KEYS)
    state["evals"] = [renamed(e, OLD_CHECK_KEYS) for e in state.get("evals", [])]
    return state


def truncate_log(log: Path, update: int, key: str = "update", rename: dict | None = None) -> int:
    """Keep the log rows whose `key` (update, or a DAgger round) is 1..`update` (a resumed run
    writes the later ones again), with keys renamed by `rename`, so that a resumed log uses one
    set of names; returns how many rows were dropped. A torn last line goes too."""
    if not log.exists():
        return 0
    kept, dropped, rewritten = [], 0, False
    for line in log.read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            dropped += 1
            continue
        if row.get(key, 0) > update:
            dropped += 1
        elif rename and rename.keys() & row.keys():
            kept.append(json.dumps(renamed(row, rename)))
            rewritten = True
        else:
            kept.append(line)
    if dropped or rewritten:
        tmp = log.with_suffix(".tmp")
        tmp.write_text("".join(x + "\n" for x in kept))
        os.replace(tmp, log)
    return dropped


def validation_success(net: LocalRegionNet, env, episodes: int, seed: int) -> float:
    """Greedy success rate on the first `episodes` validation episodes (the benchmark's run_episode)."""
    agent = LSTMPPOAgent.from_network(net)
    return float(np.mean([run_episode(env, agent, i, seed)["success"] for i in range(episodes)]))


@dataclass
class Rollout:
    """One rollout, time-major (T, N, ...): what the update needs.

    The `valid` / `start` contract (gymnasium's NEXT_STEP autoreset): the step after an env's
    episode ends only resets it (its action is ignored, its reward is 0): `valid` is False there,
    and the step is masked out of every loss and counter. The step after that acts on the new
    episode's first observation: `start` is True there and the LSTM state is zeroed before it."""

    obs: dict
    start: torch.Tensor
    h: torch.Tensor  # the LSTM state each step was acted from (after any zeroing)
    c: torch.Tensor
    action: torch.Tensor
    logprob: torch.Tensor
    value: torch.Tensor
    reward: torch.Tensor
    done: torch.Tensor
    valid: torch.Tensor
    last_value: torch.Tensor  # V of the observation after the last step (0 where it starts an episode)
    env_time_s: float


@dataclass
class EnvsInProgress:
    """What the envs carry from one rollout into the next."""

    obs: dict
    lstm: tuple
    start_next: torch.Tensor
    prev_done: np.ndarray
    truncated: torch.Tensor | None
    ep_return: np.ndarray
    current: list  # each env's training episode in progress and its number k in the sampler
    episode_k: list
    recent: deque  # success of the last 100 training episodes


def act(net, x: dict, lstm):
    """One acting step for N envs from preprocessed inputs: (policy, value, a draw, LSTM state); the
    draw is what the log-prob is of, `policy.to_action(draw)` what the env gets."""
    n = x["vec"].shape[0]
    with acting_step():
        feat, lstm = net.unroll({k: v[None] for k, v in x.items()}, torch.zeros(1, n, dtype=torch.bool), lstm)
        dist, value = net.heads(feat[0])
        return dist, value, dist.sample(), lstm


def collect_rollout(net, envs, run: EnvsInProgress, sampler: "EpisodeSampler", state: dict,
                    cfg: "TrainConfig") -> Rollout:
    """Act for T steps in N envs; finished episodes are logged in `state` and the next training
    episodes chosen by the sampler."""
    N, T = cfg.num_envs, cfg.num_steps
    buf = {k: [] for k in ("obs", "start", "h", "c", "action", "logprob", "value", "reward", "done", "valid")}
    t_env = 0.0
    for _t in range(T):
        x = preprocess(run.obs)
        starts = run.start_next
        keep = (~starts).float().view(1, -1, 1)
        lstm = (run.lstm[0] * keep, run.lstm[1] * keep)
        buf["h"].append(lstm[0])
        buf["c"].append(lstm[1])
        dist, value, action, run.lstm = act(net, x, lstm)
        if cfg.bootstrap_truncation and buf["reward"]:
            # this step's input is the last observation of an env cut at the time limit one step
            # ago (its reset comes now), with that episode's LSTM state: value = V(s_T)
            buf["reward"][-1] = truncation_bootstrap(buf["reward"][-1], value, run.truncated, cfg.gamma)
        t0 = time.perf_counter()
        run.obs, reward, term, trunc, info = envs.step(dist.to_action(action).numpy())
        t_env += time.perf_counter() - t0
        done = np.logical_or(term, trunc)
        valid = ~run.prev_done
        for k, v in (("obs", x), ("start", starts), ("action", action),
                     ("logprob", dist.log_prob(action).sum(-1)), ("value", value),
                     ("reward", torch.as_tensor(reward * cfg.reward_scale * valid, dtype=torch.float32)),
                     ("done", torch.as_tensor(done)), ("valid", torch.as_tensor(valid))):
            buf[k].append(v)
        run.ep_return += info.get("eq2_reward", reward) * valid  # the environment's return, not the shaped one
        for n in np.nonzero(done & valid)[0]:
            run.recent.append(bool(info["success"][n]))
            state["history"].append(dict(step=state["global_step"], success=bool(info["success"][n]),
                                         ret=float(run.ep_return[n]), env=int(n), k=run.episode_k[n],
                                         episode=int(info["episode_index"][n])))
            run.ep_return[n] = 0.0
            run.episode_k[n], run.current[n] = sampler.next(int(n))
            envs.set_autoreset_options(int(n), {"episode_index": run.current[n]})
        run.start_next = torch.as_tensor(run.prev_done)  # the reset step just returned a first observation
        run.prev_done = done & valid
        run.truncated = torch.as_tensor(trunc & ~term & valid)
        state["global_step"] += int(valid.sum())
    with acting_step():  # V of the observation after the rollout, for GAE (and a cut at its end)
        x = preprocess(run.obs)
        keep = (~run.start_next).float().view(1, -1, 1)
        feat, _ = net.unroll({k: v[None] for k, v in x.items()}, torch.zeros(1, N, dtype=torch.bool),
                             (run.lstm[0] * keep, run.lstm[1] * keep))
        _, last_value = net.heads(feat[0])
    if cfg.bootstrap_truncation:
        buf["reward"][-1] = truncation_bootstrap(buf["reward"][-1], last_value, run.truncated, cfg.gamma)
    stack = {k: torch.stack(buf[k]) for k in buf if k != "obs"}
    return Rollout(obs={k: torch.stack([o[k] for o in buf["obs"]]) for k in buf["obs"][0]},
                   last_value=last_value * (~run.start_next).float(), env_time_s=t_env,
                   **{k: (v.float() if k == "valid" else v) for k, v in stack.items()})


def ppo_update(net, opt, ro: Rollout, adv: torch.Tensor, ret: torch.Tensor, chunks, rng: np.random.Generator,
               cfg: "TrainConfig", update_index: int = 10**9) -> np.ndarray:
    """Up to `update_epochs` passes over sequence-chunk minibatches (fewer when an epoch's mean
    approx. KL passes `cfg.target_kl`); returns the mean policy loss, value loss, entropy, approx.
    KL and clip fraction over the valid steps, and the number of epochs run. Update `update_index`
    (0-based) below `cfg.critic_warmup_updates` trains the value head only."""
    stats, L = [], cfg.seq_len
    critic_only = update_index < cfg.critic_warmup_updates
    epochs = 0
    for _epoch in range(cfg.update_epochs):
        epochs += 1
        epoch_start = len(stats)
        for mb in minibatches(chunks, cfg.num_minibatches, rng):
            feat, _ = net.unroll({k: gather(v, mb, L) for k, v in ro.obs.items()}, gather(ro.start, mb, L),
                                 gather_state(ro.h, ro.c, mb))
            dist, value = net.heads(feat)
            if critic_only:  # the value head on detached features: no gradient reaches the policy
                value = net.value(feat.detach()).squeeze(-1)
            logp = dist.log_prob(gather(ro.action, mb, L)).sum(-1)
            m = gather(ro.valid, mb, L)
            a = gather(adv, mb, L)
            a_valid = a[m > 0]
            if a_valid.numel() > 1:  # normalise over the real (non-reset) steps only
                a = (a - a_valid.mean()) / (a_valid.std() + 1e-8)
            ratio = (logp - gather(ro.logprob, mb, L)).exp()
            pg = torch.max(-a * ratio, -a * ratio.clamp(1 - cfg.clip_coef, 1 + cfg.clip_coef))
            v_loss = 0.5 * (value - gather(ret, mb, L)) ** 2
            ent = dist.entropy().sum(-1)
            denom = m.sum().clamp(min=1)
            per_step = cfg.vf_coef * v_loss if critic_only else pg + cfg.vf_coef * v_loss - cfg.ent_coef * ent
            loss = (per_step * m).sum() / denom
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg.max_grad_norm)
            opt.step()
            with torch.no_grad():
                log_ratio = logp - gather(ro.logprob, mb, L)
                approx_kl = ((log_ratio.exp() - 1) - log_ratio)  # Schulman's low-variance estimator
                clipped = ((ratio - 1).abs() > cfg.clip_coef).float()
                stats.append([float((pg * m).sum() / denom), float((v_loss * m).sum() / denom),
                              float((ent * m).sum() / denom), float((approx_kl * m).sum() / denom),
                              float((clipped * m).sum() / denom)])
        if cfg.target_kl is not None and np.mean([row[3] for row in stats[epoch_start:]]) > cfg.target_kl:
            break
    return np.append(np.mean(stats, 0), epochs)


def scheduled_lr(cfg: "TrainConfig", global_step: int) -> float:
    """The learning rate of the update that starts at `global_step`: constant, or with `anneal_lr`
    falling linearly from `lr` to 0 at `total_env_steps` (a function of the counters alone, so a
    resumed run continues the same schedule)."""
    if not cfg.anneal_lr:
        return cfg.lr
    return cfg.lr * max(0.0, 1.0 - global_step / cfg.total_env_steps)


def _start_or_resume(cfg: "TrainConfig", run_dir: Path, net, opt):
    """Counters, RNG and sampler state: from `last.pt` if the run was interrupted, else fresh
    (optionally with the weights of `init_from`)."""
    rng = np.random.default_rng(cfg.seed)
    state = dict(update=0, global_step=0, best_validation=-1.0, evals_since_best=0, history=[], evals=[], wall_s=0.0)
    last = run_dir / "last.pt"
    resumed_rng, sampler_state = None, None
    ck = resume_checkpoint(last, cfg.task, net, opt)
    if ck is not None:
        state.update(checkpoint_state(ck))
        resumed_rng, sampler_state = ck.get("rng"), ck.get("sampler")
        if resumed_rng is None:  # a checkpoint from before RNG states were saved
            rng = np.random.default_rng([cfg.seed, state["update"]])
        dropped = truncate_log(run_dir / "log.jsonl", state["update"], rename=OLD_CHECK_KEYS)
        print(f"resumed from {last}: update {state['update']}, {state['global_step']} env steps"
              + (f"; {dropped} log rows after it dropped" if dropped else ""), flush=True)
    elif cfg.init_from:
        init = load_checkpoint(cfg.init_from)
        # the action distribution may change: both have the same weights and the same greedy action;
        # so may the std's units when the log-std is set anew, since its learnt value is then dropped
        free = dict(action_dist=cfg.net.action_dist)
        if cfg.fine_tune_log_std is not None:
            free["std_units"] = cfg.net.std_units
        if dict(dataclasses.asdict(NetConfig(**init["config"]["net"])), **free) != dataclasses.asdict(cfg.net):
            raise ValueError(f"--init-from {cfg.init_from} has network {init['config']['net']}, "
                             f"this run {dataclasses.asdict(cfg.net)}")
        net.load_state_dict(init["model"])
        if cfg.fine_tune_log_std is not None:
            with torch.no_grad():
                net.log_std.fill_(cfg.fine_tune_log_std)
        steps = init.get("state", {}).get("global_step", init.get("state", {}).get("env_steps", "?"))  # PPO / DAgger
        print(f"initialised from {cfg.init_from} ({init['config']['task']}, {steps} env steps)", flush=True)
    return state, rng, resumed_rng, sampler_state


def _record_stretch(state: dict, config_json: Path, revision: str) -> None:
    """Note where this stretch of the run starts and which code runs it: a run resumed across
    sessions may be trained by more than one revision, and config.json keeps only the latest."""
    stretches = state.setdefault("stretches", [])
    if not stretches and state["update"] > 0:  # resumed from a checkpoint made before stretches were kept
        earlier = json.loads(config_json.read_text()).get("code_revision") if config_json.is_file() else None
        stretches.append(dict(code_revision=earlier or "unknown", update=0, env_steps=0))
    stretches.append(dict(code_revision=revision, update=state["update"], env_steps=state["global_step"]))


def train(cfg: TrainConfig) -> dict:
    from factorynav.benchmark.results import code_revision
    from factorynav.tasks import episodes as episode_data
    from factorynav.tasks import make_env, make_vec_env

    if cfg.net.memory_beams:
        raise ValueError(f"memory_beams {cfg.net.memory_beams}: PPO's vector envs carry no memory scan; "
                         "PPO trains Fig. 1 networks (memory_beams 0), DAgger (--memory-beams) the others")
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    # One thread: with more, any other busy process (a worker env, a second training run) makes
    # the update's OpenMP threads wait on each other (measured: 0.4 s -> 44 s per update).
    torch.set_num_threads(cfg.torch_threads)
    torch.manual_seed(cfg.seed)
    net = LocalRegionNet(cfg.net)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)
    state, rng, resumed_rng, sampler_state = _start_or_resume(cfg, run_dir, net, opt)
    revision = code_revision()  # one revision for the stretch and config.json (each call runs git twice)
    _record_stretch(state, run_dir / "config.json", revision)
    (run_dir / "config.json").write_text(json.dumps(dict(dataclasses.asdict(cfg), code_revision=revision), indent=1))

    env_kw = dict(max_episode_steps=cfg.max_episode_steps, episodes_path=_training_episodes(cfg, run_dir))
    shaping = (partial(PotentialShaping, gamma=cfg.gamma, geodesic=cfg.geodesic_shaping, clearance_shaping=cfg.clearance_shaping,
                       clearance_margin=cfg.clearance_margin) if cfg.geodesic_shaping or cfg.clearance_shaping else None)
    envs = make_vec_env(cfg.task, cfg.num_envs, split="train", env_wrapper=shaping, **env_kw)
    eval_env = make_env(cfg.task, split="validation", **env_kw)
    n_train = len(episode_data.episodes_for(cfg.task, "train", env_kw["episodes_path"] or episode_data.DEFAULT_EPISODES_PATH))
    if sampler_state is not None:
        sampler = EpisodeSampler(cfg.seed, n_train, cfg.num_envs, sampler_state["counts"])
        current = list(sampler_state["current"])  # in progress at the checkpoint: started again
        episode_k = list(sampler_state["current_k"])
    else:
        sampler = EpisodeSampler(cfg.seed, n_train, cfg.num_envs)
        episode_k, current = map(list, zip(*(sampler.next(n) for n in range(cfg.num_envs))))
    wb = _wandb(cfg, run_dir)
    N = cfg.num_envs
    chunks = chunk_starts(cfg.num_steps, N, cfg.seq_len)
    log_file = open(run_dir / "log.jsonl", "a")
    last = run_dir / "last.pt"
    try:
        obs, _ = envs.reset(seed=cfg.seed + 1000 * state["update"], options=[{"episode_index": i} for i in current])
        if resumed_rng is not None:  # restored here, after the envs are built, where it was saved
            rng = _restore_rng(resumed_rng)
        run = EnvsInProgress(obs=obs, lstm=net.initial_state(N), start_next=torch.ones(N, dtype=torch.bool),
                             prev_done=np.zeros(N, bool), truncated=None, ep_return=np.zeros(N), current=current,
                             episode_k=episode_k,
                             recent=deque((h["success"] for h in state["history"][-100:]), maxlen=100))
        sampler_now = lambda: dict(counts=list(sampler.counts), current=list(run.current),  # noqa: E731
                                   current_k=list(run.episode_k))
        while state["global_step"] < cfg.total_env_steps:
            # 1. collect a rollout with the current policy
            t_update = time.perf_counter()
            ro = collect_rollout(net, envs, run, sampler, state, cfg)
            # 2. advantages (GAE) and returns
            adv, ret = compute_gae(ro.reward, ro.value, ro.done, ro.last_value, cfg.gamma, cfg.gae_lambda)
            # 3. the PPO update
            t_learn = time.perf_counter()
            lr_now = scheduled_lr(cfg, state["global_step"])
            for group in opt.param_groups:
                group["lr"] = lr_now
            pg_l, v_l, ent_v, kl_v, clip_v, epochs = ppo_update(net, opt, ro, adv, ret, chunks, rng, cfg, state["update"])
            state["update"] += 1
            dt = time.perf_counter() - t_update
            state["wall_s"] += dt
            last100 = state["history"][-100:]
            row = dict(update=state["update"], env_steps=state["global_step"], train_success_last100=
                       (float(np.mean(run.recent)) if run.recent else None),
                       episode_return_last100=(float(np.mean([h["ret"] for h in last100])) if last100 else None),
                       policy_loss=pg_l, value_loss=v_l, entropy=ent_v, approx_kl=kl_v, clip_fraction=clip_v,
                       lr=lr_now, epochs=int(epochs),
                       env_steps_per_s=float(ro.valid.sum()) / dt,  # real steps, as global_step counts them
                       env_time_s=ro.env_time_s, update_time_s=time.perf_counter() - t_learn, wall_s=state["wall_s"])
            # 4. the validation check: it decides best.pt and whether training goes on
            if state["update"] % cfg.eval_every == 0:
                t_eval = time.perf_counter()
                sr = validation_success(net, eval_env, cfg.eval_episodes, cfg.seed)
                row["validation_success"], row["eval_time_s"] = sr, time.perf_counter() - t_eval
                state["wall_s"] += row["eval_time_s"]  # wall time counts the checks too
                row["wall_s"] = state["wall_s"]
                state["evals"].append(dict(update=state["update"], env_steps=state["global_step"], validation_success=sr))
                if sr > state["best_validation"]:
                    state["best_validation"], state["evals_since_best"] = sr, 0
                    _save(run_dir / "best.pt", _payload(net, opt, cfg, state))
                else:
                    state["evals_since_best"] += 1
            log_file.write(json.dumps(row) + "\n")
            log_file.flush()
            if wb:
                wb.log({k: v for k, v in row.items() if v is not None}, step=state["global_step"])
            print(json.dumps({k: (float(f"{v:.4g}") if isinstance(v, float) else v) for k, v in row.items()}), flush=True)
            # 5. the checkpoint a killed run resumes from
            if state["update"] % cfg.checkpoint_every == 0:
                _save(last, _payload(net, opt, cfg, state, rng, sampler_now()))
            if state["evals_since_best"] >= cfg.patience and state["global_step"] >= cfg.min_env_steps:
                print(f"validation success has not improved for {cfg.patience} checks: stopping", flush=True)
                break
        _save(last, _payload(net, opt, cfg, state, rng, sampler_now()))
    finally:
        log_file.close()
        envs.close()
        eval_env.close()
        if wb:
            wb.finish()
    return state


def truncation_bootstrap(reward: torch.Tensor, next_value: torch.Tensor, truncated: torch.Tensor,
                         gamma: float) -> torch.Tensor:
    """The rewards of a step with gamma * V(s_T) added where the episode was cut by the time limit
    (not terminated): GAE then treats the cut as an end without pretending the future is worth 0."""
    return reward + gamma * next_value * truncated.float()


def _training_episodes(cfg: TrainConfig, run_dir: Path) -> str | None:
    if cfg.episodes_path or not cfg.channel_curriculum:
        return cfg.episodes_path
    region = task_region(cfg.task)
    if region is None:
        return None  # the full map: its own training episodes already cross the channels
    from factorynav.baselines.lstm_ppo import curriculum

    path = run_dir / curriculum.curriculum_file_name(extra_starts=cfg.extra_starts)
    if not path.exists():
        curriculum.write(curriculum.region_curriculum(region, channel_share=cfg.channel_share,
                                                      extra_starts=cfg.extra_starts), path)
    return str(path)


def _payload(net, opt, cfg, state, rng=None, sampler=None) -> dict:
    """Tensors and plain data only: checkpoints load with weights_only=True."""
    out = dict(model=net.state_dict(), optimizer=opt.state_dict(), config=dataclasses.asdict(cfg),
               update=state["update"], state=dict(state))
    if rng is not None:
        out["rng"] = _rng_state(rng)
    if sampler is not None:
        out["sampler"] = sampler
    return out


def _wandb(cfg, run_dir: Path, recipe: str = "lstm_ppo"):
    """The training run's wandb run (offline by default), or None with wandb_mode "disabled";
    shared by the PPO and DAgger trainers."""
    if cfg.wandb_mode == "disabled":
        return None
    os.environ.setdefault("WANDB_SILENT", "true")
    import wandb

    return wandb.init(project="factorynav", mode=cfg.wandb_mode, dir=str(run_dir), job_type="train",
                      name=f"{recipe}-{cfg.task}-seed{cfg.seed}", config=dataclasses.asdict(cfg),
                      reinit="create_new")


def config_from_dict(d: dict) -> TrainConfig:
    """A TrainConfig from its asdict() form (config.json, checkpoints, Ray jobs); unknown keys are errors."""
    names = {f.name for f in dataclasses.fields(TrainConfig)}
    unknown = sorted(set(d) - names - {"code_revision"})
    if unknown:
        raise ValueError(f"unknown training options {unknown}; accepted: {sorted(names)}")
    d = {k: v for k, v in d.items() if k in names}
    if isinstance(d.get("net"), dict):
        d["net"] = NetConfig(**d["net"])
    return TrainConfig(**d)


def _flag(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def add_net_options(p: argparse.ArgumentParser, names: list[str]) -> None:
    """The network's fields `names` as --net-<name> options (the PPO and DAgger trainers)."""
    defaults = NetConfig()
    for name in names:
        default = getattr(defaults, name)
        p.add_argument("--net-" + name.replace("_", "-"), dest="net_" + name, type=type(default), default=default,
                       metavar=type(default).__name__.upper())


def pop_net_options(args: dict, names: list[str]) -> NetConfig:
    """Takes `add_net_options`' values out of the parsed `args`; a bad value is NetConfig's ValueError."""
    return NetConfig(**{name: args.pop("net_" + name) for name in names})


def parse_config(argv=None) -> TrainConfig:
    """The command line (every TrainConfig field as --name, the network's as --net-name) -> TrainConfig."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    hints = {"max_episode_steps": int, "fine_tune_log_std": float, "target_kl": float}
    for f in dataclasses.fields(TrainConfig):
        if f.name == "net":
            continue
        default = f.default
        kind = hints.get(f.name) or (str if default is None else _flag if isinstance(default, bool) else type(default))
        p.add_argument("--" + f.name.replace("_", "-"), type=kind, default=default, metavar=kind.__name__.strip("_").upper())
    # not the memory input: the vector envs carry no memory scan
    net_names = [f.name for f in dataclasses.fields(NetConfig) if not f.name.startswith("memory_")]
    add_net_options(p, net_names)
    args = vars(p.parse_args(argv))
    try:
        net = pop_net_options(args, net_names)  # first: **args must no longer hold them
        cfg = TrainConfig(**args, net=net)
        if cfg.extra_starts and not cfg.channel_curriculum:
            raise ValueError(f"--extra-starts {cfg.extra_starts} adds to the channel curriculum; "
                             "it takes --channel-curriculum true")
        from factorynav.baselines.lstm_ppo import curriculum

        curriculum.check_extra_options(cfg.task, cfg.episodes_path, extra_starts=cfg.extra_starts)
        return cfg
    except ValueError as e:
        p.error(str(e))


def main(argv=None) -> None:
    train(parse_config(argv))


if __name__ == "__main__":
    main()
