"""Plan grids and the one view of a terrain that every metric reads (`Surface`).

A `Surface` answers, on a plan `Grid`: the height of the top of its support column at each cell
(`heights`), which voxels it fills (`solid`), and which MuJoCo boxes represent it (`boxes`).
`BoxSurface` covers the ground truth and our primitives (oriented boxes), `baseline.HeightField`
the 2.5D baseline. Heights are metres, z up; cells are addressed `[ix, iy]`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np

from terrainforge.geometry import quat_to_matrix


@dataclass(frozen=True)
class Grid:
    """A plan raster: cell `[ix, iy]` is centred at origin + (ix + 0.5, iy + 0.5) * cell."""

    origin: tuple[float, float]
    cell: float
    nx: int
    ny: int

    @classmethod
    def around(cls, lo, hi, cell: float = 0.01, margin: float = 0.0) -> "Grid":
        lo = np.floor((np.asarray(lo, float)[:2] - margin) / cell) * cell
        hi = np.asarray(hi, float)[:2] + margin
        n = np.maximum(1, np.ceil((hi - lo) / cell - 1e-9).astype(int))
        return cls((float(lo[0]), float(lo[1])), float(cell), int(n[0]), int(n[1]))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.nx, self.ny)

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) for matplotlib's imshow of a transposed array."""
        x0, y0 = self.origin
        return (x0, x0 + self.nx * self.cell, y0, y0 + self.ny * self.cell)

    def centers(self) -> np.ndarray:
        """(nx, ny, 2) cell centres."""
        xs = self.origin[0] + (np.arange(self.nx) + 0.5) * self.cell
        ys = self.origin[1] + (np.arange(self.ny) + 0.5) * self.cell
        return np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)

    def index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(ix, iy, inside) of the cells holding each point (N, 2)."""
        xy = np.atleast_2d(np.asarray(xy, float))
        ix = np.floor((xy[:, 0] - self.origin[0]) / self.cell).astype(int)
        iy = np.floor((xy[:, 1] - self.origin[1]) / self.cell).astype(int)
        inside = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
        return np.clip(ix, 0, self.nx - 1), np.clip(iy, 0, self.ny - 1), inside

    def window(self, lo, hi) -> tuple[slice, slice]:
        """Index slices of the cells whose centres may lie in the xy box [lo, hi]."""
        i0 = max(0, int(np.floor((lo[0] - self.origin[0]) / self.cell)))
        j0 = max(0, int(np.floor((lo[1] - self.origin[1]) / self.cell)))
        i1 = min(self.nx, int(np.ceil((hi[0] - self.origin[0]) / self.cell)) + 1)
        j1 = min(self.ny, int(np.ceil((hi[1] - self.origin[1]) / self.cell)) + 1)
        return slice(i0, max(i0, i1)), slice(j0, max(j0, j1))


@dataclass(frozen=True)
class BoxSpec:
    """An oriented box for rasterizing and for MuJoCo."""

    center: np.ndarray
    half_size: np.ndarray
    quat: np.ndarray

    @property
    def rotation(self) -> np.ndarray:
        return quat_to_matrix(np.asarray(self.quat, float))

    def corners(self) -> np.ndarray:
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
        return np.asarray(self.center) + (signs * np.asarray(self.half_size)) @ self.rotation.T


def column_interval(box: BoxSpec, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(z_low, z_high) where the vertical line through each xy (N, 2) crosses the box; z_low > z_high
    where it misses. Exact for any orientation (slab test along z in the box frame)."""
    rot = box.rotation
    half = np.asarray(box.half_size, float)
    p = np.concatenate([np.asarray(xy, float), np.zeros((len(xy), 1))], axis=1) - np.asarray(box.center)
    a = p @ rot                     # (N, 3) offset in the box frame at z = 0
    b = rot[2]                      # d(box-frame coords)/dz
    lo = np.full(len(xy), -np.inf)
    hi = np.full(len(xy), np.inf)
    for i in range(3):
        if abs(b[i]) < 1e-12:
            miss = np.abs(a[:, i]) > half[i]
            lo[miss], hi[miss] = np.inf, -np.inf
            continue
        t0 = (-half[i] - a[:, i]) / b[i]
        t1 = (half[i] - a[:, i]) / b[i]
        lo = np.maximum(lo, np.minimum(t0, t1))
        hi = np.minimum(hi, np.maximum(t0, t1))
    return lo, hi


class Surface(Protocol):
    floor_z: float

    def heights(self, grid: Grid) -> np.ndarray: ...          # (nx, ny) top of the support column
    def solid(self, grid: Grid, zs: np.ndarray) -> np.ndarray: ...   # (nx, ny, nz) filled voxels
    def boxes(self) -> list[BoxSpec]: ...                     # MuJoCo geoms (the floor excluded)
    def bounds(self) -> tuple[np.ndarray, np.ndarray] | None: ...  # xy extent of what it holds


@dataclass(frozen=True)
class BoxSurface:
    """A floor plane plus oriented boxes (ground truth, or our primitives)."""

    items: tuple[BoxSpec, ...]
    floor_z: float

    @classmethod
    def from_terrain(cls, terrain) -> "BoxSurface":
        return cls(tuple(BoxSpec(np.asarray(b.center), np.asarray(b.half_size), np.asarray(b.quat))
                         for b in terrain.boxes), float(terrain.floor_z))

    @classmethod
    def from_primitives(cls, primitives: Sequence, floor_z: float) -> "BoxSurface":
        return cls(tuple(BoxSpec(np.asarray(p.center, float), np.asarray(p.half_size, float),
                                 np.asarray(p.quat, float)) for p in primitives), float(floor_z))

    def _columns(self, grid: Grid):
        """Per box: (slices, z_low, z_high) over the cells of its plan window."""
        centers = grid.centers()
        for box in self.items:
            corners = box.corners()
            si, sj = grid.window(corners[:, :2].min(0), corners[:, :2].max(0))
            cells = centers[si, sj]
            if cells.size == 0:
                continue
            lo, hi = column_interval(box, cells.reshape(-1, 2))
            yield (si, sj), lo.reshape(cells.shape[:2]), hi.reshape(cells.shape[:2])

    def heights(self, grid: Grid) -> np.ndarray:
        h = np.full(grid.shape, self.floor_z)
        for (si, sj), lo, hi in self._columns(grid):
            top = np.where(lo <= hi, hi, -np.inf)
            h[si, sj] = np.maximum(h[si, sj], top)
        return h

    def solid(self, grid: Grid, zs: np.ndarray) -> np.ndarray:
        occ = np.zeros(grid.shape + (len(zs),), bool)
        for (si, sj), lo, hi in self._columns(grid):
            occ[si, sj] |= (zs >= lo[..., None]) & (zs <= hi[..., None])
        occ &= zs >= self.floor_z
        return occ

    def boxes(self) -> list[BoxSpec]:
        return list(self.items)

    def bounds(self):
        if not self.items:
            return None
        pts = np.concatenate([b.corners()[:, :2] for b in self.items])
        return pts.min(0), pts.max(0)

    def top(self) -> float:
        return max([self.floor_z] + [float(b.corners()[:, 2].max()) for b in self.items])
