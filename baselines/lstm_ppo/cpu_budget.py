"""CPU time per env step of each part of a PPO run, and the throughput ceiling it implies.

    python -m factorynav.baselines.lstm_ppo.cpu_budget [--task FactoryNav-Region1-v0] [--cores 2]

Wall-clock steps/s swing by +-15 % on a shared 2-core machine; CPU time per step does not depend
on what else runs, so it says what any schedule of the same work can reach: with every core busy
and nothing lost to waiting, `cores / (CPU seconds per env step)`. Measured in one process on one
thread (as `train.py` runs): the env's `step` (random velocity commands, resets timed apart and
reported per reset), the per-step acting of `collect_rollout` at `num_envs` envs, and `ppo_update`
on a rollout of `num_steps x num_envs` steps with `TrainConfig`'s epochs and minibatches.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from factorynav.baselines.lstm_ppo.model import LocalRegionNet, preprocess
from factorynav.baselines.lstm_ppo.recurrent_batches import chunk_starts, compute_gae
from factorynav.baselines.lstm_ppo.train import Rollout, TrainConfig, act, ppo_update


def env_step_cpu_ms(task: str, steps: int, seed: int = 0) -> tuple[float, float, int]:
    """(CPU ms per step, CPU ms per reset, resets) for random velocity commands on the train split."""
    from factorynav.tasks import make_env
    from factorynav.tasks.episodes import episodes_for

    env, episodes = make_env(task, split="train"), len(episodes_for(task, "train"))
    rng = np.random.default_rng(seed)
    low, high = env.action_space.low, env.action_space.high
    env.reset(seed=seed, options={"episode_index": 0})
    for _ in range(20):  # the first frames compile shaders
        env.step(rng.uniform(low, high).astype(np.float32))
    step_s = reset_s = 0.0
    resets = 0
    for i in range(steps):
        t = time.process_time()
        _obs, _r, term, trunc, _ = env.step(rng.uniform(low, high).astype(np.float32))
        step_s += time.process_time() - t
        if term or trunc:
            t = time.process_time()
            env.reset(options={"episode_index": i % episodes})
            reset_s += time.process_time() - t
            resets += 1
    env.close()
    return step_s / steps * 1e3, (reset_s / resets * 1e3 if resets else 0.0), resets


def _fake_observation(n: int) -> dict:
    rng = np.random.default_rng(0)
    return {"rgb": rng.integers(0, 255, (n, 48, 64, 3), dtype=np.uint8),
            "depth": rng.uniform(0, 5, (n, 24, 32, 1)).astype(np.float32),
            "target": rng.uniform(0, 3, (n, 2)).astype(np.float32),
            "prev_velocity": rng.uniform(0, 1, (n, 2)).astype(np.float32),
            "prev_reward": rng.uniform(-1, 1, (n, 1)).astype(np.float32)}


def acting_cpu_ms(cfg: TrainConfig, calls: int) -> float:
    """CPU ms per env step of `collect_rollout`'s acting for `num_envs` envs (preprocess, `act`, log-prob)."""
    net, n = LocalRegionNet(cfg.net), cfg.num_envs
    obs, state = _fake_observation(n), net.initial_state(n)

    def step(state):
        dist, _value, action, state = act(net, preprocess(obs), state)
        dist.log_prob(action).sum(-1)
        return state

    state = step(state)
    t = time.process_time()
    for _ in range(calls):
        state = step(state)
    return (time.process_time() - t) / calls / n * 1e3


def update_cpu_ms(cfg: TrainConfig, updates: int) -> float:
    """CPU ms per env step of `ppo_update` on one rollout (the update's cost does not depend on the pixels)."""
    net, (T, n) = LocalRegionNet(cfg.net), (cfg.num_steps, cfg.num_envs)
    x = preprocess(_fake_observation(n))
    h, c = net.initial_state(n)
    ro = Rollout(obs={k: v[None].expand(T, *v.shape).clone() for k, v in x.items()},
                 start=torch.zeros(T, n, dtype=torch.bool), h=h[None].expand(T, *h.shape).clone(),
                 c=c[None].expand(T, *c.shape).clone(), action=torch.rand(T, n, 2) * 0.5,
                 logprob=torch.full((T, n), -1.0), value=torch.zeros(T, n), reward=torch.randn(T, n) * 0.1,
                 done=torch.zeros(T, n, dtype=torch.bool), valid=torch.ones(T, n), last_value=torch.zeros(n),
                 env_time_s=0.0)
    adv, ret = compute_gae(ro.reward, ro.value, ro.done, ro.last_value, cfg.gamma, cfg.gae_lambda)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, eps=1e-5)
    chunks, rng = chunk_starts(T, n, cfg.seq_len), np.random.default_rng(0)
    ppo_update(net, opt, ro, adv, ret, chunks, rng, cfg)
    t = time.process_time()
    for _ in range(updates):
        ppo_update(net, opt, ro, adv, ret, chunks, rng, cfg)
    return (time.process_time() - t) / updates / (T * n) * 1e3


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m factorynav.baselines.lstm_ppo.cpu_budget", description=__doc__.split("\n")[0])
    p.add_argument("--task", default="FactoryNav-Region1-v0")
    p.add_argument("--env-steps", type=int, default=1500)
    p.add_argument("--acting-calls", type=int, default=1000)
    p.add_argument("--updates", type=int, default=4)
    p.add_argument("--cores", type=int, default=2)
    args = p.parse_args(argv)
    for name in ("env_steps", "acting_calls", "updates", "cores"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(args, name)}")
    from factorynav.tasks import task_ids
    if args.task not in task_ids():
        p.error(f"unknown task {args.task!r}; accepted: {', '.join(task_ids())}")
    torch.set_num_threads(1)
    cfg = TrainConfig(task=args.task)
    env_ms, reset_ms, resets = env_step_cpu_ms(args.task, args.env_steps)
    act_ms, upd_ms = acting_cpu_ms(cfg, args.acting_calls), update_cpu_ms(cfg, args.updates)
    total = env_ms + act_ms + upd_ms
    print(f"CPU ms per env step ({args.task}, {cfg.num_envs} envs, {cfg.update_epochs} epochs x "
          f"{cfg.num_minibatches} minibatches): env step {env_ms:.2f}, acting {act_ms:.2f}, "
          f"PPO update {upd_ms:.2f}; total {total:.2f} (a reset: {reset_ms:.1f} ms, {resets} in {args.env_steps} steps)")
    print(f"ceiling with {args.cores} cores all busy: {args.cores * 1000 / total:.0f} env steps/s "
          f"(resets excluded)")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
