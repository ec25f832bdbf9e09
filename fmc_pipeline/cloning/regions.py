"""Which side of an opening each vertex is on: upper or lower lip, upper or lower lid.

The projection must map upper-lip target vertices onto upper-lip source triangles and lower onto
lower (FINDINGS.md, pitfall 4: the lips touch in the neutral pose, and a closest-point or normal
ray mapping glues a lower-lip vertex to an upper-lip triangle, so the lip tears when the jaw
opens). The same holds for the eyelids.

Sides are found on the mesh, not in the image plane: a vertex near the opening belongs to the
contour it is closer to along the surface, after cutting the edges that join the two contours
(where the mesh is closed across the opening). Lips that curl into the mouth stay on their own
side this way, where a test against the opening's mid-line in xy would mix them up.

Where the feature points sit off the hole's edge (ICT: the contour is a walk over the lips, the
hole is further in), the lip surface between the walk and the hole is about as far from either
walk near the corners, and "nearest contour" gave 40 vertices of a 200 % remesh of ICT the other
lip's label. With ``hole_arcs`` the hole's own boundary, split at the corners into an upper and a
lower arc, seeds each side too: a vertex on the inside of the upper lip is then next to the upper
arc, which the mesh's connectivity (the hole) keeps apart from the lower one.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from .contours import MeshGraph, Opening

UPPER, NONE, LOWER = 1, 0, -1


def hole_arcs(graph: MeshGraph, opening: Opening,
              band: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(upper arc, lower arc, split vertices) of the mesh hole inside an opening whose contour
    is a walk (empty arrays when there is none): the boundary loop whose vertices lie, at the
    median, within ``band`` of the contour and nearest to it; split at its vertices nearest the
    two corners, each remaining piece going to the contour it is nearer to on average."""
    empty = np.zeros(0, dtype=np.int64)
    boundary = graph.boundary_edges
    if opening.slit or len(boundary) == 0:
        return empty, empty, empty
    n = len(graph.points)
    ring = scipy.sparse.coo_matrix((np.ones(len(boundary)), (boundary[:, 0], boundary[:, 1])),
                                   shape=(n, n))
    ring = (ring + ring.T).tocsr()
    count, component = connected_components(ring, directed=False)
    on_boundary = np.unique(boundary)
    contour = graph.points[opening.vertices]
    tree = cKDTree(contour)
    distance, _ = tree.query(graph.points[on_boundary])
    best, best_distance = -1, band
    for loop in np.unique(component[on_boundary]):
        median = float(np.median(distance[component[on_boundary] == loop]))
        if median < best_distance:
            best, best_distance = int(loop), median
    if best < 0:
        return empty, empty, empty
    loop = on_boundary[component[on_boundary] == best]
    corners = graph.points[[opening.upper[0], opening.upper[-1]]]
    split = np.unique(loop[cKDTree(graph.points[loop]).query(corners)[1]])
    rest = np.setdiff1d(loop, split)
    keep = np.zeros(n, dtype=bool)
    keep[rest] = True
    pieces = scipy.sparse.diags(keep.astype(float)) @ ring @ scipy.sparse.diags(keep.astype(float))
    _, piece = connected_components(pieces, directed=False)
    # Which piece is which by height: the hole lies behind the lips (ICT: 2-5 mm further in),
    # where the distance to the two walks (0.3 mm apart at the middle) says nothing. The faces
    # here look along +Z with +Y up (section 5.1; the target is in the source's frame).
    height = graph.points[:, 1]
    middle = height[loop].mean()
    upper, lower = [], []
    for label in np.unique(piece[rest]):
        members = rest[piece[rest] == label]
        (upper if height[members].mean() > middle else lower).append(members)
    def join(parts):
        return np.concatenate(parts) if parts else empty

    return join(upper), join(lower), split


def side_labels(graph: MeshGraph, opening: Opening, band: float,
                use_hole: bool = False, tie: float = 1.0) -> np.ndarray:
    """(N,) int8: UPPER / LOWER for vertices within ``band`` (along the surface) of the opening
    and between its corners in x; NONE elsewhere. The corners belong to both sides: NONE.

    use_hole : also seed each side from its arc of the hole inside the opening (hole_arcs).
    tie : a vertex takes a side only when it is closer to it than ``tie`` x its distance to the
        other; 1 labels every vertex in the band, less leaves the near-ties (where the lips meet
        at the corners) to bind to either side.
    """
    upper, lower = opening.upper[1:-1], opening.lower[1:-1]
    corners = ends = [opening.upper[0], opening.upper[-1]]
    labels = np.zeros(len(graph.points), dtype=np.int8)
    if len(upper) == 0 or len(lower) == 0:
        return labels
    if use_hole:
        upper_arc, lower_arc, split = hole_arcs(graph, opening, band)
        upper = np.union1d(upper, upper_arc)
        lower = np.union1d(lower, lower_arc)
        corners = corners + split.tolist()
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
    between = (x > graph.points[ends, 0].min()) & (x < graph.points[ends, 0].max())
    labels[between & (to_upper < tie * to_lower)] = UPPER
    labels[between & (to_lower < tie * to_upper)] = LOWER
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
