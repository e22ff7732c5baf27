"""Checks every clip must pass (`check_clip`), the `Scene` a family script returns, the
`Family` type and the `FAMILIES` registry the family modules add themselves to."""

from __future__ import annotations

import time
import zlib
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from terrainforge.motion import Motion
from terrainforge.synth import check
from terrainforge.synth.motions import SynthError, transform_clip
from terrainforge.synth.plan import FPS
from terrainforge.synth.terrain import Terrain

MAX_PENETRATION = 0.005
MAX_SOLE_BELOW_FLOOR = 0.002
MIN_DURATION, MAX_DURATION = 5.0, 15.0
MIN_REST = 0.3            # seconds a contact must last
MAX_CONTACT_DRIFT = 0.002  # metres a contact point may move while in contact
TOUCH_DIST = 0.005        # a box counts as touched when the robot comes this close


# ============================================================================ checks
PALM_DESCENT = 0.35   # s for the last centimetres onto a top: a hand is put down (it decelerates
                      # sharply on arrival, as the annotation's contact test expects), not lowered
_SITE_OF = {"left_hand": "left_palm", "right_hand": "right_palm"}


def _contact_points(qpos: np.ndarray, contacts: list[dict]) -> list[np.ndarray]:
    """World trajectory (n, 3) of each contact's reference point over its span.

    Feet: the sole point (or, for a `pivot` contact of a foot standing on its toes, the toe point
    `offset` in the ankle-roll frame); hands: the palm site; others: `body` + `offset` when given."""
    import mujoco

    from terrainforge.synth.check import _fk_model
    from terrainforge.synth.ik import SOLE_OFFSET
    model = _fk_model()
    data = mujoco.MjData(model)
    out = []
    for c in contacts:
        a, b = int(c["first_frame"]), int(c["last_frame"])
        link = c["link"]
        if "body" in c:
            kind, ref, off = "body", model.body(c["body"]).id, np.asarray(c.get("offset", (0, 0, 0)), float)
        elif link.endswith("_foot"):
            kind, ref = "body", model.body(link.replace("_foot", "_ankle_roll_link")).id
            off = np.asarray(c.get("offset", SOLE_OFFSET), float)
        elif link in _SITE_OF:
            kind, ref, off = "site", model.site(_SITE_OF[link]).id, None
        else:
            out.append(None)
            continue
        pts = np.zeros((b - a + 1, 3))
        for i, q in enumerate(qpos[a:b + 1]):
            data.qpos[:] = q
            mujoco.mj_kinematics(model, data)
            if kind == "site":
                pts[i] = data.site_xpos[ref]
            else:
                pts[i] = data.xpos[ref] + data.xmat[ref].reshape(3, 3) @ off
        out.append(pts)
    return out


def check_clip(qpos: np.ndarray, terrain: Terrain, supports=(), fps: float = FPS) -> dict:
    """The cleanliness figures of a clip; raises `SynthError` naming the first rule it breaks.

    `supports`: box indices that must be touched. Returns a dict with `max_penetration`,
    `min_sole_height` (above the floor), `joint_excess`, `duration`, `max_contact_drift`,
    `min_rest`, `min_clearance` (per box) and `touched` (per box)."""
    qpos = np.asarray(qpos, float)
    dist, names = check.clearances(qpos, terrain, distmax=0.05)
    pen = float(max(0.0, -dist.min()))
    per_box = dist.min(axis=(0, 1))[1:]
    soles = check.sole_points(qpos)
    sole_min = float(soles[..., 2].min() - terrain.floor_z)
    joint = check.joint_limit_violation(qpos)
    duration = len(qpos) / fps
    contacts = terrain.meta.get("contacts", [])
    drift, rest = 0.0, np.inf
    for c, pts in zip(contacts, _contact_points(qpos, contacts)):
        span = (int(c["last_frame"]) - int(c["first_frame"]) + 1) / fps
        ends_clip = int(c["last_frame"]) >= len(qpos) - 1 or int(c["first_frame"]) == 0
        if not ends_clip:
            rest = min(rest, span)
        if pts is not None and len(pts) > 1:
            drift = max(drift, float(np.ptp(pts, axis=0).max()))
    figures = {"max_penetration": pen, "min_sole_height": sole_min, "joint_excess": joint,
               "duration": duration, "max_contact_drift": drift,
               "min_rest": float(rest if np.isfinite(rest) else duration),
               "min_clearance": [float(v) for v in per_box],
               "touched": [bool(v < TOUCH_DIST) for v in per_box]}
    problems = []
    if pen > MAX_PENETRATION:
        t, g, o = np.unravel_index(np.argmin(dist), dist.shape)
        problems.append(f"penetration {pen * 1000:.1f} mm (frame {t}, {names[g]} in "
                        f"{'the floor' if o == 0 else f'box {o - 1}'})")
    if sole_min < -MAX_SOLE_BELOW_FLOOR:
        problems.append(f"sole {-sole_min * 1000:.1f} mm below the floor")
    if joint > 1e-6:
        problems.append(f"joint limit exceeded by {joint:.2e} rad")
    if not MIN_DURATION - 1e-9 <= duration <= MAX_DURATION + 1e-9:
        problems.append(f"duration {duration:.2f} s outside [{MIN_DURATION}, {MAX_DURATION}]")
    if drift > MAX_CONTACT_DRIFT:
        problems.append(f"a contact point moves {drift * 1000:.1f} mm while in contact")
    if figures["min_rest"] < MIN_REST - 1e-9:
        problems.append(f"a contact lasts only {figures['min_rest']:.2f} s")
    for i in supports:
        if per_box[i] > TOUCH_DIST:
            problems.append(f"support box {i} never touched (closest {per_box[i] * 1000:.1f} mm)")
    if problems:
        raise SynthError("; ".join(problems))
    return figures


# ============================================================================ the registry
@dataclass(frozen=True)
class Scene:
    """What a family's script returns before the random placement: local-frame clip + truth."""

    qpos: np.ndarray
    boxes: list
    roles: list
    supports: list           # indices of boxes that must be touched
    contacts: list
    category: str
    extra: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Family:
    """A seeded scene family: `generate(seed)` -> (Motion at 50 fps, ground-truth Terrain)."""

    name: str
    category: str                       # the clip category of its instances
    params_type: type
    script: Callable                    # (params, rng) -> Scene
    doc: str = ""

    def _rng(self, seed: int) -> np.random.Generator:
        return np.random.default_rng([int(seed), zlib.crc32(self.name.encode())])

    def params(self, seed: int):
        """The parameters instance `seed` uses."""
        return self.params_type.sample(self._rng(seed))

    def generate(self, seed: int) -> tuple[Motion, Terrain]:
        rng = self._rng(seed)
        params = self.params_type.sample(rng)
        t0 = time.perf_counter()
        try:
            scene = self.script(params, rng)
        except SynthError as exc:
            raise SynthError(f"{self.name} seed {seed}: {exc}") from None
        yaw = float(rng.uniform(-np.pi, np.pi))
        offset = (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)), float(rng.uniform(0.0, 0.015)))
        meta = {"family": self.name, "seed": int(seed), "category": scene.category,
                "params": _jsonable_params(params), "fps": FPS, "num_frames": int(len(scene.qpos)),
                "contacts": scene.contacts, "roles": list(scene.roles), "placement":
                {"yaw": yaw, "offset": list(offset)}, **scene.extra}
        qpos, terrain = transform_clip(scene.qpos, Terrain(tuple(scene.boxes), 0.0, meta), yaw, offset)
        try:
            figures = check_clip(qpos, terrain, scene.supports)
        except SynthError as exc:
            raise SynthError(f"{self.name} seed {seed}: {exc}") from None
        terrain.meta["touched"] = figures.pop("touched")
        terrain.meta["min_clearance"] = figures.pop("min_clearance")
        terrain.meta["untouched"] = [i for i, t in enumerate(terrain.meta["touched"]) if not t]
        terrain.meta["check"] = figures
        terrain.meta["generation_seconds"] = time.perf_counter() - t0
        return Motion(qpos, FPS, source=f"synth/{self.name}/{int(seed):05d}"), terrain


def _jsonable_params(params) -> dict:
    out = {}
    for k, v in asdict(params).items():
        out[k] = v.item() if isinstance(v, np.generic) else v
    return out


# ============================================================================ registry
FAMILIES: dict[str, Family] = {}


def _register(family: Family) -> None:
    FAMILIES[family.name] = family

