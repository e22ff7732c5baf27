"""One benchmark instance: annotate a clip, build the baseline, score both against the truth."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from terrainforge.bench.baseline import BaselineParams, HeightField, baseline_contacts, build_height_field
from terrainforge.bench.collide import penetration_summary, surface_penetration_depths
from terrainforge.bench.metrics import DZ, compare, flat_clip_scores, metric_grid, truth_contact_points
from terrainforge.bench.raster import BoxSurface, Grid
from terrainforge.motion import Motion
from terrainforge.params import PipelineParams
from terrainforge.pipeline import annotate_replay
from terrainforge.stages.replay import replay

METHODS = ("ours", "baseline", "baseline_sup")
REACH = 1.5      # metric grids stay within this of the pelvis path (m)
MAX_HEIGHT = 2.5


@dataclass
class Rasters:
    """What the worst-case plots draw: heights of truth and each method on one grid."""

    grid: Grid
    heights: dict[str, np.ndarray]
    points: np.ndarray
    floor_z: float


@dataclass
class Methods:
    floor_z: float
    surfaces: dict = field(default_factory=dict)
    num_primitives: int = 0


def reconstruct(motion: Motion, model, params: PipelineParams, bparams: BaselineParams):
    """(replay, annotation, {method: Surface}): ours, the baseline on the detected contacts above
    the floor, and the baseline on our filtered supports (`baseline_sup`, for reference)."""
    rep = replay(motion, model, params.replay)
    ann = annotate_replay(rep, params)
    raw = baseline_contacts(ann.contacts, ann.floor_z, params.floor, bparams.up_cos)
    sup = ann.supports.subset(-ann.supports.normal[:, 2] > bparams.up_cos)
    surfaces = {
        "ours": BoxSurface.from_primitives(ann.primitives, ann.floor_z),
        "baseline": build_height_field(raw.position, ann.floor_z, rep, bparams),
        "baseline_sup": build_height_field(sup.position, ann.floor_z, rep, bparams),
    }
    return rep, ann, surfaces


def _limit(qpos: np.ndarray):
    xy = qpos[:, :2]
    return xy.min(0) - REACH, xy.max(0) + REACH


def _penetrations(qpos, surfaces: dict, robot, stride) -> dict[str, dict]:
    """`penetration_summary` of each named surface, from one MuJoCo pass over them all."""
    depths = surface_penetration_depths(qpos, [s.boxes() for s in surfaces.values()], robot, stride)
    return {name: penetration_summary(d) for name, d in zip(surfaces, depths)}


def evaluate_scene(motion: Motion, terrain, model, params: PipelineParams = PipelineParams(),
                   bparams: BaselineParams = BaselineParams(), robot: str | None = None,
                   pen_stride: int = 1, keep_rasters: bool = False, truth_motion: Motion | None = None):
    """(result dict, Rasters or None) of one synthetic clip against its ground truth.

    `truth_motion`: the clean clip the ground-truth contact points are taken from when `motion`
    carries artefacts (its soles float or sink centimetres off the true tops)."""
    rep, ann, surfaces = reconstruct(motion, model, params, bparams)
    from terrainforge.bench.scenes import scored_terrain
    truth = BoxSurface.from_terrain(scored_terrain(terrain))
    truth_rep = rep if truth_motion is None else replay(truth_motion, model, params.replay)
    points = truth_contact_points(truth_rep, terrain)
    grid = metric_grid(truth.bounds(), *(s.bounds() for s in surfaces.values()), limit=_limit(motion.qpos))
    heights = {"truth": truth.heights(grid), **{name: s.heights(grid) for name, s in surfaces.items()}}
    top = max([truth.top()] + [float(np.max(heights[name])) for name in surfaces])
    zs = np.arange(truth.floor_z + DZ / 2, min(top, truth.floor_z + MAX_HEIGHT) + DZ, DZ)
    true_h, true_solid = heights["truth"], truth.solid(grid, zs)
    pens = _penetrations(motion.qpos, {"truth": truth, **surfaces}, robot, pen_stride)
    result = {"frames": motion.num_frames, "true_points": int(len(points)),
              "floor_z": float(ann.floor_z), "true_floor_z": float(truth.floor_z),
              "num_primitives": len(ann.primitives), "category": ann.category,
              "truth": pens["truth"], "methods": {}, "errors": {}}
    for name, surface in surfaces.items():
        scores, errors = compare(surface, truth, grid, zs, points, true_h, true_solid, pred_h=heights[name])
        scores.update(pens[name])
        result["methods"][name] = scores
        result["errors"][name] = [float(e) for e in errors]
    rasters = Rasters(grid, heights, points, truth.floor_z) if keep_rasters else None
    return result, rasters


def evaluate_flat(motion: Motion, model, params: PipelineParams = PipelineParams(),
                  bparams: BaselineParams = BaselineParams(), robot: str | None = None,
                  pen_stride: int = 2) -> dict:
    """False raised support on a real clip with no terrain (flat floor)."""
    rep, ann, surfaces = reconstruct(motion, model, params, bparams)
    grid = metric_grid(*(s.bounds() for s in surfaces.values()), limit=_limit(motion.qpos))
    out = {"frames": motion.num_frames, "floor_z": float(ann.floor_z), "category": ann.category,
           "num_primitives": len(ann.primitives), "methods": {}}
    pens = _penetrations(motion.qpos, surfaces, robot, pen_stride)
    for name, surface in surfaces.items():
        scores = flat_clip_scores(surface.heights(grid), surface.floor_z)
        scores.update(pens[name])
        out["methods"][name] = scores
    return out
