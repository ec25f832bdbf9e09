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

    side_constraints : per opening, (target vertex labels (M,), fitted-source vertex labels (N,)),
        from regions.side_labels; a labelled target vertex may only use triangles that do not
        touch the other side.
    closest_ratio : > 0: a ray hit farther than this many times the distance to the nearest
        allowed point of the surface counts as a miss (beyond the paper: the ray grazed past the
        surface under the vertex). 0, this function's default, keeps every hit as the paper
        does; the pipeline's default is 3 (CloneSettings, decision 004).
    """
    hits = fitted.cast_both_ways(target_points, target_normals, ray_length)
    triangle, point = hits.triangle.copy(), hits.point.copy()
    fallback = triangle < 0
    groups = _allowed_groups(fitted.triangles, side_constraints, len(target_points))
    for allowed, vertices in groups:
        if allowed is not None:  # a hit on the other side of an opening is a miss
            fallback[vertices[(triangle[vertices] >= 0) & ~allowed[triangle[vertices]]]] = True
    if closest_ratio > 0:
        # A ray nearly tangent to the surface under its vertex (a lid margin, a lip edge, a
        # coarse target's normal) slips past it and hits another layer further on. Measured on
        # the benchmark's remeshes, such hits sat 0.3-1 cm away while the surface was 0.01 cm
        # from the vertex, and they carried a third of the motion error (docs/decisions/004).
        # The nearest point is sought where the vertex may bind, so lips that touch in the
        # neutral pose do not make a good hit on the vertex's own lip look like a graze.
        for allowed, vertices in groups:
            hit = vertices[~fallback[vertices]]
            if len(hit) == 0:
                continue
            # Four candidates tell 0.01 from 0.5; fewer can only find a farther point, so they
            # can only keep more hits.
            near = fitted.closest(target_points[hit], allowed, candidates=4)
            grazed = hits.distance[hit] > closest_ratio * near.distance + 1e-3 * ray_length
            fallback[hit[grazed]] = True
    for allowed, vertices in groups:
        missed = vertices[fallback[vertices]]
        if len(missed):
            near = fitted.closest(target_points[missed], allowed)
            triangle[missed] = near.triangle
            point[missed] = near.point
    barycentric = fitted.barycentric(triangle, point)
    return Projection(triangle, barycentric, fallback)


def _allowed_groups(triangles: np.ndarray, side_constraints: list[tuple[np.ndarray, np.ndarray]],
                    count: int) -> list[tuple[np.ndarray | None, np.ndarray]]:
    """The target vertices grouped by the source triangles they may bind to: (None = all,
    vertices) for the unlabelled, then one (allowed mask, vertices) per distinct set of sides."""
    bad = [{side: forbidden_triangles(triangles, source_labels, side) for side in (1, -1)}
           for _, source_labels in side_constraints]
    labelled = np.zeros(count, dtype=bool)
    for target_labels, _ in side_constraints:
        labelled |= target_labels != 0
    masks: dict[bytes, tuple[np.ndarray, list[int]]] = {}
    for vertex in np.flatnonzero(labelled):
        allowed = np.ones(len(triangles), dtype=bool)
        for (target_labels, _), forbidden in zip(side_constraints, bad):
            side = int(target_labels[vertex])
            if side != 0:
                allowed &= ~forbidden[side]
        masks.setdefault(np.packbits(allowed).tobytes(), (allowed, []))[1].append(int(vertex))
    groups: list[tuple[np.ndarray | None, np.ndarray]] = [(None, np.flatnonzero(~labelled))]
    groups += [(allowed, np.array(vertices)) for allowed, vertices in masks.values()]
    return groups
