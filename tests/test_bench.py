"""The annotation benchmark: metrics on hand-made cases with known answers, the height-field
baseline on constructed contacts, per-clip validation, and `terrainforge bench` end to end."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from cli import terrainforge_app
from constructed import STAND_HEIGHT, rigid_motion
from terrainforge.bench.baseline import BaselineParams, build_height_field
from terrainforge.bench.collide import penetration_depths, penetration_summary, surface_penetration_depths
from terrainforge.bench.metrics import (compare, flat_clip_scores, free_space_preserved, free_under_supports,
                                        iou3d, metric_grid)
from terrainforge.bench.raster import BoxSpec, BoxSurface, Grid, column_interval
from terrainforge.bench.run import WorstRasters, worst_cases
from terrainforge.dataset import ClipRecord, Primitive, records_from_table, records_to_table
from terrainforge.stages.evidence import Contacts
from terrainforge.stages.replay import replay
from terrainforge.stages.validate import validate_clip

DZ = 0.01


def box(lo, hi) -> BoxSpec:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return BoxSpec((lo + hi) / 2, (hi - lo) / 2, np.array([1.0, 0, 0, 0]))


def surface(*boxes) -> BoxSurface:
    return BoxSurface(tuple(boxes), 0.0)


def setup(truth: BoxSurface, *others):
    grid = metric_grid(truth.bounds(), *(o.bounds() for o in others), margin=0.1)
    top = max([truth.top()] + [o.top() for o in others if isinstance(o, BoxSurface)])
    zs = np.arange(DZ / 2, top + DZ, DZ)
    return grid, zs


TRUTH = surface(box([0, 0, 0], [0.4, 0.4, 0.2]), box([1.0, 0, 0], [1.2, 0.4, 0.3]))
POINTS = np.array([[0.2, 0.2, 0.2], [0.1, 0.3, 0.2], [1.1, 0.2, 0.3]])


def test_identical_terrain_scores_perfect():
    grid, zs = setup(TRUTH)
    scores, errors = compare(TRUTH, TRUTH, grid, zs, POINTS)
    assert scores["h_err_mean"] == pytest.approx(0.0, abs=1e-9) and errors.max() < 1e-9
    for key in ("fp_iou", "p2", "r2", "f2", "p5", "r5", "f5", "iou3d"):
        assert scores[key] == pytest.approx(1.0), key
    assert np.isnan(scores["free_space"])       # no overhang here


def test_support_shifted_up_5cm_fails_2cm_passes_5cm():
    shifted = surface(box([0, 0, 0], [0.4, 0.4, 0.25]), box([1.0, 0, 0], [1.2, 0.4, 0.35]))
    grid, zs = setup(TRUTH, shifted)
    scores, _ = compare(shifted, TRUTH, grid, zs, POINTS)
    assert scores["f2"] == 0.0 and scores["p2"] == 0.0 and scores["r2"] == 0.0
    assert scores["f5"] == pytest.approx(1.0)
    assert scores["h_err_mean"] == pytest.approx(0.05, abs=1e-6)
    assert scores["fp_iou"] == pytest.approx(1.0)


def test_missing_support_lowers_recall_to_its_share():
    only_first = surface(box([0, 0, 0], [0.4, 0.4, 0.2]))
    grid, zs = setup(TRUTH, only_first)
    scores, errors = compare(only_first, TRUTH, grid, zs, POINTS)
    share = 0.16 / (0.16 + 0.08)    # footprint areas 0.4 x 0.4 and 0.2 x 0.4
    assert scores["r2"] == pytest.approx(share, abs=1e-9) and scores["r5"] == pytest.approx(share, abs=1e-9)
    assert scores["p2"] == pytest.approx(1.0)
    assert scores["fp_iou"] == pytest.approx(share, abs=1e-9)
    assert errors.tolist() == pytest.approx([0.0, 0.0, 0.3])    # the missing top reads as the floor


def test_3d_iou_of_two_known_boxes():
    a = surface(box([0, 0, 0], [0.4, 0.4, 0.2]))
    b = surface(box([0.2, 0, 0], [0.6, 0.4, 0.2]))
    grid, zs = setup(a, b)
    assert iou3d(a.solid(grid, zs), b.solid(grid, zs)) == pytest.approx(1 / 3, abs=1e-9)
    half_height = surface(box([0, 0, 0], [0.4, 0.4, 0.1]))
    assert iou3d(half_height.solid(grid, zs), a.solid(grid, zs)) == pytest.approx(0.5, abs=1e-9)


def test_column_interval_of_a_tilted_box():
    tilt = np.array([np.cos(np.pi / 8), np.sin(np.pi / 8), 0, 0])    # 45 degrees about x
    b = BoxSpec(np.array([0, 0, 1.0]), np.array([0.5, 0.5, 0.5]), tilt)
    lo, hi = column_interval(b, np.array([[0.0, 0.0], [0.0, 2.0]]))
    assert lo[0] == pytest.approx(1 - np.sqrt(0.5)) and hi[0] == pytest.approx(1 + np.sqrt(0.5))
    assert lo[1] > hi[1]                                              # missed


def test_free_space_under_a_table():
    table = surface(box([0, 0, 0.7], [1.0, 0.6, 0.75]))
    grid, zs = setup(table)
    free = free_under_supports(table.solid(grid, zs), zs, 0.0)
    assert free.sum() == pytest.approx(100 * 60 * 70, rel=0.02)
    assert free_space_preserved(table.solid(grid, zs), free) == 1.0
    field = build_height_field(np.array([[0.5, 0.3, 0.75]]), 0.0, None, BaselineParams(plateau=0.2))
    assert free_space_preserved(field.solid(grid, zs), free) == pytest.approx(1 - 0.04 / 0.6, abs=0.01)


def test_flat_clip_scores_count_components():
    grid = Grid((0.0, 0.0), 0.01, 100, 100)
    h = np.zeros(grid.shape)
    h[10:20, 10:20] = 0.3     # 0.01 m^2
    h[50:52, 50:52] = 0.3     # a sliver below MIN_COMPONENT
    h[70:80, 70:80] = 0.04    # not raised
    scores = flat_clip_scores(h, 0.0)
    assert scores["raised_components"] == 1 and scores["raised_area"] == pytest.approx(0.0104)


# ------------------------------------------------------------------------- baseline
def test_baseline_plateaus_merge_by_height():
    pts = np.array([[0.0, 0.0, 0.20], [0.05, 0.0, 0.21], [0.10, 0.0, 0.22],   # one region, median 0.21
                    [0.6, 0.0, 0.30],                                         # alone
                    [0.6, 0.08, 0.34]])                                       # overlaps, 4 cm higher
    field = build_height_field(pts, 0.0, None, BaselineParams())
    assert field.num_regions == 3
    at = field.height_at(np.array([[0.0, 0.0], [0.14, 0.0], [0.16, 0.0], [0.6, -0.04], [0.6, 0.1]]))
    assert at.tolist() == pytest.approx([0.21, 0.21, 0.0, 0.30, 0.34])
    # where the two plateaus overlap the higher one wins
    assert field.height_at(np.array([[0.6, 0.04]]))[0] == pytest.approx(0.34)


def test_baseline_carves_where_the_robot_passes():
    pts = np.array([[0.0, 0.0, 0.2], [0.5, 0.0, 0.2]])
    # a sphere (radius 5 cm) sweeping through the first plateau at centre height 0.15
    T = 5
    centre = np.tile([[0.0, 0.0, 0.15]], (T, 1))[:, None]
    fake = SimpleNamespace(seg_a=centre, seg_b=centre, radius=np.array([0.05]))
    field = build_height_field(pts, 0.0, fake, BaselineParams())
    assert field.height_at(np.array([[0.005, 0.005]]))[0] == pytest.approx(0.15 - np.sqrt(0.05 ** 2 - 2 * 0.005 ** 2), abs=1e-6)
    assert field.height_at(np.array([[0.045, 0.045]]))[0] == pytest.approx(0.2)     # outside the sphere's shadow
    assert field.height_at(np.array([[0.5, 0.0]]))[0] == pytest.approx(0.2)
    assert (field.uncarved[field.grid.index(np.array([[0.0, 0.0]]))[:2]] == 0.2).all()


def brute_force_carving(points, replay, params):
    """The carving as specified, the slow way: every sphere (centred in the grid) of every proxy
    at every frame against every raised cell; a cell more than the tolerance above the lowest
    robot point over it goes down to that point."""
    field = build_height_field(points, 0.0, None, params)
    grid, height = field.grid, field.uncarved.copy()
    raised = height > params.carve_tolerance
    centres = np.array(grid.origin) + (np.argwhere(raised) + 0.5) * grid.cell
    low = np.full(len(centres), np.inf)
    for v, r in enumerate(replay.radius):
        a, b = replay.seg_a[:, v], replay.seg_b[:, v]
        n = max(2, int(np.ceil(np.linalg.norm(b[0] - a[0]) / (params.sphere_spacing * r))) + 1)
        spheres = (a[:, None] + np.linspace(0, 1, n)[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
        spheres = spheres[grid.index(spheres[:, :2])[2]]
        dx = centres[:, None, 0] - spheres[None, :, 0]
        dy = centres[:, None, 1] - spheres[None, :, 1]
        d2 = dx * dx + dy * dy
        z = np.where(d2 < r * r, spheres[None, :, 2] - np.sqrt(np.maximum(r * r - d2, 0)), np.inf)
        low = np.minimum(low, z.min(axis=1))
    cells = tuple(np.argwhere(raised).T)
    carve = low < height[cells] - params.carve_tolerance
    height[tuple(c[carve] for c in cells)] = np.maximum(0.0, low[carve])
    return height


def test_carving_equals_the_brute_force_sweep():
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(0, 0.6, 40), rng.uniform(0, 0.3, 40), rng.choice([0.1, 0.25], 40)])
    # three proxies (a long capsule, a short one, a sphere) wandering over the plateaus at various heights
    T, radius = 30, np.array([0.03, 0.01, 0.06])
    a = np.stack([np.column_stack([rng.uniform(-0.1, 0.7, T), rng.uniform(-0.1, 0.4, T),
                                   rng.uniform(0.05, 0.35, T)]) for _ in radius], axis=1)
    b = a + np.array([[0.2, 0.05, 0.02], [0.08, 0.0, 0.0], [0.0, 0.0, 0.0]])
    fake = SimpleNamespace(seg_a=a, seg_b=b, radius=radius)
    field = build_height_field(pts, 0.0, fake, BaselineParams())
    expected = brute_force_carving(pts, fake, BaselineParams())
    assert (field.height != field.uncarved).sum() > 50        # the case does carve
    assert np.array_equal(field.height, expected)


def test_height_field_column_boxes_cover_the_raised_cells():
    pts = np.array([[0.0, 0.0, 0.2], [0.5, 0.0, 0.3]])
    field = build_height_field(pts, 0.0, None, BaselineParams())
    boxes = field.boxes()
    assert len(boxes) == 2
    as_boxes = BoxSurface(tuple(boxes), 0.0)
    grid = field.grid
    assert np.allclose(as_boxes.heights(grid), field.heights(grid))


# ------------------------------------------------------------------------- penetration
def standing(box_top: float, frames: int = 4):
    motion = rigid_motion(np.tile([[0.0, 0.0, STAND_HEIGHT]], (frames, 1)))
    plate = box([-0.3, -0.3, -0.1], [0.3, 0.3, box_top])
    return motion, plate


def test_mujoco_penetration_of_a_known_overlap():
    motion, plate = standing(0.015)
    depths = penetration_depths(motion.qpos, [plate])
    assert depths == pytest.approx(np.full(len(depths), 0.015), abs=0.002)
    assert penetration_summary(depths) == {"pen_rate": 1.0, "pen_max": pytest.approx(0.015, abs=0.002)}
    motion, clear = standing(-0.01)
    assert penetration_summary(penetration_depths(motion.qpos, [clear]))["pen_max"] == pytest.approx(0.0, abs=1e-6)


def test_penetration_of_several_surfaces_at_once_equals_each_alone():
    motion, plate = standing(0.015)
    _, low_plate = standing(0.005)
    _, clear = standing(-0.01)
    surfaces = [[plate], [], [clear], [low_plate, clear]]
    together = surface_penetration_depths(motion.qpos, surfaces)
    for row, boxes in zip(together, surfaces):
        assert np.array_equal(row, penetration_depths(motion.qpos, boxes))
    assert together[0].min() > 0.01 and together[1].max() == 0.0 and 0 < together[3].max() < 0.01


def test_bench_scores_the_depth_of_a_known_overlap():
    """The bench's own path (`evaluate._penetrations` on `BoxSurface`s, as `evaluate_scene` calls
    it): a robot standing 1.5 cm inside a plate scores that depth on every frame, a clear one zero.
    MuJoCo 4.1 silently scored 0 here when filters were edited on the compiled model."""
    from terrainforge.bench.evaluate import _penetrations
    motion, plate = standing(0.015)
    _, clear = standing(-0.01)
    pens = _penetrations(motion.qpos, {"sunk": surface(plate), "clear": surface(clear)}, None, 1)
    assert pens["sunk"] == {"pen_rate": 1.0, "pen_max": pytest.approx(0.015, abs=0.002)}
    assert pens["clear"] == {"pen_rate": 0.0, "pen_max": pytest.approx(0.0, abs=1e-6)}


def test_terrain_model_collision_masks_are_consistent_after_compiling():
    """Per-body masks are the OR of the body's geoms (what MuJoCo 4.1's broadphase reads): the
    filters must be set before compiling, not edited on the compiled model."""
    from terrainforge.bench.collide import terrain_model
    _, plate = standing(0.015)
    model, surface_of = terrain_model([[plate], [plate]])
    for b in range(1, model.nbody):
        geoms = np.flatnonzero(model.geom_bodyid == b)
        assert model.body_contype[b] == np.bitwise_or.reduce(model.geom_contype[geoms], initial=0)
        assert model.body_conaffinity[b] == np.bitwise_or.reduce(model.geom_conaffinity[geoms], initial=0)
    robot = surface_of < 0
    assert set(model.geom_contype[robot]) <= {0, 2 | 4} and not model.geom_conaffinity[robot].any()
    assert list(model.geom_conaffinity[~robot]) == [2, 4] and not model.geom_contype[~robot].any()
    assert not model.geom_margin.any() and not model.geom_gap.any()


def test_collision_spec_keeps_every_pose_and_collision_geom(g1_model):
    import mujoco
    from terrainforge.synth.check import collision_spec
    light = collision_spec().compile()
    assert light.nmesh == 0 and light.nbody == g1_model.nbody
    names = [light.geom(i).name for i in range(light.ngeom)]
    full_ids = [g1_model.geom(n).id for n in names]
    collides = (g1_model.geom_contype | g1_model.geom_conaffinity) != 0
    assert sorted(full_ids) == sorted(set(full_ids) | set(np.flatnonzero(collides)))
    a, b = mujoco.MjData(g1_model), mujoco.MjData(light)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = g1_model.qpos0.copy()
        q[7:] = rng.uniform(g1_model.jnt_range[1:, 0], g1_model.jnt_range[1:, 1])
        a.qpos[:], b.qpos[:] = q, q
        mujoco.mj_kinematics(g1_model, a)
        mujoco.mj_kinematics(light, b)
        assert np.array_equal(a.geom_xpos[full_ids], b.geom_xpos) and np.array_equal(a.xpos, b.xpos)


def test_worst_case_rasters_are_kept_for_the_instances_picked():
    def result(index, f5_ours, f5_base, err=0.01):
        return {"family": "f", "index": index, "methods": {
            "ours": {"f5": f5_ours, "h_err_mean": err}, "baseline": {"f5": f5_base, "h_err_mean": float("nan")}}}
    rows = [result(0, 0.5, 0.2), result(1, 0.3, 0.2), result(2, 0.3, 0.9, err=0.02), result(3, 0.9, 0.1)]
    keeper = WorstRasters()
    for r in (rows[3], rows[1], rows[2], rows[0]):      # as the workers finish them
        keeper.offer(r, f"rasters {r['index']}")
    picked = worst_cases(rows)
    assert [(f, i) for f, i, _ in picked] == [("f", 2), ("f", 3)]     # ties: higher error, then lower index
    assert set(keeper.rasters) == {("f", 2), ("f", 3)}
    assert keeper.get("f", 2, rows) == (rows[2], "rasters 2")


def test_validate_clip_on_a_constructed_case(g1_model):
    motion, plate = standing(0.015)
    rep = replay(motion, g1_model)
    prim = Primitive(center=plate.center, half_size=plate.half_size, quat=plate.quat)
    contacts = Contacts(position=np.array([[1.0, 1.0, 0.001], [0.0, 0.0, 0.02], [0.0, 0.0, 0.5]]),
                        normal=np.tile([0, 0, -1.0], (3, 1)), link=np.zeros(3, int), sample=np.zeros(3, int),
                        first_frame=np.zeros(3, int), last_frame=np.zeros(3, int), link_names=("left_foot",))
    v = validate_clip(rep, [prim], 0.0, contacts)
    assert v.penetration_max == pytest.approx(0.015, abs=0.002)
    assert v.penetration_rate == 1.0
    assert v.contacts_on_support == pytest.approx(2 / 3)
    assert validate_clip(rep, [], 0.0, contacts).penetration_max == 0.0


def test_validation_columns_round_trip():
    rec = ClipRecord(clip_id="c", source="s", qpos=np.zeros((3, 36), np.float32), floor_z=0.0, category="none",
                     penetration_max=0.012, penetration_rate=0.25, contacts_on_support=0.9)
    table = records_to_table([rec])
    for name in ("penetration_max", "penetration_rate", "contacts_on_support"):
        assert name in table.column_names
    back = records_from_table(table)[0]
    assert (back.penetration_max, back.penetration_rate, back.contacts_on_support) == \
        pytest.approx((0.012, 0.25, 0.9))


# ------------------------------------------------------------------------- end to end
def test_bench_quick_one_family_end_to_end(tmp_path):
    runner = CliRunner()
    args = ["bench", "--quick", "--instances", "1", "--family", "step_up_box", "--no-real", "--workers", "1",
            "--seed", "3", "--quiet", "--artefacts", "off"]
    result = runner.invoke(terrainforge_app, args + ["--out", str(tmp_path / "a")], catch_exceptions=False)
    assert result.exit_code == 0
    report = json.loads((tmp_path / "a" / "report.json").read_text())
    assert set(report["summary"]) == {"step_up_box", "overall"}
    ours = report["summary"]["step_up_box"]["ours"]
    assert ours["h_err_mean"] < 0.05 and ours["f5"] > 0.3
    for name in ("report.md", "metrics.png"):
        assert (tmp_path / "a" / name).stat().st_size > 0
    assert list((tmp_path / "a").glob("worst_step_up_box_*.png"))
    # same seed, same figures
    runner.invoke(terrainforge_app, args + ["--no-plots", "--out", str(tmp_path / "b")], catch_exceptions=False)
    again = json.loads((tmp_path / "b" / "report.json").read_text())
    assert again["summary"] == report["summary"] and again["instances"] == report["instances"]
