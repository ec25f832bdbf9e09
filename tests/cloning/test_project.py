"""Projection of target vertices onto the fitted source (project.project)."""

from __future__ import annotations

import numpy as np
import pytest

from fmc_pipeline.cloning.project import project
from fmc_pipeline.cloning.raycast import Surface

# A floor (z = 0, triangles 0-1) and a wall standing on it at x = 0.5 (triangles 2-3).
POINTS = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0],
                   [0.5, -1, -1], [0.5, 1, -1], [0.5, 1, 1], [0.5, -1, 1]], dtype=float)
TRIANGLES = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
FLOOR, WALL = {0, 1}, {2, 3}


def _project(normal, closest_ratio):
    vertex = np.array([[0.0, 0.2, 0.01]])  # just above the floor
    return project(vertex, np.array([normal], dtype=float), Surface(POINTS, TRIANGLES), 1.0, [],
                   closest_ratio)


def test_a_ray_that_grazes_past_the_surface_under_the_vertex_takes_the_closest_point():
    """The normal lies along the floor (a lid margin, a lip edge): the ray slips past the floor
    1 % of a unit below it and hits the wall 0.5 away."""
    kept = _project([1, 0, 0], closest_ratio=0.0)  # the paper: every hit is kept
    assert int(kept.triangle[0]) in WALL and not kept.fallback[0]
    fixed = _project([1, 0, 0], closest_ratio=3.0)
    assert int(fixed.triangle[0]) in FLOOR and fixed.fallback[0]
    on_floor = fixed.barycentric[0] @ POINTS[TRIANGLES[fixed.triangle[0]]]
    np.testing.assert_allclose(on_floor, [0.0, 0.2, 0.0], atol=1e-12)


@pytest.mark.parametrize("ratio", [0.0, 3.0])
def test_a_ray_that_finds_the_surface_under_the_vertex_is_kept(ratio):
    tilted = np.array([0.3, 0.0, 1.0]) / np.linalg.norm([0.3, 0.0, 1.0])
    hit = _project(tilted, closest_ratio=ratio)  # 1.04 x the floor's distance: a fair hit
    assert int(hit.triangle[0]) in FLOOR and not hit.fallback[0]
    point = hit.barycentric[0] @ POINTS[TRIANGLES[hit.triangle[0]]]
    np.testing.assert_allclose(point, [-0.003, 0.2, 0.0], atol=1e-12)


def test_the_graze_test_looks_only_where_the_vertex_may_bind():
    """A lower-lid vertex 0.3 above its own floor, 0.05 from the upper lid's wall: its ray finds
    the floor, which is right, though the wall (which it may not use) is six times closer."""
    points = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0],
                       [0.05, -1, 0.1], [0.05, 1, 0.1], [0.05, 1, 1], [0.05, -1, 1]], float)
    source_labels = np.array([-1, -1, -1, -1, 1, 1, 1, 1])  # floor lower, wall upper
    vertex, normal = np.array([[0.0, 0.0, 0.3]]), np.array([[0.0, 0.0, 1.0]])
    surface = Surface(points, TRIANGLES)
    lower = project(vertex, normal, surface, 1.0, [(np.array([-1]), source_labels)], 3.0)
    assert int(lower.triangle[0]) in FLOOR and not lower.fallback[0]
    on_floor = lower.barycentric[0] @ points[TRIANGLES[lower.triangle[0]]]
    np.testing.assert_allclose(on_floor, [0.0, 0.0, 0.0], atol=1e-12)  # straight below
    # unlabelled, the wall may be used: the far floor hit then is a graze, and the wall wins
    free = project(vertex, normal, surface, 1.0, [(np.array([0]), source_labels)], 3.0)
    assert int(free.triangle[0]) in WALL and free.fallback[0]
