"""Known answers for the seated and hands stages and the carried-link jitter rule, on constructed
clips (tests/constructed.py): seats from posture, at a clip's end too; weightless feet and
torso; hanging arms; hands at a top the body is on; a jittering arm touches nothing."""

from __future__ import annotations

import numpy as np
import pytest

from constructed import (ELBOW, FPS, STAND_HEIGHT, carry_box, held_arms, hop_onto, rigid_motion, sit_at_end,
                         slide_while_seated)
from terrainforge.motion import Motion
from terrainforge.params import PipelineParams
from terrainforge.pipeline import annotate_replay
from terrainforge.stages.contact import ContactParams, detect_contacts
from terrainforge.stages.evidence import Contacts, RobotVolume
from terrainforge.stages.hands import (HandsParams, arm_hangs, bears_weight, hands_at_tops, hanging_contacts,
                                   volume_without)
from terrainforge.stages.replay import replay
from terrainforge.stages.seated import (SeatedParams, feet_hull_excess, hull_excess, seat_contacts, seated_runs,
                                    weightless)


def contact_of(rep, link: str, first: int, last: int, position=(0.0, 0.0, 0.0)) -> Contacts:
    """One contact of the first sample of `link` over [first, last], resting at `position`."""
    li = rep.link_names.index(link)
    sample = int(np.flatnonzero(rep.sample_link == li)[0])
    p = np.array([position], float)
    return Contacts(p, np.array([[0.0, 0.0, -1.0]]), np.array([li]), np.array([sample]),
                    np.array([first]), np.array([last]), rep.link_names, p.copy())


def standing(duration: float = 4.0):
    T = int(duration * FPS)
    return rigid_motion(np.column_stack([np.zeros(T), np.zeros(T), np.full(T, STAND_HEIGHT)]))


def hip_low(rep, frame: int) -> float:
    hips = [g for g, n in enumerate(rep.geom_link) if n.endswith("hip")]
    return float((np.minimum(rep.seg_a[frame, hips, 2], rep.seg_b[frame, hips, 2]) - rep.radius[hips]).min())


# ------------------------------------------------------------------------------------ seated
def test_support_hull_distance_known_answers():
    square = np.array([[[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]])
    valid = np.ones((1, 4), bool)
    assert hull_excess(square, valid, np.array([[0.5, 0.5]]))[0] == 0.0
    assert hull_excess(square, valid, np.array([[1.1, 0.5]]))[0] == pytest.approx(0.1, rel=0.01)
    assert hull_excess(square, np.zeros((1, 4), bool), np.array([[0.5, 0.5]]))[0] == np.inf


def test_a_standing_body_is_balanced_and_never_seated(g1_model):
    rep = replay(standing(), g1_model)
    assert np.all(feet_hull_excess(rep) < 0.03)
    assert seated_runs(rep) == []


def test_a_seat_reached_in_the_last_second_is_a_seated_run_open_at_the_last_frame(g1_model):
    rep = replay(sit_at_end(seated=0.3, lower=1.0), g1_model)
    T = rep.num_frames
    runs = seated_runs(rep)
    assert len(runs) == 1 and runs[0][1] == T - 1 and runs[0][0] >= T - FPS
    # shorter than a closed run may be: only the rule for runs open at the clip's end keeps it
    assert runs[0][1] - runs[0][0] + 1 < SeatedParams().min_duration * FPS
    assert seated_runs(rep, SeatedParams(edge_min_duration=SeatedParams().min_duration)) == []


def test_a_clip_that_ends_seated_finds_its_seat_from_posture_alone(g1_model):
    rep = replay(sit_at_end(seated=0.3, lower=1.5), g1_model)
    no_impact = PipelineParams(contact=ContactParams(seat_decel=1e3))     # the impact rule sees no seat
    seats = [p for p in annotate_replay(rep, no_impact).primitives if p.category == "chair"]
    assert len(seats) == 1
    assert seats[0].center[2] + seats[0].half_size[2] == pytest.approx(hip_low(rep, -1), abs=0.02)
    assert seats[0].last_frame == rep.num_frames - 1      # the contact lasts to the last frame
    no_posture = PipelineParams(contact=ContactParams(seat_decel=1e3),
                                seated=SeatedParams(edge_min_duration=10.0, min_duration=10.0))
    assert not [p for p in annotate_replay(rep, no_posture).primitives if p.category == "chair"]


def test_a_stool_stepped_onto_at_the_end_of_a_clip_is_found(g1_model):
    rep = replay(hop_onto(0.32, rest=0.4), g1_model)
    prims = annotate_replay(rep).primitives
    assert len(prims) == 1
    assert prims[0].center[2] + prims[0].half_size[2] == pytest.approx(0.32, abs=0.02)
    assert prims[0].last_frame == rep.num_frames - 1


def test_a_pelvis_sliding_across_its_seat_keeps_it(g1_model):
    rep = replay(slide_while_seated(slide=0.08, seated=1.5), g1_model)
    runs = seated_runs(rep)
    assert len(runs) == 1
    seats = seat_contacts(rep, runs)
    # pieces along the slide, each spanning the whole run: the pelvis lies where other pieces'
    # points are during the run, and that is no penetration
    assert np.ptp(seats.position[:, 0]) >= 0.06
    assert np.all(seats.first_frame == runs[0][0]) and np.all(seats.last_frame == runs[0][1])
    chairs = [p for p in annotate_replay(rep).primitives if p.category == "chair"]
    assert len(chairs) == 1
    assert chairs[0].center[2] + chairs[0].half_size[2] == pytest.approx(hip_low(rep, -1), abs=0.02)


def test_feet_held_still_while_seated_carry_no_weight(g1_model):
    rep = replay(sit_at_end(seated=1.0), g1_model)
    runs = seated_runs(rep)
    (a, b), T = runs[0], rep.num_frames
    seated_foot = contact_of(rep, "left_foot", a, b)
    standing_foot = contact_of(rep, "left_foot", 0, 20)
    assert weightless(seated_foot, rep, runs)[0]
    assert not weightless(standing_foot, rep, runs)[0]
    assert b == T - 1


def test_an_upright_torso_over_balanced_feet_is_no_support(g1_model):
    rep = replay(standing(), g1_model)
    assert weightless(contact_of(rep, "torso", 50, 100), rep, [])[0]
    seated = replay(sit_at_end(seated=1.0), g1_model)
    runs = seated_runs(seated)
    # seated, the body's centre is behind the feet: a torso contact may be a backrest
    assert not weightless(contact_of(seated, "torso", runs[0][0], runs[0][1]), seated, runs)[0]


# ------------------------------------------------------------------------------------ hands
def test_a_hanging_arm_touches_nothing(g1_model):
    motion = carry_box()                    # then the arms rise forward onto the box's sides
    motion.qpos[:50, list(ELBOW)] = 1.57    # the first second, arms hang straight (G1 elbow 0 = bent 90 deg)
    rep = replay(motion, g1_model)
    hangs = arm_hangs(rep)
    assert hangs["left"][:40].all() and hangs["right"][:40].all()
    assert not hangs["left"][-40:].any()
    both = contact_of(rep, "left_hand", 0, 40)
    later = contact_of(rep, "left_hand", rep.num_frames - 40, rep.num_frames - 1)
    assert hanging_contacts(both, rep)[0] and not hanging_contacts(later, rep)[0]


def test_hands_rest_at_a_top_only_while_or_within_a_second_of_when_the_body_is_on_it(g1_model):
    rep = replay(standing(6.0), g1_model)
    g = rep.geom_names.index("left_hand_collision")
    low = float(np.minimum(rep.seg_a[0, g, 2], rep.seg_b[0, g, 2]) - rep.radius[g])
    beside = 0.5 * (rep.seg_a[0, g] + rep.seg_b[0, g]) + [0.3, 0.0, 0.0]
    beside[2] = low + 0.02                          # a top at the hand's height, the body on it
    body = contact_of(rep, "pelvis", 150, 160, beside)
    exempt = hands_at_tops(rep, body)
    window = int(HandsParams().top_window * FPS)
    assert exempt[150 - window:160 + window + 1, g].all()
    assert not exempt[:150 - window - 1, g].any() and not exempt[160 + window + 2:, g].any()
    # a top 10 cm below the hand: it is not at that top
    lower = beside - [0.0, 0.0, 0.12]
    assert not hands_at_tops(rep, contact_of(rep, "pelvis", 150, 160, lower))[:, g].any()
    # only the arms are ever exempt, and a hand-only box bears no weight
    assert not np.delete(exempt, [i for i, n in enumerate(rep.geom_link) if n.endswith(("hand", "forearm"))],
                         axis=1).any()
    hand = contact_of(rep, "left_hand", 150, 160, beside)
    assert not bears_weight(np.array([0]), hand) and bears_weight(np.array([0]), body)


def test_a_volume_without_exempt_proxies_drops_exactly_them(g1_model):
    rep = replay(standing(1.0), g1_model)
    whole = RobotVolume.from_replay(rep, rep.link_names)
    exempt = np.zeros(rep.seg_a.shape[:2], bool)
    exempt[10:20, 3] = True
    less = volume_without(whole, exempt)
    assert len(less.radius) == len(whole.radius) - 10
    assert volume_without(whole, np.zeros_like(exempt)) is whole


def test_a_hand_on_a_carried_box_makes_no_primitive(g1_model):
    rep = replay(carry_box(hold=2.0, walk=2.0), g1_model)
    annotation = annotate_replay(rep)
    assert annotation.primitives == ()
    assert annotation.floor_z == pytest.approx(0.0, abs=0.01)


# ------------------------------------------------------------------------------------ jitter
def arm_contacts(contacts: Contacts) -> int:
    names = np.array(contacts.link_names)[contacts.link]
    return int(sum(n.endswith(("hand", "forearm")) for n in names))


def test_an_arm_held_still_with_joint_jitter_makes_no_contacts(g1_model):
    assert arm_contacts(detect_contacts(replay(held_arms(jitter=0.003), g1_model))) == 0
    assert arm_contacts(detect_contacts(replay(held_arms(jitter=0.01, seed=1), g1_model))) == 0


def test_a_real_stop_of_a_carried_hand_still_makes_contacts(g1_model):
    # the arms rise onto the box's sides and stop sharply: that stop is no jitter
    assert arm_contacts(detect_contacts(replay(carry_box(), g1_model))) > 20


def test_a_lying_body_is_not_seated(g1_model):
    T = int(3 * FPS)
    qpos = np.zeros((T, 36))
    qpos[:, 2] = 0.5
    qpos[:, 3], qpos[:, 5] = np.cos(np.radians(40)), np.sin(np.radians(40))   # pitched 80 deg: lying back
    rep = replay(Motion(qpos=qpos, fps=FPS, source="constructed"), g1_model)
    assert seated_runs(rep) == []
    # still, thighs level and the centre off the feet: only the trunk rule tells it from a seat
    assert seated_runs(rep, SeatedParams(trunk_cos=0.1)) == [(0, T - 1)]
