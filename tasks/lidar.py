"""A planar range scan (2-D lidar) cast on the occupancy grid, batched in torch (CPU or GPU).

The grid is derived from the same geometry as the SAPIEN scene (walls and every prop part below
the robot's height), so the scan sees what the robot can collide with, as the BARN and Arena-Rosnav
benchmarks' laser scans do. It is what the `state` observation mode gives instead of pictures.
"""

from __future__ import annotations

import math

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

    def scan(self, pose: torch.Tensor) -> torch.Tensor:
        """(B, 3) poses (x, y, yaw) -> (B, beams) ranges in metres, `max_range` where nothing is hit."""
        pose = pose.to(self.origin.device, torch.float32)
        theta = pose[:, 2:3] + self.angles[None]  # (B, N)
        xs = pose[:, 0, None, None] + torch.cos(theta)[..., None] * self.radii  # (B, N, S)
        ys = pose[:, 1, None, None] + torch.sin(theta)[..., None] * self.radii
        cols = ((xs - self.origin[0]) / self.resolution).floor().long().clamp(0, self.shape[1] - 1)
        rows = ((ys - self.origin[1]) / self.resolution).floor().long().clamp(0, self.shape[0] - 1)
        hit = self.blocked[rows, cols]  # (B, N, S)
        first = torch.where(hit.any(-1), hit.float().argmax(-1), torch.full_like(hit[..., 0], -1, dtype=torch.long))
        ranges = torch.where(first >= 0, self.radii[first.clamp(min=0)], torch.full_like(theta, self.max_range))
        return ranges
