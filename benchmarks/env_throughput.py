"""Env throughput: raw physics steps/s (mj_step of the N datas, no observations, no policy) and
env control steps/s (TrackingEnv.step: physics x4 + observations + rewards + resets), one run.

    python benchmarks/env_throughput.py --num-envs 64 --threads 2 --steps 200
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from terrainforge.dataset import ClipRecord, Primitive
from wbc.config import EnvConfig
from wbc.data import MotionLibrary
from wbc.env import TrackingEnv
from wbc.robot_sim import default_joint_pose


def library() -> MotionLibrary:
    def clip(cid, frames, prims=(), z=0.76):
        q = np.zeros((frames, 36), np.float32)
        q[:, 2], q[:, 3], q[:, 7:] = z, 1.0, default_joint_pose()
        return ClipRecord(cid, cid, q, 0.0, "box" if prims else "none", tuple(prims))
    box = Primitive(center=np.array([0.0, 0.0, 0.1]), half_size=np.array([1.0, 1.0, 0.1]), quat=np.array([1.0, 0, 0, 0]))
    return MotionLibrary.from_records([clip("flat", 1500), clip("box", 1500, [box], z=0.96)])


def raw_physics(env: TrackingEnv, steps: int, threads: int) -> float:
    """Physics steps per second summed over envs (200 Hz substeps), thread pool, PD holding pose."""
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
    ap = argparse.ArgumentParser()
    ap.add_argument("--num-envs", type=int, default=64)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=200, help="control steps for the env figure")
    args = ap.parse_args()
    env = TrackingEnv(library(), args.num_envs, EnvConfig(), seed=0, num_threads=args.threads)
    env.reset()
    rng = np.random.default_rng(0)
    env.step(np.zeros((args.num_envs, 29)))
    t = time.perf_counter()
    for _ in range(args.steps):
        env.step(rng.normal(0.0, 0.1, (args.num_envs, 29)))
    env_rate = args.num_envs * args.steps / (time.perf_counter() - t)
    env.reset()
    phys_rate = raw_physics(env, args.steps * env.cfg.decimation, args.threads)
    print(f"num_envs={args.num_envs} threads={args.threads}")
    print(f"raw physics: {phys_rate:,.0f} mj_step/s ({phys_rate / env.cfg.decimation:,.0f} control-step equivalents/s)")
    print(f"env control: {env_rate:,.0f} env steps/s (physics share {env_rate * env.cfg.decimation / phys_rate:.0%})")
    env.close()


if __name__ == "__main__":
    main()
