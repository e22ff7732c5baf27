"""The compiled contact kernels against known answers and, bit for bit, against the array program
they replace (written out here as the oracle)."""

import numpy as np
from scipy.ndimage import maximum_filter1d

from terrainforge.stages.contact import ContactParams, _at, contact_onsets, run_state_machine
from terrainforge.kernels import relative_to_carrier, state_machine

FPS = 50.0


def onsets_oracle(vel, acc, nrm, fps, params, decel):
    """The numpy contact onsets the kernel replaced."""
    v_n = np.einsum("tki,tki->tk", vel, nrm)
    tangent = vel - v_n[..., None] * nrm
    v_t = np.sqrt((tangent * tangent).sum(axis=-1))
    start = (np.abs(v_n) < params.still_normal_speed) & (v_t < params.still_tangent_speed)
    width = max(1, int(round(params.decel_window * fps)))
    measures = acc if isinstance(acc, tuple) else (acc,)
    limits = decel if isinstance(decel, tuple) else (decel,) * len(measures)
    for a, limit in zip(measures, limits):
        a_n = np.einsum("tki,tki->tk", a, nrm)
        aligned = -a_n >= params.decel_alignment * np.sqrt((a * a).sum(axis=-1))
        recent = maximum_filter1d(np.where(aligned, -a_n, 0.0), size=width, axis=0,
                                  origin=(width - 1) // 2, mode="nearest")
        start = start & (recent > limit)
    return start, v_t


def state_machine_oracle(smooth, start_ok, v_t, params):
    """The Python state machine the kernel replaced."""
    T, K = start_ok.shape
    spans = []
    for k in np.flatnonzero(start_ok.any(axis=0)):
        starts = np.flatnonzero(start_ok[:, k])
        t = int(starts[0])
        while True:
            drift = np.sum((smooth[t + 1:, k] - smooth[t, k]) ** 2, axis=1)
            over = (drift > params.max_displacement ** 2) | (v_t[t + 1:, k] > params.slide_speed)
            end = t + 1 + int(np.argmax(over)) if over.any() else T
            spans.append((int(k), t, end - 1))
            later = starts[np.searchsorted(starts, end):]
            if end >= T or len(later) == 0:
                break
            t = int(later[0])
    return spans


def bouncing_samples(T=400, K=24, seed=0):
    """Samples that fall, stop hard on a level (an impact), rest, slide off and fall again, with
    noise: float32 velocities, accelerations and normals (T, K, 3) like the replay's."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) / FPS
    phase = rng.uniform(0, 2, K)
    z = np.sin(np.pi * (t[:, None] * 0.7 + phase)) ** 2 * 0.3          # a stop at each bottom
    pos = np.stack([0.005 * np.sin(t[:, None] * 3 + phase), np.zeros((T, K)), z], axis=-1)
    pos += rng.normal(0, 2e-4, pos.shape)
    vel = np.gradient(pos, 1 / FPS, axis=0)
    acc = np.gradient(vel, 1 / FPS, axis=0)
    nrm = np.broadcast_to(np.array([0.0, 0.0, -1.0]), pos.shape) + rng.normal(0, 0.05, pos.shape)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    return tuple(x.astype(np.float32) for x in (pos, vel, acc, nrm))


def test_onsets_match_the_array_program_bit_for_bit():
    params = ContactParams()
    pos, vel, acc, nrm = bouncing_samples()
    for measures, decel in ((acc, 2.0), ((acc, acc * np.float32(0.5)), (1.5, 0.5))):
        start, v_t = contact_onsets(vel, measures, nrm, FPS, params, decel)
        want_start, want_v_t = onsets_oracle(vel, measures, nrm, FPS, params, decel)
        assert want_start.any() and not want_start.all()          # the clip exercises both outcomes
        assert np.array_equal(start, want_start)
        assert v_t.dtype == want_v_t.dtype == np.float32 and np.array_equal(v_t, want_v_t)


def test_an_impact_allows_a_start_only_within_the_trailing_window():
    params = ContactParams()
    T = 60
    vel = np.zeros((T, 1, 3), np.float32)
    acc = np.zeros((T, 1, 3), np.float32)
    nrm = np.tile(np.array([0, 0, -1], np.float32), (T, 1, 1))
    acc[20, 0, 2] = 5.0            # decelerating a downward motion: along the outward normal's opposite
    start, _ = contact_onsets(vel, acc, nrm, FPS, params, 2.0)
    width = int(round(params.decel_window * FPS))
    assert np.flatnonzero(start[:, 0]).tolist() == list(range(20, 20 + width))


def test_state_machine_known_answer():
    params = ContactParams()           # ends after 3 cm of drift or a 0.15 m/s slide
    T = 50
    smooth = np.zeros((T, 2, 3), np.float32)
    smooth[:, 0, 0] = np.where(np.arange(T) < 30, 0.0, 0.012 * (np.arange(T) - 29))  # drifts from frame 30
    v_t = np.zeros((T, 2), np.float32)
    v_t[40:, 1] = 1.0                  # sample 1 slides from frame 40
    start = np.zeros((T, 2), bool)
    start[[5, 10, 34], 0] = True       # 10 falls inside the first contact; 34 restarts after its end
    start[0, 1] = True
    ks, first, last = run_state_machine(smooth, start, v_t, params)
    # sample 0 (1.2 cm a frame from frame 30) is 3.6 cm from its anchor at frame 32, and from
    # frame 34's at frame 37; sample 1 holds until it slides
    assert list(zip(ks.tolist(), first.tolist(), last.tolist())) == [(0, 5, 31), (0, 34, 36), (1, 0, 39)]


def test_state_machine_matches_the_python_loop_in_float32_and_float64():
    params = ContactParams()
    pos, vel, acc, nrm = bouncing_samples(seed=1)
    start, v_t = onsets_oracle(vel, acc, nrm, FPS, params, 2.0)
    for dtype in (np.float32, np.float64):
        got = state_machine(pos.astype(dtype), start, v_t.astype(dtype), params.max_displacement,
                            params.slide_speed)
        assert list(zip(*(x.tolist() for x in got))) == state_machine_oracle(pos.astype(dtype), start,
                                                                            v_t.astype(dtype), params)


def test_relative_to_carrier_matches_the_array_program():
    rng = np.random.default_rng(2)
    T, K = 300, 17
    smooth = rng.normal(size=(T, K, 3)).astype(np.float32)
    acc = rng.normal(size=(T, K, 3)).astype(np.float32)
    rot = np.linalg.qr(rng.normal(size=(T, 3, 3)))[0]
    pose = np.concatenate([rng.normal(size=(T, 3)), rot.reshape(T, 9)], axis=1)
    acc_pose = rng.normal(size=(T, 12))
    local = np.einsum("tji,tkj->tki", rot, smooth - pose[:, None, :3])
    rigid = acc_pose[:, None, :3] + np.einsum("tij,tkj->tki", acc_pose[:, 3:].reshape(-1, 3, 3), local)
    assert np.array_equal(relative_to_carrier(acc, smooth, pose, acc_pose), acc - rigid.astype(np.float32))


def test_points_under_a_pose_match_a_rotation_then_a_translation():
    rng = np.random.default_rng(3)
    T = 500
    rot = np.linalg.qr(rng.normal(size=(T, 3, 3)))[0]
    pose = np.concatenate([rng.normal(size=(T, 3)), rot.reshape(T, 9)], axis=1)
    local = rng.normal(size=(40, 3)) * 0.1
    r32 = pose[:, 3:].astype(np.float32).reshape(T * 3, 3)
    turned = (r32 @ local.T.astype(np.float32)).reshape(T, 3, -1).transpose(0, 2, 1)
    assert np.array_equal(_at(pose, local, False), turned)
    assert np.array_equal(_at(pose, local, True), turned + pose[:, None, :3].astype(np.float32))
    assert np.allclose(_at(pose, local, True), np.einsum("tij,kj->tki", rot, local) + pose[:, None, :3], atol=1e-5)


def _same_contacts(a, b) -> bool:
    fields = ("position", "normal", "link", "sample", "first_frame", "last_frame", "rest_position")
    return all(np.array_equal(getattr(a, f), getattr(b, f)) for f in fields)


def test_contacts_and_penetration_do_not_depend_on_the_chunk_sizes(g1_model, monkeypatch):
    from constructed import hop_onto
    from terrainforge.stages import contact, penetration
    from terrainforge.stages.replay import replay

    rep = replay(hop_onto(0.3), g1_model)
    whole = contact.detect_contacts(rep)
    candidates = whole.subset(whole.position[:, 2] > 0.1)
    kept = penetration.filter_penetrating(candidates, rep, 0.0)
    assert len(whole) > 0 and len(candidates) > 0
    monkeypatch.setattr(contact, "SAMPLE_CHUNK", 5)
    monkeypatch.setattr(contact, "REST_PAIRS", 50)
    monkeypatch.setattr(penetration, "POINT_CHUNK", 3)
    assert _same_contacts(contact.detect_contacts(rep), whole)
    assert _same_contacts(penetration.filter_penetrating(candidates, rep, 0.0), kept)
