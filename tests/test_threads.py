"""Annotating processes use one BLAS thread (terrainforge.threads): `n` workers on `n` cores with
the library's default of one thread per core ran 2.9-3.3x slower (benchmarks/blas_threads.py)."""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

from threadpoolctl import threadpool_info

from terrainforge.params import PipelineParams
from terrainforge.threads import one_blas_thread
from terrainforge.workers import InProcess, Job, _init_worker


def blas_threads() -> list[int]:
    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_one_blas_thread_limits_every_blas_library_and_restores_them():
    before = blas_threads()
    assert before, "numpy's BLAS is loaded"
    with one_blas_thread():
        assert set(blas_threads()) == {1}
    assert blas_threads() == before


def test_in_process_annotation_runs_on_one_blas_thread(g1_model):
    before = blas_threads()
    with InProcess(Job(PipelineParams()), g1_model):
        assert set(blas_threads()) == {1}
    assert blas_threads() == before


def test_local_workers_run_on_one_blas_thread():
    ctx = multiprocessing.get_context("forkserver")
    with ProcessPoolExecutor(1, mp_context=ctx, initializer=_init_worker,
                             initargs=(Job(PipelineParams()), os.getpid())) as pool:
        assert set(pool.submit(blas_threads).result(timeout=120)) == {1}
