"""The real-data suite of the benchmark (terrainforge/bench/real.py): scoring on known answers,
and the shared real clips with known supports when they are present."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from terrainforge.bench.real import REAL_TERRAIN_DIR, real_clips, score_clip, summarize, upper_surface
from terrainforge.dataset import Primitive
from terrainforge.geometry import yaw_quat


def box(x, y, top, hx=0.2, hy=0.15, bottom=0.0):
    return Primitive(center=np.array([x, y, (top + bottom) / 2]), half_size=np.array([hx, hy, (top - bottom) / 2]),
                     quat=yaw_quat(0.0))


TRUTH = {"floor_z": 0.0, "supports": [
    {"name": "t0", "top": 0.15, "center": [0.0, 0.0, 0.075], "half_size": [0.5, 0.15, 0.075], "quat": [1, 0, 0, 0]},
    {"name": "t1", "top": 0.30, "center": [0.0, 0.3, 0.15], "half_size": [0.5, 0.15, 0.15], "quat": [1, 0, 0, 0]},
    {"name": "t2", "top": 0.45, "center": [0.0, 0.6, 0.225], "half_size": [0.5, 0.15, 0.225], "quat": [1, 0, 0, 0]}]}


def test_supports_are_found_by_height_and_footprint():
    prims = [box(0.0, 0.0, 0.16),             # t0 within 2 cm
             box(0.0, 0.3, 0.34),             # t1 within 5 cm only
             box(0.0, 0.85, 0.45),            # at t2's height, but most of it off t2's footprint
             box(2.0, 2.0, 0.3)]              # nothing there: spurious
    s = score_clip(prims, 0.0, TRUTH, ground_stood=True)
    assert (s["found2"], s["found5"], s["spurious"], s["matching"]) == (1, 2, 2, 2)
    assert s["missed"] == ["t2"] and s["floor_ok"]
    assert s["errors"][2] == pytest.approx(0.45)       # t2 falls back to the floor


def test_the_floor_may_be_the_lowest_tread_but_never_above_it():
    prims = [box(0.0, 0.3, 0.30), box(0.0, 0.6, 0.45)]
    at_tread = score_clip(prims, 0.15, TRUTH, ground_stood=False)
    assert at_tread["floor_ok"] and at_tread["found2"] == 3 and at_tread["found_by_floor"] == 1
    above = score_clip(prims, 0.30, TRUTH, ground_stood=False)
    assert not above["floor_ok"]
    touched = score_clip(prims, 0.15, TRUTH, ground_stood=True)   # the feet stood on z = 0 too
    assert not touched["floor_ok"]
    overall = summarize([at_tread, above, {"set": "x", "clip": "y", "unreadable": "why"}])
    assert (overall["clips"], overall["unreadable"], overall["floor_ok"], overall["supports"]) == (2, 1, 1, 6)


def test_upper_surface_of_a_mesh():
    import trimesh
    slab = trimesh.creation.box(extents=(1.0, 1.0, 0.1))
    slab.apply_translation((0.0, 0.0, 0.2))             # top at 0.25
    z = upper_surface(np.asarray(slab.triangles), np.array([[0.1, 0.1], [2.0, 0.0]]))
    assert z[0] == pytest.approx(0.25) and z[1] == -np.inf


@pytest.mark.realdata
def test_real_stairs_clip_is_scored_and_its_floor_is_not_above_a_tread(g1_model):
    from terrainforge.bench.real import evaluate_real
    from terrainforge.params import PipelineParams
    if not (REAL_TERRAIN_DIR / "crisp_stairs").is_dir():
        pytest.skip(f"real clips with known supports not found at {REAL_TERRAIN_DIR}")
    clip = next(c for c in real_clips([REAL_TERRAIN_DIR]) if c.name == "stair_45")
    row = evaluate_real(clip, g1_model, PipelineParams())
    assert row["supports"] == 7 and row["floor_ok"]
    assert row["found5"] >= 5
    assert np.isfinite(row["top_over_mesh_abs"]) and 0.0 <= row["free_space_share"] <= 1.0


def test_a_real_folder_given_twice_or_inside_another_is_scored_once(tmp_path):
    import json
    from terrainforge.bench.real import real_sets
    for name in ("a", "b"):
        (tmp_path / "sets" / name).mkdir(parents=True)
        (tmp_path / "sets" / name / "supports.json").write_text(json.dumps({}))
    (tmp_path / "link").symlink_to(tmp_path / "sets" / "a")
    sets = real_sets([tmp_path / "sets", tmp_path / "sets" / "a", tmp_path / "link", tmp_path / "sets"])
    assert [p.name for p in sets] == ["a", "b"]
