"""The whole method on plain arrays: fit G, project the target, transfer every shape.

This is the numerical core's one entry point. It knows nothing of files: the pipeline reads the
faces, hands points, triangles and feature points here, and writes what comes back.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import connected_components

from ..errors import CloningError, LandmarkError
from ..geometry import face_normals, row_lengths, vertex_normals
from ..mpeg4.fapu import Fapu, compute_fapu
from . import contact, interior
from . import fit as fitting
from .contours import MOUTH, MeshGraph, Opening, find_openings
from .follow import bind_to_skin
from .project import Projection, project
from .raycast import Surface
from .rbf import HardyRBF
from .regions import hole_arcs, side_labels
from .register import (
    RegisterSettings,
    arc_length_pairs,
    deformation_gradients,
    register,
    rotations,
    smooth_map,
)
from .rigid import fit_affine, fit_rigid, transfer_part
from .source_cache import SourceCache, once, parts_key
from .transfer import Transfer

Progress = Callable[[str, int, int], None]

# Feature points have stopped sliding when none moves more than this (x the target's ENS0).
_SLIDE_TOLERANCE = 1e-4
# A source vertex a shape moves by less than this (x the source's ENS0; 0.5 mm on ICT) is
# carried by G's derivative instead of G itself. Measured on the benchmark cases: 40 % of the
# per-shape time saved, every delta within 5e-5 of its shape's largest of the exact value;
# affine maps (self- and affine clones) are exact either way.
_LINEAR_BELOW = 0.01


@dataclass(frozen=True)
class Face:
    """One face for the core. parts: rigid part name -> vertex indices (not cloned as skin)."""

    points: np.ndarray
    triangles: np.ndarray
    landmarks: dict[str, int]
    parts: dict[str, np.ndarray] = field(default_factory=dict)
    label: str = "face"


@dataclass(frozen=True)
class CloneSettings:
    """Lengths relative to ENS0 (eye-nose separation): of the source for what is measured on the
    source, of the target for rays cast in target space."""

    moving_threshold: float = 0.001
    ray_length: float = 0.3125
    refine: bool = False
    pairs_per_round: int = 125
    max_rounds: int = 20
    min_spacing: float = 0.3
    projection_ray_length: float | None = None
    normal_offsets: bool = False
    contour_pairs: bool = False
    smoothing: float = 2.0
    contour_walk: str = "geodesic"
    contour_spacing: float = 0.0
    slide_rounds: int = 20
    projection_closest_ratio: float = 3.0
    # Dense registration after the fit (register.py, docs/decisions/005); stiffness high to low,
    # landmark weight at the first level, pairs farther than max_distance x target ENS0 dropped,
    # the deformation graph's nodes register_spacing x target ENS0 apart (G(source) is in the
    # target's space and units).
    register: bool = True
    register_stiffness: tuple[float, ...] = (100.0, 30.0, 10.0, 3.0)
    register_iterations: int = 3
    register_landmark_weight: float = 1.0
    register_max_distance: float = 0.3
    register_contour_weight: float = 0.0
    register_spacing: float = 0.2
    # then a finer graph (0 = none), at its own stiffness levels, where the target is fine enough
    register_fine_spacing: float = 0.14
    register_fine_stiffness: tuple[float, ...] = (3.0, 1.0)
    # How motion is carried (docs/decisions/006): "morph" (through G, the paper), "registered"
    # (G composed with the registration's local linear map), "rotation" (the source delta turned
    # into G's local frame, its length kept), "smooth" (through the Jacobian of a cubic
    # polynomial map from the source onto its registration), "auto" (smooth where that map
    # explains the registration to within auto_residual x target ENS0 RMS, else rotation).
    transport: str = "auto"
    auto_residual: float = 0.01
    # Vertices with no honest counterpart on the source (cloning/interior.py), x target ENS0.
    interior: bool = True
    interior_max_distance: float = 0.25
    interior_fade: float = 1.0
    interior_width: float = 0.1
    # Openings the source closes are closed by the same fraction on the target (contact.py).
    contact: bool = True
    # The target's inner-lip corners (2.4/2.5) the lip contours run between: "points", its own
    # feature points; "fit", the target vertex nearest where the fitted G puts the source's
    # corners (_corners_from_fit; a run uses it for a detected target, decision 017).
    mouth_corners: str = "points"
    # Feature points G misses by over this x the median miss weigh less in its fit (rbf.py's
    # outlier_scale; 0 = all alike; a run sets it for detected points, decision 017). The
    # dense registration still takes every feature point at its landmark weight.
    outlier_scale: float = 0.0


@dataclass(frozen=True)
class PartPair:
    """A target part that is not skin. role: ``rigid`` (one transform per shape, fitted on the
    source part of the same name, ``motion`` rigid/affine; without one, each connected piece
    rigidly follows the cloned motion around it, cloning/interior.py), ``follow`` (carried by
    the cloned target skin, cloning/follow.py) or ``static`` (exactly still)."""

    name: str
    motion: str = "rigid"
    role: str = "rigid"


@dataclass
class CloneResult:
    deltas: dict[str, np.ndarray]
    rbf: HardyRBF
    projection: Projection
    report: dict
    warnings: list[str]


def _skin(face: Face, warnings: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """(skin vertex mask, skin triangles): everything not in a rigid part, minus zero-area
    triangles (they have no normal and no barycentric coordinates)."""
    mask = np.ones(len(face.points), dtype=bool)
    for indices in face.parts.values():
        mask[indices] = False
    triangles = face.triangles[mask[face.triangles].all(axis=1)]
    area2 = np.linalg.norm(face_normals(face.points, triangles), axis=1)
    scale = np.ptp(face.points, axis=0).max() if len(face.points) else 1.0
    degenerate = area2 <= 1e-12 * scale * scale
    if degenerate.all():
        raise CloningError(f"{face.label}: every skin triangle has zero area")
    if degenerate.any():
        warnings.append(f"{face.label}: {int(degenerate.sum())} zero-area triangles ignored")
    return mask, triangles[~degenerate]


def _movable(shapes: Sequence[tuple[str, np.ndarray]], threshold: float,
             skin: np.ndarray) -> np.ndarray:
    """The skin vertices some shape moves by more than ``threshold`` (refinement's rays)."""
    mask = np.zeros(len(skin), dtype=bool)
    for _, deltas in shapes:
        mask |= row_lengths(deltas) > threshold
    return np.flatnonzero(mask & skin)


def _fapu(face: Face, warnings: list[str]) -> Fapu:
    fapu, notes = compute_fapu({k: face.points[v] for k, v in face.landmarks.items()})
    warnings.extend(f"{face.label}: {n}" for n in notes)
    return fapu


def _snap(points: np.ndarray, quantum: float) -> np.ndarray:
    return np.round(points / quantum) * quantum


def _distinct_vertices(face: Face, fdps: Sequence[str]) -> None:
    """The pipeline's landmark files are checked for this; plain-array callers are checked here:
    two feature points on one vertex would silently become one correspondence."""
    seen: dict[int, str] = {}
    for fdp in fdps:
        vertex = face.landmarks[fdp]
        if vertex in seen:
            raise LandmarkError(f"{face.label}: feature points {seen[vertex]} and {fdp} are both "
                                f"vertex {vertex}; each must be its own vertex")
        seen[vertex] = fdp


def _corners_from_fit(rbf: HardyRBF, source: Face, target: Face, target_skin: np.ndarray,
                      target_graph: MeshGraph, fitted: Sequence[str], reach: float,
                      warnings: list[str]) -> dict[str, int]:
    """The target's landmarks with its inner-lip corners moved to the skin vertex nearest where
    the fit puts the source's corners.

    Why: the lip contours run between the corners, and the upper/lower labels that keep each lip
    on its own side (regions.side_labels) follow them. Two detections put a corner, deep in its
    fold, 1-3 % of the eye-corner distance apart, and the labels near it then disagree between
    the faces: with points detected on both faces, labelling from the known points instead cut
    the warp case's motion error from 1.41 to 1.15 % (decision 017). G, fitted smoothly on all
    the points, predicts the target's corner from its neighbours as the source sees them.

    A corner moves only within ``reach`` of where it was, over the skin connected to it, to a
    vertex no other feature point holds; one on a mesh boundary (the edge of an open mouth) stays
    on that boundary loop, so the mouth is still found as the hole. Corners not fitted on both
    faces (``fitted``) stay. The interior steps (mouth frames) keep the file's corners.
    """
    landmarks = dict(target.landmarks)
    n = len(target.points)
    boundary = np.zeros(n, dtype=bool)
    edges = target_graph.boundary_edges
    boundary[np.unique(edges)] = True
    _, piece = connected_components(target_graph.weighted, directed=False)
    loops = connected_components(scipy.sparse.coo_matrix(
        (np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)), directed=False)[1] \
        if len(edges) else np.zeros(n, dtype=np.int64)
    for fdp in MOUTH["corners"]:
        if fdp not in fitted:
            continue
        own = landmarks[fdp]
        allowed = target_skin & (piece == piece[own]) & (
            (boundary & (loops == loops[own])) if boundary[own] else ~boundary)
        allowed &= row_lengths(target.points - target.points[own]) <= reach
        allowed[[v for f, v in landmarks.items() if f != fdp]] = False
        allowed[own] = True  # (its own vertex, even if an unfitted point shares it)
        candidates = np.flatnonzero(allowed)
        goal = rbf(source.points[[source.landmarks[fdp]]])[0]
        distance = row_lengths(target.points[candidates] - goal)
        landmarks[fdp] = int(candidates[np.argmin(distance)])
        if float(np.linalg.norm(goal - target.points[own])) > reach:
            warnings.append(f"{target.label}: the fit puts lip corner {fdp} more than a quarter "
                            f"of the mouth's width from its feature point; the lip contours "
                            f"start at the nearest vertex within that (check the feature points)")
    return landmarks


# Side labels: only a vertex clearly nearer one side takes it (regions.side_labels). Measured on
# ICT onto its 200 % / 50 % remesh (docs/decisions/005): labelled from the walks alone, 64 / 18
# target vertices (most at the mouth corners) carried a label that forbade the source triangle
# they lie on; seeded from the hole too, 45 / 14; with near-ties (0.9) left unlabelled, 6 / 4,
# and the worst vertex error fell from 3.9 to 2.5 % / 3.2 to 0.6 % of the diagonal.
_SIDE_TIE = 0.9


def _labels(graph: MeshGraph, openings: dict[str, Opening], fapu: Fapu) -> list[np.ndarray]:
    """Upper/lower side of each opening, within half the mouth-nose separation of the lips and
    one iris diameter of the lids: far enough to cover lips and lids, not the nose or brows.
    The hole inside an opening seeds its sides too (regions.hole_arcs)."""
    bands = {"mouth": 0.5 * fapu.mns0, "eye_left": fapu.irisd0, "eye_right": fapu.irisd0}
    return [side_labels(graph, openings[name], bands[name], use_hole=True,
                        tie=_SIDE_TIE) for name in openings]


def _line_pairs(source_graph: MeshGraph, source_openings: dict[str, Opening],
                source_points: np.ndarray, target_graph: MeshGraph,
                target_openings: dict[str, Opening], target_points: np.ndarray,
                fapu: Fapu) -> tuple[np.ndarray, np.ndarray]:
    """Lip and lid lines of both faces paired by arc length (register.arc_length_pairs): each
    opening's upper and lower contour, and the upper and lower arcs of the hole inside it
    (regions.hole_arcs, ordered along x: they run from corner to corner)."""
    bands = {"mouth": 0.5 * fapu.mns0, "eye_left": fapu.irisd0, "eye_right": fapu.irisd0}
    vertices, points = [], []
    for name in source_openings:
        lines = []
        for graph, opening in ((source_graph, source_openings[name]),
                               (target_graph, target_openings[name])):
            upper, lower, _ = hole_arcs(graph, opening, bands[name])
            arcs = [a[np.argsort(graph.points[a, 0], kind="stable")] for a in (upper, lower)]
            lines.append([opening.upper, opening.lower, *arcs])
        for source_line, target_line in zip(*lines):
            v, p = arc_length_pairs(source_points, source_line, target_points, target_line)
            vertices.append(v)
            points.append(p)
    return np.concatenate(vertices), np.concatenate(points)


def _interior(target: Face, target_vertices: np.ndarray, normals: np.ndarray,
              fitted_source: np.ndarray, source_triangles: np.ndarray, projection: Projection,
              fapu: Fapu, settings: CloneSettings):
    """(interior target vertices, (honest target vertices, extension weights) or None)."""
    corners = fitted_source[source_triangles[projection.triangle]]
    bound = np.einsum("mk,mkj->mj", projection.barycentric, corners)
    distance = np.linalg.norm(target.points[target_vertices] - bound, axis=1)
    face_normal = face_normals(fitted_source, source_triangles[projection.triangle])
    face_normal /= np.maximum(np.linalg.norm(face_normal, axis=1, keepdims=True), 1e-300)
    cosine = np.einsum("ij,ij->i", normals / np.maximum(
        np.linalg.norm(normals, axis=1, keepdims=True), 1e-300), face_normal)
    if np.median(cosine) < 0:  # the two meshes wind their triangles oppositely
        cosine = -cosine
    good = interior.honest(distance, cosine, settings.interior_max_distance * fapu.ens0)
    if good.all() or not good.any():
        return np.zeros(0, dtype=np.int64), None
    honest_vertices, interior_vertices = target_vertices[good], target_vertices[~good]
    frames = interior.slit_frames(target.points, target.landmarks, mouth_radius=fapu.mw0)
    interior_side, strength = interior.sides(frames, target.points[interior_vertices])
    matrix = interior.extension_weights(
        target.points[interior_vertices], target.points[honest_vertices], interior_side,
        interior.sides(frames, target.points[honest_vertices])[0],
        width=settings.interior_width * fapu.ens0, fade=settings.interior_fade * fapu.ens0,
        strength=strength)
    return interior_vertices, (honest_vertices, matrix)


def _carried_pieces(target: Face, part: str, lenders: np.ndarray, fapu: Fapu,
                    settings: CloneSettings) -> list[tuple[np.ndarray, scipy.sparse.csr_matrix]]:
    """A rigid target part with no source part (teeth the source lacks): its pieces and their
    extension weights over ``lenders`` (the honest skin), each piece on one side of the mouth."""
    vertices = target.parts[part]
    frame = interior.mouth_frame(target.points, target.landmarks, radius=fapu.mw0)
    found = interior.pieces(vertices, target.triangles, len(target.points))
    weights = interior.piece_weights(found, target.points, target.points[lenders], frame,
                                     frame.side(target.points[lenders]),
                                     settings.interior_width * fapu.ens0,
                                     settings.interior_fade * fapu.ens0)
    return list(zip(found, weights))


def clone(source: Face, target: Face, shapes: Sequence[tuple[str, np.ndarray]],
          fit_fdps: Sequence[str], settings: CloneSettings = CloneSettings(),
          parts: Sequence[PartPair] = (), progress: Progress | None = None,
          source_cache: SourceCache | None = None) -> CloneResult:
    """Clone ``shapes`` (name, (N_source, 3) deltas) from ``source`` onto ``target``.

    Returns (N_target, 3) deltas per shape, the fitted morph, the projection and a report with
    the paper's Table 1 columns.
    source_cache : what was worked out from this source alone by an earlier clone (a batch
        worker's, cloning/source_cache.py): reused, with the same result.
    """
    warnings: list[str] = []
    started = time.perf_counter()
    # the source's feature points decide its contours and labels: a batch worker may clone
    # one source with its typed points for one target and detected ones for the next
    source_key = (parts_key(source.parts), tuple(sorted(source.landmarks.items())))

    def source_side(key, make):
        return once(source_cache, source.points, (key, source_key), make, warnings)

    source_fapu = source_side("fapu", lambda w: _fapu(source, w))
    target_fapu = _fapu(target, warnings)
    source_skin, source_triangles = source_side("skin", lambda w: _skin(source, w))
    target_skin, target_triangles = _skin(target, warnings)

    # Stage 1: the feature points on the skin of both faces.
    fdps = [f for f in fit_fdps if f in source.landmarks and f in target.landmarks
            and source_skin[source.landmarks[f]] and target_skin[target.landmarks[f]]]
    if len(fdps) < 4:
        raise LandmarkError(f"only {len(fdps)} feature points lie on the skin of both faces; "
                            "the fit needs at least 4")
    for face in (source, target):
        _distinct_vertices(face, fdps)
    pairs = fitting.Correspondences(fixed={source.landmarks[f]: target.points[target.landmarks[f]]
                                           for f in fdps})
    rbf = fitting.solve(source.points, pairs, settings.smoothing * source_fapu.ens0,
                        settings.outlier_scale)
    slide = fitting.slide_feature_points(
        rbf, pairs, source.points, target.points, target_triangles,
        source_vertices=np.array([source.landmarks[f] for f in fdps]),
        target_vertices=np.array([target.landmarks[f] for f in fdps]),
        smoothing=settings.smoothing * source_fapu.ens0, max_rounds=settings.slide_rounds,
        tolerance=_SLIDE_TOLERANCE * target_fapu.ens0, outlier_scale=settings.outlier_scale)
    rbf = slide.rbf
    stages = {"feature_points": len(pairs)}

    # Stage 2: eye and lip contours.
    # The target's contours and sides are found in the source's frame (the least-squares affine
    # map of the target's feature points onto the source's): the walks then make the same choices
    # on both faces wherever the faces agree, and an affine copy of the source gets exactly the
    # source's contours.
    to_source_frame = fit_affine(target.points[[target.landmarks[f] for f in fdps]],
                                 source.points[[source.landmarks[f] for f in fdps]])
    target_in_source_frame = target.points @ to_source_frame[:3, :3].T + to_source_frame[:3, 3]
    # Both are snapped to a grid of 1e-9 of the face's size, so the round-off of that map never
    # tips a tie between two equally good steps of a walk.
    quantum = 1e-9 * float(np.ptp(source.points, axis=0).max())
    source_graph = source_side("graph", lambda w: MeshGraph(_snap(source.points, quantum),
                                                             source_triangles))
    target_graph = MeshGraph(_snap(target_in_source_frame, quantum), target_triangles)
    source_openings = source_side(
        ("openings", settings.contour_walk),
        lambda w: find_openings(source_graph, source.landmarks, w, source.label,
                                settings.contour_walk))
    target_corners = target.landmarks
    if settings.mouth_corners == "fit":
        target_corners = _corners_from_fit(rbf, source, target, target_skin, target_graph, fdps,
                                           0.25 * target_fapu.mw0, warnings)
    elif settings.mouth_corners != "points":
        raise CloningError(f"cloning.detected_mouth_corners: unknown {settings.mouth_corners!r}; "
                           "one of fit, points")
    target_openings = find_openings(target_graph, target_corners, warnings, target.label,
                                    settings.contour_walk)
    # The paper pairs every source contour vertex with the nearest point of the target's
    # contour. Measured, that costs motion accuracy on every benchmark case (docs/decisions/002):
    # the two contours are walks on different meshes and zig-zag differently, and close pairs
    # bend G's derivative where the lips move. Off by default; the contours still tell the sides.
    contour = {}
    if settings.contour_pairs:
        contour = fitting.contour_pairs(rbf, source.points, source_openings, target.points,
                                        target_openings, skip=set(pairs.fixed),
                                        spacing=settings.contour_spacing * source_fapu.ens0)
    if contour:  # with outlier_scale the contour pairs are weighed as the feature points are
        pairs.fixed.update(contour)
        rbf = fitting.solve(source.points, pairs, settings.smoothing * source_fapu.ens0,
                            settings.outlier_scale)
    stages["contours"] = len(pairs)

    # Stage 3: refinement along the normals of the vertices that move.
    threshold = settings.moving_threshold * source_fapu.ens0
    movable = source_side(("movable", tuple(name for name, _ in shapes), threshold),
                          lambda w: _movable(shapes, threshold, source_skin))
    target_surface = Surface(target.points, target_triangles)
    source_labels = source_side(("labels", settings.contour_walk),
                                lambda w: _labels(source_graph, source_openings, source_fapu))
    target_labels = _labels(target_graph, target_openings, source_fapu)
    refine_settings = fitting.RefineSettings(
        enabled=settings.refine, pairs_per_round=settings.pairs_per_round,
        max_rounds=settings.max_rounds, ray_length=settings.ray_length * target_fapu.ens0,
        min_spacing=settings.min_spacing * source_fapu.ens0,
        tolerance=1e-6 * target_fapu.ens0, smoothing=settings.smoothing * source_fapu.ens0,
        outlier_scale=settings.outlier_scale)
    rbf, rounds = fitting.refine(
        rbf, pairs, source.points, source_triangles, movable, target_surface, refine_settings,
        source_labels, target_labels,
        progress=None if progress is None else lambda k, n: progress("refine", k, n))
    stages["refined"] = len(pairs)
    fitted_at = time.perf_counter()

    # Dense registration of the fitted source onto the target (register.py), then the projection
    # of the target skin onto it (section 6; the paper projects onto the fitted source).
    fitted_source = rbf(source.points)
    registered = fitted_source
    fine_pass = False
    coarse_residual = None
    if settings.register:
        landmark_vertices = np.array(sorted(pairs.fixed))
        registration = register(
            fitted_source, source_triangles, target_surface,
            (landmark_vertices, np.array([pairs.fixed[v] for v in landmark_vertices])),
            list(zip(source_labels, target_labels)),
            RegisterSettings(tuple(settings.register_stiffness), settings.register_iterations,
                             settings.register_landmark_weight,
                             settings.register_max_distance * target_fapu.ens0,
                             contour_weight=settings.register_contour_weight,
                             spacing=settings.register_spacing * target_fapu.ens0),
            _line_pairs(source_graph, source_openings, source.points, target_graph,
                        target_openings, target.points, source_fapu)
            if settings.register_contour_weight > 0 else None)
        registered = registration.points
        # A last pass on a finer graph from where the coarse one left off, at low stiffness
        # only, where the target is another face, not a smooth deformation of the source (the
        # cubic map of `transport: auto` leaves more than auto_residual): between people the
        # coarse graph cannot shape the lips, lids and nose sides (its lips were worse than
        # without the registration on people_1002), while on a warp or a remesh the coarse
        # graph already fits and a finer one moved a mouth corner (remesh 200 %: worst vertex
        # 0.25 -> 0.65 % of the diagonal; decision 005). And only onto a target whose mesh is
        # finer than that graph (median edge at most 0.75x its spacing): a graph as fine as the
        # target's mesh follows its facets (the CI-size 2k targets, edges 0.14-0.16 ENS0, lost
        # 10-80 % with it).
        coarse_residual = (smooth_map(source.points, registered, source_triangles).residual
                           / target_fapu.ens0)
        fine_spacing = settings.register_fine_spacing * target_fapu.ens0
        edges = target_triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        if fine_spacing > 0 and coarse_residual > settings.auto_residual and \
                0.75 * fine_spacing >= float(np.median(
                row_lengths(target.points[edges[:, 0]] - target.points[edges[:, 1]]))):
            fine = tuple(settings.register_fine_stiffness)
            registered = register(
                registered, source_triangles, target_surface,
                (landmark_vertices, np.array([pairs.fixed[v] for v in landmark_vertices])),
                list(zip(source_labels, target_labels)),
                RegisterSettings(fine, settings.register_iterations,
                                 settings.register_landmark_weight * fine[0]
                                 / settings.register_stiffness[0],
                                 settings.register_max_distance * target_fapu.ens0,
                                 spacing=fine_spacing)).points
            fine_pass = True
    registered_at = time.perf_counter()
    fitted_surface = Surface(registered, source_triangles)
    target_vertices = np.flatnonzero(target_skin)
    normals = vertex_normals(target.points, target_triangles)[target_vertices]
    projection_length = (settings.projection_ray_length or settings.ray_length) * target_fapu.ens0
    projection = project(target.points[target_vertices], normals, fitted_surface,
                         projection_length,
                         [(t[target_vertices], s) for t, s in zip(target_labels, source_labels)],
                         settings.projection_closest_ratio)
    interior_vertices, extension = np.zeros(0, dtype=np.int64), None
    if settings.interior:
        # measured against the surface the target was projected onto (registered or not)
        interior_vertices, extension = _interior(target, target_vertices, normals,
                                                 registered, source_triangles, projection,
                                                 target_fapu, settings)
    weights = projection.weights(source_triangles, len(source.points))
    frames = None
    transport_report: dict = {"chosen": settings.transport}
    if settings.transport == "registered":
        frames = deformation_gradients(fitted_source, registered, source_triangles)
    elif settings.transport == "rotation":
        # G's local frames, not the registration's: the registered surface is rougher, and its
        # frames cost person 1001 5 points (17.5 % against 11.9 % with G's, decision 005).
        frames = rotations(deformation_gradients(source.points, fitted_source, source_triangles))
    elif settings.transport in ("smooth", "auto"):
        # Is the target a smooth deformation of the source? A cubic polynomial map from the
        # source onto its registration explains a warp or a remesh to within 0.001-0.004 ENS0
        # (RMS), another person's face only to 0.03-0.05 (decision 006). A smooth deformation
        # carries motion through its own Jacobian (the polynomial's: G's without its local
        # wiggles at the feature points); another face keeps the motion's length (rotation).
        smooth = smooth_map(source.points, registered, source_triangles)
        # decided on the coarse registration's map when there is one (the fine pass runs only
        # for another face, and would fit it closer)
        residual = (smooth.residual / target_fapu.ens0 if coarse_residual is None
                    else coarse_residual)
        chosen = ("smooth" if settings.transport == "smooth"
                  or residual <= settings.auto_residual else "rotation")
        transport_report = {"chosen": chosen, "smooth_map_residual": residual}
        frames = (smooth.jacobian(source.points) if chosen == "smooth" else
                  rotations(deformation_gradients(source.points, fitted_source,
                                                  source_triangles)))
    elif settings.transport != "morph":
        raise CloningError(f"cloning.transport: unknown {settings.transport!r}; one of auto, "
                           "smooth, morph, registered, rotation")
    transfer = Transfer(rbf, source.points, fitted_source, source_triangles, weights,
                        target.points[target_vertices], settings.normal_offsets,
                        linear_below=_LINEAR_BELOW * source_fapu.ens0, frames=frames,
                        through_morph=settings.transport in ("morph", "registered"))

    # Contact: the openings the target closes where the source does (cloning/contact.py).
    lid_handles = []
    if settings.contact:
        bands = {"mouth": 0.5 * source_fapu.mns0, "eye_left": source_fapu.irisd0,
                 "eye_right": source_fapu.irisd0}
        lid_handles = contact.handles(source.points, source.landmarks, target_in_source_frame,
                                      target_corners, target_openings, target_labels, bands)
    shut_handles = []
    for handle in [h for h in lid_handles if contact.shut_at_rest(h, source.points)]:
        lid_handles.remove(handle)
        if handle.name != "mouth" or not all(f in face.landmarks for face in (source, target)
                                             for f in interior.MOUTH_FRAME_FDPS):
            continue
        shut = contact.shut_opening(
            handle, source.points,
            interior.mouth_frame(source.points, source.landmarks, source_fapu.mw0).up,
            interior.mouth_frame(target.points, target.landmarks, target_fapu.mw0).up,
            [deltas for _, deltas in shapes])
        if shut is not None:
            # the target's widest opening: the same shape cloned (its mid-points are skin)
            at = np.searchsorted(target_vertices, shut.handle.target_mids)
            moved = transfer(shapes[shut.opening_shape][1])[at]
            shut_handles.append(replace(
                shut, target_opening=float((moved[0] - moved[1]) @ shut.target_up)))
    closures: dict[str, dict] = {}

    # Rigid parts the source has no counterpart of ride the cloned motion around them.
    lenders = extension[0] if extension is not None else target_vertices
    carried = {part.name: _carried_pieces(target, part.name, lenders, target_fapu, settings)
               for part in parts if part.role == "rigid" and part.name not in source.parts}

    # Parts that follow the skin are tied to the target's own skin surface once.
    # (each on its own side of an eye or the mouth, as the interior extension)
    followers = {}
    if any(part.role == "follow" for part in parts):
        frames = interior.slit_frames(target.points, target.landmarks, target_fapu.mw0)
        triangle_sides = interior.sides(frames, target.points[target_triangles].mean(axis=1))[0]
        for part in [p for p in parts if p.role == "follow"]:
            vertices = target.parts[part.name]
            at = target.points[vertices]
            local = np.full(len(target.points), -1)
            local[vertices] = np.arange(len(vertices))
            found = interior.pieces(vertices, target.triangles, len(target.points))
            followers[part.name] = bind_to_skin(
                at, Surface(target.points, target_triangles), len(target.points),
                interior.sides(frames, at)[0], triangle_sides, [local[p] for p in found])

    # Transfer every shape: skin by the barycentric mapping, rigid parts by one transform each,
    # followers by the skin under them; static parts keep their zeros.
    out: dict[str, np.ndarray] = {}
    for k, (name, deltas) in enumerate(shapes):
        target_deltas = np.zeros_like(target.points)
        # Every vertex that moves at all: the threshold only picks refinement rays (cost), while
        # dropping small motions here would show as error in every shape.
        # (the transfer reads only vertices of skin triangles, so rigid parts never leak in)
        target_deltas[target_vertices] = transfer(deltas)
        # contact first, so that what has no honest surface follows the lids and lips it moved
        for handle in lid_handles:
            done = contact.close_like_the_source(handle, source.points, deltas, target.points,
                                                 target_deltas)
            if done is not None:
                closures.setdefault(name, {})[handle.name] = done
        for shut in shut_handles:
            done = contact.close_shut_like_the_source(shut, deltas, target_deltas)
            if done is not None:
                closures.setdefault(name, {})[shut.handle.name] = done
        if extension is not None:
            honest_vertices, matrix = extension
            target_deltas[interior_vertices] = matrix @ target_deltas[honest_vertices]
        for part in parts:
            if part.role != "rigid" or part.name in carried:
                continue
            src, tgt = source.parts[part.name], target.parts[part.name]
            target_deltas[tgt] = transfer_part(rbf, source.points[src], deltas[src],
                                               target.points[tgt], part.motion)
        for pieces in carried.values():
            skin_deltas = target_deltas[lenders]
            for piece, weights in pieces:
                field = np.asarray(weights @ skin_deltas)
                if not field.any():
                    continue
                at = target.points[piece]
                motion = fit_rigid(at, at + field)
                target_deltas[piece] = at @ motion[:3, :3].T + motion[:3, 3] - at
        for part_name, binding in followers.items():
            target_deltas[target.parts[part_name]] = binding(target.points, target_deltas)
        out[name] = target_deltas
        if progress is not None:
            progress("transfer", k + 1, len(shapes))
    finished = time.perf_counter()

    report = {
        "moving_vertices": int(len(movable)),
        "correspondences": int(len(pairs)),
        "correspondences_by_stage": stages,
        "iterations": int(rounds),
        "slide_rounds": int(slide.rounds),
        "slide_last_move": float(slide.last_move),
        "feature_points_used": fdps,
        "fallback_vertices": int(projection.fallback.sum()),
        "interior_vertices": int(len(interior_vertices)),
        "closed_like_the_source": closures,
        "parts": {part.name: {"role": part.role, "vertices": int(len(target.parts[part.name]))}
                  for part in parts},
        "timings_s": {"fit": fitted_at - started, "register": registered_at - fitted_at,
                      "clone": finished - fitted_at},
        "registration": {"enabled": settings.register, "fine_pass": fine_pass},
        "transport": transport_report,
        "fapu": {"source": source_fapu.to_dict(), "target": target_fapu.to_dict()},
        "mouth_corners": {"from": settings.mouth_corners,
                          "moved": {f: int(target_corners[f]) for f in MOUTH["corners"]
                                    if f in target_corners
                                    and target_corners[f] != target.landmarks[f]}},
        "contours": {face.label: {name: {"slit": o.slit, "upper": len(o.upper),
                                         "lower": len(o.lower)} for name, o in ops.items()}
                     for face, ops in ((source, source_openings), (target, target_openings))},
    }
    return CloneResult(out, rbf, projection, report, warnings)
