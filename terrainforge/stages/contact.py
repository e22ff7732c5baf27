"""Stage 3, contact: Savitzky-Golay smoothing and a per-sample contact state machine.

A sample starts a contact when its normal and tangential speeds are both low and a sharp
deceleration along its outward normal happened within the last `decel_window` seconds (support
stops a body abruptly; a hand pausing mid-air slows down gently). The contact ends when the
sample moves more than `max_displacement` from where the contact started, or slides faster than
`slide_speed`. At the first frame the lowest samples, if still, are in contact already: something
holds the robot up before the clip starts.

Each contact becomes one point of the cloud: mean position and outward normal over its span.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_coeffs, savgol_filter

from terrainforge import paramspec
from terrainforge.geometry import point_segment_distance
from terrainforge.kernels import (fell_beyond, jitter_terms, onset_terms, posed_onset_terms, relative_to_carrier,
                                  rest_means, span_medians, state_machine)
from terrainforge.kernels import span_means as frame_means
from terrainforge.links import FEET, HANDS, LEGS_AND_BODY, SEAT_LINKS, TORSO, in_group, links_param
from terrainforge.motion import TARGET_FPS
from terrainforge.paramspec import param
from terrainforge.stages.evidence import (Contacts, Replay, close_gaps, empty_contacts, foot_geoms,
                                         sole_height)


# (frame, sample) pairs whose rest points are computed at once: about 300 bytes of temporaries
# each, so a stance group holds 60 MB however long the clip (it changes no result)
REST_PAIRS = 200_000
# samples of one proxy processed at once: a few (T, SAMPLE_CHUNK, 3) float32 arrays and their
# intermediates, the contact stage's share of a long clip's peak (16 rather than 32: about 100 MB
# less at 20 minutes, 32 rather than 64 saved 170 MB); results do not depend on it
SAMPLE_CHUNK = 16
# proxies whose poses (96 bytes a frame each) are computed in one pass of the replay and held while
# their contacts are found: fewer passes against less memory; results do not depend on it
POSE_GROUP = 10


@dataclass(frozen=True)
class ContactParams:
    """When a surface sample is in contact: smoothing, impacts, stillness, stances.

    Seat contacts still open at the last frame are kept when they last min_duration: their true
    length is unknown (a seat reached in the clip's last second), and seat_min_duration is there to
    reject pauses that end (the bottom of a squat). Hands keep carried_min_duration: a clip that ends
    in a held pose stops its arms mid-air."""

    smoothing_window: float = param(0.14, "Savitzky-Golay window over which positions are smoothed "
                                    "(mocap jitter spans a few frames, an impact ~0.1 s)", unit="s",
                                    gt=0, le=2)
    polyorder: int = param(2, "polynomial order of the Savitzky-Golay fit (a higher order follows the "
                           "noise it should smooth)", ge=0, le=5)
    still_normal_speed: float = param(0.06, "speed along the normal below which a sample counts as "
                                      "still (a swing foot moves at 1-4 m/s)", unit="m/s", gt=0, le=1)
    still_tangent_speed: float = param(0.06, "tangential speed below which a sample counts as still",
                                       unit="m/s", gt=0, le=1)
    decel: float = param(2.0, "normal deceleration that marks an impact (a support stops a body "
                         "abruptly; a hand pausing mid-air slows down gently)", unit="m/s^2", gt=0)
    seat_links: tuple = links_param(SEAT_LINKS, "links that sit (pelvis, hips, thighs), with their own impact "
                              "threshold and shortest contact")
    seat_decel: float = param(1.0, "impact threshold of seat_links: a body lowers itself onto a seat "
                              "more gently than a foot lands (hips arrive at 0.15 m/s and stop within "
                              "0.15 s, about 1 m/s^2 after smoothing)", unit="m/s^2", gt=0)
    seat_min_duration: float = param(0.5, "shortest seat-link contact: a body sits for a while, while "
                                     "the bottom of a squat pauses for a moment", unit="s", gt=0)
    decel_alignment: float = param(0.7, "least cosine between the deceleration and the normal: a support "
                                   "stops motion into it, so a body that stops moving sideways makes "
                                   "no contact on its down-facing side", ge=-1, le=1)
    decel_window: float = param(0.2, "how recent the impact must be when the sample comes to rest",
                                unit="s", gt=0, le=2)
    max_displacement: float = param(0.03, "drift from the contact's start that ends it (retargeted "
                                    "feet skate 1-3 cm)", unit="m", gt=0)
    slide_speed: float = param(0.15, "sliding faster than this ends a contact", unit="m/s", gt=0)
    min_duration: float = param(0.15, "shortest contact kept", unit="s", gt=0)
    initial_band: float = param(0.02, "at frame 0, samples this close to the lowest sample are already "
                                "in contact (something holds the robot up before the clip starts)",
                                unit="m", ge=0)
    upward_links: tuple = links_param(LEGS_AND_BODY, "links that can only rest on a support from above "
                                "(feet, legs, pelvis); torso and hands may touch supports facing any way")
    upward_cos: float = param(0.8, "upward_links count only where the support normal's z exceeds this "
                              "cosine", ge=-1, le=1)
    overhead_links: tuple = links_param(HANDS, "links whose contacts do not count on supports facing down (an "
                                  "arm that stops at the top of its swing stops its upward side)")
    overhead_cos: float = param(0.2, "a support faces down when its normal's z is below -overhead_cos",
                                ge=-1, le=1)
    carried_links: tuple = links_param(HANDS + TORSO, "links whose impact is measured relative "
                                 "to the body that carries them: a hand that stops because the whole "
                                 "body stopped touched nothing")
    carriers: tuple = param((("hand", "torso"), ("forearm", "torso"), ("torso", "root")),
                            "(carried link, carrier link) pairs: the impact must also show relative to "
                            "the carrier's rigid-body motion (an arm held still on a torso that pitches "
                            "back and stops); 'root' is the root's translation only")
    carried_decel: float = param(1.5, "impact threshold of carried_links relative to the root's "
                                 "translation (hands are placed on a table gently)", unit="m/s^2", gt=0)
    carrier_decel: float = param(0.5, "their impact threshold relative to the carrier, low: hands that "
                                 "land on a box the body leans onto stop while the torso decelerates "
                                 "too", unit="m/s^2", gt=0)
    carried_min_duration: float = param(0.4, "shortest carried-link contact: a hand rests on a table for "
                                        "a while, an arm swing pauses for a moment", unit="s", gt=0)
    rest_min_cos: float = param(0.5, "a proxy tilted more than acos(rest_min_cos) from the horizontal "
                                "counts as tilted that much when its rest point (the lower surface "
                                "under the sample) is found", ge=0, le=1)
    rest_reach: float = param(0.06, "a proxy's lowest point within this plan distance of the sample's "
                              "rest point replaces it (a tilted hip capsule rests on its low end)",
                              unit="m", ge=0)
    stance_speed: float = param(0.2, "a foot stands while its smoothed speed stays below this (a swing "
                                "foot moves at 1-4 m/s, a planted one skates a few cm/s)", unit="m/s", gt=0)
    stance_min_duration: float = param(0.15, "shortest stance (a swing foot reverses in well under "
                                       "0.1 s, a real stance lasts 0.3-0.8 s)", unit="s", gt=0)
    stance_drift: float = param(0.04, "drift from where a stance started before a new one begins",
                                unit="m", gt=0)
    stance_gap: float = param(0.15, "gaps in a stance's slow frames up to this long are closed (half "
                              "the shortest swing of a fast climb; jitter breaks a stance for a frame "
                              "or two)", unit="s", ge=0)
    stance_pelvis: float = param(0.4, "least median height of the pelvis above the foot in a stance "
                                 "(half the G1's standing height: lower, the body sits, kneels or lies "
                                 "and its weight is on other links)", unit="m", ge=0)
    min_step: float = param(0.05, "least motion of a foot relative to the other since its previous "
                            "stance (a body that rises with both feet fixed to it stepped on nothing)",
                            unit="m", ge=0)
    sole_band: float = param(0.02, "the foot's samples facing down within this of its lowest point "
                             "make a stance's contacts (a sole pitched 8 degrees over its 0.15 m length)",
                             unit="m", ge=0)
    ankle_reach: float = param(0.15, "shin samples this close to their own foot's proxies are never "
                               "contacts: the G1's shin proxy ends at the ankle, 12 cm above the sole; "
                               "kneeling touches with the knee end, 0.35 m up", unit="m", ge=0)

    def __post_init__(self) -> None:
        paramspec.check("contact", self)
        # The clip is resampled to TARGET_FPS before replay; a fit as wide as its window is no
        # smoothing (scipy would widen it silently).
        samples = int(round(self.smoothing_window * TARGET_FPS)) | 1
        if self.polyorder >= samples:
            raise ValueError(f"contact.polyorder must be less than smoothing_window in samples at "
                             f"{TARGET_FPS:g} Hz ({samples}), got {self.polyorder}")


def odd_window(seconds: float, fps: float, polyorder: int, num_frames: int) -> int:
    window = max(polyorder + 2, int(round(seconds * fps)) | 1)
    window = window if window % 2 else window + 1
    limit = num_frames if num_frames % 2 else num_frames - 1
    return min(window, limit)


def kinematics(pos: np.ndarray, fps: float, params: ContactParams):
    """Smoothed position, velocity and acceleration along axis 0."""
    window = odd_window(params.smoothing_window, fps, params.polyorder, pos.shape[0])
    order = min(params.polyorder, window - 1)
    dt = 1.0 / fps
    smooth = savgol_filter(pos, window, order, axis=0)
    vel = savgol_filter(pos, window, order, deriv=1, delta=dt, axis=0)
    acc = savgol_filter(pos, window, max(order, 2) if window > 2 else order, deriv=2, delta=dt, axis=0)
    return smooth, vel, acc


def contact_onsets(vel: np.ndarray, acc, nrm: np.ndarray, fps: float,
                   params: ContactParams, decel=None) -> tuple[np.ndarray, np.ndarray]:
    """(start allowed, tangential speed), both (T, K): still now, and an impact in the recent past
    (a deceleration along the outward normal, aligned with it, within the last decel_window).
    `acc` is the acceleration the impact test reads (relative to the root for carried links), or
    a tuple of such measures with a tuple of thresholds `decel`: the impact must then show in
    every one of them."""
    measures = acc if isinstance(acc, tuple) else (acc,)
    limits = decel if isinstance(decel, tuple) else (params.decel if decel is None else decel,) * len(measures)
    width = max(1, int(round(params.decel_window * fps)))
    return onset_terms(vel, nrm, measures, limits, width, params.still_normal_speed,
                       params.still_tangent_speed, params.decel_alignment)


def beyond_jitter(raw: np.ndarray, smooth: np.ndarray, rel_vel: np.ndarray, nrm: np.ndarray,
                  fps: float, params: ContactParams, samples: int | None = None) -> np.ndarray:
    """(T, K) bool: within the trailing `decel_window` the sample's normal velocity relative to the
    body (rel_vel (T, K, 3), outward normals nrm) fell by more than the clip's own jitter can
    make it fall. A carried link held still (an arm holding a box, a pose) only jitters, and its
    filtered velocity then swings by noise alone; a hand that stops on something stops from a real
    approach. The bound: the noise level along the normal, from the sample's residual
    `raw - smooth` (T, K, 3) around its smoothed track (corrected for the share of white noise the
    smoother keeps), times the filter's velocity gain (the norm of its derivative coefficients),
    times sqrt(2) for a difference of two such velocities, times sqrt(2 ln N), the expected largest
    of the N = T x window x K differences the test reads over the clip (any one of the proxy's K
    samples starts a contact; `samples`: K when `raw` holds only some of them)."""
    residual = np.einsum("tki,tki->tk", (raw - smooth).astype(np.float64), nrm)
    v_n = np.einsum("tki,tki->tk", rel_vel, nrm)
    return jitter_test((residual ** 2).mean(axis=0), v_n, fps, params,
                       raw.shape[1] if samples is None else samples)


def jitter_test(mean_sq: np.ndarray, v_n: np.ndarray, fps: float, params: ContactParams,
                samples: int) -> np.ndarray:
    """`beyond_jitter` from the samples' mean squared residuals along their normals (K,) and their
    normal velocities relative to the body (T, K) (`kernels.jitter_terms` computes both without
    the (T, K, 3) temporaries); `samples`: the proxy's samples."""
    T = v_n.shape[0]
    window = odd_window(params.smoothing_window, fps, params.polyorder, T)
    order = min(params.polyorder, window - 1)
    keep = savgol_coeffs(window, order)[window // 2]       # share of white noise the smoother keeps
    gain = float(np.linalg.norm(savgol_coeffs(window, order, deriv=1, delta=1.0 / fps)))
    sigma = np.sqrt(mean_sq / max(1.0 - keep, 1e-6))                                        # (K,)
    width = max(1, int(round(params.decel_window * fps)))
    K = samples                                            # the proxy's samples, not a chunk's
    bound = np.sqrt(2.0) * sigma * gain * np.sqrt(2.0 * np.log(max(T * width * K, 2)))
    return fell_beyond(v_n, bound, width)


def run_state_machine(smooth: np.ndarray, start_ok: np.ndarray, v_t: np.ndarray,
                      params: ContactParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contact spans (sample column, first frame, last frame), three (P,) arrays by column then start.

    Per column: a contact starts at the first allowed frame, anchors there, and ends at the first
    later frame that drifts or slides too far; the next one may start at that very frame."""
    return state_machine(smooth, start_ok, v_t, params.max_displacement, params.slide_speed)


def _at(pose: np.ndarray, local: np.ndarray, translate: bool) -> np.ndarray:
    """(T, n, 3) world vectors of local points (translate) or directions under a (T, 12) pose."""
    # one (3T, 3) @ (3, n) float32 product instead of T stacked 3x3 ones; points take the
    # translation as a fourth column against a local 1 (BLAS adds it as the last step of each dot
    # product, as a separate addition would: measured bit-identical, one pass over the result fewer)
    T, n = pose.shape[0], len(local)
    if not translate:
        rot = pose[:, 3:].astype(np.float32).reshape(T * 3, 3)
        return (rot @ local.T.astype(np.float32)).reshape(T, 3, n).transpose(0, 2, 1)
    rot = np.empty((T, 3, 4), np.float32)
    rot[:, :, :3] = pose[:, 3:].reshape(T, 3, 3)
    rot[:, :, 3] = pose[:, :3]
    ones = np.ones((n, 4), np.float32)
    ones[:, :3] = local
    return (rot.reshape(T * 3, 4) @ ones.T).reshape(T, 3, n).transpose(0, 2, 1)


def carrier_geoms(replay: Replay, params: ContactParams) -> dict[int, int]:
    """Carrier of each sample link that has one: a collision geom index (its body's rigid motion is
    removed), or -1 for the root's translation only."""
    G = replay.geom_pos.shape[1]
    out: dict[int, int] = {}
    for li, name in enumerate(replay.link_names):
        for carried, carrier in params.carriers:
            if not name.endswith(carried):
                continue
            if carrier == "root":
                out[li] = -1
            else:
                geoms = [g for g in range(G) if replay.geom_link[g] == carrier]
                if geoms:
                    out[li] = geoms[0]
            break
    return out


def rest_points(replay: Replay, g: int, frames: np.ndarray, local: np.ndarray,
                min_cos: float, reach: float) -> np.ndarray:
    """(N, 3) where the proxy g, near a sample (local position (N, 3) in the geom frame, capsule axis
    along z), would rest on a horizontal support at frame `frames` (N,), pair by pair: the proxy's
    lowest point when that lies within `reach` in plan of the sample's cross-section (a tilted hip
    capsule rests on its low end, whichever of its samples stopped); otherwise below an end-cap or
    sphere sample its sphere's lowest point, below a cylinder sample the cylinder's lower surface
    under the axis point (r / cos(tilt) below it; tilts beyond acos(min_cos) count as that), as for
    a long shin that rests on a platform near one end and slopes down past its edge. Pairs, not a
    frame range: one call serves all of a proxy's contact spans (their frames concatenated). The
    stage reads these points through `kernels.rest_means` (their means over spans, bit for bit,
    without holding them); this is the array program it is tested against."""
    half = proxy_half(replay, g)
    radius = float(replay.radius[g])
    s = np.clip(local[:, 2], -half, half)
    cap = np.abs(local[:, 2]) > half + 1e-9
    pos = replay.geom_pos[frames, g]                     # (N, 3)
    axis = replay.geom_rot[frames, g, :, 2]              # (N, 3)
    centre = pos + axis * s[:, None]
    drop = np.where(cap, radius, radius / np.maximum(np.sqrt(np.maximum(1.0 - axis[:, 2] ** 2, 0.0)), min_cos))
    centre[:, 2] -= drop
    low_end = pos - np.sign(axis[:, 2:3] + 1e-12) * half * axis        # (N, 3)
    low_end[:, 2] -= radius
    plan = centre[:, :2] - low_end[:, :2]
    near = (np.sqrt((plan * plan).sum(axis=-1)) <= reach) & (low_end[:, 2] < centre[:, 2])
    return np.where(near[:, None], low_end, centre)


def span_frames(first: np.ndarray, last: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) frame of every frame of the spans first..last (inclusive, (P,) each) back to back, and
    (P + 1,) offsets of each span's frames in it."""
    length = last - first + 1
    offsets = np.concatenate([[0], np.cumsum(length)])
    return np.repeat(first - offsets[:-1], length) + np.arange(offsets[-1]), offsets


def pivot_speed(replay: Replay, geoms: list[int], params: ContactParams) -> np.ndarray:
    """(T,) speed of the slowest of a foot's low points (capsule ends within sole_band of its lowest
    point): a planted foot rolls over its heel and its toes, the point it rolls on stays put while
    the foot's centre moves."""
    ends = np.concatenate([replay.seg_a[:, geoms], replay.seg_b[:, geoms]], axis=1)   # (T, 2n, 3)
    _, vel, _ = kinematics(ends, replay.fps, params)
    z = ends[..., 2]
    low = z <= z.min(axis=1, keepdims=True) + params.sole_band
    return np.where(low, np.linalg.norm(vel, axis=-1), np.inf).min(axis=1)


def foot_stances(replay: Replay, params: ContactParams = ContactParams()) -> tuple[dict, dict]:
    """Stance spans (first, last frame) of each foot link, by link name: the point the foot rolls on
    stays slow (stance_speed) for stance_min_duration while the foot drifts at most stance_drift,
    and the foot stepped (moved min_step relative to the other foot since its previous stance);
    a foot's first stance needs no step (the robot stands on something from the start). Also, by
    link name, the (n,) median sole height over each of those stances."""
    feet = [n for n in replay.link_names if in_group(n, FEET)]
    fps = replay.fps
    centres = {f: replay.geom_pos[:, foot_geoms(replay, f)].mean(axis=1) for f in feet}
    shortest = int(np.ceil(params.stance_min_duration * fps))
    machine = dataclasses.replace(params, max_displacement=params.stance_drift,
                                  slide_speed=params.stance_speed)
    out: dict[str, list[tuple[int, int]]] = {}
    out_levels: dict[str, np.ndarray] = {}
    for f in feet:
        speed = pivot_speed(replay, foot_geoms(replay, f), params)
        still = close_gaps(speed < params.stance_speed, int(round(params.stance_gap * fps)))
        speed = np.where(still, 0.0, speed)[:, None]
        smooth = kinematics(centres[f][:, None, :], fps, params)[0]
        others = [o for o in feet if o != f]
        rel = centres[f] - (centres[others[0]] if others else 0.0)
        sole = sole_height(replay, foot_geoms(replay, f))
        accepted, accepted_levels, prev_end, prev_ok, prev_level = [], [], None, False, np.nan
        firsts, lasts = run_state_machine(smooth, still[:, None], speed, machine)[1:]
        levels = span_medians(sole, firsts, lasts)
        pelvis = span_medians(replay.root_pos[:, 2] - sole, firsts, lasts).tolist()
        for a, b, level, height in zip(firsts.tolist(), lasts.tolist(), levels.tolist(), pelvis):
            if prev_end is None:
                ok = True                       # the foot's first stance
            elif prev_ok and a <= prev_end + 1 and abs(level - prev_level) <= params.sole_band:
                ok = True                       # the same stance at the same level, cut by skating
            else:
                ok = bool(np.linalg.norm(rel[a] - rel[prev_end]) >= params.min_step)
            carried = height >= params.stance_pelvis
            if ok and carried and b - a + 1 >= shortest:
                accepted.append((a, b))
                accepted_levels.append(level)
            prev_end, prev_ok, prev_level = b, ok, level
        out[f] = accepted
        out_levels[f] = np.array(accepted_levels, levels.dtype)
    return out, out_levels


def stance_groups(spans, samples: int, pairs: int) -> list[list[tuple[int, int]]]:
    """Consecutive stances (first, last frame) grouped so that a group holds at most `pairs`
    (frame, sample) pairs (a single longer stance is a group of its own)."""
    groups, size = [], pairs + 1
    for a, b in spans:
        n = (b - a + 1) * samples
        if size + n > pairs:
            groups.append([])
            size = 0
        groups[-1].append((a, b))
        size += n
    return groups


def stance_means(replay: Replay, g: int, spans, local: np.ndarray, nrm: np.ndarray,
                 params: ContactParams) -> tuple[np.ndarray, np.ndarray]:
    """Per stance (first, last frame) of proxy g, the mean over its frames of each sample's rest
    point (n, K, 3) and of its normal's z (n, K), float32 as the normals (T, K, 3): each mean a
    mean over axis 0 of its own frames (`kernels.rest_means` adds the rest points as numpy would,
    without holding them; np.add.reduceat over a 3-D array adds in another order)."""
    first, last = (np.array(c) for c in zip(*spans))
    frames, offsets = span_frames(first, last)
    rest = rest_means(replay.geom_pos[frames, g], replay.geom_rot[frames, g, :, 2], offsets,
                      np.broadcast_to(local, (len(spans), *local.shape)), proxy_half(replay, g),
                      float(replay.radius[g]), params.rest_min_cos, params.rest_reach)
    up = nrm[frames, :, 2]
    return rest, np.stack([up[i:j].mean(axis=0) for i, j in zip(offsets[:-1], offsets[1:])])


def proxy_half(replay: Replay, g: int) -> float:
    """Half the length of proxy g's capsule segment (0 for a sphere)."""
    return 0.5 * float(np.linalg.norm(replay.seg_b[0, g] - replay.seg_a[0, g]))


def stance_contacts(replay: Replay, g: int, index: np.ndarray, local: np.ndarray, nrm: np.ndarray,
                    group, levels: np.ndarray, ks: np.ndarray, firsts: np.ndarray, lasts: np.ndarray,
                    params: ContactParams) -> tuple[tuple, np.ndarray]:
    """The stance contacts of one group of a foot's stances (first, last frame; sole `levels`, one
    each) on the samples `index` of proxy g, as one block of (position, normal, link, sample,
    first, last, rest) arrays, stance by stance, and which of the impact spans (column ks, frames
    firsts..lasts) they replace: those of a sole sample that overlap one of its stances."""
    rest, nz = stance_means(replay, g, group, local, nrm, params)        # (n, K, 3), (n, K)
    sole = (rest[:, :, 2] <= levels[:, None] + params.sole_band) & (nz < 0.5)      # (n, K)
    a, b = (np.array(c, np.int64) for c in zip(*group))
    # the stances are sorted and disjoint: those overlapping a span form the range lo..hi
    lo, hi = np.searchsorted(b, firsts, "left"), np.searchsorted(a, lasts, "right")
    count = np.concatenate([np.zeros((1, sole.shape[1]), np.int64), np.cumsum(sole, axis=0)])
    replaced = (count[np.maximum(hi, lo), ks] - count[lo, ks]) > 0
    s, k = np.nonzero(sole)
    n = len(s)
    return (rest[s, k], np.tile([0.0, 0.0, -1.0], (n, 1)), replay.sample_link[index[k]], index[k],
            a[s], b[s], rest[s, k]), replaced


def inside_ankle(replay: Replay, g: int, local: np.ndarray, link: str, params: ContactParams) -> np.ndarray:
    """(K,) bool: shin samples within `ankle_reach` of their own foot's proxies at frame 0: the
    shin proxy's lower end lies inside the real ankle, and what touches a support there is the
    foot (a planted leg's still ankle end would otherwise read as a support under the shin)."""
    if not link.endswith("shin"):
        return np.zeros(len(local), bool)
    feet = foot_geoms(replay, link.replace("shin", "foot"))
    if not feet:
        return np.zeros(len(local), bool)
    world = _at(np.concatenate([replay.geom_pos[:1, g], replay.geom_rot[:1, g].reshape(1, 9)], axis=1),
                local, True)[0].astype(float)
    a, b = replay.seg_a[0, feet], replay.seg_b[0, feet]
    gap = point_segment_distance(world[:, None, :], a[None], b[None]) - replay.radius[feet][None]
    return gap.min(axis=1) < params.ankle_reach


def detect_contacts(replay: Replay, params: ContactParams = ContactParams()) -> Contacts:
    """The contact point cloud of a replayed clip, one proxy's samples at a time (at most
    SAMPLE_CHUNK of them: memory stays a few (T, SAMPLE_CHUNK, 3) arrays however many a proxy has)."""
    T, fps = replay.num_frames, replay.fps
    if T < 3:
        return empty_contacts(replay.link_names)
    # the replay computes the proxies' poses when read: the feet's and the carriers' are held for
    # the clip's evidence, then those of POSE_GROUP proxies at a time for their contacts
    feet = [g for n in replay.link_names if in_group(n, FEET) for g in foot_geoms(replay, n)]
    carriers = [c for c in carrier_geoms(replay, params).values() if c >= 0]
    clip = ClipEvidence.of(replay.with_poses(feet + carriers), params)
    blocks = []     # position, normal, link, sample, first, last, rest of each chunk's contacts
    proxies = np.unique(replay.sample_geom)
    for group in np.array_split(proxies, max(1, -(-len(proxies) // POSE_GROUP))):
        held = replay.with_poses(group)
        for g in group:
            poses = proxy_kinematics(held, g, params)
            in_geom = np.flatnonzero(replay.sample_geom == g)
            # near-equal chunks: none of a single sample, whose (T, 1) reductions numpy would sum
            # pairwise instead of frame by frame
            for index in np.array_split(in_geom, -(-len(in_geom) // SAMPLE_CHUNK)):
                blocks += proxy_contacts(held, g, index, len(in_geom), poses, clip, params)
        del held
    if sum(len(b[0]) for b in blocks) == 0:
        return empty_contacts(replay.link_names)
    position, normal, link, sample, first, last, rest = (np.concatenate(c) for c in zip(*blocks))
    order = np.lexsort((first, sample))     # by sample, then start (no two contacts share both)
    return Contacts(position=position[order], normal=normal[order], link=link[order].astype(int),
                    sample=sample[order].astype(int), first_frame=first[order].astype(int),
                    last_frame=last[order].astype(int), link_names=replay.link_names,
                    rest_position=rest[order])


@dataclass(frozen=True)
class ClipEvidence:
    """What every proxy's contacts read from the whole clip: the lowest sample at the first frame,
    the root's acceleration, link roles, carriers (with their smoothed pose and its second
    derivative, (T, 12) each) and the feet's stances with their sole levels."""

    lowest: float
    root_vel: np.ndarray
    root_acc: np.ndarray
    carried_link: np.ndarray
    seat_link: np.ndarray
    carrier_of: dict
    carrier_pose: dict
    stances: dict
    levels: dict        # per foot, the median sole height over each of its stances

    @classmethod
    def of(cls, replay: Replay, params: ContactParams) -> "ClipEvidence":
        names = replay.link_names
        carrier_of = carrier_geoms(replay, params)
        stances, levels = foot_stances(replay, params)
        _, root_vel, root_acc = kinematics(replay.root_pos[:, None, :], replay.fps, params)
        return cls(lowest=replay.samples_at(0)[:, 2].min(), root_vel=root_vel, root_acc=root_acc,
                   carried_link=np.array([in_group(n, params.carried_links) for n in names], bool),
                   seat_link=np.array([in_group(n, params.seat_links) for n in names], bool),
                   carrier_of=carrier_of,
                   carrier_pose={c: proxy_kinematics(replay, c, params)[0:3:2]
                                 for c in set(carrier_of.values()) if c >= 0},
                   stances=stances, levels=levels)


def proxy_kinematics(replay: Replay, g: int, params: ContactParams) -> tuple[np.ndarray, ...]:
    """Smoothed pose, its first and second derivatives and the raw pose of proxy g, (T, 12) each
    (position, flattened rotation). The filter is linear and a sample is an affine function of its
    proxy's pose, so filtering the pose gives every sample's smoothed position, velocity and
    acceleration without filtering each sample's trajectory."""
    T = replay.num_frames
    raw = np.concatenate([replay.geom_pos[:, g], replay.geom_rot[:, g].reshape(T, 9)], axis=1)
    return (*kinematics(raw, replay.fps, params), raw)


def proxy_contacts(replay: Replay, g: int, index: np.ndarray, samples: int, poses: tuple,
                   clip: ClipEvidence, params: ContactParams) -> list[tuple]:
    """Contacts of the samples `index` (some of the `samples` on proxy g) as blocks of (position,
    normal, link, sample, first, last, rest) arrays: impact contacts, and the stances of a foot's
    sole samples."""
    T, fps = replay.num_frames, replay.fps
    smooth_pose, vel_pose, acc_pose, raw_pose = poses
    local, local_n = replay.sample_local[index], replay.normal_local[index]
    smooth = _at(smooth_pose, local, True)
    nrm = _at(raw_pose, local_n, False)
    link = replay.sample_link[index[0]]
    carried, seat = clip.carried_link[link], clip.seat_link[link]
    decel = params.seat_decel if seat else params.decel
    if not carried and len(local) >= 2:
        # the impact test reads the samples' own velocity and acceleration: computed from the
        # proxy's pose derivatives inside the kernel, never held
        start_ok, v_t = posed_onset_terms(vel_pose, acc_pose, local, nrm, decel,
                                          max(1, int(round(params.decel_window * fps))),
                                          params.still_normal_speed, params.still_tangent_speed,
                                          params.decel_alignment)
        vel = acc = None
    else:
        vel, acc = _at(vel_pose, local, True), _at(acc_pose, local, True)
    if carried:
        carrier = clip.carrier_of.get(link, -1)
        relative = acc - clip.root_acc.astype(np.float32)
        if carrier < 0 or carrier == g:
            acc, decel = relative, params.carried_decel
        else:
            acc = (relative, relative_to_carrier(acc, smooth, *clip.carrier_pose[carrier]))
            decel = (params.carried_decel, params.carrier_decel)
    if vel is not None:
        start_ok, v_t = contact_onsets(vel, acc, nrm, fps, params, decel)
    if carried:
        # relative to the root's translation, the impact test's first measure: a hand placed on
        # a box the body leans onto moves little relative to the torso that carries it
        if len(local) >= 2:
            start_ok &= jitter_test(*jitter_terms(raw_pose, local, smooth, vel, clip.root_vel, nrm), fps,
                                    params, samples)
        else:
            start_ok &= beyond_jitter(_at(raw_pose, local, True), smooth, vel - clip.root_vel.astype(np.float32),
                                      nrm, fps, params, samples)
    del vel, acc
    start_ok &= ~inside_ankle(replay, g, local, replay.link_names[link], params)[None, :]
    first = _at(raw_pose[:1], local, True)[0]
    supporting = first[:, 2] < clip.lowest + params.initial_band
    start_ok[0] |= supporting & (v_t[0] < params.still_tangent_speed)
    min_frames = int(np.ceil(params.min_duration * fps))
    shortest = int(np.ceil((params.carried_min_duration if carried else
                            params.seat_min_duration if seat else params.min_duration) * fps))
    ks, firsts, lasts = run_state_machine(smooth, start_ok, v_t, params)
    keep = lasts - firsts + 1 >= np.where((lasts == T - 1) & seat, min_frames, shortest)
    name = replay.link_names[link]
    blocks = []
    stances, levels = clip.stances.get(name, ()), clip.levels.get(name)
    done = 0
    for group in stance_groups(stances, len(local), REST_PAIRS):
        # the foot's samples that would rest on its lowest level stand for the whole stance (a
        # retargeted foot may stand pitched, even on its tip); impact spans of theirs within it
        # go (a rolling foot's, with tilted mean normals)
        # a stance bears weight: its support faces up and lies where the foot rests
        block, replaced = stance_contacts(replay, g, index, local, nrm, group, levels[done:done + len(group)],
                                          ks, firsts, lasts, params)
        done += len(group)
        keep &= ~replaced
        blocks.append(block)
    ks, firsts, lasts = ks[keep], firsts[keep], lasts[keep]
    # spans in groups of at most REST_PAIRS frames (a longer span alone): each span's means are
    # its own segment sums, so the grouping changes no result
    size = np.cumsum(lasts - firsts + 1)
    cut = np.searchsorted(size, np.arange(REST_PAIRS, size[-1] if len(size) else 0, REST_PAIRS))
    for part in np.split(np.arange(len(ks)), np.unique(cut[cut > 0])):
        if len(part):
            blocks.append(span_means(replay, g, index, local, smooth, nrm, ks[part], firsts[part],
                                     lasts[part], params))
    return blocks


def span_means(replay: Replay, g: int, index: np.ndarray, local: np.ndarray, smooth: np.ndarray,
               nrm: np.ndarray, ks: np.ndarray, firsts: np.ndarray, lasts: np.ndarray,
               params: ContactParams) -> tuple:
    """One block of contacts of proxy g (position, normal, link, sample, first, last, rest): per
    span (column ks of `index`, frames firsts..lasts) the mean smoothed position (T, K, 3 arrays
    `smooth`), the mean normal (of `nrm`) made unit, and the mean rest point."""
    frames, offsets = span_frames(firsts, lasts)
    rests = rest_means(replay.geom_pos[frames, g], replay.geom_rot[frames, g, :, 2], offsets,
                       local[ks][:, None], proxy_half(replay, g), float(replay.radius[g]),
                       params.rest_min_cos, params.rest_reach, pairwise=True)[:, 0]
    positions, normals = frame_means(smooth, ks, firsts, lasts), frame_means(nrm, ks, firsts, lasts)
    norms = np.array([max(np.sqrt(n @ n), 1e-9) for n in normals])
    return (positions, normals / norms[:, None], replay.sample_link[index[ks]], index[ks], firsts, lasts, rests)


def plausible_supports(contacts: Contacts, params: ContactParams = ContactParams()) -> Contacts:
    """Drop contacts that no static support could make: a shin or foot held against a wall-like
    surface is a leg pausing mid-stride, not a support; a hand or forearm held up against a
    surface facing down (a ceiling) is an arm that stopped at the top of its swing (a strike, a
    pose, arms raised while lying), nothing in motion data holds a hand from above."""
    # per link name, then per contact
    legs = np.array([in_group(n, params.upward_links) for n in contacts.link_names], bool)
    arms = np.array([in_group(n, params.overhead_links) for n in contacts.link_names], bool)
    legs, arms = legs[contacts.link], arms[contacts.link]
    support_z = -contacts.normal[:, 2]
    upward = support_z > params.upward_cos
    overhead = support_z < -params.overhead_cos
    return contacts.subset((~legs | upward) & ~(arms & overhead))
