"""Dense registration of the fitted source onto the target, after the RBF fit (beyond the paper).

G matches the ~60 feature points and is smooth in between, so between two people the cheeks,
nose sides and lids of G(source) lie where the smooth morph puts them, not where the target's
are (FINDINGS.md, 7: target vertices bound 0.3-0.4 cm from where they belong). This stage moves
every fitted source vertex the rest of the way onto the target surface, so the target can bind
to the registered source instead.

The method is non-rigid ICP (Amberg, Romdhani and Vetter, CVPR 2007) on a coarse embedded
deformation graph (Sumner, Schmid and Pauly, SIGGRAPH 2007): the unknown is one displacement per
graph node (a few hundred nodes, ~0.2 ENS0 apart), each vertex moving by the weighted mean of its
four nearest nodes'. It minimises

    sum_i (n_i . (x_i + u_i - c_i))^2 + s |x_i + u_i - c_i|^2
        + alpha |L U|^2  +  beta sum_f |x_f + u_f - t_f|^2

with x the fitted source, c_i the nearest allowed target vertex of x_i + u_i and n_i its normal
(point-to-plane: a vertex may slide along the surface, and the smooth graph decides where; with
point-to-point pairs every vertex is held where G dropped it, and what G gets wrong between
people is tangential), s a weak pull to c_i, L the node graph's uniform Laplacian, t_f the
target's feature points. Stiffness alpha runs from high to low; the landmark weight beta decays
with it (weak: a detector's or a person's points are off by a vertex ring or two, and strong
weights lock that error in). Pairs are rejected by distance, by the angle between the normals and
on the target's boundary. Upper-lip (lid) source vertices only pair with upper-lip target
vertices, and lower with lower (regions.side_labels), and no node moves a vertex of the other
side. One sparse Cholesky factorisation (cholespy) at the schedule's middle stiffness
preconditions conjugate gradients for every solve (each changes the pairs, the normals and the
stiffness a little): 5-20 steps a solve instead of a factorisation each.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from scipy.spatial import cKDTree

from ..geometry import boundary_vertices, face_normals, vertex_normals
from .project import _allowed_groups
from .raycast import Surface


@dataclass(frozen=True)
class RegisterSettings:
    """stiffness: alpha per level, high to low; landmark_weight: beta at the first level, scaled
    with alpha/alpha_0 after; max_distance: pairs farther than this (scene units) are rejected;
    max_angle: pairs whose normals differ by more (degrees) are rejected; spacing: between the
    graph's nodes (scene units); point_to_plane: False pulls each vertex to its pair's point;
    tangent_weight: s, the pull to the pair's point beside the plane; tolerance and max_cg: of
    each conjugate-gradient solve."""

    stiffness: tuple[float, ...] = (100.0, 30.0, 10.0, 3.0)
    iterations: int = 3
    landmark_weight: float = 1.0
    max_distance: float = 1.0
    max_angle: float = 60.0
    contour_weight: float = 0.0
    point_to_plane: bool = True
    spacing: float = 1.0
    tangent_weight: float = 0.1
    tolerance: float = 1e-6
    max_cg: int = 400


@dataclass(frozen=True)
class Registration:
    """points: (N, 3) the registered source (unused vertices as fitted); paired: (N,) bool, the
    vertices paired in the last iteration."""

    points: np.ndarray
    paired: np.ndarray


def _laplacian(edges: np.ndarray, count: int) -> scipy.sparse.csr_matrix:
    """(count, count) uniform graph Laplacian I - D^-1 A of the (E, 2) edges (rows of isolated
    vertices are zero)."""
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
        rhs = np.asarray(rhs, dtype=np.float64)
        out = np.zeros_like(rhs)
        self._solver.solve(np.ascontiguousarray(rhs, dtype=np.float64), out)
        return out


def _vertex_pairs(target: Surface, allowed: np.ndarray | None,
                  cache: dict) -> tuple[np.ndarray, cKDTree]:
    """(target vertices of the allowed triangles, a KD-tree of them), kept per subset."""
    key = b"all" if allowed is None else np.packbits(allowed).tobytes()
    if key not in cache:
        triangles = target.triangles if allowed is None else target.triangles[allowed]
        vertices = np.unique(triangles)
        cache[key] = (vertices, cKDTree(target.points[vertices]))
    return cache[key]


@dataclass(frozen=True)
class Graph:
    """A coarse deformation graph (Sumner, Schmid and Pauly, "Embedded deformation", 2007, with
    a displacement per node): nodes (K,) source vertex indices; weights (N, K) sparse, each
    vertex's displacement the weighted mean of its nodes'; bending (K, K) of the node graph."""

    nodes: np.ndarray
    weights: scipy.sparse.csr_matrix
    bending: scipy.sparse.csr_matrix


def deformation_graph(points: np.ndarray, used: np.ndarray, spacing: float,
                      labels: list[np.ndarray], neighbours: int = 4) -> Graph:
    """Nodes about ``spacing`` apart among the used vertices, each vertex tied to its
    ``neighbours`` nearest nodes with Sumner's weights (1 - d / d_max)^2; two nodes that share a
    vertex are neighbours in the graph. A node labelled on one side of an opening
    (regions.side_labels) never moves a vertex of the other side: the lips are 0.8 mm apart on
    ICT, far closer than the nodes, and must move apart."""
    candidates = np.flatnonzero(used)
    # a greedy Poisson-disc pick (a vertex becomes a node unless one within ``spacing`` already
    # is), over one vertex per cell of a grid of ``spacing`` / 3 (fewer candidates, the same
    # nodes to within a third of the spacing; deterministic)
    cell = np.floor(points[candidates] * (3.0 / spacing))
    _, first = np.unique(cell, axis=0, return_index=True)
    pool = candidates[np.sort(first)]
    tree = cKDTree(points[pool])
    taken = np.zeros(len(pool), dtype=bool)
    blocked = np.zeros(len(pool), dtype=bool)
    for k, near in enumerate(tree.query_ball_point(points[pool], spacing)):
        if not blocked[k]:
            taken[k] = True
            blocked[near] = True
    candidates_all = candidates
    nodes = pool[taken]
    candidates = candidates_all
    node_tree = cKDTree(points[nodes])
    want = min(neighbours + 1 + 4, len(nodes))
    distance, nearest = node_tree.query(points[candidates], k=want)
    distance, nearest = distance.reshape(len(candidates), want), nearest.reshape(len(candidates),
                                                                                 want)
    ok = np.ones_like(nearest, dtype=bool)
    for side in labels:
        own, theirs = side[candidates][:, None], side[nodes][nearest]
        ok &= ~((own * theirs) < 0)
    # keep the first ``neighbours + 1`` allowed; the last of them sets d_max
    rank = np.cumsum(ok, axis=1)
    keep = ok & (rank <= neighbours + 1)
    d_max = np.where(keep & (rank == neighbours + 1), distance, 0.0).max(axis=1)
    d_max = np.where(d_max > 0, d_max, np.where(keep, distance, 0).max(axis=1) * 1.5 + 1e-12)
    keep &= rank <= neighbours
    weight = np.where(keep, (1.0 - distance / d_max[:, None]) ** 2, 0.0)
    weight /= np.maximum(weight.sum(axis=1, keepdims=True), 1e-300)
    rows = np.repeat(candidates, want).reshape(len(candidates), want)
    weights = scipy.sparse.csr_matrix((weight[keep], (rows[keep], nearest[keep])),
                                      shape=(len(points), len(nodes)))
    # node edges: two nodes that share a vertex
    pairs = [np.zeros((0, 2), dtype=np.int64)]
    for a in range(min(neighbours, want)):
        for b in range(a + 1, min(neighbours, want)):
            both = keep[:, a] & keep[:, b]
            pairs.append(np.stack([nearest[both, a], nearest[both, b]], axis=1))
    laplacian = _laplacian(np.concatenate(pairs), len(nodes))
    return Graph(nodes, weights, (laplacian.T @ laplacian).tocsr())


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
    graph = deformation_graph(fitted, used, settings.spacing,
                              [labels for labels, _ in side_constraints])
    weights = graph.weights
    nodes = len(graph.nodes)
    weights3 = scipy.sparse.kron(weights, scipy.sparse.identity(3), format="csr")
    bending3 = scipy.sparse.kron(graph.bending, scipy.sparse.identity(3), format="csr")
    # the node graph's bending stands for the vertices' (count / nodes of them per node)
    scale = used.sum() / nodes
    source_boundary = boundary_vertices(triangles, count)
    target_boundary = boundary_vertices(target.triangles, len(target.points))
    target_normals = vertex_normals(target.points, target.triangles)
    trees: dict = {}
    groups = [(vertices[used[vertices] & ~source_boundary[vertices]],
               *_vertex_pairs(target, allowed, trees))
              for allowed, vertices in _allowed_groups(target.triangles, side_constraints, count)]
    groups = [group for group in groups if len(group[0])]
    # vertex normals as one sparse product (vertex x triangle incidence)
    incidence = scipy.sparse.csr_matrix(
        (np.ones(3 * len(triangles)), (triangles.T.reshape(-1),
                                       np.tile(np.arange(len(triangles)), 3))),
        shape=(count, len(triangles)))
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
    eye = np.eye(3)
    node_weights = weights.T.tocsr()
    solution = np.zeros(3 * nodes)
    factor = None
    for alpha in settings.stiffness:
        beta = settings.landmark_weight * alpha / alpha0
        for _ in range(settings.iterations):
            current = fitted + displacement
            goal = current.copy()
            normals = np.asarray(incidence @ face_normals(current, triangles))
            normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
            paired = np.zeros(count, dtype=bool)
            goal_normal = np.zeros((count, 3))
            for vertices, pool, tree in groups:
                distance, nearest = tree.query(current[vertices])
                hit = pool[nearest]
                facing = np.einsum("ij,ij->i", normals[vertices], target_normals[hit])
                good = ((distance <= settings.max_distance) & (facing >= cos_limit)
                        & ~target_boundary[hit])
                goal[vertices[good]] = target.points[hit[good]]
                goal_normal[vertices[good]] = target_normals[hit[good]]
                paired[vertices[good]] = True
            # data term per vertex, a 3x3 block: the plane through its target vertex (free to
            # slide along it), plus a weak pull to that vertex
            if settings.point_to_plane:
                blocks = (goal_normal[:, :, None] * goal_normal[:, None, :]
                          + settings.tangent_weight * eye) * paired[:, None, None]
            else:
                blocks = eye * paired[:, None, None]
            rhs = np.einsum("nij,nj->ni", blocks, goal - fitted)
            blocks = blocks + (beta * landmark_mask + contour_mask)[:, None, None] * eye
            rhs[landmark_vertices] += beta * (landmark_points - fitted[landmark_vertices])
            np.add.at(rhs, contour_vertices,
                      settings.contour_weight * (contour_points - fitted[contour_vertices]))
            # W'DW node block by node block: entry (3k + a, 3l + b) = sum_i w_ik w_il D_i[a, b]
            # (nine K x K products; the 3N x 3N block-diagonal product cost ~5x more)
            rows, cols, values = [], [], []
            for i in range(3):
                for j in range(3):
                    part = (node_weights @ weights.multiply(blocks[:, i, j][:, None])).tocoo()
                    rows.append(3 * part.row + i)
                    cols.append(3 * part.col + j)
                    values.append(part.data)
            data = scipy.sparse.csr_matrix((np.concatenate(values), (np.concatenate(rows),
                                            np.concatenate(cols))), shape=(3 * nodes,) * 2)
            matrix = (data + alpha * scale * bending3).tocsr()
            right = weights3.T @ rhs.reshape(-1)
            if factor is None:
                # One factorisation for the whole schedule, at its middle stiffness: the
                # iterations change the pairs, the normals and the stiffness, and conjugate
                # gradients preconditioned by it finish each solve in a few dozen steps
                # (a factorisation costs as much as ~100 of them).
                middle = np.sqrt(settings.stiffness[0] * settings.stiffness[-1])
                factor = _Cholesky((matrix + (middle - alpha) * scale * bending3).tocsr())
            solution, _ = scipy.sparse.linalg.cg(
                matrix, right, x0=solution, rtol=settings.tolerance, maxiter=settings.max_cg,
                M=scipy.sparse.linalg.LinearOperator(matrix.shape, matvec=factor.solve))
            displacement = np.asarray(weights3 @ solution).reshape(count, 3)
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


def _monomials(points: np.ndarray, degree: int) -> tuple[np.ndarray, np.ndarray]:
    """(values (N, P), gradients (N, P, 3)) of every monomial x^a y^b z^c with a + b + c <=
    ``degree``, ordered by total degree (1, x, y, z first)."""
    powers = np.array(sorted(((a, b, c) for a in range(degree + 1)
                              for b in range(degree + 1 - a) for c in range(degree + 1 - a - b)),
                             key=lambda p: (sum(p), [-q for q in p])))
    values = (points[:, None, :] ** powers[None]).prod(axis=2)
    gradients = np.zeros(values.shape + (3,))
    for k in range(3):
        lowered = powers.copy()
        lowered[:, k] = np.maximum(lowered[:, k] - 1, 0)
        gradients[:, :, k] = powers[None, :, k] * (points[:, None, :] ** lowered[None]).prod(axis=2)
    return values, gradients


@dataclass(frozen=True)
class SmoothMap:
    """A cubic polynomial map from the source onto its registration (or onto G(source)): the
    target as a smooth deformation of the source, as far as one explains it. residual: the RMS
    distance it leaves over the skin (scene units)."""

    coefficients: np.ndarray
    centre: np.ndarray
    scale: float
    degree: int
    residual: float

    def jacobian(self, points: np.ndarray) -> np.ndarray:
        """(N, 3, 3) the map's derivative at each point."""
        _, gradients = _monomials((points - self.centre) / self.scale, self.degree)
        return np.einsum("npk,pj->njk", gradients, self.coefficients) / self.scale


def smooth_map(source: np.ndarray, moved: np.ndarray, triangles: np.ndarray,
               degree: int = 3) -> SmoothMap:
    """Least-squares polynomial map (``degree``) of the skin vertices (those of ``triangles``)
    of ``source`` onto ``moved``, in coordinates centred and scaled to the skin's half extent.
    A faint ridge towards the identity settles directions the skin does not span (a flat patch
    has no depth to fit a z-derivative on) and leaves everything else as fitted."""
    used = np.unique(triangles)
    centre = source[used].mean(axis=0)
    scale = float(np.ptp(source[used], axis=0).max()) / 2 or 1.0
    values, _ = _monomials((source[used] - centre) / scale, degree)
    identity = np.zeros((values.shape[1], 3))
    identity[0] = centre
    identity[[1, 2, 3], [0, 1, 2]] = scale  # the monomials x, y, z
    normal = values.T @ values
    ridge = 1e-12 * np.trace(normal) / len(normal)
    coefficients = identity + np.linalg.solve(normal + ridge * np.eye(len(normal)),
                                              values.T @ (moved[used] - values @ identity))
    residual = float(np.sqrt(np.mean(np.sum((values @ coefficients - moved[used]) ** 2,
                                            axis=1))))
    return SmoothMap(coefficients, centre, scale, degree, residual)
