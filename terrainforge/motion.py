"""The `Motion` every loader returns and every stage reads.

Conventions (fixed by DESIGN.md): z up, metres, radians, quaternions w x y z.
`qpos` rows are root xyz, root quaternion w x y z, then the 29 G1 joint angles in
the standard order of `G1_JOINT_NAMES`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TARGET_FPS = 50.0
NUM_JOINTS = 29
QPOS_DIM = 7 + NUM_JOINTS

G1_JOINT_NAMES: tuple[str, ...] = (
    "left_hip_pitch_joint", "left_hip_roll_joint", "left_hip_yaw_joint",
    "left_knee_joint", "left_ankle_pitch_joint", "left_ankle_roll_joint",
    "right_hip_pitch_joint", "right_hip_roll_joint", "right_hip_yaw_joint",
    "right_knee_joint", "right_ankle_pitch_joint", "right_ankle_roll_joint",
    "waist_yaw_joint", "waist_roll_joint", "waist_pitch_joint",
    "left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_shoulder_yaw_joint",
    "left_elbow_joint", "left_wrist_roll_joint", "left_wrist_pitch_joint", "left_wrist_yaw_joint",
    "right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_shoulder_yaw_joint",
    "right_elbow_joint", "right_wrist_roll_joint", "right_wrist_pitch_joint", "right_wrist_yaw_joint",
)


class MotionError(ValueError):
    """A motion file that cannot be read or fails validation; the message names file and problem."""


@dataclass(frozen=True)
class Motion:
    """One clip. `qpos` is (T, 36) float64 at `fps` (50 after loading).

    The optional fields say what the file brought besides the robot, with defaults for clips
    that bring nothing: `object_pose` (T, 7) = x y z, quaternion w x y z of a moving object the
    clip interacts with (OmniRetarget's robot-object clips), in the same frames as `qpos`;
    `source_fps` the file's frame rate and `fps_assumed` whether that rate was a default rather
    than read; `joints_filled` the G1 joints the file lacked, set to the model's default pose.
    """

    qpos: np.ndarray
    fps: float
    source: str = ""
    object_pose: np.ndarray | None = None
    source_fps: float | None = None
    fps_assumed: bool = False
    joints_filled: tuple[str, ...] = ()

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])

    @property
    def duration(self) -> float:
        return self.num_frames / self.fps


# --------------------------------------------------------------------------------------------
# Joint limits, validation, quaternion hygiene and resampling
# --------------------------------------------------------------------------------------------

# Position limits (rad) of the G1 29-DoF joints in `G1_JOINT_NAMES` order, as in the mjlab 1.6.0
# `g1.xml` (`g1_29dof_rev_1_0`). Used only to tell radians from degrees, never to clip.
G1_JOINT_LIMITS: np.ndarray = np.array([
    (-2.5307, 2.8798), (-0.5236, 2.9671), (-2.7576, 2.7576),
    (-0.0873, 2.8798), (-0.8727, 0.5236), (-0.2618, 0.2618),
    (-2.5307, 2.8798), (-2.9671, 0.5236), (-2.7576, 2.7576),
    (-0.0873, 2.8798), (-0.8727, 0.5236), (-0.2618, 0.2618),
    (-2.618, 2.618), (-0.52, 0.52), (-0.52, 0.52),
    (-3.0892, 2.6704), (-1.5882, 2.2515), (-2.618, 2.618),
    (-1.0472, 2.0944), (-1.9722, 1.9722), (-1.6144, 1.6144), (-1.6144, 1.6144),
    (-3.0892, 2.6704), (-2.2515, 1.5882), (-2.618, 2.618),
    (-1.0472, 2.0944), (-1.9722, 1.9722), (-1.6144, 1.6144), (-1.6144, 1.6144),
], dtype=np.float64)

MIN_FRAMES = 3
"""Fewest frames a clip may have."""
QUAT_NORM_TOL = 0.01
"""Largest accepted | |q| - 1 | of a root quaternion before it is normalised."""
JOINT_LIMIT_MARGIN = 0.35
"""Radians beyond a joint's range that still count as plausible (retargeting overshoot)."""
JOINT_OUT_OF_RANGE_FRACTION = 0.02
"""Largest fraction of joint values allowed beyond range + margin before the clip is refused."""
MAX_ROOT_HEIGHT = 3.0
"""Median root height (m) above which a clip is refused (e.g. centimetres given as metres)."""


def _err(source: object, what: str, expected: str) -> MotionError:
    """A one-line MotionError: '<source>: <what is wrong> (<what was expected>)'."""
    text = f"{source}: {what} ({expected})"
    return MotionError(" ".join(text.split()))


def validate_motion(qpos: np.ndarray, source: object = "") -> np.ndarray:
    """Check a raw `(T, 36)` qpos (root xyz m, quat w x y z, 29 joints rad) before any cleanup.

    Refuses (MotionError naming `source`, the frame and the problem): wrong shape, fewer than
    `MIN_FRAMES` frames, non-finite values, root quaternions whose norm is not near 1, joint
    angles that look like degrees, root heights that look like centimetres. Nothing is clipped.
    Returns the array as float64 (values unchanged).
    """
    try:
        q = np.asarray(qpos, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise _err(source, f"qpos is not numeric: {type(exc).__name__}", "a (T, 36) float array") from None
    if q.ndim != 2 or q.shape[1] != QPOS_DIM:
        raise _err(source, f"qpos has shape {tuple(q.shape)}",
                   f"(T, {QPOS_DIM}): root xyz, root quat w x y z, {NUM_JOINTS} joints")
    if q.shape[0] < MIN_FRAMES:
        raise _err(source, f"only {q.shape[0]} frame(s)", f"at least {MIN_FRAMES} frames")
    finite = np.isfinite(q)
    if not finite.all():
        bad_row, bad_col = np.argwhere(~finite)[0]
        raise _err(source, f"non-finite value {q[bad_row, bad_col]} in frame {bad_row} column {bad_col}",
                   "finite numbers in every frame")
    norms = np.linalg.norm(q[:, 3:7], axis=1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > QUAT_NORM_TOL)
    if bad.size:
        i = int(bad[0])
        raise _err(source, f"root quaternion norm {norms[i]:.4g} in frame {i} "
                   f"; {bad.size} frame(s) off", f"unit quaternions, |norm - 1| <= {QUAT_NORM_TOL}")
    joints = q[:, 7:]
    big = np.argwhere(np.abs(joints) > 2.0 * np.pi)
    if big.size:
        r, c = big[0]
        raise _err(source, f"joint angle {joints[r, c]:.4g} for {G1_JOINT_NAMES[c]} in frame {r} "
                   "exceeds 2*pi: looks like degrees", "joint angles in radians")
    lo, hi = G1_JOINT_LIMITS[:, 0], G1_JOINT_LIMITS[:, 1]
    beyond = np.maximum(lo - joints, joints - hi) > JOINT_LIMIT_MARGIN
    frac = float(beyond.mean())
    if frac > JOINT_OUT_OF_RANGE_FRACTION:
        worst = int(np.argmax(beyond.sum(axis=0)))
        first = int(np.flatnonzero(beyond[:, worst])[0])
        raise _err(source, f"{frac:.0%} of joint angles lie far outside the G1 ranges "
                   f"; worst {G1_JOINT_NAMES[worst]} = {joints[first, worst]:.4g} in frame {first}: "
                   "looks like degrees or a wrong joint order",
                   f"radians in G1 order, within the joint ranges +/- {JOINT_LIMIT_MARGIN} rad")
    z = float(np.median(q[:, 2]))
    if z > MAX_ROOT_HEIGHT:
        hint = ": looks like centimetres" if 30.0 <= z <= 300.0 else ""
        raise _err(source, f"median root height {z:.4g} m{hint}",
                   f"metres, a G1 pelvis height below {MAX_ROOT_HEIGHT} m")
    return q


def normalize_quats(quat_wxyz: np.ndarray) -> np.ndarray:
    """Unit quaternions (T, 4) w x y z, sign-continuous (q_t . q_{t-1} >= 0), first with w >= 0."""
    q = np.array(quat_wxyz, dtype=np.float64, copy=True)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if q.shape[0] == 0:
        return q
    flips = np.ones(q.shape[0])
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    flips[1:] = np.where(dots < 0.0, -1.0, 1.0)
    flips = np.cumprod(flips)
    if q[0, 0] < 0.0:
        flips = -flips
    return q * flips[:, None]


def clean_qpos(qpos: np.ndarray) -> np.ndarray:
    """A copy of `qpos` with root quaternions normalised and sign-continuous."""
    q = np.array(qpos, dtype=np.float64, copy=True)
    q[:, 3:7] = normalize_quats(q[:, 3:7])
    return q


def resample_pose(pose: np.ndarray, src_fps: float, dst_fps: float = TARGET_FPS) -> np.ndarray:
    """Resample rows of [x y z, quaternion w x y z, any further linear columns] (T, 7 + k).

    Output frames sit at t = k / dst_fps for every k with t <= (T - 1) / src_fps (the last
    source frame's time), so the clip keeps its duration. Positions and the further columns are
    interpolated linearly; the rotation by slerp (short arc). Quaternions come back unit length
    and sign-continuous.
    """
    from scipy.spatial.transform import Rotation, Slerp

    q = np.asarray(pose, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] < 7:
        raise ValueError(f"pose must be (T, 7 + k), got {q.shape}")
    if not (src_fps > 0 and dst_fps > 0):
        raise ValueError(f"fps must be positive, got {src_fps} -> {dst_fps}")
    n = q.shape[0]
    if n == 0:
        return q.copy()
    if n == 1 or float(src_fps) == float(dst_fps):
        return clean_qpos(q)
    t_src = np.arange(n) / float(src_fps)
    duration = t_src[-1]
    m = int(np.floor(duration * dst_fps + 1e-9)) + 1
    t_dst = np.minimum(np.arange(m) / float(dst_fps), duration)

    # Linear interpolation of every column, vectorised.
    pos = t_dst * src_fps
    i0 = np.clip(np.floor(pos).astype(np.int64), 0, n - 2)
    frac = (pos - i0)[:, None]
    out = q[i0] * (1.0 - frac) + q[i0 + 1] * frac

    quat = normalize_quats(q[:, 3:7])
    rots = Rotation.from_quat(quat[:, [1, 2, 3, 0]])  # scipy wants x y z w
    xyzw = Slerp(t_src, rots)(t_dst).as_quat()
    out[:, 3:7] = normalize_quats(xyzw[:, [3, 0, 1, 2]])
    return out


def resample(qpos: np.ndarray, src_fps: float, dst_fps: float = TARGET_FPS) -> np.ndarray:
    """Resample a `(T, 36)` qpos from `src_fps` to `dst_fps` (see `resample_pose`)."""
    q = np.asarray(qpos, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != QPOS_DIM:
        raise ValueError(f"qpos must be (T, {QPOS_DIM}), got {q.shape}")
    return resample_pose(q, src_fps, dst_fps)


MIN_SOURCE_FPS = 10.0
"""Lowest accepted source frame rate (Hz). Contact onsets are sharp decelerations lasting about a
tenth of a second; below 10 Hz they fall between frames, and resampling a mistyped rate (0.01)
to 50 Hz would invent hundreds of thousands of frames."""
MAX_SOURCE_FPS = 1000.0
"""Highest accepted source frame rate (Hz): above any optical motion capture in use; a larger
value (1e9) is a unit mistake and would collapse the clip to one frame."""
MAX_ROOT_SPEED = 15.0
"""Fastest root speed (m/s) between two source frames; above the human sprint record (12.4 m/s).
A faster jump is a teleport: clips concatenated without a reset, or a tracking glitch."""


def check_timing(qpos: np.ndarray, fps: float, source: object = "") -> None:
    """Refuse absurd source frame rates and root teleports (MotionError naming the value or frame).

    qpos: (T, 36) raw source frames; fps: their rate."""
    if not (MIN_SOURCE_FPS <= fps <= MAX_SOURCE_FPS):
        raise _err(source, f"frame rate {fps:g} Hz", f"{MIN_SOURCE_FPS:g} to {MAX_SOURCE_FPS:g} Hz")
    step = np.linalg.norm(np.diff(np.asarray(qpos)[:, :3], axis=0), axis=1)
    jumps = np.flatnonzero(step * fps > MAX_ROOT_SPEED)
    if jumps.size:
        i = int(jumps[0])
        raise _err(source, f"root jumps {step[i]:.3g} m between frames {i} and {i + 1} "
                   f"({step[i] * fps:.3g} m/s; {jumps.size} such jump(s)): a teleport",
                   f"root speed below {MAX_ROOT_SPEED:g} m/s; split the clip there")
