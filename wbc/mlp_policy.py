"""The report's "w/o BWM" ablation: a plain MLP actor on the same observations.

    [prop_t (67, RunningNorm), a_{t-1} (29), ref_t (440, RunningNorm)] = 536 --MLP--> action mean (29)
    + learned state-independent log std (29)

No reference encoder or latent command, no world-model heads (next proprio, GMM), no decoder and
no KV cache: each step sees only the current observation, as the report's ablation. It trains
with the same PPO recipe and critic (`wbc.ppo.PPO` branches on `is_world_model`); the losses of
the world-model terms are absent (zero). `wbc train --model mlp` selects it; checkpoints record
``model_type`` in the TrainConfig, and `wbc eval` runs it through `MLPDeploymentStep` (same
deployment observations; the command filter does not apply).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from wbc.config import ModelConfig
from wbc.model import NormalizedInputs, RunningNorm, mlp

#: `TrainConfig.model_type` values
MODEL_TYPES = ("bwm", "mlp")


class MLPPolicy(NormalizedInputs, nn.Module):
    """MLP actor over [prop, previous action, reference window] (widths `ModelConfig.mlp_hidden`)."""

    def __init__(self, cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or ModelConfig()
        self.prop_norm = RunningNorm(cfg.prop_dim)
        self.ref_norm = RunningNorm(cfg.ref_dim)
        self.actor = mlp(cfg.prop_dim + cfg.action_dim + cfg.ref_dim, cfg.mlp_hidden, cfg.action_dim)
        self.log_std = nn.Parameter(torch.full((cfg.action_dim,), math.log(cfg.init_noise_std)))
        # small initial actions, as the BWM's action head: the robot starts near the default pose
        nn.init.normal_(self.actor[-1].weight, std=0.01)
        nn.init.zeros_(self.actor[-1].bias)

    def action_mean(self, prop_n, prev_action, ref_n) -> torch.Tensor:
        """(..., 29) from normalized prop (..., 67), a_{t-1} (..., 29), normalized ref (..., 440)."""
        return self.actor(torch.cat([prop_n, prev_action, ref_n], dim=-1))

    def policy_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def build_model(model_type: str, cfg: ModelConfig) -> nn.Module:
    """The policy network of a run: "bwm" (`BehaviorWorldModel`) or "mlp" (`MLPPolicy`)."""
    from wbc.model import BehaviorWorldModel
    if model_type == "bwm":
        return BehaviorWorldModel(cfg)
    if model_type == "mlp":
        return MLPPolicy(cfg)
    raise ValueError(f"model type must be one of {', '.join(MODEL_TYPES)}, not {model_type!r}")


def is_world_model(model: nn.Module) -> bool:
    return not isinstance(model, MLPPolicy)


def cache_config(model: nn.Module) -> ModelConfig:
    """The KV-cache shape of `model`: the MLP keeps a zero-layer cache, so that PPO's bookkeeping
    (prefix, groups, checkpoints) is the same for both and costs nothing for the MLP."""
    from dataclasses import replace
    return model.cfg if is_world_model(model) else replace(model.cfg, num_layers=0)


class MLPDeploymentStep(nn.Module):
    """`wbc.deploy.DeploymentStep`'s contract for the MLP: forward(prop, prev_action, ref, reset,
    pos) -> (action, pos + 1, retracted (all False), mahalanobis_sq (NaN)). The deployment
    observation mask applies; there is no command to filter."""

    state_names = ("pos",)

    def __init__(self, model: MLPPolicy):
        super().__init__()
        from wbc.deploy import FRAME, deployment_ref_mask
        self.model = model.eval()
        self.cfg = model.cfg
        self.register_buffer("ref_mask", torch.from_numpy(deployment_ref_mask(self.cfg.ref_dim // FRAME)))

    def initial_state(self, num_envs: int) -> tuple[torch.Tensor, ...]:
        return (torch.zeros(num_envs, dtype=torch.long),)

    def forward(self, prop, prev_action, ref, reset, pos):
        m = self.model
        pos = torch.where(reset, torch.zeros_like(pos), pos)
        prop_n, ref_n = m.normalize(prop, ref * self.ref_mask)
        action = m.action_mean(prop_n, prev_action, ref_n)
        n = prop.shape[0]
        return action, pos + 1, torch.zeros(n, dtype=torch.bool), torch.full((n,), float("nan"))
