"""The prop library: every piece of furniture or machinery in the factory, built with trimesh.

A prop is a function returning a list of `Part`s in the prop's own frame (origin at the centre of
its footprint on the floor, +x its length). Each part is one convex mesh with one colour, so it can
serve as a render mesh and, unchanged, as a convex collision shape. Props take no randomness: the
factory plan decides where they go and how they are turned, so the same plan gives the same world.

Adding a prop is adding one function here and one entry in `PROPS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh

RGBA = tuple[float, float, float, float]


@dataclass(frozen=True)
class Part:
    mesh: trimesh.Trimesh
    color: RGBA

    @property
    def z_range(self) -> tuple[float, float]:
        zs = self.mesh.vertices[:, 2]
        return float(zs.min()), float(zs.max())


def _box(sx: float, sy: float, sz: float, x=0.0, y=0.0, z0=0.0, yaw=0.0) -> trimesh.Trimesh:
    """An axis-aligned box of size (sx, sy, sz) whose bottom face sits at height z0."""
    m = trimesh.creation.box(extents=(sx, sy, sz))
    t = trimesh.transformations.rotation_matrix(yaw, (0, 0, 1))
    t[:3, 3] = (x, y, z0 + sz / 2)
    m.apply_transform(t)
    return m


def _cyl(r: float, h: float, x=0.0, y=0.0, z0=0.0, sections=16) -> trimesh.Trimesh:
    m = trimesh.creation.cylinder(radius=r, height=h, sections=sections)
    m.apply_translation((x, y, z0 + h / 2))
    return m


def _cone(r: float, h: float, x=0.0, y=0.0, z0=0.0, sections=12) -> trimesh.Trimesh:
    m = trimesh.creation.cone(radius=r, height=h, sections=sections)
    m.apply_translation((x, y, z0))
    return m


def _ball(r: float, x=0.0, y=0.0, z=0.0) -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=1, radius=r)
    m.apply_translation((x, y, z))
    return m


# A small palette keeps the number of merged render meshes (one per colour and region) low.
GREY = (0.55, 0.56, 0.58, 1.0)
DARK = (0.18, 0.19, 0.21, 1.0)
STEEL = (0.70, 0.72, 0.75, 1.0)
ORANGE = (0.93, 0.47, 0.12, 1.0)
YELLOW_PAINT = (0.92, 0.78, 0.15, 1.0)
BLUE = (0.16, 0.35, 0.70, 1.0)
WOOD = (0.62, 0.43, 0.25, 1.0)
LIGHT_WOOD = (0.80, 0.65, 0.45, 1.0)
WHITE = (0.90, 0.90, 0.88, 1.0)
RED = (0.72, 0.15, 0.13, 1.0)
GREEN_LEAF = (0.20, 0.50, 0.18, 1.0)
BROWN = (0.40, 0.26, 0.14, 1.0)
TEAL = (0.10, 0.50, 0.50, 1.0)


# --- production line -------------------------------------------------------------------------
def conveyor() -> list[Part]:
    """A 6 m belt conveyor on a solid frame, with a guard rail on each side."""
    return [
        Part(_box(6.0, 1.0, 0.75), GREY),
        Part(_box(6.0, 0.9, 0.06, z0=0.75), DARK),
        Part(_box(6.0, 0.06, 0.2, y=0.47, z0=0.81), YELLOW_PAINT),
        Part(_box(6.0, 0.06, 0.2, y=-0.47, z0=0.81), YELLOW_PAINT),
    ]


def machine() -> list[Part]:
    """A CNC-style machine: a tall cabinet with a control panel and an exhaust stack."""
    return [
        Part(_box(2.0, 1.6, 1.9), BLUE),
        Part(_box(0.4, 0.5, 0.6, x=1.2, z0=0.9), DARK),
        Part(_cyl(0.18, 0.8, x=-0.6, y=0.4, z0=1.9), STEEL),
    ]


def shelving() -> list[Part]:
    """Pallet racking 3 m long: four posts and three shelves, the lowest at the floor."""
    parts = [Part(_box(0.08, 0.08, 2.6, x=sx * 1.46, y=sy * 0.41), ORANGE)
             for sx in (-1, 1) for sy in (-1, 1)]
    parts += [Part(_box(3.0, 0.9, 0.06, z0=z), STEEL) for z in (0.05, 0.95, 1.85)]
    # the bottom shelf reaches the floor with a kick plate, so the robot cannot drive underneath
    parts.append(Part(_box(3.0, 0.9, 0.05), DARK))
    parts.append(Part(_box(0.8, 0.7, 0.6, x=-0.7, z0=1.01), BROWN))
    parts.append(Part(_box(0.8, 0.7, 0.5, x=0.8, z0=0.11), BROWN))
    return parts


def pallet() -> list[Part]:
    """A loaded pallet: 1.2 m x 1.0 m with stacked cartons."""
    return [
        Part(_box(1.2, 1.0, 0.15), LIGHT_WOOD),
        Part(_box(1.1, 0.9, 0.5, z0=0.15), BROWN),
        Part(_box(0.7, 0.6, 0.4, x=0.15, z0=0.65), BROWN),
    ]


# --- office ----------------------------------------------------------------------------------
def desk() -> list[Part]:
    """An office desk with panel legs and a modesty panel, and a monitor on top."""
    return [
        Part(_box(1.6, 0.8, 0.04, z0=0.72), LIGHT_WOOD),
        Part(_box(0.04, 0.8, 0.72, x=-0.78), WHITE),
        Part(_box(0.04, 0.8, 0.72, x=0.78), WHITE),
        Part(_box(1.52, 0.03, 0.6, y=0.36, z0=0.1), WHITE),
        Part(_box(0.5, 0.05, 0.32, y=0.2, z0=0.86), DARK),
    ]


def office_chair() -> list[Part]:
    return [
        Part(_cyl(0.3, 0.06, sections=10), DARK),
        Part(_cyl(0.04, 0.4, z0=0.06, sections=8), STEEL),
        Part(_box(0.48, 0.48, 0.08, z0=0.46), BLUE),
        Part(_box(0.06, 0.44, 0.5, x=-0.22, z0=0.54), BLUE),
    ]


def cabinet() -> list[Part]:
    return [
        Part(_box(0.5, 0.6, 1.3), GREY),
        Part(_box(0.02, 0.5, 0.04, x=0.26, z0=1.0), STEEL),
        Part(_box(0.02, 0.5, 0.04, x=0.26, z0=0.5), STEEL),
    ]


def partition() -> list[Part]:
    """A 2.4 m office partition screen on feet."""
    return [
        Part(_box(2.4, 0.08, 1.55, z0=0.05), TEAL),
        Part(_box(0.1, 0.4, 0.05, x=-1.1), DARK),
        Part(_box(0.1, 0.4, 0.05, x=1.1), DARK),
    ]


# --- outdoor area ----------------------------------------------------------------------------
def container() -> list[Part]:
    """A 20-foot shipping container."""
    return [
        Part(_box(6.0, 2.4, 2.6), RED),
        Part(_box(0.05, 2.2, 2.4, x=3.02, z0=0.1), DARK),
    ]


def tree() -> list[Part]:
    return [
        Part(_cyl(0.18, 2.2, sections=10), BROWN),
        Part(_cone(1.1, 2.2, z0=1.6), GREEN_LEAF),
        Part(_ball(0.8, z=3.6), GREEN_LEAF),
    ]


def barrel() -> list[Part]:
    """A cluster of three oil drums."""
    return [Part(_cyl(0.3, 0.9, x=x, y=y, sections=14), c)
            for (x, y), c in zip(((0.0, 0.0), (0.62, 0.1), (0.3, 0.56)), (BLUE, ORANGE, BLUE))]


def vehicle() -> list[Part]:
    """A forklift: body, mast, overhead guard pillars and four wheels."""
    parts = [
        Part(_box(2.2, 1.2, 0.9, z0=0.2), YELLOW_PAINT),
        Part(_box(0.12, 1.0, 2.2, x=1.2, z0=0.1), DARK),
        Part(_box(0.9, 0.9, 0.08, x=1.75, z0=0.1), STEEL),
        Part(_box(1.2, 1.2, 0.06, x=-0.2, z0=2.1), DARK),
    ]
    parts += [Part(_box(0.06, 0.06, 1.0, x=sx, y=sy * 0.55, z0=1.1), DARK)
              for sx in (-0.75, 0.35) for sy in (-1, 1)]
    for sx in (-0.7, 0.7):
        for sy in (-0.62, 0.62):
            w = trimesh.creation.cylinder(radius=0.28, height=0.22, sections=12)
            w.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, (1, 0, 0)))
            w.apply_translation((sx, sy, 0.28))
            parts.append(Part(w, DARK))
    return parts


def lamp_post() -> list[Part]:
    return [
        Part(_cyl(0.25, 0.3, sections=10), GREY),
        Part(_cyl(0.07, 4.2, z0=0.3, sections=8), STEEL),
        Part(_box(0.8, 0.25, 0.12, x=0.3, z0=4.4), DARK),
    ]


# --- restaurant ------------------------------------------------------------------------------
def dining_table() -> list[Part]:
    """A square table on a pedestal with a wide base (the base is what the robot hits)."""
    return [
        Part(_box(1.2, 1.2, 0.04, z0=0.74), WOOD),
        Part(_cyl(0.08, 0.7, z0=0.04, sections=10), DARK),
        Part(_cyl(0.45, 0.04, sections=12), DARK),
    ]


def dining_chair() -> list[Part]:
    return [
        Part(_box(0.45, 0.45, 0.45), WOOD),
        Part(_box(0.05, 0.45, 0.45, x=-0.2, z0=0.45), WOOD),
    ]


def counter() -> list[Part]:
    """A 5 m serving counter with a glass sneeze guard."""
    return [
        Part(_box(5.0, 0.8, 1.0), WHITE),
        Part(_box(5.1, 0.9, 0.06, z0=1.0), DARK),
        Part(_box(4.8, 0.04, 0.4, y=0.3, z0=1.06), STEEL),
    ]


PROPS: dict[str, Callable[[], list[Part]]] = {
    "conveyor": conveyor, "machine": machine, "shelving": shelving, "pallet": pallet,
    "desk": desk, "office_chair": office_chair, "cabinet": cabinet, "partition": partition,
    "container": container, "tree": tree, "barrel": barrel, "vehicle": vehicle, "lamp_post": lamp_post,
    "dining_table": dining_table, "dining_chair": dining_chair, "counter": counter,
}

# Structural colours used by the plan itself.
FLOOR_COLORS = {
    "production_line": (0.42, 0.42, 0.40, 1.0),
    "office": (0.62, 0.58, 0.50, 1.0),
    "outdoor": (0.36, 0.40, 0.30, 1.0),
    "restaurant": (0.66, 0.50, 0.38, 1.0),
}
WALL_COLOR = (0.78, 0.76, 0.72, 1.0)
CHANNEL_FRAME_COLOR = (0.95, 0.80, 0.10, 1.0)


def prop_parts(kind: str) -> list[Part]:
    try:
        return PROPS[kind]()
    except KeyError:
        raise KeyError(f"unknown prop {kind!r}; known props: {sorted(PROPS)}") from None
