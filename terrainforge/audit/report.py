"""The audit report: per category #sampled, #judged, % correct with a Wilson 95% interval and the
dominant failure mode; an overall row; Markdown and CSV; the technical report's table beside it."""

from __future__ import annotations

import csv
import io
import math
from collections import Counter
from dataclasses import dataclass

from terrainforge.audit.sampling import CATEGORY_LABELS, Sample
from terrainforge.audit.verdicts import FAILURE_MODES

Z95 = 1.959963984540054  # two-sided 95% normal quantile

# Table 'Audit of terrain annotations and dominant failure modes' of the GigaBrain-WBC 0.5 report
# (appendix 'Human Audit of Terrain Annotations'): category, #sampled, % correct, dominant mode.
PAPER_TABLE = (
    ("Stairs / steps", 50, 92, "Fast footfall obscures the deceleration signature"),
    ("Chair / seat", 50, 94, "Torso sway misplaces the backrest contact"),
    ("Box / platform", 50, 98, "Sparse contacts fail to form a primitive"),
    ("Other", 50, 84, "Hand-retargeting noise hides the velocity drop"),
    ("Overall", 200, 92, "---"),
)


def wilson_interval(correct: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson score interval (lo, hi) of a binomial proportion `correct / n`; (nan, nan) when n = 0."""
    if n == 0:
        return math.nan, math.nan
    p = correct / n
    denom = 1 + z * z / n
    center = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, center - half), min(1.0, center + half)


@dataclass(frozen=True)
class ReportRow:
    category: str          # label, or "Overall"
    sampled: int
    judged: int
    correct: int
    ci_low: float          # fraction; nan when nothing judged
    ci_high: float
    dominant_failure: str  # label of the most frequent failure mode, "---" when none
    failure_count: int

    @property
    def percent(self) -> float:
        return 100.0 * self.correct / self.judged if self.judged else math.nan


def _dominant(modes: list[str]) -> tuple[str, int]:
    """Most frequent failure mode; ties go to the earlier one in FAILURE_MODES' order."""
    if not modes:
        return "---", 0
    counts = Counter(modes)
    best = max(FAILURE_MODES, key=lambda m: (counts.get(m, 0), -list(FAILURE_MODES).index(m)))
    return FAILURE_MODES[best], counts[best]


def _row(label: str, indices: list[int], verdicts: dict[int, dict]) -> ReportRow:
    judged = [verdicts[i] for i in indices if i in verdicts]
    correct = sum(1 for v in judged if v["correct"])
    lo, hi = wilson_interval(correct, len(judged))
    mode, count = _dominant([v["failure_mode"] for v in judged if not v["correct"]])
    return ReportRow(label, len(indices), len(judged), correct, lo, hi, mode, count)


def build_report(sample: Sample, verdicts: dict[int, dict]) -> list[ReportRow]:
    """One row per sampled category (report order), then the overall row."""
    rows = []
    for category in sample.params.categories:
        indices = [c.index for c in sample.clips if c.category == category]
        rows.append(_row(CATEGORY_LABELS[category], indices, verdicts))
    rows.append(_row("Overall", [c.index for c in sample.clips], verdicts))
    return rows


def _percent(value: float) -> str:
    return "---" if math.isnan(value) else f"{value:.1f}"


def _interval(row: ReportRow) -> str:
    return "---" if row.judged == 0 else f"{100 * row.ci_low:.1f}-{100 * row.ci_high:.1f}"


def _mode(row: ReportRow) -> str:
    return row.dominant_failure if not row.failure_count else f"{row.dominant_failure} ({row.failure_count})"


REPORT_HEADER = ("Terrain category", "# sampled", "# judged", "Correct (%)", "Wilson 95% CI (%)",
                 "Dominant failure mode")


def report_cells(rows: list[ReportRow]) -> list[tuple[str, ...]]:
    return [(r.category, str(r.sampled), str(r.judged), _percent(r.percent), _interval(r), _mode(r))
            for r in rows]


def to_markdown(rows: list[ReportRow], sample: Sample) -> str:
    lines = [f"# Audit of terrain annotations: {sample.dataset}", "",
             f"Dataset SHA-256 `{sample.dataset_sha256}`; sample of {len(sample.clips)} "
             f"(asked {sample.params.size}, seed {sample.params.seed}).", "",
             "| " + " | ".join(REPORT_HEADER) + " |",
             "|" + "|".join(["---"] + ["---:"] * 4 + ["---"]) + "|"]
    lines += ["| " + " | ".join(cells) + " |" for cells in report_cells(rows)]
    lines += ["", "The technical report's audit (GigaBrain-WBC 0.5, Bones-Seed annotations), for comparison:", "",
              "| Terrain category | # sampled | Correct (%) | Dominant failure mode |", "|---|---:|---:|---|"]
    lines += [f"| {c} | {n} | {p} | {m} |" for c, n, p, m in PAPER_TABLE]
    return "\n".join(lines) + "\n"


def to_csv(rows: list[ReportRow]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["category", "sampled", "judged", "correct", "percent_correct", "wilson95_low",
                     "wilson95_high", "dominant_failure_mode", "dominant_failure_count"])
    for r in rows:
        def num(x, digits):
            return "" if math.isnan(x) else f"{x:.{digits}f}"
        writer.writerow([r.category, r.sampled, r.judged, r.correct, num(r.percent, 2),
                         num(100 * r.ci_low, 2), num(100 * r.ci_high, 2),
                         "" if not r.failure_count else r.dominant_failure, r.failure_count])
    return out.getvalue()
