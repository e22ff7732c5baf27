"""The `adjacent_heights` family: flush platforms of rising height."""

from __future__ import annotations

from dataclasses import dataclass

from terrainforge.synth.families.core import Family, Scene, _register
from terrainforge.synth.families.helpers import _tread_walk, _u
from terrainforge.synth.plan import FOOT_HALF_LENGTH
from terrainforge.synth.terrain import Box


@dataclass(frozen=True)
class AdjacentParams:
    """Two or three platforms (`box`) side by side along the walking direction, flush with each
    other, at different heights: the robot steps up onto the first and across onto the others
    (step-to, two stances on a deep platform), standing on the last. Each next surface is
    `deltas[i]` higher (0.05-0.15 m), never lower: a flat-footed G1 stepping down even 4-6 cm
    catches the toe of its trailing foot on the edge it leaves (stairs_down handles descents)."""

    first: float = 0.15
    deltas: tuple = (0.1,)
    depths: tuple = (0.45, 0.6)
    widths: tuple = (0.8, 0.8)
    lateral: tuple = (0.0, 0.0)
    distance: float = 0.5

    @classmethod
    def sample(cls, rng) -> "AdjacentParams":
        n = int(rng.integers(2, 4))
        deltas = [_u(rng, 0.05, 0.15)]
        if n == 3:
            deltas.append(_u(rng, 0.05, 0.12))
        return cls(first=_u(rng, 0.08, 0.18), deltas=tuple(deltas),
                   depths=tuple(_u(rng, 0.4, 0.6) for _ in range(n)),
                   widths=tuple(_u(rng, 0.6, 1.1) for _ in range(n)),
                   lateral=tuple(_u(rng, -0.08, 0.08) for _ in range(n)), distance=_u(rng, 0.45, 0.65))

    def boxes(self) -> list[Box]:
        out, x, z = [], self.distance, self.first
        for i, (d, w, y) in enumerate(zip(self.depths, self.widths, self.lateral)):
            if i > 0:
                z += self.deltas[i - 1]
            out.append(Box.from_extent([x, y - w / 2, 0.0], [x + d, y + w / 2, z], category="box"))
            x += d
        return out


def _adjacent_scene(p: AdjacentParams, rng) -> Scene:
    boxes = p.boxes()
    tops = [(b.corners()[:, 0].min(), b.corners()[:, 0].max(), b.top_face_height()) for b in boxes]
    stances = []
    for i, (a, b, z) in enumerate(tops):
        up_next = i + 1 < len(tops) and tops[i + 1][2] > z
        near = a + FOOT_HALF_LENGTH + 0.07
        far = b - FOOT_HALF_LENGTH - (0.16 if up_next else 0.1)
        if i == len(tops) - 1:
            far = min(far, near + 0.15)
        stances.append([near, far] if far - near > 0.12 else [(near + far) / 2])
    qpos, contacts = _tread_walk(tops, rng, boxes=boxes, sw=0.55, sh=0.3, lead_gap=0.06, trail_gap=0.16,
                                 stances=stances)
    return Scene(qpos, boxes, ["platform"] * len(boxes), list(range(len(boxes))), contacts, "box")


_register(Family("adjacent_heights", "box", AdjacentParams, _adjacent_scene, AdjacentParams.__doc__))
