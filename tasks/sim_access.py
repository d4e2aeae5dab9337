"""How the task reaches the simulator: one small object per backend, so the task class shows the task.

`BatchedGpuSim` goes through ManiSkill's batched API (the `physx_cuda` backend, any `num_envs`).
`SingleEnvFastPath` is the one-env `physx_cpu` case, which is what the benchmark and the CPU
trainers run: it talks to the one SAPIEN scene, camera and articulation directly and keeps the
per-step arithmetic in numpy on zero-copy views, because ManiSkill's generic batched path and
torch's per-op dispatch cost more than the picture itself on a 64x48 camera (see README, Speed).

Both offer the same operations; `xp` is the array module the task's batched functions run on, and
`array(tensor)` / `tensor(array)` move the task's torch buffers to and from it (free on both).
"""

from __future__ import annotations

import math

import numpy as np
import torch


class BatchedGpuSim:
    xp = torch

    def __init__(self, env):
        self.env = env

    @staticmethod
    def array(t: torch.Tensor):
        return t

    @staticmethod
    def tensor(a) -> torch.Tensor:
        return a

    def forget_dynamics(self) -> None:
        """After a teleport: nothing to do, the GPU scene resets joint accelerations itself."""

    def apply_velocity_targets(self) -> None:
        self.env.scene.px.gpu_apply_articulation_target_velocity()

    def base_contact_impulse(self) -> torch.Tensor:
        return torch.linalg.norm(self.env.agent.base_link.get_net_contact_impulses(), dim=-1)

    def impulse_tensor(self, total) -> torch.Tensor:
        return total

    def fetch(self) -> None:
        self.env.scene._gpu_fetch_all()

    def pose(self) -> torch.Tensor:
        return self.env.agent.robot.get_qpos()[:, :3]

    def submit_render(self, camera) -> None:
        self.env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        camera.capture()

    def pictures(self, camera) -> tuple[torch.Tensor, torch.Tensor]:
        color, position = camera.camera.get_picture(["Color", "PositionSegmentation"])
        return color, position

    def camera_params(self, camera) -> dict:
        return camera.get_params()


class SingleEnvFastPath:
    xp = np

    def __init__(self, env):
        self.env = env
        self._articulation = env.agent.robot._objs[0]
        self._base = env.agent.base_link._bodies[0].entity  # fixed for the scene's life

    @staticmethod
    def array(t: torch.Tensor) -> np.ndarray:
        return t.numpy()

    @staticmethod
    def tensor(a) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(a))

    def forget_dynamics(self) -> None:
        """PhysX keeps joint accelerations and forces across a teleport: clear them."""
        art = self._articulation
        art.set_qacc(np.zeros(art.dof, np.float32))
        art.set_qf(np.zeros(art.dof, np.float32))

    def apply_velocity_targets(self) -> None:
        """The controller wrote the targets to PhysX already."""

    def base_contact_impulse(self) -> float:
        total = 0.0
        for c in self.env.scene.px.get_contacts():
            if c.bodies[0].entity is self._base or c.bodies[1].entity is self._base:
                for p in c.points:
                    x, y, z = p.impulse
                    total += math.sqrt(x * x + y * y + z * z)
        return total

    @staticmethod
    def impulse_tensor(total: float) -> torch.Tensor:
        return torch.tensor([total], dtype=torch.float32)

    def fetch(self) -> None:
        """Nothing to fetch: the CPU scene is read directly."""

    def pose(self) -> np.ndarray:
        return self._articulation.qpos[None, :3]  # x, y, yaw: the base's virtual joints

    def submit_render(self, camera) -> None:
        self.env.scene.sub_scenes[0].update_render()
        camera.camera._render_cameras[0].take_picture()

    def pictures(self, camera) -> tuple[torch.Tensor, torch.Tensor]:
        rc = camera.camera._render_cameras[0]
        return (torch.from_numpy(rc.get_picture("Color"))[None],
                torch.from_numpy(rc.get_picture("PositionSegmentation"))[None])

    def camera_params(self, camera) -> dict:
        rc = camera.camera._render_cameras[0]
        return {"extrinsic_cv": torch.from_numpy(rc.get_extrinsic_matrix())[None],
                "cam2world_gl": torch.from_numpy(rc.get_model_matrix())[None],
                "intrinsic_cv": torch.from_numpy(rc.get_intrinsic_matrix())[None]}


def sim_access_for(env) -> BatchedGpuSim | SingleEnvFastPath:
    return BatchedGpuSim(env) if env.gpu_sim_enabled else SingleEnvFastPath(env)
