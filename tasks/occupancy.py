"""The 2-D occupancy grid of the factory, derived from the same geometry as the SAPIEN scene.

Used for geodesic shortest-path lengths (SPL), episode generation, reachability checks, the oracle
planner and the map pictures. A cell is *blocked* if any wall or any prop part below the robot's
height covers it; the robot's centre may stand on a cell whose clearance exceeds its radius.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache

import numpy as np
from matplotlib.path import Path as MplPath
from scipy import ndimage
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from factorynav.tasks import factory_plan as fp


@dataclass(frozen=True)
class GridSpec:
    origin: tuple[float, float]  # world (x, y) of the corner of cell (0, 0)
    resolution: float
    shape: tuple[int, int]  # (rows along y, cols along x)

    @classmethod
    def covering(cls, bounds, resolution: float, pad: float = 0.0) -> "GridSpec":
        x0, y0, x1, y1 = bounds
        x0, y0, x1, y1 = x0 - pad, y0 - pad, x1 + pad, y1 + pad
        return cls((x0, y0), resolution,
                   (int(round((y1 - y0) / resolution)), int(round((x1 - x0) / resolution))))

    def cell_of(self, x, y):
        """(row, col) of world points; arrays welcome. Out-of-grid points are clipped."""
        c = np.floor((np.asarray(x) - self.origin[0]) / self.resolution).astype(int)
        r = np.floor((np.asarray(y) - self.origin[1]) / self.resolution).astype(int)
        return np.clip(r, 0, self.shape[0] - 1), np.clip(c, 0, self.shape[1] - 1)

    def center_of(self, r, c):
        return (self.origin[0] + (np.asarray(c) + 0.5) * self.resolution,
                self.origin[1] + (np.asarray(r) + 0.5) * self.resolution)

    @cached_property
    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        rr, cc = np.mgrid[0:self.shape[0], 0:self.shape[1]]
        return self.center_of(rr, cc)

    def disc_mask(self, x: float, y: float, radius: float) -> np.ndarray:
        cx, cy = self.cell_centers
        return (cx - x) ** 2 + (cy - y) ** 2 <= radius**2


def _buffered_hull(points: np.ndarray, buffer: float) -> np.ndarray:
    """Convex hull of the points grown by `buffer` (approximated by 16 offsets per point)."""
    from scipy.spatial import ConvexHull

    if buffer > 0:
        ang = np.linspace(0, 2 * np.pi, 16, endpoint=False)
        ring = np.stack([np.cos(ang), np.sin(ang)], 1) * buffer
        points = (points[:, None, :] + ring[None]).reshape(-1, 2)
    hull = ConvexHull(points)
    return points[hull.vertices]


def rasterize_polygons(grid: GridSpec, polygons, buffer: float = 0.0) -> np.ndarray:
    """Mark every cell that a convex polygon touches.

    Polygons are grown by half a cell diagonal so that parts thinner than a cell (desk legs) are
    never lost between cell centres: the grid errs on the side of blocked.
    """
    out = np.zeros(grid.shape, dtype=bool)
    grow = buffer + grid.resolution * math.sqrt(0.5)
    for pts in polygons:
        hull = _buffered_hull(np.asarray(pts, dtype=float), grow)
        (r0, c0), (r1, c1) = [grid.cell_of(*hull.min(0)), grid.cell_of(*hull.max(0))]
        r0, c0 = int(r0), int(c0)
        r1, c1 = int(r1), int(c1)
        if r1 < r0 or c1 < c0:
            continue
        rr, cc = np.mgrid[r0:r1 + 1, c0:c1 + 1]
        cx, cy = grid.center_of(rr, cc)
        inside = MplPath(hull).contains_points(np.stack([cx.ravel(), cy.ravel()], 1))
        out[r0:r1 + 1, c0:c1 + 1] |= inside.reshape(rr.shape)
    return out


def wall_polygons(walls) -> list[np.ndarray]:
    polys = []
    for w in walls:
        (cx, cy), (sx, sy) = w.center, w.size
        polys.append(np.array([[cx - sx / 2, cy - sy / 2], [cx + sx / 2, cy - sy / 2],
                               [cx + sx / 2, cy + sy / 2], [cx - sx / 2, cy + sy / 2]]))
    return polys


def inflate(grid: GridSpec, blocked: np.ndarray, radius: float) -> np.ndarray:
    """Cells whose centre lies within `radius` of a blocked cell's centre (or are blocked)."""
    if not blocked.any():
        return blocked.copy()
    dist = ndimage.distance_transform_edt(~blocked) * grid.resolution
    return dist <= radius


class OccupancyMap:
    """Blocked cells, clearance, and geodesic distances over the whole factory."""

    def __init__(self, plan: fp.FactoryPlan, resolution: float = 0.1,
                 robot_radius: float = fp.ROBOT_RADIUS, margin: float = 0.05):
        self.plan = plan
        self.robot_radius = robot_radius
        self.margin = margin
        self.grid = GridSpec.covering(fp.WORLD_BOUNDS, resolution, pad=fp.WALL_THICKNESS + 0.2)
        polys = wall_polygons(plan.walls)
        for p in plan.props:
            polys += fp.prop_footprint(p.kind, p.x, p.y, p.yaw)
        self.blocked = rasterize_polygons(self.grid, polys)
        # outside the outer walls is not part of the world
        cx, cy = self.grid.cell_centers
        x0, y0, x1, y1 = fp.WORLD_BOUNDS
        self.blocked |= (cx < x0) | (cx > x1) | (cy < y0) | (cy > y1)
        self.clearance = ndimage.distance_transform_edt(~self.blocked) * resolution
        self.free = self.clearance > robot_radius + margin
        self.region_ids = np.zeros(self.grid.shape, dtype=np.int8)
        for r in plan.regions:
            rx0, ry0, rx1, ry1 = r.bounds
            self.region_ids[(cx >= rx0) & (cx < rx1) & (cy >= ry0) & (cy < ry1)] = r.index
        self._components, _ = ndimage.label(self.free, structure=np.ones((3, 3)))

    # --- point queries ----------------------------------------------------------------------
    def clearance_at(self, x, y):
        return self.clearance[self.grid.cell_of(x, y)]

    def is_free(self, x, y):
        return self.free[self.grid.cell_of(x, y)]

    def component_of(self, x, y) -> int:
        return int(self._components[self.grid.cell_of(x, y)])

    def reachable(self, a, b) -> bool:
        ca, cb = self.component_of(*a), self.component_of(*b)
        return ca != 0 and ca == cb

    def line_of_sight(self, a, b, step: float | None = None) -> bool:
        """True if the robot can drive the straight segment a->b without leaving free cells."""
        step = step or self.grid.resolution / 2
        n = max(2, int(math.dist(a, b) / step) + 1)
        t = np.linspace(0.0, 1.0, n)
        xs = a[0] + (b[0] - a[0]) * t
        ys = a[1] + (b[1] - a[1]) * t
        return bool(self.free[self.grid.cell_of(xs, ys)].all())

    def min_clearance_along(self, a, b, step: float | None = None) -> float:
        """Smallest obstacle clearance (m) at points along the segment a->b."""
        step = step or self.grid.resolution / 2
        n = max(2, int(math.dist(a, b) / step) + 1)
        t = np.linspace(0.0, 1.0, n)
        return float(self.clearance[self.grid.cell_of(a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t)].min())

    # --- geodesics --------------------------------------------------------------------------
    @cached_property
    def _graph(self):
        """8-connected graph over free cells, edge weights in metres."""
        h, w = self.grid.shape
        idx = np.arange(h * w).reshape(h, w)
        res = self.grid.resolution
        rows, cols, wts = [], [], []
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            ra = slice(max(0, -dr), h - max(0, dr))
            ca = slice(max(0, -dc), w - max(0, dc))
            rb = slice(ra.start + dr, ra.stop + dr)
            cb = slice(ca.start + dc, ca.stop + dc)
            ok = self.free[ra, ca] & self.free[rb, cb]
            if dr and dc:  # no cutting a corner past a blocked cell
                ok &= self.free[rb, ca] & self.free[ra, cb]
            rows.append(idx[ra, ca][ok])
            cols.append(idx[rb, cb][ok])
            wts.append(np.full(int(ok.sum()), res * math.hypot(dr, dc)))
        r, c, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
        return csr_matrix((np.concatenate([wt, wt]), (np.concatenate([r, c]), np.concatenate([c, r]))),
                          shape=(h * w, h * w))

    def _flat(self, p) -> int:
        r, c = self.grid.cell_of(p[0], p[1])
        return int(r) * self.grid.shape[1] + int(c)

    def distance_field(self, source) -> np.ndarray:
        """Grid-path distances (m) from a world point to every cell (inf where unreachable)."""
        d = dijkstra(self._graph, directed=False, indices=self._flat(source))
        return d.reshape(self.grid.shape)

    def shortest_path(self, a, b) -> list[tuple[float, float]] | None:
        """A smoothed shortest path a->b as world waypoints (None if b is unreachable).

        Dijkstra on the 8-connected grid, then string-pulling with line-of-sight checks, so the
        length is close to the true (any-angle) geodesic rather than the grid's 8-way length.
        """
        if not self.reachable(a, b):
            return None
        _, pred = dijkstra(self._graph, directed=False, indices=self._flat(a), return_predecessors=True)
        return self.path_from_tree(pred, a, b)

    def path_from_tree(self, pred: np.ndarray, a, b, min_clearance: float | None = None):
        """The waypoints a->b from Dijkstra predecessors rooted at a, string-pulled (None if unreachable).

        With `min_clearance`, a shortcut is taken only where it keeps that clearance (consecutive
        cells are always allowed); otherwise wherever the robot fits.
        """
        src, dst = self._flat(a), self._flat(b)
        if pred[dst] < 0 and src != dst:
            return None
        cells, node = [], dst
        while node != src and node >= 0:
            cells.append(node)
            node = pred[node]
        cells.append(src)
        cells.reverse()
        w = self.grid.shape[1]
        pts = [tuple(float(v) for v in self.grid.center_of(n // w, n % w)) for n in cells]
        pts[0], pts[-1] = (float(a[0]), float(a[1])), (float(b[0]), float(b[1]))
        return self._string_pull(pts, min_clearance)

    def _string_pull(self, pts, min_clearance: float | None = None):
        """Greedy any-angle shortcutting: keep going straight while the segment stays free."""
        ok = (self.line_of_sight if min_clearance is None
              else lambda p, q: self.min_clearance_along(p, q) >= min_clearance)
        out, i = [pts[0]], 0
        while i < len(pts) - 1:
            j = i + 1
            while j + 1 < len(pts) and ok(pts[i], pts[j + 1]):
                j += 1
            out.append(pts[j])
            i = j
        return out

    def geodesic_distance(self, a, b) -> float:
        path = self.shortest_path(a, b)
        if path is None:
            return math.inf
        return path_length(path)


def path_length(points) -> float:
    return float(sum(math.dist(points[i], points[i + 1]) for i in range(len(points) - 1)))


@lru_cache(maxsize=2)
def occupancy_for(plan_seed: int = 0) -> OccupancyMap:
    return OccupancyMap(fp.build_plan(plan_seed))
