"""fmc_pipeline.evaluate against known answers, and a small benchmark case that pins the
accuracy of the cloning core (so that a regression fails CI).

The small cases are built with the benchmark suite's helpers (benchmarks/cases.py) from the
shipped sample and a stored ~2,000-vertex remesh of the ICT skin (benchmarks/data/, made by
``python -m benchmarks.cases``), so they need no benchmark-only package.
"""

import json
import math
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from fmc_pipeline.cloning.clone import CloneSettings, clone
from fmc_pipeline.errors import AssetError
from fmc_pipeline.evaluate import (
    evaluate,
    face_regions,
    format_table,
    polygon_region,
    vertex_errors,
)

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from benchmarks import baselines  # noqa: E402
from benchmarks.cases import (  # noqa: E402
    case_small_people,
    case_small_remesh,
    case_small_warp,
    case_small_warp_remesh,
    ict,
    stored_people_remesh,
    stored_remesh,
)


def _random_face(seed=0, count=200):
    rng = np.random.default_rng(seed)
    neutral = rng.normal(size=(count, 3)) + [0.0, 0.0, 10.0]
    shapes = {f"s{k}": rng.normal(scale=0.1, size=(count, 3)) for k in range(3)}
    return neutral, shapes


# --- known answers --------------------------------------------------------------------------

def test_identical_clone_scores_zero():
    neutral, shapes = _random_face()
    result = evaluate(neutral, shapes, {k: v.copy() for k, v in shapes.items()})
    for entry in [*result["shapes"].values(), result["overall"]]:
        assert entry["eq11"] == 0 and entry["motion"] == 0 and entry["max_error"] == 0
    json.dumps(result)  # plain JSON


def test_half_the_motion_is_50_percent_motion_error():
    neutral, shapes = _random_face()
    result = evaluate(neutral, shapes, {k: 0.5 * v for k, v in shapes.items()})
    for entry in [*result["shapes"].values(), result["overall"]]:
        assert entry["motion"] == pytest.approx(50.0, rel=1e-12)
    # nothing cloned at all: 100 %
    result = evaluate(neutral, shapes, {k: np.zeros_like(v) for k, v in shapes.items()})
    assert result["overall"]["motion"] == pytest.approx(100.0, rel=1e-12)


def test_eq11_and_max_error_on_three_vertices_by_hand():
    neutral = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 4.0, 0.0]])
    reference = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    cloned = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    # v_ref = (1,0,0), (3,0,0), (0,4,2): |v_ref| = 1 + 3 + sqrt(20); |v_ref - v| = 0 + 0 + 1
    result = evaluate(neutral, {"a": reference}, {"a": cloned})
    entry = result["shapes"]["a"]
    assert entry["eq11"] == pytest.approx(100.0 / (4.0 + math.sqrt(20.0)), rel=1e-12)
    # moving: vertices 0 and 2, |d_ref| = 1 + 2, error 0 + 1
    assert entry["motion"] == pytest.approx(100.0 / 3.0, rel=1e-12)
    assert entry["moving_vertices"] == 2
    # bbox diagonal of the neutral: sqrt(3^2 + 4^2) = 5
    assert entry["max_error"] == pytest.approx(100.0 * 1.0 / 5.0, rel=1e-12)
    assert entry["worst_vertex"] == 2


def test_euclidean_norm_per_vertex_not_per_component():
    neutral = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    reference = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    cloned = np.zeros((2, 3))
    entry = evaluate(neutral, {"a": reference}, {"a": cloned})["shapes"]["a"]
    # per vertex |(3,4,0)| = 5 (L1 would say 7); |v_ref| = 5 + sqrt(3)
    assert entry["eq11"] == pytest.approx(100.0 * 5.0 / (5.0 + math.sqrt(3.0)), rel=1e-12)


def test_overall_pools_the_sums_of_all_shapes():
    neutral = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    still, up = np.array([[0.0, 0, 0], [0, 1.0, 0]]), np.array([[2.0, 0, 0], [0, 0, 0]])
    reference = {"big": up, "small": still}
    cloned = {"big": 0.5 * up, "small": still.copy()}
    result = evaluate(neutral, reference, cloned)
    assert result["shapes"]["big"]["motion"] == pytest.approx(50.0)
    assert result["shapes"]["small"]["motion"] == 0.0
    assert result["overall"]["motion"] == pytest.approx(100.0 * 1.0 / 3.0)
    assert result["overall"]["mean_motion"] == pytest.approx(25.0)
    assert result["overall"]["worst_motion_shape"] == "big"


def test_moving_threshold_is_relative_to_the_face_size():
    neutral = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    reference = np.array([[0.005, 0.0, 0.0], [1.0, 0.0, 0.0]])  # 0.005 < 1e-4 * 100
    cloned = np.array([[0.5, 0.0, 0.0], [1.0, 0.0, 0.0]])
    entry = evaluate(neutral, {"a": reference}, {"a": cloned})["shapes"]["a"]
    assert entry["moving_vertices"] == 1 and entry["motion"] == 0.0
    assert entry["max_error"] == pytest.approx(100.0 * 0.495 / 100.0)  # the max still sees it


def test_missing_names_are_reported_and_not_scored():
    neutral, shapes = _random_face()
    cloned = {"s0": shapes["s0"], "extra": shapes["s1"]}
    result = evaluate(neutral, shapes, cloned)
    assert result["missing"] == {"in_cloned": ["s1", "s2"], "in_reference": ["extra"]}
    assert list(result["shapes"]) == ["s0"] and result["shapes_scored"] == 1
    assert "not cloned: s1, s2" in format_table(result)


def test_vertex_subset_and_no_motion():
    neutral, shapes = _random_face()
    result = evaluate(neutral, shapes, shapes, vertices=np.arange(10))
    assert result["evaluated_vertices"] == 10
    zero = {"z": np.zeros_like(neutral)}
    assert evaluate(neutral, zero, zero)["shapes"]["z"]["motion"] is None


def test_bad_inputs_name_the_shape():
    neutral, shapes = _random_face()
    with pytest.raises(AssetError, match=r"cloned deltas of 's0' must be \(200, 3\)"):
        evaluate(neutral, shapes, {"s0": np.zeros((5, 3))})
    bad = {"s0": np.full_like(neutral, np.nan)}
    with pytest.raises(AssetError, match="not all finite"):
        evaluate(neutral, shapes, bad)
    with pytest.raises(AssetError, match="reduce must be"):
        vertex_errors(shapes, shapes, reduce="median")


def test_polygon_region_margin_and_depth():
    square = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    points = np.array([[0.0, 0.0, 0.0],   # inside
                       [1.2, 0.0, 0.0],   # in the margin
                       [2.0, 0.0, 0.0],   # outside
                       [0.0, 0.0, -0.4],  # inside, a little behind
                       [0.0, 0.0, -2.0]])  # inside in xy, far behind
    mask = polygon_region(points, square, margin=0.3, depth=0.5)
    assert mask.tolist() == [True, True, False, True, False]


def test_regions_on_the_sample_face():
    data = ict()
    regions = face_regions(data.points, data.landmarks)
    assert set(regions) == {"lips", "eyelid_left", "eyelid_right"}
    skin = np.arange(len(data.points)) < 9409
    lips = data.points[regions["lips"] & skin]
    # the lips region holds the lip FDPs and stays around the mouth
    for fdp in ("2.2", "2.3", "8.1", "8.2", "8.3", "8.4"):
        assert regions["lips"][data.landmarks[fdp]]
    assert lips[:, 1].max() < data.points[data.landmarks["9.15"], 1]  # below the nose
    left = regions["eyelid_left"]
    assert left[data.landmarks["3.1"]] and not left[data.landmarks["3.2"]]
    assert (data.points[left & skin, 0] > 0).all()  # +X is the face's left


def test_format_table_lists_worst_first():
    neutral, shapes = _random_face()
    cloned = {"s0": shapes["s0"], "s1": 0.5 * shapes["s1"], "s2": 0.9 * shapes["s2"]}
    text = format_table(evaluate(neutral, shapes, cloned))
    lines = text.splitlines()
    assert lines[0].split()[:4] == ["shape", "eq11", "%", "motion"]
    assert [line.split()[0] for line in lines[2:5]] == ["s1", "s2", "s0"]
    assert "overall (pooled)" in text


def test_plot_writes_a_png(tmp_path):
    from fmc_pipeline.evaluate import plot_vertex_errors

    points = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    path = plot_vertex_errors(points, np.array([[0, 1, 2], [1, 3, 2]]), np.array([0, 1, 2, 3.0]),
                              tmp_path / "e.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- the core on small benchmark cases -----------------------------------------------------

@lru_cache(maxsize=None)
def _small():
    return stored_remesh()


def _motion(case, deltas):
    return evaluate(case.target.points, case.reference, deltas, vertices=case.skin)["overall"]


# Measured when pinned (53 shapes; python -m benchmarks for the full-size cases):
#   small_warp:   this project 2.06 %, nearest vertex 20.0 %, Pandzic 21.2 %
#   small_remesh: this project 1.66 %, nearest vertex 4.6 %, Pandzic 1.96 %;
#                 3.49 % with the feature points kept on their vertices (decision 004)
# These pins are of the clone without the registration (it is on by default since decision 005
# was revised; its own pins follow).
PAPER = CloneSettings(register=False, transport="morph")
SMALL_WARP_BOUND = 2.7  # % motion error, 2.06 + 30 %
SMALL_REMESH_BOUND = 2.2  # % motion error, 1.66 + 30 %
# Issue 15 (docs/decisions/006), measured when pinned:
#   small_people (ICT onto a 2k remesh of person 1001): morph 21.2 %, rotation 15.56 %
#                (nearest vertex 13.07 %: between people of one linear model, copying the delta
#                is the right transport, and its sloppy correspondence costs it less than ours)
#   small_warp_remesh (ICT onto a 2k remesh of its skin, warped): morph 2.93 %, rotation 8.60 %,
#                nearest vertex 21.0 %
SMALL_PEOPLE_BOUND = {"morph": 27.5, "rotation": 20.2}  # + 30 %
SMALL_WARP_REMESH_BOUND = 3.8  # + 30 %
# With the registration (cloning.register, docs/decisions/005) and the default transport (auto,
# decision 006), measured when pinned: small_people 7.23 % (auto chose rotation; morph with the
# registration 14.17 %); small_warp_remesh 1.63 % (auto chose smooth; morph 2.20 %, rotation
# 8.38 %). Before transport auto the pins were 10.2 % (rotation) and 2.6 % (morph).
SMALL_PEOPLE_REGISTERED_BOUND = 8.7  # + 20 %
SMALL_WARP_REMESH_REGISTERED_BOUND = 1.95  # + 20 %, below morph's 2.20 %


def test_stored_remesh_lies_on_the_ict_surface():
    small, data = _small(), ict()
    on_source = small.remeshed.sample(data.skin_triangles, data.points[:9409])
    np.testing.assert_allclose(on_source, small.remeshed.points, atol=1e-9)
    assert 1900 <= len(small.remeshed.points) <= 2100
    assert len(set(small.landmarks.values())) == len(small.landmarks)


def test_cross_shape_motion_error_is_pinned_and_beats_nearest_vertex():
    case = case_small_warp(_small())
    ours = _motion(case, clone(case.source, case.target, case.shapes, case.fit_fdps,
                               PAPER).deltas)
    nearest = _motion(case, baselines.nearest_vertex(case.source, case.target, case.shapes,
                                                     case.fit_fdps).deltas)
    assert ours["motion"] < SMALL_WARP_BOUND, ours["motion"]
    assert ours["motion"] < nearest["motion"], (ours["motion"], nearest["motion"])


def test_cross_topology_motion_error_is_pinned_and_beats_pandzic():
    """On a 2k remesh of its own surface, where the Pandzic-style baseline is exact but for its
    landmark alignment. The bound stops the core from getting worse: tighten it when the core
    improves."""
    case = case_small_remesh(_small())
    deltas = clone(case.source, case.target, case.shapes, case.fit_fdps, PAPER).deltas
    assert all(np.isfinite(d).all() for d in deltas.values())
    ours = _motion(case, deltas)
    assert ours["motion"] < SMALL_REMESH_BOUND, ours["motion"]
    pandzic = _motion(case, baselines.pandzic(case.source, case.target, case.shapes,
                                              case.fit_fdps).deltas)
    assert ours["motion"] < pandzic["motion"], (ours["motion"], pandzic["motion"])


def test_between_people_motion_error_is_pinned_for_both_transports():
    """Another person (ICT FaceKit identity 1001, remeshed): the right motion is the source's own
    delta, so carrying it in the local frame beats carrying it through G."""
    case = case_small_people(stored_people_remesh())
    errors = {}
    for transport, bound in SMALL_PEOPLE_BOUND.items():
        deltas = clone(case.source, case.target, case.shapes, case.fit_fdps,
                       CloneSettings(transport=transport, register=False)).deltas
        errors[transport] = _motion(case, deltas)["motion"]
        assert errors[transport] < bound, (transport, errors[transport])
    assert errors["rotation"] < 0.85 * errors["morph"], errors


def test_remeshed_warp_motion_error_is_pinned_and_beats_nearest_vertex():
    """A warp scales motion: through G (the default) it is carried; copied, it is not."""
    case = case_small_warp_remesh(_small())
    ours = _motion(case, clone(case.source, case.target, case.shapes, case.fit_fdps,
                               PAPER).deltas)
    nearest = _motion(case, baselines.nearest_vertex(case.source, case.target, case.shapes,
                                                     case.fit_fdps).deltas)
    assert ours["motion"] < SMALL_WARP_REMESH_BOUND, ours["motion"]
    assert ours["motion"] < 0.25 * nearest["motion"], (ours["motion"], nearest["motion"])


def test_registration_is_pinned_between_people_and_on_a_remeshed_warp():
    """The registration moves the fitted source onto the target's surface, and the target binds
    there; the default transport tells another person (motion kept, turned) from a warp of the
    source (motion carried through the smooth map between them)."""
    people = case_small_people(stored_people_remesh())
    result = clone(people.source, people.target, people.shapes, people.fit_fdps,
                   CloneSettings())
    assert result.report["transport"]["chosen"] == "rotation"
    error = _motion(people, result.deltas)["motion"]
    assert error < SMALL_PEOPLE_REGISTERED_BOUND, error
    warp = case_small_warp_remesh(_small())
    result = clone(warp.source, warp.target, warp.shapes, warp.fit_fdps, CloneSettings())
    assert result.report["transport"]["chosen"] == "smooth"
    error = _motion(warp, result.deltas)["motion"]
    assert error < SMALL_WARP_REMESH_REGISTERED_BOUND, error


def test_the_fine_registration_pass_pays_between_people_and_waits_for_a_fine_enough_target():
    """The last registration pass on a finer graph (decision 005) runs only onto another face,
    and only where the target's median edge is at most 0.75x its spacing: the 2k CI target
    (edges 0.14 ENS0) is too coarse for the default 0.14, and at 0.19 it runs and lowers the
    error (measured when pinned: 7.23 -> 6.53 %)."""
    people = case_small_people(stored_people_remesh())
    errors = {}
    for spacing in (0.14, 0.19):
        result = clone(people.source, people.target, people.shapes, people.fit_fdps,
                       CloneSettings(register_fine_spacing=spacing))
        assert result.report["registration"]["fine_pass"] == (spacing == 0.19)
        errors[spacing] = _motion(people, result.deltas)["motion"]
    assert errors[0.19] < 0.95 * errors[0.14], errors
    assert errors[0.19] < 7.2, errors  # 6.53 + 10 %
    # a smooth deformation of the source needs no finer graph: the coarse one fits it (the
    # cubic map's residual is under auto_residual), so the pass is not run however fine
    warp = case_small_warp_remesh(_small())
    result = clone(warp.source, warp.target, warp.shapes, warp.fit_fdps,
                   CloneSettings(register_fine_spacing=0.25))
    assert result.report["transport"]["smooth_map_residual"] < 0.01
    assert not result.report["registration"]["fine_pass"]


def test_sliding_feature_points_earns_its_keep_on_a_coarse_target():
    """Decision 004: with the target's feature points held on their vertices, G bends to reach
    their quantisation error (3.49 % against 1.66 % when pinned)."""
    case = case_small_remesh(_small())
    held = clone(case.source, case.target, case.shapes, case.fit_fdps,
                 CloneSettings(slide_rounds=0, register=False, transport="morph")).deltas
    slid = clone(case.source, case.target, case.shapes, case.fit_fdps, PAPER).deltas
    assert _motion(case, slid)["motion"] < 0.6 * _motion(case, held)["motion"]
