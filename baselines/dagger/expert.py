"""A privileged expert that labels any pose with an action in a table lookup, not a re-plan.

For each target one Dijkstra runs *from the target* over the oracle's clearance-weighted grid graph
(its weights are symmetric, so the predecessor tree rooted at the target gives every free cell its
next step towards it: a cost-to-go field). An action for a pose then costs walking that pointer
chain 1.2 m ahead: the expert aims at the farthest point 0.2-1.2 m down the chain whose straight
segment from the robot keeps `min_clearance`, and steers there by pure pursuit, slowing to a stop
as the heading error reaches `stop_heading_error`. With `slow_clearance` set it also slows where
the robot's own clearance is below that (down to `min_speed_share` of full speed at contact): a
student that copies it imperfectly then grazes obstacles slower and less often, at no cost in SPL
(which counts path length, not time).

It is the teacher of the DAgger recipe (`factorynav.baselines.dagger.train`) and, as the agent
`expert` †, can be evaluated like any other.
"""

from __future__ import annotations

import math
from collections import OrderedDict

import numpy as np
from scipy import ndimage
from scipy.sparse.csgraph import dijkstra

from factorynav.baselines.oracle import ClearancePlanner
from factorynav.benchmark.agents import Agent, register_agent
from factorynav.tasks.factory_plan import ROBOT_RADIUS
from factorynav.tasks.robot import ACTION_HIGH


class CostToGoField:
    """Next-cell pointers towards one target over the whole grid (unreachable cells borrow the
    pointer of their nearest reachable cell, so a robot pressed against an obstacle still gets one)."""

    def __init__(self, planner: ClearancePlanner, target):
        occ = planner.occ
        self.occ, self.target = occ, (float(target[0]), float(target[1]))
        self.dist, pred = dijkstra(planner.graph, directed=True, indices=occ._flat(self.target),
                                   return_predecessors=True)
        reachable = np.isfinite(self.dist).reshape(occ.grid.shape)
        # nearest reachable cell of every cell, as flat indices
        _, (rr, cc) = ndimage.distance_transform_edt(~reachable, return_indices=True)
        self.anchor = (rr * occ.grid.shape[1] + cc).ravel()
        self.pred = pred

    def chain(self, x: float, y: float, ahead_m: float) -> list[tuple[float, float]]:
        """World points of the cells down the pointer chain from (x, y), up to `ahead_m` of path."""
        occ = self.occ
        w = occ.grid.shape[1]
        node = int(self.anchor[occ._flat((x, y))])
        src = occ._flat(self.target)
        pts, travelled, last = [], 0.0, (x, y)
        while travelled < ahead_m:
            cx, cy = occ.grid.center_of(node // w, node % w)
            p = (float(cx), float(cy)) if node != src else self.target
            travelled += math.dist(last, p)
            pts.append(p)
            last = p
            if node == src:
                break
            node = int(self.pred[node])
            if node < 0:
                break
        return pts


class CostToGoExpert:
    """Action labels for (pose, target): `action(x, y, yaw, target)`; fields are cached per target."""

    def __init__(self, occupancy, min_clearance: float = 0.34, ahead: tuple[float, float] = (0.2, 1.2),
                 turn_gain: float = 2.5, stop_heading_error: float = 0.7, slow_clearance: float | None = None,
                 min_speed_share: float = 0.4, cache_size: int = 256):
        self.planner = ClearancePlanner(occupancy)
        self.occ = occupancy
        self.min_clearance, self.ahead = min_clearance, ahead
        self.slow_clearance, self.min_speed_share = slow_clearance, min_speed_share
        self.turn_gain, self.stop_heading_error = turn_gain, stop_heading_error
        self._fields: OrderedDict[tuple[float, float], CostToGoField] = OrderedDict()
        self._cache_size = cache_size

    def field(self, target) -> CostToGoField:
        key = (round(float(target[0]), 3), round(float(target[1]), 3))
        f = self._fields.get(key)
        if f is None:
            f = self._fields[key] = CostToGoField(self.planner, key)
            if len(self._fields) > self._cache_size:
                self._fields.popitem(last=False)
        else:
            self._fields.move_to_end(key)
        return f

    def aim_point(self, x: float, y: float, target) -> tuple[float, float]:
        near, far = self.ahead
        if math.dist((x, y), target) <= far and self.occ.min_clearance_along((x, y), target) >= self.min_clearance:
            return (float(target[0]), float(target[1]))
        pts = self.field(target).chain(x, y, far)
        aim = pts[0] if pts else (float(target[0]), float(target[1]))
        along = 0.0
        last = (x, y)
        for p in pts:
            along += math.dist(last, p)
            last = p
            if along < near:
                aim = p
                continue
            if self.occ.min_clearance_along((x, y), p) >= self.min_clearance:
                aim = p
        return aim

    def heading_error(self, x: float, y: float, yaw: float, target) -> float:
        """Signed angle (rad, counter-clockwise positive) from the robot's heading to its aim point."""
        ax, ay = self.aim_point(x, y, target)
        return (math.atan2(ay - y, ax - x) - yaw + math.pi) % (2 * math.pi) - math.pi

    def action(self, x: float, y: float, yaw: float, target) -> np.ndarray:
        err = self.heading_error(x, y, yaw, target)
        w = float(np.clip(self.turn_gain * err, -ACTION_HIGH[1], ACTION_HIGH[1]))
        slow = max(0.0, 1.0 - abs(err) / self.stop_heading_error)
        v = float(ACTION_HIGH[0]) * slow * min(1.0, 0.5 + math.dist((x, y), target))
        if self.slow_clearance is not None:
            room = (float(self.occ.clearance_at(x, y)) - ROBOT_RADIUS) / (self.slow_clearance - ROBOT_RADIUS)
            v *= self.min_speed_share + (1 - self.min_speed_share) * min(1.0, max(0.0, room))
        return np.array([v, w], dtype=np.float32)


@register_agent("expert")
class ExpertAgent(Agent):
    """Privileged: the DAgger teacher, the cost-to-go field of each target followed by pure pursuit."""

    version = "1"
    privileged = True

    def __init__(self):
        self._expert = None

    def act(self, observation, privileged=None):
        if privileged is None:
            raise ValueError("the expert is privileged: it needs the PrivilegedState the evaluator passes")
        if self._expert is None or self._expert.occ is not privileged.occupancy:
            self._expert = CostToGoExpert(privileged.occupancy)
        x, y, yaw = privileged.pose
        return self._expert.action(x, y, yaw, privileged.target)


