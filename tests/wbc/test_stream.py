"""Live streaming: a clip fed frame by frame through the 0.2 s look-ahead buffer gives exactly the
evaluation env's observations and actions (same physics, same deployment policy)."""

import numpy as np
import pytest
import torch

from terrainforge.dataset import ClipRecord, Primitive
from wbc.config import PRESETS
from wbc.data import MotionLibrary
from wbc.deploy import DeployedPolicy
from wbc.evaluate import EvalEnv
from wbc.model import BehaviorWorldModel
from wbc.robot_sim import default_joint_pose
from wbc.stream import LOOKAHEAD_FRAMES, LiveTracker


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _clip(frames=80):
    t = np.arange(frames) * 0.02
    q = np.zeros((frames, 36))
    q[:, 0] = 0.3 * t                                      # walking forward onto a box
    q[:, 2], q[:, 3], q[:, 7:] = 0.76, 1.0, default_joint_pose()
    q[:, 7:] += 0.1 * np.sin(2 * np.pi * t)[:, None]
    box = Primitive(kind="box", center=np.array([2.0, 0.0, 0.05]), half_size=np.array([0.3, 0.5, 0.05]),
                    quat=np.array([1.0, 0.0, 0.0, 0.0]))
    return ClipRecord("walk", "walk.npz", q, 0.0, "box", (box,))


def test_streamed_rollout_equals_the_eval_env():
    torch.manual_seed(0)
    model = BehaviorWorldModel(PRESETS["tiny"])
    rec = _clip()
    lib = MotionLibrary.from_records([rec])
    env = EvalEnv(lib, 1)
    obs = env.reset()
    env_policy = DeployedPolicy.from_model(model)
    info = lib.clips[0]
    tracker = LiveTracker(DeployedPolicy.from_model(model), boxes=(info.box_center, info.box_half_size, info.box_quat))
    stream = iter(lib.qpos)
    with pytest.raises(RuntimeError, match="look-ahead"):
        tracker.step()
    while not tracker.ready:
        tracker.push(next(stream))
    assert len(tracker.buffer) == LOOKAHEAD_FRAMES + 1
    for t in range(40):
        a_env = env_policy.act(obs.prop, obs.prev_action, obs.ref)[0]
        obs = env.step(a_env[None]).obs
        a_live = tracker.step()
        tracker.push(next(stream))
        np.testing.assert_array_equal(a_live, a_env)
        np.testing.assert_allclose(tracker.data.qpos, env.datas[0].qpos, atol=1e-12)
    env.close()
    robot, tracked = tracker.history[-1]
    np.testing.assert_allclose(tracked, lib.qpos[40])        # 40 steps in: tracking frame 40


@pytest.mark.slow
def test_wbc_play_renders_a_video_with_the_ghost(tmp_path, tiny_checkpoint):
    """Slow: a fresh process (MuJoCo picks EGL at import) loading torch and mujoco again."""
    pytest.importorskip("imageio", reason="imageio not installed (pip install 'terrainforge[video]')")
    import os
    import subprocess
    import sys
    from pathlib import Path

    from terrainforge.dataset import write_dataset
    ROOT = Path(__file__).resolve().parents[2]
    rec = _clip(frames=12)
    write_dataset([rec], tmp_path / "d.parquet", parameters={}, robot_hash="")
    tiny_checkpoint(tmp_path)
    video = tmp_path / "out.mp4"
    args = ["play", "--checkpoint", str(tmp_path), "--data", str(tmp_path / "d.parquet"), "--clip", "walk",
            "--video", str(video), "--width", "64", "--height", "48"]
    # a fresh process: MuJoCo chooses its OpenGL platform (EGL here) when first imported
    env = dict(os.environ, MUJOCO_GL="egl")
    run = [sys.executable, "-c", "from cli import wbc_app; wbc_app()"]
    result = subprocess.run(run + args, capture_output=True, text=True, env=env, cwd=ROOT)
    if result.returncode == 1 and "rendering unavailable" in result.stderr:
        pytest.skip(f"no offscreen OpenGL here: {result.stderr.strip()}")
    assert result.returncode == 0, result.stderr
    assert "12 steps" in result.stdout and video.stat().st_size > 0
    import imageio.v2 as imageio
    assert imageio.get_reader(str(video)).count_frames() == 12
    missing = subprocess.run(run + args[:5] + ["--clip", "nope", "--video", str(video)], capture_output=True,
                             text=True, env=env, cwd=ROOT)
    assert missing.returncode == 1 and "no clip 'nope'" in missing.stderr and "Traceback" not in missing.stderr
