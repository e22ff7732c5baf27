"""Observation terms: small pure functions over batched arrays (quaternions w x y z); the
observation layout (names and sizes of every block) is ``wbc.layout``.

Also holds the batched rotation helpers shared by rewards, terminations and the motion library.
"""

from __future__ import annotations

import numpy as np

from wbc.layout import PROP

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
