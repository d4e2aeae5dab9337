"""`reactive`: map-less and non-learning. A dynamic-window planner on what the depth camera saw.

Each step it turns the depth image into obstacle points (pixels nearer than the floor would be),
keeps the points of the last few seconds in an odometry frame integrated from its own velocity
commands (so obstacles that left the 72-degree view still count when the robot turns past them),
then scores a fan of (linear, angular) commands by simulating one second ahead: collision-free
first, then progress towards the polar target, heading and clearance. When it stops making
progress it commits to following obstacles on one side for a while. No map, no learning: the bar
a learned agent must clear.
"""

from __future__ import annotations

import math

import numpy as np

from factorynav.benchmark.agents import Agent, register_agent
from factorynav.tasks.nav_env import CAMERA_FOVY, CONTROL_FREQ, RGB_SHAPE
from factorynav.tasks.robot import ACTION_HIGH

CAMERA_HEIGHT = 0.36  # metres above the floor (the robot's camera link)
CAMERA_FORWARD = 0.2  # metres ahead of the base's centre
DT = 1.0 / CONTROL_FREQ


def camera_geometry() -> tuple[np.ndarray, np.ndarray]:
    """Per depth column the tangent of its bearing (left positive), per depth row the tangent of its
    angle below the horizon (each depth pixel is the nearest of a 2x2 block: the lower RGB row's)."""
    h, w = RGB_SHAPE[:2]
    f = (h / 2) / math.tan(CAMERA_FOVY / 2)  # square pixels
    rows = (np.arange(1, h, 2) + 0.5 - h / 2) / f
    cols = -((np.arange(0, w, 2) + 1.0) - w / 2) / f
    return cols, rows


def floor_depth(tan_rows: np.ndarray) -> np.ndarray:
    """Per depth row, the depth the floor would have (infinite at and above the horizon)."""
    with np.errstate(divide="ignore"):
        return np.where(tan_rows > 1e-6, CAMERA_HEIGHT / tan_rows, np.inf)


def robot_to_odometry(pose, local: np.ndarray) -> np.ndarray:
    """(P, 2) points from the robot frame at `pose` (x, y, yaw) into the odometry frame."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return np.stack([x + c * local[:, 0] - s * local[:, 1], y + s * local[:, 0] + c * local[:, 1]], 1)


def odometry_to_robot(pose, points: np.ndarray) -> np.ndarray:
    """(P, 2) points from the odometry frame into the robot frame at `pose`."""
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    dx, dy = points[:, 0] - x, points[:, 1] - y
    return np.stack([c * dx + s * dy, -s * dx + c * dy], 1)


def odometry_step(pose: np.ndarray, v: float, w: float) -> np.ndarray:
    """The pose (x, y, yaw) one control step later under the command (v, w), midpoint heading."""
    x, y, th = pose
    return np.array([x + v * DT * math.cos(th + w * DT / 2), y + v * DT * math.sin(th + w * DT / 2), th + w * DT])


@register_agent("reactive")
class ReactiveAgent(Agent):
    """Map-less dynamic-window obstacle avoidance on depth, steering to the polar target."""

    version = "2"

    def __init__(self, robot_radius: float = 0.22, margin: float = 0.12, memory_steps: int = 30,
                 horizon_s: float = 1.2):
        self.clearance = robot_radius + margin
        self.memory_steps = memory_steps
        self.horizon = int(round(horizon_s / DT))
        self.tan_cols, tan_rows = camera_geometry()
        self.floor = floor_depth(tan_rows)
        vs = np.array([0.0, 0.2, 0.4, 0.6, 0.8, 1.0]) * ACTION_HIGH[0]
        ws = np.linspace(-ACTION_HIGH[1], ACTION_HIGH[1], 11)
        self.cands = np.array([(v, w) for v in vs for w in ws], dtype=np.float64)
        self.traj = self._rollouts()
        self.reset()

    def _rollouts(self) -> np.ndarray:
        """(K, T, 3) poses (x fwd, y left, yaw) of each candidate, every step for `horizon` steps."""
        k = len(self.cands)
        out = np.zeros((k, self.horizon, 3))
        x = np.zeros(k)
        y = np.zeros(k)
        th = np.zeros(k)
        for t in range(self.horizon):
            v, w = self.cands[:, 0], self.cands[:, 1]
            x = x + v * DT * np.cos(th + w * DT / 2)
            y = y + v * DT * np.sin(th + w * DT / 2)
            th = th + w * DT
            out[:, t] = np.stack([x, y, th], 1)
        return out

    def reset(self, seed=None):
        self._pose = np.zeros(3)  # odometry: where the robot thinks it is in its episode frame
        self._memory: list[np.ndarray] = []
        self._best = math.inf
        self._stuck = 0
        self._follow_side = 0.0
        self._follow_steps = 0

    def _obstacle_points(self, depth: np.ndarray) -> np.ndarray:
        """The nearest obstacle point (x fwd, y left) of each depth column, in the robot frame."""
        d = depth[..., 0]
        hit = (d < self.floor[:, None] * 0.95) & (d < 6.0)  # nearer than the floor: an obstacle
        z = np.where(hit, d, np.inf).min(axis=0)
        keep = np.isfinite(z)
        z = z[keep]
        return np.stack([z + CAMERA_FORWARD, z * self.tan_cols[keep]], 1)

    def act(self, observation, privileged=None):
        v_prev, w_prev = (float(x) for x in observation["prev_velocity"])
        self._pose = odometry_step(self._pose, v_prev, w_prev)
        world = robot_to_odometry(self._pose, self._obstacle_points(observation["depth"]))
        self._memory = (self._memory + [world])[-self.memory_steps:]
        pts_w = np.concatenate(self._memory) if self._memory else np.zeros((0, 2))
        if len(pts_w):  # one point per 5 cm cell is enough
            pts_w = np.unique(np.round(pts_w / 0.05), axis=0) * 0.05
        pts = odometry_to_robot(self._pose, pts_w)
        pts = pts[(np.abs(pts[:, 0]) < 3.0) & (np.abs(pts[:, 1]) < 3.0)]

        dist, bearing = float(observation["target"][0]), float(observation["target"][1])
        goal = np.array([dist * math.cos(bearing), dist * math.sin(bearing)])
        if dist < self._best - 0.25:
            self._best, self._stuck = dist, 0
        else:
            self._stuck += 1
        if self._stuck > 30 and self._follow_steps == 0:
            self._follow_side = 1.0 if bearing >= 0 else -1.0
            self._follow_steps, self._stuck = 60, 0

        traj = self.traj  # (K, T, 3)
        if len(pts):
            d2 = ((traj[:, :, None, :2] - pts[None, None]) ** 2).sum(-1)  # (K, T, P)
            min_d = np.sqrt(d2.min(axis=2))  # (K, T)
            collide = (min_d < self.clearance).any(axis=1)
            clear = min_d.min(axis=1)
        else:
            collide = np.zeros(len(traj), bool)
            clear = np.full(len(traj), 3.0)
        end = traj[:, -1]
        progress = dist - np.hypot(goal[0] - end[:, 0], goal[1] - end[:, 1])
        heading_err = np.abs((np.arctan2(goal[1] - end[:, 1], goal[0] - end[:, 0]) - end[:, 2] + np.pi)
                             % (2 * np.pi) - np.pi)
        score = 2.0 * progress - 0.3 * heading_err + 0.3 * np.minimum(clear, 1.0)
        if self._follow_steps > 0:
            self._follow_steps -= 1
            score = score + 0.6 * self._follow_side * self.cands[:, 1] + 0.3 * self.cands[:, 0]
        score[collide] = -np.inf
        if not np.isfinite(score).any():  # boxed in: turn on the spot towards the target side
            return np.array([0.0, math.copysign(ACTION_HIGH[1], bearing if self._follow_steps == 0
                                                else self._follow_side)], np.float32)
        v, w = self.cands[int(np.argmax(score))]
        return np.array([v, w], np.float32)
