"""Compiled per-sample loops of the contact stage (numba).

Why compiled: a contact ends at the first frame after its start that drifts or slides too far, and
the next contact of that sample may start only there, so the state machine is sequential along
each sample's frames and cannot be written as one array program; the onset terms are elementwise
but build a dozen (T, K) temporaries per proxy in numpy. The kernels repeat the numpy code's
float32 arithmetic operation for operation (products and sums in the same order, no fused
multiply-add, thresholds rounded to the arrays' dtype as numpy rounds a Python float compared with
a float32 array), so their results are bit-identical to it; `tests/test_kernels.py` checks that
against the array program on constructed trajectories. They are compiled once and cached beside
this module; a fresh process loads them on first use (about 0.36 CPU-s).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _onsets(vel, nrm, first, second, limits, width, still_n, still_t, alignment, zero):
    # component-major (T, 3, K) arrays: the inner loop over samples reads each component
    # contiguously (the layout `_at` computes them in), which the compiler vectorises
    T, K = vel.shape[0], vel.shape[2]
    start = np.empty((T, K), np.bool_)
    v_t = np.empty((T, K), vel.dtype)
    for t in range(T):
        for k in range(K):
            v0, v1, v2 = vel[t, 0, k], vel[t, 1, k], vel[t, 2, k]
            n0, n1, n2 = nrm[t, 0, k], nrm[t, 1, k], nrm[t, 2, k]
            v_n = (v0 * n0 + v1 * n1) + v2 * n2
            t0, t1, t2 = v0 - v_n * n0, v1 - v_n * n1, v2 - v_n * n2
            speed = np.sqrt((t0 * t0 + t1 * t1) + t2 * t2)
            v_t[t, k] = speed
            start[t, k] = (abs(v_n) < still_n) & (speed < still_t)
    measure = np.empty((T, K), vel.dtype)
    for m in range(len(limits)):
        acc, limit = first if m == 0 else second, limits[m]
        for t in range(T):
            for k in range(K):
                a0, a1, a2 = acc[t, 0, k], acc[t, 1, k], acc[t, 2, k]
                n0, n1, n2 = nrm[t, 0, k], nrm[t, 1, k], nrm[t, 2, k]
                a_n = (a0 * n0 + a1 * n1) + a2 * n2
                aligned = -a_n >= alignment * np.sqrt((a0 * a0 + a1 * a1) + a2 * a2)
                measure[t, k] = -a_n if aligned else zero      # np.where(aligned, -a_n, 0.0)
        # the maximum over the trailing window [t - width + 1, t] (clamped at the first frame)
        for t in range(T):
            for k in range(K):
                if start[t, k]:
                    best = measure[t, k]
                    for s in range(max(0, t - width + 1), t):
                        if measure[s, k] > best:
                            best = measure[s, k]
                    start[t, k] = best > limit
    return start, v_t


def component_major(x: np.ndarray) -> np.ndarray:
    """A (T, K, 3) array as a C-contiguous (T, 3, K) one: free for what `_at` returns (its
    transpose), a copy otherwise."""
    return np.ascontiguousarray(x.transpose(0, 2, 1))


def onset_terms(vel: np.ndarray, nrm: np.ndarray, accs: tuple, limits: tuple, width: int,
                still_normal: float, still_tangent: float, alignment: float) -> tuple[np.ndarray, np.ndarray]:
    """(start allowed, tangential speed), both (T, K), from velocities and normals (T, K, 3) and the
    impact measures `accs` (each (T, K, 3)) with their thresholds: still now, and in every measure
    a deceleration along the normal above its threshold within the trailing `width` frames."""
    if not 1 <= len(accs) <= 2:
        raise ValueError(f"one or two impact measures, not {len(accs)}")
    dtype = vel.dtype.type
    # two array arguments, not a tuple: numba indexes a tuple only when its items share one
    # layout, and copying the measures to one layout costs more than the kernel
    first = component_major(accs[0])
    second = first if len(accs) == 1 else component_major(accs[-1])
    return _onsets(component_major(vel), component_major(nrm), first, second, np.array(limits, vel.dtype),
                   int(width), dtype(still_normal), dtype(still_tangent), dtype(alignment), dtype(0.0))


@njit(cache=True, nogil=True)
def _state_machine(smooth, start_ok, v_t, max_d2, slide):
    T, K = start_ok.shape
    ks, firsts, lasts = [], [], []
    for k in range(K):
        t = 0
        while t < T and not start_ok[t, k]:
            t += 1
        while t < T:
            x, y, z = smooth[t, k, 0], smooth[t, k, 1], smooth[t, k, 2]
            end = T
            for s in range(t + 1, T):
                dx, dy, dz = smooth[s, k, 0] - x, smooth[s, k, 1] - y, smooth[s, k, 2] - z
                if ((dx * dx + dy * dy) + dz * dz) > max_d2 or v_t[s, k] > slide:
                    end = s
                    break
            ks.append(k)
            firsts.append(t)
            lasts.append(end - 1)
            t = end
            while t < T and not start_ok[t, k]:
                t += 1
    return np.array(ks, np.int64), np.array(firsts, np.int64), np.array(lasts, np.int64)


def state_machine(smooth: np.ndarray, start_ok: np.ndarray, v_t: np.ndarray, max_displacement: float,
                  slide_speed: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contact spans as three (P,) int arrays (sample column, first frame, last frame inclusive),
    by column then start, from positions (T, K, 3), start tests (T, K) and tangential speeds (T, K):
    a contact starts at an allowed frame, anchors there, and ends at the first later frame that
    drifts more than `max_displacement` from the anchor or slides faster than `slide_speed`; the
    next one may start at that very frame."""
    dtype = smooth.dtype.type
    return _state_machine(smooth, np.ascontiguousarray(start_ok), v_t.astype(smooth.dtype, copy=False),
                          dtype(max_displacement ** 2), dtype(slide_speed))


@njit(cache=True, nogil=True)
def _relative_to_carrier(acc, smooth, smooth_pose, acc_pose):
    T, K = acc.shape[0], acc.shape[1]
    out = np.empty((T, K, 3), acc.dtype)
    local = np.empty(3)
    for t in range(T):
        o0, o1, o2 = smooth_pose[t, 0], smooth_pose[t, 1], smooth_pose[t, 2]
        for k in range(K):
            d0, d1, d2 = smooth[t, k, 0] - o0, smooth[t, k, 1] - o1, smooth[t, k, 2] - o2
            for i in range(3):          # R^T (p - o): rotation rows j = 0, 1, 2 of column i
                local[i] = (smooth_pose[t, 3 + i] * d0 + smooth_pose[t, 6 + i] * d1) + smooth_pose[t, 9 + i] * d2
            for i in range(3):
                row = 3 + 3 * i
                rigid = acc_pose[t, i] + ((acc_pose[t, row] * local[0] + acc_pose[t, row + 1] * local[1])
                                          + acc_pose[t, row + 2] * local[2])
                out[t, k, i] = acc[t, k, i] - np.float32(rigid)
    return out


def relative_to_carrier(acc: np.ndarray, smooth: np.ndarray, smooth_pose: np.ndarray,
                        acc_pose: np.ndarray) -> np.ndarray:
    """(T, K, 3) accelerations `acc` of points `smooth` (both (T, K, 3), float32) less the
    acceleration the points would have if rigidly attached, at each frame, to the body whose
    smoothed pose and its second derivative are (T, 12) (position, row-major rotation)."""
    return _relative_to_carrier(acc, smooth, np.ascontiguousarray(smooth_pose, np.float64),
                                np.ascontiguousarray(acc_pose, np.float64))
