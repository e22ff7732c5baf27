"""Training throughput, one run: raw physics, env stepping, collection with the policy, training.

    python benchmarks/train_throughput.py --preset paper --num-envs 64 --threads 2

Figures (all in control steps = samples per second, 50 Hz control, 4 physics substeps):

* raw physics   mj_step of every env's MjData in a thread pool, divided by the decimation;
* env           TrackingEnv.step with random actions (physics + observations + rewards + resets);
* collection    the rollout loop of training (`Trainer.collect`: policy step with KV cache +
                env step + storage), with the run's `--env-groups` (default 1: whole batch);
* split-batch   the same loop with the other grouping (2 groups when --env-groups is 1):
                the policy of group k + 1 runs while group k's physics does;
* training      end-to-end: collection plus the PPO update, samples per second of wall time;

and the ratio collection / raw physics (target >= 50%).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace

import numpy as np
import torch

from terrainforge.dataset import ClipRecord
from wbc.config import preset
from wbc.data import MotionLibrary
from wbc.env import TrackingEnv
from wbc.train import Trainer

from env_throughput import raw_physics  # noqa: E402  (same folder: one raw-physics ceiling for both)


def standing_library(seconds: float = 30.0) -> MotionLibrary:
    q = np.zeros((int(seconds * 50), 36), np.float32)
    q[:, 2], q[:, 3] = 0.793, 1.0
    return MotionLibrary.from_records([ClipRecord("stand", "stand", q, 0.0, "none")])


def policy_step(trainer: Trainer, obs, steps: int) -> float:
    """Seconds per batched policy step (ppo.act + process_step on a fixed observation, no env)."""
    from wbc.env import StepResult
    n = trainer.env.num_envs
    result = StepResult(obs=obs, reward=np.zeros(n, np.float32), terminated=np.zeros(n, bool),
                        truncated=np.zeros(n, bool))
    ppo = trainer.ppo
    ppo.start_rollout()
    threads = torch.get_num_threads()
    torch.set_num_threads(trainer.cfg.collect_torch_threads)      # as in Trainer.collect
    t = time.perf_counter()
    for _ in range(steps):
        ppo.act(obs)
        ppo.process_step(result)
    seconds = (time.perf_counter() - t) / steps
    torch.set_num_threads(threads)
    return seconds


def spread(values) -> str:
    v = np.asarray(values, float)
    return f"{np.median(v):9.0f}  [{v.min():.0f}-{v.max():.0f}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3,
                    help="interleaved rounds of raw physics / env.step / collection (median [min-max])")
    ap.add_argument("--iterations", type=int, default=2, help="training iterations to time")
    ap.add_argument("--env-groups", type=int, default=1, help="split-batch groups of collection (1 = off)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = replace(preset(args.preset, num_envs=args.num_envs, num_threads=args.threads),
                  env_groups=args.env_groups)
    env = TrackingEnv(standing_library(), args.num_envs, seed=0, num_threads=args.threads)
    obs = env.reset()
    decimation = env.cfg.decimation
    trainer = Trainer(env, cfg, out_dir=None, quiet=True)
    trainer.collect()                                            # warm-up
    policy_s = policy_step(trainer, obs, cfg.ppo.num_steps)
    trainer.obs = None                                           # collection restarts from a reset
    rng = np.random.default_rng(0)
    main_cfg = trainer.cfg
    alt_cfg = replace(main_cfg, env_groups=2 if main_cfg.env_groups == 1 else 1)
    physics, env_rate, collect, whole, ratio = [], [], [], [], []
    for _ in range(args.rounds):                  # interleaved, so that load changes hit all figures
        env.reset()
        p = raw_physics(env, 24 * decimation, args.threads) / decimation
        env.reset()
        t = time.perf_counter()
        for _ in range(24):
            env.step(rng.normal(0.0, 0.1, (args.num_envs, 29)))
        e = args.num_envs * 24 / (time.perf_counter() - t)
        trainer.cfg = alt_cfg
        w = trainer.collect()["collect/steps_per_s"]
        trainer.cfg = main_cfg
        c = trainer.collect()["collect/steps_per_s"]
        physics.append(p); env_rate.append(e); collect.append(c); whole.append(w); ratio.append(c / p)
    train = []
    for _ in range(args.iterations):
        stats = trainer.iterate()
        train.append(stats["perf/samples_per_s"])
        update_s = stats["update/seconds"]
    env.close()
    print(f"preset {args.preset} ({trainer.model.policy_parameters() / 1e6:.2f}M policy parameters), "
          f"{args.num_envs} envs, {args.threads} threads, {cfg.ppo.num_steps} steps per iteration, "
          f"{args.rounds} rounds: median [min-max]")
    print(f"raw physics        {spread(physics)} control steps/s")
    print(f"env.step           {spread(env_rate)} control steps/s  "
          f"({np.median(np.divide(env_rate, physics)):.0%} of raw physics)")
    print(f"collection         {spread(collect)} samples/s        "
          f"({np.median(np.divide(collect, env_rate)):.0%} of env.step; env_groups = {main_cfg.env_groups})")
    print(f"  other grouping   {spread(whole)} samples/s        "
          f"({np.median(np.divide(whole, physics)):.0%} of raw physics; env_groups = {alt_cfg.env_groups})")
    print(f"policy step        {policy_s * 1e3:9.1f} ms per batched step (act + process_step, {args.num_envs} envs)")
    print(f"training (e2e)     {spread(train)} samples/s        (update {update_s:.2f} s per iteration)")
    r = np.asarray(ratio)
    print(f"collection / raw physics = {np.median(r):.2f} [{r.min():.2f}-{r.max():.2f}]  "
          f"(target >= 0.50: {'met' if np.median(r) >= 0.5 else 'NOT met'})")


if __name__ == "__main__":
    main()
