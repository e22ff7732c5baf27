"""Motion loaders: every supported file format -> `Motion` at 50 Hz.

`load_motion(path)` detects the format from the extension and the content, reads the file,
validates the raw motion (`validate_motion`), normalises the root quaternion (unit length,
sign-continuous) and resamples to `TARGET_FPS`. Every failure is a one-line `MotionError`:
"<path>: <what is wrong> (<what was expected>)". See docs/formats.md.

Quaternions are w x y z inside the package; x y z w exists only in the file formats that use it
(Unitree CSV, GMR pkl).
"""

from __future__ import annotations

import io
import json
import pickle
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .motion import check_timing
from .npzread import LazyNpz
from .motion import (
    G1_JOINT_NAMES,
    NUM_JOINTS,
    QPOS_DIM,
    TARGET_FPS,
    Motion,
    MotionError,
    _err,
    clean_qpos,
    resample,
    validate_motion,
)

__all__ = [
    "SUPPORTED_FORMATS",
    "DEFAULT_CSV_FPS",
    "BONES_SEED_FPS",
    "detect_format",
    "load_motion",
    "read_raw",
    "write_unitree_csv",
    "write_qpos_npz",
    "write_gmr_pkl",
]

SUPPORTED_FORMATS: tuple[str, ...] = (
    "unitree_csv", "bones_seed_csv", "qpos_npz", "beyondmimic_npz", "gmr_pkl",
)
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

def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _check_fps(path: Path, fps: Any, where: str) -> float:
    try:
        value = float(np.asarray(fps, dtype=np.float64).reshape(-1)[0])
    except (TypeError, ValueError, IndexError):
        raise _err(path, f"fps {fps!r} from {where} is not a number", "a positive frame rate") from None
    if not np.isfinite(value) or value <= 0:
        raise _err(path, f"fps {value} from {where}", "a positive frame rate")
    return value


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


def _quat_xyzw_to_wxyz(q: np.ndarray) -> np.ndarray:
    return q[..., [3, 0, 1, 2]]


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


def _split_rows(path: Path, text: str) -> list[tuple[int, list[str]]]:
    """(1-based line number, fields) for every non-blank line."""
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if line:
            rows.append((lineno, [f.strip() for f in line.split(",")]))
    if not rows:
        raise _err(path, "empty file", "comma-separated rows of numbers")
    return rows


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


def _load_unitree_csv(path: Path, fps: float | None) -> tuple[np.ndarray, float]:
    rows = _split_rows(path, _read_text(path))
    lineno, first = rows[0]
    if _looks_like_header(first):
        raise _err(path, f"line {lineno} is a header: {','.join(first[:3])},...",
                   f"{QPOS_DIM} numeric columns a row, no header ({_UNITREE_LAYOUT})")
    data = _parse_numeric(path, rows, QPOS_DIM, _UNITREE_LAYOUT)
    qpos = data.copy()
    qpos[:, 3:7] = _quat_xyzw_to_wxyz(data[:, 3:7])
    if fps is None:
        fps = _sidecar_fps(path)
    if fps is None:
        fps = DEFAULT_CSV_FPS
    return qpos, fps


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


def _load_bones_seed_csv(path: Path, fps: float | None) -> tuple[np.ndarray, float]:
    from scipy.spatial.transform import Rotation

    rows = _split_rows(path, _read_text(path))
    hline, header = rows[0]
    if not _looks_like_header(header):
        raise _err(path, f"line {hline} has no header", _BONES_LAYOUT)
    missing_root = [c for c in BONES_ROOT_POS + BONES_ROOT_ROT if c not in header]
    joint_cols, missing = _bones_joint_columns(header)
    missing = missing_root + missing
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise _err(path, f"header lacks {', '.join(missing[:3])}{more}", _BONES_LAYOUT)
    body = rows[1:]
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
            raise _err(path, f"non-finite {what} value on line {body[r][0]}, frame {r}",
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
    if fps is None:
        fps = _sidecar_fps(path)
    if fps is None:
        fps = BONES_SEED_FPS
    return qpos, fps


# ------------------------------------------------------------------------------------------
# NPZ
# ------------------------------------------------------------------------------------------

def _open_npz(path: Path) -> LazyNpz:
    # Members are decompressed when read and refused above a size cap (terrainforge.npzread).
    try:
        return LazyNpz(path, lambda what, expected: _err(path, what, expected))
    except (zipfile.BadZipFile, EOFError) as exc:
        raise _err(path, f"not a readable npz archive: {_first_line(exc)}", "a NumPy .npz file") from None
    except (OSError, ValueError) as exc:
        raise _err(path, f"cannot read npz: {_first_line(exc)}", "a NumPy .npz file") from None


def _npz_fps(path: Path, d: dict[str, np.ndarray], fps: float | None, keys_hint: str) -> float:
    if fps is not None:
        return fps
    if "fps" not in d:
        raise _err(path, "npz has no 'fps' key and no fps= was given", f"keys {keys_hint}")
    return _check_fps(path, d["fps"], "key 'fps'")


def _load_qpos_npz(path: Path, fps: float | None) -> tuple[np.ndarray, float]:
    d = _open_npz(path)
    hint = "'qpos' or 'joint_pos' (T, 36) [root xyz, quat w x y z, 29 joints], 'fps'"
    if "qpos" in d:
        key = "qpos"
    elif "joint_pos" in d:
        key = "joint_pos"
    else:
        raise _err(path, f"npz lacks 'qpos'/'joint_pos'; has {', '.join(sorted(d)) or 'no keys'}", hint)
    arr = d[key]
    if arr.ndim != 2 or arr.shape[1] != QPOS_DIM or not np.issubdtype(arr.dtype, np.number):
        raise _err(path, f"key {key!r} has shape {arr.shape} dtype {arr.dtype}", hint)
    return arr.astype(np.float64), _npz_fps(path, d, fps, hint)


def _load_beyondmimic_npz(path: Path, fps: float | None) -> tuple[np.ndarray, float]:
    d = _open_npz(path)
    hint = "'fps', 'joint_pos' (T, 29), 'body_pos_w' (T, B, 3), 'body_quat_w' (T, B, 4) w x y z"
    missing = [k for k in ("joint_pos", "body_pos_w", "body_quat_w") if k not in d]
    if missing:
        raise _err(path, f"npz lacks {', '.join(repr(k) for k in missing)}", hint)
    jp, bp, bq = d["joint_pos"], d["body_pos_w"], d["body_quat_w"]
    if jp.ndim != 2 or jp.shape[1] != NUM_JOINTS:
        raise _err(path, f"'joint_pos' has shape {jp.shape}", hint)
    n = jp.shape[0]
    if bp.ndim != 3 or bp.shape[0] != n or bp.shape[2] != 3 or bp.shape[1] < 1:
        raise _err(path, f"'body_pos_w' has shape {bp.shape} for {n} frames", hint)
    if bq.shape != bp.shape[:2] + (4,):
        raise _err(path, f"'body_quat_w' has shape {bq.shape}, body_pos_w {bp.shape}", hint)
    root = 0
    if "body_names" in d and d["body_names"].dtype.kind in "US":
        names = [str(x) for x in d["body_names"].reshape(-1)]
        if "pelvis" in names:
            root = names.index("pelvis")
    qpos = np.empty((n, QPOS_DIM), dtype=np.float64)
    qpos[:, 0:3] = bp[:, root]
    qpos[:, 3:7] = bq[:, root]
    qpos[:, 7:] = jp
    return qpos, _npz_fps(path, d, fps, hint)


# ------------------------------------------------------------------------------------------
# Pickle (restricted)
# ------------------------------------------------------------------------------------------

_SAFE_GLOBALS: frozenset[tuple[str, str]] = frozenset({
    ("builtins", n) for n in ("dict", "list", "tuple", "set", "frozenset", "int", "float",
                              "complex", "bool", "str", "bytes", "bytearray")
} | {
    ("collections", "OrderedDict"),
    ("_codecs", "encode"),  # protocol-2 pickles of numpy buffers (latin-1 bytes)
} | {
    (mod, name)
    for mod in ("numpy.core.multiarray", "numpy._core.multiarray")
    for name in ("_reconstruct", "scalar")
} | {
    (mod, "_frombuffer") for mod in ("numpy.core.numeric", "numpy._core.numeric")
} | {
    ("numpy", "ndarray"), ("numpy", "dtype"),
})


class _RefusedGlobal(pickle.UnpicklingError):
    """A pickle asked for a global outside the allow-list; the message is 'module.name'."""


class _RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only numpy arrays/scalars and builtin containers."""

    def find_class(self, module: str, name: str) -> Any:
        if (module, name) in _SAFE_GLOBALS:
            return super().find_class(module, name)
        if module == "numpy" and name.endswith("DType") or module == "numpy.dtypes":
            # numpy >= 1.25 may pickle dtype classes such as numpy.dtypes.Float64DType
            obj = super().find_class(module, name)
            if isinstance(obj, type) and issubclass(obj, np.dtype):
                return obj
        raise _RefusedGlobal(f"{module}.{name}")


def _unpickle(path: Path) -> Any:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise _err(path, f"cannot read file: {_first_line(exc)}", "a readable file") from None
    if not data:
        raise _err(path, "empty file", "a pickle of a dict with fps, root_pos, root_rot, dof_pos")
    zlib_header = len(data) > 1 and data[0] == 0x78 and ((data[0] << 8) | data[1]) % 31 == 0
    if zlib_header or data[:3] in (b"\x1f\x8b\x08", b"BZh") or data[:6] == b"\xfd7zXZ\x00":
        raise _err(path, "compressed pickle: joblib/zlib/gzip",
                   "a plain uncompressed pickle; joblib (PHC/ASAP) files are not supported")
    try:
        return _RestrictedUnpickler(io.BytesIO(data)).load()
    except _RefusedGlobal as exc:
        what = str(exc)
        if what.startswith("joblib."):
            raise _err(path, f"joblib pickle, needs {what}",
                       "a plain pickle; joblib (PHC/ASAP) files are not supported") from None
        raise _err(path, f"unsafe pickle refused: it asks for {what}",
                   "only numpy arrays/scalars and builtin containers") from None
    except pickle.UnpicklingError as exc:
        what = str(exc)
        raise _err(path, f"not a valid pickle: {what.splitlines()[0] if what else 'UnpicklingError'}",
                   "a pickle of a dict with fps, root_pos, root_rot, dof_pos") from None
    except Exception as exc:  # truncated or corrupt streams raise many types
        raise _err(path, f"not a valid pickle: {_first_line(exc)}",
                   "a pickle of a dict with fps, root_pos, root_rot, dof_pos") from None


def _load_gmr_pkl(path: Path, fps: float | None) -> tuple[np.ndarray, float]:
    obj = _unpickle(path)
    hint = "dict with fps, root_pos (T, 3), root_rot (T, 4) x y z w, dof_pos (T, 29)"
    if not isinstance(obj, dict):
        raise _err(path, f"pickle holds a {type(obj).__name__}", hint)
    missing = [k for k in ("root_pos", "root_rot", "dof_pos") if k not in obj]
    if missing:
        keys = ", ".join(str(k) for k in list(obj)[:5])
        raise _err(path, f"pickle lacks {', '.join(missing)}; has {keys or 'no keys'}", hint)
    try:
        rp = np.asarray(obj["root_pos"], dtype=np.float64)
        rr = np.asarray(obj["root_rot"], dtype=np.float64)
        dp = np.asarray(obj["dof_pos"], dtype=np.float64)
    except (TypeError, ValueError):
        raise _err(path, "root_pos/root_rot/dof_pos are not numeric arrays", hint) from None
    n = rp.shape[0] if rp.ndim == 2 else -1
    if rp.ndim != 2 or rp.shape[1] != 3:
        raise _err(path, f"root_pos has shape {rp.shape}", hint)
    if rr.shape != (n, 4):
        raise _err(path, f"root_rot has shape {rr.shape} for {n} frames", hint)
    if dp.shape != (n, NUM_JOINTS):
        raise _err(path, f"dof_pos has shape {dp.shape} for {n} frames", hint)
    qpos = np.empty((n, QPOS_DIM), dtype=np.float64)
    qpos[:, 0:3] = rp
    qpos[:, 3:7] = _quat_xyzw_to_wxyz(rr)
    qpos[:, 7:] = dp
    if fps is None:
        if "fps" not in obj:
            raise _err(path, "pickle has no 'fps' and no fps= was given", hint)
        fps = _check_fps(path, obj["fps"], "key 'fps'")
    return qpos, fps


# ------------------------------------------------------------------------------------------
# Detection and the public entry point
# ------------------------------------------------------------------------------------------

_READERS: dict[str, Callable[[Path, float | None], tuple[np.ndarray, float]]] = {
    "unitree_csv": _load_unitree_csv,
    "bones_seed_csv": _load_bones_seed_csv,
    "qpos_npz": _load_qpos_npz,
    "beyondmimic_npz": _load_beyondmimic_npz,
    "gmr_pkl": _load_gmr_pkl,
}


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
    """The format name of `path`, from its extension and content (MotionError if unknown)."""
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
        d = _open_npz(p)
        jp = d.get("joint_pos")
        if "qpos" in d or (jp is not None and jp.ndim == 2 and jp.shape[1] == QPOS_DIM):
            return "qpos_npz"
        if jp is not None and jp.ndim == 2 and jp.shape[1] == NUM_JOINTS and "body_pos_w" in d:
            return "beyondmimic_npz"
        shape = f"joint_pos {jp.shape}" if jp is not None else "no joint_pos"
        raise _err(p, f"npz layout not recognised: keys {', '.join(sorted(d)) or 'none'}; {shape}",
                   "'qpos'/'joint_pos' (T, 36), or BeyondMimic 'joint_pos' (T, 29) + 'body_pos_w'")
    if ext in _PKL_EXT:
        return "gmr_pkl"
    raise _err(p, f"unknown extension {ext or '(none)'!r}",
               "one of .csv (Unitree or BONES-SEED), .npz (qpos or BeyondMimic), .pkl (GMR/TWIST)")


def read_raw(path: str | Path, format: str | None = None,
             fps: float | None = None) -> tuple[np.ndarray, float, str]:
    """Read a file without validation or resampling: (qpos (T, 36) w x y z, fps, format)."""
    p = Path(path)
    if not p.exists():
        raise _err(p, "file not found", "an existing motion file")
    if p.is_dir():
        raise _err(p, "is a directory", "a motion file")
    if format is None:
        format = detect_format(p)
    elif format not in _READERS:
        raise _err(p, f"unknown format {format!r}", f"one of {', '.join(SUPPORTED_FORMATS)}")
    if fps is not None:
        fps = _check_fps(p, fps, "fps=")
    if p.stat().st_size == 0:
        raise _err(p, "empty file", f"a {format} file")
    qpos, src_fps = _READERS[format](p, fps)
    return qpos, src_fps, format


def load_motion(path: str | Path, format: str | None = None, fps: float | None = None) -> Motion:
    """Load any supported motion file as a validated `Motion` at 50 fps.

    `format` forces one of `SUPPORTED_FORMATS` (default: detected). `fps` is the source frame
    rate; it overrides any rate stored in the file, and is the only way other than a sidecar
    `<file>.json` ({"fps": N}) to give a headerless CSV a rate other than 30.
    """
    qpos, src_fps, _ = read_raw(path, format=format, fps=fps)
    qpos = validate_motion(qpos, source=str(path))
    check_timing(qpos, src_fps, source=str(path))
    qpos = resample(clean_qpos(qpos), src_fps, TARGET_FPS)
    return Motion(qpos=np.ascontiguousarray(qpos, dtype=np.float64), fps=float(TARGET_FPS),
                  source=str(path))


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


def write_qpos_npz(path: str | Path, qpos: np.ndarray, fps: float) -> Path:
    """Write an OmniRetarget-style npz: `qpos` (T, 36) w x y z, `fps`, `joint_names`."""
    p = Path(path)
    q = _check_qpos_for_writing(qpos)
    with open(p, "wb") as fh:  # a file handle keeps numpy from appending ".npz"
        np.savez(fh, qpos=q, fps=np.float64(fps), joint_names=np.array(G1_JOINT_NAMES))
    return p


def write_gmr_pkl(path: str | Path, qpos: np.ndarray, fps: float) -> Path:
    """Write a GMR-style pickle: {fps, root_pos, root_rot (x y z w), dof_pos}."""
    p = Path(path)
    q = _check_qpos_for_writing(qpos)
    payload = {"fps": float(fps), "root_pos": q[:, 0:3].copy(),
               "root_rot": q[:, [4, 5, 6, 3]].copy(), "dof_pos": q[:, 7:].copy()}
    with open(p, "wb") as fh:
        pickle.dump(payload, fh, protocol=pickle.HIGHEST_PROTOCOL)
    return p
