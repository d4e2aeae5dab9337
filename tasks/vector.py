"""A vector env for the CPU backend that steps one env in the calling process.

With gymnasium's AsyncVectorEnv every env lives in a worker and the calling process sleeps while
they step, then wakes them all again: on a 2-core machine the wake-ups and the lock-step waits ate
a third of the second core (2 envs gave 1.3x one env). Here env 0 steps inline while envs 1..N-1
step in their workers, so the calling process does useful work instead of waiting.

API: gymnasium's `VectorEnv` with `AutoresetMode.NEXT_STEP` (gymnasium's default): after an env
ends, the next `step` resets it, ignores its action and returns its first observation with
reward 0. `info` is batched like gymnasium's (`info[key]` an array, `info["_" + key]` its mask).
`set_autoreset_options(i, options)` gives env i's next automatic reset its options (e.g. the
episode a trainer chose, `{"episode_index": 7}`); `reset(options=[...])` takes one dict per env.
"""

from __future__ import annotations

import multiprocessing as mp
import traceback
from typing import Callable

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space


def _worker(env_fn: Callable[[], gym.Env], pipe) -> None:
    env = env_fn()
    needs_reset = False
    try:
        while True:
            cmd, data = pipe.recv()
            if cmd in ("step", "step_opts"):
                action, options = data if cmd == "step_opts" else (data, None)
                if needs_reset:
                    obs, info = env.reset(options=options)
                    out = (obs, 0.0, False, False, info)
                else:
                    out = env.step(action)
                needs_reset = out[2] or out[3]
                pipe.send(("ok", out))
            elif cmd == "reset":
                obs, info = env.reset(**data)
                needs_reset = False
                pipe.send(("ok", (obs, info)))
            elif cmd == "call":
                name, args, kwargs = data
                attr = getattr(env, name)
                pipe.send(("ok", attr(*args, **kwargs) if callable(attr) else attr))
            elif cmd == "close":
                pipe.send(("ok", None))
                break
    except Exception:  # report, don't hang the parent
        pipe.send(("error", traceback.format_exc()))
    finally:
        env.close()


class InlineVectorEnv(gym.vector.VectorEnv):
    def __init__(self, env_fns: list[Callable[[], gym.Env]], context: str = "forkserver"):
        if not env_fns:
            raise ValueError("InlineVectorEnv needs at least one env function")
        self.num_envs = len(env_fns)
        ctx = mp.get_context(context)
        self._pipes, self._procs = [], []
        for fn in env_fns[1:]:  # start the workers first: they build their scenes meanwhile
            parent, child = ctx.Pipe()
            proc = ctx.Process(target=_worker, args=(fn, child), daemon=True)
            proc.start()
            child.close()
            self._pipes.append(parent)
            self._procs.append(proc)
        self._env0 = env_fns[0]()
        self._needs_reset0 = False
        self._autoreset_options = [None] * self.num_envs
        self._due = [False] * self.num_envs
        self.single_observation_space = self._env0.observation_space
        self.single_action_space = self._env0.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {**getattr(self._env0, "metadata", {}), "autoreset_mode": gym.vector.AutoresetMode.NEXT_STEP}
        self.render_mode = None
        self.closed = False

    # --- helpers --------------------------------------------------------------------------------
    def _recv(self, pipe):
        status, payload = pipe.recv()
        if status == "error":
            self.close(terminate=True)
            raise RuntimeError(f"a FactoryNav vector-env worker failed:\n{payload}")
        return payload

    def _batch(self, results):
        obs = {k: np.stack([r[0][k] for r in results]) for k in results[0][0]}
        infos = [r[-1] for r in results]
        info = {}
        for key in infos[0]:
            values = [i.get(key) for i in infos]
            info[key] = np.array(values)
            info["_" + key] = np.array([key in i for i in infos])
        return obs, info

    # --- gymnasium VectorEnv --------------------------------------------------------------------------
    def reset(self, *, seed=None, options=None):
        seeds = [None] * self.num_envs if seed is None else (
            [seed + i for i in range(self.num_envs)] if isinstance(seed, int) else list(seed))
        if len(seeds) != self.num_envs:
            raise ValueError(f"got {len(seeds)} seeds for {self.num_envs} envs")
        per_env = list(options) if isinstance(options, (list, tuple)) else [options] * self.num_envs
        if len(per_env) != self.num_envs:
            raise ValueError(f"got {len(per_env)} reset options for {self.num_envs} envs")
        for pipe, s, o in zip(self._pipes, seeds[1:], per_env[1:]):
            pipe.send(("reset", dict(seed=s, options=o)))
        results = [self._env0.reset(seed=seeds[0], options=per_env[0])]
        results += [self._recv(p) for p in self._pipes]
        self._needs_reset0 = False
        self._autoreset_options = [None] * self.num_envs
        self._due = [False] * self.num_envs
        return self._batch(results)

    def set_autoreset_options(self, index: int, options: dict | None) -> None:
        """Options for env `index`'s next automatic reset (used by that reset only)."""
        if not 0 <= index < self.num_envs:
            raise ValueError(f"env index {index} out of range 0..{self.num_envs - 1}")
        self._autoreset_options[index] = options

    def step(self, actions):
        actions = np.asarray(actions)
        if actions.shape[0] != self.num_envs:
            raise ValueError(f"actions must have shape ({self.num_envs}, 2), got {actions.shape}")
        # options go only to the envs this step resets; the others keep theirs for their next reset
        opts = [o if due else None for o, due in zip(self._autoreset_options, self._due)]
        self._autoreset_options = [None if due else o for o, due in zip(self._autoreset_options, self._due)]
        for pipe, a, o in zip(self._pipes, actions[1:], opts[1:]):
            pipe.send(("step", a) if o is None else ("step_opts", (a, o)))
        if self._needs_reset0:
            obs, info = self._env0.reset(options=opts[0])
            first = (obs, 0.0, False, False, info)
        else:
            first = self._env0.step(actions[0])
        self._needs_reset0 = first[2] or first[3]
        results = [first] + [self._recv(p) for p in self._pipes]
        obs, info = self._batch(results)
        rewards = np.array([r[1] for r in results], dtype=np.float64)
        terminated = np.array([r[2] for r in results], dtype=np.bool_)
        truncated = np.array([r[3] for r in results], dtype=np.bool_)
        self._due = list(terminated | truncated)  # these envs reset on the next step
        return obs, rewards, terminated, truncated, info

    def call(self, name: str, *args, **kwargs) -> tuple:
        for pipe in self._pipes:
            pipe.send(("call", (name, args, kwargs)))
        attr = getattr(self._env0, name)
        first = attr(*args, **kwargs) if callable(attr) else attr
        return (first, *[self._recv(p) for p in self._pipes])

    def close_extras(self, terminate: bool = False, **kwargs):
        if getattr(self, "_closed_extras", False):
            return
        self._closed_extras = True
        for pipe, proc in zip(self._pipes, self._procs):
            try:
                if not terminate:
                    pipe.send(("close", None))
                    pipe.recv()
            except (BrokenPipeError, EOFError, OSError):
                pass
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self._env0.close()
