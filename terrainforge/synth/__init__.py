"""Scripted G1 motions on known terrain (ground truth for the annotation pipeline).

`terrain`  Box / Terrain ground-truth primitives and their JSON file format.
`ik`       damped-least-squares whole-body IK on the G1 (mujoco Jacobians).
`plan`     a timeline of foot / pelvis targets (steps, weight shifts, holds).
`motions`  the scripted families (`step_up_box`, `climb_stairs`, `sit_on_seat`).
`check`    robot-terrain penetration, sole-on-support and joint-limit checks.
`families` randomized, seeded benchmark families, one module each: `FAMILIES[name].generate(seed)`.
`artefacts` real-motion artefacts on a clean clip (sole offsets, skate, glides, jitter, fps, cuts).
`stats`    foot-contact statistics, the same on real and synthetic clips.
"""

from terrainforge.synth.terrain import Box, Terrain

__all__ = ["Box", "Terrain"]
