"""Where a `terrainforge bench` item's time goes: CPU seconds per stage (generation and its IK and
checks, replay, the annotation pipeline, the baseline, MuJoCo penetration, the raster metrics),
summed over the items, in one process, without a profiler's overhead.

    python benchmarks/bench_stages.py --instances 2                      # every family, seeds 0, 1
    python benchmarks/bench_stages.py --family stairs_down --instances 5
    python benchmarks/bench_stages.py --instances 0 --real lafan1_g1/walk1_subject1.csv

The items run exactly as the bench's workers run them (`run._scene_task`, `run._flat_task`), in
this process with the workers' environment (`run.WORKER_ENV`: the script restarts itself with it).
Stages nest (generation includes its IK); a stage's time counts its outermost calls only.
"""

from __future__ import annotations

import argparse
import collections
import functools
import importlib
import os
import sys
import time

# (module, attribute, label); an attribute missing from the checkout is skipped
STAGES = (
    ("terrainforge.synth.families.core", "Family.generate", "generate (IK, checks)"),
    ("terrainforge.bench.scenes", "ScriptedFamily.generate", "generate (IK, checks)"),
    ("terrainforge.bench.scenes", "ExampleFamily.generate", "generate (IK, checks)"),
    ("terrainforge.synth.ik", "G1IK._solve", "  IK"),
    ("terrainforge.synth.families.core", "check_clip", "  check_clip"),
    ("terrainforge.synth.check", "scene_model", "  scene model compiles"),
    ("terrainforge.bench.evaluate", "replay", "replay"),
    ("terrainforge.bench.evaluate", "annotate_replay", "annotation pipeline"),
    ("terrainforge.bench.evaluate", "build_height_field", "baseline height fields"),
    ("terrainforge.bench.baseline", "robot_lowest", "  carving (robot_lowest)"),
    ("terrainforge.bench.evaluate", "_penetrations", "MuJoCo penetration"),
    ("terrainforge.bench.evaluate", "_penetration", "MuJoCo penetration"),        # older checkouts
    ("terrainforge.bench.collide", "terrain_model", "  penetration model compiles"),
    ("terrainforge.bench.evaluate", "compare", "raster metrics"),
    ("terrainforge.bench.evaluate", "truth_contact_points", "truth contact points"),
)


def timed(seconds: dict, calls: collections.Counter, depth: collections.Counter, label: str, fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        depth[label] += 1
        start = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            depth[label] -= 1
            if depth[label] == 0:
                seconds[label] += time.process_time() - start
                calls[label] += 1
    return wrapper


def instrument(seconds: dict, calls: collections.Counter) -> None:
    depth = collections.Counter()
    for module, attribute, label in STAGES:
        owner = importlib.import_module(module)
        *path, name = attribute.split(".")
        for part in path:
            owner = getattr(owner, part)
        if hasattr(owner, name):
            setattr(owner, name, timed(seconds, calls, depth, label, getattr(owner, name)))


def main() -> None:
    from terrainforge.bench import run
    missing = {k: v for k, v in getattr(run, "WORKER_ENV", {}).items() if k not in os.environ}
    if missing:      # the allocator settings are read at start-up
        os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, **missing})
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--family", action="append", help="family (repeatable; default: all)")
    parser.add_argument("--instances", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--real", action="append", default=[], help="real clip, relative to the real folder")
    args = parser.parse_args()
    from terrainforge.bench.baseline import BaselineParams
    from terrainforge.bench.scenes import families
    seconds, calls = collections.defaultdict(float), collections.Counter()
    instrument(seconds, calls)
    run._model()
    names = args.family or sorted(families())
    items = []
    for family in names:
        for index in range(args.instances):
            start = time.process_time()
            result, _, _ = run._scene_task(family, index, args.seed, 1, BaselineParams())
            items.append((f"{family}#{index}", time.process_time() - start, result.get("attempts", "failed")))
    for clip in args.real:
        start = time.process_time()
        run._flat_task(clip, BaselineParams())
        items.append((clip, time.process_time() - start, 1))
    for name, cpu, attempts in items:
        print(f"{name:45s} {cpu:7.2f} cpu-s   attempts {attempts}")
    total = sum(cpu for _, cpu, _ in items)
    print(f"\n{'all items':45s} {total:7.2f} cpu-s")
    for label in sorted(seconds, key=lambda k: -seconds[k]):
        print(f"{label:45s} {seconds[label]:7.2f} cpu-s  {seconds[label] / max(total, 1e-9):5.1%}  ({calls[label]} calls)")


if __name__ == "__main__":
    main()
