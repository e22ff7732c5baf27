"""Foot-contact statistics of a clip, computed the same way on real and synthetic motion.

They say how realistic a synthetic clip is (`benchmarks/artefact_stats.py` prints them for the
real stair clips beside the synthetic families, with and without artefacts). All figures come
from the sole points (`check.sole_points`, the bottom of each foot under its centre) of the
clip at 50 fps:

- a *stance* is a run of frames where a sole moves slower than `STANCE_SPEED` (0.25 m/s, the
  rule `supports.json` of the real stair clips was made with) lasting >= `MIN_STANCE` (0.1 s);
- stance figures: duration, height drift (peak-to-peak sole height over the stance), skate
  (largest horizontal distance from the stance's first position), offset (sole height minus the
  true top under it, when the surface is known; with the lowest point of each foot's collision
  proxies given, also `low_offset`, that point's median height over the top: a pitched foot
  resting on its toe or heel floats at its centre but not there);
- landing figures: peak deceleration of the sole speed over the `LANDING_WINDOW` (0.2 s) before
  a stance starts, the peak upward acceleration of the sole height over that window (the normal
  deceleration a contact detector looks for: the planner's landings have a sharp one, real feet
  glide), and the sole speed 0.1 s before the stance;
- jitter: RMS of the sole height minus its 9-frame quadratic Savitzky-Golay smoothing, during
  stances (marker noise after retargeting);
- cadence: distinct support levels stood on per second while climbing (first landing on the
  lowest raised level to first landing on the highest).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

STANCE_SPEED = 0.25      # m/s
MIN_STANCE = 0.1         # s
LANDING_WINDOW = 0.2     # s
LEVEL_GAP = 0.03         # m: stances whose surfaces differ by less are on one level


@dataclass(frozen=True)
class Stance:
    foot: int
    first: int
    last: int          # inclusive


def stances(soles: np.ndarray, fps: float, speed: float = STANCE_SPEED, min_len: float = MIN_STANCE) -> list[Stance]:
    """Stances of both feet from sole points (T, 2, 3), ordered by start frame."""
    v = np.linalg.norm(savgol_filter(soles, 5, 2, deriv=1, delta=1 / fps, axis=0), axis=-1)
    out = []
    for k in range(soles.shape[1]):
        slow = np.concatenate([[False], v[:, k] < speed, [False]])
        edges = np.flatnonzero(np.diff(slow.astype(int)))
        for a, b in zip(edges[::2], edges[1::2]):
            if (b - a) / fps >= min_len:
                out.append(Stance(k, int(a), int(b - 1)))
    return sorted(out, key=lambda s: (s.first, s.foot))


def surface_under(xy: np.ndarray, supports: list[dict], floor_z: float) -> np.ndarray:
    """Top height under each xy (N, 2): the highest support (dicts with `center`, `half_size`,
    `quat` w x y z yaw-only, `top`) whose footprint contains it, else the floor."""
    out = np.full(len(xy), float(floor_z))
    for s in supports:
        w, x, y, z = s["quat"]
        yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        c, si = np.cos(yaw), np.sin(yaw)
        d = xy - np.asarray(s["center"][:2])
        local = np.column_stack([c * d[:, 0] + si * d[:, 1], -si * d[:, 0] + c * d[:, 1]])
        inside = (np.abs(local) <= np.asarray(s["half_size"][:2])).all(axis=1)
        out[inside] = np.maximum(out[inside], float(s["top"]))
    return out


def terrain_supports(terrain) -> list[dict]:
    """A synthetic `Terrain`'s boxes as `surface_under` support dicts (untouched boxes dropped)."""
    untouched = set(terrain.meta.get("untouched", []))
    return [{"center": list(b.center), "half_size": list(b.half_size), "quat": list(b.quat),
             "top": b.top_face_height()} for i, b in enumerate(terrain.boxes) if i not in untouched]


def clip_statistics(qpos: np.ndarray, fps: float, supports: list[dict] | None = None,
                    floor_z: float = 0.0, lowest: np.ndarray | None = None) -> dict:
    """Per-clip lists of stance / landing figures (see the module doc) and scalar summaries.
    `lowest` (T, 2): height of the lowest point of each foot's (left, right) collision proxies."""
    from terrainforge.synth.check import sole_points
    soles = sole_points(np.asarray(qpos, float)).transpose(1, 0, 2)     # (T, 2, 3)
    sts = stances(soles, fps)
    vel = savgol_filter(soles, 5, 2, deriv=1, delta=1 / fps, axis=0)
    speed = np.linalg.norm(vel, axis=-1)
    dspeed = np.gradient(speed, 1 / fps, axis=0)
    smooth = savgol_filter(soles[..., 2], 9, 2, axis=0)
    accel_z = savgol_filter(soles[..., 2], 7, 2, deriv=2, delta=1 / fps, axis=0)
    dur, drift, skate, offset, decel, pre_speed, jitter, levels = [], [], [], [], [], [], [], []
    vdecel, low_offset = [], []
    w = int(round(LANDING_WINDOW * fps))
    for s in sts:
        p = soles[s.first:s.last + 1, s.foot]
        dur.append((s.last - s.first + 1) / fps)
        drift.append(float(np.ptp(p[:, 2])))
        skate.append(float(np.linalg.norm(p[:, :2] - p[0, :2], axis=1).max()))
        jitter.extend(soles[s.first:s.last + 1, s.foot, 2] - smooth[s.first:s.last + 1, s.foot])
        if supports is not None:
            top = surface_under(p[:, :2], supports, floor_z)
            offset.append(float(np.median(p[:, 2] - top)))
            if lowest is not None:
                low_offset.append(float(np.median(lowest[s.first:s.last + 1, s.foot] - top)))
            levels.append((s.first, float(np.median(top))))
        if s.first >= w:
            decel.append(float(-dspeed[s.first - w:s.first + 1, s.foot].min()))
            vdecel.append(float(accel_z[s.first - w:s.first + 1, s.foot].max()))
            pre_speed.append(float(speed[s.first - int(round(0.1 * fps)), s.foot]))
    out = {"stance_s": dur, "drift": drift, "skate": skate, "offset": offset, "low_offset": low_offset, "landing_decel": decel, "landing_vdecel": vdecel,
           "pre_landing_speed": pre_speed, "jitter_rms": float(np.sqrt(np.mean(np.square(jitter)))) if jitter else float("nan"),
           "cadence": _cadence(levels, floor_z, fps), "min_sole": float(soles[..., 2].min() - floor_z)}
    return out


def _cadence(levels: list[tuple[int, float]], floor_z: float, fps: float) -> float:
    """Distinct raised levels per second between the first landing on the lowest raised level
    and the first landing on the highest (NaN with fewer than two levels)."""
    raised = [(f, z) for f, z in levels if z > floor_z + LEVEL_GAP]
    if not raised:
        return float("nan")
    first: list[tuple[float, int]] = []   # (level height, first frame)
    for f, z in raised:
        for i, (lz, lf) in enumerate(first):
            if abs(lz - z) < LEVEL_GAP:
                first[i] = (lz, min(lf, f))
                break
        else:
            first.append((z, f))
    if len(first) < 2:
        return float("nan")
    first.sort()
    span = (first[-1][1] - first[0][1]) / fps
    return float((len(first) - 1) / span) if span > 0 else float("nan")


def summarize(per_clip: list[dict]) -> dict[str, float]:
    """Pooled medians / percentiles over clips, the figures the comparison table shows."""
    def pool(key):
        return np.array([v for c in per_clip for v in c[key]], float)

    def q(a, p):
        return float(np.percentile(a, p)) if len(a) else float("nan")
    dur, drift, skate, off = pool("stance_s"), pool("drift"), pool("skate"), pool("offset")
    dec, pre, vdec = pool("landing_decel"), pool("pre_landing_speed"), pool("landing_vdecel")
    low = np.array([v for c in per_clip for v in c.get("low_offset", [])], float)
    cad = np.array([c["cadence"] for c in per_clip], float)
    return {"stances": int(len(dur)), "stance_s_p50": q(dur, 50), "drift_p50": q(drift, 50), "drift_p90": q(drift, 90),
            "skate_p50": q(skate, 50), "skate_p90": q(skate, 90),
            "abs_offset_p50": q(np.abs(off), 50), "abs_offset_p90": q(np.abs(off), 90),
            "offset_p10": q(off, 10), "offset_p90": q(off, 90),
            "abs_low_offset_p50": q(np.abs(low), 50), "abs_low_offset_p90": q(np.abs(low), 90),
            "low_offset_p10": q(low, 10),
            "landing_decel_p50": q(dec, 50), "landing_decel_p90": q(dec, 90),
            "landing_vdecel_p50": q(vdec, 50), "landing_vdecel_p90": q(vdec, 90), "pre_landing_speed_p50": q(pre, 50),
            "jitter_rms": float(np.nanmedian([c["jitter_rms"] for c in per_clip])),
            "cadence": float(np.nanmedian(cad)) if np.isfinite(cad).any() else float("nan")}
