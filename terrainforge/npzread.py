"""Lazy, size-capped reading of `.npz` motion archives.

`np.load` on an npz is already lazy per member, but reading every member into a dict (as a loader
that wants `key in d` would) decompresses arrays nobody uses: a 2 MB archive holding a 2 GB
array of zeros costs 2 GB. `LazyNpz` lists members from the zip directory, decompresses a member
only when it is read, and refuses members whose uncompressed size exceeds `MAX_MEMBER_BYTES`
before reading a byte of them.
"""

from __future__ import annotations

import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Iterator

import numpy as np

MAX_MEMBER_BYTES = 1 << 30
"""Largest uncompressed npz member read (1 GiB: ten hours of 50 Hz BeyondMimic body poses of 30
bodies in float64 is 1.3 GB; a motion member larger than this cannot be annotated in bounded
memory anyway, and an unused one is never read)."""


class LazyNpz(Mapping):
    """Read-only mapping key -> array over an npz file; members are decompressed on access.

    `error(what, expected)` builds the exception raised for a refused member (the loaders pass
    their one-line MotionError factory, so messages name the file)."""

    def __init__(self, path: str | Path, error, max_member_bytes: int | None = None):
        self.path = Path(path)
        self._error = error
        self._max = int(MAX_MEMBER_BYTES if max_member_bytes is None else max_member_bytes)
        if not zipfile.is_zipfile(self.path):
            raise zipfile.BadZipFile("File is not a zip file")
        self._npz = np.load(self.path, allow_pickle=False)
        self._sizes = {}
        for info in self._npz.zip.infolist():
            key = info.filename[:-4] if info.filename.endswith(".npy") else info.filename
            self._sizes[key] = info.file_size
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        if key in self._cache:
            return self._cache[key]
        if key not in self._sizes:
            raise KeyError(key)
        size = self._sizes[key]
        if size > self._max:
            raise self._error(f"npz key {key!r} is {size / 2**30:.2f} GiB uncompressed",
                              f"members of at most {self._max / 2**30:.2f} GiB")
        try:
            value = self._npz[key]
        except ValueError:
            raise self._error(f"npz key {key!r} holds pickled Python objects",
                              "plain numeric or string arrays (pickles in npz are not loaded)") from None
        except (zipfile.BadZipFile, EOFError, OSError) as exc:
            raise self._error(f"npz key {key!r} unreadable: {type(exc).__name__}: {exc}",
                              "a NumPy .npz file") from None
        self._cache[key] = value
        return value

    def __iter__(self) -> Iterator[str]:
        return iter(self._sizes)

    def __len__(self) -> int:
        return len(self._sizes)

    def __contains__(self, key: object) -> bool:
        return key in self._sizes

    def close(self) -> None:
        self._npz.close()

    def __del__(self) -> None:
        try:
            self._npz.close()  # may be absent when __init__ failed
        except Exception:
            pass
