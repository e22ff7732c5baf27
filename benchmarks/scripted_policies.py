"""How long do scripted controllers survive in the tracking env? The floor under the learning benchmark.

    python benchmarks/scripted_policies.py            # ~3 min on 2 cores

Same clips as `benchmarks/learning.py` (three flat G1 Moves clips, `step_up_box`; annotated
into `--out`). Three controllers that need no learning (`wbc.tracking_check.reference_actions`):

* ``zero``: action 0, PD targets at the default pose (what an untrained policy's mean does);
* ``reference``: PD targets at the next reference frame's joint positions (perfect joint-space
  imitation, no feedback);
* ``reference + gravity``: the same plus MuJoCo's bias force / kp on every joint (an oracle that
  reads the simulator: the PD torque carries the weight, so joints no longer sag).

Printed: (1) in the training env (randomization on, fallen starts off), 32 envs, the mean
episode length and the causes that ended the episodes; (2) the learning benchmark's evaluation
(`wbc.tracking_check.evaluate_actions`: fixed starts, no randomization, 2 s) MPKPE and share of
frames within the thresholds, and the MPKPE that the benchmark's 30 % criterion asks a trained
policy for; (3) under reference targets, how far the wrists (the end effectors whose
`ee_height` row ends most episodes) have dropped below the reference and which part of the
body it comes from: restoring the reference root pose (pelvis height and tilt), the waist
joints or the arm joints in the robot's forward kinematics, one part at a time.
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

CONTROLLERS = ("zero", "reference", "reference + gravity")


def actions(name: str, env) -> np.ndarray:
    from wbc.tracking_check import reference_actions
    if name == "zero":
        return np.zeros((env.num_envs, env.num_actions))
    return reference_actions(env, gravity_compensation=name.endswith("gravity"))


def training_env_lengths(lib, steps: int, threads: int) -> dict:
    from wbc.config import EnvConfig
    from wbc.env import TrackingEnv
    out = {}
    for name in CONTROLLERS:
        env = TrackingEnv(lib, 32, EnvConfig(fall_prob=0.0), seed=0, num_threads=threads)
        env.reset()
        lengths, causes = [], Counter()
        for _ in range(steps):
            episode = env.step(actions(name, env)).info.get("episode")
            if episode is not None:
                lengths += list(episode["length"])
                causes.update(str(c) for c in episode["cause"])
        env.close()
        out[name] = (float(np.mean(lengths)), len(lengths), dict(causes.most_common()))
    return out


def wrist_drop(lib, threads: int, at=(10, 20)) -> dict:
    """Mean wrist height error (reference - robot, m) under reference targets at steps `at`, and
    how much of it restoring each part of the reference pose removes."""
    import mujoco

    from terrainforge.robot import load_robot
    from wbc.env import TrackingEnv
    from wbc.layout import TRACKED_BODIES
    from wbc.rewards import WRISTS
    from wbc.tracking_check import FixedStarts, evaluation_config, reference_actions
    starts = [(c, int(f)) for c in range(lib.num_clips) for f in np.linspace(0, lib.clip_length[c] - 60, 4)]
    env = TrackingEnv(lib, len(starts), evaluation_config(), seed=0, num_threads=threads,
                      sampler=FixedStarts(starts))
    env.reset()
    model = load_robot(None)
    data = mujoco.MjData(model)
    wrists = [model.body(TRACKED_BODIES[i]).id for i in WRISTS]
    qadr = env.layout.joint_qpos
    parts = {"root pose": list(range(2, 7)), "waist joints": list(qadr[12:15]), "arm joints": list(qadr[15:29])}

    def wrist_z(q):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        return data.xpos[wrists, 2].mean()

    out = {}
    for step in range(1, max(at) + 1):
        env.step(reference_actions(env))
        if step in at:
            idx = lib.frame_index(env.clip, env.frame)
            rows = []
            for i in range(env.num_envs):
                ref, sim = lib.qpos[idx[i]], env.buf["qpos"][i]
                row = [wrist_z(ref) - wrist_z(sim)]
                for cols in parts.values():
                    q = sim.copy()
                    q[cols] = ref[cols]
                    row.append(wrist_z(q) - wrist_z(sim))
                rows.append(row)
            out[step] = dict(zip(["total"] + list(parts), np.mean(rows, axis=0)))
    env.close()
    return out


def main(argv=None) -> int:
    import learning
    from wbc.data import MotionLibrary
    from wbc.tracking_check import evaluate_actions
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=150, help="control steps per controller in the training env")
    p.add_argument("--eval-steps", type=int, default=100, help="as benchmarks/learning.py --quick")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default=str(ROOT / "runs" / "scripted_policies"))
    args = p.parse_args(argv)
    if not (learning.MOTIONS / "g1_moves").is_dir():
        print(f"skipped: the real clips are not at {learning.MOTIONS / 'g1_moves'}")
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    train_records, _ = learning.annotate(out)
    lib = MotionLibrary.from_records(train_records)
    print(f"clips: {[c.clip_id for c in lib.clips]}")
    print(f"\n(1) training env (randomization on, fallen starts off), 32 envs, {args.steps} steps")
    for name, (length, n, causes) in training_env_lengths(lib, args.steps, args.threads).items():
        print(f"  {name:20s} mean episode length {length:5.1f} steps ({n} episodes), ended by {causes}")
    print(f"\n(2) the learning benchmark's evaluation ({args.eval_steps} steps, 2 fixed starts per clip)")
    evals = {name: evaluate_actions(lambda env, obs, name=name: actions(name, env), lib,
                                    steps=args.eval_steps, num_threads=args.threads) for name in CONTROLLERS}
    for name, m in evals.items():
        print(f"  {name:20s} MPKPE {m['mpkpe_mm']:5.0f} mm   frames within thresholds {m['success']:.3f}")
    print(f"  the 30 % criterion from an untrained policy (~ zero) asks for MPKPE <= "
          f"{0.7 * evals['zero']['mpkpe_mm']:.0f} mm")
    print("\n(3) wrist drop below the reference under reference targets (mean over starts, mm), and what "
          "restoring each part of the reference pose removes of it")
    for step, parts in wrist_drop(lib, args.threads).items():
        print(f"  after {step:2d} steps: " + ", ".join(f"{k} {1000 * v:.0f}" for k, v in parts.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
