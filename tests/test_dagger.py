"""The teacher-student recipe: the cost-to-go expert, the DAgger fit, and a tiny end-to-end run."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import re
import shutil
import time

import numpy as np
import pytest
import torch

from factorynav.baselines.dagger import fitting
from factorynav.baselines.dagger import train as dagger
from factorynav.baselines.dagger.expert import CostToGoExpert
from factorynav.baselines.lstm_ppo.model import LocalRegionNet, preprocess
from factorynav.baselines.oracle import ClearancePlanner
from factorynav.tasks import episodes as ep
from factorynav.tasks.robot import ACTION_HIGH, ACTION_LOW


@pytest.fixture(scope="module")
def expert(occupancy):
    return CostToGoExpert(occupancy)


def _poses_along(episode, every_m=2.0):
    """Poses on an episode's shortest path, facing along it."""
    path = episode["shortest_path"]
    out = []
    for (ax, ay), (bx, by) in zip(path[:-1], path[1:]):
        seg = math.dist((ax, ay), (bx, by))
        yaw = math.atan2(by - ay, bx - ax)
        for t in np.arange(0.5, seg, every_m):
            out.append((ax + (bx - ax) * t / seg, ay + (by - ay) * t / seg, yaw))
    return out


def test_expert_heads_where_the_oracle_planner_goes(expert, occupancy):
    """At poses on the way, the expert aims down the oracle's own replanned path, and closer to the target."""
    planner = ClearancePlanner(occupancy)
    agree, n = 0, 0
    for e in ep.episodes_for("FactoryNav-Region1-v0", "train")[:12]:
        field = expert.field(e["target"])
        for x, y, _yaw in _poses_along(e)[:4]:
            if occupancy.clearance_at(x, y) < 0.4:
                continue
            plan = planner.plan((x, y), e["target"])
            # the oracle's direction: towards its path point 0.6 m ahead
            acc, ref = 0.0, plan[-1]
            for p, q in zip(plan[:-1], plan[1:]):
                seg = math.dist(p, q)
                if acc + seg >= 0.6:
                    t = (0.6 - acc) / seg
                    ref = (p[0] + (q[0] - p[0]) * t, p[1] + (q[1] - p[1]) * t)
                    break
                acc += seg
            ax, ay = expert.aim_point(x, y, e["target"])
            d_exp, d_ref = math.atan2(ay - y, ax - x), math.atan2(ref[1] - y, ref[0] - x)
            diff = abs((d_exp - d_ref + math.pi) % (2 * math.pi) - math.pi)
            agree += diff < math.radians(45)
            n += 1
            # the aim point is nearer the target in cost-to-go, and reachable in a straight line
            assert field.dist[occupancy._flat((ax, ay))] < field.dist[occupancy._flat((x, y))]
            assert occupancy.min_clearance_along((x, y), (ax, ay)) >= 0.3
    assert n >= 30 and agree / n >= 0.9, (agree, n)


def test_cautious_expert_slows_only_near_obstacles(expert, occupancy):
    """`slow_clearance` cuts the speed label where the robot is close to an obstacle and leaves it
    unchanged in the open; the turn label never changes."""
    cautious = CostToGoExpert(occupancy, slow_clearance=0.5)
    e = ep.episodes_for("FactoryNav-Region1-v0", "train")[0]
    rng = np.random.default_rng(1)
    near = far = 0
    while near < 20 or far < 20:
        x, y, yaw = rng.uniform(-24, -1), rng.uniform(1, 24), rng.uniform(-3, 3)
        c = occupancy.clearance_at(x, y)
        if c < 0.25:
            continue
        a, b = expert.action(x, y, yaw, e["target"]), cautious.action(x, y, yaw, e["target"])
        assert b[1] == a[1]
        if c >= 0.5:
            assert b[0] == a[0]
            far += 1
        elif c <= 0.4 and a[0] > 0.1:
            assert 0.4 * a[0] <= b[0] < 0.8 * a[0], (c, a, b)
            near += 1


def test_turn_then_go_expert_stops_at_a_smaller_heading_error_and_turns_alike(expert, occupancy):
    """`stop_heading_error` 0.35 rad: no speed at all beyond 20 degrees off the aim point, and less
    speed below; the turn label never changes. The DAgger option refuses a heading error out of (0, pi]."""
    sharp = CostToGoExpert(occupancy, stop_heading_error=0.35)
    e = ep.episodes_for("FactoryNav-Region1-v0", "train")[0]
    poses = [(x, y, yaw) for x, y, _ in _poses_along(e, every_m=1.0) for yaw in np.linspace(-math.pi, math.pi, 9)]
    stopped = slower = 0
    for x, y, yaw in poses:
        a, b = expert.action(x, y, yaw, e["target"]), sharp.action(x, y, yaw, e["target"])
        err = abs(expert.heading_error(x, y, yaw, e["target"]))
        assert b[1] == a[1] and b[0] <= a[0]
        if err >= 0.35:
            assert b[0] == 0
            stopped += a[0] > 0
        elif a[0] > 0:
            assert b[0] < a[0]
            slower += 1
    assert stopped >= 3 and slower >= 3, (stopped, slower)
    for bad in ("0", "3.5"):
        with pytest.raises(SystemExit):
            dagger.main(["--expert-stop-heading-error", bad, "--run-dir", "/nonexistent"])


def test_expert_labels_any_pose_fast(expert, occupancy):
    e = ep.episodes_for("FactoryNav-Region2-v0", "train")[0]
    expert.field(e["target"])  # one Dijkstra per target, then lookups
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = 1.0, 1.0, 23.0, 23.0
    poses = [(rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-3, 3)) for _ in range(600)]
    t = time.perf_counter()
    actions = [expert.action(x, y, yaw, e["target"]) for x, y, yaw in poses]
    rate = len(poses) / (time.perf_counter() - t)
    assert rate >= 250, f"{rate:.0f} labels/s"
    a = np.stack(actions)
    assert a.shape == (600, 2) and np.isfinite(a).all()
    assert (a[:, 0] >= 0).all() and (a[:, 0] <= 1).all() and (np.abs(a[:, 1]) <= 1.5).all()


def _fake_episode(rng, n):
    return dict(rgb=rng.integers(0, 255, (n, 48, 64, 3), dtype=np.uint8),
                depth=rng.random((n, 24, 32, 1)).astype(np.float16),
                target=rng.random((n, 2)).astype(np.float32), prev_velocity=rng.random((n, 2)).astype(np.float32),
                prev_reward=rng.random((n, 1)).astype(np.float32), label=rng.random((n, 2)).astype(np.float32))


def test_fit_windows_equal_one_unroll_of_each_episode():
    """Batching, padding and truncated windows give the same per-step predictions as unrolling each
    episode alone from a zero state (so the CNNs only see real steps and nothing leaks across rows)."""
    rng = np.random.default_rng(0)
    pool = [_fake_episode(rng, n) for n in (7, 40, 13, 29)]
    net = LocalRegionNet().eval()
    with torch.no_grad():
        ref = []
        for e in pool:
            x = preprocess({k: e[k][:, None] for k in fitting.OBS_KEYS})
            feat, _ = net.unroll(x, torch.zeros(len(e["label"]), 1, dtype=torch.bool), net.initial_state(1))
            ref.append(torch.tanh(net.mean(feat[:, 0])))
        got = torch.cat([p for p, *_ in fitting._windows(net, pool, window=8)])
    # windows are time-major across the batch; compare as sets of rows per episode
    order = [(j, t) for t0 in range(0, 40, 8) for j, e in enumerate(pool) for t in range(t0, min(t0 + 8, len(e["label"])))]
    by_episode = {j: [] for j in range(len(pool))}
    for (j, _t), row in zip(order, got):
        by_episode[j].append(row)
    for j, e in enumerate(pool):
        assert torch.allclose(torch.stack(by_episode[j]), ref[j], atol=1e-5)


def test_fit_reduces_disagreement():
    rng = np.random.default_rng(1)
    pool = [_fake_episode(rng, int(n)) for n in rng.integers(10, 60, 12)]
    for e in pool:  # a learnable label: the expert always says "0.75 m/s, turn left 0.6 rad/s"
        e["label"] = np.tile(np.float32([0.75, 0.6]), (len(e["label"]), 1))
    torch.manual_seed(0)
    net = LocalRegionNet().eval()
    cfg = dagger.DaggerConfig(epochs_per_round=20, batch_episodes=4, fit_samples_per_round=10**6, lr=5e-3)
    before = fitting.disagreement(net, pool, cfg)
    fitting.fit(net, torch.optim.Adam(net.parameters(), lr=cfg.lr), pool, cfg, rng)
    after = fitting.disagreement(net, pool, cfg)
    assert after < 0.5 * before, (before, after)


def test_mirrored_episode_flips_the_pictures_and_every_signed_turn():
    rng = np.random.default_rng(2)
    e = _fake_episode(rng, 9)
    e["target"][:, 1] -= 0.5  # bearings of both signs
    m = fitting.mirrored(e)
    assert np.array_equal(m["rgb"][:, :, 0], e["rgb"][:, :, -1]) and np.array_equal(m["depth"][:, :, 3], e["depth"][:, :, -4])
    for k in ("target", "prev_velocity", "label"):  # distance and speed kept, bearing and turn negated
        assert np.array_equal(m[k][:, 0], e[k][:, 0]) and np.array_equal(m[k][:, 1], -e[k][:, 1])
    assert np.array_equal(m["prev_reward"], e["prev_reward"])  # eq. 2 sees the turn rate squared
    twice = fitting.mirrored(m)
    assert all(np.array_equal(twice[k], e[k]) for k in e)
    # fitting with the augmentation draws from the RNG; without it the draws (and so old runs) are unchanged
    net = LocalRegionNet().eval()
    cfg = dagger.DaggerConfig(batch_episodes=2, fit_samples_per_round=20, epochs_per_round=1)
    r1, r2 = np.random.default_rng(0), np.random.default_rng(0)
    fitting.fit(net, torch.optim.Adam(net.parameters()), [e, e], cfg, r1)
    fitting._batches([e, e], cfg, r2)
    assert r1.random() == r2.random()
    fitting.fit(net, torch.optim.Adam(net.parameters()), [e, e], dataclasses.replace(cfg, mirror=True), r1)
    fitting._batches([e, e], cfg, r2)
    assert r1.random() != r2.random()



def _assert_option_changes_the_fit_only_when_on(pool: list[dict], off: float = 0.0, **option) -> None:
    """Off (the value `off`) twice gives the same loss bit for bit; on, another finite one (from the same
    weights and RNG)."""
    (name, value), = option.items()
    cfg = dagger.DaggerConfig(batch_episodes=2, fit_samples_per_round=20, epochs_per_round=1)
    losses = []
    for v in (off, off, value):
        torch.manual_seed(0)
        net = LocalRegionNet().eval()
        losses.append(fitting.fit(net, torch.optim.Adam(net.parameters()), pool,
                                  dataclasses.replace(cfg, **{name: v}), np.random.default_rng(1)))
    assert losses[0] == losses[1] != losses[2] and math.isfinite(losses[2])


def test_camera_jitter_shifts_and_tints_each_episode_consistently_and_leaves_depth_values_alone():
    rng = np.random.default_rng(4)
    a, b = _fake_episode(rng, 6), _fake_episode(rng, 4)
    spans = [(0, 1, 5), (1, 0, 4)]  # a window: steps 1-4 of episode 0, then steps 0-3 of episode 1
    rgb, depth = (fitting.gather([a, b], spans, k) for k in ("rgb", "depth"))
    same = [(0, 0, np.ones(3, np.float32))] * 2
    r, d = fitting.jittered_frames(rgb, depth, spans, same)
    assert np.array_equal(r, rgb) and np.array_equal(d, depth)
    # episode 0 moves down one depth pixel (two RGB pixels), edges repeated; episode 1 left, and tinted
    jitter = [(1, 0, np.ones(3, np.float32)), (0, -1, np.float32([0.5, 1.0, 2.0]))]
    r, d = fitting.jittered_frames(rgb, depth, spans, jitter)
    assert np.array_equal(d[:4, 1:], depth[:4, :-1]) and np.array_equal(d[:4, 0], depth[:4, 0])
    assert np.array_equal(r[:4, 2:], rgb[:4, :-2]) and np.array_equal(r[:4, 1], rgb[:4, 0])
    assert np.array_equal(d[4:, :, :-1], depth[4:, :, 1:])
    shifted = rgb[4:, :, 2:].astype(np.float32) * np.float32([0.5, 1.0, 2.0])
    assert np.array_equal(r[4:, :, :-2], np.clip(shifted, 0, 255).astype(np.uint8))
    assert set(np.unique(d)) <= set(np.unique(depth))  # distances are moved, never rescaled
    assert r.dtype == rgb.dtype and np.array_equal(rgb, fitting.gather([a, b], spans, "rgb"))  # inputs untouched
    # draws: one per episode, shifts of at most one depth pixel, gains inside the stated band
    draws = fitting.camera_jitter(500, 0.2, np.random.default_rng(0))
    assert {dy for dy, _, _ in draws} == {-1, 0, 1} == {dx for _, dx, _ in draws}
    gains = np.stack([g for _, _, g in draws])
    assert gains.min() >= 0.8 * 0.9 and gains.max() <= 1.2 * 1.1 and gains.std() > 0.05
    # a fit with it draws from the RNG and sees other inputs (another loss); without it, nothing changes
    _assert_option_changes_the_fit_only_when_on([a, b], camera_jitter=0.3)
    with pytest.raises(SystemExit):
        dagger.main(["--camera-jitter", "1.5", "--run-dir", "/nonexistent"])


def test_target_jitter_moves_each_episodes_target_to_one_world_point_and_mirrors_with_the_world():
    from factorynav.tasks.observations import target_polar

    rng = np.random.default_rng(5)
    a, b = _fake_episode(rng, 6), _fake_episode(rng, 4)
    goals = np.float64([[3.0, -2.0], [-1.0, 4.0]])
    for e, goal in zip((a, b), goals):  # a consistent episode: poses and the target they see
        e["pose"] = np.column_stack([rng.uniform(-5, 5, (len(e["label"]), 2)),
                                     rng.uniform(-np.pi, np.pi, len(e["label"]))]).astype(np.float32)
        e["target"] = target_polar(np, e["pose"].astype(np.float64), np.tile(goal, (len(e["label"]), 1))).astype(np.float32)
    spans = [(0, 1, 5), (1, 0, 4)]
    target, pose = (fitting.gather([a, b], spans, k) for k in ("target", "pose"))
    assert np.allclose(fitting.jittered_targets(target, pose, spans, np.zeros((2, 2), np.float32)), target, atol=1e-5)
    offsets = np.float32([[0.4, -0.3], [-0.2, 0.5]])
    got = fitting.jittered_targets(target, pose, spans, offsets)
    rows = [(0, slice(0, 4), a["pose"][1:5]), (1, slice(4, 8), b["pose"][0:4])]
    for j, r, poses in rows:  # each episode's input is its target moved by its own offset, in the world frame,
        true = target_polar(np, poses.astype(np.float64), np.tile(goals[j], (len(poses), 1)))
        shrink = np.minimum(1.0, true[:, :1] / fitting.TARGET_JITTER_FULL_AT)  # the whole offset from 3 m out
        want = target_polar(np, poses.astype(np.float64), goals[j] + offsets[j] * shrink)
        assert np.allclose(got[r], want, atol=1e-4)
    assert (target[:, 0] < fitting.TARGET_JITTER_FULL_AT).any() and (target[:, 0] > fitting.TARGET_JITTER_FULL_AT).any()
    # so the bearing is never off by more than asin(radius / 3 m), however near the target
    turn = np.abs(np.remainder(got[:, 1] - target[:, 1] + np.pi, 2 * np.pi) - np.pi)
    assert turn.max() <= np.arcsin(np.hypot(*offsets.T).max() / fitting.TARGET_JITTER_FULL_AT) + 1e-4
    assert np.array_equal(target, fitting.gather([a, b], spans, "target"))  # inputs untouched
    # the mirror image of a jittered episode is the mirrored episode jittered by the mirrored offset
    ma, mb = fitting.mirrored(a), fitting.mirrored(b)
    mirrored_got = fitting.jittered_targets(fitting.gather([ma, mb], spans, "target"), fitting.gather([ma, mb], spans, "pose"),
                                            spans, offsets * np.float32([1, -1]))
    assert np.allclose(mirrored_got, got * np.float32([1, -1]), atol=1e-4)
    # draws: inside the disc, spread over it
    draws = fitting.target_offsets(2000, 0.6, np.random.default_rng(0))
    radii = np.hypot(draws[:, 0], draws[:, 1])
    assert radii.max() <= 0.6 + 1e-6 and 0.35 < np.median(radii) < 0.5 and abs(draws.mean(0)).max() < 0.03
    # a fit with it sees other inputs (another loss); a pool without poses is refused in words
    _assert_option_changes_the_fit_only_when_on([a, b], target_jitter=0.6)
    cfg = dagger.DaggerConfig(batch_episodes=2, fit_samples_per_round=20, epochs_per_round=1)
    with pytest.raises(ValueError, match="without 'pose'"):
        fitting.fit(LocalRegionNet(), torch.optim.Adam(LocalRegionNet().parameters()), [_fake_episode(rng, 3)],
                    dataclasses.replace(cfg, target_jitter=0.5), np.random.default_rng(1))
    for bad in ("1.5", "-0.1"):
        with pytest.raises(SystemExit):
            dagger.main(["--target-jitter", bad, "--run-dir", "/nonexistent"])


def test_speed_expectile_weighs_a_faster_command_more_and_is_the_plain_error_at_one_half():
    pred = torch.tensor([[0.5, 0.2], [0.1, -0.3], [0.3, 0.0]])
    labels = torch.tensor([[0.3, 0.0], [0.4, 0.1], [0.3, 0.5]])  # faster, slower, the same speed
    plain = ((pred - labels) ** 2).sum(-1)
    assert torch.equal(fitting.imitation_error(pred, labels), plain)
    got = fitting.imitation_error(pred, labels, 0.3)
    turn = (pred[:, 1] - labels[:, 1]) ** 2  # the turn term never changes
    want = torch.tensor([1.4 * 0.2 ** 2, 0.6 * 0.3 ** 2, 0.0]) + turn
    assert torch.allclose(got, want)
    # the minimiser of the expected loss over spread labels is below their mean (the lower expectile)
    lab = torch.tensor([0.0, 1.0]).repeat(50)[:, None].expand(-1, 2).clone()
    v = torch.zeros(1, 2, requires_grad=True)
    opt = torch.optim.SGD([v], lr=0.1)
    for _ in range(300):
        opt.zero_grad()
        fitting.imitation_error(v.expand(len(lab), 2), lab, 0.3).mean().backward()
        opt.step()
    assert abs(v[0, 0].item() - 0.3) < 1e-3 and abs(v[0, 1].item() - 0.5) < 1e-3  # expectile 0.3 of {0, 1}; the mean
    rng = np.random.default_rng(7)
    _assert_option_changes_the_fit_only_when_on([_fake_episode(rng, 6), _fake_episode(rng, 4)], off=0.5, speed_expectile=0.3)
    for argv in (["--speed-expectile", "0"], ["--speed-expectile", "1"], ["--speed-expectile", "-0.2"],
                 ["--speed-expectile-from-round", "-1"]):
        with pytest.raises(SystemExit):
            dagger.main([*argv, "--run-dir", "/nonexistent"])
    # a late start: the plain loss (0.5) in the rounds before it, the expectile from it; the tight weight alike
    cfg = dagger.DaggerConfig(speed_expectile=0.3, speed_expectile_from_round=6, tight_weight=2.0, tight_from_round=3)
    assert [(dagger.fit_config(cfg, r).speed_expectile, dagger.fit_config(cfg, r).tight_weight) for r in (0, 3, 5, 6)] \
        == [(0.5, 0.0), (0.5, 2.0), (0.5, 2.0), (0.3, 2.0)]


def test_weight_decay_shrinks_the_weight_matrices_only_and_is_adam_when_off(tmp_path):
    torch.manual_seed(0)
    net = LocalRegionNet()
    assert type(fitting.optimizer(net, dagger.DaggerConfig())) is torch.optim.Adam
    cfg = dagger.DaggerConfig(weight_decay=0.1, lr=1e-3)
    opt = fitting.optimizer(net, cfg)
    assert sorted(id(p) for g in opt.param_groups for p in g["params"]) == sorted(id(p) for p in net.parameters())
    before = {n: p.detach().clone() for n, p in net.named_parameters()}
    for p in net.parameters():  # no gradient: Adam's step is zero, what moves is the decay alone
        p.grad = torch.zeros_like(p)
    opt.step()
    for n, p in net.named_parameters():
        want = before[n] * (1 - 1e-3 * 0.1) if p.dim() > 1 else before[n]
        assert torch.allclose(p.detach(), want, rtol=0, atol=1e-9), n
    assert any(p.dim() > 1 for p in net.parameters()) and any(p.dim() == 1 for p in net.parameters())
    # a fit with it ends on other weights than the same fit without it
    rng = np.random.default_rng(8)
    pool = [_fake_episode(rng, 6), _fake_episode(rng, 4)]
    fitted = []
    for decay in (0.0, 0.5):
        torch.manual_seed(0)
        net = LocalRegionNet().eval()
        c = dagger.DaggerConfig(batch_episodes=2, fit_samples_per_round=20, epochs_per_round=1, weight_decay=decay)
        assert math.isfinite(fitting.fit(net, fitting.optimizer(net, c), pool, c, np.random.default_rng(1)))
        fitted.append(torch.cat([p.detach().flatten() for p in net.parameters()]))
    assert not torch.equal(*fitted)
    with pytest.raises(SystemExit):
        dagger.main(["--weight-decay", "-0.1", "--run-dir", "/nonexistent"])
    # a run fitted with Adam is not resumed with AdamW's state layout: refused in words
    net = LocalRegionNet()
    state = dict(round=1, env_steps=0, expert_steps=0, student_steps=0)
    dagger._save(tmp_path / "last.pt", dagger._payload(net, fitting.optimizer(net, dagger.DaggerConfig()),
                                                         dagger.DaggerConfig(), state, np.random.default_rng(0)))
    with pytest.raises(ValueError, match="another optimizer.*--weight-decay"):
        dagger.resume(tmp_path / "last.pt", dagger.DaggerConfig().task, net, fitting.optimizer(net, cfg),
                      np.random.default_rng(0), cfg.lr)


def test_shrink_and_perturb_moves_each_weight_that_share_of_the_way_to_a_fresh_init():
    torch.manual_seed(3)
    net = LocalRegionNet()
    before = [p.detach().clone() for p in net.parameters()]
    torch.manual_seed(9)
    fitting.shrink_and_perturb(net, 0.25)
    torch.manual_seed(9)
    fresh = list(LocalRegionNet().parameters())
    for old, new, q in zip(before, net.parameters(), fresh):
        assert torch.allclose(new.detach(), 0.75 * old + 0.25 * q.detach(), atol=1e-7)
    assert not all(torch.equal(o, n) for o, n in zip(before, net.parameters()))
    assert torch.equal(net.action_low, LocalRegionNet().action_low)  # buffers are not parameters: untouched
    for bad in ("1", "-0.1"):
        with pytest.raises(SystemExit):
            dagger.main(["--shrink-perturb", bad, "--run-dir", "/nonexistent"])


def test_embed_dropout_drops_picture_features_only_and_never_when_driving():
    torch.manual_seed(0)
    net = LocalRegionNet().eval()
    emb = torch.rand(4000, net.lstm.input_size) + 0.5  # no zeros of its own
    out = fitting.dropped_pictures(net, emb, 0.25)
    pictures = net.cfg.rgb_embed + net.cfg.depth_embed
    assert torch.equal(out[:, pictures:], emb[:, pictures:])  # target, V(t-1), R(t-1): never dropped
    dropped = out[:, :pictures] == 0
    assert 0.23 < dropped.float().mean() < 0.27
    assert torch.allclose(out[:, :pictures][~dropped], (emb[:, :pictures] / 0.75)[~dropped])
    # the fit's windows drop; disagreement (how the student is measured) and acting do not
    rng = np.random.default_rng(3)
    pool = [_fake_episode(rng, 12) for _ in range(3)]
    with torch.no_grad():
        plain = torch.cat([p for p, *_ in fitting._windows(net, pool, window=8)])
        again = torch.cat([p for p, *_ in fitting._windows(net, pool, window=8)])
        noisy = torch.cat([p for p, *_ in fitting._windows(net, pool, window=8, embed_dropout=0.5)])
    assert torch.equal(plain, again) and not torch.allclose(plain, noisy)
    for bad in ("1", "-0.1"):
        with pytest.raises(SystemExit):
            dagger.main(["--embed-dropout", bad, "--run-dir", "/nonexistent"])


def test_recycling_dormant_units_revives_them_and_leaves_the_output_unchanged():
    rng = np.random.default_rng(11)
    pool = [_fake_episode(rng, 20) for _ in range(6)]
    torch.manual_seed(0)
    net = LocalRegionNet().eval()
    with torch.no_grad():  # kill three RGB embedding units, one RGB and two depth conv channels
        net.rgb[7].bias[[3, 50, 77]] = -1e3
        net.rgb[2].bias[5] = -1e3
        net.depth[0].bias[[1, 9]] = -1e3
    before = {n: p.detach().clone() for n, p in net.named_parameters()}
    spans = [(j, 0, 20) for j in range(len(pool))]
    obs = preprocess({k: fitting.gather(pool, spans, k)[None] for k in fitting.OBS_KEYS})
    with torch.no_grad():
        out_before = net.heads(net.unroll(obs, torch.zeros(1, 120, dtype=torch.bool), net.initial_state(120))[0])[0].mean
    n = fitting.recycle_dormant(net, pool, 0.025, np.random.default_rng(0))
    assert n >= 6
    with torch.no_grad():
        out_after = net.heads(net.unroll(obs, torch.zeros(1, 120, dtype=torch.bool), net.initial_state(120))[0])[0].mean
    assert torch.allclose(out_before, out_after, atol=1e-6)  # outgoing weights are zero: the same function
    assert (net.rgb[7].bias[[3, 50, 77]] > -1e3).all() and net.rgb[2].bias[5] > -1e3 and (net.depth[0].bias[[1, 9]] > -1e3).all()
    assert torch.equal(net.lstm.weight_ih_l0[:, [3, 50, 77]], torch.zeros(512, 3))
    # the next layer no longer reads them, except its own recycled units (fresh rows, not read on)
    kept = torch.equal
    rows = [o for o in range(32) if kept(net.rgb[4].bias[o], before["rgb.4.bias"][o])]
    assert len(rows) > 16 and torch.equal(net.rgb[4].weight[rows, 5], torch.zeros(len(rows), 3, 3))
    rows = [o for o in range(32) if kept(net.depth[2].bias[o], before["depth.2.bias"][o])]
    assert len(rows) > 16 and torch.equal(net.depth[2].weight[rows][:, [1, 9]], torch.zeros(len(rows), 2, 3, 3))
    live = [i for i in range(128) if i not in (3, 50, 77)]
    changed = net.rgb[7].bias[live] != before["rgb.7.bias"][live]
    assert changed.float().mean() < 0.5  # live units keep their incoming weights (near-dormant ones may be recycled too)
    assert torch.equal(net.mean.weight, before["mean.weight"])
    with pytest.raises(SystemExit):
        dagger.main(["--recycle-dormant", "1.5", "--run-dir", "/nonexistent"])


def test_scan_auxiliary_is_learned_through_the_shared_network_and_mirrors_with_the_world(occupancy):
    from factorynav.tasks.lidar import GridLidar

    lidar = GridLidar(occupancy, beams=fitting.SCAN_BEAMS)
    n = fitting.SCAN_BEAMS
    # the mirror maps beam i to the beam at the negated angle
    angle = lidar.angles.numpy()
    for i in range(n):
        assert math.isclose(math.remainder(angle[(-i) % n] + angle[i], 2 * math.pi), 0.0, abs_tol=1e-5)
    rng = np.random.default_rng(3)
    e = _fake_episode(rng, 5)
    e["scan"] = rng.random((5, n)).astype(np.float16)
    m = fitting.mirrored(e)["scan"]
    assert all(np.array_equal(m[:, i], e["scan"][:, (-i) % n]) for i in range(n))
    # a learnable scan (one fixed pattern round the robot) is learned, the imitation loss is still the
    # one returned, episodes without a scan fit too, and the loss reaches the shared CNN-LSTM
    pool = [_fake_episode(rng, int(k)) for k in rng.integers(10, 40, 8)]
    pattern = np.linspace(0.1, 0.9, n, dtype=np.float32)
    for ep_ in pool[:6]:
        ep_["scan"] = np.tile(pattern, (len(ep_["label"]), 1)).astype(np.float16)
    cfg = dagger.DaggerConfig(epochs_per_round=10, batch_episodes=4, fit_samples_per_round=10**6, lr=3e-3)
    nets = []
    for weight in (1.0, 0.0):
        torch.manual_seed(0)
        net = LocalRegionNet().eval()
        scan = fitting.ScanAuxiliary(cfg.net.lstm_hidden, weight, cfg.lr)
        loss = fitting.fit(net, torch.optim.Adam(net.parameters(), lr=cfg.lr), pool, cfg, np.random.default_rng(4),
                          scan=scan)
        assert math.isfinite(loss) and len(scan.losses) > 10
        nets.append(net)
        if weight:
            first, last = np.mean(scan.losses[:3]), np.mean(scan.losses[-3:])
            assert last < 0.3 * first, (first, last)
    assert any(not torch.equal(a, b) for a, b in zip(nets[0].lstm.parameters(), nets[1].lstm.parameters()))

def test_beta_schedule():
    cfg = dagger.DaggerConfig(betas=(0.5, 0.25))
    assert [cfg.beta(r) for r in range(5)] == [1.0, 0.5, 0.25, 0.0, 0.0]


def test_unknown_option_is_refused():
    with pytest.raises(ValueError, match="unknown DAgger options"):
        dagger.config_from_dict({"rounds": 2, "epoch": 3})


def test_tiny_dagger_run_trains_resumes_and_ships(tmp_path, capsys, monkeypatch):
    from factorynav.baselines.dagger.agent import LSTMDaggerAgent

    cfg = dagger.DaggerConfig(task="FactoryNav-Region1-v0", rounds=2, expert_episodes=4, episodes_per_round=2,
                              check_episodes=1, validation_episodes=2, min_rounds=0, max_episode_steps=60,
                              workers=1, epochs_per_round=4, run_dir=str(tmp_path / "run"), wandb_mode="disabled")
    state = dagger.train(cfg)
    assert state["round"] == 2 and state["done"]
    rows = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    assert [r["round"] for r in rows] == [1, 2]
    assert rows[0]["beta"] == 1.0 and rows[1]["beta"] == 0.5
    assert rows[1]["env_steps"] == state["env_steps"] == state["expert_steps"] > 0
    # the student learned something from the expert: less disagreement than an untrained net on round 0
    pool = dagger._load_round(tmp_path / "run" / "data" / "round_00")
    assert isinstance(pool[0]["rgb"], np.memmap)  # the pool is read from disk, not held in memory
    torch.manual_seed(cfg.seed)
    fresh = LocalRegionNet(cfg.net).eval()
    agent = LSTMDaggerAgent(checkpoint=str(tmp_path / "run" / "last.pt"))
    assert fitting.disagreement(agent.net, pool, cfg) < fitting.disagreement(fresh, pool, cfg)
    # a finished run resumes to nothing, with its log intact
    capsys.readouterr()
    again = dagger.train(cfg)
    assert again["round"] == 2
    assert len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == 2
    assert re.search(r"is finished: (all 2 rounds are done; a larger --rounds|its best validation success)", capsys.readouterr().out)
    # a run stopped by the patience rule says so, and which option lets it go on, instead of returning silently
    dagger.train(dataclasses.replace(cfg, rounds=3, patience=0, stop_at=1.01))
    assert "the --patience of 0; a larger --patience lets it go on" in capsys.readouterr().out
    assert len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == 2
    meta = dagger.ship(tmp_path / "run", tmp_path / "models")
    assert (tmp_path / "models" / "region1.pt").is_file()
    assert meta["env_steps_total"] == state["env_steps"] and meta["expert_labels_total"] == state["expert_steps"]
    loaded = torch.load(tmp_path / "models" / "region1.pt", weights_only=True)
    assert "optimizer" not in loaded and loaded["recipe"] == "dagger"
    assert "| region1 | FactoryNav-Region1-v0 |" in (tmp_path / "models" / "README.md").read_text()
    # a study on targets beyond the training split never becomes a benchmark model
    study = tmp_path / "study"
    study.mkdir()
    for name in ("best.pt", "last.pt"):
        ck = torch.load(tmp_path / "run" / name, weights_only=False)
        torch.save(dict(ck, config=dict(ck["config"], extra_targets=3)), study / name)
    shutil.copyfile(tmp_path / "run" / "log.jsonl", study / "log.jsonl")
    monkeypatch.setattr("factorynav.baselines.dagger.agent.DAGGER_MODELS_DIR", tmp_path / "benchmark_models")
    with pytest.raises(ValueError, match="3 targets beyond the training split"):
        dagger.ship(study)
    monkeypatch.undo()
    assert "--extra-targets 3" in dagger.ship(study, tmp_path / "study_record")["command"]  # a record elsewhere
    with pytest.raises(SystemExit):
        dagger.main(["--extra-targets", "3", "--ship-only", "--run-dir", str(study)])
    assert "is a study" in capsys.readouterr().err
    # a run that only ran out of rounds goes on when given more
    more = dagger.train(dataclasses.replace(cfg, rounds=3))
    assert more["round"] == 3 and more["env_steps"] > state["env_steps"]
    assert [json.loads(x)["round"] for x in (tmp_path / "run" / "log.jsonl").read_text().splitlines()] == [1, 2, 3]
    # a stretch on more validation episodes first re-scores best.pt on that count, so rounds compare like with like
    longer = dagger.train(dataclasses.replace(cfg, rounds=4, validation_episodes=3, lr=1e-4))
    best = torch.load(tmp_path / "run" / "best.pt", weights_only=False)
    last = torch.load(tmp_path / "run" / "last.pt", weights_only=False)
    assert [g["lr"] for g in last["optimizer"]["param_groups"]] == [1e-4]  # the stretch's rate, not the saved one
    assert longer["validation_episodes"] == best["state"]["validation_episodes"] == 3
    assert best["state"]["best_validation"] in (0.0, 1 / 3, 2 / 3, 1.0)
    meta = dagger.ship(tmp_path / "run", tmp_path / "models")
    assert meta["validation_episodes_at_best"] == 3 and "--validation-episodes 3" in meta["command"]
    assert len(meta["commands"]) == 2 and meta["commands"][-1] == meta["command"]  # both stretches' commands
    assert "(3 ep.)" in (tmp_path / "models" / "README.md").read_text()
    # a fresh student fitted on the finished run's whole pool (mirror-augmented) ships with that run's budget
    from factorynav.baselines.dagger import refit

    rc = refit.RefitConfig(source=str(tmp_path / "run"), run_dir=str(tmp_path / "refit"), seed=1, chunks=2,
                           patience=5, fit_samples=400, validation_episodes=2, workers=1)
    first = refit.refit(rc)
    assert first["chunk"] == 2 and first["env_steps"] == longer["env_steps"] and first["round"] == longer["round"]
    again = refit.refit(dataclasses.replace(rc, chunks=3, lr=1e-4))  # resumes at chunk 2, goes on to 3
    assert again["chunk"] == 3
    last = torch.load(tmp_path / "refit" / "last.pt", weights_only=False)
    assert [g["lr"] for g in last["optimizer"]["param_groups"]] == [1e-4]
    assert [json.loads(x)["chunk"] for x in (tmp_path / "refit" / "log.jsonl").read_text().splitlines()] == [1, 2, 3]
    meta = dagger.ship(tmp_path / "refit", tmp_path / "refit_models")
    assert meta["command"].startswith("python -m factorynav.baselines.dagger.refit") and "--chunks 3" in meta["command"]
    assert meta["env_steps_total"] == longer["env_steps"] and meta["refit_source"] == str(tmp_path / "run")
    # a full-map run ships as the recipe's global model (the equal-budget ablation), beside the regions
    (tmp_path / "full").mkdir()
    for name in ("best.pt", "last.pt"):
        ck = torch.load(tmp_path / "run" / name, weights_only=False)
        ck["config"]["task"] = "FactoryNav-Full-v0"
        torch.save(ck, tmp_path / "full" / name)
    shutil.copy(tmp_path / "run" / "log.jsonl", tmp_path / "full" / "log.jsonl")
    meta = dagger.ship(tmp_path / "full", tmp_path / "models")
    assert (tmp_path / "models" / "global.pt").is_file() and meta["task"] == "FactoryNav-Full-v0"
    assert json.loads((tmp_path / "models" / "global" / "meta.json").read_text())["env_steps_total"] == longer["env_steps"]
    assert "| global | FactoryNav-Full-v0 |" in (tmp_path / "models" / "README.md").read_text()
    with pytest.raises(FileNotFoundError, match="needs the whole pool"):
        shutil.rmtree(tmp_path / "run" / "data" / "round_01")
        refit.refit(dataclasses.replace(rc, run_dir=str(tmp_path / "refit2")))
    # a resume without a round's data (a new machine) says so, and its log counts the smaller pool
    capsys.readouterr()
    dagger.train(dataclasses.replace(cfg, rounds=5, validation_episodes=3, lr=1e-4))
    assert "resuming without the data of 1 of 4 rounds ([1]" in capsys.readouterr().out
    kept = [dagger.round_data(tmp_path / "run" / "data", k) for k in range(5)]
    assert kept[1] is None and all(kept[k] is not None for k in (0, 2, 3, 4))
    row = json.loads((tmp_path / "run" / "log.jsonl").read_text().splitlines()[-1])
    assert row["round"] == 5
    assert row["pool_steps"] == sum(len(e["label"]) for k in (0, 2, 3, 4) for e in dagger._load_round(kept[k]))


def test_weight_average_warms_up_then_keeps_its_decay():
    torch.manual_seed(0)
    a, b = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    avg = fitting.WeightAverage(a, decay=0.999)
    start = [p.clone() for p in avg.net.parameters()]
    avg.update(b)  # first update: decay min(0.999, 1/10) = 0.1
    for s, q, p in zip(start, avg.net.parameters(), b.parameters()):
        torch.testing.assert_close(q, 0.1 * s + 0.9 * p)
    late = fitting.WeightAverage(a, decay=0.999, updates=10**6)  # long warmed up: the decay itself
    late.update(b)
    for s, q, p in zip(start, late.net.parameters(), b.parameters()):
        torch.testing.assert_close(q, 0.999 * s + 0.001 * p)
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), start))  # the source net is not touched


def test_averaged_student_acts_ships_and_resumes_exactly(tmp_path, capsys):
    """With --ema-decay the average is the checkpoints' `model` (what agents, ship and re-scoring read),
    the fitted weights travel as `fit_model`, and a run cut after round 1 ends where an uncut run does."""
    cfg = dagger.DaggerConfig(task="FactoryNav-Region1-v0", rounds=2, expert_episodes=3, episodes_per_round=2,
                              check_episodes=1, validation_episodes=1, min_rounds=0, max_episode_steps=40,
                              workers=1, epochs_per_round=2, ema_decay=0.99, wandb_mode="disabled")
    whole = dagger.train(dataclasses.replace(cfg, run_dir=str(tmp_path / "whole")))
    dagger.train(dataclasses.replace(cfg, rounds=1, run_dir=str(tmp_path / "cut")))
    cut = dagger.train(dataclasses.replace(cfg, run_dir=str(tmp_path / "cut")))
    assert whole["round"] == cut["round"] == 2 and whole["env_steps"] == cut["env_steps"]
    a = torch.load(tmp_path / "whole" / "last.pt", weights_only=False)
    b = torch.load(tmp_path / "cut" / "last.pt", weights_only=False)
    assert a["averaged_updates"] == b["averaged_updates"] > 0
    for key in ("model", "fit_model"):
        assert all(torch.equal(a[key][k], b[key][k]) for k in a[key]), key
    assert any(not torch.equal(a["model"][k], a["fit_model"][k]) for k in a["model"])
    meta = dagger.ship(tmp_path / "whole", tmp_path / "models")
    shipped = torch.load(tmp_path / "models" / "region1.pt", weights_only=True)
    best = torch.load(tmp_path / "whole" / "best.pt", weights_only=False)
    assert all(torch.equal(shipped["model"][k], best["model"][k]) for k in best["model"])
    assert "--ema-decay 0.99" in meta["command"]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        dagger.main(["--ema-decay", "1.0", "--run-dir", str(tmp_path / "bad")])
    assert "--ema-decay must be in [0, 1)" in capsys.readouterr().err and not (tmp_path / "bad").exists()



def test_fitting_options_run_resume_exactly_and_differ_from_the_plain_run(tmp_path):
    """Shrink-and-perturb's fresh init, the recycled units' sample and the dropout masks are drawn
    from the checkpointed RNGs: a run cut after round 1 ends where an uncut one does, and not where the plain run does."""
    cfg = dagger.DaggerConfig(task="FactoryNav-Region1-v0", rounds=2, expert_episodes=3, episodes_per_round=2,
                              check_episodes=1, validation_episodes=1, min_rounds=0, max_episode_steps=40,
                              workers=1, epochs_per_round=1, shrink_perturb=0.3, recycle_dormant=0.1,
                              embed_dropout=0.2, wandb_mode="disabled")
    dagger.train(dataclasses.replace(cfg, run_dir=str(tmp_path / "whole")))
    dagger.train(dataclasses.replace(cfg, rounds=1, run_dir=str(tmp_path / "cut")))
    dagger.train(dataclasses.replace(cfg, run_dir=str(tmp_path / "cut")))
    dagger.train(dataclasses.replace(cfg, shrink_perturb=0.0, recycle_dormant=0.0, embed_dropout=0.0,
                                     run_dir=str(tmp_path / "plain")))
    a, b, plain = (torch.load(tmp_path / n / "last.pt", weights_only=False)["model"] for n in ("whole", "cut", "plain"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert any(not torch.equal(a[k], plain[k]) for k in a)
    rows = [json.loads(line) for line in (tmp_path / "whole" / "log.jsonl").read_text().splitlines()]
    assert [r["recycled_units"] for r in rows][0] == 0 and all(isinstance(r["recycled_units"], int) for r in rows)


def test_scan_auxiliary_run_records_the_scan_resumes_exactly_and_never_ships_its_head(tmp_path, capsys, occupancy):
    from factorynav.tasks.lidar import GridLidar

    cfg = dagger.DaggerConfig(task="FactoryNav-Region1-v0", rounds=2, expert_episodes=3, episodes_per_round=2,
                              check_episodes=1, validation_episodes=1, min_rounds=0, max_episode_steps=40,
                              workers=1, epochs_per_round=2, aux_scan_weight=0.5, aux_scan_range=1.5,
                              wandb_mode="disabled")
    whole = dagger.train(dataclasses.replace(cfg, run_dir=str(tmp_path / "whole")))
    dagger.train(dataclasses.replace(cfg, rounds=1, run_dir=str(tmp_path / "cut")))
    cut = dagger.train(dataclasses.replace(cfg, run_dir=str(tmp_path / "cut")))
    assert whole["env_steps"] == cut["env_steps"]
    a = torch.load(tmp_path / "whole" / "last.pt", weights_only=False)
    b = torch.load(tmp_path / "cut" / "last.pt", weights_only=False)
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert all(torch.equal(a["scan_head"]["head"][k], b["scan_head"]["head"][k]) for k in a["scan_head"]["head"])
    # the recorded scan is the grid's, at the pose where each observation was taken
    data = dagger._load_round(tmp_path / "whole" / "data" / "round_01")
    lidar = GridLidar(occupancy, beams=fitting.SCAN_BEAMS, max_range=1.5)
    for e in data:
        want = lidar.scan(np.asarray(e["pose"])) / 1.5
        np.testing.assert_allclose(np.asarray(e["scan"], np.float32), want, atol=2e-3)
        assert e["scan"].shape == (len(e["label"]), fitting.SCAN_BEAMS)
    rows = [json.loads(x) for x in (tmp_path / "whole" / "log.jsonl").read_text().splitlines()]
    assert all(r["scan_loss"] > 0 for r in rows)
    meta = dagger.ship(tmp_path / "whole", tmp_path / "models")
    shipped = torch.load(tmp_path / "models" / "region1.pt", weights_only=True)
    assert "scan_head" not in shipped and "--aux-scan-weight 0.5 --aux-scan-range 1.5" in meta["command"]
    capsys.readouterr()
    with pytest.raises(SystemExit):
        dagger.main(["--aux-scan-weight", "-1", "--run-dir", str(tmp_path / "bad")])
    assert "--aux-scan-weight must be >= 0" in capsys.readouterr().err and not (tmp_path / "bad").exists()

def test_log_is_cut_back_to_the_checkpoint(tmp_path):
    log = tmp_path / "log.jsonl"
    log.write_text("".join(json.dumps({"round": r}) + "\n" for r in (1, 2, 3)) + '{"round": 4, "tor')
    from factorynav.baselines.lstm_ppo.train import truncate_log

    assert truncate_log(log, 2, key="round") == 2  # round 3 and the torn line
    assert [json.loads(x)["round"] for x in log.read_text().splitlines()] == [1, 2]


def test_ppo_fine_tuning_starts_from_the_shipped_dagger_model_and_ships_with_its_lineage(tmp_path, capsys, validation_pool_file):
    from factorynav import shipped
    from factorynav.baselines.dagger import fine_tune
    from factorynav.baselines.lstm_ppo.agent import LSTMPPOAgent
    from factorynav.baselines.lstm_ppo.train import TrainConfig, load_checkpoint, train

    tiny = dict(num_steps=16, seq_len=8, num_minibatches=2, update_epochs=1, eval_every=2, eval_episodes=1,
                max_episode_steps=40, critic_warmup_updates=1, total_env_steps=64, min_env_steps=0)
    cfg = fine_tune.run_config(2, tmp_path / "ft", **tiny)
    parent = tmp_path / "ft" / "region2" / "parent.pt"
    assert cfg["init_from"] == str(parent) and cfg["fine_tune_log_std"] == fine_tune.FINE_TUNE["fine_tune_log_std"]
    assert parent.read_bytes() == (shipped.models("lstm_dagger") / "region2.pt").read_bytes()
    mtime = parent.stat().st_mtime_ns
    fine_tune.run_config(2, tmp_path / "ft", **tiny)  # a second call (a resumed run) keeps the parent it started from
    assert parent.stat().st_mtime_ns == mtime
    state = train(TrainConfig(**cfg))
    first = load_checkpoint(tmp_path / "ft" / "region2" / "best.pt")
    assert float(first["model"]["log_std"][0]) == pytest.approx(-1.6, abs=0.05)  # set, then barely moved
    meta = fine_tune.ship(2, tmp_path / "ft", out_dir=tmp_path / "models")
    dagger_meta = json.loads((shipped.models("lstm_dagger") / "region2" / "meta.json").read_text())
    assert meta["parent"] == dagger_meta and meta["env_steps_cumulative"] == dagger_meta["env_steps_total"] + state["global_step"]
    readme = (tmp_path / "models" / "README.md").read_text()
    assert f"| {dagger_meta['env_steps_total']:,} | {state['global_step']:,} |" in readme and dagger_meta["command"] in readme
    agent = LSTMPPOAgent(checkpoint=str(tmp_path / "models" / "region2.pt"))
    assert agent.checkpoint_hash
    # the validation gate scores both sides on validation episodes and keeps their results files
    gate = fine_tune.validation_gate(2, tmp_path / "ft", workers=1, episodes=2)
    assert gate["ships"] in ("parent", "fine_tuned") and gate["parent"]["episodes"] == gate["fine_tuned"]["episodes"] == 2
    assert (tmp_path / "ft" / "region2" / "validation_parent.jsonl").is_file()
    # where the fine-tuned model wins and already ships, only its gate record is added (same bytes, same hash)
    before = (tmp_path / "models" / "region2.pt").read_bytes()
    kept = fine_tune.ship(2, tmp_path / "ft", out_dir=tmp_path / "models", gate=dict(gate, ships="fine_tuned"))
    assert kept["validation_gate"]["ships"] == "fine_tuned" and (tmp_path / "models" / "region2.pt").read_bytes() == before
    # where the parent wins, its weights ship under the fine-tuned recipe's name, with the budget spent
    lost = dict(gate, ships="parent")
    meta = fine_tune.ship(2, tmp_path / "ft", out_dir=tmp_path / "models", gate=lost)
    shipped_parent = torch.load(tmp_path / "models" / "region2.pt", weights_only=True)
    assert all(torch.equal(v, load_checkpoint(parent)["model"][k]) for k, v in shipped_parent["model"].items())
    assert meta["best_update"] == "parent" and meta["env_steps_cumulative"] == dagger_meta["env_steps_total"] + state["global_step"]
    assert "| DAgger parent |" in (tmp_path / "models" / "README.md").read_text()
    # gated on the validation pool instead: its own results files, and the pool's hash in the record and README
    from factorynav.benchmark.results import read_run
    from factorynav.tasks import episodes as ep

    pool_hash = ep.load(validation_pool_file)["content_hash"]
    on_pool = fine_tune.validation_gate(2, tmp_path / "ft", workers=1, episodes=2, episodes_file=validation_pool_file)
    assert (on_pool["episodes_hash"], on_pool["episodes_in_file"]) == (pool_hash, 392)
    pool_results = tmp_path / "ft" / "region2" / f"validation_parent-{validation_pool_file.stem}.jsonl"
    assert read_run(pool_results).header["episodes_hash"] == pool_hash
    fine_tune.ship(2, tmp_path / "ft", out_dir=tmp_path / "models", gate=on_pool)
    assert f"(2 ep. of `validation_pool.json`, hash `{pool_hash[:12]}`)" in (tmp_path / "models" / "README.md").read_text()
    assert fine_tune.main(["--regions", "2", "--gate-only", "--run-root", str(tmp_path / "ft"),
                           "--gate-episodes-file", str(tmp_path / "nowhere.json")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("fine_tune: error:") and "nowhere.json" in err and len(err.strip().splitlines()) == 1
    assert LSTMPPOAgent(checkpoint=str(tmp_path / "models" / "region2.pt")).checkpoint_hash
    assert fine_tune.main(["--regions", "9", "--ship-only"]) == 2
    assert "unknown regions [9]" in capsys.readouterr().err
    # fine-tuning with squashed draws: the parent's network, the std in the units that needs
    tanh = TrainConfig(**fine_tune.run_config(2, tmp_path / "ft_tanh", action_dist="tanh_gaussian", **tiny)).net
    assert (tanh.action_dist, tanh.std_units) == ("tanh_gaussian", "normalised")
    assert dataclasses.replace(tanh, action_dist="clipped_gaussian", std_units="physical") == TrainConfig(**cfg).net
    with pytest.raises(ValueError, match="action_dist must be one of"):
        fine_tune.run_config(2, tmp_path / "ft_tanh", action_dist="beta")
    with pytest.raises(SystemExit):
        fine_tune.main(["--regions", "2", "--action-dist", "beta"])
    assert "invalid choice: 'beta'" in capsys.readouterr().err
    # a training value TrainConfig refuses is refused before a run folder is made
    assert fine_tune.main(["--regions", "2", "--run-root", str(tmp_path / "ft_bad"), "--clearance-shaping", "-1"]) == 2
    assert "clearance_shaping must be in" in capsys.readouterr().err and not (tmp_path / "ft_bad").exists()
    cfg = fine_tune.run_config(2, tmp_path / "ft_clear", clearance_shaping=4.0, total_env_steps=1000, min_env_steps=1000)
    assert (TrainConfig(**cfg).clearance_shaping, cfg["total_env_steps"]) == (4.0, 1000)


@contextlib.contextmanager
def _collection_worker(cfg):
    """This process set up as one DAgger collection worker (its envs and expert), closed afterwards."""
    dagger._worker_init(dataclasses.asdict(cfg), None)
    try:
        yield
    finally:
        for env in ("train_env", "val_env"):
            dagger._W[env].close()
        dagger._W.clear()


def test_a_path_relabelled_with_its_own_target_is_the_recorded_episode_and_copies_share_its_pictures(tmp_path):
    """Relabelling recomputes what depends on the target (its coordinates, R(t-1), the expert's label):
    given the episode's own target it must give back what the env observed, step for step."""
    cfg = dagger.DaggerConfig(task="FactoryNav-Region2-v0", max_episode_steps=40, relabel_targets=2)
    with _collection_worker(cfg):
        base = dagger._W["train_env"].unwrapped
        episode = dagger._collect_episode(dict(index=3, seed=7, beta=1.0, check=False, weights="", version=0,
                                               relabel=cfg.relabel_targets))
        a = episode["arrays"]
        own = base.current_episodes[0]["target"]
        same = dagger.relabelled(a["pose"], a["prev_velocity"], own, dagger._W["expert"], base)
        assert same["length"] == episode["steps"] == len(a["label"])
        for k in dagger.RELABELLED_KEYS:
            np.testing.assert_allclose(same[k], a[k], atol=1e-4, err_msg=k)
        assert len(episode["relabels"]) == 2  # two other training targets, neither the episode's own
        for r in episode["relabels"]:
            assert not np.allclose(r["target"][0], a["target"][0], atol=1e-3)
            assert dagger.MIN_RELABELLED_STEPS <= r["length"] <= episode["steps"]
        # a target the path passes through: the copy ends before the step that would have arrived
        cut = dagger.relabelled(a["pose"], a["prev_velocity"], a["pose"][20, :2], dagger._W["expert"], base)
        assert np.hypot(*(a["pose"][cut["length"], :2] - a["pose"][20, :2])) < base.task.arrival_radius
        assert (np.hypot(*(a["pose"][:cut["length"], :2] - a["pose"][20, :2]).T) >= base.task.arrival_radius).all()
    dagger._save_round(tmp_path / "round_00", [episode])
    pool = dagger._load_round(tmp_path / "round_00")
    assert len(pool) == 3 and all(k in pool[1] for k in (*fitting.OBS_KEYS, "label"))
    n = episode["relabels"][0]["length"]
    assert np.shares_memory(pool[1]["rgb"], pool[0]["rgb"]) and len(pool[1]["rgb"]) == n  # views, not copies
    np.testing.assert_array_equal(pool[1]["label"], episode["relabels"][0]["label"])
    assert fitting.disagreement(LocalRegionNet(cfg.net).eval(), pool, cfg) > 0  # the fit reads copies like any episode


def test_action_noise_drives_off_the_expert_path_and_keeps_the_expert_labels(capsys):
    """DART-style noise perturbs the command that is driven, never the label: every label is the
    expert's action at the pose the robot reached, and V(t-1) shows the noisy command within bounds."""
    cfg = dagger.DaggerConfig(task="FactoryNav-Region2-v0", max_episode_steps=30)
    with _collection_worker(cfg):
        base = dagger._W["train_env"].unwrapped
        job = dict(index=3, seed=7, beta=1.0, check=False, weights="", version=0)
        plain = dagger._collect_episode(dict(job, noise=0.0))["arrays"]
        noisy = dagger._collect_episode(dict(job, noise=0.3))["arrays"]
        target = base.current_episodes[0]["target"]
        expert = dagger._W["expert"]
        for arrays in (plain, noisy):
            labels = np.stack([expert.action(x, y, yaw, target) for x, y, yaw in arrays["pose"]])
            np.testing.assert_allclose(arrays["label"], labels, atol=1e-4)  # poses are kept as float32
        np.testing.assert_allclose(plain["prev_velocity"][1:], plain["label"][:-1], atol=1e-5)  # it drove the labels
        driven = noisy["prev_velocity"][1:]
        assert np.abs(driven - noisy["label"][:-1]).max() > 0.05  # ... and here it did not
        assert (driven >= ACTION_LOW - 1e-6).all() and (driven <= ACTION_HIGH + 1e-6).all()
    with pytest.raises(SystemExit):
        dagger.main(["--action-noise", "-0.1"])
    assert "--action-noise must be >= 0" in capsys.readouterr().err


def test_fine_tune_cli_checks_lr_regions_and_a_missing_run(tmp_path, capsys):
    from factorynav.baselines.dagger import fine_tune

    with pytest.raises(SystemExit):
        fine_tune.main(["--lr", "0"])
    assert "--lr must be a positive number" in capsys.readouterr().err
    assert fine_tune.main(["--regions", "9", "--gate-only"]) == 2
    assert "unknown regions [9]" in capsys.readouterr().err
    # the gate alone ships nothing and needs a finished run
    assert fine_tune.main(["--regions", "4", "--gate-only", "--run-root", str(tmp_path)]) == 2
    assert "parent.pt is missing: run the fine-tuning of region 4 first" in capsys.readouterr().err


def test_fine_tune_cli_passes_its_seed_and_defaults_to_the_regions_index(tmp_path, monkeypatch):
    from factorynav.baselines.dagger import fine_tune

    seeds = []
    monkeypatch.setattr("factorynav.baselines.lstm_ppo.train.train", lambda cfg: seeds.append(cfg.seed))
    assert fine_tune.main(["--regions", "1", "--run-root", str(tmp_path / "a"), "--seed", "11"]) == 0
    assert fine_tune.main(["--regions", "1", "--run-root", str(tmp_path / "b")]) == 0
    assert seeds == [11, 1]


def test_an_ensemble_averages_its_members_and_ships_with_their_budgets(tmp_path):
    """`lstm_dagger_ensemble`: every member keeps its own LSTM state and the command is the mean of
    their actions, so two copies of one model drive exactly as that model; two different models
    give the mean of what each gives alone. Shipping copies the members in order with their budgets."""
    from factorynav import shipped
    from factorynav.baselines.dagger.ensemble import ship_ensemble
    from factorynav.benchmark.agents import AgentError, build_agent
    from factorynav.tasks import make_env

    a, b = shipped.models("lstm_dagger") / "region2.pt", shipped.models("lstm_dagger") / "region3.pt"
    env = make_env("FactoryNav-Region2-v0", split="validation")
    try:
        obs, _ = env.reset(seed=0, options={"episode_index": 0})
        observations = [obs]
        for _ in range(3):
            observations.append(env.step([0.4, 0.1])[0])
    finally:
        env.close()
    twins = build_agent("lstm_dagger_ensemble", checkpoints=[str(a), str(a)])
    pair = build_agent("lstm_dagger_ensemble", checkpoints=[str(a), str(b)])
    alone = [build_agent("lstm_dagger", checkpoint=str(p)) for p in (a, b)]
    for agent in (twins, pair, *alone):
        agent.reset(seed=0)
    for o in observations:
        acts = [agent.act(o) for agent in alone]
        assert np.array_equal(twins.act(o), acts[0])
        np.testing.assert_allclose(pair.act(o), (acts[0] + acts[1]) / 2, atol=1e-6)
    assert twins.checkpoint_hash != pair.checkpoint_hash
    # The median rule: per component, the middle one of three members' actions.
    c = shipped.models("lstm_dagger") / "region4.pt"
    trio = build_agent("lstm_dagger_ensemble", checkpoints=[str(a), str(b), str(c)], combine="median")
    solo = [build_agent("lstm_dagger", checkpoint=str(p)) for p in (a, b, c)]
    for agent in (trio, *solo):
        agent.reset(seed=0)
    for o in observations:
        acts = np.stack([agent.act(o) for agent in solo])
        assert not np.allclose(acts.mean(0), np.median(acts, 0))  # else the check below proves nothing
        np.testing.assert_allclose(trio.act(o), np.median(acts, 0), atol=1e-6)
    assert trio.checkpoint_hash != build_agent("lstm_dagger_ensemble", checkpoints=[str(a), str(b), str(c)]).checkpoint_hash
    with pytest.raises(AgentError, match=r"combine must be one of \['mean', 'median'\], got 'max'"):
        build_agent("lstm_dagger_ensemble", checkpoints=[str(a), str(b)], combine="max")
    for bad in ("x.pt", [str(a)], [str(a), 3]):
        with pytest.raises(AgentError, match="at least two checkpoint paths"):
            build_agent("lstm_dagger_ensemble", checkpoints=bad)
    with pytest.raises(AgentError, match="ships no ensemble for FactoryNav-Region3-v0"):
        build_agent("lstm_dagger_ensemble").bind_task("FactoryNav-Region3-v0")

    members = []
    for i, src in enumerate((a, shipped.models("lstm_dagger") / "region2.pt")):
        d = tmp_path / f"run{i}"
        d.mkdir()
        shutil.copyfile(src, d / "model.pt")
        meta = json.loads((shipped.models("lstm_dagger") / "region2" / "meta.json").read_text())
        (d / "meta.json").write_text(json.dumps(dict(meta, seed=10 + i)))
        members.append(d / "model.pt")
    models = tmp_path / "ensembles"
    with pytest.raises(ValueError, match="trained on FactoryNav-Region2-v0, not FactoryNav-Region1-v0"):
        ship_ensemble(1, members, models)
    out = ship_ensemble(2, members, models)
    assert [m["seed"] for m in out["members"]] == [10, 11]
    assert out["env_steps_total"] == 2 * meta["env_steps_total"]
    assert (models / "region2" / "member2.pt").read_bytes() == members[1].read_bytes()
    assert f"| region2 | mean | all | | | | {2 * meta['env_steps_total']:,} |" in (models / "README.md").read_text()
    # A shipped rule travels in meta.json: the agent bound to the task drives by it.
    with pytest.raises(ValueError, match="combine must be one of"):
        ship_ensemble(2, members, models, combine="vote")
    ship_ensemble(2, members, models, combine="median")
    bound = build_agent("lstm_dagger_ensemble")
    bound.models_dir = models
    bound.bind_task("FactoryNav-Region2-v0")
    explicit = build_agent("lstm_dagger_ensemble", checkpoints=[str(m) for m in members], combine="median")
    assert (bound.combine, bound.checkpoint_hash) == ("median", explicit.checkpoint_hash)
    (models / "region2" / "meta.json").write_text(json.dumps(dict(out, combine="max")))
    with pytest.raises(AgentError, match="combine must be one of"):
        bound.bind_task("FactoryNav-Region2-v0")


def test_tight_weight_weighs_steps_near_obstacles_and_nothing_else():
    rng = np.random.default_rng(6)
    w = fitting.tightness_weights(np.float16([0.22, 0.51, 0.8, 2.0]), 3.0, 0.8)
    assert torch.allclose(w, torch.tensor([4.0, 2.5, 1.0, 1.0]), atol=2e-3)  # contact, halfway, the edge, open floor
    pool = [_fake_episode(rng, n) for n in (5, 7)]
    for e in pool:
        e["clearance"] = np.full(len(e["label"]), 1.5, np.float16)  # all open: the weights are all 1
    cfg = dagger.DaggerConfig(batch_episodes=2, fit_samples_per_round=20, epochs_per_round=1, tight_clearance=0.8)
    losses = []
    for weight in (0.0, 3.0):
        torch.manual_seed(0)
        net = LocalRegionNet().eval()
        losses.append(fitting.fit(net, torch.optim.Adam(net.parameters()), pool,
                                  dataclasses.replace(cfg, tight_weight=weight), np.random.default_rng(1)))
    assert losses[0] == pytest.approx(losses[1], rel=1e-6)
    for e in pool:  # tight steps: the same option now changes the fit
        e["clearance"] = rng.uniform(0.22, 0.8, len(e["label"])).astype(np.float16)
    _assert_option_changes_the_fit_only_when_on(pool, tight_weight=3.0)
    with pytest.raises(ValueError, match="without it"):
        fitting.fit(LocalRegionNet(), torch.optim.Adam(LocalRegionNet().parameters()), [_fake_episode(rng, 3)],
                    dataclasses.replace(cfg, tight_weight=1.0), np.random.default_rng(1))
    for argv in (["--tight-weight", "-1"], ["--tight-clearance", "0.2"], ["--tight-from-round", "-1"]):
        with pytest.raises(SystemExit):
            dagger.main([*argv, "--run-dir", "/nonexistent"])


def test_student_size_options_reach_its_checkpoint_and_command_and_a_resume_of_another_size_is_refused(tmp_path, capsys):
    from factorynav.baselines.dagger.agent import LSTMDaggerAgent
    from factorynav.baselines.lstm_ppo.model import NetConfig

    for bad in (0, -4, 2048, 1.5, True):
        with pytest.raises(ValueError, match=r"lstm_hidden must be a whole number in \[1, 1024\]"):
            NetConfig(lstm_hidden=bad)
    with pytest.raises(ValueError, match=r"lstm_layers must be a whole number in \[1, 4\]"):
        NetConfig(lstm_layers=5)
    with pytest.raises(SystemExit):
        dagger.main(["--net-lstm-hidden", "0", "--run-dir", "/nonexistent"])
    assert "lstm_hidden must be a whole number in [1, 1024], got 0" in capsys.readouterr().err
    small = NetConfig(rgb_embed=16, depth_embed=8, lstm_hidden=24)
    cfg = dagger.DaggerConfig(task="FactoryNav-Region1-v0", rounds=1, expert_episodes=2, episodes_per_round=1,
                              check_episodes=1, validation_episodes=1, min_rounds=0, max_episode_steps=30, workers=1,
                              epochs_per_round=1, run_dir=str(tmp_path / "run"), wandb_mode="disabled", net=small)
    dagger.train(cfg)
    meta = dagger.ship(tmp_path / "run", tmp_path / "models")
    assert "--net-rgb-embed 16 --net-depth-embed 8 --net-lstm-hidden 24" in meta["command"]
    assert "--net-lstm-layers" not in meta["command"]  # the default is not repeated
    agent = LSTMDaggerAgent(checkpoint=str(tmp_path / "models" / "region1.pt"))
    assert agent.net.cfg == small and agent.net.lstm.hidden_size == 24
    with pytest.raises(ValueError, match="holds a network of rgb_embed 16, depth_embed 8, lstm_hidden 24, lstm_layers 2, "
                                         "memory_beams 0; this run asks for .*lstm_hidden 32"):
        dagger.train(dataclasses.replace(cfg, rounds=2, net=dataclasses.replace(small, lstm_hidden=32)))


def test_a_model_chosen_on_the_validation_pool_says_so_and_names_the_pool_the_code_makes(tmp_path, validation_pool_file):
    from factorynav import shipped
    from factorynav.baselines.dagger.train import write_models_readme
    from factorynav.tasks import episodes as ep

    shipped_dir = shipped.models("lstm_dagger")
    for meta in shipped_dir.glob("*/meta.json"):
        (tmp_path / meta.parent.name).mkdir()
        (tmp_path / meta.parent.name / "meta.json").write_text(meta.read_text())
    text = write_models_readme(tmp_path).read_text()
    assert text == (shipped_dir / "README.md").read_text()  # the shipped README is generated, nothing typed in
    chosen = json.loads((shipped_dir / "region1" / "meta.json").read_text())["selected_on"]
    assert chosen["episodes_hash"] == ep.load(validation_pool_file)["content_hash"]  # the pool the code makes today
    assert chosen["episodes"] == len(ep.episodes_for("FactoryNav-Region1-v0", "validation", validation_pool_file))
    assert f"region1 was chosen on {chosen['episodes']} episodes of the validation pool" in text
    assert chosen["episodes_hash"][:12] in text


def test_kept_rounds_are_the_best_checked_and_the_pool_choice_ships_only_past_the_shipped_model(tmp_path, capsys, validation_pool_file):
    from factorynav.baselines.dagger import pool_selection
    from factorynav.benchmark.results import read_run
    from factorynav.tasks import episodes as ep

    cfg = dagger.DaggerConfig(task="FactoryNav-Region1-v0", rounds=3, expert_episodes=4, episodes_per_round=2,
                              check_episodes=1, validation_episodes=2, min_rounds=0, max_episode_steps=60, patience=9,
                              stop_at=1.01, keep_rounds=2, workers=1, epochs_per_round=2, run_dir=str(tmp_path / "run"),
                              wandb_mode="disabled")
    dagger.train(cfg)
    rows = [json.loads(line) for line in (tmp_path / "run" / "log.jsonl").read_text().splitlines()]
    ranked = sorted(rows, key=lambda r: (-r["validation_success"], -r["validation_spl"], r["round"]))
    kept = pool_selection.kept_rounds(tmp_path / "run" / "rounds")
    assert sorted(kept) == sorted(r["round"] for r in ranked[:2])  # the two best checks, the earlier at a tie
    assert sorted(p.name for p in (tmp_path / "run" / "rounds").glob("*.pt")) == [f"round_{r:02d}.pt" for r in sorted(kept)]
    for r in kept:  # each file is the student that was checked in that round
        snap = torch.load(tmp_path / "run" / "rounds" / f"round_{r:02d}.pt", weights_only=True)
        assert snap["update"] == r and kept[r]["success"] == next(x["validation_success"] for x in rows if x["round"] == r)
    # a stretch checked on another count keeps its own best rounds beside them, never ranked against them
    dagger.train(dataclasses.replace(cfg, rounds=4, validation_episodes=3))
    again = pool_selection.kept_rounds(tmp_path / "run" / "rounds")
    assert again == {**kept, 4: again[4]} and again[4]["episodes"] == 3
    kept = again
    record = pool_selection.select_on_pool(tmp_path / "run", validation_pool_file, workers=1, episodes=2)
    assert set(record["scores"]) == {f"round_{r:02d}" for r in kept} | {"shipped"}
    assert record["episodes_hash"] == ep.load(validation_pool_file)["content_hash"] and record["episodes_in_file"] == 390
    results = tmp_path / "run" / "pool" / f"shipped-{validation_pool_file.stem}.jsonl"
    assert read_run(results).header["episodes_hash"] == record["episodes_hash"]  # the pool's results, never a table's
    assert json.loads((tmp_path / "run" / "pool_selection.json").read_text()) == record
    won = record["scores"][record["winner"]]
    assert all((won["success"], won["spl"]) >= (s["success"], s["spl"]) for k, s in record["scores"].items() if k != "shipped")
    assert record["beats_shipped"] == ((won["success"], won["spl"]) > (record["scores"]["shipped"]["success"], record["scores"]["shipped"]["spl"]))
    # the winner ships with what chose it, in its meta and the generated README
    meta = dagger.ship(tmp_path / "run", tmp_path / "models", best_name=pool_selection.pool_best(tmp_path / "run", record).name)
    assert meta["best_round"] == int(record["winner"][6:]) and meta["validation_episodes_at_best"] == 2
    assert meta["selected_on"]["episodes_hash"] == record["episodes_hash"] and meta["selected_on"]["rule"] == pool_selection.RULE
    assert f"region1 was chosen on 2 episodes of the validation pool" in (tmp_path / "models" / "README.md").read_text()
    # bad input: one line, what was wrong
    capsys.readouterr()
    with pytest.raises(SystemExit):
        pool_selection.main(["--run-dir", str(tmp_path / "run"), "--episodes-file", str(tmp_path / "nowhere.json")])
    assert "nowhere.json does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        pool_selection.main(["--run-dir", str(tmp_path / "nothing"), "--episodes-file", str(validation_pool_file)])
    assert "is not a DAgger run folder" in capsys.readouterr().err
    plain = tmp_path / "plain"
    plain.mkdir()
    shutil.copy(tmp_path / "run" / "config.json", plain / "config.json")
    assert pool_selection.main(["--run-dir", str(plain), "--episodes-file", str(validation_pool_file)]) == 2
    err = capsys.readouterr().err
    assert "--keep-rounds" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit):
        dagger.main(["--keep-rounds", "-1", "--run-dir", str(tmp_path / "never")])
    assert "--keep-rounds must be >= 0" in capsys.readouterr().err


def test_a_warm_started_stretch_drives_from_its_first_round_on_a_borrowed_pool_and_counts_its_budget(tmp_path, capsys):
    cfg = dagger.DaggerConfig(task="FactoryNav-Region1-v0", rounds=1, expert_episodes=3, episodes_per_round=2,
                              check_episodes=1, validation_episodes=2, min_rounds=0, max_episode_steps=40,
                              workers=1, epochs_per_round=2, run_dir=str(tmp_path / "a"), wandb_mode="disabled")
    a = dagger.train(cfg)
    b = dagger.train(dataclasses.replace(cfg, seed=1, run_dir=str(tmp_path / "b")))
    warm = dataclasses.replace(cfg, seed=2, rounds=3, run_dir=str(tmp_path / "w"), init_from=str(tmp_path / "a" / "best.pt"),
                               prior_pools=f"{tmp_path / 'a'},{tmp_path / 'b'}", keep_rounds=2, patience=9)
    capsys.readouterr()
    state = dagger.train(warm)
    out = capsys.readouterr().out
    assert "2 rounds borrowed" in out and "initial student" in out
    rows = [json.loads(x) for x in (tmp_path / "w" / "log.jsonl").read_text().splitlines()]
    assert [r["round"] for r in rows] == [2, 3]  # counted on from the initial student's round 1
    assert all(r["beta"] == 0.0 for r in rows)  # no expert round: the student drives from the start
    own = dagger._load_round(tmp_path / "w" / "data" / "round_01")
    borrowed = sum(len(e["label"]) for d in ("a", "b") for e in dagger._load_round(tmp_path / d / "data" / "round_00"))
    assert rows[0]["pool_steps"] == borrowed + sum(len(e["label"]) for e in own)
    assert dagger.round_data(tmp_path / "w" / "data", 0) is None  # the initial student's own data is not this run's
    # the budget: both borrowed runs' env steps (the initial student's run among them, counted once) and its own rounds
    mine = sum(len(e["label"]) for k in (1, 2) for e in dagger._load_round(tmp_path / "w" / "data" / f"round_{k:02d}"))
    assert state["env_steps"] == a["env_steps"] + b["env_steps"] + mine
    first = torch.load(tmp_path / "a" / "best.pt", weights_only=False)
    assert state["best_validation"] >= 0 and torch.load(tmp_path / "w" / "best.pt", weights_only=False)["state"]["round"] >= 1
    # a resume reloads the borrowed rounds and does not count them again
    more = dagger.train(dataclasses.replace(warm, rounds=4))
    assert more["env_steps"] > state["env_steps"]
    assert more["env_steps"] - state["env_steps"] == sum(len(e["label"]) for e in dagger._load_round(tmp_path / "w" / "data" / "round_03"))
    assert json.loads((tmp_path / "w" / "log.jsonl").read_text().splitlines()[-1])["pool_steps"] > rows[-1]["pool_steps"]
    assert first["config"]["task"] == warm.task
    meta = dagger.ship(tmp_path / "w", tmp_path / "models")
    assert meta["warm_start"]["init_from_sha256"] == hashlib.sha256((tmp_path / "a" / "best.pt").read_bytes()).hexdigest()
    assert meta["warm_start"]["prior_pools"] == [str(tmp_path / "a"), str(tmp_path / "b")]
    assert f"region1 is a warm start (`warm_start.py`): from the student whose checkpoint hashes to `{meta['warm_start']['init_from_sha256'][:12]}`" \
        in (tmp_path / "models" / "README.md").read_text()
    assert meta["env_steps_total"] == more["env_steps"]
    # bad input: a borrowed run of another teacher, a missing checkpoint, too few rounds, the run's own folder
    other = json.loads((tmp_path / "b" / "config.json").read_text())
    (tmp_path / "b" / "config.json").write_text(json.dumps(dict(other, expert_min_clearance=0.5)))
    for argv, message in (
            (["--prior-pools", str(tmp_path / "b")], "collected other data than this run would: expert_min_clearance 0.5"),
            (["--init-from", str(tmp_path / "nothing.pt")], "--init-from: no checkpoint at"),
            (["--init-from", str(tmp_path / "a" / "best.pt"), "--rounds", "1"], "--rounds counts from the initial student's round (1)"),
            (["--prior-pools", str(tmp_path / "new")], "is not a DAgger run folder"),
            (["--prior-pools", str(tmp_path / "w")], "is itself a warm start")):
        with pytest.raises(SystemExit):
            dagger.main(["--run-dir", str(tmp_path / "new"), *argv])
        assert message in capsys.readouterr().err
    (tmp_path / "b" / "config.json").write_text(json.dumps(other))
    shutil.rmtree(tmp_path / "b" / "data" / "round_00")
    with pytest.raises(SystemExit):
        dagger.main(["--run-dir", str(tmp_path / "new"), "--max-episode-steps", "40", "--prior-pools", str(tmp_path / "b")])
    assert "lacks rounds [0]" in capsys.readouterr().err
