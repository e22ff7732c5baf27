"""What the `terrainforge` commands do, behind the Typer wiring in cli.py: run, show, exit code."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from terrainforge.corpus import discover, failures_path, run_corpus
from terrainforge.dataset import DatasetError, read_dataset, read_metadata, records_from_table
from terrainforge.motion import MotionError
from terrainforge.params import ParamsError, PipelineParams
from terrainforge.robot import RobotModelError, load_robot, model_hash, resolve_robot_path

EXIT_OK, EXIT_SOME_FAILED, EXIT_USAGE = 0, 1, 2


class UsageError(Exception):
    """Bad arguments: reported in one line, exit code 2."""


def _console(quiet: bool, json_out: bool) -> Console:
    return Console(stderr=True, quiet=quiet or json_out)


def annotate(paths: list[str], out: str, config: str | None = None, format: str | None = None,
             fps: float | None = None, robot: str | None = None, quiet: bool = False,
             json_out: bool = False, fill_missing_joints: bool = False) -> int:
    console = _console(quiet, json_out)
    try:
        params = PipelineParams.from_toml(config) if config else PipelineParams()
        if format is not None:
            from terrainforge.loaders import SUPPORTED_FORMATS
            if format not in SUPPORTED_FORMATS:
                raise UsageError(f"--format {format}: unknown (one of {', '.join(SUPPORTED_FORMATS)})")
        if fps is not None and not fps > 0:
            raise UsageError(f"--fps {fps}: must be positive")
        if not (out.endswith(".parquet") or not Path(out).suffix):
            raise UsageError(f"--out {out}: give a .parquet file or a folder for part files")
        clips, missing = discover(paths, format)
        if not clips and missing:
            raise UsageError(missing[0].reason)
        with console.status("loading the G1 model"):
            model = load_robot(robot)
            robot_sha = model_hash(robot)
    except (ParamsError, UsageError, RobotModelError) as error:
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return EXIT_USAGE

    progress = Progress(TextColumn("[bold]annotate[/bold]"), BarColumn(), MofNCompleteColumn(),
                        TextColumn("{task.fields[clip]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                        console=console, transient=False)
    with progress:
        task = progress.add_task("annotate", total=len(clips), clip="")

        def on_clip(clip, record, failure):
            progress.update(task, advance=1, clip=clip.source if failure is None else f"[red]{clip.source}")
        summary = run_corpus(clips, out, model, params, robot_sha, format=format, fps=fps,
                             on_clip=on_clip, failures=missing, fill_missing_joints=fill_missing_joints)
    if json_out:
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        show_summary(console, summary, out)
    return EXIT_OK if summary.failed == 0 else EXIT_SOME_FAILED


def show_summary(console: Console, summary, out: str) -> None:
    table = Table(title=f"terrainforge annotate -> {out}", show_header=True)
    table.add_column("category")
    table.add_column("clips", justify="right")
    table.add_column("terrain interaction (s)", justify="right")
    for category, count in sorted(summary.clips_by_category.items()):
        table.add_row(category, str(count), f"{summary.interaction_seconds.get(category, 0.0):.1f}")
    console.print(table)
    console.print(f"written {summary.written} clips ({summary.motion_seconds:.1f} s of motion) "
                  f"in {summary.wall_seconds:.1f} s; failed {summary.failed}")
    for failure in summary.failures:
        console.print(f"  [red]failed[/red] {failure.reason}")
    for note in summary.notes:
        console.print(f"  [yellow]note[/yellow] {note.source}: {note.reason}")
    if summary.failures:
        console.print(f"failure manifest: {failures_path(out)}")


def inspect(data: str, json_out: bool = False) -> int:
    try:
        meta = read_metadata(data)
        records = records_from_table(read_dataset(data))
    except DatasetError as error:
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return EXIT_USAGE
    rows = [{"clip_id": r.clip_id, "source": r.source, "frames": r.num_frames,
             "seconds": round(r.num_frames / r.fps, 2), "floor_z": round(float(r.floor_z), 4),
             "category": r.category, "primitives": len(r.primitives),
             "primitive_categories": sorted({p.category for p in r.primitives})} for r in records]
    if json_out:
        print(json.dumps({"metadata": {k: v for k, v in meta.items() if k != "parameters"}, "clips": rows}, indent=2))
        return EXIT_OK
    console = Console()
    table = Table(title=f"{data}: {len(rows)} clips (schema {meta['schema_version']}, "
                        f"terrainforge {meta['package_version']})")
    for col, justify in (("clip_id", "left"), ("frames", "right"), ("seconds", "right"),
                         ("floor_z", "right"), ("category", "left"), ("primitives", "right")):
        table.add_column(col, justify=justify)
    for r in rows:
        kinds = f" ({', '.join(r['primitive_categories'])})" if r["primitive_categories"] else ""
        table.add_row(r["clip_id"], str(r["frames"]), f"{r['seconds']:.2f}", f"{r['floor_z']:.3f}",
                      r["category"], f"{r['primitives']}{kinds}")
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
        Console(stderr=True).print(f"[red]error:[/red] {error}")
        return EXIT_USAGE
    Console(stderr=True).print(f"wrote {path} ({len(record.primitives)} primitives, floor at {record.floor_z:.3f} m)")
    return EXIT_OK


def params_toml() -> str:
    """The default parameters as a TOML file a user can edit and pass with --config."""
    lines = ["# terrainforge stage parameters (defaults); pass an edited copy with --config"]
    for stage, values in PipelineParams().to_dict().items():
        lines.append(f"\n[{stage}]")
        for name, value in values.items():
            if isinstance(value, (tuple, list)):
                text = "[" + ", ".join(json.dumps(v) for v in value) + "]"
            elif isinstance(value, bool):
                text = "true" if value else "false"
            else:
                text = json.dumps(value)
            lines.append(f"{name} = {text}")
    return "\n".join(lines) + "\n"
