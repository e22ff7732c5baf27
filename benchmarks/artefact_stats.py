"""Foot-contact statistics of the real stair clips beside the synthetic `stairs_up` family, clean
and with the artefacts of `terrainforge.synth.artefacts` (docs/synth.md has the table).

    python benchmarks/artefact_stats.py [--seeds 8] [--family stairs_up] [--real ../shared/data/terrain_real/crisp_stairs]

Same statistics code (`terrainforge.synth.stats`) on both; the real clips are read with the
loader (30 fps npz -> 50 fps), the synthetic ones go through it too when they carry artefacts.
"""

from __future__ import annotations

import argparse
import json
import sys
import zlib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from terrainforge.synth.stats import clip_statistics, summarize, terrain_supports  # noqa: E402

ROWS = (("stances", "stances", 1, "d"), ("stance_s_p50", "stance s P50", 1, ".2f"),
        ("drift_p50", "drift cm P50", 100, ".1f"), ("drift_p90", "drift cm P90", 100, ".1f"),
        ("skate_p50", "skate cm P50", 100, ".1f"), ("skate_p90", "skate cm P90", 100, ".1f"),
        ("abs_offset_p50", "abs offset cm P50", 100, ".1f"), ("abs_offset_p90", "abs offset cm P90", 100, ".1f"),
        ("offset_p10", "offset cm P10", 100, ".1f"),
        ("abs_low_offset_p50", "abs offset of the foot's lowest point cm P50", 100, ".1f"),
        ("abs_low_offset_p90", "abs offset of the foot's lowest point cm P90", 100, ".1f"),
        ("low_offset_p10", "offset of the foot's lowest point cm P10", 100, ".1f"),
        ("landing_decel_p50", "landing decel m/s² P50", 1, ".1f"),
        ("landing_decel_p90", "landing decel m/s² P90", 1, ".1f"),
        ("landing_vdecel_p50", "landing normal decel m/s² P50", 1, ".1f"),
        ("landing_vdecel_p90", "landing normal decel m/s² P90", 1, ".1f"),
        ("pre_landing_speed_p50", "speed 0.1 s before stance m/s P50", 1, ".2f"),
        ("jitter_rms", "jitter mm RMS", 1000, ".2f"), ("cadence", "treads / s (median clip)", 1, ".2f"))


def lowest_points(motion) -> np.ndarray:
    """(T, 2) height of the lowest point of each foot's collision proxies (left, right)."""
    from terrainforge.params import PipelineParams
    from terrainforge.robot import load_robot
    from terrainforge.stages.evidence import foot_geoms, sole_height
    from terrainforge.stages.replay import replay
    global _MODEL
    if _MODEL is None:
        _MODEL = load_robot()
    rep = replay(motion, _MODEL, PipelineParams().replay)
    return np.stack([sole_height(rep, foot_geoms(rep, f)) for f in ("left_foot", "right_foot")], axis=1)


_MODEL = None


def real_stats(folder: Path) -> list[dict]:
    from terrainforge.loaders import load_motion
    supports = json.loads((folder / "supports.json").read_text())
    out = []
    for name, s in sorted(supports.items()):
        m = load_motion(folder / f"{name}.npz")
        out.append(clip_statistics(m.qpos, m.fps, s["supports"], s["floor_z"], lowest_points(m)))
    return out


def synth_stats(seeds: int, artefacts: bool, family: str = "stairs_up") -> list[dict]:
    from terrainforge.synth.artefacts import ArtefactParams, apply_artefacts
    from terrainforge.bench.scenes import families, synth_errors
    family_of, errors = families()[family], synth_errors()
    out, seed = [], 0
    while len(out) < seeds:
        try:
            motion, terrain = family_of.generate(seed)
        except errors:
            seed += 1
            continue
        if artefacts:
            rng = np.random.default_rng([seed, zlib.crc32(b"artefacts")])
            motion, terrain, _ = apply_artefacts(motion, terrain, ArtefactParams.sample(rng, "stairs"), rng)
        out.append(clip_statistics(motion.qpos, motion.fps, terrain_supports(terrain), terrain.floor_z,
                                   lowest_points(motion)))
        seed += 1
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--family", default="stairs_up", help="synthetic family beside the real clips")
    ap.add_argument("--real", default=str(ROOT.parent / "shared" / "data" / "terrain_real" / "crisp_stairs"))
    args = ap.parse_args()
    columns = {}
    real = Path(args.real)
    if (real / "supports.json").exists():
        columns["real CRISP stairs"] = summarize(real_stats(real))
    else:
        print(f"{real}: no supports.json, real column left out", file=sys.stderr)
    columns[f"{args.family} clean"] = summarize(synth_stats(args.seeds, False, args.family))
    columns[f"{args.family} + artefacts"] = summarize(synth_stats(args.seeds, True, args.family))
    print("| statistic | " + " | ".join(columns) + " |")
    print("|---|" + "---|" * len(columns))
    for key, label, scale, fmt in ROWS:
        cells = [format(c[key] * scale, fmt) if np.isfinite(c[key]) else "–" for c in columns.values()]
        print(f"| {label} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
