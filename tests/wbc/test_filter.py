"""The command filter: pass inside the radius, radial retraction onto the ellipsoid outside it,
the most responsible mode, the preceding prediction, the unfiltered first step."""

import numpy as np
import pytest
import torch

from wbc.config import PRESETS
from wbc.deploy import DeploymentStep
from wbc.layout import ACTION_DIM, PROP, REF_DIM
from wbc.model import BehaviorWorldModel, command_filter

D, K = 64, 4



pytestmark = pytest.mark.usefixtures("one_torch_thread")

def _gmm(seed=0):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(1, K, generator=g)
    mean = 3.0 * torch.randn(1, K, D, generator=g)
    log_sigma = 0.3 * torch.randn(1, K, D, generator=g)
    return logits, mean, log_sigma


def _m2(z, mu, log_sigma):
    return float((((z - mu) / torch.exp(log_sigma)) ** 2).sum())


def test_inside_the_radius_the_command_passes_unchanged():
    logits, mean, log_sigma = _gmm()
    u = torch.randn(1, D)
    u = u / u.norm()
    checked = 0
    for k in range(K):
        z = mean[:, k] + torch.exp(log_sigma[:, k]) * u * 2.9           # M^2 = 2.9^2 < 3^2
        out, k_star, m2, retracted = command_filter(z, logits, mean, log_sigma, radius=3.0)
        if int(k_star) == k:
            assert np.isclose(float(m2), 2.9 ** 2, rtol=1e-4)
            assert not bool(retracted) and torch.equal(out, z)
            checked += 1
    assert checked >= 3


def test_outside_it_lands_on_the_boundary_along_the_requested_direction():
    logits, mean, log_sigma = _gmm(1)
    g = torch.Generator().manual_seed(5)
    for _ in range(20):
        z = mean[:, 0] + 4.0 * torch.randn(1, D, generator=g)
        for radius in (1.0, 3.0, 6.0):
            out, k_star, m2, retracted = command_filter(z, logits, mean, log_sigma, radius=radius)
            k = int(k_star)
            mu, ls = mean[:, k], log_sigma[:, k]
            if _m2(z, mu, ls) <= radius ** 2:
                continue
            assert bool(retracted)
            assert np.isclose(_m2(out, mu, ls), radius ** 2, rtol=1e-4)     # exactly on the ellipsoid
            a, b = (out - mu)[0], (z - mu)[0]
            cos = float(a @ b / (a.norm() * b.norm()))
            assert cos > 1 - 1e-6 and float(a.norm()) < float(b.norm())   # same direction, shorter


def test_the_chosen_mode_is_the_argmax_responsibility():
    logits, mean, log_sigma = _gmm(2)
    g = torch.Generator().manual_seed(7)
    z = 3.0 * torch.randn(200, D, generator=g)
    L, M, S = (x.expand(200, *x.shape[1:]) for x in (logits, mean, log_sigma))
    _, k_star, _, _ = command_filter(z, L, M, S, radius=3.0)
    # responsibilities by hand, in float64
    z64, m64, s64 = z.double(), mean[0].double(), log_sigma[0].double()
    log_n = -0.5 * ((((z64[:, None] - m64) / torch.exp(s64)) ** 2).sum(-1) + 2 * s64.sum(-1) + D * np.log(2 * np.pi))
    resp = torch.log_softmax(logits[0].double(), -1) + log_n
    assert torch.equal(k_star, resp.argmax(-1))
    assert len(set(k_star.tolist())) > 1                      # the test exercises several modes


def test_the_first_step_after_reset_is_unfiltered():
    logits, mean, log_sigma = _gmm(3)
    z = mean[:, 0] + 100.0
    out, _, _, retracted = command_filter(z, logits, mean, log_sigma, 3.0, first_step=torch.tensor([True]))
    assert torch.equal(out, z) and not bool(retracted)


def test_deployment_step_filters_with_the_preceding_prediction():
    torch.manual_seed(0)
    model = BehaviorWorldModel(PRESETS["tiny"])
    step = DeploymentStep(model, radius=3.0)
    state = step.initial_state(1)
    x = (torch.randn(1, PROP.size), torch.zeros(1, ACTION_DIM), torch.randn(1, REF_DIM))
    out = step(*x, torch.tensor([True]), *state)
    assert not bool(out[-2])                                   # first step: unfiltered
    # second step: the GMM it is judged against is the one the first step predicted
    prev = out[5:8]
    out2 = step(*x, torch.tensor([False]), *out[1:8])
    z = model.encode(model.normalize(x[0], x[2] * step.ref_mask)[1])
    _, _, m2, retracted = command_filter(z, *prev, 3.0)
    assert bool(out2[-2]) == bool(retracted) and torch.allclose(out2[-1], m2)
    # a reset makes the next step unfiltered again, whatever the GMM says
    out3 = step(*x, torch.tensor([True]), *out2[1:8])
    assert not bool(out3[-2])
