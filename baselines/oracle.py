"""`oracle`: privileged. Plans on the occupancy grid and follows the plan with velocity actions.

It is the suite's solvability check: it must succeed on at least 98 % of every task's episodes on
both splits; below that a task or its episodes are broken.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from factorynav.baselines.path_following import PurePursuit
from factorynav.benchmark.agents import Agent, register_agent
from factorynav.tasks import factory_plan as fp


class ClearancePlanner:
    """Shortest paths that keep away from obstacles where there is room to.

    Grid edges cost their length times (1 + weight * shortfall), shortfall being how far the
    clearance falls below `preferred`; the path is then string-pulled only along segments that keep
    `min_clearance` (consecutive cells are always allowed), so it does not hug corners.
    """

    def __init__(self, occupancy, preferred: float = 0.8, weight: float = 6.0,
                 min_clearance: float = fp.ROBOT_RADIUS + 0.15):
        self.occ = occupancy
        self.min_clearance = min_clearance
        graph = occupancy._graph.tocoo()
        clear = occupancy.clearance.ravel()
        shortfall = np.maximum(0.0, preferred - 0.5 * (clear[graph.row] + clear[graph.col]))
        self.graph = csr_matrix((graph.data * (1 + weight * shortfall), (graph.row, graph.col)), shape=graph.shape)

    def plan(self, start, goal):
        _, pred = dijkstra(self.graph, directed=True, indices=self.occ._flat(start), return_predecessors=True)
        return self.occ.path_from_tree(pred, start, goal, min_clearance=self.min_clearance)


@lru_cache(maxsize=2)
def _planner_for(occupancy) -> ClearancePlanner:
    return ClearancePlanner(occupancy)


@register_agent("oracle")
class OracleAgent(Agent):
    """Privileged: Dijkstra with a clearance penalty on the occupancy grid, then pure pursuit; the solvability check."""

    version = "1"
    privileged = True

    def __init__(self, replan_distance: float = 0.8):
        self.replan_distance = replan_distance
        self._follower = None

    def reset(self, seed=None):
        self._follower = None

    def _off_path(self, x, y) -> bool:
        path = self._follower.path
        best = math.inf
        for (ax, ay), (bx, by) in zip(path[:-1], path[1:]):
            vx, vy = bx - ax, by - ay
            t = max(0.0, min(1.0, ((x - ax) * vx + (y - ay) * vy) / ((vx * vx + vy * vy) or 1e-9)))
            best = min(best, math.hypot(x - ax - t * vx, y - ay - t * vy))
        return best > self.replan_distance

    def act(self, observation, privileged=None):
        if privileged is None:
            raise ValueError("the oracle is privileged: it needs the PrivilegedState the evaluator passes")
        x, y, yaw = privileged.pose
        if self._follower is None or self._off_path(x, y):
            path = _planner_for(privileged.occupancy).plan((x, y), privileged.target)
            if path is None:  # should not happen on valid episodes: turn in place rather than guess
                return np.array([0.0, 0.5], np.float32)
            self._follower = PurePursuit(path)
        return self._follower.action(x, y, yaw)
