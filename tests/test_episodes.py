"""Episodes: versioned, hashed, reachable, and a split that measures generalisation."""

from __future__ import annotations

import json
import math

import pytest

from factorynav.tasks import episodes as ep
from factorynav.tasks import factory_plan as fp
from factorynav.tasks.registration import TASKS


def test_file_is_versioned_and_hash_checks(episodes_payload):
    assert episodes_payload["format"] == ep.EPISODES_FORMAT
    assert episodes_payload["version"] == ep.EPISODES_VERSION
    assert ep.canonical_hash(episodes_payload) == episodes_payload["content_hash"]
    assert episodes_payload["plan_hash"] == fp.build_plan(0).content_hash


def test_tampered_file_is_rejected(tmp_path, episodes_payload):
    bad = json.loads(json.dumps(episodes_payload))
    bad["tasks"]["FactoryNav-Region1-v0"]["train"][0]["target"][0] += 1.0
    path = tmp_path / "episodes.json"
    path.write_text(json.dumps(bad))
    with pytest.raises(ep.EpisodeFileError, match="content hash mismatch"):
        ep.load(path)
    path.write_text("{not json")
    with pytest.raises(ep.EpisodeFileError, match="not valid JSON"):
        ep.load(path)
    with pytest.raises(ep.EpisodeFileError, match="not found"):
        ep.load(tmp_path / "missing.json")
    other = dict(episodes_payload, version=99)
    path.write_text(json.dumps(other))
    with pytest.raises(ep.EpisodeFileError, match="version"):
        ep.load(path)


def test_every_task_has_100_episodes_per_split(episodes_payload):
    assert set(episodes_payload["tasks"]) == set(TASKS)
    for tid in TASKS:
        for split in ep.SPLITS:
            eps = episodes_payload["tasks"][tid][split]
            assert len(eps) >= 100
            assert len({e["episode_id"] for e in eps}) == len(eps)


def test_target_sets_are_disjoint_and_large_enough(episodes_payload):
    assert ep.SPLITS == ("train", "validation", "heldout")
    for region, by_split in episodes_payload["targets"].items():
        sets = {split: {tuple(t["xy"]) for t in by_split[split]} for split in ep.SPLITS}
        ids = {split: {t["id"] for t in by_split[split]} for split in ep.SPLITS}
        for split in ep.SPLITS:
            assert len(sets[split]) >= 30, (region, split)
            for t in by_split[split]:
                assert fp.region_of(*t["xy"]) == int(region)
        for a, b in (("train", "validation"), ("train", "heldout"), ("validation", "heldout")):
            assert not sets[a] & sets[b], (region, a, b)
            assert not ids[a] & ids[b], (region, a, b)
            # targets 1.2 m apart across the splits too: no validation target sits on a held-out one
            assert min(math.dist(p, q) for p in sets[a] for q in sets[b]) >= 1.2 - 1e-6


def test_validation_episodes_never_share_a_target_with_the_scored_splits(episodes_payload):
    for tid in TASKS:
        val = {e["target_id"] for e in episodes_payload["tasks"][tid]["validation"]}
        scored = {e["target_id"] for s in ep.SCORED_SPLITS for e in episodes_payload["tasks"][tid][s]}
        assert len(episodes_payload["tasks"][tid]["validation"]) >= 50
        assert not val & scored, tid


def test_episodes_use_only_their_splits_targets(episodes_payload):
    ids = {split: {t["id"] for v in episodes_payload["targets"].values() for t in v[split]} for split in ep.SPLITS}
    for tid in TASKS:
        for split in ep.SPLITS:
            for e in episodes_payload["tasks"][tid][split]:
                assert e["target_id"] in ids[split]


def test_every_episode_is_reachable_for_the_robot(episodes_payload, occupancy):
    for tid, spec in TASKS.items():
        for split in ep.SPLITS:
            for e in episodes_payload["tasks"][tid][split]:
                s, t = e["start"][:2], e["target"]
                assert occupancy.clearance_at(*s) > fp.ROBOT_RADIUS + 0.05, e["episode_id"]
                assert occupancy.clearance_at(*t) > fp.ROBOT_RADIUS + 0.05, e["episode_id"]
                assert occupancy.reachable(s, t), e["episode_id"]
                path = e["shortest_path"]
                # the robot's whole footprint fits along the stored shortest path
                assert min(occupancy.min_clearance_along(p, q) for p, q in zip(path[:-1], path[1:])) \
                    > fp.ROBOT_RADIUS, e["episode_id"]
                assert e["geodesic_distance"] >= e["euclidean_distance"] - 1e-6
                if spec.region is not None:
                    assert e["start_region"] == e["target_region"] == spec.region
                    assert e["channels_crossed"] == []
                else:
                    assert e["start_region"] != e["target_region"]


def test_full_map_episodes_cross_two_or_three_channels_often(episodes_payload):
    for split in ep.SPLITS:
        eps = episodes_payload["tasks"][ep.FULL_TASK_ID][split]
        n_multi = sum(len(e["channels_crossed"]) >= 2 for e in eps)
        assert n_multi / len(eps) >= 0.4
        for e in eps:
            assert len(e["channels_crossed"]) == abs(e["start_region"] - e["target_region"])


def test_split_statistics_are_reported_side_by_side(episodes_payload):
    stats = episodes_payload["target_split_stats"]
    for region in ("region1", "region2", "region3", "region4"):
        tr = stats[region]["train"]
        for other in ("validation", "heldout"):
            ho = stats[region][other]
            # same spatial distribution: clearance and distance from the starts are alike
            assert abs(tr["clearance_m"]["mean"] - ho["clearance_m"]["mean"]) < 0.35
            assert abs(tr["grid_geodesic_from_starts_m"]["mean"] - ho["grid_geodesic_from_starts_m"]["mean"]) < 3.0


def test_straight_line_is_blocked_for_most_region_episodes(episodes_payload):
    for tid, spec in TASKS.items():
        if spec.region is None:
            continue
        eps = episodes_payload["tasks"][tid]["train"] + episodes_payload["tasks"][tid]["heldout"]
        assert sum(e["straight_line_blocked"] for e in eps) / len(eps) > 0.5


def test_generation_reproduces_the_shipped_file(episodes_payload):
    assert ep.generate()["content_hash"] == episodes_payload["content_hash"]


def test_episodes_for_rejects_bad_names():
    with pytest.raises(ValueError, match="accepted"):
        ep.episodes_for("FactoryNav-Region1-v0", "test")
    with pytest.raises(ValueError, match="no episodes for task"):
        ep.episodes_for("FactoryNav-Region9-v0", "train")
    assert math.isfinite(ep.episodes_for("FactoryNav-Full-v0", "heldout")[0]["geodesic_distance"])


def test_validation_pool_is_every_eligible_validation_pair_and_nothing_else(validation_pool_file, episodes_payload):
    pool = ep.load(validation_pool_file)  # a derived file that loads like any other
    assert pool["derived_from"] == episodes_payload["content_hash"] != pool["content_hash"]
    cfg = ep.GenerationConfig(**episodes_payload["generation"])
    for tid, by_split in pool["tasks"].items():
        assert list(by_split) == ["validation"], tid  # held-out and training targets never enter it
        eps = by_split["validation"]
        region = TASKS[tid].region
        targets = {t["id"] for r, v in episodes_payload["targets"].items()
                   if region is None or int(r) == region for t in v["validation"]}
        assert {e["target_id"] for e in eps} <= targets
        pairs = {(tuple(e["start"]), e["target_id"]) for e in eps}
        assert len(pairs) == len(eps) and len({e["episode_id"] for e in eps}) == len(eps)
        split = episodes_payload["tasks"][tid]["validation"]
        if region is None:
            assert len(eps) == ep.VALIDATION_POOL_FULL_MAP
            legs = [(e["start_region"], e["target_region"]) for e in eps]
            assert all(a != b for a, b in legs)
            counts = [legs.count(leg) for leg in set(legs)]
            assert len(counts) == 12 and max(counts) - min(counts) <= 4  # the ordered pairs of regions in turn
            continue
        # the population the split's 100 episodes were drawn from: it holds them all, and each
        # of its episodes passes the generation's own rules
        assert {(tuple(e["start"]), e["target_id"]) for e in split} <= pairs
        assert all(cfg.min_geodesic <= e["geodesic_distance"] <= cfg.max_region_geodesic
                   and e["start_region"] == e["target_region"] == region and not e["channels_crossed"] for e in eps)
        assert 350 < len(eps) <= 10 * 40
