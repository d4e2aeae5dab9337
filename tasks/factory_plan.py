"""The factory plan: pure data describing the world (regions, walls, channels, placed props).

Everything downstream is derived from one `FactoryPlan`: the SAPIEN scene (`scene_builder`), the
occupancy grid and geodesics (`occupancy`), the episodes and the map pictures. The plan is
deterministic for a given seed.

Layout (metres, world frame, z up), as in the paper's Fig. 4 four regions joined by channels:

        y
        ^   +------------------+------------------+
        |   |  1 production    =  2 office        |      '=' a channel (a doorway in a wall)
        |   |    line          |                  |
        |   +------------------+--------=---------+
        |   |  4 restaurant    |  3 outdoor area  |
        |   |                  =                  |
        |   +------------------+------------------+ --> x
   Channels join 1-2, 2-3 and 3-4 only, so going from region 1 to region 3 must cross region 2.

Adding a region is one `RegionSpec` in `REGIONS` (with its theme in `THEMES`) and, if it borders
another, one `ChannelSpec`.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from functools import lru_cache

import numpy as np

from factorynav.tasks import props as prop_lib

WALL_THICKNESS = 0.3
WALL_HEIGHT = 3.0
CHANNEL_WIDTH = 2.4  # the robot is 0.44 m wide: a channel leaves ~1 m on each side
ROBOT_RADIUS = 0.22
ROBOT_HEIGHT = 0.42  # any part whose bottom is below this height blocks the robot
PLAN_VERSION = 2  # 2: one prop RNG stream per region


@dataclass(frozen=True)
class RegionSpec:
    index: int  # 1-based, as in the paper
    name: str
    theme: str
    bounds: tuple[float, float, float, float]  # x0, y0, x1, y1 (inner faces of the walls are inside)

    @property
    def center(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.bounds
        return ((x0 + x1) / 2, (y0 + y1) / 2)

    def contains(self, x: float, y: float) -> bool:
        x0, y0, x1, y1 = self.bounds
        return x0 <= x < x1 and y0 <= y < y1


@dataclass(frozen=True)
class ChannelSpec:
    regions: tuple[int, int]
    center: tuple[float, float]
    crossing_axis: str  # "x": the wall runs along y and the robot crosses it along x

    @property
    def name(self) -> str:
        return f"channel_{self.regions[0]}_{self.regions[1]}"

    def mouth(self, region: int, depth: float = 1.5) -> tuple[float, float]:
        """A point `depth` metres inside `region`, straight in front of the doorway."""
        if region not in self.regions:
            raise ValueError(f"{self.name} does not touch region {region}")
        cx, cy = self.center
        r = REGION_BY_INDEX[region]
        rx, ry = r.center
        if self.crossing_axis == "x":
            return (cx + math.copysign(depth, rx - cx), cy)
        return (cx, cy + math.copysign(depth, ry - cy))


S = 24.0  # every region is 24 m x 24 m
REGIONS: tuple[RegionSpec, ...] = (
    RegionSpec(1, "production line", "production_line", (-S, 0.0, 0.0, S)),
    RegionSpec(2, "office", "office", (0.0, 0.0, S, S)),
    RegionSpec(3, "outdoor area", "outdoor", (0.0, -S, S, 0.0)),
    RegionSpec(4, "restaurant", "restaurant", (-S, -S, 0.0, 0.0)),
)
REGION_BY_INDEX = {r.index: r for r in REGIONS}
CHANNELS: tuple[ChannelSpec, ...] = (
    ChannelSpec((1, 2), (0.0, 15.0), "x"),
    ChannelSpec((2, 3), (13.0, 0.0), "y"),
    ChannelSpec((3, 4), (0.0, -9.0), "x"),
)
WORLD_BOUNDS = (-S, -S, S, S)


@dataclass(frozen=True)
class PropRule:
    kind: str
    count: int
    yaws: tuple[float, ...] | None = (0.0, math.pi / 2)  # None: any yaw
    gap: float = 1.0  # free space kept around the footprint, so the robot can pass between props


Q = (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)
THEMES: dict[str, tuple[PropRule, ...]] = {
    "production_line": (
        PropRule("conveyor", 5), PropRule("shelving", 6), PropRule("machine", 7, Q),
        PropRule("pallet", 12, Q),
    ),
    "office": (
        PropRule("partition", 8), PropRule("desk", 14, Q), PropRule("cabinet", 10, Q),
        PropRule("office_chair", 14, None, gap=0.9),
    ),
    "outdoor": (
        PropRule("container", 5), PropRule("vehicle", 4, None), PropRule("tree", 14, None),
        PropRule("barrel", 10, None), PropRule("lamp_post", 8, None, gap=0.9),
    ),
    "restaurant": (
        PropRule("counter", 2), PropRule("dining_table", 18, None),
        PropRule("dining_chair", 26, None, gap=0.9),
    ),
}


@dataclass(frozen=True)
class Wall:
    center: tuple[float, float]
    size: tuple[float, float]  # along x, along y
    height: float = WALL_HEIGHT
    kind: str = "wall"  # "wall" or "door_frame" (the yellow posts that mark a channel)


@dataclass(frozen=True)
class PlacedProp:
    kind: str
    region: int
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class FactoryPlan:
    seed: int
    regions: tuple[RegionSpec, ...]
    channels: tuple[ChannelSpec, ...]
    walls: tuple[Wall, ...]
    props: tuple[PlacedProp, ...] = field(default=())

    def to_json(self) -> dict:
        return {
            "version": PLAN_VERSION, "seed": self.seed,
            "regions": [asdict(r) for r in self.regions],
            "channels": [asdict(c) for c in self.channels],
            "walls": [asdict(w) for w in self.walls],
            "props": [asdict(p) for p in self.props],
        }

    @property
    def content_hash(self) -> str:
        blob = json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()[:16]


def region_of(x: float, y: float) -> int | None:
    """The region (1-4) that contains world point (x, y), or None outside the factory.

    Points inside a doorway belong to the region on their side of the wall's centre line.
    """
    for r in REGIONS:
        if r.contains(x, y):
            return r.index
    x0, y0, x1, y1 = WORLD_BOUNDS
    if x == x1 or y == y1:  # the far edges are closed
        return region_of(min(x, x1 - 1e-9), min(y, y1 - 1e-9))
    return None


def channel_between(a: int, b: int) -> ChannelSpec | None:
    for c in CHANNELS:
        if set(c.regions) == {a, b}:
            return c
    return None


def _walls() -> tuple[Wall, ...]:
    """Outer walls and the two inner walls (x = 0 and y = 0), cut open at the channels."""
    t = WALL_THICKNESS
    x0, y0, x1, y1 = WORLD_BOUNDS
    walls = [
        Wall(((x0 + x1) / 2, y1 + t / 2), (x1 - x0 + 2 * t, t)),
        Wall(((x0 + x1) / 2, y0 - t / 2), (x1 - x0 + 2 * t, t)),
        Wall((x0 - t / 2, (y0 + y1) / 2), (t, y1 - y0)),
        Wall((x1 + t / 2, (y0 + y1) / 2), (t, y1 - y0)),
    ]

    def cut(lo: float, hi: float, gaps: list[float]) -> list[tuple[float, float]]:
        pieces, start = [], lo
        for g in sorted(gaps):
            pieces.append((start, g - CHANNEL_WIDTH / 2))
            start = g + CHANNEL_WIDTH / 2
        pieces.append((start, hi))
        return [p for p in pieces if p[1] - p[0] > 1e-6]

    gaps_x0 = [c.center[1] for c in CHANNELS if c.crossing_axis == "x"]  # doors in the wall x = 0
    gaps_y0 = [c.center[0] for c in CHANNELS if c.crossing_axis == "y"]  # doors in the wall y = 0
    for a, b in cut(y0, y1, gaps_x0):
        walls.append(Wall((0.0, (a + b) / 2), (t, b - a)))
    for a, b in cut(x0, x1, gaps_y0):
        walls.append(Wall(((a + b) / 2, 0.0), (b - a, t)))
    post = 0.4  # door posts stand flush with the doorway and 5 cm proud of the wall faces
    for c in CHANNELS:
        cx, cy = c.center
        for side in (-1, 1):
            off = side * (CHANNEL_WIDTH / 2 + post / 2)
            centre = (cx, cy + off) if c.crossing_axis == "x" else (cx + off, cy)
            walls.append(Wall(centre, (post, post), kind="door_frame"))
    return tuple(walls)


@lru_cache(maxsize=None)
def _blocking_outlines(kind: str) -> tuple[np.ndarray, ...]:
    """The prop's parts below the robot's height, as their vertices' (x, y) in the prop's frame.
    Cached: the placement loop asks for them about a thousand times and building the meshes is
    most of the plan's cost."""
    outlines = []
    for part in prop_lib.prop_parts(kind):
        z0, _ = part.z_range
        if z0 >= ROBOT_HEIGHT:
            continue  # table tops, tree crowns: the robot passes beneath them
        xy = np.array(part.mesh.vertices[:, :2])
        xy.flags.writeable = False
        outlines.append(xy)
    return tuple(outlines)


def prop_footprint(kind: str, x: float, y: float, yaw: float) -> list[np.ndarray]:
    """World-frame 2-D convex footprints (one (N, 2) array per blocking part) of a placed prop."""
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    return [xy @ rot.T + (x, y) for xy in _blocking_outlines(kind)]


def _place_props(seed: int, walls: tuple[Wall, ...]) -> tuple[PlacedProp, ...]:
    # Imported here: occupancy imports this module for the plan's constants.
    from factorynav.tasks.occupancy import GridSpec, rasterize_polygons, wall_polygons

    placed: list[PlacedProp] = []
    for region in REGIONS:
        # One stream per region, so a change to one region's theme leaves the others where they are.
        rng = np.random.default_rng([seed, region.index])
        x0, y0, x1, y1 = region.bounds
        grid = GridSpec.covering((x0, y0, x1, y1), resolution=0.1)
        occupied = rasterize_polygons(grid, wall_polygons(walls))
        keep_clear = np.zeros_like(occupied)
        mouths = [c.mouth(region.index, depth=1.0) for c in CHANNELS if region.index in c.regions]
        for mx, my in mouths:  # nothing is placed right in front of a doorway
            keep_clear |= grid.disc_mask(mx, my, 3.0)
        for rule in THEMES[region.theme]:
            n_placed, attempts = 0, 0
            while n_placed < rule.count and attempts < 400 * rule.count:
                attempts += 1
                yaw = float(rng.choice(rule.yaws)) if rule.yaws else float(rng.uniform(0, 2 * math.pi))
                x = float(rng.uniform(x0 + 0.5, x1 - 0.5))
                y = float(rng.uniform(y0 + 0.5, y1 - 0.5))
                polys = prop_footprint(rule.kind, x, y, yaw)
                padded = rasterize_polygons(grid, polys, buffer=rule.gap)
                if (padded & (occupied | keep_clear)).any():
                    continue  # most draws end here, before the footprint itself is rasterised
                footprint = rasterize_polygons(grid, polys)
                if not footprint.any():
                    continue
                # keep the region's free space in one piece for the robot
                trial = occupied | footprint
                if not _free_space_connected(grid, trial):
                    continue
                occupied = trial
                placed.append(PlacedProp(rule.kind, region.index, round(x, 3), round(y, 3), round(yaw, 4)))
                n_placed += 1
    return tuple(placed)


def _free_space_connected(grid, occupied: np.ndarray) -> bool:
    from scipy import ndimage

    from factorynav.tasks.occupancy import inflate

    free = ~inflate(grid, occupied, ROBOT_RADIUS + 0.05)
    labels, n = ndimage.label(free)
    if n <= 1:
        return True
    sizes = np.bincount(labels.ravel())[1:]
    # pockets smaller than half a square metre are harmless slivers; anything bigger is cut off
    return int((sizes * grid.resolution**2 > 0.5).sum()) <= 1


@lru_cache(maxsize=4)
def build_plan(seed: int = 0) -> FactoryPlan:
    walls = _walls()
    return FactoryPlan(seed=seed, regions=REGIONS, channels=CHANNELS, walls=walls,
                       props=_place_props(seed, walls))
