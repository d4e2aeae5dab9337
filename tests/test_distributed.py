"""The global step of distributed navigation: channel-graph routes and hand-over logic."""

from __future__ import annotations

import pytest

from factorynav.baselines.distributed.agent import HandoverTracker
from factorynav.baselines.distributed.channel_graph import Channel, ChannelGraph


def _ch(a, b, x=0.0, y=0.0):
    return Channel(a, b, (x, y), {a: (x - 1, y), b: (x + 1, y)})


def test_routes_on_hand_built_graphs():
    line = ChannelGraph([1, 2, 3, 4], [_ch(1, 2), _ch(2, 3), _ch(3, 4)])
    assert line.route(1, 4) == [1, 2, 3, 4]
    assert line.route(4, 2) == [4, 3, 2]
    assert line.route(3, 3) == [3]
    # a ring: the fewest channels win, either way round
    ring = ChannelGraph([1, 2, 3, 4, 5], [_ch(1, 2), _ch(2, 3), _ch(3, 4), _ch(4, 5), _ch(5, 1)])
    assert ring.route(1, 4) == [1, 5, 4]
    assert ring.route(2, 4) == [2, 3, 4]
    # equal hop counts: the shorter drive through the sub-goals wins
    diamond = ChannelGraph([1, 2, 3, 4], [Channel(1, 2, (0, 0), {1: (0, 0), 2: (1, 0)}),
                                          Channel(2, 4, (0, 0), {2: (2, 0), 4: (3, 0)}),
                                          Channel(1, 3, (0, 0), {1: (0, 0), 3: (0, 20)}),
                                          Channel(3, 4, (0, 0), {3: (0, 20), 4: (3, 0)})])
    assert diamond.route(1, 4, start_xy=(0, 0)) == [1, 2, 4]
    split = ChannelGraph([1, 2, 3], [_ch(1, 2)])
    with pytest.raises(ValueError, match="cannot be reached"):
        split.route(1, 3)
    with pytest.raises(ValueError, match="unknown region 9"):
        line.route(1, 9)
    with pytest.raises(ValueError, match="names region 7"):
        ChannelGraph([1, 2], [_ch(1, 7)])
    with pytest.raises(ValueError, match="two channels"):
        ChannelGraph([1, 2], [_ch(1, 2), _ch(2, 1)])


def test_the_factory_graph_is_the_papers_chain():
    g = ChannelGraph.factory()
    assert g.neighbours(1) == [2] and g.neighbours(2) == [1, 3] and g.neighbours(4) == [3]
    assert g.route(1, 3) == [1, 2, 3]  # region 3 from region 1 means crossing region 2
    assert g.route(4, 1) == [4, 3, 2, 1]
    sub = g.channel(1, 2).subgoals[2]
    assert sub[0] > 0  # the sub-goal for entering region 2 lies on region 2's side of the wall


def test_handover_follows_a_scripted_region_sequence():
    g = ChannelGraph.factory()
    t = HandoverTracker(g, goal_region=3, confirm_frames=3, cooldown_steps=5, replan_frames=4)
    t.start(1)
    assert t.route == [1, 2, 3] and t.region == 1
    # region 2 glimpsed through the doorway twice: not enough to hand over
    events = [t.update(r, False) for r in (1, 2, 2, 1)]
    assert events == [None] * 4 and t.region == 1
    # three frames in a row of region 2: hand over
    events = [t.update(2, False) for _ in range(3)]
    assert events == [None, None, "handover"] and t.region == 2 and t.next_region == 3
    # recognition flips back to region 1 right after the crossing: ignored, no re-plan
    events = [t.update(1, False) for _ in range(4)]
    assert events == [None] * 4 and t.region == 2
    # reaching the sub-goal hands over at once, whatever recognition says
    assert t.update(2, True) == "handover" and t.region == 3 and t.next_region is None
    # at the last region nothing hands over any more
    assert t.update(3, True) is None and t.region == 3


def test_persistent_off_route_recognition_replans():
    g = ChannelGraph.factory()
    t = HandoverTracker(g, goal_region=2, confirm_frames=3, cooldown_steps=2, replan_frames=4)
    t.start(2)  # the robot believes it is in the target region already
    assert t.route == [2]
    events = [t.update(4, False) for _ in range(4)]
    assert events == [None, None, None, "replan"] and t.route == [4, 3, 2] and t.region == 4
