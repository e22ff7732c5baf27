"""What the `terrainforge` commands do, behind the Typer wiring in cli.py: run, show, exit code."""

from __future__ import annotations

import dataclasses
import json
import signal
import time
from pathlib import Path

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from terrainforge import __version__, paramspec
from terrainforge.corpus import MOTION_SUFFIXES, Failure, Summary, discover, one_line, run_batches
from terrainforge.dataset import (ROW_GROUP_CLIPS, SCHEMA_VERSION, DatasetError, dataset_metadata, read_dataset,
                                  read_metadata, records_from_table)
from terrainforge.motion import MAX_SOURCE_FPS, MIN_SOURCE_FPS
from terrainforge.params import ParamsError, PipelineParams
from terrainforge.robot import RobotModelError, load_robot, model_hash, resolve_robot_path
from terrainforge.runstore import Output, OutputError, RunStore, check_output, run_hash
from terrainforge.workers import BackendError, Job, default_workers, make_backend

EXIT_OK, EXIT_SOME_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """Bad arguments: reported in one line, exit code 2."""


def _console(quiet: bool, json_out: bool) -> Console:
    return Console(stderr=True, quiet=quiet or json_out, soft_wrap=True)


def error_line(message: object) -> None:
    Console(stderr=True).print(f"[red]error:[/red] {escape(one_line(str(message), 1000))}", soft_wrap=True)


def load_params(config: str | None) -> PipelineParams:
    if not config:
        return PipelineParams()
    try:
        return PipelineParams.from_toml(config)
    except UnicodeDecodeError:
        raise UsageError(f"--config {config}: not UTF-8 text (expected a TOML file)") from None
    except IsADirectoryError:
        raise UsageError(f"--config {config}: is a directory (expected a TOML file)") from None
    except OSError as error:
        raise UsageError(f"--config {config}: cannot read ({error.strerror or error})") from None


def _check_options(format, fps, workers, part_clips, resume, overwrite) -> None:
    if format is not None:
        from terrainforge.loaders import SUPPORTED_FORMATS
        if format not in SUPPORTED_FORMATS:
            raise UsageError(f"--format {format}: unknown (one of {', '.join(SUPPORTED_FORMATS)})")
    if fps is not None and not (MIN_SOURCE_FPS <= fps <= MAX_SOURCE_FPS):
        raise UsageError(f"--fps {fps:g}: outside {MIN_SOURCE_FPS:g} to {MAX_SOURCE_FPS:g} Hz")
    if workers is not None and workers < 1:
        raise UsageError(f"--workers {workers}: must be at least 1")
    if part_clips < 1:
        raise UsageError(f"--part-clips {part_clips}: must be at least 1")
    if resume and overwrite:
        raise UsageError("--resume and --overwrite: give one of them")


def annotate(paths: list[str], out: str, config: str | None = None, format: str | None = None,
             fps: float | None = None, robot: str | None = None, quiet: bool = False,
             json_out: bool = False, workers: int | None = None, backend: str = "local",
             address: str | None = None, resume: bool = False, overwrite: bool = False,
             part_clips: int | None = None, fill_missing_joints: bool = False) -> int:
    """Annotate a corpus into `out`; the exit code (0 all written, 1 some failed, 2 usage or output
    problem, 130 interrupted). Never raises: every problem is one line on stderr."""
    try:
        return _annotate(paths, out, config, format, fps, robot, quiet, json_out, workers, backend,
                         address, resume, overwrite, part_clips, fill_missing_joints)
    except KeyboardInterrupt:
        Console(stderr=True).print(f"interrupted before any clip was annotated; {escape(out)} is unchanged",
                                   soft_wrap=True)
        return EXIT_INTERRUPTED
    except Exception as error:  # noqa: BLE001 - a bug still gets one line, and the dataset is safe
        error_line(f"internal error: {type(error).__name__}: {error} (please report it; {out} is unchanged)")
        return EXIT_USAGE


def _annotate(paths, out, config, format, fps, robot, quiet, json_out, workers, backend, address,
              resume, overwrite, part_clips, fill_missing_joints=False) -> int:
    console = _console(quiet, json_out)
    part_clips = ROW_GROUP_CLIPS if part_clips is None else part_clips
    try:
        params = load_params(config)
        _check_options(format, fps, workers, part_clips, resume, overwrite)
        output = Output.parse(out)
        check_output(output, [Path(p) for p in paths if Path(p).exists()])
        with console.status("finding motion files"):
            found = discover(paths, format)
        if not found.clips and all("no such file" in f.reason for f in found.failures):
            raise UsageError(found.failures[0].reason if found.failures else
                             f"no motion files in {', '.join(paths)} ({found.skipped} other files skipped; "
                             f"motion files end in {', '.join(MOTION_SUFFIXES)})")
        with console.status("loading the G1 model"):
            model = load_robot(robot, collision_only=True)
            robot_sha = model_hash(robot)
        run_info = {"parameters": params.to_dict(), "robot_model_sha256": robot_sha, "format": format,
                    "fps": fps, "fill_missing_joints": fill_missing_joints, "schema_version": SCHEMA_VERSION, "package_version": __version__}
        metadata = dataset_metadata(params.to_dict(), robot_sha, run_hash(run_info))
        job = Job(params, robot, format, fps, fill_missing_joints)
        n_workers = min(workers or default_workers(), max(1, len(found.clips)))
        pool = make_backend(backend, job, model, n_workers, address)
        store = RunStore.open(output, run_info, metadata,
                              "resume" if resume else "overwrite" if overwrite else "new")
    except (ParamsError, UsageError, RobotModelError, OutputError, BackendError) as error:
        error_line(error)
        return EXIT_USAGE
    for note in store.notes:
        console.print(escape(note))
    store.forget_missing({c.clip_id for c in found.clips})
    summary = Summary(skipped=found.skipped, duplicates=len(found.duplicates))
    for failure in found.failures:
        summary.fail(failure)
    done = store.done_ids()
    remaining = [c for c in found.clips if c.clip_id not in done]
    summary.resumed = len(found.clips) - len(remaining)
    current = {c.clip_id for c in found.clips}
    for f in store.failures():
        if f["clip_id"] in current:
            summary.fail(Failure(f["source"], f["reason"], f["clip_id"]))
    if not remaining and store.complete:
        store.discard()
        console.print(f"nothing to do: all {len(found.clips)} clips are in {escape(str(output.out))}")
        return _finish(summary, output, json_out, console)

    progress = Progress(TextColumn("[bold]annotate[/bold]"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[clip]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                        console=console, transient=False)
    start = time.perf_counter()
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        with progress:
            task = progress.add_task("annotate", total=len(found.clips), completed=summary.resumed, clip="")

            def on_clip(clip, record, failure):
                name = escape(clip.source)
                progress.update(task, advance=1, clip=name if failure is None else f"[red]{name}[/red]")
            with pool:
                run_batches(remaining, pool.results, store.write_batch, summary, part_clips, on_clip)
            summary.kept_previous = not store.finish([f.to_dict() for f in found.failures])
    except KeyboardInterrupt:
        done_now = len(store.done_ids() & current)
        Console(stderr=True).print(
            f"interrupted: {done_now} of {len(found.clips)} clips are safe in {escape(str(output.staging))}; "
            f"{escape(str(output.out))} is unchanged. Continue with the same command and --resume.",
            soft_wrap=True)
        return EXIT_INTERRUPTED
    except BackendError as error:
        if not store.batches:
            store.discard()
        error_line(error)
        return EXIT_USAGE
    except OSError as error:
        error_line(f"cannot write the dataset ({error.strerror or error}: {error.filename or ''}); "
                   f"the clips done so far are kept in {output.staging}; fix it and re-run with --resume")
        return EXIT_USAGE
    finally:
        signal.signal(signal.SIGTERM, previous)
    summary.wall_seconds = time.perf_counter() - start
    return _finish(summary, output, json_out, console)


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt


def _finish(summary: Summary, output: Output, json_out: bool, console: Console) -> int:
    if json_out:
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        show_summary(console, summary, output)
    return EXIT_OK if summary.failed == 0 else EXIT_SOME_FAILED


def show_summary(console: Console, summary, output: Output) -> None:
    table = Table(title=f"terrainforge annotate -> {escape(str(output.out))}", show_header=True)
    table.add_column("category")
    table.add_column("clips", justify="right")
    table.add_column("terrain interaction (s)", justify="right")
    for category, count in sorted(summary.clips_by_category.items()):
        table.add_row(escape(category), str(count), f"{summary.interaction_seconds.get(category, 0.0):.1f}")
    console.print(table)
    extra = "".join(f"; {label} {n}" for label, n in (("resumed", summary.resumed),
                                                       ("skipped non-motion files", summary.skipped),
                                                       ("duplicates", summary.duplicates)) if n)
    console.print(f"written {summary.written} clips ({summary.motion_seconds:.1f} s of motion) "
                  f"in {summary.wall_seconds:.1f} s; failed {summary.failed}{extra}")
    for failure in summary.failures:
        console.print(f"  [red]failed[/red] {escape(failure.reason)}")
    for note in summary.notes:
        console.print(f"  [yellow]note[/yellow] {escape(note.source)}: {escape(note.reason)}")
    if summary.kept_previous:
        console.print(f"no clip was annotated: {escape(str(output.out))} was left as it was")
    if summary.failures and not summary.kept_previous:
        console.print(f"failure manifest: {escape(str(output.failures))}")


def inspect(data: str, json_out: bool = False) -> int:
    try:
        meta = read_metadata(data)
        records = records_from_table(read_dataset(data))
    except DatasetError as error:
        error_line(error)
        return EXIT_USAGE
    rows = [{"clip_id": r.clip_id, "source": r.source, "frames": r.num_frames,
             "seconds": round(r.num_frames / r.fps, 2), "floor_z": round(float(r.floor_z), 4),
             "category": r.category, "primitives": len(r.primitives),
             "primitive_categories": sorted({p.category for p in r.primitives})} for r in records]
    if json_out:
        print(json.dumps({"metadata": {k: v for k, v in meta.items() if k != "parameters"}, "clips": rows}, indent=2))
        return EXIT_OK
    console = Console()
    table = Table(title=escape(f"{data}: {len(rows)} clips (schema {meta['schema_version']}, "
                               f"terrainforge {meta['package_version']})"))
    for col, justify in (("clip_id", "left"), ("frames", "right"), ("seconds", "right"),
                         ("floor_z", "right"), ("category", "left"), ("primitives", "right")):
        table.add_column(col, justify=justify)
    for r in rows:
        kinds = f" ({', '.join(r['primitive_categories'])})" if r["primitive_categories"] else ""
        table.add_row(escape(r["clip_id"]), str(r["frames"]), f"{r['seconds']:.2f}", f"{r['floor_z']:.3f}",
                      escape(r["category"]), escape(f"{r['primitives']}{kinds}"))
    console.print(table)
    return EXIT_OK


def find_record(data: str, clip: str):
    records = records_from_table(read_dataset(data))
    matches = [r for r in records if r.clip_id == clip] or [r for r in records if r.clip_id.startswith(clip)] \
        or [r for r in records if r.source == clip]
    if len(matches) != 1:
        ids = ", ".join(r.clip_id for r in records[:10])
        raise UsageError(f"--clip {clip}: {'no' if not matches else 'several'} matching clips in {data} "
                         f"(ids: {ids}{', ...' if len(records) > 10 else ''})")
    return matches[0]


def export(data: str, clip: str, out: str, robot: str | None = None) -> int:
    from terrainforge.export import export_mesh, export_scene
    try:
        record = find_record(data, clip)
        suffix = Path(out).suffix.lower()
        if suffix == ".xml":
            path = export_scene(record, resolve_robot_path(robot), out)
        elif suffix in (".obj", ".stl", ".ply", ".glb", ".gltf", ".off"):
            path = export_mesh(record, out)
        elif suffix == ".png":
            from terrainforge.plot import plot_clip
            path = plot_clip(record, load_robot(robot), out)
        else:
            raise UsageError(f"--out {out}: use .xml for a MuJoCo scene, .obj/.stl/.ply/.glb for a mesh, "
                             ".png for a top and side view")
    except (DatasetError, UsageError, RobotModelError) as error:
        error_line(error)
        return EXIT_USAGE
    except OSError as error:
        error_line(f"--out {out}: cannot write ({error.strerror or error})")
        return EXIT_USAGE
    Console(stderr=True).print(f"wrote {escape(str(path))} ({len(record.primitives)} primitives, floor at {record.floor_z:.3f} m)")
    return EXIT_OK


def params_toml() -> str:
    """The default parameters as a TOML file a user can edit and pass with --config."""
    lines = ["# terrainforge stage parameters (defaults); pass an edited copy with --config"]
    defaults = PipelineParams()
    for stage, values in defaults.to_dict().items():
        lines.append(f"\n[{stage}]")
        fields = {f.name: f for f in dataclasses.fields(getattr(defaults, stage))}
        for name, value in values.items():
            lines.append(f"# {paramspec.describe(fields[name])}")
            if isinstance(value, (tuple, list)):
                text = "[" + ", ".join(json.dumps(v) for v in value) + "]"
            elif isinstance(value, bool):
                text = "true" if value else "false"
            else:
                text = json.dumps(value)
            lines.append(f"{name} = {text}")
    return "\n".join(lines) + "\n"
