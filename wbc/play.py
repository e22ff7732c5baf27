"""`wbc play`: stream one clip through the deployed policy (`wbc.stream.LiveTracker`) and render
the rollout to a video offscreen (`MUJOCO_GL=egl` when no display), the reference drawn as a
translucent ghost and the clip's terrain boxes in the scene; or watch it in the MuJoCo viewer.

The scene is the training scene (collision geometry, no visual meshes), so what is drawn is what
collides.
"""

from __future__ import annotations

import os
from pathlib import Path

if not os.environ.get("DISPLAY"):
    # MuJoCo picks its OpenGL platform when it is first imported: offscreen EGL without a display
    os.environ.setdefault("MUJOCO_GL", "egl")

from wbc.deploy import DEFAULT_RADIUS, DeployedPolicy
from wbc.stream import LOOKAHEAD_FRAMES, LiveTracker

GHOST_RGBA = (0.3, 0.6, 1.0, 0.35)
VIDEO_HINT = "writing a video needs imageio and imageio-ffmpeg: pip install 'terrainforge[video]'"


class PlayError(RuntimeError):
    """A problem the user can fix; printed as one line."""


def rollout_clip(policy: DeployedPolicy, record) -> LiveTracker:
    """Stream every frame of `record` (floor-shifted as in training) through a `LiveTracker`;
    the last frame is repeated to fill the look-ahead, so the robot tracks the clip to its end."""
    from wbc.data import MotionLibrary
    lib = MotionLibrary.from_records([record])
    info = lib.clips[0]
    tracker = LiveTracker(policy, boxes=(info.box_center, info.box_half_size, info.box_quat))
    frames = list(lib.qpos) + [lib.qpos[-1]] * LOOKAHEAD_FRAMES
    for frame in frames:
        tracker.push(frame)
        if tracker.ready:
            tracker.step()
    return tracker


def render_video(tracker: LiveTracker, path: str | Path, width: int = 640, height: int = 480,
                 fps: int = 50) -> Path:
    """Offscreen render of `tracker.history` (robot solid, reference ghost) into an mp4."""
    try:
        import imageio.v2 as imageio
    except ImportError as error:
        raise PlayError(f"{VIDEO_HINT} ({error})") from error
    import mujoco
    m = tracker.model
    robot, ghost = mujoco.MjData(m), mujoco.MjData(m)
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = 1                       # the robot's collision geoms are its only geometry
    cam = mujoco.MjvCamera()
    cam.distance, cam.azimuth, cam.elevation = 3.5, 135.0, -15.0
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        renderer = mujoco.Renderer(m, height, width)
    except Exception as error:
        raise PlayError(f"offscreen rendering unavailable ({error}); set MUJOCO_GL=egl before anything "
                        f"imports mujoco, or run with a display") from error
    try:
        writer = imageio.get_writer(str(path), fps=fps, macro_block_size=1)
    except Exception as error:
        raise PlayError(f"{VIDEO_HINT} ({error})") from error
    with writer:
        for qpos, ref in tracker.history:
            robot.qpos[:] = qpos
            ghost.qpos[:] = ref
            mujoco.mj_forward(m, robot)
            mujoco.mj_forward(m, ghost)
            cam.lookat[:] = [qpos[0], qpos[1], 0.6]
            renderer.update_scene(robot, cam, opt)
            scene = renderer.scene
            first = scene.ngeom
            mujoco.mjv_addGeoms(m, ghost, opt, mujoco.MjvPerturb(), mujoco.mjtCatBit.mjCAT_DYNAMIC, scene)
            for g in range(first, scene.ngeom):
                scene.geoms[g].rgba[:] = GHOST_RGBA
            writer.append_data(renderer.render())
    renderer.close()
    return path


def view(tracker: LiveTracker) -> None:
    """Replay the rollout in the interactive MuJoCo viewer (needs a display)."""
    import time

    import mujoco
    import mujoco.viewer
    m, d = tracker.model, mujoco.MjData(tracker.model)
    with mujoco.viewer.launch_passive(m, d) as v:
        for qpos, _ in tracker.history:
            if not v.is_running():
                break
            d.qpos[:] = qpos
            mujoco.mj_forward(m, d)
            v.sync()
            time.sleep(0.02)


def play(checkpoint: str, data: str, clip: str, video: str | None = None, radius: float = DEFAULT_RADIUS,
         filter_commands: bool = True, width: int = 640, height: int = 480) -> dict:
    """`wbc play`: returns a summary (clip, steps, filter statistics, video path)."""
    from wbc.evaluate import EvalError, load_models
    from wbc.splits import read_records
    try:
        model = next(iter(load_models([checkpoint]).values()))
        records = read_records(data)
    except (EvalError, ValueError) as error:
        raise PlayError(str(error)) from error
    match = [r for r in records if r.clip_id == clip]
    if not match:
        some = ", ".join(r.clip_id for r in records[:5])
        raise PlayError(f"{data}: no clip {clip!r} (of {len(records)} clips, e.g. {some})")
    policy = DeployedPolicy.from_model(model, radius, filter_commands)
    tracker = rollout_clip(policy, match[0])
    out = {"clip": clip, "steps": len(tracker.history),
           "filter_acted": int(policy.retracted_steps.sum()), "filter_judged": int(policy.filtered_steps.sum())}
    if video:
        out["video"] = str(render_video(tracker, video, width, height))
    elif os.environ.get("DISPLAY"):
        view(tracker)
    else:
        raise PlayError("no display for the viewer: pass --video out.mp4 to render offscreen")
    return out
