"""One BLAS thread per annotating process.

A corpus is annotated in parallel over clips (worker processes, Ray tasks, the benchmark's
scenes), never within one: the pipeline's matrix products are small (a proxy's samples over a
clip's frames). OpenBLAS starts as many threads as there are cores in every process, so `n`
workers on `n` cores run `n * n` threads that spin-wait on each other: the contact stage's
products then take about 10 times as long (measured on 2 cores, `benchmarks/blas_threads.py`).
The results do not depend on the thread count (each output element is one thread's dot product).
"""

from __future__ import annotations

import numpy  # noqa: F401  (threadpoolctl limits the libraries already loaded: numpy's BLAS,
import scipy.linalg  # noqa: F401  and the one scipy ships)
from threadpoolctl import threadpool_limits


def one_blas_thread() -> threadpool_limits:
    """Limit this process's BLAS libraries to one thread: from now on when called, for the block
    when used as `with one_blas_thread():`; the limiter's `restore_original_limits()` undoes it."""
    return threadpool_limits(limits=1, user_api="blas")
