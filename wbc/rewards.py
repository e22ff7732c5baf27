"""Reward terms: pure functions of a batched `TrackState`, assembled by a (name, weight, sigma) table.

Tracking terms return ``exp(-||e||^2 / sigma^2)`` (in (0, 1], exactly 1 when the robot matches the
reference); the error of a multi-body term is the mean over bodies of the squared per-body error.
Penalty terms return a non-negative magnitude and get a negative weight. The step reward is
``dt * sum_i w_i * r_i`` (dt = 0.02 s), with the recovery gate multiplying the gated terms.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from wbc.observations import quat_conj, quat_error_angle, quat_mul, quat_rotate, quat_rotate_inv
from wbc.robot_sim import EE_BODIES, FOOT_BODIES, HEAD_OFFSET, TRACKED_BODIES, WRIST_BODIES

ANCHOR = TRACKED_BODIES.index("pelvis")
TORSO = TRACKED_BODIES.index("torso_link")
WRISTS = [TRACKED_BODIES.index(b) for b in WRIST_BODIES]
FEET = [TRACKED_BODIES.index(b) for b in FOOT_BODIES]
EES = [TRACKED_BODIES.index(b) for b in EE_BODIES]
ANKLE_JOINTS = np.array([4, 5, 10, 11])  # left/right ankle pitch, roll (G1 order)


@dataclass
class TrackState:
    """Batched robot and reference quantities for N envs, B = 14 tracked bodies (world frame).

    ``ref_*`` are the reference in the world (terrain) frame; ``ref_*_rel`` the reference
    re-anchored to the robot's anchor x, y and yaw (z kept from the reference). Velocities of the
    reference are given already rotated into the re-anchored frame.
    """

    body_pos: np.ndarray          # (N, B, 3)
    body_quat: np.ndarray         # (N, B, 4)
    body_lin_vel: np.ndarray      # (N, B, 3)
    body_ang_vel: np.ndarray      # (N, B, 3)
    ref_body_pos: np.ndarray      # (N, B, 3)
    ref_body_quat: np.ndarray     # (N, B, 4)
    ref_body_pos_rel: np.ndarray  # (N, B, 3)
    ref_body_quat_rel: np.ndarray  # (N, B, 4)
    ref_body_lin_vel: np.ndarray  # (N, B, 3) re-anchored frame
    ref_body_ang_vel: np.ndarray  # (N, B, 3) re-anchored frame
    joint_pos: np.ndarray         # (N, 29)
    joint_vel: np.ndarray         # (N, 29)
    joint_acc: np.ndarray         # (N, 29)
    soft_lower: np.ndarray        # (29,)
    soft_upper: np.ndarray        # (29,)
    action: np.ndarray            # (N, 29) PD-target offset a_t (rad): action_scale * normalized action
    prev_action: np.ndarray       # (N, 29) the same at t - 1
    undesired_contacts: np.ndarray  # (N,) number of robot bodies other than feet/hands in contact
    root_ang_vel: np.ndarray      # (N, 3) root frame


def kernel(sq_err: np.ndarray, sigma: float) -> np.ndarray:
    return np.exp(-sq_err / sigma ** 2)


def _mean_sq(e: np.ndarray) -> np.ndarray:
    """(N, B, 3) -> (N,) mean over bodies of ||e_b||^2."""
    return np.mean(np.sum(e * e, axis=-1), axis=-1)


def _local(pos, quat, root_pos, root_quat):
    rq = np.broadcast_to(root_quat[:, None], quat.shape)
    return quat_rotate_inv(rq, pos - root_pos[:, None]), quat_mul(quat_conj(rq), quat)


def _head(pos, quat):
    return pos[:, TORSO] + quat_rotate(quat[:, TORSO], np.broadcast_to(HEAD_OFFSET, pos[:, TORSO].shape))


# --- tracking terms ---------------------------------------------------------------------------

def anchor_position(s: TrackState, sigma: float) -> np.ndarray:
    e = s.ref_body_pos[:, ANCHOR] - s.body_pos[:, ANCHOR]
    return kernel(np.sum(e * e, -1), sigma)


def anchor_orientation(s: TrackState, sigma: float) -> np.ndarray:
    return kernel(quat_error_angle(s.ref_body_quat[:, ANCHOR], s.body_quat[:, ANCHOR]) ** 2, sigma)


def relative_body_position(s: TrackState, sigma: float) -> np.ndarray:
    return kernel(_mean_sq(s.ref_body_pos_rel - s.body_pos), sigma)


def relative_body_orientation(s: TrackState, sigma: float) -> np.ndarray:
    return kernel(np.mean(quat_error_angle(s.ref_body_quat_rel, s.body_quat) ** 2, -1), sigma)


def body_linear_velocity(s: TrackState, sigma: float) -> np.ndarray:
    return kernel(_mean_sq(s.ref_body_lin_vel - s.body_lin_vel), sigma)


def body_angular_velocity(s: TrackState, sigma: float) -> np.ndarray:
    return kernel(_mean_sq(s.ref_body_ang_vel - s.body_ang_vel), sigma)


def local_head_wrist_points(s: TrackState, sigma: float) -> np.ndarray:
    """Head proxy and wrists in the root frame (the points a VR operator provides)."""
    def points(pos, quat):
        wrists, _ = _local(pos[:, WRISTS], quat[:, WRISTS], pos[:, ANCHOR], quat[:, ANCHOR])
        head = quat_rotate_inv(quat[:, ANCHOR], _head(pos, quat) - pos[:, ANCHOR])
        return np.concatenate([head[:, None], wrists], axis=1)
    return kernel(_mean_sq(points(s.ref_body_pos, s.ref_body_quat) - points(s.body_pos, s.body_quat)), sigma)


def local_wrist_orientation(s: TrackState, sigma: float) -> np.ndarray:
    _, q_ref = _local(s.ref_body_pos[:, WRISTS], s.ref_body_quat[:, WRISTS],
                      s.ref_body_pos[:, ANCHOR], s.ref_body_quat[:, ANCHOR])
    _, q = _local(s.body_pos[:, WRISTS], s.body_quat[:, WRISTS], s.body_pos[:, ANCHOR], s.body_quat[:, ANCHOR])
    return kernel(np.mean(quat_error_angle(q_ref, q) ** 2, -1), sigma)


def local_feet_position(s: TrackState, sigma: float) -> np.ndarray:
    p_ref, _ = _local(s.ref_body_pos[:, FEET], s.ref_body_quat[:, FEET],
                      s.ref_body_pos[:, ANCHOR], s.ref_body_quat[:, ANCHOR])
    p, _ = _local(s.body_pos[:, FEET], s.body_quat[:, FEET], s.body_pos[:, ANCHOR], s.body_quat[:, ANCHOR])
    return kernel(_mean_sq(p_ref - p), sigma)


def body_position_error(s: TrackState) -> np.ndarray:
    """(N,) MPKPE: mean over the tracked bodies of the position error (m) against the reference
    re-anchored to the robot's anchor x, y and yaw (the error ``body_pos`` rewards)."""
    return np.mean(np.linalg.norm(s.ref_body_pos_rel - s.body_pos, axis=-1), axis=-1)


# --- penalties (non-negative magnitudes; weights are negative) --------------------------------

def action_rate(s: TrackState) -> np.ndarray:
    """Sum of squared PD-target changes (rad^2). The report's policy outputs the PD target a_t and
    its weight (-0.1) is for that unit; on the normalized action (target = default + scale * a,
    scale 0.075-0.55) the same weight would be 1 / mean(scale^2) ~ 5.7x stronger."""
    d = s.action - s.prev_action
    return np.sum(d * d, -1)


def joint_limit(s: TrackState) -> np.ndarray:
    """Sum of joint-position excursions beyond the soft limits (90% of the range), radians."""
    over = np.clip(s.joint_pos - s.soft_upper, 0.0, None) + np.clip(s.soft_lower - s.joint_pos, 0.0, None)
    return np.sum(over, -1)


def undesired_contacts(s: TrackState) -> np.ndarray:
    return s.undesired_contacts.astype(np.float64)


def anti_shake_angular_velocity(s: TrackState) -> np.ndarray:
    """Squared root angular velocity (root frame): damps trunk shaking."""
    return np.sum(s.root_ang_vel ** 2, -1)


def ankle_joint_acceleration(s: TrackState) -> np.ndarray:
    a = s.joint_acc[:, ANKLE_JOINTS]
    return np.sum(a * a, -1)


#: name -> function; a reward row (``wbc.config.RewardTerm``) refers to these names.
REGISTRY: dict[str, Callable] = {
    "anchor_pos": anchor_position,
    "anchor_ori": anchor_orientation,
    "body_pos": relative_body_position,
    "body_ori": relative_body_orientation,
    "body_lin_vel": body_linear_velocity,
    "body_ang_vel": body_angular_velocity,
    "local_head_wrist_pos": local_head_wrist_points,
    "local_wrist_ori": local_wrist_orientation,
    "local_feet_pos": local_feet_position,
    "action_rate": action_rate,
    "joint_limit": joint_limit,
    "undesired_contacts": undesired_contacts,
    "anti_shake_ang_vel": anti_shake_angular_velocity,
    "ankle_joint_acc": ankle_joint_acceleration,
}

def recovery_gate(anchor_height_err: np.ndarray, gravity_z_err: np.ndarray, height_thr: float,
                  gravity_thr: float, height_width: float, gravity_width: float) -> np.ndarray:
    """Smooth target-relative gate in [0, 1], exactly 1 at zero error: a logistic of how far the
    anchor height error and the projected-gravity z error are from their termination thresholds
    (the ``anchor_height`` and ``orientation`` rows), normalized by its value at zero error."""
    def g(err, thr, width):
        raw = 1.0 / (1.0 + np.exp(-(thr - np.abs(err)) / width))
        return np.minimum(raw * (1.0 + np.exp(-thr / width)), 1.0)
    return g(anchor_height_err, height_thr, height_width) * g(gravity_z_err, gravity_thr, gravity_width)


def compute_rewards(s: TrackState, table, gate: np.ndarray,
                    dt: float) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Weighted sum of the table's rows (``RewardTerm``) times dt; returns the reward (N,) and
    each term's unweighted value."""
    total = np.zeros(s.joint_pos.shape[0])
    terms = {}
    for row in table:
        fn = REGISTRY[row.func]
        value = fn(s, row.sigma) if row.sigma is not None else fn(s)
        terms[row.func] = value.astype(np.float32)
        if row.gated:
            value = value * gate
        total += row.weight * value
    return (total * dt).astype(np.float32), terms
