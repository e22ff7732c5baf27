"""Annotation throughput: seconds of motion per CPU-second, per stage and end to end, against a
kinematics-only replay (a loop of `mj_kinematics` over the same frames) in the same process, and
the peak memory of a short and a long clip.

    python benchmarks/throughput.py                        # the real clips + a 20-minute clip
    python benchmarks/throughput.py --long-minutes 5 --clips lafan1_g1/walk1_subject1.csv
    python benchmarks/throughput.py --long-minutes 0 --warm  # without what a process pays once

Every clip runs in a fresh process (`--one`), so its peak RSS is its own; the RSS after imports
and model loading is printed beside it. Stages are the functions `terrainforge.pipeline` calls
(found in its namespace, so a rewritten pipeline is measured as it is); a stage's time counts its
outermost calls only. The long clip is walk1 played forwards and backwards until long enough (no
teleport at the seams). Needs ../shared/data/motions next to the repository.
"""

from __future__ import annotations

import argparse
import collections
import inspect
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_stages import timed  # noqa: E402  (the same stage timer as the bench breakdown)

REPO = Path(__file__).resolve().parent.parent
REAL = REPO.parent / "shared" / "data" / "motions"


def instrument(seconds: dict, calls: collections.Counter) -> list[str]:
    """Wrap the stage functions that `terrainforge.pipeline` calls; returns their labels."""
    from terrainforge import pipeline
    depth = collections.Counter()
    labels = []
    for name, value in list(vars(pipeline).items()):
        module = getattr(value, "__module__", "") or ""
        if not module.startswith("terrainforge.") or module == pipeline.__name__:
            continue
        if inspect.isfunction(value):
            setattr(pipeline, name, timed(seconds, calls, depth, name, value))
            labels.append(name)
        elif inspect.isclass(value) and isinstance(inspect.getattr_static(value, "from_replay", None), classmethod):
            label = f"{name}.from_replay"
            setattr(value, "from_replay", timed(seconds, calls, depth, label, value.from_replay))
            labels.append(label)
    return labels


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def one(path: str, warm: bool = False) -> dict:
    """Annotate one clip in this process: CPU per stage, end to end, kinematics-only, peak RSS.
    `warm`: annotate it once before measuring, so that what a process pays once (numba's runtime
    and kernels loaded from their cache, the first box fit's imports) is not counted, as in a
    worker that annotates many clips."""
    import mujoco
    from terrainforge.loaders import load_motion
    from terrainforge.pipeline import annotate_motion
    from terrainforge.robot import load_robot
    seconds, calls = collections.defaultdict(float), collections.Counter()
    instrument(seconds, calls)
    try:                # the model annotate loads (older trees, through PYTHONPATH, load the full one)
        model = load_robot(collision_only=True)
    except TypeError:
        model = load_robot()
    base = rss_mb()
    if warm:
        annotate_motion(load_motion(path), model)
        seconds.clear()
        calls.clear()
    start = time.process_time()
    motion = load_motion(path)
    load = time.process_time() - start
    start = time.process_time()
    annotation = annotate_motion(motion, model)
    pipeline = time.process_time() - start
    data = mujoco.MjData(model)
    start = time.process_time()
    for q in motion.qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
    kinematics = time.process_time() - start
    return {"clip": path, "motion_s": motion.duration, "frames": motion.num_frames, "load_cpu": load,
            "pipeline_cpu": pipeline, "kinematics_cpu": kinematics, "stages": dict(seconds),
            "peak_rss_mb": rss_mb(), "base_rss_mb": base, "category": annotation.category}


def long_clip(minutes: float, folder: Path) -> Path:
    import numpy as np
    from terrainforge.loaders import load_motion, write_qpos_npz
    walk = load_motion(REAL / "lafan1_g1" / "walk1_subject1.csv").qpos
    need = int(minutes * 60 * 50)
    pieces, forward = [], True
    while sum(len(p) for p in pieces) < need:
        pieces.append(walk if forward else walk[::-1])
        forward = not forward
    qpos = np.concatenate(pieces)[:need]
    path = folder / f"long_{minutes:g}min.npz"
    write_qpos_npz(path, qpos, 50.0)
    return path


def run_child(path: Path, warm: bool = False) -> dict:
    out = subprocess.run([sys.executable, __file__, "--one", str(path), "--real", str(REAL)] + ["--warm"] * warm,
                         capture_output=True, text=True,
                         env={**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1"})
    if out.returncode != 0:
        raise SystemExit(f"{path}: {out.stderr.strip().splitlines()[-1] if out.stderr.strip() else out.returncode}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--one", help=argparse.SUPPRESS)
    parser.add_argument("--clips", nargs="*", help="real clips relative to the real folder (default: all)")
    parser.add_argument("--long-minutes", type=float, default=20.0, help="length of the long clip (0: none)")
    parser.add_argument("--real", type=Path, default=REAL, help="the real clips (default ../shared/data/motions)")
    parser.add_argument("--warm", action="store_true", help="measure each clip's second annotation in its "
                        "process (without what a process pays once: numba's runtime, cached kernels)")
    args = parser.parse_args()
    globals()["REAL"] = args.real.resolve()
    if args.one:
        print(json.dumps(one(args.one, args.warm)))
        return
    if not REAL.is_dir():
        raise SystemExit(f"{REAL}: the real clips are needed")
    clips = [REAL / c for c in args.clips] if args.clips is not None else \
        sorted(p for p in REAL.rglob("*") if p.suffix in (".csv", ".npz", ".pkl"))
    rows = [run_child(c, args.warm) for c in clips]
    if rows:
        short_summary(rows)
    if args.long_minutes > 0:
        with tempfile.TemporaryDirectory() as tmp:
            r = run_child(long_clip(args.long_minutes, Path(tmp)), args.warm)
        print()
        print_row(r)
        print(f"long clip ({r['motion_s'] / 60:.1f} min): peak RSS {r['peak_rss_mb']:.0f} MB "
              f"(after imports and model {r['base_rss_mb']:.0f} MB), "
              f"{r['motion_s'] / (r['load_cpu'] + r['pipeline_cpu']):.1f}x real time")
        stage_table([r], "long clip")


def short_summary(rows: list[dict]) -> None:
    print(f"{'clip':34s} {'motion s':>9s} {'cpu s':>7s} {'x real time':>11s} {'kinematics x':>12s} "
          f"{'peak MB':>8s} {'base MB':>8s}")
    for r in rows:
        print_row(r)
    motion = sum(r["motion_s"] for r in rows)
    cpu = sum(r["load_cpu"] + r["pipeline_cpu"] for r in rows)
    kin = sum(r["kinematics_cpu"] for r in rows)
    print(f"\nshort clips: {motion:.1f} s of motion in {cpu:.2f} CPU-s: {motion / cpu:.1f}x real time per core; "
          f"kinematics-only replay {motion / kin:.0f}x; end to end / kinematics = {kin / cpu:.4f}")
    stage_table(rows, "short clips")


def stage_table(rows: list[dict], title: str) -> None:
    """CPU-s, share of end to end and x real time of every stage, summed over the rows."""
    motion = sum(r["motion_s"] for r in rows)
    cpu = sum(r["load_cpu"] + r["pipeline_cpu"] for r in rows)
    stages = collections.defaultdict(float)
    for r in rows:
        for k, v in r["stages"].items():
            stages[k] += v
    stages["load_motion"] = sum(r["load_cpu"] for r in rows)
    print(f"\n{'stage (' + title + ')':34s} {'cpu s':>7s} {'share':>6s} {'x real time':>11s}")
    for k in sorted(stages, key=lambda k: -stages[k]):
        print(f"{k:34s} {stages[k]:7.2f} {stages[k] / cpu:6.1%} {motion / max(stages[k], 1e-9):11.0f}")
    sys.stdout.flush()


def print_row(r: dict) -> None:
    cpu = r["load_cpu"] + r["pipeline_cpu"]
    print(f"{Path(r['clip']).name[:34]:34s} {r['motion_s']:9.1f} {cpu:7.2f} {r['motion_s'] / cpu:11.1f} "
          f"{r['motion_s'] / r['kinematics_cpu']:12.0f} {r['peak_rss_mb']:8.0f} {r['base_rss_mb']:8.0f}", flush=True)


if __name__ == "__main__":
    main()
