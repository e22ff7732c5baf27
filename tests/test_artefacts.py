"""Real-motion artefacts (`terrainforge.synth.artefacts`) and the foot statistics that calibrate
them (`terrainforge.synth.stats`): known answers on constructed inputs, plus one family clip each
for the IK realization, the truncations and the stair gaits (fast: a few seconds in all)."""

import zlib

import numpy as np
import pytest

pytest.importorskip("mujoco")

from terrainforge.motion import QPOS_DIM  # noqa: E402
from terrainforge.synth.artefacts import (ArtefactParams, _shift_meta, apply_artefacts, end_on_support,  # noqa: E402
                                          foot_spans, glide_landings, jitter, realize_feet, soles,
                                          stance_displacement, start_on_support, through_loader)
from terrainforge.synth.stats import _cadence, clip_statistics, stances, terrain_supports  # noqa: E402

SPANS = [[(0, 39), (80, 139), (200, 259)], [(0, 69), (120, 199)]]


def _contacts():
    return [{"link": "left_foot", "support": "floor", "first_frame": 0, "last_frame": 39},
            {"link": "right_foot", "support": "floor", "first_frame": 0, "last_frame": 69},
            {"link": "left_foot", "support": 0, "first_frame": 80, "last_frame": 139},
            {"link": "right_foot", "support": 0, "first_frame": 120, "last_frame": 199},
            {"link": "left_foot", "support": 1, "first_frame": 200, "last_frame": 259}]


# ----------------------------------------------------------------------------- stance displacement
def test_stance_offsets_drift_and_skate_stay_in_their_ranges():
    disp, drawn = stance_displacement(SPANS, 260, np.random.default_rng(0), offset=0.05, offset_min=0.01,
                                      sink_share=0.5, drift=0.03, skate=0.03)
    assert len(drawn) == 5
    for d in drawn:
        k = 0 if d["foot"] == "left_foot" else 1
        a, b = d["first_frame"], d["last_frame"]
        z = disp[a:b + 1, k, 2]
        assert 0.01 <= abs(d["offset"]) <= 0.05
        assert z[(b - a) // 2] == pytest.approx(d["offset"], abs=d["drift"] / (b - a) + 1e-9)   # mid-stance: the offset
        assert np.ptp(z) == pytest.approx(d["drift"], abs=1e-9) and d["drift"] <= 0.03
        slide = np.linalg.norm(disp[b, k, :2] - disp[a, k, :2])
        assert slide == pytest.approx(d["skate"], abs=1e-9) and d["skate"] <= 0.03
    # between stances the displacement blends without jumps
    assert np.abs(np.diff(disp, axis=0)).max() < 0.006


@pytest.mark.parametrize("share, sign", [(0.0, 1.0), (1.0, -1.0)])
def test_sink_share_decides_float_or_sink(share, sign):
    _, drawn = stance_displacement(SPANS, 260, np.random.default_rng(1), offset=0.03, offset_min=0.01,
                                   sink_share=share, drift=0.0, skate=0.0)
    assert all(np.sign(d["offset"]) == sign for d in drawn)


def test_float_share_sends_only_that_share_of_stances_far_off():
    """Real contact-enforcing retargeting keeps the foot's lowest point within `near` of the top on
    most stances; `float_share` of them are `offset_min`-`offset` off."""
    spans = [[(i * 20, i * 20 + 9) for i in range(200)], []]
    _, drawn = stance_displacement(spans, 4000, np.random.default_rng(3), offset=0.05, offset_min=0.01,
                                   sink_share=0.0, drift=0.0, skate=0.0, float_share=0.25, near=0.01)
    off = np.array([d["offset"] for d in drawn])
    far = np.abs(off) > 0.01
    assert np.all(np.abs(off[~far]) <= 0.01) and np.all((off[far] >= 0.01) & (off[far] <= 0.05))
    assert 0.15 < far.mean() < 0.35
    _, none = stance_displacement(spans, 4000, np.random.default_rng(3), offset=0.05, offset_min=0.01,
                                  drift=0.0, skate=0.0, float_share=0.0, near=0.005)
    assert max(abs(d["offset"]) for d in none) <= 0.005


def test_height_scale_adds_a_share_of_the_support_height():
    heights = [[0.0, 0.5, 1.0], [0.0, 0.5]]
    _, drawn = stance_displacement(SPANS, 260, np.random.default_rng(2), offset=0.0, offset_min=0.0,
                                   drift=0.0, skate=0.0, heights=heights, height_scale=0.04)
    assert [round(d["offset"], 6) for d in drawn] == [0.0, 0.02, 0.04, 0.0, 0.02]


def test_params_ranges_are_checked():
    for bad in ({"offset": 0.1}, {"fps": 25.0}, {"drift": float("nan")}, {"offset": 0.02, "offset_min": 0.03}, {"near": 0.05}, {"float_share": 1.5},
                {"end_after": 0.0}):
        with pytest.raises(ValueError, match="ArtefactParams"):
            ArtefactParams(**bad)
    p = ArtefactParams.sample(np.random.default_rng(3), "stairs")
    assert p.fps in (30.0, 50.0, 60.0, 120.0) and 0 <= p.offset <= 0.05


# ----------------------------------------------------------------------------- glide
def _landing_path(T=100, a=60, top=0.10):
    """A sole descending onto z = top with the planner's late-peaking profile, still from frame a."""
    from terrainforge.synth.plan import landing_profile
    p = np.zeros((T, 2, 3))
    u = np.linspace(0, 1, 31)
    p[a - 30:a + 1, 0, 2] = top + 0.08 * (1 - landing_profile(u))
    p[a - 30:a + 1, 0, 0] = 0.2 * landing_profile(u)
    p[:a - 30, 0, 2], p[:a - 30, 0, 0] = top + 0.08, 0.0
    p[a:, 0, 2], p[a:, 0, 0] = top, 0.2
    return p


def test_glide_removes_the_deceleration_spike_and_never_goes_below_the_tread():
    p = _landing_path()
    spans = [[(60, 99)], []]
    g = p + glide_landings(p, spans, glide=0.25)
    # normal deceleration (upward acceleration of a descending sole) around the landing
    decel = lambda z: np.diff(z, 2)[45:80].max() * 50 ** 2   # noqa: E731
    assert decel(g[:, 0, 2]) < 0.5 * decel(p[:, 0, 2])
    assert g[:, 0, 2].min() >= 0.10 - 1e-12                  # on the original path: never below the top
    assert np.allclose(g[73:, 0], p[73:, 0]) and np.allclose(g[:49, 0], p[:49, 0])   # only a - 12 .. a + 12 moves
    assert np.all(np.diff(g[48:80, 0, 0]) >= -1e-12)         # the foot keeps gliding forward, no overshoot
    assert g[65, 0, 0] < 0.2 - 1e-3                           # still arriving 0.1 s into the scripted stance


def test_glide_leaves_clip_start_stances_alone():
    p = _landing_path()
    assert not glide_landings(p, [[(0, 20)], []], glide=0.3).any()


# ----------------------------------------------------------------------------- jitter, loader
def test_jitter_rms_matches_sigma_and_keeps_the_root_orientation():
    q = np.zeros((4000, QPOS_DIM))
    q[:, 3] = 1.0
    out = jitter(q, np.random.default_rng(4), sigma=0.002, joint_sigma=0.005)
    assert np.sqrt(np.mean((out[:, :3] - q[:, :3]) ** 2)) == pytest.approx(0.002, rel=0.05)
    assert np.sqrt(np.mean((out[:, 7:] - q[:, 7:]) ** 2)) == pytest.approx(0.005, rel=0.05)
    assert np.array_equal(out[:, 3:7], q[:, 3:7])


@pytest.mark.parametrize("fps", [30.0, 50.0, 60.0, 120.0])
def test_through_loader_resamples_at_the_source_rate_and_back(fps):
    T = 251                                  # 5 s at 50 fps
    q = np.zeros((T, QPOS_DIM))
    q[:, 3] = 1.0
    t = np.arange(T) / 50.0
    q[:, 0] = 0.3 * t                        # linear: survives linear resampling exactly
    q[:, 10] = 0.2 * np.sin(2 * np.pi * 3.0 * t)
    m = through_loader(q, fps)
    assert m.fps == 50.0
    n = int(np.floor((T - 1) / 50.0 * fps + 1e-9)) + 1        # frames written at the source rate
    assert m.num_frames == int(np.floor((n - 1) / fps * 50.0 + 1e-9)) + 1
    assert np.allclose(m.qpos[:, 0], 0.3 * np.arange(m.num_frames) / 50.0, atol=1e-9)
    if fps == 50.0:
        assert np.allclose(m.qpos, q)
    else:       # linear interpolation twice: a 3 Hz joint swing survives within a few per cent
        assert np.abs(m.qpos[:, 10] - q[:m.num_frames, 10]).max() < 0.2 * (0.1 if fps > 50 else 0.2)


# ----------------------------------------------------------------------------- truncations
def test_start_on_support_cuts_after_the_last_floor_contact():
    c = _contacts()
    assert start_on_support(c, 260) == 120          # the last foot off the floor has landed on a box
    assert start_on_support(c + [{"link": "left_foot", "support": "floor", "first_frame": 250,
                                  "last_frame": 259}], 260) is None
    meta = _shift_meta({"contacts": c, "seated_frames": [90, 150]}, 120, 260)
    assert meta["num_frames"] == 140
    assert all(x["support"] != "floor" for x in meta["contacts"])
    assert meta["contacts"][0] == {"link": "left_foot", "support": 0, "first_frame": 0, "last_frame": 19}
    assert meta["seated_frames"] == [0, 30]


def test_end_on_support_ends_inside_the_last_raised_contact():
    c = _contacts()
    assert end_on_support(c, 300, after=0.4) == 200 + 20 + 1        # latest raised foot landing + 0.4 s
    seated = c + [{"link": "left_hip", "support": 2, "first_frame": 150, "last_frame": 280}]
    assert end_on_support(seated, 300, after=0.5) == 150 + 25 + 1   # the seat first
    meta = _shift_meta({"contacts": seated}, 0, 176)
    hip = next(x for x in meta["contacts"] if x["link"] == "left_hip")
    assert hip["last_frame"] == 175                                  # lasts to the last frame


# ----------------------------------------------------------------------------- stats
def test_stances_and_cadence_on_a_constructed_walk():
    fps = 50.0
    s = np.zeros((200, 2, 3))
    s[:, 1] = [0.0, -0.1, 0.0]
    s[50:100, 0, 0] = np.linspace(0, 0.5, 50)         # left swings 0.5 m over a second
    s[100:, 0, 0] = 0.5
    found = stances(s, fps)
    left = [(x.first, x.last) for x in found if x.foot == 0]
    assert len(left) == 2 and left[0][0] == 0 and 45 <= left[0][1] <= 50 and 100 <= left[1][0] <= 104
    assert [(x.first, x.last) for x in found if x.foot == 1] == [(0, 199)]
    # three levels, first landings 1.5 s apart in all: 2 levels per 1.5 s
    assert _cadence([(10, 0.15), (40, 0.16), (60, 0.30), (85, 0.45), (90, 0.45)], 0.0, fps) == pytest.approx(2 / 1.5)


# ----------------------------------------------------------------------------- on family clips
@pytest.fixture(scope="module")
def stairs():
    from terrainforge.synth.families import FAMILIES, SynthError
    for seed in range(20):
        p = FAMILIES["stairs_up"].params(seed)
        if p.gait == "step_over" and p.steps >= 3:
            try:
                return FAMILIES["stairs_up"].generate(seed)
            except SynthError:
                continue
    pytest.fail("no clean step-over stairs_up seed in 0-19")


def test_realize_feet_moves_the_soles_by_the_requested_offsets(stairs):
    motion, terrain = stairs
    q = motion.qpos[:300]
    spans = foot_spans(terrain.meta["contacts"], len(q))
    disp = np.zeros((len(q), 2, 3))
    want = {}
    for k in range(2):
        for j, (a, b) in enumerate(spans[k]):
            want[(k, a, b)] = 0.03 * (-1) ** (j + k)
            disp[a:b + 1, k, 2] = want[(k, a, b)]
    from terrainforge.synth.artefacts import _fill_between
    for k in range(2):
        _fill_between(disp[:, k], spans[k])
    moved = soles(realize_feet(q, disp, spans)) - soles(q)
    for (k, a, b), z in want.items():
        mid = (a + b) // 2
        assert moved[mid, k, 2] == pytest.approx(z, abs=0.004), (k, a, b)
        assert np.abs(moved[mid, k, :2]).max() < 0.004


def test_step_over_climbs_at_least_a_tread_a_second(stairs):
    motion, terrain = stairs
    assert terrain.meta["params"]["gait"] == "step_over"
    stats = clip_statistics(motion.qpos, motion.fps, terrain_supports(terrain), terrain.floor_z)
    n, tempo = terrain.meta["params"]["steps"], terrain.meta["params"]["tempo"]
    # first landings: tread 0 at step 1 (both feet join there), tread i at step i + 2
    assert stats["cadence"] == pytest.approx((n - 1) / (n * tempo), rel=0.1)
    assert stats["cadence"] >= 0.8


def test_skipped_treads_are_never_touched():
    from terrainforge.synth.families import FAMILIES, SynthError
    for seed in range(40):
        p = FAMILIES["stairs_up"].params(seed)
        if p.gait != "skip":
            continue
        try:
            _, terrain = FAMILIES["stairs_up"].generate(seed)
        except SynthError:
            continue
        stood = {c["support"] for c in terrain.meta["contacts"] if c["support"] != "floor"}
        skipped = set(range(p.steps)) - stood
        assert skipped and skipped <= set(terrain.meta["untouched"])
        return
    pytest.fail("no clean skipping stairs_up seed in 0-39")


def test_apply_artefacts_starts_on_a_tread_and_keeps_a_clean_reference(stairs):
    motion, terrain = stairs
    params = ArtefactParams(start_on_support=True, end_on_support=True, fps=30.0)
    rng = np.random.default_rng([7, zlib.crc32(b"artefacts")])
    art, tart, clean = apply_artefacts(motion, terrain, params, rng)
    info = tart.meta["artefacts"]
    assert info["start_frame"] > 0 and info["end_frame"] < motion.num_frames
    assert clean.num_frames == info["end_frame"] - info["start_frame"]
    assert abs(art.num_frames - clean.num_frames) <= 2 and art.fps == 50.0
    rise = terrain.meta["params"]["rise"]
    assert soles(clean.qpos)[..., 2].min() > terrain.floor_z + rise / 2     # the floor is never touched
    assert all(c["support"] != "floor" for c in tart.meta["contacts"])
    last = max(c["last_frame"] for c in tart.meta["contacts"])
    assert last == clean.num_frames - 1                                      # a contact lasts to the last frame
    assert info["stances"] and all(abs(s["offset"]) <= 0.05 + 0.1 * 1.2 for s in info["stances"])


def test_a_seat_clip_can_end_seated():
    from terrainforge.synth.families import FAMILIES, SynthError
    for seed in range(10):
        try:
            motion, terrain = FAMILIES["seat"].generate(seed)
            break
        except SynthError:
            continue
    params = ArtefactParams(end_on_support=True, end_after=0.3, offset=0.0, near=0.0, drift=0.0, skate=0.0, glide=0.0,
                            jitter=0.0, joint_jitter=0.0, fps=50.0)
    art, tart, clean = apply_artefacts(motion, terrain, params, np.random.default_rng(0))
    sit = terrain.meta["seated_frames"][0]
    assert clean.num_frames == sit + 15 + 1 and art.num_frames == clean.num_frames
    hips = [c for c in tart.meta["contacts"] if c["link"].endswith(("_hip", "_thigh"))]
    assert hips and all(c["last_frame"] == clean.num_frames - 1 for c in hips)
    assert np.allclose(art.qpos, clean.qpos, atol=1e-6)       # all other artefacts off: the cut only


def test_bench_runs_each_family_clean_with_artefacts_or_both():
    from terrainforge.bench.run import BenchConfig, family_variants
    assert family_variants(["box", "seat"], "both") == ["box", "box+art", "seat", "seat+art"]
    assert family_variants(["box"], "on") == ["box+art"] and family_variants(["box"], "off") == ["box"]
    with pytest.raises(ValueError, match="artefacts"):
        BenchConfig(artefacts="maybe")


@pytest.mark.slow
def test_bench_scores_a_family_with_artefacts_end_to_end(tmp_path):
    import json

    from typer.testing import CliRunner

    from cli import terrainforge_app
    args = ["bench", "--instances", "1", "--family", "step_up_box", "--no-real", "--workers", "1", "--seed", "3",
            "--quiet", "--no-plots", "--artefacts", "on", "--out", str(tmp_path)]
    assert CliRunner().invoke(terrainforge_app, args, catch_exceptions=False).exit_code == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert set(report["summary"]) == {"step_up_box+art", "overall+art"}
    (inst,) = report["instances"]
    assert inst["artefacts"]["fps"] in (30.0, 50.0, 60.0, 120.0) and inst["true_points"] > 0
