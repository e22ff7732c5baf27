"""wbc eval: the held-out split, the constructed Implausible clips, clips rolled out to their end,
fallen starts, and an end-to-end `wbc eval` of a tiny checkpoint on the example dataset."""

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from terrainforge.dataset import ClipRecord
from wbc.splits import implausible_records, is_held_out, split_records

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "motions"


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _record(clip_id, frames=60, primitives=()):
    qpos = np.zeros((frames, 36))
    qpos[:, 2], qpos[:, 3] = 0.76, 1.0
    return ClipRecord(clip_id=clip_id, source=f"{clip_id}.npz", qpos=qpos, floor_z=0.0, category="none",
                      primitives=primitives)


def test_the_holdout_split_is_seeded_order_independent_and_stable():
    ids = [f"clip{i:04d}" for i in range(2000)]
    held = {i for i in ids if is_held_out(i)}
    assert 0.17 < len(held) / len(ids) < 0.23                       # ~ the 0.2 default
    recs = [_record(i, frames=2) for i in ids[:200]]
    train, test = split_records(recs)
    again = split_records(list(reversed(recs)))
    assert {r.clip_id for r in test} == {r.clip_id for r in again[1]}
    assert not {r.clip_id for r in train} & {r.clip_id for r in test}
    # adding clips never moves an existing one; another seed gives another split
    assert {i for i in ids[:200] if is_held_out(i)} == {r.clip_id for r in test}
    assert held != {i for i in ids if is_held_out(i, seed=1)}


def test_train_holdout_excludes_the_eval_clips(tmp_path):
    from terrainforge.dataset import write_dataset
    from wbc.train import make_env
    ids = [f"clip{i:03d}" for i in range(12)]
    write_dataset([_record(i, frames=10) for i in ids], tmp_path / "d.parquet", parameters={}, robot_hash="")
    env = make_env(tmp_path / "d.parquet", 1, 0, 1, holdout=True)
    trained = {c.clip_id for c in env.library.clips}
    env.close()
    assert trained == {i for i in ids if not is_held_out(i)} and len(trained) < len(ids)


def test_implausible_clips_are_constructed_reproducibly():
    import mujoco

    from terrainforge.dataset import Primitive  # noqa: F401  (a real primitive type)
    from wbc.data import MotionLibrary
    from wbc.robot_sim import TRACKED_BODIES, build_scene
    layout = build_scene(None, 0)
    lo, hi = layout.joint_lower, layout.joint_upper
    base = _record("walk", frames=100)
    recs = implausible_records([base], lo, hi)
    assert [r.clip_id for r in recs] == ["walk#selfpen", "walk#morph"]        # flat: no support to remove
    assert all(np.array_equal(a.qpos, b.qpos) for a, b in zip(recs, implausible_records([base], lo, hi)))
    lib = MotionLibrary.from_records(recs)
    knee_l, knee_r = TRACKED_BODIES.index("left_knee_link"), TRACKED_BODIES.index("right_knee_link")
    pelvis = TRACKED_BODIES.index("pelvis")
    first, last = lib.clip_start[0], lib.clip_start[0] + 99
    y = lambda f, b: lib.body_pos[f, b, 1] - lib.body_pos[f, pelvis, 1]  # noqa: E731
    assert y(first, knee_l) > y(first, knee_r)            # legs apart at the start
    assert y(last, knee_l) < y(last, knee_r)              # crossed through each other at the end
    morph = recs[1].qpos[-1, 7:]
    assert (morph < lo - 0.5).sum() == 6                  # knees, elbows, hip pitch past their range
    assert np.array_equal(recs[1].qpos[:50], base.qpos[:50])   # the first half is untouched
    del mujoco


def test_a_terrain_clip_loses_its_supports():
    from terrainforge.dataset import Primitive
    box = Primitive(kind="box", center=(1.0, 0.0, 0.1), half_size=(0.2, 0.2, 0.1), quat=(1.0, 0.0, 0.0, 0.0))
    recs = implausible_records([_record("climb", primitives=(box,))], -np.ones(29), np.ones(29))
    nosupport = [r for r in recs if r.clip_id == "climb#nosupport"]
    assert len(nosupport) == 1 and nosupport[0].primitives == ()
    assert [len(r.primitives) for r in recs if r.clip_id != "climb#nosupport"] == [1, 1]


def test_every_clip_runs_to_its_end_and_fall_starts_are_fallen():
    from wbc.config import PRESETS
    from wbc.deploy import DeployedPolicy
    from wbc.evaluate import rollout_clips
    from wbc.model import BehaviorWorldModel
    torch.manual_seed(0)
    policy = DeployedPolicy.from_model(BehaviorWorldModel(PRESETS["tiny"]))
    recs = [_record("a", frames=40), _record("b", frames=25), _record("c", frames=31)]
    standing = rollout_clips(policy, recs, num_envs=2)
    assert [c["clip"] for c in standing] == ["a", "b", "c"]
    assert [c["steps"] for c in standing] == [39, 24, 30]            # every frame after the first
    assert all(c["filtered_steps"] == c["steps"] - 1 for c in standing)   # first step unfiltered
    fallen = rollout_clips(policy, recs[:1], fallen=True, num_envs=1)
    assert fallen[0]["fallen_start"] and not fallen[0]["success"]    # an untrained policy stays down
    assert fallen[0]["steps"] == 39


def test_wbc_eval_end_to_end_on_the_example_dataset(tmp_path, tiny_checkpoint):
    from cli import terrainforge_app, wbc_app
    data = tmp_path / "data.parquet"
    annotated = CliRunner().invoke(terrainforge_app, ["annotate", str(EXAMPLES), "--out", str(data), "--quiet"])
    assert annotated.exit_code == 0, annotated.output
    run = tiny_checkpoint(tmp_path / "run")
    out = tmp_path / "eval"
    result = CliRunner().invoke(wbc_app, ["eval", "--checkpoint", str(run), "--data", str(data),
                                          "--split", "standard,terrain", "--clips", "all", "--out", str(out),
                                          "--envs", "3", "--threads", "1"])
    assert result.exit_code == 0, result.output
    assert "MPKPE" in result.output and "terrain" in result.output
    rows = json.loads((out / "results.json").read_text())
    terrain = next(r for r in rows if r["benchmark"] == "terrain")
    assert terrain["clips"] == 3 and terrain["policy"] == "run" and np.isfinite(terrain["mpkpe_mm"])
    assert 0 <= terrain["retracted_pct"] <= 100
    assert next(r for r in rows if r["benchmark"] == "standard")["clips"] == 0   # examples: all terrain
    with (out / "results.csv").open() as f:
        assert [r["benchmark"] for r in csv.DictReader(f)] == ["standard", "terrain"]
    clips = json.loads((out / "results_clips.json").read_text())["run"]["terrain"]
    from wbc.splits import read_records
    frames = {r.clip_id: r.num_frames for r in read_records(data)}
    assert {c["clip"]: c["steps"] + 1 for c in clips} == frames      # every clip to its last frame
    bad = CliRunner().invoke(wbc_app, ["eval", "--checkpoint", str(run), "--data", str(data), "--split", "flat"])
    assert bad.exit_code == 1 and "--split" in bad.output and "Traceback" not in bad.output


def test_eval_without_held_out_clips_says_what_to_do(tmp_path, tiny_checkpoint):
    from terrainforge.dataset import write_dataset

    from cli import wbc_app
    ids = [i for i in (f"c{k}" for k in range(40)) if not is_held_out(i)][:2]
    write_dataset([_record(i, frames=10) for i in ids], tmp_path / "d.parquet", parameters={}, robot_hash="")
    result = CliRunner().invoke(wbc_app, ["eval", "--checkpoint", str(tiny_checkpoint(tmp_path / "run")),
                                          "--data", str(tmp_path / "d.parquet"), "--out", str(tmp_path / "e")])
    assert result.exit_code == 1 and "--clips all" in result.output and "Traceback" not in result.output


def test_sweep_radii_are_checked_and_the_plot_is_written(tmp_path):
    from wbc.evaluate import EvalError, parse_radii, sweep_plot
    assert parse_radii("1,2,3,4,6") == [1.0, 2.0, 3.0, 4.0, 6.0]
    for bad in ("1,x", "0,3", "-1"):
        with pytest.raises(EvalError, match="--sweep-r-safe"):
            parse_radii(bad)
    rows = [{"policy": "p", "benchmark": b, "r_safe": r, "clips": 2, "mpkpe_mm": 80.0 + r, "sr_pct": 50.0,
             "retracted_pct": 100.0 / r} for r in (1.0, 3.0) for b in ("standard", "implausible")]
    rows.append({"policy": "p", "benchmark": "standard", "r_safe": 6.0, "clips": 0, "mpkpe_mm": float("nan"),
                 "sr_pct": float("nan"), "retracted_pct": float("nan")})
    path = sweep_plot(rows, tmp_path / "sweep.png")
    assert path.stat().st_size > 1000
