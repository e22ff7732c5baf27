"""Observation layout: every observation group is a named table of (name, size) blocks.

The sizes the model is built with (67, 440, 1756), every slice the environment writes and every
slice a test reads derive from these tables; nothing else spells a block's offset. No heavy
imports here (the configuration imports this module).

    PROP["joint_pos"]          # slice(9, 38) of the 67-d proprioception
    REF_FRAME["root_pos"]      # slice(38, 41) within each 44-d reference frame
    CRITIC.size                # 1756
"""

from __future__ import annotations

NUM_JOINTS = 29
#: tracked bodies (BeyondMimic's 14); the anchor is the root (pelvis), as in the report.
TRACKED_BODIES: tuple[str, ...] = (
    "pelvis", "left_hip_roll_link", "left_knee_link", "left_ankle_roll_link",
    "right_hip_roll_link", "right_knee_link", "right_ankle_roll_link", "torso_link",
    "left_shoulder_roll_link", "left_elbow_link", "left_wrist_yaw_link",
    "right_shoulder_roll_link", "right_elbow_link", "right_wrist_yaw_link",
)
NUM_FUTURE_FRAMES = 10   # reference window: frames t+1 ... t+10, 0.02 s apart
HISTORY = 10             # frames of [prop, previous action] in the critic observation


class Layout:
    """Named contiguous blocks of a flat vector; ``layout[name]`` is the block's slice.

    Parameters
    ----------
    *blocks : (str, int)
        Block names (unique) and sizes (positive), in vector order.
    """

    def __init__(self, *blocks: tuple[str, int]):
        self.blocks = tuple((str(n), int(k)) for n, k in blocks)
        names = [n for n, _ in self.blocks]
        if len(set(names)) != len(names) or any(k <= 0 for _, k in self.blocks):
            raise ValueError(f"layout blocks must have unique names and positive sizes: {self.blocks}")
        self._slices, o = {}, 0
        for n, k in self.blocks:
            self._slices[n] = slice(o, o + k)
            o += k
        self.size = o

    def __getitem__(self, name: str) -> slice:
        return self._slices[name]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.blocks)


#: proprioception s_t (the report's 67)
PROP = Layout(("projected_gravity", 3), ("root_ang_vel", 3), ("torso_acc", 3),
              ("joint_pos", NUM_JOINTS), ("joint_vel", NUM_JOINTS))
#: one frame of the reference window (44): joint positions minus the default pose, reference-root
#: rotation relative to the robot root (6D), frame-to-frame root step (previous reference-root
#: frame), reference-root position relative to the robot root (robot frame; masked), gravity in
#: the reference-root frame
REF_FRAME = Layout(("joint_pos", NUM_JOINTS), ("root_rot6d", 6), ("root_step", 3), ("root_pos", 3),
                   ("gravity", 3))
REF_DIM = NUM_FUTURE_FRAMES * REF_FRAME.size          # 440
ACTION_DIM = NUM_JOINTS
_B = len(TRACKED_BODIES)
#: privileged critic observation; zero padding brings it to the report's 1756
CRITIC = Layout(
    ("ref_clean", REF_DIM), ("anchor_pos_diff", 3), ("anchor_ori_diff", 6),
    ("body_pos", 3 * _B), ("body_ori", 6 * _B), ("ref_body_pos", 3 * _B), ("ref_body_ori", 6 * _B),
    ("body_lin_vel", 3 * _B), ("body_ang_vel", 3 * _B), ("root_lin_vel", 3),
    ("history", HISTORY * (PROP.size + ACTION_DIM)),
    ("mask", 1), ("gate", 1), ("friction", 1), ("foot_contact", 2), ("padding", 3))
