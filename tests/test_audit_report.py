"""Audit report: Wilson intervals against known values, per-category counts and modes, Markdown/CSV."""

from __future__ import annotations

import csv
import io
import math

import pytest

from terrainforge.audit import run
from terrainforge.audit.report import PAPER_TABLE, build_report, to_csv, to_markdown, wilson_interval
from terrainforge.audit.sampling import SampleParams, draw_sample, save_sample
from terrainforge.audit.verdicts import VerdictStore
from test_audit_sampling import corpus


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(184, 200)  # the report's 92% of 200 (FIELD-NOTES: 87.4-95.0%)
    assert (round(100 * lo, 1), round(100 * hi, 1)) == (87.4, 95.0)
    lo, hi = wilson_interval(46, 50)    # 92% of one stratum of 50: about +-8 points
    assert (round(100 * lo, 1), round(100 * hi, 1)) == (81.2, 96.8)
    assert wilson_interval(10, 10) == pytest.approx((10 / (10 + 1.959964 ** 2), 1.0))  # n / (n + z²) when all correct
    assert wilson_interval(0, 10)[0] == pytest.approx(0.0)
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


def test_report_counts_modes_and_files(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "160")
    sample = draw_sample(corpus({"stairs": 5, "chair": 5, "box": 5, "other": 1}),
                         SampleParams(size=12, seed=1), "d.parquet", "a" * 64)
    save_sample(tmp_path, sample)
    store = VerdictStore(tmp_path, [c.clip_id for c in sample.clips])
    stairs = [c for c in sample.clips if c.category == "stairs"]
    chair = [c for c in sample.clips if c.category == "chair"]
    # stairs: 3 judged, 1 correct, 2 missing support; chair: 2 judged, both correct; box: none judged
    for clip, verdict in zip(stairs, [(True, None), (False, "missing_support"), (False, "missing_support")]):
        store.save(clip.index, {"clip_id": clip.clip_id, "correct": verdict[0], "failure_mode": verdict[1]})
    for clip in chair[:2]:
        store.save(clip.index, {"clip_id": clip.clip_id, "correct": True, "failure_mode": None, "note": "ok"})
    rows = build_report(sample, store.load())
    by = {r.category: r for r in rows}
    assert [r.category for r in rows] == ["Stairs / steps", "Chair / seat", "Box / platform", "Other", "Overall"]
    assert (by["Stairs / steps"].sampled, by["Stairs / steps"].judged, by["Stairs / steps"].correct) == (3, 3, 1)
    assert by["Stairs / steps"].dominant_failure == "Missing support" and by["Stairs / steps"].failure_count == 2
    assert (by["Box / platform"].sampled, by["Box / platform"].judged) == (3, 0)
    assert by["Other"].sampled == 1
    assert (by["Overall"].sampled, by["Overall"].judged, by["Overall"].correct) == (10, 5, 3)
    assert by["Overall"].percent == pytest.approx(60.0)
    assert (by["Overall"].ci_low, by["Overall"].ci_high) == pytest.approx(wilson_interval(3, 5))

    table = list(csv.DictReader(io.StringIO(to_csv(rows))))
    assert table[0]["category"] == "Stairs / steps" and table[0]["percent_correct"] == "33.33"
    assert table[2]["percent_correct"] == "" and table[-1]["judged"] == "5"
    md = to_markdown(rows, sample)
    assert "| Overall | 10 | 5 | 60.0 |" in md and "| Overall | 200 | 92 | --- |" in md
    assert all(f"| {c} | {n} | {p} |" in md for c, n, p, _ in PAPER_TABLE)

    assert run.report(str(tmp_path), quiet=False) == 0
    printed = capsys.readouterr().out
    overall = next(line for line in printed.splitlines() if "Overall" in line)
    assert all(f" {v} " in overall for v in ("10", "5", "60.0", "200", "92"))  # ours and the report's, one row
    assert "Hand-retargeting" in printed
    assert (tmp_path / "report.md").read_text() == md
    assert (tmp_path / "report.csv").read_text() == to_csv(rows)
