"""Training episodes for the local region models (derived episode files; the benchmark's are untouched).

A region model of the distributed agent must do two jobs the benchmark's region tasks never ask
for: drive from wherever it is to a channel of its region (a sub-goal just past the doorway), and
start where the previous model handed over (just inside a doorway, facing into the region). So its
training episodes are the region's training targets *plus* those channel jobs:

* starts: the region's 10 start poses, and 3 entry poses per channel (1 m inside, yaw ±0.4 rad);
* targets: the region's 40 training targets, and per channel a sub-goal 1 m past the doorway;
* every reachable (start, target) pair, and "late starts" on its shortest path 3 m and 6 m
  (geodesic) before the target, facing along the path: the same targets from nearer, so that a
  fresh policy meets arrivals early (with only the full episodes, 55 % of region 1's first 86 k
  steps ended in collisions and 9 % in arrivals);
* the channel episodes are repeated so that they are `channel_share` of what is sampled (a
  quarter by default, as the shipped models were trained);
* optionally (`extra_starts` N, inside the protocol: only training targets are driven to) N more
  start poses drawn by the episodes file's start rule (clearance, 3 m spacing) with a
  random heading: the same 40 targets approached from N more places, so the model
  meets the region's corners from more sides than the 10 starts' routes pass them;
* optionally (`borrow_share` s, inside the protocol: other regions' *training* targets are
  training data of the benchmark too) the other three regions' plain training episodes (their
  10 starts to their 40 training targets, with late starts), a fixed random draw of them sized
  so that they are the share s of the file's training episodes: the same navigation skill
  practised around 120 more targets, in other rooms; the region's validation split still
  decides, and its held-out split is untouched;
* optionally (`extra_targets` N, a study of how success on new targets grows with the number of
  training targets, not the benchmark's protocol): N more targets drawn by the episodes file's own
  rule (clearance, spacing) and kept as far from *every* split's targets as those are from each
  other, so none lies nearer a held-out or validation target than the training targets do.

The held-out split is the benchmark's held-out split of the region, unchanged, so the held-out
success that decides when training stops is measured with the benchmark's own episodes. A second
builder makes the trivial variant used by the learning test: the target in view, 2.5 m away.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from factorynav.tasks import episodes as ep
from factorynav.tasks import factory_plan as fp
from factorynav.tasks.occupancy import occupancy_for, path_length

LATE_START_REMAINING_M = (3.0, 6.0)
SUBGOAL_DEPTH_M = 1.0  # a channel sub-goal lies this far past the doorway, inside the next region
ENTRY_DEPTH_M = 1.0
ENTRY_YAW_JITTER = (-0.4, 0.0, 0.4)
CHANNEL_SHARE = 0.25
EXTRA_TARGETS_STREAM = 3  # the rng stream of extra targets, apart from the episodes file's own draws
EXTRA_STARTS_STREAM = 4
BORROW_STREAM = 5
MAX_BORROW_SHARE = 0.75  # beyond it the region's own episodes would be a small minority of what is sampled
EXTRA_TARGET_TRIES = 40000


def channel_subgoal(channel: fp.ChannelSpec, into_region: int) -> tuple[float, float]:
    """Where a region model is sent to hand over into `into_region` (shared with the distributed agent)."""
    return channel.mouth(into_region, SUBGOAL_DEPTH_M)


def entry_poses(channel: fp.ChannelSpec, region: int) -> list[tuple[float, float, float]]:
    x, y = channel.mouth(region, ENTRY_DEPTH_M)
    yaw = math.atan2(y - channel.center[1], x - channel.center[0])
    return [(round(x, 3), round(y, 3), round(yaw + j, 4)) for j in ENTRY_YAW_JITTER]


def region_channels(region: int) -> list[fp.ChannelSpec]:
    return [c for c in fp.CHANNELS if region in c.regions]


def extra_training_targets(base: dict, occ, region: int, n: int) -> list[tuple[float, float, str]]:
    """n targets beyond the split's, placed like the split's and at least the split's own spacing
    from every target of every split (and as far from the starts); the same n always gives the
    same targets, and a region with no room for n says how many fit."""
    g = ep.GenerationConfig(**base["generation"])  # the file records the config it was generated with
    split_targets = [tuple(t["xy"]) for split in ep.SPLITS for t in base["targets"][str(region)][split]]
    starts = [tuple(s[:2]) for s in base["starts"][str(region)]]
    rng = np.random.default_rng([g.seed, region, EXTRA_TARGETS_STREAM])
    try:
        pts = ep.sample_points(rng, occ, fp.REGION_BY_INDEX[region], n, g.target_clearance, g.target_spacing,
                               keep_away=[(split_targets, g.target_spacing), (starts, g.min_target_start_distance)],
                               main_component=ep.reachable_component(occ), tries=EXTRA_TARGET_TRIES)
    except RuntimeError as e:
        raise ValueError(f"extra_targets={n} does not fit region {region} at the splits' spacing "
                         f"({g.target_spacing} m): {e}") from None
    return [(x, y, f"R{region}-X{k:02d}") for k, (x, y) in enumerate(pts)]


def extra_start_poses(base: dict, occ, region: int, n: int) -> list[tuple[float, float, float]]:
    """n start poses beyond the region's 10, placed by the episodes file's start rule (clearance,
    3 m apart and from the 10) with a uniform heading; the same n always gives the same poses.
    Unlike the 10 they may lie near a target of any split: a start is only where a training
    episode begins, and the curriculum drops episodes shorter than 1.5 m."""
    g = ep.GenerationConfig(**base["generation"])
    starts = [tuple(s[:2]) for s in base["starts"][str(region)]]
    rng = np.random.default_rng([g.seed, region, EXTRA_STARTS_STREAM])
    try:
        pts = ep.sample_points(rng, occ, fp.REGION_BY_INDEX[region], n, g.start_clearance, 3.0,
                               keep_away=[(starts, 3.0)],
                               main_component=ep.reachable_component(occ), tries=EXTRA_TARGET_TRIES)
    except RuntimeError as e:
        raise ValueError(f"extra_starts={n} does not fit region {region} at the starts' spacing (3 m): {e}") from None
    yaws = rng.uniform(-math.pi, math.pi, size=n)
    return [(x, y, round(float(a), 4)) for (x, y), a in zip(pts, yaws)]


def check_extra_options(task: str, episodes_path: str | None, extra_targets: int = 0, extra_starts: int = 0,
                        borrow_share: float = 0.0) -> None:
    """A command line's --extra-targets / --extra-starts / --borrow-share, checked before any
    training starts: a ValueError that says what was wrong and what is accepted."""
    from factorynav.baselines.lstm_ppo.agent import task_region  # the agent module loads torch

    region = task_region(task)
    _check_counts(extra_targets, extra_starts, flags=True)
    _check_share(borrow_share, flags=True)
    given = [f"--{name.replace('_', '-')} {n}" for name, n in (("extra_targets", extra_targets),
                                                               ("extra_starts", extra_starts),
                                                               ("borrow_share", borrow_share)) if n]
    if not given:
        return
    if region is None or episodes_path:
        got = f"--episodes-path {episodes_path}" if episodes_path else f"--task {task}"
        raise ValueError(f"{' and '.join(given)}: adds to a region task's own curriculum, so it takes a region task "
                         f"(FactoryNav-Region1-v0 ... Region4-v0) and no --episodes-path, got {got}")
    base = ep.load()
    occ = occupancy_for(base["generation"]["plan_seed"])
    if extra_targets:
        extra_training_targets(base, occ, region, extra_targets)
    if extra_starts:
        extra_start_poses(base, occ, region, extra_starts)


def _check_counts(extra_targets, extra_starts, flags: bool = False) -> None:
    for name, n in (("extra_targets", extra_targets), ("extra_starts", extra_starts)):
        if not (isinstance(n, int) and n >= 0):
            shown = f"--{name.replace('_', '-')}" if flags else name
            raise ValueError(f"{shown} must be a whole number >= 0 (0: none beyond the episodes file's), got {n!r}")


def curriculum_file_name(extra_targets: int = 0, extra_starts: int = 0, borrow_share: float = 0.0) -> str:
    """One file per curriculum, so a resume with other options never reuses a stale one."""
    tags = (f"_extra{extra_targets}" if extra_targets else "") + (f"_starts{extra_starts}" if extra_starts else "") + (
        f"_borrow{borrow_share:g}" if borrow_share else "")
    return f"training_episodes{tags}.json"


def region_curriculum(region: int, base_path=ep.DEFAULT_EPISODES_PATH, channel_share: float = CHANNEL_SHARE,
                      extra_targets: int = 0, extra_starts: int = 0, borrow_share: float = 0.0) -> dict:
    if not 0 < channel_share < 1:
        raise ValueError(f"channel_share must lie strictly between 0 and 1, got {channel_share}")
    _check_counts(extra_targets, extra_starts)
    base = ep.load(base_path)
    occ = occupancy_for(base["generation"]["plan_seed"])
    task_id = ep.task_id_for_region(region)
    starts = [tuple(s) for s in base["starts"][str(region)]]
    if extra_starts:
        starts += extra_start_poses(base, occ, region, extra_starts)
    entries = [p for c in region_channels(region) for p in entry_poses(c, region)]
    targets = [(*t["xy"], t["id"]) for t in base["targets"][str(region)]["train"]]
    if extra_targets:
        targets += extra_training_targets(base, occ, region, extra_targets)
    subgoals = []
    for c in region_channels(region):
        other = c.regions[0] if c.regions[1] == region else c.regions[1]
        subgoals.append((*channel_subgoal(c, other), f"R{region}-to-R{other}", {region, other}))

    plain, channel = [], []
    for s in starts + entries:
        tree = ep.PathTree(occ, s)
        plain += plain_episodes(region, s, targets, occ, tree, first_index=len(plain))
        for x, y, tid, allowed in subgoals:
            if math.dist(s[:2], (x, y)) < 2.5:
                continue  # an entry pose right beside the doorway it came through
            rec = ep.path_episode(f"R{region}-sub-{len(channel):04d}", s, (x, y, tid), occ, tree)
            if rec and set(rec_regions(rec)) <= allowed:
                channel.append(rec)
    if not channel:
        raise RuntimeError(f"no channel sub-goal is reachable in region {region}")
    repeat = max(1, round(channel_share / (1 - channel_share) * len(plain) / len(channel)))
    train = plain + [dict(r, episode_id=f"{r['episode_id']}-rep{k}") for k in range(repeat) for r in channel]
    borrowed = borrowed_episodes(base, occ, region, borrow_share, len(train)) if borrow_share else []
    tasks = {task_id: {"train": train + borrowed, "validation": ep.episodes_for(task_id, "validation", base_path)}}
    extra = (f" + {extra_targets} extra targets" if extra_targets else "") + (
        f", {extra_starts} extra starts" if extra_starts else "")
    lent = f" + {len(borrowed)} of the other regions' training episodes" if borrowed else ""
    return ep.derive(base, tasks, purpose=f"lstm_ppo training curriculum for region {region}: training "
                     f"targets{extra} + channel sub-goals ({len(plain)} + {len(channel)}x{repeat} episodes){lent}")


def plain_episodes(region: int, start, targets, occ, tree, first_index: int = 0) -> list[dict]:
    """From one start to each target that lies in `region` by a path that stays there, with its
    late starts; episode ids count on from `first_index`."""
    out = []
    for x, y, tid in targets:
        rec = ep.path_episode(f"R{region}-cur-{first_index + len(out):04d}", start, (x, y, tid), occ, tree)
        if rec and rec["geodesic_distance"] >= 1.5 and set(rec_regions(rec)) == {region}:
            out.append(rec)
            for remaining in LATE_START_REMAINING_M:
                late = late_start(rec, remaining, f"R{region}-cur-{first_index + len(out):04d}", occ)
                if late:
                    out.append(late)
    return out


def borrowed_episodes(base: dict, occ, region: int, share: float, own: int) -> list[dict]:
    """A fixed draw of the other regions' plain training episodes, so many that they make up
    `share` of `own` + them; a share that asks for more than there are says how many there are."""
    _check_share(share)
    pool = _others_plain_episodes(base, occ, region)
    want = round(share / (1 - share) * own)
    if want > len(pool):
        raise ValueError(f"borrow_share={share} asks for {want} borrowed episodes beside region {region}'s {own}; "
                         f"the other regions have {len(pool)} (at most share {len(pool) / (len(pool) + own):.2f})")
    g = ep.GenerationConfig(**base["generation"])
    picks = np.random.default_rng([g.seed, region, BORROW_STREAM]).permutation(len(pool))[:want]
    return [pool[i] for i in sorted(picks)]


_OTHERS_CACHE: dict[tuple[str, int], list[dict]] = {}


def _others_plain_episodes(base: dict, occ, region: int) -> list[dict]:
    """Every plain training episode of the regions other than `region` (cached per episodes file:
    the paths take seconds)."""
    key = (base["content_hash"], region)
    if key not in _OTHERS_CACHE:
        pool = []
        for other in sorted(fp.REGION_BY_INDEX):
            if other == region:
                continue
            targets = [(*t["xy"], t["id"]) for t in base["targets"][str(other)]["train"]]
            for s in base["starts"][str(other)]:
                pool += plain_episodes(other, tuple(s), targets, occ, ep.PathTree(occ, tuple(s)),
                                       first_index=len(pool))
        _OTHERS_CACHE[key] = pool
    return _OTHERS_CACHE[key]


def _check_share(share, flags: bool = False) -> None:
    if not (isinstance(share, (int, float)) and 0 <= share <= MAX_BORROW_SHARE):
        raise ValueError(f"{'--borrow-share' if flags else 'borrow_share'} must lie in [0, {MAX_BORROW_SHARE}] (0: the region's own training targets "
                         f"only; 0.5: as many of the other regions' episodes as its own), got {share!r}")


def late_start(rec: dict, remaining: float, ep_id: str, occ) -> dict | None:
    """The episode `rec` started on its own shortest path, `remaining` metres (geodesic) before the
    target; the rest of a shortest path is a shortest path, so no search is needed."""
    path = [tuple(p) for p in rec["shortest_path"]]
    if path_length(path) < remaining + 1.5:
        return None
    acc = 0.0
    for i in range(len(path) - 1, 0, -1):  # walk back from the target
        seg = math.dist(path[i - 1], path[i])
        if acc + seg >= remaining:
            t = (remaining - acc) / seg
            x = path[i][0] + (path[i - 1][0] - path[i][0]) * t
            y = path[i][1] + (path[i - 1][1] - path[i][1]) * t
            yaw = math.atan2(path[i][1] - y, path[i][0] - x)
            rest = [(round(x, 3), round(y, 3))] + path[i:]
            out = ep._episode_record(ep_id, (round(x, 3), round(y, 3), round(yaw, 4)),
                                     (*rec["target"], rec["target_id"]), rest, occ)
            return out if occ.clearance_at(x, y) >= 0.35 else None
        acc += seg
    return None


def rec_regions(rec: dict) -> list[int]:
    return [rec["start_region"], rec["target_region"], *(
        r for name in rec["channels_crossed"] for r in map(int, name.split("_")[1:]))]


def target_in_view(region: int = 2, episodes: int = 40, distance: float = 2.5, max_bearing: float = 0.6,
                   seed: int = 0, base_path=ep.DEFAULT_EPISODES_PATH) -> dict:
    """The trivial variant: open floor, the target `distance` m away within ±`max_bearing` rad of the heading."""
    base = ep.load(base_path)
    occ = occupancy_for(base["generation"]["plan_seed"])
    rng = np.random.default_rng(seed)
    x0, y0, x1, y1 = fp.REGION_BY_INDEX[region].bounds
    split_eps: dict[str, list] = {split: [] for split in ep.SPLITS}
    for split, eps in split_eps.items():
        while len(eps) < episodes:
            x, y = rng.uniform(x0 + 2, x1 - 2), rng.uniform(y0 + 2, y1 - 2)
            yaw = rng.uniform(-math.pi, math.pi)
            b = yaw + rng.uniform(-max_bearing, max_bearing)
            tx, ty = x + distance * math.cos(b), y + distance * math.sin(b)
            if min(occ.clearance_at(x, y), occ.clearance_at(tx, ty)) < 1.2 or not occ.line_of_sight((x, y), (tx, ty)):
                continue
            rec = ep.path_episode(f"view-{split}-{len(eps):03d}", (round(x, 3), round(y, 3), round(yaw, 4)),
                                  (round(tx, 3), round(ty, 3), f"view-{split}-T{len(eps):03d}"), occ)
            if rec and rec["target_region"] == region:
                eps.append(rec)
    return ep.derive(base, {ep.task_id_for_region(region): split_eps},
                     purpose=f"trivial variant: target in view {distance} m ahead (learning test)")


def write(payload: dict, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return ep.write(payload, path)
