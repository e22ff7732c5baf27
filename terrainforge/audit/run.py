"""What `terrainforge audit` and `terrainforge audit report` do, behind the Typer wiring in cli.py."""

from __future__ import annotations

import os
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from terrainforge.audit.render import RenderParams, preview_done, render_previews
from terrainforge.audit.report import PAPER_TABLE, build_report, report_cells, to_csv, to_markdown
from terrainforge.audit.sampling import (SAMPLE_FILE, AuditError, SampleParams, check_dataset, dataset_hash,
                                         draw_sample, load_sample, save_sample)
from terrainforge.audit.server import DEFAULT_HOST, DEFAULT_PORT, AuditServer
from terrainforge.audit.verdicts import VerdictStore
from terrainforge.dataset import DatasetError, read_dataset, records_from_table
from terrainforge.robot import RobotModelError, resolve_robot_path

EXIT_OK, EXIT_SOME_FAILED, EXIT_USAGE = 0, 1, 2
DEFAULT_FOLDER = "audit"
DEFAULT_DATA = "data.parquet"


def _error(message: str) -> int:
    Console(stderr=True).print(f"[red]error:[/red] {message}", highlight=False, soft_wrap=True)
    return EXIT_USAGE


def _records(data: str, clip_ids: set[str]) -> dict:
    return {r.clip_id: r for r in records_from_table(read_dataset(data)) if r.clip_id in clip_ids}


def open_or_draw(folder: Path, data: str, size: int | None, seed: int | None,
                 categories: tuple[str, ...] | None, console: Console):
    """The audit in `folder`: resumed when it exists (same dataset bytes, same draw), else drawn."""
    if (folder / SAMPLE_FILE).exists():
        sample = load_sample(folder)
        if not Path(data).exists():
            raise AuditError(f"{data}: not found; {folder} was drawn from {sample.dataset} "
                             f"(SHA-256 {sample.dataset_sha256[:12]}...): pass it with --data")
        check_dataset(sample, folder, data)
        for flag, given, stored in (("--sample", size, sample.params.size), ("--seed", seed, sample.params.seed),
                                    ("--category", tuple(categories) if categories else None,
                                     sample.params.categories)):
            if given is not None and given != stored:
                raise AuditError(f"{folder} was drawn with {flag} {stored}, not {given}: "
                                 "start another audit with --dir")
        judged = len(VerdictStore(folder, [c.clip_id for c in sample.clips]).load())
        console.print(f"resuming the audit in {folder}: {judged} of {len(sample.clips)} judged")
        return sample
    params = SampleParams(size=200 if size is None else size, seed=0 if seed is None else seed,
                          **({"categories": tuple(categories)} if categories else {}))
    records = records_from_table(read_dataset(data))
    sample = draw_sample(records, params, str(data), dataset_hash(data))
    if not sample.clips:
        present = sorted({r.category for r in records})
        raise AuditError(f"{data}: no clips of the categories {', '.join(params.categories)} "
                         f"(it has {', '.join(present) or 'no clips'}); choose with --category")
    save_sample(folder, sample)
    drawn = ", ".join(f"{c} {n}" for c, n in sample.drawn.items())
    console.print(f"drew {len(sample.clips)} clips from {data} (seed {params.seed}): {drawn} -> {folder}/{SAMPLE_FILE}")
    for line in sample.shortfalls():
        console.print(f"  [yellow]fewer[/yellow] {line}")
    return sample


def render_missing(folder: Path, sample, data: str, robot: str | None, params: RenderParams,
                   workers: int | None, console: Console) -> dict[int, str]:
    todo = [c for c in sample.clips if not preview_done(folder, c.index, c.clip_id, params)]
    if not todo:
        return {}
    records = _records(data, {c.clip_id for c in todo})
    jobs = [(c.index, records[c.clip_id]) for c in todo]
    workers = workers or max(1, min(len(jobs), os.cpu_count() or 1))
    progress = Progress(TextColumn("[bold]render[/bold]"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[clip]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                        console=console)
    with progress:
        task = progress.add_task("render", total=len(jobs), clip="")

        def on_done(index, status, detail):
            clip = sample.clips[index].clip_id
            progress.update(task, advance=1, clip=clip if status == "ok" else f"[red]{clip}")
        failures = render_previews(jobs, folder, str(resolve_robot_path(robot)), params, workers, on_done)
    for index, reason in sorted(failures.items()):
        console.print(f"  [red]preview failed[/red] {sample.clips[index].clip_id}: {reason}")
    return failures


def start(data: str | None = None, size: int | None = None, seed: int | None = None,
          folder: str | None = None, categories: tuple[str, ...] | None = None,
          host: str | None = None, port: int | None = None, workers: int | None = None,
          robot: str | None = None, serve: bool = True, quiet: bool = False,
          render_params: RenderParams | None = None) -> int:
    """Draw (or resume) the audit in `folder`, render the previews it lacks, serve the page.
    None takes the default: ./data.parquet, ./audit, 127.0.0.1:8765."""
    data = DEFAULT_DATA if data is None else data
    folder = DEFAULT_FOLDER if folder is None else folder
    host = DEFAULT_HOST if host is None else host
    port = DEFAULT_PORT if port is None else port
    console = Console(stderr=True, quiet=quiet)
    path = Path(folder)
    try:
        if not Path(data).exists() and not (path / SAMPLE_FILE).exists():
            raise DatasetError(f"{data}: not found; annotate a corpus first (`terrainforge annotate motions/ "
                               f"--out {data}`) or pass --data")
        sample = open_or_draw(path, data, size, seed, categories, console)
        failures = render_missing(path, sample, data, robot, render_params or RenderParams(), workers, console)
        if not serve:
            return EXIT_OK if not failures else EXIT_SOME_FAILED
        server = AuditServer(path, host=host, port=port)
    except (AuditError, DatasetError, RobotModelError) as error:
        return _error(str(error))
    except KeyboardInterrupt:
        console.print(f"interrupted: the previews finished so far are kept in {path}; run again to go on")
        return 130
    except OSError as error:  # the port is taken, or the folder cannot be written
        return _error(f"{host}:{port}: cannot serve the audit page ({error.strerror or error}); "
                      "choose another with --port" if error.errno in (98, 48, 10048) else str(error))
    Console().print(f"audit page: [bold]{server.url}[/bold]  ({len(sample.clips)} clips; Ctrl-C stops, "
                    "verdicts are saved as they are given)", highlight=False)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.stop()
    judged = len(VerdictStore(path, [c.clip_id for c in sample.clips]).load())
    console.print(f"stopped: {judged} of {len(sample.clips)} judged in {path}; "
                  f"`terrainforge audit report{'' if folder == DEFAULT_FOLDER else ' --dir ' + folder}` shows the table")
    return EXIT_OK


def _table(title: str, header: tuple[str, ...], rows: list[tuple], numeric: set[int]) -> Table:
    """A rich table whose last row (the overall one) is set off by a rule."""
    table = Table(title=title, show_header=True, title_justify="left")
    for i, name in enumerate(header):
        table.add_column(name, justify="right" if i in numeric else "left", overflow="fold")
    for k, cells in enumerate(rows):
        table.add_row(*[str(c) for c in cells], end_section=k == len(rows) - 2)
    return table


def report(folder: str | None = None, quiet: bool = False) -> int:
    """Print the audit's table beside the technical report's, and write report.md and report.csv."""
    path = Path(DEFAULT_FOLDER if folder is None else folder)
    try:
        sample = load_sample(path)
    except AuditError as error:
        return _error(str(error))
    verdicts = VerdictStore(path, [c.clip_id for c in sample.clips]).load()
    rows = build_report(sample, verdicts)
    (path / "report.md").write_text(to_markdown(rows, sample))
    (path / "report.csv").write_text(to_csv(rows))
    if not quiet:
        # the report's figures in the same rows, so that each category reads across at any width
        paper = {c: (str(n), str(p), m) for c, n, p, m in PAPER_TABLE}
        cells = [own + paper.get(own[0], ("---", "---", "---")) for own in report_cells(rows)]
        header = ("category", "sampled", "judged", "correct %", "Wilson 95%", "dominant failure",
                  "report n", "report %", "report's dominant failure")  # short: the terminal is narrow
        table = _table(f"audit of {sample.dataset} beside the technical report's (Bones-Seed)", header, cells,
                       {1, 2, 3, 4, 6, 7})
        console = Console()
        console.print(table)
        console.print(f"wrote {path / 'report.md'} and {path / 'report.csv'} "
                      f"({len(verdicts)} of {len(sample.clips)} judged)", highlight=False)
    return EXIT_OK
