"""Map each target vertex onto a triangle of the fitted source (paper, section 6).

A ray of fixed length along the target vertex's normal (both ways) finds the fitted source
surface; the hit's barycentric coordinates tie the target vertex to three source vertices. A ray
that misses, that lands on the wrong side of an opening (a lower-lip vertex on an upper-lip
triangle), or that lands much farther away than the nearest surface point, falls back to the
closest point on the allowed part of the fitted source.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse

from .raycast import Surface
from .regions import forbidden_triangles


@dataclass(frozen=True)
class Projection:
    """triangle (M,) into the source triangles, barycentric (M, 3), fallback (M,) bool."""

    triangle: np.ndarray
    barycentric: np.ndarray
    fallback: np.ndarray

    def weights(self, source_triangles: np.ndarray,
                source_vertex_count: int) -> scipy.sparse.csr_matrix:
        """(M, N_source) sparse matrix: target vertex = weights @ source vertices."""
        rows = np.repeat(np.arange(len(self.triangle)), 3)
        columns = source_triangles[self.triangle].reshape(-1)
        return scipy.sparse.csr_matrix((self.barycentric.reshape(-1), (rows, columns)),
                                       shape=(len(self.triangle), source_vertex_count))


def project(target_points: np.ndarray, target_normals: np.ndarray, fitted: Surface,
            ray_length: float, side_constraints: list[tuple[np.ndarray, np.ndarray]],
            closest_ratio: float = 0.0) -> Projection:
    """Project target vertices onto the fitted source surface.

    closest_ratio : > 0: a ray hit farther than this many times the distance to the nearest
        point of the surface counts as a miss (beyond the paper: the ray grazed past the surface
        under the vertex). 0 keeps every hit, as the paper does.
    side_constraints : per opening, (target vertex labels (M,), fitted-source vertex labels (N,)),
        from regions.side_labels; a labelled target vertex may only use triangles that do not
        touch the other side.
    """
    hits = fitted.cast_both_ways(target_points, target_normals, ray_length)
    triangle, point = hits.triangle.copy(), hits.point.copy()
    fallback = triangle < 0
    if closest_ratio > 0:
        # A ray nearly tangent to the surface under its vertex (a lid margin, a lip edge, a
        # coarse target's normal) slips past it and hits another layer further on. Measured on
        # the benchmark's remeshes, such hits sat 0.3-1 cm away while the surface was 0.01 cm
        # from the vertex, and they carried a third of the motion error (docs/decisions/004).
        hit = np.flatnonzero(~fallback)
        # Four candidates are plenty to tell 0.01 from 0.5, and fewer can only keep more hits.
        near = fitted.closest(target_points[hit], candidates=4)
        grazed = hits.distance[hit] > closest_ratio * near.distance + 1e-3 * ray_length
        fallback[hit[grazed]] = True
    # Group the vertices that need a closest-point query by the set of triangles they may use.
    bad = [{side: forbidden_triangles(fitted.triangles, source_labels, side) for side in (1, -1)}
           for _, source_labels in side_constraints]
    masks: dict[bytes, tuple[np.ndarray, list[int]]] = {}
    labelled = np.zeros(len(target_points), dtype=bool)
    for target_labels, _ in side_constraints:
        labelled |= target_labels != 0
    for vertex in np.flatnonzero(labelled | fallback):
        allowed = None
        for (target_labels, _), forbidden in zip(side_constraints, bad):
            side = int(target_labels[vertex])
            if side == 0:
                continue
            if triangle[vertex] >= 0 and forbidden[side][triangle[vertex]]:
                fallback[vertex] = True
            allowed = ~forbidden[side] if allowed is None else allowed & ~forbidden[side]
        if fallback[vertex]:
            key = b"" if allowed is None else np.packbits(allowed).tobytes()
            masks.setdefault(key, (allowed, []))[1].append(int(vertex))
    for allowed, vertices in masks.values():
        vertices = np.array(vertices)
        near = fitted.closest(target_points[vertices], allowed)
        triangle[vertices] = near.triangle
        point[vertices] = near.point
    barycentric = fitted.barycentric(triangle, point)
    return Projection(triangle, barycentric, fallback)
