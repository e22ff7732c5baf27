"""Compiled per-sample loops of the contact stage (numba).

Why compiled: a contact ends at the first frame after its start that drifts or slides too far, and
the next contact of that sample may start only there, so the state machine is sequential along
each sample's frames and cannot be written as one array program; the onset terms are elementwise
but build a dozen (T, K) temporaries per proxy in numpy. The kernels repeat the numpy code's
float32 arithmetic operation for operation (products and sums in the same order, no fused
multiply-add, thresholds rounded to the arrays' dtype as numpy rounds a Python float compared with
a float32 array), so their results are bit-identical to it; `tests/test_kernels.py` checks that
against the array program on constructed trajectories. They are compiled once and cached beside
this module; a fresh process loads them on first use (about 0.4 CPU-s).

Where a kernel replaces a numpy reduction it adds in numpy's order (a mean over a leading axis
frame after frame; np.add.reduceat a span's first row plus numpy's pairwise sum of the rest;
einsum from zero, term by term), and where it computes what a float32 matrix product gave
(`contact._at`) it fuses each row's products into one running sum as OpenBLAS's sgemm kernels do
(`llvm.fma`); the tests compare with numpy and BLAS on this machine, so a library that sums
another way fails them instead of changing results silently.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def _fma32(typingctx, a, b, c):
    """float32 a * b + c rounded once (LLVM's fma): the step of the float32 matrix products
    (OpenBLAS's sgemm kernels accumulate with fused multiply-adds)."""
    sig = types.float32(types.float32, types.float32, types.float32)

    def codegen(context, builder, signature, args):
        f = ir.FloatType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(f, [f, f, f]), "llvm.fma.f32")
        return builder.call(fn, args)
    return sig, codegen


@njit(cache=True, nogil=True, inline="always")
def _posed(pose, local, t, out):
    # out (3, K): the points `local` ((3, K): x, y, z rows) under the pose row t ((T, 12) float32:
    # position, row-major rotation) as `contact._at` computes them, one (3T, 4) @ (4, K) float32
    # product: the products of each row with (x, y, z, 1) fused into one running sum, term by term
    K = local.shape[1]
    for i in range(3):
        r0, r1, r2, o = pose[t, 3 + 3 * i], pose[t, 4 + 3 * i], pose[t, 5 + 3 * i], pose[t, i]
        for k in range(K):
            acc = r0 * local[0, k]
            acc = _fma32(r1, local[1, k], acc)
            acc = _fma32(r2, local[2, k], acc)
            out[i, k] = _fma32(o, np.float32(1.0), acc)


@njit(cache=True, nogil=True, inline="always")
def _still(v0, v1, v2, n0, n1, n2, still_n, still_t):
    # (tangential speed, whether the sample is still) from its velocity and normal
    v_n = (v0 * n0 + v1 * n1) + v2 * n2
    t0, t1, t2 = v0 - v_n * n0, v1 - v_n * n1, v2 - v_n * n2
    speed = np.sqrt((t0 * t0 + t1 * t1) + t2 * t2)
    return speed, (abs(v_n) < still_n) & (speed < still_t)


@njit(cache=True, nogil=True)
def _impact_within(start, measure, width, limit):
    # a still sample starts a contact when the maximum of its impact measure over the trailing
    # window [t - width + 1, t] (clamped at the first frame) exceeds the limit
    T, K = start.shape
    for t in range(T):
        for k in range(K):
            if start[t, k]:
                best = measure[t, k]
                for s in range(max(0, t - width + 1), t):
                    if measure[s, k] > best:
                        best = measure[s, k]
                start[t, k] = best > limit


@njit(cache=True, nogil=True)
def _onsets(vel, nrm, first, second, limits, width, still_n, still_t, alignment, zero):
    # component-major (T, 3, K) arrays: the inner loop over samples reads each component
    # contiguously (the layout `_at` computes them in), which the compiler vectorises
    T, K = vel.shape[0], vel.shape[2]
    start = np.empty((T, K), np.bool_)
    v_t = np.empty((T, K), vel.dtype)
    for t in range(T):
        for k in range(K):
            v_t[t, k], start[t, k] = _still(vel[t, 0, k], vel[t, 1, k], vel[t, 2, k], nrm[t, 0, k], nrm[t, 1, k],
                                            nrm[t, 2, k], still_n, still_t)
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
        _impact_within(start, measure, width, limit)
    return start, v_t


@njit(cache=True, nogil=True)
def _posed_onsets(vel_pose, acc_pose, local, nrm, limit, width, still_n, still_t, alignment, zero):
    # `_onsets` with one impact measure, the samples' velocities and accelerations computed from
    # their proxy's pose derivatives frame by frame instead of read from (T, 3, K) arrays
    T, K = nrm.shape[0], nrm.shape[2]
    start = np.empty((T, K), np.bool_)
    v_t = np.empty((T, K), np.float32)
    measure = np.empty((T, K), np.float32)
    row = np.empty((3, K), np.float32)
    for t in range(T):
        _posed(vel_pose, local, t, row)
        for k in range(K):
            v_t[t, k], start[t, k] = _still(row[0, k], row[1, k], row[2, k], nrm[t, 0, k], nrm[t, 1, k],
                                            nrm[t, 2, k], still_n, still_t)
        _posed(acc_pose, local, t, row)
        for k in range(K):
            a0, a1, a2 = row[0, k], row[1, k], row[2, k]
            n0, n1, n2 = nrm[t, 0, k], nrm[t, 1, k], nrm[t, 2, k]
            a_n = (a0 * n0 + a1 * n1) + a2 * n2
            aligned = -a_n >= alignment * np.sqrt((a0 * a0 + a1 * a1) + a2 * a2)
            measure[t, k] = -a_n if aligned else zero
    _impact_within(start, measure, width, limit)
    return start, v_t


def posed_onset_terms(vel_pose: np.ndarray, acc_pose: np.ndarray, local: np.ndarray, nrm: np.ndarray,
                      limit: float, width: int, still_normal: float, still_tangent: float,
                      alignment: float) -> tuple[np.ndarray, np.ndarray]:
    """`onset_terms` with one impact measure for the samples `local` (K, 3) of one proxy, from the
    proxy's pose derivatives (T, 12) (position, row-major rotation) rather than the samples'
    velocities and accelerations (T, K, 3), which are never held: the same float32 values as
    `contact._at` gives them (fused multiply-adds as in its matrix product; K >= 2, where
    numpy's product is a matrix product)."""
    if len(local) < 2:
        raise ValueError("posed onsets need two samples or more (one is a matrix-vector product)")
    f32 = np.float32
    return _posed_onsets(np.ascontiguousarray(vel_pose, f32), np.ascontiguousarray(acc_pose, f32),
                         np.ascontiguousarray(local.T, f32), component_major(nrm), f32(limit), int(width),
                         f32(still_normal), f32(still_tangent), f32(alignment), f32(0.0))


@njit(cache=True, nogil=True)
def _jitter_terms(raw_pose, local, smooth, vel, root_vel, nrm):
    # per sample the mean over frames of its squared residual along the normal (float64) and per
    # frame its normal velocity relative to the root's translation (float32), as the array
    # program computes them: einsum's products added component by component from zero, the mean
    # over frames added frame by frame (K >= 2), the raw positions as `contact._at` gives them
    T, K = smooth.shape[0], smooth.shape[2]
    mean_sq = np.zeros(K)
    v_n = np.empty((T, K), np.float32)
    raw = np.empty((3, K), np.float32)
    for t in range(T):
        _posed(raw_pose, local, t, raw)
        for k in range(K):
            r = 0.0
            v = np.float32(0.0)
            for i in range(3):
                n = nrm[t, i, k]
                r += np.float64(raw[i, k] - smooth[t, i, k]) * np.float64(n)
                v += (vel[t, i, k] - root_vel[t, i]) * n
            mean_sq[k] = r * r if t == 0 else mean_sq[k] + r * r
            v_n[t, k] = v
    for k in range(K):
        mean_sq[k] = mean_sq[k] / T
    return mean_sq, v_n


@njit(cache=True, nogil=True)
def _fell_beyond(v_n, bound, width):
    T, K = v_n.shape
    out = np.empty((T, K), np.bool_)
    for t in range(T):
        for k in range(K):
            best = v_n[t, k]
            for s in range(max(0, t - width + 1), t):
                if v_n[s, k] > best:
                    best = v_n[s, k]
            out[t, k] = np.float64(best - v_n[t, k]) > bound[k]
    return out


def fell_beyond(v_n: np.ndarray, bound: np.ndarray, width: int) -> np.ndarray:
    """(T, K) bool: the largest of v_n (T, K) over the trailing `width` frames (clamped at the
    first: scipy's maximum_filter1d with origin (width - 1) // 2, mode "nearest") less v_n now
    exceeds the sample's bound (K,) (float64)."""
    return _fell_beyond(np.ascontiguousarray(v_n), np.ascontiguousarray(bound, np.float64), int(width))


def jitter_terms(raw_pose: np.ndarray, local: np.ndarray, smooth: np.ndarray, vel: np.ndarray,
                 root_vel: np.ndarray, nrm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For `contact.beyond_jitter`, from the raw pose (T, 12) of the proxy carrying the samples
    `local` (K, 3, K >= 2) and their smoothed positions, velocities and normals (T, K, 3, float32)
    and the root's velocity (T, 1, 3): per sample the mean over frames of the squared residual
    (raw - smooth) along the normal, (K,) float64, and the normal velocity relative to the root
    (T, K) float32, bit for bit as its einsums and mean, without their (T, K, 3) temporaries."""
    if len(local) < 2:
        raise ValueError("jitter terms need two samples or more (numpy reduces one otherwise)")
    f32 = np.float32
    return _jitter_terms(np.ascontiguousarray(raw_pose, f32), np.ascontiguousarray(local.T, f32),
                         component_major(smooth), component_major(vel),
                         np.ascontiguousarray(root_vel.reshape(-1, 3), f32), component_major(nrm))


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
    # component-major (T, 3, K) in and out
    T, K = acc.shape[0], acc.shape[2]
    out = np.empty((T, 3, K), acc.dtype)
    local = np.empty(3)
    for t in range(T):
        o0, o1, o2 = smooth_pose[t, 0], smooth_pose[t, 1], smooth_pose[t, 2]
        for k in range(K):
            d0, d1, d2 = smooth[t, 0, k] - o0, smooth[t, 1, k] - o1, smooth[t, 2, k] - o2
            for i in range(3):          # R^T (p - o): rotation rows j = 0, 1, 2 of column i
                local[i] = (smooth_pose[t, 3 + i] * d0 + smooth_pose[t, 6 + i] * d1) + smooth_pose[t, 9 + i] * d2
            for i in range(3):
                row = 3 + 3 * i
                rigid = acc_pose[t, i] + ((acc_pose[t, row] * local[0] + acc_pose[t, row + 1] * local[1])
                                          + acc_pose[t, row + 2] * local[2])
                out[t, i, k] = acc[t, i, k] - np.float32(rigid)
    return out


def relative_to_carrier(acc: np.ndarray, smooth: np.ndarray, smooth_pose: np.ndarray,
                        acc_pose: np.ndarray) -> np.ndarray:
    """(T, K, 3) accelerations `acc` of points `smooth` (both (T, K, 3), float32) less the
    acceleration the points would have if rigidly attached, at each frame, to the body whose
    smoothed pose and its second derivative are (T, 12) (position, row-major rotation); a view of
    a component-major (T, 3, K) array, as `contact._at` returns."""
    return _relative_to_carrier(component_major(acc), component_major(smooth),
                                np.ascontiguousarray(smooth_pose, np.float64),
                                np.ascontiguousarray(acc_pose, np.float64)).transpose(0, 2, 1)


@njit(cache=True, nogil=True)
def _pairwise_block(x, lo, n, i):
    # numpy's pairwise sum of at most 128 terms: a plain loop below 8, else eight interleaved
    # partial sums, combined as a tree, then the remainder
    if n < 8:
        res = 0.0
        for j in range(lo, lo + n):
            res += x[j, i]
        return res
    r0, r1, r2, r3 = x[lo, i], x[lo + 1, i], x[lo + 2, i], x[lo + 3, i]
    r4, r5, r6, r7 = x[lo + 4, i], x[lo + 5, i], x[lo + 6, i], x[lo + 7, i]
    j = 8
    while j < n - (n % 8):
        r0 += x[lo + j, i]
        r1 += x[lo + j + 1, i]
        r2 += x[lo + j + 2, i]
        r3 += x[lo + j + 3, i]
        r4 += x[lo + j + 4, i]
        r5 += x[lo + j + 5, i]
        r6 += x[lo + j + 6, i]
        r7 += x[lo + j + 7, i]
        j += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while j < n:
        res += x[lo + j, i]
        j += 1
    return res


@njit(cache=True, nogil=True)
def _pairwise(x, lo, n, i):
    """numpy's pairwise sum of x[lo:lo + n, i] (float64; its loop for a reduction along a strided
    axis): blocks of at most 128 terms, longer runs halved (at a multiple of 8) and the halves'
    sums added. Its recursion unrolled onto a stack (numba's cache does not keep recursive
    functions)."""
    if n <= 128:
        return _pairwise_block(x, lo, n, i)
    nodes = np.empty((128, 3), np.int64)      # (start, length, visited) of the pending halves
    sums = np.empty(128)
    top, depth = 0, 0
    nodes[0, 0], nodes[0, 1], nodes[0, 2] = lo, n, 0
    top = 1
    while top > 0:
        top -= 1
        a, m, seen = nodes[top, 0], nodes[top, 1], nodes[top, 2]
        if m <= 128:
            sums[depth] = _pairwise_block(x, a, m, i)
            depth += 1
        elif seen:
            depth -= 1
            sums[depth - 1] = sums[depth - 1] + sums[depth]
        else:
            half = m // 2
            half -= half % 8
            nodes[top, 2] = 1                   # revisit once both halves are summed
            nodes[top + 1, 0], nodes[top + 1, 1], nodes[top + 1, 2] = a + half, m - half, 0
            nodes[top + 2, 0], nodes[top + 2, 1], nodes[top + 2, 2] = a, half, 0
            top += 3
    return sums[0]


@njit(cache=True, nogil=True)
def _rest_means(pos, axis, offsets, s, cap, half, radius, min_cos, reach, pairwise):
    # per frame f the proxy's pose (pos, axis (F, 3)); per span p and sample k its axial
    # coordinate s and whether it lies on an end cap (P, K); the rest point of every (frame,
    # sample) pair as `contact._rest` computes it, summed over each span's frames as numpy's
    # reductions add them (`pairwise`: np.add.reduceat over a (F, 3) array, the first term then
    # the pairwise sum of the others; else a mean over the leading axis of (F, K, 3), frame
    # after frame) and divided by the span's length
    P, K = s.shape
    out = np.empty((P, K, 3))
    points = np.empty((len(pos), 3)) if pairwise else np.empty((0, 3))
    point = np.empty(3)
    for p in range(P):
        lo, hi = offsets[p], offsets[p + 1]
        for k in range(K):
            for f in range(lo, hi):
                px, py, pz = pos[f, 0], pos[f, 1], pos[f, 2]
                ax, ay, az = axis[f, 0], axis[f, 1], axis[f, 2]
                tilt = radius / max(np.sqrt(max(1.0 - az * az, 0.0)), min_cos)
                w = az + 1e-12
                sign = 1.0 if w > 0 else (-1.0 if w < 0 else 0.0)
                scale = sign * half
                lx, ly, lz = px - scale * ax, py - scale * ay, (pz - scale * az) - radius
                cx, cy, cz = px + ax * s[p, k], py + ay * s[p, k], pz + az * s[p, k]
                cz = cz - (radius if cap[p, k] else tilt)
                dx, dy = cx - lx, cy - ly
                if (np.sqrt(dx * dx + dy * dy) <= reach) and (lz < cz):
                    point[0], point[1], point[2] = lx, ly, lz
                else:
                    point[0], point[1], point[2] = cx, cy, cz
                for i in range(3):
                    if pairwise:
                        points[f, i] = point[i]
                    elif f == lo:
                        out[p, k, i] = point[i]
                    else:
                        out[p, k, i] += point[i]
            for i in range(3):
                if pairwise:
                    out[p, k, i] = points[lo, i] + _pairwise(points, lo + 1, hi - lo - 1, i)
                out[p, k, i] = out[p, k, i] / (hi - lo)
    return out


def rest_means(pos: np.ndarray, axis: np.ndarray, offsets: np.ndarray, local: np.ndarray, half: float,
               radius: float, min_cos: float, reach: float, pairwise: bool = False) -> np.ndarray:
    """(P, K, 3) mean over each span's frames (offsets (P + 1,) into the frames of pos and axis,
    the proxy's centre and axis (F, 3), float64) of the rest point of each sample (local (P, K, 3):
    the samples of each span) on a proxy of half-length `half` and `radius`: `contact.rest_points`
    for every (frame, sample) pair and numpy's mean over the frames, bit for bit, without the
    (F, K, 3) grid. The mean adds as `(F, K, 3).mean(axis=0)` does, or (`pairwise`, K = 1) as
    `np.add.reduceat` over the (F, 3) points."""
    if pairwise and local.shape[1] != 1:
        raise ValueError("the pairwise (reduceat) sums take one sample per span")
    s = np.clip(local[..., 2], -half, half)
    cap = np.abs(local[..., 2]) > half + 1e-9
    return _rest_means(np.ascontiguousarray(pos, np.float64), np.ascontiguousarray(axis, np.float64),
                       np.asarray(offsets, np.int64), np.ascontiguousarray(s, np.float64),
                       np.ascontiguousarray(cap), float(half), float(radius), float(min_cos), float(reach),
                       bool(pairwise))


@njit(cache=True, nogil=True)
def _span_means(x, ks, firsts, lasts):
    P = len(ks)
    out = np.empty((P, 3))
    column = np.empty((x.shape[0], 1))
    for p in range(P):
        k, a, b = ks[p], firsts[p], lasts[p]
        for i in range(3):
            for t in range(a, b + 1):
                column[t - a, 0] = np.float64(x[t, i, k])
            # np.add.reduceat: the span's first row, plus the pairwise sum of the others
            out[p, i] = (column[0, 0] + _pairwise(column, 1, b - a, 0)) / (b - a + 1)
    return out


def span_means(x: np.ndarray, ks: np.ndarray, firsts: np.ndarray, lasts: np.ndarray) -> np.ndarray:
    """(P, 3) float64 mean of x (T, K, 3) over each span's frames firsts..lasts (inclusive) in its
    column ks, bit for bit as np.add.reduceat(x[frames, column], ..., dtype=np.float64) / length
    adds a span's rows (its first, then numpy's pairwise sum of the rest), without gathering them."""
    return _span_means(component_major(x), np.asarray(ks, np.int64), np.asarray(firsts, np.int64),
                       np.asarray(lasts, np.int64))


@njit(cache=True, nogil=True)
def _span_medians(x, firsts, lasts):
    out = np.empty(len(firsts))
    for p in range(len(firsts)):
        part = np.sort(x[firsts[p]:lasts[p] + 1])
        n = len(part)
        # np.median: the middle value, or the mean of the two middle ones (their sum halved)
        out[p] = part[n // 2] if n % 2 else (part[n // 2 - 1] + part[n // 2]) / 2.0
    return out


def span_medians(x: np.ndarray, firsts: np.ndarray, lasts: np.ndarray) -> np.ndarray:
    """(P,) np.median of the float64 values x (T,) over each span firsts..lasts (inclusive; no
    NaN among them), without a Python call per span."""
    return _span_medians(np.ascontiguousarray(x, np.float64), np.asarray(firsts, np.int64),
                         np.asarray(lasts, np.int64))
