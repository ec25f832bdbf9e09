"""Carry each source blendshape over to the target (paper, section 6).

G is applied to the moved positions of the vertices a shape moves; every target vertex then
follows its source triangle by its barycentric weights. The target delta is the weighted source
delta *in fitted space*, so a target vertex keeps its offset from the fitted source surface.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from .rbf import HardyRBF


def transfer_shape(rbf: HardyRBF, source_points: np.ndarray, fitted_source: np.ndarray,
                   deltas: np.ndarray, moving: np.ndarray,
                   weights: scipy.sparse.csr_matrix) -> np.ndarray:
    """(M, 3) target deltas for one source shape.

    source_points, fitted_source : (N, 3) neutral source and G(neutral source).
    deltas : (N, 3) the shape's source deltas; moving : indices of the vertices it moves.
    weights : (M, N) from Projection.weights.
    """
    fitted_deltas = np.zeros_like(fitted_source)
    if len(moving):
        fitted_deltas[moving] = rbf(source_points[moving] + deltas[moving]) - fitted_source[moving]
    return np.asarray(weights @ fitted_deltas)
