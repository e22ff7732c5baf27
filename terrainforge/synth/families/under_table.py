"""The `under_table` family: a foot stepped under a table slab, palms on its top."""

from __future__ import annotations

from dataclasses import dataclass

from terrainforge.synth import check
from terrainforge.synth.families.core import MAX_PENETRATION, Family, Scene, _register
from terrainforge.synth.families.helpers import (
    _arms_down_posture,
    _posture_with,
    _press_script,
    _table,
    _u,
)
from terrainforge.synth.motions import SynthError
from terrainforge.synth.plan import FOOT_HALF_LENGTH
from terrainforge.synth.terrain import Terrain


@dataclass(frozen=True)
class UnderTableParams:
    """A table ahead (slab `thickness` thick on four legs, top 0.8-1.0 m): the robot walks up in
    a staggered stance, its left foot forward *under* the slab (toes `overhang` past the slab's
    front edge, the swing passing beneath it) and its right foot behind, upper body behind the
    edge; both palms press down on the top, hold, let go, stand. The free space under the slab
    holds the robot's left foot and shin: a height field that fills the slab down to the floor
    makes the robot penetrate it."""

    height: float = 0.9
    thickness: float = 0.05
    depth: float = 0.8
    width: float = 1.0
    edge: float = 0.75          # start to the slab's front edge
    overhang: float = 0.15      # left toe past the front edge (under the slab)
    hand_in: float = 0.15
    spread: float = 0.2
    hold: float = 1.5

    @classmethod
    def sample(cls, rng) -> "UnderTableParams":
        return cls(height=_u(rng, 0.8, 1.0), thickness=_u(rng, 0.04, 0.07), depth=_u(rng, 0.6, 0.9),
                   width=_u(rng, 0.8, 1.2), edge=_u(rng, 0.65, 0.85), overhang=_u(rng, 0.1, 0.2),
                   hand_in=_u(rng, 0.1, 0.18), spread=_u(rng, 0.17, 0.23), hold=_u(rng, 1.0, 2.0))


# (pelvis behind the feet's midpoint, pelvis pitch, palms further in, palms' half spread change):
# tried in turn until the forearms clear the slab's front edge. Upright and a little back keeps
# the shoulders high, so the forearms reach the palms from above the edge (leaning forward, the
# previous default, put elbows / wrists 6-29 mm into the edge on two thirds of the seeds).
UNDER_TABLE_POSES = ((0.05, 0.0, 0.0, 0.0), (0.08, -0.04, -0.02, 0.03), (0.03, 0.04, 0.03, 0.03),
                     (0.1, -0.06, 0.0, -0.02))


def _under_table_scene(p: UnderTableParams, rng) -> Scene:
    e = p.edge
    boxes = _table(e, e + p.depth, -p.width / 2, p.width / 2, p.height, p.thickness)
    terrain = Terrain(tuple(boxes))
    x_left = e + p.overhang - FOOT_HALF_LENGTH - 0.035
    x_right = x_left - 0.3
    posture = _posture_with(_arms_down_posture(), left_shoulder_roll_joint=0.35, right_shoulder_roll_joint=-0.35)
    state = rng.bit_generator.state
    best = None
    for dx, pitch, hin, dspread in UNDER_TABLE_POSES:
        rng.bit_generator.state = state      # same timing jitter for every candidate
        presses = [(k, [e + p.hand_in + hin, y, p.height], [e - 0.15, y, p.height + 0.2])
                   for k, y in ((0, p.spread + dspread), (1, -p.spread - dspread))]
        try:
            qpos, contacts = _press_script(terrain, x_right, [("left", [x_left, 0.11, 0.0])],
                                           (dx, pitch, 0.0), presses, p.hold, rng, Terrain(()), posture)
        except SynthError:
            continue
        pen = check.max_penetration(qpos, terrain)
        if best is None or pen < best[0]:
            best = (pen, qpos, contacts, (dx, pitch, hin, dspread))
        if pen <= MAX_PENETRATION - 0.001:
            break
    if best is None:
        raise SynthError("IK failed for every under-table pose")
    _, qpos, contacts, pose = best
    return Scene(qpos, boxes, ["table_top"] + ["table_leg"] * 4, [0], contacts, "other",
                 {"under": {"box": 0, "links": ["left_foot", "left_shin"]},
                  "pose": dict(zip(("pelvis_back", "pitch", "hand_in_extra", "spread_extra"), pose))})


_register(Family("under_table", "other", UnderTableParams, _under_table_scene, UnderTableParams.__doc__))
