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
    format: str = typer.Option(None, "--format", help="Force one input format (default: detect), e.g. "
                               "omniretarget_npz or holosoma_npz for a qpos npz (docs/formats.md)."),
    fps: float = typer.Option(None, "--fps", help="Frame rate of inputs that do not store one."),
    robot: str = typer.Option(None, "--robot", help="G1 MJCF to use instead of the mjlab asset."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or summary."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON."),
    fill_missing_joints: bool = typer.Option(False, "--fill-missing-joints",
                                             help="Set G1 joints a file's joint_names lack to the default pose "
                                                  "(said per clip) instead of refusing the file."),
    workers: int = typer.Option(None, "--workers", "-j", help="Local worker processes (default: all cores)."),
    backend: str = typer.Option("local", "--backend", help="local | ray (pip install -e \".[ray]\")."),
    address: str = typer.Option(None, "--address", help="Ray cluster to join (auto, host:port); default: a local Ray."),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted run into --out (or add new clips)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --out once the new run is complete."),
    part_clips: int = typer.Option(None, "--part-clips", help="Clips per part file and resumable batch (default 32)."),
):
    """Reconstruct the support geometry of every clip and write the motion-terrain dataset."""
    from terrainforge import commands
    raise typer.Exit(commands.annotate(paths, out, config, format, fps, robot, quiet, json_out, workers,
                                       backend, address, resume, overwrite, part_clips,
                                       fill_missing_joints=fill_missing_joints))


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
          artefacts: str = typer.Option("both", "--artefacts",
                                        help="Scene instances clean (off), with real-motion artefacts (on) or both."),
          quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar or table.")):
    """Annotation accuracy against ground truth: ours vs a 2.5D height-field baseline."""
    from terrainforge.bench.run import BenchConfig, run_bench
    run_bench(BenchConfig(out=out, quick=quick, seed=seed, instances=instances,
                          families=tuple(family) if family else None, real=not no_real,
                          plots=not no_plots, workers=workers, quiet=quiet, artefacts=artefacts,
                          real_dirs=tuple(real or ()), real_only=real_only))


@terrainforge_app.command()
def params():
    """Print the default stage parameters as TOML (edit and pass with --config)."""
    from terrainforge import commands
    typer.echo(commands.params_toml(), nl=False)


# -------------------------------------------------------------------------------- audit ----
audit_app = typer.Typer(help="Human audit of the annotations: sample, previews, a local page, the report.",
                        add_completion=False)
terrainforge_app.add_typer(audit_app, name="audit")


@audit_app.callback(invoke_without_command=True)
def audit(ctx: typer.Context,
          data: str = typer.Option(None, "--data", help="Dataset file or folder (default ./data.parquet)."),
          sample: int = typer.Option(None, "--sample", help="Clips to audit, split evenly across categories (default 200)."),
          seed: int = typer.Option(None, "--seed", help="Seed of the draw (default 0)."),
          dir: str = typer.Option(None, "--dir", help="Audit folder: sample, previews, verdicts (default ./audit)."),
          category: list[str] = typer.Option(None, "--category",
                                             help="Strata (repeatable; default stairs chair box other; `none` too)."),
          host: str = typer.Option(None, "--host", help="Address the page listens on (default 127.0.0.1)."),
          port: int = typer.Option(None, "--port", help="Port of the page (default 8765; 0: any free one)."),
          workers: int = typer.Option(None, "--workers", help="Rendering processes (default: one per core)."),
          robot: str = typer.Option(None, "--robot", help="G1 MJCF to use instead of the mjlab asset."),
          no_serve: bool = typer.Option(False, "--no-serve", help="Draw and render only."),
          quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar.")):
    """Draw a stratified sample (or resume it), render its previews and serve the audit page."""
    ctx.obj = {"dir": dir}
    if ctx.invoked_subcommand is not None:
        return
    from terrainforge.audit.run import start
    raise typer.Exit(start(data, sample, seed, dir, tuple(category) if category else None, host, port,
                           workers, robot, serve=not no_serve, quiet=quiet))


@audit_app.command("report")
def audit_report(ctx: typer.Context,
                 dir: str = typer.Option(None, "--dir", help="Audit folder (default ./audit)."),
                 quiet: bool = typer.Option(False, "--quiet", "-q", help="Write the files only.")):
    """Accuracy per category with Wilson 95% intervals, beside the technical report's table; writes
    report.md and report.csv into the audit folder."""
    from terrainforge.audit.run import report
    raise typer.Exit(report(dir or (ctx.obj or {}).get("dir"), quiet))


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
    device: str = typer.Option(None, "--device", help="Model update on cpu | cuda (collection stays on the CPU; "
                                                      "cuda falls back to cpu with a note when no GPU is present)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar."),
    holdout: bool = typer.Option(False, "--holdout", help="Leave out the clips `wbc eval` holds out (seeded split)."),
    model: str = typer.Option("bwm", "--model", help="bwm (behaviour world model) | mlp (the \"w/o BWM\" ablation); new runs only."),
    no_terrain: bool = typer.Option(False, "--no-terrain", help="Train only on clips without primitives; new runs only."),
    ppo: list[str] = typer.Option(None, "--ppo", help="FIELD=VALUE of PPOConfig (repeat; e.g. desired_kl=0.02); new runs only."),
):
    """Train the behaviour world model tracker with PPO."""
    from wbc.config import PPOConfig, parse_overrides
    from wbc.train import TrainError, train as run_training
    overrides = {"init_noise_std": init_std} if init_std is not None else None
    try:
        if ppo and resume:
            raise TrainError("--ppo applies to new runs only (a resumed run keeps its configuration)")
        try:
            ppo_overrides = parse_overrides(ppo, PPOConfig)
        except ValueError as error:
            raise TrainError(f"--ppo {error}") from error
        run_training(data, out, preset_name=preset, num_envs=envs, iterations=iterations, resume=resume,
                     seed=seed, num_threads=threads, save_every=save_every, quiet=quiet,
                     model_overrides=overrides, holdout=holdout, device=device, model_type=model,
                     no_terrain=no_terrain, ppo_overrides=ppo_overrides)
    except TrainError as error:
        typer.secho(f"error: {error}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)


@wbc_app.command("eval")
def eval_(
    checkpoint: list[str] = typer.Option(..., "--checkpoint", help="Checkpoint or run directory (repeat to compare policies)."),
    data: str = typer.Option(..., "--data", help="Parquet dataset the benchmarks are built from."),
    split: str = typer.Option("all", "--split", help="all, or a comma list of standard,terrain,implausible,fall."),
    out: str = typer.Option("eval", "--out", help="Folder for results.json / results.csv / results_clips.json."),
    r_safe: float = typer.Option(3.0, "--r-safe", help="Command-filter Mahalanobis radius."),
    no_filter: bool = typer.Option(False, "--no-filter", help="Run without the command filter."),
    sweep_r_safe: str = typer.Option(None, "--sweep-r-safe", help="Radii, e.g. 1,2,3,4,6: Standard MPKPE and Implausible SR plot."),
    clips: str = typer.Option("holdout", "--clips", help="holdout (the seeded held-out clips) or all."),
    holdout_fraction: float = typer.Option(0.2, "--holdout-fraction", help="Fraction of clips held out."),
    holdout_seed: int = typer.Option(0, "--holdout-seed", help="Seed of the held-out split."),
    envs: int = typer.Option(8, "--envs", help="Clips rolled out in parallel."),
    threads: int = typer.Option(2, "--threads", help="Physics threads."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress bar or table."),
):
    """Evaluate policies sim-to-sim on the Standard, Terrain, Implausible and Fall benchmarks."""
    from wbc.evaluate import EvalError, run
    try:
        run(checkpoint, data, split, out, r_safe, not no_filter, sweep_r_safe, clips, holdout_fraction,
            holdout_seed, envs, threads, quiet)
    except (EvalError, ValueError) as error:
        typer.secho(f"error: {error}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)


@wbc_app.command("export")
def export(
    checkpoint: str = typer.Option(..., "--checkpoint", help="Checkpoint or run directory."),
    out: str = typer.Option("policy.onnx", "--out", help="ONNX file to write."),
    r_safe: float = typer.Option(3.0, "--r-safe", help="Command-filter radius baked into the graph."),
    no_filter: bool = typer.Option(False, "--no-filter", help="Export without the command filter."),
    weights: str = typer.Option("float32", "--weights",
                                help="float32 | int8 (MatMul/Gemm weights quantized: about half the step time at batch 1)."),
):
    """Export the deployed single-step policy (KV cache, filter; or an MLP run's) to ONNX."""
    from wbc.export_onnx import ExportError, export_checkpoint
    try:
        path = export_checkpoint(checkpoint, out, r_safe, not no_filter, weights)
    except (ExportError, ValueError) as error:
        typer.secho(f"error: {error}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    typer.echo(f"wrote {path}")


@wbc_app.command("play")
def play(
    checkpoint: str = typer.Option(..., "--checkpoint", help="Checkpoint or run directory."),
    data: str = typer.Option(..., "--data", help="Parquet dataset holding the clip."),
    clip: str = typer.Option(..., "--clip", help="Clip id to stream through the policy."),
    video: str = typer.Option(None, "--video", help="Render offscreen to this mp4 (else the viewer, with a display)."),
    r_safe: float = typer.Option(3.0, "--r-safe", help="Command-filter radius."),
    no_filter: bool = typer.Option(False, "--no-filter", help="Run without the command filter."),
    width: int = typer.Option(640, "--width"),
    height: int = typer.Option(480, "--height"),
):
    """Stream a clip through the deployed policy in MuJoCo and render it (reference as a ghost)."""
    from wbc.play import PlayError, play as run_play
    try:
        summary = run_play(checkpoint, data, clip, video, r_safe, not no_filter, width, height)
    except PlayError as error:
        typer.secho(f"error: {error}", fg=typer.colors.RED, err=True)
        raise typer.Exit(1)
    typer.echo(f"{summary['clip']}: {summary['steps']} steps, filter acted on {summary['filter_acted']} of "
               f"{summary['filter_judged']}" + (f"; wrote {summary['video']}" if "video" in summary else ""))
