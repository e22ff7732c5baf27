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


def test_rest_and_span_means_match_numpys_means_of_the_rest_points_bit_for_bit(g1_model):
    from constructed import hop_onto
    from terrainforge.kernels import rest_means, span_means
    from terrainforge.stages.contact import proxy_half, rest_points, span_frames
    from terrainforge.stages.replay import replay

    rep = replay(hop_onto(0.3), g1_model)
    rng = np.random.default_rng(4)
    T, params = rep.num_frames, ContactParams()
    checked = 0
    for g in np.unique(rep.sample_geom)[::4]:
        local = rep.sample_local[rep.sample_geom == g]
        K = len(local)
        # spans of every length class of numpy's pairwise sum (< 8, <= 128, halved above)
        lengths = np.minimum([1, 2, 7, 8, 9, 10, 16, 65, 128, 129, 200, 290], T)
        firsts = rng.integers(0, T - lengths + 1)
        lasts = firsts + lengths - 1
        frames, offsets = span_frames(firsts, lasts)
        pos, axis = rep.geom_pos[frames, g], rep.geom_rot[frames, g, :, 2]
        half, radius = proxy_half(rep, g), float(rep.radius[g])
        # a stance: every sample at every frame, numpy's mean over the frames of the (F, K, 3) grid
        grid = rest_points(rep, g, np.repeat(frames, K), np.tile(local, (len(frames), 1)),
                           params.rest_min_cos, params.rest_reach).reshape(len(frames), K, 3)
        want = np.stack([grid[i:j].mean(axis=0) for i, j in zip(offsets[:-1], offsets[1:])])
        got = rest_means(pos, axis, offsets, np.broadcast_to(local, (len(firsts), K, 3)), half, radius,
                         params.rest_min_cos, params.rest_reach)
        assert np.array_equal(got, want)
        # contact spans: one sample each, np.add.reduceat over the (F, 3) pairs
        ks = rng.integers(0, K, len(firsts))
        column = np.repeat(ks, lasts - firsts + 1)
        pairs = rest_points(rep, g, frames, local[column], params.rest_min_cos, params.rest_reach)
        length = (lasts - firsts + 1)[:, None]
        want = np.add.reduceat(pairs, offsets[:-1], axis=0, dtype=np.float64) / length
        got = rest_means(pos, axis, offsets, local[ks][:, None], half, radius, params.rest_min_cos,
                         params.rest_reach, pairwise=True)[:, 0]
        assert np.array_equal(got, want)
        # float32 tracks (T, K, 3) as `_at` gives them, their span means in float64
        track = _at(np.concatenate([rep.geom_pos[:, g], rep.geom_rot[:, g].reshape(T, 9)], axis=1), local, True)
        want = np.add.reduceat(track[frames, column], offsets[:-1], axis=0, dtype=np.float64) / length
        assert np.array_equal(span_means(track, ks, firsts, lasts), want)
        checked += 1
    assert checked >= 3
    # float32 values of very different magnitudes, whose float64 sums depend on the order of the
    # additions (positions of one clip add exactly in any order)
    T, K = 3000, 5
    x = (rng.normal(size=(T, 3, K)) * 2.0 ** rng.integers(-40, 0, (T, 3, K))).astype(np.float32)
    x = x.transpose(0, 2, 1)
    lengths = np.array([1, 2, 7, 8, 9, 65, 128, 129, 130, 1000, 2999])
    firsts = rng.integers(0, T - lengths + 1)
    lasts, ks = firsts + lengths - 1, rng.integers(0, K, len(lengths))
    frames, offsets = span_frames(firsts, lasts)
    want = np.add.reduceat(x[frames, np.repeat(ks, lengths)], offsets[:-1], axis=0, dtype=np.float64)
    assert np.array_equal(span_means(x, ks, firsts, lasts), want / lengths[:, None])


def test_posed_onsets_match_the_onsets_of_the_samples_tracks_bit_for_bit(g1_model):
    """The onset kernel that computes the samples' velocities and accelerations from their proxy's
    pose derivatives against the one that reads them as `_at` gives them (float32 matrix products)."""
    from constructed import hop_onto
    from terrainforge.kernels import posed_onset_terms
    from terrainforge.stages.contact import proxy_kinematics
    from terrainforge.stages.replay import replay

    rep = replay(hop_onto(0.3), g1_model)
    params = ContactParams()
    width = max(1, int(round(params.decel_window * rep.fps)))
    started = 0
    for g in np.unique(rep.sample_geom):
        _, vel_pose, acc_pose, raw_pose = proxy_kinematics(rep, g, params)
        index = np.flatnonzero(rep.sample_geom == g)
        for K in sorted({2, 3, 5, min(len(index), 32)}):
            if K > len(index):
                continue
            local, nrm = rep.sample_local[index[:K]], _at(raw_pose, rep.normal_local[index[:K]], False)
            want = contact_onsets(_at(vel_pose, local, True), _at(acc_pose, local, True), nrm, rep.fps,
                                  params, params.decel)
            got = posed_onset_terms(vel_pose, acc_pose, local, nrm, params.decel, width,
                                    params.still_normal_speed, params.still_tangent_speed,
                                    params.decel_alignment)
            assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
            started += int(want[0].sum())
    assert started > 0                  # the hop's landing starts contacts


def test_jitter_terms_match_the_einsums_and_mean_bit_for_bit(g1_model):
    from constructed import hop_onto
    from terrainforge.kernels import jitter_terms
    from terrainforge.stages.contact import kinematics, proxy_kinematics
    from terrainforge.stages.replay import replay

    rep = replay(hop_onto(0.3), g1_model)
    params = ContactParams()
    _, root_vel, _ = kinematics(rep.root_pos[:, None, :], rep.fps, params)
    for g in np.unique(rep.sample_geom)[::3]:
        smooth_pose, vel_pose, _, raw_pose = proxy_kinematics(rep, g, params)
        index = np.flatnonzero(rep.sample_geom == g)
        for K in sorted({2, 7, min(len(index), 32)}):
            if K > len(index):
                continue
            local = rep.sample_local[index[:K]]
            smooth, vel = _at(smooth_pose, local, True), _at(vel_pose, local, True)
            nrm = _at(raw_pose, rep.normal_local[index[:K]], False)
            raw = _at(raw_pose, local, True)
            residual = np.einsum("tki,tki->tk", (raw - smooth).astype(np.float64), nrm)
            v_n = np.einsum("tki,tki->tk", vel - root_vel.astype(np.float32), nrm)
            mean_sq, got_v_n = jitter_terms(raw_pose, local, smooth, vel, root_vel, nrm)
            assert np.array_equal(mean_sq, (residual ** 2).mean(axis=0))
            assert got_v_n.dtype == v_n.dtype and np.array_equal(got_v_n, v_n)


def test_fell_beyond_matches_the_trailing_maximum_filter():
    from terrainforge.kernels import fell_beyond
    rng = np.random.default_rng(5)
    for T, K, width in ((300, 7, 10), (50, 3, 7), (5, 2, 10), (400, 32, 1)):
        v_n = rng.normal(size=(T, K)).astype(np.float32)
        bound = rng.uniform(0.2, 2.0, K)
        before = maximum_filter1d(v_n, size=width, axis=0, origin=(width - 1) // 2, mode="nearest")
        want = (before - v_n) > bound[None, :]
        assert want.any() or T < 10 or width == 1
        assert np.array_equal(fell_beyond(v_n, bound, width), want)


def test_span_medians_match_numpys_median():
    from terrainforge.kernels import span_medians
    rng = np.random.default_rng(6)
    x = rng.normal(size=500)
    x[100:140] = 0.25                               # ties
    firsts = rng.integers(0, 450, 40)
    lasts = firsts + rng.integers(0, 50, 40)
    want = np.array([np.median(x[a:b + 1]) for a, b in zip(firsts, lasts)])
    assert np.array_equal(span_medians(x, firsts, lasts), want)
    assert span_medians(x, np.zeros(0, int), np.zeros(0, int)).shape == (0,)
