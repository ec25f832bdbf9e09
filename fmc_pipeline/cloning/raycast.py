"""Ray and closest-point queries on a triangle mesh, through trimesh.

Embree (embreex) does the ray casting: trimesh's pure-numpy intersector is thousands of times
slower and runs out of memory on tens of thousands of rays. This is the only module of the core
that touches trimesh.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from trimesh.ray.ray_pyembree import RayMeshIntersector

# Nearest-centroid triangles examined per closest-point query, and queries per block.
_CANDIDATES = 16
_BLOCK = 8192


@dataclass(frozen=True)
class Hits:
    """Per ray: hit triangle (-1 for a miss), hit point, and distance from the origin."""

    triangle: np.ndarray
    point: np.ndarray
    distance: np.ndarray


def closest_on_triangles(corners: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k, 3) closest point of each (3, 3) triangle in ``corners`` to the matching point."""
    return trimesh.triangles.closest_point(corners, points)


class Surface:
    """A triangle mesh prepared for repeated ray and closest-point queries."""

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        self.points = np.asarray(points, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self.mesh = trimesh.Trimesh(self.points, self.triangles, process=False, validate=False)
        self._rays = RayMeshIntersector(self.mesh)
        self._trees: dict[bytes, tuple[np.ndarray, np.ndarray, cKDTree]] = {}

    def cast_both_ways(self, origins: np.ndarray, directions: np.ndarray, length: float) -> Hits:
        """Nearest surface point within ``length`` of each origin along +/- its direction
        (section 5.3's fixed-length rays).

        An origin exactly on a vertex of the other mesh (as in a self- or affine clone) can let a
        ray slip between the triangles that meet there, so a third ray starts ``length`` behind
        the origin and collects every hit over ``2 * length``.
        """
        origins = np.asarray(origins, dtype=np.float64)
        directions = np.asarray(directions, dtype=np.float64)
        best = Hits(np.full(len(origins), -1), origins.copy(), np.full(len(origins), np.inf))
        usable = np.flatnonzero(np.linalg.norm(directions, axis=1) > 0)
        if len(usable) == 0 or length <= 0:
            return best
        # Three casts: from the origin both ways (finds the surface under the origin), and from
        # behind through every layer (finds it when the origin sits exactly on a vertex).
        casts = [(origins[usable], directions[usable], False),
                 (origins[usable], -directions[usable], False),
                 (origins[usable] - length * directions[usable], directions[usable], True)]
        found = [self._rays.intersects_id(start, direction, multiple_hits=multiple, max_hits=16,
                                          return_locations=True)
                 for start, direction, multiple in casts]
        tri = np.concatenate([f[0] for f in found])
        ray = np.concatenate([f[1] for f in found])
        where = np.concatenate([np.reshape(f[2], (-1, 3)) for f in found])
        if len(ray) == 0:
            return best
        distance = np.linalg.norm(where - origins[usable][ray], axis=1)
        order = np.lexsort((distance, ray))
        tri, ray, where, distance = tri[order], ray[order], where[order], distance[order]
        first = np.concatenate([[True], ray[1:] != ray[:-1]])
        keep = first & (distance <= length)
        hit = usable[ray[keep]]
        best.triangle[hit] = tri[keep]
        best.point[hit] = where[keep]
        best.distance[hit] = distance[keep]
        return best

    def closest(self, points: np.ndarray, allowed: np.ndarray | None = None,
                candidates: int = _CANDIDATES) -> Hits:
        """Closest surface point to each point, optionally only on the ``allowed`` triangles.

        Candidates are the ``candidates`` triangles with the nearest centroids (a KD-tree per
        triangle subset costs milliseconds, where trimesh's rtree costs ~60 ms per subset); the
        exact point-triangle distance then picks among them. Fewer candidates can only find a
        point farther than the true closest one. Queries go in blocks, so memory stays flat.
        """
        points = np.asarray(points, dtype=np.float64)
        # One KD-tree per triangle subset, kept: the registration asks the same subsets in
        # every iteration (register.py).
        key = b"all" if allowed is None else np.packbits(allowed).tobytes()
        if key not in self._trees:
            subset = (np.arange(len(self.triangles)) if allowed is None
                      else np.flatnonzero(allowed))
            corners = self.points[self.triangles[subset]]
            self._trees[key] = (subset, corners, cKDTree(corners.mean(axis=1)))
        subset, corners, tree = self._trees[key]
        k = min(candidates, len(subset))
        out = Hits(np.empty(len(points), dtype=np.int64), np.empty((len(points), 3)),
                   np.empty(len(points)))
        for start in range(0, len(points), _BLOCK):
            block = points[start:start + _BLOCK]
            _, nearest = tree.query(block, k=k)
            nearest = nearest.reshape(len(block), k)
            repeated = np.repeat(block, k, axis=0)
            where = closest_on_triangles(corners[nearest.reshape(-1)], repeated)
            distance = np.linalg.norm(where - repeated, axis=1).reshape(-1, k)
            best = distance.argmin(axis=1)
            rows = np.arange(len(block))
            out.triangle[start:start + len(block)] = subset[nearest[rows, best]]
            out.point[start:start + len(block)] = where.reshape(-1, k, 3)[rows, best]
            out.distance[start:start + len(block)] = distance[rows, best]
        return out

    def barycentric(self, triangle: np.ndarray, point: np.ndarray) -> np.ndarray:
        """(k, 3) barycentric coordinates of points on the given triangles."""
        corners = self.points[self.triangles[triangle]]
        return trimesh.triangles.points_to_barycentric(corners, point, method="cramer")
