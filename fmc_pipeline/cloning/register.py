"""Dense registration of the fitted source onto the target, after the RBF fit (beyond the paper).

G matches the ~60 feature points and is smooth in between, so between two people the cheeks,
nose sides and lids of G(source) lie where the smooth morph puts them, not where the target's
are (FINDINGS.md, 7: target vertices bound 0.3-0.4 cm from where they belong). This stage moves
every fitted source vertex the rest of the way onto the target surface, so the target can bind
to the registered source instead.

The method is an iterated Laplacian registration, the displacement form of non-rigid ICP
(Amberg, Romdhani and Vetter, CVPR 2007): the unknown is one displacement u_i per source vertex
(G has already done the large, rotating part of the map, so what is left is small and a
per-vertex affine's extra freedom buys little), minimising

    sum_i |x_i + u_i - c_i|^2  +  alpha |L u|^2  +  beta sum_f |x_f + u_f - t_f|^2

with x the fitted source, c_i the closest allowed target point of x_i + u_i, L the mesh's
uniform graph Laplacian, t_f the target's feature points. Stiffness alpha runs from high to
low; the landmark weight beta decays with it (weak: a detector's or a person's points are off by
a vertex ring or two, and strong weights lock that error in). Pairs are rejected by distance,
by the angle between the normals and on the target's boundary; a rejected vertex is pulled to
where it is (no force), which keeps the matrix the same for every iteration of a stiffness, so
it is factorised once per stiffness (a sparse Cholesky, cholespy: scipy's LU would need seconds
for what takes tens of milliseconds here). Upper-lip (lid) source vertices only pair with
upper-lip target triangles, and lower with lower (regions.side_labels), as in the projection.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse

from ..geometry import face_normals, vertex_normals
from .project import _allowed_groups
from .raycast import Surface


@dataclass(frozen=True)
class RegisterSettings:
    """stiffness: alpha per level, high to low; landmark_weight: beta at the first level, scaled
    with alpha/alpha_0 after; max_distance: pairs farther than this (scene units) are rejected;
    max_angle: pairs whose normals differ by more (degrees) are rejected."""

    stiffness: tuple[float, ...] = (100.0, 30.0, 10.0, 3.0)
    iterations: int = 3
    landmark_weight: float = 1.0
    max_distance: float = 1.0
    max_angle: float = 60.0
    contour_weight: float = 0.0


@dataclass(frozen=True)
class Registration:
    """points: (N, 3) the registered source (unused vertices as fitted); paired: (N,) bool, the
    vertices paired in the last iteration."""

    points: np.ndarray
    paired: np.ndarray


def _laplacian(triangles: np.ndarray, count: int) -> scipy.sparse.csr_matrix:
    """(count, count) uniform graph Laplacian I - D^-1 A (rows of isolated vertices are zero)."""
    edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    adjacency = scipy.sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])),
                                        shape=(count, count)).tocsr()
    adjacency = ((adjacency + adjacency.T) > 0).astype(np.float64)
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    inverse = np.divide(1.0, degree, out=np.zeros_like(degree), where=degree > 0)
    return (scipy.sparse.diags((degree > 0).astype(float))
            - scipy.sparse.diags(inverse) @ adjacency).tocsr()


class _Cholesky:
    """A sparse SPD factorisation, solved for several right-hand sides."""

    def __init__(self, matrix: scipy.sparse.spmatrix):
        from cholespy import CholeskySolverD, MatrixType

        coo = scipy.sparse.coo_matrix(matrix)
        self.size = coo.shape[0]
        self._solver = CholeskySolverD(self.size, coo.row.astype(np.int32),
                                       coo.col.astype(np.int32), coo.data.astype(np.float64),
                                       MatrixType.COO)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        out = np.zeros_like(rhs, dtype=np.float64)
        self._solver.solve(np.ascontiguousarray(rhs, dtype=np.float64), out)
        return out


def _boundary_vertices(triangles: np.ndarray, count: int) -> np.ndarray:
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]],
                                    triangles[:, [2, 0]]]), axis=1)
    keys, counts = np.unique(edges[:, 0] * count + edges[:, 1], return_counts=True)
    mask = np.zeros(count, dtype=bool)
    once = keys[counts == 1]
    mask[once // count] = True
    mask[once % count] = True
    return mask


def register(fitted: np.ndarray, triangles: np.ndarray, target: Surface,
             landmarks: tuple[np.ndarray, np.ndarray],
             side_constraints: list[tuple[np.ndarray, np.ndarray]],
             settings: RegisterSettings = RegisterSettings(),
             contours: tuple[np.ndarray, np.ndarray] | None = None) -> Registration:
    """Register the fitted source (fitted (N, 3), its skin triangles (T, 3)) onto ``target``.

    landmarks : (source vertex indices (F,), target points (F, 3)).
    contours : (source vertex indices (C,), target points (C, 3)) from arc_length_pairs: lip and
        lid lines, weighted by ``contour_weight``, held at every level.
    side_constraints : per opening, (source vertex labels (N,), target vertex labels), from
        regions.side_labels: a labelled source vertex pairs only with target triangles that are
        not mostly on its other side.
    """
    count = len(fitted)
    used = np.zeros(count, dtype=bool)
    used[triangles.reshape(-1)] = True
    laplacian = _laplacian(triangles, count)
    bending = (laplacian.T @ laplacian).tocsr()
    source_boundary = _boundary_vertices(triangles, count)
    target_boundary = _boundary_vertices(target.triangles, len(target.points))
    target_normals = face_normals(target.points, target.triangles)
    target_normals /= np.maximum(np.linalg.norm(target_normals, axis=1, keepdims=True), 1e-300)
    groups = _allowed_groups(target.triangles, side_constraints, count)
    landmark_vertices, landmark_points = landmarks
    landmark_mask = np.zeros(count)
    landmark_mask[landmark_vertices] = 1.0
    cos_limit = np.cos(np.radians(settings.max_angle))
    contour_vertices, contour_points = (contours if contours is not None
                                        else (np.zeros(0, dtype=np.int64), np.zeros((0, 3))))
    contour_mask = np.zeros(count)
    np.add.at(contour_mask, contour_vertices, settings.contour_weight)
    displacement = np.zeros((count, 3))
    paired = np.zeros(count, dtype=bool)
    alpha0 = settings.stiffness[0]
    # The unknowns are the vertices some triangle uses (a head's eyeballs and loose vertices are
    # left out of the matrix: a third of ICT's vertices, and of the factorisation's cost).
    index = np.flatnonzero(used)
    restrict = scipy.sparse.identity(count, format="csr")[index]
    bending = (restrict @ bending @ restrict.T).tocsr()
    for alpha in settings.stiffness:
        beta = settings.landmark_weight * alpha / alpha0
        diagonal = 1.0 + beta * landmark_mask + contour_mask
        matrix = (scipy.sparse.diags(diagonal[index]) + alpha * bending).tocsr()
        solver = _Cholesky(matrix)
        for _ in range(settings.iterations):
            current = fitted + displacement
            goal = current.copy()
            normals = vertex_normals(current, triangles)
            paired = np.zeros(count, dtype=bool)
            for allowed, vertices in groups:
                vertices = vertices[used[vertices] & ~source_boundary[vertices]]
                if len(vertices) == 0:
                    continue
                near = target.closest(current[vertices], allowed, candidates=8)
                bary = target.barycentric(near.triangle, near.point)
                corners = target.triangles[near.triangle]
                # on the target's boundary: on an edge (a zero coordinate) of two boundary
                # corners: the closest point is the rim, not a match
                on_edge = np.abs(bary) < 1e-6
                rim = np.zeros(len(vertices), dtype=bool)
                for k in range(3):
                    a, b = corners[:, (k + 1) % 3], corners[:, (k + 2) % 3]
                    rim |= on_edge[:, k] & target_boundary[a] & target_boundary[b]
                facing = np.einsum("ij,ij->i", normals[vertices], target_normals[near.triangle])
                good = (near.distance <= settings.max_distance) & (facing >= cos_limit) & ~rim
                goal[vertices[good]] = near.point[good]
                paired[vertices[good]] = True
            rhs = goal - fitted
            rhs[landmark_vertices] += beta * (landmark_points - fitted[landmark_vertices])
            np.add.at(rhs, contour_vertices,
                      settings.contour_weight * (contour_points - fitted[contour_vertices]))
            displacement = np.zeros((count, 3))
            displacement[index] = solver.solve(rhs[index])
    return Registration(fitted + displacement, paired)


def deformation_gradients(before: np.ndarray, after: np.ndarray,
                          triangles: np.ndarray) -> np.ndarray:
    """(N, 3, 3) per vertex, the linear map taking the mesh ``before`` to ``after`` near it: the
    area-weighted mean over its triangles of [e1' e2' n'] [e1 e2 n]^-1 (deformation transfer,
    Sumner and Popovic 2004; n = e1 x e2 / sqrt|e1 x e2|, so that n scales like the edges).
    Vertices of no triangle get the identity."""

    def frame(points):
        e1 = points[triangles[:, 1]] - points[triangles[:, 0]]
        e2 = points[triangles[:, 2]] - points[triangles[:, 0]]
        cross = np.cross(e1, e2)
        area = np.linalg.norm(cross, axis=1)
        normal = cross / np.sqrt(np.maximum(area, 1e-300))[:, None]
        return np.stack([e1, e2, normal], axis=2), area  # columns

    frame_before, area = frame(before)
    frame_after, _ = frame(after)
    good = area > 1e-12 * max(float(area.max()), 1e-300)
    per_triangle = np.zeros((len(triangles), 3, 3))
    per_triangle[good] = frame_after[good] @ np.linalg.inv(frame_before[good])
    weight = np.where(good, area, 0.0)
    out = np.zeros((len(before), 3, 3))
    total = np.zeros(len(before))
    for k in range(3):
        np.add.at(out, triangles[:, k], weight[:, None, None] * per_triangle)
        np.add.at(total, triangles[:, k], weight)
    have = total > 0
    out[have] /= total[have, None, None]
    out[~have] = np.eye(3)
    return out


def rotations(gradients: np.ndarray) -> np.ndarray:
    """(N, 3, 3) the rotation part of each linear map (polar decomposition, by SVD)."""
    u, _, vt = np.linalg.svd(gradients)
    flip = np.linalg.det(u @ vt) < 0
    u[flip, :, -1] *= -1
    return u @ vt


def arc_length_pairs(source_points: np.ndarray, source_path: np.ndarray,
                     target_points: np.ndarray,
                     target_path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each vertex of a source path (an ordered (k,) vertex list) with the point of the target
    path at the same share of its length: (source vertices (k,), target points (k, 3)).

    The two paths run between the same two corners (the lid or lip corners), so equal shares of
    length are the same place on two different people's lids where the closest point is not:
    closest points only pull along the normal, and what is left between people is tangential.
    """
    if len(source_path) < 2 or len(target_path) < 2:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))

    def shares(points):
        steps = np.linalg.norm(np.diff(points, axis=0), axis=1)
        total = np.concatenate([[0.0], np.cumsum(steps)])
        return total / max(total[-1], 1e-300)

    source_share = shares(source_points[source_path])
    target_line = target_points[target_path]
    target_share = shares(target_line)
    matched = np.stack([np.interp(source_share, target_share, target_line[:, k])
                        for k in range(3)], axis=1)
    return np.asarray(source_path, dtype=np.int64), matched
