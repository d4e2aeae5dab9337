"""The FactoryNav task: point-goal visual navigation in the factory (one env class, five tasks).

Task
    A differential-drive robot with a forward camera drives from a start pose to a target point,
    with no map: inside one region (FactoryNav-Region1..4-v0) or from one region into another
    across the channels (FactoryNav-Full-v0). Control at 10 Hz, physics at 50 Hz.
Randomisation
    Each reset picks one episode of the task's split (train / validation / heldout) from the
    versioned episodes file, with ManiSkill's per-env episode RNG, or the one asked for with
    `reset(options={"episode_index": i})` / `{"episode_id": ...}`. The world is fixed by the
    factory plan (`plan_seed`); episodes are data, not sampled at run time.
Success and failure
    Success: the robot's centre within the task's arrival radius (0.5 m, the paper's c_d) of the
    target. Failure: any contact of the base with a wall or prop (collision). Both end the episode;
    a collision takes precedence. The step limit truncates.
Observation
    ManiSkill's structure in every obs mode (the camera under `sensor_data`, the paper's vector
    inputs under `agent` / `extra`); the paper's flat observation through the one adapter in
    `factorynav.tasks.observations`, which `make_env` and every agent use.
Action
    (linear m/s in [0, 1], angular rad/s in [-1.5, 1.5]); out-of-range values are clipped, wrong
    shapes and non-finite values are errors.
Reward
    Eq. (2) of the paper (`RewardConfig`, `eq2_reward`); `normalized_dense` divides it by
    max(|r_a|, |r_c|).

ManiSkill3-style: the env's life is in `_load_scene`, `_initialize_episode`, `evaluate` and
`compute_dense_reward` on batched tensors, so `num_envs > 1` with `sim_backend="physx_cuda"` runs
the same code; how each backend reaches the simulator is one object, `self.sim`
(`factorynav.tasks.sim_access`). `step` is overridden only to compute the reward before the
observation, because R(t-1) is part of the observation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from numbers import Integral
from functools import cached_property

import gymnasium as gym
import numpy as np
import sapien
import torch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils.structs.pose import Pose
from mani_skill.utils.structs.types import SceneConfig, SimConfig

from factorynav.tasks import episodes as episode_data
from factorynav.tasks import observations as obs_lib
from factorynav.tasks import factory_plan as fp
from factorynav.tasks import robot as robot_lib
from factorynav.tasks.lidar import DEFAULT_BEAMS, DEFAULT_RANGE_M, GridLidar
from factorynav.tasks.observations import DEPTH_RANGE_M, RGB_SHAPE, target_polar
from factorynav.tasks.occupancy import occupancy_for
from factorynav.tasks.scene_builder import build_factory
from factorynav.tasks.sim_access import sim_access_for

CAMERA_FOVY = 1.0  # rad (57 deg vertical, 72 deg horizontal)
CONTROL_FREQ = 10
SIM_FREQ = 50
TARGET_CUBE_SIZE = 0.4
TARGET_COLORS = {"train": (0.1, 0.85, 0.1, 1.0), "validation": (0.2, 0.45, 0.95, 1.0),
                 "heldout": (0.95, 0.85, 0.05, 1.0)}


@dataclass(frozen=True)
class RewardConfig:
    """Eq. (2): r_c on collision; r_a on arrival (distance < c_d, the task's arrival radius);
    otherwise c_r * (d(t-1) - d(t)) + c_l * v_lin + c_a * v_ang**2 + c_t,
    with v_lin, v_ang the (clipped) velocity commanded at step t and d the Euclidean distance (m)
    from the robot's centre to the target. A collision takes precedence over arrival.
    c_d defines success, so it belongs to the task (`TaskSpec.arrival_radius`), not to these overrides."""

    r_c: float = -10.0  # collision: the episode ends
    r_a: float = 10.0  # arrival: the episode ends with success
    c_r: float = 2.0  # per metre of progress towards the target
    c_l: float = 0.02  # per m/s of forward speed
    c_a: float = -0.05  # per (rad/s)^2 of turning
    c_t: float = -0.03  # per step (time penalty)

    @classmethod
    def from_overrides(cls, overrides: dict | None) -> "RewardConfig":
        names = [f.name for f in fields(cls)]
        if overrides is not None and not isinstance(overrides, Mapping):
            raise ValueError(f"reward_config must be a dict of coefficient overrides, e.g. {{'r_c': -5.0}}; got "
                             f"{type(overrides).__name__} {overrides!r}; accepted keys: {names}")
        overrides = dict(overrides or {})
        if "c_d" in overrides:
            raise ValueError(f"c_d is the task's arrival radius ({ARRIVAL_RADIUS_M} m): it defines success, so it "
                             f"is not a reward coefficient to override; accepted: {names}")
        unknown = sorted(set(overrides) - set(names))
        if unknown:
            raise ValueError(f"unknown reward coefficient(s) {unknown}; accepted: {names}")
        for k, v in overrides.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"reward coefficient {k!r} must be a finite number, got {v!r}")
        return cls(**{k: float(v) for k, v in overrides.items()})

    def shaped(self, progress, v_lin, v_ang):
        """Eq. (2) between the terminal events; numbers or arrays. The one definition (the
        distributed agent's channel legs use it too)."""
        return self.c_r * progress + self.c_l * v_lin + self.c_a * v_ang ** 2 + self.c_t


# reset(options=...) keys: FactoryNav's episode choice, and the ones ManiSkill's BaseEnv.reset reads
EPISODE_OPTIONS = ("episode_index", "episode_id")
RESET_OPTIONS = EPISODE_OPTIONS + ("env_idx", "reconfigure", "reset_to_env_states")


class InvalidActionError(ValueError, TypeError):
    """An action that is not numbers of shape (2,) or (num_envs, 2). A ValueError, as documented;
    also a TypeError for callers written against the older behaviour for non-numeric actions."""


def _is_index(c) -> bool:
    """An integer episode index: int or a numpy/torch integer scalar; never bool or float (3.7 is no index)."""
    if isinstance(c, torch.Tensor):
        return c.ndim == 0 and not (c.dtype.is_floating_point or c.dtype.is_complex or c.dtype == torch.bool)
    if isinstance(c, np.ndarray):
        return c.ndim == 0 and np.issubdtype(c.dtype, np.integer)
    return isinstance(c, Integral) and not isinstance(c, (bool, np.bool_))


ARRIVAL_RADIUS_M = 0.5  # the paper's c_d


@dataclass(frozen=True)
class TaskSpec:
    task_id: str
    region: int | None  # None: the whole factory
    max_episode_steps: int
    arrival_radius: float = ARRIVAL_RADIUS_M  # success: the robot's centre this close to the target (m)


class FactoryNavEnv(BaseEnv):
    # Only what renders off-screen: ManiSkill's "human" opens a viewer window, which a headless
    # benchmark machine cannot (and gymnasium's checker would try every listed mode).
    # "sensors" / "all" are ManiSkill's: the camera's pictures / those beside the chase camera.
    metadata = {"render_modes": ("rgb_array", "sensors", "all"), "render_fps": CONTROL_FREQ}
    SUPPORTED_ROBOTS = [robot_lib.DiffDriveBase.uid]
    SUPPORTED_OBS_MODES = obs_lib.OBS_MODES
    SUPPORTED_REWARD_MODES = ("dense", "normalized_dense", "sparse", "none")
    task: TaskSpec  # set by each registration (see factorynav.tasks.registration)
    agent: robot_lib.DiffDriveBase

    def __init__(self, *args, split: str = "train", reward_config: dict | None = None,
                 episodes_path: str | None = None, plan_seed: int = 0,
                 robot_uids: str = robot_lib.DiffDriveBase.uid, **kwargs):
        if split not in episode_data.SPLITS:
            raise ValueError(f"unknown split {split!r} for {self.task.task_id}; accepted: {list(episode_data.SPLITS)}")
        obs_mode = kwargs.get("obs_mode") or "rgb+depth"
        if obs_mode not in self.SUPPORTED_OBS_MODES:
            raise ValueError(f"unsupported obs_mode {obs_mode!r}; accepted: {list(self.SUPPORTED_OBS_MODES)} "
                             "(pointclouds and segmentation are not offered)")
        if "reward_mode" in kwargs and kwargs["reward_mode"] not in (None, *self.SUPPORTED_REWARD_MODES):
            raise ValueError(f"unsupported reward_mode {kwargs['reward_mode']!r}; accepted: {list(self.SUPPORTED_REWARD_MODES)}")
        if kwargs.get("control_mode") not in (None, robot_lib.CONTROL_MODE):
            raise ValueError(f"unsupported control_mode {kwargs['control_mode']!r}; accepted: None or "
                             f"{robot_lib.CONTROL_MODE!r} (the base takes (linear m/s, angular rad/s); it has no joint "
                             "position control)")
        if robot_uids != robot_lib.DiffDriveBase.uid:
            raise ValueError(f"unsupported robot {robot_uids!r}; accepted: {self.SUPPORTED_ROBOTS}")
        if kwargs.get("render_mode") not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"unsupported render_mode {kwargs['render_mode']!r}; accepted: None, "
                             f"{', '.join(map(repr, self.metadata['render_modes']))} (a viewer window needs a display)")
        self.split = split
        self.reward_config = RewardConfig.from_overrides(reward_config)
        self.plan = fp.build_plan(plan_seed)
        self.occupancy = occupancy_for(plan_seed)
        path = episodes_path or episode_data.DEFAULT_EPISODES_PATH
        self.episodes = episode_data.episodes_for(self.task.task_id, split, path)
        self.episodes_hash = episode_data.episodes_hash(path)
        self._episode_index_by_id = {e["episode_id"]: i for i, e in enumerate(self.episodes)}
        kwargs["obs_mode"] = obs_mode
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    # --- configuration ----------------------------------------------------------------------
    @property
    def _default_sim_config(self):
        # sub-scenes on the GPU backend must sit further apart than the factory is wide
        # An episode's physics must not depend on the episodes before it, or resumed and sharded
        # evaluations would not repeat uninterrupted ones: persistent contact manifolds (PCM)
        # carried 1e-4 m of history into the next episode's first contact; without them 1e-8 m.
        return SimConfig(sim_freq=SIM_FREQ, control_freq=CONTROL_FREQ, spacing=80,
                         scene_config=SceneConfig(enable_enhanced_determinism=True, enable_pcm=False))

    @property
    def _default_sensor_configs(self):
        return [CameraConfig("first_person", pose=Pose.create_from_pq([0, 0, 0], [1, 0, 0, 0]),
                             width=RGB_SHAPE[1], height=RGB_SHAPE[0], fov=CAMERA_FOVY, near=0.05,
                             far=2 * DEPTH_RANGE_M, mount=self.agent.camera_link)]

    @property
    def _default_human_render_camera_configs(self):
        return [CameraConfig("chase", pose=Pose.create_from_pq([-1.2, 0, 1.0], _pitch_quat(0.45)),
                             width=320, height=240, fov=1.2, near=0.05, far=60,
                             mount=self.agent.base_link)]

    # --- scene --------------------------------------------------------------------------------
    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose())

    def _load_scene(self, options: dict):
        self.factory = build_factory(self.scene, self.plan)
        self.sim = sim_access_for(self)
        builder = self.scene.create_actor_builder()
        h = TARGET_CUBE_SIZE / 2
        builder.add_box_visual(half_size=[h, h, h],
                               material=sapien.render.RenderMaterial(base_color=TARGET_COLORS[self.split]))
        builder.initial_pose = sapien.Pose([0, 0, h])
        self.target_cube = builder.build_kinematic(name="target_cube")  # visual only: no collision
        self._renders = self._obs_mode in obs_lib.VISUAL_MODES
        if self._obs_mode in obs_lib.STATE_MODES:
            self.lidar = GridLidar(self.occupancy, DEFAULT_BEAMS, DEFAULT_RANGE_M, device=self.device)
        self._ep_start = torch.tensor([e["start"] for e in self.episodes], dtype=torch.float32, device=self.device)
        self._ep_target = torch.tensor([e["target"] for e in self.episodes], dtype=torch.float32, device=self.device)
        self._ep_geodesic = torch.tensor([e["geodesic_distance"] for e in self.episodes], dtype=torch.float32, device=self.device)
        grid = self.occupancy.grid
        self._region_grid = torch.as_tensor(self.occupancy.region_ids, dtype=torch.long, device=self.device)
        self._grid_origin = torch.tensor(grid.origin, dtype=torch.float32, device=self.device)
        self._grid_res = grid.resolution
        self._action_low = torch.as_tensor(robot_lib.ACTION_LOW, device=self.device)
        self._action_high = torch.as_tensor(robot_lib.ACTION_HIGH, device=self.device)
        n = self.num_envs
        z = lambda *s, dt=torch.float32: torch.zeros(n, *s, dtype=dt, device=self.device)  # noqa: E731
        self.episode_index = z(dt=torch.long)
        self.target_xy, self.prev_velocity = z(2), z(2)
        self.prev_distance, self.distance, self.path_length = z(), z(), z()
        self.last_reward, self.contact_impulse = z(), z()
        self.collided, self.arrived = z(dt=torch.bool), z(dt=torch.bool)
        self._prev_xy = z(2)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        k = len(env_idx)
        chosen = options.get("episode_index", options.get("episode_id"))
        if chosen is None:
            picks = self._batched_episode_rng[env_idx.cpu().numpy()].randint(0, len(self.episodes))
            idx = torch.as_tensor(np.asarray(picks).reshape(k), device=self.device)
        else:
            idx = torch.as_tensor(self._resolve_episode_choice(chosen, k), device=self.device)
        self.episode_index = self.episode_index.index_put((env_idx,), idx)
        start = self._ep_start[idx]
        qpos = torch.zeros(k, self.agent.robot.max_dof, device=self.device)
        qpos[:, :3] = start
        self.agent.robot.set_qpos(qpos)  # set_* on a partial reset writes only env_idx's rows
        self.agent.robot.set_qvel(torch.zeros_like(qpos))
        self.sim.forget_dynamics()
        # the last episode's velocity targets would otherwise push the first physics sub-steps
        self.agent.robot.set_joint_drive_velocity_targets(
            torch.zeros(k, 3, device=self.device), self.agent.controller.joints,
            self.agent.controller.active_joint_indices)
        target = self._ep_target[idx]
        self.target_xy = self.target_xy.index_put((env_idx,), target)
        pose_p = torch.zeros(k, 3, device=self.device)
        pose_p[:, :2] = target
        pose_p[:, 2] = TARGET_CUBE_SIZE / 2
        self.target_cube.set_pose(Pose.create_from_pq(p=pose_p))
        d0 = torch.linalg.norm(target - start[:, :2], dim=1)
        # Buffers are replaced, never written in place, so tensors already handed out in `info`
        # or observations stay valid across partial resets.
        put = lambda buf, val: buf.index_put((env_idx,), torch.as_tensor(val, dtype=buf.dtype, device=self.device))  # noqa: E731
        self.distance = put(self.distance, d0)
        self.prev_distance = put(self.prev_distance, d0)
        self.path_length = put(self.path_length, 0.0)
        self.prev_velocity = put(self.prev_velocity, 0.0)
        self.last_reward = put(self.last_reward, 0.0)
        self.collided = put(self.collided, False)
        self.arrived = put(self.arrived, False)
        self._prev_xy = put(self._prev_xy, start[:, :2])

    def _resolve_episode_choice(self, chosen, k: int) -> list[int]:
        items = list(chosen) if isinstance(chosen, (list, tuple, np.ndarray, torch.Tensor)) else [chosen] * k
        if len(items) != k:
            raise ValueError(f"got {len(items)} episode choices for {k} envs being reset")
        out = []
        for c in items:
            if isinstance(c, str):
                if c not in self._episode_index_by_id:
                    raise ValueError(f"unknown episode_id {c!r} for {self.task.task_id}/{self.split}; "
                                     f"ids run {self.episodes[0]['episode_id']} .. {self.episodes[-1]['episode_id']}")
                out.append(self._episode_index_by_id[c])
            else:
                c = int(c)
                if not 0 <= c < len(self.episodes):
                    raise ValueError(f"episode_index {c} out of range; {self.task.task_id}/{self.split} "
                                     f"has {len(self.episodes)} episodes (0..{len(self.episodes) - 1})")
                out.append(c)
        return out

    def reset(self, seed=None, options=None):
        if options is not None and not isinstance(options, dict):
            raise TypeError(f"reset options must be a dict (e.g. {{'episode_index': 3}}), got {type(options).__name__}")
        if options:
            self._check_reset_options(options)
        # gymnasium's seeding contract (env.np_random) on top of ManiSkill's own episode RNGs
        first = seed[0] if isinstance(seed, (list, tuple, np.ndarray)) and len(seed) else seed
        if first is not None:
            gym.Env.reset(self, seed=int(first))
        return super().reset(seed=seed, options=options)

    def _check_reset_options(self, options: dict) -> None:
        """Unknown keys and non-integer indices are errors: a typo must not silently run a random episode."""
        unknown = sorted(str(k) for k in options if k not in RESET_OPTIONS)
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; accepted: {list(RESET_OPTIONS)}")
        if all(k in options for k in EPISODE_OPTIONS):
            raise ValueError("give episode_index or episode_id in the reset options, not both")
        for key, ok, what in (("episode_index", _is_index, "an integer"), ("episode_id", lambda c: isinstance(c, str), "a string")):
            if key not in options:
                continue
            value = options[key]
            many = isinstance(value, (list, tuple)) or (isinstance(value, (np.ndarray, torch.Tensor)) and value.ndim > 0)
            for c in (list(value) if many else [value]):
                if not ok(c):
                    raise ValueError(f"reset option {key} must be {what}{' (or one per env)' if many else ''}, "
                                     f"got {c!r} ({type(c).__name__})")

    # --- stepping -----------------------------------------------------------------------------
    def step(self, action):
        # BaseEnv.step builds the observation before the reward; R(t-1) is part of the
        # observation, so the reward must come first.
        action = self._check_action(action)
        self._step_action(action)
        self._elapsed_steps += 1
        # Start rendering now: the renderer's threads draw while evaluate/reward run in Python.
        if self._renders:
            self._submit_render()
        info = self.get_info()
        reward = self.get_reward(obs=None, action=action, info=info)
        # V(t-1) and R(t-1) follow the step in every reward mode ("none" included), not the reward code
        self.prev_velocity, self.last_reward = action, reward.to(torch.float32)
        obs = self.get_obs(info)
        terminated = info["success"] | info["fail"]
        self._last_obs = obs
        return obs, reward, terminated, torch.zeros_like(terminated), info

    def _check_action(self, action) -> torch.Tensor:
        if isinstance(action, torch.Tensor):
            a = action.to(device=self.device, dtype=torch.float32)
        else:
            try:
                a = torch.from_numpy(np.asarray(action, dtype=np.float32))
            except (TypeError, ValueError):
                raise InvalidActionError(f"action must be an array of shape (2,) or ({self.num_envs}, 2) "
                                         f"[linear m/s, angular rad/s]; got {type(action).__name__}: {action!r}") from None
            if self.device.type != "cpu":
                a = a.to(self.device)
        if a.shape == (2,):
            a = a[None]
        if a.shape != (self.num_envs, 2):
            raise ValueError(f"action must have shape (2,) or ({self.num_envs}, 2) "
                             f"[linear m/s, angular rad/s]; got shape {tuple(a.shape)}")
        if not bool(torch.isfinite(a).all()):
            raise ValueError(f"action contains NaN or inf: {a.tolist()}")
        return torch.maximum(torch.minimum(a, self._action_high), self._action_low)

    def _step_action(self, action: torch.Tensor) -> torch.Tensor:
        """BaseEnv._step_action for one known controller: fewer Python calls per step."""
        controller = self.agent.controller
        controller.set_action(action)
        self.sim.apply_velocity_targets()
        self._before_control_step()
        for _ in range(self._sim_steps_per_control):
            controller.before_simulation_step()
            self.scene.step()
            self._after_simulation_step()
        self._after_control_step()
        return action

    def _before_control_step(self):
        self._impulse_sum = 0.0

    def _after_simulation_step(self):
        # contacts reflect only the last physics sub-step, so sum them over the control step
        self._impulse_sum = self._impulse_sum + self.sim.base_contact_impulse()

    def _after_control_step(self):
        sim = self.sim
        sim.fetch()
        self.contact_impulse = sim.impulse_tensor(self._impulse_sum)
        out = advance_episode(sim.xp, sim.pose(), *map(sim.array, (self._prev_xy, self.path_length, self.target_xy,
                                                                   self.contact_impulse)), self.task.arrival_radius)
        xy, self.path_length, distance, self.collided, self.arrived = map(sim.tensor, out)
        self._prev_xy = xy
        self.prev_distance, self.distance = self.distance, distance

    @property
    def robot_pose(self) -> torch.Tensor:
        """(num_envs, 3): x, y (m) and yaw (rad) of the base, read from its virtual joints."""
        return self.agent.robot.get_qpos()[:, :3]

    def region_at(self, xy: torch.Tensor) -> torch.Tensor:
        """Region index (1-4, 0 outside) of world points, by lookup in the occupancy grid."""
        h, w = self._region_grid.shape
        c = ((xy[:, 0] - self._grid_origin[0]) / self._grid_res).long().clamp_(0, w - 1)
        r = ((xy[:, 1] - self._grid_origin[1]) / self._grid_res).long().clamp_(0, h - 1)
        return self._region_grid.view(-1)[r * w + c]

    def evaluate(self) -> dict:
        # every buffer here is replaced each step, never modified in place: no copies needed
        return dict(
            success=self.arrived,
            fail=self.collided,
            collision=self.collided,
            distance_to_target=self.distance,
            geodesic_distance=self._ep_geodesic[self.episode_index],
            path_length=self.path_length,
            region=self.region_at(self._prev_xy),
            episode_index=self.episode_index,
        )

    def compute_dense_reward(self, obs, action: torch.Tensor, info: dict) -> torch.Tensor:
        sim = self.sim
        return sim.tensor(eq2_reward(sim.xp, self.reward_config, *map(sim.array, (
            self.prev_distance, self.distance, action, self.collided, self.arrived))))

    def compute_normalized_dense_reward(self, obs, action: torch.Tensor, info: dict) -> torch.Tensor:
        return self.compute_dense_reward(obs, action, info) * self._reward_scale

    def compute_sparse_reward(self, obs, action, info):
        return super().compute_sparse_reward(obs, action, info).float()

    # --- observations ---------------------------------------------------------------------------
    def get_obs(self, info: dict | None = None, unflattened: bool = False):
        """ManiSkill's observation structure for this env's obs mode (see factorynav.tasks.observations)."""
        mode = self._obs_mode
        if mode == "none":
            return {}
        sim = self.sim
        xp, pose, target_xy, tensor = sim.xp, sim.pose(), sim.array(self.target_xy), sim.tensor
        agent = {"prev_velocity": self.prev_velocity}
        extra = {"target": tensor(target_polar(xp, pose, target_xy)), "prev_reward": self.last_reward[:, None]}
        if mode in obs_lib.STATE_MODES:
            extra["lidar"] = tensor(self.lidar.scan(pose))
            if mode == "state" and not unflattened:
                return torch.cat([agent["prev_velocity"], extra["target"], extra["prev_reward"], extra["lidar"]], 1)
            return {"agent": agent, "extra": extra}
        color, position = self._render_first_person()
        if mode == "sensor_data":
            textures = {"Color": color, "PositionSegmentation": position}
        else:
            wanted = obs_lib.VISUAL_MODES[mode]
            textures = {}
            if "rgb" in wanted:
                textures["rgb"] = color[..., :3]
            if "depth" in wanted:
                textures["depth"] = obs_lib.depth_millimetres(position)
        return {"agent": agent, "extra": extra,
                "sensor_param": {obs_lib.CAMERA_NAME: self.sim.camera_params(self._camera)},
                "sensor_data": {obs_lib.CAMERA_NAME: textures}}

    @property
    def _camera(self):
        return self._sensors[obs_lib.CAMERA_NAME]

    _render_submitted = False

    def _submit_render(self):
        self.sim.submit_render(self._camera)
        self._render_submitted = True

    def _render_first_person(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Batched (colour uint8, position int16) pictures of the first-person camera."""
        if not self._render_submitted:
            self._submit_render()
        self._render_submitted = False
        return self.sim.pictures(self._camera)

    def _prev_reward_bounds(self) -> tuple[float, float]:
        rc = self.reward_config
        vmax = float(robot_lib.ACTION_HIGH[0])
        wmax = float(max(abs(robot_lib.ACTION_LOW[1]), robot_lib.ACTION_HIGH[1]))
        progress = 2.0 * vmax / CONTROL_FREQ  # generous: contact pushes can add to a step's motion
        shaped = [rc.shaped(s * progress, v, w) for s in (-1, 1) for v in (0.0, vmax) for w in (0.0, wmax)]
        mode = self._reward_mode
        if mode == "sparse":
            values = [-1.0, 0.0, 1.0]
        elif mode == "none":
            values = [0.0]
        else:  # 0 after a reset
            values = [v * self._reward_scale for v in shaped + [rc.r_c, rc.r_a]] + [0.0]
        return float(min(values)), float(max(values))

    @property
    def _reward_scale(self) -> float:
        """normalized_dense divides eq. (2) by its largest terminal magnitude: arrival is +1, collision -1."""
        if self._reward_mode != "normalized_dense":
            return 1.0
        return 1.0 / max(abs(self.reward_config.r_a), abs(self.reward_config.r_c), 1e-9)

    @property
    def paper_observation_space(self) -> gym.spaces.Dict:
        """The paper's flat observation (what `make_env` gives), unbatched."""
        return obs_lib.paper_observation_space(math.dist(fp.WORLD_BOUNDS[:2], fp.WORLD_BOUNDS[2:]),
                                               robot_lib.ACTION_LOW, robot_lib.ACTION_HIGH, self._prev_reward_bounds())

    _space_from_wrapper = False

    def update_obs_space(self, obs):
        # a ManiSkill observation wrapper changed the structure: derive the space from its sample,
        # as ManiSkill does, instead of the bounds below (which describe the structure before it)
        self._space_from_wrapper = True
        super().update_obs_space(obs)

    @cached_property
    def single_observation_space(self) -> gym.spaces.Space:
        if self._space_from_wrapper:
            return super().single_observation_space
        return obs_lib.maniskill_observation_space(self._obs_mode, self.paper_observation_space, DEFAULT_BEAMS,
                                                   DEFAULT_RANGE_M, camera_far_mm=int(2000 * DEPTH_RANGE_M))

    # --- metadata for tools ------------------------------------------------------------------------
    @property
    def current_episodes(self) -> list[dict]:
        return [self.episodes[i] for i in self.episode_index.tolist()]


def advance_episode(xp, pose, prev_xy, path_length, target_xy, contact_impulse, arrival_radius):
    """One control step's bookkeeping, batched; `xp` is numpy or torch (see observation_from).

    Returns the new (xy, path length, distance to target, collided, arrived)."""
    xy = pose[:, :2]
    path_length = path_length + xp.hypot(xy[:, 0] - prev_xy[:, 0], xy[:, 1] - prev_xy[:, 1])
    distance = xp.hypot(target_xy[:, 0] - xy[:, 0], target_xy[:, 1] - xy[:, 1])
    collided = contact_impulse > 1e-6
    return xy, path_length, distance, collided, (distance < arrival_radius) & ~collided


def eq2_reward(xp, rc: RewardConfig, prev_distance, distance, action, collided, arrived):
    """Eq. (2) of the paper, batched (collision first, then arrival, then the shaped reward)."""
    shaped = rc.shaped(prev_distance - distance, action[:, 0], action[:, 1])
    return xp.where(collided, rc.r_c, xp.where(arrived, rc.r_a, shaped))


def _pitch_quat(pitch: float) -> list[float]:
    """wxyz quaternion pitching a camera down by `pitch` rad (SAPIEN cameras look along +x)."""
    return [math.cos(pitch / 2), 0.0, math.sin(pitch / 2), 0.0]


__all__ = ["FactoryNavEnv", "InvalidActionError", "RewardConfig", "TaskSpec", "asdict"]
