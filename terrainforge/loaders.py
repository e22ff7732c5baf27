"""Motion loaders: every supported file format -> `Motion` at 50 Hz.

`load_motion(path)` detects the format from the extension and the content, reads the file,
validates the raw motion (`validate_motion`), normalises the root quaternion (unit length,
sign-continuous) and resamples to `TARGET_FPS`. Every failure is a one-line `MotionError`:
"<path>: <what is wrong> (<what was expected>)". See docs/formats.md. The CSV readers live here,
the npz readers in `loaders_npz`, the pickle readers in `loaders_pkl`.

Quaternions are w x y z inside the package; x y z w exists only in the file formats that use it
(Unitree CSV, GMR and motion-library pkl).
"""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Callable

import numpy as np

from . import loaders_npz, loaders_pkl
from .loaders_npz import HOLOSOMA, OMNIRETARGET, qpos_layout
from .motion import check_timing
from .motion import (
    G1_JOINT_NAMES,
    QPOS_DIM,
    TARGET_FPS,
    Motion,
    _err,
    clean_qpos,
    resample,
    resample_pose,
    validate_motion,
)
from .rawclip import RawClip, check_fps as _check_fps, first_line as _first_line
from .rawclip import quat_xyzw_to_wxyz as _quat_xyzw_to_wxyz

__all__ = [
    "SUPPORTED_FORMATS",
    "DEFAULT_CSV_FPS",
    "BONES_SEED_FPS",
    "clip_names",
    "detect_format",
    "load_motion",
    "qpos_layout",
    "read_clip",
    "read_raw",
    "write_unitree_csv",
    "write_qpos_npz",
    "write_omniretarget_npz",
    "write_holosoma_npz",
    "write_gmr_pkl",
    "write_motion_lib_pkl",
]

SUPPORTED_FORMATS: tuple[str, ...] = (
    "unitree_csv", "bones_seed_csv", "qpos_npz", "omniretarget_npz", "holosoma_npz",
    "beyondmimic_npz", "gmr_pkl", "motion_lib_pkl",
)
"""`qpos_npz` reads a qpos npz in whichever column order its content shows; `omniretarget_npz`
and `holosoma_npz` force one (see `loaders_npz`)."""
DEFAULT_CSV_FPS = 30.0
"""Frame rate of a headerless Unitree CSV without `fps=` or a sidecar JSON (LAFAN1 rate)."""
BONES_SEED_FPS = 120.0
"""Frame rate of BONES-SEED G1 CSVs when neither `fps=` nor a sidecar JSON says otherwise."""

_CSV_EXT = (".csv",)
_NPZ_EXT = (".npz",)
_PKL_EXT = (".pkl", ".pickle")

BONES_ROOT_POS = ("root_translateX", "root_translateY", "root_translateZ")
BONES_ROOT_ROT = ("root_rotateX", "root_rotateY", "root_rotateZ")


# ------------------------------------------------------------------------------------------
# small helpers
# ------------------------------------------------------------------------------------------

def _sidecar_fps(path: Path) -> float | None:
    """fps from `<file>.json` (e.g. walk.csv.json) or `<stem>.json` next to the file."""
    for side in (path.with_name(path.name + ".json"), path.with_suffix(".json")):
        if side.is_file():
            try:
                meta = json.loads(side.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise _err(path, f"sidecar {side.name} unreadable: {_first_line(exc)}",
                           'a JSON object like {"fps": 30}') from None
            if not isinstance(meta, dict) or "fps" not in meta:
                raise _err(path, f"sidecar {side.name} has no 'fps'", 'a JSON object like {"fps": 30}')
            return _check_fps(path, meta["fps"], f"sidecar {side.name}")
    return None


def _with_fps(path: Path, qpos: np.ndarray, fps: float | None, default: float) -> RawClip:
    """A CSV clip's rate: given, else its sidecar JSON, else the format's default (assumed)."""
    if fps is None:
        fps = _sidecar_fps(path)
    if fps is None:
        return RawClip(qpos, default, fps_assumed=True)
    return RawClip(qpos, fps)


def _is_number(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


# ------------------------------------------------------------------------------------------
# CSV
# ------------------------------------------------------------------------------------------

def _read_text(path: Path) -> str:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise _err(path, f"cannot read file: {_first_line(exc)}", "a readable file") from None
    if data[:4] == b"PK\x03\x04":
        raise _err(path, "file is a zip/npz archive, not text", "a comma-separated text file")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise _err(path, "file is not UTF-8 text", "a comma-separated text file") from None


def _split_rows(path: Path, text: str, limit: int | None = None) -> list[tuple[int, list[str]]]:
    """(1-based line number, fields) for every non-blank line (the first `limit` of them)."""
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if line:
            rows.append((lineno, [f.strip() for f in line.split(",")]))
            if limit is not None and len(rows) == limit:
                break
    if not rows:
        raise _err(path, "empty file", "comma-separated rows of numbers")
    return rows


# printable ASCII, tab, line feed and carriage return: a text with any other character is not
# given to the fast reader
_PLAIN = bytes(range(0x20, 0x7F)) + b"\t\n\r"


def _fast_numeric(text: str, ncols: int, after: int = 0) -> np.ndarray | None:
    """The numbers of the non-blank lines after line `after` (1-based) when every one of them is
    `ncols` comma-separated numbers, read by numpy's C reader; None for anything else, which the
    line-by-line reader (`_split_rows`, `_parse_numeric`) then reads or names what is wrong with.
    The C reader parses a number as float() does (CPython's correctly rounded strtod, without
    float()'s digit underscores), so what it accepts the line-by-line reader accepts with the same
    float64. It is given printable ASCII only (no line break but those str.splitlines finds, no
    whitespace but what the fields' strip removes), and every non-blank line must come back as one
    row of `ncols`."""
    if not text.isascii() or text.encode("ascii").translate(None, _PLAIN):
        return None
    lines = [line for line in text.splitlines()[after:] if line.strip()]
    if not lines:
        return None
    try:
        data = np.loadtxt(lines, dtype=np.float64, delimiter=",", comments=None, ndmin=2)
    except ValueError:
        return None
    return data if data.shape == (len(lines), ncols) else None


def _parse_numeric(path: Path, rows: list[tuple[int, list[str]]], ncols: int, layout: str) -> np.ndarray:
    last = len(rows) - 1
    for k, (lineno, fields) in enumerate(rows):
        if len(fields) != ncols:
            trunc = ", file looks truncated" if k == last and len(fields) < ncols else ""
            raise _err(path, f"line {lineno} has {len(fields)} columns{trunc}", f"{ncols} columns: {layout}")
    try:
        return np.array([f for _, f in rows], dtype=np.float64)
    except ValueError:
        for lineno, fields in rows:
            for c, tok in enumerate(fields):
                if not _is_number(tok):
                    raise _err(path, f"line {lineno} column {c + 1}: {tok[:40]!r} is not a number",
                               f"numbers only; {layout}") from None
        raise _err(path, "unparseable numbers", layout) from None


_UNITREE_LAYOUT = "root x y z (m), root quat x y z w, 29 joint angles (rad), no header"


def _looks_like_header(fields: list[str]) -> bool:
    return any(not _is_number(f) for f in fields)


def _load_unitree_csv(path: Path, fps: float | None) -> RawClip:
    text = _read_text(path)
    data = _fast_numeric(text, QPOS_DIM)
    if data is None:
        rows = _split_rows(path, text)
        lineno, first = rows[0]
        if _looks_like_header(first):
            raise _err(path, f"line {lineno} is a header: {','.join(first[:3])},...",
                       f"{QPOS_DIM} numeric columns a row, no header ({_UNITREE_LAYOUT})")
        data = _parse_numeric(path, rows, QPOS_DIM, _UNITREE_LAYOUT)
    qpos = data.copy()
    qpos[:, 3:7] = _quat_xyzw_to_wxyz(data[:, 3:7])
    return _with_fps(path, qpos, fps, DEFAULT_CSV_FPS)


_BONES_LAYOUT = ("header Frame, root_translateX/Y/Z (cm), root_rotateX/Y/Z (extrinsic XYZ Euler, deg), "
                 "<joint>_dof x 29 (deg)")


def _bones_joint_columns(header: list[str]) -> tuple[list[int], list[str]]:
    index = {name: i for i, name in enumerate(header)}
    cols, missing = [], []
    for name in G1_JOINT_NAMES:
        for candidate in (f"{name}_dof", name):
            if candidate in index:
                cols.append(index[candidate])
                break
        else:
            missing.append(f"{name}_dof")
    return cols, missing


def is_bones_seed_header(fields: list[str]) -> bool:
    names = set(fields)
    return all(c in names for c in BONES_ROOT_POS + BONES_ROOT_ROT)


def _load_bones_seed_csv(path: Path, fps: float | None) -> RawClip:
    from scipy.spatial.transform import Rotation

    text = _read_text(path)
    hline, header = _split_rows(path, text, limit=1)[0]
    if not _looks_like_header(header):
        raise _err(path, f"line {hline} has no header", _BONES_LAYOUT)
    missing_root = [c for c in BONES_ROOT_POS + BONES_ROOT_ROT if c not in header]
    joint_cols, missing = _bones_joint_columns(header)
    missing = missing_root + missing
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise _err(path, f"header lacks {', '.join(missing[:3])}{more}", _BONES_LAYOUT)
    data = _fast_numeric(text, len(header), after=hline)
    if data is None:
        body = _split_rows(path, text)[1:]
        if not body:
            raise _err(path, "header but no data rows", _BONES_LAYOUT)
        data = _parse_numeric(path, body, len(header), _BONES_LAYOUT)
    pos_cm = data[:, [header.index(c) for c in BONES_ROOT_POS]]
    eul_deg = data[:, [header.index(c) for c in BONES_ROOT_ROT]]
    joints_deg = data[:, joint_cols]
    for block, what in ((pos_cm, "root position"), (eul_deg, "root rotation"), (joints_deg, "joint")):
        bad = np.argwhere(~np.isfinite(block))
        if bad.size:
            r = int(bad[0, 0])
            lineno = _split_rows(path, text)[1 + r][0]
            raise _err(path, f"non-finite {what} value on line {lineno}, frame {r}",
                       "finite numbers in every frame")
    n = data.shape[0]
    # Unit sanity on the raw file: it promises centimetres and degrees.
    if n >= 2 and float(np.max(pos_cm[:, 2])) < 3.0:
        raise _err(path, f"root_translateZ never exceeds {np.max(pos_cm[:, 2]):.3g}: looks like metres",
                   "root_translate in centimetres (a standing G1 pelvis is about 79)")
    if n >= 10 and 0.0 < float(np.max(np.abs(joints_deg))) < np.pi:
        raise _err(path, f"all joint values below {np.max(np.abs(joints_deg)):.3g}: looks like radians",
                   "joint angles in degrees")
    qpos = np.empty((n, QPOS_DIM), dtype=np.float64)
    qpos[:, 0:3] = pos_cm / 100.0
    qpos[:, 3:7] = _quat_xyzw_to_wxyz(Rotation.from_euler("xyz", eul_deg, degrees=True).as_quat())
    qpos[:, 7:] = np.deg2rad(joints_deg)
    return _with_fps(path, qpos, fps, BONES_SEED_FPS)


# ------------------------------------------------------------------------------------------
# Detection and the public entry points
# ------------------------------------------------------------------------------------------

_Reader = Callable[[Path, "float | None", bool, "str | None"], RawClip]
_READERS: dict[str, _Reader] = {
    "unitree_csv": lambda p, fps, fill, clip: _load_unitree_csv(p, fps),
    "bones_seed_csv": lambda p, fps, fill, clip: _load_bones_seed_csv(p, fps),
    "qpos_npz": lambda p, fps, fill, clip: loaders_npz.read_qpos_npz(p, fps, None, fill),
    "omniretarget_npz": lambda p, fps, fill, clip: loaders_npz.read_qpos_npz(p, fps, OMNIRETARGET, fill),
    "holosoma_npz": lambda p, fps, fill, clip: loaders_npz.read_qpos_npz(p, fps, HOLOSOMA, fill),
    "beyondmimic_npz": lambda p, fps, fill, clip: loaders_npz.read_beyondmimic_npz(p, fps, fill),
    "gmr_pkl": lambda p, fps, fill, clip: loaders_pkl.read_gmr_pkl(p, fps, fill),
    "motion_lib_pkl": lambda p, fps, fill, clip: loaders_pkl.read_motion_lib_pkl(p, fps, fill, clip),
}
assert tuple(_READERS) == SUPPORTED_FORMATS


def _first_nonblank_line(path: Path) -> str:
    try:
        with open(path, "rb") as fh:
            head = fh.read(1 << 16)
    except OSError as exc:
        raise _err(path, f"cannot read file: {_first_line(exc)}", "a readable file") from None
    if head[:4] == b"PK\x03\x04":
        raise _err(path, "file is a zip/npz archive, not text", "a comma-separated text file")
    for line in head.decode("utf-8-sig", errors="replace").splitlines():
        if line.strip():
            return line
    return ""


def detect_format(path: str | Path) -> str:
    """The format name of `path`, from its extension and content (MotionError if unknown).

    A qpos npz is named by its column order (`omniretarget_npz` or `holosoma_npz`); an ambiguous
    one is refused. A pickle is read (safely) to tell one clip (`gmr_pkl`) from a library.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext in _CSV_EXT:
        line = _first_nonblank_line(p)
        if not line:
            raise _err(p, "empty file", "comma-separated rows of numbers")
        fields = [f.strip() for f in line.split(",")]
        if not _looks_like_header(fields):
            return "unitree_csv"
        if is_bones_seed_header(fields):
            return "bones_seed_csv"
        raise _err(p, f"CSV header not recognised: {','.join(fields[:4])},...",
                   "no header (Unitree/LAFAN1 CSV) or a BONES-SEED header with root_translateX...")
    if ext in _NPZ_EXT:
        return loaders_npz.detect_npz(p)
    if ext in _PKL_EXT:
        return loaders_pkl.pkl_format(p)
    raise _err(p, f"unknown extension {ext or '(none)'!r}",
               "one of .csv (Unitree or BONES-SEED), .npz (qpos or BeyondMimic), .pkl (GMR/TWIST, motion library)")


def _checked(path: str | Path, format: str | None) -> tuple[Path, str]:
    p = Path(path)
    if not p.exists():
        raise _err(p, "file not found", "an existing motion file")
    if p.is_dir():
        raise _err(p, "is a directory", "a motion file")
    if p.stat().st_size == 0:
        raise _err(p, "empty file", f"a {format or 'motion'} file")
    if format is None:
        format = detect_format(p)
    elif format not in _READERS:
        raise _err(p, f"unknown format {format!r}", f"one of {', '.join(SUPPORTED_FORMATS)}")
    return p, format


def clip_names(path: str | Path, format: str | None = None) -> tuple[str, ...]:
    """Names of the clips a motion library holds, in file order; () for a one-clip file."""
    p, format = _checked(path, format)
    return loaders_pkl.pkl_clip_names(p) if format == "motion_lib_pkl" else ()


def read_clip(path: str | Path, format: str | None = None, fps: float | None = None,
              clip: str | None = None, fill_missing_joints: bool = False) -> tuple[RawClip, str]:
    """Read one clip without validation or resampling: (RawClip, format)."""
    p, format = _checked(path, format)
    if fps is not None:
        fps = _check_fps(p, fps, "fps=")
    if clip is not None and format != "motion_lib_pkl":
        raise _err(p, f"clip {clip!r} named in a {format} file", "a motion library (motion_lib_pkl)")
    return _READERS[format](p, fps, fill_missing_joints, clip), format


def read_raw(path: str | Path, format: str | None = None,
             fps: float | None = None) -> tuple[np.ndarray, float, str]:
    """Read a file without validation or resampling: (qpos (T, 36) w x y z, fps, format)."""
    raw, format = read_clip(path, format, fps)
    return raw.qpos, raw.fps, format


def load_motion(path: str | Path, format: str | None = None, fps: float | None = None,
                clip: str | None = None, fill_missing_joints: bool = False) -> Motion:
    """Load any supported motion file as a validated `Motion` at 50 fps.

    `format` forces one of `SUPPORTED_FORMATS` (default: detected). `fps` is the source frame
    rate; it overrides any rate stored in the file, and is the only way other than a sidecar
    `<file>.json` ({"fps": N}) to give a headerless CSV a rate other than 30. `clip` names one
    clip of a motion library (see `clip_names`). `fill_missing_joints` sets G1 joints a file
    with `joint_names` lacks to the default pose instead of refusing it. A moving object's pose
    in the file (OmniRetarget robot-object clips) comes along as `Motion.object_pose`.
    """
    raw, _ = read_clip(path, format, fps, clip, fill_missing_joints)
    source = str(path) if clip is None else f"{path}#{clip}"
    qpos = validate_motion(raw.qpos, source=source)
    check_timing(qpos, raw.fps, source=source)
    qpos = resample(clean_qpos(qpos), raw.fps, TARGET_FPS)
    obj = None
    if raw.object_pose is not None:
        obj = np.ascontiguousarray(resample_pose(raw.object_pose, raw.fps, TARGET_FPS))
    return Motion(qpos=np.ascontiguousarray(qpos, dtype=np.float64), fps=float(TARGET_FPS),
                  source=source, object_pose=obj, source_fps=float(raw.fps),
                  fps_assumed=raw.fps_assumed, joints_filled=raw.joints_filled)


# ------------------------------------------------------------------------------------------
# Writers
# ------------------------------------------------------------------------------------------

def _check_qpos_for_writing(qpos: np.ndarray) -> np.ndarray:
    q = np.asarray(qpos, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != QPOS_DIM:
        raise ValueError(f"qpos must be (T, {QPOS_DIM}), got {q.shape}")
    return q


def write_unitree_csv(path: str | Path, qpos: np.ndarray, fps: float | None = None) -> Path:
    """Write qpos (w x y z inside) as a headerless Unitree/LAFAN1 CSV (quat x y z w).

    With `fps`, also writes the sidecar `<file>.json` ({"fps": fps}) that `load_motion` reads.
    """
    p = Path(path)
    q = _check_qpos_for_writing(qpos)
    out = q.copy()
    out[:, 3:7] = q[:, [4, 5, 6, 3]]
    np.savetxt(p, out, delimiter=",", fmt="%.10g")
    if fps is not None:
        p.with_name(p.name + ".json").write_text(json.dumps({"fps": float(fps)}) + "\n")
    return p


def _savez(p: Path, **arrays) -> Path:
    with open(p, "wb") as fh:  # a file handle keeps numpy from appending ".npz"
        np.savez(fh, **arrays)
    return p


def write_qpos_npz(path: str | Path, qpos: np.ndarray, fps: float) -> Path:
    """Write `qpos` (T, 36) in this package's (holosoma's) column order under the key `qpos`,
    with `fps` and `joint_names`: root x y z, quaternion w x y z, 29 joints."""
    q = _check_qpos_for_writing(qpos)
    return _savez(Path(path), qpos=q, fps=np.float64(fps), joint_names=np.array(G1_JOINT_NAMES))


def write_holosoma_npz(path: str | Path, qpos: np.ndarray, fps: float) -> Path:
    """Write a holosoma-style npz: `joint_pos` (T, 36) = x y z, qw qx qy qz, joints; `fps`; `joint_names`."""
    q = _check_qpos_for_writing(qpos)
    return _savez(Path(path), joint_pos=q, fps=np.int64(fps) if float(fps).is_integer() else np.float64(fps),
                  joint_names=np.array(G1_JOINT_NAMES))


def write_omniretarget_npz(path: str | Path, qpos: np.ndarray, fps: float,
                           object_pose: np.ndarray | None = None) -> Path:
    """Write the OmniRetarget data set's layout: `qpos` (T, 36) = qw qx qy qz, x y z, joints, or
    (T, 43) with `object_pose` ((T, 7) x y z, qw qx qy qz inside) appended as qw qx qy qz, x y z; `fps`."""
    q = _check_qpos_for_writing(qpos)
    blocks = [q[:, 3:7], q[:, 0:3], q[:, 7:]]
    if object_pose is not None:
        o = np.asarray(object_pose, dtype=np.float64)
        if o.shape != (q.shape[0], 7):
            raise ValueError(f"object_pose must be ({q.shape[0]}, 7), got {o.shape}")
        blocks += [o[:, 3:7], o[:, 0:3]]
    return _savez(Path(path), qpos=np.concatenate(blocks, axis=1),
                  fps=np.int64(fps) if float(fps).is_integer() else np.float64(fps))


def _clip_dict(q: np.ndarray, fps: float, lib: bool) -> dict:
    trans, dof = ("root_trans_offset", "dof") if lib else ("root_pos", "dof_pos")
    return {"fps": float(fps), trans: q[:, 0:3].copy(), "root_rot": q[:, [4, 5, 6, 3]].copy(),
            dof: q[:, 7:].copy()}


def write_gmr_pkl(path: str | Path, qpos: np.ndarray, fps: float) -> Path:
    """Write a GMR-style pickle: {fps, root_pos, root_rot (x y z w), dof_pos}."""
    p = Path(path)
    payload = _clip_dict(_check_qpos_for_writing(qpos), fps, lib=False)
    with open(p, "wb") as fh:
        pickle.dump(payload, fh, protocol=pickle.HIGHEST_PROTOCOL)
    return p


def write_motion_lib_pkl(path: str | Path, clips: dict[str, tuple[np.ndarray, float]],
                         compress: int = 0) -> Path:
    """Write a PHC/ASAP-style motion library with joblib: {name: {root_trans_offset, root_rot
    (x y z w), dof, fps}} for each (qpos, fps) in `clips`; `compress` is joblib's zlib level."""
    import joblib  # installed with scikit-learn

    p = Path(path)
    payload = {name: _clip_dict(_check_qpos_for_writing(q), fps, lib=True) for name, (q, fps) in clips.items()}
    joblib.dump(payload, p, compress=compress)
    return p
