"""The local region network and the recurrent rollout utilities."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from factorynav.baselines.lstm_ppo.model import LocalRegionNet, count_parameters, preprocess
from factorynav.baselines.lstm_ppo.recurrent_batches import chunk_starts, compute_gae, gather, gather_state, minibatches


def _fake_obs(T, N, rng):
    return {"rgb": rng.integers(0, 255, (T, N, 48, 64, 3), dtype=np.uint8),
            "depth": rng.uniform(0.05, 10, (T, N, 24, 32, 1)).astype(np.float32),
            "target": rng.uniform([0, -3], [20, 3], (T, N, 2)).astype(np.float32),
            "prev_velocity": rng.uniform([0, -1.5], [1, 1.5], (T, N, 2)).astype(np.float32),
            "prev_reward": rng.uniform(-1, 1, (T, N, 1)).astype(np.float32)}


def test_network_shapes_and_size():
    torch.manual_seed(0)
    net = LocalRegionNet()
    assert 300_000 < count_parameters(net) < 1_000_000
    x = preprocess(_fake_obs(3, 2, np.random.default_rng(0)))
    feat, (h, c) = net.unroll(x, torch.zeros(3, 2, dtype=torch.bool), net.initial_state(2))
    dist, value = net.heads(feat)
    assert feat.shape == (3, 2, 128) and value.shape == (3, 2) and h.shape == (2, 2, 128)
    a = dist.mean
    assert (a[..., 0] >= 0).all() and (a[..., 0] <= 1).all() and (a[..., 1].abs() <= 1.5).all()


def test_chunks_carry_their_initial_state_and_reset_at_episode_starts():
    """Re-running the net over shuffled chunks reproduces, step by step, what it computed while acting."""
    torch.manual_seed(1)
    rng = np.random.default_rng(1)
    T, N, L = 12, 3, 4
    net = LocalRegionNet()
    x = preprocess(_fake_obs(T, N, rng))
    starts = torch.zeros(T, N, dtype=torch.bool)
    starts[5, 0] = starts[2, 1] = starts[8, 1] = starts[4, 2] = True  # episodes begin mid-chunk and at chunk edges
    # acting: one step at a time, storing the state used at each step
    state = net.initial_state(N)
    stored_h, stored_c, acted = [], [], []
    with torch.no_grad():
        for t in range(T):
            keep = (~starts[t]).float().view(1, -1, 1)
            state = (state[0] * keep, state[1] * keep)
            stored_h.append(state[0])
            stored_c.append(state[1])
            feat, state = net.unroll({k: v[t:t + 1] for k, v in x.items()}, torch.zeros(1, N, dtype=torch.bool), state)
            acted.append(feat[0])
    acted = torch.stack(acted)
    sh, sc = torch.stack(stored_h), torch.stack(stored_c)
    chunks = chunk_starts(T, N, L)
    seen = set()
    for mb in minibatches(chunks, 3, np.random.default_rng(0)):
        xb = {k: gather(v, mb, L) for k, v in x.items()}
        with torch.no_grad():
            feat, _ = net.unroll(xb, gather(starts, mb, L), gather_state(sh, sc, mb))
        for j, (t0, n) in enumerate(mb):
            torch.testing.assert_close(feat[:, j], acted[t0:t0 + L, n], rtol=1e-5, atol=1e-6)
            seen.add((t0, n))
    assert seen == set(chunks)
    # and a chunk started from a zero state instead would differ where the true state was not zero
    wrong, _ = net.unroll({k: gather(v, [(4, 0)], L) for k, v in x.items()}, gather(starts, [(4, 0)], L),
                          net.initial_state(1))
    assert not torch.allclose(wrong[:, 0], acted[4:8, 0])


def test_gae_hand_computed():
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [0.5], [0.5]])
    d = torch.tensor([[False], [True], [False]])
    adv, ret = compute_gae(r, v, d, last_value=torch.tensor([1.0]), gamma=0.9, lam=0.5)
    # t=2: 2 + 0.9*1 - 0.5 = 2.4 ; t=1 (terminal): 0 - 0.5 = -0.5 ; t=0: 1 + 0.9*0.5 - 0.5 + 0.45*(-0.5) = 0.725
    torch.testing.assert_close(adv[:, 0], torch.tensor([0.725, -0.5, 2.4]))
    torch.testing.assert_close(ret, adv + v)


def test_tiny_training_run_checkpoints_is_killed_and_resumes(tmp_path):
    import json
    import os
    import signal
    import subprocess
    import sys
    import time

    from factorynav.baselines.lstm_ppo.train import TrainConfig, load_checkpoint, train

    run_dir = tmp_path / "run"
    args = dict(task="FactoryNav-Region2-v0", num_envs=2, num_steps=16, seq_len=8, num_minibatches=2, update_epochs=2,
                eval_every=2, eval_episodes=1, checkpoint_every=1, max_episode_steps=40, wandb_mode="disabled")
    cmd = [sys.executable, "-m", "factorynav.baselines.lstm_ppo.train", "--run-dir", str(run_dir),
           "--total-env-steps", "100000"] + [f"--{k.replace('_', '-')}={v}" for k, v in args.items()]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 300
        while time.time() < deadline:
            log = run_dir / "log.jsonl"
            if log.exists() and log.read_text().count("\n") >= 3 and (run_dir / "last.pt").exists():
                break
            time.sleep(0.5)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    ck = load_checkpoint(run_dir / "last.pt")
    done = ck["update"]
    assert done >= 2
    adam_steps = {int(s["step"]) for s in ck["optimizer"]["state"].values()}
    assert adam_steps == {done * 2 * 2}  # updates x epochs x minibatches: the optimizer was saved too
    # as the code before the check's keys were named for its split wrote them: a resumed run (and
    # its log) goes on under today's names
    from factorynav.baselines.lstm_ppo.train import OLD_CHECK_KEYS, _save

    old_name = {new: old for old, new in OLD_CHECK_KEYS.items()}
    assert ck["state"]["evals"] and "best_validation" in ck["state"]
    ck["state"] = {old_name.get(k, k): v for k, v in ck["state"].items()}
    ck["state"]["evals"] = [{old_name.get(k, k): v for k, v in e.items()} for e in ck["state"]["evals"]]
    _save(run_dir / "last.pt", ck)
    rows = [json.loads(x) for x in (run_dir / "log.jsonl").read_text().splitlines()]
    (run_dir / "log.jsonl").write_text("".join(json.dumps({old_name.get(k, k): v for k, v in r.items()}) + "\n"
                                               for r in rows))
    state = train(TrainConfig(run_dir=str(run_dir), total_env_steps=ck["state"]["global_step"] + 60, **args))
    checks = [e["update"] for e in state["evals"] if "validation_success" in e]
    assert checks == list(range(2, state["update"] + 1, 2)) and state["best_validation"] >= 0
    assert "heldout_success" not in (run_dir / "log.jsonl").read_text()
    assert state["update"] > done and state["global_step"] >= ck["state"]["global_step"] + 60
    updates = [json.loads(x)["update"] for x in (run_dir / "log.jsonl").read_text().splitlines()]
    resumed = updates[updates.index(done + 1, len(updates) - (state["update"] - done)):]
    assert resumed == list(range(done + 1, state["update"] + 1))
    assert (run_dir / "best.pt").exists()

    # shipping the run: weights without optimizer, its log and meta, and the generated README
    import pytest

    from factorynav.baselines.lstm_ppo.train_regions import export_model, write_models_readme

    models = tmp_path / "models"
    with pytest.raises(ValueError, match="trained FactoryNav-Region2-v0, not FactoryNav-Full-v0"):
        export_model(run_dir, "global", "FactoryNav-Full-v0", models)
    meta = export_model(run_dir, "region2", "FactoryNav-Region2-v0", models)
    assert meta["env_steps_total"] == state["global_step"] and meta["updates_total"] == state["update"]
    # two stretches: the killed process and the resumed one, each with where it began
    assert [(st["update"], st["env_steps"] > 0) for st in meta["stretches"]] == [(0, False), (done, True)]
    assert "optimizer" not in torch.load(models / "region2.pt", weights_only=False)
    assert (models / "region2" / "log.jsonl").read_text() == (run_dir / "log.jsonl").read_text()
    # a run stopped under the old names ships its log under today's
    text_now = (run_dir / "log.jsonl").read_text()
    (run_dir / "log.jsonl").write_text(text_now.replace('"validation_success"', '"heldout_success"'))
    export_model(run_dir, "region2", "FactoryNav-Region2-v0", models)
    assert (models / "region2" / "log.jsonl").read_text() == text_now
    (run_dir / "log.jsonl").write_text(text_now)
    text = write_models_readme(models).read_text()
    assert f"{state['global_step']:,} (2 stretches: " in text and "# Shipped LSTM-PPO models of the agent `models`" in text
    assert f"{meta['validation_success_at_best']:.0%} (validation, 1 ep.)" in text and "world v1" not in text
    v1_meta = dict(meta)  # a world-v1 run: its checks were on held-out episodes
    v1_meta["heldout_success_at_best"] = v1_meta.pop("validation_success_at_best")
    del v1_meta["check_split"]
    (models / "region2" / "meta.json").write_text(json.dumps(v1_meta))
    text = write_models_readme(models).read_text()
    assert "(heldout, 1 ep.)" in text and "world v1" in text
    assert meta["env_steps_cumulative"] == state["global_step"]

    # a fine-tuned model counts the run it started from (here: as if `run` were a fine-tune of itself)
    from factorynav.baselines.lstm_ppo.train_regions import fine_tune_parent

    with pytest.raises(FileNotFoundError, match="ship region 3 first"):
        fine_tune_parent(3, tmp_path / "ft", models)
    assert fine_tune_parent(2, tmp_path / "ft", models) == str(tmp_path / "ft" / "parent.pt")
    (run_dir / "parent_meta.json").write_text((tmp_path / "ft" / "parent_meta.json").read_text())
    child = export_model(run_dir, "region2", "FactoryNav-Region2-v0", models)
    assert child["parent"]["env_steps_total"] == state["global_step"]
    assert child["env_steps_cumulative"] == 2 * state["global_step"]
    text = write_models_readme(models).read_text()
    one_run = f"{state['global_step']:,} (2 stretches: "
    assert f"| {2 * state['global_step']:,} | {one_run}" in text and f" + {one_run}" in text


def test_lstm_ppo_agent_needs_a_valid_checkpoint(tmp_path):
    import pytest

    from factorynav.benchmark.agents import build_agent

    from factorynav.benchmark.agents import AgentError

    with pytest.raises(AgentError, match="local region model"):
        build_agent("lstm_ppo").bind_task("FactoryNav-Full-v0")
    with pytest.raises(AgentError, match="has no model yet"):
        build_agent("lstm_ppo").act({})
    bad = tmp_path / "bad.pt"
    bad.write_text("not a checkpoint")
    with pytest.raises(ValueError, match="not a readable FactoryNav LSTM-PPO checkpoint"):
        build_agent("lstm_ppo", checkpoint=str(bad))
    with pytest.raises(FileNotFoundError, match="checkpoint not found"):
        build_agent("lstm_ppo", checkpoint=str(tmp_path / "missing.pt"))


def test_learning_on_the_target_in_view_variant(tmp_path):
    """A short fixed-seed run lifts greedy success far above the random agent's on the same episodes."""
    import numpy as np

    from factorynav.baselines.lstm_ppo import curriculum
    from factorynav.baselines.lstm_ppo.train import TrainConfig, train
    from factorynav.baselines.random_agent import RandomAgent
    from factorynav.benchmark.evaluate import run_episode
    from factorynav.tasks import make_env

    episodes = curriculum.write(curriculum.target_in_view(region=2, episodes=20), tmp_path / "view.json")
    env = make_env("FactoryNav-Region2-v0", split="heldout", max_episode_steps=40, episodes_path=str(episodes))
    try:
        random_success = np.mean([run_episode(env, RandomAgent(), i, 0)["success"] for i in range(20)])
    finally:
        env.close()
    state = train(TrainConfig(task="FactoryNav-Region2-v0", seed=0, episodes_path=str(episodes), max_episode_steps=40,
                              num_steps=128, lr=1e-3, total_env_steps=8000, eval_every=8, eval_episodes=20,
                              patience=100, run_dir=str(tmp_path / "run"), wandb_mode="disabled"))
    trained = [h["validation_success"] for h in state["evals"]]  # the checks run on the variant's validation split
    assert random_success <= 0.25
    assert max(trained) >= 0.7 and max(trained) >= random_success + 0.45, (random_success, trained)


def test_global_budget_is_the_region_models_steps_together(tmp_path, capsys):
    import json

    import pytest

    from factorynav.baselines.lstm_ppo import train_global

    with pytest.raises(FileNotFoundError, match="no shipped region models"):
        train_global.region_budget(tmp_path)
    for n, steps in ((1, 1000), (2, 2500)):
        (tmp_path / f"region{n}").mkdir()
        (tmp_path / f"region{n}" / "meta.json").write_text(json.dumps({"env_steps_total": steps}))
    assert train_global.region_budget(tmp_path) == 3500
    (tmp_path / "region2" / "meta.json").write_text(json.dumps(
        {"env_steps_total": 500, "parent": {"env_steps_total": 2500}}))  # fine-tuned: 2500 + 500
    assert train_global.region_budget(tmp_path) == 4000
    cfg = train_global.global_config("runs/x", 3500)
    assert (cfg.task, cfg.total_env_steps, cfg.channel_curriculum) == ("FactoryNav-Full-v0", 3500, False)
    assert cfg.patience * cfg.eval_every * cfg.num_envs * cfg.num_steps > 3500  # never stops before the budget
    assert train_global.main(["--ship-only", "--run-dir", str(tmp_path / "none")]) == 2
    assert "checkpoint not found" in capsys.readouterr().err
    assert train_global.main(["--total-env-steps", "0", "--run-dir", str(tmp_path / "none")]) == 2
    assert "must be positive" in capsys.readouterr().err


def test_channel_share_is_checked_and_sets_the_mix():
    import pytest

    from factorynav.baselines.lstm_ppo import curriculum

    with pytest.raises(ValueError, match="strictly between 0 and 1"):
        curriculum.region_curriculum(4, channel_share=1.0)
    shares = []
    for share in (0.25, 0.6):
        train = curriculum.region_curriculum(4, channel_share=share)["tasks"]["FactoryNav-Region4-v0"]["train"]
        shares.append(sum("-sub-" in e["episode_id"] for e in train) / len(train))
    assert abs(shares[0] - 0.25) < 0.06 and abs(shares[1] - 0.6) < 0.06, shares


def test_extra_training_targets_keep_the_splits_spacing_from_every_split_and_say_when_they_do_not_fit(capsys):
    import math

    import pytest

    from factorynav.baselines.lstm_ppo import curriculum
    from factorynav.tasks import episodes as ep
    from factorynav.tasks.occupancy import occupancy_for

    base = ep.load()
    occ = occupancy_for(base["generation"]["plan_seed"])
    g = ep.GenerationConfig()
    extra = curriculum.extra_training_targets(base, occ, 4, 12)
    assert extra == curriculum.extra_training_targets(base, occ, 4, 12)  # the same n, the same targets
    assert [t[2] for t in extra] == [f"R4-X{k:02d}" for k in range(12)]
    split_xy = [tuple(t["xy"]) for s in ep.SPLITS for t in base["targets"]["4"][s]]
    starts = [tuple(s[:2]) for s in base["starts"]["4"]]
    for i, (x, y, _) in enumerate(extra):
        assert occ.clearance_at(x, y) >= g.target_clearance and occ.component_of(x, y) == ep.reachable_component(occ)
        assert min(math.dist((x, y), p) for p in split_xy + [e[:2] for e in extra[:i]]) >= g.target_spacing
        assert min(math.dist((x, y), p) for p in starts) >= g.min_target_start_distance
    with pytest.raises(ValueError, match=r"does not fit region 3 .*could only place \d+ of 200"):
        curriculum.extra_training_targets(base, occ, 3, 200)
    with pytest.raises(ValueError, match="whole number >= 0"):
        curriculum.region_curriculum(4, extra_targets=-2)
    plain = curriculum.region_curriculum(4)["tasks"]["FactoryNav-Region4-v0"]
    more = curriculum.region_curriculum(4, extra_targets=12)["tasks"]["FactoryNav-Region4-v0"]
    ids = lambda eps: {e["target_id"] for e in eps}
    assert not any("-X" in t for t in ids(plain["train"]))
    assert {t[2] for t in extra} <= ids(more["train"]) and ids(plain["train"]) <= ids(more["train"])
    assert not ids(more["train"]) & {t["id"] for s in ("validation", "heldout") for t in base["targets"]["4"][s]}
    assert more["validation"] == plain["validation"]  # selection still uses the validation split
    from factorynav.baselines.dagger import train as dagger

    for argv, says in ((["--extra-targets", "-1"], ">= 0"), (["--extra-targets", "200", "--task", "FactoryNav-Region3-v0"], "does not fit"),
                       (["--extra-targets", "3", "--task", "FactoryNav-Full-v0"], "takes a region task")):
        with pytest.raises(SystemExit):
            dagger.main(argv + ["--run-dir", "/nonexistent"])
        assert says in capsys.readouterr().err


def test_extra_starts_drive_to_the_training_targets_only_and_bad_values_are_refused(capsys):
    import math

    import pytest

    from factorynav.baselines.lstm_ppo import curriculum
    from factorynav.baselines.lstm_ppo.train import parse_config
    from factorynav.tasks import episodes as ep
    from factorynav.tasks import factory_plan as fp
    from factorynav.tasks.occupancy import occupancy_for

    base = ep.load()
    occ = occupancy_for(base["generation"]["plan_seed"])
    g = ep.GenerationConfig()
    extra = curriculum.extra_start_poses(base, occ, 2, 12)
    assert extra == curriculum.extra_start_poses(base, occ, 2, 12) and len(extra) == 12
    own = [tuple(s[:2]) for s in base["starts"]["2"]]
    for i, (x, y, yaw) in enumerate(extra):
        assert fp.region_of(x, y) == 2 and occ.clearance_at(x, y) >= g.start_clearance and -math.pi <= yaw <= math.pi
        assert occ.component_of(x, y) == ep.reachable_component(occ)
        assert min(math.dist((x, y), p) for p in own + [e[:2] for e in extra[:i]]) >= 3.0
    with pytest.raises(ValueError, match=r"extra_starts=500 does not fit region 1"):
        curriculum.extra_start_poses(base, occ, 1, 500)
    plain = curriculum.region_curriculum(2)["tasks"]["FactoryNav-Region2-v0"]
    more = curriculum.region_curriculum(2, extra_starts=12)["tasks"]["FactoryNav-Region2-v0"]
    full = [e for e in more["train"] if "-cur-" in e["episode_id"] and e["start"] in [list(p) for p in extra]]
    assert len(full) >= 12 * 20  # each new start reaches most of the 40 targets
    train_ids = {t["id"] for t in base["targets"]["2"]["train"]}
    assert {e["target_id"] for e in more["train"] if "-cur-" in e["episode_id"]} == train_ids
    assert more["validation"] == plain["validation"] and len(more["train"]) > 1.5 * len(plain["train"])
    assert curriculum.curriculum_file_name(extra_starts=12) == "training_episodes_starts12.json"
    assert curriculum.curriculum_file_name() == "training_episodes.json"
    for argv, says in ((["--extra-starts", "-1"], "whole number >= 0"),
                       (["--extra-starts", "500"], "does not fit region 1"),
                       (["--extra-starts", "3", "--task", "FactoryNav-Full-v0"], "takes a region task"),
                       (["--extra-starts", "3", "--channel-curriculum", "false"], "--channel-curriculum true")):
        with pytest.raises(SystemExit):
            parse_config(argv)
        assert says in capsys.readouterr().err
    assert parse_config(["--extra-starts", "5", "--task", "FactoryNav-Region2-v0"]).extra_starts == 5


def test_truncation_bootstrap_only_where_the_time_limit_cut():
    from factorynav.baselines.lstm_ppo.train import truncation_bootstrap

    r = torch.tensor([1.0, 1.0, 1.0])
    v = torch.tensor([5.0, 5.0, 5.0])
    out = truncation_bootstrap(r, v, torch.tensor([True, False, False]), 0.9)
    assert torch.allclose(out, torch.tensor([5.5, 1.0, 1.0]))


def test_std_in_normalised_units_scales_with_the_action_range():
    from factorynav.baselines.lstm_ppo.model import LocalRegionNet, NetConfig

    feat = torch.zeros(1, 128)
    phys = LocalRegionNet(NetConfig(init_log_std=0.0)).heads(feat)[0].stddev
    norm = LocalRegionNet(NetConfig(init_log_std=0.0, std_units="normalised")).heads(feat)[0].stddev
    assert torch.allclose(phys, torch.ones(1, 2)) and torch.allclose(norm, torch.tensor([[0.5, 1.5]]))
    with pytest.raises(ValueError, match="std_units"):
        NetConfig(std_units="metres")


def test_critic_warmup_moves_only_the_value_head_then_the_policy_learns():
    """Fine-tuning an imitation-learned model: the first `critic_warmup_updates` fit V alone."""
    from factorynav.baselines.lstm_ppo.model import NetConfig
    from factorynav.baselines.lstm_ppo.train import Rollout, TrainConfig, ppo_update

    rng = np.random.default_rng(0)
    T, N, L = 16, 2, 8
    cfg = TrainConfig(num_steps=T, num_envs=N, seq_len=L, num_minibatches=2, update_epochs=2,
                      critic_warmup_updates=1, net=NetConfig(rgb_embed=16, depth_embed=8, lstm_hidden=16))
    torch.manual_seed(0)
    net = LocalRegionNet(cfg.net)
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    x = preprocess(_fake_obs(T, N, rng))
    h0 = net.initial_state(N)
    hidden = T, cfg.net.lstm_layers, N, cfg.net.lstm_hidden  # the state each step was acted from
    with torch.no_grad():
        feat, _ = net.unroll(x, torch.zeros(T, N, dtype=torch.bool), h0)
        dist, value = net.heads(feat)
        action = dist.sample()
        ro = Rollout(obs=x, start=torch.zeros(T, N, dtype=torch.bool), h=torch.zeros(hidden), c=torch.zeros(hidden),
                     action=action,
                     logprob=dist.log_prob(action).sum(-1), value=value, reward=torch.randn(T, N),
                     done=torch.zeros(T, N), valid=torch.ones(T, N), last_value=torch.zeros(N), env_time_s=0.0)
    adv, ret = torch.randn(T, N), torch.randn(T, N) + 5.0
    chunks = chunk_starts(T, N, L)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    ppo_update(net, opt, ro, adv, ret, chunks, np.random.default_rng(0), cfg, update_index=0)
    moved = {k for k, v in net.state_dict().items() if not torch.equal(v, before[k])}
    assert moved == {"value.weight", "value.bias"}
    ppo_update(net, opt, ro, adv, ret, chunks, np.random.default_rng(0), cfg, update_index=1)
    moved = {k for k, v in net.state_dict().items() if not torch.equal(v, before[k])}
    assert {"mean.weight", "log_std"} <= moved and any(k.startswith("lstm.") for k in moved)


def test_geodesic_shaping_telescopes_and_leaves_the_observation_alone():
    """With gamma = 1 the added terms sum to Phi(end) - Phi(start) (0 at a terminal state), the
    geodesic is never shorter than the straight line, and the shaped env's observations (R(t-1)
    included) are the plain env's, step for step."""
    import math

    from factorynav.baselines.lstm_ppo.shaping import PotentialShaping
    from factorynav.tasks import make_env

    shaped, plain = PotentialShaping(make_env("FactoryNav-Region1-v0"), gamma=1.0), make_env("FactoryNav-Region1-v0")
    o1, i1 = shaped.reset(seed=0, options={"episode_index": 3})
    o2, _ = plain.reset(seed=0, options={"episode_index": 3})
    assert i1["eq2_reward"] == 0.0
    phi0, added, rng = shaped._phi, 0.0, np.random.default_rng(0)
    assert phi0 < 0  # this episode's target is behind an obstacle: the geodesic is longer
    for _ in range(300):
        a = np.array([0.6, rng.uniform(-0.5, 0.5)], np.float32)
        o1, r1, term, trunc, info = shaped.step(a)
        o2, r2, *_ = plain.step(a)
        assert info["eq2_reward"] == pytest.approx(r2) and all(np.array_equal(o1[k], o2[k]) for k in o1)
        added += r1 - info["eq2_reward"]
        base = shaped.unwrapped
        x, y = base.robot_pose[0, :2].tolist()
        tx, ty = shaped._target
        assert shaped._field(x, y) >= math.hypot(tx - x, ty - y) - 0.15  # one grid cell of slack
        if term or trunc:
            break
    assert added == pytest.approx((0.0 if term else shaped._phi) - phi0, abs=1e-6)
    assert abs(added) > 0.1  # the shaping did something
    with pytest.raises(ValueError, match="gamma"):
        PotentialShaping(plain, gamma=0.0)
    shaped.close()
    plain.close()


def test_clearance_shaping_costs_closeness_at_once_refunds_it_at_the_end_and_bad_values_are_refused():
    """Driving straight into the room: Phi is 0 with a gap above the margin and -w per metre below
    it; the added terms telescope (gamma = 1) to -Phi(start), a collision's last step included."""
    from factorynav.baselines.lstm_ppo.shaping import PotentialShaping
    from factorynav.baselines.lstm_ppo.train import TrainConfig, parse_config
    from factorynav.tasks import make_env

    env = PotentialShaping(make_env("FactoryNav-Region1-v0"), gamma=1.0, geodesic=False, clearance_shaping=4.0,
                           clearance_margin=0.5)
    env.reset(seed=0, options={"episode_index": 0})
    phi0, added, phis = env._phi, 0.0, []
    for _ in range(400):
        _, r, term, trunc, info = env.step(np.array([0.8, 0.0], np.float32))
        added += r - info["eq2_reward"]
        base = env.unwrapped
        gap = float(base.occupancy.clearance_at(*base.robot_pose[0, :2].tolist())) - base.occupancy.robot_radius
        phis.append(env._phi)
        if not term:
            assert env._phi == pytest.approx(-4.0 * max(0.0, 0.5 - gap))
        if term or trunc:
            break
    assert term and info["collision"]  # straight ahead meets something
    assert min(phis[:-1]) < -0.5  # it was told before the body touched
    assert added == pytest.approx(-phi0, abs=1e-6)
    env.close()
    for bad, match in ((dict(clearance_shaping=-1.0), "clearance_shaping must be in"),
                       (dict(clearance_margin=0.0), "clearance_margin must be"),
                       (dict(clearance_shaping=float("nan")), "finite number")):
        with pytest.raises(ValueError, match=match):
            TrainConfig(**bad)
    with pytest.raises(SystemExit):
        parse_config(["--clearance-shaping", "-2"])
    plain = make_env("FactoryNav-Region1-v0")
    with pytest.raises(ValueError, match="neither term"):
        PotentialShaping(plain, gamma=0.99, geodesic=False)
    plain.close()


def test_make_vec_env_wraps_every_env_and_refuses_a_non_callable():
    from functools import partial

    from factorynav.baselines.lstm_ppo.shaping import PotentialShaping
    from factorynav.tasks import make_vec_env

    with pytest.raises(ValueError, match="env_wrapper"):
        make_vec_env("FactoryNav-Region1-v0", 2, env_wrapper="shaping")
    envs = make_vec_env("FactoryNav-Region1-v0", 2, env_wrapper=partial(PotentialShaping, gamma=0.99))
    try:
        envs.reset(seed=0, options=[{"episode_index": 3}, {"episode_index": 3}])
        _, reward, _, _, info = envs.step(np.array([[0.5, 0.3], [0.5, 0.3]], np.float32))
        assert info["_eq2_reward"].all()  # the worker's env is wrapped too
        assert np.allclose(info["eq2_reward"][0], info["eq2_reward"][1])
        assert not np.allclose(reward, info["eq2_reward"])
    finally:
        envs.close()


def test_a_shipped_models_command_rebuilds_its_config_network_included(tmp_path):
    """The command recorded in a model's meta (train_regions._command) parses back to the run's config."""
    import dataclasses

    from factorynav.baselines.lstm_ppo.model import NetConfig
    from factorynav.baselines.lstm_ppo.train import TrainConfig, parse_config
    from factorynav.baselines.lstm_ppo.train_regions import _command

    cfg = TrainConfig(task="FactoryNav-Region3-v0", geodesic_shaping=True, ent_coef=0.003, run_dir=str(tmp_path),
                      net=NetConfig(std_units="normalised", init_log_std=-0.7))
    args = _command(dataclasses.asdict(cfg))[3:]
    assert "--net-std-units" in args and "--geodesic-shaping" in args
    assert parse_config(args) == cfg
    with pytest.raises(SystemExit):
        parse_config(["--net-std-units", "metres"])


def test_acting_step_gives_the_same_actions_and_restores_onednn():
    from factorynav.baselines.lstm_ppo.model import acting_step

    torch.manual_seed(0)
    net = LocalRegionNet()
    x = {k: v[0] for k, v in preprocess(_fake_obs(1, 2, np.random.default_rng(1))).items()}
    start, state = torch.zeros(1, 2, dtype=torch.bool), net.initial_state(2)
    with torch.no_grad():
        want = net.heads(net.unroll({k: v[None] for k, v in x.items()}, start, state)[0][0])[0].mean
    before = torch.backends.mkldnn.enabled
    with acting_step():
        assert not torch.backends.mkldnn.enabled and not torch.is_grad_enabled()
        got = net.heads(net.unroll({k: v[None] for k, v in x.items()}, start, state)[0][0])[0].mean
    assert torch.allclose(got, want, atol=1e-6)
    with pytest.raises(RuntimeError), acting_step():
        raise RuntimeError("an env failed mid-rollout")
    assert torch.backends.mkldnn.enabled == before and torch.is_grad_enabled()


def test_cpu_budget_reports_each_part_and_the_ceiling_they_imply(capsys):
    import re

    from factorynav.baselines.lstm_ppo import cpu_budget

    cpu_budget.main(["--env-steps", "30", "--acting-calls", "5", "--updates", "1", "--cores", "2"])
    out = capsys.readouterr().out
    parts = [float(v) for v in re.search(r"env step ([\d.]+), acting ([\d.]+), PPO update ([\d.]+); total ([\d.]+)",
                                         out).groups()]
    assert all(v > 0 for v in parts) and abs(sum(parts[:3]) - parts[3]) < 0.02
    ceiling = int(re.search(r"all busy: (\d+) env steps/s", out).group(1))
    # the printed total is rounded to 0.01 ms and the ceiling to a whole step: on a fast machine
    # (2.5 ms a step) that rounding alone moves 2000 / total by more than one step
    assert 2000 / (parts[3] + 0.005) - 0.5 <= ceiling <= 2000 / (parts[3] - 0.005) + 0.5
    for bad in (["--updates", "0"], ["--task", "FactoryNav-Region9-v0"]):
        with pytest.raises(SystemExit):
            cpu_budget.main(bad)
    assert "accepted: FactoryNav-Region1-v0" in capsys.readouterr().err


def test_annealed_lr_falls_to_zero_and_target_kl_cuts_the_epochs():
    """`anneal_lr`: lr at a step count is a function of the counters (a resume continues it);
    `target_kl`: an update whose first epoch moves the policy past the limit runs one epoch."""
    from factorynav.baselines.lstm_ppo.model import NetConfig
    from factorynav.baselines.lstm_ppo.train import Rollout, TrainConfig, parse_config, ppo_update, scheduled_lr

    cfg = TrainConfig(total_env_steps=1000, lr=1e-3, anneal_lr=True)
    assert [scheduled_lr(cfg, s) for s in (0, 250, 1000, 1200)] == pytest.approx([1e-3, 7.5e-4, 0.0, 0.0])
    assert scheduled_lr(TrainConfig(lr=1e-3), 10**6) == 1e-3
    with pytest.raises(ValueError, match="target_kl"):
        TrainConfig(target_kl=0.0)
    with pytest.raises(SystemExit):
        parse_config(["--target-kl", "-1"])
    assert parse_config(["--target-kl", "0.02", "--anneal-lr", "true"]).target_kl == 0.02

    rng = np.random.default_rng(0)
    T, N, L = 16, 2, 8
    small = NetConfig(rgb_embed=16, depth_embed=8, lstm_hidden=16)
    x = preprocess(_fake_obs(T, N, rng))
    torch.manual_seed(0)
    template = LocalRegionNet(small)
    hidden = T, small.lstm_layers, N, small.lstm_hidden
    with torch.no_grad():
        feat, _ = template.unroll(x, torch.zeros(T, N, dtype=torch.bool), template.initial_state(N))
        dist, value = template.heads(feat)
        action = dist.sample()
        ro = Rollout(obs=x, start=torch.zeros(T, N, dtype=torch.bool), h=torch.zeros(hidden), c=torch.zeros(hidden),
                     action=action, logprob=dist.log_prob(action).sum(-1), value=value, reward=torch.randn(T, N),
                     done=torch.zeros(T, N), valid=torch.ones(T, N), last_value=torch.zeros(N), env_time_s=0.0)
    adv, ret = torch.randn(T, N), torch.randn(T, N)
    chunks = chunk_starts(T, N, L)
    epochs = {}
    for limit in (None, 1e-9):
        net = LocalRegionNet(small)
        net.load_state_dict(template.state_dict())
        cfg = TrainConfig(num_steps=T, num_envs=N, seq_len=L, num_minibatches=2, update_epochs=4, target_kl=limit, net=small)
        out = ppo_update(net, torch.optim.Adam(net.parameters(), lr=1e-2), ro, adv, ret, chunks,
                         np.random.default_rng(0), cfg)
        epochs[limit] = int(out[-1])
    assert epochs == {None: 4, 1e-9: 1}


def test_tanh_gaussian_keeps_draws_in_range_acts_like_its_clipped_parent_and_trains():
    """`action_dist='tanh_gaussian'`: no draw beyond the range, the same greedy action as the
    clipped Gaussian on the same weights, a finite action entropy that falls once the draws pile on a
    bound, and PPO's ratio on the stored pre-tanh draws (1 before the first step)."""
    from factorynav.baselines.lstm_ppo.agent import policy_action
    from factorynav.baselines.lstm_ppo.model import NetConfig, TanhGaussian
    from factorynav.baselines.lstm_ppo.train import Rollout, TrainConfig, ppo_update

    with pytest.raises(ValueError, match="action_dist must be one of"):
        NetConfig(action_dist="beta")
    with pytest.raises(ValueError, match="needs std_units 'normalised'"):
        NetConfig(action_dist="tanh_gaussian")
    small = dict(rgb_embed=16, depth_embed=8, lstm_hidden=16, std_units="normalised", init_log_std=1.0)
    torch.manual_seed(0)
    clipped = LocalRegionNet(NetConfig(**small))
    squashed = LocalRegionNet(NetConfig(**small, action_dist="tanh_gaussian"))
    squashed.load_state_dict(clipped.state_dict())
    rng = np.random.default_rng(0)
    T, N, L = 16, 2, 8
    x = preprocess(_fake_obs(T, N, rng))
    with torch.no_grad():
        feat, _ = clipped.unroll(x, torch.zeros(T, N, dtype=torch.bool), clipped.initial_state(N))
        d_clip, _ = clipped.heads(feat)
        d_tanh, value = squashed.heads(feat)
    assert isinstance(d_tanh, TanhGaussian) and torch.allclose(d_tanh.mean, d_clip.mean)
    low, high = torch.tensor([0.0, -1.5]), torch.tensor([1.0, 1.5])
    clip_draws = policy_action(d_clip, torch.Generator().manual_seed(1))
    tanh_draws = policy_action(d_tanh, torch.Generator().manual_seed(1))
    assert ((clip_draws < low) | (clip_draws > high)).any()  # std e^1 of half the range: many draws fall outside
    assert ((tanh_draws >= low) & (tanh_draws <= high)).all()
    wide = TanhGaussian(torch.zeros(4000, 2), torch.full((4000, 2), 3.0), low, (high - low) / 2)
    narrow = TanhGaussian(torch.zeros(4000, 2), torch.full((4000, 2), 0.5), low, (high - low) / 2)
    # the Gaussian before the tanh has the larger entropy when wide; the action's is smaller (piled on the bounds)
    assert torch.isfinite(wide.entropy()).all() and wide.entropy().mean() < narrow.entropy().mean()

    cfg = TrainConfig(num_steps=T, num_envs=N, seq_len=L, num_minibatches=2, update_epochs=1, ent_coef=0.01,
                      net=NetConfig(**small, action_dist="tanh_gaussian"))
    with torch.no_grad():
        raw = d_tanh.sample()
        hidden = T, cfg.net.lstm_layers, N, cfg.net.lstm_hidden
        ro = Rollout(obs=x, start=torch.zeros(T, N, dtype=torch.bool), h=torch.zeros(hidden), c=torch.zeros(hidden),
                     action=raw, logprob=d_tanh.log_prob(raw).sum(-1), value=value, reward=torch.randn(T, N),
                     done=torch.zeros(T, N), valid=torch.ones(T, N), last_value=torch.zeros(N), env_time_s=0.0)
    opt = torch.optim.Adam(squashed.parameters(), lr=1e-3)
    pg, _v, ent, kl, clip_fraction, epochs = ppo_update(squashed, opt, ro, torch.randn(T, N), torch.randn(T, N),
                                                       chunk_starts(T, N, L), np.random.default_rng(0), cfg)
    assert np.isfinite([pg, ent, kl]).all() and epochs == 1 and kl < 0.05


def test_init_from_may_switch_the_action_distribution_but_not_the_network(tmp_path):
    import dataclasses

    from factorynav.baselines.lstm_ppo.model import NetConfig
    from factorynav.baselines.lstm_ppo.train import TrainConfig, _start_or_resume

    small = NetConfig(rgb_embed=16, depth_embed=8, lstm_hidden=16, std_units="normalised")
    torch.manual_seed(0)
    parent = LocalRegionNet(small)
    torch.save(dict(model=parent.state_dict(), config=dict(task="FactoryNav-Region4-v0", net=dataclasses.asdict(small)),
                    update=3, state=dict(global_step=1000)), tmp_path / "parent.pt")
    for net_cfg, ok in ((dataclasses.replace(small, action_dist="tanh_gaussian"), True),
                        (dataclasses.replace(small, lstm_hidden=32), False)):
        cfg = TrainConfig(task="FactoryNav-Region4-v0", init_from=str(tmp_path / "parent.pt"), net=net_cfg)
        net = LocalRegionNet(net_cfg)
        opt = torch.optim.Adam(net.parameters())
        if ok:
            _start_or_resume(cfg, tmp_path / f"run_{net_cfg.action_dist}", net, opt)
            assert all(torch.equal(v, parent.state_dict()[k]) for k, v in net.state_dict().items())
        else:
            with pytest.raises(ValueError, match="has network"):
                _start_or_resume(cfg, tmp_path / "run_wider", net, opt)
    # a parent with its std in physical units (as the DAgger models): the units may change only
    # where the log-std is set anew, since the learnt one would mean something else in the new units
    physical = dataclasses.replace(small, std_units="physical")
    torch.save(dict(model=parent.state_dict(), config=dict(task="FactoryNav-Region4-v0", net=dataclasses.asdict(physical)),
                    update=3, state=dict(global_step=1000)), tmp_path / "physical.pt")
    tanh = dataclasses.replace(small, action_dist="tanh_gaussian")
    for log_std, ok in ((-1.6, True), (None, False)):
        cfg = TrainConfig(task="FactoryNav-Region4-v0", init_from=str(tmp_path / "physical.pt"), net=tanh,
                          fine_tune_log_std=log_std)
        net = LocalRegionNet(tanh)
        opt = torch.optim.Adam(net.parameters())
        if ok:
            _start_or_resume(cfg, tmp_path / "run_units", net, opt)
            assert torch.allclose(net.log_std, torch.full_like(net.log_std, -1.6))
            assert torch.equal(net.state_dict()["mean.weight"], parent.state_dict()["mean.weight"])
        else:
            with pytest.raises(ValueError, match="has network"):
                _start_or_resume(cfg, tmp_path / "run_units_kept", net, opt)


def test_borrowed_episodes_are_the_other_regions_training_episodes_only_and_bad_shares_are_refused(tmp_path, capsys):
    import pytest

    from factorynav.baselines.dagger import train as dagger
    from factorynav.baselines.lstm_ppo import curriculum
    from factorynav.tasks import episodes as ep
    from factorynav.tasks.occupancy import occupancy_for

    base = ep.load()
    occ = occupancy_for(base["generation"]["plan_seed"])
    lent = curriculum.borrowed_episodes(base, occ, 1, 0.5, 300)
    fewer = curriculum.borrowed_episodes(base, occ, 1, 0.2, 300)
    assert len(lent) == 300 and len(fewer) == 75
    ids = [e["episode_id"] for e in lent]
    assert len(set(ids)) == len(ids) and {e["episode_id"] for e in fewer} <= set(ids)  # one fixed draw, cut shorter
    train_ids = {t["id"] for r in ("2", "3", "4") for t in base["targets"][r]["train"]}
    assert {e["target_id"] for e in lent} <= train_ids  # never a validation or held-out target
    assert {e["start_region"] for e in lent} == {e["target_region"] for e in lent} == {2, 3, 4}
    assert all(e["geodesic_distance"] >= 1.5 for e in lent)
    with pytest.raises(ValueError, match=r"the other regions have \d+"):
        curriculum.borrowed_episodes(base, occ, 1, 0.75, 5000)
    assert curriculum.curriculum_file_name(borrow_share=0.5) == "training_episodes_borrow0.5.json"
    for argv, says in ((["--borrow-share", "0.9"], "--borrow-share must lie in [0, 0.75]"),
                       (["--borrow-share", "0.5", "--task", "FactoryNav-Full-v0"], "takes a region task")):
        with pytest.raises(SystemExit):
            dagger.main([*argv, "--run-dir", str(tmp_path / "never")])
        assert says in capsys.readouterr().err
    assert not (tmp_path / "never").exists()
