"""The `box` family: step up onto a box, or both hands on a tall one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.synth.families.core import PALM_DESCENT, Family, Scene, _register
from terrainforge.synth.families.helpers import (
    Hands,
    _arms_down_posture,
    _hand_ik,
    _settle_palm,
    _solve,
    _u,
    _walk,
)
from terrainforge.synth.motions import (
    STANCE_HALF_WIDTH,
    StepUpBoxParams,
    SynthError,
    _jit,
    step_up_box,
)
from terrainforge.synth.plan import FOOT_HALF_LENGTH, Timeline
from terrainforge.synth.terrain import Box, Terrain


# ============================================================================ box
@dataclass(frozen=True)
class BoxParams:
    """A box / platform `height` 0.1-0.8 m. Up to `STEP_UP_MAX` (0.30 m) the robot steps up onto
    it and walks across its top (the G1 cannot step higher: its trailing shin and ankle give out
    above ~0.32 m). Taller boxes are touched with both hands: the robot walks up, leans / bends
    its knees as the height needs, puts both palms on the top and pushes down, stands up again."""

    height: float = 0.5
    depth: float = 0.6
    width: float = 0.7
    distance: float = 0.7     # start sole point to the near face
    steps_across: int = 1
    hand_in: float = 0.12     # palms behind the near face
    hand_spread: float = 0.19  # palms' half distance
    hold: float = 1.5

    @classmethod
    def sample(cls, rng) -> "BoxParams":
        return cls(height=_u(rng, 0.10, 0.80), depth=_u(rng, 0.55, 0.9), width=_u(rng, 0.5, 1.0),
                   distance=_u(rng, 0.55, 0.85), steps_across=int(rng.integers(0, 2)),
                   hand_in=_u(rng, 0.09, 0.16), hand_spread=_u(rng, 0.16, 0.22), hold=_u(rng, 1.0, 2.0))


STEP_UP_MAX = 0.30


def _box_scene(p: BoxParams, rng) -> Scene:
    if p.height <= STEP_UP_MAX:
        sp = StepUpBoxParams(height=p.height, depth=p.depth, width=p.width, distance=p.distance,
                             steps_across=p.steps_across)
        qpos, terrain = step_up_box(sp, rng)
        return Scene(qpos, list(terrain.boxes), ["platform"], [0], terrain.meta["contacts"], "box",
                     {"mode": "step_up"})
    box = Box.from_extent([p.distance, -p.width / 2, 0.0], [p.distance + p.depth, p.width / 2, p.height])
    qpos, contacts = _hands_on_top(Terrain((box,)), 0, p.distance, p.height, p.hand_in, p.hand_spread,
                                   p.hold, rng)
    return Scene(qpos, [box], ["platform"], [0], contacts, "box", {"mode": "hands"})


def _lean_for(height: float) -> tuple[float, float]:
    """(pelvis height above the soles, pelvis pitch) for palms on a top at `height`."""
    h = float(np.clip(height, 0.3, 1.2))
    z = float(np.interp(h, [0.3, 0.5, 0.7, 0.9, 1.2], [0.60, 0.66, 0.72, 0.74, 0.75]))
    pitch = float(np.interp(h, [0.3, 0.5, 0.7, 0.9, 1.2], [0.85, 0.6, 0.35, 0.15, 0.06]))
    return z, pitch


def _hands_on_top(terrain: Terrain, box: int, face_x: float, height: float, hand_in: float,
                  spread: float, hold: float, rng, toe_gap: float | None = None,
                  plan_terrain: Terrain | None = None) -> tuple[np.ndarray, list]:
    """Walk up to a face at `face_x`, both palms onto the top of box `box` at `height`, hold, stand."""
    z_pel, pitch = _lean_for(height)
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    left, right = np.array([0.0, w, 0.0]), np.array([0.0, -w, 0.0])
    tl = Timeline(plan_terrain or terrain, left, right)
    sw, sh = _jit(rng, 0.7), _jit(rng, 0.42)
    tl.hold(_jit(rng, 0.6))
    # knees go forward when the pelvis drops: keep them (and the toes) clear of the face
    gap = toe_gap if toe_gap is not None else float(np.interp(height, [0.3, 0.5, 0.8], [0.2, 0.12, 0.1]))
    x_feet = face_x - FOOT_HALF_LENGTH - gap
    if x_feet < 0.0:
        raise SynthError("box too close to the start")
    _walk(tl, x_feet, w, sh, sw)
    tl.shift("both", sh)
    mid = tl.keys[-1].xy.copy()
    t_lean = tl.t
    back = float(np.interp(height, [0.3, 0.8], [0.10, 0.02]))
    tl.pelvis_to([mid[0] - back, mid[1], z_pel], [0.0, pitch, 0.0], _jit(rng, 1.2))
    t_reach = 0.9
    tl.hold(1.8 + hold)
    tl.pelvis_to([mid[0], mid[1], tl.h], [0.0, tl.lean, 0.0], _jit(rng, 1.1))
    tl.hold(_jit(rng, 1.0))
    plan = tl.build()
    ik = _hand_ik()
    posture = _arms_down_posture()
    hands = Hands(plan, posture, ik)
    px = face_x + hand_in
    for k, y in ((0, spread), (1, -spread)):
        hands.press(k, [px, y, height], [face_x - 0.1, y, height + 0.1], t_lean + 0.3, t_reach, PALM_DESCENT, hold,
                    0.5, 1.0, support=box)
    targets = hands.build()
    # palm heights: hand geoms just touch the top (2 mm) at the pose of the held frame
    held = np.flatnonzero(hands.hold[0])
    for k in range(2):
        dz = _settle_palm(ik, targets[int(held[len(held) // 2])], terrain, k, box, posture)
        hands.events[k]["point"] = hands.events[k]["point"] + [0, 0, dz]
        hands.events[k]["pre"] = hands.events[k]["pre"] + [0, 0, dz]
    targets = hands.build()
    qpos = _solve(targets, plan.stance, ik, posture, palm_hold=hands.hold)
    return qpos, plan.contacts + hands.contacts



_register(Family("box", "box", BoxParams, _box_scene, BoxParams.__doc__))
