"""The `kneel_platform` family: kneeling onto a low platform from the toes."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.synth.families.core import Family, Scene, _register
from terrainforge.synth.families.helpers import (
    TOE_PIVOT,
    _geom_contact,
    _geom_distance,
    _pivot_delta,
    _solve,
    _u,
)
from terrainforge.synth.ik import IKTarget, quat_from_rpy
from terrainforge.synth.motions import (
    STANCE_HALF_WIDTH,
    SynthError,
    _arms_forward_posture,
    _ik,
    _jit,
)
from terrainforge.synth.plan import (
    FOOT_HALF_LENGTH,
    Plan,
    Timeline,
    landing_profile,
    min_jerk,
)
from terrainforge.synth.terrain import Box, Terrain


def _toe_pivot(plan: Plan, k: int, t0: float, t1: float, t2: float, t3: float, pitch: float) -> dict:
    """Foot `k`, planted over the whole clip, lifts its heel (pivoting about its toe, which stays
    still) to `pitch` between `t0` and `t1` (min-jerk), holds it, and lowers the heel back onto
    its support between `t2` and `t3` with the landing profile (a sharp deceleration as the heel
    arrives). Splits the foot's flat contact: flat until t0, the toe span (t0, t2], flat from t3."""
    fps = plan.fps
    a, b, c, d = (int(round(t * fps)) for t in (t0, t1, t2, t3))
    if not plan.stance[k, a:d + 1].all():
        raise SynthError("toe pivot outside a stance")
    yaw = plan.foot_yaw[k, a]
    th = np.zeros(plan.num_frames)
    th[a:b + 1] = pitch * min_jerk(np.linspace(0, 1, b - a + 1))
    th[b + 1:c + 1] = pitch
    th[c:d + 1] = pitch * (1 - landing_profile(np.linspace(0, 1, d - c + 1)))
    sel = np.arange(a, d + 1)
    plan.foot_pos[k, sel] += _pivot_delta(th[sel], yaw)
    plan.foot_pitch[k, sel] = th[sel]
    side = ("left_foot", "right_foot")[k]
    for i, ct in enumerate(plan.contacts):
        if ct["link"] == side and ct["first_frame"] <= a and d <= ct["last_frame"]:
            after = dict(ct, first_frame=d)
            ct["last_frame"] = a
            plan.contacts.insert(i + 1, after)
            break
    else:
        raise SynthError("no flat contact around the toe pivot")
    return {"link": side, "support": ct["support"], "first_frame": a + 1, "last_frame": c, "pivot": True,
            "offset": [float(v) for v in TOE_PIVOT]}



SHIN_GEOMS = ("left_shin_collision", "right_shin_collision")
KNEEL_DECEL = 8.0    # pelvis deceleration (m/s^2) at the end of the knees' descent


@dataclass(frozen=True)
class KneelPlatformParams:
    """A low platform (`box`, top `height` 0.10-0.20 m) just in front of the toes (its near face
    `edge_gap` 1.5-3 cm ahead of them). The robot rises onto its toes (heels up, each foot
    pivoting about its toe by `toe_pitch` 0.6-0.75 rad, toes staying on the floor), moves its
    pelvis forward and down so the knees go forward, and lowers the knees (shin capsules) onto
    the top with the landing profile (sharp deceleration); kneels `kneel` 1-2 s upright
    (`lean` 0.05-0.15 rad), gets up, lowers its heels (landing profile) and stands."""

    height: float = 0.15
    depth: float = 0.5
    width: float = 0.7
    edge_gap: float = 0.02
    toe_pitch: float = 0.68
    forward: float = 0.14      # kneeling pelvis ahead of the toe pivots
    lean: float = 0.1
    kneel: float = 1.5

    @classmethod
    def sample(cls, rng) -> "KneelPlatformParams":
        return cls(height=_u(rng, 0.10, 0.20), depth=_u(rng, 0.4, 0.6), width=_u(rng, 0.5, 0.9),
                   edge_gap=_u(rng, 0.015, 0.03), toe_pitch=_u(rng, 0.6, 0.75), forward=_u(rng, 0.08, 0.16),
                   lean=_u(rng, 0.05, 0.15), kneel=_u(rng, 1.0, 2.0))


def _kneel_platform_scene(p: KneelPlatformParams, rng) -> Scene:
    from terrainforge.synth.motions import _feet
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    left, right = _feet(0.0, half_width=w)
    toe_x = float((TOE_PIVOT - np.array([0.04, 0.0, -0.035]))[0])       # toe pivot ahead of the sole point
    x_e = FOOT_HALF_LENGTH + 0.01 + p.edge_gap                            # near face: toe front + gap
    box = Box.from_extent([x_e, -p.width / 2, 0.0], [x_e + p.depth, p.width / 2, p.height])
    terrain = Terrain((box,))
    posture = _arms_forward_posture()
    ik = _ik()
    d = _pivot_delta([p.toe_pitch], 0.0)[0]
    feet = np.array([left, right]) + d
    x_k = toe_x + p.forward
    rpy_k = [0.0, p.lean, 0.0]
    def shin_gap(z):
        t = IKTarget(np.array([x_k, 0.0, z]), quat_from_rpy(*rpy_k), feet, np.zeros(2),
                     foot_pitch=np.full(2, p.toe_pitch), foot_weight=np.full(2, 100.0))
        q, _ = ik.solve(t, None, posture)
        return _geom_distance(q, terrain, SHIN_GEOMS, 0) + 0.002
    def foot_err(z):
        t = IKTarget(np.array([x_k, 0.0, z]), quat_from_rpy(*rpy_k), feet, np.zeros(2),
                     foot_pitch=np.full(2, p.toe_pitch), foot_weight=np.full(2, 100.0))
        q, _ = ik.solve(t, None, posture)
        return float(np.abs(ik.sole_points(q) - feet).max())
    lo, hi = p.height + 0.4, 0.95            # highest pelvis the legs reach over the toe-pivoting feet
    for _ in range(14):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if foot_err(mid) < 5e-4 else (lo, mid)
    top_z = lo - 0.015
    lo, hi = p.height + 0.4, top_z    # kneeling pelvis height: the shins sink 2 mm into the top
    if shin_gap(hi) < 0 or shin_gap(lo) > 0:
        raise SynthError("no kneeling height puts the shins on the top")
    for _ in range(20):
        z_k = (lo + hi) / 2
        if shin_gap(z_k) > 0:
            hi = z_k
        else:
            lo = z_k
        if hi - lo < 2e-4:
            break
    z_k = (lo + hi) / 2
    tl = Timeline(Terrain(()), left, right)
    stand_xy, stand_z = tl.keys[0].xy.copy(), tl.h
    drop = min(_jit(rng, 0.12), top_z - z_k)      # the knees come down from this much higher
    if drop < 0.03:
        raise SynthError(f"knees cannot come down onto the top from above ({drop * 1000:.0f} mm)")
    t_land = float(np.sqrt(30.0 * drop / KNEEL_DECEL))   # landing profile's final deceleration
    tl.hold(_jit(rng, 1.0))
    t_rise = tl.t
    tl.pelvis_to([(stand_xy[0] + x_k) / 2, 0.0, (stand_z + z_k + drop) / 2], [0.0, 0.25, 0.0], _jit(rng, 0.8))
    tl.pelvis_to([x_k, 0.0, z_k + drop], rpy_k, _jit(rng, 0.8))
    t_toes = tl.t
    tl.pelvis_to([x_k, 0.0, z_k], rpy_k, _jit(rng, t_land, 0.05), land=True)
    t_knee = tl.t
    tl.hold(_jit(rng, p.kneel, 0.05))
    t_up = tl.t
    tl.pelvis_to([x_k, 0.0, z_k + drop], rpy_k, _jit(rng, 0.7))
    tl.pelvis_to([(stand_xy[0] + x_k) / 2, 0.0, (stand_z + z_k + drop) / 2], [0.0, 0.25, 0.0], _jit(rng, 0.8))
    t_heel = tl.t
    tl.pelvis_to([stand_xy[0], 0.0, stand_z], [0.0, tl.lean, 0.0], _jit(rng, 0.8))
    t_flat = tl.t
    tl.hold(_jit(rng, 1.0))
    # the planner's reach limit assumes flat feet; the toe-pivoting feet's ankles are higher, and
    # the kneeling heights were solved with them (below the highest reachable pelvis)
    tl._reach_limited = lambda xy, z, *args, **kw: z
    plan = tl.build()
    pivots = [_toe_pivot(plan, k, t_rise, t_toes, t_heel, t_flat, p.toe_pitch) for k in range(2)]
    qpos = _solve(plan.targets(), plan.stance, posture=posture)
    fps = plan.fps
    a, b = int(round(t_knee * fps)), int(round(t_up * fps))
    q_k = qpos[(a + b) // 2]
    contacts = plan.contacts + pivots
    for side in ("left", "right"):
        _, local = _geom_contact(q_k, terrain, f"{side}_shin_collision", f"{side}_knee_link", 0)
        contacts.append({"link": f"{side}_shin", "support": 0, "body": f"{side}_knee_link",
                         "offset": [float(v) for v in local], "first_frame": a, "last_frame": b})
    return Scene(qpos, [box], ["platform"], [0], contacts, "box",
                 {"kneel_frames": [a, b]})


_register(Family("kneel_platform", "box", KneelPlatformParams, _kneel_platform_scene, KneelPlatformParams.__doc__))
