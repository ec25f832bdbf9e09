"""Fitting the source face onto the target (paper, sections 5.2 and 5.3).

Three stages, each re-solving G from the *neutral* source with all correspondences so far:
1. the feature points alone (then, beyond the paper, sliding each target feature point over its
   vertex's one-ring: ``slide_feature_points``);
2. plus every source eye/lip contour vertex, paired with the nearest point of the target's
   matching contour (upper with upper, lower with lower);
3. refinement: rays of fixed length along the normals of the fitted source's movable vertices
   find the target surface; the worst pairs are added, round after round, until none is added.

Stage 3 can hurt (FINDINGS.md, pitfall 2: tiny radii between close centres make G oscillate just
off the surface). ``min_spacing`` keeps new centres apart and ``max_rounds`` bounds the cost; both
are config knobs, and the report records how many centres each stage ended with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..errors import CloningError
from ..geometry import vertex_normals
from .contours import Opening
from .raycast import Surface, closest_on_triangles
from .rbf import HardyRBF, fit_hardy_rbf
from .regions import forbidden_triangles


@dataclass(frozen=True)
class RefineSettings:
    """Absolute lengths: ray_length in target units, min_spacing in source units."""

    enabled: bool = True
    pairs_per_round: int = 125
    max_rounds: int = 20
    ray_length: float = 1.0
    min_spacing: float = 0.0
    tolerance: float = 0.0
    smoothing: float = 0.0
    outlier_scale: float = 0.0  # as the feature-point fit's (rbf.py), so a round keeps it


@dataclass
class Correspondences:
    """Source vertex -> target point, kept by kind so refinement never moves a feature point."""

    fixed: dict[int, np.ndarray] = field(default_factory=dict)
    refined: dict[int, np.ndarray] = field(default_factory=dict)

    def arrays(self, source_points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        merged = {**self.refined, **self.fixed}
        index = np.fromiter(merged, dtype=np.int64, count=len(merged))
        targets = np.array([merged[i] for i in index]).reshape(-1, 3)
        return index, source_points[index], targets

    def __len__(self) -> int:
        return len({**self.refined, **self.fixed})


def solve(source_points: np.ndarray, pairs: Correspondences,
          smoothing: float = 0.0, outlier_scale: float = 0.0) -> HardyRBF:
    _, centres, targets = pairs.arrays(source_points)
    return fit_hardy_rbf(centres, targets, smoothing=smoothing, outlier_scale=outlier_scale)


def vertex_fans(triangles: np.ndarray, vertices: np.ndarray) -> list[np.ndarray]:
    """The triangles around each of ``vertices`` (its one-ring), as index arrays."""
    rows, corner = np.nonzero(np.isin(triangles, vertices))
    owner = triangles[rows, corner]
    order = np.argsort(owner, kind="stable")
    rows, owner = rows[order], owner[order]
    starts = np.searchsorted(owner, vertices)
    ends = np.searchsorted(owner, vertices, side="right")
    return [rows[a:b] for a, b in zip(starts, ends)]


def closest_on_fans(queries: np.ndarray, points: np.ndarray, triangles: np.ndarray,
                    vertices: np.ndarray, fans: list[np.ndarray]) -> np.ndarray:
    """(k, 3) nearest point to each query on the one-ring of its own vertex (the vertex itself
    when it has no triangles)."""
    out = points[vertices].copy()
    owner = np.repeat(np.arange(len(fans)), [len(f) for f in fans])
    if len(owner) == 0:
        return out
    where = closest_on_triangles(points[triangles[np.concatenate(fans)]], queries[owner])
    distance = np.linalg.norm(where - queries[owner], axis=1)
    # per query, its fan's nearest point: sort by (owner, distance), take each owner's first
    order = np.lexsort((distance, owner))
    first = order[np.concatenate([[True], owner[order][1:] != owner[order][:-1]])]
    out[owner[first]] = where[first]
    return out


@dataclass(frozen=True)
class Slide:
    """The outcome of slide_feature_points: G, the rounds that moved a point (each re-solved G),
    and the largest move of the last round looked at (target units)."""

    rbf: HardyRBF
    rounds: int
    last_move: float


def slide_feature_points(rbf: HardyRBF, pairs: Correspondences, source_points: np.ndarray,
                         target_points: np.ndarray, target_triangles: np.ndarray, *,
                         source_vertices: np.ndarray, target_vertices: np.ndarray,
                         smoothing: float, max_rounds: int, tolerance: float,
                         outlier_scale: float = 0.0) -> Slide:
    """Let each target feature point slide over the triangles around its vertex (beyond the paper).

    A feature point given as a vertex index is only known to within the vertex's one-ring: on a
    coarse target the vertex nearest the true point can be half an edge off, and G bends to
    reach it (docs/decisions/004). Each round moves every target point to the place on its
    one-ring nearest where the smoothed G puts its source point (updating ``pairs.fixed`` in
    place) and re-solves. It ends when no point would move more than ``tolerance`` or after
    ``max_rounds``; on real faces the moves shrink slowly and the budget is what usually ends it,
    so ``max_rounds`` is a setting of the result, not only of the cost. Self- and affine clones
    are fixed points (G meets every vertex exactly): no round moves anything and they stay exact.
    """
    if len(set(source_vertices.tolist())) != len(source_vertices):
        raise CloningError("two feature points share a source vertex; each must be its own vertex")
    fans = vertex_fans(target_triangles, target_vertices)
    rounds, moved = 0, 0.0
    while rounds < max_rounds:
        slid = closest_on_fans(rbf(source_points[source_vertices]), target_points,
                               target_triangles, target_vertices, fans)
        before = np.array([pairs.fixed[int(v)] for v in source_vertices])
        moved = float(np.linalg.norm(slid - before, axis=1).max())
        if moved <= tolerance:
            break
        pairs.fixed.update(zip(source_vertices.tolist(), slid))
        rbf = solve(source_points, pairs, smoothing, outlier_scale)
        rounds += 1
    return Slide(rbf, rounds, moved)


def closest_on_polyline(queries: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """(q, 3) nearest point to each query on the open polyline through (k, 3) points."""
    a, b = polyline[:-1], polyline[1:]
    ab = b - a
    length2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    t = np.einsum("qij,ij->qi", queries[:, None, :] - a[None], ab) / length2
    t = np.clip(t, 0.0, 1.0)
    candidates = a[None] + t[..., None] * ab[None]
    distance = np.linalg.norm(candidates - queries[:, None, :], axis=2)
    return candidates[np.arange(len(queries)), distance.argmin(axis=1)]


def thinned(points: np.ndarray, path: np.ndarray, spacing: float) -> np.ndarray:
    """The interior vertices of ``path`` at least ``spacing`` apart along it (the first kept)."""
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points[path], axis=0),
                                                            axis=1))])
    kept, last = [], -np.inf
    for vertex, s in zip(path[1:-1], along[1:-1]):
        if s - last >= spacing:
            kept.append(vertex)
            last = s
    return np.array(kept, dtype=np.int64)


def contour_pairs(rbf: HardyRBF, source_points: np.ndarray, source_openings: dict[str, Opening],
                  target_points: np.ndarray, target_openings: dict[str, Opening],
                  skip: set[int], spacing: float = 0.0) -> dict[int, np.ndarray]:
    """Source contour vertex -> nearest point on the target's matching contour (section 5.2).

    The nearest point is sought from G(source vertex), the first fit's guess of where the vertex
    belongs, so each source contour vertex slides to its own place along the target's contour.
    """
    pairs: dict[int, np.ndarray] = {}
    for name, opening in source_openings.items():
        for side in ("upper", "lower"):
            path = thinned(source_points, getattr(opening, side), spacing)
            path = np.array([v for v in path if v not in skip], dtype=np.int64)
            if len(path) == 0:
                continue
            target_path = target_points[getattr(target_openings[name], side)]
            nearest = closest_on_polyline(rbf(source_points[path]), target_path)
            pairs.update(zip(path.tolist(), nearest))
    return pairs


def refine(rbf: HardyRBF, pairs: Correspondences, source_points: np.ndarray,
           source_triangles: np.ndarray, movable: np.ndarray, target: Surface,
           settings: RefineSettings, source_labels: list[np.ndarray],
           target_labels: list[np.ndarray], progress=None) -> tuple[HardyRBF, int]:
    """Section 5.3's loop; returns the final G and the number of rounds that added pairs."""
    if not settings.enabled or len(movable) == 0:
        return rbf, 0
    rounds = 0
    forbidden_by_side = [(labels, {side: forbidden_triangles(target.triangles, t_labels, side)
                                   for side in (1, -1)})
                         for labels, t_labels in zip(source_labels, target_labels)]
    for _ in range(settings.max_rounds):
        fitted = rbf(source_points)
        normals = vertex_normals(fitted, source_triangles)[movable]
        hits = target.cast_both_ways(fitted[movable], normals, settings.ray_length)
        ok = hits.triangle >= 0
        for labels, forbidden in forbidden_by_side:
            for side in (1, -1):
                on_side = labels[movable] == side
                ok[on_side & ok] &= ~forbidden[side][hits.triangle[on_side & ok]]
        ok &= hits.distance > settings.tolerance
        # A vertex already on the target needs no pair, whatever its ray found: a ray that slips
        # between the triangles meeting at a vertex hits some other surface further on.
        off = np.flatnonzero(ok)
        if len(off):
            # Four candidate triangles instead of 16: a trade measured, not a guarantee. Too few
            # can only make the distance too large, calling a vertex that lies on the target off
            # it (and giving it a pair it does not need); on the benchmark cases four give the
            # same pairs as sixteen, the ICT self-clone test pins "no pair", and the loop runs
            # 1.3x faster.
            near = target.closest(fitted[movable[off]], candidates=4)
            ok[off] = near.distance > settings.tolerance
        candidates = np.flatnonzero(ok)
        candidates = candidates[np.argsort(-hits.distance[candidates], kind="stable")]
        added = _add_worst(pairs, movable, candidates, hits.point, source_points, settings)
        if added == 0:
            break
        rounds += 1
        rbf = solve(source_points, pairs, settings.smoothing, settings.outlier_scale)
        if progress is not None:
            progress(rounds, len(pairs))
    return rbf, rounds


def _add_worst(pairs: Correspondences, movable: np.ndarray, candidates: np.ndarray,
               hit_points: np.ndarray, source_points: np.ndarray,
               settings: RefineSettings) -> int:
    """Take up to pairs_per_round candidates (worst first); returns how many are new.

    A new centre must lie ``min_spacing`` from every centre of the last solve and from every
    centre taken before it this round. Both tests are done with KD-trees (one query for all
    candidates, one ball per centre taken), not per candidate against a growing list: that
    loop was 40 % of the refinement's time.
    """
    vertices = movable[candidates]
    positions = source_points[vertices]
    spaced = settings.min_spacing > 0 and len(candidates) > 0
    if spaced:
        _, centres, _ = pairs.arrays(source_points)
        clear = cKDTree(centres).query(positions)[0] >= settings.min_spacing
        nearby = cKDTree(positions)
    added = taken = 0
    for k, c in enumerate(candidates):
        if taken >= settings.pairs_per_round:
            break
        vertex = int(vertices[k])
        if vertex in pairs.fixed:
            continue
        if vertex in pairs.refined:
            pairs.refined[vertex] = hit_points[c]  # update a pair already present
            taken += 1
            continue
        if spaced:
            if not clear[k]:
                continue
            # candidates strictly closer than min_spacing to this new centre are out
            ball = nearby.query_ball_point(positions[k], settings.min_spacing)
            ball = np.array(ball, dtype=np.int64)
            ball = ball[np.linalg.norm(positions[ball] - positions[k], axis=1)
                        < settings.min_spacing]
            clear[ball] = False
        pairs.refined[vertex] = hit_points[c]
        taken += 1
        added += 1
    return added
