"""Robot-vs-terrain penetration in MuJoCo: the motion replayed kinematically against a terrain's
boxes (our primitives, the truth, or the height field as column boxes), the floor left out (the
methods share one floor estimate). Collision filtering is set so that only robot-terrain pairs
are tested: robot proxies conaffinity 0, terrain boxes contype 0. Several terrains (an instance's
truth and each method's) share one model and one replay, each with its own collision bit (its
boxes' conaffinity; the robot's contype has them all), so no terrain collides with another.
"""

from __future__ import annotations

from typing import Sequence

import mujoco
import numpy as np

from terrainforge.bench.raster import BoxSpec
from terrainforge.robot import resolve_robot_path
from terrainforge.synth.check import collision_spec


def terrain_model(surfaces: Sequence[Sequence[BoxSpec]], robot: str | None = None) -> tuple[mujoco.MjModel, np.ndarray]:
    """The G1 (collision geoms only: `collision_spec`) plus the static boxes `terrain_<s>_<i>` of
    each surface `s`, which collides with the robot through its own bit (robot contype: every
    surface's bit; surface s conaffinity: bit s + 1), never with another surface. (model, the
    surface of every geom, -1 for the robot's.)"""
    if len(surfaces) > 30:
        raise ValueError("at most 30 surfaces per model (one collision bit each)")
    spec = collision_spec(str(resolve_robot_path(robot)))
    # Filters, margins and gaps are set on the spec, never on the compiled model: the compiler
    # derives per-body masks (body_contype / body_conaffinity) from the geoms, and MuJoCo 4.1's
    # broadphase tests those against each world geom, so edits after compiling would be stale.
    all_bits = sum(2 << s for s in range(len(surfaces)))
    for geom in spec.geoms:
        collides = geom.contype != 0 or geom.conaffinity != 0
        geom.contype, geom.conaffinity = (all_bits if collides else 0), 0
        geom.margin, geom.gap = 0.0, 0.0
    for s, boxes in enumerate(surfaces):
        for i, b in enumerate(boxes):
            spec.worldbody.add_geom(name=f"terrain_{s}_{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                    size=[max(float(v), 1e-4) for v in b.half_size],
                                    pos=[float(v) for v in b.center], quat=[float(v) for v in b.quat],
                                    contype=0, conaffinity=2 << s, margin=0.0, gap=0.0)
    model = spec.compile()
    surface = np.full(model.ngeom, -1)
    for s, boxes in enumerate(surfaces):
        surface[[model.geom(f"terrain_{s}_{i}").id for i in range(len(boxes))]] = s
    return model, surface


def surface_penetration_depths(qpos: np.ndarray, surfaces: Sequence[Sequence[BoxSpec]], robot: str | None = None,
                               stride: int = 1) -> np.ndarray:
    """(len(surfaces), frames): deepest robot penetration (m, >= 0) into each surface's boxes at
    every `stride`-th frame. One model and one kinematic pass for all the surfaces: each pair's
    contact is computed as it would be against that surface alone."""
    frames = np.arange(0, len(qpos), max(1, stride))
    out = np.zeros((len(surfaces), len(frames)))
    if not any(len(boxes) for boxes in surfaces):
        return out
    model, surface = terrain_model(surfaces, robot)
    data = mujoco.MjData(model)
    for k, t in enumerate(frames):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        if data.ncon:
            pairs = data.contact.geom[:data.ncon]
            np.maximum.at(out[:, k], np.maximum(surface[pairs[:, 0]], surface[pairs[:, 1]]),
                          -data.contact.dist[:data.ncon])
    if data.warning[mujoco.mjtWarning.mjWARN_CONTACTFULL].number:
        raise RuntimeError("MuJoCo's contact buffer overflowed: penetration depths would be incomplete")
    return out


def penetration_depths(qpos: np.ndarray, boxes: Sequence[BoxSpec], robot: str | None = None,
                       stride: int = 1) -> np.ndarray:
    """Deepest robot-terrain penetration (m, >= 0) at every `stride`-th frame."""
    return surface_penetration_depths(qpos, [boxes], robot, stride)[0]


def penetration_summary(depths: np.ndarray, threshold: float = 0.01) -> dict[str, float]:
    """Share of frames deeper than `threshold` and the deepest penetration (m)."""
    if len(depths) == 0:
        return {"pen_rate": 0.0, "pen_max": 0.0}
    return {"pen_rate": float(np.mean(depths > threshold)), "pen_max": float(depths.max())}
