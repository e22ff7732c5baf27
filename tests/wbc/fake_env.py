"""A tiny stand-in for `wbc.env.TrackingEnv` with the same interface, for fast trainer tests.

Observations are smooth functions of the episode phase plus seeded noise; the reward is ``-mean((action - target) ** 2)`` with a fixed
per-dimension target (also written into the first 29 reference entries), so a working PPO learns
to output the target. Episodes end on a time-out (`episode_length`) or, with probability
`terminate_prob` per step, on a failure.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from wbc.layout import ACTION_DIM, CRITIC, PROP, REF_DIM


@dataclass
class Observations:
    prop: np.ndarray
    prev_action: np.ndarray
    ref: np.ndarray
    ref_clean: np.ndarray
    critic: np.ndarray


@dataclass
class StepResult:
    obs: Observations
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    info: dict = field(default_factory=dict)


class FakeTrackingEnv:
    num_actions, prop_dim, ref_dim, critic_dim = ACTION_DIM, PROP.size, REF_DIM, CRITIC.size
    resumes_episodes = True       # state_dict holds the whole episode state: resume is exact

    def __init__(self, library=None, num_envs: int = 8, cfg=None, seed: int = 0, num_threads: int = 1,
                 episode_length: int = 40, terminate_prob: float = 0.01):
        self.library, self.cfg = library, cfg
        self.num_envs = num_envs
        self.episode_length, self.terminate_prob = episode_length, terminate_prob
        self.target = np.linspace(-0.5, 0.5, self.num_actions).astype(np.float32)
        self.rng = np.random.default_rng(seed)
        self.time = np.zeros(num_envs, np.int64)
        self.returns = np.zeros(num_envs, np.float64)
        self.prev_action = np.zeros((num_envs, self.num_actions), np.float32)
        self.num_steps = 0

    def _obs(self) -> Observations:
        n = self.num_envs
        r = self.rng
        phase = (self.time / self.episode_length).astype(np.float32)[:, None]
        ref_clean = np.zeros((n, self.ref_dim), np.float32)
        ref_clean[:, :self.num_actions] = self.target
        ref_clean[:, self.num_actions:] = np.sin(phase * np.arange(1, self.ref_dim - self.num_actions + 1))
        ref = ref_clean + 0.05 * r.standard_normal(ref_clean.shape).astype(np.float32)
        prop = 0.1 * r.standard_normal((n, self.prop_dim)).astype(np.float32)
        prop[:, :self.num_actions] += self.prev_action
        critic = np.zeros((n, self.critic_dim), np.float32)
        critic[:, 0] = phase[:, 0]
        critic[:, 1:1 + self.prop_dim] = prop
        return Observations(prop, self.prev_action.copy(), ref, ref_clean, critic)

    def reset(self) -> Observations:
        self.time[:] = 0
        self.returns[:] = 0
        self.prev_action[:] = 0
        return self._obs()

    def step(self, actions: np.ndarray) -> StepResult:
        actions = np.asarray(actions, np.float32)
        assert actions.shape == (self.num_envs, self.num_actions)
        reward = -np.mean((actions - self.target) ** 2, axis=1).astype(np.float32)
        self.time += 1
        self.returns += reward
        self.num_steps += 1
        terminated = self.rng.random(self.num_envs) < self.terminate_prob
        truncated = (self.time >= self.episode_length) & ~terminated
        done = terminated | truncated
        info = {"reward_terms": {"target": reward.copy()},
                "episode": {"return": self.returns[done].tolist(), "length": self.time[done].tolist()}}
        self.prev_action = actions.copy()
        self.time[done] = 0
        self.returns[done] = 0
        self.prev_action[done] = 0
        return StepResult(self._obs(), reward, terminated, truncated, info)

    def state_dict(self) -> dict:
        return {"rng": self.rng.bit_generator.state, "time": self.time.copy(),
                "returns": self.returns.copy(), "prev_action": self.prev_action.copy(),
                "num_steps": self.num_steps}

    def load_state_dict(self, d: dict) -> None:
        self.rng.bit_generator.state = d["rng"]
        self.time, self.returns = d["time"].copy(), d["returns"].copy()
        self.prev_action, self.num_steps = d["prev_action"].copy(), d["num_steps"]
