"""Reading pickles that nobody may trust: plain pickles and joblib dumps, without running code.

A pickle is a program: unpickling an untrusted file with `pickle.load` or `joblib.load` can run
anything the file names (`os.system`, ...). `read_pickle` resolves only an allow-list of globals
(builtin containers, numpy arrays, dtypes and scalars) and refuses every other one before it is
called. joblib dumps are the same pickle stream with each array replaced by a
`joblib.numpy_pickle.NumpyArrayWrapper` (its shape, dtype and order) whose raw bytes follow the
wrapper in the stream; the wrapper is replaced here by a stand-in that holds only those fields and
reads the bytes itself, so no joblib code runs and joblib need not be installed. Compressed dumps
(zlib, gzip, bz2, xz, lzma: joblib's `compress=`) are decompressed first, up to
`MAX_DECOMPRESSED_BYTES`.
"""

from __future__ import annotations

import bz2
import gzip
import io
import _compat_pickle
import lzma
import pickle
import zlib
from typing import Any

import numpy as np

MAX_DECOMPRESSED_BYTES = 4 << 30
"""Largest decompressed pickle read (bytes): a few thousand clips fit, a decompression bomb does not."""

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

_JOBLIB_MODULES = ("joblib.numpy_pickle", "sklearn.externals.joblib.numpy_pickle")
# dtype kinds an array may have: booleans, numbers, fixed-width strings (object arrays are nested
# pickles and are read with this same unpickler).
_PLAIN_KINDS = "biufcUS"


class PickleRefused(ValueError):
    """The file is not a pickle this reader accepts; the message says why in one line."""


class _RefusedGlobal(pickle.UnpicklingError):
    """A pickle asked for a global outside the allow-list; the message is 'module.name'."""


class _ArrayWrapper:
    """Stand-in for joblib's NumpyArrayWrapper: the array's layout, then its bytes from the stream."""

    __slots__ = ("state",)

    def __setstate__(self, state: Any) -> None:
        if not isinstance(state, dict):
            raise pickle.UnpicklingError("joblib array wrapper without a state dict")
        self.state = state

    def read(self, unpickler: "_Unpickler") -> np.ndarray:
        st = getattr(self, "state", None) or {}
        if st.get("subclass", np.ndarray) is not np.ndarray:
            raise pickle.UnpicklingError(f"joblib array of subclass {st.get('subclass')!r}")
        dtype, shape, order = st.get("dtype"), st.get("shape"), st.get("order", "C")
        if not isinstance(dtype, np.dtype) or not isinstance(shape, tuple) or order not in ("C", "F") \
                or not all(isinstance(n, int) and n >= 0 for n in shape):
            raise pickle.UnpicklingError("joblib array wrapper with a malformed dtype/shape/order")
        fh = unpickler.raw
        if dtype.hasobject:
            # joblib writes object arrays as a nested pickle right after the wrapper
            array = _Unpickler(fh).load()
            if not isinstance(array, np.ndarray):
                raise pickle.UnpicklingError("joblib object array is not an array")
            return array
        if dtype.kind not in _PLAIN_KINDS:
            raise pickle.UnpicklingError(f"joblib array of dtype {dtype}")
        if st.get("numpy_array_alignment_bytes") is not None:
            pad = fh.read(1)
            if len(pad) != 1:
                raise pickle.UnpicklingError("joblib array truncated")
            fh.read(pad[0])
        count = int(np.prod(shape, dtype=np.int64)) if shape else 1
        size = count * dtype.itemsize
        data = fh.read(size)
        if len(data) != size:  # also what a shape claiming more bytes than the file holds gives
            raise pickle.UnpicklingError(f"joblib array data truncated ({len(data)} of {size} bytes)")
        array = np.frombuffer(data, dtype=dtype, count=count).copy()
        array = array.reshape(shape[::-1]).T if order == "F" else array.reshape(shape)
        return array.astype(dtype.newbyteorder("="), copy=False)


def _reconstructor(cls: Any, base: Any, state: Any) -> Any:
    """copyreg._reconstructor, for protocol 0/1 joblib dumps: only the array wrapper is built."""
    if cls is not _ArrayWrapper or base is not object or state is not None:
        raise _RefusedGlobal("copyreg._reconstructor")
    return _ArrayWrapper()


class _Unpickler(pickle._Unpickler):  # the Python unpickler: its BUILD can be extended, as joblib does
    """Unpickler that resolves only numpy arrays/scalars, builtin containers and joblib's array wrapper."""

    dispatch = dict(pickle._Unpickler.dispatch)

    def __init__(self, file: io.BytesIO) -> None:
        super().__init__(file)
        self.raw = file

    def find_class(self, module: str, name: str) -> Any:
        if self.proto < 3 and self.fix_imports:  # Python 2 names, as protocols 0-2 write them
            module, name = _compat_pickle.NAME_MAPPING.get((module, name), (module, name))
            module = _compat_pickle.IMPORT_MAPPING.get(module, module)
        if (module, name) in _SAFE_GLOBALS:
            return super().find_class(module, name)
        if module in _JOBLIB_MODULES and name == "NumpyArrayWrapper":
            return _ArrayWrapper
        if (module, name) == ("copyreg", "_reconstructor"):
            return _reconstructor
        if (module, name) == ("builtins", "object"):  # the base _reconstructor names; inert alone
            return object
        if module == "numpy" and name.endswith("DType") or module == "numpy.dtypes":
            # numpy >= 1.25 may pickle dtype classes such as numpy.dtypes.Float64DType
            obj = super().find_class(module, name)
            if isinstance(obj, type) and issubclass(obj, np.dtype):
                return obj
        raise _RefusedGlobal(f"{module}.{name}")

    def load_build(self) -> None:
        pickle._Unpickler.load_build(self)
        if isinstance(self.stack[-1], _ArrayWrapper):
            self.stack[-1] = self.stack[-1].read(self)

    dispatch[pickle.BUILD[0]] = load_build


def _bounded(stream: Any, what: str) -> bytes:
    out = stream.read(MAX_DECOMPRESSED_BYTES + 1)
    if len(out) > MAX_DECOMPRESSED_BYTES:
        raise PickleRefused(f"{what} pickle decompresses to more than {MAX_DECOMPRESSED_BYTES >> 30} GiB")
    return out


def _zlib(data: bytes) -> bytes:
    d = zlib.decompressobj()
    out = d.decompress(data, MAX_DECOMPRESSED_BYTES + 1)
    if len(out) > MAX_DECOMPRESSED_BYTES:
        raise PickleRefused(f"zlib pickle decompresses to more than {MAX_DECOMPRESSED_BYTES >> 30} GiB")
    return out


def decompress(data: bytes) -> tuple[bytes, str]:
    """(the pickle stream, the compression found: "" when none)."""
    try:
        if len(data) > 1 and data[0] == 0x78 and ((data[0] << 8) | data[1]) % 31 == 0:
            return _zlib(data), "zlib"
        if data[:2] == b"\x1f\x8b":
            return _bounded(gzip.GzipFile(fileobj=io.BytesIO(data)), "gzip"), "gzip"
        if data[:3] == b"BZh":
            return _bounded(bz2.BZ2File(io.BytesIO(data)), "bz2"), "bz2"
        if data[:6] == b"\xfd7zXZ\x00":
            return _bounded(lzma.LZMAFile(io.BytesIO(data), format=lzma.FORMAT_XZ), "xz"), "xz"
        if data[:3] == b"\x5d\x00\x00":
            return _bounded(lzma.LZMAFile(io.BytesIO(data), format=lzma.FORMAT_ALONE), "lzma"), "lzma"
    except (OSError, EOFError, zlib.error, lzma.LZMAError) as exc:
        raise PickleRefused(f"corrupt compressed pickle: {type(exc).__name__}: {exc}") from None
    if data[:4] == b"\x04\x22\x4d\x18":
        raise PickleRefused("lz4-compressed joblib dump: re-save it with compress=0 or zlib (compress=3)")
    if data[:2] == b"ZF":
        raise PickleRefused("joblib < 0.10 compressed dump: re-save it with a current joblib")
    return data, ""


def read_pickle(data: bytes) -> Any:
    """Unpickle `data` (plain pickle or joblib dump, compressed or not) without running any code.

    Raises `PickleRefused` (one line) for a global outside the allow-list, a corrupt or
    truncated stream, or an unsupported compression.
    """
    stream, _ = decompress(data)
    try:
        obj = _Unpickler(io.BytesIO(stream)).load()
        if isinstance(obj, _ArrayWrapper):
            raise pickle.UnpicklingError("a joblib array wrapper without its array")
        return obj
    except _RefusedGlobal as exc:
        raise PickleRefused(f"unsafe pickle refused: it asks for {exc}") from None
    except pickle.UnpicklingError as exc:
        what = str(exc).strip().splitlines()
        raise PickleRefused(f"not a valid pickle: {what[0] if what else 'UnpicklingError'}") from None
    except Exception as exc:  # truncated or corrupt streams raise many types
        text = str(exc).strip().splitlines()
        raise PickleRefused(f"not a valid pickle: {type(exc).__name__}"
                            f"{': ' + text[0] if text else ''}") from None
