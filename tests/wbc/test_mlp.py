"""Comparisons on the same harness (issue 12 part 5): the plain MLP tracker (`wbc train --model
mlp`, the report's "w/o BWM" ablation) and the policy trained without terrain data
(`wbc train --no-terrain`)."""

import csv
import json
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fake_env import FakeTrackingEnv  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from wbc.mlp_policy import MLPPolicy  # noqa: E402
from wbc.train import TrainError, load_model, load_policy, train  # noqa: E402

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "motions"

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _fake(num_envs, seed, num_threads):
    return FakeTrackingEnv(num_envs=num_envs, seed=seed, episode_length=11, terminate_prob=0.05)


def _run(out, iterations, resume=False, **kwargs):
    return train(None, out, preset_name="tiny", num_envs=6, iterations=iterations, resume=resume,
                 seed=3, num_threads=1, save_every=1, quiet=True, env_factory=_fake, log=lambda s: None,
                 **kwargs)


def test_mlp_resume_is_exact(tmp_path):
    straight = _run(tmp_path / "straight", 4, model_type="mlp")
    _run(tmp_path / "split", 2, model_type="mlp")
    resumed = _run(tmp_path / "split", 4, resume=True)          # the checkpoint says "mlp"
    assert isinstance(resumed.model, MLPPolicy) and isinstance(straight.model, MLPPolicy)
    for a, b in [(straight.model, resumed.model), (straight.critic, resumed.critic)]:
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            assert torch.equal(sa[k], sb[k]), k
    rows = list(csv.DictReader(open(tmp_path / "split" / "log.csv")))
    straight_rows = list(csv.DictReader(open(tmp_path / "straight" / "log.csv")))
    assert [r["loss/value"] for r in rows] == [r["loss/value"] for r in straight_rows]
    assert [r["loss/surrogate"] for r in rows] == [r["loss/surrogate"] for r in straight_rows]
    # no world-model terms, and the update moved the actor
    assert all(float(r["loss/state"]) == 0.0 == float(r["loss/behavior"]) for r in rows)
    assert json.loads((tmp_path / "split" / "config.json").read_text())["model_type"] == "mlp"


def test_mlp_recomputed_log_probs_equal_the_rollout_and_it_has_no_world_model(tmp_path):
    trainer = _run(tmp_path / "r", 1, model_type="mlp")
    ppo = trainer.ppo
    trainer.collect()                                          # a fresh rollout, not yet updated
    torch.testing.assert_close(ppo.recompute_log_probs(), ppo.storage.log_probs, atol=1e-6, rtol=1e-6)
    names = {n.split(".")[0] for n, _ in trainer.model.named_parameters()}
    assert names == {"actor", "log_std"}                       # no encoder, heads or decoder
    assert ppo.cache.k.shape[0] == 0                           # zero-layer cache
    assert isinstance(load_model(tmp_path / "r"), MLPPolicy)
    with pytest.raises(TrainError, match="MLP"):
        load_policy(tmp_path / "r")                            # no KV cache / filter to wrap
    with pytest.raises(TrainError, match="model type"):
        _run(tmp_path / "bad", 1, model_type="lstm")


def test_mlp_deployment_masks_the_root_translation_and_resets():
    from wbc.deploy import DeployedPolicy, deployment_ref_mask
    from wbc.config import preset
    from wbc.layout import ACTION_DIM, PROP, REF_DIM
    torch.manual_seed(0)
    model = MLPPolicy(preset("tiny").model)
    torch.nn.init.normal_(model.actor[-1].weight)              # make the output depend on the input
    policy = DeployedPolicy.from_model(model, num_envs=2)
    rng = np.random.default_rng(0)
    prop, prev = rng.normal(size=(2, PROP.size)), rng.normal(size=(2, ACTION_DIM))
    ref = rng.normal(size=(2, REF_DIM))
    masked = ref * deployment_ref_mask()
    a = policy.act(prop, prev, ref)
    np.testing.assert_allclose(a, policy.act(prop, prev, masked), atol=1e-6)   # root translation unseen
    assert not policy.last_retracted.any() and policy.filtered_steps.sum() == 0   # no filter
    assert list(policy.state[0]) == [2, 2]
    policy.reset(np.array([True, False]))
    policy.act(prop, prev, ref)
    assert list(policy.state[0]) == [1, 3]


def test_no_terrain_trains_only_on_clips_without_primitives(tmp_path):
    from terrainforge.dataset import ClipRecord, Primitive, write_dataset
    from wbc.train import make_env

    def record(clip_id, primitives=()):
        qpos = np.zeros((10, 36))
        qpos[:, 2], qpos[:, 3] = 0.76, 1.0
        return ClipRecord(clip_id=clip_id, source=f"{clip_id}.npz", qpos=qpos, floor_z=0.0, category="none",
                          primitives=primitives)
    box = Primitive(kind="box", center=(1.0, 0.0, 0.1), half_size=(0.2, 0.2, 0.1), quat=(1.0, 0.0, 0.0, 0.0))
    recs = [record("flat_a"), record("climb_a", (box,)), record("flat_b"), record("climb_b", (box,))]
    write_dataset(recs, tmp_path / "d.parquet", parameters={}, robot_hash="")
    env = make_env(tmp_path / "d.parquet", 1, 0, 1, no_terrain=True)
    kept = {c.clip_id for c in env.library.clips}
    env.close()
    assert kept == {"flat_a", "flat_b"}
    write_dataset(recs[1::2], tmp_path / "t.parquet", parameters={}, robot_hash="")
    with pytest.raises(TrainError, match="without primitives"):
        make_env(tmp_path / "t.parquet", 1, 0, 1, no_terrain=True)
    _run(tmp_path / "run", 1, no_terrain=True)
    assert json.loads((tmp_path / "run" / "config.json").read_text())["no_terrain"] is True


def test_wbc_eval_compares_an_mlp_run_with_a_bwm_checkpoint(tmp_path, tiny_checkpoint):
    """`wbc train --model mlp` for 2 iterations on the example dataset, then `wbc eval` of it
    next to a BWM checkpoint on one table."""
    from cli import terrainforge_app, wbc_app
    data = tmp_path / "data.parquet"
    annotated = CliRunner().invoke(terrainforge_app, ["annotate", str(EXAMPLES), "--out", str(data), "--quiet"])
    assert annotated.exit_code == 0, annotated.output
    result = CliRunner().invoke(wbc_app, ["train", "--data", str(data), "--out", str(tmp_path / "mlp"),
                                          "--preset", "tiny", "--envs", "3", "--iterations", "2",
                                          "--threads", "1", "--quiet", "--model", "mlp"])
    assert result.exit_code == 0, result.output
    bwm = tiny_checkpoint(tmp_path / "bwm")
    out = tmp_path / "eval"
    result = CliRunner().invoke(wbc_app, ["eval", "--checkpoint", str(bwm), "--checkpoint", str(tmp_path / "mlp"),
                                          "--data", str(data), "--split", "terrain", "--clips", "all",
                                          "--out", str(out), "--envs", "3", "--threads", "1"])
    assert result.exit_code == 0, result.output
    assert "n/a" in result.output
    rows = {r["policy"]: r for r in json.loads((out / "results.json").read_text())}
    assert rows["mlp"]["model"] == "mlp" and rows["bwm"]["model"] == "bwm"
    assert rows["mlp"]["clips"] == rows["bwm"]["clips"] == 3
    assert np.isfinite(rows["mlp"]["mpkpe_mm"]) and rows["mlp"]["steps"] == rows["bwm"]["steps"]
    assert rows["mlp"]["r_safe"] == rows["mlp"]["retracted_pct"] == "n/a"
    assert 0 <= rows["bwm"]["retracted_pct"] <= 100
    bad = CliRunner().invoke(wbc_app, ["train", "--data", str(data), "--out", str(tmp_path / "x"),
                                       "--model", "lstm", "--quiet"])
    assert bad.exit_code == 1 and "model type" in bad.output and "Traceback" not in bad.output
