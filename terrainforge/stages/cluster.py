"""Stage 6, cluster: an affinity graph over contact points, then DBSCAN.

Two points are linked when they are near (`radius`), their support normals agree (`normal_cos`)
and each lies close to the other's tangent plane (`plane_offset`): two treads of a staircase
10 cm apart in height never link, however close in plan. Two points that both face up
(`up_cos`) are points of a horizontal support: they link when their rest heights (where their
proxies rest on a horizontal top) are within `plane_offset`, whatever the tilt of their normals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from sklearn.cluster import DBSCAN
from sklearn.neighbors import radius_neighbors_graph

from terrainforge.paramspec import param
from terrainforge.stages.evidence import Contacts



@dataclass(frozen=True)
class ClusterParams:
    """The affinity graph and DBSCAN that separate the supports."""

    radius: float = param(0.25, "neighbourhood of the affinity graph (wide enough to join two feet on "
                          "one tread)", unit="m", gt=0)
    normal_cos: float = param(0.85, "least cosine between linked support normals", ge=-1, le=1)
    plane_offset: float = param(0.03, "largest distance of a neighbour from a point's tangent plane",
                                unit="m", gt=0)
    min_samples: int = param(3, "DBSCAN core-point size (neighbours including the point)", ge=1)
    min_points: int = param(8, "smallest cluster kept as a support", ge=1)
    up_cos: float = param(0.8, "two support normals with z above this link by the difference of their "
                          "rest heights alone: the curved proxies resting on one top (two knees, both "
                          "hips) stop with normals tilted every way", ge=-1, le=1)


def affinity_graph(position: np.ndarray, support_normal: np.ndarray,
                   params: ClusterParams, rest: np.ndarray | None = None) -> sparse.csr_matrix:
    """Sparse distance graph holding only the edges that pass the normal and plane tests."""
    rest = position if rest is None else rest
    graph = radius_neighbors_graph(position, params.radius, mode="distance", include_self=False).tocoo()
    i, j = graph.row, graph.col
    delta = position[j] - position[i]
    aligned = np.einsum("ki,ki->k", support_normal[i], support_normal[j]) > params.normal_cos
    coplanar = (np.abs(np.einsum("ki,ki->k", delta, support_normal[i])) < params.plane_offset) & \
               (np.abs(np.einsum("ki,ki->k", delta, support_normal[j])) < params.plane_offset)
    up = support_normal[:, 2] > params.up_cos
    level = up[i] & up[j]
    keep = np.where(level, np.abs(rest[j, 2] - rest[i, 2]) < params.plane_offset, aligned & coplanar)
    # DBSCAN reads only stored entries; a zero distance must stay stored, hence the floor.
    values = np.maximum(graph.data[keep], 1e-9)
    return sparse.csr_matrix((values, (i[keep], j[keep])), shape=graph.shape)


def cluster_contacts(contacts: Contacts, params: ClusterParams = ClusterParams()) -> np.ndarray:
    """Label per contact (-1: noise or too small a cluster); labels numbered from 0 by size."""
    n = len(contacts)
    if n < params.min_points:
        return np.full(n, -1)
    graph = affinity_graph(contacts.position, -contacts.normal, params, contacts.rest)
    labels = DBSCAN(eps=params.radius, min_samples=params.min_samples,
                    metric="precomputed").fit_predict(graph)
    sizes = np.bincount(labels[labels >= 0]) if (labels >= 0).any() else np.zeros(0, int)
    order = [c for c in np.argsort(-sizes, kind="stable") if sizes[c] >= params.min_points]
    relabel = np.full(max(len(sizes), 1), -1)
    relabel[order] = np.arange(len(order))
    return np.where(labels >= 0, relabel[np.maximum(labels, 0)], -1)
