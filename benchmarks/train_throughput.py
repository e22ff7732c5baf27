"""Training throughput, one run: raw physics, env stepping, collection with the policy, training.

    python benchmarks/train_throughput.py --preset paper --num-envs 64 --threads 2

Figures (all in control steps = samples per second, 50 Hz control, 4 physics substeps):

* raw physics   mj_step of every env's MjData in a thread pool, divided by the decimation;
* env           TrackingEnv.step with random actions (physics + observations + rewards + resets);
* collection    the rollout loop of training: policy step with KV cache + env.step + storage;
* training      end-to-end: collection plus the PPO update, samples per second of wall time;

and the ratio collection / raw physics (target >= 50%).
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np
import torch

from terrainforge.dataset import ClipRecord
from wbc.config import preset
from wbc.data import MotionLibrary
from wbc.env import TrackingEnv
from wbc.train import Trainer


def standing_library(seconds: float = 30.0) -> MotionLibrary:
    q = np.zeros((int(seconds * 50), 36), np.float32)
    q[:, 2], q[:, 3] = 0.793, 1.0
    return MotionLibrary.from_records([ClipRecord("stand", "stand", q, 0.0, "none")])


def raw_physics(env: TrackingEnv, steps: int, threads: int) -> float:
    chunks = [c for c in np.array_split(np.arange(env.num_envs), threads) if len(c)]

    def work(ids):
        for _ in range(steps):
            for i in ids:
                mujoco.mj_step(env.models[i], env.datas[i])

    t = time.perf_counter()
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(work, chunks))
    return env.num_envs * steps / (time.perf_counter() - t)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="paper")
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=3, help="training iterations to time")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = preset(args.preset, num_envs=args.num_envs, num_threads=args.threads)
    env = TrackingEnv(standing_library(), args.num_envs, seed=0, num_threads=args.threads)
    env.reset()
    decimation = env.cfg.decimation

    physics = raw_physics(env, 50 * decimation, args.threads) / decimation
    env.reset()
    rng = np.random.default_rng(0)
    t = time.perf_counter()
    steps = 48
    for _ in range(steps):
        env.step(rng.normal(0.0, 0.1, (args.num_envs, 29)))
    env_rate = args.num_envs * steps / (time.perf_counter() - t)

    trainer = Trainer(env, cfg, out_dir=None, quiet=True)
    trainer.collect()                                            # warm-up
    collect, train = [], []
    for _ in range(args.iterations):
        stats = trainer.iterate()
        collect.append(stats["collect/steps_per_s"])
        train.append(stats["perf/samples_per_s"])
        update_s = stats["update/seconds"]
    env.close()
    collect_rate, train_rate = float(np.median(collect)), float(np.median(train))
    print(f"preset {args.preset} ({trainer.model.policy_parameters() / 1e6:.2f}M policy parameters), "
          f"{args.num_envs} envs, {args.threads} threads, {cfg.ppo.num_steps} steps per iteration")
    print(f"raw physics        {physics:9.0f} control steps/s  ({physics * decimation:.0f} physics steps/s)")
    print(f"env.step           {env_rate:9.0f} control steps/s  ({env_rate / physics:.0%} of raw physics)")
    print(f"collection         {collect_rate:9.0f} samples/s        ({collect_rate / physics:.0%} of raw physics, "
          f"{collect_rate / env_rate:.0%} of env.step)")
    print(f"training (e2e)     {train_rate:9.0f} samples/s        (update {update_s:.2f} s per iteration)")
    ratio = collect_rate / physics
    print(f"collection / raw physics = {ratio:.2f}  (target >= 0.50: {'met' if ratio >= 0.5 else 'NOT met'})")


if __name__ == "__main__":
    main()
