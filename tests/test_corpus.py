"""Inputs and outputs of corpus runs: ids, refused outputs, skipped files, readers, limits, messages."""

from __future__ import annotations

import json
import os
import zipfile

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cli import terrainforge_app, wbc_app
from constructed import STAND_HEIGHT, rigid_motion
from corpus_helpers import annotate, make_corpus, read_rows
from terrainforge.loaders import load_motion, write_qpos_npz, write_unitree_csv
from terrainforge.motion import MotionError
from terrainforge.runstore import Output


def sources(out) -> list[str]:
    return sorted(read_rows(out).column("source").to_pylist())


def test_same_file_name_in_two_folders_gives_two_clips_and_a_file_reached_twice_one(tmp_path):
    make_corpus(tmp_path / "x", 1)
    make_corpus(tmp_path / "y", 1, start=3)
    os.rename(tmp_path / "y" / "clip003.npz", tmp_path / "y" / "clip000.npz")
    out = tmp_path / "a.parquet"
    result = annotate(tmp_path / "x" / "clip000.npz", tmp_path / "y" / "clip000.npz", "--out", out,
                      "--workers", 1, "--json")
    assert result.exit_code == 0, result.output
    rows = read_rows(out)
    assert rows.num_rows == 2 and len(set(rows.column("clip_id").to_pylist())) == 2

    out2 = tmp_path / "b.parquet"
    result = annotate(tmp_path / "x", tmp_path / "x" / "clip000.npz", "--out", out2, "--workers", 1, "-q")
    assert result.exit_code == 0 and sources(out2) == ["x/clip000.npz"]

    (tmp_path / "z").mkdir()                       # identical content under the same name: one clip
    (tmp_path / "z" / "clip000.npz").write_bytes((tmp_path / "x" / "clip000.npz").read_bytes())
    result = annotate(tmp_path / "x" / "clip000.npz", tmp_path / "z" / "clip000.npz", "--out",
                      tmp_path / "c.parquet", "--workers", 1, "--json")
    assert result.exit_code == 0 and json.loads(result.stdout)["duplicates"] == 1


def test_clip_ids_are_stable_and_independent_of_other_inputs(tmp_path):
    corpus = make_corpus(tmp_path / "c", 2)
    annotate(corpus, "--out", tmp_path / "a.parquet", "--workers", 1, "-q")
    make_corpus(corpus, 1, start=7)
    annotate(corpus, "--out", tmp_path / "b.parquet", "--workers", 1, "-q")
    a = set(read_rows(tmp_path / "a.parquet").column("clip_id").to_pylist())
    b = set(read_rows(tmp_path / "b.parquet").column("clip_id").to_pylist())
    assert a < b and len(b) == 3


def test_an_out_that_resolves_to_an_input_is_refused_before_any_work(tmp_path):
    corpus = make_corpus(tmp_path / "c", 1)
    clip = corpus / "clip000.npz"
    before = clip.read_bytes()
    (tmp_path / "link.parquet").symlink_to(clip)
    result = annotate(clip, "--out", tmp_path / "link.parquet", "--workers", 1)
    assert result.exit_code == 2 and "would overwrite the input" in result.output
    disguised = tmp_path / "motion.parquet"
    disguised.write_bytes(before)
    result = annotate(disguised, "--format", "qpos_npz", "--out", disguised, "--workers", 1)
    assert result.exit_code == 2 and "would overwrite the input" in result.output
    for out in (corpus, tmp_path):                 # the corpus folder itself, or a folder holding it
        result = annotate(corpus, "--out", out, "--workers", 1)
        assert result.exit_code == 2 and "would overwrite the input" in result.output
    assert clip.read_bytes() == before and disguised.read_bytes() == before
    assert not any(p.name.endswith(".partial") for p in tmp_path.rglob("*"))


def test_output_problems_are_one_line_and_exit_2_before_any_clip(tmp_path):
    corpus = make_corpus(tmp_path / "c", 1)
    (tmp_path / "dir.parquet").mkdir()
    (tmp_path / "afile").write_text("x")
    cases = {tmp_path / "dir.parquet": "is a directory", tmp_path / "afile": "not a folder",
             tmp_path / "afile" / "d.parquet": "cannot write", "/proc/terrainforge-test.parquet": "cannot write",
             tmp_path / "d.txt": "give a .parquet file"}
    for out, message in cases.items():
        result = annotate(corpus, "--out", out, "--workers", 1)
        assert result.exit_code == 2 and message in result.output, (out, result.output)
        assert len(result.output.strip().splitlines()) == 1 and "annotate" not in result.output
    assert not any(p.name.endswith(".partial") for p in tmp_path.iterdir())


def test_non_motion_files_in_a_folder_are_skipped_and_counted(tmp_path):
    corpus = make_corpus(tmp_path / "c", 1)
    for name in ("README", "LICENSE", "terrain.obj", "notes.json", "view.png"):
        (corpus / name).write_text("not a motion")
    (corpus / "clip000.npz.json").write_text('{"fps": 50}')      # a sidecar is part of its clip
    result = annotate(corpus, "--out", tmp_path / "d.parquet", "--workers", 1, "--json")
    assert result.exit_code == 0, result.output
    summary = json.loads(result.stdout)
    assert summary["written"] == 1 and summary["skipped"] == 5 and summary["failed"] == 0
    result = annotate(corpus / "README", "--out", tmp_path / "e.parquet", "--workers", 1, "--json")
    assert result.exit_code == 1 and "unknown motion format" in json.loads(result.stdout)["failures"][0]["reason"]


def test_a_folder_dataset_reads_as_one_table_everywhere(tmp_path):
    corpus = make_corpus(tmp_path / "c", 3)
    (corpus / "broken.csv").write_text("1,2\n")
    out = tmp_path / "data"
    assert annotate(corpus, "--out", out, "--workers", 1, "--part-clips", 2, "-q").exit_code == 1
    assert sorted(p.suffix for p in out.iterdir()) == [".parquet", ".parquet"]
    failures = Output.parse(str(out)).failures
    assert failures.parent == tmp_path and "broken.csv" in failures.read_text()

    import duckdb
    import pandas
    import polars
    import pyarrow.dataset as pads
    assert pads.dataset(str(out)).to_table().num_rows == 3
    assert len(pandas.read_parquet(out)) == 3
    assert polars.read_parquet(out).height == 3
    assert duckdb.sql(f"select count(*) from read_parquet('{out}/*.parquet')").fetchall()[0][0] == 3
    runner = CliRunner()
    shown = runner.invoke(terrainforge_app, ["inspect", str(out), "--json"])
    assert shown.exit_code == 0 and len(json.loads(shown.stdout)["clips"]) == 3
    clip_id = json.loads(shown.stdout)["clips"][0]["clip_id"]
    exported = runner.invoke(terrainforge_app, ["export", str(out), "--clip", clip_id, "--out",
                                                str(tmp_path / "scene.xml")])
    assert exported.exit_code == 0, exported.output
    trained = runner.invoke(wbc_app, ["train", "--data", str(out), "--out", str(tmp_path / "run"), "--preset",
                                      "tiny", "--envs", "2", "--iterations", "1", "--threads", "1", "--quiet"])
    assert trained.exit_code == 0, trained.output


def test_npz_members_are_read_lazily_and_capped(tmp_path, monkeypatch):
    from terrainforge import npzread
    xyz = np.zeros((40, 3))
    xyz[:, 2] = STAND_HEIGHT
    qpos = rigid_motion(xyz).qpos
    path = tmp_path / "m.npz"
    with open(path, "wb") as fh:
        np.savez_compressed(fh, qpos=qpos, fps=np.float64(50), unused=np.zeros(4_000_000))
    monkeypatch.setattr(npzread, "MAX_MEMBER_BYTES", 1_000_000)   # the unused member is 32 MB
    assert load_motion(path).num_frames == 40                      # never decompressed
    monkeypatch.setattr(npzread, "MAX_MEMBER_BYTES", 1_000)        # qpos is 11.5 kB
    with pytest.raises(MotionError, match="'qpos' is 0.00 GiB uncompressed"):
        load_motion(path)
    assert zipfile.ZipFile(path).getinfo("unused.npy").file_size == 32_000_128


def test_teleports_and_absurd_frame_rates_are_refused_naming_frame_and_value(tmp_path):
    xyz = np.zeros((60, 3))
    xyz[:, 2] = STAND_HEIGHT
    xyz[30:, 0] = 10.0
    write_qpos_npz(tmp_path / "jump.npz", rigid_motion(xyz).qpos, 50.0)
    with pytest.raises(MotionError, match="between frames 29 and 30"):
        load_motion(tmp_path / "jump.npz")
    corpus = make_corpus(tmp_path / "c", 1)
    for fps in ("0.01", "1e9"):
        result = annotate(corpus, "--out", tmp_path / "d.parquet", "--fps", fps)
        assert result.exit_code == 2 and f"--fps {float(fps):g}" in result.output
    write_unitree_csv(corpus / "slow.csv", rigid_motion(xyz[:10] * 0).qpos, fps=0.5)
    result = annotate(corpus, "--out", tmp_path / "d.parquet", "--workers", 1, "--json")
    reasons = [f["reason"] for f in json.loads(result.stdout)["failures"]]
    assert result.exit_code == 1 and any("frame rate 0.5 Hz" in r for r in reasons)


def test_messages_escape_markup_and_no_input_prints_a_traceback(tmp_path):
    corpus = make_corpus(tmp_path / "c", 1)
    (corpus / "binary.csv").write_bytes(bytes(range(256)) * 4)
    (corpus / "utf16.csv").write_bytes("1,2,3\n".encode("utf-16"))
    (corpus / "[bold]weird.csv").write_text("1,2\n")
    configs = {"stage.toml": "[contacts]\nx = 1\n".encode(), "latin.toml": "# \xe9\n".encode("latin-1")}
    for name, data in configs.items():
        (tmp_path / name).write_bytes(data)
    runner = CliRunner()
    outputs = []
    for config, expected in (("stage.toml", "[contacts]"), ("latin.toml", "not UTF-8"), (".", "directory")):
        result = runner.invoke(terrainforge_app, ["annotate", str(corpus), "--out", str(tmp_path / "x.parquet"),
                                                  "--config", str(tmp_path / config)])
        assert result.exit_code == 2 and expected in result.output, result.output
        outputs.append(result.output)
    result = runner.invoke(terrainforge_app, ["annotate", str(corpus), "--out", str(tmp_path / "d.parquet"),
                                              "--workers", "1"])
    assert result.exit_code == 1
    assert "[bold]weird.csv" in result.output
    reasons = {f["source"]: f["reason"] for f in map(json.loads, (tmp_path / "d.failures.jsonl").read_text().splitlines())}
    assert all(r.isprintable() for r in reasons.values()) and len(reasons) == 3
    outputs.append(result.output)

    good = pq.read_table(tmp_path / "d.parquet")
    pq.write_table(good, tmp_path / "whole.parquet")
    data = (tmp_path / "whole.parquet").read_bytes()
    (tmp_path / "nofooter.parquet").write_bytes(data[: len(data) // 2])
    middle = bytearray(data)
    middle[200:1200] = b"\xff" * 1000
    (tmp_path / "middle.parquet").write_bytes(bytes(middle))
    (tmp_path / "notes.parquet").write_text("hello")
    for name in ("nofooter.parquet", "middle.parquet", "notes.parquet", "missing.parquet"):
        for args in (["inspect", str(tmp_path / name)],
                     ["export", str(tmp_path / name), "--clip", "x", "--out", str(tmp_path / "s.xml")]):
            result = runner.invoke(terrainforge_app, args)
            assert result.exit_code == 2, (name, args, result.output)
            outputs.append(result.output)
    for text in outputs:
        assert "Traceback" not in text and "\x00" not in text


def test_one_and_two_workers_give_identical_datasets(tmp_path):
    corpus = make_corpus(tmp_path / "c", 3)
    for workers in (1, 2):
        result = annotate(corpus, "--out", tmp_path / f"w{workers}", "--workers", workers, "--part-clips", 2, "-q")
        assert result.exit_code == 0, result.output
    one, two = sorted((tmp_path / "w1").iterdir()), sorted((tmp_path / "w2").iterdir())
    assert [p.name for p in one] == [p.name for p in two]
    for a, b in zip(one, two):
        assert pq.read_table(a).equals(pq.read_table(b))


def test_ray_and_local_give_identical_datasets(tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install -e \".[ray]\")")
    corpus = make_corpus(tmp_path / "c", 3)
    (corpus / "broken.csv").write_text("1,2\n")
    local = annotate(corpus, "--out", tmp_path / "local.parquet", "--workers", 1, "--json")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        remote = annotate(corpus, "--out", tmp_path / "ray.parquet", "--backend", "ray", "--json")
    finally:
        ray.shutdown()
    assert local.exit_code == remote.exit_code == 1, remote.output
    assert json.loads(local.stdout)["failures"] == json.loads(remote.stdout)["failures"]
    a, b = pq.read_table(tmp_path / "local.parquet"), pq.read_table(tmp_path / "ray.parquet")
    assert a.equals(b) and a.num_rows == 3


def test_a_missing_ray_or_unknown_backend_is_one_line(tmp_path, monkeypatch):
    import builtins
    corpus = make_corpus(tmp_path / "c", 1)
    real_import = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)
    monkeypatch.setattr(builtins, "__import__", no_ray)
    result = annotate(corpus, "--out", tmp_path / "d.parquet", "--backend", "ray")
    assert result.exit_code == 2 and 'pip install -e ".[ray]"' in result.output
    result = annotate(corpus, "--out", tmp_path / "d.parquet", "--backend", "slurm")
    assert result.exit_code == 2 and "--backend slurm" in result.output
    assert not Output.parse(str(tmp_path / "d.parquet")).staging.exists()
