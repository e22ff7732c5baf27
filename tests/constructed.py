"""Motions with known geometry, built directly as qpos (no IK): the G1 in its zero pose, moved rigidly.

In the zero pose the soles are SOLE_CLEARANCE above the root height minus STAND_HEIGHT, so a root
at z = STAND_HEIGHT + h puts the soles on a surface at height h.
"""

from __future__ import annotations

import numpy as np

from terrainforge.motion import Motion

STAND_HEIGHT = 0.793 - 0.0011   # root height with the soles on z = 0 in the zero pose
FPS = 50.0


def rigid_motion(xyz: np.ndarray, yaw: np.ndarray | None = None) -> Motion:
    """The zero-pose robot following a root path (T, 3), optional yaw (T,)."""
    T = len(xyz)
    qpos = np.zeros((T, 36))
    qpos[:, :3] = xyz
    yaw = np.zeros(T) if yaw is None else yaw
    qpos[:, 3] = np.cos(yaw / 2)
    qpos[:, 6] = np.sin(yaw / 2)
    return Motion(qpos=qpos, fps=FPS, source="constructed")


def hop_onto(height: float, distance: float = 1.0, stand: float = 1.0, flight: float = 0.6,
             rest: float = 3.0, apex: float = 0.25) -> Motion:
    """Stand on the floor, hop along x onto a surface at `height`, land (sharp stop) and rest."""
    n0, n1, n2 = int(stand * FPS), int(flight * FPS), int(rest * FPS)
    s = np.linspace(0.0, 1.0, n1 + 1)[1:]
    x = np.concatenate([np.zeros(n0), distance * s, np.full(n2, distance)])
    arc = height * s + 4 * (apex + max(height, 0) / 2) * s * (1 - s)
    z = np.concatenate([np.zeros(n0), arc, np.full(n2, height)]) + STAND_HEIGHT
    return rigid_motion(np.stack([x, np.zeros_like(x), z], axis=1))


def slow_hover(height: float = 0.3, duration: float = 3.0) -> Motion:
    """Rise from the floor and settle at `height` gently (no impact): a pause in the air, no support."""
    n = int(duration * FPS)
    s = np.linspace(0.0, 1.0, n)
    ease = 0.5 - 0.5 * np.cos(np.pi * np.clip(s * 1.5, 0, 1))   # smooth start and smooth stop
    z = STAND_HEIGHT + height * ease
    z = np.concatenate([np.full(int(FPS), STAND_HEIGHT), z, np.full(int(2 * FPS), z[-1])])
    return rigid_motion(np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1))


def _ease(s: np.ndarray) -> np.ndarray:
    """0 -> 1 with zero velocity at both ends (cosine)."""
    s = np.clip(s, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * s)


def glide_onto_tread(height: float = 0.12, stance: float = 0.3, drift: float = 0.02) -> Motion:
    """The right foot stays on the floor; the left foot swings forward onto a tread at `height`,
    lowering itself the last 3 cm over 0.4 s (peak deceleration under 1 m/s^2: no impact spike),
    stands `stance` s while skating `drift` m forward and sinking 1 cm, then steps back down."""
    from terrainforge.synth.ik import G1IK, IKTarget, quat_from_rpy
    ik = G1IK()
    lift, glide, lower, back = 0.4, 0.3, 0.4, 0.6
    n = [int(round(x * FPS)) for x in (0.6, lift, glide, lower, stance, back, 0.8)]
    home, tread = np.array([0.0, 0.1, 0.0]), np.array([0.3, 0.1, height])
    left = [np.tile(home, (n[0], 1))]
    s = _ease(np.linspace(0, 1, n[1]))[:, None]
    up = np.array([0.05, 0.1, height + 0.03 + 0.05])
    left.append(home + s * (up - home))
    s = _ease(np.linspace(0, 1, n[2]))[:, None]
    above = tread + [0.0, 0.0, 0.03]
    left.append(up + s * (above - up))
    s = _ease(np.linspace(0, 1, n[3]))[:, None]
    left.append(above + s * (tread - above))
    s = np.linspace(0, 1, n[4])[:, None]
    left.append(tread + s * np.array([drift, 0.0, -0.01]))
    end = left[-1][-1]
    s = _ease(np.linspace(0, 1, n[5]))[:, None]
    arc = np.sin(np.pi * s) * np.array([0.0, 0.0, 0.08])
    left.append(end + s * (home - end) + arc)
    left.append(np.tile(home, (n[6], 1)))
    left = np.concatenate(left)
    T = len(left)
    right = np.tile([0.0, -0.1, 0.0], (T, 1))
    pelvis_x = 0.1 * _ease(np.linspace(-0.5, 2.0, T))
    targets = [IKTarget(pelvis_pos=np.array([pelvis_x[t], 0.0, 0.74]), pelvis_quat=quat_from_rpy(0, 0, 0),
                        foot_pos=np.stack([left[t], right[t]]), foot_yaw=np.zeros(2),
                        foot_weight=np.array([100.0, 100.0])) for t in range(T)]
    qpos, _, _ = ik.solve_trajectory(targets)
    return Motion(qpos=qpos, fps=FPS, source="constructed")


# G1 joint columns of qpos (7 + the joint's index in the standard order)
HIP_PITCH, KNEE, ANKLE_PITCH = (7, 13), (10, 16), (11, 17)
SHOULDER_PITCH, ELBOW = (22, 29), (25, 32)


def carry_box(reach: float = 0.8, hold: float = 1.0, walk: float = 1.5) -> Motion:
    """Stand, raise both arms forward onto a box's sides and stop them sharply there, hold, then
    walk `walk` m with the arms fixed: the box moves with the hands."""
    fps = FPS
    n0, n1, n2, n3, n4 = int(fps), int(reach * fps), int(hold * fps), int(2.0 * fps), int(fps)
    T = n0 + n1 + n2 + n3 + n4
    qpos = np.zeros((T, 36))
    qpos[:, 3] = 1.0
    qpos[:, 2] = STAND_HEIGHT
    s = np.concatenate([np.zeros(n0), np.linspace(0, 1, n1) ** 0.5, np.ones(n2 + n3 + n4)])  # sharp stop
    for j in SHOULDER_PITCH:
        qpos[:, j] = -1.2 * s
    for j in ELBOW:
        qpos[:, j] = 0.3 * s
    x = np.concatenate([np.zeros(n0 + n1 + n2), walk * _ease(np.linspace(0, 1, n3)), np.full(n4, walk)])
    qpos[:, 0] = x
    return Motion(qpos=qpos, fps=fps, source="constructed")


def sit_at_end(seated: float = 0.3, lower: float = 1.0) -> Motion:
    """Stand 1 s, lower into a seated pose (hips and knees at 90 degrees, shins vertical, soles on
    the floor where they stood) over `lower` s, and stay seated for the last `seated` s of the clip:
    the seat is under the hips, at their lowest point."""
    import mujoco
    from terrainforge.robot import load_robot
    model = load_robot()
    data = mujoco.MjData(model)
    sit = np.zeros(36)
    sit[3] = 1.0
    for j in HIP_PITCH:
        sit[j] = -1.57
    for j in KNEE:
        sit[j] = 1.57
    data.qpos[:] = sit
    mujoco.mj_kinematics(model, data)
    feet = [model.body(n).id for n in ("left_ankle_roll_link", "right_ankle_roll_link")]
    # the soles stay where the robot stood: the pelvis moves back over the seat as it lowers
    sit[0] = -data.xpos[feet, 0].mean()
    drop = 0.035 - data.xpos[feet, 2].mean()          # sole 3.5 cm below the ankle-roll frame
    n0, n1, n2 = int(FPS), int(lower * FPS), int(seated * FPS)
    s = np.concatenate([np.zeros(n0), _ease(np.linspace(0, 1, n1)), np.ones(n2)])[:, None]
    stand = np.zeros(36)
    stand[3], stand[2] = 1.0, STAND_HEIGHT
    sit[2] = drop
    return Motion(qpos=stand + s * (sit - stand), fps=FPS, source="constructed")


def start_on_tread(low: float = 0.15, high: float = 0.35, stand: float = 0.3) -> Motion:
    """Stand `stand` s on a level at `low` (the clip never touches z = 0), hop onto `high`, rest."""
    motion = hop_onto(high - low, stand=stand)
    motion.qpos[:, 2] += low
    return motion


def held_arms(jitter: float = 0.003, duration: float = 5.0, seed: int = 0) -> Motion:
    """Stand still with both arms held forward (shoulders -0.6 rad, elbows 0.8 rad), every arm joint
    jittering by `jitter` rad (white, per frame) as mocap tracking does: nothing is touched."""
    T = int(duration * FPS)
    xyz = np.zeros((T, 3))
    xyz[:, 2] = STAND_HEIGHT
    qpos = rigid_motion(xyz).qpos
    for j in SHOULDER_PITCH:
        qpos[:, j] = -0.6
    for j in ELBOW:
        qpos[:, j] = 0.8
    qpos[:, 22:36] += np.random.default_rng(seed).normal(0.0, jitter, (T, 14))   # both arms' joints
    return Motion(qpos=qpos, fps=FPS, source="constructed")


def slide_while_seated(slide: float = 0.08, seated: float = 1.5) -> Motion:
    """`sit_at_end` with the whole body sliding `slide` m along x over its seated part (a pelvis
    shifting across its seat)."""
    motion = sit_at_end(seated=seated)
    n = int(seated * FPS)
    motion.qpos[-n:, 0] += slide * np.linspace(0.0, 1.0, n)
    return motion


def start_on_tread_pitched(low: float = 0.15, high: float = 0.35, pitch: float = 0.15,
                           stand: float = 0.5) -> Motion:
    """`start_on_tread` with both feet pitched by `pitch` rad at the ankles (retargeted feet stand
    pitched, some on their tip): the soles' lowest point is then below `low`, and the caller
    lifts the clip by what a replay measures."""
    motion = start_on_tread(low, high, stand=stand)
    for j in ANKLE_PITCH:
        motion.qpos[:, j] = pitch
    return motion
