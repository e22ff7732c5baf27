"""The `table_push` family: a hand pushing down on a table beside the path."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.synth.families.core import Family, Scene, _register
from terrainforge.synth.families.helpers import _press_script, _table, _u
from terrainforge.synth.terrain import Terrain


@dataclass(frozen=True)
class TablePushParams:
    """A table (slab on four legs; the legs are never touched) beside the robot's path: it walks
    two steps until it stands beside the table, pushes down on the top with its near (left) hand,
    holds, lets go and stands. Top 0.7-0.9 m."""

    height: float = 0.8
    thickness: float = 0.04
    depth: float = 0.8          # along the walking direction
    width: float = 0.6
    edge: float = 0.32          # robot centre line to the table's near edge
    stop: float = 0.45          # where the robot stops (sole points' x)
    hand_in: float = 0.12       # palm inside the near edge
    hold: float = 1.5

    @classmethod
    def sample(cls, rng) -> "TablePushParams":
        return cls(height=_u(rng, 0.7, 0.9), thickness=_u(rng, 0.03, 0.05), depth=_u(rng, 0.6, 1.0),
                   width=_u(rng, 0.5, 0.8), edge=_u(rng, 0.3, 0.36), stop=_u(rng, 0.35, 0.55),
                   hand_in=_u(rng, 0.08, 0.15), hold=_u(rng, 1.0, 2.0))


def _table_push_scene(p: TablePushParams, rng) -> Scene:
    boxes = _table(p.stop - p.depth / 2, p.stop + p.depth / 2, p.edge, p.edge + p.width, p.height, p.thickness)
    terrain = Terrain(tuple(boxes))
    x = p.stop
    point = [x + 0.05, p.edge + p.hand_in, p.height]
    pre = [x + 0.05, p.edge - 0.07, p.height + 0.1]
    drop = float(np.clip((0.85 - p.height) * 0.4, 0.0, 0.06))
    qpos, contacts = _press_script(terrain, x, [],
                                   (0.02, 0.1, drop), [(0, point, pre)], p.hold, rng, Terrain(()))
    return Scene(qpos, boxes, ["table_top"] + ["table_leg"] * 4, [0], contacts, "other")


_register(Family("table_push", "other", TablePushParams, _table_push_scene, TablePushParams.__doc__))
