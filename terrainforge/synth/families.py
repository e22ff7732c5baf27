"""Randomized, seeded scene-and-motion families for the annotation benchmark.

`FAMILIES: dict[str, Family]`; `FAMILIES[name].generate(seed) -> (Motion, Terrain)` is
deterministic for a seed (same seed, same clip, in any process and order) and raises
`SynthError` when that seed's instance cannot be made clean (a caller then tries another seed,
e.g. seed + 1000 * k). Every returned clip has passed `check_clip`:

- no robot-terrain penetration deeper than `MAX_PENETRATION` (5 mm) at any frame (floor included),
- no sole point more than `MAX_SOLE_BELOW_FLOOR` (2 mm) below the floor,
- joint limits respected, 5-15 s long,
- every ground-truth contact span (feet, and hands / knees / hips / back where the family
  scripts them) rests >= 0.3 s and its contact point moves < 2 mm while it lasts,
- every box that the family declares a support is actually touched (within 5 mm).

A clip is scripted in a local frame (robot starts at the origin heading +x, floor z = 0), then
rotated by a random yaw about z and shifted by a random xy offset and a floor height in
[0, 1.5 cm] (real clips have their floor at 0-1.5 cm), so no method can assume either.

Ground truth (`Terrain.meta`, besides the family's parameters): `family`, `seed`, `category`
(the clip's category), `contacts` (spans per link with the support's box index or "floor"),
`roles` (per box: what it is, e.g. "tread", "seat", "backrest", "table_top", "table_leg"),
`touched` (per box: whether the robot comes within 5 mm of it at some frame) and `untouched`
(indices of boxes never touched, e.g. table legs: scene context that metrics should ignore),
`min_clearance` (per box, metres over the clip), `check` (the figures of `check_clip`).
"""

from __future__ import annotations

import time
import zlib
from dataclasses import asdict, dataclass, field, replace
from typing import Callable

import numpy as np

from terrainforge.motion import G1_JOINT_NAMES, Motion
from terrainforge.synth import check
from terrainforge.synth.ik import G1IK, IKTarget, IKWeights, quat_from_rpy
from terrainforge.synth.motions import (SEAT_GEOMS, STANCE_HALF_WIDTH, StepUpBoxParams, SynthError,
                                        _arms_forward_posture, _ik, _jit, seat_distances,
                                        step_up_box, transform_clip)
from terrainforge.synth.plan import (FOOT_HALF_LENGTH, FOOT_HALF_WIDTH, FPS, Plan, Timeline,
                                     landing_profile, min_jerk)
from terrainforge.synth.terrain import Box, Terrain

__all__ = ["FAMILIES", "Family", "SynthError", "check_clip", "MAX_PENETRATION", "MAX_SOLE_BELOW_FLOOR"]

MAX_PENETRATION = 0.005
MAX_SOLE_BELOW_FLOOR = 0.002
MIN_DURATION, MAX_DURATION = 5.0, 15.0
MIN_REST = 0.3            # seconds a contact must last
MAX_CONTACT_DRIFT = 0.002  # metres a contact point may move while in contact
TOUCH_DIST = 0.005        # a box counts as touched when the robot comes this close


# ============================================================================ checks
PALM_DESCENT = 0.35   # s for the last centimetres onto a top: a hand is put down (it decelerates
                      # sharply on arrival, as the annotation's contact test expects), not lowered
_SITE_OF = {"left_hand": "left_palm", "right_hand": "right_palm"}


def _contact_points(qpos: np.ndarray, contacts: list[dict]) -> list[np.ndarray]:
    """World trajectory (n, 3) of each contact's reference point over its span.

    Feet: the sole point (or, for a `pivot` contact of a foot standing on its toes, the toe point
    `offset` in the ankle-roll frame); hands: the palm site; others: `body` + `offset` when given."""
    import mujoco

    from terrainforge.synth.check import _fk_model
    from terrainforge.synth.ik import SOLE_OFFSET
    model = _fk_model()
    data = mujoco.MjData(model)
    out = []
    for c in contacts:
        a, b = int(c["first_frame"]), int(c["last_frame"])
        link = c["link"]
        if "body" in c:
            kind, ref, off = "body", model.body(c["body"]).id, np.asarray(c.get("offset", (0, 0, 0)), float)
        elif link.endswith("_foot"):
            kind, ref = "body", model.body(link.replace("_foot", "_ankle_roll_link")).id
            off = np.asarray(c.get("offset", SOLE_OFFSET), float)
        elif link in _SITE_OF:
            kind, ref, off = "site", model.site(_SITE_OF[link]).id, None
        else:
            out.append(None)
            continue
        pts = np.zeros((b - a + 1, 3))
        for i, q in enumerate(qpos[a:b + 1]):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            if kind == "site":
                pts[i] = data.site_xpos[ref]
            else:
                pts[i] = data.xpos[ref] + data.xmat[ref].reshape(3, 3) @ off
        out.append(pts)
    return out


def check_clip(qpos: np.ndarray, terrain: Terrain, supports=(), fps: float = FPS) -> dict:
    """The cleanliness figures of a clip; raises `SynthError` naming the first rule it breaks.

    `supports`: box indices that must be touched. Returns a dict with `max_penetration`,
    `min_sole_height` (above the floor), `joint_excess`, `duration`, `max_contact_drift`,
    `min_rest`, `min_clearance` (per box) and `touched` (per box)."""
    qpos = np.asarray(qpos, float)
    dist, names = check.clearances(qpos, terrain, distmax=0.05)
    pen = float(max(0.0, -dist.min()))
    per_box = dist.min(axis=(0, 1))[1:]
    soles = check.sole_points(qpos)
    sole_min = float(soles[..., 2].min() - terrain.floor_z)
    joint = check.joint_limit_violation(qpos)
    duration = len(qpos) / fps
    contacts = terrain.meta.get("contacts", [])
    drift, rest = 0.0, np.inf
    for c, pts in zip(contacts, _contact_points(qpos, contacts)):
        span = (int(c["last_frame"]) - int(c["first_frame"]) + 1) / fps
        ends_clip = int(c["last_frame"]) >= len(qpos) - 1 or int(c["first_frame"]) == 0
        if not ends_clip:
            rest = min(rest, span)
        if pts is not None and len(pts) > 1:
            drift = max(drift, float(np.ptp(pts, axis=0).max()))
    figures = {"max_penetration": pen, "min_sole_height": sole_min, "joint_excess": joint,
               "duration": duration, "max_contact_drift": drift,
               "min_rest": float(rest if np.isfinite(rest) else duration),
               "min_clearance": [float(v) for v in per_box],
               "touched": [bool(v < TOUCH_DIST) for v in per_box]}
    problems = []
    if pen > MAX_PENETRATION:
        t, g, o = np.unravel_index(np.argmin(dist), dist.shape)
        problems.append(f"penetration {pen * 1000:.1f} mm (frame {t}, {names[g]} in "
                        f"{'the floor' if o == 0 else f'box {o - 1}'})")
    if sole_min < -MAX_SOLE_BELOW_FLOOR:
        problems.append(f"sole {-sole_min * 1000:.1f} mm below the floor")
    if joint > 1e-6:
        problems.append(f"joint limit exceeded by {joint:.2e} rad")
    if not MIN_DURATION - 1e-9 <= duration <= MAX_DURATION + 1e-9:
        problems.append(f"duration {duration:.2f} s outside [{MIN_DURATION}, {MAX_DURATION}]")
    if drift > MAX_CONTACT_DRIFT:
        problems.append(f"a contact point moves {drift * 1000:.1f} mm while in contact")
    if figures["min_rest"] < MIN_REST - 1e-9:
        problems.append(f"a contact lasts only {figures['min_rest']:.2f} s")
    for i in supports:
        if per_box[i] > TOUCH_DIST:
            problems.append(f"support box {i} never touched (closest {per_box[i] * 1000:.1f} mm)")
    if problems:
        raise SynthError("; ".join(problems))
    return figures


# ============================================================================ the registry
@dataclass(frozen=True)
class Scene:
    """What a family's script returns before the random placement: local-frame clip + truth."""

    qpos: np.ndarray
    boxes: list
    roles: list
    supports: list           # indices of boxes that must be touched
    contacts: list
    category: str
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Family:
    """A seeded scene family: `generate(seed)` -> (Motion at 50 fps, ground-truth Terrain)."""

    name: str
    category: str                       # the clip category of its instances
    params_type: type
    script: Callable                    # (params, rng) -> Scene
    doc: str = ""

    def _rng(self, seed: int) -> np.random.Generator:
        return np.random.default_rng([int(seed), zlib.crc32(self.name.encode())])

    def params(self, seed: int):
        """The parameters instance `seed` uses."""
        return self.params_type.sample(self._rng(seed))

    def generate(self, seed: int) -> tuple[Motion, Terrain]:
        rng = self._rng(seed)
        params = self.params_type.sample(rng)
        t0 = time.perf_counter()
        try:
            scene = self.script(params, rng)
        except SynthError as exc:
            raise SynthError(f"{self.name} seed {seed}: {exc}") from None
        yaw = float(rng.uniform(-np.pi, np.pi))
        offset = (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), float(rng.uniform(0.0, 0.015)))
        meta = {"family": self.name, "seed": int(seed), "category": scene.category,
                "params": _jsonable_params(params), "fps": FPS, "num_frames": int(len(scene.qpos)),
                "contacts": scene.contacts, "roles": list(scene.roles), "placement":
                {"yaw": yaw, "offset": list(offset)}, **scene.extra}
        qpos, terrain = transform_clip(scene.qpos, Terrain(tuple(scene.boxes), 0.0, meta), yaw, offset)
        try:
            figures = check_clip(qpos, terrain, scene.supports)
        except SynthError as exc:
            raise SynthError(f"{self.name} seed {seed}: {exc}") from None
        terrain.meta["touched"] = figures.pop("touched")
        terrain.meta["min_clearance"] = figures.pop("min_clearance")
        terrain.meta["untouched"] = [i for i, t in enumerate(terrain.meta["touched"]) if not t]
        terrain.meta["check"] = figures
        terrain.meta["generation_seconds"] = time.perf_counter() - t0
        return Motion(qpos, FPS, source=f"synth/{self.name}/{int(seed):05d}"), terrain


def _jsonable_params(params) -> dict:
    out = {}
    for k, v in asdict(params).items():
        out[k] = v.item() if isinstance(v, np.generic) else v
    return out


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


# ============================================================================ registry
FAMILIES: dict[str, Family] = {}


def _register(family: Family) -> None:
    FAMILIES[family.name] = family


_register(Family("box", "box", BoxParams, _box_scene, BoxParams.__doc__))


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


@dataclass(frozen=True)
class StairsParams:
    """A straight flight of `steps` risers (2-6; the last box is the top landing, `landing_depth`
    deep), each tread its own `stairs` box down to the floor; climbed step-to (both feet on every
    tread). Rise 0.10-0.20, run 0.25-0.35; at rise > 0.18 the run is at least 0.28 (on shorter
    treads the trailing shin meets the next riser's edge)."""

    steps: int = 3
    rise: float = 0.15
    run: float = 0.30
    width: float = 0.8
    landing_depth: float = 0.6
    distance: float = 0.45

    @classmethod
    def sample(cls, rng) -> "StairsParams":
        rise = _u(rng, 0.10, 0.20)
        run = _u(rng, 0.28 if rise > 0.18 else 0.25, 0.35)
        return cls(steps=int(rng.integers(2, 7)), rise=rise, run=run, width=_u(rng, 0.6, 1.2),
                   landing_depth=_u(rng, 0.45, 0.7), distance=_u(rng, 0.4, 0.6))

    def boxes(self) -> list[Box]:
        out = []
        for i in range(self.steps):
            x0 = self.distance + i * self.run
            x1 = x0 + (self.landing_depth if i == self.steps - 1 else self.run)
            out.append(Box.from_extent([x0, -self.width / 2, 0.0], [x1, self.width / 2, (i + 1) * self.rise],
                                       category="stairs"))
        return out


def _stairs_up_scene(p: StairsParams, rng) -> Scene:
    boxes = p.boxes()
    tops = [(b.corners()[:, 0].min(), b.corners()[:, 0].max(), b.top_face_height()) for b in boxes]
    sw = 0.55 if p.steps <= 4 else 0.5
    back = float(np.clip(0.02 + (p.rise - 0.14) * 1.2, 0.02, p.run / 2 - FOOT_HALF_LENGTH + 0.02))
    qpos, contacts = _tread_walk(tops, rng, boxes=boxes, sw=sw, sh=0.32 if p.steps <= 4 else 0.28, foot_back=back)
    return Scene(qpos, boxes, ["tread"] * (p.steps - 1) + ["landing"], list(range(p.steps)), contacts, "stairs")


_register(Family("stairs_up", "stairs", StairsParams, _stairs_up_scene, StairsParams.__doc__))


@dataclass(frozen=True)
class AdjacentParams:
    """Two or three platforms (`box`) side by side along the walking direction, flush with each
    other, at different heights: the robot steps up onto the first and across onto the others
    (step-to, two stances on a deep platform), standing on the last. Each next surface is
    `deltas[i]` higher (0.05-0.15 m), never lower: a flat-footed G1 stepping down even 4-6 cm
    catches the toe of its trailing foot on the edge it leaves (stairs_down handles descents)."""

    first: float = 0.15
    deltas: tuple = (0.1,)
    depths: tuple = (0.45, 0.6)
    widths: tuple = (0.8, 0.8)
    lateral: tuple = (0.0, 0.0)
    distance: float = 0.5

    @classmethod
    def sample(cls, rng) -> "AdjacentParams":
        n = int(rng.integers(2, 4))
        deltas = [_u(rng, 0.05, 0.15)]
        if n == 3:
            deltas.append(_u(rng, 0.05, 0.12))
        return cls(first=_u(rng, 0.08, 0.18), deltas=tuple(deltas),
                   depths=tuple(_u(rng, 0.4, 0.6) for _ in range(n)),
                   widths=tuple(_u(rng, 0.6, 1.1) for _ in range(n)),
                   lateral=tuple(_u(rng, -0.08, 0.08) for _ in range(n)), distance=_u(rng, 0.45, 0.65))

    def boxes(self) -> list[Box]:
        out, x, z = [], self.distance, self.first
        for i, (d, w, y) in enumerate(zip(self.depths, self.widths, self.lateral)):
            if i > 0:
                z += self.deltas[i - 1]
            out.append(Box.from_extent([x, y - w / 2, 0.0], [x + d, y + w / 2, z], category="box"))
            x += d
        return out


def _adjacent_scene(p: AdjacentParams, rng) -> Scene:
    boxes = p.boxes()
    tops = [(b.corners()[:, 0].min(), b.corners()[:, 0].max(), b.top_face_height()) for b in boxes]
    stances = []
    for i, (a, b, z) in enumerate(tops):
        up_next = i + 1 < len(tops) and tops[i + 1][2] > z
        near = a + FOOT_HALF_LENGTH + 0.07
        far = b - FOOT_HALF_LENGTH - (0.16 if up_next else 0.1)
        if i == len(tops) - 1:
            far = min(far, near + 0.15)
        stances.append([near, far] if far - near > 0.12 else [(near + far) / 2])
    qpos, contacts = _tread_walk(tops, rng, boxes=boxes, sw=0.55, sh=0.3, lead_gap=0.06, trail_gap=0.16,
                                 stances=stances)
    return Scene(qpos, boxes, ["platform"] * len(boxes), list(range(len(boxes))), contacts, "box")


_register(Family("adjacent_heights", "box", AdjacentParams, _adjacent_scene, AdjacentParams.__doc__))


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


@dataclass(frozen=True)
class TablePushParams:
    """A table (slab on four legs; the legs are never touched) beside the robot's path: it walks
    two steps until it stands beside the table, pushes down on the top with its near (left) hand,
    holds, lets go and stands. Top 0.7-0.9 m."""

    height: float = 0.8
    thickness: float = 0.04
    depth: float = 0.8          # along the walking direction
    width: float = 0.6
    edge: float = 0.32          # robot centre line to the table's near edge
    stop: float = 0.45          # where the robot stops (sole points' x)
    hand_in: float = 0.12       # palm inside the near edge
    hold: float = 1.5

    @classmethod
    def sample(cls, rng) -> "TablePushParams":
        return cls(height=_u(rng, 0.7, 0.9), thickness=_u(rng, 0.03, 0.05), depth=_u(rng, 0.6, 1.0),
                   width=_u(rng, 0.5, 0.8), edge=_u(rng, 0.3, 0.36), stop=_u(rng, 0.35, 0.55),
                   hand_in=_u(rng, 0.08, 0.15), hold=_u(rng, 1.0, 2.0))


def _table_push_scene(p: TablePushParams, rng) -> Scene:
    boxes = _table(p.stop - p.depth / 2, p.stop + p.depth / 2, p.edge, p.edge + p.width, p.height, p.thickness)
    terrain = Terrain(tuple(boxes))
    x = p.stop
    point = [x + 0.05, p.edge + p.hand_in, p.height]
    pre = [x + 0.05, p.edge - 0.07, p.height + 0.1]
    drop = float(np.clip((0.85 - p.height) * 0.4, 0.0, 0.06))
    qpos, contacts = _press_script(terrain, x, [],
                                   (0.02, 0.1, drop), [(0, point, pre)], p.hold, rng, Terrain(()))
    return Scene(qpos, boxes, ["table_top"] + ["table_leg"] * 4, [0], contacts, "other")


_register(Family("table_push", "other", TablePushParams, _table_push_scene, TablePushParams.__doc__))


@dataclass(frozen=True)
class UnderTableParams:
    """A table ahead (slab `thickness` thick on four legs, top 0.8-1.0 m): the robot walks up in
    a staggered stance, its left foot forward *under* the slab (toes `overhang` past the slab's
    front edge, the swing passing beneath it) and its right foot behind, upper body behind the
    edge; both palms press down on the top, hold, let go, stand. The free space under the slab
    holds the robot's left foot and shin: a height field that fills the slab down to the floor
    makes the robot penetrate it."""

    height: float = 0.9
    thickness: float = 0.05
    depth: float = 0.8
    width: float = 1.0
    edge: float = 0.75          # start to the slab's front edge
    overhang: float = 0.15      # left toe past the front edge (under the slab)
    hand_in: float = 0.15
    spread: float = 0.2
    hold: float = 1.5

    @classmethod
    def sample(cls, rng) -> "UnderTableParams":
        return cls(height=_u(rng, 0.8, 1.0), thickness=_u(rng, 0.04, 0.07), depth=_u(rng, 0.6, 0.9),
                   width=_u(rng, 0.8, 1.2), edge=_u(rng, 0.65, 0.85), overhang=_u(rng, 0.1, 0.2),
                   hand_in=_u(rng, 0.1, 0.18), spread=_u(rng, 0.17, 0.23), hold=_u(rng, 1.0, 2.0))


# (pelvis behind the feet's midpoint, pelvis pitch, palms further in, palms' half spread change):
# tried in turn until the forearms clear the slab's front edge. Upright and a little back keeps
# the shoulders high, so the forearms reach the palms from above the edge (leaning forward, the
# previous default, put elbows / wrists 6-29 mm into the edge on two thirds of the seeds).
UNDER_TABLE_POSES = ((0.05, 0.0, 0.0, 0.0), (0.08, -0.04, -0.02, 0.03), (0.03, 0.04, 0.03, 0.03),
                     (0.1, -0.06, 0.0, -0.02))


def _under_table_scene(p: UnderTableParams, rng) -> Scene:
    e = p.edge
    boxes = _table(e, e + p.depth, -p.width / 2, p.width / 2, p.height, p.thickness)
    terrain = Terrain(tuple(boxes))
    x_left = e + p.overhang - FOOT_HALF_LENGTH - 0.035
    x_right = x_left - 0.3
    posture = _posture_with(_arms_down_posture(), left_shoulder_roll_joint=0.35, right_shoulder_roll_joint=-0.35)
    state = rng.bit_generator.state
    best = None
    for dx, pitch, hin, dspread in UNDER_TABLE_POSES:
        rng.bit_generator.state = state      # same timing jitter for every candidate
        presses = [(k, [e + p.hand_in + hin, y, p.height], [e - 0.15, y, p.height + 0.2])
                   for k, y in ((0, p.spread + dspread), (1, -p.spread - dspread))]
        try:
            qpos, contacts = _press_script(terrain, x_right, [("left", [x_left, 0.11, 0.0])],
                                           (dx, pitch, 0.0), presses, p.hold, rng, Terrain(()), posture)
        except SynthError:
            continue
        pen = check.max_penetration(qpos, terrain)
        if best is None or pen < best[0]:
            best = (pen, qpos, contacts, (dx, pitch, hin, dspread))
        if pen <= MAX_PENETRATION - 0.001:
            break
    if best is None:
        raise SynthError("IK failed for every under-table pose")
    _, qpos, contacts, pose = best
    return Scene(qpos, boxes, ["table_top"] + ["table_leg"] * 4, [0], contacts, "other",
                 {"under": {"box": 0, "links": ["left_foot", "left_shin"]},
                  "pose": dict(zip(("pelvis_back", "pitch", "hand_in_extra", "spread_extra"), pose))})


_register(Family("under_table", "other", UnderTableParams, _under_table_scene, UnderTableParams.__doc__))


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


def _land_segment(plan: Plan, t0: float, t1: float) -> None:
    """Re-time the pelvis motion over [t0, t1] with the landing profile (late speed peak, sharp
    deceleration at t1) in position and orientation: a back settling against a backrest."""
    a, b = int(round(t0 * plan.fps)), int(round(t1 * plan.fps))
    u = np.linspace(0.0, 1.0, b - a + 1)[:, None]
    s = landing_profile(u)
    for arr in (plan.pelvis_pos, plan.pelvis_rpy):
        arr[a:b + 1] = arr[a] + (arr[b] - arr[a]) * s


def _torso_contact(q: np.ndarray, terrain: Terrain, box: int) -> tuple[float, np.ndarray]:
    """(signed distance, contact point in the torso_link frame) of the torso capsule to box `box`."""
    import mujoco
    model = check.cached_scene_model(terrain)
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    fromto = np.zeros(6)
    d = mujoco.mj_geomDistance(model, data, model.geom("torso_collision").id, model.geom(f"box{box}").id,
                               5.0, fromto)
    bid = model.body("torso_link").id
    local = data.xmat[bid].reshape(3, 3).T @ (fromto[:3] - data.xpos[bid])
    return float(d), local


def _seat_backrest_scene(p: SeatParams, rng) -> Scene:
    from terrainforge.synth.motions import (SitOnSeatParams, _arms_forward_posture, _feet, _seated_height,
                                            solve_plan)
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
    half = _jit(rng, 0.9)
    tl.hold(_jit(rng, 1.0))
    via = [(stand_xy[0] + x_seat) / 2 - 0.03, 0.0, z_seat + 0.16]
    tl.pelvis_to(via, [0.0, sp.lean, 0.0], half)
    tl.pelvis_to([x_seat, 0.0, z_seat], [0.0, 0.0, 0.0], _jit(rng, 0.7), land=True)
    t_sit = tl.t
    tl.hold(_jit(rng, 0.6))
    t_lean = tl.t
    tl.pelvis_to([x_rec, 0.0, z_rec], rec_rpy, _jit(rng, 0.9))
    t_back = tl.t
    tl.hold(_jit(rng, p.reclined, 0.05))
    t_off = tl.t
    tl.pelvis_to([x_seat, 0.0, z_seat], [0.0, 0.0, 0.0], _jit(rng, 0.8))
    tl.hold(_jit(rng, 0.4))
    t_rise = tl.t
    tl.pelvis_to(via, [0.0, sp.lean, 0.0], _jit(rng, 0.8))
    tl.pelvis_to([stand_xy[0], 0.0, stand_z], [0.0, tl.lean, 0.0], half)
    tl.hold(_jit(rng, 1.3))
    for link in ("left_hip", "right_hip", "left_thigh", "right_thigh"):
        tl.add_contact(link, 0, t_sit, t_rise)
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


# ============================================================================ stairs down
@dataclass(frozen=True)
class StairsDownParams:
    """The robot starts on a top landing (`stairs` box) and walks down `steps` risers (2-6; the
    last one onto the floor), step-to (left leads onto each tread, right joins), standing finally
    on the floor. Rise 0.10-0.18, run 0.27-0.35. The G1's ankle dorsiflexion (0.87 rad) does not
    let the trailing foot stay flat while the leading leg reaches down a riser, so while the
    leading foot descends the trailing heel rises (the foot pivots about its toe, which stays
    still) and the trailing foot's swing starts from that heel-up pose."""

    steps: int = 3
    rise: float = 0.14
    run: float = 0.30
    width: float = 0.8
    landing_depth: float = 0.7
    heel: float = 0.5           # trailing foot's heel-rise pitch (rad)

    @classmethod
    def sample(cls, rng) -> "StairsDownParams":
        return cls(steps=int(rng.integers(2, 7)), rise=_u(rng, 0.10, 0.18), run=_u(rng, 0.27, 0.35),
                   width=_u(rng, 0.6, 1.2), landing_depth=_u(rng, 0.5, 0.8), heel=_u(rng, 0.55, 0.7))

    def boxes(self) -> list[Box]:
        """Landing (x up to 0.2) first, then the treads going down along +x."""
        out = [Box.from_extent([0.2 - self.landing_depth, -self.width / 2, 0.0],
                               [0.2, self.width / 2, self.steps * self.rise], category="stairs")]
        for i in range(1, self.steps):
            x0 = 0.2 + (i - 1) * self.run
            out.append(Box.from_extent([x0, -self.width / 2, 0.0], [x0 + self.run, self.width / 2,
                                        (self.steps - i) * self.rise], category="stairs"))
        return out


def _stairs_down_scene(p: StairsDownParams, rng) -> Scene:
    boxes = p.boxes()
    terrain = Terrain(tuple(boxes))
    H = p.steps * p.rise
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    x_start = 0.2 - FOOT_HALF_LENGTH - 0.03           # toes 3 cm behind the landing's edge
    tl = Timeline(terrain, [x_start, w, H], [x_start, -w, H], toe_off=0.2)
    fast = p.steps >= 5                # six risers in 15 s
    sw, sh = _jit(rng, 0.52 if fast else 0.6), _jit(rng, 0.28 if fast else 0.32)
    tl.hold(_jit(rng, 0.6))
    lead_swings = []
    for i in range(1, p.steps + 1):
        z = (p.steps - i) * p.rise
        if i < p.steps:
            x = 0.2 + (i - 1) * p.run + p.run / 2 - 0.01
        else:
            x = 0.2 + (p.steps - 1) * p.run + FOOT_HALF_LENGTH + 0.04   # heel 4 cm past the riser
        tl.shift("right", sh, fwd=0.3)
        t0 = tl.t
        tl.swing("left", [x, w, z], duration=sw, carry=0.5)
        lead_swings.append((t0, tl.t))
        tl.hold(_jit(rng, 0.2 if fast else 0.3))
        tl.step("right", [x, -w, z], shift_duration=sh, swing_duration=sw, fwd=0.8)
    tl.shift("both", sh).hold(_jit(rng, 1.0))
    plan = tl.build()
    extra = []
    for t0, t1 in lead_swings:
        extra.append(_heel_rise(plan, 1, t0 + 0.3 * (t1 - t0), t1, p.heel))
    plan.contacts.extend(extra)
    qpos = _solve(plan.targets(), plan.stance)
    return Scene(qpos, boxes, ["landing"] + ["tread"] * (p.steps - 1), list(range(p.steps)), plan.contacts, "stairs")


_register(Family("stairs_down", "stairs", StairsDownParams, _stairs_down_scene, StairsDownParams.__doc__))


# ============================================================================ kneel on a platform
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


# ============================================================================ lie on a platform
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
    half = _jit(rng, 0.9)
    tl.hold(_jit(rng, 1.0))
    via = [(stand_xy[0] + x_seat) / 2 - 0.03, 0.0, z_seat + 0.16]
    tl.pelvis_to(via, [0.0, sp.lean, 0.0], half)
    tl.pelvis_to([x_seat, 0.0, z_seat], [0.0, 0.0, 0.0], _jit(rng, 0.7), land=True)
    t_sit = tl.t
    tl.hold(_jit(rng, p.seated))
    t_lean = tl.t
    tl.pelvis_to([x_lie, 0.0, z_lie], [0.0, pitch, 0.0], _jit(rng, 1.3))
    t_back = tl.t
    tl.hold(_jit(rng, p.lie, 0.05))
    t_off = tl.t
    tl.pelvis_to([x_seat, 0.0, z_seat], [0.0, 0.0, 0.0], t_back - t_lean)
    tl.hold(_jit(rng, 0.4))
    t_rise = tl.t
    tl.pelvis_to(via, [0.0, sp.lean, 0.0], _jit(rng, 0.8))
    tl.pelvis_to([stand_xy[0], 0.0, stand_z], [0.0, tl.lean, 0.0], half)
    tl.hold(_jit(rng, 1.2))
    for link in ("left_hip", "right_hip", "left_thigh", "right_thigh"):
        tl.add_contact(link, 0, t_sit, t_rise)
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
