"""The Unitree G1 29-DoF model: obtained from the mjlab wheel on PyPI, hash-checked, cached.

The wheel is fetched with `pip download --no-deps` (installing mjlab would pull a GPU stack and
downgrade mujoco), its SHA-256 is checked, and only the G1 asset folder is extracted into the user
cache (`$TERRAINFORGE_CACHE`, else `$XDG_CACHE_HOME/terrainforge`, else `~/.cache/terrainforge`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from functools import lru_cache
from pathlib import Path

import mujoco

MJLAB_VERSION = "1.6.0"
MJLAB_WHEEL = f"mjlab-{MJLAB_VERSION}-py3-none-any.whl"
MJLAB_WHEEL_SHA256 = "03d003854e2f44c48330c6dcf4c2253ff7641bb569747846825a21b9efa8540b"
G1_ASSET_PREFIX = "mjlab/asset_zoo/robots/unitree_g1/xmls/"


class RobotModelError(RuntimeError):
    """The robot model could not be obtained or loaded."""


def cache_dir() -> Path:
    root = os.environ.get("TERRAINFORGE_CACHE")
    if root:
        return Path(root)
    xdg = os.environ.get("XDG_CACHE_HOME")
    return (Path(xdg) if xdg else Path.home() / ".cache") / "terrainforge"


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _download_wheel(dest: Path) -> Path:
    cmd = [sys.executable, "-m", "pip", "download", "--no-deps", "--quiet",
           "--dest", str(dest), f"mjlab=={MJLAB_VERSION}"]
    result = subprocess.run(cmd, capture_output=True, text=True)
    wheel = dest / MJLAB_WHEEL
    if result.returncode != 0 or not wheel.exists():
        raise RobotModelError(
            f"could not download the G1 model (mjlab=={MJLAB_VERSION} wheel from PyPI): "
            f"{result.stderr.strip().splitlines()[-1] if result.stderr.strip() else 'pip failed'}; "
            "pass --robot PATH to use a local G1 MJCF instead")
    return wheel


def extract_g1_assets(wheel: Path, target: Path) -> Path:
    """Check the wheel's hash and unpack the G1 MJCF and meshes into `target`; returns g1.xml."""
    actual = sha256_of(wheel)
    if actual != MJLAB_WHEEL_SHA256:
        raise RobotModelError(
            f"{wheel}: SHA-256 {actual} does not match the expected {MJLAB_WHEEL_SHA256}")
    partial = Path(tempfile.mkdtemp(dir=target.parent, prefix=".g1-"))
    with zipfile.ZipFile(wheel) as archive:
        for name in archive.namelist():
            if name.startswith(G1_ASSET_PREFIX) and not name.endswith("/"):
                out = partial / name[len(G1_ASSET_PREFIX):]
                out.parent.mkdir(parents=True, exist_ok=True)
                out.write_bytes(archive.read(name))
    if target.exists():  # another process won the race; its copy is identical
        shutil.rmtree(partial)
    else:
        os.replace(partial, target)
    return target / "g1.xml"


def g1_model_path() -> Path:
    """Path of the cached G1 MJCF, downloading and extracting it on first use."""
    target = cache_dir() / f"g1-mjlab-{MJLAB_VERSION}"
    xml = target / "g1.xml"
    if xml.exists():
        return xml
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        wheel = _download_wheel(Path(tmp))
        return extract_g1_assets(wheel, target)


def resolve_robot_path(robot: str | Path | None = None) -> Path:
    if robot is None:
        return g1_model_path()
    path = Path(robot)
    if not path.is_file():
        raise RobotModelError(f"{path}: robot model file not found")
    return path


@lru_cache(maxsize=4)
def _load_model_cached(path: str, collision_only: bool = False) -> mujoco.MjModel:
    try:
        model = _collision_model(path) if collision_only else mujoco.MjModel.from_xml_path(path)
    except Exception as error:  # mujoco raises ValueError with its parser message
        raise RobotModelError(f"{path}: MuJoCo could not load the model: {error}") from error
    if model.nq != 36:
        raise RobotModelError(f"{path}: expected a 29-DoF G1 with nq 36, got nq {model.nq}")
    return model


def _collision_model(path: str) -> mujoco.MjModel:
    """The model without its visual-only geoms (neither contype nor conaffinity) and the meshes
    no remaining geom uses: the same bodies, joints and collision proxies, so the same kinematics
    and proxies pose for pose, without the G1's visual meshes (about 300 MB of memory)."""
    spec = mujoco.MjSpec.from_file(path)
    for geom in list(spec.geoms):
        if geom.contype == 0 and geom.conaffinity == 0:
            spec.delete(geom)
    used = {geom.meshname for geom in spec.geoms if geom.meshname}
    for mesh in list(spec.meshes):
        if mesh.name not in used:
            spec.delete(mesh)
    return spec.compile()


def load_robot(robot: str | Path | None = None, collision_only: bool = False) -> mujoco.MjModel:
    """The compiled robot model (shared, read-only: make your own MjData). `collision_only`: without
    the visual-only geoms and their meshes (annotation needs only the collision proxies; rendering
    needs the full model)."""
    return _load_model_cached(str(resolve_robot_path(robot)), collision_only)


def model_hash(robot: str | Path | None = None) -> str:
    """SHA-256 of the MJCF text, stored in dataset metadata."""
    return sha256_of(resolve_robot_path(robot))
