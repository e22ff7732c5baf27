"""The `stairs_up` family: a staircase climbed onto its top landing, step-to, step-over or skipping treads."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.synth.families.core import Family, Scene, _register
from terrainforge.synth.families.helpers import _solve, _tread_walk, _u
from terrainforge.synth.motions import STANCE_HALF_WIDTH, _jit
from terrainforge.synth.plan import FOOT_HALF_LENGTH, Timeline
from terrainforge.synth.terrain import Box, Terrain

GAITS = ("step_to", "step_over", "skip")
TWO_RISE_MAX = 0.15   # a step-over or skipping swing climbs two rises; the G1 steps up at most ~0.30 m
SKIP_MAX_RUN = 0.28   # skipping strides two runs: up a step the G1 reaches ~0.56 m (longer runs: planted foot missed by 1-13 cm)
SHIFT_SHARE = 0.35    # of a step's time spent moving the weight, the rest swinging


@dataclass(frozen=True)
class StairsParams:
    """A straight flight of `steps` risers (2-6; the last box is the top landing, `landing_depth`
    deep), each tread its own `stairs` box down to the floor. Rise 0.06-0.20 (the real stair
    clips: 6-20 cm), run 0.25-0.35; at rise > 0.18 the run is at least 0.28 (on shorter treads
    the trailing shin meets the next riser's edge).

    `gait`: `step_to` (both feet on every tread), `step_over` (feet alternate, one tread per
    step) or `skip` (step-to on every other tread; the skipped treads are never touched). Real
    climbers alternate at 1-2 treads a second and skip treads; two-rise swings need rise <=
    `TWO_RISE_MAX`, so taller rises are climbed step-to, and skipping needs run <= `SKIP_MAX_RUN`. `tempo`: seconds per step (weight shift
    plus swing): 0.5-1.0 step-over (1-2 treads/s), 0.5-0.8 step-to (0.6-1 tread/s), 0.7-1.0
    skipping (1-1.4 treads/s). `tempo = 0` keeps the original step-to timing."""

    steps: int = 3
    rise: float = 0.15
    run: float = 0.30
    width: float = 0.8
    landing_depth: float = 0.6
    distance: float = 0.45
    gait: str = "step_to"
    tempo: float = 0.0

    @classmethod
    def sample(cls, rng) -> "StairsParams":
        rise = _u(rng, 0.06, 0.20)
        steps = int(rng.integers(2, 7))
        gait = str(rng.choice(GAITS, p=[0.2, 0.55, 0.25])) if rise <= TWO_RISE_MAX else "step_to"
        if gait == "skip" and steps < 3:
            gait = "step_over"
        run = _u(rng, 0.25, SKIP_MAX_RUN) if gait == "skip" else _u(rng, 0.28 if rise > 0.18 else 0.25, 0.35)
        base = dict(steps=steps, rise=rise, run=run, width=_u(rng, 0.6, 1.2),
                    landing_depth=_u(rng, 0.45, 0.7), distance=_u(rng, 0.4, 0.6))
        tempo = {"step_to": (0.45, 0.7), "step_over": (0.45, 0.8), "skip": (0.6, 0.9)}[gait]
        return cls(**base, gait=gait, tempo=_u(rng, *tempo))

    def boxes(self) -> list[Box]:
        out = []
        for i in range(self.steps):
            x0 = self.distance + i * self.run
            x1 = x0 + (self.landing_depth if i == self.steps - 1 else self.run)
            out.append(Box.from_extent([x0, -self.width / 2, 0.0], [x1, self.width / 2, (i + 1) * self.rise],
                                       category="stairs"))
        return out


def _stair_steps(tops, boxes, rng, gait: str, tempo: float, foot_back: float):
    """(qpos, contacts, treads stood on): walk up to the first riser, then climb with `gait`,
    each step `tempo` seconds, and join both feet on the landing."""
    terrain = Terrain(tuple(boxes))
    w = _jit(rng, STANCE_HALF_WIDTH, 0.05)
    tl = Timeline(terrain, [0.0, w, 0.0], [0.0, -w, 0.0], toe_off=0.2)
    sh, sw = SHIFT_SHARE * tempo, (1 - SHIFT_SHARE) * tempo
    tl.hold(_jit(rng, 0.5))
    x0 = tops[0][0]
    tl.step("left", [x0 - FOOT_HALF_LENGTH - 0.12, w, 0.0], shift_duration=0.3, swing_duration=0.5)
    tl.step("right", [x0 - FOOT_HALF_LENGTH - 0.22, -w, 0.0], shift_duration=0.3, swing_duration=0.5)
    last = len(tops) - 1

    def x_on(i):
        a, b, _ = tops[i]
        if i < last:
            return (a + b) / 2 - foot_back
        # skipping arrives on the landing from two treads down: land near its front (a tread's
        # middle) or the stride is beyond reach
        front = tops[0][1] - tops[0][0]
        return a + (front / 2 - foot_back if gait == "skip" else min(0.3, (b - a) / 2 - foot_back))

    if gait == "step_over":
        # both feet onto the first tread (a stride from the floor to the second is beyond the
        # G1's reach), then alternating, one tread per step, and the feet joined on the landing
        plan_steps = [("left", 0), ("right", 0)] + [("left" if i % 2 else "right", i) for i in range(1, last + 1)]
        plan_steps.append(("right" if last % 2 else "left", last))
    else:
        treads = sorted({0, *range(2, last, 2), last}) if gait == "skip" else list(range(last + 1))
        plan_steps = [(side, i) for i in treads for side in ("left", "right")]
    joined = {}
    for side, i in plan_steps:
        y = w if side == "left" else -w
        trailing = joined.get(i) is not None       # the second foot onto this tread
        joined[i] = side
        tl.step(side, [x_on(i), y, tops[i][2]], shift_duration=sh, swing_duration=sw,
                **({"fwd": -0.2, "carry": 0.7} if trailing else {}))
    tl.shift("both", sh).hold(_jit(rng, 1.0))
    plan = tl.build()
    return _solve(plan.targets(), plan.stance), plan.contacts, sorted(joined)


def _stairs_up_scene(p: StairsParams, rng) -> Scene:
    boxes = p.boxes()
    tops = [(b.corners()[:, 0].min(), b.corners()[:, 0].max(), b.top_face_height()) for b in boxes]
    back = float(np.clip(0.02 + (p.rise - 0.14) * 1.2, 0.02, p.run / 2 - FOOT_HALF_LENGTH + 0.02))
    roles = ["tread"] * (p.steps - 1) + ["landing"]
    if p.tempo <= 0:
        sw = 0.55 if p.steps <= 4 else 0.5
        qpos, contacts = _tread_walk(tops, rng, boxes=boxes, sw=sw, sh=0.32 if p.steps <= 4 else 0.28,
                                     foot_back=back)
        return Scene(qpos, boxes, roles, list(range(p.steps)), contacts, "stairs")
    qpos, contacts, stood = _stair_steps(tops, boxes, rng, p.gait, p.tempo, back)
    return Scene(qpos, boxes, roles, stood, contacts, "stairs", {"gait": p.gait})


_register(Family("stairs_up", "stairs", StairsParams, _stairs_up_scene, StairsParams.__doc__))
