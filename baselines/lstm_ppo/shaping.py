"""Potential shaping: a training reward that sees round obstacles, optimum unchanged.

Eq. (2)'s progress term c_r·(d(t-1) − d(t)) pays for Euclidean progress. Behind an obstacle every
way round first moves away from the target, so a policy that maximises it learns to wait there (the
world-v1 region 1 model timed out in a third of its held-out episodes, a median 4.3 m from the
target). Adding F = γ·Φ(s') − Φ(s) with

    Φ(s) = c_r · (d_euclid(s) − d_geodesic(s)),   Φ(terminal) = 0,

turns the progress term, summed with F, into geodesic progress, and by Ng, Harada & Russell (1999)
leaves the optimal policy of the MDP unchanged. The map is used only here, to compute the training
reward; the policy's observation is untouched, and R(t-1) in it stays the environment's eq. (2)
value. `info["eq2_reward"]` keeps the unshaped reward of each step.

A second, optional term of Φ costs closeness to obstacles (`clearance_shaping` > 0):

    Φ_clear(s) = −w · max(0, m − gap(s)),   gap = the free space between the robot's body and the
    nearest obstacle (`OccupancyMap.clearance` less the robot's radius), m the margin,

so driving into a gap under m pays −w per metre at once, instead of −r_c only when the body touches,
and getting out pays it back. Being a potential too (Φ(terminal) = 0: a collision's last step
refunds it), it leaves the optimum unchanged and changes only when the learner is told.

d_geodesic is the 8-connected grid distance over the robot's free space (`OccupancyMap.distance_field`),
one Dijkstra per target, cached; a pose inside the inflated margin of an obstacle reads the field
at its nearest reachable cell.
"""

from __future__ import annotations

import math
from functools import lru_cache

import gymnasium as gym
import numpy as np
from scipy import ndimage


class GeodesicField:
    """Grid-path distance (m) from every cell to one target; unreachable cells borrow their nearest
    reachable cell's value."""

    def __init__(self, occupancy, target):
        self.occ = occupancy
        dist = occupancy.distance_field(target)
        finite = np.isfinite(dist)
        if not finite.any():
            raise ValueError(f"target {tuple(target)} lies in no free space: no geodesic distance to it")
        _, (rr, cc) = ndimage.distance_transform_edt(~finite, return_indices=True)
        self.dist = dist[rr, cc]

    def __call__(self, x: float, y: float) -> float:
        return float(self.dist[self.occ.grid.cell_of(x, y)])


def check_clearance_terms(weight, margin) -> None:
    """The clearance term's two numbers, refused with what is accepted."""
    for name, v in (("clearance_shaping", weight), ("clearance_margin", margin)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ValueError(f"{name} must be a finite number, got {v!r}")
    if not 0.0 <= weight <= 100.0:
        raise ValueError(f"clearance_shaping must be in [0, 100] (reward per metre of gap below the margin; 0 = off), "
                         f"got {weight!r}")
    if not 0.05 <= margin <= 2.0:
        raise ValueError(f"clearance_margin must be a gap in metres in [0.05, 2.0], got {margin!r}")


@lru_cache(maxsize=128)  # one Dijkstra per (map, target); the map is hashed by identity
def geodesic_field(occupancy, target: tuple[float, float]) -> GeodesicField:
    return GeodesicField(occupancy, target)


class PotentialShaping(gym.Wrapper):
    """Adds γ·Φ(s') − Φ(s) to a one-env FactoryNav env's reward (module docstring): Φ has the
    geodesic term if `geodesic`, the clearance term if `clearance_shaping` > 0."""

    def __init__(self, env: gym.Env, gamma: float, geodesic: bool = True, clearance_shaping: float = 0.0,
                 clearance_margin: float = 0.5):
        super().__init__(env)
        if not 0.0 < gamma <= 1.0:
            raise ValueError(f"gamma must be in (0, 1], got {gamma!r}")
        check_clearance_terms(clearance_shaping, clearance_margin)
        if not geodesic and clearance_shaping == 0:
            raise ValueError("PotentialShaping with neither term adds nothing: set geodesic or a clearance_shaping > 0")
        self.gamma, self.geodesic = float(gamma), bool(geodesic)
        self.clearance_shaping, self.clearance_margin = float(clearance_shaping), float(clearance_margin)
        self._field, self._target, self._phi = None, None, 0.0

    def potential(self) -> float:
        base = self.env.unwrapped
        x, y = base.robot_pose[0, :2].tolist()
        phi = 0.0
        if self.geodesic:
            tx, ty = self._target
            phi += base.reward_config.c_r * (math.hypot(tx - x, ty - y) - self._field(x, y))
        if self.clearance_shaping:
            occ = base.occupancy
            gap = float(occ.clearance_at(x, y)) - occ.robot_radius
            phi -= self.clearance_shaping * max(0.0, self.clearance_margin - gap)
        return phi

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        t = self.env.unwrapped.target_xy[0]
        self._target = (round(float(t[0]), 3), round(float(t[1]), 3))  # fixed for the episode
        if self.geodesic:
            self._field = geodesic_field(self.env.unwrapped.occupancy, self._target)
        self._phi = self.potential()
        return obs, dict(info, eq2_reward=0.0)  # the same info keys on every step of a vector env

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        phi_next = 0.0 if terminated else self.potential()
        info = dict(info, eq2_reward=reward)
        shaped = float(reward) + self.gamma * phi_next - self._phi
        self._phi = phi_next
        return obs, shaped, terminated, truncated, info
