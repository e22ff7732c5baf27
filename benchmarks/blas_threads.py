"""BLAS threads per annotating process: the library's default against one thread, with as many
processes annotating at once as there are cores (what `terrainforge annotate --workers N` and the
benchmark's workers do).

    python benchmarks/blas_threads.py                  # walk1 (261 s of motion) per process, 2 rounds
    python benchmarks/blas_threads.py --rounds 3 --processes 4

Each round runs the two settings one after the other (default first, then one thread), each as
`--processes` fresh processes started together, and times the batch (wall clock) and each
process's pipeline CPU time. The datasets of both settings are compared (they must be equal).
Prints per round and the ratio default / one thread measured in the same round.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
CLIP = REPO.parent / "shared" / "data" / "motions" / "lafan1_g1" / "walk1_subject1.csv"


def child(path: str, limit: bool) -> None:
    if limit:
        from terrainforge.threads import one_blas_thread
        one_blas_thread()
    from threadpoolctl import threadpool_info
    from terrainforge.loaders import load_motion
    from terrainforge.pipeline import annotate_motion
    from terrainforge.robot import load_robot
    model = load_robot(collision_only=True)
    motion = load_motion(path)
    annotate_motion(motion, model)               # compiled kernels loaded, caches warm
    wall, cpu = time.perf_counter(), time.process_time()
    annotation = annotate_motion(motion, model)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    boxes = [[float(x) for x in (*p.center, *p.half_size)] for p in annotation.primitives]
    print(json.dumps({"wall": wall, "cpu": cpu, "motion_s": motion.duration, "boxes": boxes,
                      "threads": max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")}))


def batch(path: Path, processes: int, limit: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")}
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, __file__, "--child", str(path)] + (["--limit"] if limit else [])
    start = time.perf_counter()
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env) for _ in range(processes)]
    rows = [json.loads(p.communicate()[0].strip().splitlines()[-1]) for p in procs]
    return {"batch_wall": time.perf_counter() - start, "rows": rows}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--limit", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--clip", type=Path, default=CLIP, help="motion file each process annotates (default walk1)")
    parser.add_argument("--processes", type=int, default=os.cpu_count() or 1, help="processes at once (default: cores)")
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    if args.child:
        child(args.child, args.limit)
        return
    if not args.clip.is_file():
        raise SystemExit(f"skipped: {args.clip} not found (needs ../shared/data/motions next to the repository)")
    print(f"{args.processes} processes at once on {os.cpu_count()} cores, each annotating {args.clip.name} "
          f"(second annotation in its process; pipeline time per process)")
    print(f"{'round':>5} {'BLAS threads':>12} {'per process':>12} {'x real time':>11} {'cpu s':>7} {'batch wall s':>12}")
    ratios = []
    for r in range(args.rounds):
        got = {}
        for limit in (False, True):
            b = batch(args.clip, args.processes, limit)
            wall = max(x["wall"] for x in b["rows"])
            cpu = sum(x["cpu"] for x in b["rows"]) / len(b["rows"])
            got[limit] = (wall, b)
            print(f"{r + 1:>5} {b['rows'][0]['threads']:>12} {wall:>11.2f}s "
                  f"{b['rows'][0]['motion_s'] / wall:>10.1f}x {cpu:>7.2f} {b['batch_wall']:>12.2f}")
        same = all(x["boxes"] == got[False][1]["rows"][0]["boxes"] for lim in (False, True) for x in got[lim][1]["rows"])
        ratios.append(got[False][0] / got[True][0])
        print(f"      default / one thread: {ratios[-1]:.2f}x slower; annotations identical: {same}")
    print(f"default BLAS threads / one thread, per round: {', '.join(f'{x:.2f}' for x in ratios)}")


if __name__ == "__main__":
    main()
