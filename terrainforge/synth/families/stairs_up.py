"""The `stairs_up` family: a staircase climbed step-to onto its top landing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.synth.families.core import Family, Scene, _register
from terrainforge.synth.families.helpers import _tread_walk, _u
from terrainforge.synth.plan import FOOT_HALF_LENGTH
from terrainforge.synth.terrain import Box


@dataclass(frozen=True)
class StairsParams:
    """A straight flight of `steps` risers (2-6; the last box is the top landing, `landing_depth`
    deep), each tread its own `stairs` box down to the floor; climbed step-to (both feet on every
    tread). Rise 0.10-0.20, run 0.25-0.35; at rise > 0.18 the run is at least 0.28 (on shorter
    treads the trailing shin meets the next riser's edge)."""

    steps: int = 3
    rise: float = 0.15
    run: float = 0.30
    width: float = 0.8
    landing_depth: float = 0.6
    distance: float = 0.45

    @classmethod
    def sample(cls, rng) -> "StairsParams":
        rise = _u(rng, 0.10, 0.20)
        run = _u(rng, 0.28 if rise > 0.18 else 0.25, 0.35)
        return cls(steps=int(rng.integers(2, 7)), rise=rise, run=run, width=_u(rng, 0.6, 1.2),
                   landing_depth=_u(rng, 0.45, 0.7), distance=_u(rng, 0.4, 0.6))

    def boxes(self) -> list[Box]:
        out = []
        for i in range(self.steps):
            x0 = self.distance + i * self.run
            x1 = x0 + (self.landing_depth if i == self.steps - 1 else self.run)
            out.append(Box.from_extent([x0, -self.width / 2, 0.0], [x1, self.width / 2, (i + 1) * self.rise],
                                       category="stairs"))
        return out


def _stairs_up_scene(p: StairsParams, rng) -> Scene:
    boxes = p.boxes()
    tops = [(b.corners()[:, 0].min(), b.corners()[:, 0].max(), b.top_face_height()) for b in boxes]
    sw = 0.55 if p.steps <= 4 else 0.5
    back = float(np.clip(0.02 + (p.rise - 0.14) * 1.2, 0.02, p.run / 2 - FOOT_HALF_LENGTH + 0.02))
    qpos, contacts = _tread_walk(tops, rng, boxes=boxes, sw=sw, sh=0.32 if p.steps <= 4 else 0.28, foot_back=back)
    return Scene(qpos, boxes, ["tread"] * (p.steps - 1) + ["landing"], list(range(p.steps)), contacts, "stairs")


_register(Family("stairs_up", "stairs", StairsParams, _stairs_up_scene, StairsParams.__doc__))
