"""Each pipeline stage on constructed inputs with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from constructed import STAND_HEIGHT, hop_onto, slow_hover
from terrainforge.geometry import polygon_iou, rectangle_polygon
from terrainforge.stages.cluster import ClusterParams, cluster_contacts
from terrainforge.stages.contact import detect_contacts
from terrainforge.stages.evidence import Contacts, RobotVolume
from terrainforge.stages.expand import ExpandParams, expand_box
from terrainforge.stages.fit import FitParams, fit_boxes
from terrainforge.stages.floor import estimate_floor
from terrainforge.stages.penetration import PenetrationParams, filter_penetrating
from terrainforge.stages.replay import replay


def cloud(points, normals=None, link="left_foot", first=0, last=10) -> Contacts:
    points = np.asarray(points, float)
    n = len(points)
    normals = np.tile([0.0, 0.0, -1.0], (n, 1)) if normals is None else np.asarray(normals, float)
    names = ("left_foot", "pelvis", "left_hand")
    return Contacts(points, normals, np.full(n, names.index(link)), np.arange(n),
                    np.full(n, first), np.full(n, last), names)


def grid(x0, x1, y0, y1, z, step=0.03):
    xs, ys = np.meshgrid(np.arange(x0, x1 + 1e-9, step), np.arange(y0, y1 + 1e-9, step))
    return np.stack([xs.ravel(), ys.ravel(), np.full(xs.size, z)], axis=1)


# ------------------------------------------------------------------------------- contact ----

def test_landing_detected_at_the_landing_frame(g1_model):
    motion = hop_onto(0.3)                       # lands at frame 50 + 30 = 80
    contacts = detect_contacts(replay(motion, g1_model))
    feet = np.isin(np.array(contacts.link_names)[contacts.link], ["left_foot", "right_foot"])
    landed = feet & (contacts.first_frame > 0)
    assert landed.sum() > 20
    assert np.all(np.abs(contacts.first_frame[landed] - 80) <= 3)
    soles = contacts.position[landed & (contacts.normal[:, 2] < -0.9)]
    assert np.allclose(soles[:, 2], 0.3, atol=0.005)


def test_slow_hover_is_not_a_contact(g1_model):
    contacts = detect_contacts(replay(slow_hover(0.3), g1_model))
    # only the initial stance on the floor: nothing starts once the robot leaves it gently
    assert np.all(contacts.first_frame == 0)


def test_floor_height_is_estimated_not_assumed(g1_model):
    motion = hop_onto(0.0)
    motion.qpos[:, 2] += 0.037                   # the whole clip 3.7 cm higher
    rep = replay(motion, g1_model)
    assert estimate_floor(detect_contacts(rep), rep) == pytest.approx(0.037, abs=0.005)


# ------------------------------------------------------------------------------- cluster ----

def test_two_surfaces_ten_centimetres_apart_are_separated():
    low = grid(0.0, 0.3, 0.0, 0.3, 0.20)
    high = grid(0.31, 0.6, 0.0, 0.3, 0.30)       # touching in plan, 10 cm higher
    labels = cluster_contacts(cloud(np.vstack([low, high])), ClusterParams())
    assert len(set(labels[: len(low)])) == 1 and len(set(labels[len(low):])) == 1
    assert labels[0] != labels[-1] and labels.min() >= 0


def test_two_feet_on_one_tread_join():
    left, right = grid(0.0, 0.2, 0.05, 0.12, 0.15), grid(0.0, 0.2, -0.12, -0.05, 0.15)
    labels = cluster_contacts(cloud(np.vstack([left, right])))
    assert set(labels) == {0}


# ----------------------------------------------------------------------------------- fit ----

def test_known_box_recovered_from_noisy_samples():
    rng = np.random.default_rng(3)
    yaw, half = 0.4, np.array([0.3, 0.2])
    local = rng.uniform(-1, 1, (400, 2)) * half
    c, s = np.cos(yaw), np.sin(yaw)
    xy = local @ np.array([[c, s], [-s, c]]) + [1.0, -0.5]
    pts = np.column_stack([xy, 0.25 + rng.normal(0, 0.003, len(xy))])
    contacts = cloud(pts)
    fits = fit_boxes(contacts, np.zeros(len(pts), int), floor_z=0.0, params=FitParams(padding=0.0))
    assert len(fits) == 1
    box = fits[0]
    assert box.center[2] + box.half_size[2] == pytest.approx(0.25, abs=0.003)
    assert box.center[2] - box.half_size[2] == pytest.approx(0.0, abs=1e-6)
    angle = np.arctan2(box.rotation[1, 0], box.rotation[0, 0])
    got = rectangle_polygon(box.center[:2], box.half_size[:2], angle)
    assert polygon_iou(got, rectangle_polygon([1.0, -0.5], half, yaw)) > 0.9


def test_l_shaped_points_split_into_two_boxes():
    arm1 = grid(0.0, 0.8, 0.0, 0.2, 0.2)
    arm2 = grid(0.0, 0.2, 0.23, 0.8, 0.2)
    pts = np.vstack([arm1, arm2])
    fits = fit_boxes(cloud(pts), np.zeros(len(pts), int), floor_z=0.0)
    assert len(fits) == 2
    covered = sum(np.prod(2 * f.half_size[:2]) for f in fits)
    assert covered < 0.5 * 0.8 * 0.8            # far less than the L's bounding square


# -------------------------------------------------------------------------------- expand ----

def test_expansion_stops_at_the_robot(g1_model):
    rep = replay(hop_onto(0.0, distance=0.0), g1_model)     # hops in place on the floor
    pts = grid(1.0, 1.1, -0.3, 0.3, 0.3)       # a box top 1 m in front, wider than the stance
    contacts = cloud(pts)
    fit = fit_boxes(contacts, np.zeros(len(pts), int), floor_z=0.0, params=FitParams(padding=0.0))[0]
    volume = RobotVolume.from_replay(rep, contacts.link_names)
    grown = expand_box(fit, volume, contacts, 0.0, ExpandParams(max_growth=2.0, iterations=20))
    extent_x = np.abs(grown.rotation[0]) @ grown.half_size
    lo_x, hi_x = grown.center[0] - extent_x, grown.center[0] + extent_x
    # the robot occupies x in about [-0.08, 0.17] (feet and torso around the origin): the -x face
    # stops short of it, the other faces run to the limit
    robot_front = max((np.maximum(volume.seg_a[:, 0], volume.seg_b[:, 0]) + volume.radius)
                      [(np.minimum(volume.seg_a[:, 2], volume.seg_b[:, 2]) - volume.radius) < 0.3])
    assert lo_x == pytest.approx(robot_front - ExpandParams().tolerance, abs=0.01)
    assert hi_x == pytest.approx(pts[:, 0].max() + 2.0, abs=1e-6)


# ---------------------------------------------------------------------------- penetration ----

def test_points_inside_the_robot_are_discarded(g1_model):
    rep = replay(hop_onto(0.0), g1_model)
    inside = [0.0, 0.0, STAND_HEIGHT - 0.08]     # the pelvis sphere's centre
    outside = [2.0, 2.0, 0.3]
    kept = filter_penetrating(cloud([inside, outside], link="left_hand"), rep, 0.0, PenetrationParams())
    assert len(kept) == 1 and np.allclose(kept.position[0], outside)


def test_the_proxy_search_keeps_every_pair_deeper_than_the_limit(g1_model):
    """Each proxy searched with its own reach less the limit: every (point, capsule) pair whose
    signed distance is below -limit is among the pairs returned, points at exactly that depth
    included, and far fewer pairs come back than the capsules' largest reach would give."""
    from terrainforge.stages.penetration import ProxySearch

    rep = replay(hop_onto(0.3), g1_model)
    volume = RobotVolume.from_replay(rep, ("left_foot", "pelvis"), slice(40, 100))
    rng = np.random.default_rng(5)
    pick = rng.integers(0, len(volume.radius), 300)
    t = rng.random((300, 1))
    axis = volume.seg_b[pick] - volume.seg_a[pick]
    side = np.cross(axis + 1e-9, rng.normal(size=(300, 3)))
    side /= np.linalg.norm(side, axis=1, keepdims=True)
    for limit in (0.0, 0.005, 0.01, 0.03):
        depth = np.concatenate([rng.uniform(-0.05, 0.1, 200), np.full(100, limit)])  # inside by `depth`
        points = volume.seg_a[pick] + t * axis + (volume.radius[pick] - depth)[:, None] * side
        everything = np.repeat(np.arange(len(points)), len(volume.radius)), \
            np.tile(np.arange(len(volume.radius)), len(points))
        deep = volume.signed_distance(*everything, points) < -limit
        want = set(zip(everything[0][deep], everything[1][deep]))
        got = set(zip(*ProxySearch(volume).pairs(points, limit)))
        assert len(want) > 50 and want <= got
        centre = 0.5 * (volume.seg_a + volume.seg_b)
        largest_reach = (0.5 * np.linalg.norm(volume.seg_b - volume.seg_a, axis=1) + volume.radius).max()
        within = np.linalg.norm(points[everything[0]] - centre[everything[1]], axis=1) <= largest_reach
        assert len(got) < 0.6 * within.sum()


def test_a_support_the_robot_later_passes_through_is_discarded(g1_model):
    rep = replay(hop_onto(0.3), g1_model)       # the soles pass x = 0.5 at z = 0.55 mid-hop
    above_flight = [0.5, 0.1, 0.62]              # outside the robot, but its solid is flown through
    aside = [0.5, 1.0, 0.62]
    kept = filter_penetrating(cloud([above_flight, aside], first=0, last=5), rep, 0.0)
    assert len(kept) == 1 and np.allclose(kept.position[0], aside)


def test_a_table_the_robot_passes_beneath_keeps_its_free_space(g1_model):
    rep = replay(hop_onto(0.3), g1_model)       # the head rises to about 1.8 m mid-hop, at x = 0.5
    pts = grid(0.4, 0.6, -0.1, 0.1, 2.0)         # palms on a table top 2.0 m high above the path
    contacts = cloud(pts, link="left_hand", first=0, last=10)
    fit = fit_boxes(contacts, np.zeros(len(pts), int), floor_z=0.0)[0]
    volume = RobotVolume.from_replay(rep, contacts.link_names)
    table = expand_box(fit, volume, contacts, 0.0)
    head_top = max((np.maximum(volume.seg_a[:, 2], volume.seg_b[:, 2]) + volume.radius))
    bottom = table.center[2] - table.half_size[2]
    assert table.center[2] + table.half_size[2] == pytest.approx(2.0, abs=1e-6)
    assert head_top - ExpandParams().tolerance - 0.01 <= bottom < 2.0 - ExpandParams().min_thickness + 1e-6


# ------------------------------------------------------------ real-motion rules (issue 13) ----

def test_smooth_landing_and_drifting_stance_on_a_tread_is_found(g1_model):
    from constructed import glide_onto_tread
    from terrainforge.stages.contact import ContactParams
    from terrainforge.params import PipelineParams
    from terrainforge.pipeline import annotate_replay
    rep = replay(glide_onto_tread(0.12, stance=0.3, drift=0.02), g1_model)
    tops = [p.center[2] + p.half_size[2] for p in annotate_replay(rep).primitives]
    assert len(tops) == 1 and tops[0] == pytest.approx(0.115, abs=0.02)   # drifts 0.12 -> 0.11
    # the impact rule alone does not see it: the stance is what finds it
    no_stance = PipelineParams(contact=ContactParams(stance_min_duration=10.0))
    assert not annotate_replay(rep, no_stance).primitives


def test_a_clip_that_ends_seated_finds_its_seat(g1_model):
    from constructed import sit_at_end
    from terrainforge.pipeline import annotate_replay
    rep = replay(sit_at_end(seated=0.3), g1_model)
    hips = [g for g, n in enumerate(rep.geom_link) if n.endswith("hip")]
    low = (np.minimum(rep.seg_a[-1, hips, 2], rep.seg_b[-1, hips, 2]) - rep.radius[hips]).min()
    seats = [p for p in annotate_replay(rep).primitives if p.category == "chair"]
    assert len(seats) == 1
    assert seats[0].center[2] + seats[0].half_size[2] == pytest.approx(low, abs=0.02)


def test_a_clip_that_never_touches_the_ground_has_its_floor_at_its_lowest_stance(g1_model):
    from constructed import start_on_tread
    from terrainforge.pipeline import annotate_replay
    annotation = annotate_replay(replay(start_on_tread(0.15, 0.35, stand=0.3), g1_model))
    assert annotation.floor_z == pytest.approx(0.15, abs=0.01)
    assert [round(p.center[2] + p.half_size[2], 2) for p in annotation.primitives] == [0.35]


def test_a_hand_on_a_carried_box_makes_no_primitive(g1_model):
    from constructed import carry_box
    from terrainforge.pipeline import annotate_replay
    annotation = annotate_replay(replay(carry_box(), g1_model))
    assert annotation.primitives == ()
    assert annotation.floor_z == pytest.approx(0.0, abs=0.01)


@pytest.mark.parametrize("bad", [{"contact": {"decel_window": -0.2}}, {"replay": {"spacing": 0}},
                                 {"contact": {"polyorder": 50}}, {"floor": {"band": float("nan")}},
                                 {"cluster": {"up_cos": 1.5}}])
def test_out_of_range_parameters_are_refused(bad):
    from terrainforge.params import ParamsError, PipelineParams
    stage, table = next(iter(bad.items()))
    name = next(iter(table))
    with pytest.raises(ParamsError, match=f"{stage}.{name}"):
        PipelineParams.from_dict(bad)
    PipelineParams.from_dict({"replay": {"seed": 0}})     # zero is a valid seed


def test_a_foot_past_a_box_corner_shrinks_both_faces_of_that_corner():
    from terrainforge.stages.expand import LocalCapsules, shrink_to_clear
    # a 0.3 x 0.3 box (top at z = 0); two 2 cm capsules below its top cut its +x +y corner, one
    # along x 1 cm inside the +y face, one along y 1 cm inside the +x face (a heel and a toe
    # stepping down past the corner): each face alone would have to move 7 cm (more than
    # max_shrink, 6 cm) to clear the capsule along it, but 3 cm clears the one across it
    a = np.array([[0.10, 0.14, -0.1], [0.14, 0.10, -0.1]])
    b = np.array([[0.30, 0.14, -0.1], [0.14, 0.30, -0.1]])
    caps = LocalCapsules(a, b, np.full(2, 0.02), np.zeros(2), np.full(2, 0.02), np.zeros(2))
    lo, hi = np.array([-0.15, -0.15, -0.3]), np.array([0.15, 0.15, 0.0])
    shrink = ExpandParams().max_shrink
    assert not caps.clear(lo, hi)
    for axis in (0, 1):
        h = hi.copy()
        h[axis] -= shrink
        assert not caps.clear(lo, h)
    l2, h2 = shrink_to_clear(caps, lo, hi, ExpandParams())
    assert caps.clear(l2, h2)
    assert np.allclose(l2, lo) and h2[2] == hi[2]
    # both faces of that corner pulled in together, by the least that clears: 3 cm (to the search's step)
    assert h2[0] == pytest.approx(h2[1]) and h2[0] == pytest.approx(0.12, abs=shrink / 2 ** 9)
