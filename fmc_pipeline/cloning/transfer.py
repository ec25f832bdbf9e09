"""Carry each source blendshape over to the target (paper, section 6).

G is applied to the moved positions of the vertices a shape moves; every target vertex then
follows its source triangle by its barycentric weights, so it keeps its offset from the fitted
source surface. With ``normal_offsets`` (beyond the paper, whose stated limitation is a target
finer than the source), the part of that offset along the surface normal turns with the surface:
detail that stands off the source's flat triangles rides along instead of sliding.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from ..geometry import nonzero_rows, row_lengths, vertex_normals
from .rbf import HardyRBF


def _unit(vectors: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(vectors, axis=1, keepdims=True)
    return np.divide(vectors, length, out=np.zeros_like(vectors), where=length > 0)


class Transfer:
    """The per-target precomputation of section 6, applied to one shape at a time.

    source_points, fitted_source : (N, 3) neutral source and G(neutral source).
    source_triangles : (T, 3) the skin triangles the projection used.
    weights : (M, N) barycentric weights from Projection.weights.
    target_points : (M, 3) the projected target vertices.
    linear_below : a source vertex moved by at most this is carried by G's derivative at its
        neutral place (a 3x3 product) instead of G itself (a sum over every centre). The error
        is second order in the move; real shapes move most of their vertices a little, so this
        is most of the per-shape cost. 0 evaluates G everywhere.
    frames : (N, 3, 3) or None: a linear map per source vertex applied to each moved vertex's
        delta before the barycentric mapping (``cloning.transport``, register.py).
    through_morph : False: the source deltas go straight to ``frames`` (the local rotation
        transport), G is not evaluated per shape.
    """

    def __init__(self, rbf: HardyRBF, source_points: np.ndarray, fitted_source: np.ndarray,
                 source_triangles: np.ndarray, weights: scipy.sparse.csr_matrix,
                 target_points: np.ndarray, normal_offsets: bool = False,
                 linear_below: float = 0.0, frames: np.ndarray | None = None,
                 through_morph: bool = True):
        self.rbf, self.fitted, self.weights = rbf, fitted_source, weights
        self.through_morph = through_morph
        used = np.zeros(len(source_points), dtype=bool)
        used[np.unique(weights.indices)] = True
        self.normal_offsets = normal_offsets
        if normal_offsets:
            # A vertex normal depends on the vertex's one-ring, so G is needed there too.
            ring = used[source_triangles].any(axis=1)
            used[source_triangles[ring].reshape(-1)] = True
            self.ring_triangles = source_triangles[ring]
            self.base_normal = _unit(weights @ vertex_normals(fitted_source, self.ring_triangles))
            offset = target_points - weights @ fitted_source
            self.height = np.einsum("ij,ij->i", offset, self.base_normal)[:, None]
        # Only source vertices some target vertex hangs from need G: a low-resolution target
        # uses a few hundred of the source's thousands. Everything per shape works on those
        # (``used``: their indices), so a shape's deltas on other vertices, rigid parts
        # included, are never read.
        self.used = np.flatnonzero(used)
        self.used_points, self.used_fitted = source_points[self.used], fitted_source[self.used]
        self.used_weights = weights.tocsc()[:, self.used].tocsr()
        self.frames = None if frames is None else frames[self.used]
        self.linear_below = linear_below if through_morph else 0.0
        if self.linear_below > 0:
            self.jacobian = rbf.jacobian(self.used_points)

    def __call__(self, deltas: np.ndarray) -> np.ndarray:
        """(M, 3) target deltas for one shape's (N, 3) source deltas."""
        used_deltas = deltas[self.used]
        moving = np.flatnonzero(nonzero_rows(used_deltas))
        fitted_deltas = np.zeros_like(used_deltas, dtype=np.float64)
        if not self.through_morph:
            fitted_deltas[moving] = np.einsum("ujk,uk->uj", self.frames[moving],
                                              used_deltas[moving])
            moving = moving[:0]
        if self.linear_below > 0 and len(moving):
            small = row_lengths(used_deltas[moving]) <= self.linear_below
            tiny, moving = moving[small], moving[~small]
            fitted_deltas[tiny] = np.einsum("uk,ukj->uj", used_deltas[tiny], self.jacobian[tiny])
        if len(moving):
            fitted_deltas[moving] = (self.rbf(self.used_points[moving] + used_deltas[moving])
                                     - self.used_fitted[moving])
        if self.through_morph and self.frames is not None:
            fitted_deltas = np.einsum("ujk,uk->uj", self.frames, fitted_deltas)
        target_deltas = np.asarray(self.used_weights @ fitted_deltas)
        if self.normal_offsets and len(moving):
            full = np.zeros_like(self.fitted)
            full[self.used] = fitted_deltas
            moved = vertex_normals(self.fitted + full, self.ring_triangles)
            target_deltas += self.height * (_unit(self.weights @ moved) - self.base_normal)
        return target_deltas
