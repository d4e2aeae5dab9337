"""The task envs: gymnasium compliance, determinism, eq. (2), termination, bad input."""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import factorynav.tasks as T
from factorynav.baselines.path_following import PurePursuit
from factorynav.tasks import factory_plan as fp
from factorynav.tasks.nav_env import DEPTH_RANGE_M, RewardConfig

ALL_TASKS = list(T.TASKS)


@pytest.mark.parametrize("task_id", ALL_TASKS)
def test_check_env_passes_with_its_defaults(make_shared_env, task_id):
    """Gymnasium's checker as it is, render checks included (it remakes the env from its spec
    for every listed render mode)."""
    env = make_shared_env(task_id, "train")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice about wrappers/asymmetric boxes, not failures
        check_env(env)
    assert env.metadata["render_modes"] == ("rgb_array", "sensors", "all") and env.metadata["render_fps"] == 10
    assert gym.envs.registration.EnvSpec.from_json(env.spec.to_json()).entry_point == "factorynav.tasks.make:make_env"


def test_render_modes_follow_gymnasium(make_shared_env):
    env = make_shared_env("FactoryNav-Region1-v0", "train")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert env.render() is None  # no render mode: a warning, no picture
    assert any("render mode" in str(w.message) for w in caught)
    with pytest.raises(ValueError, match="unsupported render_mode 'human'"):
        T.make_env("FactoryNav-Region1-v0", render_mode="human")


def test_heldout_split_passes_check_env(make_shared_env):
    env = make_shared_env("FactoryNav-Region1-v0", "heldout")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
    assert env.unwrapped.split == "heldout"
    ids = {e["target_id"] for e in env.unwrapped.episodes}
    assert all(i.startswith("R1-H") for i in ids)


def test_observation_matches_the_paper_and_the_space(make_shared_env):
    env = make_shared_env("FactoryNav-Region2-v0")
    obs, info = env.reset(seed=1)
    space = env.observation_space
    assert obs["rgb"].shape == (48, 64, 3) and obs["rgb"].dtype == np.uint8
    assert obs["depth"].shape == (24, 32, 1) and obs["depth"].dtype == np.float32
    assert obs["target"].shape == (2,) and obs["prev_velocity"].shape == (2,) and obs["prev_reward"].shape == (1,)
    for _ in range(20):
        assert space.contains(obs), {k: (v.dtype, v.shape) for k, v in obs.items()}
        obs, *_ = env.step(env.action_space.sample())
    assert 0.05 <= obs["depth"].min() and obs["depth"].max() <= DEPTH_RANGE_M
    assert obs["rgb"].std() > 5  # a real picture, not a blank frame


def test_polar_target_is_in_the_robot_frame(make_shared_env):
    env = make_shared_env("FactoryNav-Region2-v0")
    obs, info = env.reset(seed=3)
    x, y, yaw = env.unwrapped.robot_pose[0].tolist()
    tx, ty = env.unwrapped.current_episodes[0]["target"]
    dist, bearing = obs["target"]
    assert dist == pytest.approx(math.dist((x, y), (tx, ty)), abs=1e-4)
    expected = (math.atan2(ty - y, tx - x) - yaw + math.pi) % (2 * math.pi) - math.pi
    assert bearing == pytest.approx(expected, abs=1e-4)
    # turning left by w*dt lowers the bearing by the same amount
    obs2, *_ = env.step(np.array([0.0, 1.0], np.float32))
    turned = env.unwrapped.robot_pose[0, 2].item() - yaw
    assert turned == pytest.approx(0.1, abs=0.02)
    diff = (obs2["target"][1] - bearing + math.pi) % (2 * math.pi) - math.pi
    assert diff == pytest.approx(-turned, abs=1e-3)


def test_info_holds_the_episode_metrics(make_shared_env):
    env = make_shared_env("FactoryNav-Region3-v0")
    obs, info = env.reset(seed=0, options={"episode_index": 4})
    ep = env.unwrapped.current_episodes[0]
    assert ep["episode_id"] == "R3-train-004"
    for key in ("success", "collision", "distance_to_target", "geodesic_distance", "path_length", "region"):
        assert key in info
    assert info["geodesic_distance"] == pytest.approx(ep["geodesic_distance"], rel=1e-5)
    assert info["region"] == 3 and info["path_length"] == 0
    for _ in range(10):  # the velocity drive takes a step to spin up from rest
        _, _, term, _, info = env.step(np.array([0.5, 0.0], np.float32))
        assert not term
    assert info["path_length"] == pytest.approx(0.5, abs=0.03)


def _rollout(env, seed, actions, options=None):
    obs, info = env.reset(seed=seed, options=options)
    frames = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        frames.append(obs)
        if term or trunc:
            break
    return info["episode_index"], frames


def test_same_seed_same_episode_and_observations(make_shared_env):
    from factorynav.tasks import make_env

    actions = np.random.default_rng(0).uniform([0, -1], [0.5, 1], size=(15, 2)).astype(np.float32)
    env_a = make_shared_env("FactoryNav-Region4-v0")
    ep1, f1 = _rollout(env_a, 123, actions)
    ep2, f2 = _rollout(env_a, 123, actions)
    env_b = make_env("FactoryNav-Region4-v0")
    try:
        ep3, f3 = _rollout(env_b, 123, actions)
    finally:
        env_b.close()
    assert ep1 == ep2 == ep3
    for a, b, c in zip(f1, f2, f3):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
            np.testing.assert_array_equal(a[k], c[k])
    ep4, _ = _rollout(env_a, 7, actions[:1])
    eps = {_rollout(env_a, s, actions[:1])[0] for s in range(8)}
    assert len(eps) > 1  # different seeds pick different episodes


def _face_the_west_wall(env):
    """Put the robot 1 m from region 1's west wall, facing it."""
    occ = env.unwrapped.occupancy
    for y in np.arange(2.0, 22.0, 0.25):
        x = fp.WORLD_BOUNDS[0] + 1.0
        if occ.line_of_sight((x, y), (x - 0.5, y)) and occ.clearance_at(x, y) >= 0.7:
            break
    base = env.unwrapped
    qpos = base.agent.robot.get_qpos().clone()
    qpos[0, :3] = qpos.new_tensor([x, y, math.pi])
    base.agent.robot.set_qpos(qpos)
    base._prev_xy = qpos[:, :2].clone()
    return x, y


def test_driving_into_a_wall_is_a_collision_with_r_c(make_shared_env):
    env = make_shared_env("FactoryNav-Region1-v0")
    env.reset(seed=0)
    _face_the_west_wall(env)
    rc = env.unwrapped.reward_config
    for step in range(60):
        obs, r, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        if term:
            break
    assert term and not trunc
    assert info["collision"] and not info["success"]
    assert r == rc.r_c
    assert 4 <= step <= 15  # about 1 m minus the robot's radius at 1 m/s, 10 Hz
    assert obs["prev_reward"][0] == rc.r_c


def test_reward_override_at_make_time():
    env = gym.make("FactoryNav-Region1-v0", reward_config={"r_c": -3.5, "c_t": -0.2})
    try:
        base = env.unwrapped
        assert base.reward_config.r_c == -3.5 and base.reward_config.c_t == -0.2
        assert base.reward_config.r_a == RewardConfig.r_a
    finally:
        env.close()


@pytest.mark.parametrize("task_id,episode_index", [("FactoryNav-Region1-v0", 0), ("FactoryNav-Region4-v0", 7),
                                                   ("FactoryNav-Full-v0", 3)])
def test_scripted_drive_reaches_the_target_with_r_a_and_eq2_holds(make_shared_env, task_id, episode_index):
    env = make_shared_env(task_id)
    base = env.unwrapped
    rc = base.reward_config
    obs, info = env.reset(seed=0, options={"episode_index": episode_index})
    # the oracle's clearance-keeping plan (the stored shortest path hugs corners at the robot's radius)
    from factorynav.baselines.oracle import ClearancePlanner

    ep0 = base.current_episodes[0]
    follower = PurePursuit(ClearancePlanner(base.occupancy).plan(tuple(ep0["start"][:2]), tuple(ep0["target"])))
    prev_d = info["distance_to_target"]
    regions = {info["region"]}
    for _ in range(base.task.max_episode_steps):
        x, y, yaw = base.robot_pose[0].tolist()
        a = follower.action(x, y, yaw)
        obs, r, term, trunc, info = env.step(a)
        regions.add(info["region"])
        d = info["distance_to_target"]
        if not term:
            expected = rc.c_r * (prev_d - d) + rc.c_l * a[0] + rc.c_a * a[1] ** 2 + rc.c_t
            assert r == pytest.approx(expected, abs=1e-5)
        np.testing.assert_allclose(obs["prev_velocity"], a, atol=1e-6)
        assert obs["prev_reward"][0] == pytest.approx(r)
        prev_d = d
        if term or trunc:
            break
    assert term and info["success"] and not info["collision"]
    assert r == rc.r_a and d < base.task.arrival_radius
    ep = base.current_episodes[0]
    assert regions == {ep["start_region"], *range(min(ep["start_region"], ep["target_region"]),
                                                   max(ep["start_region"], ep["target_region"]) + 1)}


def test_actions_are_clipped_to_the_documented_bounds(make_shared_env):
    env = make_shared_env("FactoryNav-Region2-v0")
    env.reset(seed=5)
    obs, *_ = env.step(np.array([7.0, -9.0], np.float32))
    np.testing.assert_allclose(obs["prev_velocity"], [1.0, -1.5])
    np.testing.assert_allclose(env.action_space.low, [0.0, -1.5])
    np.testing.assert_allclose(env.action_space.high, [1.0, 1.5])


def test_step_limit_truncates():
    env = T.make_env("FactoryNav-Region2-v0", max_episode_steps=5)
    try:
        env.reset(seed=0)
        for i in range(5):
            _, _, term, trunc, _ = env.step(np.array([0.0, 0.5], np.float32))
        assert trunc and not term
    finally:
        env.close()


# --- bad input -------------------------------------------------------------------------------
def test_unknown_task_id_names_the_accepted_ones():
    with pytest.raises(ValueError, match="accepted: .*FactoryNav-Region1-v0.*FactoryNav-Full-v0"):
        T.make_env("FactoryNav-Region7-v0")
    with pytest.raises(gym.error.Error, match="FactoryNav"):
        gym.make("FactoryNav-Region7-v0")


def test_unknown_split_names_the_accepted_ones():
    with pytest.raises(ValueError, match=r"unknown split 'test'.*accepted: \['train', 'validation', 'heldout'\]"):
        gym.make("FactoryNav-Region1-v0", split="test")


def test_unknown_or_bad_reward_coefficient():
    with pytest.raises(ValueError, match=r"unknown reward coefficient.*\['r_x'\].*accepted: \['r_c', 'r_a', 'c_r'"):
        RewardConfig.from_overrides({"r_x": 1.0})
    with pytest.raises(ValueError, match="finite number"):
        RewardConfig.from_overrides({"r_c": float("nan")})
    with pytest.raises(ValueError, match="c_d is the task's arrival radius"):
        RewardConfig.from_overrides({"c_d": 0.3})
    with pytest.raises(ValueError, match="unknown reward coefficient"):
        gym.make("FactoryNav-Region1-v0", reward_config={"collision": -1})


def test_bad_actions_are_rejected_clearly(make_shared_env):
    env = make_shared_env("FactoryNav-Region2-v0")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\).*got shape \(3,\)"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN or inf"):
        env.step(np.array([np.nan, 0.0], np.float32))
    with pytest.raises(TypeError, match="action must be an array"):
        env.step("forward")
    with pytest.raises(TypeError, match="action must be an array"):
        env.step({"v": 1.0})


def test_bad_episode_choice(make_shared_env):
    env = make_shared_env("FactoryNav-Region2-v0")
    with pytest.raises(ValueError, match=r"out of range.*0\.\.99"):
        env.reset(options={"episode_index": 100})
    with pytest.raises(ValueError, match="unknown episode_id"):
        env.reset(options={"episode_id": "nope"})
    with pytest.raises(TypeError, match="options must be a dict"):
        env.reset(options=["episode_index", 3])
    obs, info = env.reset(options={"episode_id": "R2-train-010"})
    assert env.unwrapped.current_episodes[0]["episode_id"] == "R2-train-010"


def test_make_env_rejects_batched_kwargs():
    with pytest.raises(ValueError, match="num_envs"):
        T.make_env("FactoryNav-Region1-v0", num_envs=4)


def test_target_cube_marks_the_target_in_the_split_colour(make_shared_env):
    from factorynav.tasks.nav_env import TARGET_COLORS

    for split in ("train", "heldout"):
        env = make_shared_env("FactoryNav-Region1-v0", split)
        env.reset(seed=2)
        base = env.unwrapped
        p = base.target_cube.pose.p[0].tolist()
        assert p[:2] == pytest.approx(base.current_episodes[0]["target"], abs=1e-5)
        body = base.target_cube._objs[0].find_component_by_type(__import__("sapien").render.RenderBodyComponent)
        color = body.render_shapes[0].material.base_color
        assert tuple(round(c, 3) for c in color) == tuple(round(c, 3) for c in TARGET_COLORS[split])


def test_normalized_actions_map_onto_the_physical_range():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the space is float32 from the start, not cast with a warning
        env = T.make_env("FactoryNav-Region1-v0", normalized_actions=True)
    try:
        assert np.allclose(env.action_space.low, -1) and np.allclose(env.action_space.high, 1)
        assert env.action_space.dtype == np.float32
        env.reset(seed=0)
        obs, *_ = env.step(np.array([-1.0, 1.0], np.float32))
        assert np.allclose(obs["prev_velocity"], [0.0, 1.5], atol=1e-5)  # stand still, turn left at full rate
        obs, *_ = env.step(np.array([0.0, -0.5], np.float32))
        assert np.allclose(obs["prev_velocity"], [0.5, -0.75], atol=1e-5)
    finally:
        env.close()
    with pytest.raises(ValueError, match="normalized_actions"):
        T.make_env("FactoryNav-Region1-v0", normalized_actions="yes")


@pytest.mark.parametrize("reward_mode", ["none", "sparse"])
def test_previous_velocity_and_reward_follow_the_step_in_every_reward_mode(reward_mode):
    env = T.make_env("FactoryNav-Region2-v0", reward_mode=reward_mode)
    try:
        env.reset(seed=0)
        obs, reward, *_ = env.step(np.array([0.4, -0.3], np.float32))
        assert np.allclose(obs["prev_velocity"], [0.4, -0.3])
        assert obs["prev_reward"][0] == pytest.approx(reward)
        obs, reward, *_ = env.step(np.array([0.1, 0.6], np.float32))
        assert np.allclose(obs["prev_velocity"], [0.1, 0.6])  # it moves on: not frozen at the reset's zeros
    finally:
        env.close()


def test_reward_override_changes_the_reward_itself():
    """Not only stored: a stronger time penalty lowers every step's reward by exactly the difference."""
    rewards = {}
    for c_t in (-0.03, -1.0):
        env = T.make_env("FactoryNav-Region2-v0", reward_config={"c_t": c_t})
        try:
            env.reset(seed=3, options={"episode_index": 3})
            rewards[c_t] = [env.step(np.array([0.3, 0.1], np.float32))[1] for _ in range(5)]
        finally:
            env.close()
    assert np.allclose(np.subtract(rewards[-0.03], rewards[-1.0]), 0.97, atol=1e-4)


def test_every_region_of_the_plan_is_a_named_task_class():
    from factorynav.tasks.registration import TASK_CLASSES

    assert {t.region for t in T.TASKS.values() if t.region} == {r.index for r in fp.REGIONS}
    for task_id, cls in TASK_CLASSES.items():
        assert cls.task.task_id == task_id and cls.__name__.startswith("FactoryNav") and cls.__doc__.startswith(task_id)
        assert gym.spec(task_id).max_episode_steps == cls.task.max_episode_steps
