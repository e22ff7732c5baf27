"""The settle stage on constructed robots and boxes with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from terrainforge.stages.evidence import BoxFit, Contacts, RobotVolume
from terrainforge.stages.settle import SettleParams, cheapest_moves, settle_box
from terrainforge.stages.validate import penetration_per_frame

DEPTH = SettleParams().max_depth


def volume(capsules) -> RobotVolume:
    """One frame per capsule: (a, b, radius) each."""
    a = np.array([c[0] for c in capsules], float)
    b = np.array([c[1] for c in capsules], float)
    r = np.array([c[2] for c in capsules], float)
    n = len(capsules)
    return RobotVolume(a, b, r, np.arange(n), np.zeros(n, int))


def box(center, half) -> BoxFit:
    return BoxFit(np.array(center, float), np.array(half, float), np.eye(3), np.arange(4), True)


def top_contacts(fit: BoxFit, inset: float = 0.05) -> Contacts:
    """Four contacts on the box's top, `inset` inside its corners."""
    c, h = fit.center, fit.half_size
    xy = [(c[0] + sx * (h[0] - inset), c[1] + sy * (h[1] - inset)) for sx in (-1, 1) for sy in (-1, 1)]
    pos = np.array([(x, y, c[2] + h[2]) for x, y in xy])
    return Contacts(pos, np.tile([0.0, 0.0, -1.0], (4, 1)), np.zeros(4, int), np.arange(4),
                    np.zeros(4, int), np.full(4, 3), ("torso",))


def faces(fit: BoxFit):
    return fit.center - fit.half_size, fit.center + fit.half_size


def test_a_back_sunk_into_the_top_lowers_it_to_the_back():
    fit = box([0.0, 0.0, 0.2], [0.4, 0.3, 0.2])                       # top at 0.4
    back = ([-0.2, 0.0, 0.46], [0.2, 0.0, 0.46], 0.08)                 # lowest point 0.38: 2 cm in
    settled = settle_box(fit, volume([back]), top_contacts(fit))
    lo, hi = faces(settled)
    assert hi[2] == pytest.approx(0.38 + DEPTH, abs=1e-9)
    assert lo[2] == pytest.approx(0.0) and np.allclose(hi[:2], [0.4, 0.3]) and np.allclose(lo[:2], [-0.4, -0.3])


def test_a_shin_grazing_a_side_face_pulls_that_face_in():
    fit = box([0.0, 0.0, 0.2], [0.4, 0.3, 0.2])
    shin = ([0.42, 0.0, 0.05], [0.42, 0.0, 0.3], 0.035)               # 1.5 cm into the +x face
    settled = settle_box(fit, volume([shin]), top_contacts(fit))
    lo, hi = faces(settled)
    assert hi[0] == pytest.approx(0.42 - 0.035 + DEPTH, abs=1e-9)
    assert hi[2] == pytest.approx(0.4) and lo[0] == pytest.approx(-0.4) and np.allclose(hi[1], 0.3)


def test_a_clear_robot_leaves_the_box_unchanged():
    fit = box([0.0, 0.0, 0.2], [0.4, 0.3, 0.2])
    above = ([-0.2, 0.0, 0.5], [0.2, 0.0, 0.5], 0.08)                 # 2 cm above the top
    touching = ([0.0, 0.0, 0.44], [0.1, 0.0, 0.44], 0.0449)           # in by 0.49 cm: allowed
    assert settle_box(fit, volume([above, touching]), top_contacts(fit)) is fit


def test_a_face_pulled_off_the_contacts_drops_the_box():
    fit = box([0.0, 0.0, 0.2], [0.1, 0.1, 0.2])
    leg = ([0.09, 0.0, 0.0], [0.09, 0.0, 0.3], 0.04)                 # a leg through the +x half
    assert settle_box(fit, volume([leg]), top_contacts(fit, inset=0.01)) is None


def test_settled_boxes_are_entered_no_deeper_than_the_limit():
    rng = np.random.default_rng(3)
    fit = box([0.0, 0.0, 0.25], [0.5, 0.4, 0.25])
    caps = []
    for _ in range(40):           # limbs up to 2.5 cm into the top or 5 cm into a side
        r = rng.uniform(0.02, 0.06)
        if rng.random() < 0.5:
            x, y = rng.uniform(-0.4, 0.4, 2)
            z = 0.5 + r - rng.uniform(0.0, 0.025)
            caps.append(([x - 0.1, y, z], [x + 0.1, y, z], r))
        else:
            y, z = rng.uniform(-0.3, 0.3), rng.uniform(0.1, 0.35)
            x = 0.5 + r - rng.uniform(0.0, 0.05)
            caps.append(([x, y, z - 0.1], [x, y, z + 0.1], r))
    vol = volume(caps)
    settled = settle_box(fit, vol, top_contacts(fit, inset=0.15))

    def deepest(f):
        prim = type("P", (), dict(center=f.center, half_size=f.half_size, quat=[1.0, 0, 0, 0]))
        return penetration_per_frame(vol.seg_a[None], vol.seg_b[None], vol.radius, [prim]).max()

    assert deepest(fit) > 0.04 and deepest(settled) <= DEPTH + 1e-6
    assert settled.center[2] + settled.half_size[2] >= 0.5 - SettleParams().max_lower - 1e-9


def test_cheapest_moves_prefers_one_face_that_clears_everything():
    # three points: the top alone clears all by 1 cm; sides would need 1, 1 and 5 cm
    moves = np.array([[0.010, 0.010, 0.5, 0.5, 0.5, 0.5],
                      [0.010, 0.5, 0.010, 0.5, 0.5, 0.5],
                      [0.010, 0.5, 0.5, 0.05, 0.5, 0.5]])
    limits = np.array([0.03, 0.06, 0.06, 0.06, 0.06, 0.06])
    out = cheapest_moves(moves, limits)
    assert np.allclose(out, [0.010, 0, 0, 0, 0, 0]) or np.allclose(out, [0, 0.010, 0.010, 0.05, 0, 0])
    assert ((moves <= out + 1e-12).any(axis=1)).all()


def test_face_moves_are_exact_near_an_edge():
    from terrainforge.stages.settle import FACES, face_moves
    lo, hi = -np.ones(3) * 0.5, np.ones(3) * 0.5
    # a point 3 cm past the +x face and 4 cm past the +y face, level with the box's middle, that
    # must be 10 cm away: over the +x face's plane it needs sqrt(0.1^2 - 0.04^2) = 0.0917 m, so the
    # +x face moves in 0.0617 m (the plane test asked 0.07), and the +y face likewise
    p = np.array([[0.53, 0.54, 0.0]])
    moves = dict(zip(FACES, face_moves(p, np.array([0.1]), lo, hi)[0]))
    assert moves[(0, 1)] == pytest.approx(-0.03 + np.sqrt(0.1 ** 2 - 0.04 ** 2))
    assert moves[(1, 1)] == pytest.approx(-0.04 + np.sqrt(0.1 ** 2 - 0.03 ** 2))
    # over a face (no offset outside the others) it is the plane test
    q = np.array([[0.45, 0.0, 0.0]])
    assert dict(zip(FACES, face_moves(q, np.array([0.1]), lo, hi)[0]))[(0, 1)] == pytest.approx(0.15)
    # after the move the point is exactly `clearance` from the box
    moved = hi.copy()
    moved[0] -= moves[(0, 1)]
    gap = np.linalg.norm(np.maximum(np.maximum(lo - p[0], p[0] - moved), 0.0))
    assert gap == pytest.approx(0.1)
