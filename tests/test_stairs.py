"""Real-stairs rules (issue 13) on constructed inputs with known answers: floor at the soles'
level, landing overshoot, tops lowered by expansion, step edges between treads, travel over a
gait cycle, and the shared sole-height helper."""

from __future__ import annotations

import numpy as np
import pytest

from terrainforge.geometry import lowest_point
from terrainforge.stages.evidence import BoxFit, Contacts, RobotVolume, supported_share
from terrainforge.stages.expand import ExpandParams, growth_order, step_edges
from terrainforge.stages.fit import FitParams, Travel, travel_angle
from terrainforge.stages.replay import replay
from terrainforge.stages.settle import SettleParams, settle_box

EDGE = ExpandParams().riser_clearance


def feet_cloud(points, first, last, link=0) -> Contacts:
    """Upward foot contacts at `points` (N, 3), all over frames first..last."""
    points = np.asarray(points, float)
    n = len(points)
    return Contacts(points, np.tile([0.0, 0.0, -1.0], (n, 1)), np.full(n, link), np.arange(n),
                    np.full(n, first), np.full(n, last), ("left_foot", "right_foot"))


def patch(x0, x1, z, y=0.0):
    xs, ys = np.meshgrid(np.linspace(x0, x1, 6), np.linspace(y - 0.04, y + 0.04, 3))
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)


def tread(members, centre, half, crossed=True) -> BoxFit:
    return BoxFit(np.array(centre, float), np.array(half, float), np.eye(3), np.asarray(members), True,
                  crossed=crossed)


# ------------------------------------------------------------------ sole height and floor ----

def test_lowest_point_is_the_lowest_capsule_surface_point():
    a = np.array([[[0.0, 0.0, 0.10], [0.0, 0.0, 0.30]]])       # (T=1, G=2, 3)
    b = np.array([[[0.1, 0.0, 0.05], [0.0, 0.0, 0.40]]])
    assert lowest_point(a, b, np.array([0.02, 0.01]))[0] == pytest.approx(0.03)


def test_smooth_landing_and_drifting_stance_on_a_12cm_tread_is_found_within_2cm(g1_model):
    from constructed import glide_onto_tread
    from terrainforge.pipeline import annotate_replay
    annotation = annotate_replay(replay(glide_onto_tread(0.12, stance=0.3, drift=0.02), g1_model))
    tops = [p.center[2] + p.half_size[2] for p in annotation.primitives]
    assert len(tops) == 1 and abs(tops[0] - 0.12) <= 0.02
    assert annotation.floor_z == pytest.approx(0.0, abs=0.01)


def test_a_clip_that_never_touches_the_ground_has_its_floor_where_the_pitched_soles_stood(g1_model):
    from constructed import start_on_tread_pitched
    from terrainforge.stages.evidence import foot_geoms, sole_height
    from terrainforge.pipeline import annotate_replay
    motion = start_on_tread_pitched(0.15, 0.35, pitch=0.2)
    rep = replay(motion, g1_model)
    low = min(sole_height(rep, foot_geoms(rep, f))[0] for f in ("left_foot", "right_foot"))
    motion.qpos[:, 2] += 0.15 - low              # the pitched soles' lowest point on z = 0.15
    annotation = annotate_replay(replay(motion, g1_model))
    # never above the stood-on level (the sole samples of a pitched foot rest up to 2 cm higher)
    assert 0.15 - 0.01 <= annotation.floor_z <= 0.15 + 0.003


def test_the_floor_is_where_the_lowest_soles_stood_not_where_their_pitched_samples_rest():
    from types import SimpleNamespace
    from terrainforge.stages.floor import estimate_floor
    T = 20
    # left foot pitched: its capsule rises 4 cm from heel to toe, lowest point 0.15; the right
    # foot floats flat 2.5 cm higher and makes most of the contacts
    seg_a = np.tile([[0.0, 0.1, 0.16], [0.0, -0.1, 0.185]], (T, 1, 1))
    seg_b = np.tile([[0.15, 0.1, 0.20], [0.15, -0.1, 0.185]], (T, 1, 1))
    rep = SimpleNamespace(geom_link=("left_foot", "right_foot"), seg_a=seg_a, seg_b=seg_b,
                          radius=np.array([0.01, 0.01]), geom_pos=(seg_a + seg_b) / 2)
    left = np.stack([np.linspace(0.0, 0.08, 8), np.full(8, 0.1), np.linspace(0.15, 0.17, 8)], axis=1)
    right = np.stack([np.linspace(0.0, 0.15, 100), np.full(100, -0.1), np.full(100, 0.175)], axis=1)
    contacts = Contacts(np.concatenate([left, right]), np.tile([0.0, 0.0, -1.0], (108, 1)),
                        np.repeat([0, 1], [8, 100]), np.arange(108), np.zeros(108, int),
                        np.full(108, T - 1), ("left_foot", "right_foot"))
    assert estimate_floor(contacts, rep) == pytest.approx(0.15, abs=1e-9)


# --------------------------------------------------------------------------------- settle ----

def one_capsule_per_frame(capsules, link=0) -> RobotVolume:
    a = np.array([c[0] for c in capsules], float)
    b = np.array([c[1] for c in capsules], float)
    r = np.array([c[2] for c in capsules], float)
    n = len(capsules)
    return RobotVolume(a, b, r, np.arange(n), np.full(n, link))


def test_a_foot_overshooting_a_top_just_before_its_contact_does_not_lower_it():
    fit = tread(np.arange(18), [0.0, 0.0, 0.15], [0.2, 0.2, 0.15], crossed=False)   # top at 0.30
    contacts = feet_cloud(patch(-0.1, 0.1, 0.30), first=20, last=40)
    dipped = ([-0.05, 0.0, 0.30], [0.05, 0.0, 0.30], 0.03)      # lowest point 0.27: 3 cm in
    resting = ([-0.05, 0.0, 0.33], [0.05, 0.0, 0.33], 0.03)     # on the top
    for dip_frame, lowered in ((17, False), (5, True), (30, True)):
        capsules = [dipped if t == dip_frame else resting for t in range(41)]
        settled = settle_box(fit, one_capsule_per_frame(capsules), contacts, fps=50.0)
        top = settled.center[2] + settled.half_size[2]
        # 3 frames (0.06 s) before the contact: an overshoot; 0.3 s before, or during it: a sunk top
        assert top == pytest.approx(0.27 + SettleParams().max_depth if lowered else 0.30, abs=1e-6)
    deep = ([-0.05, 0.0, 0.27], [0.05, 0.0, 0.27], 0.03)        # 6 cm in: not an overshoot
    capsules = [deep if t == 17 else resting for t in range(41)]
    reach = SettleParams(max_lower=0.1)                          # a top that may come down that far
    settled = settle_box(fit, one_capsule_per_frame(capsules), contacts, reach, fps=50.0)
    assert settled.center[2] + settled.half_size[2] == pytest.approx(0.24 + reach.max_depth, abs=1e-6)


def test_a_top_that_expansion_lowered_keeps_its_contacts():
    contacts = feet_cloud(patch(-0.1, 0.1, 0.32), first=0, last=10)      # rest 2 cm above the top
    fit = tread(np.arange(18), [0.0, 0.0, 0.15], [0.2, 0.2, 0.15], crossed=False)
    lo, hi = -fit.half_size, fit.half_size
    assert supported_share(fit, contacts, lo, hi, face_band=0.015) == 0.0
    lowered = BoxFit(fit.center, fit.half_size, fit.rotation, fit.members, True, lowered=0.02)
    assert supported_share(lowered, contacts, lo, hi, face_band=0.015) == 1.0


# --------------------------------------------------------------------------------- expand ----

def test_a_foot_gliding_onto_a_tread_below_its_top_does_not_lower_it():
    from terrainforge.stages.expand import local_capsules, resting_drop
    params = ExpandParams()
    fit = tread(np.arange(18), [0.0, 0.0, 0.15], [0.2, 0.2, 0.15], crossed=False)   # top at 0.30
    contacts = feet_cloud(patch(-0.1, 0.1, 0.30), first=20, last=40)
    gliding = ([-0.05, 0.0, 0.315], [0.05, 0.0, 0.315], 0.03)   # level, lowest point 1.5 cm in
    resting = ([-0.05, 0.0, 0.33], [0.05, 0.0, 0.33], 0.03)
    lo, hi = -fit.half_size, fit.half_size
    for frame, drop in ((15, 0.0), (5, 0.015 - params.growth_tolerance)):
        capsules = [gliding if t == frame else resting for t in range(41)]
        caps = local_capsules(fit, one_capsule_per_frame(capsules), contacts, params, fit.half_size + 0.2)
        # 5 frames before the contact starts the foot lands; 15 frames before, it rests there
        assert resting_drop(caps, lo, hi, params) == pytest.approx(drop, abs=1e-9)


def test_a_sole_drifting_into_its_own_tread_during_its_stance_keeps_its_contacts():
    from terrainforge.stages.expand import local_capsules, prune_to_clear
    params = ExpandParams()
    fit = tread(np.arange(54), [0.0, 0.05, 0.15], [0.2, 0.12, 0.15], crossed=False)   # top at 0.30
    left = feet_cloud(patch(-0.15, -0.10, 0.30), first=0, last=40, link=0)
    right = feet_cloud(np.concatenate([patch(-0.05, 0.15, 0.30), patch(-0.05, 0.15, 0.30, y=0.1)]),
                       first=0, last=40, link=1)
    columns = [np.concatenate([getattr(left, k), getattr(right, k)])
               for k in ("position", "normal", "link", "sample", "first_frame", "last_frame")]
    # the left link 8 mm inside the top over its whole patch: more than growth_tolerance, less
    # than contact_tolerance
    sunk = ([-0.125, -0.07, 0.322], [-0.125, 0.07, 0.322], 0.03)
    away = ([2.0, 0.0, 1.0], [2.1, 0.0, 1.0], 0.03)
    lo, hi = -fit.half_size, fit.half_size
    for first, frame, pruned in (("left_foot", 25, False), ("left_foot", 60, True),
                                 ("left_thigh", 25, True)):
        contacts = Contacts(*columns, (first, "right_foot"))
        capsules = [sunk if t == frame else away for t in range(81)]
        caps = local_capsules(fit, one_capsule_per_frame(capsules), contacts, params, fit.half_size + 0.2)
        got_lo, got_hi = prune_to_clear(fit, caps, contacts, lo, hi, params)
        # mid-stance (frame 25) the sole that made those contacts stands there; after the stance
        # (frame 60) a link passing through the spot, or a thigh sinking into it (past a seat's
        # front edge), says they were not on this support
        want_lo = [-0.05 - params.patch_half, -0.11] if pruned else lo[:2]
        want_hi = [0.15 + params.patch_half, 0.11] if pruned else hi[:2]
        assert got_lo[:2] == pytest.approx(want_lo, abs=1e-9)
        assert got_hi[:2] == pytest.approx(want_hi, abs=1e-9)


def flight(gap: float):
    """Three treads climbed along +x at 0.15, 0.30, 0.45 m, one 0.2 m stance patch each, the
    patches `gap` apart."""
    x = [0.0, 0.2 + gap, 0.4 + 2 * gap]
    points = np.concatenate([patch(x0, x0 + 0.2, z) for x0, z in zip(x, (0.15, 0.30, 0.45))])
    contacts = feet_cloud(points, 0, 10)
    fits = [tread(np.arange(18) + 18 * i, [x0 + 0.1, 0.0, z / 2], [0.12, 0.06, z / 2])
            for i, (x0, z) in enumerate(zip(x, (0.15, 0.30, 0.45)))]
    return fits, contacts


def test_treads_end_at_the_riser_just_beyond_the_lower_stance():
    fits, contacts = flight(gap=0.3)                   # wide gaps: the riser is by the lower stance
    (lo0, hi0), (lo1, hi1), (lo2, hi2) = step_edges(fits, contacts)
    # box frames are centred on each patch (0.1 m half length): edges in those frames
    assert hi0 == pytest.approx(0.1 + EDGE) and lo1 == pytest.approx(-0.1 - (0.3 - EDGE))
    assert hi1 == pytest.approx(0.1 + EDGE) and lo2 == pytest.approx(-0.1 - (0.3 - EDGE))
    # the two ends of the flight: half the gap beside them past the stance
    assert lo0 == pytest.approx(-0.1 - 0.15) and hi2 == pytest.approx(0.1 + 0.15)


def test_a_narrow_gap_puts_the_step_edge_in_its_middle():
    fits, contacts = flight(gap=0.06)
    (_, hi0), (lo1, _), _ = step_edges(fits, contacts)
    assert hi0 == pytest.approx(0.1 + 0.03) and lo1 == pytest.approx(-0.1 - 0.03)


def test_boxes_at_one_level_and_other_boxes_have_no_step_edges():
    fits, contacts = flight(gap=0.3)
    same = [fits[0], BoxFit(fits[1].center - [0, 0, 0.07], fits[1].half_size - [0, 0, 0.07], np.eye(3),
                            fits[1].members, True, crossed=True)]      # tops 0.15 and 0.16
    assert step_edges(same, contacts) == [(-np.inf, np.inf)] * 2
    plain = [BoxFit(f.center, f.half_size, f.rotation, f.members, True) for f in fits]
    assert step_edges(plain, contacts) == [(-np.inf, np.inf)] * 3


def test_treads_grow_highest_first_then_the_other_boxes_largest_first():
    fits, _ = flight(gap=0.3)
    seat = BoxFit(np.array([2.0, 0.0, 0.2]), np.array([0.2, 0.2, 0.2]), np.eye(3), np.arange(40), True)
    assert growth_order([fits[0], seat, fits[2], fits[1]]) == [2, 3, 0, 1]


# ------------------------------------------------------------------------------------ fit ----

def test_a_short_stance_of_a_fast_climb_is_aligned_with_the_travel_around_it():
    fps = 50.0
    t = np.arange(200) / fps
    path = np.stack([0.5 * t, 0.1 * t], axis=1)                # 0.5 m/s along yaw atan(0.2)
    contacts = feet_cloud(patch(1.0, 1.2, 0.3), first=100, last=108)     # a 0.18 s stance: 8 cm
    heading = travel_angle(contacts, np.arange(18), Travel(path, fps), FitParams())
    assert heading == pytest.approx(np.arctan2(0.1, 0.5), abs=1e-6)
    standing = Travel(np.zeros((200, 2)), fps)
    assert travel_angle(contacts, np.arange(18), standing, FitParams()) is None
