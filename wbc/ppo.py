"""PPO for the behaviour world model (rsl_rl-style, with KV-cache sequence recomputation).

Collection runs the model frame by frame over a per-layer KV cache (`act` / `process_step`).
The update recomputes each env's whole segment in one pass (`BehaviorWorldModel.core_sequence`)
attached to the detached KV prefix saved at rollout start, under a same-episode causal
sliding-window mask, so that before the first gradient step the recomputed log-probabilities
equal those of the rollout. Minibatches are sets of envs, never slices of time.

The plain MLP actor (`wbc.mlp_policy.MLPPolicy`, the "w/o BWM" ablation) trains with the same
recipe: its actions come from the current observation alone, its cache has zero layers and the
world-model terms are zero.

Loss = surrogate + c_v * clipped value loss - c_e * entropy
       + 0.01 recon + 1.0 cycle + 0.02 state + 0.01 behaviour    (weights in PPOConfig)
"""

from __future__ import annotations

import copy
import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from wbc.config import PPOConfig
from wbc.mlp_policy import cache_config, is_world_model
from wbc.model import BehaviorWorldModel, Critic, KVCache, gmm_log_prob
from wbc.storage import RolloutStorage


def gaussian_log_prob(x, mean, std) -> torch.Tensor:
    return (-0.5 * ((x - mean) / std) ** 2 - torch.log(std) - 0.5 * math.log(2 * math.pi)).sum(-1)


def gaussian_entropy(std) -> torch.Tensor:
    return (0.5 + 0.5 * math.log(2 * math.pi) + torch.log(std)).sum(-1)


def gaussian_kl(mean_old, std_old, mean_new, std_new) -> torch.Tensor:
    """KL(old || new) of diagonal Gaussians, summed over action dims."""
    return (torch.log(std_new / std_old)
            + (std_old ** 2 + (mean_old - mean_new) ** 2) / (2.0 * std_new ** 2) - 0.5).sum(-1)


def _masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mask = mask.float()
    return (x * mask).sum() / mask.sum().clamp_min(1.0)


class PPO:
    """One learner: collection with the KV cache, GAE, and the clipped sequence update."""

    def __init__(self, model: BehaviorWorldModel, critic: Critic, num_envs: int,
                 cfg: PPOConfig | None = None, generator: torch.Generator | None = None,
                 device: str | torch.device = "cpu"):
        self.model, self.critic = model, critic
        self.cfg = cfg = cfg or PPOConfig()
        self.num_envs = num_envs
        self.generator = generator or torch.Generator().manual_seed(0)
        self.learning_rate = cfg.learning_rate
        # Collection always runs the CPU model next to CPU MuJoCo. On another device the update
        # trains a copy there (the learner), synchronized with the CPU model around each update;
        # on the CPU the learner is the model itself.
        self.device = torch.device(device)
        if self.device.type == "cpu":
            self.learner, self.learner_critic = model, critic
        else:
            self.learner = copy.deepcopy(model).to(self.device)
            self.learner_critic = copy.deepcopy(critic).to(self.device)
        learner = self.learner
        self.parameters = list(learner.parameters()) + list(self.learner_critic.parameters())
        # log_std in its own group: with `std_learning_rate` > 0 it keeps that fixed rate instead
        # of following the KL-adapted one (see PPOConfig.std_learning_rate).
        std_params = [learner.log_std]
        others = [p for p in self.parameters if p is not learner.log_std]
        self.optimizer = torch.optim.Adam([{"params": others}, {"params": std_params}], lr=self.learning_rate)
        self._set_learning_rates()
        self.storage = RolloutStorage(num_envs, cfg.num_steps, model.cfg)
        self.world_model = is_world_model(model)
        self.cache = KVCache.empty(cache_config(model), num_envs)
        self.episode_start = torch.zeros(num_envs, dtype=torch.bool)
        self.groups: list[slice] | None = None

    # -- collection ------------------------------------------------------------------------
    def start_rollout(self, groups: list[slice] | None = None) -> None:
        """Begin a rollout. With `groups` (contiguous env slices covering all envs) the envs are
        collected group by group (`act(obs, g)` / `process_step(result, g)`), each group with its
        own KV cache and step counter, so that one group's policy step can overlap another
        group's physics; `finish_rollout` merges the caches back."""
        self.storage.start(self.cache)
        self.groups = groups
        if groups is not None:
            c = self.cache
            self.group_cache = [KVCache(c.k[:, g], c.v[:, g], c.valid[g], c.pos[g]) for g in groups]
            self.group_step = [0] * len(groups)

    def _group(self, group):
        if group is None:
            return slice(None), self.cache, self.storage.step
        return self.groups[group], self.group_cache[group], self.group_step[group]

    @torch.no_grad()
    def act(self, obs, group: int | None = None) -> np.ndarray:
        """Sample actions for `obs` (an `Observations`, of group `group`'s envs when given);
        stores everything the update needs."""
        m = self.model
        envs, cache, step = self._group(group)
        prop, ref, ref_clean, critic, prev_action = _tensors(
            obs.prop, obs.ref, obs.ref_clean, obs.critic, obs.prev_action)
        prop_n, ref_n = m.normalize(prop, ref, update=True)
        ref_clean_n = m.normalize_ref(ref_clean)
        critic_n = self.critic.normalize(critic, update=True)
        positions = cache.pos.clone()
        if self.world_model:
            mean = m.core_step(prop_n, prev_action, m.encode(ref_n), cache)[0].action_mean
        else:
            mean = m.action_mean(prop_n, prev_action, ref_n)
            cache.pos += 1
        std = torch.exp(m.log_std).expand_as(mean)
        noise = torch.randn(mean.shape, generator=self.generator)
        actions = mean + std * noise
        self.storage.add(envs=envs, step=step,
                         prop=prop_n, ref=ref_n, ref_clean=ref_clean_n, prev_action=prev_action,
                         critic=critic_n, actions=actions, action_mean=mean,
                         action_std=std, log_probs=gaussian_log_prob(actions, mean, std),
                         values=self.critic(critic_n), episode_start=self.episode_start[envs],
                         positions=positions)
        return actions.numpy()

    @torch.no_grad()
    def process_step(self, result, group: int | None = None) -> None:
        """Store reward and done flags of an env step; clear the caches of envs that reset."""
        envs, cache, t = self._group(group)
        terminated = torch.as_tensor(np.asarray(result.terminated), dtype=torch.bool)
        truncated = torch.as_tensor(np.asarray(result.truncated), dtype=torch.bool)
        rewards = torch.as_tensor(np.asarray(result.reward), dtype=torch.float32).clone()
        rewards += self.cfg.gamma * self.storage.values[envs, t] * truncated.float()   # timeout bootstrap
        dones = terminated | truncated
        self.storage.add(envs=envs, step=t, rewards=rewards, dones=dones)
        if group is None:
            self.storage.advance()
        else:
            self.group_step[group] += 1
        if dones.any():
            cache.reset(dones)
        # A reset inside the segment starts a new episode at the next frame; at a rollout boundary
        # the (now cleared) prefix already separates the episodes.
        self.episode_start[envs] = dones if t + 1 < self.storage.num_steps else torch.zeros_like(dones)

    @torch.no_grad()
    def finish_rollout(self, obs) -> None:
        """Bootstrap from the observation after the last step; compute GAE."""
        if self.groups is not None:
            assert all(s == self.storage.num_steps for s in self.group_step), "rollout not complete"
            caches = self.group_cache
            self.cache = KVCache(torch.cat([c.k for c in caches], 1), torch.cat([c.v for c in caches], 1),
                                 torch.cat([c.valid for c in caches]), torch.cat([c.pos for c in caches]))
            self.storage.step = self.storage.num_steps
            self.groups = self.group_cache = None
        prop, ref, critic = _tensors(obs.prop, obs.ref, obs.critic)
        prop_n, ref_n = self.model.normalize(prop, ref)
        last_values = self.critic(self.critic.normalize(critic))
        self.storage.finish(prop_n, ref_n, last_values, self.cfg.gamma, self.cfg.lam,
                            self.cfg.normalize_advantages)

    # -- update ----------------------------------------------------------------------------
    def evaluate(self, b: dict) -> dict:
        """Recompute a minibatch of whole segments: log-probs, entropy, values, world-model terms."""
        m, t = self.learner, self.storage.num_steps
        b = _to_device(b, self.device)
        if not self.world_model:
            return self._evaluate_mlp(b, t)
        z_all = m.encode(b["ref"])                                  # (n, T + 1, 64)
        z = z_all[:, :t]
        out = m.core_sequence(b["prop"][:, :t], b["prev_action"], z, b["prefix"],
                              b["episode_start"], b["positions"])
        std = torch.exp(m.log_std).expand_as(out.action_mean)
        recon, z_cycle = m.reconstruction(z)
        alive = ~b["dones"]                                         # next-step terms: same episode
        # the report's squared norm ||s_hat_{t+1} - s_{t+1}||^2: a sum over the 67 dimensions
        state_err = ((out.next_prop - b["prop"][:, 1:]) ** 2).sum(-1)
        nll = -gmm_log_prob(z_all[:, 1:].detach(), out.gmm_logits, out.gmm_mean,
                            out.gmm_log_sigma) / m.cfg.latent_dim
        return {
            "log_prob": gaussian_log_prob(b["actions"], out.action_mean, std),
            "entropy": gaussian_entropy(std),
            "mean": out.action_mean, "std": std,
            "value": self.learner_critic(b["critic"]),
            "recon": F.mse_loss(recon, b["ref_clean"]),
            "cycle": F.mse_loss(z_cycle, z),
            "state": _masked_mean(state_err, alive),
            "behavior": _masked_mean(nll, alive),
        }

    def _evaluate_mlp(self, b: dict, t: int) -> dict:
        m = self.learner
        mean = m.action_mean(b["prop"][:, :t], b["prev_action"], b["ref"][:, :t])
        std = torch.exp(m.log_std).expand_as(mean)
        zero = mean.new_zeros(())                   # no world-model terms
        return {"log_prob": gaussian_log_prob(b["actions"], mean, std),
                "entropy": gaussian_entropy(std),
                "mean": mean, "std": std, "value": self.learner_critic(b["critic"]),
                "recon": zero, "cycle": zero, "state": zero, "behavior": zero}

    def update(self) -> dict:
        """`num_epochs` passes of `num_minibatches` env-minibatches; returns mean statistics."""
        cfg = self.cfg
        separate = self.learner is not self.model
        if separate:                                # normalizer statistics moved during collection
            self.learner.load_state_dict(self.model.state_dict())
            self.learner_critic.load_state_dict(self.critic.state_dict())
        sums: dict[str, float] = {}
        count, stopped, last_epoch_kl = 0, False, []
        adaptive = cfg.schedule == "adaptive" and cfg.desired_kl > 0
        for epoch in range(cfg.num_epochs):
            for b in self.storage.minibatches(cfg.num_minibatches, self.generator):
                b = _to_device(b, self.device)
                e = self.evaluate(b)
                with torch.no_grad():
                    kl = gaussian_kl(b["action_mean"], b["action_std"], e["mean"], e["std"]).mean()
                if epoch == cfg.num_epochs - 1:
                    last_epoch_kl.append(kl.item())
                if adaptive and cfg.kl_stop_factor > 0 and kl.item() > cfg.kl_stop_factor * cfg.desired_kl:
                    stopped = True          # this update has moved the policy far enough
                    break
                ratio = torch.exp(e["log_prob"] - b["log_probs"])
                adv = b["advantages"]
                surrogate = torch.max(-adv * ratio,
                                      -adv * ratio.clamp(1 - cfg.clip_param, 1 + cfg.clip_param)).mean()
                v_clipped = b["values"] + (e["value"] - b["values"]).clamp(-cfg.clip_param, cfg.clip_param)
                value_loss = torch.max((e["value"] - b["returns"]) ** 2,
                                       (v_clipped - b["returns"]) ** 2).mean()
                entropy = e["entropy"].mean()
                loss = (surrogate + cfg.value_loss_coef * value_loss - cfg.entropy_coef * entropy
                        + cfg.recon_coef * e["recon"] + cfg.cycle_coef * e["cycle"]
                        + cfg.state_coef * e["state"] + cfg.behavior_coef * e["behavior"])
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                nn.utils.clip_grad_norm_(self.parameters, cfg.max_grad_norm)
                self.optimizer.step()
                stats = {"loss/surrogate": surrogate, "loss/value": value_loss, "loss/entropy": entropy,
                         "loss/recon": e["recon"], "loss/cycle": e["cycle"], "loss/state": e["state"],
                         "loss/behavior": e["behavior"], "policy/kl": kl,
                         "policy/clip_fraction": ((ratio - 1).abs() > cfg.clip_param).float().mean(),
                         "policy/mean_learning_rate": torch.tensor(self.learning_rate)}
                for k, v in stats.items():
                    sums[k] = sums.get(k, 0.0) + float(v.detach())
                count += 1
            if stopped:
                break
        out = {k: v / max(count, 1) for k, v in sums.items()}
        out["policy/update_kl"] = float(np.mean(last_epoch_kl)) if last_epoch_kl else kl.item()
        out["policy/minibatch_steps"] = count
        if adaptive:
            # once per update, on the KL the whole update produced (see PPOConfig.schedule)
            self._adapt_learning_rate(out["policy/update_kl"])
        out["policy/learning_rate"] = self.learning_rate
        out["policy/action_std"] = float(torch.exp(self.learner.log_std.detach()).mean())
        if separate:
            self.model.load_state_dict(self.learner.state_dict())
            self.critic.load_state_dict(self.learner_critic.state_dict())
        return out

    def _adapt_learning_rate(self, kl: float) -> None:
        cfg = self.cfg
        if kl > 2.0 * cfg.desired_kl:
            self.learning_rate = max(cfg.lr_min, self.learning_rate / cfg.lr_factor)
        elif 0.0 < kl < 0.5 * cfg.desired_kl:
            self.learning_rate = min(cfg.lr_max, self.learning_rate * cfg.lr_factor)
        self._set_learning_rates()

    def _set_learning_rates(self) -> None:
        net, std = self.optimizer.param_groups
        net["lr"] = self.learning_rate
        std["lr"] = self.cfg.std_learning_rate if self.cfg.std_learning_rate > 0 else self.learning_rate

    @torch.no_grad()
    def recompute_log_probs(self) -> torch.Tensor:
        """(N, T) log-probs of the stored actions recomputed in sequence mode (for checks)."""
        return self.evaluate(self.storage.minibatch(torch.arange(self.num_envs)))["log_prob"]

    # -- checkpoints -----------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "learning_rate": self.learning_rate,
                "cache": {k: v.clone() for k, v in self.cache.state_dict().items()},
                "episode_start": self.episode_start.clone(),
                "generator": self.generator.get_state()}

    def load_state_dict(self, d: dict) -> None:
        self.optimizer.load_state_dict(d["optimizer"])
        self.learning_rate = d["learning_rate"]
        self._set_learning_rates()
        self.cache = KVCache.from_state_dict({k: v.clone() for k, v in d["cache"].items()})
        self.episode_start = d["episode_start"].clone()
        self.generator.set_state(d["generator"])


def _to_device(batch: dict, device: torch.device) -> dict:
    """A minibatch (tensors and its KV prefix) on `device` (no copy when it is already there)."""
    out = {}
    for k, v in batch.items():
        if isinstance(v, KVCache):
            v = v if v.k.device == device else KVCache(v.k.to(device), v.v.to(device), v.valid.to(device),
                                                       v.pos.to(device))
        else:
            v = v.to(device)
        out[k] = v
    return out


def _tensors(*arrays) -> tuple[torch.Tensor, ...]:
    """float32 tensors copied from numpy (envs may reuse their observation buffers)."""
    return tuple(torch.tensor(np.asarray(a), dtype=torch.float32) for a in arrays)
