"""How much of each synthetic family's true support a contact-only method can score at best.

The synthetic suite's cell-wise F1 counts every cell of every touched box: a table pushed by one
hand, a tread crossed in the middle, a platform lain on. An *oracle* that knows the true height of
every cell within `d` (in plan) of the cells the robot actually touched (the ground-truth contact
points, `bench.metrics.truth_contact_points`) and puts the floor everywhere else scores precision
1 and the recall of that covered share: the best F1 any method that grows its supports by at most
`d` past the evidence can reach. The touched cells are generous: on each true box, the convex hull
of the points touching it (a box fit spans the gap between two feet), not just the points. Printed per family for several `d`, with our pipeline's growth
(`[expand] max_growth`) among them; same scenes as `terrainforge bench --quick` (clean instances).

    python benchmarks/f1_ceiling.py [--instances 2] [--seed 0] [--family NAME ...]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.ndimage import distance_transform_edt
from scipy.spatial import Delaunay, QhullError

from terrainforge.bench.metrics import CELL, metric_grid, raised_mask, support_scores, truth_contact_points
from terrainforge.bench.raster import BoxSurface
from terrainforge.bench.run import MAX_ATTEMPTS, generate_instance, scene_seed
from terrainforge.bench.scenes import families, scored_terrain, synth_errors
from terrainforge.params import PipelineParams
from terrainforge.robot import load_robot
from terrainforge.stages.replay import replay

GROWTHS = (0.0, 0.05, 0.1, 0.2, 0.3, 0.5)


def ceiling(motion, terrain, model, growths=GROWTHS) -> dict[float, dict]:
    """{d: support_scores of the oracle that knows the truth within d of the touched cells}."""
    truth = BoxSurface.from_terrain(scored_terrain(terrain))
    points = truth_contact_points(replay(motion, model, PipelineParams().replay), terrain)
    lo, hi = truth.bounds()
    grid = metric_grid((lo, hi))
    true_h = truth.heights(grid)
    touched = np.zeros(grid.shape, bool)
    ix, iy, inside = grid.index(points[:, :2])
    touched[ix[inside], iy[inside]] = True
    centres = grid.centers().reshape(-1, 2)
    for box in scored_terrain(terrain).boxes:
        on = points[box.contains_xy(points[:, :2])]
        if len(on) >= 3 and np.ptp(on[:, 0]) > 0 and np.ptp(on[:, 1]) > 0:
            try:
                hull = Delaunay(on[:, :2])
            except QhullError:
                continue
            touched |= (hull.find_simplex(centres) >= 0).reshape(grid.shape)
    # plan distance of every cell to the nearest touched cell (m)
    dist = distance_transform_edt(~touched) * CELL if touched.any() else np.full(grid.shape, np.inf)
    raised = raised_mask(true_h, truth.floor_z)
    out = {}
    for d in growths:
        oracle = np.where(dist <= d + 1e-9, true_h, truth.floor_z)
        out[d] = support_scores(oracle, truth.floor_z, true_h, truth.floor_z)
        out[d]["covered"] = float((raised & (dist <= d + 1e-9)).sum() / max(raised.sum(), 1))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--family", action="append")
    args = ap.parse_args(argv)
    model = load_robot(collision_only=True)
    fams = families()
    names = args.family or sorted(fams)
    growth = PipelineParams().expand.max_growth
    print(f"oracle F1@2cm by growth d past the touched cells (our max_growth: {growth} m); "
          f"{args.instances} instance(s) per family, seed {args.seed}")
    print(f"{'family':18s} " + " ".join(f"d={d:<5g}" for d in GROWTHS))
    pooled = {d: [] for d in GROWTHS}
    for name in names:
        rows = {d: [] for d in GROWTHS}
        for index in range(args.instances):
            for attempt in range(MAX_ATTEMPTS):
                try:
                    motion, terrain, _ = generate_instance(fams[name], name, scene_seed(args.seed, name, index, attempt))
                    break
                except synth_errors():
                    continue
            else:
                continue
            for d, s in ceiling(motion, terrain, model).items():
                rows[d].append(s["f2"])
        print(f"{name:18s} " + " ".join(f"{np.mean(rows[d]):7.3f}" for d in GROWTHS), flush=True)
        for d in GROWTHS:
            pooled[d].append(np.mean(rows[d]))
    print(f"{'overall (mean)':18s} " + " ".join(f"{np.mean(pooled[d]):7.3f}" for d in GROWTHS))


if __name__ == "__main__":
    main()
