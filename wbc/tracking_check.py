"""Tracking evaluation: a policy's deterministic rollouts on chosen clips from fixed start frames.

    from wbc.tracking_check import evaluate_tracking
    m = evaluate_tracking(model, library, steps=100)    # {"mpkpe_mm": ..., "success": ..., ...}

Every clip gets `starts_per_clip` rollouts started at evenly spaced frames; each runs up to
`steps` control steps (fewer when the clip ends first) with the action mean (no exploration
noise), randomization and reset noise off, and failures that do not end the rollout
(``terminate_on_failure=False``): a robot that falls stays down and keeps being measured.
Reported over all the rollouts' frames:

* ``mpkpe_mm``: mean per-keypoint position error over the 14 tracked links (mm), against the
  reference re-anchored to the robot's anchor x, y and yaw (``wbc.rewards.body_position_error``);
  a fall counts with the error of the fallen robot, so staying up is part of tracking;
* ``success``: share of frames within the success thresholds. The report's success criterion
  (base/torso deviation beyond a threshold, or a fall) gives no figures; we take the failure
  termination rows of the env config as the thresholds: a frame is within them when no row has
  fired on it or on an earlier frame of its rollout.
"""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import torch

from wbc.config import EnvConfig
from wbc.data import MotionLibrary
from wbc.model import BehaviorWorldModel, TrackingPolicy


class FixedStarts:
    """Start sampler with the `AdaptiveSampler` interface that hands out (clip, frame) pairs in a
    fixed cycle: env resets are deterministic and cover every start."""

    def __init__(self, starts: list[tuple[int, int]]):
        self.starts = list(starts)
        self.next = 0

    def sample(self, rng, n: int) -> tuple[np.ndarray, np.ndarray]:
        idx = (self.next + np.arange(n)) % len(self.starts)
        self.next = int((self.next + n) % len(self.starts))
        pairs = np.array([self.starts[i] for i in idx], np.int64).reshape(n, 2)
        return pairs[:, 0], pairs[:, 1]

    def update(self, *args, **kwargs) -> None:
        pass

    def state_dict(self) -> dict:
        return {"next": self.next}

    def load_state_dict(self, d: dict) -> None:
        self.next = int(d["next"])


def evaluation_config(cfg: EnvConfig | None = None) -> EnvConfig:
    """The env config of an evaluation: the training config without randomization, reset noise
    or fallen starts (same rewards, terminations and simulation)."""
    return replace(cfg or EnvConfig(), randomize=False, reset_pos_noise=0.0, reset_yaw_noise=0.0,
                   reset_joint_noise=0.0, fall_prob=0.0, terminate_on_failure=False)


def evaluate_tracking(model: BehaviorWorldModel, library: MotionLibrary, steps: int = 100,
                      starts_per_clip: int = 2, cfg: EnvConfig | None = None,
                      num_threads: int = 1) -> dict:
    """Deterministic rollouts of `model` on every clip of `library` (see the module docstring).

    Returns ``mpkpe_mm``, ``success`` (share of frames) and ``frames`` (frames evaluated)."""
    policy = TrackingPolicy(copy.deepcopy(model), filter_commands=False, deterministic=True)

    return evaluate_actions(lambda env, obs: policy.act(obs.prop, obs.prev_action, obs.ref), library,
                            steps, starts_per_clip, cfg, num_threads,
                            on_reset=lambda env: policy.reset(num_envs=env.num_envs))


def evaluation_starts(library: MotionLibrary, starts_per_clip: int = 2) -> list[tuple[int, int]]:
    """The fixed (clip, frame) starts of an evaluation: `starts_per_clip` evenly spaced frames."""
    starts = []
    for c in range(library.num_clips):
        last = int(library.clip_length[c]) - 2
        for k in range(starts_per_clip):
            starts.append((c, int(round(last * k / starts_per_clip))))
    return starts


def evaluate_actions(act, library: MotionLibrary, steps: int = 100, starts_per_clip: int = 2,
                     cfg: EnvConfig | None = None, num_threads: int = 1, on_reset=None) -> dict:
    """The rollouts of `evaluate_tracking` with actions from ``act(env, obs) -> (N, 29)``
    (normalized actions; `env` is the evaluation `TrackingEnv`): a policy, or a scripted
    controller such as PD targets at the reference (`benchmarks/scripted_policies.py`);
    ``on_reset(env)`` runs once after the env's reset (a policy clears its cache there)."""
    from wbc.env import TrackingEnv
    if steps < 1 or starts_per_clip < 1:
        raise ValueError(f"steps ({steps}) and starts_per_clip ({starts_per_clip}) must be >= 1")
    starts = evaluation_starts(library, starts_per_clip)
    env = TrackingEnv(library, len(starts), evaluation_config(cfg), seed=0, num_threads=num_threads,
                      sampler=FixedStarts(starts))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        obs = env.reset()
        if on_reset is not None:
            on_reset(env)
        # frames each rollout runs: up to `steps`, or to its clip's end
        planned = np.array([min(steps, int(library.clip_length[c]) - 1 - f) for c, f in starts])
        running = np.ones(env.num_envs, bool)       # the clip has not ended
        within = np.ones(env.num_envs, bool)        # no failure row has fired yet
        error_sum, frames, ok_frames = 0.0, 0, 0
        for _ in range(steps):
            result = env.step(act(env, obs))
            fired = np.zeros(env.num_envs, bool)
            for value in result.info["terminations"].values():
                fired |= value
            within &= ~fired
            error_sum += float(result.info["mpkpe"][running].sum())
            frames += int(running.sum())
            ok_frames += int((running & within).sum())
            running &= ~result.truncated
            obs = result.obs
            if not running.any():
                break
        assert frames == planned.sum()
    finally:
        torch.set_num_threads(threads)
        env.close()
    return {"mpkpe_mm": 1000.0 * error_sum / frames, "success": ok_frames / frames, "frames": frames}


def reference_actions(env, gravity_compensation: bool = False) -> np.ndarray:
    """A scripted controller for `evaluate_actions` and the training env: the normalized actions
    whose PD targets are the joint positions of each env's next reference frame (the frame the
    step is scored against), i.e. a policy that holds the reference perfectly in joint space.

    `gravity_compensation` adds to each target the joint torque that holds the current state
    still, MuJoCo's bias force (gravity, Coriolis) minus the constraint force (contacts, joint
    limits) of the last step, divided by the joint's kp: the PD torque then also carries the
    robot's weight (the stance legs' share comes through the contacts). An oracle: it reads the
    simulator, nothing a policy observes."""
    lib, L = env.library, env.layout
    idx = lib.frame_index(env.clip, env.frame + 1)
    target = lib.qpos[idx][:, L.joint_qpos]
    if gravity_compensation:
        hold = np.stack([d.qfrc_bias[L.joint_dof] - d.qfrc_constraint[L.joint_dof] for d in env.datas])
        target = target + hold / L.gains["kp"]
    return (target - env.default_pose - env.joint_offset) / env.action_scale
