"""Benchmark scene families (`terrainforge.synth.families`): one seed each (fast), determinism,
the cleanliness rules; 20-seed sweeps are slow."""

import numpy as np
import pytest

pytest.importorskip("mujoco")

from terrainforge.synth.families import (FAMILIES, MAX_PENETRATION, Family, SynthError,  # noqa: E402
                                         check_clip)
from terrainforge.synth.terrain import CATEGORIES  # noqa: E402

# a seed known to be clean for each family (the bench itself retries seed + 1000 k)
FAST_SEEDS = {"box": 4, "stairs_up": 1, "adjacent_heights": 1, "table_push": 1, "under_table": 5, "seat": 1,
              "stairs_down": 1, "kneel_platform": 0,
              "lie_platform": 1}
BACKREST_SEED = 3   # a `seat` seed with a backrest


def test_registry():
    assert set(FAST_SEEDS) <= set(FAMILIES)
    for name, fam in FAMILIES.items():
        assert isinstance(fam, Family) and fam.name == name
        assert fam.category in CATEGORIES


def _rules(motion, terrain):
    from terrainforge.synth.check import joint_limit_violation, max_penetration, sole_points
    q = motion.qpos
    assert q.shape[1] == 36 and motion.fps == 50.0
    assert 5.0 <= motion.duration <= 15.0
    assert max_penetration(q, terrain) <= MAX_PENETRATION
    assert sole_points(q)[..., 2].min() >= terrain.floor_z - 0.002
    assert joint_limit_violation(q) <= 1e-6
    meta = terrain.meta
    assert len(meta["roles"]) == len(terrain.boxes) == len(meta["touched"])
    for c in meta["contacts"]:
        if c["support"] != "floor":
            assert meta["touched"][c["support"]], c
        if 0 < c["first_frame"] and c["last_frame"] < len(q) - 1:
            assert c["last_frame"] - c["first_frame"] + 1 >= 15, c       # rests >= 0.3 s
    assert meta["check"]["max_contact_drift"] <= 0.002
    assert set(meta["untouched"]) == {i for i, t in enumerate(meta["touched"]) if not t}


@pytest.mark.parametrize("name", sorted(FAST_SEEDS))
def test_family_instance_is_clean_and_deterministic(name):
    fam = FAMILIES[name]
    m1, t1 = fam.generate(FAST_SEEDS[name])
    _rules(m1, t1)
    m2, t2 = fam.generate(FAST_SEEDS[name])
    assert np.array_equal(m1.qpos, m2.qpos) and t1 == t2
    assert t1.meta["family"] == name and t1.meta["seed"] == FAST_SEEDS[name]
    # feet planted on the supports they claim
    from terrainforge.synth.check import sole_points
    soles = sole_points(m1.qpos)
    for c in t1.meta["contacts"]:
        if c["link"].endswith("_foot") and not c.get("pivot"):
            k = 0 if c["link"].startswith("left") else 1
            s = soles[k, c["first_frame"]:c["last_frame"] + 1]
            top = t1.floor_z if c["support"] == "floor" else t1.boxes[c["support"]].top_face_height()
            assert np.abs(s[:, 2] - top).max() < 5e-3, c


def test_seeds_differ_and_placement_is_random():
    fam = FAMILIES["stairs_up"]
    assert fam.params(0) != fam.params(1)
    _, t = fam.generate(FAST_SEEDS["stairs_up"])
    assert 0.0 <= t.floor_z <= 0.015
    assert "yaw" in t.meta["placement"]


def test_under_table_slab_is_free_beneath():
    _, t = FAMILIES["under_table"].generate(FAST_SEEDS["under_table"])
    slab = t.boxes[0]
    assert t.meta["roles"][0] == "table_top" and slab.corners()[:, 2].min() > t.floor_z + 0.5
    assert t.meta["touched"][0] and t.meta["untouched"] == [1, 2, 3, 4]     # legs are context


def test_seat_backrest_torso_rests_on_it():
    m, t = FAMILIES["seat"].generate(BACKREST_SEED)
    _rules(m, t)
    assert t.meta["backrest"] and t.meta["roles"] == ["seat", "backrest"]
    assert all(b.category == "chair" for b in t.boxes)
    torso = [c for c in t.meta["contacts"] if c["link"] == "torso"]
    assert len(torso) == 1 and torso[0]["support"] == 1
    assert -0.005 <= t.meta["min_clearance"][1] <= 0.0            # the back rests on it, 2 mm in


def test_stairs_down_trailing_heel_pivots_on_the_toe():
    from terrainforge.synth.families import _contact_points
    m, t = FAMILIES["stairs_down"].generate(FAST_SEEDS["stairs_down"])
    roles = t.meta["roles"]
    assert roles[0] == "landing" and set(roles[1:]) <= {"tread"}
    tops = [b.top_face_height() for b in t.boxes]
    assert all(a > b for a, b in zip(tops, tops[1:]))                # going down
    pivots = [c for c in t.meta["contacts"] if c.get("pivot")]
    assert len(pivots) == len(t.boxes)                               # one per riser
    for c, pts in zip(pivots, _contact_points(m.qpos, pivots)):
        assert np.ptp(pts, axis=0).max() < 0.002                       # the toe stays put
    last = max(t.meta["contacts"], key=lambda c: c["last_frame"])
    assert last["support"] == "floor"


def test_kneel_platform_shins_rest_on_it_toes_pivot():
    from terrainforge.synth.families import _contact_points
    m, t = FAMILIES["kneel_platform"].generate(FAST_SEEDS["kneel_platform"])
    assert t.meta["roles"] == ["platform"] and 0.1 <= t.boxes[0].top_face_height() - t.floor_z <= 0.2
    assert -0.005 <= t.meta["min_clearance"][0] <= 0.0                # shins rest on it, 2 mm in
    shins = [c for c in t.meta["contacts"] if c["link"].endswith("_shin")]
    pivots = [c for c in t.meta["contacts"] if c.get("pivot")]
    assert len(shins) == 2 and len(pivots) == 2
    assert all(c["support"] == 0 for c in shins) and all(c["support"] == "floor" for c in pivots)
    for c, pts in zip(shins + pivots, _contact_points(m.qpos, shins + pivots)):
        assert np.ptp(pts, axis=0).max() < 0.002
        assert c["last_frame"] - c["first_frame"] + 1 >= 50                # kneels >= 1 s


def test_lie_platform_pelvis_and_back_rest_on_it():
    m, t = FAMILIES["lie_platform"].generate(FAST_SEEDS["lie_platform"])
    assert t.meta["roles"] == ["bench"] and t.boxes[0].category == "chair"
    assert -0.005 <= t.meta["min_clearance"][0] <= 0.0
    assert t.meta["recline_pitch"] < -0.8                            # lying back, not just reclined
    lying = {c["link"]: c for c in t.meta["contacts"] if c["link"] in ("pelvis", "torso")}
    assert set(lying) == {"pelvis", "torso"}
    assert all(c["last_frame"] - c["first_frame"] + 1 >= 50 for c in lying.values())   # lies >= 1 s
    feet = [c for c in t.meta["contacts"] if c["link"].endswith("_foot")]
    assert all(c["support"] == "floor" for c in feet)


def test_check_clip_rejects_penetration():
    from terrainforge.synth.terrain import Box, Terrain
    m, t = FAMILIES["box"].generate(FAST_SEEDS["box"])
    # a box through the robot's legs
    c = m.qpos[0, :3]
    bad = Terrain(t.boxes + (Box((c[0], c[1], 0.2), (0.1, 0.1, 0.2)),), t.floor_z, dict(t.meta))
    with pytest.raises(SynthError, match="penetration"):
        check_clip(m.qpos, bad)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(FAMILIES))
def test_family_sweep(name):
    ok = 0
    for seed in range(20):
        try:
            m, t = FAMILIES[name].generate(seed)
        except SynthError:
            continue
        _rules(m, t)
        ok += 1
    assert ok >= 6, f"{name}: only {ok}/20 clean"
