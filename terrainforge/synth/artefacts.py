"""Real-motion artefacts put on a clean synthetic clip, so that the synthetic benchmark predicts
how the pipeline does on real retargeted motion.

The synthetic families are exact: planted soles lie on the true top within 0.1 mm and do not
move, swings land with a sharp deceleration, the clip is made at 50 fps and starts and ends
standing on the floor. Real retargeted clips (FIELD-NOTES "Real retargeted motion"; the
statistics of the CRISP stair clips, `benchmarks/artefact_stats.py`, docs/synth.md) differ in
each of the ways below. Each artefact is a small pure function of its inputs and a seeded
`numpy.random.Generator`; `apply_artefacts` chains them with the parameters of
`ArtefactParams` (defaults and ranges from the real clips' statistics).

| artefact | function | parameter (range) | physical reason |
|---|---|---|---|
| sole offset per stance | `stance_displacement` | `near` 0-0.02 m; `float_share` 0-1 of the stances `offset` 0-0.05 m off, `sink_share` 0-1 of those below | a contact-enforcing retargeter keeps the lowest point of the foot within about a centimetre of the surface (CRISP: median 0.5 cm), but some stances end up centimetres above or (other retargeters) below it |
| offset growing with height | `stance_displacement` | `height_scale` 0-0.1 | the human's and the G1's proportions differ, so a raised stance may be off by a share of its height |
| height drift in a stance | `stance_displacement` | `drift` 0.01-0.03 m | the retargeted ankle height follows the human's rolling foot (heel-to-toe) |
| foot skate | `stance_displacement` | `skate` 0.01-0.03 m | retargeting keeps the human's foot path, not a fixed contact point |
| smooth landing | `glide_landings` | `glide` 0-0.3 s (max; each landing draws U(0, glide)) | real feet often glide onto a tread; the planner's landings all end in one sharp deceleration |
| mocap jitter | `jitter` | `jitter` 0-4 mm, `joint_jitter` 0-0.01 rad | marker noise that the retargeter passes on |
| source frame rate | `through_loader` | `fps` 30 / 50 / 60 / 120 | clips arrive at their capture rate and are resampled to 50 fps by the loader |
| start on a tread | `start_on_support` | on / off | real stair clips begin on the first tread: the floor is never touched |
| end on a support | `end_on_support` | `end_after` 0.2-0.8 s | real clips often end seated or just standing on the box: the contact lasts to the last frame |

Every artefact that moves the feet is realized by whole-body IK (`realize_feet`): the pelvis
follows the mean vertical offset of the feet in stance (a leg cannot extend 5 cm from a bent
stance), the legs take the rest, arms and waist keep their joints.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np

from terrainforge.synth.plan import FPS

FEET = ("left_foot", "right_foot")
SOURCE_FPS = (30.0, 50.0, 60.0, 120.0)
MIN_FRAMES = 50       # frames (1 s) a cut clip keeps at least
# meta keys that hold frame indices (shifted / clipped by the truncations)
FRAME_KEYS = ("seated_frames", "lying_frames", "reclined_frames")


def _check(name: str, value: float, lo: float, hi: float) -> float:
    value = float(value)
    if not (np.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"ArtefactParams.{name} = {value} is outside [{lo}, {hi}]")
    return value


@dataclass(frozen=True)
class ArtefactParams:
    """Artefact magnitudes of one clip. Defaults: typical of the real stair clips; `sample`
    draws each in its range. Ranges are checked on entry (`ValueError` names the field)."""

    offset: float = 0.04        # m, max |sole offset| of a far-off stance (each draws U(offset_min, offset)); 0-0.05
    float_share: float = 0.2    # share of stances that are far off (the rest lie within `near`); 0-1
    near: float = 0.01          # m, max |offset| of the other stances (each draws U(-near, near)); 0-0.02
    offset_min: float = 0.0     # m; 0-offset
    sink_share: float = 0.25    # share of stances below the surface (the rest float); 0-1
    height_scale: float = 0.01  # offset added per metre of support height above the floor; 0-0.1
    drift: float = 0.02         # m, max height drift over a stance; 0-0.03
    skate: float = 0.025        # m, max horizontal slide over a stance; 0-0.03
    glide: float = 0.2          # s the last part of a swing is stretched over; 0-0.3
    jitter: float = 0.002       # m, RMS of root position noise; 0-0.004
    joint_jitter: float = 0.005  # rad, RMS of joint noise; 0-0.01
    fps: float = 30.0           # source frame rate, one of SOURCE_FPS
    start_on_support: bool = False
    end_on_support: bool = False
    end_after: float = 0.5      # s after the last landing on a raised support that the clip ends; 0.2-0.8

    RANGES = {"offset": (0.0, 0.05), "drift": (0.0, 0.03), "skate": (0.0, 0.03), "glide": (0.0, 0.3),
              "jitter": (0.0, 0.004), "joint_jitter": (0.0, 0.01), "sink_share": (0.0, 1.0), "height_scale": (0.0, 0.1),
              "end_after": (0.2, 0.8), "float_share": (0.0, 1.0), "near": (0.0, 0.02)}

    def __post_init__(self):
        for name, (lo, hi) in self.RANGES.items():
            _check(name, getattr(self, name), lo, hi)
        _check("offset_min", self.offset_min, 0.0, self.offset)
        if float(self.fps) not in SOURCE_FPS:
            raise ValueError(f"ArtefactParams.fps = {self.fps} is not one of {SOURCE_FPS}")

    @classmethod
    def sample(cls, rng: np.random.Generator, category: str = "") -> "ArtefactParams":
        """One clip's artefacts: magnitudes over their real ranges, a random source rate, and
        (half the stair clips) a start on the first tread, (half the clips) an end on a support."""
        return cls(offset=float(rng.uniform(0.03, 0.05)), offset_min=0.01, sink_share=float(rng.uniform(0.0, 0.3)),
                   float_share=float(rng.uniform(0.1, 0.3)), near=0.01, height_scale=float(rng.uniform(0.0, 0.02)),
                   drift=float(rng.uniform(0.01, 0.03)), skate=float(rng.uniform(0.015, 0.03)),
                   glide=float(rng.uniform(0.1, 0.3)), jitter=float(rng.uniform(0.0, 0.002)),
                   joint_jitter=float(rng.uniform(0.0, 0.003)), fps=float(rng.choice(SOURCE_FPS)),
                   start_on_support=bool(category == "stairs" and rng.random() < 0.5),
                   end_on_support=bool(rng.random() < 0.5), end_after=float(rng.uniform(0.2, 0.8)))

    def as_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}


# ----------------------------------------------------------------------------- stances
def soles(qpos: np.ndarray) -> np.ndarray:
    """(T, 2, 3) sole points (left, right) of each frame."""
    from terrainforge.synth.check import sole_points
    return sole_points(np.asarray(qpos, float)).transpose(1, 0, 2)


def foot_spans(contacts: list[dict], num_frames: int) -> list[list[tuple[int, int]]]:
    """Per foot (left, right) the sorted flat-sole stance spans (first, last) of `contacts`."""
    out: list[list[tuple[int, int]]] = [[], []]
    for c in contacts:
        if c.get("link") in FEET and not c.get("pivot"):
            a, b = int(c["first_frame"]), min(int(c["last_frame"]), num_frames - 1)
            if b >= a:
                out[FEET.index(c["link"])].append((a, b))
    return [sorted(s) for s in out]


def span_heights(contacts: list[dict], spans: list[list[tuple[int, int]]], terrain) -> list[list[float]]:
    """Per foot and span: the height above the floor of the box it stands on (0 on the floor)."""
    where = {}
    for c in contacts:
        if c.get("link") in FEET and c.get("support") != "floor" and not c.get("pivot"):
            box = terrain.boxes[int(c["support"])]
            where[(c["link"], int(c["first_frame"]))] = box.top_face_height() - terrain.floor_z
    return [[float(where.get((FEET[k], a), 0.0)) for a, _ in spans[k]] for k in range(2)]


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10 - 15 * u + 6 * u * u)


def _fill_between(values: np.ndarray, spans: list[tuple[int, int]]) -> None:
    """Blend `values` (T, d) smoothly (min-jerk) across the gaps between spans; constant before
    the first and after the last span."""
    T = len(values)
    if not spans:
        return
    values[:spans[0][0]] = values[spans[0][0]]
    values[spans[-1][1] + 1:] = values[spans[-1][1]]
    for (_, b), (c, _) in zip(spans[:-1], spans[1:]):
        if c - b > 1:
            u = _smoothstep(np.arange(1, c - b) / (c - b))[:, None]
            values[b + 1:c] = values[b] + (values[c] - values[b]) * u
    assert len(values) == T


def stance_displacement(spans: list[list[tuple[int, int]]], num_frames: int, rng: np.random.Generator,
                        offset: float = 0.04, offset_min: float = 0.0, sink_share: float = 0.25,
                        drift: float = 0.02, skate: float = 0.025, heights=None,
                        height_scale: float = 0.0, float_share: float = 1.0,
                        near: float = 0.0) -> tuple[np.ndarray, list[dict]]:
    """Sole displacement (T, 2, 3) per foot, and per stance what was drawn.

    Each stance k of each foot gets, with probability `float_share`, a vertical offset
    o_k = ±U(offset_min, offset) (below the surface with probability `sink_share`), otherwise
    o_k = U(-near, near) (the foot's lowest point kept near the surface), plus `height_scale` times the stance's support height
    above the floor (`heights`, per foot a list per span; default 0), a height drift d_k = U(0, drift) rising linearly over
    the stance from -d_k/2 to +d_k/2, and a skate s_k = U(0, skate) along a random horizontal
    direction, also linear from -s_k/2 to +s_k/2 (so the stance's mid frame is offset by o_k only
    and its peak-to-peak slide is s_k). Between stances the displacement blends min-jerk."""
    disp = np.zeros((num_frames, 2, 3))
    drawn = []
    for k, foot_spans_ in enumerate(spans):
        for j, (a, b) in enumerate(foot_spans_):
            if float_share >= 1.0 or rng.random() < float_share:
                o = float(rng.uniform(offset_min, offset)) * (-1.0 if rng.random() < sink_share else 1.0)
            else:
                o = float(rng.uniform(-near, near))
            o += height_scale * (0.0 if heights is None else float(heights[k][j]))
            d = float(rng.uniform(0.0, drift))
            s = float(rng.uniform(0.0, skate))
            heading = float(rng.uniform(-np.pi, np.pi))
            u = (np.arange(a, b + 1) - a) / max(b - a, 1) - 0.5
            disp[a:b + 1, k, 2] = o + d * u
            disp[a:b + 1, k, 0] = s * u * np.cos(heading)
            disp[a:b + 1, k, 1] = s * u * np.sin(heading)
            drawn.append({"foot": FEET[k], "first_frame": a, "last_frame": b, "offset": o, "drift": d,
                          "skate": s})
        _fill_between(disp[:, k], foot_spans_)
    return disp, drawn


def glide_landings(soles: np.ndarray, spans: list[list[tuple[int, int]]], glide: float = 0.2,
                   fps: float = FPS, rng: np.random.Generator | None = None) -> np.ndarray:
    """Displacement (T, 2, 3) that turns each landing into a glide.

    The sole's path over the `glide` seconds before touchdown is re-timed to last twice as long,
    with a time warp whose rate falls linearly from 1 (continuous with the swing) to 0: the foot
    follows the same path (never below it, so never below the top it lands on) and arrives at
    the same place `glide` seconds into the scripted stance, its speed fading over 2 `glide`
    instead of ending in the planner's sharp deceleration. With `rng` each landing draws its own glide
    U(0, glide) (real landings range from sharp to gliding). Stances that start the clip are
    left alone."""
    T = len(soles)
    disp = np.zeros((T, 2, 3))
    if glide <= 0:
        return disp
    for k, foot_spans_ in enumerate(spans):
        for a, b in foot_spans_:
            g = glide if rng is None else float(rng.uniform(0.0, glide))
            n = int(round(g * fps))
            t0 = a - n
            if t0 <= 0 or n == 0:
                continue
            end = min(a + n, b)
            t = np.arange(t0, end + 1)
            u = (t - t0) / (2 * n)
            s = t0 + n * (1 - (1 - u) ** 2)            # warped source frame, t0 .. a; rate 1 - u
            i0 = np.clip(np.floor(s).astype(int), 0, T - 2)
            frac = (s - i0)[:, None]
            warped = soles[i0, k] * (1 - frac) + soles[i0 + 1, k] * frac
            disp[t, k] = warped - soles[t, k]
    return disp


# ----------------------------------------------------------------------------- realization
_IK = None


def _ik():
    global _IK
    if _IK is None:
        from terrainforge.synth.ik import G1IK
        _IK = G1IK()
    return _IK


def _foot_yaw_pitch(xmat: np.ndarray) -> tuple[float, float]:
    R = xmat.reshape(3, 3)
    return float(np.arctan2(R[1, 0], R[0, 0])), float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))


def realize_feet(qpos: np.ndarray, disp: np.ndarray, spans: list[list[tuple[int, int]]]) -> np.ndarray:
    """qpos (T, 36) whose sole points are displaced by `disp` (T, 2, 3), by IK.

    The pelvis moves up or down by the mean vertical displacement of the feet in stance
    (blended across flight phases): a bent stance leg has only ~1 cm of extension left, so a
    5 cm sink must come from the whole body, as it does in retargeted clips. The legs take the
    rest; the waist and arms are held to their joints (posture term) and the foot orientation
    to its original yaw and pitch. Returns the solved qpos; the IK gives way (smaller
    displacement) where a leg cannot reach."""
    from terrainforge.synth.ik import SOLE_OFFSET, IKTarget
    qpos = np.asarray(qpos, float)
    if not np.any(disp):
        return qpos.copy()
    T = len(qpos)
    ik = _ik()
    stance = np.zeros((T, 2))
    for k in range(2):
        for a, b in spans[k]:
            stance[a:b + 1, k] = 1.0
    total = stance.sum(1)
    lift = np.full((T, 1), np.nan)
    have = total > 0
    lift[have, 0] = (disp[have, :, 2] * stance[have]).sum(1) / total[have]
    if have.any():
        idx = np.flatnonzero(have)
        lift[:, 0] = np.interp(np.arange(T), idx, lift[idx, 0])
    else:
        lift[:, 0] = 0.0
    targets = []
    for t in range(T):
        d = ik.forward(qpos[t])
        feet = np.array([d.xpos[b] + d.xmat[b].reshape(3, 3) @ SOLE_OFFSET for b in ik.foot_ids]) + disp[t]
        yp = [_foot_yaw_pitch(d.xmat[b]) for b in ik.foot_ids]
        targets.append(IKTarget(pelvis_pos=qpos[t, :3] + [0.0, 0.0, lift[t, 0]], pelvis_quat=qpos[t, 3:7].copy(),
                                foot_pos=feet, foot_yaw=np.array([y for y, _ in yp]),
                                foot_pitch=np.array([p for _, p in yp])))
    q0 = qpos[0].copy()
    q0[2] += lift[0, 0]
    out, _, _ = ik.solve_trajectory(targets, q0, posture=qpos)
    return out


def jitter(qpos: np.ndarray, rng: np.random.Generator, sigma: float = 0.002, joint_sigma: float = 0.005) -> np.ndarray:
    """qpos with independent Gaussian noise per frame: root position (RMS `sigma` m per axis)
    and joints (RMS `joint_sigma` rad). The root orientation is kept (a tilted root would move
    the planted feet by decimetres-scale lever arms, far more than marker noise does)."""
    out = np.array(qpos, float, copy=True)
    out[:, :3] += rng.normal(0.0, sigma, (len(out), 3))
    out[:, 7:] += rng.normal(0.0, joint_sigma, (len(out), out.shape[1] - 7))
    return out


def through_loader(qpos: np.ndarray, fps: float, rng: np.random.Generator | None = None,
                   sigma: float = 0.0, joint_sigma: float = 0.0, src_fps: float = FPS):
    """The clip as it reaches the pipeline from a file captured at `fps`: resampled from
    `src_fps` to `fps`, jittered at that rate (noise is per captured frame), written as an npz
    and read back with `load_motion` (which resamples to 50 fps). Returns the loaded `Motion`."""
    from terrainforge.loaders import load_motion, write_qpos_npz
    from terrainforge.motion import resample
    q = resample(np.asarray(qpos, float), src_fps, fps)
    if rng is not None and (sigma > 0 or joint_sigma > 0):
        q = jitter(q, rng, sigma, joint_sigma)
    with tempfile.TemporaryDirectory() as tmp:
        path = write_qpos_npz(Path(tmp) / "clip.npz", q, fps)
        return load_motion(path)


# ----------------------------------------------------------------------------- truncation
def _shift_meta(meta: dict, start: int, end: int) -> dict:
    """Meta of frames [start, end) of a clip: contact spans and frame keys shifted by -start
    and clipped to the new clip; spans entirely outside it dropped."""
    meta = dict(meta)
    n = end - start
    contacts = []
    for c in meta.get("contacts", []):
        a, b = int(c["first_frame"]) - start, int(c["last_frame"]) - start
        if b < 0 or a >= n:
            continue
        contacts.append({**c, "first_frame": max(a, 0), "last_frame": min(b, n - 1)})
    meta["contacts"] = contacts
    for key in FRAME_KEYS:
        if key in meta:
            meta[key] = [int(np.clip(int(v) - start, 0, n - 1)) for v in meta[key]]
    meta["num_frames"] = n
    return meta


def start_on_support(contacts: list[dict], num_frames: int) -> int | None:
    """The frame the last foot to leave the floor lands on a raised support, when every later
    foot contact is raised (from there on the floor is never touched, and no sole is still
    lifting off it); None when the clip returns to the floor or never leaves it."""
    feet = [c for c in contacts if c.get("link") in FEET]
    floor = [c for c in feet if c.get("support") == "floor"]
    if not floor:
        return None
    last = max(floor, key=lambda c: int(c["last_frame"]))
    end = int(last["last_frame"])
    if any(int(c["first_frame"]) > end for c in floor):
        return None
    landing = [int(c["first_frame"]) for c in feet if c["link"] == last["link"] and int(c["first_frame"]) > end]
    if not landing or min(landing) >= num_frames - 1:
        return None
    return min(landing)


def end_on_support(contacts: list[dict], num_frames: int, after: float, fps: float = FPS) -> int | None:
    """Frame count that ends the clip `after` seconds into the last contact on a raised support
    that begins it (seated hips / thighs first, else the latest foot landing on a raised box),
    so that contact lasts to the last frame; None without one or if it would not shorten the clip."""
    raised = [c for c in contacts if c.get("support") != "floor" and int(c["first_frame"]) > 0]
    if not raised:
        return None
    seated = [c for c in raised if c["link"].endswith(("_hip", "_thigh"))]
    pick = min(seated, key=lambda c: int(c["first_frame"])) if seated else \
        max((c for c in raised if c["link"] in FEET), key=lambda c: int(c["first_frame"]), default=None)
    if pick is None:
        return None
    end = min(int(pick["first_frame"]) + int(round(after * fps)), int(pick["last_frame"])) + 1
    return end if end < num_frames else None


# ----------------------------------------------------------------------------- chain
def apply_artefacts(motion, terrain, params: ArtefactParams, rng: np.random.Generator):
    """(artefacted Motion at 50 fps as the loader gives it, Terrain with the truncated meta and
    `meta["artefacts"]`, clean Motion cut the same way: the reference the truth points come from)."""
    from terrainforge.motion import Motion
    from terrainforge.synth.terrain import Terrain
    qpos = np.asarray(motion.qpos, float)
    meta = dict(terrain.meta)
    T = len(qpos)
    start, end = 0, T
    if params.start_on_support:
        start = start_on_support(meta.get("contacts", []), T) or 0
    if params.end_on_support:
        end = end_on_support(meta.get("contacts", []), T, params.end_after) or T
        if end - start < MIN_FRAMES:       # a cut that leaves almost nothing is not made
            end = T
    if start or end < T:
        qpos = qpos[start:end]
        meta = _shift_meta(meta, start, end)
    spans = foot_spans(meta.get("contacts", []), len(qpos))
    heights = span_heights(meta.get("contacts", []), spans, terrain)
    disp, drawn = stance_displacement(spans, len(qpos), rng, params.offset, params.offset_min, params.sink_share,
                                      params.drift, params.skate, heights, params.height_scale,
                                      params.float_share, params.near)
    disp += glide_landings(soles(qpos), spans, params.glide, rng=rng)
    moved = realize_feet(qpos, disp, spans)
    loaded = through_loader(moved, params.fps, rng, params.jitter, params.joint_jitter)
    achieved = soles(moved) - soles(qpos)
    meta["artefacts"] = {**params.as_dict(), "start_frame": int(start), "end_frame": int(start + len(qpos)),
                         "stances": drawn, "max_foot_error": float(np.abs(achieved - disp).max()) if len(qpos) else 0.0}
    meta["num_frames"] = int(loaded.num_frames)
    art = Terrain(terrain.boxes, terrain.floor_z, meta)
    clean = Motion(np.ascontiguousarray(qpos), FPS, source=f"{motion.source}/clean")
    return replace(loaded, source=f"{motion.source}/artefacts"), art, clean


__all__ = ["ArtefactParams", "SOURCE_FPS", "apply_artefacts", "end_on_support", "foot_spans", "glide_landings",
           "jitter", "realize_feet", "stance_displacement", "start_on_support", "through_loader"]
