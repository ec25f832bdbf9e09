"""Small mesh-geometry helpers shared by the cloning core and the writers (pure numpy)."""

from __future__ import annotations

import numpy as np


def face_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(T, 3) un-normalised triangle normals; their length is twice the triangle's area."""
    a, b, c = (points[triangles[:, k]] for k in range(3))
    return np.cross(b - a, c - a)


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """(N, 3) unit area-weighted vertex normals; vertices on no triangle get (0, 0, 0)."""
    weighted = face_normals(points, triangles)
    normals = np.zeros_like(points, dtype=np.float64)
    for k in range(3):
        np.add.at(normals, triangles[:, k], weighted)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def bounding_box_diagonal(points: np.ndarray) -> float:
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
