"""Plain vectorized geometry helpers on numpy arrays (no hidden state).

Quaternions are w x y z. Capsules are (segment start, segment end, radius); a sphere is a capsule
whose ends coincide.
"""

from __future__ import annotations

import numpy as np


def quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    """(..., 4) w x y z -> (..., 3, 3) rotation matrices (input need not be normalized)."""
    q = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def matrix_to_quat(matrix: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> (..., 4) w x y z with w >= 0."""
    from scipy.spatial.transform import Rotation
    flat = matrix.reshape(-1, 3, 3)
    xyzw = Rotation.from_matrix(flat).as_quat()
    wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1)
    wxyz *= np.where(wxyz[:, :1] < 0, -1.0, 1.0)
    return wxyz.reshape(matrix.shape[:-2] + (4,))


def yaw_quat(yaw: float) -> np.ndarray:
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def point_segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each point to the segment a-b (all broadcast to (..., 3))."""
    ab = b - a
    denom = np.maximum(np.einsum("...i,...i->...", ab, ab), 1e-18)
    t = np.clip(np.einsum("...i,...i->...", points - a, ab) / denom, 0.0, 1.0)
    closest = a + t[..., None] * ab
    return np.linalg.norm(points - closest, axis=-1)


def capsule_signed_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray,
                            radius: np.ndarray) -> np.ndarray:
    """Signed distance to a capsule surface: negative inside."""
    return point_segment_distance(points, a, b) - radius


def lowest_point(seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(T,) height of the lowest surface point of a link's capsule proxies at each frame: seg_a,
    seg_b (T, G, 3), radius (G,). A capsule's lowest point lies one radius below its lower end
    (a sole, wherever it stands pitched)."""
    return (np.minimum(seg_a[..., 2], seg_b[..., 2]) - radius).min(axis=-1)


def box_signed_distance(points: np.ndarray, center, half_size, rotation) -> np.ndarray:
    """Signed distance (negative inside) from points (..., 3) to an oriented box."""
    local = (np.asarray(points) - np.asarray(center)) @ np.asarray(rotation)
    q = np.abs(local) - np.asarray(half_size)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return outside + inside


def segment_intersects_box(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Whether each segment a-b (M, 3) meets the axis-aligned box [lo, hi] (slab test, vectorized).

    `lo`/`hi` broadcast against (M, 3). A capsule of radius r meets a box exactly when its segment
    meets the box grown by r with rounded edges; growing it with square edges is conservative.
    """
    d = b - a
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (lo - a) * inv
        t1 = (hi - a) * inv
    parallel = np.abs(d) < 1e-12
    inside_slab = (a >= lo) & (a <= hi)
    t_near = np.where(parallel, np.where(inside_slab, -np.inf, np.inf), np.minimum(t0, t1))
    t_far = np.where(parallel, np.where(inside_slab, np.inf, -np.inf), np.maximum(t0, t1))
    enter = np.max(t_near, axis=-1)
    leave = np.min(t_far, axis=-1)
    return (enter <= leave) & (leave >= 0.0) & (enter <= 1.0)


def box_corners(center: np.ndarray, half_size: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(8, 3) world corners of an oriented box."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    return center + (signs * half_size) @ rotation.T


def min_area_rectangle(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Minimum-area rectangle around 2-D points: (center (2,), half extents (2,), angle of axis 0)."""
    import trimesh
    if len(xy) < 3 or np.ptp(xy, axis=0).min() < 1e-9:
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        return (lo + hi) / 2, (hi - lo) / 2, 0.0
    transform, extents = trimesh.bounds.oriented_bounds_2D(xy)
    # transform maps points into the rectangle's centred frame; invert it for the world pose.
    inverse = np.linalg.inv(transform)
    center = inverse[:2, 2]
    angle = float(np.arctan2(inverse[1, 0], inverse[0, 0]))
    return center, np.asarray(extents) / 2, angle


def rectangle_polygon(center, half, angle) -> np.ndarray:
    """(4, 2) corners of a rotated rectangle, counter-clockwise."""
    c, s = np.cos(angle), np.sin(angle)
    axes = np.array([[c, s], [-s, c]])
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float) * np.asarray(half)
    return np.asarray(center) + local @ axes


def polygon_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two simple polygons given as (K, 2) vertex arrays."""
    from shapely.geometry import Polygon
    pa, pb = Polygon(a), Polygon(b)
    union = pa.union(pb).area
    return float(pa.intersection(pb).area / union) if union > 0 else 0.0


def boxes_overlap(center_a, rot_a, half_a, center_b, rot_b, half_b, tolerance: float = 1e-3) -> bool:
    """Whether two oriented boxes overlap by more than `tolerance` (separating-axis test)."""
    axes = [rot_a[:, i] for i in range(3)] + [rot_b[:, i] for i in range(3)]
    axes += [np.cross(rot_a[:, i], rot_b[:, j]) for i in range(3) for j in range(3)]
    delta = np.asarray(center_b) - np.asarray(center_a)
    for axis in axes:
        norm = np.linalg.norm(axis)
        if norm < 1e-9:
            continue
        axis = axis / norm
        reach_a = np.sum(np.abs(rot_a.T @ axis) * half_a)
        reach_b = np.sum(np.abs(rot_b.T @ axis) * half_b)
        if abs(delta @ axis) >= reach_a + reach_b - tolerance:
            return False
    return True
