"""Feature points that slide over their one-ring (fit.slide_feature_points, decision 004)."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import bowl

from fmc_pipeline.cloning import fit
from fmc_pipeline.cloning.rbf import HardyRBF
from fmc_pipeline.errors import CloningError


def test_fans_are_the_triangles_around_each_vertex():
    _, triangles = bowl(4)
    vertices = np.array([5, 0, 3])
    fans = fit.vertex_fans(triangles, vertices)
    for vertex, fan in zip(vertices, fans):
        assert sorted(fan) == sorted(np.flatnonzero((triangles == vertex).any(axis=1)))
    assert len(fans[0]) == 6 and len(fans[1]) == 2 and len(fans[2]) == 1


def test_closest_on_fans_projects_onto_the_ring_and_clamps_at_its_rim():
    points, triangles = bowl(5, lift=0.0)
    vertex = np.array([12])  # the centre, (0, 0, 0)
    fans = fit.vertex_fans(triangles, vertex)
    above = fit.closest_on_fans(np.array([[0.1, 0.2, 1.0]]), points, triangles, vertex, fans)
    np.testing.assert_allclose(above[0][:2], [0.1, 0.2], atol=1e-12)  # straight down
    far = fit.closest_on_fans(np.array([[3.0, 0.0, 0.0]]), points, triangles, vertex, fans)
    np.testing.assert_allclose(far[0], [0.5, 0.0, 0.0], atol=1e-12)  # the ring's far vertex
    alone = fit.closest_on_fans(np.array([[3.0, 3.0, 3.0]]), points, triangles, vertex,
                                [np.array([], dtype=np.int64)])
    np.testing.assert_array_equal(alone, points[vertex])


def _landmarks(source, target, count=40, seed=3):
    """Source vertices, and the nearest target vertex to each: what a TD picking the "same"
    vertex on a coarser mesh of the same surface gets."""
    rng = np.random.default_rng(seed)
    source_vertices = rng.choice(len(source), count, replace=False)
    nearest = np.linalg.norm(source[source_vertices][:, None] - target[None], axis=2)
    return source_vertices, nearest.argmin(axis=1)


def _fit(source, target, source_vertices, target_vertices):
    pairs = fit.Correspondences(fixed=dict(zip(source_vertices.tolist(),
                                               target[target_vertices])))
    return pairs, fit.solve(source, pairs, smoothing=0.2)


def test_sliding_takes_the_quantisation_out_of_g():
    """Target = the source's own surface, coarser: G should be the identity, and the vertex
    quantisation of the target's feature points is all that keeps it from being one."""
    source, _ = bowl(41)
    target, target_triangles = bowl(9)
    source_vertices, target_vertices = _landmarks(source, target)
    pairs, rbf = _fit(source, target, source_vertices, target_vertices)
    before = np.linalg.norm(rbf(source) - source, axis=1).max()
    slide = fit.slide_feature_points(rbf, pairs, source, target, target_triangles,
                                     source_vertices=source_vertices,
                                     target_vertices=target_vertices, smoothing=0.2,
                                     max_rounds=50, tolerance=1e-9)
    after = np.linalg.norm(slide.rbf(source) - source, axis=1).max()
    assert before > 0.05  # an edge of the target is 0.25
    assert after < 0.3 * before, (before, after)
    assert slide.rounds == 50 and 0 < slide.last_move < 0.01  # still creeping, by little
    # every slid point stayed on its own vertex's one-ring
    fans = fit.vertex_fans(target_triangles, target_vertices)
    for vertex, point, fan in zip(target_vertices, (pairs.fixed[int(v)] for v in source_vertices),
                                  fans):
        on_ring = fit.closest_on_fans(point[None], target, target_triangles, np.array([vertex]),
                                      [fan])
        np.testing.assert_allclose(on_ring[0], point, atol=1e-12)


@pytest.mark.parametrize("affine", [np.eye(3), np.array([[1.2, 0.1, 0.0], [0.0, 0.9, 0.2],
                                                          [0.1, 0.0, 1.1]])])
def test_exact_feature_points_do_not_move(affine):
    """When an affine map explains the feature points, G meets each exactly and nothing slides:
    self- and affine clones stay exact."""
    source, triangles = bowl(12)
    target = source @ affine.T + [0.5, -0.2, 0.1]
    vertices = np.array([0, 11, 60, 77, 100, 132, 143, 30])
    pairs, rbf = _fit(source, target, vertices, vertices)
    slide = fit.slide_feature_points(rbf, pairs, source, target, triangles,
                                     source_vertices=vertices, target_vertices=vertices,
                                     smoothing=0.2, max_rounds=20, tolerance=1e-12)
    assert slide.rounds == 0 and slide.last_move < 1e-12 and slide.rbf is rbf
    np.testing.assert_allclose(np.array([pairs.fixed[int(v)] for v in vertices]),
                               target[vertices], atol=1e-12)
    np.testing.assert_allclose(slide.rbf(source), target, atol=1e-10)


def test_no_rounds_leaves_g_alone():
    source, triangles = bowl(6)
    vertices = np.array([0, 5, 14, 30, 35, 21])
    pairs, rbf = _fit(source, source + 0.01 * np.sin(source * 7), vertices, vertices)
    slide = fit.slide_feature_points(rbf, pairs, source, source, triangles,
                                     source_vertices=vertices, target_vertices=vertices,
                                     smoothing=0.2, max_rounds=0, tolerance=1e-9)
    assert slide.rounds == 0 and isinstance(slide.rbf, HardyRBF) and slide.rbf is rbf


def test_two_feature_points_on_one_source_vertex_are_refused():
    source, triangles = bowl(6)
    vertices = np.array([0, 5, 14, 30, 35, 21])
    pairs, rbf = _fit(source, source, vertices, vertices)
    with pytest.raises(CloningError, match="share a source vertex"):
        fit.slide_feature_points(rbf, pairs, source, source, triangles,
                                 source_vertices=np.array([0, 5, 5]),
                                 target_vertices=np.array([0, 5, 6]),
                                 smoothing=0.2, max_rounds=5, tolerance=1e-9)


def _line_pairs(per_round):
    """Eleven source vertices 0.1 apart on a line, the first already a feature point."""
    points = np.column_stack([np.linspace(0.0, 1.0, 11), np.zeros(11), np.zeros(11)])
    pairs = fit.Correspondences(fixed={0: points[0]})
    settings = fit.RefineSettings(pairs_per_round=per_round, min_spacing=0.25)
    hits = points + [0.0, 0.0, 1.0]
    movable = np.arange(11)
    added = fit._add_worst(pairs, movable, np.arange(1, 11), hits, points, settings)
    return pairs, added


def test_new_centres_keep_min_spacing_from_old_ones_and_each_other():
    pairs, added = _line_pairs(per_round=125)
    assert added == 3 and sorted(pairs.refined) == [3, 6, 9]  # worst first, 0.3 apart
    np.testing.assert_allclose(pairs.refined[6], [0.6, 0.0, 1.0])
    capped, added = _line_pairs(per_round=2)
    assert added == 2 and sorted(capped.refined) == [3, 6]
