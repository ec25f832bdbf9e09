"""Ray and closest-point queries on a triangle mesh: Embree for the rays, numpy for the rest.

Embree (embreex) does the ray casting: trimesh's pure-numpy intersector is thousands of times
slower and runs out of memory on tens of thousands of rays. The few trimesh routines a clone
uses (its embreex wrapper's multi-hit loop, closest point on a triangle, barycentric
coordinates) are written out here with trimesh 5's arithmetic, operation for operation, so the
results are the same floats (tests/cloning/test_raycast_numpy.py compares them with trimesh's):
importing trimesh costs ~0.18 s of CPU per process (it imports scipy.optimize, scipy.ndimage
and Pillow for features no run uses), a tenth of a whole small run.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

# Nearest-centroid triangles examined per closest-point query, and queries per block.
_CANDIDATES = 16
_BLOCK = 8192


@dataclass(frozen=True)
class Hits:
    """Per ray: hit triangle (-1 for a miss), hit point, and distance from the origin."""

    triangle: np.ndarray
    point: np.ndarray
    distance: np.ndarray


# trimesh's zero: below it a norm or a scale counts as zero.
_ZERO = float(np.finfo(np.float64).resolution * 100)
_ONES = [1.0, 1.0, 1.0]


def _row_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-row dot products, summed as trimesh sums them (a matrix product with ones)."""
    return np.dot(a * b, _ONES)


def _unit_rows(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows scaled to unit length (zero rows kept as they are) and which rows were nonzero."""
    norm = np.sqrt(np.dot(vectors * vectors, _ONES))
    valid = norm > _ZERO
    norm[valid] **= -1
    return vectors * norm.reshape((-1, 1)), valid


def closest_on_triangles(corners: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(k, 3) closest point of each (3, 3) triangle in ``corners`` to the matching point
    ("Real Time Collision Detection"'s ClosestPtPointTriangle, vectorised as trimesh does)."""
    corners = np.asanyarray(corners, dtype=np.float64)
    points = np.asanyarray(points, dtype=np.float64)
    if corners.ndim != 3 or corners.shape[1:] != (3, 3):
        raise ValueError("triangles shape incorrect")
    if points.shape != (len(corners), 3):
        raise ValueError("need same number of triangles and points!")
    result = np.zeros_like(points)
    remain = np.ones(len(points), dtype=bool)
    a, b, c = corners[:, 0, :], corners[:, 1, :], corners[:, 2, :]
    ab, ac, ap = b - a, c - a, points - a
    d1, d2 = np.dot(ab * ap, _ONES), np.dot(ac * ap, _ONES)
    is_a = np.logical_and(d1 <= 0.0, d2 <= 0.0)
    if is_a.any():
        result[is_a] = a[is_a]
        remain[is_a] = False
    collapsed_ab = np.all(ab == 0.0, axis=1)  # the triangle is the segment AC (or a point)
    if collapsed_ab.any():
        segment = ac[collapsed_ab]
        length_squared = np.sum(segment**2, axis=1)
        factor = np.zeros(len(segment), dtype=np.float64)
        np.divide(np.sum(ap[collapsed_ab] * segment, axis=1), length_squared, out=factor,
                  where=length_squared > 0)
        result[collapsed_ab] = a[collapsed_ab] + np.clip(factor, 0, 1)[:, None] * segment
        remain[collapsed_ab] = False
    bp = points - b
    d3, d4 = np.dot(ab * bp, _ONES), np.dot(ac * bp, _ONES)
    is_b = (d3 >= 0.0) & (d4 <= d3) & remain
    if is_b.any():
        result[is_b] = b[is_b]
        remain[is_b] = False
    vc = (d1 * d4) - (d3 * d2)
    is_ab = (vc <= 0.0) & (d1 >= 0.0) & (d3 <= 0.0) & remain
    if is_ab.any():
        v = (d1[is_ab] / (d1[is_ab] - d3[is_ab])).reshape((-1, 1))
        result[is_ab] = a[is_ab] + (v * ab[is_ab])
        remain[is_ab] = False
    cp = points - c
    d5, d6 = np.dot(ab * cp, _ONES), np.dot(ac * cp, _ONES)
    is_c = (d6 >= 0.0) & (d5 <= d6) & remain
    if is_c.any():
        result[is_c] = c[is_c]
        remain[is_c] = False
    vb = (d5 * d2) - (d1 * d6)
    is_ac = (vb <= 0.0) & (d2 >= 0.0) & (d6 <= 0.0) & remain
    if is_ac.any():
        w = (d2[is_ac] / (d2[is_ac] - d6[is_ac])).reshape((-1, 1))
        result[is_ac] = a[is_ac] + w * ac[is_ac]
        remain[is_ac] = False
    va = (d3 * d6) - (d5 * d4)
    is_bc = (va <= 0.0) & ((d4 - d3) >= 0.0) & ((d5 - d6) >= 0.0) & remain
    if is_bc.any():
        d43 = d4[is_bc] - d3[is_bc]
        w = (d43 / (d43 + (d5[is_bc] - d6[is_bc]))).reshape((-1, 1))
        result[is_bc] = b[is_bc] + w * (c[is_bc] - b[is_bc])
        remain[is_bc] = False
    if remain.any():  # inside the face
        denom = 1.0 / (va[remain] + vb[remain] + vc[remain])
        v = (vb[remain] * denom).reshape((-1, 1))
        w = (vc[remain] * denom).reshape((-1, 1))
        result[remain] = a[remain] + (ab[remain] * v) + (ac[remain] * w)
    return result


class _Rays:
    """Embree ray casts with trimesh's RayMeshIntersector arithmetic (scale_to_box): the mesh
    moved to its corner and scaled to ~100 units in float32 for Embree, hit points found in
    float64 on the hit triangle's plane, rays stepped past each hit for further hits."""

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        corners = points.view(np.ndarray)[triangles]
        edges = corners[:, 1:, :] - corners[:, :2, :]
        crosses = np.cross(edges[:, 0], edges[:, 1])
        normals, valid = _unit_rows(crosses)
        if not valid.all():
            normals = np.where(valid[:, None], normals, 0.0)
        self.plane_origins, self.plane_normals = corners[:, 0, :], normals
        used = points[np.unique(triangles)] if len(triangles) else points[:0]
        scale = 1.0
        if len(used):
            scale = float((np.ptp(np.array([used.min(axis=0), used.max(axis=0)]), axis=0)
                           ** 2).sum() ** 0.5)
            scale = 1.0 if scale < _ZERO else scale
        self.size = scale if len(used) else 1.0
        self.origin = np.array(points, dtype=np.float64).min(axis=0)
        self.scale = float(100.0 / self.size)
        self.scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene=self.scene,
                     vertices=((points - self.origin) * self.scale).astype(np.float32),
                     indices=triangles.astype(np.int32))

    def _run(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        scaled = (np.array(origins, dtype=np.float64) - self.origin) * self.scale
        return self.scene.run(scaled.astype(np.float32), directions.astype(np.float32))

    def intersects_id(self, ray_origins: np.ndarray, ray_directions: np.ndarray,
                      multiple_hits: bool, max_hits: int
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(triangle, ray, location) of every hit, as trimesh's ``intersects_id`` with
        ``return_locations=True``."""
        ray_origins = np.array(ray_origins, dtype=np.float64)
        ray_directions = _unit_rows(np.array(ray_directions, dtype=np.float64))[0]
        result_triangle = [np.zeros(0, dtype=np.int64)]
        result_ray = [np.zeros(0, dtype=np.int64)]
        result_locations = [np.zeros((0, 3), dtype=np.float64)]
        base_offset = max(1e-8, self.size * 1e-6)  # a step past a hit, above float32's ulp
        ray_offsets = ray_directions * base_offset
        last_hit = np.full(len(ray_origins), -1, dtype=np.int64)
        live = np.arange(len(ray_origins))
        for _ in range(max_hits):
            query = self._run(ray_origins[live], ray_directions[live])
            hit = query != -1
            if not hit.any():
                break
            hit_rays, hit_tris = live[hit], query[hit]
            dupe = last_hit[hit_rays] == hit_tris  # stuck on the triangle it hit last time
            last_hit[hit_rays] = hit_tris
            ok_rays, ok_tris, dupe_rays = hit_rays[~dupe], hit_tris[~dupe], hit_rays[dupe]
            # where each clean hit meets its triangle's plane (near-parallel rays dropped)
            line_origins, line_directions = ray_origins[ok_rays], ray_directions[ok_rays]
            normals = self.plane_normals[ok_tris]
            projection_ori = _row_dots(self.plane_origins[ok_tris] - line_origins, normals)
            projection_dir = _row_dots(line_directions, normals)
            valid = np.abs(projection_dir) > 1e-5
            distance = np.divide(projection_ori[valid], projection_dir[valid])
            new_origins = line_directions[valid] * distance.reshape((-1, 1))
            new_origins += line_origins[valid]
            ok_rays, ok_tris = ok_rays[valid], ok_tris[valid]
            result_locations.append(new_origins)
            result_triangle.append(ok_tris)
            result_ray.append(ok_rays)
            if not multiple_hits:
                break
            ray_origins[ok_rays] = new_origins + ray_offsets[ok_rays]
            ray_offsets[ok_rays] = ray_directions[ok_rays] * base_offset
            ray_offsets[dupe_rays] *= 2.0
            ray_origins[dupe_rays] += ray_offsets[dupe_rays]
            live = np.concatenate([ok_rays, dupe_rays])
        return (np.concatenate(result_triangle), np.concatenate(result_ray),
                np.concatenate(result_locations))


class Surface:
    """A triangle mesh prepared for repeated ray and closest-point queries."""

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        self.points = np.asarray(points, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self._rays = _Rays(self.points, self.triangles)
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
        found = [self._rays.intersects_id(start, direction, multiple_hits=multiple, max_hits=16)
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
        point = np.asanyarray(point, dtype=np.float64)
        if corners.ndim != 3 or point.shape != (len(corners), 3):
            raise ValueError("triangles and points must correspond")
        # Cramer's rule, as trimesh's points_to_barycentric(method="cramer")
        edges = corners[:, 1:] - corners[:, :1]
        w = point - corners[:, 0].reshape((-1, 3))
        dot00 = _row_dots(edges[:, 0], edges[:, 0])
        dot01 = _row_dots(edges[:, 0], edges[:, 1])
        dot02 = _row_dots(edges[:, 0], w)
        dot11 = _row_dots(edges[:, 1], edges[:, 1])
        dot12 = _row_dots(edges[:, 1], w)
        inverse_denominator = 1.0 / (dot00 * dot11 - dot01 * dot01)
        barycentric = np.zeros((len(corners), 3), dtype=np.float64)
        barycentric[:, 2] = (dot00 * dot12 - dot01 * dot02) * inverse_denominator
        barycentric[:, 1] = (dot11 * dot02 - dot01 * dot12) * inverse_denominator
        barycentric[:, 0] = 1 - barycentric[:, 1] - barycentric[:, 2]
        return barycentric
