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

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter1d
from scipy.signal import savgol_filter

from terrainforge.replay import Replay


@dataclass(frozen=True)
class ContactParams:
    """smoothing_window: Savitzky-Golay window (s); polyorder: its polynomial order.
    still_normal_speed / still_tangent_speed: speeds (m/s) below which a sample counts as still.
    decel: normal deceleration (m/s^2) that marks an impact; decel_window: how recent it must be (s).
    decel_alignment: least cosine between the deceleration and the normal: a support stops motion
        into it, so a body that stops moving sideways makes no contact on its down-facing side.
    max_displacement: drift (m) from the contact's start that ends it; slide_speed (m/s) likewise.
    min_duration: shortest contact kept (s).
    initial_band: at frame 0, samples this close (m) to the lowest sample are already in contact.
    upward_links / upward_cos: links that can only rest on a support from above (feet, legs, pelvis):
        their contacts count only where the support's normal is within acos(upward_cos) of up.
        Torso (lying, backrest) and hands (tables, walls) may touch supports facing any way.
    carried_links: links whose impact is measured relative to the root: a hand that stops because
        the whole body stopped (landing on a seat, a hop) was carried, it did not touch anything.
        carried_decel: their impact threshold (m/s^2): hands are placed on a table gently, and the
        relative measure already discounts the body's own stops. carried_min_duration: their shortest
        contact (s): a hand rests on a table for a while, an arm swing pauses for a moment.
    chunk: samples processed at once (memory bound: T x chunk x 3 floats a few times)."""

    smoothing_window: float = 0.14
    polyorder: int = 2
    still_normal_speed: float = 0.06
    still_tangent_speed: float = 0.06
    decel: float = 2.0
    decel_alignment: float = 0.7
    decel_window: float = 0.2
    max_displacement: float = 0.03
    slide_speed: float = 0.15
    min_duration: float = 0.15
    initial_band: float = 0.02
    upward_links: tuple = ("foot", "shin", "thigh", "hip", "pelvis")
    upward_cos: float = 0.8
    carried_links: tuple = ("hand", "forearm", "torso")
    carried_decel: float = 1.5
    carried_min_duration: float = 0.4


@dataclass(frozen=True)
class Contacts:
    """The contact point cloud: one row per contact."""

    position: np.ndarray     # (P, 3) mean world position over the span
    normal: np.ndarray       # (P, 3) mean outward normal of the robot surface (support normal is -normal)
    link: np.ndarray         # (P,) index into link_names
    sample: np.ndarray       # (P,) surface sample index
    first_frame: np.ndarray  # (P,)
    last_frame: np.ndarray   # (P,) inclusive
    link_names: tuple[str, ...]

    def __len__(self) -> int:
        return int(self.position.shape[0])

    def subset(self, mask: np.ndarray) -> "Contacts":
        return Contacts(self.position[mask], self.normal[mask], self.link[mask], self.sample[mask],
                        self.first_frame[mask], self.last_frame[mask], self.link_names)


def empty_contacts(link_names: tuple[str, ...]) -> Contacts:
    z3, z = np.zeros((0, 3)), np.zeros(0, dtype=int)
    return Contacts(z3, z3, z, z, z, z, link_names)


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


def contact_onsets(vel: np.ndarray, acc: np.ndarray, nrm: np.ndarray, fps: float,
                   params: ContactParams, decel: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(start allowed, tangential speed), both (T, K): still now, and an impact in the recent past.
    `acc` is the acceleration the impact test reads (relative to the root for carried links)."""
    v_n = np.einsum("tki,tki->tk", vel, nrm)
    a_n = np.einsum("tki,tki->tk", acc, nrm)
    v_t = np.linalg.norm(vel - v_n[..., None] * nrm, axis=-1)
    still = (np.abs(v_n) < params.still_normal_speed) & (v_t < params.still_tangent_speed)
    aligned = -a_n >= params.decel_alignment * np.linalg.norm(acc, axis=-1)
    width = max(1, int(round(params.decel_window * fps)))
    # maximum over [t - width + 1, t]: a trailing window
    impact = maximum_filter1d(np.where(aligned, -a_n, 0.0), size=width, axis=0,
                              origin=(width - 1) // 2, mode="nearest")
    return still & (impact > (params.decel if decel is None else decel)), v_t


def run_state_machine(smooth: np.ndarray, start_ok: np.ndarray, v_t: np.ndarray,
                      params: ContactParams, block: int = 128) -> list[tuple[int, int, int]]:
    """Contact spans (sample column, first frame, last frame) from per-frame start and end tests.

    Per column: a contact starts at the first allowed frame, anchors there, and ends at the first
    later frame that drifts or slides too far (searched a block of frames at a time); the next one
    may start at that very frame."""
    T, K = start_ok.shape
    max_d2 = params.max_displacement ** 2
    spans: list[tuple[int, int, int]] = []
    for k in np.flatnonzero(start_ok.any(axis=0)):
        starts = np.flatnonzero(start_ok[:, k])
        t = int(starts[0])
        while True:
            anchor = smooth[t, k]
            end, lo = T, t + 1
            while lo < T:
                hi = min(T, lo + block)
                drift = np.sum((smooth[lo:hi, k] - anchor) ** 2, axis=1)
                over = (drift > max_d2) | (v_t[lo:hi, k] > params.slide_speed)
                if over.any():
                    end = lo + int(np.argmax(over))
                    break
                lo = hi
            spans.append((int(k), t, end - 1))
            later = starts[np.searchsorted(starts, end):]
            if end >= T or len(later) == 0:
                break
            t = int(later[0])
    return spans


def geom_kinematics(replay: Replay, params: ContactParams):
    """Savitzky-Golay smoothed pose, and its first and second derivatives, of every proxy that
    carries samples: (T, G, 12) arrays of position and flattened rotation. The filter is linear
    and a sample is an affine function of its proxy's pose, so filtering the G poses gives every
    sample's smoothed position, velocity and acceleration without filtering S trajectories."""
    T, G = replay.geom_pos.shape[:2]
    pose = np.concatenate([replay.geom_pos, replay.geom_rot.reshape(T, G, 9)], axis=2)
    return kinematics(pose, replay.fps, params)


def _at(pose: np.ndarray, local: np.ndarray, translate: bool) -> np.ndarray:
    """(T, n, 3) world vectors of local points (translate) or directions under a (T, 12) pose."""
    rot = pose[:, 3:].reshape(-1, 3, 3).astype(np.float32)
    out = np.matmul(rot, local.T.astype(np.float32)).transpose(0, 2, 1)
    return out + pose[:, None, :3].astype(np.float32) if translate else out


def detect_contacts(replay: Replay, params: ContactParams = ContactParams()) -> Contacts:
    """The contact point cloud of a replayed clip, one proxy's samples at a time."""
    T, fps = replay.num_frames, replay.fps
    if T < 3:
        return empty_contacts(replay.link_names)
    lowest = replay.samples_at(0)[:, 2].min()
    min_frames = int(np.ceil(params.min_duration * fps))
    carried_frames = int(np.ceil(params.carried_min_duration * fps))
    _, _, root_acc = kinematics(replay.root_pos[:, None, :], fps, params)
    carried_link = np.array([any(n.endswith(k) for k in params.carried_links) for n in replay.link_names], bool)
    smooth_pose, vel_pose, acc_pose = geom_kinematics(replay, params)
    raw_pose = np.concatenate([replay.geom_pos, replay.geom_rot.reshape(T, -1, 9)], axis=2)
    rows = []
    for g in np.unique(replay.sample_geom):
        index = np.flatnonzero(replay.sample_geom == g)
        local, local_n = replay.sample_local[index], replay.normal_local[index]
        smooth = _at(smooth_pose[:, g], local, True)
        vel = _at(vel_pose[:, g], local, True)
        acc = _at(acc_pose[:, g], local, True)
        nrm = _at(raw_pose[:, g], local_n, False)
        carried = carried_link[replay.sample_link[index[0]]]
        if carried:
            acc = acc - root_acc.astype(np.float32)
        start_ok, v_t = contact_onsets(vel, acc, nrm, fps, params,
                                       params.carried_decel if carried else params.decel)
        first = _at(raw_pose[:1, g], local, True)[0]
        supporting = first[:, 2] < lowest + params.initial_band
        start_ok[0] |= supporting & (v_t[0] < params.still_tangent_speed)
        shortest = carried_frames if carried else min_frames
        for k, a, b in run_state_machine(smooth, start_ok, v_t, params):
            if b - a + 1 < shortest:
                continue
            n = nrm[a:b + 1, k].mean(axis=0, dtype=np.float64)
            rows.append((smooth[a:b + 1, k].mean(axis=0, dtype=np.float64), n / max(np.linalg.norm(n), 1e-9),
                         replay.sample_link[index[k]], index[k], a, b))
    if not rows:
        return empty_contacts(replay.link_names)
    rows.sort(key=lambda r: (r[3], r[4]))  # by sample, then start
    return Contacts(
        position=np.array([r[0] for r in rows]), normal=np.array([r[1] for r in rows]),
        link=np.array([r[2] for r in rows], int), sample=np.array([r[3] for r in rows], int),
        first_frame=np.array([r[4] for r in rows], int), last_frame=np.array([r[5] for r in rows], int),
        link_names=replay.link_names)


def plausible_supports(contacts: Contacts, params: ContactParams = ContactParams()) -> Contacts:
    """Drop contacts that no static support could make: a shin or foot held against a wall-like
    surface is a leg pausing mid-stride, not a support."""
    names = np.array(contacts.link_names)[contacts.link] if len(contacts) else np.zeros(0, str)
    legs = np.array([any(n.endswith(k) for k in params.upward_links) for n in names], bool)
    upward = -contacts.normal[:, 2] > params.upward_cos
    return contacts.subset(~legs | upward)
