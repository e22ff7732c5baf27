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
