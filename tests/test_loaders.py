"""Motion loading, resampling and validation: known answers on small constructed files."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from terrainforge.loaders import (
    SUPPORTED_FORMATS,
    detect_format,
    load_motion,
    write_gmr_pkl,
    write_qpos_npz,
    write_unitree_csv,
)
from terrainforge.motion import (
    G1_JOINT_NAMES,
    TARGET_FPS,
    Motion,
    MotionError,
    normalize_quats,
    resample,
    validate_motion,
)

# ------------------------------------------------------------------------------------------
# helpers
# ------------------------------------------------------------------------------------------

YAW_RATE = 0.8  # rad/s
VEL = np.array([0.3, -0.1, 0.02])  # m/s
ROOT0 = np.array([0.1, 0.2, 0.78])


def joint_signal(t: np.ndarray) -> np.ndarray:
    """Joints that move linearly in time, inside every G1 range for t <= 2 s."""
    j = np.arange(29)
    return 0.05 * np.sin(j)[None, :] + 0.02 * (1 + j % 3)[None, :] * t[:, None]


def yaw_quat(angle: np.ndarray) -> np.ndarray:
    """w x y z quaternions of a rotation by `angle` about z."""
    return np.stack([np.cos(angle / 2), 0 * angle, 0 * angle, np.sin(angle / 2)], axis=1)


def analytic_qpos(t: np.ndarray) -> np.ndarray:
    q = np.empty((t.size, 36))
    q[:, 0:3] = ROOT0 + VEL * t[:, None]
    q[:, 3:7] = yaw_quat(YAW_RATE * t)
    q[:, 7:] = joint_signal(t)
    return q


def clip_at(fps: float, seconds: float = 1.0) -> np.ndarray:
    n = int(round(seconds * fps)) + 1
    return analytic_qpos(np.arange(n) / fps)


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of w x y z quaternions."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw])


def axis_quat(axis: int, deg: float) -> np.ndarray:
    h = np.deg2rad(deg) / 2
    q = np.zeros(4)
    q[0] = np.cos(h)
    q[1 + axis] = np.sin(h)
    return q


def same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    return bool(np.all(np.abs(np.abs(np.einsum("ij,ij->i", np.atleast_2d(a), np.atleast_2d(b))) - 1) < tol))


def write_lines(path: Path, rows) -> Path:
    path.write_text("\n".join(",".join(f"{v:.6f}" if isinstance(v, float) else str(v) for v in r)
                              for r in rows) + "\n")
    return path


def unitree_rows(q: np.ndarray) -> np.ndarray:
    out = q.copy()
    out[:, 3:7] = q[:, [4, 5, 6, 3]]
    return out


def expect_error(path: Path, *needles: str, **kwargs) -> str:
    with pytest.raises(MotionError) as info:
        load_motion(path, **kwargs)
    msg = str(info.value)
    assert "\n" not in msg, msg
    assert path.name in msg, msg
    assert msg.startswith(str(path)), msg
    assert "(" in msg and msg.endswith(")"), msg  # "<path>: <what> (<expected>)"
    for needle in needles:
        assert needle.lower() in msg.lower(), (needle, msg)
    assert "Traceback" not in msg
    return msg


# ------------------------------------------------------------------------------------------
# round trips
# ------------------------------------------------------------------------------------------

@pytest.fixture
def q50() -> np.ndarray:
    return clip_at(50.0, 1.2)


def test_supported_formats():
    assert SUPPORTED_FORMATS == ("unitree_csv", "bones_seed_csv", "qpos_npz", "omniretarget_npz", "holosoma_npz",
                                 "beyondmimic_npz", "gmr_pkl", "motion_lib_pkl")


def test_roundtrip_unitree_csv_with_sidecar(tmp_path, q50):
    path = write_unitree_csv(tmp_path / "clip.csv", q50, fps=50)
    assert json.loads((tmp_path / "clip.csv.json").read_text()) == {"fps": 50.0}
    m = load_motion(path)
    assert isinstance(m, Motion) and m.fps == 50.0 and m.source == str(path)
    assert m.qpos.dtype == np.float64 and m.qpos.shape == q50.shape
    np.testing.assert_allclose(m.qpos, q50, atol=1e-6)


def test_roundtrip_unitree_csv_fps_arg(tmp_path, q50):
    path = write_unitree_csv(tmp_path / "clip.csv", q50)
    m = load_motion(path, fps=50)
    np.testing.assert_allclose(m.qpos, q50, atol=1e-6)


def test_roundtrip_qpos_npz(tmp_path, q50):
    path = write_qpos_npz(tmp_path / "clip.npz", q50, 50)
    m = load_motion(path)
    assert m.fps == 50.0
    np.testing.assert_allclose(m.qpos, q50, atol=1e-6)


def test_roundtrip_holosoma_npz(tmp_path, q50):
    path = tmp_path / "holo.npz"
    np.savez(path, joint_pos=q50, fps=np.array([50]), body_pos_w=np.zeros((len(q50), 3, 3)))
    np.testing.assert_allclose(load_motion(path).qpos, q50, atol=1e-6)


def test_roundtrip_gmr_pkl(tmp_path, q50):
    path = write_gmr_pkl(tmp_path / "clip.pkl", q50, 50)
    np.testing.assert_allclose(load_motion(path).qpos, q50, atol=1e-6)


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_gmr_pkl_all_protocols_and_float32(tmp_path, q50, protocol):
    payload = {"fps": np.int64(50), "root_pos": q50[:, :3].astype(np.float32),
               "root_rot": q50[:, [4, 5, 6, 3]], "dof_pos": list(q50[:, 7:]),
               "link_body_list": ["pelvis", "torso_link"], "local_body_pos": None}
    path = tmp_path / "clip.pkl"
    path.write_bytes(pickle.dumps(payload, protocol=protocol))
    np.testing.assert_allclose(load_motion(path).qpos, q50, atol=1e-6)


def test_roundtrip_beyondmimic_npz(tmp_path, q50):
    n = len(q50)
    bodies = 14
    body_pos = np.random.default_rng(0).normal(size=(n, bodies, 3))
    body_quat = np.tile([1.0, 0, 0, 0], (n, bodies, 1))
    body_pos[:, 0] = q50[:, :3]
    body_quat[:, 0] = q50[:, 3:7]
    path = tmp_path / "bm.npz"
    np.savez(path, fps=np.array([50]), joint_pos=q50[:, 7:], joint_vel=np.zeros((n, 29)),
             body_pos_w=body_pos, body_quat_w=body_quat,
             body_lin_vel_w=np.zeros((n, bodies, 3)), body_ang_vel_w=np.zeros((n, bodies, 3)))
    assert detect_format(path) == "beyondmimic_npz"
    np.testing.assert_allclose(load_motion(path).qpos, q50, atol=1e-6)


def test_beyondmimic_root_follows_body_names(tmp_path, q50):
    n = len(q50)
    body_pos = np.zeros((n, 3, 3))
    body_quat = np.tile([1.0, 0, 0, 0], (n, 3, 1))
    body_pos[:, 1] = q50[:, :3]
    body_quat[:, 1] = q50[:, 3:7]
    path = tmp_path / "bm.npz"
    np.savez(path, fps=50, joint_pos=q50[:, 7:], body_pos_w=body_pos, body_quat_w=body_quat,
             body_names=np.array(["world", "pelvis", "torso_link"]))
    np.testing.assert_allclose(load_motion(path).qpos, q50, atol=1e-6)


def test_quaternion_sign_is_made_continuous(tmp_path, q50):
    flipped = q50.copy()
    flipped[::2, 3:7] *= -1.0  # same rotations, alternating signs, first frame w < 0
    path = write_qpos_npz(tmp_path / "flip.npz", flipped, 50)
    m = load_motion(path)
    np.testing.assert_allclose(m.qpos, q50, atol=1e-9)


def test_slightly_unnormalised_quats_are_normalised(tmp_path, q50):
    q = q50.copy()
    q[:, 3:7] *= 1.004
    m = load_motion(write_qpos_npz(tmp_path / "n.npz", q, 50))
    np.testing.assert_allclose(np.linalg.norm(m.qpos[:, 3:7], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(m.qpos, q50, atol=1e-9)


# ------------------------------------------------------------------------------------------
# resampling
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("src_fps", [30.0, 120.0, 60.0, 25.0])
def test_resample_known_signal(src_fps):
    src = clip_at(src_fps, 1.0)
    out = resample(src, src_fps, 50.0)
    assert out.shape == (51, 36)  # 1 s at 50 Hz, both ends included
    expected = analytic_qpos(np.arange(51) / 50.0)
    np.testing.assert_allclose(out[:, :3], expected[:, :3], atol=1e-12)
    np.testing.assert_allclose(out[:, 7:], expected[:, 7:], atol=1e-12)
    # constant angular velocity: slerp is exact
    np.testing.assert_allclose(out[:, 3:7], expected[:, 3:7], atol=1e-9)


def test_resample_keeps_duration_for_uneven_lengths():
    src = clip_at(30.0, 2.0)[:-7]  # 54 frames: last at 53/30 s = 1.7667 s
    out = resample(src, 30.0, 50.0)
    assert out.shape[0] == int(np.floor(53 / 30 * 50)) + 1 == 89
    np.testing.assert_allclose(out, analytic_qpos(np.arange(89) / 50.0), atol=1e-9)


def test_resample_same_rate_is_identity(q50):
    np.testing.assert_allclose(resample(q50, 50.0, 50.0), q50, atol=1e-15)


def test_slerp_short_arc_and_unit_norm():
    q = np.zeros((2, 36))
    q[:, 2] = 0.8
    q[0, 3:7] = axis_quat(2, 0.0)
    q[1, 3:7] = -axis_quat(2, 170.0)  # same rotation, opposite hemisphere
    out = resample(q, 1.0, 2.0)  # frames at t = 0, 0.5, 1
    assert out.shape[0] == 3
    np.testing.assert_allclose(np.linalg.norm(out[:, 3:7], axis=1), 1.0, atol=1e-12)
    assert same_rotation(out[1, 3:7], axis_quat(2, 85.0))  # not the long way round (-95)
    assert np.all(np.einsum("ij,ij->i", out[1:, 3:7], out[:-1, 3:7]) > 0)  # sign-continuous


def test_slerp_wraps_through_the_short_side():
    q = np.zeros((2, 36))
    q[:, 2] = 0.8
    q[0, 3:7] = axis_quat(2, 0.0)
    q[1, 3:7] = axis_quat(2, 350.0)  # = -10 degrees
    out = resample(q, 1.0, 2.0)
    assert same_rotation(out[1, 3:7], axis_quat(2, -5.0))


def test_normalize_quats_continuity():
    rng = np.random.default_rng(3)
    q = yaw_quat(np.linspace(0, 6 * np.pi, 200)) * rng.choice([-1.0, 1.0], size=(200, 1)) * 1.01
    n = normalize_quats(q)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    assert n[0, 0] >= 0 and np.all(np.einsum("ij,ij->i", n[1:], n[:-1]) >= 0)


def test_load_resamples_30_fps_default(tmp_path):
    src = clip_at(30.0, 1.0)
    path = write_unitree_csv(tmp_path / "c30.csv", src)  # no sidecar, no fps: 30
    m = load_motion(path)
    assert m.fps == TARGET_FPS and m.num_frames == 51
    np.testing.assert_allclose(m.qpos, analytic_qpos(np.arange(51) / 50.0), atol=2e-6)


def test_fps_argument_beats_sidecar(tmp_path):
    src = clip_at(60.0, 1.0)
    path = write_unitree_csv(tmp_path / "c.csv", src, fps=30)  # sidecar deliberately wrong
    assert load_motion(path).num_frames == 101
    assert load_motion(path, fps=60).num_frames == 51


def test_stem_sidecar_is_read(tmp_path):
    src = clip_at(120.0, 1.0)
    path = write_unitree_csv(tmp_path / "c.csv", src)
    (tmp_path / "c.json").write_text('{"fps": 120}')
    assert load_motion(path).num_frames == 51


# ------------------------------------------------------------------------------------------
# BONES-SEED
# ------------------------------------------------------------------------------------------

def write_bones(path: Path, n: int, pos_cm, euler_deg, joints_deg, order=None) -> Path:
    names = [f"{j}_dof" for j in G1_JOINT_NAMES]
    order = list(range(29)) if order is None else order
    header = ["Frame", "root_translateX", "root_translateY", "root_translateZ",
              "root_rotateX", "root_rotateY", "root_rotateZ"] + [names[k] for k in order]
    rows = [header]
    for i in range(n):
        rows.append([str(i)] + [repr(float(v)) for v in pos_cm] + [repr(float(v)) for v in euler_deg]
                    + [repr(float(joints_deg[k])) for k in order])
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    return path


def test_bones_seed_conversion(tmp_path):
    joints_deg = np.array([(-1) ** k * (5.0 + k) for k in range(29)]) * 0.5
    joints_deg[3] = 40.0  # knee
    euler = (10.0, -20.0, 30.0)
    order = list(range(28, -1, -1))  # columns found by name, not position
    path = write_bones(tmp_path / "seed.csv", 121, (12.0, -34.0, 79.0), euler, joints_deg, order)
    assert detect_format(path) == "bones_seed_csv"
    m = load_motion(path)  # 120 fps by default: 1 s -> 51 frames
    assert m.num_frames == 51 and m.fps == 50.0
    np.testing.assert_allclose(m.qpos[:, 0:3], [[0.12, -0.34, 0.79]] * 51, atol=1e-12)
    np.testing.assert_allclose(m.qpos[0, 7:], np.deg2rad(joints_deg), atol=1e-12)
    # extrinsic X then Y then Z: q = qz * qy * qx
    expected = qmul(axis_quat(2, euler[2]), qmul(axis_quat(1, euler[1]), axis_quat(0, euler[0])))
    assert same_rotation(m.qpos[:, 3:7], np.tile(expected, (51, 1)))


def test_bones_seed_single_axis_and_fps(tmp_path):
    path = write_bones(tmp_path / "seed.csv", 61, (0.0, 0.0, 75.0), (0.0, 0.0, 90.0), np.full(29, 10.0))
    m = load_motion(path, fps=60)
    assert m.num_frames == 51
    np.testing.assert_allclose(m.qpos[0, 3:7], [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-12)


def test_bones_seed_missing_column(tmp_path):
    path = write_bones(tmp_path / "seed.csv", 5, (0, 0, 79), (0, 0, 0), np.zeros(29))
    lines = path.read_text().splitlines()
    fixed = [",".join(line.split(",")[:-1]) for line in lines]
    path.write_text("\n".join(fixed) + "\n")
    expect_error(path, "header lacks", "right_wrist_yaw_joint_dof")


def test_bones_seed_in_metres_is_refused(tmp_path):
    path = write_bones(tmp_path / "seed.csv", 20, (0, 0, 0.79), (0, 0, 0), np.full(29, 20.0))
    expect_error(path, "looks like metres", "centimetres")


def test_csv_numbers_are_floats_of_their_text_on_both_readers(tmp_path):
    """The C reader (clean printable-ASCII rows) and the line-by-line reader it hands anything else
    to read each number as float() of its stripped text, bit for bit: padded fields, CRLF and lone
    CR line ends, blank lines, long mantissas, signed zeros, overflow and NaN; digit underscores
    (float() reads them, the C reader does not) and a non-breaking space go line by line."""
    from terrainforge import loaders
    from terrainforge.loaders import read_raw

    rng = np.random.default_rng(11)
    tokens = [[repr(float(v)) for v in rng.normal(size=36)] for _ in range(6)]
    tokens[0][7:12] = ["0.1000000000000000055511151231257827", "-0", " +.5 ", "1e400", "nan"]
    tokens[1][8:11] = ["4.9e-324", "9007199254740993", "\t-2.5e-3"]
    want = np.array([[float(t) for t in row] for row in tokens])
    want[:, 3:7] = want[:, [6, 3, 4, 5]]
    for name, end, odd, fast in (("lf", "\n", None, True), ("crlf", "\r\n", None, True),
                                 ("cr", "\r", None, True), ("under", "\n", "1_000.5", False),
                                 ("nbsp", "\n", "\xa02.5", False)):
        rows = [list(row) for row in tokens]
        if odd is not None:
            rows[2][20] = odd
        text = end.join([",".join(rows[0]), "", "   "] + [",".join(r) for r in rows[1:]]) + end
        path = tmp_path / f"{name}.csv"
        path.write_bytes(text.encode("utf-8"))
        expect = want.copy()
        if odd is not None:
            expect[2, 20] = float(odd)
        assert (loaders._fast_numeric(text, 36) is not None) == fast, name
        qpos, fps, _ = read_raw(path)
        assert fps == 30.0 and qpos.tobytes() == expect.tobytes(), name


# ------------------------------------------------------------------------------------------
# detection
# ------------------------------------------------------------------------------------------

def test_detection_of_each_format(tmp_path, q50):
    assert detect_format(write_unitree_csv(tmp_path / "a.csv", q50)) == "unitree_csv"
    assert detect_format(write_bones(tmp_path / "b.csv", 3, (0, 0, 79), (0, 0, 0), np.zeros(29))) == "bones_seed_csv"
    assert detect_format(write_qpos_npz(tmp_path / "c.npz", q50, 50)) == "holosoma_npz"  # xyz first
    np.savez(tmp_path / "d.npz", fps=50, joint_pos=q50, body_pos_w=np.zeros((len(q50), 2, 3)))
    assert detect_format(tmp_path / "d.npz") == "holosoma_npz"  # 36-wide joint_pos
    np.savez(tmp_path / "e.npz", fps=50, joint_pos=q50[:, 7:], body_pos_w=np.zeros((len(q50), 2, 3)),
             body_quat_w=np.zeros((len(q50), 2, 4)))
    assert detect_format(tmp_path / "e.npz") == "beyondmimic_npz"
    assert detect_format(write_gmr_pkl(tmp_path / "f.pkl", q50, 50)) == "gmr_pkl"


def test_format_argument_forces_reader(tmp_path, q50):
    path = write_unitree_csv(tmp_path / "clip.txt", q50)
    expect_error(path, "unknown extension", ".txt")
    m = load_motion(path, format="unitree_csv", fps=50)
    np.testing.assert_allclose(m.qpos, q50, atol=1e-6)
    expect_error(path, "unknown format", format="fbx")


def test_forcing_wrong_format_gives_clear_error(tmp_path):
    path = write_bones(tmp_path / "seed.csv", 3, (0, 0, 79), (0, 0, 0), np.zeros(29))
    expect_error(path, "header", format="unitree_csv")


# ------------------------------------------------------------------------------------------
# bad input: one-line MotionError naming file and reason
# ------------------------------------------------------------------------------------------

def test_truncated_csv(tmp_path, q50):
    path = write_unitree_csv(tmp_path / "trunc.csv", q50)
    text = path.read_text()
    path.write_text(text[: len(text) - 60])  # cut into the last row
    expect_error(path, f"line {len(q50)}", "truncated", "36 columns")


def test_nan_row(tmp_path, q50):
    rows = unitree_rows(q50).tolist()
    rows[7][12] = "nan"
    path = write_lines(tmp_path / "nan.csv", rows)
    expect_error(path, "non-finite", "frame 7")


def test_35_columns(tmp_path, q50):
    path = write_lines(tmp_path / "c35.csv", unitree_rows(q50)[:, :35].tolist())
    expect_error(path, "line 1 has 35 columns", "36 columns")


def test_non_numeric_cell(tmp_path, q50):
    rows = unitree_rows(q50).tolist()
    rows[3][5] = "abc"
    expect_error(write_lines(tmp_path / "txt.csv", rows), "line 4 column 6", "not a number")


def test_degrees_instead_of_radians(tmp_path, q50):
    q = q50.copy()
    q[:, 7:] = np.rad2deg(q[:, 7:]) + 30.0
    expect_error(write_unitree_csv(tmp_path / "deg.csv", q, fps=50), "looks like degrees", "radians")


def test_small_degrees_instead_of_radians(tmp_path, q50):
    q = q50.copy()
    q[:, 7:] = 0.8 * np.rad2deg(q[:, 7:])  # all below 2*pi in magnitude, but far outside the ranges
    assert np.abs(q[:, 7:]).max() < 2 * np.pi
    expect_error(write_unitree_csv(tmp_path / "deg.csv", q, fps=50), "outside the G1 ranges", "degrees")


def test_centimetre_root(tmp_path, q50):
    q = q50.copy()
    q[:, :3] *= 100.0
    expect_error(write_unitree_csv(tmp_path / "cm.csv", q, fps=50), "root height", "centimetres")


def test_bad_quaternion_norm_names_frame(tmp_path, q50):
    q = q50.copy()
    q[11, 3:7] *= 0.5
    expect_error(write_qpos_npz(tmp_path / "qn.npz", q, 50), "norm", "frame 11", "unit")


def test_empty_files(tmp_path):
    for name in ("empty.csv", "empty.pkl", "empty.npz"):
        path = tmp_path / name
        path.write_bytes(b"")
        expect_error(path, "empty")
    blank = tmp_path / "blank.csv"
    blank.write_text("\n\n  \n")
    expect_error(blank, "empty")


def test_too_few_frames(tmp_path, q50):
    expect_error(write_qpos_npz(tmp_path / "short.npz", q50[:2], 50), "2 frame", "at least")


def test_unknown_extension_and_missing_file(tmp_path):
    path = tmp_path / "clip.bvh"
    path.write_text("HIERARCHY\n")
    expect_error(path, "unknown extension", ".bvh")
    expect_error(tmp_path / "nope.csv", "not found")


def test_unrecognised_csv_header(tmp_path):
    path = tmp_path / "hdr.csv"
    path.write_text("a,b,c\n1,2,3\n")
    expect_error(path, "header not recognised")


def test_npz_missing_keys(tmp_path, q50):
    path = tmp_path / "keys.npz"
    np.savez(path, something=q50)
    expect_error(path, "layout not recognised", "something")
    expect_error(path, "lacks", "qpos", format="qpos_npz")
    np.savez(path, qpos=q50)
    expect_error(path, "no 'fps'")
    np.savez(path, fps=50, joint_pos=q50[:, 7:], body_pos_w=np.zeros((len(q50), 2, 3)))
    expect_error(path, "lacks 'body_quat_w'", format="beyondmimic_npz")


def test_npz_wrong_shapes(tmp_path, q50):
    path = tmp_path / "shape.npz"
    np.savez(path, qpos=q50[:, :35], fps=50)
    expect_error(path, "(61, 35)", "(T, 36)")
    np.savez(path, fps=50, joint_pos=q50[:, 7:], body_pos_w=np.zeros((len(q50), 2, 3)),
             body_quat_w=np.zeros((len(q50), 2, 3)))
    expect_error(path, "body_quat_w", "(61, 2, 3)")


def test_npz_with_pickled_objects_is_refused(tmp_path, q50):
    path = tmp_path / "obj.npz"
    np.savez(path, qpos=np.array([q50, "x"], dtype=object), fps=50)
    expect_error(path, "pickled python objects")


def test_corrupt_npz(tmp_path):
    path = tmp_path / "bad.npz"
    path.write_bytes(b"PK\x03\x04 not really a zip")
    expect_error(path, "npz")


def test_pkl_wrong_shapes_and_keys(tmp_path, q50):
    path = tmp_path / "bad.pkl"
    path.write_bytes(pickle.dumps({"fps": 30, "root_pos": q50[:, :3], "root_rot": q50[:, 3:7],
                                   "dof_pos": q50[:, 7:30]}))
    expect_error(path, "dof_pos has shape (61, 23)")
    path.write_bytes(pickle.dumps({"fps": 30, "root_pos": q50[:, :3]}))
    expect_error(path, "lacks root_rot, dof_pos")
    path.write_bytes(pickle.dumps([1, 2, 3]))
    expect_error(path, "holds a list")
    path.write_bytes(pickle.dumps({"root_pos": q50[:, :3], "root_rot": q50[:, 3:7],
                                   "dof_pos": q50[:, 7:]}))
    expect_error(path, "no 'fps'")
    path.write_bytes(pickle.dumps({"fps": 50})[:-5])
    expect_error(path, "not a valid pickle")


def test_bad_sidecar(tmp_path, q50):
    path = write_unitree_csv(tmp_path / "s.csv", q50)
    (tmp_path / "s.csv.json").write_text("{fps: 30")
    expect_error(path, "sidecar s.csv.json")
    (tmp_path / "s.csv.json").write_text('{"fps": -3}')
    expect_error(path, "fps -3")


# ------------------------------------------------------------------------------------------
# unsafe pickles
# ------------------------------------------------------------------------------------------

class _Payload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        import os
        return (os.system, (f"touch '{self.marker}'",))


class _EvalPayload:
    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (eval, (f"open({str(self.marker)!r}, 'w').close()",))


@pytest.mark.parametrize("payload_cls", [_Payload, _EvalPayload])
def test_unsafe_pickle_is_refused_and_not_run(tmp_path, payload_cls):
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"fps": 30, "root_pos": payload_cls(marker)}))
    # The payload is live: a plain pickle.loads of the same bytes creates its marker.
    probe = tmp_path / "probe"
    pickle.loads(pickle.dumps(payload_cls(probe)))
    assert probe.exists()
    msg = expect_error(path, "unsafe pickle", "numpy arrays")
    assert "system" in msg or "eval" in msg
    assert not marker.exists()


def test_broken_joblib_streams_refused(tmp_path):
    path = tmp_path / "phc.pkl"
    # GLOBAL opcode naming joblib's array wrapper, as joblib.dump writes it, but no state or data
    path.write_bytes(b"\x80\x02cjoblib.numpy_pickle\nNumpyArrayWrapper\nq\x00)\x81q\x01.")
    expect_error(path, "array wrapper without its array")
    path.write_bytes(b"\x78\x9c" + b"\x00" * 20)  # a zlib header and garbage
    expect_error(path, "corrupt compressed pickle")


# ------------------------------------------------------------------------------------------
# validate_motion directly
# ------------------------------------------------------------------------------------------

def test_validate_motion_shapes_and_source(q50):
    with pytest.raises(MotionError, match=r"^mem: qpos has shape \(61, 30\)"):
        validate_motion(q50[:, :30], "mem")
    bad = q50.copy()
    bad[5, 0] = np.inf
    with pytest.raises(MotionError, match=r"frame 5 column 0"):
        validate_motion(bad, "mem")
    out = validate_motion(q50.astype(np.float32), "mem")
    assert out.dtype == np.float64


# ------------------------------------------------------------------------------------------
# real data
# ------------------------------------------------------------------------------------------

REAL_CLIPS = {
    # relative path: (source fps passed explicitly or None, source frames)
    "lafan1_g1/walk1_subject1.csv": (30.0, 7840),
    "lafan1_g1/dance1_subject1.csv": (30.0, 3945),
    "lafan1_g1/fallAndGetUp1_subject1.csv": (30.0, 5047),
    "g1_moves/B_HandsUp.csv": (60.0, None),
    "g1_moves/M_ShortMove14.csv": (60.0, None),
    "g1_moves/M_ShortMove15.csv": (60.0, None),
    "g1_moves/M_ShortMove16.csv": (60.0, None),
    "holosoma/sub3_largebox_003_mj.npz": (None, 325),
}


@pytest.mark.realdata
@pytest.mark.parametrize("rel", sorted(REAL_CLIPS))
def test_real_clips(real_motions_dir, rel):
    path = real_motions_dir / rel
    if not path.exists():
        pytest.skip(f"{path} absent")
    src_fps, src_frames = REAL_CLIPS[rel]
    m = load_motion(path, fps=src_fps)
    raw_fps = src_fps or 50.0
    if src_frames is None:
        src_frames = sum(1 for line in path.read_text().splitlines() if line.strip())
    assert m.fps == 50.0 and m.source == str(path)
    assert m.qpos.shape[1] == 36 and m.qpos.dtype == np.float64
    expected_frames = int(np.floor((src_frames - 1) / raw_fps * 50.0 + 1e-9)) + 1
    assert m.num_frames == expected_frames
    assert abs(m.duration - src_frames / raw_fps) < 2.0 / raw_fps + 1.0 / 50.0
    assert 0.5 <= m.qpos[0, 2] <= 1.0  # every clip starts standing
    np.testing.assert_allclose(np.linalg.norm(m.qpos[:, 3:7], axis=1), 1.0, atol=1e-9)
    assert np.all(np.einsum("ij,ij->i", m.qpos[1:, 3:7], m.qpos[:-1, 3:7]) >= 0)
    assert np.isfinite(m.qpos).all()
