"""Pickle readers: one GMR/TWIST clip per file, or a motion library (PHC / ASAP / HumanoidVerse).

Both are read by `terrainforge.pickles.read_pickle`, which never runs code from the file.

- `gmr_pkl`: a dict holding one clip.
- `motion_lib_pkl`: a dict of clip name -> clip dict (`joblib.dump` of a motion library, plain
  or compressed). Each clip is one dataset row.

A clip dict may use either project's key names (first one present wins):
root translation `root_pos` (GMR) or `root_trans_offset` (PHC/ASAP) or `root_trans`; root
rotation `root_rot` (x y z w), else the root's axis-angle `pose_aa[:, 0]`; joints `dof_pos` (GMR)
or `dof` (PHC/ASAP), else the G1 joints' axis-angles `pose_aa[:, 1:30]` projected on their hinge
axes; joint names `joint_names` or `dof_names` (optional); `fps`. Other keys (`pose_aa` when
`dof` is there, `smpl_joints`, ...) are ignored.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from terrainforge.joints import G1_JOINT_AXES, decode_names, to_g1_order
from terrainforge.motion import NUM_JOINTS, QPOS_DIM, _err
from terrainforge.pickles import PickleRefused, read_pickle
from terrainforge.rawclip import RawClip, check_fps, first_line, numeric, quat_xyzw_to_wxyz

TRANS_KEYS = ("root_pos", "root_trans_offset", "root_trans")
ROT_KEYS = ("root_rot",)
DOF_KEYS = ("dof_pos", "dof")
NAME_KEYS = ("joint_names", "dof_names")
_HINT = ("a dict with fps, root_pos or root_trans_offset (T, 3), root_rot (T, 4) x y z w, "
         "dof_pos or dof (T, 29)")
_LIB_HINT = "a dict of clip name -> clip dict (PHC/ASAP motion library) or one clip dict (GMR)"

_cache: dict[tuple[str, int, int], Any] = {}


def pickle_object(path: Path) -> Any:
    """The unpickled content of `path`, read safely; the last file read is kept (a library's clips
    are loaded one at a time)."""
    try:
        st = path.stat()
        key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
        if key in _cache:
            return _cache[key]
        data = path.read_bytes()
    except OSError as exc:
        raise _err(path, f"cannot read file: {first_line(exc)}", "a readable file") from None
    if not data:
        raise _err(path, "empty file", _HINT)
    try:
        obj = read_pickle(data)
    except PickleRefused as exc:
        hint = "only numpy arrays/scalars and builtin containers" if "unsafe" in str(exc) else _HINT
        if "asks for torch." in str(exc):
            hint = "numpy arrays, not torch tensors (convert them with .numpy() before saving)"
        raise _err(path, str(exc), hint) from None
    _cache.clear()
    _cache[key] = obj
    return obj


def _first(c: dict, keys: tuple[str, ...]) -> str | None:
    return next((k for k in keys if k in c), None)


def _is_clip(c: Any) -> bool:
    return isinstance(c, dict) and _first(c, TRANS_KEYS) is not None \
        and (_first(c, ROT_KEYS) is not None or "pose_aa" in c)


def pkl_format(path: Path) -> str:
    obj = pickle_object(path)
    if isinstance(obj, dict) and obj and all(isinstance(v, dict) for v in obj.values()):
        return "motion_lib_pkl"
    if isinstance(obj, dict) and any(k in obj for k in TRANS_KEYS + ROT_KEYS + DOF_KEYS + ("pose_aa",)):
        return "gmr_pkl"  # one clip; reading it names whatever it lacks
    if isinstance(obj, dict):
        keys = ", ".join(str(k) for k in list(obj)[:5])
        raise _err(path, f"pickle holds a dict with keys {keys or '(none)'}: neither a clip nor a library",
                   f"{_HINT}; or {_LIB_HINT}")
    raise _err(path, f"pickle holds a {type(obj).__name__}", f"{_HINT}; or {_LIB_HINT}")


def pkl_clip_names(path: Path) -> tuple[str, ...]:
    """Clip names of a motion library in file order; () for a one-clip pickle."""
    if pkl_format(path) != "motion_lib_pkl":
        return ()
    return tuple(str(k) for k in pickle_object(path))


def parse_clip(path: Path, c: dict, fps: float | None, fill_missing: bool, where: str = "") -> RawClip:
    """One clip dict (any of the key variants) -> RawClip."""
    at = f"{where}: " if where else ""
    tkey, rkey, dkey = _first(c, TRANS_KEYS), _first(c, ROT_KEYS), _first(c, DOF_KEYS)
    if tkey is None or (rkey is None or dkey is None) and "pose_aa" not in c:
        need = [k for k, ok in (("root_pos/root_trans_offset", tkey), ("root_rot", rkey or "pose_aa" in c),
                                ("dof_pos/dof", dkey or "pose_aa" in c)) if not ok]
        keys = ", ".join(str(k) for k in list(c)[:6])
        raise _err(path, f"{at}clip lacks {', '.join(need)}; has {keys or 'no keys'}", _HINT)
    rp = numeric(path, c[tkey], f"{at}{tkey}", _HINT)
    n = rp.shape[0] if rp.ndim == 2 else -1
    if rp.ndim != 2 or rp.shape[1] != 3:
        raise _err(path, f"{at}{tkey} has shape {rp.shape}", _HINT)
    names_key = _first(c, NAME_KEYS)
    names = decode_names(c[names_key]) if names_key else None
    if names_key and names is None:
        raise _err(path, f"{at}{names_key} is not a list of strings", "joint names as strings")
    joints = NUM_JOINTS if names is None else len(names)
    aa = None
    if rkey is None or dkey is None:
        aa = numeric(path, c["pose_aa"], f"{at}pose_aa", _HINT)
        if aa.ndim == 2 and aa.shape[0] == n and aa.shape[1] % 3 == 0:
            aa = aa.reshape(n, -1, 3)
        if aa.ndim != 3 or aa.shape[0] != n or aa.shape[2] != 3 or aa.shape[1] < 1 + joints:
            raise _err(path, f"{at}pose_aa has shape {aa.shape} for {n} frames and no "
                       f"{'root_rot' if rkey is None else 'dof'}",
                       f"pose_aa (T, >= {1 + joints}, 3): the root's and each joint's axis-angle")
    if rkey is not None:
        rr = numeric(path, c[rkey], f"{at}{rkey}", _HINT)
        if rr.shape != (n, 4):
            raise _err(path, f"{at}{rkey} has shape {rr.shape} for {n} frames", _HINT)
        quat = quat_xyzw_to_wxyz(rr)
    else:
        from scipy.spatial.transform import Rotation
        if not np.all(np.isfinite(aa[:, 0])):
            raise _err(path, f"{at}non-finite root axis-angle in pose_aa", "finite numbers in every frame")
        quat = quat_xyzw_to_wxyz(Rotation.from_rotvec(aa[:, 0]).as_quat())
    if dkey is not None:
        dp = numeric(path, c[dkey], f"{at}{dkey}", _HINT)
        if dp.ndim != 2 or dp.shape[0] != n or names is None and dp.shape[1] != NUM_JOINTS:
            raise _err(path, f"{at}{dkey} has shape {dp.shape} for {n} frames"
                       f"{' and no joint_names' if names is None else ''}", _HINT)
    elif names is None:
        dp = np.einsum("tjk,jk->tj", aa[:, 1:1 + NUM_JOINTS], G1_JOINT_AXES)
    else:
        raise _err(path, f"{at}joint names but no dof/dof_pos", "dof (T, J) alongside joint_names")
    qpos = np.empty((n, QPOS_DIM))
    qpos[:, 0:3] = rp
    qpos[:, 3:7] = quat
    qpos[:, 7:], filled = to_g1_order(path, dp, names, fill_missing, where)
    fps_assumed = False
    if fps is None:
        if "fps" not in c:
            raise _err(path, f"{at}clip has no 'fps' and no fps= was given", _HINT)
        fps = check_fps(path, c["fps"], f"{at}key 'fps'")
    return RawClip(qpos, fps, fps_assumed, joints_filled=filled)


def read_gmr_pkl(path: Path, fps: float | None, fill_missing: bool = False) -> RawClip:
    obj = pickle_object(path)
    if not isinstance(obj, dict):
        raise _err(path, f"pickle holds a {type(obj).__name__}", _HINT)
    return parse_clip(path, obj, fps, fill_missing)  # names whatever a clip dict lacks


def read_motion_lib_pkl(path: Path, fps: float | None, fill_missing: bool = False,
                        clip: str | None = None) -> RawClip:
    obj = pickle_object(path)
    if _is_clip(obj) and clip is None:
        return parse_clip(path, obj, fps, fill_missing)
    if not isinstance(obj, dict) or not obj:
        raise _err(path, f"pickle holds a {type(obj).__name__ if not isinstance(obj, dict) else 'empty dict'}",
                   _LIB_HINT)
    names = {str(k): k for k in obj}
    if clip is None:
        if len(names) != 1:
            shown = ", ".join(list(names)[:3])
            raise _err(path, f"motion library holds {len(names)} clips ({shown}, ...) and no clip was named",
                       "clip=<name> (terrainforge annotate reads every clip)")
        clip = next(iter(names))
    if clip not in names:
        raise _err(path, f"motion library has no clip {clip!r}", f"one of {', '.join(list(names)[:5])}")
    value = obj[names[clip]]
    if not isinstance(value, dict):
        raise _err(path, f"clip {clip!r} is a {type(value).__name__}", _HINT)
    return parse_clip(path, value, fps, fill_missing, where=f"clip {clip!r}")
