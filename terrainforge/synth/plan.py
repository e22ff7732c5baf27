"""A timeline of whole-body targets for scripted, quasi-static G1 motions.

The `Timeline` is a small script language: `hold`, `shift` (move the pelvis over a foot,
weight transfer), `swing` (lift a foot, arc over whatever lies between, land with a sharp but
smooth vertical deceleration, then stay still) and `pelvis_to` (explicit pelvis motion, e.g.
sitting). `build()` samples it at `fps` into per-frame targets, lowers the pelvis wherever a
leg could not reach its foot (a smoothed, reach-limited height), and returns a `Plan` with
the IK targets and the ground-truth foot contact spans.

Foot poses are *sole points* (see `ik.SOLE_OFFSET`) with a yaw; soles are always flat.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d
from scipy.special import betainc

from terrainforge.synth.ik import IKTarget, quat_from_rpy
from terrainforge.synth.terrain import Terrain

FPS = 50.0
SIDES = ("left", "right")
HIP_OFFSET = np.array([[0.0, 0.0645, -0.1027], [0.0, -0.0645, -0.1027]])  # hip-pitch origin, pelvis frame
ANKLE_FROM_SOLE = np.array([-0.04, 0.0, 0.0526])  # ankle-pitch origin from the sole point, foot frame
LEG_REACH = 0.625           # hip-pitch to ankle-pitch distance with the knee bent ~0.35 rad
FOOT_HALF_LENGTH = 0.105    # sole point to toe / heel (capsules' extent)
FOOT_HALF_WIDTH = 0.037
TOE_REACH = 0.135           # sole point to the front of the toe capsules (for heel-rise clearance)


def _rot_z(yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rpy_mat(r, p, y):
    cr, sr, cp, sp = np.cos(r), np.sin(r), np.cos(p), np.sin(p)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return _rot_z(y) @ ry @ rx


def min_jerk(u):
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u * u)


def landing_profile(u, a: float = 4.0, b: float = 2.0):
    """Descent progress 0 -> 1 whose speed peaks late and falls to zero at touchdown.

    Speed ~ u^(a-1) (1-u)^(b-1): with b = 2 the foot decelerates linearly over the last
    ~quarter of the descent (a sharp normal deceleration) and arrives at rest.
    """
    return betainc(a, b, np.clip(u, 0.0, 1.0))


@dataclass
class _Swing:
    side: int
    t0: float
    t1: float
    p0: np.ndarray
    p1: np.ndarray
    yaw0: float
    yaw1: float
    apex: float


@dataclass
class _PelvisKey:
    t: float
    xy: np.ndarray
    z: float | None          # None: automatic height above the reference foot
    rpy: np.ndarray
    ref: str                 # 'left' | 'right' | 'both' (for automatic height)
    land: bool = False       # height reaches this key with a landing profile (sharp deceleration)


@dataclass
class Plan:
    """Per-frame targets (T frames) and ground truth."""

    fps: float
    pelvis_pos: np.ndarray   # (T, 3)
    pelvis_rpy: np.ndarray   # (T, 3)
    foot_pos: np.ndarray     # (2, T, 3) sole points
    foot_yaw: np.ndarray     # (2, T)
    foot_pitch: np.ndarray   # (2, T) toe-down pitch (heel rise) of swinging feet, 0 in stance
    stance: np.ndarray       # (2, T) bool: foot planted (not swinging)
    contacts: list = field(default_factory=list)  # ground-truth contact spans (dicts)

    @property
    def num_frames(self) -> int:
        return self.pelvis_pos.shape[0]

    def targets(self) -> list[IKTarget]:
        return [IKTarget(self.pelvis_pos[i], quat_from_rpy(*self.pelvis_rpy[i]),
                         self.foot_pos[:, i], self.foot_yaw[:, i],
                         foot_pitch=self.foot_pitch[:, i],
                         foot_weight=np.where(self.stance[:, i], 100.0, 1.0)) for i in range(self.num_frames)]


class Timeline:
    """Script of steps, shifts and holds starting from a double stance.

    `left`, `right`: initial sole points (3,); `yaw`: initial heading of feet and pelvis.
    `pelvis_height`: standing height of the pelvis above the soles.
    """

    def __init__(self, terrain: Terrain, left, right, yaw: float = 0.0,
                 pelvis_height: float = 0.75, fps: float = FPS, clearance: float = 0.07,
                 lean: float = 0.06, toe_off: float = 0.3):
        self.terrain = terrain
        self.fps = fps
        self.h = pelvis_height
        self.clearance = clearance
        self.lean = lean
        self.toe_off = toe_off
        self.t = 0.0
        self.foot = [np.asarray(left, float).copy(), np.asarray(right, float).copy()]
        self.foot_yaw = [float(yaw), float(yaw)]
        self.swings: list[_Swing] = []
        mid = (self.foot[0] + self.foot[1]) / 2
        self.keys = [_PelvisKey(0.0, mid[:2] + _rot_z(yaw)[:2, :2] @ [-0.03, 0.0], None,
                                np.array([0.0, lean, yaw]), "both")]
        self.extra_contacts: list[dict] = []

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def side_index(side) -> int:
        return side if isinstance(side, int) else SIDES.index(side)

    def heading(self) -> float:
        return float(np.arctan2(np.sin(self.foot_yaw[0]) + np.sin(self.foot_yaw[1]),
                                np.cos(self.foot_yaw[0]) + np.cos(self.foot_yaw[1])))

    def _over(self, ref: str, frac: float, back: float = 0.03, fwd: float | None = None) -> np.ndarray:
        """Pelvis xy over a foot ('left'/'right') or the midpoint ('both'): `frac` of the way from
        the midpoint sideways, `fwd` (default `frac`) of the way along the heading."""
        mid = (self.foot[0] + self.foot[1])[:2] / 2
        yaw = self.heading()
        rot = _rot_z(yaw)[:2, :2]
        if ref == "both":
            xy = mid
        else:
            k = self.side_index(ref)
            local = rot.T @ (self.foot[k][:2] - mid)
            xy = mid + rot @ (local * [frac if fwd is None else fwd, frac])
        return xy + rot @ [-back, 0.0]

    # ------------------------------------------------------------------ script verbs
    def hold(self, duration: float) -> "Timeline":
        last = self.keys[-1]
        self.t += duration
        self.keys.append(_PelvisKey(self.t, last.xy.copy(), last.z, last.rpy.copy(), last.ref))
        return self

    def shift(self, over: str, duration: float = 0.45, frac: float = 0.8, back: float = 0.03,
              pitch: float | None = None, fwd: float | None = None) -> "Timeline":
        """Weight transfer: the pelvis moves over `over` ('left', 'right' or 'both')."""
        self.t += duration
        pitch = self.lean if pitch is None else pitch
        self.keys.append(_PelvisKey(self.t, self._over(over, frac, back, fwd), None,
                                    np.array([0.0, pitch, self.heading()]), over))
        return self

    def swing(self, side, target, yaw: float | None = None, duration: float = 0.7,
              clearance: float | None = None, carry: float | None = None,
              back: float = 0.03) -> "Timeline":
        """Lift `side`, move its sole point to `target` (3,), land and stop. The pelvis stays
        where it is, or with `carry` moves over the stance foot (`carry` of the way along the
        heading from the feet's midpoint, 0.8 sideways) while the foot swings."""
        k = self.side_index(side)
        target = np.asarray(target, float)
        yaw1 = self.foot_yaw[k] if yaw is None else float(yaw)
        p0 = self.foot[k].copy()
        under = self.terrain.max_height_along(p0, target, margin=FOOT_HALF_LENGTH + 0.01)
        apex = max(p0[2], target[2], under) + (self.clearance if clearance is None else clearance)
        self.swings.append(_Swing(k, self.t, self.t + duration, p0, target, self.foot_yaw[k], yaw1, apex))
        self.t += duration
        self.foot[k] = target.copy()
        self.foot_yaw[k] = yaw1
        stance = SIDES[1 - k]
        last = self.keys[-1]
        if carry is None:
            xy = last.xy.copy()
        else:
            self.foot[k] = p0  # pelvis placement relative to the support it stands on
            xy = self._over(stance, 0.8, back, carry)
            self.foot[k] = target.copy()
        self.keys.append(_PelvisKey(self.t, xy, None,
                                    np.array([0.0, last.rpy[1], self.heading()]), stance))
        return self

    def step(self, side, target, yaw: float | None = None, shift_duration: float = 0.45,
             swing_duration: float = 0.7, frac: float = 0.8, settle: float = 0.0,
             clearance: float | None = None, fwd: float | None = 0.5,
             carry: float | None = 0.9, back: float = 0.03) -> "Timeline":
        """Shift the weight onto the other foot (sideways `frac`, forward `fwd` of the way),
        then swing `side` to `target` while the pelvis finishes moving over the stance foot."""
        k = self.side_index(side)
        self.shift(SIDES[1 - k], shift_duration, frac, back=back, fwd=fwd)
        self.swing(side, target, yaw, swing_duration, clearance, carry=carry, back=back)
        if settle > 0:
            self.hold(settle)
        return self

    def pelvis_to(self, xyz, rpy, duration: float, land: bool = False) -> "Timeline":
        """Explicit pelvis pose at the end of `duration` (z absolute). With `land` the height
        follows `landing_profile` (late speed peak, sharp deceleration at the key: sitting down
        onto a seat) instead of min-jerk."""
        self.t += duration
        self.keys.append(_PelvisKey(self.t, np.asarray(xyz, float)[:2].copy(), float(xyz[2]),
                                    np.asarray(rpy, float).copy(), "both", land))
        return self

    def add_contact(self, link: str, support, t0: float, t1: float) -> None:
        self.extra_contacts.append({"link": link, "support": support, "t0": t0, "t1": t1})

    # ------------------------------------------------------------------ sampling
    def build(self) -> Plan:
        fps = self.fps
        T = int(round(self.t * fps)) + 1
        time = np.arange(T) / fps
        foot_pos = np.zeros((2, T, 3))
        foot_yaw = np.zeros((2, T))
        foot_pitch = np.zeros((2, T))
        stance = np.ones((2, T), bool)
        # feet: piecewise constant between swings
        for k in range(2):
            swings = sorted((s for s in self.swings if s.side == k), key=lambda s: s.t0)
            first = swings[0] if swings else None
            pos = (first.p0 if first else self.foot[k]).copy()
            yaw = first.yaw0 if first else self.foot_yaw[k]
            foot_pos[k] = pos
            foot_yaw[k] = yaw
            for s in swings:
                u = (time - s.t0) / (s.t1 - s.t0)
                during = (u > 0) & (u < 1)
                after = u >= 1
                xyz, yaw_s, pitch_s = self.swing_path(s, u[during])
                foot_pos[k, during] = xyz
                foot_yaw[k, during] = yaw_s
                foot_pitch[k, during] = pitch_s
                foot_pos[k, after] = s.p1
                foot_yaw[k, after] = s.yaw1
                stance[k, during] = False
        # pelvis keys: min-jerk between consecutive keys
        key_t = np.array([k.t for k in self.keys])
        pel_xy = np.zeros((T, 2))
        pel_rpy = np.zeros((T, 3))
        pel_z = np.zeros(T)
        key_z = []
        for key in self.keys:
            if key.z is not None:
                key_z.append(key.z)
                continue
            i = min(int(round(key.t * fps)), T - 1)
            if key.ref == "both":
                ref = min(foot_pos[0, i, 2], foot_pos[1, i, 2])
            else:
                ref = foot_pos[self.side_index(key.ref), i, 2]
            key_z.append(ref + self.h)
        for j in range(len(self.keys) - 1):
            a, b = self.keys[j], self.keys[j + 1]
            sel = (time >= a.t) & (time <= b.t + 1e-9)
            u = (time[sel] - a.t) / max(b.t - a.t, 1e-9)
            s = min_jerk(u)[:, None]
            sz = landing_profile(u, 5.0, 2.0) if b.land else s[:, 0]
            pel_xy[sel] = a.xy + (b.xy - a.xy) * s
            pel_rpy[sel] = a.rpy + (b.rpy - a.rpy) * s
            pel_z[sel] = key_z[j] + (key_z[j + 1] - key_z[j]) * sz
        if len(self.keys) == 1:
            pel_xy[:] = self.keys[0].xy
            pel_rpy[:] = self.keys[0].rpy
            pel_z[:] = key_z[0]
        last = time > key_t[-1]
        pel_xy[last], pel_rpy[last], pel_z[last] = self.keys[-1].xy, self.keys[-1].rpy, key_z[-1]
        pel_z = self._reach_limited(pel_xy, pel_z, pel_rpy, foot_pos, foot_yaw)
        plan = Plan(fps, np.column_stack([pel_xy, pel_z]), pel_rpy, foot_pos, foot_yaw, foot_pitch, stance)
        plan.contacts = self._contacts(plan)
        return plan

    def swing_timing(self, s: _Swing):
        """(h0, h1, ta, tb): horizontal min-jerk window [h0, h1] and the phase by which the foot
        must be at its apex (ta, set by the first obstacle above the lift-off height) and after
        which it may descend (tb, set by the last obstacle above the landing height)."""
        grid = np.linspace(0.0, 1.0, 101)
        xy = s.p0[:2] + (s.p1[:2] - s.p0[:2]) * grid[:, None]
        H = self.terrain.support_height(xy, margin=FOOT_HALF_LENGTH + 0.015)
        above0 = np.flatnonzero(H > s.p0[2] + 0.005)
        above1 = np.flatnonzero(H > s.p1[2] + 0.005)
        s_in = grid[above0[0]] if len(above0) else 1.0
        s_out = grid[above1[-1]] if len(above1) else 0.0
        best, best_cost = (0.05, 0.8, 0.4, 0.5), np.inf
        u = np.linspace(0.0, 1.0, 201)
        for h0 in np.arange(0.0, 0.45, 0.025):
            for h1 in np.arange(0.55, 0.951, 0.025):
                sh = min_jerk((u - h0) / (h1 - h0))
                ta = max(0.3, float(u[np.searchsorted(sh, s_in - 1e-9)]) if s_in < 1 else 0.4)
                ta = min(ta, 0.4) if s_in >= 1 else ta
                if s_in < 1 and np.interp(ta, u, sh) > s_in + 1e-6:
                    continue
                idx = np.flatnonzero(sh <= s_out + 1e-9)
                tb = float(u[idx[-1]]) if s_out > 0 else 0.0
                tb = max(tb, ta, 0.45)
                if tb > 0.65 + 1e-9:
                    continue
                cost = (h0 - 0.05) ** 2 + (h1 - 0.8) ** 2
                if cost < best_cost:
                    best, best_cost = (h0, h1, ta, tb), cost
        return best

    def swing_path(self, s: _Swing, u: np.ndarray):
        """Sole point (N, 3), yaw (N,) and pitch (N,) of swing `s` at phases `u` in (0, 1).

        The heel rises first (toe-off: the foot pitches toes-down by up to `self.toe_off` rad
        while the toe stays above its support), the foot is flat again by the apex."""
        h0, h1, ta, tb = self.swing_timing(s)
        t_peak = 0.18
        # toes-down pitch peaks early (heel rise while the toe leaves its support) and is back to
        # flat by the apex, so the toes never dip towards an edge ahead
        t_flat = max(ta, t_peak + 0.15)
        pitch = self.toe_off * np.where(u < t_peak, min_jerk(u / t_peak),
                                        1.0 - min_jerk((u - t_peak) / (t_flat - t_peak)))
        horiz = min_jerk((u - h0) / (h1 - h0))
        rise = min_jerk(u / ta)
        fall = landing_profile((u - tb) / (1.0 - tb))
        z_up = s.p0[2] + (s.apex - s.p0[2]) * rise
        z = np.where(u < tb, z_up, s.apex + (s.p1[2] - s.apex) * fall)
        lift = np.where(u < tb, s.p0[2], s.p1[2]) + TOE_REACH * np.sin(pitch) + 0.004
        z = np.maximum(z, np.where((u > 0.02) & (u < 0.98), lift, z))
        xy = s.p0[:2] + (s.p1[:2] - s.p0[:2]) * horiz[:, None]
        return np.column_stack([xy, z]), s.yaw0 + (s.yaw1 - s.yaw0) * horiz, pitch

    def _reach_limited(self, xy, z, rpy, foot_pos, foot_yaw, reach: float = LEG_REACH) -> np.ndarray:
        """Lower the pelvis (smoothly) wherever a hip would be farther than `reach` from its ankle."""
        T = len(z)
        deficit = np.zeros(T)
        for k in range(2):
            for i in range(T):
                R = _rpy_mat(*rpy[i])
                hip_off = R @ HIP_OFFSET[k]
                ankle = foot_pos[k, i] + _rot_z(foot_yaw[k, i]) @ ANKLE_FROM_SOLE
                dxy = np.linalg.norm(xy[i] + hip_off[:2] - ankle[:2])
                zmax = ankle[2] + np.sqrt(max(reach ** 2 - dxy ** 2, 0.0)) - hip_off[2]
                deficit[i] = max(deficit[i], z[i] - zmax)
        if deficit.max() <= 0:
            return z
        width = int(0.12 * self.fps)
        grown = maximum_filter1d(deficit, size=2 * width + 1, mode="nearest")
        smooth = gaussian_filter1d(grown, sigma=width / 3.0, mode="nearest", truncate=3.0)
        return z - np.maximum(smooth, deficit)

    def _contacts(self, plan: Plan) -> list[dict]:
        out = []
        for k in range(2):
            st = plan.stance[k]
            edges = np.flatnonzero(np.diff(np.concatenate([[0], st.astype(int), [0]])))
            for a, b in zip(edges[::2], edges[1::2]):
                p = plan.foot_pos[k, a]
                out.append({"link": f"{SIDES[k]}_foot", "support": self.support_of(p),
                            "first_frame": int(a), "last_frame": int(b - 1),
                            "sole_height": float(p[2])})
        for c in self.extra_contacts:
            out.append({"link": c["link"], "support": c["support"],
                        "first_frame": int(round(c["t0"] * self.fps)),
                        "last_frame": int(round(c["t1"] * self.fps))})
        return out

    def support_of(self, p, tol: float = 1e-6):
        """Index of the box whose top carries sole point `p`, or 'floor'."""
        for i, box in enumerate(self.terrain.boxes):
            if abs(box.top_face_height() - p[2]) < tol and box.contains_xy(p[:2])[0]:
                return i
        return "floor"
