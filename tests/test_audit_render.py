"""Audit previews: key frames, mesh simplification, real MuJoCo offscreen renders (small), no-GL message."""

from __future__ import annotations

import atexit
import ctypes.util
import json
import os
import shutil
import subprocess
import sys
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from terrainforge.audit.render import RenderParams, cluster_decimate, key_frames, preview_done, render_previews
from terrainforge.dataset import ClipRecord, Primitive, write_dataset
from terrainforge.export import CATEGORY_RGBA
from terrainforge.loaders import load_motion

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "motions"
TINY = RenderParams(width=160, height=120, anim_width=96, anim_height=72, max_anim_frames=5, max_keyframes=2)
# The browser test's screenshot for the docs wants full-size previews; the default run stays tiny.
PREVIEW = RenderParams(max_anim_frames=40) if os.environ.get("TERRAINFORGE_AUDIT_SCREENSHOT") else TINY


def example_records(stride: int = 5) -> list[ClipRecord]:
    """The example clips with their ground-truth boxes as primitives (contact spans from the
    generator's contact list), every `stride`-th frame: real motions and terrain, no annotation run."""
    records = []
    for name in ("climb_stairs", "sit_on_seat", "step_up_box"):
        motion = load_motion(EXAMPLES / f"{name}.npz")
        truth = json.loads((EXAMPLES / f"{name}.terrain.json").read_text())
        primitives = []
        for i, box in enumerate(truth["boxes"]):
            spans = [(c["first_frame"], c["last_frame"]) for c in truth["meta"]["contacts"] if c["support"] == i]
            first, last = (min(s[0] for s in spans), max(s[1] for s in spans)) if spans else (0, 0)
            links = sorted({c["link"] for c in truth["meta"]["contacts"] if c["support"] == i})
            primitives.append(Primitive(center=np.array(box["center"]), half_size=np.array(box["half_size"]),
                                        quat=np.array(box["quat"]), category=box["category"],
                                        first_frame=first // stride, last_frame=last // stride,
                                        num_points=10, links=tuple(links)))
        records.append(ClipRecord(clip_id=f"{name}-example", source=f"{name}.npz",
                                  qpos=motion.qpos[::stride].astype(np.float32), floor_z=truth["floor_z"],
                                  category=truth["meta"]["family"].split("_")[-1].replace("seat", "chair"),
                                  primitives=tuple(primitives), fps=motion.fps / stride,
                                  penetration_max=0.003, contacts_on_support=0.95, contact_seconds=4.0))
    return records


def test_key_frames_are_mid_contact_spread_and_bounded():
    base = example_records(stride=1)[0]  # climb_stairs: one box per tread
    frames = key_frames(base, 2)
    assert len(frames) == 2
    mids = sorted(((p.first_frame + p.last_frame) // 2, i) for i, p in enumerate(base.primitives))
    assert frames == [mids[0], mids[-1]]  # the first and last contact of the clip
    flat = ClipRecord(clip_id="f", source="f", qpos=base.qpos[:101], floor_z=0.0, category="none")
    assert key_frames(flat, 4) == [(25, None), (50, None), (75, None)]


def test_cluster_decimate_keeps_the_surface_and_valid_faces():
    import trimesh
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    same_v, same_f = cluster_decimate(sphere.vertices, sphere.faces, 1e-6)
    assert len(same_f) == len(sphere.faces) and len(same_v) == len(sphere.vertices)
    v, f = cluster_decimate(sphere.vertices, sphere.faces, 0.02)
    assert 50 < len(f) < len(sphere.faces) / 4
    assert f.min() == 0 and f.max() == len(v) - 1 and len(np.unique(f)) == len(v)
    radius = np.linalg.norm(v, axis=1)
    assert np.all(np.abs(radius - 0.1) < 0.02)  # merged vertices stay within a cell of the surface
    # faces keep their outward orientation
    normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.mean(np.einsum("ij,ij->i", normals, v[f].mean(1)) > 0) > 0.95


@lru_cache(maxsize=1)
def rendered_examples():
    """The example clips rendered for real (MuJoCo EGL, spawned workers), once per test process
    (the browser test shows the same previews): (folder, records, failures, completions)."""
    from terrainforge.robot import resolve_robot_path
    folder = Path(tempfile.mkdtemp(prefix="audit-render-"))
    atexit.register(shutil.rmtree, folder, True)
    records = example_records()
    done = []
    failures = render_previews(list(enumerate(records)), folder, str(resolve_robot_path()), PREVIEW, 2,
                               on_done=lambda i, status, detail: done.append((i, status)))
    return folder, records, failures, done


@pytest.fixture
def rendered():
    return rendered_examples()


def box_pixels(image: np.ndarray, category: str) -> float:
    """Share of pixels in the hue of `category`'s boxes (lit faces are darker or lighter)."""
    rgb = np.array(CATEGORY_RGBA[category][:3])
    pixels = image[..., :3].reshape(-1, 3) / 255.0
    norm = pixels / np.maximum(np.linalg.norm(pixels, axis=1, keepdims=True), 1e-6)
    return float(np.mean(norm @ (rgb / np.linalg.norm(rgb)) > 0.985))


def test_previews_are_rendered_with_boxes_and_an_animation(rendered):
    from PIL import Image
    folder, records, failures, done = rendered
    assert failures == {} and sorted(done) == [(0, "ok"), (1, "ok"), (2, "ok")]
    for index, record in enumerate(records):
        out = folder / "previews" / f"{index:04d}"
        manifest = json.loads((out / "preview.json").read_text())
        assert manifest["clip_id"] == record.clip_id and preview_done(folder, index, record.clip_id, PREVIEW)
        assert 1 <= len(manifest["keyframes"]) <= PREVIEW.max_keyframes
        for key in manifest["keyframes"]:
            image = np.asarray(Image.open(out / key["file"]).convert("RGB"))
            assert image.shape == (PREVIEW.height, PREVIEW.width, 3)
            focus = record.primitives[key["primitive"]]
            assert box_pixels(image, focus.category) > 0.02, (record.clip_id, key)  # the touched box is in view
            assert image.std() > 20  # not a blank frame
        gif = Image.open(out / manifest["animation"])
        assert gif.size == (PREVIEW.anim_width, PREVIEW.anim_height) and 2 <= gif.n_frames <= PREVIEW.max_anim_frames
    assert not preview_done(folder, 0, records[0].clip_id, RenderParams(width=200))  # other parameters: render again


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is not None, reason="OSMesa is installed here: "
                    "MUJOCO_GL=osmesa would render, so a machine without GL cannot be imitated this way")
def test_no_gl_fails_in_one_line_naming_what_to_install(tmp_path):
    data = tmp_path / "data.parquet"
    write_dataset(example_records()[2:], data, {}, "robot")
    env = dict(os.environ, MUJOCO_GL="osmesa", COLUMNS="400")
    result = subprocess.run([sys.executable, "-c", "import cli; cli.terrainforge_app()", "audit", "--data", str(data),
                             "--dir", str(tmp_path / "audit"), "--no-serve", "--workers", "1", "--quiet",
                             "--category", "box"], env=env, capture_output=True, text=True, timeout=120,
                            cwd=Path(__file__).resolve().parent.parent)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert "offscreen rendering is not available" in lines[0] and "apt-get install libegl1" in lines[0]
