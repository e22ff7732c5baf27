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
from terrainforge.synth.plan import FOOT_HALF_LENGTH, FOOT_HALF_WIDTH, FPS, Plan, Timeline
from terrainforge.geometry import quat_to_matrix, yaw_quat
from terrainforge.synth.terrain import Box, Terrain, _quat_mul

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
LANDING_MARGIN = 0.06  # foot outline (toe / heel / sides) to the edge of a landing face


@dataclass(frozen=True)
class StepUpBoxParams:
    """Walk up to a box, step up with both feet, walk across its top and stand there.

    The clip ends on the box: stepping down a box with flat soles needs more ankle
    dorsiflexion than the G1 has (~0.87 rad), so the family never steps down."""

    height: float = 0.22     # box top above the floor
    depth: float = 0.6       # along the walking direction
    width: float = 0.5
    distance: float = 0.62   # start sole point to the box's near face
    steps_across: int = 1    # steps across the top after both feet are up (each foot once)
    trail_gap: float = 0.22  # toe of the last floor stance to the box face
    trail_fwd: float = -0.2  # pelvis fore-aft (fraction toward the box foot) before the trailing foot lifts
    trail_carry: float = 0.7
    lead_gap: float = 0.12   # toe of the leading foot's last floor stance to the box face

    @classmethod
    def sample(cls, rng) -> "StepUpBoxParams":
        rng = _rng(rng)
        return cls(height=float(rng.uniform(0.15, 0.25)), depth=float(rng.uniform(0.55, 0.9)),
                   width=float(rng.uniform(0.45, 1.0)), distance=float(rng.uniform(0.5, 0.8)),
                   steps_across=int(rng.integers(0, 2)))


@dataclass(frozen=True)
class StepUpStoolParams(StepUpBoxParams):
    """`step_up_box` onto a stool: a top of 0.36-0.45 m by 0.38-0.48 m (step stools, bar and
    kitchen stools), 0.15-0.30 m high, stood on with both feet until the clip ends. Feet cover most
    of such a top, so a box grown far past them lies mostly beside the stool."""

    depth: float = 0.4
    width: float = 0.42
    steps_across: int = 0

    @classmethod
    def sample(cls, rng) -> "StepUpStoolParams":
        rng = _rng(rng)
        return cls(height=float(rng.uniform(0.15, 0.30)), depth=float(rng.uniform(0.36, 0.45)),
                   width=float(rng.uniform(0.38, 0.48)), distance=float(rng.uniform(0.5, 0.8)))


def step_up_box(params: StepUpBoxParams | None = None, rng=None) -> tuple[np.ndarray, Terrain]:
    p = params or StepUpBoxParams()
    rng = _rng(rng)
    near, far = p.distance, p.distance + p.depth
    box = Box.from_extent([near, -p.width / 2, 0.0], [far, p.width / 2, p.height], category="box")
    terrain = Terrain((box,))
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    if p.width / 2 - w - FOOT_HALF_WIDTH < 0.04:
        raise ValueError(f"box width {p.width} leaves no margin beside the feet")
    left, right = _feet(0.0, half_width=w)
    tl = Timeline(terrain, left, right)
    sw, sh = _jit(rng, 0.75), _jit(rng, 0.45)
    tl.hold(_jit(rng, 0.8))
    x_floor = near - FOOT_HALF_LENGTH - p.trail_gap               # last floor stance: room for the trailing shin
    x_on = near + FOOT_HALF_LENGTH + LANDING_MARGIN + 0.01        # first stance on top
    x_last = far - FOOT_HALF_LENGTH - LANDING_MARGIN - 0.01       # last stance, toes before the far edge
    if x_last < x_on - 1e-9:
        raise ValueError(f"box depth {p.depth} too small for a foot with margins")
    x_lead = near - FOOT_HALF_LENGTH - p.lead_gap          # leading foot's last floor stance
    if x_floor > 0.1:   # walk up: trailing (right) foot first, then the leading foot past it
        tl.step("right", [x_floor, -w, 0.0], shift_duration=sh, swing_duration=sw)
        tl.step("left", [x_lead, w, 0.0], shift_duration=sh, swing_duration=sw)
    else:
        tl.step("left", [x_lead, w, 0.0], shift_duration=sh, swing_duration=sw)
        tl.step("right", [x_floor, -w, 0.0], shift_duration=sh, swing_duration=sw)
    tl.step("left", [x_on, w, p.height], shift_duration=sh, swing_duration=sw * 1.15)
    tl.step("right", [x_on, -w, p.height], shift_duration=sh * 1.2, swing_duration=sw * 1.15,
            fwd=p.trail_fwd, carry=p.trail_carry)
    n = max(0, int(p.steps_across))
    xs = np.linspace(x_on, x_last, n + 1)[1:] if x_last - x_on > 0.08 else []
    for x in xs:
        tl.step("left", [x, w, p.height], shift_duration=sh, swing_duration=sw)
        tl.step("right", [x, -w, p.height], shift_duration=sh, swing_duration=sw)
    tl.shift("both", sh).hold(_jit(rng, 1.3))
    plan = tl.build()
    return solve_plan(plan), _terrain_with_meta([box], "step_up_box", p, tl, plan)


# ---------------------------------------------------------------------------- climb_stairs
@dataclass(frozen=True)
class ClimbStairsParams:
    """Walk to a straight flight of `steps` treads and climb it step-to (both feet on every
    tread, left leading) onto a top landing, and stand there. Every tread is its own box down
    to the floor (category "stairs"), the landing too (one rise above the last tread)."""

    steps: int = 3
    rise: float = 0.15
    run: float = 0.30
    width: float = 0.8
    landing_depth: float = 0.6
    distance: float = 0.45    # start sole point to the first riser
    foot_back: float = 0.02   # sole point behind the tread's centre (room for the trailing shin)
    trail_fwd: float = -0.2
    trail_carry: float = 0.7
    toe_off: float = 0.2      # heel-rise pitch (rad) of a foot leaving a tread
    tempo: float = 1.0        # time scale of every weight shift and swing (1: the example clip's)

    @classmethod
    def sample(cls, rng) -> "ClimbStairsParams":
        rng = _rng(rng)
        return cls(steps=int(rng.integers(2, 5)), rise=float(rng.uniform(0.10, 0.16)),
                   run=float(rng.uniform(0.28, 0.34)), width=float(rng.uniform(0.6, 1.2)),
                   landing_depth=float(rng.uniform(0.45, 0.8)), distance=float(rng.uniform(0.4, 0.6)),
                   tempo=float(rng.uniform(0.55, 0.75)))

    def boxes(self) -> list[Box]:
        out = []
        for i in range(self.steps):
            x0 = self.distance + i * self.run
            out.append(Box.from_extent([x0, -self.width / 2, 0.0], [x0 + self.run, self.width / 2,
                                                                    (i + 1) * self.rise], category="stairs"))
        x0 = self.distance + self.steps * self.run
        out.append(Box.from_extent([x0, -self.width / 2, 0.0],
                                   [x0 + self.landing_depth, self.width / 2, (self.steps + 1) * self.rise],
                                   category="stairs"))
        return out


def climb_stairs(params: ClimbStairsParams | None = None, rng=None) -> tuple[np.ndarray, Terrain]:
    p = params or ClimbStairsParams()
    rng = _rng(rng)
    boxes = p.boxes()
    terrain = Terrain(tuple(boxes))
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    left, right = _feet(0.0, half_width=w)
    tl = Timeline(terrain, left, right, toe_off=p.toe_off)
    # real step-to climbers take 0.6-0.9 s a step (CRISP stairs: 1.6 treads/s with alternating feet);
    # the example's 1.2 s a step gave 0.4 treads/s and 1.7 s stances
    sw, sh = _jit(rng, 0.75) * p.tempo, _jit(rng, 0.45) * p.tempo
    tl.hold(_jit(rng, 0.8))
    # floor: right (trailing) foot back from the first riser, left closer
    x_trail = p.distance - FOOT_HALF_LENGTH - 0.22
    x_lead = p.distance - FOOT_HALF_LENGTH - 0.12
    if x_trail > 0.1:
        tl.step("right", [x_trail, -w, 0.0], shift_duration=sh, swing_duration=sw)
    tl.step("left", [x_lead, w, 0.0], shift_duration=sh, swing_duration=sw)
    if x_trail <= 0.1:
        tl.step("right", [x_trail, -w, 0.0], shift_duration=sh, swing_duration=sw)
    for i in range(p.steps):
        x = p.distance + (i + 0.5) * p.run - p.foot_back
        z = (i + 1) * p.rise
        tl.step("left", [x, w, z], shift_duration=sh, swing_duration=sw)
        tl.step("right", [x, -w, z], shift_duration=sh, swing_duration=sw, fwd=p.trail_fwd, carry=p.trail_carry)
    x0 = p.distance + p.steps * p.run
    x = x0 + min(FOOT_HALF_LENGTH + LANDING_MARGIN + 0.03, p.landing_depth / 2)
    z = (p.steps + 1) * p.rise
    tl.step("left", [x, w, z], shift_duration=sh, swing_duration=sw)
    tl.step("right", [x, -w, z], shift_duration=sh, swing_duration=sw, fwd=p.trail_fwd, carry=p.trail_carry)
    tl.shift("both", sh).hold(_jit(rng, 1.3))
    plan = tl.build()
    return solve_plan(plan), _terrain_with_meta(boxes, "climb_stairs", p, tl, plan)


# ---------------------------------------------------------------------------- sit_on_seat
SEAT_GEOMS = ("pelvis_collision", "left_hip_collision", "right_hip_collision",
              "left_thigh_collision", "right_thigh_collision")


def _arms_forward_posture() -> np.ndarray:
    """Nominal posture with the arms raised a little forward (hands clear of a seat's sides)."""
    from terrainforge.motion import G1_JOINT_NAMES
    q = _ik().nominal.copy()
    for side, sign in (("left", 1.0), ("right", -1.0)):
        q[7 + G1_JOINT_NAMES.index(f"{side}_shoulder_pitch_joint")] = -0.5
        q[7 + G1_JOINT_NAMES.index(f"{side}_shoulder_roll_joint")] = 0.25 * sign
        q[7 + G1_JOINT_NAMES.index(f"{side}_elbow_joint")] = 1.1
    return q


def seat_distances(qpos: np.ndarray, terrain: Terrain, box: int = 0) -> np.ndarray:
    """(T, 5) signed distance of the pelvis sphere, hip and thigh capsules (`SEAT_GEOMS`) to box `box`."""
    import mujoco

    from terrainforge.synth.check import cached_scene_model
    model = cached_scene_model(terrain)
    data = mujoco.MjData(model)
    gids = [model.geom(n).id for n in SEAT_GEOMS]
    sid = model.geom(f"box{box}").id
    out = np.zeros((len(qpos), len(gids)))
    fromto = np.zeros(6)
    for t, q in enumerate(np.atleast_2d(qpos)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[t] = [mujoco.mj_geomDistance(model, data, g, sid, 0.5, fromto) for g in gids]
    return out


@dataclass(frozen=True)
class SitOnSeatParams:
    """Stand in front of a seat (behind the robot), sit down on it, stay, stand up again.

    The feet stay planted (flat). On the G1's collision model the hip capsules hang ~3 cm below
    the pelvis sphere once the hips are flexed, so the seated height is set by the lowest of the
    pelvis sphere, hip and thigh capsules (`SEAT_GEOMS`): they rest on the seat top `sink` deep."""

    height: float = 0.45
    depth: float = 0.45
    width: float = 0.45
    gap: float = 0.16         # sole point to the seat's front face (behind the robot)
    seat_x: float = 0.13      # seated pelvis behind the front face (thighs reach past the edge)
    sink: float = 0.002       # deepest seat geom below the seat top when seated (soft contact)
    seated_pitch: float = 0.0
    lean: float = 0.55        # forward pelvis pitch while lowering / rising
    seated: float = 2.0       # seconds

    @classmethod
    def sample(cls, rng) -> "SitOnSeatParams":
        rng = _rng(rng)
        return cls(height=float(rng.uniform(0.42, 0.48)), depth=float(rng.uniform(0.4, 0.55)),
                   width=float(rng.uniform(0.4, 0.6)), gap=float(rng.uniform(0.14, 0.2)),
                   seated=float(rng.uniform(1.5, 3.0)))


def _seated_height(terrain: Terrain, xy, rpy, feet, yaw, posture, sink: float, z0: float) -> float:
    """Pelvis height at which the lowest seat geom is `sink` below the seat top (feet planted)."""
    ik = _ik()
    z = z0
    for _ in range(4):
        t = IKTarget(np.array([xy[0], xy[1], z]), quat_from_rpy(*rpy), np.asarray(feet), np.full(2, yaw))
        q, _ = ik.solve(t, None, posture)
        gap = float(seat_distances(q[None], terrain).min()) + sink
        z -= gap
        if abs(gap) < 2e-4:
            break
    return z


SEATED_LINKS = ("left_hip", "right_hip", "left_thigh", "right_thigh")   # what rests on a seat: its contact spans


def sit_down(tl: Timeline, rng, x_seat: float, z_seat: float, lean: float) -> tuple[list, float, float]:
    """Sit down from the standing start: hold, lean forward to a pelvis point halfway to the seat,
    land the pelvis at (`x_seat`, `z_seat`). Returns (the via point, the half-way duration, the
    time seated), which `rise_and_stand` retraces."""
    stand_x = float(tl.keys[0].xy[0])
    half = _jit(rng, 0.9)
    tl.hold(_jit(rng, 1.0))
    via = [(stand_x + x_seat) / 2 - 0.03, 0.0, z_seat + 0.16]
    tl.pelvis_to(via, [0.0, lean, 0.0], half)
    tl.pelvis_to([x_seat, 0.0, z_seat], [0.0, 0.0, 0.0], _jit(rng, 0.7), land=True)
    return via, half, tl.t


def rise_and_stand(tl: Timeline, rng, via, lean: float, stand_xy, stand_z: float, half: float, t_sit: float,
                   final_hold: float = 1.3) -> float:
    """Stand up from the seated pose: lean forward to the pelvis point `via`, rise to the standing
    pelvis over `half` seconds, hold. The seated links' spans on box 0 run from `t_sit` to the
    rise. Returns the rise time."""
    t_rise = tl.t
    tl.pelvis_to(via, [0.0, lean, 0.0], _jit(rng, 0.8))
    tl.pelvis_to([stand_xy[0], 0.0, stand_z], [0.0, tl.lean, 0.0], half)
    tl.hold(_jit(rng, final_hold))
    for link in SEATED_LINKS:
        tl.add_contact(link, 0, t_sit, t_rise)
    return t_rise


def sit_on_seat(params: SitOnSeatParams | None = None, rng=None) -> tuple[np.ndarray, Terrain]:
    p = params or SitOnSeatParams()
    rng = _rng(rng)
    front = -p.gap
    seat = Box.from_extent([front - p.depth, -p.width / 2, 0.0], [front, p.width / 2, p.height],
                           category="chair")
    terrain = Terrain((seat,))
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    left, right = _feet(0.0, half_width=w)
    tl = Timeline(terrain, left, right)
    posture = _arms_forward_posture()
    stand_xy = tl.keys[0].xy.copy()
    stand_z = tl.h
    x_seat = front - p.seat_x
    seated_rpy = [0.0, p.seated_pitch, 0.0]
    z_seat = _seated_height(terrain, [x_seat, 0.0], seated_rpy, [left, right], 0.0, posture, p.sink,
                            p.height + 0.15)
    half = _jit(rng, 0.9)
    tl.hold(_jit(rng, 1.0))
    # lower: lean forward, hips back over the seat's front part, then settle onto it
    via = [(stand_xy[0] + x_seat) / 2 - 0.03, 0.0, z_seat + 0.16]
    tl.pelvis_to(via, [0.0, p.lean, 0.0], half)
    tl.pelvis_to([x_seat, 0.0, z_seat], seated_rpy, _jit(rng, 0.7), land=True)
    t_sit = tl.t
    tl.hold(_jit(rng, p.seated, 0.05))
    t_rise = rise_and_stand(tl, rng, via, p.lean, stand_xy, stand_z, half, t_sit)
    plan = tl.build()
    qpos = solve_plan(plan, posture=posture)
    terrain = _terrain_with_meta([seat], "sit_on_seat", p, tl, plan)
    terrain.meta["seated_frames"] = [int(round(t_sit * plan.fps)), int(round(t_rise * plan.fps))]
    terrain.meta["seated_pelvis_z"] = float(z_seat)
    return qpos, terrain


# ---------------------------------------------------------------------------- transforms
def transform_clip(qpos: np.ndarray, terrain: Terrain, yaw: float = 0.0, offset=(0.0, 0.0, 0.0)):
    """Rotate a clip and its terrain by `yaw` about world z, then shift by `offset`."""
    q = np.array(qpos, dtype=float, copy=True)
    rot = quat_to_matrix(yaw_quat(yaw))
    qy = yaw_quat(yaw)
    q[:, :3] = q[:, :3] @ rot.T + np.asarray(offset, float)
    q[:, 3:7] = np.array([_quat_mul(qy, r) for r in q[:, 3:7]])
    return q, terrain.transformed(yaw, offset)


FAMILIES: dict[str, tuple[Callable, type]] = {
    "step_up_box": (step_up_box, StepUpBoxParams),
    "step_up_stool": (step_up_box, StepUpStoolParams),
    "climb_stairs": (climb_stairs, ClimbStairsParams),
    "sit_on_seat": (sit_on_seat, SitOnSeatParams),
}
