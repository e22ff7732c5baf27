"""Scene families for the benchmark: seeded `generate(seed) -> (Motion, Terrain)`.

The randomized generator `terrainforge.synth.families.FAMILIES` (name -> Family with
`generate(seed)`, raising `SynthError` when an instance cannot be made) is used when present.
Until then the scripted families of `terrainforge.synth.motions.FAMILIES` stand in, each drawing
its parameters with `Params.sample` from the seed. `examples` serves the committed example clips
(`examples/motions/*.npz` with `.terrain.json`), one per index.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from terrainforge.motion import Motion

EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "motions"


class SceneError(RuntimeError):
    """An instance that the generator could not make."""


@dataclass(frozen=True)
class ScriptedFamily:
    """Adapter: a `terrainforge.synth.motions` family behind `generate(seed)`."""

    name: str
    function: Callable
    params_type: type

    def generate(self, seed: int):
        rng = np.random.default_rng(seed)
        qpos, terrain = self.function(self.params_type.sample(rng), rng)
        return Motion(np.asarray(qpos, float), 50.0, source=f"{self.name}/{seed}"), terrain


@dataclass(frozen=True)
class ExampleFamily:
    """The committed example clips; `generate(i)` is the i-th (sorted by name)."""

    name: str = "examples"

    def clips(self) -> list[Path]:
        return sorted(p for p in EXAMPLES.glob("*.npz") if p.with_suffix(".terrain.json").exists())

    def generate(self, index: int):
        from terrainforge.loaders import load_motion
        from terrainforge.synth.terrain import Terrain
        clips = self.clips()
        if index >= len(clips):
            raise SceneError(f"only {len(clips)} example clips")
        path = clips[index]
        return load_motion(path), Terrain.from_json(path.with_suffix(".terrain.json"))


def synth_errors() -> tuple[type, ...]:
    errors: list[type] = [SceneError, ValueError]
    for module in ("terrainforge.synth.families", "terrainforge.synth.motions"):
        try:
            errors.append(__import__(module, fromlist=["SynthError"]).SynthError)
        except (ImportError, AttributeError):
            pass
    return tuple(errors)


def families() -> dict[str, object]:
    """Every randomized family by name: the generator's (`terrainforge.synth.families`, when
    present) and the scripted ones of `terrainforge.synth.motions` that it does not shadow."""
    from terrainforge.synth.motions import FAMILIES as SCRIPTED
    out = {name: ScriptedFamily(name, fn, params) for name, (fn, params) in SCRIPTED.items()}
    try:
        from terrainforge.synth.families import FAMILIES
        out.update(FAMILIES)
    except ImportError:
        pass
    return out


def scored_terrain(terrain):
    """The truth the metrics score against: boxes the generator marks `untouched` (scene context
    such as table legs, which no contact can reveal) are left out."""
    from terrainforge.synth.terrain import Terrain
    untouched = set(int(i) for i in terrain.meta.get("untouched", []))
    if not untouched:
        return terrain
    return Terrain(tuple(b for i, b in enumerate(terrain.boxes) if i not in untouched), terrain.floor_z,
                   terrain.meta)


def truth_supports(terrain) -> dict:
    """The terrain as the real suite's truth (`supports.json` entry: `floor_z`, `supports` with
    `top`, `center`, `half_size`, `quat`): the boxes some recorded contact touches, so that
    `bench.real.score_clip` scores a synthetic clip the way it scores a real one. Backrests are
    left out (they are leaned on at their front face, never stood on at their top)."""
    roles = list(terrain.meta.get("roles", []))
    touched = {int(c["support"]) for c in terrain.meta.get("contacts", []) if c.get("support", "floor") != "floor"}
    untouched = {int(i) for i in terrain.meta.get("untouched", [])}
    supports = []
    for i, b in enumerate(terrain.boxes):
        if i in touched and i not in untouched and (i >= len(roles) or roles[i] != "backrest"):
            supports.append({"name": roles[i] if i < len(roles) else str(i), "top": b.top_face_height(),
                             "center": list(map(float, b.center)), "half_size": list(map(float, b.half_size)),
                             "quat": list(map(float, b.quat))})
    return {"floor_z": float(terrain.floor_z), "supports": supports}


def instance_seed(seed: int, family: str, index: int, attempt: int = 0) -> int:
    """The generator seed of one instance: a function of the bench seed, family name and index."""
    key = [int(seed), zlib.crc32(family.encode()), int(index), int(attempt)]
    return int(np.random.SeedSequence(key).generate_state(1)[0])
