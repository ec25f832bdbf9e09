"""Which side of an opening each vertex is on: upper or lower lip, upper or lower lid.

The projection must map upper-lip target vertices onto upper-lip source triangles and lower onto
lower (FINDINGS.md, pitfall 4: the lips touch in the neutral pose, and a closest-point or normal
ray mapping glues a lower-lip vertex to an upper-lip triangle, so the lip tears when the jaw
opens). The same holds for the eyelids.

Sides are found on the mesh, not in the image plane: a vertex near the opening belongs to the
contour it is closer to along the surface, after cutting the edges that join the two contours
(where the mesh is closed across the opening). Lips that curl into the mouth stay on their own
side this way, where a test against the opening's mid-line in xy would mix them up.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import dijkstra

from .contours import MeshGraph, Opening

UPPER, NONE, LOWER = 1, 0, -1


def side_labels(graph: MeshGraph, opening: Opening, band: float) -> np.ndarray:
    """(N,) int8: UPPER / LOWER for vertices within ``band`` (along the surface) of the opening
    and between its corners in x; NONE elsewhere. The corners belong to both sides: NONE."""
    upper, lower = opening.upper[1:-1], opening.lower[1:-1]
    corners = [opening.upper[0], opening.upper[-1]]
    labels = np.zeros(len(graph.points), dtype=np.int8)
    if len(upper) == 0 or len(lower) == 0:
        return labels
    weighted = graph.weighted.tocoo()
    glue = (np.isin(weighted.row, upper) & np.isin(weighted.col, lower)) | \
           (np.isin(weighted.row, lower) & np.isin(weighted.col, upper))
    through_corner = np.isin(weighted.row, corners) | np.isin(weighted.col, corners)
    keep = ~(glue | through_corner)
    cut = scipy.sparse.csr_matrix((weighted.data[keep], (weighted.row[keep], weighted.col[keep])),
                                  shape=weighted.shape)
    to_upper = dijkstra(cut, indices=upper, min_only=True, limit=band)
    to_lower = dijkstra(cut, indices=lower, min_only=True, limit=band)
    x = graph.points[:, 0]
    between = (x > graph.points[corners, 0].min()) & (x < graph.points[corners, 0].max())
    labels[between & (to_upper < to_lower)] = UPPER
    labels[between & (to_lower < to_upper)] = LOWER
    labels[upper] = UPPER
    labels[lower] = LOWER
    labels[corners] = NONE
    return labels


def forbidden_triangles(triangles: np.ndarray, labels: np.ndarray, side: int) -> np.ndarray:
    """(T,) bool: triangles mostly on the *other* side, which a vertex on ``side`` may not use.

    "Mostly" (two or three corners) rather than "any": a vertex where the sides meet keeps the
    triangles it shares with its own side, so a face cloned onto itself maps every vertex to
    itself.
    """
    return (labels[triangles] == -side).sum(axis=1) >= 2
