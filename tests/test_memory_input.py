"""The memory input of a student network: the scan of remembered depth points, the network that reads
it, the agents that compute it, and a DAgger pool that records it."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch

from factorynav.baselines.dagger import fitting
from factorynav.baselines.dagger import train as dagger
from factorynav.baselines.depth_memory import MemoryScan, scan_of_points
from factorynav.baselines.lstm_ppo import train as ppo_train
from factorynav.baselines.lstm_ppo.agent import LSTMEnsembleAgent, LSTMPPOAgent
from factorynav.baselines.lstm_ppo.model import MEMORY_KEY, LocalRegionNet, NetConfig, preprocess
from factorynav.baselines.reactive import CAMERA_FORWARD, camera_geometry, floor_depth
from factorynav.benchmark.agents import AgentError
from factorynav.tasks.observations import DEPTH_RANGE_M

TAN_COLS, TAN_ROWS = camera_geometry()


def _obs(wall_at: float | None = None, prev=(0.0, 0.0)) -> dict:
    """An empty floor, or a wall across the middle columns `wall_at` metres ahead of the camera."""
    d = np.tile(np.minimum(floor_depth(TAN_ROWS), DEPTH_RANGE_M)[:, None], (1, len(TAN_COLS)))
    if wall_at is not None:
        d[:, 12:20] = np.minimum(d[:, 12:20], wall_at)
    return dict(rgb=np.zeros((48, 64, 3), np.uint8), depth=d[..., None].astype(np.float32),
                target=np.float32([5.0, 0.0]), prev_velocity=np.float32(prev), prev_reward=np.zeros(1, np.float32))


def test_scan_beams_are_sectors_counter_clockwise_from_straight_ahead():
    beams = 24
    assert np.array_equal(scan_of_points(np.zeros((0, 2)), beams, 3.0), np.ones(beams, np.float32))
    pts = np.array([[1.5, 0.0], [0.0, 0.6], [-2.0, 0.0], [0.0, -9.0], [2.0, 0.05]])
    scan = scan_of_points(pts, beams, 3.0)
    assert scan[0] == pytest.approx(0.5)  # straight ahead, the nearer of the two points in that sector
    assert scan[6] == pytest.approx(0.2)  # 90 degrees left
    assert scan[12] == pytest.approx(2 / 3)  # behind
    assert scan[18] == 1.0  # right, but beyond reach
    assert (np.delete(scan, [0, 6, 12]) == 1.0).all()


def test_memory_scan_keeps_a_wall_after_it_has_left_the_view():
    memory = MemoryScan(24)
    first = memory(_obs(wall_at=1.0))
    assert first[0] == pytest.approx((1.0 + CAMERA_FORWARD) / 3.0, abs=0.02)
    for _ in range(10):  # turn left on the spot by 90 degrees; the camera now sees an empty floor
        scan = memory(_obs(prev=(0.0, math.pi / 2)))
    assert scan[18] == pytest.approx(first[0], abs=0.02)  # the wall is on the right now
    assert scan[0] == 1.0
    memory.reset()
    assert (memory(_obs()) == 1.0).all()
    # a short scan still remembers what it saw from beyond its reach: a wall seen 2 m ahead, then out of
    # view, reads within reach once the robot has driven towards where it stood
    near = MemoryScan(24, reach=1.0)
    assert (near(_obs(wall_at=1.8)) == 1.0).all()  # 2 m from the base: beyond reach, but kept
    for _ in range(10):  # drive 1.2 m straight at it, blind (the camera sees only floor)
        scan = near(_obs(prev=(1.2, 0.0)))
    assert scan[0] == pytest.approx(0.8, abs=0.03)
    with pytest.raises(ValueError, match="reach"):
        MemoryScan(24, reach=5.0)
    with pytest.raises(ValueError, match="at least 4 beams"):
        MemoryScan(2)


def test_network_shape_option_is_checked_and_a_missing_scan_is_named():
    for bad in (-1, 2, 1.5, True, 1000):
        with pytest.raises(ValueError, match="memory_beams"):
            NetConfig(memory_beams=bad)
    for bad in (0.0, 10.0, "1", True):
        with pytest.raises(ValueError, match="memory_reach"):
            NetConfig(memory_beams=24, memory_reach=bad)
    net = LocalRegionNet(NetConfig(memory_beams=24))
    assert net.lstm.input_size == LocalRegionNet().lstm.input_size + 24
    x = preprocess({k: v[None, None] for k, v in _obs().items()})
    with pytest.raises(ValueError, match=MEMORY_KEY):
        net.embed(x)


def test_agent_computes_the_scan_itself_and_it_changes_what_the_network_does(tmp_path):
    torch.manual_seed(0)
    net = LocalRegionNet(NetConfig(memory_beams=24)).eval()
    with torch.no_grad():  # make the memory input matter, so the test can see it used
        net.lstm.weight_ih_l0[:, -24:] *= 200
        net.mean.weight.mul_(100)
    near, far = LSTMPPOAgent.from_network(net), LSTMPPOAgent.from_network(net)
    a_near = [near.act(_obs(wall_at=0.5)) for _ in range(3)]
    a_far = [far.act(_obs()) for _ in range(3)]
    assert not np.allclose(a_near[-1], a_far[-1])
    near.reset()
    assert np.array_equal([near.act(_obs(wall_at=0.5)) for _ in range(3)], a_near)  # reset empties the memory
    ck = tmp_path / "m.pt"
    torch.save(dict(model=net.state_dict(), update=0, config=dict(task="FactoryNav-Region1-v0",
                                                        net=dataclasses.asdict(net.cfg))), ck)
    assert np.array_equal(LSTMPPOAgent(checkpoint=str(ck)).act(_obs(wall_at=0.5)), a_near[0])
    with pytest.raises(AgentError, match="memory scan"):
        LSTMEnsembleAgent(checkpoints=[str(ck), str(ck)])


def test_ppo_refuses_a_memory_network():
    with pytest.raises(ValueError, match="memory"):
        ppo_train.train(ppo_train.TrainConfig(net=NetConfig(memory_beams=24), run_dir="/nonexistent/never"))
    with pytest.raises(SystemExit):
        ppo_train.parse_config(["--net-memory-beams", "24"])


def test_dagger_option_sets_the_network_and_the_mirror_flips_the_scan():
    cfg = dagger.DaggerConfig(memory_beams=24, memory_reach=1.0)
    assert (cfg.net.memory_beams, cfg.net.memory_reach) == (24, 1.0)
    assert dagger.config_from_dict(dataclasses.asdict(cfg)) == cfg
    rng = np.random.default_rng(0)
    n = 5
    e = dict(rgb=rng.integers(0, 255, (n, 48, 64, 3), dtype=np.uint8), depth=rng.random((n, 24, 32, 1)).astype(np.float16),
             target=rng.random((n, 2)).astype(np.float32), prev_velocity=rng.random((n, 2)).astype(np.float32),
             prev_reward=rng.random((n, 1)).astype(np.float32), label=rng.random((n, 2)).astype(np.float32))
    e[MEMORY_KEY] = rng.random((n, 24)).astype(np.float32)
    m = fitting.mirrored(e)
    assert np.array_equal(m[MEMORY_KEY][:, 0], e[MEMORY_KEY][:, 0])  # straight ahead stays
    assert np.array_equal(m[MEMORY_KEY][:, 6], e[MEMORY_KEY][:, 18])  # left becomes right
    # the fit reads the scan: with another scan, the same weights and batches give another loss
    losses = []
    for scan in (e[MEMORY_KEY], e[MEMORY_KEY], 1 - e[MEMORY_KEY]):
        torch.manual_seed(0)
        net = LocalRegionNet(cfg.net).eval()
        losses.append(fitting.fit(net, torch.optim.Adam(net.parameters()), [dict(e, **{MEMORY_KEY: scan})] * 2,
                                  dataclasses.replace(cfg, batch_episodes=2, fit_samples_per_round=20, epochs_per_round=1),
                                  np.random.default_rng(1)))
    assert losses[0] == losses[1] != losses[2]


def test_tiny_memory_run_records_the_scan_and_is_kept_out_of_the_fig1_models(tmp_path):
    from factorynav.baselines.dagger.agent import DAGGER_MODELS_DIR, LSTMDaggerAgent

    cfg = dagger.DaggerConfig(task="FactoryNav-Region1-v0", rounds=2, expert_episodes=3, episodes_per_round=2,
                              check_episodes=1, validation_episodes=1, min_rounds=0, max_episode_steps=40,
                              workers=1, memory_beams=16, run_dir=str(tmp_path / "run"), wandb_mode="disabled")
    dagger.train(cfg)
    pool = dagger._load_round(tmp_path / "run" / "data" / "round_01")
    scan = np.concatenate([e[MEMORY_KEY] for e in pool])
    assert scan.shape[1] == 16 and (scan <= 1).all() and (scan < 1).any()  # it saw something on its way
    with pytest.raises(ValueError, match="memory_beams 16.*not the Fig. 1 network"):
        dagger.ship(tmp_path / "run")  # lstm_dagger's folder, the default
    assert not (DAGGER_MODELS_DIR / "region1" / "meta.json").read_text().count("memory_beams")
    meta = dagger.ship(tmp_path / "run", tmp_path / "models")
    assert meta["task"] == "FactoryNav-Region1-v0"
    assert "memory input" in (tmp_path / "models" / "README.md").read_text()
    agent = LSTMDaggerAgent(checkpoint=str(tmp_path / "models" / "region1.pt"))
    assert agent.net.cfg.memory_beams == 16
    plain = tmp_path / "models" / "region2"
    plain.mkdir()
    (plain / "meta.json").write_text(json.dumps({"task": "FactoryNav-Region2-v0"}))  # a Fig. 1 model's record
    with pytest.raises(ValueError, match="other kind of network"):
        dagger.ship(tmp_path / "run", tmp_path / "models")
