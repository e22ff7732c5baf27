"""The benchmark's metrics, computed the same way for every method through the `Surface` view.

Plan rasters use 1 cm cells (`CELL`), voxels 1 cm (`DZ`). A cell is a raised support when its
height exceeds the floor by `RAISED` (5 cm); heights compare against the truth at `TOLERANCES`.

- height error: |predicted support height - true top| at the ground-truth contact points
  (`truth_contact_points`), mean and P95;
- footprint IoU of the raised-support masks;
- support precision / recall / F1 at each tolerance: precision = share of predicted raised cells
  whose height is within tol of the truth, recall = share of true raised cells whose predicted
  height is within tol;
- 3D IoU of the filled voxels (a height field fills its columns down to the floor);
- free space preserved: of the voxels the truth leaves empty below a true solid (under a table),
  the share the method leaves empty too (undefined, NaN, without such space);
- robot-vs-terrain penetration in MuJoCo (`collide`);
- on flat clips: raised area (m^2) and raised components (>= `MIN_COMPONENT` m^2).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import label

from terrainforge.bench.raster import BoxSurface, Grid, Surface
from terrainforge.stages.evidence import Replay

CELL = 0.01
DZ = 0.01
RAISED = 0.05
TOLERANCES = (0.02, 0.05)
MIN_COMPONENT = 0.0025
TOUCH = 0.012      # a robot sample within this of a true top face, over it, touches it


def truth_contact_points(replay: Replay, terrain, step: int = 10) -> np.ndarray:
    """(N, 3) points of the true top surfaces actually touched: for every contact the generator
    recorded on a raised support (`meta["contacts"]`, link + frames), the samples of that link
    lying over that box within `TOUCH` of its top at the middle of the span, at the top's height.
    Without recorded contacts, every `step`-th frame's samples of any link that touch a top.
    Points are deduplicated on a 1 cm lattice."""
    boxes = list(terrain.boxes)
    if not boxes:
        return np.zeros((0, 3))
    tops = [b.top_face_height() for b in boxes]
    spans = [c for c in terrain.meta.get("contacts", []) if c.get("support", "floor") != "floor"]
    found = []

    def touching(frame: int, sample_mask: np.ndarray, box_ids) -> None:
        pos = replay.samples_at(frame)[sample_mask]
        for i in box_ids:
            near = np.abs(pos[:, 2] - tops[i]) <= TOUCH
            over = boxes[i].contains_xy(pos[near, :2])
            pts = pos[near][over]
            if len(pts):
                found.append(np.column_stack([pts[:, :2], np.full(len(pts), tops[i])]))

    every = np.ones(replay.num_samples, bool)
    if spans:
        for c in spans:
            i = int(c["support"])
            a, b = int(c["first_frame"]), min(int(c["last_frame"]), replay.num_frames - 1)
            link = c.get("link", "")
            mask = replay.sample_link == replay.link_names.index(link) if link in replay.link_names else every
            touching((a + b) // 2, mask, [i])
    else:
        for t in range(0, replay.num_frames, step):
            touching(t, every, range(len(boxes)))
    if not found:
        return np.zeros((0, 3))
    pts = np.concatenate(found)
    _, keep = np.unique(np.round(pts / 0.01).astype(np.int64), axis=0, return_index=True)
    return pts[np.sort(keep)]


def metric_grid(*extents, cell: float = CELL, margin: float = 0.1, limit=None) -> Grid:
    """A plan grid over every (lo, hi) given (None skipped), clipped to `limit` (lo, hi)."""
    extents = [e for e in extents if e is not None]
    if not extents:
        return Grid((0.0, 0.0), cell, 1, 1)
    lo = np.min([e[0] for e in extents], axis=0) - margin
    hi = np.max([e[1] for e in extents], axis=0) + margin
    if limit is not None:
        lo, hi = np.maximum(lo, limit[0]), np.minimum(hi, limit[1])
        hi = np.maximum(hi, lo + cell)
    return Grid.around(lo, hi, cell)


def support_heights_at(surface: Surface, grid: Grid, heights: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The surface's support height at points, read from its raster on `grid`."""
    ix, iy, inside = grid.index(xy)
    return np.where(inside, heights[ix, iy], surface.floor_z)


def height_error(pred_at_points: np.ndarray, true_z: np.ndarray) -> dict[str, float]:
    err = np.abs(np.asarray(pred_at_points) - np.asarray(true_z))
    if len(err) == 0:
        return {"h_err_mean": float("nan"), "h_err_p95": float("nan")}
    return {"h_err_mean": float(err.mean()), "h_err_p95": float(np.percentile(err, 95))}


def raised_mask(heights: np.ndarray, floor_z: float) -> np.ndarray:
    return heights > floor_z + RAISED


def footprint_iou(pred: np.ndarray, true: np.ndarray) -> float:
    union = np.logical_or(pred, true).sum()
    return float(np.logical_and(pred, true).sum() / union) if union else 1.0


def support_scores(pred_h: np.ndarray, pred_floor: float, true_h: np.ndarray, true_floor: float,
                   tolerances=TOLERANCES) -> dict[str, float]:
    """Precision / recall / F1 of raised support at each height tolerance (keys `p2`, `r2`, `f2`...)."""
    pred, true = raised_mask(pred_h, pred_floor), raised_mask(true_h, true_floor)
    close = {tol: np.abs(pred_h - true_h) <= tol + 1e-6 for tol in tolerances}
    out = {}
    for tol in tolerances:
        key = f"{round(tol * 100)}"
        p = float(close[tol][pred].mean()) if pred.any() else (1.0 if not true.any() else 0.0)
        r = float(close[tol][true].mean()) if true.any() else (1.0 if not pred.any() else 0.0)
        out[f"p{key}"], out[f"r{key}"] = p, r
        out[f"f{key}"] = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return out


def iou3d(pred: np.ndarray, true: np.ndarray) -> float:
    union = np.logical_or(pred, true).sum()
    return float(np.logical_and(pred, true).sum() / union) if union else 1.0


def free_under_supports(true_solid: np.ndarray, zs: np.ndarray, floor_z: float) -> np.ndarray:
    """Voxels the truth leaves empty, above the floor, with true solid higher in their column."""
    above = np.flip(np.logical_or.accumulate(np.flip(true_solid, -1), -1), -1)
    higher = np.concatenate([above[..., 1:], np.zeros(above.shape[:-1] + (1,), bool)], axis=-1)
    return higher & ~true_solid & (zs > floor_z)


def free_space_preserved(pred_solid: np.ndarray, free: np.ndarray) -> float:
    n = free.sum()
    return float((free & ~pred_solid).sum() / n) if n else float("nan")


def flat_clip_scores(heights: np.ndarray, floor_z: float, cell: float = CELL) -> dict[str, float]:
    """False raised support on a clip with no terrain: area (m^2) and component count."""
    raised = raised_mask(heights, floor_z)
    labels, n = label(raised)
    sizes = np.bincount(labels.ravel())[1:] * cell * cell if n else np.zeros(0)
    return {"raised_area": float(raised.sum() * cell * cell),
            "raised_components": int(np.sum(sizes >= MIN_COMPONENT))}


def compare(pred: Surface, truth: BoxSurface, grid: Grid, zs: np.ndarray, points: np.ndarray,
            true_h: np.ndarray | None = None, true_solid: np.ndarray | None = None,
            pred_h: np.ndarray | None = None):
    """Every raster metric of one method against the truth on one grid (penetration excluded):
    (metrics, the height error at each ground-truth contact point). `true_h`, `true_solid` and
    `pred_h` are the surfaces' rasters on `grid` when the caller already has them."""
    true_h = truth.heights(grid) if true_h is None else true_h
    true_solid = truth.solid(grid, zs) if true_solid is None else true_solid
    pred_h = pred.heights(grid) if pred_h is None else pred_h
    pred_solid = pred.solid(grid, zs)
    errors = np.abs(support_heights_at(pred, grid, pred_h, points[:, :2]) - points[:, 2])
    out = height_error(errors, 0.0)
    out["fp_iou"] = footprint_iou(raised_mask(pred_h, pred.floor_z), raised_mask(true_h, truth.floor_z))
    out.update(support_scores(pred_h, pred.floor_z, true_h, truth.floor_z))
    out["iou3d"] = iou3d(pred_solid, true_solid)
    out["free_space"] = free_space_preserved(pred_solid, free_under_supports(true_solid, zs, truth.floor_z))
    return out, errors
