"""Following a planned 2-D path with the robot's own (linear, angular) velocity actions.

Used by the privileged oracle and by tests that need a scripted drive. Pure pursuit with a short
look-ahead, turning on the spot when the heading error is large, so the robot stays close to the
path's straight segments (which keep their clearance) instead of cutting corners.
"""

from __future__ import annotations

import math

import numpy as np

from factorynav.tasks.robot import ACTION_HIGH


class PurePursuit:
    def __init__(self, path, lookahead: float = 0.35, max_speed: float = float(ACTION_HIGH[0]),
                 turn_gain: float = 2.5, turn_in_place: float = 0.6):
        self.path = [tuple(map(float, p)) for p in path]
        self.lookahead = lookahead
        self.max_speed = max_speed
        self.turn_gain = turn_gain
        self.turn_in_place = turn_in_place
        self._seg = 0

    def _carrot(self, x: float, y: float) -> tuple[float, float]:
        """The point `lookahead` metres ahead of the robot's projection on the path."""
        pts = self.path
        # advance the segment index while the robot has passed the segment's end
        while self._seg < len(pts) - 2:
            (ax, ay), (bx, by) = pts[self._seg], pts[self._seg + 1]
            vx, vy = bx - ax, by - ay
            seg_len2 = vx * vx + vy * vy or 1e-9
            t = ((x - ax) * vx + (y - ay) * vy) / seg_len2
            if t < 1.0 and math.dist((x, y), (bx, by)) > self.lookahead:
                break
            self._seg += 1
        (ax, ay), (bx, by) = pts[self._seg], pts[self._seg + 1]
        vx, vy = bx - ax, by - ay
        seg_len = math.hypot(vx, vy) or 1e-9
        t = max(0.0, min(1.0, ((x - ax) * vx + (y - ay) * vy) / (seg_len * seg_len)))
        px, py = ax + t * vx, ay + t * vy
        remaining = seg_len * (1.0 - t)
        if remaining >= self.lookahead:
            return px + vx / seg_len * self.lookahead, py + vy / seg_len * self.lookahead
        return bx, by

    def action(self, x: float, y: float, yaw: float) -> np.ndarray:
        cx, cy = self._carrot(x, y)
        err = math.atan2(cy - y, cx - x) - yaw
        err = (err + math.pi) % (2 * math.pi) - math.pi
        w = float(np.clip(self.turn_gain * err, -ACTION_HIGH[1], ACTION_HIGH[1]))
        if abs(err) > self.turn_in_place:
            return np.array([0.0, w], dtype=np.float32)
        dist_goal = math.dist((x, y), self.path[-1])
        v = self.max_speed * math.cos(err) ** 2 * min(1.0, 0.5 + dist_goal)
        return np.array([v, w], dtype=np.float32)
