"""A 2.5D height-field baseline in the style of SceneBot / TIP, on our own contact evidence.

Input: the contacts our detector found (`Annotation.contacts`), split at our floor estimate with
the same `FloorParams` (`floor.split_floor`), keeping those whose support faces up (support normal
within acos(`up_cos`) of +z): an elevation map can only hold upward surfaces, and these are exactly
the candidates our pipeline starts from before its own filters (`plausible_supports`, the
penetration test, clustering, fitting). The baseline's consistency mechanism is carving instead.

1. plateau: a square of side `plateau` (axis-aligned) at each contact, at the contact's height;
2. merge: plateaus that overlap or touch in plan and differ in height by <= `merge_height` are one
   region (single linkage); the region's height is the median of its contacts' heights; where
   regions overlap the higher one wins;
3. carve: over every cell, the lowest point of the robot (all collision proxies at every
   `carve_stride`-th frame) above the floor; a cell whose height exceeds it by more than
   `carve_tolerance` is lowered to it (never below the floor): the robot passed through there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from terrainforge.bench.raster import BoxSpec, Grid
from terrainforge.stages.evidence import Contacts, Replay
from terrainforge.stages.floor import FloorParams, split_floor


@dataclass(frozen=True)
class BaselineParams:
    """plateau: side (m) of the square plateau at each contact.
    merge_height: plateaus closer than this in height (m) merge into one region.
    cell: height-grid resolution (m).
    up_cos: least z of the support normal of a contact that makes a plateau.
    carve_tolerance: the robot must be this far (m) below a cell's top to carve it.
    carve_stride: frames between the robot poses used for carving.
    sphere_spacing: capsules are swept as spheres spaced this fraction of their radius."""

    plateau: float = 0.10
    merge_height: float = 0.03
    cell: float = 0.01
    up_cos: float = 0.7
    carve_tolerance: float = 0.005
    carve_stride: int = 1
    sphere_spacing: float = 0.5


@dataclass(frozen=True)
class HeightField:
    """The baseline's output: a height per cell (floor where nothing was placed)."""

    grid: Grid
    height: np.ndarray            # (nx, ny) after carving
    uncarved: np.ndarray          # (nx, ny) after plateaus and merging, before carving
    floor_z: float
    num_regions: int

    # ---- the Surface view (terrainforge.bench.raster) ----
    def heights(self, grid: Grid) -> np.ndarray:
        ix, iy, inside = self.grid.index(grid.centers().reshape(-1, 2))
        h = np.where(inside, self.height[ix, iy], self.floor_z)
        return h.reshape(grid.shape)

    def height_at(self, xy: np.ndarray) -> np.ndarray:
        ix, iy, inside = self.grid.index(xy)
        return np.where(inside, self.height[ix, iy], self.floor_z)

    def solid(self, grid: Grid, zs: np.ndarray) -> np.ndarray:
        h = self.heights(grid)
        return (zs >= self.floor_z) & (zs <= h[..., None])

    def bounds(self):
        raised = np.argwhere(self.height > self.floor_z + 1e-3)
        if len(raised) == 0:
            return None
        lo = np.array(self.grid.origin) + raised.min(0) * self.grid.cell
        hi = np.array(self.grid.origin) + (raised.max(0) + 1) * self.grid.cell
        return lo, hi

    def boxes(self, min_height: float = 1e-3) -> list[BoxSpec]:
        """Column boxes from the floor to each cell's height, equal-height cells merged into
        rectangles (runs along y, then identical runs in consecutive x rows)."""
        q = np.round((self.height - self.floor_z) / 1e-3).astype(np.int64)
        q[q < round(min_height / 1e-3)] = 0
        out: list[BoxSpec] = []
        open_runs: dict[tuple[int, int, int], int] = {}   # (j0, j1, q) -> first row
        c, (x0, y0) = self.grid.cell, self.grid.origin

        def close(key, i0, i1):
            j0, j1, hq = key
            top = self.floor_z + hq * 1e-3
            out.append(BoxSpec(np.array([x0 + (i0 + i1) * c / 2, y0 + (j0 + j1) * c / 2, (self.floor_z + top) / 2]),
                               np.array([(i1 - i0) * c / 2, (j1 - j0) * c / 2, (top - self.floor_z) / 2]),
                               np.array([1.0, 0, 0, 0])))
        for i in range(self.grid.nx + 1):
            runs = set()
            if i < self.grid.nx:
                row = q[i]
                change = np.flatnonzero(np.diff(np.concatenate([[0], row, [0]])) != 0)
                for a, b in zip(change[:-1], change[1:]):
                    if row[a] > 0:
                        runs.add((int(a), int(b), int(row[a])))
            for key in list(open_runs):
                if key not in runs:
                    close(key, open_runs.pop(key), i)
            for key in runs:
                open_runs.setdefault(key, i)
        return out


def baseline_contacts(contacts: Contacts, floor_z: float, floor: FloorParams = FloorParams(),
                      up_cos: float = 0.7) -> Contacts:
    """The contacts the baseline builds on: above our floor split, on upward-facing supports."""
    _, above = split_floor(contacts, floor_z, floor)
    return above.subset(-above.normal[:, 2] > up_cos)


def merge_plateaus(points: np.ndarray, params: BaselineParams) -> np.ndarray:
    """Region label per contact: overlapping (or touching) squares of similar height, single linkage."""
    n = len(points)
    if n == 0:
        return np.zeros(0, int)
    pairs = cKDTree(points[:, :2]).query_pairs(r=params.plateau + 1e-9, p=np.inf, output_type="ndarray")
    if len(pairs):
        pairs = pairs[np.abs(points[pairs[:, 0], 2] - points[pairs[:, 1], 2]) <= params.merge_height]
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])) if len(pairs) else ([], ([], [])),
                       shape=(n, n))
    return connected_components(graph, directed=False)[1]


def paint_plateaus(points: np.ndarray, labels: np.ndarray, grid: Grid, floor_z: float,
                   params: BaselineParams) -> np.ndarray:
    """Heights after plateaus and merging (higher regions win where they overlap)."""
    height = np.full(grid.shape, floor_z)
    if len(points) == 0:
        return height
    centers = grid.centers()
    half = params.plateau / 2
    region_z = {r: float(np.median(points[labels == r, 2])) for r in np.unique(labels)}
    for k in np.argsort([region_z[r] for r in labels], kind="stable"):
        p = points[k]
        si, sj = grid.window(p[:2] - half, p[:2] + half)
        cells = centers[si, sj]
        inside = (np.abs(cells[..., 0] - p[0]) <= half + 1e-9) & (np.abs(cells[..., 1] - p[1]) <= half + 1e-9)
        block = height[si, sj]
        block[inside] = np.maximum(block[inside], region_z[labels[k]])
    return height


SLACK = 1e-9    # m: depths are computed, not exact, so every lower bound gets this much


class _Roofs:
    """The highest ceiling within `k` cells (a (2k+1)^2 square) of each cell, per k, on demand."""

    def __init__(self, ceiling: np.ndarray):
        self.ceiling, self.by_reach = ceiling, {}

    def __call__(self, k: int) -> np.ndarray:
        if k not in self.by_reach:
            self.by_reach[k] = maximum_filter(self.ceiling, size=2 * k + 1, mode="constant", cval=-np.inf)
        return self.by_reach[k]


def _cells(grid: Grid, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(cell indices (n, 2), inside the grid (n,)) of plan points."""
    ci = np.floor((xy - np.array(grid.origin)) / grid.cell).astype(int)
    return ci, (ci[:, 0] >= 0) & (ci[:, 0] < grid.nx) & (ci[:, 1] >= 0) & (ci[:, 1] < grid.ny)


def _below_roof(z_low: np.ndarray, ci: np.ndarray, inside: np.ndarray, roof: np.ndarray) -> np.ndarray:
    """Where something whose lowest point is `z_low`, in cell `ci`, may come below the roof there
    (outside the grid: False)."""
    keep = np.zeros(len(z_low), bool)
    keep[inside] = z_low[inside] - SLACK < roof[ci[inside, 0], ci[inside, 1]]
    return keep


def _swept_spheres(replay: Replay, v: int, frames: np.ndarray, grid: Grid, roofs: _Roofs,
                   spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """(centres (m, 3), cells (m, 2)) of the spheres, spaced `spacing` of the radius along proxy
    `v` at `frames`, that are centred in the grid and may come below a ceiling near them. Whole
    segments are tested first: every sphere of a segment lies within its half length of the
    segment's midpoint, and no lower than the segment's lower end."""
    r = replay.radius[v]
    a, b = replay.seg_a[frames, v], replay.seg_b[frames, v]
    length = float(np.linalg.norm(b[0] - a[0]))
    n = max(2, int(np.ceil(length / (spacing * r))) + 1)
    span = int(np.ceil(r / grid.cell))
    half = float(np.linalg.norm(b - a, axis=1).max()) / 2
    mid, mid_inside = _cells(grid, (a[:, :2] + b[:, :2]) / 2)
    near = _below_roof(np.minimum(a[:, 2], b[:, 2]) - r, mid, mid_inside,
                       roofs(span + int(np.ceil(half / grid.cell)) + 1))
    near |= ~mid_inside      # a segment centred off the grid may still have spheres on it
    a, b = a[near], b[near]
    t = np.linspace(0.0, 1.0, n)
    centres = (a[:, None] + t[None, :, None] * (b - a)[:, None]).reshape(-1, 3)
    ci, inside = _cells(grid, centres[:, :2])
    keep = _below_roof(centres[:, 2] - r, ci, inside, roofs(span))
    return centres[keep], ci[keep]


def robot_lowest(replay: Replay, grid: Grid, ceiling: np.ndarray, params: BaselineParams,
                 chunk: int = 200_000) -> np.ndarray:
    """(nx, ny) lowest robot point over each cell, from every collision proxy swept as spheres
    (centred in the grid) at every `carve_stride`-th frame: exact wherever the robot comes lower
    than the cell's `ceiling` (-inf: a cell that does not matter); elsewhere inf or some height
    >= the ceiling. A sphere whose bottom is not below the highest ceiling of the cells it can
    cover cannot be lower than a ceiling anywhere, so it is skipped (most of a planted foot's).

    Each sphere is splatted over the square of cells around its own: on a grid padded by the
    largest radius, so that no cell needs a bounds test, with the squared distances summed from
    their x and y terms (computed once per row and per column of the square), and the depth
    below the centre taken only where the sphere covers a cell that matters."""
    if not np.isfinite(ceiling).any():
        return np.full(grid.shape, np.inf)
    c = grid.cell
    frames = np.arange(0, replay.seg_a.shape[0], max(1, params.carve_stride))
    pad = int(np.ceil(replay.radius.max() / c))
    padded = (grid.nx + 2 * pad, grid.ny + 2 * pad)
    wanted = np.zeros(padded, bool)
    wanted[pad:pad + grid.nx, pad:pad + grid.ny] = np.isfinite(ceiling)
    wanted = wanted.reshape(-1)
    low = np.full(padded[0] * padded[1], np.inf)
    xs = grid.origin[0] + (np.arange(-pad, grid.nx + pad) + 0.5) * c     # centre of padded row / column
    ys = grid.origin[1] + (np.arange(-pad, grid.ny + pad) + 0.5) * c
    roofs = _Roofs(ceiling)
    for v, r in enumerate(replay.radius):
        centers, ci = _swept_spheres(replay, v, frames, grid, roofs, params.sphere_spacing)
        if len(centers) == 0:
            continue
        ci = ci + pad
        offsets = np.arange(-int(np.ceil(r / c)), int(np.ceil(r / c)) + 1)
        step = max(1, chunk // len(offsets) ** 2)
        for lo in range(0, len(centers), step):
            cc, ii = centers[lo:lo + step], ci[lo:lo + step]
            gi = ii[:, :1] + offsets            # (n, k) padded rows, columns of each square
            gj = ii[:, 1:] + offsets
            dx = xs[gi] - cc[:, :1]
            dy = ys[gj] - cc[:, 1:2]
            d2 = (dx * dx)[:, :, None] + (dy * dy)[:, None, :]
            idx = (gi * padded[1])[:, :, None] + gj[:, None, :]
            valid = (d2 < r * r) & wanted[idx]
            z = np.broadcast_to(cc[:, 2, None, None], d2.shape)[valid] - np.sqrt(r * r - d2[valid])
            np.minimum.at(low, idx[valid], z)
    return low.reshape(padded)[pad:pad + grid.nx, pad:pad + grid.ny].copy()


def build_height_field(points: np.ndarray, floor_z: float, replay: Replay | None,
                       params: BaselineParams = BaselineParams()) -> HeightField:
    """The baseline from contact points (P, 3); `replay` None skips carving."""
    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) == 0:
        grid = Grid((0.0, 0.0), params.cell, 1, 1)
        flat = np.full(grid.shape, floor_z)
        return HeightField(grid, flat, flat.copy(), floor_z, 0)
    half = params.plateau / 2
    grid = Grid.around(points[:, :2].min(0) - half, points[:, :2].max(0) + half, params.cell, margin=params.cell)
    labels = merge_plateaus(points, params)
    uncarved = paint_plateaus(points, labels, grid, floor_z, params)
    height = uncarved.copy()
    if replay is not None:
        raised = uncarved > floor_z + params.carve_tolerance
        ceiling = np.where(raised, uncarved - params.carve_tolerance, -np.inf)
        low = robot_lowest(replay, grid, ceiling, params)
        carve = low < ceiling           # raised, and the robot passed more than the tolerance below
        height[carve] = np.maximum(floor_z, low[carve])
    return HeightField(grid, height, uncarved, floor_z, int(labels.max()) + 1)


def baseline_from_annotation(annotation, replay: Replay, floor: FloorParams = FloorParams(),
                             params: BaselineParams = BaselineParams()) -> HeightField:
    contacts = baseline_contacts(annotation.contacts, annotation.floor_z, floor, params.up_cos)
    return build_height_field(contacts.position, annotation.floor_z, replay, params)
