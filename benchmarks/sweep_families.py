"""Try seeds 0..N-1 of every benchmark scene family and print how many came out clean and how
long generation took (one core), and the variants among the clean ones (`box`: step_up / hands,
`seat`: with / without a backrest, `stairs_down` / `kneel_platform`: toe-pivot spans,
`kneel_platform` / `lie_platform`: contacts of shins / pelvis / torso).

    TERRAINFORGE_CACHE=... python benchmarks/sweep_families.py [--seeds 20] [--family NAME ...]
"""

from __future__ import annotations

import argparse
import time
from collections import Counter

from terrainforge.synth.families import FAMILIES, SynthError


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--family", action="append", choices=sorted(FAMILIES))
    args = ap.parse_args(argv)
    print(f"{'family':18s} {'clean':>7s} {'mean s':>7s} {'max s':>7s} {'clip s':>7s}  rejections")
    total_ok = total = 0
    for name in args.family or list(FAMILIES):
        fam = FAMILIES[name]
        ok, times, durations, why, variants = 0, [], [], Counter(), Counter()
        for seed in range(args.seeds):
            t0 = time.perf_counter()
            try:
                motion, terrain = fam.generate(seed)
                ok += 1
                meta = terrain.meta
                if "mode" in meta:
                    variants[meta["mode"]] += 1
                if "backrest" in meta:
                    variants["backrest" if meta["backrest"] else "no backrest"] += 1
                pivots = sum(1 for c in meta["contacts"] if c.get("pivot"))
                if pivots:
                    variants["toe spans"] += pivots
                for c in meta["contacts"]:
                    if c["link"].endswith("_shin") or c["link"] in ("pelvis", "torso"):
                        variants[f"{c['link']} spans"] += 1
                durations.append(motion.duration)
            except SynthError as exc:
                text = str(exc).split(": ", 1)[-1]
                why[text.split(" ")[0] + " " + text.split(" ")[1] if " " in text else text] += 1
            times.append(time.perf_counter() - t0)
        total_ok += ok
        total += args.seeds
        mean_clip = sum(durations) / len(durations) if durations else float("nan")
        reasons = ", ".join(f"{k} x{v}" for k, v in why.most_common(3))
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(variants.items()))
        print(f"{name:18s} {ok:3d}/{args.seeds:<3d} {sum(times) / len(times):7.2f} {max(times):7.2f} "
              f"{mean_clip:7.1f}  {reasons}" + (f"  [{kinds}]" if kinds else ""), flush=True)
    print(f"{'all':18s} {total_ok:3d}/{total}")


if __name__ == "__main__":
    main()
