"""What the depth camera has seen, kept in an odometry frame: obstacle points and a scan of them.

Both read the task's observation alone (the depth image and V(t-1)); no map, no pose. The safety
layer (`safety.py`) vetoes commands against the points; a student network with a memory input
(`NetConfig.memory_beams`) reads the scan of the points all round the robot, so the corner it is
rounding, which left the 72-degree view seconds ago, is still in its input.
"""

from __future__ import annotations

import math

import numpy as np

from factorynav.baselines.lstm_ppo.model import MEMORY_KEY
from factorynav.baselines.reactive import (CAMERA_FORWARD, CAMERA_HEIGHT, camera_geometry, odometry_step,
                                          odometry_to_robot, robot_to_odometry)

FLOOR_TOLERANCE = 0.04  # m: lower than this above the floor reads as floor
ROBOT_TOP = 0.45  # m: the base is 0.38 m tall; higher than this it passes under
POINT_CELL = 0.04  # m: one remembered point per cell of this size


class DepthObstacleMemory:
    """Obstacle points seen by the depth camera, in an odometry frame, kept while they are near."""

    def __init__(self, keep_within: float = 3.0, view_range: float = 4.0):
        self.keep_within, self.view_range = keep_within, view_range
        self.tan_cols, self.tan_rows = camera_geometry()
        self.reset()

    def reset(self) -> None:
        self.pose = np.zeros(3)
        self.points = np.zeros((0, 2))

    def seen(self, depth: np.ndarray) -> np.ndarray:
        """(P, 2) obstacle points (x forward, y left) of one depth image, in the robot frame."""
        d = np.asarray(depth, dtype=np.float64)[..., 0]
        height = CAMERA_HEIGHT - d * self.tan_rows[:, None]
        rows, cols = np.nonzero((height > FLOOR_TOLERANCE) & (height < ROBOT_TOP) & (d < self.view_range))
        z = d[rows, cols]
        return np.stack([z + CAMERA_FORWARD, z * self.tan_cols[cols]], 1)

    def update(self, observation: dict) -> np.ndarray:
        """Advance the odometry by V(t-1), add this frame's points; the remembered points, robot frame."""
        v, w = (float(u) for u in observation["prev_velocity"])
        self.pose = odometry_step(self.pose, v, w)
        world = robot_to_odometry(self.pose, self.seen(observation["depth"]))
        pts = np.unique(np.round(np.concatenate([self.points, world]) / POINT_CELL), axis=0) * POINT_CELL
        self.points = pts[np.hypot(pts[:, 0] - self.pose[0], pts[:, 1] - self.pose[1]) < self.keep_within]
        return odometry_to_robot(self.pose, self.points)


def scan_of_points(points: np.ndarray, beams: int, reach: float) -> np.ndarray:
    """(beams,) float32: per sector of 360/beams degrees, centred on beam i at angle 2*pi*i/beams
    counter-clockwise from straight ahead, the distance to the nearest point in it over `reach`
    (1: nothing within reach). The same convention as the auxiliary scan, so `mirrored` flips both."""
    out = np.ones(beams, np.float32)
    if len(points):
        sector = np.round(np.arctan2(points[:, 1], points[:, 0]) / (2 * math.pi / beams)).astype(int) % beams
        np.minimum.at(out, sector, np.minimum(np.hypot(points[:, 0], points[:, 1]) / reach, 1.0).astype(np.float32))
    return out


class MemoryScan:
    """The memory input of a student network, one episode at a time: call it on every observation,
    in order, from the episode's first (`reset()` between episodes); it returns that step's scan."""

    KEEP_WITHIN = 3.0  # m: points are kept this near even for a shorter scan, so a corner seen from afar and
    # passed out of view is still there when it comes within reach

    def __init__(self, beams: int, reach: float = 3.0):
        if isinstance(beams, bool) or not isinstance(beams, int) or beams < 4:
            raise ValueError(f"a memory scan needs a whole number of at least 4 beams, got {beams!r}")
        if not 0 < reach <= self.KEEP_WITHIN:
            raise ValueError(f"a memory scan's reach must be in (0, {self.KEEP_WITHIN}] m, got {reach!r}")
        self.beams, self.reach = beams, float(reach)
        self.memory = DepthObstacleMemory(keep_within=self.KEEP_WITHIN)

    def reset(self) -> None:
        self.memory.reset()

    def __call__(self, observation: dict) -> np.ndarray:
        return scan_of_points(self.memory.update(observation), self.beams, self.reach)

    def add_to(self, observation: dict) -> dict:
        """The observation with this step's scan under `MEMORY_KEY`, the key the network reads (the
        env's own dict is left as it is)."""
        return {**observation, MEMORY_KEY: self(observation)}


def memory_for(net) -> MemoryScan | None:
    """The memory input a network (`LocalRegionNet`) reads, or None for Fig. 1's inputs alone."""
    beams = net.cfg.memory_beams
    return MemoryScan(beams, net.cfg.memory_reach) if beams else None
