"""The behaviour world model (policy), its KV cache, the critic, and the command filter.

Data flow at step t (all per env):

    ref_t (440) --encoder--> z_t (64) --[prop_t, a_{t-1}, z_t] (160)--> linear -> width
        -> num_layers causal Transformer layers (rotary positions, sliding window of `window` frames)
        -> heads: action mean (29), next proprio (67), GMM over z_{t+1} (K logits, K means, K log sigmas)

    training only: z_t --FSQ--> decoder -> clean ref (recon); encoder(recon) vs z_t (cycle)

Two equivalent ways to run the core:

* `core_step`: one frame for every env, attending over a per-layer KV cache of the previous
  ``window - 1`` frames (collection and deployment);
* `core_sequence`: a whole segment per env in one pass, attending over a saved KV prefix and the
  segment itself under a same-episode, causal, sliding-window mask (the PPO update).

Both give the same outputs (tests/wbc/test_model.py checks this to 1e-5).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from wbc.config import ModelConfig
from wbc.fsq import fsq_quantize
from wbc.layout import REF_FRAME

LOG_2PI = math.log(2.0 * math.pi)


# --------------------------------------------------------------------------- building blocks --

def mlp(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(in_dim, h), nn.ELU()]
        in_dim = h
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)


class RunningNorm(nn.Module):
    """Running mean / variance normalization (statistics are buffers, saved with the model)."""

    def __init__(self, dim: int, eps: float = 1e-2, clip: float = 10.0):
        super().__init__()
        self.eps, self.clip = eps, clip
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, x.shape[-1]).double()
        n = x.shape[0]
        if n == 0:
            return
        total = self.count + n
        # two-pass mean / biased variance: torch's var over dim 0 is ~5x slower for (64, 1756)
        batch_mean = x.mean(0)
        centred = x - batch_mean
        batch_var = (centred * centred).mean(0)
        delta = batch_mean - self.mean.double()
        mean = self.mean.double() + delta * (n / total)
        m2 = self.var.double() * self.count + batch_var * n + delta ** 2 * self.count * n / total
        self.mean.copy_(mean.float())
        self.var.copy_((m2 / total).float())
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / torch.sqrt(self.var + self.eps)).clamp(-self.clip, self.clip)


def rotary_tables(pos: torch.Tensor, dim: int, base: float, dtype=torch.float32):
    """cos and sin (N, 1, T, dim / 2) of the rotary angles of integer positions (N, T), computed
    in float64 (long episodes stay accurate); shared by every layer's queries and keys."""
    half = dim // 2
    inv_freq = base ** (-torch.arange(half, dtype=torch.float64, device=pos.device) / half)
    angle = pos.to(torch.float64)[:, None, :, None] * inv_freq          # (N, 1, T, half)
    return torch.cos(angle).to(dtype), torch.sin(angle).to(dtype)


def rotary(x: torch.Tensor, pos: torch.Tensor, base: float, tables=None) -> torch.Tensor:
    """Rotate (N, H, T, D) queries/keys by integer positions (N, T) (rotate-half convention);
    `tables` = rotary_tables(pos, D, base) when already computed."""
    half = x.shape[-1] // 2
    cos, sin = tables if tables is not None else rotary_tables(pos, x.shape[-1], base, x.dtype)
    x1, x2 = x[..., :half], x[..., half:]
    return torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos], dim=-1)


class KVCache:
    """Per-layer keys/values of the previous ``window - 1`` frames of every env.

    Views: k, v (layers, N, heads, window - 1, head_dim), keys already rotated; valid (N, window - 1)
    (False for slots before the episode start); pos (N,) position of the next frame in its episode.
    The newest frame is the last slot.

    Storage is an append buffer with `spare` free slots after the window: a step writes its keys
    in place and attends over a view, and the window is moved back to the front only once every
    `spare` steps, so stepping copies almost nothing.
    """

    def __init__(self, k: torch.Tensor, v: torch.Tensor, valid: torch.Tensor, pos: torch.Tensor,
                 spare: int = 32):
        layers, n, heads, w1, hd = k.shape
        self.w1, self.capacity = w1, w1 + spare
        self.k_buf = k.new_zeros(layers, n, heads, self.capacity, hd)
        self.v_buf = v.new_zeros(layers, n, heads, self.capacity, hd)
        self.valid_buf = torch.zeros(n, self.capacity, dtype=torch.bool, device=k.device)
        self.k_buf[..., :w1, :], self.v_buf[..., :w1, :] = k, v
        self.valid_buf[:, :w1] = valid
        self.pos = pos.clone()
        self.end = w1                     # slots [end - w1, end) hold the window

    @classmethod
    def empty(cls, cfg: ModelConfig, num_envs: int, device=None, spare: int = 32) -> "KVCache":
        hd = cfg.width // cfg.num_heads
        shape = (cfg.num_layers, num_envs, cfg.num_heads, cfg.window - 1, hd)
        return cls(torch.zeros(shape, device=device), torch.zeros(shape, device=device),
                   torch.zeros(num_envs, cfg.window - 1, dtype=torch.bool, device=device),
                   torch.zeros(num_envs, dtype=torch.long, device=device), spare=spare)

    @property
    def k(self) -> torch.Tensor:
        return self.k_buf[..., self.end - self.w1:self.end, :]

    @property
    def v(self) -> torch.Tensor:
        return self.v_buf[..., self.end - self.w1:self.end, :]

    @property
    def valid(self) -> torch.Tensor:
        return self.valid_buf[:, self.end - self.w1:self.end]

    def _make_room(self) -> None:
        if self.end == self.capacity:
            lo = self.end - self.w1
            self.k_buf[..., :self.w1, :] = self.k_buf[..., lo:self.end, :].clone()
            self.v_buf[..., :self.w1, :] = self.v_buf[..., lo:self.end, :].clone()
            self.valid_buf[:, :self.w1] = self.valid_buf[:, lo:self.end].clone()
            self.end = self.w1

    def reset(self, envs: torch.Tensor) -> None:
        """Clear the cache of the envs selected by a bool mask or index tensor (in place)."""
        self.valid_buf[envs] = False
        self.pos[envs] = 0

    def select(self, envs: torch.Tensor) -> "KVCache":
        return KVCache(self.k[:, envs], self.v[:, envs], self.valid[envs], self.pos[envs], spare=0)

    def clone(self) -> "KVCache":
        """A compact detached copy (the rollout prefix)."""
        return KVCache(self.k.detach(), self.v.detach(), self.valid, self.pos, spare=0)

    def state_dict(self) -> dict:
        return {"k": self.k.clone(), "v": self.v.clone(), "valid": self.valid.clone(),
                "pos": self.pos.clone()}

    @classmethod
    def from_state_dict(cls, d: dict) -> "KVCache":
        return cls(d["k"], d["v"], d["valid"], d["pos"])


def sequence_mask(prefix_valid: torch.Tensor, episode_start: torch.Tensor, window: int) -> torch.Tensor:
    """Attention mask (N, 1, T, P + T) for a segment attending over a prefix and itself.

    prefix_valid (N, P): which prefix frames exist (all belong to the episode running at segment
    start); episode_start (N, T): True where a frame begins a new episode. A query frame sees a key
    frame iff it is not in the future, at most ``window - 1`` frames back, and of the same episode.
    """
    n, p = prefix_valid.shape
    t = episode_start.shape[1]
    device = episode_start.device
    q_time = torch.arange(t, device=device)
    k_time = torch.arange(-p, t, device=device)
    lag = q_time[:, None] - k_time[None, :]                                  # (T, P + T)
    in_window = (lag >= 0) & (lag < window)
    seg_ep = torch.cumsum(episode_start.long(), dim=1)                        # (N, T)
    key_ep = torch.cat([torch.zeros(n, p, dtype=torch.long, device=device), seg_ep], dim=1)
    key_ok = torch.cat([prefix_valid, torch.ones(n, t, dtype=torch.bool, device=device)], dim=1)
    same = seg_ep[:, :, None] == key_ep[:, None, :]
    return (in_window[None] & same & key_ok[:, None, :])[:, None]


def segment_positions(start_pos: torch.Tensor, episode_start: torch.Tensor) -> torch.Tensor:
    """Position of every frame of a segment in its episode: (N,) start positions, (N, T) starts."""
    t = episode_start.shape[1]
    idx = torch.arange(t, device=episode_start.device).expand_as(episode_start)
    last = torch.cummax(torch.where(episode_start, idx, torch.full_like(idx, -1)), dim=1).values
    return torch.where(last >= 0, idx - last, start_pos[:, None] + idx)


class Attention(nn.Module):
    def __init__(self, width: int, heads: int, rope_base: float):
        super().__init__()
        self.heads, self.head_dim, self.rope_base = heads, width // heads, rope_base
        self.qkv = nn.Linear(width, 3 * width)
        self.out = nn.Linear(width, width)

    def forward(self, x, prefix_k, prefix_v, mask, pos, tables=None):
        """x (N, T, C); prefix k/v (N, H, P, D); mask (N, 1, T, P + T); pos (N, T).

        Returns the output (N, T, C).
        """
        n, t, c = x.shape
        q, k, v = self.qkv(x).view(n, t, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k = rotary(q, pos, self.rope_base, tables), rotary(k, pos, self.rope_base, tables)
        keys, values = torch.cat([prefix_k, k], dim=2), torch.cat([prefix_v, v], dim=2)
        y = F.scaled_dot_product_attention(q, keys, values, attn_mask=mask)
        return self.out(y.transpose(1, 2).reshape(n, t, c))

    def step(self, x, k_buf, v_buf, lo, t, mask, pos, tables=None):
        """One frame (N, 1, C): write its keys/values into slot t of the buffers (N, H, S, D) and
        attend over slots [lo, t]."""
        n, _, c = x.shape
        q, k, v = self.qkv(x).view(n, 1, 3, self.heads, self.head_dim).permute(2, 0, 3, 1, 4)
        q, k = rotary(q, pos, self.rope_base, tables), rotary(k, pos, self.rope_base, tables)
        k_buf[:, :, t:t + 1] = k
        v_buf[:, :, t:t + 1] = v
        y = F.scaled_dot_product_attention(q, k_buf[:, :, lo:t + 1], v_buf[:, :, lo:t + 1], attn_mask=mask)
        return self.out(y.transpose(1, 2).reshape(n, 1, c))


class Block(nn.Module):
    """Pre-norm Transformer layer: x + attn(ln(x)); x + ffn(ln(x))."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.ln1, self.ln2 = nn.LayerNorm(cfg.width), nn.LayerNorm(cfg.width)
        self.attn = Attention(cfg.width, cfg.num_heads, cfg.rope_base)
        self.ffn = nn.Sequential(nn.Linear(cfg.width, cfg.ffn_ratio * cfg.width), nn.GELU(),
                                 nn.Linear(cfg.ffn_ratio * cfg.width, cfg.width))

    def forward(self, x, prefix_k, prefix_v, mask, pos, tables=None):
        x = x + self.attn(self.ln1(x), prefix_k, prefix_v, mask, pos, tables)
        return x + self.ffn(self.ln2(x))

    def step(self, x, k_buf, v_buf, lo, t, mask, pos, tables=None):
        x = x + self.attn.step(self.ln1(x), k_buf, v_buf, lo, t, mask, pos, tables)
        return x + self.ffn(self.ln2(x))


# ------------------------------------------------------------------------------- the model --

@dataclass
class CoreOutput:
    """Heads of the core for every input frame (leading dims (N,) or (N, T))."""

    action_mean: torch.Tensor      # (..., 29)
    next_prop: torch.Tensor        # (..., 67)
    gmm_logits: torch.Tensor       # (..., K)
    gmm_mean: torch.Tensor         # (..., K, 64)
    gmm_log_sigma: torch.Tensor    # (..., K, 64)


class NormalizedInputs:
    """The policies' observation normalization (needs `cfg`, `prop_norm`, `ref_norm`); shared by
    `BehaviorWorldModel` and the MLP ablation (`wbc.mlp_policy.MLPPolicy`)."""

    def normalize(self, prop: torch.Tensor, ref: torch.Tensor, update: bool = False):
        """Normalized (prop, ref); with `update` the running statistics absorb this batch first."""
        if update and self.cfg.normalize_observations:
            self.prop_norm.update(prop)
            self.ref_norm.update(ref)
        if not self.cfg.normalize_observations:
            return prop, ref
        return self.prop_norm(prop), self.ref_norm(ref)

    def normalize_ref(self, ref: torch.Tensor) -> torch.Tensor:
        return self.ref_norm(ref) if self.cfg.normalize_observations else ref


class BehaviorWorldModel(NormalizedInputs, nn.Module):
    """Reference encoder + causal Transformer core + heads (+ training-only FSQ decoder branch)."""

    def __init__(self, cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or ModelConfig()
        if cfg.width % cfg.num_heads or (cfg.width // cfg.num_heads) % 2:
            raise ValueError("width / num_heads must be an even integer (rotary embeddings)")
        self.prop_norm = RunningNorm(cfg.prop_dim)
        self.ref_norm = RunningNorm(cfg.ref_dim)
        self.encoder = mlp(cfg.ref_dim, cfg.encoder_hidden, cfg.latent_dim)
        self.decoder = mlp(cfg.latent_dim, cfg.decoder_hidden, cfg.ref_dim)
        self.input = nn.Linear(cfg.prop_dim + cfg.action_dim + cfg.latent_dim, cfg.width)
        self.blocks = nn.ModuleList(Block(cfg) for _ in range(cfg.num_layers))
        self.ln_f = nn.LayerNorm(cfg.width)
        self.action_head = nn.Linear(cfg.width, cfg.action_dim)
        self.prop_head = nn.Linear(cfg.width, cfg.prop_dim)
        k, d = cfg.gmm_components, cfg.latent_dim
        self.gmm_head = nn.Linear(cfg.width, k * (1 + 2 * d))
        self.log_std = nn.Parameter(torch.full((cfg.action_dim,), math.log(cfg.init_noise_std)))
        nn.init.normal_(self.action_head.weight, std=0.01)
        nn.init.zeros_(self.action_head.bias)

    def encode(self, ref: torch.Tensor) -> torch.Tensor:
        """Normalized reference window (..., 440) -> continuous behaviour command z (..., 64)."""
        return self.encoder(ref)

    # -- core ------------------------------------------------------------------------------
    def _heads(self, h: torch.Tensor) -> CoreOutput:
        h = self.ln_f(h)
        k, d = self.cfg.gmm_components, self.cfg.latent_dim
        g = self.gmm_head(h)
        lo, hi = self.cfg.gmm_log_sigma_range
        return CoreOutput(
            action_mean=self.action_head(h), next_prop=self.prop_head(h),
            gmm_logits=g[..., :k],
            gmm_mean=g[..., k:k + k * d].unflatten(-1, (k, d)),
            gmm_log_sigma=g[..., k + k * d:].unflatten(-1, (k, d)).clamp(lo, hi))

    def core_step(self, prop, prev_action, z, cache: KVCache) -> tuple[CoreOutput, KVCache]:
        """One frame per env (N, ...) over the KV cache; returns heads (N, ...) and the new cache.

        The cache is updated in place (and returned): it then contains this frame and has
        ``pos + 1``; the caller clears it (`KVCache.reset`) for envs whose episode ended.
        """
        h = self.input(torch.cat([prop, prev_action, z], dim=-1))[:, None]          # (N, 1, C)
        pos = cache.pos[:, None]
        cache._make_room()
        t, lo = cache.end, cache.end - cache.w1
        cache.valid_buf[:, t] = True
        mask = cache.valid_buf[:, lo:t + 1][:, None, None]
        tables = rotary_tables(pos, self.cfg.width // self.cfg.num_heads, self.cfg.rope_base, h.dtype)
        for i, block in enumerate(self.blocks):
            h = block.step(h, cache.k_buf[i], cache.v_buf[i], lo, t, mask, pos, tables)
        cache.end += 1
        cache.pos += 1
        return self._heads(h[:, 0]), cache

    def core_sequence(self, prop, prev_action, z, prefix: KVCache,
                      episode_start: torch.Tensor, positions: torch.Tensor | None = None) -> CoreOutput:
        """A segment (N, T, ...) per env in one pass, attending over the (detached) prefix.

        episode_start (N, T) marks frames that begin a new episode inside the segment (their
        positions restart at 0; earlier frames, prefix included, are masked out for them).
        """
        if positions is None:
            positions = segment_positions(prefix.pos, episode_start)
        h = self.input(torch.cat([prop, prev_action, z], dim=-1))
        mask = sequence_mask(prefix.valid, episode_start, self.cfg.window)
        tables = rotary_tables(positions, self.cfg.width // self.cfg.num_heads, self.cfg.rope_base, h.dtype)
        for i, block in enumerate(self.blocks):
            h = block(h, prefix.k[i].detach(), prefix.v[i].detach(), mask, positions, tables)
        return self._heads(h)

    # -- training-only branch --------------------------------------------------------------
    def reconstruction(self, z: torch.Tensor):
        """FSQ(z) -> decoder -> reconstructed (normalized) clean reference, and its re-encoding."""
        recon = self.decoder(fsq_quantize(z, self.cfg.fsq_levels))
        return recon, self.encoder(recon)

    def policy_parameters(self) -> int:
        """Parameters used at deployment (everything except the training-only decoder)."""
        return sum(p.numel() for n, p in self.named_parameters() if not n.startswith("decoder."))


class Critic(nn.Module):
    """Value function: MLP over the normalized 1756-d privileged observation."""

    def __init__(self, cfg: ModelConfig | None = None):
        super().__init__()
        self.cfg = cfg = cfg or ModelConfig()
        self.norm = RunningNorm(cfg.critic_dim)
        self.net = mlp(cfg.critic_dim, cfg.critic_hidden, 1)

    def normalize(self, obs: torch.Tensor, update: bool = False) -> torch.Tensor:
        if not self.cfg.normalize_observations:
            return obs
        if update:
            self.norm.update(obs)
        return self.norm(obs)

    def forward(self, obs_normalized: torch.Tensor) -> torch.Tensor:
        return self.net(obs_normalized).squeeze(-1)


# ---------------------------------------------------------------------- GMM and the filter --

def gmm_log_prob(z, logits, mean, log_sigma) -> torch.Tensor:
    """log sum_k pi_k N(z; mu_k, diag sigma_k^2) with pi = softmax(logits); z (..., D)."""
    comp = component_log_prob(z, mean, log_sigma)
    return torch.logsumexp(torch.log_softmax(logits, dim=-1) + comp, dim=-1)


def component_log_prob(z, mean, log_sigma) -> torch.Tensor:
    """(..., K) log N(z; mu_k, diag sigma_k^2) of every component."""
    d2 = (((z[..., None, :] - mean) * torch.exp(-log_sigma)) ** 2).sum(-1)
    return -0.5 * (d2 + 2.0 * log_sigma.sum(-1) + z.shape[-1] * LOG_2PI)


def command_filter(z, logits, mean, log_sigma, radius: float = 3.0,
                   first_step: torch.Tensor | None = None):
    """Retract implausible commands onto the Mahalanobis ellipsoid of the most responsible mode.

    z (N, D) raw commands; logits (N, K), mean / log_sigma (N, K, D): the GMM predicted at the
    previous step. k* = argmax_k [log pi_k + log N(z; mu_k, sigma_k)]; if the squared Mahalanobis
    distance M to k* exceeds radius^2, z <- mu + sqrt(radius^2 / M) (z - mu). Envs flagged in
    `first_step` (N,) bool (first step after reset: no prediction yet) pass unchanged.

    Returns (filtered z, k* (N,), squared distance (N,), retracted (N,) bool). Pure function.
    """
    log_pi = torch.log_softmax(logits, dim=-1)
    k_star = torch.argmax(log_pi + component_log_prob(z, mean, log_sigma), dim=-1)
    idx = k_star[:, None, None].expand(-1, 1, z.shape[-1])
    mu = torch.gather(mean, 1, idx)[:, 0]
    sigma = torch.exp(torch.gather(log_sigma, 1, idx)[:, 0])
    d2 = (((z - mu) / sigma) ** 2).sum(-1)
    retract = d2 > radius ** 2
    if first_step is not None:
        retract = retract & ~first_step
    scale = torch.sqrt(radius ** 2 / d2.clamp_min(1e-12))
    out = torch.where(retract[:, None], mu + scale[:, None] * (z - mu), z)
    return out, k_star, d2, retract


# ---------------------------------------------------------------------- deployment wrapper --

class TrackingPolicy:
    """Step-by-step inference with the KV cache and (optionally) the command filter, in the
    deployment mode: the reference-root translation is zeroed (wbc.deploy is the exportable form).

    >>> policy = TrackingPolicy(model)
    >>> policy.reset(num_envs)
    >>> actions = policy.act(obs.prop, obs.prev_action, obs.ref)   # numpy or torch, batch-first
    >>> policy.reset(done_mask)                                      # after an episode ends
    """

    def __init__(self, model: BehaviorWorldModel, filter_commands: bool = True,
                 radius: float = 3.0, deterministic: bool = True):
        self.model = model.eval()
        self.filter_commands, self.radius, self.deterministic = filter_commands, radius, deterministic
        self.cache: KVCache | None = None
        self.prev: CoreOutput | None = None
        self.first: torch.Tensor | None = None
        self.last_retracted: torch.Tensor | None = None

    def reset(self, envs=None, num_envs: int | None = None) -> None:
        """`reset(num_envs=N)` starts N fresh envs; `reset(mask)` clears the selected envs."""
        if envs is None:
            n = num_envs if num_envs is not None else self.cache.valid.shape[0]
            self.cache = KVCache.empty(self.model.cfg, n)
            self.first = torch.ones(n, dtype=torch.bool)
            self.prev = None
            return
        envs = torch.as_tensor(envs)
        self.cache.reset(envs)
        self.first[envs] = True

    @torch.no_grad()
    def act(self, prop, prev_action, ref):
        prop, prev_action, ref = (torch.as_tensor(x, dtype=torch.float32) for x in (prop, prev_action, ref))
        # deployment mode (docs/wbc-eval.md): the robot's global position is unknown on hardware
        ref = ref.clone()
        ref.view(ref.shape[0], -1, REF_FRAME.size)[..., REF_FRAME["root_pos"]] = 0.0
        if self.cache is None:
            self.reset(num_envs=prop.shape[0])
        prop_n, ref_n = self.model.normalize(prop, ref)
        z = self.model.encode(ref_n)
        if self.filter_commands and self.prev is not None:
            z, _, _, self.last_retracted = command_filter(
                z, self.prev.gmm_logits, self.prev.gmm_mean, self.prev.gmm_log_sigma,
                self.radius, self.first)
        out, self.cache = self.model.core_step(prop_n, prev_action, z, self.cache)
        self.prev, self.first = out, torch.zeros_like(self.first)
        action = out.action_mean
        if not self.deterministic:
            action = action + torch.exp(self.model.log_std) * torch.randn_like(action)
        return action.numpy()
