"""Closest-point queries of raycast.Surface against brute force."""

from __future__ import annotations

import numpy as np
from synthetic import bowl

from fmc_pipeline.cloning import raycast
from fmc_pipeline.cloning.raycast import Surface, closest_on_triangles


def _brute_force(points, triangles, queries, allowed=None):
    subset = np.arange(len(triangles)) if allowed is None else np.flatnonzero(allowed)
    corners = points[triangles[subset]]
    best = np.full(len(queries), np.inf)
    for k, query in enumerate(queries):
        where = closest_on_triangles(corners, np.repeat(query[None], len(subset), axis=0))
        best[k] = np.linalg.norm(where - query, axis=1).min()
    return best


def test_closest_in_blocks_matches_brute_force(monkeypatch):
    points, triangles = bowl(9)
    queries = np.random.default_rng(5).uniform(-1.2, 1.2, size=(50, 3))
    monkeypatch.setattr(raycast, "_BLOCK", 7)  # 50 queries in 8 blocks, the last one short
    near = Surface(points, triangles).closest(queries)
    np.testing.assert_allclose(near.distance, _brute_force(points, triangles, queries),
                               atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(near.point - queries, axis=1), near.distance)


def test_closest_on_a_subset_smaller_than_the_candidate_count():
    points, triangles = bowl(9)
    allowed = np.zeros(len(triangles), dtype=bool)
    allowed[[3, 40]] = True
    queries = np.random.default_rng(6).uniform(-1, 1, size=(20, 3))
    near = Surface(points, triangles).closest(queries, allowed)
    assert set(near.triangle.tolist()) <= {3, 40}
    np.testing.assert_allclose(near.distance,
                               _brute_force(points, triangles, queries, allowed), atol=1e-12)


def test_fewer_candidates_never_find_a_closer_point():
    points, triangles = bowl(15)
    queries = np.random.default_rng(7).uniform(-1.2, 1.2, size=(300, 3))
    surface = Surface(points, triangles)
    exact = _brute_force(points, triangles, queries)
    for k in (1, 4, 16):
        assert (surface.closest(queries, candidates=k).distance >= exact - 1e-12).all(), k
    # and on a fine, even mesh four are already as good as sixteen
    np.testing.assert_allclose(surface.closest(queries, candidates=4).distance,
                               surface.closest(queries).distance, atol=1e-12)
