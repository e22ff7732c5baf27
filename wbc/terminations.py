"""Termination terms: pure functions of a `TrackState` returning (N,) bool.

Failures (`terminated`): anchor height error, projected-gravity z difference, end-effector height
error. Time-outs (`truncated`: PPO bootstraps them): episode length and the end of the clip.
"""

from __future__ import annotations

import numpy as np

from wbc.observations import projected_gravity
from wbc.rewards import ANCHOR, EES, TrackState


def anchor_height_error(s: TrackState) -> np.ndarray:
    return s.ref_body_pos[:, ANCHOR, 2] - s.body_pos[:, ANCHOR, 2]


def gravity_z_error(s: TrackState) -> np.ndarray:
    return projected_gravity(s.ref_body_quat[:, ANCHOR])[:, 2] - projected_gravity(s.body_quat[:, ANCHOR])[:, 2]


def bad_anchor_height(s: TrackState, threshold: float) -> np.ndarray:
    return np.abs(anchor_height_error(s)) > threshold


def bad_orientation(s: TrackState, threshold: float) -> np.ndarray:
    return np.abs(gravity_z_error(s)) > threshold


def bad_end_effector_height(s: TrackState, threshold: float) -> np.ndarray:
    err = s.ref_body_pos_rel[:, EES, 2] - s.body_pos[:, EES, 2]
    return np.any(np.abs(err) > threshold, axis=-1)


FAILURES = {
    "anchor_height": bad_anchor_height,
    "orientation": bad_orientation,
    "ee_height": bad_end_effector_height,
}


def failures(s: TrackState, table) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Rows ``wbc.config.TerminationTerm`` -> (any failure (N,), {func: (N,) bool})."""
    parts = {row.func: FAILURES[row.func](s, row.threshold) for row in table}
    any_fail = np.zeros(s.joint_pos.shape[0], bool)
    for v in parts.values():
        any_fail |= v
    return any_fail, parts


def time_out(episode_step: np.ndarray, max_steps: int) -> np.ndarray:
    return episode_step >= max_steps


def clip_end(frame: np.ndarray, last_frame: np.ndarray) -> np.ndarray:
    """The reference has no next frame: the episode ends here instead of wrapping around."""
    return frame >= last_frame
