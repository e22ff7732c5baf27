"""Randomized, seeded scene-and-motion families for the annotation benchmark.

`FAMILIES: dict[str, Family]`; `FAMILIES[name].generate(seed) -> (Motion, Terrain)` is
deterministic for a seed (same seed, same clip, in any process and order) and raises
`SynthError` when that seed's instance cannot be made clean (a caller then tries another seed,
e.g. seed + 1000 * k). Every returned clip has passed `check_clip`:

- no robot-terrain penetration deeper than `MAX_PENETRATION` (5 mm) at any frame (floor included),
- no sole point more than `MAX_SOLE_BELOW_FLOOR` (2 mm) below the floor,
- joint limits respected, 5-15 s long,
- every ground-truth contact span (feet, and hands / knees / hips / back where the family
  scripts them) rests >= 0.3 s and its contact point moves < 2 mm while it lasts,
- every box that the family declares a support is actually touched (within 5 mm).

A clip is scripted in a local frame (robot starts at the origin heading +x, floor z = 0), then
rotated by a random yaw about z and shifted by a random xy offset and a floor height in
[0, 1.5 cm] (real clips have their floor at 0-1.5 cm), so no method can assume either.

Ground truth (`Terrain.meta`, besides the family's parameters): `family`, `seed`, `category`
(the clip's category), `contacts` (spans per link with the support's box index or "floor"),
`roles` (per box: what it is, e.g. "tread", "seat", "backrest", "table_top", "table_leg"),
`touched` (per box: whether the robot comes within 5 mm of it at some frame) and `untouched`
(indices of boxes never touched, e.g. table legs: scene context that metrics should ignore),
`min_clearance` (per box, metres over the clip), `check` (the figures of `check_clip`).

One module per family (`box`, `stairs_up`, ...); `core` holds the checks, `Family` and the
registry, `helpers` the scripting pieces several families share.
"""

from terrainforge.synth.families.core import (FAMILIES, MAX_PENETRATION, MAX_SOLE_BELOW_FLOOR, Family, Scene,
                                               _contact_points, check_clip)
from terrainforge.synth.motions import SynthError

# importing a family module registers it; this order is the registry's order
from terrainforge.synth.families import box, stairs_up, adjacent_heights  # noqa: E402, I001
from terrainforge.synth.families import table_push, under_table, seat  # noqa: E402
from terrainforge.synth.families import stairs_down, kneel_platform, lie_platform  # noqa: E402

__all__ = ["FAMILIES", "MAX_PENETRATION", "MAX_SOLE_BELOW_FLOOR", "Family", "Scene", "SynthError", "_contact_points",
           "check_clip", "box", "stairs_up", "adjacent_heights", "table_push", "under_table", "seat", "stairs_down",
           "kneel_platform", "lie_platform"]
