"""Parallel envs on the CPU and the one observation definition shared by CPU and GPU paths."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from factorynav.tasks.observations import DEPTH_RANGE_M, depth_millimetres, paper_observation, target_polar


def test_numpy_and_torch_observations_agree():
    """The one adapter (ManiSkill structure -> the paper's observation) gives the same on numpy and torch."""
    rng = np.random.default_rng(0)
    color = rng.integers(0, 255, (2, 48, 64, 4), dtype=np.uint8)
    position = rng.integers(-30000, 1, (2, 48, 64, 4)).astype(np.int16)
    position[0, :4, :4, 2] = 0  # no hit
    pose = np.array([[1.0, 2.0, 0.5], [-3.0, 4.0, -2.9]], np.float32)
    target = np.array([[4.0, -3.0], [-3.0, 3.0]], np.float32)
    pv = np.array([[0.3, 0.1], [0.0, -1.0]], np.float32)
    lr = np.array([[0.2], [-10.0]], np.float32)

    def structured(xp_arrays):
        c, p, q, t, v, r = xp_arrays
        polar = target_polar(torch if isinstance(c, torch.Tensor) else np, q, t)
        return {"agent": {"prev_velocity": v}, "extra": {"target": polar, "prev_reward": r},
                "sensor_data": {"first_person": {"rgb": c[..., :3], "depth": depth_millimetres(p)}}}

    arrays = (color, position, pose, target, pv, lr)
    a = paper_observation(structured(arrays))
    b = paper_observation(structured([torch.from_numpy(x) for x in arrays]))
    for k in a:
        np.testing.assert_allclose(a[k].astype(np.float64), b[k].numpy().astype(np.float64), atol=1e-5)
        assert a[k].dtype == b[k].numpy().dtype
    # 2x2 minimum, no-hit reads the range, millimetres to metres
    d = np.clip(np.where(position[..., 2:3] == 0, DEPTH_RANGE_M, -position[..., 2:3] / 1000.0), 0.05, DEPTH_RANGE_M)
    np.testing.assert_allclose(a["depth"], d.reshape(2, 24, 2, 32, 2, 1).min((2, 4)), rtol=1e-6)
    assert a["depth"][0, 0, 0, 0] == DEPTH_RANGE_M
    np.testing.assert_allclose(a["target"][1], [1.0, -np.pi / 2 + 2.9], atol=1e-5)  # dx=0, dy=-1
    with pytest.raises(ValueError, match="obs_mode='rgb\\+depth'"):
        paper_observation({"rgb": color})


def test_vector_env_steps_and_autoresets_like_gymnasium():
    from factorynav.tasks import make_vec_env

    venv = make_vec_env("FactoryNav-Region2-v0", 2, max_episode_steps=4)
    try:
        obs, info = venv.reset(seed=10)
        assert obs["rgb"].shape == (2, 48, 64, 3) and obs["depth"].shape == (2, 24, 32, 1)
        assert venv.observation_space.contains(obs)
        assert list(info["episode_index"]) != [None, None] and info["_episode_index"].all()
        act = np.tile(np.array([[0.0, 0.5]], np.float32), (2, 1))
        for t in range(4):
            obs, rew, term, trunc, info = venv.step(act)
        assert trunc.all() and not term.any()
        obs, rew, term, trunc, info = venv.step(act)  # next step: the autoreset
        assert (rew == 0).all() and not trunc.any()
        assert (info["path_length"] == 0).all()
        # the same seeds give the same episodes as two single envs would
        _, info2 = venv.reset(seed=10)
        from factorynav.tasks import make_env

        single = make_env("FactoryNav-Region2-v0")
        try:
            _, i0 = single.reset(seed=10)
            _, i1 = single.reset(seed=11)
        finally:
            single.close()
        assert list(info2["episode_index"]) == [i0["episode_index"], i1["episode_index"]]
    finally:
        venv.close()


def test_vector_env_rejects_bad_sizes():
    from factorynav.tasks import make_vec_env

    with pytest.raises(ValueError, match="num_envs must be >= 1"):
        make_vec_env("FactoryNav-Region1-v0", 0)
    with pytest.raises(ValueError, match="unknown sim_backend"):
        make_vec_env("FactoryNav-Region1-v0", 2, sim_backend="metal")
