"""Motion library: dataset reading errors, FK precompute, terrain/flat mix, adaptive sampling."""

from __future__ import annotations

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from terrainforge.dataset import ClipRecord, Primitive, write_dataset
from wbc.data import AdaptiveSampler, MotionLibrary, MotionLibraryError
from wbc.robot_sim import default_joint_pose

BOX = Primitive(center=np.array([1.0, 0.0, 0.15]), half_size=np.array([0.3, 0.3, 0.15]),
                quat=np.array([1.0, 0, 0, 0]), category="box")


def clip(cid: str, frames: int = 100, prims=(), floor_z: float = 0.0) -> ClipRecord:
    q = np.zeros((frames, 36), np.float32)
    q[:, 2], q[:, 3], q[:, 7:] = 0.76 + floor_z, 1.0, default_joint_pose()
    q[:, 0] = np.arange(frames) * 0.01  # walk forward 0.5 m/s
    return ClipRecord(cid, cid, q, floor_z, "box" if prims else "none", tuple(prims))


def test_schema_error_names_the_file(tmp_path):
    bad = tmp_path / "not_ours.parquet"
    pq.write_table(pa.table({"x": [1, 2]}), bad)
    with pytest.raises(MotionLibraryError, match="not_ours.parquet"):
        MotionLibrary.from_dataset(bad)
    with pytest.raises(MotionLibraryError, match="missing.parquet"):
        MotionLibrary.from_dataset(tmp_path / "missing.parquet")


def test_dataset_round_trip(tmp_path):
    out = tmp_path / "d.parquet"
    write_dataset([clip("a"), clip("b", 60, [BOX], floor_z=0.1)], out, {}, "hash")
    lib = MotionLibrary.from_dataset(out)
    assert lib.num_clips == 2 and list(lib.clip_length) == [100, 60]
    assert list(lib.is_terrain) == [False, True]
    # floor shifted to 0, primitives with it
    np.testing.assert_allclose(lib.qpos[lib.clip_start[1], 2], 0.76, atol=1e-6)
    np.testing.assert_allclose(lib.clips[1].box_center[0], [1.0, 0.0, 0.05], atol=1e-6)


def test_fk_and_velocities():
    lib = MotionLibrary.from_records([clip("a")])
    assert lib.body_pos.shape == (100, 14, 3) and lib.body_quat.shape == (100, 14, 4)
    np.testing.assert_allclose(lib.body_lin_vel[:, :, 0], 0.5, atol=1e-4)
    np.testing.assert_allclose(lib.body_ang_vel, 0.0, atol=1e-6)
    np.testing.assert_allclose(lib.qvel[:, 0], 0.5, atol=1e-4)
    np.testing.assert_allclose(lib.body_pos[:, 0], lib.qpos[:, :3], atol=1e-6)  # pelvis = root


def test_frame_index_never_wraps():
    lib = MotionLibrary.from_records([clip("a", 30), clip("b", 40)])
    idx = lib.frame_index(np.array([0, 0, 1]), np.array([29, 500, 45]))
    assert list(idx) == [29, 29, 30 + 39]


def test_terrain_probability():
    lib = MotionLibrary.from_records([clip(f"f{i}") for i in range(4)] + [clip(f"t{i}", 200, [BOX]) for i in range(3)])
    s = AdaptiveSampler(lib)
    c, _ = s.sample(np.random.default_rng(0), 20000)
    frac = lib.is_terrain[c].mean()
    assert abs(frac - 0.2) < 0.015  # 5 sigma ~ 0.014


@pytest.mark.parametrize("terrain", [False, True])
def test_single_kind_falls_back(terrain):
    lib = MotionLibrary.from_records([clip(f"c{i}", 80, [BOX] if terrain else []) for i in range(2)])
    c, start = AdaptiveSampler(lib).sample(np.random.default_rng(1), 500)
    assert lib.is_terrain[c].all() == terrain and (lib.is_terrain[c].any() == terrain)
    assert (start <= lib.clip_length[c] - 2).all()


def test_adaptive_sampling_prefers_failed_bins():
    lib = MotionLibrary.from_records([clip("long", 500)])  # 10 bins of 1 s
    s = AdaptiveSampler(lib)
    rng = np.random.default_rng(0)
    _, start = s.sample(rng, 20000)
    counts = np.bincount(start // 50, minlength=10) / 20000
    assert np.all(np.abs(counts - 0.1) < 0.015)  # no failures yet: uniform
    for _ in range(300):
        s.update(np.array([0]), np.array([7 * 50 + 10]))
    _, start = s.sample(rng, 20000)
    counts = np.bincount(start // 50, minlength=10) / 20000
    assert counts[7] == pytest.approx(0.9 + 0.01, abs=0.015)
    assert np.all(np.delete(counts, 7) == pytest.approx(0.01, abs=0.005))
    restored = AdaptiveSampler(lib)
    restored.load_state_dict(s.state_dict())
    np.testing.assert_array_equal(restored.probabilities(0), s.probabilities(0))


def test_last_bin_start_frames_keep_one_step():
    lib = MotionLibrary.from_records([clip("short", 51)])  # bins: [0, 50), [50, 51)
    _, start = AdaptiveSampler(lib).sample(np.random.default_rng(0), 2000)
    assert start.max() <= 49
