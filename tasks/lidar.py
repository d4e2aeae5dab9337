"""A planar range scan (2-D lidar) cast on the occupancy grid, batched in torch (CPU or GPU).

The grid is derived from the same geometry as the SAPIEN scene (walls and every prop part below
the robot's height), so the scan sees what the robot can collide with, as the BARN and Arena-Rosnav
benchmarks' laser scans do. It is what the `state` observation mode gives instead of pictures.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from factorynav.tasks.occupancy import OccupancyMap

DEFAULT_BEAMS = 72  # every 5 degrees
DEFAULT_RANGE_M = 10.0


class GridLidar:
    def __init__(self, occupancy: OccupancyMap, beams: int = DEFAULT_BEAMS, max_range: float = DEFAULT_RANGE_M,
                 step: float | None = None, device=None):
        grid = occupancy.grid
        self.resolution, self.max_range = grid.resolution, float(max_range)
        self.step = step or grid.resolution / 2
        self.blocked = torch.as_tensor(occupancy.blocked, device=device)
        self.origin = torch.as_tensor(grid.origin, dtype=torch.float32, device=device)
        self.shape = grid.shape
        # beam angles in the robot frame: 0 = straight ahead, counter-clockwise positive
        self.angles = torch.arange(beams, device=device, dtype=torch.float32) * (2 * math.pi / beams) - math.pi
        self.angles = torch.roll(self.angles, -(beams // 2))  # the first beam points forward
        self.radii = torch.arange(1, int(self.max_range / self.step) + 1, device=device, dtype=torch.float32) * self.step
        self._numpy = (np.asarray(occupancy.blocked, bool), np.asarray(grid.origin, np.float32),
                       self.angles.cpu().numpy(), self.radii.cpu().numpy())

    def scan(self, pose):
        """(B, 3) poses (x, y, yaw) -> (B, beams) ranges in metres, `max_range` where nothing is hit.

        A numpy pose is scanned in numpy (the CPU env's path: no torch dispatch or intra-op threads
        for arrays this small), a tensor in torch on the grid's device."""
        if isinstance(pose, np.ndarray):
            xp, pose = np, pose.astype(np.float32, copy=False)
            blocked, origin, angles, radii = self._numpy
        else:
            xp, pose = torch, pose.to(self.origin.device, torch.float32)
            blocked, origin, angles, radii = self.blocked, self.origin, self.angles, self.radii
        theta = pose[:, 2:3] + angles[None]  # (B, N)
        xs = pose[:, 0, None, None] + xp.cos(theta)[..., None] * radii  # (B, N, S)
        ys = pose[:, 1, None, None] + xp.sin(theta)[..., None] * radii
        cols = xp.clip(xp.floor((xs - origin[0]) / self.resolution), 0, self.shape[1] - 1)
        rows = xp.clip(xp.floor((ys - origin[1]) / self.resolution), 0, self.shape[0] - 1)
        as_index = (lambda v: v.astype(np.int64)) if xp is np else (lambda v: v.long())  # noqa: E731
        hit = blocked[as_index(rows), as_index(cols)]  # (B, N, S)
        first = (hit if xp is np else hit.to(torch.uint8)).argmax(-1)  # the first hit; 0 where there is none
        return xp.where(hit.any(-1), radii[first], xp.full_like(theta, self.max_range))
