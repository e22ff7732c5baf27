"""The `Motion` every loader returns and every stage reads.

Conventions (fixed by DESIGN.md): z up, metres, radians, quaternions w x y z.
`qpos` rows are root xyz, root quaternion w x y z, then the 29 G1 joint angles in
the standard order of `G1_JOINT_NAMES`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TARGET_FPS = 50.0
NUM_JOINTS = 29
QPOS_DIM = 7 + NUM_JOINTS

G1_JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint",
    "left_knee_joint", "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint",
    "right_knee_joint", "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint", "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint", "right_wrist_pitch_joint", "right_wrist_yaw_joint",
)


class MotionError(ValueError):
    """A motion file that cannot be read or fails validation; the message names file and problem."""


@dataclass(frozen=True)
class Motion:
    """One clip. `qpos` is (T, 36) float64 at `fps` (50 after loading)."""

    qpos: np.ndarray
    fps: float
    source: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def duration(self) -> float:
        return self.num_frames / self.fps
