"""The factory plan, its geometry, the occupancy grid and the channel structure."""

from __future__ import annotations

import math

import numpy as np
import pytest

from factorynav.tasks import factory_plan as fp
from factorynav.tasks import props as prop_lib
from factorynav.tasks.occupancy import path_length


def test_plan_is_deterministic():
    a = fp._place_props(0, fp._walls())
    b = fp._place_props(0, fp._walls())
    assert a == b
    assert fp.build_plan(0).content_hash == fp.build_plan(0).content_hash


def test_each_region_has_its_own_prop_stream(monkeypatch):
    """A new prop in one region's theme moves no prop of another region."""
    walls = fp._walls()
    before = fp._place_props(0, walls)
    themes = dict(fp.THEMES)
    themes["production_line"] = (*themes["production_line"], fp.PropRule("barrel", 3, None))
    monkeypatch.setattr(fp, "THEMES", themes)
    after = fp._place_props(0, walls)
    for region in (2, 3, 4):
        assert [p for p in before if p.region == region] == [p for p in after if p.region == region]
    assert [p for p in before if p.region == 1] != [p for p in after if p.region == 1]


def test_four_regions_at_least_20m_square_and_themed():
    plan = fp.build_plan(0)
    assert [r.index for r in plan.regions] == [1, 2, 3, 4]
    themes = {r.index: r.theme for r in plan.regions}
    assert themes == {1: "production_line", 2: "office", 3: "outdoor", 4: "restaurant"}
    for r in plan.regions:
        x0, y0, x1, y1 = r.bounds
        assert x1 - x0 >= 20 and y1 - y0 >= 20
    kinds = {r: {p.kind for p in plan.props if p.region == r} for r in (1, 2, 3, 4)}
    assert {"conveyor", "machine", "shelving", "pallet"} <= kinds[1]
    assert {"desk", "office_chair", "cabinet", "partition"} <= kinds[2]
    assert {"container", "tree", "barrel", "vehicle", "lamp_post"} <= kinds[3]
    assert {"dining_table", "dining_chair", "counter"} <= kinds[4]


def test_every_prop_part_is_a_closed_convex_mesh_with_a_colour():
    for kind in prop_lib.PROPS:
        parts = prop_lib.prop_parts(kind)
        assert parts, kind
        for part in parts:
            assert part.mesh.is_watertight, kind
            assert part.mesh.convex_hull.volume == pytest.approx(part.mesh.volume, rel=1e-3), kind
            assert len(part.color) == 4 and all(0 <= c <= 1 for c in part.color)


def test_unknown_prop_names_the_known_ones():
    with pytest.raises(KeyError, match="known props"):
        prop_lib.prop_parts("sofa")


def test_region_of():
    assert fp.region_of(-10, 10) == 1
    assert fp.region_of(10, 10) == 2
    assert fp.region_of(10, -10) == 3
    assert fp.region_of(-10, -10) == 4
    assert fp.region_of(100, 0) is None
    assert fp.region_of(24.0, 24.0) == 2  # the far corner is inside


def _region_adjacency(occ):
    """Pairs of regions whose free cells touch (the only way between regions is a channel)."""
    free, reg = occ.free, occ.region_ids
    pairs = {}
    for a, b, fa, fb in ((reg[:, :-1], reg[:, 1:], free[:, :-1], free[:, 1:]),
                         (reg[:-1, :], reg[1:, :], free[:-1, :], free[1:, :])):
        touch = fa & fb & (a != b) & (a > 0) & (b > 0)
        rows, cols = np.nonzero(touch)
        for r, c in zip(rows, cols):
            key = tuple(sorted((int(a[r, c]), int(b[r, c]))))
            pairs.setdefault(key, []).append(occ.grid.center_of(r, c))
    return pairs


def test_channels_join_exactly_the_regions_they_name(occupancy):
    pairs = _region_adjacency(occupancy)
    assert set(pairs) == {(1, 2), (2, 3), (3, 4)}
    for ch in fp.CHANNELS:
        # every free crossing between the two regions lies in this channel's doorway
        for x, y in pairs[tuple(sorted(ch.regions))]:
            assert math.dist((float(x), float(y)), ch.center) <= fp.CHANNEL_WIDTH / 2 + 0.2
        a, b = (ch.mouth(r) for r in ch.regions)
        assert fp.region_of(*a) == ch.regions[0] and fp.region_of(*b) == ch.regions[1]
        assert occupancy.is_free(*a) and occupancy.is_free(*b)
        assert occupancy.geodesic_distance(a, b) == pytest.approx(math.dist(a, b), abs=0.05)


def test_channel_is_wider_than_the_robot_plus_margin(occupancy):
    assert fp.CHANNEL_WIDTH >= 2 * fp.ROBOT_RADIUS + 1.0
    for ch in fp.CHANNELS:  # the doorway's centre line is free for the robot
        assert occupancy.is_free(*ch.center)


def test_region_3_from_region_1_crosses_region_2(occupancy):
    from factorynav.tasks.episodes import _regions_along

    path = occupancy.shortest_path(fp.CHANNELS[0].mouth(1, 3.0), fp.CHANNELS[1].mouth(3, 3.0))
    assert _regions_along(path) == [1, 2, 3]
    path = occupancy.shortest_path((-12.0, 6.0), (-12.0, -6.0))  # 1 to 4 goes round: 1-2-3-4
    assert path is not None and _regions_along(path) == [1, 2, 3, 4]


def test_occupancy_blocks_walls_and_props(occupancy):
    plan = occupancy.plan
    for w in plan.walls[:4]:
        assert not occupancy.is_free(*w.center)
    conveyor = next(p for p in plan.props if p.kind == "conveyor")
    assert not occupancy.is_free(conveyor.x, conveyor.y)


def test_geodesic_is_at_least_euclidean_and_paths_are_free(occupancy, episodes_payload):
    # two far-apart start positions (free by construction): region 1 to region 3
    a, b = (tuple(episodes_payload["starts"][r][0][:2]) for r in ("1", "3"))
    path = occupancy.shortest_path(a, b)
    assert path[0] == a and path[-1] == b
    assert path_length(path) >= math.dist(a, b)
    for p, q in zip(path[:-1], path[1:]):
        assert occupancy.line_of_sight(p, q)
    # the string-pulled length never exceeds the 8-connected grid length
    grid_len = occupancy.distance_field(a)[occupancy.grid.cell_of(*b)]
    assert path_length(path) <= grid_len + 0.2
