"""Observation terms: small pure functions over batched arrays (quaternions w x y z).

Also holds the batched rotation helpers shared by rewards, terminations and the motion library.
"""

from __future__ import annotations

import numpy as np

from terrainforge.geometry import quat_to_matrix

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


def quat_to_6d(q: np.ndarray) -> np.ndarray:
    """First two columns of the rotation matrix, flattened (..., 6)."""
    m = quat_to_matrix(q)
    return m[..., :, :2].reshape(*q.shape[:-1], 6)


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
    """s_t (N, 67): projected gravity 3, base angular velocity 3 (root frame), torso linear
    acceleration 3 (accelerometer, torso IMU frame), joint positions 29 (relative to the default
    pose), joint velocities 29."""
    return np.concatenate([projected_gravity(root_quat), base_ang_vel, torso_acc,
                           joint_pos_rel, joint_vel], axis=-1).astype(np.float32)


def reference_window(ref_joint_rel: np.ndarray, ref_root_pos: np.ndarray, ref_root_quat: np.ndarray,
                     prev_root_pos: np.ndarray, prev_root_quat: np.ndarray,
                     robot_root_pos: np.ndarray, robot_root_quat: np.ndarray,
                     mask: np.ndarray | None = None) -> np.ndarray:
    """c_t (N, F*44) from F future reference frames. Per frame (44):

    * 29 reference joint positions relative to the default pose,
    * 6D rotation of the reference root relative to the robot root (R_robot^T R_ref),
    * frame-to-frame reference root translation, in the previous reference root frame,
    * reference root translation relative to the robot root, in the robot root frame
      (zeroed where ``mask`` is True: the quantity needs global position, unavailable on hardware),
    * gravity in the reference root frame.

    Shapes: ref_joint_rel (N, F, 29); ref_root_pos/quat and prev_root_pos/quat (N, F, 3|4)
    (prev = the frame before each one); robot root (N, 3|4); mask (N,) bool.
    """
    n, f = ref_root_pos.shape[:2]
    rq = np.broadcast_to(robot_root_quat[:, None], (n, f, 4))
    rel_rot = quat_to_6d(quat_mul(quat_conj(rq), ref_root_quat))
    step = quat_rotate_inv(prev_root_quat, ref_root_pos - prev_root_pos)
    rel_pos = quat_rotate_inv(rq, ref_root_pos - robot_root_pos[:, None])
    if mask is not None:
        rel_pos = np.where(mask[:, None, None], 0.0, rel_pos)
    grav = quat_rotate_inv(ref_root_quat, np.broadcast_to(GRAVITY, (n, f, 3)))
    frame = np.concatenate([ref_joint_rel, rel_rot, step, rel_pos, grav], axis=-1)
    return frame.reshape(n, f * 44).astype(np.float32)


ROOT_TRANSLATION_SLICE = slice(29 + 6 + 3, 29 + 6 + 3 + 3)  # within each 44-d frame


def body_poses_in_frame(body_pos, body_quat, frame_pos, frame_quat) -> tuple[np.ndarray, np.ndarray]:
    """Bodies (N, B, 3|4) expressed in a per-env frame (N, 3|4): positions (N, B, 3), 6D (N, B, 6)."""
    fq = np.broadcast_to(frame_quat[:, None], body_quat.shape)
    pos = quat_rotate_inv(fq, body_pos - frame_pos[:, None])
    rot = quat_to_6d(quat_mul(quat_conj(fq), body_quat))
    return pos, rot


def critic_observation(blocks: list[np.ndarray], dim: int) -> np.ndarray:
    """Concatenate (N, k) blocks and zero-pad to exactly `dim`."""
    x = np.concatenate([b.reshape(b.shape[0], -1) for b in blocks], axis=-1)
    if x.shape[1] > dim:
        raise ValueError(f"critic blocks have {x.shape[1]} values, more than {dim}")
    out = np.zeros((x.shape[0], dim), np.float32)
    out[:, : x.shape[1]] = x
    return out
