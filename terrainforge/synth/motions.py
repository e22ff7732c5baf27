"""Scripted G1 motion families on known terrain.

Each family is a function `(params, rng) -> (qpos (T, 36) at 50 fps, Terrain)`; `params` is
the family's frozen dataclass (defaults give the project's example clip; `Params.sample(rng)`
draws a randomized variant for benchmarks) and `rng` a `numpy.random.Generator` that adds
small jitter to timing and foot placement. The robot starts at the origin heading +x, standing
on the floor (z = 0); terrain lies ahead (or behind, for the seat). `transform_clip` rotates and
shifts a clip and its terrain together. `Terrain.meta` carries the family, its parameters and
the ground-truth contact spans (frames) of the feet and, when seated, the pelvis.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from terrainforge.synth.ik import G1IK, IKTarget, quat_from_rpy
from terrainforge.synth.plan import FOOT_HALF_LENGTH, FPS, Plan, Timeline
from terrainforge.synth.terrain import Box, Terrain, _quat_mul, quat_to_mat, yaw_quat

STANCE_HALF_WIDTH = 0.11
EDGE_GAP = 0.03      # toe / heel to box edge when standing next to or at an edge


class SynthError(RuntimeError):
    """A scripted motion that the IK could not realise (targets out of reach)."""


def _rng(rng) -> np.random.Generator:
    return rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)


def _jit(rng: np.random.Generator, value: float, rel: float = 0.08) -> float:
    return float(value * (1.0 + rel * rng.uniform(-1, 1)))


_IK: G1IK | None = None


def _ik() -> G1IK:
    global _IK
    if _IK is None:
        _IK = G1IK()
    return _IK


def solve_plan(plan: Plan, stance_tol: float = 2e-3, swing_tol: float = 0.06,
               posture: np.ndarray | None = None) -> np.ndarray:
    """Run the IK over a plan. Planted feet must be met within `stance_tol` (m / rad); a swinging
    foot may deviate by `swing_tol` and the pelvis gives way where the targets conflict.
    Raises `SynthError` otherwise."""
    ik = _ik()
    q0 = ik.nominal.copy()
    q0[:3] = plan.pelvis_pos[0]
    q0[3:7] = quat_from_rpy(*plan.pelvis_rpy[0])
    qpos, _, _ = ik.solve_trajectory(plan.targets(), q0, posture)
    ferr = ik.last_foot_err
    stance_err = np.where(plan.stance, ferr, 0.0).max(axis=0)
    swing_err = np.where(~plan.stance, ferr, 0.0).max(axis=0)
    for name, err, tol in (("planted foot", stance_err, stance_tol), ("swinging foot", swing_err, swing_tol)):
        bad = np.flatnonzero(err > tol)
        if len(bad):
            raise SynthError(f"IK missed a {name} target by up to {err.max() * 1000:.1f} mm / mrad "
                             f"at {len(bad)} frames (first {bad[0]}, t = {bad[0] / plan.fps:.2f} s)")
    return qpos


def _terrain_with_meta(boxes, family: str, params, timeline: Timeline, plan: Plan) -> Terrain:
    meta = {"family": family, "params": asdict(params), "fps": plan.fps,
            "num_frames": plan.num_frames, "contacts": plan.contacts}
    return Terrain(tuple(boxes), 0.0, meta)


def _feet(x: float, y0: float = 0.0, half_width: float = STANCE_HALF_WIDTH, z: float = 0.0):
    return np.array([x, y0 + half_width, z]), np.array([x, y0 - half_width, z])


# ---------------------------------------------------------------------------- step_up_box
@dataclass(frozen=True)
class StepUpBoxParams:
    height: float = 0.2      # box top above the floor
    depth: float = 0.6       # along the walking direction
    width: float = 0.9
    distance: float = 0.75   # start sole point to the box's near face
    exit: str = "back"       # "back": step back down; "far": step down the far side (<= 0.15 m)

    @classmethod
    def sample(cls, rng) -> "StepUpBoxParams":
        rng = _rng(rng)
        return cls(height=float(rng.uniform(0.15, 0.25)), depth=float(rng.uniform(0.5, 0.9)),
                   width=float(rng.uniform(0.6, 1.2)), distance=float(rng.uniform(0.55, 0.95)),
                   exit=str(rng.choice(["far", "back"])))


def step_up_box(params: StepUpBoxParams | None = None, rng=None) -> tuple[np.ndarray, Terrain]:
    p = params or StepUpBoxParams()
    rng = _rng(rng)
    near, far = p.distance, p.distance + p.depth
    box = Box.from_extent([near, -p.width / 2, 0.0], [far, p.width / 2, p.height], category="box")
    terrain = Terrain((box,))
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    left, right = _feet(0.0, half_width=w)
    tl = Timeline(terrain, left, right)
    sw, sh = _jit(rng, 0.7), _jit(rng, 0.45)
    tl.hold(_jit(rng, 0.8))
    x_floor = near - FOOT_HALF_LENGTH - EDGE_GAP - 0.02        # last floor stance, toes near the face
    x_on = near + FOOT_HALF_LENGTH + EDGE_GAP + 0.03           # first stance on top
    tl.step("left", [x_floor / 2, w, 0.0], shift_duration=sh, swing_duration=sw)
    tl.step("right", [x_floor, -w, 0.0], shift_duration=sh, swing_duration=sw)
    tl.step("left", [x_on, w, p.height], shift_duration=sh, swing_duration=sw * 1.1)
    tl.step("right", [x_on, -w, p.height], shift_duration=sh * 1.2, swing_duration=sw * 1.1)
    tl.shift("both", sh).hold(_jit(rng, 1.0))
    if p.exit == "far":
        x_edge = far - FOOT_HALF_LENGTH - EDGE_GAP             # stance at the far edge
        x_down = far + FOOT_HALF_LENGTH + EDGE_GAP
        if x_edge - x_on > 0.08:
            tl.step("left", [x_edge, w, p.height], shift_duration=sh, swing_duration=sw)
            tl.step("right", [x_edge, -w, p.height], shift_duration=sh, swing_duration=sw)
        # step down: the pelvis stays back over the box foot while the leading foot reaches down,
        # and moves over the floor foot only while the trailing foot leaves the box
        tl.step("left", [x_down, w, 0.0], shift_duration=sh, swing_duration=sw * 1.2,
                fwd=0.0, carry=None, back=0.07)
        tl.step("right", [x_down, -w, 0.0], shift_duration=sh * 1.5, swing_duration=sw * 1.1,
                frac=0.55, fwd=0.3, back=-0.03, carry=0.8)
    else:
        tl.step("left", [x_floor, w, 0.0], shift_duration=sh, swing_duration=sw * 1.2,
                fwd=0.0, carry=None, back=-0.04)
        tl.step("right", [x_floor, -w, 0.0], shift_duration=sh * 1.5, swing_duration=sw * 1.1,
                frac=0.55, fwd=0.0, back=-0.04, carry=0.8)
    tl.shift("both", sh).hold(_jit(rng, 1.0))
    plan = tl.build()
    return solve_plan(plan), _terrain_with_meta([box], "step_up_box", p, tl, plan)


# ---------------------------------------------------------------------------- transforms
def transform_clip(qpos: np.ndarray, terrain: Terrain, yaw: float = 0.0, offset=(0.0, 0.0, 0.0)):
    """Rotate a clip and its terrain by `yaw` about world z, then shift by `offset`."""
    q = np.array(qpos, dtype=float, copy=True)
    rot = quat_to_mat(yaw_quat(yaw))
    qy = yaw_quat(yaw)
    q[:, :3] = q[:, :3] @ rot.T + np.asarray(offset, float)
    q[:, 3:7] = np.array([_quat_mul(qy, r) for r in q[:, 3:7]])
    return q, terrain.transformed(yaw, offset)


FAMILIES: dict[str, tuple[Callable, type]] = {
    "step_up_box": (step_up_box, StepUpBoxParams),
}
