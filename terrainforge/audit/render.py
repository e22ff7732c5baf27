"""Previews a person can judge at a glance: MuJoCo offscreen pictures of the robot at its key contact
frames with the reconstructed boxes, and a GIF of the whole clip.

Rendering runs in worker processes started with `spawn`: MuJoCo picks its GL backend when it is
first imported (`MUJOCO_GL`, `egl` by default here, which needs no display), so each worker
imports it fresh under the environment set before the pool starts.
"""

from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from terrainforge.audit.sampling import AuditError

PREVIEW_DIR = "previews"
NEIGHBOUR_REACH = 1.2  # m from the pelvis: boxes a step or two away share a key frame's view
PREVIEW_MANIFEST = "preview.json"
NO_GL_HELP = ("install EGL and Mesa's GL drivers (Debian/Ubuntu: apt-get install libegl1 libgl1-mesa-dri; "
              "with an NVIDIA GPU its driver's libEGL), or set MUJOCO_GL=osmesa with libosmesa6 installed")


class NoGLError(AuditError):
    """Offscreen rendering cannot start on this machine."""


@dataclass(frozen=True)
class RenderParams:
    """width, height: key-frame pictures (px, 64..1920 x 48..1080); anim_width, anim_height: GIF
    frames (px, 64..960 x 48..720); anim_fps: GIF frame rate (1..25); max_anim_frames: the clip is
    subsampled to at most this many GIF frames (2..600); max_keyframes: key contact frames per clip
    (1..8); box_alpha: opacity of the boxes not in contact at a key frame (0.1..1; the one in contact
    is drawn opaque, the others see-through so that feet inside or behind them stay visible);
    mesh_cell: the robot's meshes are simplified by merging vertices within cells of this size (m,
    0.0005..0.05)."""

    width: int = 640
    height: int = 480
    anim_width: int = 320
    anim_height: int = 240
    anim_fps: float = 10.0
    max_anim_frames: int = 120
    max_keyframes: int = 4
    box_alpha: float = 0.45
    mesh_cell: float = 0.012

    def __post_init__(self):
        ranges = {"width": (64, 1920), "height": (48, 1080), "anim_width": (64, 960),
                  "anim_height": (48, 720), "anim_fps": (1, 25), "max_anim_frames": (2, 600),
                  "max_keyframes": (1, 8), "box_alpha": (0.1, 1.0), "mesh_cell": (0.0005, 0.05)}
        for name, (lo, hi) in ranges.items():
            value = getattr(self, name)
            if not lo <= value <= hi:
                raise AuditError(f"render parameter {name} = {value}: must be in [{lo}, {hi}]")


def key_frames(record, max_keyframes: int) -> list[tuple[int, int | None]]:
    """(frame, primitive index or None) pairs: the middle of each primitive's contact span, at most
    `max_keyframes` spread evenly over the clip in time; a clip without primitives gets evenly
    spaced frames."""
    t_max = record.num_frames - 1
    spans = sorted(((min(max((p.first_frame + p.last_frame) // 2, 0), t_max), i)
                    for i, p in enumerate(record.primitives)))
    if not spans:
        count = min(max_keyframes, 3, record.num_frames)
        return [(int(round(t_max * (k + 1) / (count + 1))), None) for k in range(count)]
    if len(spans) > max_keyframes:
        picks = np.unique(np.round(np.linspace(0, len(spans) - 1, max_keyframes)).astype(int))
        spans = [spans[k] for k in picks]
    return [(int(t), int(i)) for t, i in spans]


def _view_azimuth(record) -> float:
    """Azimuth (degrees) looking across the main direction of travel, 30 degrees off square so that
    boxes keep some depth; a clip that stays in place is seen from its first frame's front-left."""
    xy = np.asarray(record.qpos[:, :2], np.float64)
    if np.ptp(xy, axis=0).max() > 0.3:
        centred = xy - xy.mean(0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        heading = math.degrees(math.atan2(vt[0, 1], vt[0, 0]))
    else:
        w, x, y, z = np.asarray(record.qpos[0, 3:7], np.float64)
        heading = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return heading + 90.0 + 30.0


def cluster_decimate(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering simplification: vertices (V, 3) merged per cubic cell of side `cell` (their
    mean), faces (F, 3) remapped, collapsed and duplicate faces dropped (orientation kept).
    Returns (V', 3) float64 and (F', 3) int32 with every vertex used."""
    vertices = np.asarray(vertices, np.float64)
    keys = np.floor(vertices / cell).astype(np.int64)
    keys -= keys.min(0)
    span = keys.max(0) + 1
    # one integer per cell (and per face below): 1-D np.unique is ~10x faster than axis=0
    _, inverse = np.unique((keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2], return_inverse=True)
    inverse = inverse.reshape(-1)
    counts = np.bincount(inverse)
    merged = np.stack([np.bincount(inverse, weights=vertices[:, j]) for j in range(3)], 1) / counts[:, None]
    tri = inverse[np.asarray(faces)]
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    ordered = np.sort(tri, axis=1)
    n = counts.size
    if n < 2 ** 21:
        _, first = np.unique((ordered[:, 0] * n + ordered[:, 1]) * n + ordered[:, 2], return_index=True)
    else:  # the packed key would overflow int64
        _, first = np.unique(ordered, axis=0, return_index=True)
    tri = tri[np.sort(first)]
    used, compact = np.unique(tri, return_inverse=True)
    return merged[used], compact.reshape(-1, 3).astype(np.int32)


def _read_binary_stl(path: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(3F, 3) corner positions and (F, 3) faces of a binary STL, or None for any other file."""
    raw = Path(path).read_bytes()
    if len(raw) < 84:
        return None
    count = int(np.frombuffer(raw, "<u4", 1, 80)[0])
    if len(raw) != 84 + 50 * count:
        return None
    record = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attr", "<u2")])
    corners = np.frombuffer(raw, record, count, 84)["corners"].reshape(-1, 3).astype(np.float64)
    return corners, np.arange(3 * count).reshape(-1, 3)


@lru_cache(maxsize=64)
def _decimated_mesh(path: str, cell: float) -> tuple[np.ndarray, np.ndarray]:
    # Binary STL (the G1's meshes) is read directly: importing trimesh costs a worker ~2 s, and
    # the clustering merges STL's repeated corners anyway.
    mesh = _read_binary_stl(path)
    if mesh is None:
        import trimesh
        loaded = trimesh.load(path, force="mesh")
        mesh = (loaded.vertices, loaded.faces)
    return cluster_decimate(mesh[0], mesh[1], cell)


def _simplify_meshes(spec, cell: float) -> None:
    """Replace each file mesh by its decimated copy: the G1's visual meshes have 390k triangles,
    which a software GL (llvmpipe, what EGL falls back to without a GPU) draws at ~3 frames/s;
    clustered to `cell` they look the same at preview size."""
    meshdir = Path(spec.meshdir)
    for mesh in spec.meshes:
        if not mesh.file:
            continue
        vertices, faces = _decimated_mesh(str(meshdir / mesh.file), cell)
        mesh.file = ""
        mesh.uservert = vertices.reshape(-1).tolist()
        mesh.userface = faces.reshape(-1).tolist()


def _scene(record, robot_path: str, params: RenderParams):
    import mujoco

    from terrainforge.export import scene_spec
    spec = scene_spec(record, robot_path)
    _simplify_meshes(spec, params.mesh_cell)
    spec.visual.global_.offwidth = max(params.width, params.anim_width)
    spec.visual.global_.offheight = max(params.height, params.anim_height)
    spec.visual.quality.shadowsize = 1024
    spec.visual.headlight.ambient = [0.45, 0.45, 0.45]
    spec.visual.headlight.diffuse = [0.55, 0.55, 0.55]
    spec.add_texture(name="audit_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, rgb1=[0.75, 0.85, 0.95],
                     rgb2=[1.0, 1.0, 1.0], width=64, height=384)
    # A checker floor gives scale and height cues that a flat colour does not (0.5 m squares).
    spec.add_texture(name="audit_grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                     builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, rgb1=[0.82, 0.82, 0.8],
                     rgb2=[0.68, 0.68, 0.66], width=256, height=256)
    material = spec.add_material(name="audit_grid", texrepeat=[10, 10], reflectance=0.0)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "audit_grid"
    floor = spec.geom("floor")
    floor.material = "audit_grid"
    floor.size = [floor.size[0], floor.size[1], 0.5]  # the third size is the render grid: 5 cm made 40k quads
    centre = np.asarray(record.qpos[:, :2], np.float64).mean(0)
    spec.worldbody.add_light(name="audit_sun", pos=[centre[0], centre[1], 6.0], dir=[0.3, 0.2, -1.0],
                             diffuse=[0.6, 0.6, 0.6], castshadow=True)
    model = spec.compile()
    terrain = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"terrain_{i}")
               for i in range(len(record.primitives))]
    for i, geom in enumerate(terrain):  # neighbouring boxes of one colour would merge into one
        model.geom_rgba[geom, :3] *= 1.0 - 0.18 * (i % 2)
    return model, terrain


def _renderer(model, height: int, width: int):
    import mujoco
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as error:  # ImportError, mujoco.FatalError, RuntimeError from the GL backends
        backend = os.environ.get("MUJOCO_GL", "")
        raise NoGLError(f"MuJoCo offscreen rendering is not available (MUJOCO_GL={backend or 'unset'}: "
                        f"{str(error).splitlines()[0][:160]}): {NO_GL_HELP}") from None


def _frame_camera(model, data, record, t: int, primitive: int | None, azimuth: float, fovy: float):
    """Free camera framing the robot at frame `t`, the primitive it touches there and the boxes
    next to the robot (a tread is judged against its neighbours)."""
    import mujoco

    from terrainforge.geometry import box_corners, quat_to_matrix
    data.qpos[:] = record.qpos[t]
    mujoco.mj_kinematics(model, data)
    robot = data.xpos[1:model.nbody]
    points = [robot.min(0) - 0.15, robot.max(0) + 0.15]
    pelvis = record.qpos[t, :2]
    for i, p in enumerate(record.primitives):
        if i == primitive or np.linalg.norm(np.asarray(p.center[:2]) - pelvis) < NEIGHBOUR_REACH:
            corners = box_corners(np.asarray(p.center), np.asarray(p.half_size), quat_to_matrix(np.asarray(p.quat)))
            points += [corners.min(0), corners.max(0)]
    lo, hi = np.min(points, 0), np.max(points, 0)
    lo[2] = min(lo[2], record.floor_z)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.lookat[:] = (lo + hi) / 2
    radius = max(float(np.linalg.norm(hi - lo)) / 2, 0.8)
    cam.distance = 1.15 * radius / math.sin(math.radians(fovy) / 2)
    cam.azimuth = azimuth
    cam.elevation = -20.0
    return cam


def _tracking_cameras(model, data, record, frames: np.ndarray, azimuth: float, fovy: float):
    """One camera per animation frame following the pelvis (smoothed over 1 s so the view does not
    shake with the gait), at a fixed distance that fits the robot and any box within reach."""
    import mujoco
    root = np.asarray(record.qpos[:, :3], np.float64)
    k = max(1, int(round(record.fps)))
    kernel = np.ones(k) / k
    padded = np.pad(root, ((k // 2, k - 1 - k // 2), (0, 0)), mode="edge")
    smooth = np.stack([np.convolve(padded[:, j], kernel, mode="valid") for j in range(3)], 1)
    distance = 1.1 / math.sin(math.radians(fovy) / 2)  # a 2.2 m tall view: the robot and a step or two
    cameras = []
    for t in frames:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = [smooth[t, 0], smooth[t, 1], smooth[t, 2] - 0.25]  # mid-body, also up on a platform
        cam.distance = distance
        cam.azimuth = azimuth
        cam.elevation = -20.0
        cameras.append(cam)
    return cameras


def _set_alpha(model, terrain: list[int], focus: int | None, alpha: float) -> None:
    for i, geom in enumerate(terrain):
        model.geom_rgba[geom, 3] = 1.0 if (focus is None or i == focus) else alpha


def _save_gif(frames: list[np.ndarray], path: Path, fps: float) -> None:
    """One palette for the whole clip (fewer bytes, no flicker between frames), no dithering."""
    from PIL import Image
    images = [Image.fromarray(f) for f in frames]
    palette = images[len(images) // 2].quantize(colors=96, method=Image.Quantize.MEDIANCUT)
    quantized = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
    tmp = path.with_name(f".{path.name}.tmp")
    quantized[0].save(tmp, format="GIF", save_all=True, append_images=quantized[1:],
                      duration=int(round(1000 / fps)), loop=0, disposal=1)
    os.replace(tmp, path)


def render_clip(record, robot_path: str, out_dir: str | Path, params: RenderParams) -> dict:
    """Render one clip's key frames (PNG) and animation (GIF) into `out_dir`; returns the manifest
    (file names relative to `out_dir`, frames, seconds), also written to `out_dir/preview.json`."""
    import time

    import mujoco
    from PIL import Image

    from terrainforge.audit.verdicts import write_json_atomic

    start = time.perf_counter()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model, terrain = _scene(record, robot_path, params)
    data = mujoco.MjData(model)
    fovy = float(model.vis.global_.fovy)
    azimuth = _view_azimuth(record)
    keyframes = []
    renderer = _renderer(model, params.height, params.width)
    try:
        for k, (t, primitive) in enumerate(key_frames(record, params.max_keyframes)):
            cam = _frame_camera(model, data, record, t, primitive, azimuth, fovy)
            _set_alpha(model, terrain, primitive, params.box_alpha)
            renderer.update_scene(data, camera=cam)
            name = f"key{k}.png"
            Image.fromarray(renderer.render()).save(out_dir / name, optimize=True)
            label = f"t = {t / record.fps:.2f} s"
            if primitive is not None:
                p = record.primitives[primitive]
                label += (f": box {primitive + 1} of {len(record.primitives)} ({p.category}, drawn solid) "
                          f"under {', '.join(sorted(p.links)) or '?'}")
            keyframes.append({"file": name, "frame": t, "primitive": primitive, "label": label})
    finally:
        renderer.close()

    stride = max(1, int(round(record.fps / params.anim_fps)))
    stride = max(stride, int(math.ceil(record.num_frames / params.max_anim_frames)))
    frames = np.arange(0, record.num_frames, stride)
    _set_alpha(model, terrain, None, 1.0)
    for geom in terrain:
        model.geom_rgba[geom, 3] = 0.8
    renderer = _renderer(model, params.anim_height, params.anim_width)
    pictures = []
    try:
        for t, cam in zip(frames, _tracking_cameras(model, data, record, frames, azimuth, fovy)):
            data.qpos[:] = record.qpos[t]
            mujoco.mj_kinematics(model, data)
            renderer.update_scene(data, camera=cam)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0  # halves software-GL frame time
            pictures.append(renderer.render().copy())
    finally:
        renderer.close()
    _save_gif(pictures, out_dir / "clip.gif", record.fps / stride)
    manifest = {"clip_id": record.clip_id, "keyframes": keyframes, "animation": "clip.gif",
                "animation_frames": len(frames), "animation_fps": record.fps / stride,
                "params": asdict(params), "seconds": round(time.perf_counter() - start, 3)}
    write_json_atomic(out_dir / PREVIEW_MANIFEST, manifest)
    return manifest


def preview_dir(folder: str | Path, index: int) -> Path:
    return Path(folder) / PREVIEW_DIR / f"{index:04d}"


def preview_done(folder: str | Path, index: int, clip_id: str, params: RenderParams) -> bool:
    """True when the clip's previews exist for these parameters (a rerun renders only the rest)."""
    import json
    try:
        manifest = json.loads((preview_dir(folder, index) / PREVIEW_MANIFEST).read_text())
    except (FileNotFoundError, ValueError):
        return False
    return manifest.get("clip_id") == clip_id and manifest.get("params") == asdict(params)


def _worker_init() -> None:
    import signal
    # Each worker is one clip's renderer: software GL's own threads would only fight the others.
    os.environ.setdefault("LP_NUM_THREADS", "1")
    # Ctrl-C is the parent's to handle (it stops the pool); workers printing tracebacks help nobody.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _render_job(record, robot_path: str, out_dir: str, params: RenderParams):
    try:
        return "ok", render_clip(record, robot_path, out_dir, params)
    except NoGLError as error:
        return "nogl", str(error)
    except Exception as error:  # one bad clip must not stop the others: its reason is shown
        return "failed", f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}"


def render_previews(jobs: list[tuple[int, object]], folder: str | Path, robot_path: str,
                    params: RenderParams, workers: int, on_done=None) -> dict[int, str]:
    """Render `jobs` ((sample index, ClipRecord) pairs) into `folder/previews/` with `workers`
    spawned processes; `on_done(index, status, detail)` after each clip. Returns the failures
    (index -> reason, also written to the clip's `failed.txt`). Raises NoGLError at once when
    offscreen GL cannot start."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    os.environ.setdefault("MUJOCO_GL", "egl")
    failures: dict[int, str] = {}
    context = multiprocessing.get_context("spawn")
    pool = ProcessPoolExecutor(max_workers=max(1, workers), mp_context=context, initializer=_worker_init)
    try:
        futures = {pool.submit(_render_job, record, robot_path, str(preview_dir(folder, index)), params): index
                   for index, record in jobs}
        for future in as_completed(futures):
            index = futures[future]
            status, detail = future.result()
            if status == "nogl":
                raise NoGLError(detail)
            if status == "failed":
                failures[index] = detail
                out = preview_dir(folder, index)
                out.mkdir(parents=True, exist_ok=True)
                (out / "failed.txt").write_text(detail + "\n")
            else:
                (preview_dir(folder, index) / "failed.txt").unlink(missing_ok=True)
            if on_done is not None:
                on_done(index, status, detail)
    except BrokenProcessPool as error:
        pool.shutdown(wait=False, cancel_futures=True)
        raise AuditError(f"a rendering process died ({error}); run again to render the remaining clips") from None
    except NoGLError:
        # every worker fails as fast without GL: wait for them, so that no worker is cut off while
        # the pool's manager thread still talks to it (it would print a traceback at exit)
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    except BaseException:
        # Ctrl-C: stop now. A clip cut short has no preview.json, so a rerun renders it again.
        for process in list((pool._processes or {}).values()):
            process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    return failures
