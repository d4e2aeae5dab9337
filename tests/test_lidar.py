"""The planar range scan of the `state` observation mode."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import torch

from factorynav.tasks.lidar import GridLidar
from factorynav.tasks.occupancy import GridSpec


def _wall_world():
    grid = GridSpec.covering((0.0, 0.0, 10.0, 10.0), 0.1)
    blocked = np.zeros(grid.shape, bool)
    blocked[:, 80:] = True  # a wall from x = 8 m on
    return SimpleNamespace(grid=grid, blocked=blocked)


def test_ranges_to_a_known_wall():
    lidar = GridLidar(_wall_world(), beams=8, max_range=10.0)
    assert torch.allclose(lidar.angles[0], torch.tensor(0.0))  # the first beam looks straight ahead
    r = lidar.scan(torch.tensor([[2.0, 5.0, 0.0], [2.0, 5.0, math.pi], [7.0, 5.0, math.pi / 4]]))
    assert r.shape == (3, 8)
    assert abs(float(r[0, 0]) - 6.0) <= 0.05  # ahead: the wall 6 m away
    assert abs(float(r[1, 4]) - 6.0) <= 0.05  # facing west, the beam pointing back (+pi) sees it
    assert float(r[1, 0]) == 10.0  # facing west nothing is hit
    assert abs(float(r[2, 0]) - math.sqrt(2)) <= 0.08  # 45 degrees: 1 m in x is sqrt(2) along the beam


def test_scan_agrees_with_the_occupancy_grid(occupancy, episodes_payload):
    lidar = GridLidar(occupancy)
    poses = torch.tensor([s for r in ("1", "2", "3", "4") for s in episodes_payload["starts"][r][:3]])
    ranges = lidar.scan(poses)
    for (x, y, yaw), row in zip(poses.tolist(), ranges.tolist()):
        for a, d in zip(lidar.angles.tolist(), row):
            c, s = math.cos(yaw + a), math.sin(yaw + a)
            if d < lidar.max_range:
                assert not occupancy.blocked[occupancy.grid.cell_of(x + c * (d - lidar.step), y + s * (d - lidar.step))]
                assert occupancy.blocked[occupancy.grid.cell_of(x + c * d, y + s * d)]
        assert min(row) >= 0.6  # starts keep 0.9 m clearance


def test_numpy_and_torch_scans_agree(occupancy):
    lidar = GridLidar(occupancy)
    poses = np.array([[5.0, 5.0, 0.3], [20.0, 12.0, -2.0], [-3.0, 7.5, 3.1]], np.float32)
    np.testing.assert_allclose(lidar.scan(poses), lidar.scan(torch.from_numpy(poses)).numpy(), atol=1e-6)
