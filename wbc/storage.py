"""Rollout storage for sequence PPO: batch-first (env, time) tensors plus the KV prefix.

Every tensor is laid out ``(num_envs, num_steps, ...)`` so that a minibatch is a set of envs with
their whole segments. ``prop`` and ``ref`` keep one extra frame (index ``num_steps``: the
observation after the last step) for the next-step targets of the world-model losses. The KV
cache at rollout start (`prefix`, detached) lets the update recompute every segment under the
same attention context as collection.
"""

from __future__ import annotations

import torch

from wbc.config import ModelConfig
from wbc.model import KVCache


def gae(rewards: torch.Tensor, values: torch.Tensor, dones: torch.Tensor, last_values: torch.Tensor,
        gamma: float = 0.99, lam: float = 0.95) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalized advantage estimation over (N, T) tensors; returns (advantages, returns).

    `dones` (terminated or truncated) cut the bootstrap; time-outs are expected to carry their
    bootstrap in the reward already (r += gamma * V(s) on truncation).
    """
    n, t = rewards.shape
    adv = torch.zeros_like(rewards)
    running = torch.zeros(n, dtype=rewards.dtype)
    for i in reversed(range(t)):
        next_v = last_values if i == t - 1 else values[:, i + 1]
        alive = 1.0 - dones[:, i].float()
        delta = rewards[:, i] + gamma * next_v * alive - values[:, i]
        running = delta + gamma * lam * alive * running
        adv[:, i] = running
    return adv, adv + values


class RolloutStorage:
    """Fixed-size buffer of one rollout of `num_steps` steps for `num_envs` envs."""

    def __init__(self, num_envs: int, num_steps: int, cfg: ModelConfig):
        n, t = num_envs, num_steps
        self.num_envs, self.num_steps = n, t
        z = lambda *s, dtype=torch.float32: torch.zeros(*s, dtype=dtype)  # noqa: E731
        self.prop = z(n, t + 1, cfg.prop_dim)          # normalized, +1: next-step target
        self.ref = z(n, t + 1, cfg.ref_dim)            # normalized noisy reference, +1
        self.ref_clean = z(n, t, cfg.ref_dim)          # normalized clean reference (recon target)
        self.prev_action = z(n, t, cfg.action_dim)
        self.critic = z(n, t, cfg.critic_dim)          # normalized privileged observation
        self.actions = z(n, t, cfg.action_dim)
        self.action_mean = z(n, t, cfg.action_dim)
        self.action_std = z(n, t, cfg.action_dim)
        self.log_probs = z(n, t)
        self.values = z(n, t)
        self.rewards = z(n, t)
        self.dones = z(n, t, dtype=torch.bool)         # terminated or truncated after this step
        self.episode_start = z(n, t, dtype=torch.bool)  # this frame begins an episode mid-segment
        self.positions = z(n, t, dtype=torch.long)     # frame index within its episode
        self.advantages = z(n, t)
        self.returns = z(n, t)
        self.prefix: KVCache | None = None
        self.step = 0

    def start(self, cache: KVCache) -> None:
        """Begin a rollout: save the (detached) KV cache as every env's prefix."""
        self.prefix = cache.clone()
        self.step = 0

    def add(self, envs: slice = slice(None), step: int | None = None, **fields: torch.Tensor) -> None:
        """Store the per-env tensors of the current step (names as the attributes); `envs` and
        `step` select a group of envs and its own step (split-batch collection)."""
        t = self.step if step is None else step
        for name, value in fields.items():
            getattr(self, name)[envs, t] = value

    def advance(self) -> None:
        self.step += 1

    def finish(self, last_prop: torch.Tensor, last_ref: torch.Tensor, last_values: torch.Tensor,
               gamma: float, lam: float, normalize_advantages: bool = True) -> None:
        """Store the observation after the last step and compute advantages and returns."""
        assert self.step == self.num_steps, "rollout not complete"
        self.prop[:, -1] = last_prop
        self.ref[:, -1] = last_ref
        self.advantages, self.returns = gae(self.rewards, self.values, self.dones, last_values,
                                            gamma, lam)
        if normalize_advantages:
            a = self.advantages
            self.advantages = (a - a.mean()) / (a.std() + 1e-8)

    def minibatch(self, envs: torch.Tensor) -> dict:
        """Whole segments of the selected envs, plus their prefix."""
        names = ("prop", "ref", "ref_clean", "prev_action", "critic", "actions", "action_mean",
                 "action_std", "log_probs", "values", "rewards", "dones", "episode_start",
                 "positions", "advantages", "returns")
        batch = {name: getattr(self, name)[envs] for name in names}
        batch["prefix"] = self.prefix.select(envs)
        return batch

    def minibatches(self, num_minibatches: int, generator: torch.Generator):
        """Random split of the envs (not of time steps) into `num_minibatches` groups."""
        perm = torch.randperm(self.num_envs, generator=generator)
        for envs in torch.chunk(perm, num_minibatches):
            yield self.minibatch(envs)
