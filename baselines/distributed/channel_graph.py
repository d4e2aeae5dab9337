"""The global step of distributed navigation: which regions to cross, and where to hand over.

Regions are nodes, channels are edges (each with the sub-goal a region model drives to in order to
cross it). The route is the shortest path over that graph, counted in channels crossed, with ties
broken by the straight-line length through the channel sub-goals.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Channel:
    a: int
    b: int
    center: tuple[float, float]
    subgoals: dict  # region entered -> (x, y) the previous region's model drives to


class ChannelGraph:
    def __init__(self, regions, channels: list[Channel]):
        self.regions = set(regions)
        self._edges: dict[int, dict[int, Channel]] = {r: {} for r in self.regions}
        for c in channels:
            for r in (c.a, c.b):
                if r not in self.regions:
                    raise ValueError(f"channel {c.a}-{c.b} names region {r}, not one of {sorted(self.regions)}")
            if c.a == c.b:
                raise ValueError(f"channel {c.a}-{c.b} joins a region to itself")
            if c.b in self._edges[c.a]:
                raise ValueError(f"two channels join regions {c.a} and {c.b}")
            if set(c.subgoals) != {c.a, c.b}:
                raise ValueError(f"channel {c.a}-{c.b} needs a sub-goal for entering each of its two regions")
            self._edges[c.a][c.b] = self._edges[c.b][c.a] = c

    @classmethod
    def factory(cls) -> "ChannelGraph":
        """The FactoryNav factory: regions and channels from the factory plan."""
        from factorynav.baselines.lstm_ppo.curriculum import channel_subgoal
        from factorynav.tasks import factory_plan as fp

        return cls([r.index for r in fp.REGIONS],
                   [Channel(c.regions[0], c.regions[1], c.center,
                            {r: channel_subgoal(c, r) for r in c.regions}) for c in fp.CHANNELS])

    def neighbours(self, region: int) -> list[int]:
        return sorted(self._edges[self._check(region)])

    def channel(self, a: int, b: int) -> Channel:
        if b not in self._edges[self._check(a)]:
            raise ValueError(f"regions {a} and {b} are not joined by a channel")
        return self._edges[a][b]

    def route(self, start: int, goal: int, start_xy=None) -> list[int]:
        """Regions from `start` to `goal` inclusive; raises if the goal cannot be reached."""
        self._check(start), self._check(goal)
        best = {start: (0, 0.0)}
        queue = [(0, 0.0, start, (start,), start_xy)]
        while queue:
            hops, length, region, path, xy = heapq.heappop(queue)
            if region == goal:
                return list(path)
            if (hops, length) > best.get(region, (math.inf, math.inf)):
                continue
            for nxt, ch in self._edges[region].items():
                sub = ch.subgoals[nxt]
                step = math.dist(xy, sub) if xy is not None else 0.0
                cost = (hops + 1, length + step)
                if nxt not in path and cost < best.get(nxt, (math.inf, math.inf)):
                    best[nxt] = cost
                    heapq.heappush(queue, (*cost, nxt, path + (nxt,), sub))
        raise ValueError(f"region {goal} cannot be reached from region {start} over the channels")

    def _check(self, region: int) -> int:
        if region not in self.regions:
            raise ValueError(f"unknown region {region!r}; the graph has {sorted(self.regions)}")
        return region
