"""Joint columns by name: files that list their joints are put in G1 order by name.

A file that carries `joint_names` (or `dof_names`) may list the 29 G1 joints in any order; a
name may omit the `_joint` suffix. Joints the G1 lacks are refused, naming them: their values
have nowhere to go, and dropping them silently would hide a file for another robot. G1 joints the
file lacks are refused too, unless the caller asks to fill them: they are then set to the model's
reference pose (`DEFAULT_JOINT_POS`, MuJoCo's qpos0, where every G1 hinge is at 0 rad), and the
filled names are returned so that the run can say so per clip.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from terrainforge.motion import G1_JOINT_NAMES, NUM_JOINTS, _err

DEFAULT_JOINT_POS = 0.0
"""Angle (rad) of a joint the file lacks, when filling is asked for: the G1 MJCF's reference pose."""


def _axis(name: str) -> tuple[float, float, float]:
    # G1 hinges turn about their frame's x (roll), y (pitch, knee, elbow) or z (yaw) axis
    if "roll" in name:
        return (1.0, 0.0, 0.0)
    if "yaw" in name:
        return (0.0, 0.0, 1.0)
    return (0.0, 1.0, 0.0)


G1_JOINT_AXES: np.ndarray = np.array([_axis(n) for n in G1_JOINT_NAMES])
"""(29, 3) each G1 joint's hinge axis in its own frame (checked against the MJCF by the tests)."""


def _listed(names: list[str], limit: int = 4) -> str:
    more = f" and {len(names) - limit} more" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more


def decode_names(raw: object) -> list[str] | None:
    """Joint names from an array or list of strings (bytes decoded); None when not a list of strings."""
    try:
        items = list(np.asarray(raw).reshape(-1))
    except (TypeError, ValueError):
        return None
    out = []
    for item in items:
        if isinstance(item, (bytes, np.bytes_)):
            item = bytes(item).decode("utf-8", errors="replace")
        if not isinstance(item, str):
            return None
        out.append(str(item).strip())
    return out


def to_g1_order(path: Path | str, joints: np.ndarray, names: list[str] | None,
                fill_missing: bool = False, where: str = "") -> tuple[np.ndarray, tuple[str, ...]]:
    """Joint values (T, J) in the file's order -> ((T, 29) in G1 order, names of filled joints).

    `names` (length J) are the file's joint names, or None when it has none: then J must be 29
    and the columns are taken to be in G1 order. MotionError (naming `path`) on duplicates,
    joints the G1 lacks, or G1 joints the file lacks without `fill_missing`.
    """
    at = f"{where}: " if where else ""
    j = np.asarray(joints, dtype=np.float64)
    if names is None:
        if j.shape[1] != NUM_JOINTS:
            raise _err(path, f"{at}{j.shape[1]} joint columns and no joint_names",
                       f"{NUM_JOINTS} G1 joints in the standard order, or joint_names saying which")
        return j, ()
    if len(names) != j.shape[1]:
        raise _err(path, f"{at}{len(names)} joint_names for {j.shape[1]} joint columns",
                   "one name per joint column")
    index = {n: i for i, n in enumerate(G1_JOINT_NAMES)}
    index.update({n[: -len("_joint")]: i for i, n in enumerate(G1_JOINT_NAMES)})
    column: dict[int, int] = {}
    extra, dupes = [], []
    for c, name in enumerate(names):
        g = index.get(name)
        if g is None:
            extra.append(name)
        elif g in column:
            dupes.append(name)
        else:
            column[g] = c
    if dupes:
        raise _err(path, f"{at}joint_names repeat {_listed(dupes)}", "each G1 joint once")
    if extra:
        raise _err(path, f"{at}joint_names list {len(extra)} joint(s) the G1 lacks: {_listed(extra)}",
                   f"the {NUM_JOINTS} G1 joints ({G1_JOINT_NAMES[0]}, ...)")
    missing = [G1_JOINT_NAMES[g] for g in range(NUM_JOINTS) if g not in column]
    if missing and not fill_missing:
        raise _err(path, f"{at}lacks {len(missing)} G1 joint(s): {_listed(missing)}",
                   f"all {NUM_JOINTS} G1 joints, or --fill-missing-joints to set them to the default pose")
    out = np.full((j.shape[0], NUM_JOINTS), DEFAULT_JOINT_POS)
    for g, c in column.items():
        out[:, g] = j[:, c]
    return out, tuple(missing)
