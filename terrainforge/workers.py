"""Where clips are annotated: in this process, in local worker processes, or on a Ray cluster.

Every backend is a context manager with `results(clips)`, an iterator of (index, record, failure)
in completion order. Clips are streamed: at most `window` are in flight, so memory does not grow
with the corpus. Leaving the context (normally, on Ctrl-C or on an error) stops the workers.
"""

from __future__ import annotations

import os
import signal
import socket
import tempfile
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterator, Sequence

from terrainforge.corpus import ClipInput, Failure, Outcome, attempt
from terrainforge.params import PipelineParams
from terrainforge.threads import one_blas_thread

BACKENDS = ("local", "ray")
WORKER_RETRIES = 1
"""Times a clip is tried again after its worker process died (killed, out of memory) before it is
recorded as failed; the clips in flight beside it are simply resubmitted."""


class BackendError(Exception):
    """A backend that cannot start (Ray missing or unreachable), reported in one line."""


@dataclass(frozen=True)
class Job:
    """What every clip of a run shares."""

    params: PipelineParams
    robot: str | None = None
    format: str | None = None
    fps: float | None = None
    fill_missing_joints: bool = False


def default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return max(1, os.cpu_count() or 1)


# --- one process --------------------------------------------------------------------------------------

class InProcess:
    def __init__(self, job: Job, model):
        self.job, self.model = job, model

    def __enter__(self) -> "InProcess":
        self._limiter = one_blas_thread()
        return self

    def __exit__(self, *exc) -> None:
        self._limiter.restore_original_limits()

    def results(self, clips: Sequence[ClipInput]) -> Iterator[Outcome]:
        j = self.job
        for i, clip in enumerate(clips):
            yield (i, *attempt(clip, self.model, j.params, j.format, j.fps, j.fill_missing_joints))


# --- local processes ----------------------------------------------------------------------------------

_WORKER: dict = {}


def _init_worker(job: Job, driver_pid: int) -> None:
    # Ctrl-C reaches the whole process group; only the driver reacts (and stops the workers).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    one_blas_thread()         # the pool runs clips in parallel (terrainforge.threads)
    from terrainforge.robot import load_robot
    _WORKER["job"], _WORKER["model"] = job, load_robot(job.robot, collision_only=True)

    def watch() -> None:          # a SIGKILLed driver cannot stop us: notice and leave
        while True:
            time.sleep(1.0)
            try:
                os.kill(driver_pid, 0)
            except ProcessLookupError:
                os._exit(1)
    threading.Thread(target=watch, daemon=True).start()


def _work(index: int, clip: ClipInput) -> Outcome:
    j = _WORKER["job"]
    return (index, *attempt(clip, _WORKER["model"], j.params, j.format, j.fps, j.fill_missing_joints))


class LocalPool:
    """`workers` processes (forkserver: safe with the driver's threads); `window` clips in flight."""

    def __init__(self, job: Job, workers: int, window: int | None = None):
        import multiprocessing
        self.job, self.workers = job, workers
        self.window = window or 2 * workers
        self._ctx = multiprocessing.get_context("forkserver")
        self._pool: ProcessPoolExecutor | None = None

    def _start(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(self.workers, mp_context=self._ctx, initializer=_init_worker,
                                   initargs=(self.job, os.getpid()))

    def __enter__(self) -> "LocalPool":
        self._pool = self._start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop()

    def _stop(self) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        processes = list(getattr(pool, "_processes", {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            if p.is_alive():
                p.terminate()
        for p in processes:
            p.join(timeout=5)

    def results(self, clips: Sequence[ClipInput]) -> Iterator[Outcome]:
        todo = list(range(len(clips)))[::-1]
        tries = {i: 0 for i in todo}
        flying: dict = {}
        while todo or flying:
            while todo and len(flying) < self.window:
                i = todo.pop()
                flying[self._pool.submit(_work, i, clips[i])] = i
            done, _ = wait(flying, return_when=FIRST_COMPLETED)
            broken = False
            for future in done:
                i = flying.pop(future)
                try:
                    yield future.result()
                except BrokenProcessPool:
                    broken = True
                    tries[i] += 1
                    if tries[i] > WORKER_RETRIES:
                        yield i, None, Failure(clips[i].source, f"{clips[i].path}: the worker process died "
                                               "while annotating it (killed, or out of memory)", clips[i].clip_id)
                    else:
                        todo.append(i)
            if broken:
                todo.extend(flying.values())
                flying.clear()
                self._stop()
                self._pool = self._start()
                todo.sort(reverse=True)


# --- Ray ----------------------------------------------------------------------------------------------

def _clip_files(clip: ClipInput) -> dict[str, bytes]:
    """The clip file and its fps sidecars, to ship to a worker that may not see this filesystem."""
    p = clip.path
    files = {p.name: p.read_bytes()}
    for side in (p.with_name(p.name + ".json"), p.with_suffix(".json")):
        if side.is_file():
            files[side.name] = side.read_bytes()
    return files


def _ray_work(model, job: Job, index: int, clip: ClipInput, files: dict[str, bytes]) -> Outcome:
    with tempfile.TemporaryDirectory(prefix="terrainforge-") as tmp, one_blas_thread():
        for name, data in files.items():
            Path(tmp, name).write_bytes(data)
        local = replace(clip, path=Path(tmp, clip.path.name))
        i, record, failure = index, *attempt(local, model, job.params, job.format, job.fps, job.fill_missing_joints)
    if failure is not None:   # name the user's file, not the worker's temporary copy
        failure = replace(failure, reason=failure.reason.replace(str(local.path), str(clip.path)))
    return i, record, failure


class RayPool:
    """One Ray task per clip; the model is put in the object store once; part files are written
    by the driver. `address`: None or "local" starts a local Ray, "auto" or host:port joins one."""

    def __init__(self, job: Job, model, address: str | None = None, window: int | None = None):
        try:
            import ray
        except ImportError:
            raise BackendError("--backend ray needs Ray: pip install -e \".[ray]\"") from None
        self.ray, self.job, self.model, self.address, self.window = ray, job, model, address, window
        self._started = False

    def __enter__(self) -> "RayPool":
        ray = self.ray
        if not ray.is_initialized():
            _check_reachable(self.address)
            try:
                ray.init(address=None if self.address in (None, "local") else self.address,
                         include_dashboard=False, log_to_driver=False, configure_logging=False)
            except Exception as error:  # noqa: BLE001 - Ray raises many kinds; one line for the user
                raise BackendError(f"--address {self.address}: cannot connect to Ray "
                                   f"({type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''})") from None
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.window = self.window or 2 * max(1, cpus)
        self._model_ref = ray.put(self.model)
        self._task = ray.remote(num_cpus=1, max_retries=WORKER_RETRIES)(_ray_work)
        return self

    def __exit__(self, *exc) -> None:
        if self._started:
            self.ray.shutdown()

    def results(self, clips: Sequence[ClipInput]) -> Iterator[Outcome]:
        ray = self.ray
        todo = list(range(len(clips)))[::-1]
        flying: dict = {}
        try:
            while todo or flying:
                while todo and len(flying) < self.window:
                    i = todo.pop()
                    ref = self._task.remote(self._model_ref, self.job, i, clips[i], _clip_files(clips[i]))
                    flying[ref] = i
                ready, _ = ray.wait(list(flying), num_returns=1)
                for ref in ready:
                    i = flying.pop(ref)
                    try:
                        yield ray.get(ref)
                    except Exception as error:  # noqa: BLE001 - a task that died: record, go on
                        yield i, None, Failure(clips[i].source, f"{clips[i].path}: the Ray task failed "
                                               f"({type(error).__name__})", clips[i].clip_id)
        finally:
            for ref in flying:
                ray.cancel(ref, force=True)


def _check_reachable(address: str | None, timeout: float = 5.0) -> None:
    """Fail in seconds, not minutes (Ray retries an unreachable head for a long time)."""
    if address in (None, "local", "auto") or address.startswith("ray://"):
        return
    host, _, port = address.rpartition(":")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=timeout).close()
    except (OSError, ValueError) as error:
        raise BackendError(f"--address {address}: no Ray head reachable there "
                           f"({getattr(error, 'strerror', None) or error})") from None


def make_backend(backend: str, job: Job, model, workers: int | None = None, address: str | None = None):
    if backend == "ray":
        return RayPool(job, model, address)
    if backend != "local":
        raise BackendError(f"--backend {backend}: unknown (one of {', '.join(BACKENDS)})")
    workers = default_workers() if workers is None else workers
    return InProcess(job, model) if workers == 1 else LocalPool(job, workers)
