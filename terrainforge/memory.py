"""Process memory: hand the heap's free pages back to the system between large stages."""

from __future__ import annotations

import ctypes


def _malloc_trim():
    """glibc's malloc_trim, or None elsewhere (another C library, another system)."""
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim
    except (OSError, AttributeError):
        return None


_TRIM = _malloc_trim()


def release_memory() -> None:
    """Return the heap's free pages to the system after a stage that freed large arrays: glibc
    keeps them in the process otherwise (once an array of some size was freed, arrays up to that
    size, at most 32 MB, are carved from its heap), and the next stage's peak would stack on top
    of them. Changes no result."""
    if _TRIM is not None:
        _TRIM(0)
