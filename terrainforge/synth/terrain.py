"""Ground-truth terrain: oriented boxes on a floor plane, and the `<clip>.terrain.json` format.

All frames are z up, metres, quaternions w x y z (as everywhere in terrainforge).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from terrainforge.geometry import quat_to_matrix, yaw_quat

CATEGORIES = ("stairs", "chair", "box", "other")
FORMAT = "terrainforge.synth.terrain/1"


def _vec(values, n: int, name: str) -> tuple[float, ...]:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be {n} finite numbers, got {values!r}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class Box:
    """An oriented box: `center` (3), `half_size` (3, > 0), `quat` w x y z (4), `category`."""

    center: tuple[float, float, float]
    half_size: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    category: str = "box"

    def __post_init__(self):
        object.__setattr__(self, "center", _vec(self.center, 3, "center"))
        object.__setattr__(self, "half_size", _vec(self.half_size, 3, "half_size"))
        q = np.asarray(_vec(self.quat, 4, "quat"))
        norm = np.linalg.norm(q)
        if norm < 1e-9:
            raise ValueError("quat must be non-zero")
        object.__setattr__(self, "quat", tuple(float(v) for v in q / norm))
        if min(self.half_size) <= 0:
            raise ValueError(f"half_size must be positive, got {self.half_size}")
        if self.category not in CATEGORIES:
            raise ValueError(f"category must be one of {CATEGORIES}, got {self.category!r}")

    @classmethod
    def from_extent(cls, lo, hi, yaw: float = 0.0, category: str = "box") -> "Box":
        """Axis-aligned-in-its-own-frame box from corner `lo` to `hi` (before the yaw about its center)."""
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        return cls(tuple((lo + hi) / 2), tuple((hi - lo) / 2), tuple(yaw_quat(yaw)), category)

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix(self.quat)

    def corners(self) -> np.ndarray:
        """(8, 3) world corners."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return np.asarray(self.center) + (signs * self.half_size) @ self.rotation.T

    def top_face_height(self) -> float:
        """Height of the highest point of the box (the top face of an upright box)."""
        return float(self.corners()[:, 2].max())

    def is_upright(self, tol: float = 1e-6) -> bool:
        return abs(abs(self.rotation[2, 2]) - 1.0) < tol or abs(abs(self.rotation[2, 0]) - 1.0) < tol \
            or abs(abs(self.rotation[2, 1]) - 1.0) < tol

    def top_face_polygon(self) -> np.ndarray:
        """(4, 2) xy corners (counter-clockwise) of the face whose outward normal points most up."""
        rot = self.rotation
        axis = int(np.argmax(np.abs(rot[2])))
        sign = np.sign(rot[2, axis]) or 1.0
        others = [i for i in range(3) if i != axis]
        c = np.asarray(self.center) + sign * self.half_size[axis] * rot[:, axis]
        u = self.half_size[others[0]] * rot[:, others[0]]
        v = self.half_size[others[1]] * rot[:, others[1]]
        poly = np.array([c - u - v, c + u - v, c + u + v, c - u + v])[:, :2]
        area2 = np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
        return poly if area2 > 0 else poly[::-1].copy()

    def contains_xy(self, xy, margin: float = 0.0) -> np.ndarray:
        """Whether points (N, 2) lie inside the top-face polygon shrunk by `margin` (negative grows)."""
        xy = np.atleast_2d(np.asarray(xy, float))
        poly = self.top_face_polygon()
        inside = np.ones(len(xy), bool)
        for i in range(4):
            a, b = poly[i], poly[(i + 1) % 4]
            edge = b - a
            normal = np.array([edge[1], -edge[0]]) / np.linalg.norm(edge)  # outward for ccw
            inside &= (xy - a) @ normal <= -margin
        return inside

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "box", "center": list(self.center), "half_size": list(self.half_size),
                "quat": list(self.quat), "category": self.category}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Box":
        return cls(data["center"], data["half_size"], data.get("quat", (1, 0, 0, 0)),
                   data.get("category", "box"))


@dataclass(frozen=True)
class Terrain:
    """The supports of one clip: `boxes` standing on a floor plane at `floor_z`.

    `meta` holds free-form ground truth (family, parameters, seed, contact spans); it is
    written to and read from the JSON file but does not take part in equality.
    """

    boxes: tuple[Box, ...] = ()
    floor_z: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def __post_init__(self):
        object.__setattr__(self, "boxes", tuple(self.boxes))
        object.__setattr__(self, "floor_z", float(self.floor_z))

    def support_height(self, xy, margin: float = 0.0) -> np.ndarray:
        """Height of the highest support (box top or floor) under each xy point (N, 2).

        `margin` > 0 also counts boxes whose top face lies within `margin` of the point, which
        is what a foot of that half-extent standing there must clear.
        """
        xy = np.atleast_2d(np.asarray(xy, float))
        height = np.full(len(xy), self.floor_z)
        for box in self.boxes:
            hit = box.contains_xy(xy, margin=-margin)
            height = np.where(hit, np.maximum(height, box.top_face_height()), height)
        return height

    def max_height_along(self, p0, p1, margin: float = 0.0, samples: int = 50) -> float:
        """Highest support under the xy segment p0 -> p1 (grown by `margin`)."""
        t = np.linspace(0.0, 1.0, samples)[:, None]
        pts = (1 - t) * np.asarray(p0, float)[:2] + t * np.asarray(p1, float)[:2]
        return float(self.support_height(pts, margin).max())

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "floor_z": self.floor_z,
                "boxes": [b.to_dict() for b in self.boxes], "meta": _jsonable(self.meta)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Terrain":
        fmt = data.get("format", FORMAT)
        if fmt != FORMAT:
            raise ValueError(f"unsupported terrain format {fmt!r}, expected {FORMAT!r}")
        return cls(tuple(Box.from_dict(b) for b in data.get("boxes", [])),
                   float(data.get("floor_z", 0.0)), dict(data.get("meta", {})))

    def to_json(self, path: str | Path | None = None) -> str:
        text = json.dumps(self.to_dict(), indent=1)
        if path is not None:
            Path(path).write_text(text + "\n")
        return text

    @classmethod
    def from_json(cls, path_or_text: str | Path) -> "Terrain":
        text = str(path_or_text)
        if not text.lstrip().startswith("{"):
            text = Path(path_or_text).read_text()
        return cls.from_dict(json.loads(text))

    def transformed(self, yaw: float = 0.0, offset=(0.0, 0.0, 0.0)) -> "Terrain":
        """The terrain rotated by `yaw` about the world z axis, then shifted by `offset`."""
        rot = quat_to_matrix(yaw_quat(yaw))
        q = yaw_quat(yaw)
        boxes = []
        for b in self.boxes:
            bq = _quat_mul(q, np.asarray(b.quat))
            boxes.append(Box(tuple(rot @ np.asarray(b.center) + offset), b.half_size, tuple(bq), b.category))
        return Terrain(tuple(boxes), self.floor_z + float(offset[2]), dict(self.meta))


def _quat_mul(a, b) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value
