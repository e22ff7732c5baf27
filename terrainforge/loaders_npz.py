"""NumPy archive readers: qpos npz in either published column order, and BeyondMimic/mjlab npz.

Two projects publish a full G1 qpos under different column orders:

- OmniRetarget (`qpos`): [qw qx qy qz, x y z, joints], and (T, 43) when the object's pose
  [qw qx qy qz, x y z] follows the robot;
- holosoma (`joint_pos`, and this package's `write_qpos_npz` under `qpos`): [x y z, qw qx qy qz,
  joints].

`qpos_layout` tells them apart by content: a root quaternion has unit norm on every frame, and
the four columns that hold it are the ones that do (a position block is unit length on every
frame only by accident). A file where both blocks pass is refused with both readings named;
`format="omniretarget_npz"` or `"holosoma_npz"` forces one.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from terrainforge.joints import decode_names, to_g1_order
from terrainforge.npzread import LazyNpz
from terrainforge.motion import NUM_JOINTS, QUAT_NORM_TOL, MotionError, _err
from terrainforge.rawclip import RawClip, check_fps, first_line

OMNIRETARGET, HOLOSOMA = "omniretarget", "holosoma"
LAYOUT_FORMATS = {OMNIRETARGET: "omniretarget_npz", HOLOSOMA: "holosoma_npz"}
_QUAT_COLS = {OMNIRETARGET: slice(0, 4), HOLOSOMA: slice(3, 7)}
_POS_COLS = {OMNIRETARGET: slice(4, 7), HOLOSOMA: slice(0, 3)}
_READING = {OMNIRETARGET: "OmniRetarget [qw qx qy qz, x y z, joints]",
            HOLOSOMA: "holosoma [x y z, qw qx qy qz, joints]"}
OBJECT_COLS = 7


def open_npz(path: Path) -> LazyNpz:
    """The archive's members, decompressed only when read and refused above a size cap
    (`terrainforge.npzread`): an unused 2 GB member of a 2 MB file is never inflated."""
    try:
        return LazyNpz(path, lambda what, expected: _err(path, what, expected))
    except (zipfile.BadZipFile, EOFError) as exc:
        raise _err(path, f"not a readable npz archive: {first_line(exc)}", "a NumPy .npz file") from None
    except (OSError, ValueError) as exc:
        raise _err(path, f"cannot read npz: {first_line(exc)}", "a NumPy .npz file") from None


def npz_fps(path: Path, d: dict[str, np.ndarray], fps: float | None, keys_hint: str) -> float:
    if fps is not None:
        return fps
    if "fps" not in d:
        raise _err(path, "npz has no 'fps' key and no fps= was given", f"keys {keys_hint}")
    return check_fps(path, d["fps"], "key 'fps'")


def _unit_everywhere(block: np.ndarray) -> tuple[bool, float, int]:
    """(every row of the (T, 4) block is a unit quaternion, the worst |norm - 1|'s norm, its frame).

    Rows with non-finite values are left out: validation names them afterwards."""
    off = np.abs(np.linalg.norm(block, axis=1) - 1.0)
    off = np.where(np.isfinite(off), off, -1.0)
    worst = int(np.argmax(off)) if off.size else 0
    norm = float(np.linalg.norm(block[worst])) if off.size else 1.0
    seen = off >= 0.0
    return bool(seen.any() and np.all(off[seen] <= QUAT_NORM_TOL)), norm, worst


def qpos_layout(qpos: np.ndarray, source: object = "") -> str:
    """`OMNIRETARGET` or `HOLOSOMA`: which 4-column block of a (T, >= 7) qpos is the root quaternion.

    MotionError (naming `source`) when both blocks are unit quaternions on every frame (the file
    is ambiguous: pass the format) or neither is.
    """
    q = np.asarray(qpos, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] < 7 or q.shape[0] == 0:
        raise _err(source, f"qpos has shape {tuple(q.shape)}", "(T, 7 + joints) with T >= 1")
    found = {name: _unit_everywhere(q[:, cols]) for name, cols in _QUAT_COLS.items()}
    ok = [name for name, (unit, _, _) in found.items() if unit]
    both = f"{_READING[OMNIRETARGET]} or {_READING[HOLOSOMA]}"
    if len(ok) == 2:
        raise _err(source, "qpos columns 0-3 and 3-6 are both unit quaternions on every frame: "
                   f"ambiguous column order ({both})",
                   "pass --format omniretarget_npz or --format holosoma_npz")
    if not ok:
        o, h = found[OMNIRETARGET], found[HOLOSOMA]
        raise _err(source, f"no root quaternion in qpos: columns 0-3 have norm {o[1]:.4g} in frame {o[2]} "
                   f"({_READING[OMNIRETARGET]}), columns 3-6 norm {h[1]:.4g} in frame {h[2]} "
                   f"({_READING[HOLOSOMA]})", f"unit quaternions, |norm - 1| <= {QUAT_NORM_TOL}")
    return ok[0]


def _to_xyz_wxyz(block: np.ndarray, layout: str) -> np.ndarray:
    """A (T, 7) pose in `layout`'s order -> x y z, qw qx qy qz."""
    return np.concatenate([block[:, _POS_COLS[layout]], block[:, _QUAT_COLS[layout]]], axis=1)


def _object_layout(path: Path, block: np.ndarray, robot_layout: str) -> str:
    """The object's pose follows the robot's order unless only the other order has a unit quaternion."""
    try:
        return qpos_layout(block, path)
    except MotionError:
        if _unit_everywhere(block[:, _QUAT_COLS[robot_layout]])[0]:
            return robot_layout
        raise _err(path, "the 7 object columns after the robot hold no unit quaternion",
                   "an object pose [qw qx qy qz, x y z] on every frame") from None


_QPOS_HINT = ("'qpos' (OmniRetarget: qw qx qy qz, x y z, 29 joints [, object qw qx qy qz x y z]) or "
              "'joint_pos' (holosoma: x y z, qw qx qy qz, 29 joints), 'fps'")


def read_qpos_npz(path: Path, fps: float | None, layout: str | None = None,
                  fill_missing: bool = False) -> RawClip:
    """A qpos npz; `layout` None detects the column order by content."""
    d = open_npz(path)
    key = "qpos" if "qpos" in d else "joint_pos" if "joint_pos" in d else None
    if key is None:
        raise _err(path, f"npz lacks 'qpos'/'joint_pos'; has {', '.join(sorted(d)) or 'no keys'}", _QPOS_HINT)
    arr = d[key]
    names = decode_names(d["joint_names"]) if "joint_names" in d else None
    joints = NUM_JOINTS if names is None else len(names)
    if arr.ndim != 2 or not np.issubdtype(arr.dtype, np.number) \
            or arr.shape[1] not in (7 + joints, 7 + joints + OBJECT_COLS):
        raise _err(path, f"key {key!r} has shape {arr.shape} dtype {arr.dtype}"
                   f"{'' if names is None else f' for {joints} joint_names'}", _QPOS_HINT)
    arr = arr.astype(np.float64)
    robot = arr[:, : 7 + joints]
    if layout is None:
        layout = qpos_layout(robot, path)
    qpos = np.empty((arr.shape[0], 7 + NUM_JOINTS))
    qpos[:, :7] = _to_xyz_wxyz(robot[:, :7], layout)
    qpos[:, 7:], filled = to_g1_order(path, robot[:, 7:], names, fill_missing)
    obj = None
    if arr.shape[1] == 7 + joints + OBJECT_COLS:
        block = arr[:, 7 + joints:]
        obj = _to_xyz_wxyz(block, _object_layout(path, block, layout))
        if not np.all(np.isfinite(obj)):
            raise _err(path, "non-finite object pose", "finite numbers in every frame")
    return RawClip(qpos, npz_fps(path, d, fps, _QPOS_HINT), object_pose=obj, joints_filled=filled)


def read_beyondmimic_npz(path: Path, fps: float | None, fill_missing: bool = False) -> RawClip:
    d = open_npz(path)
    hint = "'fps', 'joint_pos' (T, 29), 'body_pos_w' (T, B, 3), 'body_quat_w' (T, B, 4) w x y z"
    missing = [k for k in ("joint_pos", "body_pos_w", "body_quat_w") if k not in d]
    if missing:
        raise _err(path, f"npz lacks {', '.join(repr(k) for k in missing)}", hint)
    jp, bp, bq = d["joint_pos"], d["body_pos_w"], d["body_quat_w"]
    names = decode_names(d["joint_names"]) if "joint_names" in d else None
    if jp.ndim != 2 or jp.shape[1] != (NUM_JOINTS if names is None else len(names)):
        raise _err(path, f"'joint_pos' has shape {jp.shape}", hint)
    n = jp.shape[0]
    if bp.ndim != 3 or bp.shape[0] != n or bp.shape[2] != 3 or bp.shape[1] < 1:
        raise _err(path, f"'body_pos_w' has shape {bp.shape} for {n} frames", hint)
    if bq.shape != bp.shape[:2] + (4,):
        raise _err(path, f"'body_quat_w' has shape {bq.shape}, body_pos_w {bp.shape}", hint)
    root = 0
    if "body_names" in d and d["body_names"].dtype.kind in "US":
        body_names = [str(x) for x in d["body_names"].reshape(-1)]
        if "pelvis" in body_names:
            root = body_names.index("pelvis")
    qpos = np.empty((n, 7 + NUM_JOINTS), dtype=np.float64)
    qpos[:, 0:3] = bp[:, root]
    qpos[:, 3:7] = bq[:, root]
    qpos[:, 7:], filled = to_g1_order(path, jp, names, fill_missing)
    return RawClip(qpos, npz_fps(path, d, fps, hint), joints_filled=filled)


def detect_npz(path: Path) -> str:
    """The npz format name of `path` from its keys and, for a qpos, its column order."""
    d = open_npz(path)
    jp = d.get("joint_pos")
    names = decode_names(d["joint_names"]) if "joint_names" in d else None
    joints = NUM_JOINTS if names is None else len(names)
    if jp is not None and jp.ndim == 2 and jp.shape[1] == joints and "body_pos_w" in d:
        return "beyondmimic_npz"
    key = "qpos" if "qpos" in d else "joint_pos" if jp is not None else None
    arr = d.get(key) if key else None
    if arr is not None and arr.ndim == 2 and np.issubdtype(arr.dtype, np.number) \
            and arr.shape[1] in (7 + joints, 7 + joints + OBJECT_COLS):
        return LAYOUT_FORMATS[qpos_layout(arr[:, : 7 + joints], path)]
    shape = f"{key} {arr.shape}" if arr is not None else "no qpos/joint_pos"
    raise _err(path, f"npz layout not recognised: keys {', '.join(sorted(d)) or 'none'}; {shape}",
               "'qpos'/'joint_pos' (T, 36) or OmniRetarget (T, 43), or BeyondMimic 'joint_pos' (T, 29) "
               "+ 'body_pos_w'")
