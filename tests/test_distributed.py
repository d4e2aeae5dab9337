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
    # region 2 recognised for long, but far from the channel: a misrecognition, no hand-over
    events = [t.update(2, False, near=set()) for _ in range(4)]
    assert events == [None] * 4 and t.region == 1
    assert t.update(1, False) is None
    # near the channel, three frames in a row of region 2: hand over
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
    # region 4 is no neighbour of region 2: recognising it there is a misrecognition
    assert [t.update(4, False) for _ in range(6)] == [None] * 6 and t.route == [2]
    # region 3 recognised away from the 2-3 channel: still no re-plan
    assert [t.update(3, False, near=set()) for _ in range(6)] == [None] * 6 and t.route == [2]
    # near the channel to region 3, for long enough: the robot did cross; re-plan from there
    assert t.update(2, False) is None
    events = [t.update(3, False, near={3}) for _ in range(4)]
    assert events == [None, None, None, "replan"] and t.route == [3, 2] and t.region == 3


def _small_models(folder):
    import dataclasses

    import torch

    from factorynav.baselines.lstm_ppo.model import LocalRegionNet, NetConfig

    folder.mkdir(parents=True, exist_ok=True)
    cfg = NetConfig(rgb_embed=16, depth_embed=8, lstm_hidden=16)
    for r in (1, 2, 3, 4):
        torch.manual_seed(r)
        torch.save(dict(model=LocalRegionNet(cfg).state_dict(), config=dict(task=f"FactoryNav-Region{r}-v0",
                        net=dataclasses.asdict(cfg)), update=0, state={}), folder / f"region{r}.pt")
    return folder


class _SteerToTarget:
    """A stand-in region model: turn toward the (sub-)goal it is given and drive."""

    def reset(self):
        pass

    def act(self, obs):
        import numpy as np

        bearing = float(obs["target"][1])
        return np.array([0.6 if abs(bearing) < 0.5 else 0.1, np.clip(2.0 * bearing, -1.5, 1.5)], np.float32)


def test_distributed_agent_hands_over_through_a_channel_end_to_end(tmp_path):
    from factorynav.baselines.distributed.agent import DistributedLSTMPPOAgent
    from factorynav.benchmark.evaluate import run_episode
    from factorynav.tasks import episodes as ep
    from factorynav.tasks import make_env
    from factorynav.tasks.occupancy import occupancy_for

    base = ep.load()
    rec = ep.path_episode("cross-000", (-3.0, 15.0, 0.0), (3.5, 15.0, "cross-T0"), occupancy_for(0))
    assert rec["channels_crossed"] == ["channel_1_2"]
    path = tmp_path / "cross.json"
    ep.write(ep.derive(base, {ep.FULL_TASK_ID: {"train": [rec], "heldout": [rec]}}, purpose="hand-over test"), path)
    agent = DistributedLSTMPPOAgent(models=str(_small_models(tmp_path / "models")), region_source="true")
    env = make_env(ep.FULL_TASK_ID, split="heldout", max_episode_steps=200, episodes_path=str(path))
    try:
        # with the small (untrained) models the episode runs to its end without an error
        out = run_episode(env, agent, 0, 0)
        assert out["error"] is None and out["steps"] >= 1
        assert agent.events[0]["kind"] == "start" and agent.events[0]["route"] == [1, 2]
        # with steering stand-ins as region models, it crosses the channel, hands over and arrives
        agent.policies = {r: _SteerToTarget() for r in (1, 2, 3, 4)}
        out = run_episode(env, agent, 0, 0)
    finally:
        env.close()
    assert out["success"] and out["error"] is None, out
    (handover,) = [e for e in agent.events if e["kind"] == "handover"]
    assert handover["from_region"] == 1 and handover["region"] == 2 and handover["pose"][0] > 0


def test_distributed_agent_bad_input(tmp_path):
    from factorynav.baselines.distributed.agent import DistributedLSTMPPOAgent
    from factorynav.benchmark.agents import AgentError

    with pytest.raises(AgentError, match="region_source must be one of"):
        DistributedLSTMPPOAgent(region_source="gps")
    with pytest.raises(AgentError, match="no region model for region 1"):
        DistributedLSTMPPOAgent(models=str(tmp_path), region_source="true")
    models = _small_models(tmp_path / "m")
    with pytest.raises(AgentError, match="region classifier not found"):
        DistributedLSTMPPOAgent(models=str(models), classifier=str(tmp_path / "none.pt"))
    agent = DistributedLSTMPPOAgent(models=str(models), region_source="true")
    with pytest.raises(AgentError, match="needs a Localization"):
        agent.act({}, None)


def test_channel_check_picks_each_channel_job_once_and_rejects_bad_input(capsys):
    from factorynav.baselines.lstm_ppo import channel_check

    full, picked, transit = channel_check.channel_episodes(2)  # region 2: channels to regions 1 and 3
    cur = full["tasks"]["FactoryNav-Region2-v0"]["train"]
    assert len({cur[i]["episode_id"] for i in picked}) == len(picked) == 26
    assert len(transit) == 6  # 3 entry poses per channel, each to the other channel's sub-goal
    assert {cur[i]["target_id"] for i in transit} == {"R2-to-R1", "R2-to-R3"}
    assert channel_check.main(["--regions", "7"]) == 2
    assert "unknown regions [7]" in capsys.readouterr().err
    assert channel_check.main(["--regions", "1,2", "--checkpoint", "x.pt"]) == 2
    assert "give one region" in capsys.readouterr().err


def test_sampled_actions_are_seeded_and_greedy_ones_are_the_mean(tmp_path):
    import numpy as np

    from factorynav.benchmark.agents import AgentError, build_agent

    models = _small_models(tmp_path / "m")
    rng = np.random.default_rng(0)
    obs = {"rgb": rng.integers(0, 255, (48, 64, 3), dtype=np.uint8),
           "depth": rng.uniform(0.05, 10, (24, 32, 1)).astype(np.float32),
           "target": np.array([5.0, 0.3], np.float32), "prev_velocity": np.zeros(2, np.float32),
           "prev_reward": np.zeros(1, np.float32)}

    def actions(agent, seed):
        agent.reset(seed=seed)
        return np.stack([agent.act(obs) for _ in range(5)])

    greedy = build_agent("lstm_ppo", checkpoint=str(models / "region2.pt"))
    sampled = build_agent("lstm_ppo", checkpoint=str(models / "region2.pt"), sample=True)
    assert np.array_equal(actions(greedy, 1), actions(greedy, 2))  # the mean: no randomness
    assert np.array_equal(actions(sampled, 1), actions(sampled, 1))  # seeded
    assert not np.array_equal(actions(sampled, 1), actions(sampled, 2))
    assert not np.allclose(actions(sampled, 1), actions(greedy, 1))
    with pytest.raises(AgentError, match="sample must be true or false"):
        build_agent("lstm_ppo", sample="yes")
    with pytest.raises(AgentError, match="sample must be true or false"):
        build_agent("distributed_lstm_ppo", models=str(models), region_source="true", sample=1)


def test_replan_frames_is_an_agent_option(tmp_path):
    import numpy as np

    from factorynav.baselines.distributed.agent import DistributedLSTMPPOAgent
    from factorynav.benchmark.agents import Localization

    agent = DistributedLSTMPPOAgent(models=str(_small_models(tmp_path / "m")), region_source="true", replan_frames=4)
    obs = {"rgb": np.zeros((48, 64, 3), np.uint8), "depth": np.ones((24, 32, 1), np.float32),
           "target": np.array([7.0, 0.0], np.float32), "prev_velocity": np.zeros(2, np.float32),
           "prev_reward": np.zeros(1, np.float32)}
    agent.act(obs, Localization(pose=(-12.0, 12.0, 0.0), target=(5.0, 12.0)))
    assert agent.tracker.replan_frames == 4 and agent.tracker.route == [1, 2]


def _coloured_frames(n, seed):
    """Frames whose floor (the bottom rows) has the region's colour, the rest noise: a learnable toy."""
    import numpy as np

    rng = np.random.default_rng(seed)
    region = rng.integers(1, 5, n)
    rgb = rng.integers(0, 256, (n, 48, 64, 3), dtype=np.uint8)
    floor = np.array([[200, 60, 60], [60, 200, 60], [60, 60, 200], [200, 200, 60]], np.uint8)
    rgb[:, 30:] = floor[region - 1][:, None, None]
    depth = rng.uniform(0, 5, (n, 24, 32, 1)).astype(np.float16)
    return dict(rgb=rgb, depth=depth, region=region, episode=np.zeros(n, int))


def test_region_classifier_learns_keeps_the_best_validation_epoch_and_round_trips(tmp_path):
    import numpy as np
    import torch

    from factorynav.baselines.distributed import region_classifier as rc

    train, val = _coloured_frames(800, 0), _coloured_frames(200, 1)
    clf, report = rc.fit(train, val, epochs=4, lr=3e-3, log=lambda _: None)
    best = max(h["validation_accuracy"] for h in report["history"])
    assert report["validation"]["accuracy"] == best > 0.9  # the kept epoch is the best one on validation
    assert set(report["validation"]["per_region"]) == {"1", "2", "3", "4"}
    path = tmp_path / "clf.pt"
    rc.save(clf, report, path)
    again = rc.load(path)
    assert (again.recognise(val["rgb"], val["depth"]) == clf.recognise(val["rgb"], val["depth"])).all()
    assert np.isin(again.recognise(val["rgb"][:5], val["depth"][:5]), [1, 2, 3, 4]).all()
    # files that are not this version's classifier are refused with what to do
    torch.save({"model": {}, "embed_dim": 3, "hidden": 2, "fingerprint": "x"}, tmp_path / "old.pt")
    with pytest.raises(ValueError, match="is not a FactoryNav region classifier"):
        rc.load(tmp_path / "old.pt")
    torch.save({"format": rc.FORMAT, "version": 1, "model": {}}, tmp_path / "v1.pt")
    with pytest.raises(ValueError, match="version 1 region classifier.*refit"):
        rc.load(tmp_path / "v1.pt")
    torch.save({"format": rc.FORMAT, "version": rc.VERSION, "model": {"x": torch.zeros(1)}, "hidden": 128,
                "dropout": 0.2}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="do not fit the region classifier"):
        rc.load(tmp_path / "bad.pt")


def test_distributed_agent_recognises_with_the_classifier_it_is_given(tmp_path):
    from factorynav.baselines.distributed import region_classifier as rc
    from factorynav.baselines.distributed.agent import DistributedLSTMPPOAgent

    frames = _coloured_frames(800, 2)
    clf, report = rc.fit(frames, frames, epochs=4, lr=3e-3, log=lambda _: None)
    rc.save(clf, report, tmp_path / "clf.pt")
    agent = DistributedLSTMPPOAgent(models=str(_small_models(tmp_path / "m")), classifier=str(tmp_path / "clf.pt"))
    got = [agent.recognise({"rgb": frames["rgb"][i], "depth": frames["depth"][i]}, (0.0, 0.0, 0.0)) for i in range(40)]
    assert sum(g == r for g, r in zip(got, frames["region"][:40])) >= 36
