"""The whole pipeline and the `terrainforge` commands, on constructed clips, examples and real data."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import mujoco
import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cli import terrainforge_app
from constructed import hop_onto
from terrainforge.dataset import read_dataset, read_metadata, records_from_table
from terrainforge.geometry import box_corners, quat_to_matrix
from terrainforge.loaders import load_motion, write_qpos_npz, write_unitree_csv
from terrainforge.pipeline import annotate_motion

REPO = Path(__file__).resolve().parent.parent
EXAMPLES = REPO / "examples" / "motions"
runner = CliRunner()


def max_penetration(scene_xml: Path, qpos: np.ndarray, stride: int = 1) -> float:
    """Deepest robot-terrain overlap over the clip, from MuJoCo's own distance queries."""
    model = mujoco.MjModel.from_xml_path(str(scene_xml))
    data = mujoco.MjData(model)
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "" for g in range(model.ngeom)]
    terrain = [g for g, n in enumerate(names) if n.startswith("terrain_")]
    robot = [g for g in range(model.ngeom) if model.geom_contype[g] and model.geom_bodyid[g] != 0]
    deepest = 0.0
    for t in range(0, len(qpos), stride):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        for b in terrain:
            for g in robot:
                d = mujoco.mj_geomDistance(model, data, g, b, 0.05, None)
                deepest = min(deepest, d)
    return -deepest


def test_hop_onto_a_box_end_to_end(g1_model, tmp_path):
    motion = hop_onto(0.3)
    annotation = annotate_motion(motion, g1_model)
    raised = [p for p in annotation.primitives if "left_foot" in p.links or "right_foot" in p.links]
    assert len(raised) == 1
    box = raised[0]
    assert box.center[2] + box.half_size[2] == pytest.approx(0.3, abs=0.02)
    assert box.category == "box" and annotation.category == "box"
    assert annotation.floor_z == pytest.approx(0.0, abs=0.01)


def annotate_cli(args):
    result = runner.invoke(terrainforge_app, ["annotate", *args, "--quiet"], catch_exceptions=False)
    return result


def test_bad_inputs_are_reported_and_good_files_still_written(tmp_path, g1_model):
    corpus = tmp_path / "corpus"
    corpus.mkdir()
    good = hop_onto(0.3).qpos
    write_qpos_npz(corpus / "good.npz", good, 50.0)
    write_unitree_csv(corpus / "good_csv.csv", good[::5], fps=10.0)
    text = (corpus / "good_csv.csv").read_text().splitlines()
    (corpus / "truncated.csv").write_text("\n".join(text[:20]) + "\n" + text[20][: len(text[20]) // 2] + "\n")
    nan_rows = good.copy()
    nan_rows[7, 12] = np.nan
    write_unitree_csv(corpus / "nan_rows.csv", nan_rows[:60])
    write_unitree_csv(corpus / "cols35.csv", good[:60])
    (corpus / "cols35.csv").write_text("\n".join(",".join(l.split(",")[:35]) for l in
                                                 (corpus / "cols35.csv").read_text().splitlines()) + "\n")
    degrees = good[:60].copy()
    degrees[:, 7:] = np.degrees(np.tile(np.linspace(-1.0, 1.2, 29), (60, 1)))
    write_unitree_csv(corpus / "degrees.csv", degrees)
    (corpus / "empty.csv").write_text("")
    (corpus / "motion.bvh").write_text("HIERARCHY\n")

    class Payload:
        def __reduce__(self):
            return (Path.touch, (tmp_path / "PWNED",))
    (corpus / "unsafe.pkl").write_bytes(pickle.dumps({"fps": 30, "root_pos": Payload()}))

    out = tmp_path / "data.parquet"
    result = annotate_cli([str(corpus), "--out", str(out), "--json"])
    assert result.exit_code == 1, result.output
    summary = json.loads(result.stdout)
    failed = {f["source"]: f["reason"] for f in summary["failures"]}
    assert set(failed) == {"truncated.csv", "nan_rows.csv", "cols35.csv", "degrees.csv", "empty.csv",
                           "motion.bvh", "unsafe.pkl"}
    for source, reason in failed.items():
        assert source in reason and "\n" not in reason and "Traceback" not in reason
    assert "35" in failed["cols35.csv"] and "degree" in failed["degrees.csv"].lower()
    assert "unsafe" in failed["unsafe.pkl"].lower() and not (tmp_path / "PWNED").exists()
    manifest = [json.loads(l) for l in (tmp_path / "data.failures.jsonl").read_text().splitlines()]
    assert {m["source"] for m in manifest} == set(failed)
    written = records_from_table(read_dataset(out))
    assert sorted(r.source for r in written) == ["good.npz", "good_csv.csv"]
    assert summary["written"] == 2


def test_same_input_twice_gives_identical_datasets(tmp_path):
    corpus = tmp_path / "c"
    corpus.mkdir()
    write_qpos_npz(corpus / "hop.npz", hop_onto(0.25).qpos, 50.0)
    for name in ("a.parquet", "b.parquet"):
        assert annotate_cli([str(corpus), "--out", str(tmp_path / name)]).exit_code == 0
    a, b = pq.read_table(tmp_path / "a.parquet"), pq.read_table(tmp_path / "b.parquet")
    assert a.equals(b) and a.schema.metadata == b.schema.metadata


def test_config_overrides_parameters_and_they_are_stored(tmp_path):
    corpus = tmp_path / "c"
    corpus.mkdir()
    write_qpos_npz(corpus / "hop.npz", hop_onto(0.25).qpos, 50.0)
    config = tmp_path / "params.toml"
    config.write_text("[expand]\nmax_growth = 0.05\n")
    out = tmp_path / "d"
    assert annotate_cli([str(corpus), "--out", str(out), "--config", str(config)]).exit_code == 0
    assert read_metadata(out)["parameters"]["expand"]["max_growth"] == 0.05
    assert list(out.glob("part-*.parquet"))
    config.write_text("[expand]\nmax_grwth = 0.05\n")
    result = annotate_cli([str(corpus), "--out", str(tmp_path / "e.parquet"), "--config", str(config)])
    assert result.exit_code == 2 and "max_grwth" in result.output


def test_export_scene_and_mesh_and_no_primitive_intersects_the_robot(tmp_path):
    corpus = tmp_path / "c"
    corpus.mkdir()
    qpos = hop_onto(0.3).qpos
    write_qpos_npz(corpus / "hop.npz", qpos, 50.0)
    out = tmp_path / "data.parquet"
    assert annotate_cli([str(corpus), "--out", str(out)]).exit_code == 0
    record = records_from_table(read_dataset(out))[0]
    scene = tmp_path / "scene.xml"
    result = runner.invoke(terrainforge_app, ["export", str(out), "--clip", record.clip_id, "--out", str(scene)])
    assert result.exit_code == 0, result.output
    mesh = tmp_path / "terrain.obj"
    assert runner.invoke(terrainforge_app, ["export", str(out), "--clip", "hop", "--out", str(mesh)]).exit_code == 0
    import trimesh
    loaded = trimesh.load(mesh, force="mesh")
    corners = np.vstack([box_corners(p.center, p.half_size, quat_to_matrix(p.quat)) for p in record.primitives])
    assert np.allclose(loaded.bounds, [corners.min(axis=0), corners.max(axis=0)], atol=1e-3)
    assert max_penetration(scene, record.qpos, stride=2) < 0.01
    picture = tmp_path / "view.png"
    assert runner.invoke(terrainforge_app, ["export", str(out), "--clip", "hop", "--out", str(picture)]).exit_code == 0
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    bad = runner.invoke(terrainforge_app, ["export", str(out), "--clip", "hop", "--out", str(tmp_path / "x.doc")])
    assert bad.exit_code == 2 and ".png" in bad.output


def test_inspect_lists_clips(tmp_path):
    corpus = tmp_path / "c"
    corpus.mkdir()
    write_qpos_npz(corpus / "hop.npz", hop_onto(0.3).qpos, 50.0)
    out = tmp_path / "data.parquet"
    annotate_cli([str(corpus), "--out", str(out)])
    result = runner.invoke(terrainforge_app, ["inspect", str(out), "--json"])
    clips = json.loads(result.stdout)["clips"]
    assert clips[0]["category"] == "box" and clips[0]["frames"] == len(hop_onto(0.3).qpos)


# ------------------------------------------------------------------------------ real data ----

REAL = [("lafan1_g1/walk1_subject1.csv", 30), ("lafan1_g1/dance1_subject1.csv", 30),
        ("lafan1_g1/fallAndGetUp1_subject1.csv", 30), ("g1_moves/B_HandsUp.csv", 60),
        ("g1_moves/M_ShortMove14.csv", 60), ("g1_moves/M_ShortMove15.csv", 60),
        ("g1_moves/M_ShortMove16.csv", 60), ("holosoma/sub3_largebox_003_mj.npz", None)]
BODY_LINKS = ("foot", "shin", "thigh", "hip", "pelvis", "torso")


@pytest.mark.realdata
@pytest.mark.parametrize("name,fps", REAL, ids=[r[0] for r in REAL])
def test_real_flat_clips_find_the_floor_and_no_raised_body_support(real_motions_dir, g1_model, name, fps):
    motion = load_motion(real_motions_dir / name, fps=fps)
    annotation = annotate_motion(motion, g1_model)
    # the floor: the soles' median height while they are lowest (FIELD-NOTES: 0 to 1.5 cm here)
    data = mujoco.MjData(g1_model)
    soles = []
    site = [mujoco.mj_name2id(g1_model, mujoco.mjtObj.mjOBJ_SITE, s) for s in ("left_foot", "right_foot")]
    for t in range(0, motion.num_frames, 5):
        data.qpos[:] = motion.qpos[t]
        mujoco.mj_kinematics(g1_model, data)
        soles.append(data.site_xpos[site, 2].min())
    lowest = np.sort(soles)[: max(1, len(soles) // 4)]
    assert annotation.floor_z == pytest.approx(float(np.median(lowest)), abs=0.02)
    for p in annotation.primitives:
        body = [l for l in p.links if any(l.endswith(k) for k in BODY_LINKS)]
        assert not body, f"raised primitive under {body} at {p.center}"
