"""ONNX export of the deployment step: parity with torch over a long rollout (past the attention
window, across a reset), the deployment step equal to the training model's cached step, metadata."""

import json

import numpy as np
import pytest
import torch

from wbc.config import PRESETS
from wbc.deploy import DeployedPolicy
from wbc.layout import ACTION_DIM, NUM_FUTURE_FRAMES, PROP, REF_DIM, REF_FRAME
from wbc.model import BehaviorWorldModel, TrackingPolicy



pytestmark = pytest.mark.usefixtures("one_torch_thread")

def _model(seed=0):
    torch.manual_seed(seed)
    model = BehaviorWorldModel(PRESETS["tiny"])
    # non-trivial normalizer statistics, so that normalization is part of what is compared
    for norm in (model.prop_norm, model.ref_norm):
        norm.mean.normal_(0.0, 0.5)
        norm.var.uniform_(0.5, 2.0)
    return model


def _inputs(rng, n):
    return (rng.normal(size=(n, PROP.size)).astype(np.float32), rng.normal(size=(n, ACTION_DIM)).astype(np.float32),
            rng.normal(size=(n, REF_DIM)).astype(np.float32))


def _rollout(policies, steps=45, n=3, reset_at=(17, 30), radius_masks=False):
    rng = np.random.default_rng(0)
    actions = [[] for _ in policies]
    for t in range(steps):
        if t in reset_at:
            done = np.zeros(n, bool)
            done[t % n] = True
            for p in policies:
                p.reset(done)
        prop, prev, ref = _inputs(rng, n)
        for j, p in enumerate(policies):
            actions[j].append(np.asarray(p.act(prop, prev, ref)))
    return [np.stack(a) for a in actions]


def test_deployment_step_equals_the_training_models_cached_step():
    model = _model()
    window = model.cfg.window
    reference = TrackingPolicy(model, filter_commands=True, radius=3.0)
    reference.reset(num_envs=3)
    deployed = DeployedPolicy.from_model(model, radius=3.0, num_envs=3)
    a_ref, a_dep = _rollout([reference, deployed], steps=5 * window)
    np.testing.assert_allclose(a_dep, a_ref, atol=1e-5)
    assert deployed.filtered_steps.sum() > 0


def test_the_deployed_policy_never_sees_the_root_translation():
    model = _model()
    p1, p2 = (DeployedPolicy.from_model(model, num_envs=2) for _ in range(2))
    rng = np.random.default_rng(1)
    for _ in range(5):
        prop, prev, ref = _inputs(rng, 2)
        other = ref.copy()
        other.reshape(2, NUM_FUTURE_FRAMES, REF_FRAME.size)[:, :, REF_FRAME["root_pos"]] = \
            rng.normal(size=(2, NUM_FUTURE_FRAMES, 3)) * 10
        np.testing.assert_array_equal(p1.act(prop, prev, ref), p2.act(prop, prev, other))


def test_onnx_parity_over_a_long_rollout_across_resets(tmp_path):
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (a dependency: pip install -e .)")
    from wbc.deploy import DeploymentStep
    from wbc.export_onnx import export_onnx, onnx_session, read_metadata
    model = _model()
    path = export_onnx(DeploymentStep(model, radius=3.0), tmp_path / "policy.onnx")
    torch_policy = DeployedPolicy.from_model(model, radius=3.0, num_envs=3)
    onnx_policy = DeployedPolicy.from_onnx(path, num_envs=3)
    steps = 6 * model.cfg.window                              # wraps the ring buffer several times
    a_torch, a_onnx = _rollout([torch_policy, onnx_policy], steps=steps)
    np.testing.assert_allclose(a_onnx, a_torch, atol=1e-4)
    np.testing.assert_array_equal(onnx_policy.retracted_steps, torch_policy.retracted_steps)
    np.testing.assert_array_equal(onnx_policy.filtered_steps, torch_policy.filtered_steps)
    meta = read_metadata(onnx_session(path))
    assert len(meta["joint_names"]) == 29 and len(meta["kp"]) == 29 and len(meta["default_pose"]) == 29
    assert len(meta["action_scale"]) == 29 and meta["window"] == model.cfg.window
    assert meta["filter_radius"] == 3.0 and meta["observation_layout"]["ref_frames"] == 10
    assert json.dumps(meta["observation_layout"]["prop"][-1]) == '["joint_vel", 38, 67]'


def test_cli_export_writes_a_loadable_model(tmp_path, tiny_checkpoint):
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (a dependency: pip install -e .)")
    from typer.testing import CliRunner

    from cli import wbc_app
    tiny_checkpoint(tmp_path)
    result = CliRunner().invoke(wbc_app, ["export", "--checkpoint", str(tmp_path), "--out", str(tmp_path / "p.onnx")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "p.onnx").exists()
    missing = CliRunner().invoke(wbc_app, ["export", "--checkpoint", str(tmp_path / "nope"), "--out", str(tmp_path / "q.onnx")])
    assert missing.exit_code == 1 and "not found" in missing.output and "Traceback" not in missing.output
