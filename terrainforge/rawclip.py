"""What every format reader returns before validation and resampling, and the helpers they share."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from terrainforge.motion import _err


@dataclass(frozen=True)
class RawClip:
    """One clip as read: `qpos` (T, 36) root xyz, quaternion w x y z, 29 joints in G1 order.

    `object_pose` (T, 7) x y z, quaternion w x y z of a moving object, when the file has one;
    `fps_assumed` says that `fps` is a format's default rather than read from the file or given;
    `joints_filled` names the G1 joints the file lacked (set to the default pose).
    """

    qpos: np.ndarray
    fps: float
    fps_assumed: bool = False
    object_pose: np.ndarray | None = None
    joints_filled: tuple[str, ...] = ()


def first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def check_fps(path: Path, fps: Any, where: str) -> float:
    try:
        value = float(np.asarray(fps, dtype=np.float64).reshape(-1)[0])
    except (TypeError, ValueError, IndexError):
        raise _err(path, f"fps {fps!r} from {where} is not a number", "a positive frame rate") from None
    if not np.isfinite(value) or value <= 0:
        raise _err(path, f"fps {value} from {where}", "a positive frame rate")
    return value


def quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return q[..., [3, 0, 1, 2]]


def numeric(path: Path, value: Any, what: str, hint: str) -> np.ndarray:
    """`value` as a float64 array, or a MotionError naming `what`."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _err(path, f"{what} is not a numeric array", hint) from None
    return arr
