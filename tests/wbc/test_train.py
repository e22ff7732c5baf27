"""Training loop: resume exactness, logs and checkpoints, CLI errors, real-env smoke and learning."""

import csv

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fake_env import FakeTrackingEnv  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

from wbc.train import TrainError, load_policy, train  # noqa: E402


def _fake(num_envs, seed, num_threads):
    return FakeTrackingEnv(num_envs=num_envs, seed=seed, episode_length=11, terminate_prob=0.05)


def _run(out, iterations, resume=False):
    return train(None, out, preset_name="tiny", num_envs=6, iterations=iterations, resume=resume,
                 seed=3, num_threads=1, save_every=1, quiet=True, env_factory=_fake, log=lambda s: None)


def test_resume_is_exact(tmp_path):
    straight = _run(tmp_path / "straight", 4)
    _run(tmp_path / "split", 2)
    resumed = _run(tmp_path / "split", 4, resume=True)
    assert resumed.iteration == straight.iteration == 4
    for a, b in [(straight.model, resumed.model), (straight.critic, resumed.critic)]:
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            assert torch.equal(sa[k], sb[k]), k
    assert straight.ppo.learning_rate == resumed.ppo.learning_rate
    rows = list(csv.DictReader(open(tmp_path / "split" / "log.csv")))
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    straight_rows = list(csv.DictReader(open(tmp_path / "straight" / "log.csv")))
    assert [r["loss/value"] for r in rows] == [r["loss/value"] for r in straight_rows]


def test_checkpoints_logs_and_load_policy(tmp_path):
    _run(tmp_path, 2)
    assert (tmp_path / "checkpoint.pt").exists()
    assert (tmp_path / "checkpoints" / "iter_000002.pt").exists()
    header = next(csv.reader(open(tmp_path / "log.csv")))
    for column in ("iteration", "perf/samples_per_s", "reward/mean_step", "episode/mean_length",
                   "loss/surrogate", "loss/behavior", "policy/learning_rate"):
        assert column in header
    assert (tmp_path / "tb").is_dir()
    policy = load_policy(tmp_path / "checkpoint.pt")
    policy.reset(num_envs=2)
    from wbc.layout import ACTION_DIM, PROP, REF_DIM
    action = policy.act(np.zeros((2, PROP.size), np.float32), np.zeros((2, ACTION_DIM), np.float32),
                        np.zeros((2, REF_DIM), np.float32))
    assert action.shape == (2, 29) and np.isfinite(action).all()
    with pytest.raises(TrainError):
        _run(tmp_path, 3)                                   # existing run without --resume


def test_cli_reports_missing_and_wrong_datasets_without_traceback(tmp_path):
    from cli import wbc_app
    import pyarrow as pa
    import pyarrow.parquet as pq
    runner = CliRunner()
    result = runner.invoke(wbc_app, ["train", "--data", str(tmp_path / "nope.parquet"),
                                     "--out", str(tmp_path / "run"), "--quiet"])
    assert result.exit_code == 1
    assert "dataset not found" in result.output and "Traceback" not in result.output
    bad = tmp_path / "bad.parquet"
    pq.write_table(pa.table({"x": [1, 2, 3]}), bad)
    result = runner.invoke(wbc_app, ["train", "--data", str(bad), "--out", str(tmp_path / "run"), "--quiet"])
    assert result.exit_code == 1
    assert "not a terrainforge dataset" in result.output and "Traceback" not in result.output
    result = runner.invoke(wbc_app, ["train", "--data", str(bad), "--out", str(tmp_path / "run"), "--quiet",
                                     "--init-std", "0"])
    assert result.exit_code == 1 and "--init-std" in result.output and "Traceback" not in result.output


# ------------------------------------------------------------------------------ real env --

def _standing_dataset(path, seconds=4.0, pose="zero"):
    """A standing clip: the G1's zero pose (straight legs, root 0.793 m) or, with
    pose="knees_bent", the env's default stance with its feet on the floor."""
    from terrainforge.dataset import ClipRecord, write_dataset
    frames = int(seconds * 50)
    qpos = np.zeros((frames, 36), np.float32)
    qpos[:, 2] = 0.793
    qpos[:, 3] = 1.0
    if pose != "zero":
        import mujoco
        from wbc.robot_sim import build_scene, default_joint_pose, lowest_collision_z
        layout = build_scene()
        data = mujoco.MjData(layout.model)
        q = np.zeros(layout.model.nq)
        q[2], q[3] = 0.793, 1.0
        q[layout.joint_qpos] = default_joint_pose(pose)
        data.qpos[:] = q
        mujoco.mj_kinematics(layout.model, data)
        qpos[:, 7:] = default_joint_pose(pose)
        qpos[:, 2] = 0.793 - lowest_collision_z(layout.model, data, layout.robot_collision_geoms)
    record = ClipRecord(clip_id="stand", source="stand.npz", qpos=qpos, floor_z=0.0, category="none")
    write_dataset([record], path, parameters={}, robot_hash="")
    return path


def _real_env_available():
    try:
        import wbc.env  # noqa: F401
        from terrainforge.robot import g1_model_path  # noqa: F401
        g1_model_path()
        return True
    except Exception:
        return False


needs_env = pytest.mark.skipif(not _real_env_available(), reason="wbc.env or the G1 model unavailable")


@needs_env
def test_wbc_train_tiny_on_standing_clip(tmp_path):
    from cli import wbc_app
    data = _standing_dataset(tmp_path / "stand.parquet")
    result = CliRunner().invoke(wbc_app, ["train", "--data", str(data), "--out", str(tmp_path / "run"),
                                          "--preset", "tiny", "--envs", "4", "--iterations", "2",
                                          "--threads", "1", "--quiet"])
    assert result.exit_code == 0, result.output
    policy = load_policy(tmp_path / "run")
    assert policy.model.cfg.width == 64
    header = next(csv.reader(open(tmp_path / "run" / "log.csv")))
    for cause in ("anchor_height", "orientation", "ee_height", "clip_end", "time_out", "recovery_timeout"):
        assert f"episode_end/{cause}" in header          # which termination ended the episodes


@needs_env
def test_wbc_train_tiny_on_the_annotated_example_dataset(tmp_path):
    """The README's path: annotate the bundled examples, train two iterations, load the result."""
    from pathlib import Path

    from cli import terrainforge_app, wbc_app
    examples = Path(__file__).resolve().parents[2] / "examples" / "motions"
    data = tmp_path / "data.parquet"
    annotated = CliRunner().invoke(terrainforge_app, ["annotate", str(examples), "--out", str(data), "--quiet"])
    assert annotated.exit_code == 0, annotated.output
    result = CliRunner().invoke(wbc_app, ["train", "--data", str(data), "--out", str(tmp_path / "run"),
                                          "--preset", "tiny", "--envs", "4", "--iterations", "2",
                                          "--threads", "1", "--quiet"])
    assert result.exit_code == 0, result.output
    policy = load_policy(tmp_path / "run")
    assert policy.model.cfg.width == 64


@needs_env
@pytest.mark.parametrize("env_groups, model_type", [(1, "bwm"), (2, "bwm"), (2, "mlp")])
def test_resume_is_exact_on_the_real_env(tmp_path, env_groups, model_type):
    """2 iterations + --resume to 4 equals 4 straight iterations bit for bit with TrackingEnv:
    the env saves and restores its episodes (MuJoCo state, buffers, timers, RNG, sampler);
    also with split-batch collection (per-group KV caches merged at the end of each rollout),
    and for the MLP ablation (`--model mlp`)."""
    data = _standing_dataset(tmp_path / "stand.parquet", seconds=2.0)

    def run(out, iterations, resume=False):
        return train(data, out, preset_name="tiny", num_envs=4, iterations=iterations, resume=resume,
                     seed=5, num_threads=1, save_every=1, quiet=True, log=lambda s: None,
                     env_groups=None if resume else env_groups, model_type=model_type)
    straight = run(tmp_path / "straight", 4)
    run(tmp_path / "split", 2)
    resumed = run(tmp_path / "split", 4, resume=True)
    assert resumed.iteration == straight.iteration == 4
    for a, b in [(straight.model, resumed.model), (straight.critic, resumed.critic)]:
        sa, sb = a.state_dict(), b.state_dict()
        for k in sa:
            assert torch.equal(sa[k], sb[k]), k
    for k in ("prop", "ref", "ref_clean", "critic", "prev_action"):
        np.testing.assert_array_equal(getattr(straight.obs, k), getattr(resumed.obs, k), err_msg=k)
    rows = list(csv.DictReader(open(tmp_path / "split" / "log.csv")))
    straight_rows = list(csv.DictReader(open(tmp_path / "straight" / "log.csv")))
    for key in ("loss/value", "reward/mean_step", "episode/mean_length", "loss/behavior"):
        assert [r[key] for r in rows] == [r[key] for r in straight_rows], key
    sa, sb = straight.env.state_dict(), resumed.env.state_dict()
    np.testing.assert_array_equal(sa["physics"], sb["physics"])


@needs_env
def test_split_batch_collection_recomputes_exactly(tmp_path):
    """Split-batch collection (2 env groups, each with its own KV cache): the sequence-mode
    recompute of the rollout, attached to the saved prefix, reproduces its log-probabilities,
    and the merged cache continues the episodes of all envs."""
    from dataclasses import replace

    from wbc.config import preset
    from wbc.data import MotionLibrary
    from wbc.env import TrackingEnv
    from wbc.train import Trainer
    lib = MotionLibrary.from_dataset(_standing_dataset(tmp_path / "stand.parquet", seconds=2.0))
    env = TrackingEnv(lib, 6, seed=3, num_threads=2)
    trainer = Trainer(env, replace(preset("tiny", num_envs=6), env_groups=2), quiet=True)
    assert [(g.start, g.stop) for g in trainer._groups()] == [(0, 3), (3, 6)]
    trainer.iterate()
    trainer.collect()                         # starts from a non-empty prefix
    s = trainer.ppo.storage
    assert s.prefix.valid.any() and s.dones.any()
    torch.testing.assert_close(trainer.ppo.recompute_log_probs(), s.log_probs, atol=1e-5, rtol=1e-5)
    cache = trainer.ppo.cache
    assert cache.valid.shape[0] == 6 and trainer.ppo.groups is None
    assert torch.equal(cache.pos, torch.as_tensor(env.episode_step))   # every env's next frame
    env.close()


@needs_env
@pytest.mark.slow
def test_learning_on_standing_clip(tmp_path):
    """Tiny preset, short standing clip: return and episode length rise clearly in a few CPU minutes."""
    # The env's default stance (knees bent), not the zero pose: holding the zero pose needs
    # actions of -1.4 to -1.9 (normalized) on knees and elbows, and with zero actions the PD sag
    # lifts the wrists 0.22-0.25 m off that reference, so 94 % of episodes end on the
    # end-effector-height termination within 0.36 s whatever the noise (episode length 13-18
    # steps); 80 small iterations then cannot show learning.
    data = _standing_dataset(tmp_path / "stand.parquet", seconds=10.0, pose="knees_bent")
    # defaults throughout (initial action std 1.0)
    trainer = train(data, tmp_path / "run", preset_name="tiny", num_envs=32, iterations=80, seed=0,
                    num_threads=2, save_every=1000, quiet=True, log=lambda s: None)
    rows = list(csv.DictReader(open(tmp_path / "run" / "log.csv")))

    def mean(key, part):
        return np.nanmean([float(r[key]) for r in part])
    early, late = rows[2:10], rows[-8:]
    assert mean("episode/mean_return", late) > mean("episode/mean_return", early) + 0.2
    assert mean("episode/mean_length", late) > 1.3 * mean("episode/mean_length", early)
    assert trainer.iteration == 80


def test_missing_tensorboard_is_skipped_with_a_note(tmp_path, monkeypatch):
    import sys
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)     # import fails
    notes = []
    train(None, tmp_path, preset_name="tiny", num_envs=4, iterations=1, num_threads=1, quiet=True,
          env_factory=_fake, log=notes.append)
    assert any("TensorBoard logging off" in n for n in notes)
    assert (tmp_path / "log.csv").exists() and not (tmp_path / "tb").exists()


def test_config_json_records_the_env_tables(tmp_path):
    """EnvConfig is part of TrainConfig: a run's config.json holds its reward and termination rows
    and reads back equal (resume rebuilds the env from it)."""
    import json

    from wbc.config import REWARDS, TERMINATIONS, TrainConfig
    _run(tmp_path, 1)
    d = json.loads((tmp_path / "config.json").read_text())
    rows = d["env"]["rewards"]
    assert [r["func"] for r in rows] == [r.func for r in REWARDS]
    assert {r["func"]: r["gated"] for r in rows}["body_pos"] is True
    assert [r["threshold"] for r in d["env"]["terminations"]] == [t.threshold for t in TERMINATIONS]
    assert TrainConfig.from_dict(d) == TrainConfig.from_dict(TrainConfig.from_dict(d).to_dict())
    assert TrainConfig.from_dict(d).env.rewards == REWARDS


def test_device_cuda_falls_back_to_cpu_with_one_line(tmp_path):
    notes = []
    trainer = train(None, tmp_path, preset_name="tiny", num_envs=4, iterations=1, num_threads=1, quiet=True,
                    env_factory=_fake, log=notes.append, device="cuda")
    if torch.cuda.is_available():
        assert trainer.ppo.learner.log_std.device.type == "cuda"
        assert next(trainer.model.parameters()).device.type == "cpu"      # collection stays on the CPU
    else:
        assert [n for n in notes if "--device cuda" in n] == [
            f"note: --device cuda: no CUDA GPU available to torch {torch.__version__}; training on the CPU"]
        assert trainer.ppo.learner is trainer.model
    with pytest.raises(TrainError, match="--device"):
        train(None, tmp_path / "x", preset_name="tiny", num_envs=4, iterations=1, num_threads=1, quiet=True,
              env_factory=_fake, log=notes.append, device="tpu")


class _FallenStartsFake(FakeTrackingEnv):
    """Even envs start fallen and never rise: their episodes last 5x as long as the others'."""

    def __init__(self, **kwargs):
        super().__init__(episode_length=50, terminate_prob=0.0, **kwargs)
        self.fallen = np.arange(self.num_envs) % 2 == 0
        self.episode_length = np.where(self.fallen, 50, 10)      # per env

    def step(self, actions):
        result = super().step(actions)
        done = result.terminated | result.truncated
        result.info["episode"]["fallen_start"] = self.fallen[done].tolist()
        return result


def test_episode_length_of_reference_pose_starts_leaves_fallen_starts_out():
    """A fallen start that never rises lasts its whole recovery time: `episode/mean_length`
    mixes them in, `episode/mean_length_reference_start` (the learning criterion) does not."""
    from wbc.config import preset
    from wbc.train import Trainer
    env = _FallenStartsFake(num_envs=4, seed=0)
    trainer = Trainer(env, preset("tiny", num_envs=4, num_threads=1), quiet=True)
    for _ in range(5):                       # 24 steps each: several 10- and 50-step episodes
        stats = trainer.iterate()
    ref = list(trainer.episodes["length_reference_start"])
    assert ref and set(ref) == {10.0}
    assert stats["episode/mean_length_reference_start"] == 10.0
    assert stats["episode/mean_length"] > 10.0   # the fallen starts' 50-step episodes are in it


def test_ppo_overrides_are_parsed_by_field_type_and_refused_in_one_line(tmp_path):
    from wbc.config import PPOConfig, parse_overrides
    assert parse_overrides(["desired_kl=0.02", "num_epochs=3", "normalize_advantages=false",
                            "schedule=fixed"], PPOConfig) == \
        {"desired_kl": 0.02, "num_epochs": 3, "normalize_advantages": False, "schedule": "fixed"}
    for bad, words in ((["nope=1"], "FIELD=VALUE"), (["num_epochs=2.5"], "takes int values"),
                       (["desired_kl"], "FIELD=VALUE"), (["normalize_advantages=maybe"], "takes bool values")):
        with pytest.raises(ValueError, match=words):
            parse_overrides(bad, PPOConfig)
    from cli import wbc_app
    result = CliRunner().invoke(wbc_app, ["train", "--data", str(tmp_path / "none.parquet"), "--out",
                                          str(tmp_path / "run"), "--ppo", "num_epochs=x"])
    assert result.exit_code == 1 and "--ppo" in result.output and "Traceback" not in result.output
