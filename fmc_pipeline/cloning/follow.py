"""Parts carried by the cloned skin: lashes, brows, caruncles, eye occlusion.

Such a part has no counterpart on the source (ICT's lashes are not the target's lashes) and is
not rigid, but it sits on the skin and must move with it: each of its vertices is tied to the
closest point of the target's own skin (barycentric weights of that triangle) and takes the
skin's cloned motion there, so a lash rides its lid and closes with it.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse

from .raycast import Surface


def bind_to_skin(points: np.ndarray, skin: Surface, vertex_count: int
                 ) -> scipy.sparse.csr_matrix:
    """(K, vertex_count) weights: part vertex k follows ``weights[k] @ skin deltas``."""
    near = skin.closest(points)
    barycentric = skin.barycentric(near.triangle, near.point)
    # closest points on a triangle have non-negative weights; round-off can leave -1e-17
    barycentric = np.clip(barycentric, 0.0, None)
    barycentric /= barycentric.sum(axis=1, keepdims=True)
    rows = np.repeat(np.arange(len(points)), 3)
    columns = skin.triangles[near.triangle].reshape(-1)
    return scipy.sparse.csr_matrix((barycentric.reshape(-1), (rows, columns)),
                                   shape=(len(points), vertex_count))
