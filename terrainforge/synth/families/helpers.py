"""Scripting helpers that several families share: the IK wrapper, hands on tops, walking and
tread walks, tables, re-timed pelvis segments, geometry contacts and toe pivots."""

from __future__ import annotations

from typing import Callable

import numpy as np

from terrainforge.motion import G1_JOINT_NAMES
from terrainforge.synth import check
from terrainforge.synth.families.core import PALM_DESCENT
from terrainforge.synth.ik import G1IK, IKTarget, IKWeights
from terrainforge.synth.motions import STANCE_HALF_WIDTH, SynthError, _ik, _jit
from terrainforge.synth.plan import (
    FOOT_HALF_LENGTH,
    FPS,
    Plan,
    Timeline,
    landing_profile,
    min_jerk,
)
from terrainforge.synth.terrain import Box, Terrain


# ============================================================================ shared helpers
def _u(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


_HAND_IK: G1IK | None = None


def _hand_ik() -> G1IK:
    """IK whose palm targets are (nearly) hard: the posture term must not pull a hand off a top."""
    global _HAND_IK
    if _HAND_IK is None:
        _HAND_IK = G1IK(weights=IKWeights(palm_pos=300.0))
    return _HAND_IK


def _solve(targets: list[IKTarget], stance: np.ndarray, ik: G1IK | None = None, posture=None,
           stance_tol: float = 2e-3, swing_tol: float = 0.06, palm_tol: float = 2e-3,
           palm_hold: np.ndarray | None = None) -> np.ndarray:
    """IK over per-frame targets (like `motions.solve_plan`), also checking held palms."""
    ik = ik or _ik()
    q0 = ik.nominal.copy()
    q0[:3] = targets[0].pelvis_pos
    q0[3:7] = targets[0].pelvis_quat
    qpos, _, _ = ik.solve_trajectory(targets, q0, posture)
    ferr = ik.last_foot_err
    for name, err, tol in (("planted foot", np.where(stance, ferr, 0.0).max(axis=0), stance_tol),
                           ("swinging foot", np.where(~stance, ferr, 0.0).max(axis=0), swing_tol)):
        bad = np.flatnonzero(err > tol)
        if len(bad):
            raise SynthError(f"IK missed a {name} target by up to {err.max() * 1000:.1f} mm / mrad "
                             f"at {len(bad)} frames (first t = {bad[0] / FPS:.2f} s)")
    if palm_hold is not None:
        pal = _palms(ik, qpos)
        for i, t in enumerate(targets):
            for k in range(2):
                if palm_hold[k, i] and np.linalg.norm(pal[k, i] - t.palm_pos[k]) > palm_tol:
                    raise SynthError(f"IK missed a held palm by {np.linalg.norm(pal[k, i] - t.palm_pos[k]) * 1000:.1f} mm "
                                     f"(t = {i / FPS:.2f} s)")
    return qpos


def _palms(ik: G1IK, qpos: np.ndarray) -> np.ndarray:
    out = np.zeros((2, len(qpos), 3))
    for i, q in enumerate(qpos):
        d = ik.forward(q)
        out[:, i] = [d.site_xpos[s] for s in ik.palm_ids]
    return out


def _foot_contacts(plan: Plan, boxes_of: Callable) -> list[dict]:
    out = []
    for c in plan.contacts:
        c = dict(c)
        out.append(c)
    return out


def _posture_with(base: np.ndarray, **joints) -> np.ndarray:
    q = base.copy()
    for name, value in joints.items():
        q[7 + G1_JOINT_NAMES.index(name)] = value
    return q


def _geom_distance(qpos_row: np.ndarray, terrain: Terrain, geoms, box: int) -> float:
    """Smallest signed distance of the named robot geoms to box `box` at one configuration."""
    import mujoco
    model = check.cached_scene_model(terrain)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos_row
    mujoco.mj_kinematics(model, data)
    sid = model.geom(f"box{box}").id
    fromto = np.zeros(6)
    return min(mujoco.mj_geomDistance(model, data, model.geom(g).id, sid, 0.5, fromto) for g in geoms)


HAND_GEOMS = {0: ("left_hand_collision", "left_wrist_collision"),
              1: ("right_hand_collision", "right_wrist_collision")}


class Hands:
    """Palm targets layered on a `Plan`. Each hand follows the pelvis in its natural pose until it
    reaches for a contact point: via `pre` (a point clear of the support) to `lift` above the
    point, then it descends with the landing profile (late speed peak, sharp deceleration, rest),
    holds, lifts off and returns the same way to its natural pose."""

    def __init__(self, plan: Plan, posture: np.ndarray, ik: G1IK):
        self.plan, self.posture, self.ik = plan, posture, ik
        q, _ = ik.solve(plan.targets()[0], None, posture)
        d = ik.forward(q)
        R0 = _rpy(plan.pelvis_rpy[0])
        self.offset = [R0.T @ (d.site_xpos[s] - plan.pelvis_pos[0]) for s in ik.palm_ids]
        self.events: list[dict] = []

    def natural(self, k: int) -> np.ndarray:
        R = np.array([_rpy(r) for r in self.plan.pelvis_rpy])
        return self.plan.pelvis_pos + np.einsum("tij,j->ti", R, self.offset[k])

    def press(self, k: int, point, pre, start: float, t_reach: float, t_down: float, t_hold: float,
              t_up: float, t_back: float, lift: float = 0.06, support: int = 0) -> None:
        self.events.append(dict(k=k, point=np.asarray(point, float), pre=np.asarray(pre, float), start=start,
                                durations=(t_reach, t_down, t_hold, t_up, t_back), lift=lift, support=support))

    def build(self) -> list[IKTarget]:
        fps = self.plan.fps
        T = self.plan.num_frames
        tt = np.arange(T) / fps
        nat = [self.natural(k) for k in range(2)]
        palm = np.array(nat)
        self.hold = np.zeros((2, T), bool)
        self.contacts = []
        for ev in self.events:
            k, p, pre, lift = ev["k"], ev["point"], ev["pre"], ev["lift"]
            tr, td, th, tu, tb = ev["durations"]
            over = p + [0, 0, lift]
            edges = np.cumsum([ev["start"], tr / 2, tr / 2, td, th, tu, tb / 2, tb / 2])
            for i in np.flatnonzero((tt >= edges[0]) & (tt <= edges[-1] + 1e-9)):
                t = tt[i]
                j = min(int(np.searchsorted(edges, t, side="right")) - 1, 6)
                u = (t - edges[j]) / max(edges[j + 1] - edges[j], 1e-9)
                s = float(min_jerk(u))
                if j == 0:
                    palm[k, i] = nat[k][i] + (pre - nat[k][i]) * s
                elif j == 1:
                    palm[k, i] = pre + (over - pre) * s
                elif j == 2:
                    palm[k, i] = over + (p - over) * float(landing_profile(u))
                elif j == 3:
                    palm[k, i] = p
                elif j == 4:
                    palm[k, i] = p + (over - p) * s
                elif j == 5:
                    palm[k, i] = over + (pre - over) * s
                else:
                    palm[k, i] = pre + (nat[k][i] - pre) * s
            held = (tt >= edges[3] - 1e-9) & (tt <= edges[4] + 1e-9)
            self.hold[k] |= held
            fr = np.flatnonzero(held)
            self.contacts.append({"link": ("left_hand", "right_hand")[k], "support": ev["support"],
                                  "first_frame": int(fr[0]), "last_frame": int(fr[-1])})
        self.palm = palm
        targets = self.plan.targets()
        for i, t in enumerate(targets):
            t.palm_pos = palm[:, i].copy()
        return targets


def _arms_down_posture() -> np.ndarray:
    q = _ik().nominal.copy()
    for side, sign in (("left", 1.0), ("right", -1.0)):
        q[7 + G1_JOINT_NAMES.index(f"{side}_shoulder_pitch_joint")] = 0.1
        q[7 + G1_JOINT_NAMES.index(f"{side}_shoulder_roll_joint")] = 0.1 * sign
        q[7 + G1_JOINT_NAMES.index(f"{side}_elbow_joint")] = 1.3
    return q


def _rpy(rpy) -> np.ndarray:
    from terrainforge.synth.plan import _rpy_mat
    return _rpy_mat(*rpy)


def _settle_palm(ik: G1IK, target: IKTarget, terrain: Terrain, k: int, box: int, posture,
                 sink: float = 0.002) -> float:
    """Height correction (m) for palm `k`'s target so that its hand / wrist geoms sink `sink`
    into box `box` at this frame's pose."""
    dz = 0.0
    base = target.palm_pos.copy()
    for _ in range(4):
        target.palm_pos = base.copy()
        target.palm_pos[k, 2] += dz
        q, _ = ik.solve(target, None, posture)
        gap = _geom_distance(q, terrain, HAND_GEOMS[k], box) + sink
        dz -= gap
        if abs(gap) < 2e-4:
            break
    target.palm_pos = base
    return dz


def _walk(tl: Timeline, x: float, w: float, sh: float, sw: float, z: float = 0.0, lead: str = "left",
          max_step: float = 0.3) -> None:
    """Walk straight along +x until both soles stand at `x` (height `z`), at most `max_step`
    ahead of the other foot per step, leading with `lead`."""
    y = {"left": w, "right": -w}
    order = [lead, "right" if lead == "left" else "left"]
    i = 0
    while True:
        side = order[i % 2]
        k = Timeline.side_index(side)
        other = tl.foot[1 - k][0]
        if abs(tl.foot[0][0] - x) < 1e-6 and abs(tl.foot[1][0] - x) < 1e-6:
            return
        nx = min(x, other + max_step) if x > other else x
        if abs(nx - tl.foot[k][0]) > 1e-6:
            tl.step(side, [nx, y[side], z], shift_duration=sh, swing_duration=sw)
        i += 1
        if i > 20:
            raise SynthError("walk did not converge")

# ============================================================================ stairs and adjacent heights
def _tread_walk(tops: list[tuple[float, float, float]], rng, foot_back: float = 0.02, sw: float = 0.55,
                sh: float = 0.32, lead_gap: float = 0.12, trail_gap: float = 0.22,
                plan_terrain: Terrain | None = None, boxes=None, stances=None) -> tuple[np.ndarray, list]:
    """Walk from the origin onto a row of supports (x0, x1, top) along +x, step-to (left leads,
    right joins on each), standing finally on the last one. Soles land `foot_back` behind the
    middle of each tread, or at the x positions `stances[i]` (a list per support)."""
    terrain = plan_terrain or Terrain(tuple(boxes))
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    tl = Timeline(terrain, [0.0, w, 0.0], [0.0, -w, 0.0], toe_off=0.2)
    sw, sh = _jit(rng, sw), _jit(rng, sh)
    tl.hold(_jit(rng, 0.5))
    x0 = tops[0][0]
    x_trail = x0 - FOOT_HALF_LENGTH - trail_gap
    x_lead = x0 - FOOT_HALF_LENGTH - lead_gap
    tl.step("left", [x_lead, w, 0.0], shift_duration=sh, swing_duration=sw)
    tl.step("right", [x_trail, -w, 0.0], shift_duration=sh, swing_duration=sw)
    for i, (a, b, z) in enumerate(tops):
        if stances is not None:
            xs = stances[i]
        elif i == len(tops) - 1:
            xs = [a + min(0.3, (b - a) / 2 - foot_back)]
        else:
            xs = [(a + b) / 2 - foot_back]
        for x in xs:
            tl.step("left", [x, w, z], shift_duration=sh, swing_duration=sw)
            tl.step("right", [x, -w, z], shift_duration=sh, swing_duration=sw, fwd=-0.2, carry=0.7)
    tl.shift("both", sh).hold(_jit(rng, 1.0))
    plan = tl.build()
    return _solve(plan.targets(), plan.stance), plan.contacts


# ============================================================================ tables (hands on a top)
def _table(x0, x1, y0, y1, top, thickness, leg=0.04, inset=0.03) -> list[Box]:
    """A table: slab (top `top`, `thickness` thick, not reaching the floor) and four legs."""
    slab = Box.from_extent([x0, y0, top - thickness], [x1, y1, top], category="other")
    legs = []
    for x in (x0 + inset, x1 - inset - leg):
        for y in (y0 + inset, y1 - inset - leg):
            legs.append(Box.from_extent([x, y, 0.0], [x + leg, y + leg, top - thickness], category="other"))
    return [slab] + legs


def _press_script(terrain: Terrain, walk_x: float, feet: list, pelvis_rpy_z: tuple, presses: list,
                  hold: float, rng, plan_terrain: Terrain, posture=None) -> tuple[np.ndarray, list]:
    """Walk until both soles stand at x = `walk_x`, step to the sole points `feet` [(side, xyz),
    ...] (in order), move the pelvis to
    (`pelvis_rpy_z` = (dx, pitch, dz): offset behind the feet's midpoint, pitch, height drop),
    press the palms [(k, point, pre), ...] onto box 0 of `terrain`, hold `hold` s, stand up."""
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    tl = Timeline(plan_terrain, [0.0, w, 0.0], [0.0, -w, 0.0])
    sw, sh = _jit(rng, 0.7), _jit(rng, 0.42)
    tl.hold(_jit(rng, 0.6))
    _walk(tl, walk_x, w, sh, sw)
    for side, xyz in feet:
        xyz = np.array(xyz, float)
        xyz[1] = np.sign(xyz[1]) * max(abs(xyz[1]), w) if abs(xyz[1]) > 0.05 else xyz[1]
        tl.step(side, xyz, shift_duration=sh, swing_duration=sw)
    tl.shift("both", sh)
    mid = tl.keys[-1].xy.copy()
    dx, pitch, dz = pelvis_rpy_z
    t_lean = tl.t
    tl.pelvis_to([mid[0] - dx, mid[1], tl.h - dz], [0.0, pitch, 0.0], _jit(rng, 1.0))
    tl.hold(1.8 + hold)
    tl.pelvis_to([mid[0], mid[1], tl.h], [0.0, tl.lean, 0.0], _jit(rng, 1.0))
    tl.hold(_jit(rng, 1.0))
    plan = tl.build()
    ik = _hand_ik()
    posture = _arms_down_posture() if posture is None else posture
    hands = Hands(plan, posture, ik)
    for k, point, pre in presses:
        hands.press(k, point, pre, t_lean + 0.3, 0.9, PALM_DESCENT, hold, 0.5, 1.0, support=0)
    targets = hands.build()
    held = np.flatnonzero(hands.hold[presses[0][0]])
    for j, (k, _, _) in enumerate(presses):
        dz_ = _settle_palm(ik, targets[int(held[len(held) // 2])], terrain, k, 0, posture)
        hands.events[j]["point"] = hands.events[j]["point"] + [0, 0, dz_]
        hands.events[j]["pre"] = hands.events[j]["pre"] + [0, 0, dz_]
    targets = hands.build()
    qpos = _solve(targets, plan.stance, ik, posture, palm_hold=hands.hold)
    return qpos, plan.contacts + hands.contacts




def _land_segment(plan: Plan, t0: float, t1: float) -> None:
    """Re-time the pelvis motion over [t0, t1] with the landing profile (late speed peak, sharp
    deceleration at t1) in position and orientation: a back settling against a backrest."""
    a, b = int(round(t0 * plan.fps)), int(round(t1 * plan.fps))
    u = np.linspace(0.0, 1.0, b - a + 1)[:, None]
    s = landing_profile(u)
    for arr in (plan.pelvis_pos, plan.pelvis_rpy):
        arr[a:b + 1] = arr[a] + (arr[b] - arr[a]) * s



def _geom_contact(q: np.ndarray, terrain: Terrain, geom: str, body: str, box: int) -> tuple[float, np.ndarray]:
    """(signed distance, nearest point in `body`'s frame) of robot geom `geom` to box `box`."""
    import mujoco
    model = check.cached_scene_model(terrain)
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    fromto = np.zeros(6)
    d = mujoco.mj_geomDistance(model, data, model.geom(geom).id, model.geom(f"box{box}").id, 5.0, fromto)
    bid = model.body(body).id
    return float(d), data.xmat[bid].reshape(3, 3).T @ (fromto[:3] - data.xpos[bid])




def _torso_contact(q: np.ndarray, terrain: Terrain, box: int) -> tuple[float, np.ndarray]:
    """(signed distance, contact point in the torso_link frame) of the torso capsule to box `box`."""
    return _geom_contact(q, terrain, "torso_collision", "torso_link", box)


# ============================================================================ toe pivots (heel rise of a planted foot)
TOE_PIVOT = np.array([0.132, 0.0, -0.025])   # ankle-roll frame: centre of the front end of the sole capsules


def _pivot_delta(pitch, yaw) -> np.ndarray:
    """Sole-point displacement (N, 3) of a foot pitched toes-down by `pitch` about its toe pivot."""
    from terrainforge.synth.ik import SOLE_OFFSET
    pitch = np.atleast_1d(np.asarray(pitch, float))
    yaw = np.broadcast_to(np.asarray(yaw, float), pitch.shape)
    v = SOLE_OFFSET - TOE_PIVOT
    out = np.zeros((len(pitch), 3))
    for i, (p, y) in enumerate(zip(pitch, yaw)):
        from terrainforge.synth.plan import _rpy_mat
        out[i] = _rpy_mat(0.0, p, y) @ v - _rot_z(y) @ v
    return out


def _rot_z(yaw) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _heel_rise(plan: Plan, k: int, t0: float, t1: float, pitch: float, release: float = 0.8,
               lift: float = 0.03) -> dict:
    """Foot `k`, planted from before `t0` until a swing that starts after `t1`, lifts its heel
    (pivoting about its toe, which stays still) to `pitch` between `t0` and `t1` and holds it;
    the following swing starts from that pitch and flattens the foot over its first `release`
    of the swing phase. Returns the foot's toe contact span; the flat span before it is cut at t0."""
    fps = plan.fps
    a, b = int(round(t0 * fps)), int(round(t1 * fps))
    st = plan.stance[k]
    if not st[a:b + 1].all():
        raise SynthError("heel rise outside a stance")
    e = b
    while e + 1 < plan.num_frames and st[e + 1]:
        e += 1
    s_end = e + 1
    while s_end < plan.num_frames and not st[s_end]:
        s_end += 1
    yaw = plan.foot_yaw[k, a]
    th = np.zeros(plan.num_frames)
    th[a:b + 1] = pitch * min_jerk(np.linspace(0, 1, b - a + 1))
    th[b + 1:e + 1] = pitch
    n = s_end - (e + 1)
    if n > 0:
        u = np.arange(1, n + 1) / (n + 1)
        th[e + 1:s_end] = pitch * (1 - min_jerk(u / release))
    sel = np.arange(a, s_end)
    delta = _pivot_delta(th[sel], yaw)
    plan.foot_pos[k, sel] += delta
    if n > 0:   # the toe leaves its support upwards before it moves forward (zero speed at landing)
        plan.foot_pos[k, e + 1:s_end, 2] += lift * 6.75 * u * (1 - u) ** 2
    plan.foot_pitch[k, sel] = np.where(plan.stance[k, sel] | (th[sel] > 1e-9), th[sel], plan.foot_pitch[k, sel])
    side = ("left_foot", "right_foot")[k]
    for c in plan.contacts:
        if c["link"] == side and c["first_frame"] <= a <= c["last_frame"]:
            support = c["support"]
            c["last_frame"] = a
            break
    else:
        raise SynthError("no flat contact before the heel rise")
    return {"link": side, "support": support, "first_frame": a + 1, "last_frame": e, "pivot": True,
            "offset": [float(v) for v in TOE_PIVOT]}


