"""Pictures of a clip's annotation: top and side views of the boxes with the robot's paths."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from terrainforge.dataset import ClipRecord
from terrainforge.export import CATEGORY_RGBA
from terrainforge.geometry import box_corners, quat_to_matrix

TRACKED_SITES = (("left_foot", "tab:blue"), ("right_foot", "tab:red"), ("imu_in_pelvis", "tab:green"))


def site_paths(record: ClipRecord, model: mujoco.MjModel, stride: int = 2) -> dict[str, np.ndarray]:
    """World positions (T', 3) of the tracked sites over the clip (every `stride` frames)."""
    data = mujoco.MjData(model)
    ids = {name: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, name) for name, _ in TRACKED_SITES}
    paths = {name: [] for name in ids}
    for t in range(0, record.num_frames, stride):
        data.qpos[:] = record.qpos[t]
        mujoco.mj_kinematics(model, data)
        for name, i in ids.items():
            if i >= 0:
                paths[name].append(data.site_xpos[i].copy())
    return {name: np.array(p) for name, p in paths.items() if p}


def plot_clip(record: ClipRecord, model: mujoco.MjModel, out: str | Path, truth=None) -> Path:
    """Top and side view PNG; `truth` (a list of (center, half_size, quat)) is drawn dashed."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    paths = site_paths(record, model)
    fig, (top, side) = plt.subplots(2, 1, figsize=(9, 8), constrained_layout=True)
    boxes = [(p.center, p.half_size, p.quat, CATEGORY_RGBA.get(p.category, (0.6, 0.6, 0.6, 1)), p.category)
             for p in record.primitives]
    for center, half, quat, rgba, label in boxes:
        corners = box_corners(np.asarray(center), np.asarray(half), quat_to_matrix(np.asarray(quat)))
        for ax, (i, j) in ((top, (0, 1)), (side, (0, 2))):
            hull = _hull(corners[:, [i, j]])
            ax.add_patch(Polygon(hull, closed=True, fc=rgba[:3], alpha=0.45, ec="0.2", label=label))
    for center, half, quat in truth or ():
        corners = box_corners(np.asarray(center), np.asarray(half), quat_to_matrix(np.asarray(quat)))
        for ax, (i, j) in ((top, (0, 1)), (side, (0, 2))):
            ax.add_patch(Polygon(_hull(corners[:, [i, j]]), closed=True, fill=False, ec="k", ls="--", lw=1.2))
    for name, color in TRACKED_SITES:
        if name in paths:
            top.plot(paths[name][:, 0], paths[name][:, 1], color=color, lw=0.8, label=name)
            side.plot(paths[name][:, 0], paths[name][:, 2], color=color, lw=0.8)
    side.axhline(record.floor_z, color="0.4", lw=1)
    for ax, ylabel in ((top, "y [m]"), (side, "z [m]")):
        ax.set_aspect("equal")
        ax.autoscale_view()
        ax.set_xlabel("x [m]")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    handles, labels = top.get_legend_handles_labels()
    unique = dict(zip(labels, handles))
    top.legend(unique.values(), unique.keys(), loc="best", fontsize=8)
    top.set_title(f"{record.clip_id}: {record.category}, {len(record.primitives)} primitives, "
                  f"floor {record.floor_z:.3f} m" + (" (dashed: ground truth)" if truth else ""))
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _hull(points: np.ndarray) -> np.ndarray:
    from scipy.spatial import ConvexHull
    try:
        return points[ConvexHull(points).vertices]
    except Exception:  # degenerate (flat) projection: its bounding rectangle
        lo, hi = points.min(axis=0), points.max(axis=0)
        return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
