"""Crash safety and resume of `terrainforge annotate`: kills, Ctrl-C, re-runs onto an existing dataset."""

from __future__ import annotations

import json
import os
import signal
import time

import pyarrow.parquet as pq
import pytest

from corpus_helpers import (annotate, fork_annotate, kill, make_corpus, manifest_lines, read_rows,
                            spawn_annotate, wait_for)
from terrainforge.atomic import restore_aside, swap_folder
from terrainforge.runstore import Output


def test_sigkill_midway_then_resume_gives_the_uninterrupted_dataset(tmp_path):
    corpus = make_corpus(tmp_path / "c", 12)
    ref, out = tmp_path / "ref.parquet", tmp_path / "out.parquet"
    assert annotate(corpus, "--out", ref, "--workers", 1, "--part-clips", 2, "-q").exit_code == 0
    staging = Output.parse(str(out)).staging
    pid = fork_annotate([corpus], out, part_clips=2)
    wait_for(lambda: manifest_lines(staging) >= 2, what="two finished batches")
    kill(pid)
    assert not out.exists() and manifest_lines(staging) < 6      # killed midway, nothing in place yet

    again = annotate(corpus, "--out", out, "--workers", 1, "--part-clips", 2, "-q")
    assert again.exit_code == 2 and "--resume" in again.output
    resumed = annotate(corpus, "--out", out, "--workers", 1, "--part-clips", 2, "--json", "--resume")
    assert resumed.exit_code == 0, resumed.output
    summary = json.loads(resumed.stdout)
    assert summary["resumed"] >= 4 and summary["resumed"] + summary["written"] == 12
    a, b = pq.read_table(ref), pq.read_table(out)
    assert a.equals(b) and a.schema.metadata == b.schema.metadata       # same rows, same order
    assert not staging.exists()


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_previous_dataset_survives_a_kill_at_any_moment(tmp_path, kind):
    old_corpus, new_corpus = make_corpus(tmp_path / "old", 3), make_corpus(tmp_path / "new", 6, start=10)
    suffix = ".parquet" if kind == "file" else ""
    out, new_ref = tmp_path / f"data{suffix}", tmp_path / f"newref{suffix}"
    assert annotate(old_corpus, "--out", out, "--workers", 1, "-q").exit_code == 0
    assert annotate(new_corpus, "--out", new_ref, "--workers", 1, "--part-clips", 2, "-q").exit_code == 0
    old, new = read_rows(out), read_rows(new_ref)
    start = time.perf_counter()
    pid = fork_annotate([new_corpus], out, part_clips=2, overwrite=True)
    os.waitpid(pid, 0)
    full = time.perf_counter() - start
    assert read_rows(out).equals(new)
    assert annotate(old_corpus, "--out", out, "--workers", 1, "-q", "--overwrite").exit_code == 0
    seen = set()
    for step in range(7):
        pid = fork_annotate([new_corpus], out, part_clips=2, overwrite=True)
        time.sleep(full * step / 6)
        kill(pid)
        if not out.exists():        # killed between the two renames of a folder swap: the next run
            paths = Output.parse(str(out))          # puts the old folder back (tested below)
            assert restore_aside(paths.out, paths.aside)
        table = read_rows(out)                      # always readable, never partial
        assert table.equals(old) or table.equals(new)
        seen.add("new" if table.equals(new) else "old")
        if table.equals(new):                       # put the old one back for the next kill
            assert annotate(old_corpus, "--out", out, "--workers", 1, "-q", "--overwrite").exit_code == 0
    assert "old" in seen


def test_a_folder_swap_killed_between_its_renames_is_undone(tmp_path):
    corpus = make_corpus(tmp_path / "c", 3)
    out = tmp_path / "data"
    assert annotate(corpus, "--out", out, "--workers", 1, "-q").exit_code == 0
    before = read_rows(out)
    more = make_corpus(tmp_path / "c", 1, start=5)
    paths = Output.parse(str(out))
    # what a kill between the renames of swap_folder leaves: the old folder aside, nothing at out
    paths.staging.mkdir()
    (paths.staging / "run.json").write_text("{}")
    os.rename(out, paths.aside)
    assert not out.exists()
    result = annotate(more, "--out", out, "--workers", 1, "--overwrite")
    assert "restored the previous dataset" in result.output
    assert result.exit_code == 0 and read_rows(out).num_rows == 4 and before.num_rows == 3


def test_sigint_stops_with_a_message_and_a_resumable_state(tmp_path):
    corpus = make_corpus(tmp_path / "c", 16)
    out = tmp_path / "data"
    assert annotate(make_corpus(tmp_path / "old", 2), "--out", out, "--workers", 1, "-q").exit_code == 0
    old = read_rows(out)
    staging = Output.parse(str(out)).staging
    proc = spawn_annotate(corpus, "--out", out, "--workers", 1, "--part-clips", 2, "--overwrite")
    wait_for(lambda: manifest_lines(staging) >= 1 or proc.poll() is not None, what="a finished batch")
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr and "--resume" in stderr and "Traceback" not in stderr + stdout
    assert read_rows(out).equals(old)
    done = manifest_lines(staging)
    assert 1 <= done < 8
    result = annotate(corpus, "--out", out, "--workers", 1, "--part-clips", 2, "--resume", "--json")
    assert result.exit_code == 0 and json.loads(result.stdout)["resumed"] >= 2
    assert read_rows(out).num_rows == 16


def test_sigterm_stops_like_ctrl_c(tmp_path):
    corpus = make_corpus(tmp_path / "c", 20)
    out = tmp_path / "d.parquet"
    staging = Output.parse(str(out)).staging
    pid = fork_annotate([corpus], out, part_clips=2)
    wait_for(lambda: manifest_lines(staging) >= 1, what="a finished batch")
    os.kill(pid, signal.SIGTERM)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 130
    assert not out.exists() and manifest_lines(staging) >= 1


def test_rerun_needs_resume_or_overwrite_and_changed_parameters_are_refused(tmp_path):
    corpus = make_corpus(tmp_path / "c", 4)
    out = tmp_path / "d"
    assert annotate(corpus, "--out", out, "--workers", 1, "--part-clips", 2, "-q").exit_code == 0
    parts = sorted(p.name for p in out.iterdir())
    refused = annotate(corpus, "--out", out, "--workers", 1)
    assert refused.exit_code == 2 and "--overwrite" in refused.output and "Traceback" not in refused.output
    assert annotate(corpus, "--out", out, "--workers", 1, "--part-clips", 2, "-q", "--overwrite").exit_code == 0
    assert sorted(p.name for p in out.iterdir()) == parts          # no appended duplicates
    assert all(p.startswith("part-") and p.endswith(".parquet") for p in parts)
    config = tmp_path / "p.toml"
    config.write_text("[expand]\nmax_growth = 0.05\n")
    changed = annotate(corpus, "--out", out, "--workers", 1, "--resume", "--config", config)
    assert changed.exit_code == 2 and "other parameters" in changed.output
    assert len(changed.output.strip().splitlines()) == 1

    (out / parts[0]).unlink()           # a lost part: --resume annotates its clips again, nothing else
    result = annotate(corpus, "--out", out, "--workers", 1, "--part-clips", 2, "--resume", "--json")
    assert result.exit_code == 0
    summary = json.loads(result.stdout)
    assert summary["written"] == 2 and summary["resumed"] == 2
    rows = read_rows(out)
    assert rows.num_rows == 4 and len(set(rows.column("clip_id").to_pylist())) == 4
    assert sorted(p.name for p in out.iterdir()) == parts


def test_only_bad_inputs_or_an_empty_folder_never_replace_a_dataset(tmp_path):
    out = tmp_path / "d.parquet"
    assert annotate(make_corpus(tmp_path / "c", 2), "--out", out, "--workers", 1, "-q").exit_code == 0
    old = read_rows(out)
    cases = (("bad", "broken.csv", "1,2,3\n", 1, "left as it was"), ("empty", "README", "docs", 2, "no motion files"))
    for folder, name, text, code, message in cases:
        (tmp_path / folder).mkdir()
        (tmp_path / folder / name).write_text(text)
        result = annotate(tmp_path / folder, "--out", out, "--overwrite")
        assert result.exit_code == code and message in result.output
        assert read_rows(out).equals(old)


def test_swap_folder_keeps_the_old_folder_until_the_new_is_in_place(tmp_path):
    new, out, aside = tmp_path / "new", tmp_path / "out", tmp_path / "aside"
    new.mkdir()
    (new / "a").write_text("new")
    out.mkdir()
    (out / "a").write_text("old")
    swap_folder(new, out, aside)
    assert (out / "a").read_text() == "new" and not aside.exists() and not new.exists()
