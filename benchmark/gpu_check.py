"""GPU check (run on a machine with an NVIDIA GPU): many parallel FactoryNav envs on ManiSkill's
`physx_cuda` backend with RGB-D observations, reporting env steps/s.

    python -m factorynav.benchmark.gpu_check --num-envs 64 256 --steps 200

Prints one JSON line per configuration. Not part of the tests: CI has no GPU.
"""

from __future__ import annotations

import argparse
import json
import time


def run(task_id: str, num_envs: int, steps: int) -> dict:
    import gymnasium as gym
    import torch

    import factorynav.tasks  # noqa: F401  (registers the tasks)
    from factorynav.tasks.observations import PaperObservationWrapper

    t0 = time.perf_counter()
    env = PaperObservationWrapper(gym.make(task_id, num_envs=num_envs, sim_backend="physx_cuda"))
    base = env.unwrapped
    obs, info = env.reset(seed=0)
    build_s = time.perf_counter() - t0
    assert obs["rgb"].shape == (num_envs, 48, 64, 3) and obs["depth"].shape == (num_envs, 24, 32, 1)
    low = torch.as_tensor([0.0, -1.0], device=base.device)
    high = torch.as_tensor([0.6, 1.0], device=base.device)
    g = torch.Generator(device=base.device).manual_seed(0)
    ends = 0
    for i in range(steps + 10):
        if i == 10:
            torch.cuda.synchronize()
            t1 = time.perf_counter()
        a = low + (high - low) * torch.rand(num_envs, 2, device=base.device, generator=g)
        obs, r, term, trunc, info = env.step(a)
        done = term | trunc
        if done.any():
            ends += int(done.sum())
            env.reset(options={"env_idx": torch.nonzero(done).flatten()})
    torch.cuda.synchronize()
    dt = time.perf_counter() - t1
    out = dict(task=task_id, num_envs=num_envs, steps=steps, env_steps_per_s=round(num_envs * steps / dt, 1),
               build_s=round(build_s, 1), episodes_ended=ends, collisions=int(info["collision"].sum()),
               device=torch.cuda.get_device_name(0))
    env.close()
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--task", default="FactoryNav-Region1-v0")
    p.add_argument("--num-envs", type=int, nargs="+", default=[16, 64, 256])
    p.add_argument("--steps", type=int, default=200)
    args = p.parse_args()
    for n in args.num_envs:
        print(json.dumps(run(args.task, n, args.steps)), flush=True)


if __name__ == "__main__":
    main()
