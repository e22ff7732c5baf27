"""The memory bounds of long clips change no result: blocks of frames, chunks of samples and of
points give the same arrays bit for bit as one pass, and the replay the late stages read without
the proxies' poses gives the same annotation."""

from __future__ import annotations

import numpy as np

from constructed import hop_onto, sit_at_end
from terrainforge.pipeline import annotate_replay
from terrainforge.stages import contact, penetration, seated
from terrainforge.stages.replay import replay


def test_the_support_hull_test_in_blocks_of_frames_equals_one_pass(monkeypatch):
    rng = np.random.default_rng(3)
    points, valid, query = rng.normal(size=(50, 6, 2)), rng.random((50, 6)) < 0.7, rng.normal(size=(50, 2))
    monkeypatch.setattr(seated, "HULL_BLOCK", 10 ** 9)
    whole = seated.hull_excess(points, valid, query)
    for block in (7, 49):      # 49: one frame would be left over
        monkeypatch.setattr(seated, "HULL_BLOCK", block)
        assert np.array_equal(seated.hull_excess(points, valid, query), whole)


def arrays_of(contacts) -> list[np.ndarray]:
    return [contacts.position, contacts.normal, contacts.link, contacts.sample, contacts.first_frame,
            contacts.last_frame, contacts.rest]


def test_contacts_and_penetration_do_not_depend_on_their_chunk_sizes(g1_model, monkeypatch):
    rep = replay(hop_onto(0.3), g1_model)
    runs = []
    for samples, points in ((64, 256), (13, 5)):
        monkeypatch.setattr(contact, "SAMPLE_CHUNK", samples)
        monkeypatch.setattr(penetration, "POINT_CHUNK", points)
        found = contact.detect_contacts(rep)
        runs.append(arrays_of(found) + arrays_of(penetration.filter_penetrating(found, rep, 0.0)))
    assert len(runs[0][0]) > 0
    assert all(np.array_equal(a, b) for a, b in zip(*runs))


def test_the_late_stages_read_no_proxy_pose(g1_model):
    rep = replay(sit_at_end(), g1_model)
    slim = rep.segments_only()
    assert slim.geom_pos is None and slim.geom_rot is None and slim.num_frames == rep.num_frames
    assert rep.geom_pos is not None             # the caller's replay is untouched
    ann = annotate_replay(rep)
    assert ann.primitives, "the seat is found"
