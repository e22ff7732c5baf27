"""The memory bounds of long clips change no result: blocks of frames, chunks of samples and of
points give the same arrays bit for bit as one pass, and the replay the late stages read without
the proxies' poses gives the same annotation. The replay holds no proxy poses (they are computed
again when read), and the penetration tests hold one block of frames however long the clip."""

from __future__ import annotations

import tracemalloc

import mujoco
import numpy as np

from constructed import STAND_HEIGHT, hop_onto, rigid_motion, sit_at_end
from terrainforge.pipeline import annotate_replay
from terrainforge.stages import contact, evidence, penetration, seated
from terrainforge.stages.replay import collision_geoms, replay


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


def test_the_replay_computes_the_poses_it_no_longer_holds_bit_for_bit(g1_model):
    motion = hop_onto(0.3)
    rep = replay(motion, g1_model)
    # the poses as the replay held them: every frame's geom poses copied out of MjData
    geoms = collision_geoms(g1_model)
    data = mujoco.MjData(g1_model)
    pos, rot = np.empty((motion.num_frames, len(geoms), 3)), np.empty((motion.num_frames, len(geoms), 9))
    for t, q in enumerate(motion.qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(g1_model, data)
        pos[t], rot[t] = data.geom_xpos[geoms], data.geom_xmat[geoms]
    rot = rot.reshape(len(pos), len(geoms), 3, 3)
    frames, g = np.array([0, 5, 5, 17, 3]), int(rep.sample_geom[0])
    for r in (rep, rep.with_poses([g, 7]), rep.with_poses(range(len(geoms)))):
        assert r.geom_pos.shape == pos.shape and r.geom_rot.shape == rot.shape
        assert np.array_equal(r.geom_pos[:, g], pos[:, g])
        assert np.array_equal(r.geom_pos[:, [7, g, 7]], pos[:, [7, g, 7]])
        assert np.array_equal(r.geom_rot[frames, g], rot[frames, g])
        assert np.array_equal(r.geom_rot[frames, g, :, 2], rot[frames, g, :, 2])
        mask = np.isin(np.arange(len(pos)), [2, 9])
        assert np.array_equal(r.geom_pos[mask, g], pos[mask, g])
        assert np.array_equal(r.geom_pos[:1, g], pos[:1, g])
        assert np.array_equal(r.geom_rot[:, [g, 7], 2, 2], rot[:, [g, 7], 2, 2])
        assert np.array_equal(r.geom_rot[frames][:, g], rot[frames][:, g])
        assert np.array_equal(r.geom_pos[4, rep.sample_geom], pos[4, rep.sample_geom])
        assert np.array_equal(r.geom_rot[2:9], rot[2:9])
        assert np.array_equal(r.samples_at(0), pos[0, rep.sample_geom] + np.einsum(
            "kij,kj->ki", rot[0, rep.sample_geom], rep.sample_local))


def held_bytes(rep) -> int:
    """Bytes of the replay's arrays that have a frame axis."""
    return sum(v.nbytes for v in vars(rep).values()
               if isinstance(v, np.ndarray) and v.ndim and len(v) == rep.num_frames)


def test_the_replay_holds_only_the_segments_and_the_root_per_frame(g1_model):
    still = [replay(rigid_motion(np.tile([0.0, 0.0, STAND_HEIGHT], (n, 1))), g1_model) for n in (250, 1000)]
    volumes = still[0].seg_a.shape[1]
    for rep in still:
        assert held_bytes(rep) == rep.num_frames * (2 * volumes * 3 + 3) * 8     # 1.7 KB a frame
    assert held_bytes(still[1]) == 4 * held_bytes(still[0])


def test_the_penetration_tests_peak_does_not_grow_with_the_clip(g1_model, monkeypatch):
    """Standing still for 8 s and for 32 s: the same contacts (the soles, over the whole clip), and
    the penetration tests' peak memory (numpy's allocations) is that of one block of frames."""
    monkeypatch.setattr(penetration, "VOLUME_FRAMES", 200)
    peaks, counts = [], []
    for seconds in (8, 32):
        rep = replay(rigid_motion(np.tile([0.0, 0.0, STAND_HEIGHT], (int(seconds * 50), 1))), g1_model)
        found = contact.detect_contacts(rep)
        tracemalloc.start()
        kept = penetration.filter_penetrating(found, rep, 0.0)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        counts.append((len(found), len(kept)))
    assert counts[0] == counts[1] and counts[0][1] > 0
    assert peaks[1] < 1.2 * peaks[0], peaks


def test_the_annotation_does_not_depend_on_its_blocks_of_frames_and_capsules(g1_model, monkeypatch):
    """Proxy poses computed a few proxies at a time, the penetration tests over blocks of frames and
    the box growth and settling over blocks of capsules give the annotation of one pass, bit for bit."""
    rep = replay(hop_onto(0.3), g1_model)
    results = []
    for group, frames, capsules in ((100, 10 ** 9, 10 ** 9), (1, 37, 501)):
        monkeypatch.setattr(contact, "POSE_GROUP", group)
        monkeypatch.setattr(penetration, "VOLUME_FRAMES", frames)
        monkeypatch.setattr(evidence, "NEAR_BLOCK", capsules)
        ann = annotate_replay(rep)
        results.append(arrays_of(ann.supports) + [ann.labels] +
                       [np.concatenate([p.center, p.half_size, p.quat]) for p in ann.primitives])
    assert len(results[0]) > 8, "a box is found"
    assert all(np.array_equal(a, b) for a, b in zip(*results))
