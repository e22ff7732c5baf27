"""Model: cached step == masked sequence, FSQ, GMM likelihood, command filter, presets."""

import math

import pytest

torch = pytest.importorskip("torch")

from wbc.config import PRESETS, ModelConfig  # noqa: E402
from wbc.fsq import fsq_codes, fsq_quantize  # noqa: E402
from wbc.layout import ACTION_DIM, PROP, REF_DIM  # noqa: E402
from wbc.model import (BehaviorWorldModel, KVCache, TrackingPolicy, command_filter,  # noqa: E402
                       gmm_log_prob, segment_positions, sequence_mask)

TINY = PRESETS["tiny"]


def _inputs(n, t, cfg, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.randn(n, t, cfg.prop_dim, generator=g), torch.randn(n, t, cfg.action_dim, generator=g),
            torch.randn(n, t, cfg.latent_dim, generator=g))


def _step_all(model, prop, act, z, starts, cache=None):
    """Run the cached path frame by frame; starts[:, t] clears the cache before frame t."""
    n, t = prop.shape[:2]
    cache = cache or KVCache.empty(model.cfg, n, spare=3)   # small buffer: wraps often
    outs = []
    for i in range(t):
        if starts[:, i].any():
            cache.reset(starts[:, i])
        out, cache = model.core_step(prop[:, i], act[:, i], z[:, i], cache)
        outs.append(out)
    return outs, cache


@pytest.mark.parametrize("cfg", [TINY, ModelConfig(width=32, num_layers=3, num_heads=2, window=5,
                                                   ffn_ratio=2, encoder_hidden=(32,),
                                                   decoder_hidden=(32,), critic_hidden=(32,))])
def test_cached_step_equals_masked_sequence_across_episode_boundary(cfg):
    torch.manual_seed(0)
    model = BehaviorWorldModel(cfg).eval()
    n, t = 3, 3 * cfg.window + 5              # longer than the window, receptive field > window
    prop, act, z = _inputs(n, t, cfg)
    starts = torch.zeros(n, t, dtype=torch.bool)
    starts[0, 2 * cfg.window + 1] = True      # env 0: reset mid-sequence
    starts[1, 7] = True
    starts[1, 9] = True                       # env 1: two resets, a 2-frame episode
    with torch.no_grad():
        outs, _ = _step_all(model, prop, act, z, starts)
        seq = model.core_sequence(prop, act, z, KVCache.empty(cfg, n), starts)
    for name in ("action_mean", "next_prop", "gmm_logits", "gmm_mean", "gmm_log_sigma"):
        step = torch.stack([getattr(o, name) for o in outs], dim=1)
        torch.testing.assert_close(step, getattr(seq, name), atol=1e-5, rtol=0)


def test_sequence_with_saved_prefix_equals_continued_stepping():
    torch.manual_seed(1)
    cfg = TINY
    model = BehaviorWorldModel(cfg).eval()
    n, warm, t = 4, 13, 11
    prop, act, z = _inputs(n, warm + t, cfg, seed=3)
    starts = torch.zeros(n, warm + t, dtype=torch.bool)
    starts[2, 5] = True                       # reset inside the warm-up (prefix partly invalid)
    starts[3, warm + 4] = True                # reset inside the segment
    with torch.no_grad():
        outs, _ = _step_all(model, prop, act, z, starts)
        _, prefix = _step_all(model, prop[:, :warm], act[:, :warm], z[:, :warm], starts[:, :warm])
        seq = model.core_sequence(prop[:, warm:], act[:, warm:], z[:, warm:], prefix.clone(),
                                  starts[:, warm:])
    step = torch.stack([o.action_mean for o in outs[warm:]], dim=1)
    torch.testing.assert_close(step, seq.action_mean, atol=1e-5, rtol=0)


def test_receptive_field_grows_with_depth():
    cfg = ModelConfig(width=16, num_layers=3, num_heads=2, window=4, ffn_ratio=1,
                      encoder_hidden=(8,), decoder_hidden=(8,), critic_hidden=(8,))
    model = BehaviorWorldModel(cfg).eval()
    t = 12
    prop, act, z = _inputs(1, t, cfg)
    prop.requires_grad_(True)
    out = model.core_sequence(prop, act, z, KVCache.empty(cfg, 1), torch.zeros(1, t, dtype=torch.bool))
    out.action_mean[0, -1].sum().backward()
    seen = (prop.grad[0].abs().sum(-1) > 0).nonzero().flatten()
    assert seen.min().item() == t - 1 - cfg.num_layers * (cfg.window - 1)


def test_sequence_mask_and_positions():
    valid = torch.tensor([[False, True, True]])
    starts = torch.tensor([[False, False, True, False]])
    m = sequence_mask(valid, starts, window=3)[0, 0]
    expected = torch.tensor([
        # prefix -3 -2 -1 | seg 0 1 2 3
        [0, 1, 1, 1, 0, 0, 0],
        [0, 0, 1, 1, 1, 0, 0],
        [0, 0, 0, 0, 0, 1, 0],
        [0, 0, 0, 0, 0, 1, 1]], dtype=torch.bool)
    assert torch.equal(m, expected)
    pos = segment_positions(torch.tensor([7]), starts)
    assert pos.tolist() == [[7, 8, 0, 1]]


def test_fsq_has_exactly_32_levels_and_straight_through_gradient():
    z = torch.linspace(-8, 8, 20001, requires_grad=True)
    q = fsq_quantize(z, 32)
    values = torch.unique(q.detach())
    assert len(values) == 32
    torch.testing.assert_close(values, torch.linspace(-1, 1, 32), atol=1e-6, rtol=0)
    assert torch.unique(fsq_codes(z, 32)).tolist() == list(range(32))
    q.sum().backward()
    bounded_grad = (1 - torch.tanh(z.detach()) ** 2) * (1 - 1e-6)
    torch.testing.assert_close(z.grad, bounded_grad)      # d tanh / dz: rounding is the identity
    assert (z.grad[8000:12000] > 0).all()


def test_gmm_log_likelihood_matches_direct_computation():
    g = torch.Generator().manual_seed(0)
    n, k, d = 5, 4, 6
    z, logits = torch.randn(n, d, generator=g), torch.randn(n, k, generator=g)
    mean, log_sigma = torch.randn(n, k, d, generator=g), 0.3 * torch.randn(n, k, d, generator=g)
    got = gmm_log_prob(z, logits, mean, log_sigma)
    pi = torch.softmax(logits.double(), -1)
    for i in range(n):
        total = 0.0
        for j in range(k):
            dens = 1.0
            for c in range(d):
                s = math.exp(log_sigma[i, j, c].item())
                dens *= math.exp(-0.5 * ((z[i, c].item() - mean[i, j, c].item()) / s) ** 2) / (
                    s * math.sqrt(2 * math.pi))
            total += pi[i, j].item() * dens
        assert got[i].item() == pytest.approx(math.log(total), abs=1e-5)


def test_command_filter_inside_unchanged_outside_retracted_onto_ellipsoid():
    g = torch.Generator().manual_seed(0)
    n, k, d = 64, 4, 8
    logits = torch.randn(n, k, generator=g)
    mean = 3 * torch.randn(n, k, d, generator=g)
    log_sigma = 0.5 * torch.randn(n, k, d, generator=g)
    # Commands around component 0 at Mahalanobis radii from 0.5 to 10.
    direction = torch.randn(n, d, generator=g)
    direction = direction / direction.norm(dim=-1, keepdim=True)
    radius = torch.linspace(0.5, 10.0, n)
    z = mean[:, 0] + radius[:, None] * direction * torch.exp(log_sigma[:, 0])
    out, k_star, d2, retracted = command_filter(z, logits, mean, log_sigma, radius=3.0)
    idx = torch.arange(n)
    mu, sigma = mean[idx, k_star], torch.exp(log_sigma[idx, k_star])
    inside = d2 <= 9.0
    assert inside.any() and (~inside).any()
    assert torch.equal(out[inside], z[inside])
    assert torch.equal(retracted, ~inside)
    d2_out = (((out[~inside] - mu[~inside]) / sigma[~inside]) ** 2).sum(-1)
    torch.testing.assert_close(d2_out, torch.full_like(d2_out, 9.0), atol=1e-4, rtol=1e-5)
    # radial: the retracted command lies on the segment from the mode to the request
    dz, dout = z - mu, out - mu
    cos = (dz * dout).sum(-1) / (dz.norm(dim=-1) * dout.norm(dim=-1))
    torch.testing.assert_close(cos[~inside], torch.ones_like(cos[~inside]), atol=1e-5, rtol=0)
    # k* is the most responsible component
    resp = torch.log_softmax(logits, -1) + torch.stack([
        torch.distributions.Normal(mean[:, j], torch.exp(log_sigma[:, j])).log_prob(z).sum(-1)
        for j in range(k)], -1)
    assert torch.equal(k_star, resp.argmax(-1))
    # the first step after reset is unfiltered
    first = torch.ones(n, dtype=torch.bool)
    out_first, *_ = command_filter(z, logits, mean, log_sigma, 3.0, first_step=first)
    assert torch.equal(out_first, z)


def test_presets_sizes():
    paper = BehaviorWorldModel(PRESETS["paper"])
    core = sum(p.numel() for n, p in paper.named_parameters() if not n.startswith(("encoder", "decoder")))
    assert 4.8e6 < core < 5.0e6                      # the report's 4.9M-parameter core
    tiny = BehaviorWorldModel(TINY)
    assert tiny.policy_parameters() < 3e5


def test_tracking_policy_runs_and_resets():
    torch.manual_seed(0)
    model = BehaviorWorldModel(TINY)
    policy = TrackingPolicy(model)
    policy.reset(num_envs=3)
    for i in range(5):
        a = policy.act(torch.randn(3, PROP.size), torch.zeros(3, ACTION_DIM), torch.randn(3, REF_DIM))
        assert a.shape == (3, 29)
        if i == 2:
            policy.reset(torch.tensor([True, False, False]))
    assert policy.cache.pos.tolist() == [2, 5, 5]


def test_tracking_policy_filters_with_previous_prediction_except_first_step():
    torch.manual_seed(0)
    model = BehaviorWorldModel(TINY)
    policy = TrackingPolicy(model, radius=0.5)          # tight radius: commands get retracted
    policy.reset(num_envs=2)
    g = torch.Generator().manual_seed(1)
    inputs = [(torch.randn(2, PROP.size, generator=g), torch.zeros(2, ACTION_DIM), 3 * torch.randn(2, REF_DIM, generator=g))
              for _ in range(3)]
    policy.act(*inputs[0])
    assert policy.last_retracted is None                 # first step: no prediction, unfiltered
    prev = policy.prev
    cache = policy.cache.clone()
    policy.act(*inputs[1])
    assert policy.last_retracted.all()
    # the filtered command is what the core consumed
    masked = inputs[1][2].clone()
    masked.view(2, 10, 44)[..., 38:41] = 0.0           # deployment mode: no root translation
    prop_n, ref_n = model.normalize(inputs[1][0], masked)
    z, *_ = command_filter(model.encode(ref_n), prev.gmm_logits, prev.gmm_mean, prev.gmm_log_sigma, 0.5)
    with torch.no_grad():
        expected, _ = model.core_step(prop_n, inputs[1][1], z, KVCache(cache.k, cache.v, cache.valid, cache.pos))
    torch.testing.assert_close(policy.prev.action_mean, expected.action_mean)
    policy.reset(torch.tensor([True, False]))
    policy.act(*inputs[2])
    assert policy.last_retracted.tolist() == [False, True]   # env 0 was just reset
