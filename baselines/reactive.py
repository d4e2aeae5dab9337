"""`reactive`: map-less and non-learning. Steers towards the polar target and avoids obstacles
seen in the depth image (a vector-field-histogram over the image columns), with a short memory
that commits to one side when it stops making progress. The bar a learned agent must clear.
"""

from __future__ import annotations

import math

import numpy as np

from factorynav.benchmark.agents import Agent, register_agent
from factorynav.tasks.nav_env import CAMERA_FOVY, DEPTH_SHAPE, RGB_SHAPE
from factorynav.tasks.robot import ACTION_HIGH

CAMERA_HEIGHT = 0.36  # metres above the floor (the robot's camera link)


def _camera_geometry():
    h, w = DEPTH_SHAPE[:2]
    fy = (h / 2) / math.tan(CAMERA_FOVY / 2)
    fx = fy  # square pixels: the depth image keeps the RGB image's aspect ratio
    rows = (np.arange(h) + 0.5 - h / 2) / fy  # tan of the angle below the optical axis
    cols = -(np.arange(w) + 0.5 - w / 2) / fx  # tan of the angle to the left
    # the depth the floor would have in each row (inf at and above the horizon)
    with np.errstate(divide="ignore"):
        floor = np.where(rows > 1e-6, CAMERA_HEIGHT / rows, np.inf)
    return np.arctan(cols), np.sqrt(1 + cols**2), floor


@register_agent("reactive")
class ReactiveAgent(Agent):
    version = "1"

    def __init__(self, safe_distance: float = 0.9, robot_half_width: float = 0.3):
        self.safe_distance = safe_distance
        self.half_width = robot_half_width
        self.col_angle, self.col_scale, self.floor = _camera_geometry()
        self.reset()

    def reset(self, seed=None):
        self._best_distance = math.inf
        self._stuck_steps = 0
        self._commit_side = 0.0
        self._commit_steps = 0

    def _free_range(self, depth: np.ndarray) -> np.ndarray:
        """Per image column: distance (m) to the nearest obstacle that is not floor."""
        d = depth[..., 0]
        obstacle = d < (self.floor[:, None] - 0.15)
        ranges = np.where(obstacle, d, np.inf).min(axis=0) * self.col_scale
        ranges = np.minimum(ranges, 10.0)
        # the robot is wider than one column: a direction is as free as its neighbourhood
        out = ranges.copy()
        for i in range(len(ranges)):
            halfspan = math.atan2(self.half_width, max(ranges[i], 0.3))
            near = np.abs(self.col_angle - self.col_angle[i]) <= halfspan
            out[i] = ranges[near].min()
        return out

    def act(self, observation, privileged=None):
        dist, bearing = float(observation["target"][0]), float(observation["target"][1])
        free = self._free_range(observation["depth"])
        ahead = float(free[np.abs(self.col_angle).argsort()[:4]].min())

        # progress memory: no new best distance for a while -> commit to one side for a while
        if dist < self._best_distance - 0.2:
            self._best_distance, self._stuck_steps = dist, 0
        else:
            self._stuck_steps += 1
        if self._stuck_steps > 40 and self._commit_steps == 0:
            self._commit_side = 1.0 if free[: len(free) // 2].mean() > free[len(free) // 2:].mean() else -1.0
            self._commit_steps = 30
            self._stuck_steps = 0

        half_fov = float(self.col_angle.max())
        goal = float(np.clip(bearing, -half_fov, half_fov))
        if self._commit_steps > 0:
            self._commit_steps -= 1
            goal = self._commit_side * half_fov
        if abs(bearing) > half_fov and self._commit_steps == 0 and ahead < self.safe_distance * 2:
            # the target is behind: turn towards it on the spot
            return np.array([0.0, math.copysign(ACTION_HIGH[1], bearing)], np.float32)

        ok = free >= min(self.safe_distance * 1.5, dist + 0.3)
        if ok.any():
            cand = np.where(ok)[0]
            heading = float(self.col_angle[cand[np.argmin(np.abs(self.col_angle[cand] - goal))]])
        else:  # boxed in: turn towards the more open side
            side = 1.0 if free[: len(free) // 2].max() > free[len(free) // 2:].max() else -1.0
            return np.array([0.0, side * ACTION_HIGH[1]], np.float32)
        if abs(bearing) < half_fov and free[np.argmin(np.abs(self.col_angle - bearing))] > dist:
            heading = bearing  # a clear line to the target
        w = float(np.clip(2.0 * heading, -ACTION_HIGH[1], ACTION_HIGH[1]))
        v = 0.0 if ahead < 0.45 else float(np.clip(0.6 * (ahead - 0.4), 0.0, ACTION_HIGH[0]))
        v *= max(0.0, math.cos(heading)) ** 2
        return np.array([v, w], np.float32)


assert RGB_SHAPE[0] // DEPTH_SHAPE[0] == RGB_SHAPE[1] // DEPTH_SHAPE[1]  # same aspect ratio
