"""Remesh a surface to another vertex count and connectivity, every new vertex ON the old surface.

Used to build cross-topology targets whose right answer is known: each new vertex is tied to a
triangle of the source mesh by barycentric coordinates, so any per-vertex field of the source
(blendshape deltas) can be sampled exactly where the new vertex sits.

How (benchmark-only dependency: ``fast-simplification``, see ``benchmarks/requirements.txt``):

1. for more vertices than the source, split every triangle into four at its edge midpoints (the
   midpoints lie on the source triangles), twice if once is not enough (targets of more than
   ~4x the source's vertices); for fewer, start from the source itself;
2. quadric decimation (Fast-Quadric-Mesh-Simplification) down to the wanted vertex count: new
   connectivity, new positions (near, not on, the surface);
3. every vertex slides a random fraction (0-0.3) of the way towards one of its neighbours
   (boundary vertices only along the boundary), so that no vertex sits on a source vertex, where
   a nearest-vertex copy would be exact by accident;
4. every vertex is put back ON the source surface: the closest point on the source triangles near
   the source vertex it was collapsed from (three rings of triangles around it). Searching near its
   origin, not the whole surface, keeps a vertex of the upper lip on the upper lip where the lips
   touch; triangles whose normal the slide turned over are slid back.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
import trimesh


@dataclass(frozen=True)
class Remeshed:
    """points (K, 3) on the source surface, triangles (T, 3), and where each point lies on the
    source: host triangle (K,) index into the source triangles, barycentric (K, 3)."""

    points: np.ndarray
    triangles: np.ndarray
    host: np.ndarray
    barycentric: np.ndarray

    def sample(self, source_triangles: np.ndarray, values: np.ndarray) -> np.ndarray:
        """(K, D) a per-vertex field of the source (N, D) read at the new vertices."""
        corners = values[source_triangles[self.host]]  # (K, 3, D)
        return np.einsum("kj,kjd->kd", self.barycentric, corners)


def _edges(triangles: np.ndarray) -> np.ndarray:
    return np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]],
                                   triangles[:, [2, 0]]]), axis=1)


def _subdivide(points: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                    np.ndarray]:
    """Midpoint 1-to-4 split. Returns points, triangles and each point's source triangle."""
    edges = _edges(triangles)
    unique, inverse = np.unique(edges, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    t = len(triangles)
    mid = len(points) + inverse  # (3T,) index of the midpoint of edge (0,1), (1,2), (2,0)
    m01, m12, m20 = mid[:t], mid[t:2 * t], mid[2 * t:]
    a, b, c = triangles.T
    new_triangles = np.concatenate([np.stack([a, m01, m20], 1), np.stack([m01, b, m12], 1),
                                    np.stack([m20, m12, c], 1), np.stack([m01, m12, m20], 1)])
    new_points = np.vstack([points, points[unique].mean(axis=1)])
    host = np.zeros(len(new_points), dtype=np.int64)
    owner = np.repeat(np.arange(t)[None, :], 3, axis=0).reshape(-1)
    host[triangles.reshape(-1)] = np.repeat(np.arange(t), 3)
    host[len(points) + inverse] = owner
    return new_points, new_triangles, host


def _ring_triangles(triangles: np.ndarray, vertex_count: int,
                    rings: int) -> scipy.sparse.csr_matrix:
    """(V, T) bool: the triangles within ``rings`` rings of each source vertex."""
    t = len(triangles)
    incidence = scipy.sparse.csr_matrix(
        (np.ones(3 * t, dtype=np.int32), (triangles.reshape(-1), np.repeat(np.arange(t), 3))),
        shape=(vertex_count, t))
    reach = incidence
    for _ in range(rings - 1):
        reach = ((reach @ incidence.T) > 0).astype(np.int32) @ incidence
    return (reach > 0).astype(np.int8).tocsr()


def closest_on_candidates(points: np.ndarray, candidates: scipy.sparse.csr_matrix,
                          rows: np.ndarray, source_points: np.ndarray,
                          source_triangles: np.ndarray,
                          chunk: int = 20000) -> tuple[np.ndarray, np.ndarray]:
    """For each point k, the closest point on the source triangles listed in row rows[k] of
    ``candidates``. Returns (host triangle (K,), closest point (K, 3))."""
    host = np.zeros(len(points), dtype=np.int64)
    closest = np.zeros((len(points), 3))
    for start in range(0, len(points), chunk):  # bounded memory on 100k-vertex meshes
        part = slice(start, start + chunk)
        sub = candidates[rows[part]]
        pair_point = np.repeat(np.arange(len(points[part])), np.diff(sub.indptr))
        pair_triangle = sub.indices
        corners = source_points[source_triangles[pair_triangle]]
        where = trimesh.triangles.closest_point(corners, points[part][pair_point])
        distance = np.linalg.norm(where - points[part][pair_point], axis=1)
        order = np.lexsort((distance, pair_point))
        first = order[np.concatenate([[True], pair_point[order][1:] != pair_point[order][:-1]])]
        host[part], closest[part] = pair_triangle[first], where[first]
    return host, closest


def remesh(points: np.ndarray, triangles: np.ndarray, vertex_count: int, seed: int = 0,
           jitter: float = 0.3) -> Remeshed:
    """Remesh the surface (points (N, 3), triangles (T, 3)) to about ``vertex_count`` vertices.

    Deterministic for a given seed (and fast-simplification version)."""
    import fast_simplification  # benchmark-only dependency

    points = np.array(points, dtype=np.float64)  # a writable, contiguous copy
    triangles = np.array(triangles, dtype=np.int64)
    used = np.unique(triangles)
    rng = np.random.default_rng(seed)
    if vertex_count > len(used):
        # Split until there are more vertices than wanted (once up to ~4x the source, twice
        # up to ~16x). Quarter k of a split lies in triangle k % T of the mesh split, so
        # triangle k of any level lies in source triangle k % len(triangles).
        work_points, work_triangles, _ = _subdivide(points, triangles)
        while len(work_points) < vertex_count:
            work_points, work_triangles, _ = _subdivide(work_points, work_triangles)
        # Midpoints on straight edges and coplanar quarters give the decimation collinear
        # vertices (zero-area triangles): first slide every vertex a random fraction of the way
        # towards the centre of one of its triangles, which keeps it on that source triangle.
        t = len(work_triangles)
        pick = np.full(len(work_points), -1)
        pick[work_triangles.reshape(-1)] = np.repeat(np.arange(t), 3)
        shuffled = rng.permutation(3 * t)
        pick[work_triangles.reshape(-1)[shuffled]] = np.repeat(np.arange(t), 3)[shuffled]
        centres = work_points[work_triangles].mean(axis=1)
        share = rng.uniform(0.0, jitter, len(work_points))[:, None]
        work_points = work_points + share * (centres[pick] - work_points)
        work_host = pick % len(triangles)  # quarter k of the split lies in source triangle k % T
    else:
        work_points, work_triangles = points, triangles
        work_host = np.zeros(len(points), dtype=np.int64)
        work_host[triangles.reshape(-1)] = np.repeat(np.arange(len(triangles)), 3)
    # a surface with boundaries: triangles ~ 2 x vertices minus the boundary
    work_used = len(np.unique(work_triangles))
    ratio = vertex_count / work_used
    target_triangles = int(round(len(work_triangles) * ratio))
    new_points, new_triangles, collapses = fast_simplification.simplify(
        np.ascontiguousarray(work_points), work_triangles.astype(np.int32),
        target_count=target_triangles,
        return_collapses=True)
    _, replay_triangles, mapping = fast_simplification.replay_simplification(
        work_points.astype(np.float64), work_triangles.astype(np.int32), collapses)
    if not np.array_equal(np.sort(replay_triangles, axis=1), np.sort(new_triangles, axis=1)):
        raise RuntimeError("fast-simplification's replay does not match its decimation")
    new_triangles = new_triangles.astype(np.int64)

    # The source triangle near each new vertex: the host of the collapsed vertex nearest to it.
    valid = np.flatnonzero(mapping >= 0)
    distance = np.linalg.norm(work_points[valid] - new_points[mapping[valid]], axis=1)
    order = np.lexsort((distance, mapping[valid]))
    first = np.concatenate([[True], mapping[valid][order][1:] != mapping[valid][order][:-1]])
    origin = np.full(len(new_points), -1, dtype=np.int64)
    origin[mapping[valid][order][first]] = valid[order][first]
    anchor_vertex = triangles[work_host[origin], 0]  # one corner of the host triangle
    candidates = _ring_triangles(triangles, len(points), rings=3)

    edges = np.unique(_edges(new_triangles), axis=0)
    all_edges, counts = np.unique(_edges(new_triangles), axis=0, return_counts=True)
    boundary = np.zeros(len(new_points), dtype=bool)
    boundary_edges = all_edges[counts == 1]
    boundary[boundary_edges.reshape(-1)] = True
    # one random neighbour per vertex (boundary vertices: a boundary neighbour)
    both = np.concatenate([edges, edges[:, ::-1]])
    both_boundary = np.concatenate([boundary_edges, boundary_edges[:, ::-1]])
    neighbour = np.arange(len(new_points))
    for pairs, mask in ((both, ~boundary), (both_boundary, boundary)):
        pairs = pairs[mask[pairs[:, 0]]]
        if not len(pairs):  # a closed part (an eyeball) has no boundary
            continue
        order = np.lexsort((rng.random(len(pairs)), pairs[:, 0]))
        pairs = pairs[order]
        first = np.concatenate([[True], pairs[1:, 0] != pairs[:-1, 0]])
        neighbour[pairs[first, 0]] = pairs[first, 1]
    step = rng.uniform(0.0, jitter, len(new_points))

    source_normals = trimesh.triangles.normals(points[triangles])[0]
    host = np.zeros(len(new_points), dtype=np.int64)
    on_surface = np.zeros_like(new_points)
    redo = np.arange(len(new_points))
    for _ in range(4):
        towards = new_points[neighbour[redo]] - new_points[redo]
        moved = new_points[redo] + step[redo, None] * towards
        host[redo], on_surface[redo] = closest_on_candidates(moved, candidates, anchor_vertex[redo],
                                                             points, triangles)
        normals = np.cross(on_surface[new_triangles[:, 1]] - on_surface[new_triangles[:, 0]],
                           on_surface[new_triangles[:, 2]] - on_surface[new_triangles[:, 0]])
        # a triangle of the new mesh must face the way the source does under its corners
        facing = np.einsum("ij,ij->i", normals, source_normals[host[new_triangles[:, 0]]])
        bad = facing <= 1e-12 * np.abs(normals).max()
        redo = np.unique(new_triangles[bad])
        redo = redo[step[redo] > 0]
        if len(redo) == 0:
            break
        step[redo] = 0.0
    barycentric = trimesh.triangles.points_to_barycentric(points[triangles[host]], on_surface,
                                                          method="cramer")
    keep = np.unique(new_triangles)
    if len(keep) != len(new_points):  # drop vertices no triangle uses
        remap = np.full(len(new_points), -1)
        remap[keep] = np.arange(len(keep))
        new_triangles = remap[new_triangles]
        on_surface, host, barycentric = on_surface[keep], host[keep], barycentric[keep]
    return Remeshed(on_surface, new_triangles, host, barycentric)
