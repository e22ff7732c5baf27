"""The `stairs_down` family: from a top landing down a staircase to the floor."""

from __future__ import annotations

from dataclasses import dataclass

from terrainforge.synth.families.core import Family, Scene, _register
from terrainforge.synth.families.helpers import _heel_rise, _solve, _u
from terrainforge.synth.motions import STANCE_HALF_WIDTH, _jit
from terrainforge.synth.plan import FOOT_HALF_LENGTH, Timeline
from terrainforge.synth.terrain import Box, Terrain


@dataclass(frozen=True)
class StairsDownParams:
    """The robot starts on a top landing (`stairs` box) and walks down `steps` risers (2-6; the
    last one onto the floor), step-to (left leads onto each tread, right joins), standing finally
    on the floor. Rise 0.10-0.18, run 0.27-0.35. The G1's ankle dorsiflexion (0.87 rad) does not
    let the trailing foot stay flat while the leading leg reaches down a riser, so while the
    leading foot descends the trailing heel rises (the foot pivots about its toe, which stays
    still) and the trailing foot's swing starts from that heel-up pose."""

    steps: int = 3
    rise: float = 0.14
    run: float = 0.30
    width: float = 0.8
    landing_depth: float = 0.7
    heel: float = 0.5           # trailing foot's heel-rise pitch (rad)

    @classmethod
    def sample(cls, rng) -> "StairsDownParams":
        return cls(steps=int(rng.integers(2, 7)), rise=_u(rng, 0.10, 0.18), run=_u(rng, 0.27, 0.35),
                   width=_u(rng, 0.6, 1.2), landing_depth=_u(rng, 0.5, 0.8), heel=_u(rng, 0.55, 0.7))

    def boxes(self) -> list[Box]:
        """Landing (x up to 0.2) first, then the treads going down along +x."""
        out = [Box.from_extent([0.2 - self.landing_depth, -self.width / 2, 0.0],
                               [0.2, self.width / 2, self.steps * self.rise], category="stairs")]
        for i in range(1, self.steps):
            x0 = 0.2 + (i - 1) * self.run
            out.append(Box.from_extent([x0, -self.width / 2, 0.0], [x0 + self.run, self.width / 2,
                                        (self.steps - i) * self.rise], category="stairs"))
        return out


def _stairs_down_scene(p: StairsDownParams, rng) -> Scene:
    boxes = p.boxes()
    terrain = Terrain(tuple(boxes))
    H = p.steps * p.rise
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    x_start = 0.2 - FOOT_HALF_LENGTH - 0.03           # toes 3 cm behind the landing's edge
    tl = Timeline(terrain, [x_start, w, H], [x_start, -w, H], toe_off=0.2)
    fast = p.steps >= 5                # six risers in 15 s
    sw, sh = _jit(rng, 0.52 if fast else 0.6), _jit(rng, 0.28 if fast else 0.32)
    tl.hold(_jit(rng, 0.6))
    lead_swings = []
    for i in range(1, p.steps + 1):
        z = (p.steps - i) * p.rise
        if i < p.steps:
            x = 0.2 + (i - 1) * p.run + p.run / 2 - 0.01
        else:
            x = 0.2 + (p.steps - 1) * p.run + FOOT_HALF_LENGTH + 0.04   # heel 4 cm past the riser
        tl.shift("right", sh, fwd=0.3)
        t0 = tl.t
        tl.swing("left", [x, w, z], duration=sw, carry=0.5)
        lead_swings.append((t0, tl.t))
        tl.hold(_jit(rng, 0.2 if fast else 0.3))
        tl.step("right", [x, -w, z], shift_duration=sh, swing_duration=sw, fwd=0.8)
    tl.shift("both", sh).hold(_jit(rng, 1.0))
    plan = tl.build()
    extra = []
    for t0, t1 in lead_swings:
        extra.append(_heel_rise(plan, 1, t0 + 0.3 * (t1 - t0), t1, p.heel))
    plan.contacts.extend(extra)
    qpos = _solve(plan.targets(), plan.stance)
    return Scene(qpos, boxes, ["landing"] + ["tread"] * (p.steps - 1), list(range(p.steps)), plan.contacts, "stairs")


_register(Family("stairs_down", "stairs", StairsDownParams, _stairs_down_scene, StairsDownParams.__doc__))
