"""Command-line entry points: thin Typer wiring of `terrainforge` and `wbc`; no logic of its own."""

from __future__ import annotations

import typer

terrainforge_app = typer.Typer(help="Motion corpus -> Parquet motion-terrain dataset.",
                               no_args_is_help=True, add_completion=False)


@terrainforge_app.command()
def annotate(
    paths: list[str] = typer.Argument(..., help="Motion files and folders (searched recursively)."),
    out: str = typer.Option(..., "--out", "-o", help="Output .parquet file, or a folder for part files."),
    config: str = typer.Option(None, "--config", help="TOML file overriding stage parameters."),
    format: str = typer.Option(None, "--format", help="Force one input format (default: detect)."),
    fps: float = typer.Option(None, "--fps", help="Frame rate of inputs that do not store one."),
    robot: str = typer.Option(None, "--robot", help="G1 MJCF to use instead of the mjlab asset."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
):
    """Reconstruct the support geometry of every clip and write the motion-terrain dataset."""
    from terrainforge import commands
    raise typer.Exit(commands.annotate(paths, out, config, format, fps, robot, quiet, json_out))


@terrainforge_app.command()
def inspect(data: str = typer.Argument(..., help="Dataset file or folder."),
            json_out: bool = typer.Option(False, "--json", help="Print JSON.")):
    """Per-clip table: frames, seconds, floor, category, primitives."""
    from terrainforge import commands
    raise typer.Exit(commands.inspect(data, json_out))


@terrainforge_app.command()
def export(data: str = typer.Argument(..., help="Dataset file or folder."),
           clip: str = typer.Option(..., "--clip", help="Clip id (or a unique prefix, or its source path)."),
           out: str = typer.Option(..., "--out", "-o",
                                   help="scene.xml (MuJoCo), a mesh (.obj/.stl/.ply/.glb) or a picture (.png)."),
           robot: str = typer.Option(None, "--robot", help="G1 MJCF for the scene.")):
    """Write one clip's terrain as a MuJoCo scene (robot + floor + boxes), a mesh, or a picture."""
    from terrainforge import commands
    raise typer.Exit(commands.export(data, clip, out, robot))


@terrainforge_app.command()
def bench(out: str = typer.Option("bench", "--out", "-o", help="Folder for report.md, report.json and the PNG plots."),
          quick: bool = typer.Option(False, "--quick", help="2 instances per family and 2 real clips (a minute or two)."),
          seed: int = typer.Option(0, "--seed", help="Seed of the scene instances (same seed, same report)."),
          instances: int = typer.Option(None, "--instances", help="Instances per family (default 20; --quick 2)."),
          family: list[str] = typer.Option(None, "--family", help="Only these scene families (repeatable)."),
          no_real: bool = typer.Option(False, "--no-real", help="Skip the real clips (flat and with known supports)."),
          real: list[str] = typer.Option(None, "--real", help="Also score this folder of real clips with supports.json (repeatable)."),
          real_only: bool = typer.Option(False, "--real-only", help="Only the real clips with known supports (about a minute)."),
          no_plots: bool = typer.Option(False, "--no-plots", help="Skip the PNG plots."),
          workers: int = typer.Option(None, "--workers", help="Worker processes (default min(2, cores))."),
          quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or table.")):
    """Annotation accuracy against ground truth: ours vs a 2.5D height-field baseline."""
    from terrainforge.bench.run import BenchConfig, run_bench
    run_bench(BenchConfig(out=out, quick=quick, seed=seed, instances=instances,
                          families=tuple(family) if family else None, real=not no_real,
                          plots=not no_plots, workers=workers, quiet=quiet,
                          real_dirs=tuple(real or ()), real_only=real_only))


@terrainforge_app.command()
def params():
    """Print the default stage parameters as TOML (edit and pass with --config)."""
    from terrainforge import commands
    typer.echo(commands.params_toml(), nl=False)


# ---------------------------------------------------------------------------------- wbc ----
wbc_app = typer.Typer(help="Train, evaluate and export the whole-body tracker.",
                      no_args_is_help=True, add_completion=False)


@wbc_app.callback()
def _wbc_group():
    """Train, evaluate and export the whole-body tracker."""


@wbc_app.command()
def train(
    data: str = typer.Option(..., "--data", help="Parquet dataset (file or folder of part files)."),
    out: str = typer.Option("runs/g1", "--out", help="Run directory: checkpoints, log.csv, tb/."),
    preset: str = typer.Option("paper", "--preset", help="Model size: paper | small | tiny."),
    envs: int = typer.Option(None, "--envs", help="Parallel envs (default 64; a resumed run keeps its own)."),
    iterations: int = typer.Option(1000, "--iterations", help="Total PPO iterations (--resume continues up to this)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the run in --out from its checkpoint."),
    seed: int = typer.Option(None, "--seed", help="Random seed (default 0)."),
    threads: int = typer.Option(2, "--threads", help="Torch and physics threads."),
    save_every: int = typer.Option(50, "--save-every", help="Checkpoint every N iterations (and at the end)."),
    init_std: float = typer.Option(None, "--init-std", help="Initial action std (default 1.0; new runs only)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
):
    """Train the behaviour world model tracker with PPO."""
    from wbc.train import TrainError, train as run_training
    overrides = {"init_noise_std": init_std} if init_std is not None else None
    try:
        run_training(data, out, preset_name=preset, num_envs=envs, iterations=iterations, resume=resume,
                     seed=seed, num_threads=threads, save_every=save_every, quiet=quiet,
                     model_overrides=overrides)
    except TrainError as error:
        typer.secho(f"error: {error}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
