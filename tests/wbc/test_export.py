"""ONNX export of the deployment step: parity with torch over a long rollout (past the attention
window, across a reset), the deployment step equal to the training model's cached step, metadata;
int8 weights within their documented tolerance of float32; the MLP step's export."""

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from wbc.config import PRESETS
from wbc.deploy import DeployedPolicy
from wbc.layout import ACTION_DIM, NUM_FUTURE_FRAMES, PROP, REF_DIM, REF_FRAME
from wbc.model import BehaviorWorldModel, TrackingPolicy



pytestmark = pytest.mark.usefixtures("one_torch_thread")

def _model(seed=0, **overrides):
    torch.manual_seed(seed)
    model = BehaviorWorldModel(replace(PRESETS["tiny"], **overrides))
    # non-trivial normalizer statistics, so that normalization is part of what is compared
    for norm in (model.prop_norm, model.ref_norm):
        norm.mean.normal_(0.0, 0.5)
        norm.var.uniform_(0.5, 2.0)
    return model


def _inputs(rng, n):
    return (rng.normal(size=(n, PROP.size)).astype(np.float32), rng.normal(size=(n, ACTION_DIM)).astype(np.float32),
            rng.normal(size=(n, REF_DIM)).astype(np.float32))


def _rollout(policies, steps=45, n=3, reset_at=(17, 30)):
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


#: int8 weights (`wbc export --weights int8`) against float32, in normalized action units (a joint
#: target moves by action_scale, 0.07-0.55 rad, per unit), measured on the tiny preset with the
#: paper's 32-frame window over 6 windows with resets (3 seeds): without the filter max
#: 0.0068-0.0071, mean 0.0014-0.0015 (the actions' RMS is 0.08-0.09); with the filter the mean
#: is 0.0017-0.0020 and p99 0.007-0.018, but a step where int8 rounding hands the command to
#: another GMM mode (nearly equally responsible in an untrained model) retracts it onto that
#: mode's ellipsoid instead: max 0.087-0.106. docs/wbc-eval.md, "int8 weights".
INT8_MAX_NO_FILTER, INT8_MEAN, INT8_P99_FILTER, INT8_MAX_FILTER = 0.02, 0.005, 0.05, 0.2


@pytest.mark.parametrize("filter_commands", [False, True])
def test_int8_weights_stay_within_their_tolerance_of_float32(tmp_path, filter_commands):
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (a dependency: pip install -e .)")
    from wbc.deploy import DeploymentStep
    from wbc.export_onnx import export_onnx, onnx_session, read_metadata
    model = _model(window=32)
    step = DeploymentStep(model, radius=3.0, filter_commands=filter_commands)
    f32 = export_onnx(step, tmp_path / "f32.onnx")
    int8 = export_onnx(step, tmp_path / "int8.onnx", weights="int8")
    assert read_metadata(onnx_session(int8))["weights"] == "int8"
    assert int8.stat().st_size < 0.4 * f32.stat().st_size
    policies = [DeployedPolicy.from_onnx(p, num_envs=3) for p in (f32, int8)]
    a_f32, a_int8 = _rollout(policies, steps=6 * 32, reset_at=(70, 130))
    err = np.abs(a_int8 - a_f32)
    assert err.mean() <= INT8_MEAN, err.mean()
    if filter_commands:
        assert np.percentile(err, 99) <= INT8_P99_FILTER and err.max() <= INT8_MAX_FILTER, err.max()
        agree = policies[0].retracted_steps == policies[1].retracted_steps
        assert agree.all(), (policies[0].retracted_steps, policies[1].retracted_steps)
    else:
        assert err.max() <= INT8_MAX_NO_FILTER, err.max()
    late = err[2 * 32:]                        # no drift once the ring buffer has wrapped
    assert late.mean() <= INT8_MEAN


def _mlp(seed=0):
    from wbc.mlp_policy import MLPPolicy
    torch.manual_seed(seed)
    model = MLPPolicy(PRESETS["tiny"])
    for norm in (model.prop_norm, model.ref_norm):
        norm.mean.normal_(0.0, 0.5)
        norm.var.uniform_(0.5, 2.0)
    torch.nn.init.normal_(model.actor[-1].weight, std=0.1)     # actions of the size a trained one gives
    return model.eval()


def test_mlp_onnx_parity_over_a_long_rollout_across_resets(tmp_path):
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (a dependency: pip install -e .)")
    from wbc.export_onnx import export_onnx, onnx_session, read_metadata
    from wbc.mlp_policy import MLPDeploymentStep
    model = _mlp()
    path = export_onnx(MLPDeploymentStep(model), tmp_path / "mlp.onnx")
    meta = read_metadata(onnx_session(path))
    assert meta["model_type"] == "mlp" and meta["state_names"] == ["pos"] and "filter_radius" not in meta
    assert meta["inputs"] == ["prop", "prev_action", "ref", "reset", "pos"] and len(meta["kp"]) == 29
    torch_policy = DeployedPolicy.from_model(model, num_envs=3)
    onnx_policy = DeployedPolicy.from_onnx(path, num_envs=3)
    int8_policy = DeployedPolicy.from_onnx(export_onnx(MLPDeploymentStep(model), tmp_path / "q.onnx",
                                                       weights="int8"), num_envs=3)
    a_torch, a_onnx, a_int8 = _rollout([torch_policy, onnx_policy, int8_policy], steps=200, reset_at=(70, 130))
    assert np.abs(a_torch).mean() > 0.05                      # the comparison is not of zeros
    np.testing.assert_allclose(a_onnx, a_torch, atol=1e-5)
    np.testing.assert_array_equal(onnx_policy.state[0], torch_policy.state[0])   # episode positions
    assert np.abs(a_int8 - a_torch).mean() <= INT8_MEAN
    assert onnx_policy.filtered_steps.sum() == 0 and not onnx_policy.has_filter
    # the deployment mask is inside the graph: the reference-root translation changes nothing
    rng = np.random.default_rng(1)
    prop, prev, ref = _inputs(rng, 2)
    other = ref.copy()
    other.reshape(2, NUM_FUTURE_FRAMES, REF_FRAME.size)[:, :, REF_FRAME["root_pos"]] += 10.0
    p1, p2 = (DeployedPolicy.from_onnx(path, num_envs=2) for _ in range(2))
    np.testing.assert_array_equal(p1.act(prop, prev, ref), p2.act(prop, prev, other))


def test_cli_exports_an_mlp_run_and_int8_weights(tmp_path, tiny_checkpoint):
    pytest.importorskip("onnxruntime", reason="onnxruntime not installed (a dependency: pip install -e .)")
    from typer.testing import CliRunner

    from cli import wbc_app
    from wbc.export_onnx import onnx_session, read_metadata
    run = tiny_checkpoint(tmp_path / "mlp", model_type="mlp")
    result = CliRunner().invoke(wbc_app, ["export", "--checkpoint", str(run), "--out", str(tmp_path / "m.onnx")])
    assert result.exit_code == 0, result.output
    assert read_metadata(onnx_session(tmp_path / "m.onnx"))["model_type"] == "mlp"
    bwm = tiny_checkpoint(tmp_path / "bwm")
    result = CliRunner().invoke(wbc_app, ["export", "--checkpoint", str(bwm), "--out", str(tmp_path / "q.onnx"),
                                          "--weights", "int8"])
    assert result.exit_code == 0, result.output
    assert read_metadata(onnx_session(tmp_path / "q.onnx"))["weights"] == "int8"
    bad = CliRunner().invoke(wbc_app, ["export", "--checkpoint", str(bwm), "--out", str(tmp_path / "x.onnx"),
                                       "--weights", "int4"])
    assert bad.exit_code == 1 and "float32, int8" in bad.output and "Traceback" not in bad.output
