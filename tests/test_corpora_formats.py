"""Published corpora: both qpos column orders, (T, 43) object clips, motion-library joblib pickles,
joint names; known answers on constructed files and on the shared OmniRetarget files."""

from __future__ import annotations

import io
import pickle
from pathlib import Path

import joblib
import numpy as np
import pytest

from terrainforge.corpus import ClipInput, discover
from terrainforge.joints import G1_JOINT_AXES
from terrainforge.loaders import (
    clip_names,
    detect_format,
    load_motion,
    qpos_layout,
    read_clip,
    write_holosoma_npz,
    write_motion_lib_pkl,
    write_omniretarget_npz,
)
from terrainforge.motion import G1_JOINT_NAMES, MotionError
from terrainforge.pickles import PickleRefused, read_pickle

REPO_ROOT = Path(__file__).resolve().parent.parent
OMNI = (REPO_ROOT / ".." / "shared" / "data" / "terrain_real" / "omniretarget").resolve()
OMNI_CLIPS = ("carry_sub12_largebox_003", "carry_sub16_largebox_010", "climb_05", "climb_08",
              "climb_10", "climb_14", "climb_22")


def omni_dir() -> Path:
    if not OMNI.is_dir():
        pytest.skip(f"OmniRetarget clips not found at {OMNI} (expected ../shared/data/terrain_real/omniretarget)")
    return OMNI


def motion(n: int = 61, fps: float = 30.0, x0: float = 0.4) -> np.ndarray:
    """A walk with a turning root and moving joints, root away from the origin: (n, 36) w x y z."""
    t = np.arange(n) / fps
    q = np.zeros((n, 36))
    q[:, 0] = x0 + 0.3 * t
    q[:, 1] = -0.2 + 0.1 * t
    q[:, 2] = 0.78
    yaw = 0.6 * t
    q[:, 3], q[:, 6] = np.cos(yaw / 2), np.sin(yaw / 2)
    q[:, 7:] = 0.1 * np.sin(np.arange(29))[None] + 0.05 * t[:, None]
    return q


def box_pose(n: int) -> np.ndarray:
    """An object (x y z, w x y z) carried along +x while it turns about z."""
    t = np.arange(n) / 30.0
    pose = np.zeros((n, 7))
    pose[:, 0], pose[:, 1], pose[:, 2] = 1.0 + 0.3 * t, 0.1, 0.6 + 0.1 * t
    pose[:, 3], pose[:, 6] = np.cos(0.2 * t), np.sin(0.2 * t)
    return pose


def expect(path, *needles, **kwargs) -> str:
    with pytest.raises(MotionError) as info:
        load_motion(path, **kwargs)
    msg = str(info.value)
    assert "\n" not in msg and msg.startswith(str(path)), msg
    for needle in needles:
        assert needle.lower() in msg.lower(), (needle, msg)
    return msg


# ------------------------------------------------------------------------------------------
# qpos column orders
# ------------------------------------------------------------------------------------------

def test_layout_detection_both_orders():
    q = motion()
    omni = np.concatenate([q[:, 3:7], q[:, 0:3], q[:, 7:]], axis=1)
    assert qpos_layout(q) == "holosoma"
    assert qpos_layout(omni) == "omniretarget"


def test_layout_detection_ambiguous_and_neither():
    q = motion()
    q[:, 0:3] = [0.0, 0.0, 0.0]   # root at the origin without rotation: x y z qw = 0 0 0 1 is unit too
    q[:, 3], q[:, 4:7] = 1.0, 0.0
    with pytest.raises(MotionError, match="ambiguous.*OmniRetarget.*holosoma.*--format omniretarget_npz"):
        qpos_layout(q, "amb.npz")
    q = motion()
    q[:, 3:7] *= 1.5
    with pytest.raises(MotionError, match="no root quaternion.*norm"):
        qpos_layout(q, "bad.npz")


def test_omniretarget_file_with_object_and_forced_formats(tmp_path):
    q, obj = motion(), box_pose(61)
    path = write_omniretarget_npz(tmp_path / "carry.npz", q, 30, object_pose=obj)
    raw = np.load(path)["qpos"]
    assert raw.shape == (61, 43)
    np.testing.assert_allclose(raw[:, :4], q[:, 3:7])          # the data set's order: quaternion first
    np.testing.assert_allclose(raw[:, 36:40], obj[:, 3:7])
    assert detect_format(path) == "omniretarget_npz"
    clip, fmt = read_clip(path)
    np.testing.assert_allclose(clip.qpos, q)
    np.testing.assert_allclose(clip.object_pose, obj)
    m = load_motion(path)
    assert m.object_pose.shape == (m.num_frames, 7) and m.fps == 50.0 and m.source_fps == 30.0
    np.testing.assert_allclose(m.object_pose[0], obj[0], atol=1e-9)
    np.testing.assert_allclose(m.object_pose[-1], obj[-1], atol=1e-9)
    # the other order forced on the same file: its "quaternion" is not unit, and says so
    expect(path, "quaternion norm", format="holosoma_npz")
    assert load_motion(path, format="qpos_npz").num_frames == m.num_frames


def test_ambiguous_file_is_refused_until_forced(tmp_path):
    q = motion()
    q[:, 0:3] = 0.0                      # resting at the origin without rotation: x y z qw = 0 0 0 1
    q[:, 3], q[:, 4:7] = 1.0, 0.0
    path = write_holosoma_npz(tmp_path / "amb.npz", q, 30)
    with pytest.raises(MotionError, match="ambiguous"):
        detect_format(path)
    expect(path, "ambiguous", "omniretarget", "holosoma")
    np.testing.assert_allclose(read_clip(path, format="holosoma_npz")[0].qpos, q)


@pytest.mark.parametrize("writer", ["omniretarget", "holosoma"])
def test_npz_writers_round_trip(tmp_path, writer):
    q = motion()
    if writer == "omniretarget":
        path = write_omniretarget_npz(tmp_path / "c.npz", q, 30)
        assert detect_format(path) == "omniretarget_npz"
    else:
        path = write_holosoma_npz(tmp_path / "c.npz", q, 30)
        assert detect_format(path) == "holosoma_npz"
    raw, _ = read_clip(path)
    np.testing.assert_allclose(raw.qpos, q)
    assert raw.fps == 30.0 and raw.object_pose is None


# ------------------------------------------------------------------------------------------
# joint names
# ------------------------------------------------------------------------------------------

def test_joint_names_reordered_missing_extra_and_filled(tmp_path):
    q = motion()
    perm = np.random.default_rng(0).permutation(29)
    names = np.array(G1_JOINT_NAMES)[perm]
    shuffled = np.concatenate([q[:, :7], q[:, 7:][:, perm]], axis=1)
    np.savez(tmp_path / "perm.npz", joint_pos=shuffled, fps=30, joint_names=names)
    np.testing.assert_allclose(read_clip(tmp_path / "perm.npz")[0].qpos, q)
    # short names (no "_joint") also match
    np.savez(tmp_path / "short.npz", joint_pos=shuffled, fps=30, joint_names=[n[:-6] for n in names])
    np.testing.assert_allclose(read_clip(tmp_path / "short.npz")[0].qpos, q)
    # a 23-joint file: refused naming what it lacks, filled when asked
    keep = [i for i, n in enumerate(G1_JOINT_NAMES) if "wrist" not in n]
    sub = np.concatenate([q[:, :7], q[:, 7:][:, keep]], axis=1)
    np.savez(tmp_path / "sub.npz", joint_pos=sub, fps=30, joint_names=np.array(G1_JOINT_NAMES)[keep])
    expect(tmp_path / "sub.npz", "lacks 6 G1 joint", "left_wrist_roll_joint", "--fill-missing-joints")
    m = load_motion(tmp_path / "sub.npz", fill_missing_joints=True)
    assert m.joints_filled == tuple(n for n in G1_JOINT_NAMES if "wrist" in n)
    wrists = [i for i, n in enumerate(G1_JOINT_NAMES) if "wrist" in n]
    assert np.all(m.qpos[:, 7:][:, wrists] == 0.0)
    raw, _ = read_clip(tmp_path / "sub.npz", fill_missing_joints=True)
    np.testing.assert_allclose(raw.qpos[:, 7:][:, keep], q[:, 7:][:, keep])
    # a joint the G1 lacks: refused even with filling
    extra = np.concatenate([q, q[:, -1:]], axis=1)
    np.savez(tmp_path / "extra.npz", joint_pos=extra, fps=30,
             joint_names=list(G1_JOINT_NAMES) + ["left_hand_thumb_0_joint"])
    expect(tmp_path / "extra.npz", "lacks", "left_hand_thumb_0_joint", fill_missing_joints=True)


def test_beyondmimic_joint_names_reordered(tmp_path):
    q = motion()
    perm = np.random.default_rng(2).permutation(29)
    np.savez(tmp_path / "bm.npz", fps=30, joint_pos=q[:, 7:][:, perm], joint_names=np.array(G1_JOINT_NAMES)[perm],
             body_pos_w=q[:, None, 0:3], body_quat_w=q[:, None, 3:7], body_names=np.array(["pelvis"]))
    assert detect_format(tmp_path / "bm.npz") == "beyondmimic_npz"
    np.testing.assert_allclose(read_clip(tmp_path / "bm.npz")[0].qpos, q)


def test_joint_axes_match_the_model(g1_model):
    import mujoco
    for i, name in enumerate(G1_JOINT_NAMES):
        j = mujoco.mj_name2id(g1_model, mujoco.mjtObj.mjOBJ_JOINT, name)
        np.testing.assert_allclose(g1_model.jnt_axis[j], G1_JOINT_AXES[i], err_msg=name)


# ------------------------------------------------------------------------------------------
# motion-library pickles (PHC / ASAP / HumanoidVerse)
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("compress", [0, 3, ("gzip", 3), ("xz", 3)])
def test_motion_library_joblib_round_trip(tmp_path, compress):
    a, b = motion(61, 30.0), motion(31, 30.0, x0=1.0)
    path = write_motion_lib_pkl(tmp_path / "lib.pkl", {"walk_a": (a, 30.0), "0-ACCAD_b.poses": (b, 30.0)},
                                compress=compress)
    assert detect_format(path) == "motion_lib_pkl"
    assert clip_names(path) == ("walk_a", "0-ACCAD_b.poses")
    np.testing.assert_allclose(read_clip(path, clip="walk_a")[0].qpos, a, atol=1e-12)
    np.testing.assert_allclose(read_clip(path, clip="0-ACCAD_b.poses")[0].qpos, b, atol=1e-12)
    m = load_motion(path, clip="walk_a")
    assert m.source.endswith("lib.pkl#walk_a") and m.num_frames == 101
    expect(path, "holds 2 clips", "clip=")
    expect(path, "no clip 'nope'", clip="nope")


def test_motion_library_key_variants(tmp_path):
    """float32 arrays, `root_trans_offset` + `pose_aa` only (the root and joints as axis-angles)."""
    from scipy.spatial.transform import Rotation
    q = motion()
    root_aa = Rotation.from_quat(q[:, [4, 5, 6, 3]]).as_rotvec()
    joints_aa = q[:, 7:, None] * G1_JOINT_AXES[None]
    pose_aa = np.concatenate([root_aa[:, None], joints_aa, np.zeros((len(q), 3, 3))], axis=1)  # + 3 extended bodies
    lib = {"aa_only": {"root_trans_offset": q[:, :3].astype(np.float32), "pose_aa": pose_aa.astype(np.float32),
                       "fps": 30},
           "with_names": {"root_trans_offset": q[:, :3], "root_rot": q[:, [4, 5, 6, 3]],
                          "dof": q[:, 7:][:, ::-1], "dof_names": list(G1_JOINT_NAMES)[::-1], "fps": 30.0,
                          "smpl_joints": np.zeros((len(q), 24, 3))}}
    joblib.dump(lib, tmp_path / "phc.pkl")
    np.testing.assert_allclose(read_clip(tmp_path / "phc.pkl", clip="aa_only")[0].qpos, q, atol=1e-5)
    np.testing.assert_allclose(read_clip(tmp_path / "phc.pkl", clip="with_names")[0].qpos, q)
    # the same library written by plain pickle reads the same
    (tmp_path / "plain.pkl").write_bytes(pickle.dumps(lib, protocol=2))
    np.testing.assert_allclose(read_clip(tmp_path / "plain.pkl", clip="with_names")[0].qpos, q)


def test_joblib_reader_matches_joblib_for_every_protocol_and_layout():
    arrays = {"f": np.asfortranarray(np.random.default_rng(1).random((5, 4))), "big": np.arange(6, dtype=">f8"),
              "s": np.array(["a", "bc"]), "o": np.array(["x", 3], dtype=object), "i": np.int64(7),
              "empty": np.zeros((0, 3))}
    for protocol in (0, 2, 4, 5):
        buf = io.BytesIO()
        joblib.dump(arrays, buf, protocol=protocol)
        ours, ref = read_pickle(buf.getvalue()), joblib.load(io.BytesIO(buf.getvalue()))
        for key in arrays:
            assert np.array_equal(np.asarray(ours[key]), np.asarray(ref[key])), (protocol, key)


class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        import os
        return (os.system, (f"touch '{self.marker}'",))


@pytest.mark.parametrize("compress", [0, 3])
def test_hostile_joblib_is_refused_without_running(tmp_path, compress):
    marker = tmp_path / "pwned"
    lib = {"clip": {"fps": 30, "root_trans_offset": np.zeros((3, 3)), "root_rot": _Payload(marker),
                    "dof": np.zeros((3, 29))}}
    path = tmp_path / "evil.pkl"
    joblib.dump(lib, path, compress=compress)
    probe = tmp_path / "probe"   # the same payload is live under joblib.load
    joblib.dump(_Payload(probe), tmp_path / "probe.pkl")
    joblib.load(tmp_path / "probe.pkl")
    assert probe.exists()
    msg = expect(path, "unsafe pickle", "system")
    assert not marker.exists(), msg
    found = discover([path])
    assert found.clips == [] and "unsafe pickle" in found.failures[0].reason and not marker.exists()


def test_corrupt_and_unsupported_pickles(tmp_path):
    buf = io.BytesIO()
    joblib.dump({"c": {"fps": 30, "dof": np.zeros((400, 29))}}, buf)
    (tmp_path / "cut.pkl").write_bytes(buf.getvalue()[:2000])
    expect(tmp_path / "cut.pkl", "not a valid pickle")
    (tmp_path / "lz4.pkl").write_bytes(b"\x04\x22\x4d\x18" + b"\x00" * 20)
    expect(tmp_path / "lz4.pkl", "lz4")
    body = buf.getvalue()
    assert b"M\x90\x01" in body   # the shape's 400 rows, as BININT2
    with pytest.raises(PickleRefused, match="truncated"):
        # a wrapper claiming 65535 rows in a file that holds 400: fewer bytes than the shape needs
        read_pickle(body.replace(b"M\x90\x01", b"M\xff\xff", 1))
    # torch tensors need torch's own unpickling code: refused, saying what to do
    (tmp_path / "torch.pkl").write_bytes(b"\x80\x02ctorch._utils\n_rebuild_tensor_v2\nq\x00.")
    expect(tmp_path / "torch.pkl", "torch._utils._rebuild_tensor_v2", "numpy arrays, not torch tensors")


def test_assumed_frame_rate_is_recorded(tmp_path):
    from terrainforge.loaders import write_unitree_csv
    path = write_unitree_csv(tmp_path / "walk.csv", motion())
    m = load_motion(path)
    assert m.fps_assumed and m.source_fps == 30.0
    assert not load_motion(path, fps=60).fps_assumed
    write_unitree_csv(path, motion(), fps=60)
    m = load_motion(path)
    assert not m.fps_assumed and m.source_fps == 60.0
    assert not load_motion(write_holosoma_npz(tmp_path / "h.npz", motion(), 30)).fps_assumed


def test_discover_expands_libraries(tmp_path):
    write_motion_lib_pkl(tmp_path / "lib.pkl", {"b": (motion(), 30.0), "a": (motion(), 30.0)})
    write_holosoma_npz(tmp_path / "one.npz", motion(), 30)
    found = discover([tmp_path])
    clips = found.clips
    assert found.failures == []
    assert [(c.source, c.clip) for c in clips] == [("lib.pkl#a", "a"), ("lib.pkl#b", "b"), ("one.npz", None)]
    assert isinstance(clips[0], ClipInput)


# ------------------------------------------------------------------------------------------
# the shared OmniRetarget files
# ------------------------------------------------------------------------------------------

def test_all_omniretarget_files_load_and_round_trip(tmp_path):
    folder = omni_dir()
    for name in OMNI_CLIPS:
        path = folder / f"{name}.npz"
        published = np.load(path)["qpos"]
        assert detect_format(path) == "omniretarget_npz", name
        raw, _ = read_clip(path)
        np.testing.assert_allclose(raw.qpos[:, 3:7], published[:, 0:4])
        np.testing.assert_allclose(raw.qpos[:, 0:3], published[:, 4:7])
        assert (raw.object_pose is not None) == name.startswith("carry"), name
        m = load_motion(path)
        assert m.source_fps == 30.0 and 0.6 < np.median(m.qpos[:, 2]) < 1.6, name  # metres, some on a box
        # each writer gives the same qpos back
        obj = raw.object_pose
        out = write_omniretarget_npz(tmp_path / f"{name}.npz", raw.qpos, raw.fps, object_pose=obj)
        np.testing.assert_array_equal(np.load(out)["qpos"], published)
        np.testing.assert_allclose(read_clip(write_holosoma_npz(tmp_path / "h.npz", raw.qpos, 30))[0].qpos,
                                   raw.qpos)
        lib = write_motion_lib_pkl(tmp_path / "l.pkl", {name: (raw.qpos, 30.0)}, compress=3)
        np.testing.assert_allclose(read_clip(lib, clip=name)[0].qpos, raw.qpos)


# ------------------------------------------------------------------------------------------
# corpus runs
# ------------------------------------------------------------------------------------------

def test_annotate_library_and_filled_joints(tmp_path, g1_model, capsys):
    """One row per library clip; a 23-joint file fails naming its joints, or is written with a note."""
    import json

    from constructed import hop_onto
    from terrainforge import commands
    from terrainforge.dataset import read_dataset, records_from_table

    corpus = tmp_path / "corpus"
    corpus.mkdir()
    hop = hop_onto(0.25, rest=1.5).qpos
    write_motion_lib_pkl(corpus / "lib.pkl", {"hop": (hop, 50.0), "walk": (motion(), 30.0)}, compress=3)
    keep = [i for i, n in enumerate(G1_JOINT_NAMES) if "wrist" not in n]
    np.savez(corpus / "g1_23.npz", joint_pos=np.concatenate([hop[:, :7], hop[:, 7:][:, keep]], axis=1),
             fps=50, joint_names=np.array(G1_JOINT_NAMES)[keep])
    for fill, out in ((False, tmp_path / "a.parquet"), (True, tmp_path / "b.parquet")):
        code = commands.annotate([str(corpus)], str(out), json_out=True, fill_missing_joints=fill)
        summary = json.loads(capsys.readouterr().out)
        records = {r.source: r for r in records_from_table(read_dataset(out))}
        assert {"lib.pkl#hop", "lib.pkl#walk"} <= set(records)
        assert len({r.clip_id for r in records.values()}) == len(records)
        assert records["lib.pkl#hop"].category == "box"
        failures = [json.loads(line) for line in out.with_suffix(".failures.jsonl").read_text().splitlines()]
        if fill:
            assert code == 0 and "g1_23.npz" in records and failures == []
            assert summary["notes"] == [{"source": "g1_23.npz", "note": "6 missing joint(s) set to the default "
                                         "pose: " + ", ".join(n for n in G1_JOINT_NAMES if "wrist" in n)}]
        else:
            assert code == 1 and "g1_23.npz" not in records
            assert "left_wrist_roll_joint" in failures[0]["reason"]


@pytest.mark.slow
@pytest.mark.realdata
def test_all_omniretarget_files_annotate(tmp_path, g1_model):
    from terrainforge.commands import annotate
    found = discover([omni_dir()])
    assert sorted(c.source for c in found.clips) == [f"{n}.npz" for n in OMNI_CLIPS] and found.failures == []
    assert annotate([str(omni_dir())], str(tmp_path / "o.parquet"), quiet=True, workers=1) == 0


def test_assumed_frame_rate_is_said_and_stored(tmp_path, capsys):
    """A headerless CSV read without --fps or a sidecar: the summary says the rate was assumed and
    the dataset stores it; with --fps the same clip is stored as read at that rate."""
    import json

    from constructed import hop_onto
    from terrainforge import commands
    from terrainforge.dataset import read_dataset
    from terrainforge.loaders import write_unitree_csv

    corpus = tmp_path / "c"
    corpus.mkdir()
    write_unitree_csv(corpus / "hop.csv", hop_onto(0.2, rest=1.0).qpos)   # no sidecar: no rate
    code = commands.annotate([str(corpus)], str(tmp_path / "a.parquet"), json_out=True, workers=1)
    summary = json.loads(capsys.readouterr().out)
    assert code == 0
    assert [n["source"] for n in summary["notes"]] == ["hop.csv"]
    assert "frame rate assumed 30 fps" in summary["notes"][0]["note"]
    table = read_dataset(tmp_path / "a.parquet", ["source_fps", "source_fps_assumed"]).to_pylist()
    assert table == [{"source_fps": 30.0, "source_fps_assumed": True}]
    code = commands.annotate([str(corpus)], str(tmp_path / "b.parquet"), json_out=True, workers=1, fps=50)
    assert code == 0 and json.loads(capsys.readouterr().out)["notes"] == []
    table = read_dataset(tmp_path / "b.parquet", ["source_fps", "source_fps_assumed"]).to_pylist()
    assert table == [{"source_fps": 50.0, "source_fps_assumed": False}]
