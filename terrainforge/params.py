"""Stage parameters: one frozen dataclass per stage, gathered in `PipelineParams`.

A TOML file overrides any of them by stage table, e.g.

    [contact]
    still_speed = 0.06
    [expand]
    max_growth = 0.1

Unknown stages or names are errors (a typo must not be silently ignored).
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from terrainforge import paramspec
from terrainforge.stages.categorize import CategorizeParams
from terrainforge.stages.cluster import ClusterParams
from terrainforge.stages.contact import ContactParams
from terrainforge.stages.expand import ExpandParams
from terrainforge.stages.fit import FitParams
from terrainforge.stages.floor import FloorParams
from terrainforge.stages.hands import HandsParams
from terrainforge.stages.objects import ObjectParams
from terrainforge.stages.penetration import PenetrationParams
from terrainforge.stages.replay import ReplayParams
from terrainforge.stages.seated import SeatedParams
from terrainforge.stages.settle import SettleParams


def check_ranges(stage: str, values, source: str = "parameters") -> None:
    """ParamsError naming the first parameter of a stage outside its declared range (every field
    of a stage's parameters is declared with `paramspec.param`; an undeclared one is a bug)."""
    undeclared = [f.name for f in dataclasses.fields(values) if paramspec.spec_of(f) is None]
    if undeclared:
        raise TypeError(f"{type(values).__name__}.{undeclared[0]} is not declared with paramspec.param")
    declared = paramspec.problems(stage, values)
    if declared:
        raise ParamsError(f"{source}: {declared[0]}")


def _tuples(value):
    """A TOML array as the tuple (of tuples: `contact.carriers`) a frozen parameter holds."""
    return tuple(map(_tuples, value)) if isinstance(value, list) else value


class ParamsError(ValueError):
    """A parameter file that names an unknown stage or parameter, or gives a value of the wrong type."""


@dataclass(frozen=True)
class PipelineParams:
    replay: ReplayParams = field(default_factory=ReplayParams)
    contact: ContactParams = field(default_factory=ContactParams)
    objects: ObjectParams = field(default_factory=ObjectParams)
    floor: FloorParams = field(default_factory=FloorParams)
    seated: SeatedParams = field(default_factory=SeatedParams)
    hands: HandsParams = field(default_factory=HandsParams)
    penetration: PenetrationParams = field(default_factory=PenetrationParams)
    cluster: ClusterParams = field(default_factory=ClusterParams)
    fit: FitParams = field(default_factory=FitParams)
    expand: ExpandParams = field(default_factory=ExpandParams)
    settle: SettleParams = field(default_factory=SettleParams)
    categorize: CategorizeParams = field(default_factory=CategorizeParams)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, overrides: dict, source: str = "parameters") -> "PipelineParams":
        stages = {f.name: f for f in dataclasses.fields(cls)}
        values = {}
        for stage, table in overrides.items():
            if stage not in stages:
                raise ParamsError(f"{source}: unknown stage [{stage}] (stages: {', '.join(stages)})")
            if not isinstance(table, dict):
                raise ParamsError(f"{source}: [{stage}] must be a table of parameters")
            default = stages[stage].default_factory()
            known = {f.name: f for f in dataclasses.fields(default)}
            for name, value in table.items():
                if name not in known:
                    raise ParamsError(f"{source}: unknown parameter {stage}.{name} "
                                      f"(known: {', '.join(known)})")
                expected = type(getattr(default, name))
                if expected is float and isinstance(value, int) and not isinstance(value, bool):
                    table[name] = float(value)
                elif expected is tuple and isinstance(value, list):
                    table[name] = _tuples(value)
                elif not isinstance(table[name], expected):
                    raise ParamsError(f"{source}: {stage}.{name} must be {expected.__name__}, "
                                      f"got {type(value).__name__}")
            try:
                values[stage] = dataclasses.replace(default, **table)
            except ValueError as error:  # a stage's own range check
                raise ParamsError(f"{source}: [{stage}] {error}") from None
            check_ranges(stage, values[stage], source)
        return cls(**values)

    @classmethod
    def from_toml(cls, path: str | Path) -> "PipelineParams":
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ParamsError(f"{path}: parameter file not found") from None
        except tomllib.TOMLDecodeError as error:
            raise ParamsError(f"{path}: not valid TOML ({error})") from None
        return cls.from_dict(data, source=str(path))
