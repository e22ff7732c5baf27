"""The `lie_platform` family: sitting on a bench, then lying back on it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.motion import G1_JOINT_NAMES
from terrainforge.synth.families.core import Family, Scene, _register
from terrainforge.synth.families.helpers import (
    _geom_contact,
    _geom_distance,
    _land_segment,
    _solve,
    _torso_contact,
    _u,
)
from terrainforge.synth.ik import IKTarget, quat_from_rpy
from terrainforge.synth.motions import (
    SEAT_GEOMS,
    STANCE_HALF_WIDTH,
    SynthError,
    _arms_forward_posture,
    _ik,
    _jit,
    rise_and_stand,
    sit_down,
)
from terrainforge.synth.plan import Timeline
from terrainforge.synth.terrain import Box, Terrain


@dataclass(frozen=True)
class LiePlatformParams:
    """A bench / platform (`chair`, top `height` 0.35-0.46 m, `length` 1.2-1.6 m long behind the
    robot, 0.35-0.5 wide). The robot sits down on its front end (as `seat`), then reclines
    pelvis and torso backwards (landing profile in position and pitch: a sharp deceleration as
    the back arrives) until the hips / thighs and the back of the torso rest on the top (2 mm
    in), feet flat on the floor, knees over the front edge, arms raised off the top; lies
    `lie` 1-2 s, sits up and stands. Contact spans: hips and thighs (seated, as `seat`), then
    `pelvis` (the lowest of the seat geoms, with its body point) and `torso` while lying."""

    height: float = 0.42
    length: float = 1.4
    width: float = 0.42
    gap: float = 0.16
    seated: float = 0.6
    lie: float = 1.5

    @classmethod
    def sample(cls, rng) -> "LiePlatformParams":
        return cls(height=_u(rng, 0.35, 0.46), length=_u(rng, 1.2, 1.6), width=_u(rng, 0.35, 0.5),
                   gap=_u(rng, 0.14, 0.2), seated=_u(rng, 0.5, 0.8), lie=_u(rng, 1.0, 2.0))


LIE_LIFT = 0.03   # pelvis lift (m) half-way through reclining and sitting up


def _lying_posture() -> np.ndarray:
    """Arms raised forward and bent (lying: hands above the chest, elbows off the top)."""
    q = _arms_forward_posture()
    for side, sign in (("left", 1.0), ("right", -1.0)):
        q[7 + G1_JOINT_NAMES.index(f"{side}_shoulder_pitch_joint")] = -1.1
        q[7 + G1_JOINT_NAMES.index(f"{side}_shoulder_roll_joint")] = 0.2 * sign
        q[7 + G1_JOINT_NAMES.index(f"{side}_elbow_joint")] = 1.2
    return q


def _lie_platform_scene(p: LiePlatformParams, rng) -> Scene:
    from terrainforge.synth.motions import SitOnSeatParams, _feet, _seated_height
    sp = SitOnSeatParams(height=p.height, width=p.width, gap=p.gap)
    front = -p.gap
    bench = Box.from_extent([front - p.length, -p.width / 2, 0.0], [front, p.width / 2, p.height], category="chair")
    terrain = Terrain((bench,))
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    left, right = _feet(0.0, half_width=w)
    posture = _lying_posture()
    ik = _ik()
    x_seat = front - sp.seat_x - 0.02
    z_seat = _seated_height(terrain, [x_seat, 0.0], [0.0, 0.0, 0.0], [left, right], 0.0, posture, sp.sink,
                            p.height + 0.15)
    x_lie = x_seat - 0.03

    def lying(pitch):
        z = _seated_height(terrain, [x_lie, 0.0], [0.0, pitch, 0.0], [left, right], 0.0, posture, sp.sink,
                           p.height + 0.08)
        t = IKTarget(np.array([x_lie, 0.0, z]), quat_from_rpy(0.0, pitch, 0.0), np.array([left, right]), np.zeros(2))
        q, _ = ik.solve(t, None, posture)
        return z, q, _torso_contact(q, terrain, 0)[0] + 0.002
    lo, hi = -1.55, -0.8          # recline pitch at which the back, too, sinks 2 mm
    if lying(lo)[2] > 0 or lying(hi)[2] < 0:
        raise SynthError("no recline puts the back on the top")
    for _ in range(14):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if lying(mid)[2] < 0 else (lo, mid)
        if hi - lo < 2e-3:
            break
    pitch = (lo + hi) / 2
    z_lie, q_lie, _ = lying(pitch)
    if float(np.abs(ik.sole_points(q_lie) - np.array([left, right])).max()) > 1e-3:
        raise SynthError("the feet do not reach the floor lying")
    tl = Timeline(terrain, left, right)
    stand_xy, stand_z = tl.keys[0].xy.copy(), tl.h
    via, half, t_sit = sit_down(tl, rng, x_seat, z_seat, sp.lean)
    tl.hold(_jit(rng, p.seated))
    t_lean = tl.t
    tl.pelvis_to([x_lie, 0.0, z_lie], [0.0, pitch, 0.0], _jit(rng, 1.3))
    t_back = tl.t
    tl.hold(_jit(rng, p.lie, 0.05))
    t_off = tl.t
    tl.pelvis_to([x_seat, 0.0, z_seat], [0.0, 0.0, 0.0], t_back - t_lean)
    tl.hold(_jit(rng, 0.4))
    t_rise = rise_and_stand(tl, rng, via, sp.lean, stand_xy, stand_z, half, t_sit, 1.2)
    plan = tl.build()
    _land_segment(plan, t_lean, t_back)
    for t0, t1 in ((t_lean, t_back), (t_off, t_off + (t_back - t_lean))):
        # the hips roll over the top while the pelvis pitches: lift them a little on the way
        i0, i1 = int(round(t0 * plan.fps)), int(round(t1 * plan.fps))
        u = np.linspace(0.0, 1.0, i1 - i0 + 1)
        plan.pelvis_pos[i0:i1 + 1, 2] += LIE_LIFT * 16 * (u * (1 - u)) ** 2
    qpos = _solve(plan.targets(), plan.stance, posture=posture)
    fps = plan.fps
    a, b = int(round(t_back * fps)), int(round(t_off * fps))
    q_rec = qpos[(a + b) // 2]
    contacts = list(plan.contacts)
    low = min(SEAT_GEOMS, key=lambda g: _geom_distance(q_rec, terrain, (g,), 0))
    body = {"pelvis_collision": "pelvis", "left_hip_collision": "left_hip_roll_link",
            "right_hip_collision": "right_hip_roll_link", "left_thigh_collision": "left_hip_yaw_link",
            "right_thigh_collision": "right_hip_yaw_link"}[low]
    for link, geom, bname in (("pelvis", low, body), ("torso", "torso_collision", "torso_link")):
        _, local = _geom_contact(q_rec, terrain, geom, bname, 0)
        contacts.append({"link": link, "support": 0, "body": bname, "offset": [float(v) for v in local],
                         "first_frame": a, "last_frame": b})
    return Scene(qpos, [bench], ["bench"], [0], contacts, "chair",
                 {"seated_frames": [int(round(t_sit * fps)), int(round(t_rise * fps))],
                  "lying_frames": [a, b], "recline_pitch": float(pitch), "pelvis_geom": low})


_register(Family("lie_platform", "chair", LiePlatformParams, _lie_platform_scene, LiePlatformParams.__doc__))
