"""Metrics, each defined once, over per-episode records (dicts as written by the evaluator).

`METRICS` maps a name to a function of a list of records; tables and summaries pick metrics by
name. Adding a metric is adding one function here with `@metric`; `@metric(name, table="label")`
also gives it a leaderboard table (`TABLE_METRICS`, in the order defined here).
"""

from __future__ import annotations

import math
from typing import Callable

Records = list[dict]
METRICS: dict[str, Callable[[Records], float]] = {}
TABLE_METRICS: dict[str, str] = {}  # metric name -> its table's label


def metric(name: str, table: str | None = None):
    def deco(fn):
        METRICS[name] = fn
        if table:
            TABLE_METRICS[name] = table
        return fn

    return deco


def episode_spl(success: bool, geodesic: float, path_length: float) -> float:
    """SPL of one episode (Anderson et al. 2018): S * l / max(p, l), l the shortest-path length."""
    if not success:
        return 0.0
    if geodesic <= 0:
        raise ValueError(f"geodesic distance must be positive, got {geodesic}")
    return geodesic / max(path_length, geodesic)


def _mean(values) -> float:
    values = list(values)
    return float(sum(values) / len(values)) if values else float("nan")


@metric("success_rate", table="success rate")
def success_rate(records: Records) -> float:
    return _mean(bool(r["success"]) for r in records)


@metric("spl", table="SPL")
def spl(records: Records) -> float:
    return _mean(episode_spl(r["success"], r["geodesic_distance"], r["path_length"]) for r in records)


@metric("collision_rate", table="collision rate")
def collision_rate(records: Records) -> float:
    return _mean(bool(r["collision"]) for r in records)


@metric("timeout_rate")
def timeout_rate(records: Records) -> float:
    return _mean(bool(r["timeout"]) for r in records)


@metric("error_rate")
def error_rate(records: Records) -> float:
    return _mean(r.get("error") is not None for r in records)


@metric("mean_steps")
def mean_steps(records: Records) -> float:
    return _mean(r["steps"] for r in records)


@metric("mean_wall_time_s")
def mean_wall_time(records: Records) -> float:
    return _mean(r["wall_time_s"] for r in records)


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson score interval for a success rate (default z)."""
    if n <= 0:
        return (float("nan"), float("nan"))
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in [0, {n}], got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # the bounds are exactly 0 and 1 at the extremes; say so rather than 0.9999999999999999
    return (0.0 if successes == 0 else max(0.0, centre - half), 1.0 if successes == n else min(1.0, centre + half))


def clustered_wilson_interval(successes, clusters, z: float = 1.959963984540054) -> tuple[float, float]:
    """95 % Wilson interval of a success rate whose episodes come in clusters (here: episodes that
    share a target), from the effective sample size n / deff.

    The Wilson interval treats every episode as independent, but a split's 100 episodes share some
    40 targets, and an agent tends to fail a hard target in all its episodes. The design effect deff
    is the cluster-robust variance of the success rate (between-cluster, with the k / (k - 1)
    correction) over the binomial one; it is never taken below 1 (the interval is never narrower
    than Wilson's), and is 1 where every episode succeeded or every one failed (no variance to
    compare). Kish's effective sample size with a Wilson interval, as in Korn & Graubard (1998)."""
    successes, clusters = [bool(s) for s in successes], list(clusters)
    n = len(successes)
    if n != len(clusters):
        raise ValueError(f"{n} successes but {len(clusters)} cluster labels")
    if n == 0:
        return (float("nan"), float("nan"))
    k_total = sum(successes)
    p = k_total / n
    groups: dict = {}
    for s, c in zip(successes, clusters):
        hit, size = groups.get(c, (0, 0))
        groups[c] = (hit + s, size + 1)
    k = len(groups)
    deff = 1.0
    if 0 < k_total < n and k > 1:
        robust = k / (k - 1) * sum((hit - p * size) ** 2 for hit, size in groups.values()) / n ** 2
        deff = max(1.0, robust / (p * (1 - p) / n))
    n_eff = n / deff
    if k_total in (0, n):
        return wilson_interval(k_total, n, z)
    # Wilson's formula with a fractional count: the same centre and width as for n_eff trials
    centre = (p + z * z / (2 * n_eff)) / (1 + z * z / n_eff)
    half = z * math.sqrt(p * (1 - p) / n_eff + z * z / (4 * n_eff * n_eff)) / (1 + z * z / n_eff)
    return (max(0.0, centre - half), min(1.0, centre + half))


def summarize(records: Records) -> dict:
    out = {name: fn(records) for name, fn in METRICS.items()}
    k = sum(bool(r["success"]) for r in records)
    lo, hi = wilson_interval(k, len(records))
    out.update(episodes=len(records), successes=k, success_ci95_low=lo, success_ci95_high=hi,
               errors=sum(r.get("error") is not None for r in records))
    return out
