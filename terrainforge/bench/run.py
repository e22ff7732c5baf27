"""`terrainforge bench`: every scene family for N seeded instances plus the real flat clips,
ours vs the height-field baseline; a table, `report.md`, `report.json` and PNG plots.

Deterministic for a seed: instance seeds come from (seed, family, index) (`scenes.instance_seed`),
results are ordered by family and index whatever the worker count, and wall times go to
`timing.json` only.
"""

from __future__ import annotations

import json
import math
import os
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from terrainforge.bench.baseline import BaselineParams
from terrainforge.bench.evaluate import METHODS
from terrainforge.bench.real import markdown as real_markdown
from terrainforge.bench.real import show as show_real
from terrainforge.bench.real import summarize as summarize_real
from terrainforge.params import PipelineParams
from terrainforge.threads import one_blas_thread

REAL_DIR = Path(__file__).resolve().parents[3] / "shared" / "data" / "motions"
REAL_FPS = {"lafan1_g1": 30.0, "g1_moves": 60.0}
QUICK_REAL = ("g1_moves/B_HandsUp.csv", "holosoma/sub3_largebox_003_mj.npz")
FULL_INSTANCES, QUICK_INSTANCES = 20, 2
MAX_ATTEMPTS = 8      # under_table rejects about half its seeds; 8 tries leave an instance unmade with p ~ 0.4 %

# The workers allocate and free large numpy temporaries all the time (the pipeline's per-chunk
# arrays). By default glibc serves each from fresh mmap'd pages and numpy asks for transparent
# huge pages, so every chunk pays page faults and page zeroing: up to a third of a worker's CPU
# time on a VM. Keeping freed memory in the heap avoids it (peak memory is about the same); results
# are unchanged. Names already set in the environment are left as they are.
WORKER_ENV = {"MALLOC_MMAP_THRESHOLD_": str(1 << 30), "MALLOC_TRIM_THRESHOLD_": str(1 << 32),
              "NUMPY_MADVISE_HUGEPAGE": "0"}

# ---- real-motion artefacts (terrainforge.synth.artefacts): family "<name>+art" is <name> with them
ARTEFACT_MODES = ("off", "on", "both")
ART = "+art"


def family_variants(names: list[str], mode: str) -> list[str]:
    """The scene families a run scores: each name clean, with artefacts (`name+art`), or both."""
    return [n + suffix for n in names for suffix in {"off": ("",), "on": (ART,), "both": ("", ART)}[mode]]


def generate_instance(fam, family: str, s: int):
    """(motion, terrain, clean motion or None) of instance seed `s`; with the `+art` suffix the
    clean clip gets the artefacts its own seeded draw of `ArtefactParams` gives."""
    import zlib
    motion, terrain = fam.generate(s)
    if not family.endswith(ART):
        return motion, terrain, None
    from terrainforge.synth.artefacts import ArtefactParams, apply_artefacts
    rng = np.random.default_rng([int(s), zlib.crc32(b"artefacts")])
    params = ArtefactParams.sample(rng, terrain.meta.get("category", ""))
    return apply_artefacts(motion, terrain, params, rng)


CONSOLE_SKIP = ("p2", "r2")   # in report.md / .json, not in the terminal table
# metric key, label, unit scale, higher is better
COLUMNS = (("h_err_mean", "h err mean cm", 100, False), ("h_err_p95", "h err P95 cm", 100, False),
           ("fp_iou", "footprint IoU", 1, True), ("p2", "P@2cm", 1, True), ("r2", "R@2cm", 1, True),
           ("f2", "F1@2cm", 1, True), ("f5", "F1@5cm", 1, True), ("iou3d", "3D IoU", 1, True),
           ("free_space", "free space", 1, True), ("pen_rate", "pen rate %", 100, False),
           ("pen_max", "pen max cm", 100, False))


@dataclass
class BenchConfig:
    out: str = "bench"
    quick: bool = False
    seed: int = 0
    instances: int | None = None          # per family; default 20 (quick: 2)
    families: tuple[str, ...] | None = None
    real: bool = True
    real_clips: tuple[str, ...] | None = None   # paths relative to the real folder; default all (quick: 2)
    real_dirs: tuple[str, ...] = ()       # more folders of real clips with supports.json (bench/real.py)
    real_only: bool = False               # only the real clips with known supports
    examples: bool = True
    workers: int | None = None
    plots: bool = True
    quiet: bool = False
    pen_stride: int = 1
    baseline: BaselineParams = field(default_factory=BaselineParams)
    artefacts: str = "both"      # scene instances: "off" clean, "on" with real-motion artefacts, "both"

    def __post_init__(self):
        if self.artefacts not in ARTEFACT_MODES:
            raise ValueError(f"artefacts must be one of {', '.join(ARTEFACT_MODES)}, got {self.artefacts!r}")

    def num_instances(self) -> int:
        return self.instances if self.instances is not None else (QUICK_INSTANCES if self.quick else FULL_INSTANCES)


# ----------------------------------------------------------------------------- workers
_MODEL = None


def _model():
    global _MODEL
    if _MODEL is None:
        from terrainforge.robot import load_robot
        _MODEL = load_robot()
    return _MODEL


def scene_seed(seed: int, family: str, index: int, attempt: int = 0) -> int:
    """Generator seed of one instance; `<name>+art` scores the very instances of `<name>` (paired
    clean / artefacted figures), the examples are served by index."""
    from terrainforge.bench.scenes import instance_seed
    return index if family == "examples" else instance_seed(seed, family.removesuffix(ART), index, attempt)


def _scene_task(family: str, index: int, seed: int, pen_stride: int, bparams: BaselineParams,
                keep_rasters: bool = False):
    from terrainforge.bench.evaluate import evaluate_scene
    from terrainforge.bench.scenes import ExampleFamily, SceneError, families, synth_errors
    fam = ExampleFamily() if family == "examples" else families()[family.removesuffix(ART)]
    errors = synth_errors()
    start = time.perf_counter()
    reasons = []
    for attempt in range(1 if family == "examples" else MAX_ATTEMPTS):
        s = scene_seed(seed, family, index, attempt)
        try:
            motion, terrain, clean = generate_instance(fam, family, s)
        except errors as error:
            reasons.append(f"seed {s}: {str(error).splitlines()[0] if str(error) else type(error).__name__}")
            continue
        result, rasters = evaluate_scene(motion, terrain, _model(), PipelineParams(), bparams,
                                         pen_stride=pen_stride, keep_rasters=keep_rasters, truth_motion=clean)
        result.update(family=family, index=index, seed=int(s), attempts=attempt + 1)
        if clean is not None:      # what the artefacts were (their per-stance draws stay in the terrain meta)
            result["artefacts"] = {k: v for k, v in terrain.meta["artefacts"].items() if k != "stances"}
        return result, rasters, time.perf_counter() - start
    return {"family": family, "index": index, "failed": "; ".join(reasons)}, None, time.perf_counter() - start


def _flat_task(relative: str, bparams: BaselineParams):
    from terrainforge.bench.evaluate import evaluate_flat
    from terrainforge.loaders import load_motion
    start = time.perf_counter()
    path = REAL_DIR / relative
    motion = load_motion(path, fps=REAL_FPS.get(Path(relative).parts[0]))
    result = evaluate_flat(motion, _model(), PipelineParams(), bparams)
    result.update(clip=relative, seconds=round(motion.duration, 2))
    return result, None, time.perf_counter() - start


def _terrain_task(clip, out: str | None):
    from terrainforge.bench.real import evaluate_real
    start = time.perf_counter()
    picture = Path(out) / f"real_{clip.set_name}_{clip.name}.png" if out else None
    result = evaluate_real(clip, _model(), PipelineParams(), picture)
    return {**result, "suite": "real"}, None, time.perf_counter() - start


def _worst_plot_task(result: dict, rasters, path: Path, why: str, seed: int, pen_stride: int,
                     bparams: BaselineParams) -> bool:
    """Draw one worst case; without its rasters (not kept: cannot happen unless the picks
    disagree) its instance runs again. Whether a plot was written."""
    from terrainforge.bench.plots import plot_worst_cases
    if rasters is None:
        result, rasters, _ = _scene_task(result["family"], result["index"], seed, pen_stride, bparams,
                                         keep_rasters=True)
    if rasters is not None:
        plot_worst_cases(result, rasters, path, why)
    return rasters is not None


def _summary_plots_task(report: dict, out: Path) -> None:
    from terrainforge.bench.plots import plot_flat, plot_metrics
    plot_metrics(report, out / "metrics.png")
    if report["flat"]["clips"]:
        plot_flat(report, out / "flat_clips.png")


@contextmanager
def _environment(env: dict[str, str]):
    """`os.environ` with `env` added (names already set keep their value) while the worker
    processes start (they read it at start-up), restored afterwards."""
    added = {k: v for k, v in env.items() if k not in os.environ}
    os.environ.update(added)
    try:
        yield
    finally:
        for k in added:
            os.environ.pop(k, None)


class _Deferred:
    """The one-worker executor's future: the call runs here when its result is asked for, so
    that tasks run one by one, in submission order, with the progress shown as they finish."""

    def __init__(self, fn, args):
        self.fn, self.args = fn, args

    def done(self) -> bool:
        return True

    def result(self):
        return self.fn(*self.args)


class _InProcess:
    def submit(self, fn, *args):
        return _Deferred(fn, args)


@contextmanager
def _executor(workers: int):
    """Something with `submit(fn, *args)`: `workers` spawned processes (started with
    `WORKER_ENV`), or this process for one worker."""
    if workers == 1:
        with one_blas_thread():
            yield _InProcess()
        return
    with _environment(WORKER_ENV), ProcessPoolExecutor(workers, mp_context=get_context("spawn"),
                                                       initializer=one_blas_thread) as pool:
        yield pool


def _collect(futures: dict, done) -> None:
    """`done(key, result)` for each future of `{key: future}` as it finishes."""
    pending = dict(futures)
    while pending:
        for k in list(pending):
            if pending[k].done():
                done(k, pending.pop(k).result())
        if pending:
            time.sleep(0.05)


def _rank(task) -> int:
    kind, args = task
    return 0 if kind in ("flat", "terrain") else 1 if args[0] == "examples" else 2


def _run_task(task):
    kind, args = task
    return {"scene": _scene_task, "flat": _flat_task, "terrain": _terrain_task}[kind](*args)


# ----------------------------------------------------------------------------- suite
def real_clips(config: BenchConfig) -> list[str]:
    if not config.real or not REAL_DIR.is_dir():
        return []
    if config.real_clips is not None:
        return list(config.real_clips)
    if config.quick:
        return [c for c in QUICK_REAL if (REAL_DIR / c).exists()]
    return sorted(str(p.relative_to(REAL_DIR)) for p in REAL_DIR.rglob("*")
                  if p.suffix in (".csv", ".npz", ".pkl") and p.is_file())


def terrain_tasks(config: BenchConfig) -> list[tuple[str, tuple]]:
    """The real clips with known supports: the shared folder (unless --no-real) and --real folders."""
    from terrainforge.bench.real import REAL_TERRAIN_DIR, real_clips
    folders = ([REAL_TERRAIN_DIR] if config.real and REAL_TERRAIN_DIR.is_dir() else []) + list(config.real_dirs)
    out = config.out if config.plots else None
    return [("terrain", (clip, out)) for clip in real_clips(folders)]


def tasks_of(config: BenchConfig) -> list[tuple[str, tuple]]:
    from terrainforge.bench.scenes import ExampleFamily, families
    if config.real_only:
        return terrain_tasks(config)
    names = family_variants(list(config.families) if config.families else sorted(families()), config.artefacts)
    n = config.num_instances()
    # with plots, every instance brings its rasters back: the worst cases are drawn from them
    scene = (config.seed, config.pen_stride, config.baseline, config.plots)
    tasks = [("scene", (f, i, *scene)) for f in names for i in range(n)]
    if config.examples and not config.families and config.artefacts != "on":
        count = min(n, len(ExampleFamily().clips()))
        tasks += [("scene", ("examples", i, *scene)) for i in range(count)]
    tasks += [("flat", (c, config.baseline)) for c in real_clips(config)]
    return terrain_tasks(config) + tasks


def run_bench(config: BenchConfig) -> dict:
    """Run the suite, write the report files into `config.out`, return the report dict."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
    console = Console(stderr=True, quiet=config.quiet)
    if console.width < 150:
        console = Console(stderr=True, quiet=config.quiet, width=150)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    tasks = tasks_of(config)
    # longest first so that the workers finish together: the real clips (10-30 s of motion),
    # then the example clips, then the synthetic instances (a few seconds each)
    order = sorted(range(len(tasks)), key=lambda k: (_rank(tasks[k]), k))
    workers = config.workers or max(1, min(2, os.cpu_count() or 1))
    results: list = [None] * len(tasks)
    keeper = WorstRasters()
    times: dict[str, float] = {}
    start = time.perf_counter()
    progress = Progress(TextColumn("[bold]bench[/bold]"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[item]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                        console=console)
    with _executor(workers) as pool:
        with progress:
            bar = progress.add_task("bench", total=len(tasks), item="")

            def done(k, value):
                result, rasters, seconds = value
                results[k] = result
                keeper.offer(result, rasters)
                name = (f"{result['set']}/{result['clip']}" if result.get("suite") == "real" else
                        result.get("clip") or f"{result['family']}#{result['index']}")
                times[name] = round(seconds, 2)
                progress.update(bar, advance=1, item=name if "failed" not in result else f"[red]{name}")
            _collect({k: pool.submit(_run_task, tasks[k]) for k in order}, done)
        scenes = [r for r in results if r is not None and "clip" not in r]
        flats = [r for r in results if r is not None and "clip" in r and r.get("suite") != "real"]
        reals = [r for r in results if r is not None and r.get("suite") == "real"]
        report = build_report(config, scenes, flats, reals)
        write_report(report, out)
        if config.plots and scenes:      # drawn by the workers too, from the rasters the instances brought back
            worst = worst_cases(scenes)
            plots = {"summary": pool.submit(_summary_plots_task, report, out)}
            for family, index, why in worst:
                result, rasters = keeper.get(family, index, scenes)
                plots[(family, index)] = pool.submit(_worst_plot_task, result, rasters,
                                                     out / f"worst_{family}_{index}.png", why, config.seed,
                                                     config.pen_stride, config.baseline)
            drawn = {}
            _collect(plots, drawn.__setitem__)
            report["worst_case_plots"] = [f"worst_{f}_{i}.png" for f, i, _ in worst if drawn[(f, i)]]
            write_report(report, out)
    wall = time.perf_counter() - start
    (out / "timing.json").write_text(json.dumps({"wall_seconds": round(wall, 1), "workers": workers,
                                                 "per_item_seconds": times}, indent=1) + "\n")
    show_table(report, console)
    console.print(f"wrote {out}/report.md, report.json and plots in {wall:.0f} s ({workers} workers)")
    return report


WORST_OF = ("ours", "baseline")


def _badness(result: dict, method: str) -> tuple:
    """Sort key of the worst cases: lowest F1@5cm first, ties by the highest height error."""
    m = result["methods"][method]
    return (m["f5"], -np.nan_to_num(m["h_err_mean"]))


@dataclass
class WorstRasters:
    """The rasters of the instances that are so far some family's worst for a method (lowest
    `_badness`, then lowest index: the one `worst_cases` picks), kept as results arrive so that
    the worst-case plots need no second run of their instances."""

    best: dict = field(default_factory=dict)      # (family, method) -> (badness, index)
    rasters: dict = field(default_factory=dict)   # (family, index) -> Rasters

    def offer(self, result: dict, rasters) -> None:
        if rasters is None or "failed" in result:
            return
        family, index = result["family"], result["index"]
        for method in WORST_OF:
            key = (_badness(result, method), index)
            if (family, method) not in self.best or key < self.best[(family, method)]:
                self.best[(family, method)] = key
        self.rasters[(family, index)] = rasters
        kept = {(f, i) for (f, _), (_, i) in self.best.items()}
        self.rasters = {k: v for k, v in self.rasters.items() if k in kept}

    def get(self, family: str, index: int, scenes: list[dict]):
        """(result, rasters) of an instance, rasters None if not kept."""
        result = next(r for r in scenes if r["family"] == family and r["index"] == index)
        return result, self.rasters.get((family, index))


def worst_cases(scenes: list[dict]) -> list[tuple[str, int, str]]:
    """Per family: the instance where ours scores the lowest F1@5cm (ties: highest height error),
    and the baseline's worst if it is another instance."""
    picked = []
    for family in sorted({r["family"] for r in scenes if "failed" not in r}):
        rows = [r for r in scenes if r["family"] == family and "failed" not in r]
        for method in WORST_OF:
            worst = min(rows, key=lambda r: _badness(r, method))
            key = (family, worst["index"])
            if key not in [(f, i) for f, i, _ in picked]:
                picked.append((family, worst["index"], f"worst F1@5cm of {method}"))
    return picked


# ----------------------------------------------------------------------------- report
def _nanmean(values) -> float:
    v = np.array([x for x in values if x is not None], float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else float("nan")


def aggregate(rows: list[dict]) -> dict[str, dict[str, float]]:
    """Per method: height errors pooled over every ground-truth point; the others averaged over
    instances (NaN ignored); pen_max the deepest over instances."""
    out = {}
    for method in METHODS:
        errors = np.concatenate([np.asarray(r["errors"][method], float) for r in rows] or [np.zeros(0)])
        agg = {"h_err_mean": float(errors.mean()) if len(errors) else float("nan"),
               "h_err_p95": float(np.percentile(errors, 95)) if len(errors) else float("nan")}
        for key in rows[0]["methods"][method]:
            if key in agg:
                continue
            values = [r["methods"][method][key] for r in rows]
            agg[key] = float(np.max(values)) if key == "pen_max" else _nanmean(values)
        out[method] = agg
    out["truth"] = {"pen_rate": _nanmean([r["truth"]["pen_rate"] for r in rows]),
                    "pen_max": float(np.max([r["truth"]["pen_max"] for r in rows]))}
    return out


def support_summary(rows: list[dict]) -> dict:
    """{"support": the real suite's pooled figures of our boxes} over the rows that carry them."""
    scored = [r["support"] for r in rows if "support" in r]
    return {"support": summarize_real(scored)} if scored else {}


SUPPORT_HEADER = ("family", "n", "supports", "R@2cm", "R@5cm", "primitives", "precision", "spurious", "floor ok",
                  "F1@2cm")


def support_rows(report: dict) -> list[list[str]]:
    """Per family: the real suite's figures of our boxes beside the cell-wise F1@2cm."""
    rows = []
    for family, agg in report["summary"].items():
        s = agg.get("support")
        if s:
            rows.append([family, str(agg["instances"]), str(s["supports"]), _fmt(s["recall2"]), _fmt(s["recall5"]),
                         str(s["primitives"]), _fmt(s["precision"]), str(s["spurious"]),
                         f"{s['floor_ok']}/{s['clips']}", _fmt(agg["ours"].get("f2"))])
    return rows


def build_report(config: BenchConfig, scenes: list[dict], flats: list[dict], reals: list[dict] = ()) -> dict:
    ok = [r for r in scenes if "failed" not in r]
    families = sorted({r["family"] for r in scenes}, key=lambda f: (f == "examples", f))
    summary = {}
    for family in families:
        rows = [r for r in ok if r["family"] == family]
        if rows:
            summary[family] = {"instances": len(rows), **aggregate(rows), **support_summary(rows)}
    synthetic = [r for r in ok if r["family"] != "examples"] or ok
    for label, rows in (("overall", [r for r in synthetic if not r["family"].endswith(ART)]),
                        ("overall" + ART, [r for r in synthetic if r["family"].endswith(ART)])):
        if rows:
            summary[label] = {"instances": len(rows), **aggregate(rows), **support_summary(rows)}
    flat_summary = {}
    if flats:
        for method in METHODS:
            flat_summary[method] = {
                "raised_area": _nanmean([f["methods"][method]["raised_area"] for f in flats]),
                "raised_components": _nanmean([f["methods"][method]["raised_components"] for f in flats]),
                "clips_with_false_support": int(sum(f["methods"][method]["raised_components"] > 0 for f in flats)),
                "pen_rate": _nanmean([f["methods"][method]["pen_rate"] for f in flats]),
            }
    wins = {}
    for family, agg in summary.items():
        wins[family] = {key: _better(agg["ours"].get(key), agg["baseline"].get(key), higher)
                        for key, _, _, higher in COLUMNS}
    config_dict = asdict(config)
    config_dict.pop("out")
    config_dict.pop("quiet")
    return {"format": "terrainforge.bench/1", "config": config_dict,
            "instances_per_family": config.num_instances(), "summary": summary, "ours_vs_baseline": wins,
            "flat": {"summary": flat_summary, "clips": flats},
            "real": {"summary": summarize_real(list(reals)), "clips": list(reals)} if reals else None,
            "failed": [r for r in scenes if "failed" in r], "instances": ok}


def _better(ours, base, higher: bool) -> str:
    if ours is None or base is None or not (math.isfinite(ours) and math.isfinite(base)):
        return "n/a"
    if abs(ours - base) <= 1e-3 * max(1.0, abs(base)):
        return "tie"
    return "ours" if (ours > base) == higher else "baseline"


def _fmt(value, scale=1) -> str:
    if value is None or not math.isfinite(value):
        return "–"
    v = value * scale
    return f"{v:.1f}" if scale != 1 else f"{v:.3f}"


def table_rows(report: dict, skip=()) -> list[list[str]]:
    rows = []
    for family, agg in report["summary"].items():
        for method in METHODS:
            rows.append([family, method, str(agg["instances"])] +
                        [_fmt(agg[method].get(key), scale) for key, _, scale, _ in COLUMNS if key not in skip])
    return rows


def flat_rows(report: dict) -> list[list[str]]:
    rows = []
    for clip in report["flat"]["clips"]:
        cells = [clip["clip"], f"{clip['seconds']:.0f}"]
        for method in METHODS:
            m = clip["methods"][method]
            cells.append(f"{m['raised_area']:.3f} / {m['raised_components']}")
        rows.append(cells)
    return rows


def show_table(report: dict, console) -> None:
    from rich.table import Table
    if report.get("real"):
        show_real(report["real"], console)
    if not report["summary"]:
        return
    table = Table(title="terrainforge bench: ours vs 2.5D height-field baseline")
    for name in ["family", "method", "n"] + [label for key, label, _, _ in COLUMNS if key not in CONSOLE_SKIP]:
        table.add_column(name, justify="left" if name in ("family", "method") else "right",
                         no_wrap=name in ("family", "method"))
    previous = None
    for row in table_rows(report, CONSOLE_SKIP):
        if previous is not None and row[0] != previous:
            table.add_section()
        previous = row[0]
        table.add_row(*row)
    console.print(table)
    support = support_rows(report)
    if support:
        real_style = Table(title="synthetic scenes scored like the real clips (support recall, precision)")
        for name in SUPPORT_HEADER:
            real_style.add_column(name, justify="left" if name == "family" else "right", no_wrap=name == "family")
        for row in support:
            real_style.add_row(*row)
        console.print(real_style)
    if report["flat"]["clips"]:
        flat = Table(title="real flat clips: false raised support, area m² / components")
        for name in ["clip", "s", *METHODS]:
            flat.add_column(name)
        for row in flat_rows(report):
            flat.add_row(*row)
        console.print(flat)
    for failure in report["failed"]:
        console.print(f"[red]failed[/red] {failure['family']}#{failure['index']}: {failure['failed']}")


def write_report(report: dict, out: Path) -> None:
    (out / "report.json").write_text(json.dumps(_clean(report), indent=1, default=_json_default) + "\n")
    suite = ("real clips only (--real-only)" if report["config"].get("real_only") else
             f"Seed {report['config']['seed']}, {report['instances_per_family']} instances per family")
    lines = ["# terrainforge bench", "",
             f"{suite} "
             f"({'quick' if report['config']['quick'] else 'full'} suite). `ours`: the annotation pipeline's "
             "boxes; `baseline`: 2.5D height field (plateaus, merging, carving) on the detected contacts "
             "above the floor; `baseline_sup`: the same height field on our filtered supports (reference). "
             "Rows `<family>+art`: the same instances with real-motion artefacts (terrainforge.synth.artefacts; `overall+art` pools them). "
             "Metric definitions: docs/bench.md.", ""]
    if report.get("real"):
        lines += real_markdown(report["real"])
    if report["summary"]:
        lines += ["", "## Synthetic scenes", ""] if report.get("real") else []
        lines += ["| " + " | ".join(["family", "method", "n"] + [label for _, label, _, _ in COLUMNS]) + " |",
                 "|" + "---|" * (3 + len(COLUMNS))]
        lines += ["| " + " | ".join(row) + " |" for row in table_rows(report)]
        lines += ["", "Truth reference penetration (generator's own contact softness): " + ", ".join(
            f"{f} {_fmt(a['truth']['pen_max'], 100)} cm" for f, a in report["summary"].items()), ""]
        support = support_rows(report)
        if support:
            lines += ["## Synthetic scenes scored like the real clips", "",
                      "Our boxes scored as the real suite scores them (bench/real.py: a support touched by a "
                      "recorded contact is found when a box's top is within 2 / 5 cm of it and most of the box's "
                      "footprint lies on it; precision and spurious over our boxes), beside the cell-wise F1@2cm.",
                      "", "| " + " | ".join(SUPPORT_HEADER) + " |", "|" + "---|" * len(SUPPORT_HEADER)]
            lines += ["| " + " | ".join(row) + " |" for row in support] + [""]
        lines += ["## Ours vs baseline", "", "| family | " + " | ".join(label for _, label, _, _ in COLUMNS) + " |",
                  "|---|" + "---|" * len(COLUMNS)]
        for family, wins in report["ours_vs_baseline"].items():
            lines.append(f"| {family} | " + " | ".join(wins[key] for key, _, _, _ in COLUMNS) + " |")
    if report["flat"]["clips"]:
        lines += ["", "## Real flat clips (no terrain): false raised support", "",
                  "area m² / components >= 25 cm²", "", "| clip | s | " + " | ".join(METHODS) + " |",
                  "|---|---|" + "---|" * len(METHODS)]
        lines += ["| " + " | ".join(row) + " |" for row in flat_rows(report)]
    if report["failed"]:
        lines += ["", "## Instances the generator could not make", ""]
        lines += [f"- {f['family']}#{f['index']}: {f['failed']}" for f in report["failed"]]
    plots = (["metrics.png"] if report["summary"] else []) + (["flat_clips.png"] if report["flat"]["clips"] else []) + report.get("worst_case_plots", [])
    lines += ["", "## Plots", ""] + [f"![{p}]({p})" for p in plots]
    (out / "report.md").write_text("\n".join(lines) + "\n")


def _clean(value):
    """NaN and infinities as null (strict JSON)."""
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, (float, np.floating)) and not math.isfinite(value):
        return None
    return value


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (tuple, set)):
        return list(value)
    raise TypeError(type(value).__name__)
