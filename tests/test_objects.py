"""Contacts on a clip's moving object are not terrain (terrainforge.stages.objects)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from constructed import FPS, STAND_HEIGHT, rigid_motion
from terrainforge.geometry import quat_to_matrix
from terrainforge.params import ParamsError, PipelineParams
from terrainforge.stages.evidence import Contacts
from terrainforge.stages.objects import ObjectParams, object_reach, on_object, to_object_frame
from terrainforge.stages.replay import replay

OMNI = (Path(__file__).resolve().parent.parent / ".." / "shared" / "data" / "terrain_real" / "omniretarget").resolve()


def test_object_frame_round_trip():
    q = Rotation.random(20, random_state=3).as_quat()          # x y z w
    pose = np.concatenate([np.random.default_rng(0).random((20, 3)), q[:, [3, 0, 1, 2]]], axis=1)
    world = np.random.default_rng(1).random((20, 4, 3))
    local = to_object_frame(world, pose)
    back = np.einsum("tij,tkj->tki", quat_to_matrix(pose[:, 3:7]), local) + pose[:, None, :3]
    np.testing.assert_allclose(back, world, atol=1e-12)


def test_params_are_checked():
    with pytest.raises(ValueError, match="attach_tol"):
        ObjectParams(attach_tol=0.0)
    with pytest.raises(ParamsError, match=r"\[objects\].*min_travel"):
        PipelineParams.from_dict({"objects": {"min_travel": 5.0}})


@pytest.fixture(scope="module")
def carried(g1_model):
    """The zero-pose robot walks 1 s along x pushing a box with its right hand, then stands 2 s:
    (replay, box pose, a right-hand sample, a right-foot sample)."""
    walk, stand = int(FPS), int(2 * FPS)
    x = np.concatenate([0.5 * np.arange(walk) / FPS, np.full(stand, 0.5 * (walk - 1) / FPS)])
    rep = replay(rigid_motion(np.stack([x, 0 * x, np.full_like(x, STAND_HEIGHT)], axis=1)), g1_model)
    link = np.array(rep.link_names)[rep.sample_link]
    right = np.flatnonzero(link == "right_hand")
    hand = int(right[np.argmax(rep.samples_at(0)[right, 0])])     # the hand's frontmost sample
    foot = int(np.flatnonzero(link == "right_foot")[0])
    hand_pos, _ = rep.samples(np.array([hand]))
    pose = np.zeros((rep.num_frames, 7))
    pose[:, :3] = hand_pos[:, 0] + [0.05, 0.0, 0.0]   # box centre 5 cm in front of it
    pose[:, 3] = 1.0
    return rep, pose, hand, foot


def contacts_at(rep, rows) -> Contacts:
    """Contacts (sample, first, last) at each sample's mean world position over its span."""
    pos = []
    for sample, first, last in rows:
        p, _ = rep.samples(np.array([sample]))
        pos.append(p[first:last + 1, 0].mean(axis=0))
    rows = np.array(rows)
    return Contacts(position=np.array(pos), normal=np.tile([0.0, 0.0, -1.0], (len(rows), 1)),
                    link=rep.sample_link[rows[:, 0]], sample=rows[:, 0], first_frame=rows[:, 1],
                    last_frame=rows[:, 2], link_names=rep.link_names)


def test_hand_that_carried_the_box_and_points_within_its_reach(carried):
    rep, pose, hand, foot = carried
    # the whole robot moves rigidly here, so the left hand moves in step with the box too, farther
    # from it: the nearer hand marks the box's surface
    right = ObjectParams()
    reach = object_reach(rep, pose, right)
    assert reach == pytest.approx(0.05 + right.reach_margin, abs=1e-6)   # the frontmost sample touched it
    c = contacts_at(rep, [(hand, 60, 140), (foot, 60, 140)])
    assert on_object(c, rep, pose, right).tolist() == [True, False]    # the foot on the floor is not on the box
    # a point on the box, touched by the foot while the box rests: within the hand's reach
    near = dataclasses.replace(c, position=np.array([pose[100, :3] + [0.0, 0.0, -0.08], c.position[1]]))
    assert on_object(near, rep, pose, right).tolist() == [True, False]
    # a hand resting on the box long after it stopped: no longer moving with it, but within its reach
    late = contacts_at(rep, [(hand, 120, 140)])
    assert on_object(late, rep, pose, right).tolist() == [True]


def test_object_that_never_moves_is_left_alone(carried):
    rep, pose, hand, foot = carried
    still = np.tile(pose[-1], (rep.num_frames, 1))
    c = contacts_at(rep, [(hand, 60, 140)])
    assert object_reach(rep, still) == 0.0
    assert not on_object(c, rep, still).any()
    assert not on_object(c, rep, None).any()


def _carry_annotations(g1_model, name, params):
    from terrainforge.loaders import load_motion
    from terrainforge.pipeline import annotate_replay
    path = OMNI / f"{name}.npz"
    if not path.is_file():
        pytest.skip(f"{path} not found (expected ../shared/data/terrain_real/omniretarget)")
    m = load_motion(path)
    rep = replay(m, g1_model, params.replay)
    return annotate_replay(rep, params, None), annotate_replay(rep, params, m.object_pose)


@pytest.mark.slow
@pytest.mark.realdata
@pytest.mark.parametrize("name", ["carry_sub12_largebox_003", "carry_sub16_largebox_010"])
def test_carry_clips_give_no_raised_primitive(g1_model, name):
    """The shared carry clips: no raised primitive, and none from hand contacts even when the contact
    stage is made to keep every still hand (as it might to find tables): the object rule removes them."""
    default = PipelineParams()
    _, with_object = _carry_annotations(g1_model, name, default)
    assert with_object.primitives == ()
    assert with_object.floor_z == pytest.approx(0.0, abs=0.03)
    fields = {f.name for f in dataclasses.fields(default.contact)}
    if not {"carried_links", "carriers", "carried_min_duration"} <= fields:
        pytest.skip("the contact stage no longer has carried-link parameters to relax")
    hands = dataclasses.replace(default, contact=dataclasses.replace(
        default.contact, carried_links=(), carriers=(), carried_min_duration=0.1))
    without, with_object = _carry_annotations(g1_model, name, hands)
    assert not any("hand" in link for p in with_object.primitives for link in p.links)
    assert len(with_object.object_contacts) > 0
    if name == "carry_sub12_largebox_003":   # the pushing hand made a 0.2 m "box" out of the box
        assert any(p.links == ("right_hand",) for p in without.primitives)
