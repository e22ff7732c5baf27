"""Damped-least-squares whole-body inverse kinematics for the G1 (MuJoCo Jacobians).

Targets per frame (`IKTarget`): pelvis position and orientation; for each foot the position
of its *sole point* (`SOLE_OFFSET` in the ankle-roll frame: under the foot's centre, at the
bottom of the foot capsules) and its yaw with the sole flat (roll = pitch = 0); optionally the
palm sites' positions. A light posture term pulls the joints toward `nominal_qpos()`.

Each Gauss-Newton step solves the (nv x nv) normal equations of all stacked, weighted tasks
plus Levenberg damping, integrates on the configuration manifold (`mj_integratePos`) and keeps
the joints inside their limits with a small active set (joints at a limit that the step would
push further out are frozen and the step re-solved). `solve_trajectory` warm-starts each frame
from the previous solution, so a frame typically converges in 2-4 iterations (~1 ms).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from terrainforge.motion import G1_JOINT_NAMES
from terrainforge.robot import load_robot

SOLE_OFFSET = np.array([0.04, 0.0, -0.035])  # ankle-roll frame: below the foot's centre, at capsule bottom
FOOT_BODIES = ("left_ankle_roll_link", "right_ankle_roll_link")
PALM_SITES = ("left_palm", "right_palm")

# Nominal standing posture (joint order of G1_JOINT_NAMES): knees soft, arms relaxed.
_NOMINAL = {
    "hip_pitch_joint": -0.20, "knee_joint": 0.42, "ankle_pitch_joint": -0.22,
    "left_shoulder_pitch_joint": 0.25, "right_shoulder_pitch_joint": 0.25,
    "left_shoulder_roll_joint": 0.18, "right_shoulder_roll_joint": -0.18,
    "left_elbow_joint": 0.9, "right_elbow_joint": 0.9,
}


def nominal_joints() -> np.ndarray:
    q = np.zeros(len(G1_JOINT_NAMES))
    for i, name in enumerate(G1_JOINT_NAMES):
        for key, value in _NOMINAL.items():
            if name == key or name.endswith("_" + key) and key.count("_") == 1 or name[name.find("_") + 1:] == key:
                q[i] = value
    return q


def nominal_qpos(pelvis_z: float = 0.76) -> np.ndarray:
    return np.concatenate([[0.0, 0.0, pelvis_z, 1.0, 0.0, 0.0, 0.0], nominal_joints()])


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = np.cos(roll / 2), np.sin(roll / 2)
    cp, sp = np.cos(pitch / 2), np.sin(pitch / 2)
    cy, sy = np.cos(yaw / 2), np.sin(yaw / 2)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


@dataclass
class IKTarget:
    """One frame's targets. `palm_pos` rows that are NaN are not constrained."""

    pelvis_pos: np.ndarray             # (3,)
    pelvis_quat: np.ndarray            # (4,) w x y z
    foot_pos: np.ndarray               # (2, 3) sole points, left then right
    foot_yaw: np.ndarray               # (2,)
    palm_pos: np.ndarray | None = None  # (2, 3) or None
    foot_pitch: np.ndarray | None = None  # (2,) toe-down pitch of a swinging foot (0: sole flat)
    foot_weight: np.ndarray | None = None  # (2,) task-weight multipliers (planted feet >> swinging)


@dataclass
class IKWeights:
    """Task weights. Planted feet are hard constraints in practice (`foot_weight` 100 from the
    planner); where targets conflict (out of reach, joint limits) the pelvis and the swinging
    foot give way first."""

    pelvis_pos: float = 10.0
    pelvis_rot: float = 5.0
    foot_pos: float = 10.0
    foot_rot: float = 5.0
    palm_pos: float = 1.0
    posture_legs: float = 1e-6   # legs are fully determined by pelvis + feet: keep only for conditioning
    posture_upper: float = 1e-2  # waist and arms follow the nominal pose unless a palm target is set
    damping: float = 1e-6


class G1IK:
    """Whole-body IK on the G1. `model` defaults to `load_robot()`."""

    def __init__(self, model: mujoco.MjModel | None = None, weights: IKWeights | None = None,
                 max_iters: int = 40, tol: float = 2e-6, nominal: np.ndarray | None = None):
        self.model = model if model is not None else load_robot()
        self.data = mujoco.MjData(self.model)
        self.weights = weights or IKWeights()
        self.max_iters = max_iters
        self.tol = tol
        m = self.model
        self.nominal = nominal_qpos() if nominal is None else np.asarray(nominal, float)
        self.pelvis_id = m.body("pelvis").id
        self.foot_ids = [m.body(n).id for n in FOOT_BODIES]
        self.palm_ids = [m.site(n).id for n in PALM_SITES]
        names = [m.joint(i).name for i in range(1, m.njnt)]
        if tuple(names) != G1_JOINT_NAMES:
            raise ValueError("robot joints are not in the G1 order")
        self.lo = m.jnt_range[1:, 0].copy()
        self.hi = m.jnt_range[1:, 1].copy()
        # the active set's thresholds, computed once: beyond a limit, at a limit
        self._beyond = (self.lo - 1e-9, self.hi + 1e-9)
        self._at = (self.lo + 1e-6, self.hi - 1e-6)
        self._quat = (np.zeros(4), np.zeros(4))     # scratch of `_rot_err`
        w = self.weights
        leg = np.array(["hip" in n or "knee" in n or "ankle" in n for n in names])
        self.posture_w = np.concatenate([np.zeros(6), np.where(leg, w.posture_legs, w.posture_upper)])

    # ---------------------------------------------------------------- kinematics helpers
    def forward(self, qpos: np.ndarray) -> mujoco.MjData:
        self.data.qpos[:] = qpos
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        return self.data

    def sole_points(self, qpos: np.ndarray | None = None) -> np.ndarray:
        """(2, 3) world sole points (left, right) of `qpos` (or of the current data)."""
        d = self.forward(qpos) if qpos is not None else self.data
        return np.array([d.xpos[b] + d.xmat[b].reshape(3, 3) @ SOLE_OFFSET for b in self.foot_ids])

    def _rot_err(self, out: np.ndarray, target_quat, cur_quat) -> None:
        """World-frame rotation vector taking cur to target, written into `out` (3,)."""
        neg, dq = self._quat
        mujoco.mju_negQuat(neg, cur_quat)
        mujoco.mju_mulQuat(dq, target_quat, neg)
        mujoco.mju_quat2Vel(out, dq, 1.0)

    def _layout(self, t: IKTarget):
        """What a target's rows need that no iteration changes: (foot orientation targets, the
        palms it constrains, the weight of every row). Task order, 3 rows each: pelvis position,
        pelvis rotation, per foot position and rotation, then each constrained palm."""
        w = self.weights
        foot_quat, rows_w = [], [w.pelvis_pos, w.pelvis_rot]
        for k in range(2):
            pitch = 0.0 if t.foot_pitch is None else float(t.foot_pitch[k])
            foot_quat.append(quat_from_rpy(0.0, pitch, float(t.foot_yaw[k])))
            fw = 1.0 if t.foot_weight is None else float(t.foot_weight[k])
            rows_w += [w.foot_pos * fw, w.foot_rot * fw]
        palms = [] if t.palm_pos is None else [k for k in range(2) if np.all(np.isfinite(t.palm_pos[k]))]
        rows_w += [w.palm_pos] * len(palms)
        return foot_quat, palms, np.repeat(rows_w, 3)

    def _residuals(self, t: IKTarget, layout, J: np.ndarray, e: np.ndarray) -> None:
        """Fill the stacked task Jacobian `J` (rows, nv) and errors `e` (rows,) for the current
        data, in place (the solver's inner loop: no per-iteration stacking)."""
        m, d = self.model, self.data
        foot_quat, palms, _ = layout
        mujoco.mj_jacBody(m, d, J[0:3], J[3:6], self.pelvis_id)
        e[0:3] = t.pelvis_pos - d.xpos[self.pelvis_id]
        self._rot_err(e[3:6], t.pelvis_quat, d.xquat[self.pelvis_id])
        for k, b in enumerate(self.foot_ids):
            r = 6 + 6 * k
            point = d.xpos[b] + d.xmat[b].reshape(3, 3) @ SOLE_OFFSET
            mujoco.mj_jac(m, d, J[r:r + 3], J[r + 3:r + 6], point, b)
            e[r:r + 3] = t.foot_pos[k] - point
            self._rot_err(e[r + 3:r + 6], foot_quat[k], d.xquat[b])
        for j, k in enumerate(palms):
            r, s = 18 + 3 * j, self.palm_ids[k]
            mujoco.mj_jacSite(m, d, J[r:r + 3], None, s)
            e[r:r + 3] = t.palm_pos[k] - d.site_xpos[s]

    # ---------------------------------------------------------------- solver
    def solve(self, target: IKTarget, q0: np.ndarray | None = None, posture: np.ndarray | None = None):
        """Returns (qpos (36,), info dict with `iters`, `err` (max task error, m / rad)).

        Warm-starts from `q0`; if that does not converge (e.g. a knee stuck straight at its
        limit) it restarts from the nominal posture and keeps the better solution."""
        q, info = self._solve(target, q0, posture)
        if info["err"] > 1e-4 and q0 is not None:
            q2, info2 = self._solve(target, None, posture)
            info2["iters"] += info["iters"]
            if info2["err"] < info["err"]:
                return q2, info2
        return q, info

    def _step(self, H: np.ndarray, g: np.ndarray, diag: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The damped Gauss-Newton step, re-solved with the joints frozen that sit at a limit the
        step would push them further out of (a small active set, at most 3 passes)."""
        nv = self.model.nv
        free = None         # all free: the usual case, the same values as the reduced system, unindexed
        for _ in range(3):
            if free is None:
                dq = np.linalg.solve(H + np.diag(diag), g)
            else:
                dq = np.zeros(nv)
                dq[free] = np.linalg.solve(H[np.ix_(free, free)] + np.diag(diag[free]), g[free])
            dj, qj = dq[6:], q[7:]
            moved, down, up = qj + dj, dj < 0, dj > 0
            viol = ((moved < self._beyond[0]) & down) | ((moved > self._beyond[1]) & up)
            if not viol.any():
                break
            at_lim = viol & (((qj <= self._at[0]) & down) | ((qj >= self._at[1]) & up))
            if not at_lim.any():
                break
            free = np.ones(nv, bool) if free is None else free
            free[6:][at_lim] = False
        return dq

    def _solve(self, target: IKTarget, q0: np.ndarray | None = None, posture: np.ndarray | None = None):
        """Returns (qpos (36,), info dict with `iters`, `err` (max task error, m / rad))."""
        m = self.model
        q = (self.nominal if q0 is None else np.asarray(q0, float)).copy()
        q_nom = self.nominal if posture is None else np.asarray(posture, float)
        if q0 is None:
            q[:3] = target.pelvis_pos
            q[3:7] = target.pelvis_quat
        lam0 = self.weights.damping
        layout = self._layout(target)
        wv = layout[2]
        J, e = np.zeros((len(wv), m.nv)), np.zeros(len(wv))
        err = prev_err = np.inf
        it = 0
        for it in range(1, self.max_iters + 1):
            self.forward(q)
            self._residuals(target, layout, J, e)
            abs_e = np.abs(e)
            err = float(abs_e.max())
            groups = abs_e.reshape(-1, 3).max(axis=1)
            if err < self.tol:
                it -= 1
                break
            if it > 8 and err > 0.995 * prev_err:
                break
            prev_err = err
            JW = J.T * wv
            H = JW @ J
            g = JW @ e
            post = np.zeros(m.nv)
            post[6:] = q_nom[7:] - q[7:]
            g += self.posture_w * post
            diag = self.posture_w + lam0 + 1e-3 * float(e @ (wv * e))
            dq = self._step(H, g, diag, q)
            norm = math.sqrt(dq.dot(dq))     # what np.linalg.norm computes, without its overhead
            if norm > 0.5:
                dq *= 0.5 / norm
            mujoco.mj_integratePos(m, q, dq, 1.0)
            q[7:] = np.clip(q[7:], self.lo, self.hi)
        q[3:7] /= np.linalg.norm(q[3:7])
        # groups: pelvis pos, pelvis rot, left pos, left rot, right pos, right rot[, palms]
        return q, {"iters": it, "err": err, "foot_err": [max(groups[2], groups[3]), max(groups[4], groups[5])],
                   "pelvis_err": max(groups[0], groups[1])}

    def solve_trajectory(self, targets: list[IKTarget], q0: np.ndarray | None = None,
                         posture: np.ndarray | None = None):
        """Solve frame by frame, each warm-started from the previous one.

        `posture` may be (36,) or (T, 36). Returns (qpos (T, 36), errors (T,), iterations (T,)).
        """
        T = len(targets)
        out = np.zeros((T, self.model.nq))
        errs = np.zeros(T)
        iters = np.zeros(T, int)
        self.last_foot_err = np.zeros((2, T))
        self.last_pelvis_err = np.zeros(T)
        q = q0
        post = None if posture is None else np.asarray(posture, float)
        for i, t in enumerate(targets):
            pi = None if post is None else (post if post.ndim == 1 else post[i])
            q, info = self.solve(t, q, pi)
            out[i] = q
            errs[i] = info["err"]
            iters[i] = info["iters"]
            self.last_foot_err[:, i] = info["foot_err"]
            self.last_pelvis_err[i] = info["pelvis_err"]
        return out, errs, iters
