"""The robot: a differential-drive base with a forward-looking RGB-D camera.

Action (physical units, not normalised): `[linear velocity (m/s), angular velocity (rad/s)]`
within `LINEAR_VELOCITY_RANGE` and `ANGULAR_VELOCITY_RANGE`. The base does not reverse, as in the
paper's forward-driving robot; it turns on the spot.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from mani_skill.agents.base_agent import BaseAgent
from mani_skill.agents.controllers import PDBaseForwardVelControllerConfig
from mani_skill.agents.registration import register_agent

LINEAR_VELOCITY_RANGE = (0.0, 1.0)  # m/s
ANGULAR_VELOCITY_RANGE = (-1.5, 1.5)  # rad/s
ACTION_LOW = np.array([LINEAR_VELOCITY_RANGE[0], ANGULAR_VELOCITY_RANGE[0]], dtype=np.float32)
ACTION_HIGH = np.array([LINEAR_VELOCITY_RANGE[1], ANGULAR_VELOCITY_RANGE[1]], dtype=np.float32)

CAMERA_LINK = "camera_link"
BASE_LINK = "base_link"
URDF_PATH = Path(__file__).parent / "data" / "robot" / "diff_drive.urdf"


@register_agent()
class DiffDriveBase(BaseAgent):
    uid = "factorynav_diff_drive"
    urdf_path = str(URDF_PATH)
    fix_root_link = True
    disable_self_collisions = True
    base_joint_names = ["root_x_joint", "root_y_joint", "root_yaw_joint"]

    @property
    def _controller_configs(self):
        drive = PDBaseForwardVelControllerConfig(
            self.base_joint_names,
            lower=ACTION_LOW.tolist(),
            upper=ACTION_HIGH.tolist(),
            damping=1000,
            force_limit=500,
            normalize_action=False,  # actions are velocities in SI units
        )
        return dict(base_velocity=drive)

    def _after_init(self):
        self.base_link = self.robot.links_map[BASE_LINK]
        self.camera_link = self.robot.links_map[CAMERA_LINK]
