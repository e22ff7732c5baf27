"""Does `wbc train` learn to track? Tiny preset on real clips, tracking error per iteration.

    python benchmarks/learning.py --quick        # < 10 min on 2 cores; verdict on the last line
    python benchmarks/learning.py                # the full run (~15 min on 2 cores)

Training clips: three flat G1 Moves clips (../shared/data/motions/g1_moves, 60 fps) and one
terrain clip (examples/motions/step_up_box), all annotated with `terrainforge annotate` first;
held out: a fourth G1 Moves clip. Every `--eval-every` iterations the current policy is rolled
out deterministically (wbc.tracking_check: fixed starts, no randomization) on the training clips and on
the held-out clip: MPKPE over the 14 tracked links (mm) and the share of frames within the
success thresholds. Criteria (printed, exit status 1 when one fails):

* training-clip MPKPE of the last two evaluations at least 30 % below that of the first two;
* mean training episode length of the last tenth of the iterations above that of the first tenth,
  counting only episodes started in the reference pose: a fallen start (`EnvConfig.fall_prob`)
  that never rises lasts its whole recovery time (`recovery_seconds`, 250 steps), so a handful of
  them move the mean of the last 100 episodes by more than any change in tracking does;
* mean step reward of the last tenth positive.

Before training, two controllers that need no learning are evaluated the same way on the training
clips (`scripted_floor`; benchmarks/scripted_policies.py): PD targets at the reference, and the
same plus the oracle holding torque; the curves show them as horizontal lines.

Each iteration's line also shows the update's KL (`policy/update_kl`, what the adaptive learning
rate reacts to) and the shares of the episodes that ended in it by each cause (`env.end_causes`:
the failure rows, recovery time-out, clip end, time-out); `learning.csv` holds every share.
`--ppo FIELD=VALUE` (repeatable) overrides a `PPOConfig` field, e.g. ``--ppo desired_kl=0.02``.

Writes `<out>/learning.csv` (one row per iteration, evaluation columns where evaluated) and the
curves `<out>/learning.png` (copied to docs/learning.png, or docs/learning_quick.png with --quick,
when no --out is given).
"""

from __future__ import annotations

import argparse
import csv
import shutil
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

MOTIONS = ROOT.parent / "shared" / "data" / "motions"
FLAT_TRAIN = ("B_HandsUp", "M_ShortMove14", "M_ShortMove15")
FLAT_HELD_OUT = "M_ShortMove16"
TERRAIN_CLIP = ROOT / "examples" / "motions" / "step_up_box.npz"


def annotate(out: Path) -> tuple[list, list]:
    """Annotate the clips (once per output folder); (training records, held-out records)."""
    from terrainforge import commands
    from terrainforge.dataset import read_dataset, records_from_table
    flat, terrain = out / "g1_moves.parquet", out / "terrain.parquet"
    if not flat.exists():
        paths = [str(MOTIONS / "g1_moves" / f"{name}.csv") for name in FLAT_TRAIN + (FLAT_HELD_OUT,)]
        if commands.annotate(paths, str(flat), fps=60.0, quiet=True) != 0:
            raise SystemExit(f"error: terrainforge annotate failed on {MOTIONS / 'g1_moves'}")
    if not terrain.exists():
        if commands.annotate([str(TERRAIN_CLIP)], str(terrain), quiet=True) != 0:
            raise SystemExit(f"error: terrainforge annotate failed on {TERRAIN_CLIP}")
    records = records_from_table(read_dataset(flat))
    held = [r for r in records if r.clip_id.startswith(FLAT_HELD_OUT)]
    train = [r for r in records if not r.clip_id.startswith(FLAT_HELD_OUT)]
    train += records_from_table(read_dataset(terrain))
    if len(held) != 1 or len(train) != len(FLAT_TRAIN) + 1 or not any(r.primitives for r in train):
        raise SystemExit(f"error: expected {len(FLAT_TRAIN)} flat + 1 terrain training clips and 1 "
                         f"held-out clip, got {[r.clip_id for r in train]} / {[r.clip_id for r in held]}")
    return train, held


def run(args) -> int:
    from wbc.config import PPOConfig, parse_overrides, preset
    from wbc.data import MotionLibrary
    from wbc.env import TrackingEnv
    from wbc.tracking_check import evaluate_tracking
    from wbc.train import Trainer

    try:
        ppo_overrides = parse_overrides(args.ppo, PPOConfig)      # before the minute of annotation
    except ValueError as error:
        raise SystemExit(f"error: --ppo {error}") from None
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    train_records, held_records = annotate(out)
    train_lib = MotionLibrary.from_records(train_records)
    held_lib = MotionLibrary.from_records(held_records)
    cfg = preset("tiny", num_envs=args.envs, iterations=args.iterations, seed=args.seed,
                 num_threads=args.threads)
    if args.init_std is not None:
        cfg = replace(cfg, model=replace(cfg.model, init_noise_std=args.init_std))
    cfg = replace(cfg, ppo=replace(cfg.ppo, **ppo_overrides))
    env = TrackingEnv(train_lib, cfg.num_envs, cfg.env, seed=cfg.seed, num_threads=args.threads)
    trainer = Trainer(env, cfg, quiet=True)
    print(f"learning benchmark: tiny preset, {args.envs} envs, {args.iterations} iterations, "
          f"initial action std {cfg.model.init_noise_std}, PPO overrides {ppo_overrides or 'none'}, "
          f"training clips {[c.clip_id for c in train_lib.clips]}, held out {held_lib.clips[0].clip_id}",
          flush=True)

    def evaluate(iteration: int) -> dict:
        row = {}
        for name, lib in (("train", train_lib), ("held_out", held_lib)):
            m = evaluate_tracking(trainer.model, lib, steps=args.eval_steps, starts_per_clip=args.starts,
                                  cfg=cfg.env, num_threads=args.threads)
            row.update({f"{name}_mpkpe_mm": m["mpkpe_mm"], f"{name}_success": m["success"]})
        print(f"  eval @ {iteration:4d}: MPKPE train {row['train_mpkpe_mm']:6.1f} mm  held-out "
              f"{row['held_out_mpkpe_mm']:6.1f} mm | success train {row['train_success']:.3f}  held-out "
              f"{row['held_out_success']:.3f}", flush=True)
        return row

    scripted = scripted_floor(train_lib, args)
    rows = [{"iteration": 0, **evaluate(0)}]
    t0 = time.perf_counter()
    while trainer.iteration < args.iterations:
        stats = trainer.iterate()
        shares = end_shares(stats, env.end_causes)
        row = {"iteration": trainer.iteration, "seconds": time.perf_counter() - t0,
               "mean_step_reward": stats["reward/mean_step"],
               "episode_length": stats["episode/mean_length"],
               "episode_length_reference_start": stats["episode/mean_length_reference_start"],
               "learning_rate": stats["policy/learning_rate"], "action_std": stats["policy/action_std"],
               "update_kl": stats["policy/update_kl"],
               **{f"end_share/{k}": v for k, v in shares.items()}}
        top = ", ".join(f"{k} {v:.2f}" for k, v in sorted(shares.items(), key=lambda kv: -kv[1])[:3] if v > 0)
        print(f"iter {trainer.iteration:4d}  {row['seconds']:6.0f} s  reward/step {row['mean_step_reward']:+.4f}"
              f"  ep.len {row['episode_length']:5.1f} (ref. starts {row['episode_length_reference_start']:5.1f})"
              f"  lr {row['learning_rate']:.1e}  kl {row['update_kl']:.4f}  std {row['action_std']:.3f}"
              f"  ended by: {top or 'none'}", flush=True)
        if trainer.iteration % args.eval_every == 0 or trainer.iteration == args.iterations:
            row.update(evaluate(trainer.iteration))
        rows.append(row)
    env.close()
    _write_csv(out / "learning.csv", rows)
    png = _plot(out / "learning.png", rows, args, scripted)
    if png is not None and args.copy_to_docs:
        target = ROOT / "docs" / ("learning_quick.png" if args.quick else "learning.png")
        shutil.copyfile(png, target)
        print(f"curves: {target.relative_to(ROOT)}")
    return _verdict(rows, args)


def scripted_floor(lib, args) -> dict[str, float]:
    """Training-clip MPKPE (mm) of two controllers that need no learning, under the same
    evaluation (benchmarks/scripted_policies.py): PD targets at the reference, and the same plus
    the oracle holding torque (MuJoCo's bias minus constraint force, / kp)."""
    from wbc.tracking_check import evaluate_actions, reference_actions
    out = {}
    for name, gravity in (("reference targets", False), ("reference + holding torque (oracle)", True)):
        m = evaluate_actions(lambda env, obs, g=gravity: reference_actions(env, g), lib, steps=args.eval_steps,
                             starts_per_clip=args.starts, num_threads=args.threads)
        out[name] = m["mpkpe_mm"]
    print("  scripted controllers, training clips: " + ", ".join(f"{k} {v:.0f} mm" for k, v in out.items()),
          flush=True)
    return out


def end_shares(stats: dict, causes) -> dict[str, float]:
    """{cause: share of this iteration's ended episodes} over `causes` (0 where none ended)."""
    counts = {c: float(stats.get(f"episode_end/{c}", 0.0)) for c in causes}
    total = sum(counts.values())
    return {c: (n / total if total else 0.0) for c, n in counts.items()}


def _verdict(rows: list[dict], args) -> int:
    evals = [r for r in rows if "train_mpkpe_mm" in r]
    train_rows = [r for r in rows if "episode_length" in r]
    tenth = max(1, len(train_rows) // 10)
    first_mpkpe = np.mean([r["train_mpkpe_mm"] for r in evals[:2]])
    last_mpkpe = np.mean([r["train_mpkpe_mm"] for r in evals[-2:]])
    len_early = np.nanmean([r["episode_length_reference_start"] for r in train_rows[:tenth]])
    len_late = np.nanmean([r["episode_length_reference_start"] for r in train_rows[-tenth:]])
    reward_late = np.mean([r["mean_step_reward"] for r in train_rows[-tenth:]])
    drop = 1.0 - last_mpkpe / first_mpkpe
    checks = {
        f"MPKPE down {100 * drop:.0f}% ({first_mpkpe:.0f} -> {last_mpkpe:.0f} mm, need >= 30%)": drop >= 0.30,
        f"episode length up ({len_early:.1f} -> {len_late:.1f} steps, reference-pose starts)": len_late > len_early,
        f"mean step reward positive ({reward_late:+.4f})": reward_late > 0,
    }
    held = [r["held_out_mpkpe_mm"] for r in evals]
    succ = [r["train_success"] for r in evals]
    print(f"held-out MPKPE {held[0]:.0f} -> {held[-1]:.0f} mm; training-clip success share "
          f"{succ[0]:.3f} -> {succ[-1]:.3f}")
    for text, ok in checks.items():
        print(f"  {'ok  ' if ok else 'FAIL'} {text}")
    passed = all(checks.values())
    label = "quick" if args.quick else "full"
    print(f"{'PASS' if passed else 'FAIL'} ({label}): " + "; ".join(checks))
    return 0 if passed else 1


def _write_csv(path: Path, rows: list[dict]) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys)
        writer.writeheader()
        writer.writerows(rows)


def _plot(path: Path, rows: list[dict], args, scripted: dict | None = None) -> Path | None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("note: matplotlib is not installed; no curves (pip install matplotlib)")
        return None
    evals = [r for r in rows if "train_mpkpe_mm" in r]
    train_rows = [r for r in rows if "episode_length" in r]
    it_e = [r["iteration"] for r in evals]
    it_t = [r["iteration"] for r in train_rows]
    fig, ax = plt.subplots(2, 2, figsize=(10, 7))
    ax[0, 0].plot(it_e, [r["train_mpkpe_mm"] for r in evals], "o-", label="training clips")
    ax[0, 0].plot(it_e, [r["held_out_mpkpe_mm"] for r in evals], "s--", label="held-out clip")
    for (name, value), style in zip((scripted or {}).items(), (":", "-.")):
        ax[0, 0].axhline(value, color="gray", ls=style, lw=1, label=f"{name}, training clips")
    if evals:
        first = np.mean([r["train_mpkpe_mm"] for r in evals[:2]])
        ax[0, 0].axhline(0.7 * first, color="red", ls="--", lw=1, label="criterion: 30 % below the first two")
    ax[0, 0].set_ylabel("MPKPE, 14 tracked links (mm)")
    ax[0, 0].legend(fontsize=7, loc="center right")
    ax[0, 1].plot(it_e, [r["train_success"] for r in evals], "o-", label="training clips")
    ax[0, 1].plot(it_e, [r["held_out_success"] for r in evals], "s--", label="held-out clip")
    ax[0, 1].set_ylabel("share of frames within thresholds")
    ax[0, 1].legend()
    ax[1, 0].plot(it_t, [r["episode_length"] for r in train_rows], label="all starts")
    ax[1, 0].plot(it_t, [r["episode_length_reference_start"] for r in train_rows], label="reference-pose starts")
    ax[1, 0].set_ylabel("training episode length (steps, last 100)")
    ax[1, 0].legend()
    ax[1, 1].plot(it_t, [r["mean_step_reward"] for r in train_rows])
    ax[1, 1].axhline(0.0, color="k", lw=0.5)
    ax[1, 1].set_ylabel("mean step reward")
    for a in ax.ravel():
        a.set_xlabel("PPO iteration")
        a.grid(alpha=0.3)
    fig.suptitle(f"wbc train, tiny preset, {args.envs} envs ({'--quick' if args.quick else 'full'} run, "
                 f"{time.strftime('%Y-%m-%d')})")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="smaller run, same criteria (< 10 min on 2 cores)")
    p.add_argument("--envs", type=int, default=None)
    p.add_argument("--iterations", type=int, default=None)
    p.add_argument("--eval-every", type=int, default=None)
    p.add_argument("--eval-steps", type=int, default=None, help="control steps per evaluation rollout")
    p.add_argument("--starts", type=int, default=2, help="evaluation start frames per clip")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--init-std", type=float, default=None, help="initial action std (default: the model's 1.0)")
    p.add_argument("--ppo", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a PPOConfig field (repeatable), e.g. desired_kl=0.02")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    quick = {"envs": 32, "iterations": 400, "eval_every": 40, "eval_steps": 100}
    full = {"envs": 64, "iterations": 500, "eval_every": 50, "eval_steps": 150}
    for k, v in (quick if args.quick else full).items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    args.copy_to_docs = args.out is None           # a run into its own --out leaves docs/ alone
    if args.out is None:
        args.out = str(ROOT / "runs" / ("learning_quick" if args.quick else "learning"))
    if not (MOTIONS / "g1_moves").is_dir():
        print(f"skipped: the real clips are not at {MOTIONS / 'g1_moves'} (see the project's data notes)")
        return 2
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
