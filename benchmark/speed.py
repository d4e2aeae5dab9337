"""Env throughput: FactoryNav steps/s with RGB-D observations against the raw-SAPIEN ceiling.

The ceiling is the very same SAPIEN scene the env built (same meshes, camera, physics rate),
stepped and rendered with no ManiSkill or FactoryNav code in the loop: what is left between the
two is per-step Python overhead. The ManiSkill env is also timed in each observation mode asked for
(e.g. the render-free `state` mode against `rgb+depth`), in interleaved blocks of the same run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np


@dataclass
class SpeedReport:
    task_id: str
    steps: int
    raw_sapien_steps_per_s: float
    one_env_steps_per_s: float
    vector_envs: int
    vector_steps_per_s: float | None
    obs_mode_steps_per_s: dict[str, float] = field(default_factory=dict)

    @property
    def one_env_vs_raw(self) -> float:
        return self.one_env_steps_per_s / self.raw_sapien_steps_per_s

    @property
    def vector_vs_one(self) -> float | None:
        return None if self.vector_steps_per_s is None else self.vector_steps_per_s / self.one_env_steps_per_s

    def to_markdown(self) -> str:
        rows = [("raw SAPIEN, same scene (5 physics sub-steps + render + read RGB-D)", self.raw_sapien_steps_per_s, "1.00x raw"),
                ("FactoryNav env, 1 env", self.one_env_steps_per_s, f"{self.one_env_vs_raw:.2f}x raw")]
        if self.vector_steps_per_s is not None:
            rows.append((f"FactoryNav, {self.vector_envs} envs (InlineVectorEnv), total", self.vector_steps_per_s,
                         f"{self.vector_vs_one:.2f}x one env"))
        first = next(iter(self.obs_mode_steps_per_s.values()), None)
        for mode, rate in self.obs_mode_steps_per_s.items():
            rows.append((f"ManiSkill env (gym.make), 1 env, obs_mode={mode!r}", rate, f"{rate / first:.2f}x first mode"))
        out = [f"| {self.task_id}, {self.steps} steps | steps/s | ratio |", "|---|---:|---:|"]
        out += [f"| {a} | {b:.0f} | {c} |" for a, b, c in rows]
        return "\n".join(out)


def _policy(rng, n=None):
    shape = (2,) if n is None else (n, 2)
    a = rng.uniform([0.0, -1.0], [0.6, 1.0], size=shape).astype(np.float32)
    return a


def raw_sapien_rate(env, steps: int, seed: int = 0) -> float:
    """Step + render the env's own SAPIEN scene directly: per step, set the three base joints'
    velocity targets from the same random policy, 5 physics sub-steps, render, read RGB and depth."""
    base = env.unwrapped
    scene = base.scene.sub_scenes[0]
    cam = base._sensors["first_person"].camera._render_cameras[0]
    substeps = base._sim_steps_per_control
    jx, jy, jw = (j._objs[0] for j in base.agent.robot.active_joints[:3])
    yaw_joint = jw
    rng = np.random.default_rng(seed)

    def one_step():
        v, w = _policy(rng)
        yaw = yaw_joint.get_child_link().entity.pose.to_transformation_matrix()
        c, s = yaw[0, 0], yaw[1, 0]
        jx.set_drive_velocity_target(float(v * c))
        jy.set_drive_velocity_target(float(v * s))
        jw.set_drive_velocity_target(float(w))
        for _ in range(substeps):
            scene.step()
        scene.update_render()
        cam.take_picture()
        cam.get_picture("Color")
        cam.get_picture("PositionSegmentation")

    for _ in range(5):
        one_step()
    t0 = time.perf_counter()
    for _ in range(steps):
        one_step()
    return steps / (time.perf_counter() - t0)


def env_rate(env, steps: int, seed: int = 0) -> float:
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(5):
        env.step(_policy(rng))
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(_policy(rng))
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def maniskill_rates(task_id: str, obs_modes: tuple[str, ...], steps: int, repeats: int, seed: int = 0) -> dict[str, float]:
    """The ManiSkill env itself in each obs mode, blocks interleaved so machine noise hits all modes."""
    import gymnasium as gym
    import torch

    envs = {m: gym.make(task_id, obs_mode=m, num_envs=1, sim_backend="physx_cpu", render_backend="cpu") for m in obs_modes}
    rates = {m: [] for m in obs_modes}
    try:
        for rep in range(repeats):
            for mode, env in envs.items():
                rng = np.random.default_rng(seed + rep)
                env.reset(seed=seed + rep)
                t0 = time.perf_counter()
                for _ in range(steps):
                    _, _, term, trunc, _ = env.step(torch.from_numpy(_policy(rng, 1)))
                    if bool((term | trunc).any()):
                        env.reset()
                rates[mode].append(steps / (time.perf_counter() - t0))
    finally:
        for env in envs.values():
            env.close()
    return {m: float(np.mean(r)) for m, r in rates.items()}


def vector_rate(task_id: str, num_envs: int, steps: int, seed: int = 0) -> float:
    from factorynav.tasks import make_vec_env

    venv = make_vec_env(task_id, num_envs)
    try:
        rng = np.random.default_rng(seed)
        venv.reset(seed=seed)
        for _ in range(5):
            venv.step(_policy(rng, num_envs))
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(_policy(rng, num_envs))  # autoreset inside the vector env
        return steps * num_envs / (time.perf_counter() - t0)
    finally:
        venv.close()


def measure(task_id: str = "FactoryNav-Region1-v0", steps: int = 1200, vector_envs: int = 2,
            repeats: int = 4, obs_modes: tuple[str, ...] = ("rgb+depth", "state")) -> SpeedReport:
    """Interleave raw-SAPIEN and env blocks (`repeats` of each) so that machine noise hits both."""
    from factorynav.tasks import make_env

    env = make_env(task_id)
    block = max(50, steps // repeats)
    raws, ones = [], []
    try:
        for rep in range(repeats):
            raws.append(raw_sapien_rate(env, block, seed=rep))
            ones.append(env_rate(env, block, seed=rep))
    finally:
        env.close()
    raw, one = float(np.mean(raws)), float(np.mean(ones))
    vec = vector_rate(task_id, vector_envs, steps // vector_envs) if vector_envs > 1 else None
    modes = maniskill_rates(task_id, tuple(obs_modes), block, repeats) if obs_modes else {}
    return SpeedReport(task_id, block * repeats, raw, one, vector_envs, vec, modes)
