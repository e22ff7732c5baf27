"""Forward kinematics of a robot over many frames in one compiled call (numba).

Why compiled: replay and every stage that reads the collision proxies' poses need them at every
frame of a clip, and a Python loop of `mujoco.mj_kinematics` costs about 3 us of MuJoCo and as
much again of Python per frame (on a 5-minute clip, five passes over its 15k frames: 0.5 CPU-s of
the 3.3 s of replay and contact detection); forward kinematics vectorised over frames in numpy
was measured 3x slower than that loop. The kernel walks the body tree frame after frame, only the
bodies that carry the geoms and bodies asked for (and their ancestors).

It repeats MuJoCo 4.1's `mj_kinematics` (engine_core_smooth.c) operation for operation: the same
products and sums in the same order (`mju_mulQuat`, `mju_rotVecQuat`, `mju_mulMatVec3`,
`mju_quat2Mat`, `mju_axisAngle2Quat`, `mju_normalize4` and `mj_local2Global` as the engine
computes them, no fused multiply-adds), so its poses are bit-identical to MuJoCo's, signed zeros
included. That is checked twice: `tests/test_replay_kinematics.py` against `mj_kinematics` on the
G1 over random poses and real clips and on a model with every covered feature, and once per model
at run time (`BodyTree.of`: 16 random poses), so that a MuJoCo that computes another way makes
the replay fall back to the loop instead of changing results silently. The kernel covers what
robot models for motion retargeting use: a free-joint root, hinge joints, bodies without joints,
geoms in their body's frame or offset from it. Any other model (slide or ball joints, mocap
bodies, geoms placed in the inertial frame, sleeping) is replayed with the `mj_kinematics` loop
(`BodyTree.supported`, `BodyTree.why`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import mujoco
import numpy as np
from numba import njit

# mjtSameFrame: how a geom's frame relates to its body's
_SAME_NONE, _SAME_BODY, _SAME_BODYROT = 0, 1, 3
# joint kinds of a body in the kernel's tree: none, a free root, hinges
_NO_JOINT, _FREE, _HINGES = 0, 1, 2
_MINVAL = 1e-15                     # mjMINVAL


@dataclass(frozen=True)
class BodyTree:
    """What the kernel reads of an MjModel, copied once into plain arrays."""

    parent: np.ndarray          # (B,) int64, body_parentid
    kind: np.ndarray            # (B,) int64: _NO_JOINT, _FREE or _HINGES
    jnt_start: np.ndarray       # (B,) int64, body_jntadr
    jnt_count: np.ndarray       # (B,) int64, body_jntnum
    body_pos: np.ndarray        # (B, 3)
    body_quat: np.ndarray       # (B, 4)
    jnt_axis: np.ndarray        # (J, 3)
    jnt_pos: np.ndarray         # (J, 3)
    jnt_qadr: np.ndarray        # (J,) int64
    qpos0: np.ndarray           # (nq,)
    geom_body: np.ndarray       # (G,) int64
    geom_pos: np.ndarray        # (G, 3)
    geom_quat: np.ndarray       # (G, 4)
    geom_same: np.ndarray       # (G,) int64, geom_sameframe
    supported: bool             # whether the kernel replays this model exactly
    why: str                    # what it does not support ("" if supported)

    def needed(self, geoms: np.ndarray, bodies: np.ndarray) -> np.ndarray:
        """The bodies (ascending, the world excluded) that place the given geoms and bodies: theirs
        and their ancestors."""
        need = np.zeros(len(self.parent), bool)
        for b in np.concatenate([self.geom_body[geoms], bodies]):
            while b > 0 and not need[b]:
                need[b] = True
                b = self.parent[b]
        return np.flatnonzero(need)

    @classmethod
    def of(cls, model: mujoco.MjModel) -> "BodyTree":
        why = _unsupported(model)
        nb = model.nbody
        kind = np.full(nb, _NO_JOINT, np.int64)
        for b in range(1, nb):
            n, a = model.body_jntnum[b], model.body_jntadr[b]
            if n == 1 and model.jnt_type[a] == mujoco.mjtJoint.mjJNT_FREE:
                kind[b] = _FREE
            elif n:
                kind[b] = _HINGES
        f64 = lambda a: np.ascontiguousarray(a, dtype=np.float64)      # noqa: E731
        i64 = lambda a: np.ascontiguousarray(a, dtype=np.int64)        # noqa: E731
        tree = cls(parent=i64(model.body_parentid), kind=kind, jnt_start=i64(model.body_jntadr),
                   jnt_count=i64(model.body_jntnum), body_pos=f64(model.body_pos),
                   body_quat=f64(model.body_quat), jnt_axis=f64(model.jnt_axis).reshape(-1, 3),
                   jnt_pos=f64(model.jnt_pos).reshape(-1, 3), jnt_qadr=i64(model.jnt_qposadr),
                   qpos0=f64(model.qpos0), geom_body=i64(model.geom_bodyid),
                   geom_pos=f64(model.geom_pos).reshape(-1, 3),
                   geom_quat=f64(model.geom_quat).reshape(-1, 4),
                   geom_same=i64(model.geom_sameframe), supported=not why, why=why)
        if tree.supported and not _agrees(model, tree):
            tree = replace(tree, supported=False, why="results that differ from this MuJoCo's mj_kinematics")
        return tree


def _agrees(model: mujoco.MjModel, tree: BodyTree, poses: int = 16) -> bool:
    """Whether the kernel gives this MuJoCo's mj_kinematics poses bit for bit at random poses:
    roots anywhere, unnormalised root quaternions, any joint angles, and the model's own pose."""
    rng = np.random.default_rng(0)
    qpos = np.tile(model.qpos0, (poses, 1))
    for j in range(model.njnt):
        a = model.jnt_qposadr[j]
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            qpos[1:, a:a + 3] = rng.normal(size=(poses - 1, 3))
            qpos[1:, a + 3:a + 7] = rng.normal(size=(poses - 1, 4))
        else:
            qpos[1:, a] = rng.uniform(-np.pi, np.pi, poses - 1)
    geoms, bodies = np.arange(model.ngeom), np.arange(model.nbody)
    shapes = ((len(geoms), 3), (len(geoms), 9), (len(bodies), 3), (len(bodies), 9))
    got = [np.empty((n, poses, w)) for n, w in shapes]
    want = [np.empty_like(a) for a in got]
    _run(tree, qpos, np.arange(poses), geoms, bodies, *got)
    loop_kinematics(model, qpos, np.arange(poses), geoms, bodies, *want)
    return all(np.array_equal(a.view(np.int64), b.view(np.int64)) for a, b in zip(got, want))


def _unsupported(model: mujoco.MjModel) -> str:
    """What of the model the kernel does not replay ("" if nothing)."""
    for b in range(1, model.nbody):
        a, n = model.body_jntadr[b], model.body_jntnum[b]
        types = [int(model.jnt_type[j]) for j in range(a, a + n)]
        if mujoco.mjtJoint.mjJNT_FREE in types and n != 1:
            return "a free joint with other joints in its body"
        for t in types:
            if t not in (mujoco.mjtJoint.mjJNT_FREE, mujoco.mjtJoint.mjJNT_HINGE):
                return f"a {mujoco.mjtJoint(t).name} joint"
    if model.nmocap:
        return "mocap bodies"
    sleep = getattr(mujoco.mjtEnableBit, "mjENBL_SLEEP", None)
    if sleep is not None and model.opt.enableflags & sleep:
        return "sleeping bodies"
    same = set(int(s) for s in model.geom_sameframe)
    if same - {_SAME_NONE, _SAME_BODY, _SAME_BODYROT}:
        return "geoms in their body's inertial frame"
    return ""


_TREES: dict = {}


def body_tree(model: mujoco.MjModel) -> BodyTree:
    """`BodyTree.of(model)`, read once per model."""
    hit = _TREES.get(id(model))
    if hit is None or hit[0] is not model:
        if len(_TREES) >= 8:
            _TREES.clear()
        hit = _TREES[id(model)] = (model, BodyTree.of(model))
    return hit[1]


def kinematics(model: mujoco.MjModel, qpos: np.ndarray, frames: np.ndarray | None,
               geoms: np.ndarray, bodies: np.ndarray | None = None):
    """World poses at the frames (rows of qpos; None: all) of the given geoms and bodies (none):
    (geom_xpos (F, g, 3), geom_xmat (F, g, 9), xpos (F, b, 3), xmat (F, b, 9)), float64, the
    values `mj_kinematics` writes into MjData bit for bit. Compiled for the models `BodyTree`
    supports, an `mj_kinematics` loop for the others."""
    qpos = np.ascontiguousarray(qpos, np.float64)
    frames = np.arange(len(qpos)) if frames is None else np.asarray(frames, np.int64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"kinematics: qpos must be (T, {model.nq}), got {qpos.shape}")
    if len(frames) and not (frames.min() >= -len(qpos) and frames.max() < len(qpos)):
        raise IndexError(f"kinematics: frames outside the {len(qpos)} rows of qpos")
    geoms = np.asarray(geoms, np.int64)
    bodies = np.zeros(0, np.int64) if bodies is None else np.asarray(bodies, np.int64)
    for name, index, n in (("geoms", geoms, model.ngeom), ("bodies", bodies, model.nbody)):
        if len(index) and not (index.min() >= 0 and index.max() < n):
            raise IndexError(f"kinematics: {name} outside the model's {n}")
    F = len(frames)
    # laid out geom-major (one geom's frames contiguous, what a stage holding some geoms' poses
    # keeps), returned as (F, g, ...) views
    gpos, gmat = np.empty((len(geoms), F, 3)), np.empty((len(geoms), F, 9))
    bpos, bmat = np.empty((len(bodies), F, 3)), np.empty((len(bodies), F, 9))
    tree = body_tree(model)
    if tree.supported:
        _run(tree, qpos, frames, geoms, bodies, gpos, gmat, bpos, bmat)
    else:
        loop_kinematics(model, qpos, frames, geoms, bodies, gpos, gmat, bpos, bmat)
    return gpos.transpose(1, 0, 2), gmat.transpose(1, 0, 2), bpos.transpose(1, 0, 2), bmat.transpose(1, 0, 2)


def _run(tree: BodyTree, qpos, frames, geoms, bodies, gpos, gmat, bpos, bmat) -> None:
    _forward(qpos, frames, tree.parent, tree.kind, tree.jnt_start, tree.jnt_count, tree.body_pos,
             tree.body_quat, tree.jnt_axis, tree.jnt_pos, tree.jnt_qadr, tree.qpos0, tree.geom_body,
             tree.geom_pos, tree.geom_quat, tree.geom_same, tree.needed(geoms, bodies), geoms, bodies,
             gpos, gmat, bpos, bmat)


def loop_kinematics(model, qpos, frames, geoms, bodies, gpos, gmat, bpos, bmat) -> None:
    """The same poses by one `mj_kinematics` call per frame (any model), into the given arrays
    ((g, F, 3), (g, F, 9), (b, F, 3), (b, F, 9))."""
    data = mujoco.MjData(model)
    q, step = data.qpos, mujoco.mj_kinematics
    gx, gm, bx, bm = data.geom_xpos, data.geom_xmat, data.xpos, data.xmat
    with_bodies = len(bodies) > 0
    for t, row in enumerate(qpos[frames]):
        q[:] = row
        step(model, data)
        gpos[:, t], gmat[:, t] = gx[geoms], gm[geoms]
        if with_bodies:
            bpos[:, t], bmat[:, t] = bx[bodies], bm[bodies]


@njit(cache=True, nogil=True, inline="always")
def _normalize4(q0, q1, q2, q3):
    # mju_normalize4: the norm from pairwise sums of squares; scaled by its inverse unless it is
    # within mjMINVAL of 1; a null quaternion becomes the unit one
    norm = math.sqrt((q0 * q0 + q1 * q1) + (q2 * q2 + q3 * q3))
    if norm < _MINVAL:
        return 1.0, 0.0, 0.0, 0.0
    if abs(norm - 1.0) > _MINVAL:
        inv = 1.0 / norm
        return q0 * inv, q1 * inv, q2 * inv, q3 * inv
    return q0, q1, q2, q3


@njit(cache=True, nogil=True, inline="always")
def _mul_quat(a0, a1, a2, a3, b0, b1, b2, b3):
    # mju_mulQuat: a * b, each component as two pairs
    return ((a0 * b0 - a1 * b1) + (-a2 * b2 - a3 * b3),
            (a0 * b1 + a1 * b0) + (a2 * b3 - a3 * b2),
            (a0 * b2 - a1 * b3) + (a2 * b0 + a3 * b1),
            (a0 * b3 + a1 * b2) + (-a2 * b1 + a3 * b0))


@njit(cache=True, nogil=True, inline="always")
def _rot_vec_quat(v0, v1, v2, q0, q1, q2, q3):
    # mju_rotVecQuat: v + 2 q_xyz x (q_w v + q_xyz x v)
    t0 = q0 * v0 + q2 * v2 - q3 * v1
    t1 = q0 * v1 + q3 * v0 - q1 * v2
    t2 = q0 * v2 + q1 * v1 - q2 * v0
    return (v0 + 2 * (q2 * t2 - q3 * t1),
            v1 + 2 * (q3 * t0 - q1 * t2),
            v2 + 2 * (q1 * t1 - q2 * t0))


@njit(cache=True, nogil=True, inline="always")
def _quat2mat(out, q0, q1, q2, q3):
    # mju_quat2Mat into out[0:9]: the diagonal from pairs of squares, the rest doubled
    # differences and sums of products
    q00, q01, q02, q03 = q0 * q0, q0 * q1, q0 * q2, q0 * q3
    q11, q12, q13 = q1 * q1, q1 * q2, q1 * q3
    q22, q23, q33 = q2 * q2, q2 * q3, q3 * q3
    out[0] = (q00 - q22) + (q11 - q33)
    out[4] = (q00 + q22) - (q11 + q33)
    out[8] = (q00 - q22) - (q11 - q33)
    out[1] = 2 * (q12 - q03)
    out[2] = 2 * (q13 + q02)
    out[3] = 2 * (q12 + q03)
    out[5] = 2 * (q23 - q01)
    out[6] = 2 * (q13 - q02)
    out[7] = 2 * (q23 + q01)


@njit(cache=True, nogil=True, inline="always")
def _mul_mat_vec(m, v0, v1, v2):
    # mju_mulMatVec3 (m: 9 values, row-major): rows of m times v, added left to right
    return (m[0] * v0 + m[1] * v1 + m[2] * v2,
            m[3] * v0 + m[4] * v1 + m[5] * v2,
            m[6] * v0 + m[7] * v1 + m[8] * v2)


@njit(cache=True, nogil=True)
def _forward(qpos, frames, parent, kind, jnt_start, jnt_count, body_pos, body_quat, jnt_axis,
             jnt_pos, jnt_qadr, qpos0, geom_body, geom_pos, geom_quat, geom_same, needed, geoms,
             bodies, gpos, gmat, bpos, bmat):
    # `needed`: the bodies to place, ascending (every body after its parent, as MuJoCo orders
    # them), the world (0) excluded: those of the geoms and bodies asked for and their ancestors
    B = parent.shape[0]
    xpos = np.zeros((B, 3))
    xquat = np.zeros((B, 4))
    xmat = np.zeros((B, 9))
    xquat[0, 0] = 1.0
    xmat[0, 0] = xmat[0, 4] = xmat[0, 8] = 1.0
    for f in range(frames.shape[0]):
        row = frames[f]
        for n in range(needed.shape[0]):
            i = needed[n]
            if kind[i] == _FREE:
                a = jnt_qadr[jnt_start[i]]
                p0, p1, p2 = qpos[row, a], qpos[row, a + 1], qpos[row, a + 2]
                r0, r1, r2, r3 = _normalize4(qpos[row, a + 3], qpos[row, a + 4],
                                             qpos[row, a + 5], qpos[row, a + 6])
            else:
                p = parent[i]
                if p:
                    p0, p1, p2 = _mul_mat_vec(xmat[p], body_pos[i, 0], body_pos[i, 1], body_pos[i, 2])
                    p0 += xpos[p, 0]
                    p1 += xpos[p, 1]
                    p2 += xpos[p, 2]
                    r0, r1, r2, r3 = _mul_quat(xquat[p, 0], xquat[p, 1], xquat[p, 2], xquat[p, 3],
                                               body_quat[i, 0], body_quat[i, 1], body_quat[i, 2],
                                               body_quat[i, 3])
                else:
                    p0, p1, p2 = body_pos[i, 0], body_pos[i, 1], body_pos[i, 2]
                    r0, r1, r2, r3 = body_quat[i, 0], body_quat[i, 1], body_quat[i, 2], body_quat[i, 3]
                for j in range(jnt_start[i], jnt_start[i] + jnt_count[i]):
                    # a hinge: its anchor in the world, the rotation about its axis, then the
                    # position that keeps the anchor where it was
                    c0, c1, c2 = _rot_vec_quat(jnt_pos[j, 0], jnt_pos[j, 1], jnt_pos[j, 2], r0, r1, r2, r3)
                    c0 += p0
                    c1 += p1
                    c2 += p2
                    angle = qpos[row, jnt_qadr[j]] - qpos0[jnt_qadr[j]]
                    if angle == 0:
                        l0, l1, l2, l3 = 1.0, 0.0, 0.0, 0.0
                    else:
                        s = math.sin(angle * 0.5)
                        l0 = math.cos(angle * 0.5)
                        l1, l2, l3 = jnt_axis[j, 0] * s, jnt_axis[j, 1] * s, jnt_axis[j, 2] * s
                    r0, r1, r2, r3 = _mul_quat(r0, r1, r2, r3, l0, l1, l2, l3)
                    v0, v1, v2 = _rot_vec_quat(jnt_pos[j, 0], jnt_pos[j, 1], jnt_pos[j, 2], r0, r1, r2, r3)
                    p0, p1, p2 = c0 - v0, c1 - v1, c2 - v2
            r0, r1, r2, r3 = _normalize4(r0, r1, r2, r3)
            xquat[i, 0], xquat[i, 1], xquat[i, 2], xquat[i, 3] = r0, r1, r2, r3
            xpos[i, 0], xpos[i, 1], xpos[i, 2] = p0, p1, p2
            _quat2mat(xmat[i], r0, r1, r2, r3)
        for k in range(geoms.shape[0]):
            g = geoms[k]
            b = geom_body[g]
            same = geom_same[g]
            if same == _SAME_BODY:
                gpos[k, f, 0], gpos[k, f, 1], gpos[k, f, 2] = xpos[b, 0], xpos[b, 1], xpos[b, 2]
            else:
                p0, p1, p2 = _mul_mat_vec(xmat[b], geom_pos[g, 0], geom_pos[g, 1], geom_pos[g, 2])
                gpos[k, f, 0] = p0 + xpos[b, 0]
                gpos[k, f, 1] = p1 + xpos[b, 1]
                gpos[k, f, 2] = p2 + xpos[b, 2]
            if same == _SAME_NONE:
                r0, r1, r2, r3 = _mul_quat(xquat[b, 0], xquat[b, 1], xquat[b, 2], xquat[b, 3],
                                           geom_quat[g, 0], geom_quat[g, 1], geom_quat[g, 2], geom_quat[g, 3])
                _quat2mat(gmat[k, f], r0, r1, r2, r3)
            else:
                for c in range(9):
                    gmat[k, f, c] = xmat[b, c]
        for k in range(bodies.shape[0]):
            b = bodies[k]
            for c in range(3):
                bpos[k, f, c] = xpos[b, c]
            for c in range(9):
                bmat[k, f, c] = xmat[b, c]
