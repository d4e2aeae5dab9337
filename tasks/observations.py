"""A FactoryNav task's two observation structures and the one adapter between them.

ManiSkill's structure is what the ManiSkill env returns (`gym.make(task_id, obs_mode=...)`,
batched torch tensors), so ManiSkill's wrappers and scripts work unchanged:

    agent         {"prev_velocity": (N, 2)}              V(t-1): the (linear, angular) command last applied
    extra         {"target": (N, 2),                     target (distance m, bearing rad) in the robot frame
                   "prev_reward": (N, 1),                R(t-1): the reward last received (0 after reset)
                   "lidar": (N, 72)}                     state modes only: planar range scan, metres
    sensor_param  {"first_person": {"extrinsic_cv", "cam2world_gl", "intrinsic_cv"}}
    sensor_data   {"first_person": {"rgb": (N, 48, 64, 3) uint8,
                                    "depth": (N, 48, 64, 1) int16 millimetres, 0 = nothing hit}}

`obs_mode`: "rgb+depth" (default) / "rgbd", "rgb", "depth" keep the camera textures asked for;
"sensor_data" gives the raw textures ("Color", "PositionSegmentation"); "state_dict" is agent and
extra only (with the lidar scan, no rendering at all), "state" the same flattened into one vector
(in that order); "none" is an empty dict.

The paper's flat observation is the benchmark's (`make_env`, every agent, the shipped models):

    rgb (48, 64, 3) uint8 · depth (24, 32, 1) float32 metres in [0.05, 10], the nearest of each
    2x2 block, 10 where nothing is hit within range · target (2,) · prev_velocity (2,) · prev_reward (1,)

`paper_observation` turns a ManiSkill "rgb+depth" observation into it, on numpy or torch.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector.utils import batch_space

RGB_SHAPE = (48, 64, 3)
DEPTH_SHAPE = (24, 32, 1)  # the paper's depth input: half the camera's resolution
CAMERA_DEPTH_SHAPE = (48, 64, 1)
DEPTH_RANGE_M = 10.0
DEPTH_MIN_M = 0.05  # the camera's near plane
CAMERA_NAME = "first_person"
PAPER_MODES = ("rgb+depth", "rgbd")  # the ManiSkill modes the paper's observation can be made from
VISUAL_MODES = {"rgb+depth": ("rgb", "depth"), "rgbd": ("rgb", "depth"), "rgb": ("rgb",), "depth": ("depth",),
                "sensor_data": ("Color", "PositionSegmentation")}
STATE_MODES = ("state", "state_dict")
OBS_MODES = (*VISUAL_MODES, *STATE_MODES, "none")


def target_polar(xp, pose, target_xy):
    """(N, 3) poses x, y, yaw and (N, 2) targets -> (N, 2) distance and counter-clockwise bearing."""
    dx, dy = target_xy[:, 0] - pose[:, 0], target_xy[:, 1] - pose[:, 1]
    bearing = xp.remainder(xp.arctan2(dy, dx) - pose[:, 2] + math.pi, 2 * math.pi) - math.pi
    return xp.stack([xp.hypot(dx, dy), bearing], 1)


def depth_millimetres(position):
    """ManiSkill's depth texture from the camera's position texture (z points backwards, in mm)."""
    return -position[..., 2:3]


def paper_depth(xp, depth_mm):
    """(N, 48, 64, 1) int16 mm -> (N, 24, 32, 1) float32 m: nearest obstacle of each 2x2 block."""
    depth = xp.asarray(depth_mm, dtype=xp.float32) * 1e-3
    depth = xp.clip(xp.where(depth <= 0, DEPTH_RANGE_M, depth), DEPTH_MIN_M, DEPTH_RANGE_M)
    # strided views: cheap in numpy and torch alike
    return xp.minimum(xp.minimum(depth[:, 0::2, 0::2], depth[:, 1::2, 0::2]),
                      xp.minimum(depth[:, 0::2, 1::2], depth[:, 1::2, 1::2]))


def paper_observation(obs: dict) -> dict:
    """The adapter: a batched ManiSkill "rgb+depth" observation -> the paper's flat observation."""
    try:
        camera = obs["sensor_data"][CAMERA_NAME]
        rgb, depth_mm = camera["rgb"], camera["depth"]
        target, prev_reward = obs["extra"]["target"], obs["extra"]["prev_reward"]
        prev_velocity = obs["agent"]["prev_velocity"]
    except (KeyError, TypeError):
        raise ValueError("the paper's observation is made from a ManiSkill obs_mode='rgb+depth' observation "
                         f"(keys agent, extra, sensor_data); got {_describe(obs)}") from None
    xp = torch if isinstance(rgb, torch.Tensor) else np
    return dict(rgb=rgb, depth=paper_depth(xp, depth_mm), target=target, prev_velocity=prev_velocity,
                prev_reward=prev_reward)


def _describe(obs) -> str:
    return f"a dict with keys {sorted(obs)}" if isinstance(obs, dict) else type(obs).__name__


def _box(low, high, shape=None, dtype=np.float32) -> gym.spaces.Box:
    return gym.spaces.Box(low, high, shape, dtype)


def paper_observation_space(target_high: float, velocity_low, velocity_high, reward_bounds) -> gym.spaces.Dict:
    """The paper's flat observation, unbatched, with the bounds every value keeps."""
    return gym.spaces.Dict({
        "rgb": _box(0, 255, RGB_SHAPE, np.uint8),
        "depth": _box(DEPTH_MIN_M, DEPTH_RANGE_M, DEPTH_SHAPE),
        "target": _box(np.array([0.0, -math.pi], np.float32), np.array([target_high, math.pi], np.float32)),
        "prev_velocity": _box(velocity_low, velocity_high),
        "prev_reward": _box(*reward_bounds, (1,)),
    })


def maniskill_observation_space(obs_mode: str, paper: gym.spaces.Dict, lidar_beams: int,
                                lidar_range: float, camera_far_mm: int) -> gym.spaces.Space:
    """ManiSkill's structure for `obs_mode`, unbatched, built from the paper's value bounds."""
    if obs_mode == "none":
        return gym.spaces.Dict({})
    agent = gym.spaces.Dict({"prev_velocity": paper["prev_velocity"]})
    extra = {"target": paper["target"], "prev_reward": paper["prev_reward"]}
    if obs_mode in STATE_MODES:
        extra["lidar"] = _box(0.0, lidar_range, (lidar_beams,))
        if obs_mode == "state":  # flattened in the order ManiSkill's flatten_state_dict uses
            parts = [agent["prev_velocity"], extra["target"], extra["prev_reward"], extra["lidar"]]
            return _box(np.concatenate([p.low.ravel() for p in parts]), np.concatenate([p.high.ravel() for p in parts]))
        return gym.spaces.Dict({"agent": agent, "extra": gym.spaces.Dict(extra)})
    h, w = RGB_SHAPE[:2]
    textures = {"rgb": paper["rgb"], "depth": _box(0, camera_far_mm, CAMERA_DEPTH_SHAPE, np.int16),
                "Color": _box(0, 255, (h, w, 4), np.uint8),
                "PositionSegmentation": _box(np.iinfo(np.int16).min, np.iinfo(np.int16).max, (h, w, 4), np.int16)}
    inf = np.inf
    params = gym.spaces.Dict({"extrinsic_cv": _box(-inf, inf, (3, 4)), "cam2world_gl": _box(-inf, inf, (4, 4)),
                              "intrinsic_cv": _box(-inf, inf, (3, 3))})
    return gym.spaces.Dict({
        "agent": agent, "extra": gym.spaces.Dict(extra),
        "sensor_param": gym.spaces.Dict({CAMERA_NAME: params}),
        "sensor_data": gym.spaces.Dict({CAMERA_NAME: gym.spaces.Dict({k: textures[k] for k in VISUAL_MODES[obs_mode]})}),
    })


class PaperObservationWrapper(gym.ObservationWrapper):
    """The paper's flat observation over a batched ManiSkill env (the GPU path of `make_vec_env`)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        base = env.unwrapped
        if base.obs_mode not in PAPER_MODES:
            raise ValueError(f"the paper's observation needs obs_mode 'rgb+depth', got {base.obs_mode!r}")
        self.single_observation_space = base.paper_observation_space
        self.observation_space = batch_space(self.single_observation_space, base.num_envs)

    def observation(self, observation: dict) -> dict:
        return paper_observation(observation)
