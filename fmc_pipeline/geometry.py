"""Small mesh-geometry helpers shared by the cloning core and the writers (pure numpy)."""

from __future__ import annotations

import numpy as np


def face_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T, 3) un-normalised triangle normals; their length is twice the triangle's area."""
    # np.take is points[triangles[:, k]], several times faster on big meshes; the cross
    # product is np.cross's own formula (the same bits) without its copies
    a, b, c = (np.take(points, triangles[:, k], axis=0) for k in range(3))
    u, v = b - a, c - a
    return np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1], u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                     u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], axis=1)


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N, 3) unit area-weighted vertex normals; vertices on no triangle get (0, 0, 0)."""
    return unit_rows(corner_sums(face_normals(points, triangles), triangles, len(points)))


def corner_sums(weighted: np.ndarray, triangles: np.ndarray, n: int,
                corners: np.ndarray | None = None) -> np.ndarray:
    """(n, 3) sum of the (T, 3) ``weighted`` rows at each vertex's triangle corners, corner 0 of
    every triangle first, then corner 1, then corner 2: the order ``np.add.at`` once used, so
    the sums, and the files written from them, are bit for bit the same (``bincount`` adds in
    input order, 5-10x faster than ``add.at``). ``corners``: a subset of the 3T corners
    (indices into ``triangles.T.ravel()``, ascending): only those are summed."""
    vertex = triangles.T.reshape(-1)
    if corners is not None:
        vertex, face = vertex[corners], corners % len(triangles)
    normals = np.zeros((n, 3))
    for c in range(3):
        column = np.ascontiguousarray(weighted[:, c])
        weights = np.tile(column, 3) if corners is None else np.take(column, face)
        normals[:, c] = np.bincount(vertex, weights=weights, minlength=n)
    return normals


def unit_rows(normals: np.ndarray) -> np.ndarray:
    """Rows scaled to length 1; zero rows stay zero."""
    length = row_lengths(normals)[:, None]
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def row_lengths(vectors: np.ndarray) -> np.ndarray:
    """(N,) lengths of (N, 3) rows: ``np.linalg.norm(vectors, axis=1)`` to the bit (its sum of
    three squares runs in this order), without numpy's slow reduction over a 3-wide axis."""
    x, y, z = vectors[:, 0], vectors[:, 1], vectors[:, 2]
    return np.sqrt(x * x + y * y + z * z)


def nonzero_rows(vectors: np.ndarray) -> np.ndarray:
    """(N,) bool: rows with a non-zero component (``vectors.any(axis=1)``, several times faster
    for 3-wide rows)."""
    return (vectors[:, 0] != 0) | (vectors[:, 1] != 0) | (vectors[:, 2] != 0)


def bounding_box_diagonal(points: np.ndarray) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def boundary_vertices(triangles: np.ndarray, count: int) -> np.ndarray:
    """(count,) bool: the vertices on a border edge (an edge of one triangle only)."""
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]],
                                    triangles[:, [2, 0]]]), axis=1)
    keys, counts = np.unique(edges[:, 0] * count + edges[:, 1], return_counts=True)
    mask = np.zeros(count, dtype=bool)
    once = keys[counts == 1]
    mask[once // count] = True
    mask[once % count] = True
    return mask
