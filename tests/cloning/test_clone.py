"""The whole method against known answers: self-clones, affine copies, a known smooth warp.

Errors are the paper's eq. 11 (sum |v_ref - v| / sum |v_ref|, on positions) and the motion error
FINDINGS.md asks for beside it (sum |d_ref - d| / sum |d_ref| over the vertices that move), which
eq. 11 hides.
"""

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest
from synthetic import slit_face

from fmc_pipeline.cloning.clone import CloneSettings, Face, PartPair, clone
from fmc_pipeline.io import read_face
from fmc_pipeline.landmarks import fitting_fdps, load_landmarks

ROOT = Path(__file__).resolve().parents[2]
SAMPLE = ROOT / "configs" / "sample"
EYES = np.arange(9409, 12549)  # the sample's eyeballs (tools/make_sample.py)
EYE_PARTS = {"eye_a": EYES[:1570], "eye_b": EYES[1570:]}


def eq11(reference_points, points):
    return 100 * np.abs(reference_points - points).sum() / np.abs(reference_points).sum()


def motion_error(reference, deltas):
    moving = np.linalg.norm(reference, axis=1) > 1e-9
    return 100 * (np.linalg.norm(reference - deltas, axis=1)[moving].sum()
                  / np.linalg.norm(reference, axis=1)[moving].sum())


@lru_cache(maxsize=None)
def ict():
    asset = read_face(SAMPLE / "ict_face.glb")
    landmarks = load_landmarks(SAMPLE / "ict_face.landmarks.json")
    return asset, dict(landmarks.points), fitting_fdps(landmarks)


def ict_face(points=None, label="face"):
    asset, landmarks, _ = ict()
    points = asset.mesh.points if points is None else points
    return Face(points, asset.mesh.triangles(), landmarks, EYE_PARTS, label)


def eyes_turn():
    """ICT's shapes never move the eyeballs (its rig turns them), so make a shape that does:
    each eyeball rotated 10 degrees about its own centre."""
    points = ict()[0].mesh.points
    deltas = np.zeros_like(points)
    angle = np.radians(10)
    rotation = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0],
                         [-np.sin(angle), 0, np.cos(angle)]])
    for eye in EYE_PARTS.values():
        centre = points[eye].mean(axis=0)
        deltas[eye] = (points[eye] - centre) @ rotation.T + centre - points[eye]
    return "eyesTurn", deltas


def shapes():
    return [(s.name, s.deltas) for s in ict()[0].blendshapes] + [eyes_turn()]


def test_ict_self_clone_returns_every_shape():
    asset, _, fdps = ict()
    result = clone(ict_face(label="source"), ict_face(label="target"), shapes(), fdps,
                   parts=[PartPair(name, "rigid") for name in EYE_PARTS])
    assert len(result.deltas) == 54
    neutral = asset.mesh.points
    worst = max(eq11(neutral + d, neutral + result.deltas[n]) for n, d in shapes())
    assert worst < 0.001  # the bar; the paper reports 0.028-0.28 %
    assert max(motion_error(d, result.deltas[n]) for n, d in shapes()) < 1e-6
    # the eyeballs turn rigidly: reproduced by the part transfer, not the skin (whose deltas
    # stay zero: the skin transfer never reads a rigid part's vertices)
    turn = eyes_turn()[1]
    np.testing.assert_allclose(result.deltas["eyesTurn"], turn, atol=1e-9)
    assert result.report["slide_rounds"] == 0  # every feature point is already right


def test_ict_self_clone_with_refinement_adds_no_pair():
    """Every source vertex already lies on the target: neither the rays nor the on-surface test
    (four candidate triangles) may call one off it."""
    _, _, fdps = ict()
    picked = [s for s in shapes() if s[0] in ("jawOpen", "eyeBlink_L")]
    result = clone(ict_face(label="source"), ict_face(label="target"), picked, fdps,
                   CloneSettings(refine=True), parts=[PartPair(n, "rigid") for n in EYE_PARTS])
    assert result.report["iterations"] == 0
    assert result.report["correspondences"] == len(result.report["feature_points_used"])
    for name, deltas in picked:
        np.testing.assert_allclose(result.deltas[name], deltas, atol=1e-9)


def test_two_feature_points_on_one_vertex_are_refused_by_name():
    from fmc_pipeline.errors import LandmarkError

    _, landmarks, fdps = ict()
    source = ict_face(label="source")
    doubled = Face(source.points, source.triangles, {**landmarks, "2.3": landmarks["2.2"]},
                   EYE_PARTS, "target")
    with pytest.raises(LandmarkError, match=r"target: feature points 2\.2 and 2\.3 are both"):
        clone(source, doubled, shapes()[:1], fdps)


def test_affine_target_gets_the_affine_transformed_shapes():
    asset, _, fdps = ict()
    matrix = np.array([[1.3, 0.1, 0.0], [-0.05, 0.9, 0.1], [0.02, 0.0, 1.1]])
    shift = np.array([3.0, -2.0, 5.0])
    target = ict_face(asset.mesh.points @ matrix.T + shift, "target")
    picked = [s for s in shapes() if s[0] in ("jawOpen", "eyeBlink_L", "mouthSmile_R",
                                              "eyesTurn", "browInnerUp_L")]
    # Contact off: measured in the target's own frame, the sheared blink closes the eye to
    # 0.089 of its gap where the source closes to 0.069, and contact would close it further
    # (decision 008); the affine map itself is what this pins.
    result = clone(ict_face(label="source"), target, picked, fdps, CloneSettings(contact=False),
                   parts=[PartPair(name, "affine") for name in EYE_PARTS])
    for name, deltas in picked:
        expected = deltas @ matrix.T
        np.testing.assert_allclose(result.deltas[name], expected,
                                   atol=1e-9 * np.abs(expected).max())


def test_second_face_self_clone():
    """The MediaPipe face, with the blendshapes the sample gives it, cloned onto itself."""
    source_asset, _, fdps = ict()
    target_asset = read_face(SAMPLE / "mediapipe_face.obj")
    target_landmarks = dict(load_landmarks(SAMPLE / "mediapipe_face.landmarks.json").points)
    mediapipe = Face(target_asset.mesh.points, target_asset.mesh.triangles(), target_landmarks,
                     label="mediapipe")
    source = ict_face(label="source")
    source = Face(source.points, source.triangles, source.landmarks, {"eyes": EYES}, "source")
    cloned = clone(source, mediapipe, shapes(), fdps).deltas
    again = clone(mediapipe, mediapipe, list(cloned.items()), fdps).deltas
    neutral = target_asset.mesh.points
    assert max(eq11(neutral + d, neutral + again[n]) for n, d in cloned.items()) < 0.001
    assert max(motion_error(d, again[n]) for n, d in cloned.items() if np.any(d)) < 1e-6


def smooth_warp(points):
    """A known non-rigid, smooth map of the ICT face (cm): a different face of the same mesh."""
    x, y, z = points.T
    return np.stack([1.1 * x + 0.3 * np.sin(y / 6), 0.95 * y + 0.4 * np.sin(x / 5) + 0.02 * z,
                     1.05 * z + 0.5 * np.cos(x / 7) * np.sin(y / 9)], axis=1)


def test_smooth_warp_motion_error_is_pinned():
    """Cross-shape case: reference shapes = the warp applied to the source shapes.

    The bound pins today's accuracy (worst of the five 3.36 %, browInnerUp_R; + 30 %) so a
    regression fails.
    """
    asset, _, fdps = ict()
    neutral = asset.mesh.points
    target = ict_face(smooth_warp(neutral), "target")
    picked = [s for s in shapes() if s[0] in ("jawOpen", "eyeBlink_L", "mouthSmile_L",
                                              "mouthFunnel", "browInnerUp_R")]
    result = clone(ict_face(label="source"), target, picked, fdps,
                   parts=[PartPair(name, "rigid") for name in EYE_PARTS])
    errors = {}
    for name, deltas in picked:
        reference = smooth_warp(neutral + deltas) - target.points
        skin = np.setdiff1d(np.arange(len(neutral)), EYES)
        errors[name] = motion_error(reference[skin], result.deltas[name][skin])
    assert max(errors.values()) < 4.4, errors


def test_paper_refinement_runs_and_is_recorded():
    points, triangles, landmarks, _ = slit_face()
    bump = np.zeros_like(points)
    bump[:, 2] = 0.05 * np.exp(-((points[:, 0]) ** 2 + (points[:, 1] + 0.4) ** 2) / 0.05)
    target_points = points.copy()
    target_points[:, 2] += 0.1 * np.sin(3 * points[:, 0])  # a target the FDPs alone miss
    fdps = list(landmarks)
    result = clone(Face(points, triangles, landmarks, label="source"),
                   Face(target_points, triangles, landmarks, label="target"),
                   [("bump", bump)], fdps,
                   CloneSettings(refine=True, pairs_per_round=50, max_rounds=4, min_spacing=0.0))
    report = result.report
    assert 1 <= report["iterations"] <= 4
    stages = report["correspondences_by_stage"]
    assert stages["refined"] > stages["contours"]
    assert report["correspondences"] == report["correspondences_by_stage"]["refined"]


def test_too_few_shared_feature_points_is_an_error():
    from fmc_pipeline.errors import LandmarkError

    points, triangles, landmarks, _ = slit_face()
    face = Face(points, triangles, landmarks)
    with pytest.raises(LandmarkError, match="at least 4"):
        clone(face, face, [("none", np.zeros_like(points))], ["2.1", "2.2", "9.3"])


def _moved_corner(graph_points, triangles, landmarks, corner, boundary):
    """A neighbour of ``corner``'s vertex that no feature point holds, on (or off) the mesh's
    boundary as asked: the corner one vertex off, as two detections place it."""
    from fmc_pipeline.cloning.contours import MeshGraph

    graph = MeshGraph(graph_points, triangles)
    on_boundary = set(np.unique(graph.boundary_edges).tolist())
    taken = set(landmarks.values())
    return next(int(v) for v in graph.neighbours(landmarks[corner])
                if int(v) not in taken and (int(v) in on_boundary) == boundary)


def test_mouth_corners_from_the_fit_are_where_g_puts_the_sources():
    """The smooth warp with its 2.4 one vertex off, fitted as detected points are (smoothing
    12): with ``mouth_corners="fit"`` each lip corner is the skin vertex no other feature point
    holds nearest where the fitted G puts the source's corner, whichever neighbour the target's
    file named; with ``"points"`` the corners are the file's."""
    from fmc_pipeline.cloning.clone import _corners_from_fit, _fapu, _skin
    from fmc_pipeline.cloning.contours import MeshGraph

    asset, landmarks, fdps = ict()
    source = ict_face(label="source")
    warped = smooth_warp(asset.mesh.points)
    off = _moved_corner(warped, source.triangles, landmarks, "2.4", boundary=False)
    picked = [s for s in shapes() if s[0] == "jawOpen"]
    corners = {}
    for given in (landmarks["2.4"], off):
        target = Face(warped, source.triangles, {**landmarks, "2.4": given}, EYE_PARTS, "target")
        for setting in ("points", "fit"):
            result = clone(source, target, picked, fdps,
                           CloneSettings(mouth_corners=setting, smoothing=12.0),
                           parts=[PartPair(name, "rigid") for name in EYE_PARTS])
            report = result.report["mouth_corners"]
            assert report["from"] == setting
            if setting == "points":
                assert report["moved"] == {}
                continue
            skin = _skin(target, [])[0]
            taken = [v for f, v in target.landmarks.items() if f not in ("2.4", "2.5")]
            for fdp in ("2.4", "2.5"):
                goal = result.rbf(source.points[[landmarks[fdp]]])[0]
                allowed = np.flatnonzero(skin)
                allowed = allowed[~np.isin(allowed, taken)]
                nearest = int(allowed[np.argmin(np.linalg.norm(warped[allowed] - goal, axis=1))])
                placed = report["moved"].get(fdp, target.landmarks[fdp])
                assert placed == nearest, fdp
            corners[given] = report["moved"].get("2.4", given)
            reach = 0.25 * _fapu(target, []).mw0
            assert _corners_from_fit(result.rbf, source, target, skin,
                                     MeshGraph(warped, source.triangles), fdps, reach,
                                     [])["2.4"] == corners[given]
    assert corners[landmarks["2.4"]] == corners[off]  # the file's choice of neighbour is gone


def test_mouth_corners_from_the_fit_leave_exact_corners_alone():
    """An affine copy: G meets every feature point, so no corner moves and the clone is the
    points' own, to the bit."""
    asset, _, fdps = ict()
    matrix = np.array([[1.2, 0.05, 0.0], [0.0, 0.95, 0.1], [0.03, 0.0, 1.05]])
    target = ict_face(asset.mesh.points @ matrix.T, "target")
    picked = [s for s in shapes() if s[0] in ("jawOpen", "mouthSmile_R")]
    results = [clone(ict_face(label="source"), target, picked, fdps,
                     CloneSettings(mouth_corners=corners, contact=False))
               for corners in ("points", "fit")]
    assert results[1].report["mouth_corners"]["moved"] == {}
    for name, _ in picked:
        np.testing.assert_array_equal(results[0].deltas[name], results[1].deltas[name])


def test_a_corner_on_the_mouths_hole_stays_on_it():
    """On a face whose lips are a hole's edge, a corner one boundary vertex off comes back to a
    boundary vertex, so the mouth is still found as the hole (a slit), not walked over."""
    points, triangles, landmarks, _ = slit_face()
    off = _moved_corner(points, triangles, landmarks, "2.4", boundary=True)
    target = Face(points, triangles, {**landmarks, "2.4": off}, label="target")
    result = clone(Face(points, triangles, landmarks, label="source"), target,
                   [("none", np.zeros_like(points))], list(landmarks),
                   CloneSettings(mouth_corners="fit"))
    assert result.report["mouth_corners"]["moved"] == {"2.4": landmarks["2.4"]}
    assert result.report["contours"]["target"]["mouth"]["slit"]


class _Goal:
    """A stand-in for the fitted G that puts every source point at one place."""

    def __init__(self, point):
        self.point = np.asarray(point, dtype=float)

    def __call__(self, points):
        return np.repeat(self.point[None], len(points), axis=0)


def _slit_corner_setup(extra_triangle=False):
    from fmc_pipeline.cloning.clone import _skin
    from fmc_pipeline.cloning.contours import MeshGraph

    points, triangles, landmarks, _ = slit_face()
    if extra_triangle:  # a loose sliver just behind the corner, no part declared
        corner = points[landmarks["2.4"]]
        sliver = corner + np.array([[0.0, 0.0, -0.01], [0.01, 0.0, -0.01], [0.0, 0.01, -0.01]])
        triangles = np.vstack([triangles, len(points) + np.arange(3)])
        points = np.vstack([points, sliver])
    face = Face(points, triangles, landmarks, label="target")
    skin = _skin(face, [])[0]
    return face, skin, MeshGraph(points, triangles)


def test_a_corner_from_the_fit_keeps_to_its_own_boundary_skin_and_free_vertices():
    """_corners_from_fit's limits, each on a goal chosen to tempt it: a boundary corner stays on
    its hole's edge though the goal is an inner neighbour; a vertex another feature point holds
    is never taken; a loose sliver of skin right at the goal is not reached; a goal past the
    reach leaves the corner near its point, with a warning."""
    from fmc_pipeline.cloning.clone import _corners_from_fit

    face, skin, graph = _slit_corner_setup()
    points, landmarks = face.points, face.landmarks
    reach = 0.2
    fitted = list(landmarks)
    on_boundary = set(np.unique(graph.boundary_edges).tolist())
    assert landmarks["2.4"] in on_boundary
    inner = next(int(v) for v in graph.neighbours(landmarks["2.4"]) if int(v) not in on_boundary
                 and int(v) not in landmarks.values())
    moved = _corners_from_fit(_Goal(points[inner]), face, face, skin, graph, fitted, reach, [])
    assert moved["2.4"] in on_boundary and moved["2.4"] != inner
    taken = _corners_from_fit(_Goal(points[landmarks["2.2"]]), face, face, skin, graph, fitted,
                              10.0, [])
    assert taken["2.4"] != landmarks["2.2"] and taken["2.5"] != landmarks["2.2"]
    assert taken["2.2"] == landmarks["2.2"]

    face, skin, graph = _slit_corner_setup(extra_triangle=True)
    sliver = len(face.points) - 1
    kept = _corners_from_fit(_Goal(face.points[sliver]), face, face, skin, graph, fitted, reach,
                             [])
    assert kept["2.4"] < sliver - 2  # not on the sliver

    # a closed corner (ICT's lips meet) and a small closed tetrahedron of skin beside it, not
    # on any boundary: only the connectivity keeps the corner off it
    from fmc_pipeline.cloning.clone import _fapu, _skin
    from fmc_pipeline.cloning.contours import MeshGraph

    ict_lm = ict()[1]
    base = ict_face(label="target")
    corner = base.points[ict_lm["2.4"]]
    tetra = corner + 0.02 * np.array([[0, 0, 1], [1, 0, 1], [0, 1, 1], [0, 0, 2.0]])
    n = len(base.points)
    closed = Face(np.vstack([base.points, tetra]), np.vstack(
        [base.triangles, n + np.array([[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]])]),
        ict_lm, EYE_PARTS, "target")
    closed_graph = MeshGraph(closed.points, closed.triangles)
    assert not set(range(n, n + 4)) & set(np.unique(closed_graph.boundary_edges).tolist())
    near = _corners_from_fit(_Goal(tetra[0]), closed, closed, _skin(closed, [])[0],
                             closed_graph, list(ict_lm), 0.25 * _fapu(closed, []).mw0, [])
    assert near["2.4"] < n

    warnings: list[str] = []
    far = _corners_from_fit(_Goal(face.points[landmarks["2.4"]] + [0.0, 0.0, 5.0]), face, face,
                            skin, graph, fitted, reach, warnings)
    assert np.linalg.norm(face.points[far["2.4"]] - face.points[landmarks["2.4"]]) <= reach
    assert any("lip corner 2.4" in w for w in warnings)
    unfitted = _corners_from_fit(_Goal(points[inner]), face, face, skin, graph,
                                 [f for f in fitted if f != "2.4"], reach, [])
    assert unfitted["2.4"] == landmarks["2.4"]


def test_an_unknown_mouth_corners_setting_is_refused_by_name():
    from fmc_pipeline.errors import CloningError

    points, triangles, landmarks, _ = slit_face()
    face = Face(points, triangles, landmarks)
    with pytest.raises(CloningError, match="detected_mouth_corners: unknown 'nearest'"):
        clone(face, face, [("none", np.zeros_like(points))], list(landmarks),
              CloneSettings(mouth_corners="nearest"))


def test_outlier_weights_let_the_clone_pass_a_misread_feature_point_by():
    """The warp case with one target feature point misread (5.1 on a vertex 8 % of the
    eye-corner distance away), fitted as detected points are (smoothing 12): with the outlier
    weights (outlier_scale 2) the clone follows the warp better than with every point alike.
    Measured 1.37 -> 0.96, 1.40 -> 1.12, 1.33 -> 1.03 %."""
    asset, landmarks, fdps = ict()
    neutral = asset.mesh.points
    warped = smooth_warp(neutral)
    eye_corners = np.linalg.norm(warped[landmarks["3.7"]] - warped[landmarks["3.12"]])
    away = np.linalg.norm(warped[:9409] - warped[landmarks["5.1"]], axis=1)
    misread = {**landmarks, "5.1": int(np.argmin(np.abs(away - 0.08 * eye_corners)))}
    target = Face(warped, asset.mesh.triangles(), misread, EYE_PARTS, "target")
    picked = [s for s in shapes() if s[0] in ("jawOpen", "mouthSmile_L", "browInnerUp_R")]
    skin = np.setdiff1d(np.arange(len(neutral)), EYES)

    def error(outlier_scale):
        settings = CloneSettings(smoothing=12.0, outlier_scale=outlier_scale)
        result = clone(ict_face(label="source"), target, picked, fdps, settings,
                       parts=[PartPair(name, "rigid") for name in EYE_PARTS])
        return np.mean([motion_error((smooth_warp(neutral + deltas) - warped)[skin],
                                     result.deltas[name][skin]) for name, deltas in picked])

    assert error(2.0) < 0.85 * error(0.0)
