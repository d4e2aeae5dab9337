"""A FactoryNav task as a ManiSkill user meets it: ManiSkill's observation structure and modes, its
own wrappers and vector env, `normalized_dense`, and the one adapter to the paper's observation."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from mani_skill.utils import common
from mani_skill.utils.wrappers.flatten import FlattenRGBDObservationWrapper
from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

import factorynav.tasks  # noqa: F401  (registers the tasks)
from factorynav.tasks.lidar import GridLidar
from factorynav.tasks.observations import paper_observation

TASK = "FactoryNav-Region1-v0"
DRIVE = torch.tensor([[0.4, 0.3]])


def _make(**kwargs):
    return gym.make(TASK, num_envs=1, sim_backend="physx_cpu", render_backend="cpu", **kwargs)


def _unbatched(obs):
    return common.to_numpy(common.index_dict_array(obs, 0, inplace=False)) if isinstance(obs, dict) else obs[0].numpy()


def test_maniskill_wrappers_and_vector_env_run_on_a_task():
    """What ManiSkill's ppo_rgb.py does with an env id: FlattenRGBDObservationWrapper, then
    ManiSkillVectorEnv with metrics, and the spaces follow the wrapper (update_obs_space)."""
    env = FlattenRGBDObservationWrapper(_make(obs_mode="rgb+depth"), rgb=True, depth=True, state=True)
    venv = ManiSkillVectorEnv(env, 1, ignore_terminations=False, record_metrics=True)
    try:
        space = venv.single_observation_space
        assert set(space.spaces) == {"state", "rgb", "depth"}
        obs, _ = venv.reset(seed=0)
        assert obs["rgb"].shape == (1, 48, 64, 3) and obs["rgb"].dtype == torch.uint8
        assert obs["depth"].shape == (1, 48, 64, 1) and obs["depth"].dtype == torch.int16
        assert obs["state"].shape == (1, 5)  # V(t-1), target polar, R(t-1)
        ended = 0
        for _ in range(40):
            obs, reward, terminated, truncated, info = venv.step(DRIVE.clone())
            assert space.contains(_unbatched(obs))
            ended += int((terminated | truncated).sum())
        assert reward.shape == (1,) and "success" in info
        np.testing.assert_allclose(obs["state"][0, :2].numpy(), DRIVE[0].numpy(), atol=1e-6)  # V(t-1) leads
    finally:
        venv.close()


@pytest.mark.parametrize("mode,textures", [("rgb", {"rgb"}), ("depth", {"depth"}), ("rgbd", {"rgb", "depth"}),
                                           ("sensor_data", {"Color", "PositionSegmentation"})])
def test_visual_obs_modes_keep_maniskill_structure(mode, textures):
    env = _make(obs_mode=mode)
    try:
        obs, _ = env.reset(seed=0)
        assert set(obs) == {"agent", "extra", "sensor_param", "sensor_data"}
        assert set(obs["sensor_data"]["first_person"]) == textures
        assert set(obs["sensor_param"]["first_person"]) == {"extrinsic_cv", "cam2world_gl", "intrinsic_cv"}
        obs, *_ = env.step(DRIVE)
        assert env.unwrapped.single_observation_space.contains(_unbatched(obs))
    finally:
        env.close()


def test_state_mode_is_vectors_and_a_lidar_scan_without_rendering():
    env = _make(obs_mode="state")
    base = env.unwrapped
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (1, 2 + 2 + 1 + 72) and obs.dtype == torch.float32
        obs, *_ = env.step(DRIVE)
        assert base.single_observation_space.contains(obs[0].numpy())
        structured = base.get_obs(unflattened=True)
        np.testing.assert_array_equal(common.flatten_state_dict(structured, use_torch=True).numpy(), obs.numpy())
        scan = GridLidar(base.occupancy).scan(base.robot_pose)
        np.testing.assert_allclose(structured["extra"]["lidar"].numpy(), scan.numpy())
        assert not base._render_submitted  # nothing was rendered for it
        assert float(scan.min()) > 0.3  # a start keeps clearance
    finally:
        env.close()


def test_the_adapter_gives_make_envs_observation():
    """gym.make(obs_mode='rgb+depth') through paper_observation == make_env's observation, value for value."""
    env, flat = _make(obs_mode="rgb+depth"), factorynav.tasks.make_env(TASK)
    try:
        a, _ = env.reset(seed=3, options={"episode_index": 5})
        b, _ = flat.reset(seed=3, options={"episode_index": 5})
        for _ in range(3):
            a, *_ = env.step(DRIVE)
            b, *_ = flat.step(DRIVE[0].numpy())
        mine = {k: v[0].numpy() for k, v in paper_observation(a).items()}
        assert mine.keys() == b.keys()
        for k in b:
            np.testing.assert_array_equal(mine[k], b[k])
        assert flat.observation_space.contains(b)
    finally:
        env.close()
        flat.close()


def test_normalized_dense_is_eq2_over_its_largest_terminal():
    dense, norm = _make(obs_mode="state"), _make(obs_mode="state", reward_mode="normalized_dense")
    try:
        dense.reset(seed=0, options={"episode_index": 2})
        norm.reset(seed=0, options={"episode_index": 2})
        for _ in range(5):
            od, rd, *_ = dense.step(DRIVE)
            on, rn, *_ = norm.step(DRIVE)
            assert torch.allclose(rn, rd / 10.0, atol=1e-6)
            assert torch.allclose(on[0, 4], rn[0], atol=1e-6)  # R(t-1) is the reward the env gave
        assert norm.unwrapped.single_observation_space.contains(on[0].numpy())
    finally:
        dense.close()
        norm.close()


def test_bad_maniskill_arguments_say_what_is_accepted():
    with pytest.raises(ValueError, match="unsupported obs_mode 'pointcloud'.*'state'"):
        _make(obs_mode="pointcloud")
    with pytest.raises(ValueError, match="unsupported control_mode 'pd_joint_delta_pos'.*'base_velocity'"):
        _make(control_mode="pd_joint_delta_pos")
    with pytest.raises(ValueError, match="make_env gives the paper's observation"):
        factorynav.tasks.make_env(TASK, obs_mode="state")


def test_module_qualified_id_registers_the_tasks_for_maniskill_scripts():
    """ManiSkill's scripts import only mani_skill; gymnasium's "module:id" form imports ours first."""
    env = gym.make("factorynav.tasks:FactoryNav-Region2-v0", num_envs=1, obs_mode="state", sim_backend="physx_cpu",
                   render_backend="cpu", control_mode="base_velocity", reconfiguration_freq=None)
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (1, 77) and env.unwrapped.task.task_id == "FactoryNav-Region2-v0"
    finally:
        env.close()
