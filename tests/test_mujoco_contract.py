"""What the project relies on from MuJoCo, checked on whatever version is installed (the suite is
run on 4.0.1 and 4.1.0, see README "Upgrading dependencies"): collision filters edited where the
compiler reads them, and depths (never contact counts) of known overlaps."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from constructed import STAND_HEIGHT

pytest.importorskip("torch")   # wbc's package imports torch


def _masks_consistent(model: mujoco.MjModel) -> bool:
    for b in range(1, model.nbody):
        geoms = np.flatnonzero(model.geom_bodyid == b)
        if model.body_contype[b] != np.bitwise_or.reduce(model.geom_contype[geoms], initial=0):
            return False
        if model.body_conaffinity[b] != np.bitwise_or.reduce(model.geom_conaffinity[geoms], initial=0):
            return False
    return True


def test_wbc_scene_feet_sink_into_a_moved_box_slot_by_its_depth():
    """A box slot moved under the standing robot (as every terrain episode does, on the compiled
    model) is collided with at the depth the soles are sunk into it, and the floor below is too."""
    from wbc.robot_sim import build_scene, set_boxes
    layout = build_scene(num_box_slots=2)
    model = layout.model
    assert _masks_consistent(model)
    sunk = 0.015
    top = 0.2
    set_boxes(model, layout, np.array([[0.0, 0.0, top / 2]]), np.array([[0.4, 0.4, top / 2]]),
              np.array([[1.0, 0.0, 0.0, 0.0]]))
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[layout.joint_qpos] = 0.0
    data.qpos[2] = STAND_HEIGHT + top - sunk
    mujoco.mj_forward(model, data)
    contacts = data.contact[:data.ncon]
    on_box = np.isin(contacts.geom, layout.box_geoms[:1]).any(axis=1)
    assert on_box.any()
    assert -contacts.dist[on_box].min() == pytest.approx(sunk, abs=0.003)
    # the same pose over the bare floor touches the floor instead
    set_boxes(model, layout, np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)))
    data.qpos[2] = STAND_HEIGHT - sunk
    mujoco.mj_forward(model, data)
    contacts = data.contact[:data.ncon]
    on_floor = (contacts.geom == layout.floor_geom).any(axis=1)
    assert on_floor.any() and -contacts.dist[on_floor].min() == pytest.approx(sunk, abs=0.003)
