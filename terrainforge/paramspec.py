"""Declared stage parameters: each field of a stage's frozen parameter dataclass carries its doc,
unit and valid range in its field metadata, the way scikit-learn estimators declare theirs.

    @dataclass(frozen=True)
    class FloorParams:
        band: float = param(0.07, "contacts this far above the floor belong to it", unit="m", gt=0, le=1)

`check(stage, values)` tests every declared field on entry and names the first bad one;
`describe(field)` gives the one-line comment `terrainforge params` prints above it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

SPEC_KEY = "terrainforge.param"


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    doc: str
    unit: str = ""
    gt: float | None = None       # strictly greater than
    ge: float | None = None       # greater than or equal
    lt: float | None = None
    le: float | None = None
    choices: tuple | None = None  # allowed values (strings, or the items of a tuple parameter)
    integer: bool = False

    def range_text(self) -> str:
        """The valid range in interval notation, e.g. '(0, 1]' or '[0, inf)'."""
        if self.choices is not None:
            return "one of " + ", ".join(map(str, self.choices))
        low = self.gt if self.gt is not None else self.ge
        high = self.lt if self.lt is not None else self.le
        left = "(" if self.gt is not None or low is None else "["
        right = ")" if self.lt is not None or high is None else "]"
        return f"{left}{'-inf' if low is None else _num(low)}, {'inf' if high is None else _num(high)}{right}"

    def problem(self, value: Any) -> str | None:
        """Why `value` is not valid, or None."""
        if self.choices is not None:
            items = value if isinstance(value, tuple) else (value,)
            bad = [v for v in items if v not in self.choices]
            return f"must be {self.range_text()}, got {bad[0]!r}" if bad else None
        if isinstance(value, tuple):  # a tuple of numbers: each item in the range
            return next(filter(None, map(self.problem, value)), None)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return None
        if not math.isfinite(value):
            return f"must be a finite number, got {value}"
        if self.integer and value != int(value):
            return f"must be a whole number, got {value}"
        if (self.gt is not None and not value > self.gt) or (self.ge is not None and not value >= self.ge) \
                or (self.lt is not None and not value < self.lt) or (self.le is not None and not value <= self.le):
            return f"must be in {self.range_text()}, got {value}"
        return None


def _num(x: float) -> str:
    return f"{x:g}"


def param(default: Any, doc: str, *, unit: str = "", gt: float | None = None, ge: float | None = None,
          lt: float | None = None, le: float | None = None, choices: tuple | None = None) -> Any:
    """A dataclass field with a default and its declared doc, unit and valid range."""
    spec = ParamSpec(doc=doc, unit=unit, gt=gt, ge=ge, lt=lt, le=le, choices=choices,
                     integer=isinstance(default, int) and not isinstance(default, bool))
    problem = spec.problem(default)
    if problem:
        raise ValueError(f"default {problem}")
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable defaults are not allowed in frozen parameters; use a tuple")
    return dataclasses.field(default=default, metadata={SPEC_KEY: spec})


def spec_of(field: dataclasses.Field) -> ParamSpec | None:
    return field.metadata.get(SPEC_KEY)


def describe(field: dataclasses.Field) -> str:
    """'doc (unit; range)' for one declared field, '' for an undeclared one."""
    spec = spec_of(field)
    if spec is None:
        return ""
    bounded = spec.choices is not None or any(b is not None for b in (spec.gt, spec.ge, spec.lt, spec.le))
    notes = [n for n in (spec.unit, spec.range_text() if bounded else "") if n]
    return f"{spec.doc} ({'; '.join(notes)})" if notes else spec.doc


def check(stage: str, values: Any) -> None:
    """ValueError naming the first declared field of `values` outside its range (a stage's
    parameters checked on construction, in its __post_init__)."""
    found = problems(stage, values)
    if found:
        raise ValueError(found[0])


def problems(stage: str, values: Any) -> list[str]:
    """'stage.name must be ...' for every declared field of `values` outside its range."""
    found = []
    for f in dataclasses.fields(values):
        spec = spec_of(f)
        if spec is not None:
            problem = spec.problem(getattr(values, f.name))
            if problem:
                found.append(f"{stage}.{f.name} {problem}")
    return found
