"""The deployment mode: exactly what the deployed policy sees and does, one step at a time.

Used by `wbc eval`, `wbc export` (the ONNX graph is `DeploymentStep` traced) and `wbc play`.

* **Observations.** The reference-root translation relative to the robot (block ``root_pos`` of
  each reference frame, ``wbc.layout.REF_FRAME``) needs the robot's global position, which the
  hardware does not have: it is zeroed on every frame of every step, whatever the caller passes
  (in training it was masked w.p. 2/3). No observation noise, no domain randomization.
* **Command filter** (`wbc.model.command_filter`), inside the step: the GMM the core predicted at
  the previous step picks the most responsible mode; a command outside the Mahalanobis radius
  ``radius`` of it is retracted radially onto the ellipsoid; the first step after a reset is
  unfiltered.
* **KV cache** as explicit tensors, a ring buffer of ``window`` frames per layer:
  ``k, v (layers, N, heads, window, head_dim)`` (keys already rotated), ``slot_pos (N, window)``
  (the episode position of the frame in each slot, -1 = empty) and ``pos (N,)`` (position of the
  next frame). A step writes its keys into slot ``pos % window`` and attends over the valid slots,
  i.e. the current frame and the ``window - 1`` before it, as `BehaviorWorldModel.core_step`.
  ``reset (N,)`` clears the cache of the envs whose episode restarts with this frame.
* Deterministic actions (the mean).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from wbc.model import BehaviorWorldModel, command_filter, rotary_tables
from wbc.layout import REF_FRAME

FRAME = REF_FRAME.size
DEFAULT_RADIUS = 3.0

#: names of the step's inputs and outputs (the ONNX graph's, in this order)
STATE_NAMES = ("k_cache", "v_cache", "slot_pos", "pos", "gmm_logits", "gmm_mean", "gmm_log_sigma")


def io_names(state_names=STATE_NAMES) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(inputs, outputs) of a step carrying `state_names`: the observation and ``reset``, then
    the state; the action, the state again with an ``_out`` suffix, the filter's two outputs."""
    state_names = tuple(state_names)
    return (("prop", "prev_action", "ref", "reset") + state_names,
            ("action",) + tuple(f"{n}_out" for n in state_names) + ("retracted", "mahalanobis_sq"))


INPUT_NAMES, OUTPUT_NAMES = io_names()


def deployment_ref_mask(num_frames: int = 10) -> np.ndarray:
    """(num_frames * 44,) float32: 1 where the deployed policy sees the value, 0 on the masked
    reference-root translation."""
    m = np.ones((num_frames, FRAME), np.float32)
    m[:, REF_FRAME["root_pos"]] = 0.0
    return m.reshape(-1)


class DeploymentStep(nn.Module):
    """One control step of the deployed policy with explicit state (see the module docstring).

    forward(prop (N, 67), prev_action (N, 29), ref (N, 440), reset (N,) bool, *state) ->
    (action (N, 29), *new state, retracted (N,) bool, mahalanobis_sq (N,)). `state` is
    `initial_state(N)` at start. Pure: the same inputs give the same outputs.
    """

    def __init__(self, model: BehaviorWorldModel, radius: float = DEFAULT_RADIUS, filter_commands: bool = True):
        super().__init__()
        if not (radius > 0 and math.isfinite(radius)):
            raise ValueError(f"radius must be a positive number, not {radius}")
        self.model = model.eval()
        self.cfg = model.cfg
        self.radius, self.filter_commands = float(radius), bool(filter_commands)
        self.register_buffer("ref_mask", torch.from_numpy(deployment_ref_mask(self.cfg.ref_dim // FRAME)))
        half = self.cfg.width // self.cfg.num_heads // 2
        turn = torch.zeros(2 * half, 2 * half)
        turn[half:, :half] = -torch.eye(half)          # first half of the output: -x2
        turn[:half, half:] = torch.eye(half)           # second half: x1
        self.register_buffer("half_turn", turn)

    def initial_state(self, num_envs: int) -> tuple[torch.Tensor, ...]:
        c = self.cfg
        hd = c.width // c.num_heads
        kv = (c.num_layers, num_envs, c.num_heads, c.window, hd)
        k = c.gmm_components
        return (torch.zeros(kv), torch.zeros(kv), torch.full((num_envs, c.window), -1, dtype=torch.long),
                torch.zeros(num_envs, dtype=torch.long), torch.zeros(num_envs, k),
                torch.zeros(num_envs, k, c.latent_dim), torch.zeros(num_envs, k, c.latent_dim))

    def forward(self, prop, prev_action, ref, reset, k_cache, v_cache, slot_pos, pos,
                gmm_logits, gmm_mean, gmm_log_sigma):
        m, c = self.model, self.cfg
        pos = torch.where(reset, torch.zeros_like(pos), pos)
        slot_pos = torch.where(reset[:, None], torch.full_like(slot_pos, -1), slot_pos)
        first = pos == 0
        prop_n, ref_n = m.normalize(prop, ref * self.ref_mask)
        z = m.encode(ref_n)
        if self.filter_commands:
            z, _, m2, retracted = command_filter(z, gmm_logits, gmm_mean, gmm_log_sigma, self.radius, first)
        else:
            m2, retracted = torch.zeros_like(z[:, 0]), torch.zeros_like(first)
        h = m.input(torch.cat([prop_n, prev_action, z], dim=-1))
        heads, hd, w = c.num_heads, c.width // c.num_heads, c.window
        onehot = torch.arange(w)[None, :] == torch.remainder(pos, w)[:, None]          # (N, W)
        slot_pos = torch.where(onehot, pos[:, None], slot_pos)
        p = pos[:, None]
        # What every layer shares is computed once (the rotary angles, the slot masks), shapes
        # are written with -1 rather than the batch size, and attention is two matmuls: at batch
        # 1 the graph's time is mostly its small operators, not its weights (docs/wbc-eval.md,
        # Inference latency).
        # Rotary embedding (`wbc.model.rotary`, rotate-half) of queries and keys together:
        # x * [cos, cos] + (x @ half_turn) * [sin, sin], where x @ half_turn = [-x2, x1] exactly
        # (one signed 1 per column), so the result is the training model's to the last bit.
        cos, sin = rotary_tables(p, hd, c.rope_base, h.dtype)                              # (N, 1, 1, D/2)
        cos2, sin2 = torch.cat([cos, cos], -1)[:, None], torch.cat([sin, sin], -1)[:, None]
        sel = onehot[:, None, :, None]
        invalid = (slot_pos < 0)[:, None, None, :]
        new_k, new_v = [], []
        for i, block in enumerate(m.blocks):
            x = block.ln1(h)
            qkv = block.attn.qkv(x).view(-1, 3, heads, 1, hd)                                # (N, 3, H, 1, D)
            qk = qkv[:, :2]
            qk = qk * cos2 + torch.matmul(qk, self.half_turn) * sin2
            q, k, v = qk[:, 0], qk[:, 1], qkv[:, 2]                                         # (N, H, 1, D)
            ki = torch.where(sel, k, k_cache[i])                                           # (N, H, W, D)
            vi = torch.where(sel, v, v_cache[i])
            scores = torch.matmul(q, ki.transpose(-1, -2)) / math.sqrt(hd)                 # (N, H, 1, W)
            scores = scores.masked_fill(invalid, float("-inf"))
            y = torch.matmul(torch.softmax(scores, dim=-1), vi)                             # (N, H, 1, D)
            h = h + block.attn.out(y.reshape(-1, c.width))
            h = h + block.ffn(block.ln2(h))
            new_k.append(ki)
            new_v.append(vi)
        out = m._heads(h)
        return (out.action_mean, torch.stack(new_k), torch.stack(new_v), slot_pos, pos + 1,
                out.gmm_logits, out.gmm_mean, out.gmm_log_sigma, retracted, m2)


class DeployedPolicy:
    """Stateful wrapper of a deployment step (torch `DeploymentStep` or an onnxruntime session
    of its export) with filter statistics.

    >>> policy = DeployedPolicy.from_model(model, radius=3.0)
    >>> policy.reset(num_envs=4)
    >>> action = policy.act(obs.prop, obs.prev_action, obs.ref)     # numpy (N, 29)
    >>> policy.reset(done_mask)                                       # episodes that restart

    `filtered_steps` (N,) counts steps the filter judged (every step but the first of an episode),
    `retracted_steps` (N,) those it retracted; `last_retracted`, `last_mahalanobis_sq` (N,).
    """

    def __init__(self, step=None, session=None, num_envs: int = 1, initial_state=None, state_names=None):
        if (step is None) == (session is None):
            raise ValueError("pass exactly one of step (DeploymentStep) or session (onnxruntime)")
        self.step, self.session = step, session
        self._initial_state = initial_state or step.initial_state
        # an MLP step (wbc.mlp_policy.MLPDeploymentStep) carries only the episode position
        self.state_names = tuple(state_names or getattr(step, "state_names", STATE_NAMES))
        self.has_filter = self.state_names == STATE_NAMES
        self.input_names, self.output_names = io_names(self.state_names)
        if session is not None:
            # the exporter drops inputs the graph does not read (the GMM state without the filter)
            self._fed = {i.name for i in session.get_inputs()}
        self.reset(num_envs=num_envs)

    @classmethod
    def from_model(cls, model, radius: float = DEFAULT_RADIUS,
                   filter_commands: bool = True, num_envs: int = 1) -> "DeployedPolicy":
        """From a `BehaviorWorldModel`, or an `MLPPolicy` (no command filter: `radius` and
        `filter_commands` do not apply)."""
        from wbc.mlp_policy import MLPDeploymentStep, is_world_model
        step = DeploymentStep(model, radius, filter_commands) if is_world_model(model) else MLPDeploymentStep(model)
        return cls(step=step, num_envs=num_envs)

    @classmethod
    def from_onnx(cls, path, num_envs: int = 1, threads: int = 1) -> "DeployedPolicy":
        """From a `wbc export` file (either model type, float32 or int8 weights)."""
        from wbc.export_onnx import initial_state_from_metadata, onnx_session, state_names
        session = onnx_session(path, threads)
        return cls(session=session, num_envs=num_envs, initial_state=initial_state_from_metadata(session),
                   state_names=state_names(session))

    def reset(self, envs=None, num_envs: int | None = None) -> None:
        """`reset(num_envs=N)`: N fresh envs; `reset(mask)`: those envs restart at the next step."""
        if envs is None:
            n = num_envs if num_envs is not None else len(self.pending_reset)
            self.state = tuple(np.asarray(s.numpy() if isinstance(s, torch.Tensor) else s)
                               for s in self._initial_state(n))
            self.pending_reset = np.ones(n, bool)
            self.filtered_steps = np.zeros(n, np.int64)
            self.retracted_steps = np.zeros(n, np.int64)
            self.last_retracted = np.zeros(n, bool)
            self.last_mahalanobis_sq = np.zeros(n)
            return
        self.pending_reset[np.asarray(envs)] = True

    def act(self, prop, prev_action, ref) -> np.ndarray:
        inputs = [np.asarray(prop, np.float32), np.asarray(prev_action, np.float32),
                  np.asarray(ref, np.float32), self.pending_reset.copy()] + list(self.state)
        if self.session is not None:
            feed = {k: v for k, v in zip(self.input_names, inputs) if k in self._fed}
            outs = self.session.run(list(self.output_names), feed)
        else:
            with torch.no_grad():
                outs = [o.numpy() for o in self.step(*(torch.from_numpy(np.ascontiguousarray(x)) for x in inputs))]
        judged = ~self.pending_reset & (np.asarray(self.state[self.state_names.index("pos")]) > 0)
        if not self.has_filter:
            judged[:] = False                      # no command filter to judge
        self.state = tuple(outs[1:1 + len(self.state_names)])
        self.last_retracted = np.asarray(outs[-2], bool)
        self.last_mahalanobis_sq = np.asarray(outs[-1], np.float64)
        self.filtered_steps += judged
        self.retracted_steps += self.last_retracted & judged
        self.pending_reset[:] = False
        return np.asarray(outs[0])
