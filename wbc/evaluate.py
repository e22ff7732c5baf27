"""`wbc eval`: sim-to-sim evaluation on the report's four benchmarks (docs/wbc-eval.md).

Every clip is rolled out from its first frame to its last, failures included: the evaluation env
never terminates an episode on a failure (the success criterion is applied afterwards to the
whole trajectory), has no time-out, no domain randomization, no reset noise, and the policy runs
in the deployment mode (`wbc.deploy`: root translation masked, command filter on).
"""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from wbc.config import EnvConfig
from wbc.data import MotionLibrary
from wbc.deploy import DEFAULT_RADIUS, DeployedPolicy
from wbc.env import TrackingEnv
from wbc.metrics import Rollout, SuccessCriterion, rollout_metrics
from wbc.robot_sim import TRACKED_BODIES
from wbc.splits import BENCHMARKS, HOLDOUT_FRACTION, HOLDOUT_SEED, benchmark_records, read_records, split_records
from wbc.tracking_check import evaluation_config

BASE, TORSO = TRACKED_BODIES.index("pelvis"), TRACKED_BODIES.index("torso_link")
#: table columns: key, header, format
COLUMNS = (("policy", "policy", "{}"), ("model", "model", "{}"), ("benchmark", "benchmark", "{}"), ("r_safe", "R_safe", "{:g}"),
           ("clips", "clips", "{}"), ("mpkpe_mm", "MPKPE mm", "{:.1f}"), ("root_vel_mm_s", "RootVel mm/s", "{:.1f}"),
           ("root_pos_mm", "RootPos mm", "{:.1f}"), ("sr_pct", "SR %", "{:.1f}"),
           ("jerk_rad_s3", "Jerk rad/s3", "{:.1f}"), ("retracted_pct", "filter acted %", "{:.1f}"),
           ("m2_median", "median M^2", "{:.3g}"),
           ("steps", "steps", "{}"))
#: what the command filter's columns say for a policy it does not apply to (the MLP ablation)
NOT_APPLICABLE = "n/a"
FILTER_COLUMNS = ("r_safe", "retracted_pct", "m2_median")


class EvalError(RuntimeError):
    """A problem the user can fix; printed as one line."""


def eval_env_config(fallen: bool, base: EnvConfig | None = None) -> EnvConfig:
    """The evaluation env: `wbc.tracking_check.evaluation_config` (no randomization or reset
    noise; the failure rows are evaluated but end no episode) without time-out or recovery
    time limit (clips run to their end); for the Fall benchmark every start is fallen at the
    curriculum's final bound (inclination uniform in [pi/4, pi/2])."""
    base = evaluation_config(base)
    return replace(base, episode_seconds=1e9, recovery_seconds=1e9, fall_prob=1.0 if fallen else 0.0,
                   fall_inclination_start=base.fall_inclination_max)


class _ClipQueue:
    """Sampler stand-in: hands out clips in order from their first frame; then repeats clip 0
    (envs without work left, ignored by the harness)."""

    def __init__(self, num_clips: int):
        self.next = 0
        self.num_clips = num_clips

    def sample(self, rng, n: int):
        clips = np.arange(self.next, self.next + n)
        self.next += n
        self.last = np.where(clips < self.num_clips, clips, -1)     # -1: idle filler
        return np.maximum(self.last, 0).astype(np.int64), np.zeros(n, np.int64)

    def update(self, *args, **kwargs) -> None:
        pass

    def state_dict(self) -> dict:
        return {"next": self.next}


class EvalEnv(TrackingEnv):
    """A `TrackingEnv` over fixed clips that records, every step, the world-frame state the
    metrics need (`snapshot`, taken after the physics and before any reset)."""

    def __init__(self, library: MotionLibrary, num_envs: int, fallen: bool = False,
                 num_threads: int = 1, base_cfg: EnvConfig | None = None):
        super().__init__(library, num_envs, cfg=eval_env_config(fallen, base_cfg), seed=0, num_threads=num_threads,
                         sampler=_ClipQueue(library.num_clips))
        self.snapshot: dict = {}

    def _finish_range(self, lo: int, hi: int):
        b, lib, L = self.buf, self.library, self.layout
        idx = lib.frame_index(self.clip[lo:hi], self.frame[lo:hi] + 1)   # the frame this state tracks
        self.snapshot = {
            "clip": self.clip[lo:hi].copy(), "fallen": self.fallen[lo:hi].copy(),
            "body_pos": b["xpos"][lo:hi].copy(), "body_quat": b["xquat"][lo:hi].copy(),
            "ref_body_pos": lib.body_pos[idx], "ref_body_quat": lib.body_quat[idx],
            "root_vel": b["qvel"][lo:hi, :3].copy(), "ref_root_vel": lib.qvel[idx, :3],
            "joint_pos": b["qpos"][lo:hi][:, L.joint_qpos].copy()}
        return super()._finish_range(lo, hi)


def rollout_clips(policy: DeployedPolicy, records: Sequence, fallen: bool = False, num_envs: int = 8,
                  num_threads: int = 1, criterion: SuccessCriterion | None = None,
                  on_steps: Callable[[int], None] | None = None) -> list[dict]:
    """Roll every record out to its end with `policy`; one metrics dict per clip (in order)."""
    criterion = criterion or SuccessCriterion()
    if not records:
        return []
    lib = MotionLibrary.from_records(records)
    n = max(1, min(int(num_envs), lib.num_clips))
    env = EvalEnv(lib, n, fallen=fallen, num_threads=num_threads)
    try:
        obs = env.reset()
        policy.reset(num_envs=n)
        active = env.sampler.last.copy()               # clip index per env, -1 = idle
        traces = [[] for _ in range(n)]
        results: dict[int, dict] = {}
        while (active >= 0).any():
            result = env.step(policy.act(obs.prop, obs.prev_action, obs.ref))
            snap = dict(env.snapshot, m2=policy.last_mahalanobis_sq.copy())
            for i in np.where(active >= 0)[0]:
                traces[i].append({k: v[i] for k, v in snap.items()})
            if on_steps:
                on_steps(int((active >= 0).sum()))
            done = np.asarray(result.info.get("done_ids", []), np.int64)
            for i in done:
                c = int(active[i])
                if c < 0:
                    continue
                results[c] = _finish(traces[i], lib.clips[c].clip_id, criterion, policy, i,
                                     sim_failed=bool(result.terminated[i]))
                traces[i] = []
            if len(done):
                active[done] = env.sampler.last          # the clips the reset just handed out
                policy.reset(done)
            obs = result.obs
        return [results[c] for c in range(lib.num_clips)]
    finally:
        env.close()


def _finish(trace: list[dict], clip_id: str, criterion: SuccessCriterion, policy: DeployedPolicy,
            i: int, sim_failed: bool) -> dict:
    stack = {k: np.stack([t[k] for t in trace]) for k in trace[0]}
    r = Rollout(**{k: stack[k] for k in ("body_pos", "ref_body_pos", "body_quat", "ref_body_quat",
                                        "root_vel", "ref_root_vel", "joint_pos")})
    fallen = bool(stack["fallen"][0])
    out = {"clip": clip_id, "fallen_start": fallen}
    out.update(rollout_metrics(r, criterion, BASE, TORSO, fallen_start=fallen))
    if sim_failed:                       # the simulation diverged: the clip could not be finished
        out["success"] = False
    out["sim_failed"] = sim_failed
    m2 = stack["m2"][1:]                   # the first step is never judged
    out["m2_median"] = float(np.median(m2)) if len(m2) else float("nan")
    out["_m2"] = m2
    out["filtered_steps"] = int(policy.filtered_steps[i])
    out["retracted_steps"] = int(policy.retracted_steps[i])
    policy.filtered_steps[i] = policy.retracted_steps[i] = 0
    return out


def aggregate(per_clip: list[dict]) -> dict:
    """Split-level figures: clip means of the per-clip metrics (each clip weighs the same), SR in
    percent, the filter's retraction rate over all judged steps."""
    if not per_clip:
        nan = float("nan")
        return {"clips": 0, "mpkpe_mm": nan, "root_vel_mm_s": nan, "root_pos_mm": nan, "sr_pct": nan,
                "jerk_rad_s3": nan, "m2_median": nan, "retracted_pct": nan, "steps": 0}
    mean = lambda k: float(np.nanmean([c[k] for c in per_clip]))  # noqa: E731
    judged = sum(c["filtered_steps"] for c in per_clip)
    return {"clips": len(per_clip), "mpkpe_mm": mean("mpkpe_mm"), "root_vel_mm_s": mean("root_vel_mm_s"),
            "root_pos_mm": mean("root_pos_mm"), "sr_pct": 100.0 * mean("success"),
            "jerk_rad_s3": mean("jerk_rad_s3"),
            "m2_median": float(np.median(np.concatenate([c["_m2"] for c in per_clip]))),
            "retracted_pct": 100.0 * sum(c["retracted_steps"] for c in per_clip) / judged if judged else float("nan"),
            "steps": sum(c["steps"] for c in per_clip)}


def select_benchmarks(spec: str) -> list[str]:
    names = list(BENCHMARKS) if spec.strip() == "all" else [s.strip() for s in spec.split(",") if s.strip()]
    bad = [s for s in names if s not in BENCHMARKS]
    if bad or not names:
        raise EvalError(f"--split {spec!r}: choose all or a comma list of {', '.join(BENCHMARKS)}")
    return names


def evaluation_records(data: str | Path, clips: str = "holdout", fraction: float = HOLDOUT_FRACTION,
                       seed: int = HOLDOUT_SEED) -> list:
    try:
        records = read_records(data)
    except ValueError as error:
        raise EvalError(str(error)) from error
    if clips == "all":
        return records
    if clips != "holdout":
        raise EvalError(f"--clips {clips!r}: choose holdout or all")
    held = split_records(records, fraction, seed)[1]
    if not held:
        raise EvalError(f"{data}: none of its {len(records)} clips is held out (fraction {fraction}, seed {seed}); "
                        f"pass --clips all to evaluate on every clip")
    return held


def evaluate(models: dict, records: Sequence, benchmarks: Sequence[str], radius: float = DEFAULT_RADIUS,
             filter_commands: bool = True, num_envs: int = 8, num_threads: int = 1,
             criterion: SuccessCriterion | None = None, quiet: bool = True) -> tuple[list[dict], dict]:
    """Rows (one per policy and benchmark) and per-clip results {policy: {benchmark: [...]}}.
    `models` maps a policy name to a `BehaviorWorldModel` or an `MLPPolicy` (its rows say
    `NOT_APPLICABLE` in the filter's columns)."""
    from wbc.mlp_policy import is_world_model
    from wbc.robot_sim import build_scene
    layout = build_scene(None, 0)
    per_bench = {b: benchmark_records(records, b, layout.joint_lower, layout.joint_upper) for b in benchmarks}
    total = sum(len(models) * sum(r.num_frames - 1 for r in recs) for recs in per_bench.values())
    rows, clips = [], {}
    with _progress(quiet, total) as advance:
        for name, model in models.items():
            policy = DeployedPolicy.from_model(model, radius, filter_commands)
            clips[name] = {}
            for b, recs in per_bench.items():
                per_clip = rollout_clips(policy, recs, fallen=b == "fall", num_envs=num_envs,
                                         num_threads=num_threads, criterion=criterion, on_steps=advance)
                clips[name][b] = [{k: v for k, v in c.items() if k != "_m2"} for c in per_clip]
                row = {"policy": name, "model": "bwm" if is_world_model(model) else "mlp", "benchmark": b,
                       "r_safe": radius if filter_commands else float("inf"), **aggregate(per_clip)}
                if row["model"] == "mlp":
                    row.update(dict.fromkeys(FILTER_COLUMNS, NOT_APPLICABLE))
                rows.append(row)
    return rows, clips


class _progress:
    def __init__(self, quiet: bool, total: int):
        self.quiet, self.total = quiet, total

    def __enter__(self):
        if self.quiet:
            return lambda k: None
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
        self.bar = Progress(TextColumn("[bold]eval"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
        self.bar.__enter__()
        task = self.bar.add_task("eval", total=self.total)
        return lambda k: self.bar.advance(task, k)

    def __exit__(self, *exc):
        if not self.quiet:
            self.bar.__exit__(*exc)


# ------------------------------------------------------------------------------ outputs --

def write_results(rows: list[dict], clips: dict, out: str | Path, stem: str = "results") -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"{stem}.json", out / f"{stem}.csv", out / f"{stem}_clips.json"]
    paths[0].write_text(json.dumps(rows, indent=2, default=_json))
    with paths[1].open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[c[0] for c in COLUMNS])
        writer.writeheader()
        writer.writerows([{k: r.get(k) for k, _, _ in COLUMNS} for r in rows])
    paths[2].write_text(json.dumps(clips, indent=2, default=_json))
    return paths


def _json(x):
    return float(x) if isinstance(x, np.floating) else int(x) if isinstance(x, np.integer) else str(x)


def results_table(rows: list[dict]):
    from rich.table import Table
    table = Table(title="wbc eval (errors: clip means; SR: Fall = recovery)")
    for _, header, _ in COLUMNS:
        table.add_column(header, justify="left" if header in ("policy", "model", "benchmark") else "right")
    for r in rows:
        table.add_row(*["-" if isinstance(r.get(k), float) and not np.isfinite(r[k]) and k != "r_safe"
                        else NOT_APPLICABLE if r.get(k) == NOT_APPLICABLE
                        else fmt.format(r.get(k)) for k, _, fmt in COLUMNS])
    return table


def sweep_plot(rows: list[dict], path: str | Path) -> Path:
    """Standard MPKPE, Implausible SR and how often the filter acted (Standard and Implausible)
    against the filter radius, one line per policy; a benchmark without clips says so."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.5))
    panels = ((axes[0], "standard", "mpkpe_mm", "Standard MPKPE (mm)"),
              (axes[1], "implausible", "sr_pct", "Implausible SR (%)"),
              (axes[2], "implausible", "retracted_pct", "filter acted (%)"),
              (axes[2], "standard", "retracted_pct", "filter acted (%)"))
    for ax, bench, key, label in panels:
        drawn = False
        for name in dict.fromkeys(r["policy"] for r in rows):
            pts = sorted((r["r_safe"], r[key]) for r in rows if r["policy"] == name and r["benchmark"] == bench
                         and r["clips"] and np.isfinite(r[key]))
            if pts:
                ax.plot(*zip(*pts), marker="o", label=f"{name} ({bench})" if key == "retracted_pct" else name)
                drawn = True
        ax.set(xlabel="R_safe", ylabel=label)
        ax.grid(alpha=0.3)
        if drawn:
            ax.legend(fontsize=7)
        elif not ax.lines:
            ax.text(0.5, 0.5, f"no {bench} clips", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)

# ---------------------------------------------------------------------------- entry point --

def policy_name(checkpoint: str | Path) -> str:
    """A run directory's name, or the checkpoint's (its run directory's for `checkpoint.pt`)."""
    p = Path(checkpoint)
    if p.is_dir() or p.name == "checkpoint.pt":
        return (p if p.is_dir() else p.parent).resolve().name
    return p.stem


def load_models(checkpoints: Sequence[str]) -> dict:
    from wbc.train import TrainError, load_model
    models = {}
    for c in checkpoints:
        try:
            model = load_model(c)
        except TrainError as error:
            raise EvalError(str(error)) from error
        name = policy_name(c)
        models[name if name not in models else f"{name}:{len(models)}"] = model
    return models


def parse_radii(spec: str | None) -> list[float]:
    if not spec:
        return []
    try:
        radii = [float(s) for s in spec.split(",") if s.strip()]
    except ValueError as error:
        raise EvalError(f"--sweep-r-safe {spec!r}: expected comma-separated radii, e.g. 1,2,3,4,6") from error
    if not radii or any(not (r > 0 and np.isfinite(r)) for r in radii):
        raise EvalError(f"--sweep-r-safe {spec!r}: radii must be positive numbers")
    return radii


def run(checkpoints: Sequence[str], data: str, split: str = "all", out: str = "eval",
        r_safe: float = DEFAULT_RADIUS, filter_commands: bool = True, sweep: str | None = None,
        clips: str = "holdout", fraction: float = HOLDOUT_FRACTION, seed: int = HOLDOUT_SEED,
        num_envs: int = 8, num_threads: int = 1, quiet: bool = False, print_fn=print) -> list[dict]:
    """`wbc eval`: evaluate, print the table, write results.{json,csv} (and the sweep)."""
    import torch
    torch.set_num_threads(1)                 # the deployment setting; physics has its own threads
    if not (r_safe > 0 and np.isfinite(r_safe)):
        raise EvalError(f"--r-safe must be a positive number, not {r_safe}")
    benchmarks = select_benchmarks(split)
    radii = parse_radii(sweep)
    models = load_models(checkpoints)
    records = evaluation_records(data, clips, fraction, seed)
    rows, per_clip = evaluate(models, records, benchmarks, r_safe, filter_commands, num_envs, num_threads,
                              quiet=quiet)
    written = write_results(rows, per_clip, out)
    if radii:
        from wbc.mlp_policy import is_world_model
        filtered = {k: m for k, m in models.items() if is_world_model(m)}   # the sweep is the filter's
        sweep_rows = []
        for r in radii:
            sweep_rows += evaluate(filtered, records, ["standard", "implausible"], r, True, num_envs,
                                   num_threads, quiet=quiet)[0]
        written += write_results(sweep_rows, {}, out, stem="sweep")[:2]
        written.append(sweep_plot(sweep_rows, Path(out) / "r_safe_sweep.png"))
        rows = rows + sweep_rows
    if not quiet:
        from rich.console import Console
        console = Console()
        console.width = max(console.width, 140)        # the table is wide; do not squash it in pipes
        console.print(results_table(rows))
        print_fn("wrote " + ", ".join(str(p) for p in written))
    return rows
