"""Observation terms: small pure functions over batched arrays (quaternions w x y z); the
observation layout (names and sizes of every block) is ``wbc.layout``.

Also holds the batched rotation helpers shared by rewards, terminations and the motion library.
"""

from __future__ import annotations

import numpy as np

from wbc.layout import PROP, REF_FRAME

# ---------------------------------------------------------------------------------------------
# Batched rotation helpers (..., 4) quaternions w x y z, (..., 3, 3) matrices
# ---------------------------------------------------------------------------------------------


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross for (..., 3) without its per-call overhead (matters for small batches)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * cross(u, v)
    return v + w * t + cross(u, t)


def quat_rotate_inv(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    return quat_rotate(quat_conj(q), v)


def quat_angle(q: np.ndarray) -> np.ndarray:
    """Rotation angle in [0, pi] of unit quaternions (sign-invariant)."""
    vec = np.linalg.norm(q[..., 1:], axis=-1)
    return 2.0 * np.arctan2(vec, np.abs(q[..., 0]))


def quat_error_angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle of the rotation taking b to a."""
    return quat_angle(quat_mul(a, quat_conj(b)))


def yaw_of(q: np.ndarray) -> np.ndarray:
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quat(yaw: np.ndarray) -> np.ndarray:
    h = 0.5 * np.asarray(yaw)
    zero = np.zeros_like(h)
    return np.stack([np.cos(h), zero, zero, np.sin(h)], axis=-1)


def axis_angle_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    h = 0.5 * np.asarray(angle)[..., None]
    return np.concatenate([np.cos(h), np.sin(h) * axis], axis=-1)


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle) of unit quaternions, shortest path."""
    q = np.where(q[..., :1] < 0, -q, q)
    vec = q[..., 1:]
    s = np.linalg.norm(vec, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    scale = np.where(s > 1e-9, angle / np.maximum(s, 1e-12), 2.0)
    return vec * scale


GRAVITY = np.array([0.0, 0.0, -1.0])

# ---------------------------------------------------------------------------------------------
# Proprioception and reference window
# ---------------------------------------------------------------------------------------------


def projected_gravity(root_quat: np.ndarray) -> np.ndarray:
    """(N, 3) unit gravity in the root frame."""
    return quat_rotate_inv(root_quat, np.broadcast_to(GRAVITY, root_quat.shape[:-1] + (3,)))


def proprioception(root_quat, base_ang_vel, torso_acc, joint_pos_rel, joint_vel) -> np.ndarray:
    """s_t (N, PROP.size = 67) in the blocks of ``wbc.layout.PROP``: projected gravity, base
    angular velocity (root frame), torso linear acceleration (accelerometer, torso IMU frame),
    joint positions (relative to the default pose), joint velocities."""
    values = {"projected_gravity": projected_gravity(root_quat), "root_ang_vel": base_ang_vel,
              "torso_acc": torso_acc, "joint_pos": joint_pos_rel, "joint_vel": joint_vel}
    out = np.empty((len(root_quat), PROP.size), np.float32)
    for name in PROP.names:
        out[:, PROP[name]] = values[name]
    return out


def reference_static(ref_qpos: np.ndarray, prev_qpos: np.ndarray, default_pose: np.ndarray) -> np.ndarray:
    """(..., REF_FRAME.size) float64: the state-independent blocks of reference frames, in the
    blocks of ``wbc.layout.REF_FRAME``: joint positions minus the default pose, frame-to-frame
    root step (in the previous frame's root frame), gravity in the reference-root frame; the
    robot-relative blocks (``root_rot6d``, ``root_pos``) are left zero for `reference_window`.

    ref_qpos, prev_qpos (..., 36): each frame and the frame before it; default_pose (29,)."""
    F = REF_FRAME
    q, p = ref_qpos[..., 3:7], ref_qpos[..., :3]
    out = np.zeros(ref_qpos.shape[:-1] + (F.size,))
    out[..., F["joint_pos"]] = ref_qpos[..., 7:] - default_pose
    out[..., F["root_step"]] = quat_rotate_inv(prev_qpos[..., 3:7], p - prev_qpos[..., :3])
    out[..., F["gravity"]] = quat_rotate_inv(q, np.broadcast_to(GRAVITY, p.shape))
    return out


def reference_window(static: np.ndarray, ref_root_pos: np.ndarray, ref_root_mat: np.ndarray,
                     robot_root_pos: np.ndarray, robot_root_mat: np.ndarray) -> np.ndarray:
    """c_t (N, F * REF_FRAME.size) float32: F reference frames relative to the robot root.

    Fills the robot-relative blocks of `static` (N, F, 44) (from `reference_static`; written in
    place): the reference-root rotation relative to the robot root (6D: the first two columns of
    R_robot^T R_ref) and the reference-root position relative to the robot root, in the robot
    root frame. ref_root_pos (N, F, 3), ref_root_mat (N, F, 3, 3), robot_root_pos (N, 3),
    robot_root_mat (N, 3, 3). The training env and the live tracker both build their window here."""
    F = REF_FRAME
    n, f = static.shape[:2]
    root_rt = np.swapaxes(robot_root_mat, 1, 2)
    static[..., F["root_rot6d"]] = (root_rt[:, None] @ ref_root_mat)[..., :2].reshape(n, f, 6)
    static[..., F["root_pos"]] = (ref_root_pos - robot_root_pos[:, None]) @ robot_root_mat  # R^T v as rows
    return static.reshape(n, f * F.size).astype(np.float32)
