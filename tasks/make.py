"""Making tasks: a plain gymnasium env (numpy, unbatched) or a vector of them.

`gym.make(task_id, ...)` gives the ManiSkill env itself (batched torch tensors, GPU-ready);
`make_env` wraps it for the standard gymnasium API with the paper's flat observation, which is what
agents and the evaluator use.
"""

from __future__ import annotations

import difflib
from functools import partial

import gymnasium as gym
from gymnasium.envs.registration import EnvSpec
import numpy as np
import torch

from factorynav.tasks.observations import PaperObservationWrapper, paper_observation
from factorynav.tasks.registration import TASKS


class GymnasiumEnv(gym.Wrapper):
    """The standard gymnasium API over a one-env FactoryNav env: the paper's flat observation in numpy
    arrays, unbatched.

    Like ManiSkill's CPUGymWrapper plus the time limit, in one thin layer over the base env: it
    converts only FactoryNav's known keys, which keeps per-step overhead small next to rendering.
    """

    def __init__(self, env: gym.Env, max_episode_steps: int, make_kwargs: dict | None = None):
        base = env.unwrapped
        super().__init__(base)
        if base.num_envs != 1 or base.gpu_sim_enabled:
            raise ValueError("GymnasiumEnv wraps one CPU env; use make_vec_env for parallel envs")
        if not isinstance(max_episode_steps, int) or max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        self.max_episode_steps = max_episode_steps
        self._make_kwargs = dict(make_kwargs or {})
        self.observation_space = base.paper_observation_space
        self.action_space = base.single_action_space
        self._steps = None  # None until the first reset

    @property
    def spec(self) -> EnvSpec:
        """A spec that rebuilds this very env (gymnasium cannot replay ManiSkill's own wrappers)."""
        base = self.env.unwrapped
        return EnvSpec(id=base.task.task_id, entry_point="factorynav.tasks.make:make_env", disable_env_checker=True,
                       order_enforce=False, max_episode_steps=None,
                       kwargs=dict(task_id=base.task.task_id, max_episode_steps=self.max_episode_steps,
                                   **self._make_kwargs))

    @staticmethod
    def _obs(obs: dict) -> dict:
        as_numpy = lambda part: {k: v.numpy() for k, v in part.items()}  # noqa: E731  (zero-copy views)
        views = {"agent": as_numpy(obs["agent"]), "extra": as_numpy(obs["extra"]),
                 "sensor_data": {name: as_numpy(cam) for name, cam in obs["sensor_data"].items()}}
        return {k: v[0] for k, v in paper_observation(views).items()}

    @staticmethod
    def _info(info: dict) -> dict:
        return {k: (v[0].item() if isinstance(v, torch.Tensor) and v.ndim == 1 else
                    v[0].numpy() if isinstance(v, torch.Tensor) else v) for k, v in info.items()}

    # Everything leaves as numpy, so no tensor of this env ever meets autograd: inference mode
    # skips torch's bookkeeping, a sixth of the per-step Python time.
    def step(self, action):
        if self._steps is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        with torch.inference_mode():
            obs, reward, terminated, _, info = self.env.step(action)
            self._steps += 1
            return (self._obs(obs), float(reward[0]), bool(terminated[0]),
                    self._steps >= self.max_episode_steps, self._info(info))

    def reset(self, *, seed=None, options=None):
        with torch.inference_mode():
            obs, info = self.env.reset(seed=seed, options=options)
            self._steps = 0
            return self._obs(obs), self._info(info)

    def render(self):
        if self.env.unwrapped.render_mode is None:  # gymnasium's convention: warn, return None
            gym.logger.warn("render() was called without a render mode; make the env with render_mode='rgb_array'")
            return None
        frame = self.env.render()
        if isinstance(frame, torch.Tensor):
            frame = frame[0].cpu().numpy()
        return np.asarray(frame)


def task_ids() -> list[str]:
    return list(TASKS)


def check_task_id(task_id: str) -> str:
    if task_id not in TASKS:
        near = difflib.get_close_matches(str(task_id), TASKS, n=1)
        hint = f" (did you mean {near[0]!r}?)" if near else ""
        raise ValueError(f"unknown task {task_id!r}{hint}; accepted: {list(TASKS)}")
    return task_id


def make_env(task_id: str, split: str = "train", max_episode_steps: int | None = None,
             normalized_actions: bool = False, **kwargs) -> gym.Env:
    """One env on the CPU backend with numpy observations, e.g. for `check_env` or an agent.

    `max_episode_steps` defaults to the task's limit; `normalized_actions=True` takes actions in
    [-1, 1]^2 (mapped linearly onto [0, 1] m/s x [-1.5, 1.5] rad/s, as RL libraries expect) instead of
    the paper's physical units; other kwargs go to the env (`reward_config`, `render_mode`, ...)."""
    check_task_id(task_id)
    if not isinstance(normalized_actions, bool):
        raise ValueError(f"normalized_actions must be True or False, got {normalized_actions!r}")
    if normalized_actions:
        env = make_env(task_id, split, max_episode_steps, **kwargs)
        # float32 bounds: Python floats would make float64 ones that gymnasium casts with a warning
        unit = np.ones(env.action_space.shape, np.float32)
        return gym.wrappers.RescaleAction(env, min_action=-unit, max_action=unit)
    for reserved in ("num_envs", "sim_backend"):
        if reserved in kwargs:
            raise ValueError(f"make_env makes one CPU env; {reserved!r} is not accepted here "
                             "(use make_vec_env, or gym.make for the batched ManiSkill env)")
    if kwargs.get("obs_mode", "rgb+depth") != "rgb+depth":
        raise ValueError(f"make_env gives the paper's observation, so obs_mode {kwargs['obs_mode']!r} is not accepted "
                         "here; gym.make(task_id, obs_mode=...) gives ManiSkill's obs modes")
    kwargs.pop("obs_mode", None)
    # without CUDA say "cpu" up front: ManiSkill would try CUDA and warn about the fallback
    kwargs.setdefault("render_backend", "gpu" if torch.cuda.is_available() else "cpu")
    env = gym.make(task_id, split=split, num_envs=1, sim_backend="physx_cpu", **kwargs)
    limit = TASKS[task_id].max_episode_steps if max_episode_steps is None else max_episode_steps
    return GymnasiumEnv(env, limit, make_kwargs=dict(split=split, **kwargs))


def make_vec_env(task_id: str, num_envs: int, split: str = "train", sim_backend: str = "physx_cpu",
                 env_wrapper=None, **kwargs):
    """`num_envs` parallel envs: worker processes on the CPU, or one batched GPU scene.

    CPU: an `InlineVectorEnv` of `make_env`s, env 0 in this process and the others in worker
    processes (call it under `if __name__ == "__main__":`). `env_wrapper` (CPU only, picklable,
    e.g. a class or a `functools.partial` of one) wraps each `make_env` env, such as a trainer's
    reward shaping.
    GPU (`sim_backend="physx_cuda"`): ManiSkill's vector env over one batched scene.
    Both give the paper's flat observation.
    """
    check_task_id(task_id)
    if num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {num_envs}")
    if env_wrapper is not None and not callable(env_wrapper):
        raise ValueError(f"env_wrapper must be a callable that wraps a gymnasium env, got {env_wrapper!r}")
    if sim_backend in ("physx_cuda", "gpu", "cuda"):
        if env_wrapper is not None:
            raise ValueError("env_wrapper wraps the CPU backend's one-env envs; with physx_cuda wrap the vector env")
        from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

        env = gym.make(task_id, split=split, num_envs=num_envs, sim_backend="physx_cuda", **kwargs)
        return ManiSkillVectorEnv(PaperObservationWrapper(env), auto_reset=True, ignore_terminations=False)
    if sim_backend not in ("physx_cpu", "cpu"):
        raise ValueError(f"unknown sim_backend {sim_backend!r}; accepted: 'physx_cpu', 'physx_cuda'")
    from factorynav.tasks.vector import InlineVectorEnv

    fns = [partial(_wrapped_env, task_id, split, kwargs, env_wrapper)]
    fns += [partial(_worker_env, task_id, split, kwargs, env_wrapper) for _ in range(num_envs - 1)]
    return InlineVectorEnv(fns)


def _wrapped_env(task_id: str, split: str, kwargs: dict, env_wrapper) -> gym.Env:
    env = make_env(task_id, split=split, **kwargs)
    return env if env_wrapper is None else env_wrapper(env)


def _worker_env(task_id: str, split: str, kwargs: dict, env_wrapper) -> gym.Env:
    # One process per core: intra-op threads in each worker would only fight over the cores.
    torch.set_num_threads(1)
    return _wrapped_env(task_id, split, kwargs, env_wrapper)
