"""Eye and lip contours: exact boundary loops on slits, greedy walks on closed meshes."""

import json
from pathlib import Path

import numpy as np
import pytest
from synthetic import slit_face

from fmc_pipeline.cloning.contours import MeshGraph, find_opening, find_openings
from fmc_pipeline.cloning.regions import LOWER, UPPER, forbidden_triangles, side_labels

ROOT = Path(__file__).resolve().parents[2]


def test_slit_contours_are_the_boundary_arcs():
    points, triangles, landmarks, paths = slit_face()
    graph = MeshGraph(points, triangles)
    warnings = []
    openings = find_openings(graph, landmarks, warnings, "face")
    assert warnings == []
    for name, (upper, lower) in zip(("mouth", "eye_right", "eye_left"), paths):
        opening = openings[name]
        assert opening.slit
        np.testing.assert_array_equal(opening.upper, upper)
        np.testing.assert_array_equal(opening.lower, lower)


def test_closed_mouth_falls_back_to_greedy_walk_and_warns():
    from fmc_pipeline.io import ReadOptions
    from fmc_pipeline.io.obj import read_obj

    mesh = read_obj(ROOT / "configs/sample/mediapipe_face.obj", ReadOptions()).mesh
    landmarks_file = ROOT / "configs/sample/mediapipe_face.landmarks.json"
    landmarks = json.loads(landmarks_file.read_text())["points"]
    graph = MeshGraph(mesh.points, mesh.triangles())
    warnings = []
    openings = find_openings(graph, landmarks, warnings, "target")
    assert any("boundary runs through the feature points of the lips" in w for w in warnings)
    mouth = openings["mouth"]
    assert not mouth.slit
    assert mouth.upper[0] == mouth.lower[0] == landmarks["2.5"]
    assert mouth.upper[-1] == mouth.lower[-1] == landmarks["2.4"]
    assert landmarks["2.2"] in mouth.upper and landmarks["2.3"] in mouth.lower
    # the two lips share only their corners, and each path is an edge path of the mesh
    assert set(mouth.upper[1:-1]).isdisjoint(mouth.lower[1:-1])
    edges = {tuple(e) for e in graph.edges}
    for path in (mouth.upper, mouth.lower):
        for a, b in zip(path[:-1], path[1:]):
            assert (min(a, b), max(a, b)) in edges


def test_greedy_walk_reaches_its_goal_on_the_xy_straight_line():
    points, triangles, _, _ = slit_face()
    graph = MeshGraph(points, triangles)
    start, goal = 0, 40  # the bottom row, left to right
    path = graph.greedy_walk(start, goal)
    assert path[0] == start and path[-1] == goal
    np.testing.assert_array_equal(path, np.arange(41))


def test_side_labels_split_a_slit_into_upper_and_lower():
    points, triangles, landmarks, paths = slit_face()
    graph = MeshGraph(points, triangles)
    mouth = find_opening(graph, "mouth", landmarks)
    labels = side_labels(graph, mouth, band=0.2)
    upper, lower = paths[0]
    assert (labels[upper[1:-1]] == UPPER).all() and (labels[lower[1:-1]] == LOWER).all()
    # a vertex just above the slit's middle is upper, just below is lower, far away is unlabelled
    above, below = 13 * 41 + 20, 11 * 41 + 20
    assert labels[above] == UPPER and labels[below] == LOWER
    assert labels[38 * 41 + 20] == 0
    # triangles mostly on the lower side are forbidden for upper vertices, and the reverse
    lower_triangles = forbidden_triangles(triangles, labels, UPPER)
    assert lower_triangles.any()
    assert not (lower_triangles & forbidden_triangles(triangles, labels, LOWER)).any()


def test_unreachable_goal_is_an_error():
    from fmc_pipeline.errors import CloningError

    points = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 0], [6, 5, 0], [5, 6, 0.0]])
    graph = MeshGraph(points, np.array([[0, 1, 2], [3, 4, 5]]))
    with pytest.raises(CloningError, match="not connected"):
        graph.shortest_path(0, 4)


def test_lip_and_lid_sides_follow_the_surface_a_vertex_lies_on():
    """On a remesh of ICT (every vertex on the source surface, at a known triangle), a target
    vertex's side must never forbid the source triangle it lies on. Labelled from the contour
    walks alone, 7 of the stored 2k remesh's vertices did (most at the mouth corners, where the
    walks run in front of the hole and both are about as far); seeded from the hole's upper and
    lower arcs, with near-ties left unlabelled, at most 1."""
    from benchmarks.cases import SKIN, ict, stored_remesh
    from fmc_pipeline.cloning.regions import hole_arcs
    from fmc_pipeline.mpeg4.fapu import compute_fapu

    data, small = ict(), stored_remesh()
    remeshed = small.remeshed
    source = MeshGraph(data.points[:SKIN], data.skin_triangles)
    target = MeshGraph(remeshed.points, remeshed.triangles)
    source_openings = find_openings(source, data.landmarks, [], "source")
    target_openings = find_openings(target, small.landmarks, [], "target")
    fapu, _ = compute_fapu({k: data.points[v] for k, v in data.landmarks.items()})
    bands = {"mouth": 0.5 * fapu.mns0, "eye_left": fapu.irisd0, "eye_right": fapu.irisd0}

    def forbidding(**options):
        count = 0
        for name, band in bands.items():
            source_labels = side_labels(source, source_openings[name], band, **options)
            target_labels = side_labels(target, target_openings[name], band, **options)
            for side in (UPPER, LOWER):
                forbidden = forbidden_triangles(data.skin_triangles, source_labels, side)
                count += int(((target_labels == side) & forbidden[remeshed.host]).sum())
        return count

    # ICT's feature points sit off the holes' edges: each hole splits into an upper arc above a
    # lower one, and the arcs take the side of their half
    for name, band in bands.items():
        upper, lower, split = hole_arcs(source, source_openings[name], band)
        assert len(upper) > 5 and len(lower) > 5 and len(split) == 2
        assert data.points[upper, 1].min() > data.points[lower, 1].max() - 0.5
        labels = side_labels(source, source_openings[name], band, use_hole=True)
        assert (labels[upper] == UPPER).all() and (labels[lower] == LOWER).all()
    walks_only = forbidding()
    assert walks_only >= 5
    assert forbidding(use_hole=True, tie=0.9) <= 1 < walks_only
