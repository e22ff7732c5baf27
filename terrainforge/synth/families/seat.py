"""The `seat` family: sitting on a seat, about half the seeds reclining on a backrest."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.synth.families.core import Family, Scene, _register
from terrainforge.synth.families.helpers import _land_segment, _torso_contact, _u
from terrainforge.synth.motions import (
    STANCE_HALF_WIDTH,
    SynthError,
    _arms_forward_posture,
    _jit,
    rise_and_stand,
    sit_down,
)
from terrainforge.synth.plan import Timeline
from terrainforge.synth.terrain import Box, Terrain


# ============================================================================ seat
@dataclass(frozen=True)
class SeatParams:
    """`sit_on_seat` on a randomized seat, top 0.35-0.46 m (the script's lowering path meets
    higher seats with the hips: see docs/synth.md), sit 1.5-3 s, stand up. Half the instances
    (`backrest`) have a backrest (its own `chair` box, flush behind the seat, 0.30-0.40 m above
    the seat top): seated, the robot reclines its pelvis and torso by `recline` (0.15-0.30 rad)
    until the back of the torso rests on it (landing profile: a sharp deceleration), leans
    back, holds, sits up again and stands."""

    height: float = 0.42
    depth: float = 0.45
    width: float = 0.45
    gap: float = 0.16
    seated: float = 2.0
    backrest: bool = False
    recline: float = 0.22
    backrest_height: float = 0.35
    reclined: float = 1.5

    @classmethod
    def sample(cls, rng) -> "SeatParams":
        base = dict(height=_u(rng, 0.35, 0.46), depth=_u(rng, 0.4, 0.55), width=_u(rng, 0.4, 0.6),
                    gap=_u(rng, 0.14, 0.2), seated=_u(rng, 1.5, 3.0))
        return cls(**base, backrest=bool(rng.random() < 0.5), recline=_u(rng, 0.15, 0.3),
                   backrest_height=_u(rng, 0.3, 0.4), reclined=_u(rng, 1.2, 2.5))


BACKREST_THICKNESS = 0.05


def _seat_backrest_scene(p: SeatParams, rng) -> Scene:
    from terrainforge.synth.motions import (
        SitOnSeatParams,
        _feet,
        _seated_height,
        solve_plan,
    )
    sp = SitOnSeatParams(height=p.height, depth=p.depth, width=p.width, gap=p.gap, seated=p.seated)
    front = -p.gap
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    left, right = _feet(0.0, half_width=w)
    posture = _arms_forward_posture()
    deep = Terrain((Box.from_extent([front - 1.0, -p.width / 2, 0.0], [front, p.width / 2, p.height],
                                    category="chair"),))
    # a little deeper than without a backrest, less on high seats (the legs' reach limit would
    # lower the pelvis into the seat)
    x_seat = front - sp.seat_x - float(np.interp(p.height, [0.35, 0.41, 0.45], [0.04, 0.02, 0.0]))
    z_seat = _seated_height(deep, [x_seat, 0.0], [0.0, 0.0, 0.0], [left, right], 0.0, posture, sp.sink,
                            p.height + 0.15)
    rec_rpy = [0.0, -p.recline, 0.0]
    x_rec = x_seat + 0.02
    z_rec = _seated_height(deep, [x_rec, 0.0], rec_rpy, [left, right], 0.0, posture, sp.sink, z_seat)
    tl = Timeline(deep, left, right)
    stand_xy = tl.keys[0].xy.copy()
    stand_z = tl.h
    via, half, t_sit = sit_down(tl, rng, x_seat, z_seat, sp.lean)
    tl.hold(_jit(rng, 0.6))
    t_lean = tl.t
    tl.pelvis_to([x_rec, 0.0, z_rec], rec_rpy, _jit(rng, 0.9))
    t_back = tl.t
    tl.hold(_jit(rng, p.reclined, 0.05))
    t_off = tl.t
    tl.pelvis_to([x_seat, 0.0, z_seat], [0.0, 0.0, 0.0], _jit(rng, 0.8))
    tl.hold(_jit(rng, 0.4))
    t_rise = rise_and_stand(tl, rng, via, sp.lean, stand_xy, stand_z, half, t_sit, 1.3)
    plan = tl.build()
    _land_segment(plan, t_lean, t_back)
    qpos = solve_plan(plan, posture=posture)
    fps = plan.fps
    # the backrest's front face: where the reclined torso (as solved) sinks 2 mm into it
    q_rec = qpos[int(round((t_back + t_off) / 2 * fps))]
    top = p.height
    x_b = front - 0.45
    for _ in range(6):
        probe = Box.from_extent([x_b - BACKREST_THICKNESS, -p.width / 2, top],
                                [x_b, p.width / 2, top + p.backrest_height], category="chair")
        d, _ = _torso_contact(q_rec, Terrain((probe,)), 0)
        x_b += d + 0.002
        if abs(d + 0.002) < 2e-4:
            break
    if front - x_b < 0.22:
        raise SynthError(f"seat too shallow for the reclined torso ({front - x_b:.2f} m)")
    seat = Box.from_extent([x_b, -p.width / 2, 0.0], [front, p.width / 2, top], category="chair")
    back = Box.from_extent([x_b - BACKREST_THICKNESS, -p.width / 2, 0.0],
                           [x_b, p.width / 2, top + p.backrest_height], category="chair")
    d, local = _torso_contact(q_rec, Terrain((seat, back)), 1)
    contacts = plan.contacts + [{"link": "torso", "support": 1, "body": "torso_link", "offset": [float(v) for v in local],
                                 "first_frame": int(round(t_back * fps)), "last_frame": int(round(t_off * fps))}]
    return Scene(qpos, [seat, back], ["seat", "backrest"], [0, 1], contacts, "chair",
                 {"seated_frames": [int(round(t_sit * fps)), int(round(t_rise * fps))], "backrest": True,
                  "reclined_frames": [int(round(t_back * fps)), int(round(t_off * fps))]})


def _seat_scene(p: SeatParams, rng) -> Scene:
    if p.backrest:
        return _seat_backrest_scene(p, rng)
    from terrainforge.synth.motions import SitOnSeatParams, sit_on_seat
    sp = SitOnSeatParams(height=p.height, depth=p.depth, width=p.width, gap=p.gap, seated=p.seated)
    qpos, terrain = sit_on_seat(sp, rng)
    return Scene(qpos, list(terrain.boxes), ["seat"], [0], terrain.meta["contacts"], "chair",
                 {"seated_frames": terrain.meta["seated_frames"], "backrest": False})


_register(Family("seat", "chair", SeatParams, _seat_scene, SeatParams.__doc__))
