"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def real_motions_dir() -> Path:
    """The shared real-clip folder `../shared/data/motions` (skips, with the reason, when absent)."""
    path = (REPO_ROOT / ".." / "shared" / "data" / "motions").resolve()
    if not path.is_dir():
        pytest.skip(f"real motion clips not found at {path} (expected ../shared/data/motions "
                    "next to the repository)")
    return path


@pytest.fixture(scope="session")
def g1_model():
    """The G1 MuJoCo model (downloaded once into the user cache)."""
    from terrainforge.robot import load_robot
    return load_robot()
