"""Known answers for the seat-level rule of the fit and the balanced-torso rule of the seated stage."""

from __future__ import annotations

import numpy as np
import pytest

from constructed import STAND_HEIGHT, rigid_motion
from terrainforge.stages.evidence import Contacts
from terrainforge.stages.fit import FitParams, fit_boxes, support_level
from terrainforge.stages.replay import replay

LINKS = ("pelvis", "left_hip", "right_hip", "left_thigh", "right_thigh", "left_foot", "torso", "right_foot")


def contacts(points: list[tuple[str, tuple[float, float, float]]], normal=(0.0, 0.0, -1.0)) -> Contacts:
    p = np.array([xyz for _, xyz in points], float)
    n = len(p)
    return Contacts(p, np.tile(normal, (n, 1)), np.array([LINKS.index(l) for l, _ in points]),
                    np.arange(n), np.full(n, 100), np.full(n, 300), LINKS, p.copy())


def seated_on(top: float = 0.45, edge: float = 0.2) -> list:
    """Pelvis and hips on a top at `top` over x in [-0.1, 0.1]; the thighs rest on it up to its
    front edge at x = `edge` and then slope down 0.3 m per metre towards the knees."""
    pts = [(link, (x, y, top)) for link in ("pelvis", "left_hip", "right_hip")
           for x in np.linspace(-0.1, 0.1, 5) for y in (-0.08, 0.0, 0.08)]
    for side, y in (("left_thigh", 0.1), ("right_thigh", -0.1)):
        for x in np.linspace(0.0, 0.4, 17):
            pts.append((side, (x, y, top - 0.3 * max(0.0, x - edge))))
    return pts


def test_a_seats_top_is_the_pelvis_level_not_the_thighs_sloping_past_its_edge():
    c = contacts(seated_on(top=0.45, edge=0.2))
    members = np.arange(len(c))
    assert support_level(c, members, c.rest[:, 2], FitParams()) == pytest.approx(0.45, abs=1e-6)
    boxes = fit_boxes(c, np.zeros(len(c), int), 0.0)
    assert boxes and all(b.center[2] + b.half_size[2] == pytest.approx(0.45, abs=1e-6) for b in boxes)
    # the plan extent ends at the last thigh contact still on the top (x = 0.2), plus the padding;
    # the thighs 0.2 m further on, 6 cm lower, do not stretch it
    front = max(b.center[0] + np.abs(b.rotation[0, :2]) @ b.half_size[:2] for b in boxes)
    assert front == pytest.approx(0.2 + FitParams().padding, abs=0.03)
    # today's rule without the pelvis level: the sloping thighs give a lower top that reaches further
    lowest = FitParams(pelvis_min=10 ** 6)
    low = fit_boxes(c, np.zeros(len(c), int), 0.0, lowest)
    assert min(b.center[2] + b.half_size[2] for b in low) < 0.44


def test_without_a_pelvis_the_top_is_still_the_lowest_level():
    # feet on a tread: the heels rest at 0.30, a few toe samples are carried 4 cm above
    pts = [("left_foot", (x, y, 0.30)) for x in np.linspace(0, 0.2, 6) for y in (0.0, 0.05)]
    pts += [("left_foot", (0.22, y, 0.34)) for y in (0.0, 0.05)]
    c = contacts(pts)
    assert support_level(c, np.arange(len(c)), c.rest[:, 2], FitParams()) == pytest.approx(0.30, abs=1e-6)
    # and with too few pelvis contacts their level is not trusted alone
    c2 = contacts(pts + [("pelvis", (0.1, 0.0, 0.5))] * 2)
    assert support_level(c2, np.arange(len(c2)), c2.rest[:, 2], FitParams()) == pytest.approx(0.30, abs=1e-6)


def torso_contact(rep, first: int, last: int, normal=(0.0, 0.0, -1.0)) -> Contacts:
    li = rep.link_names.index("torso")
    sample = int(np.flatnonzero(rep.sample_link == li)[0])
    p = np.array([[0.0, 0.0, 1.0]])
    return Contacts(p, np.array([normal], float), np.array([li]), np.array([sample]),
                    np.array([first]), np.array([last]), rep.link_names, p.copy())


def pitched_body(pitch: float, frames: int = 100):
    """The zero-pose robot pitched forward about its root by `pitch` rad (0: standing)."""
    motion = rigid_motion(np.column_stack([np.zeros(frames), np.zeros(frames), np.full(frames, STAND_HEIGHT)]))
    motion.qpos[:, 3] = np.cos(pitch / 2)
    motion.qpos[:, 5] = np.sin(pitch / 2)
    return motion


def bent_over(bend: float = 0.9, frames: int = 100):
    """The G1 bent forward at the hips by `bend` rad (legs vertical, soles near the floor): its
    centre stays over its feet."""
    from constructed import HIP_PITCH
    motion = pitched_body(bend, frames)
    motion.qpos[:, list(HIP_PITCH)] = -bend
    return motion


def test_a_torso_bent_over_balanced_feet_bears_no_weight(g1_model):
    from terrainforge.stages.seated import SeatedParams, feet_hull_excess, trunk_up, weightless
    rep = replay(bent_over(0.9), g1_model)                   # 52 degrees forward
    assert (feet_hull_excess(rep, SeatedParams()) <= SeatedParams().hull_margin).all()
    assert not trunk_up(rep, 0.9, SeatedParams()).any()      # the old rule's "upright" test fails
    assert weightless(torso_contact(rep, 10, 60), rep, [])[0]
    # pitched rigidly (legs and all), the centre leaves the feet: the torso may lean on something
    tipped = replay(pitched_body(0.9), g1_model)
    assert not weightless(torso_contact(tipped, 10, 60), tipped, [])[0]


@pytest.mark.parametrize("wide", [0.26, 0.2, 0.12])
def test_a_tread_both_feet_stood_on_has_its_axis_0_along_the_travel(wide):
    """Two feet side by side on a tread, the patch `wide` across the travel (x) and 0.16 along it:
    whichever way its minimum-area rectangle comes out, the box's axis 0 runs along the travel,
    which the step edges of the expand stage bound."""
    from terrainforge.stages.fit import Travel
    pts = [(foot, (x, y, 0.3)) for foot, y0 in (("left_foot", wide / 2), ("right_foot", -wide / 2))
           for x in np.linspace(0.0, 0.16, 5) for y in (y0 - 0.02, y0 + 0.02)]
    c = contacts(pts)
    c = Contacts(c.position, c.normal, c.link, c.sample, np.full(len(c), 100), np.full(len(c), 130),
                 c.link_names, c.rest_position)
    travel = Travel(np.column_stack([np.linspace(-1, 2, 300), np.zeros(300)]), 50.0)
    (box,) = fit_boxes(c, np.zeros(len(c), int), 0.0, FitParams(), travel)
    assert box.crossed
    assert abs(box.rotation[0, 0]) == pytest.approx(1.0, abs=1e-6)


def test_a_seat_grows_by_the_tracking_error_a_bench_lain_on_by_max_growth(g1_model):
    # the robot hops in place at the origin; the contact patches lie 1 m away, clear of it
    from constructed import hop_onto
    from terrainforge.stages.evidence import RobotVolume
    from terrainforge.stages.expand import ExpandParams, expand_box
    volume = RobotVolume.from_replay(replay(hop_onto(0.0, distance=0.0), g1_model), LINKS)
    seat = [(link, (1.0 + x, y, 0.45)) for link in ("pelvis", "left_hip", "right_hip")
            for x in np.linspace(-0.1, 0.1, 5) for y in np.linspace(-0.12, 0.12, 5)]
    params = ExpandParams(side_growth=0.1, max_growth=0.2)

    def grown(points):
        c = contacts(points)
        fit = fit_boxes(c, np.zeros(len(c), int), 0.0, FitParams(padding=0.0))[0]
        box = expand_box(fit, volume, c, 0.0, params)
        return fit, 2 * box.half_size[:2] - 2 * fit.half_size[:2]

    fit, growth = grown(seat)
    assert fit.seat
    assert growth == pytest.approx([0.2, 0.2], abs=1e-3)        # 0.1 m on every side
    # the same patch with a torso lying on it is a bench: it grows by max_growth
    fit, growth = grown(seat + [("torso", (1.0 + x, 0.0, 0.45)) for x in (0.2, 0.25, 0.3)])
    assert not fit.seat
    assert growth == pytest.approx([0.4, 0.4], abs=1e-3)
    # a few hip contacts among feet do not make a seat
    feet = [("left_foot", (1.0 + x, y, 0.45)) for x in np.linspace(-0.1, 0.1, 5) for y in (-0.1, 0.1)]
    fit, growth = grown(feet + seat[:2])
    assert not fit.seat


@pytest.mark.parametrize("index", [0, 1])
def test_a_stool_stood_on_until_the_clip_ends_is_found_with_most_of_its_box_on_it(g1_model, index):
    # a 0.40 x 0.46 m (0.44 x 0.45 m) stool top: with 0.2 m of growth on its sides the tread box
    # was 0.72 m wide and less than half of it lay on the stool (share 0.46 / 0.52)
    from terrainforge.bench.real import score_clip
    from terrainforge.bench.run import generate_instance, scene_seed
    from terrainforge.bench.scenes import families, truth_supports
    from terrainforge.pipeline import annotate_motion
    motion, terrain, _ = generate_instance(families()["step_up_stool"], "step_up_stool",
                                           scene_seed(0, "step_up_stool", index))
    annotation = annotate_motion(motion, g1_model)
    score = score_clip(annotation.primitives, annotation.floor_z, truth_supports(terrain), True)
    assert score["found2"] == 1 and score["spurious"] == 0
    top = next(p for p in annotation.primitives if p.category != "none")
    assert 2 * top.half_size[1] <= 0.32 + 2 * 0.1 + 0.02      # the two feet's patch + side_growth
