"""Evaluation metrics of one rollout, as the report defines them (docs/wbc-eval.md).

All inputs are world-frame arrays of one clip's rollout, one row per control step (50 Hz), the
reference being the clip in its terrain's frame (the frame the robot is started in):

* MPKPE (mm): mean over steps and tracked links of |p_robot - p_ref|;
* RootPos (mm): mean |root_robot - root_ref|;  RootVel (mm/s): mean |v_robot - v_ref|;
* joint jerk (rad/s^3): mean over steps and joints of |d^3 q / dt^3| (third finite difference of
  the measured joint positions);
* success (Standard, Terrain, Implausible): no step deviates (`SuccessCriterion`);
* Fall SR: the robot stands up and resumes tracking (`recovered`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wbc.data import DT


def _angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions (..., 4), sign-invariant."""
    dot = np.abs(np.sum(qa * qb, axis=-1))
    return 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))


def _up_z(q: np.ndarray) -> np.ndarray:
    """z component of the body's up axis in the world (cos of its tilt); q (..., 4) w x y z."""
    w, x, y, _ = np.moveaxis(q, -1, 0)
    return 1.0 - 2.0 * (x * x + y * y)


def mpkpe_mm(body_pos: np.ndarray, ref_body_pos: np.ndarray) -> float:
    """body_pos, ref_body_pos (T, B, 3) m -> mean per-keypoint position error in mm."""
    return float(np.linalg.norm(body_pos - ref_body_pos, axis=-1).mean() * 1e3)


def root_pos_mm(root_pos: np.ndarray, ref_root_pos: np.ndarray) -> float:
    """(T, 3) m -> mean root position error in mm."""
    return float(np.linalg.norm(root_pos - ref_root_pos, axis=-1).mean() * 1e3)


def root_vel_mm_s(root_vel: np.ndarray, ref_root_vel: np.ndarray) -> float:
    """(T, 3) m/s world linear velocities -> mean error in mm/s."""
    return float(np.linalg.norm(root_vel - ref_root_vel, axis=-1).mean() * 1e3)


def joint_jerk(joint_pos: np.ndarray, dt: float = DT) -> float:
    """(T, J) rad -> mean |third finite difference| / dt^3 in rad/s^3 (nan below 4 steps)."""
    if len(joint_pos) < 4:
        return float("nan")
    return float(np.abs(np.diff(joint_pos, n=3, axis=0)).mean() / dt ** 3)


@dataclass(frozen=True)
class SuccessCriterion:
    """The deviation-from-reference criterion of the report's appendix.

    A step deviates when the base (pelvis) or the torso link is farther than `translation` from
    its reference position, or rotated more than `orientation` from its reference orientation,
    or when the robot has fallen: the base more than `fall_height` below its reference height,
    or its up axis tilted so that the z component of the up axis differs from the reference's
    by more than `fall_tilt` (the training terminations, docs/wbc-env.md).

    Parameters
    ----------
    translation : float, default 0.5 (m), range (0, inf)
        The customary tracking-evaluation cutoff (PHC's 0.5 m); twice the training's 0.25 m
        height termination, so the slack the policy was trained with is not a failure.
    orientation : float, default 1.0 (rad, ~57 deg), range (0, pi]
        Beyond it the link faces a visibly different way (a turn missed, a body bent over).
    fall_height : float, default 0.25 (m), range (0, inf)
    fall_tilt : float, default 0.8, range (0, 2]
    """

    translation: float = 0.5
    orientation: float = 1.0
    fall_height: float = 0.25
    fall_tilt: float = 0.8

    def __post_init__(self):
        for name, hi in (("translation", np.inf), ("orientation", np.pi), ("fall_height", np.inf),
                         ("fall_tilt", 2.0)):
            v = getattr(self, name)
            if not (0.0 < v <= hi):
                raise ValueError(f"SuccessCriterion.{name} must be in (0, {hi}], not {v}")

    def deviates(self, base_pos, base_quat, torso_pos, torso_quat,
                 ref_base_pos, ref_base_quat, ref_torso_pos, ref_torso_quat) -> np.ndarray:
        """(T,) bool per step; positions (T, 3), quaternions (T, 4) w x y z, world frame."""
        bad = np.zeros(len(base_pos), bool)
        for p, q, rp, rq in ((base_pos, base_quat, ref_base_pos, ref_base_quat),
                             (torso_pos, torso_quat, ref_torso_pos, ref_torso_quat)):
            bad |= np.linalg.norm(p - rp, axis=-1) > self.translation
            bad |= _angle(q, rq) > self.orientation
        bad |= (ref_base_pos[:, 2] - base_pos[:, 2]) > self.fall_height
        bad |= np.abs(_up_z(ref_base_quat) - _up_z(base_quat)) > self.fall_tilt
        return bad


def recovered(deviates: np.ndarray, hold_steps: int = 50) -> bool:
    """Fall SR of one rollout that started fallen: True when, before the clip ends, the robot
    tracks without deviating for `hold_steps` consecutive steps (1 s at 50 Hz: stood up and
    resumed tracking, not merely passing through the tolerance while tumbling). A clip shorter
    than `hold_steps` must not deviate on its last steps."""
    ok = ~np.asarray(deviates, bool)
    need = min(int(hold_steps), len(ok))
    if need == 0:
        return False
    run = 0
    for v in ok:
        run = run + 1 if v else 0
        if run >= need:
            return True
    return False


@dataclass
class Rollout:
    """World-frame trajectories of one clip's rollout (T steps, B tracked bodies)."""

    body_pos: np.ndarray        # (T, B, 3)
    ref_body_pos: np.ndarray    # (T, B, 3)
    body_quat: np.ndarray       # (T, B, 4)
    ref_body_quat: np.ndarray   # (T, B, 4)
    root_vel: np.ndarray        # (T, 3) world
    ref_root_vel: np.ndarray    # (T, 3)
    joint_pos: np.ndarray       # (T, 29)


def rollout_metrics(r: Rollout, criterion: SuccessCriterion, base: int, torso: int,
                    fallen_start: bool = False, hold_steps: int = 50) -> dict:
    """Per-clip metrics; `base`, `torso` index the body axis. For a fallen start `success` is
    the recovery (Fall SR), otherwise 'no step deviates'."""
    dev = criterion.deviates(r.body_pos[:, base], r.body_quat[:, base], r.body_pos[:, torso],
                             r.body_quat[:, torso], r.ref_body_pos[:, base], r.ref_body_quat[:, base],
                             r.ref_body_pos[:, torso], r.ref_body_quat[:, torso])
    success = recovered(dev, hold_steps) if fallen_start else not dev.any()
    return {"mpkpe_mm": mpkpe_mm(r.body_pos, r.ref_body_pos),
            "root_pos_mm": root_pos_mm(r.body_pos[:, base], r.ref_body_pos[:, base]),
            "root_vel_mm_s": root_vel_mm_s(r.root_vel, r.ref_root_vel),
            "jerk_rad_s3": joint_jerk(r.joint_pos),
            "success": bool(success), "deviating_steps": int(dev.sum()), "steps": int(len(dev))}
