"""The source side of a clone, kept across targets (cloning/source_cache.py): the same result as
a clone without it, bit for bit, with the source's work done once."""

import numpy as np
import pytest
from synthetic import slit_face

import fmc_pipeline.cloning.clone as clone_module
from fmc_pipeline.cloning.clone import CloneSettings, Face, clone
from fmc_pipeline.cloning.source_cache import SourceCache, parts_key
from fmc_pipeline.landmarks import REQUIRED_FDPS


def _faces():
    points, triangles, landmarks, _ = slit_face()
    # a zero-area triangle on the source: its skin warning must reach every report
    source = Face(points, np.vstack([triangles, [[0, 0, 1]]]), landmarks, label="source")
    x, y, z = points.T
    warped = np.stack([1.1 * x + 0.05 * np.sin(3 * y), 0.95 * y, z + 0.1 * x * y], axis=1)
    sheared = points @ np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.05], [0.0, 0.0, 0.9]])
    targets = [Face(p, triangles, landmarks, label="target") for p in (warped, sheared)]
    bump = np.zeros_like(points)
    bump[landmarks["2.2"]] = [0.0, 0.02, 0.01]
    lift = np.zeros_like(points)
    lift[[landmarks["3.2"], landmarks["3.1"]]] = [0.0, 0.015, 0.0]
    return source, targets, [("bump", bump), ("lift", lift)]


def _same(a, b):
    assert a.deltas.keys() == b.deltas.keys()
    for name in a.deltas:
        assert a.deltas[name].tobytes() == b.deltas[name].tobytes(), name
    report_a = {k: v for k, v in a.report.items() if k != "timings_s"}
    report_b = {k: v for k, v in b.report.items() if k != "timings_s"}
    assert report_a == report_b
    assert a.warnings == b.warnings


def test_a_cached_source_clones_every_target_as_a_fresh_clone_does(monkeypatch):
    source, targets, shapes = _faces()
    fdps = [f for f in REQUIRED_FDPS if f in source.landmarks]
    settings = CloneSettings(register=False)
    fresh = [clone(source, target, shapes, fdps, settings) for target in targets]
    walks = []
    real = clone_module.find_openings
    monkeypatch.setattr(clone_module, "find_openings",
                        lambda graph, marks, warnings, label, walk:
                        walks.append(label) or real(graph, marks, warnings, label, walk))
    cache = SourceCache()
    cached = [clone(source, target, shapes, fdps, settings, source_cache=cache)
              for target in targets]
    for a, b in zip(fresh, cached):
        _same(a, b)
    assert any("zero-area" in w for w in cached[1].warnings)
    # the source's contours were walked for the first target only; the target's for each
    assert walks == ["source", "target", "target"]
    assert len(cache) == 6  # fapu, skin, graph, openings, movable, labels


def test_other_parts_other_shapes_or_another_face_are_not_served_from_the_cache():
    source, targets, shapes = _faces()
    fdps = [f for f in REQUIRED_FDPS if f in source.landmarks]
    settings = CloneSettings(register=False)
    cache = SourceCache()
    clone(source, targets[0], shapes, fdps, settings, source_cache=cache)
    # a part on the source changes its skin; one shape fewer changes the moving vertices
    with_part = Face(source.points, source.triangles, source.landmarks,
                     {"patch": np.arange(40)}, "source")
    _same(clone(with_part, targets[0], shapes, fdps, settings),
          clone(with_part, targets[0], shapes, fdps, settings, source_cache=cache))
    _same(clone(source, targets[1], shapes[:1], fdps, settings),
          clone(source, targets[1], shapes[:1], fdps, settings, source_cache=cache))
    moved = Face(source.points + [0.0, 0.0, 0.1], source.triangles, source.landmarks,
                 label="source")
    _same(clone(moved, targets[1], shapes, fdps, settings),
          clone(moved, targets[1], shapes, fdps, settings, source_cache=cache))
    assert parts_key({"patch": np.arange(40)}) != parts_key({"patch": np.arange(41)})


def test_a_kept_array_cannot_be_written_into():
    source, targets, shapes = _faces()
    cache = SourceCache()
    kept = cache.get(source.points, "skin", lambda w: (np.ones(3, dtype=bool), np.zeros(2)), [])
    with pytest.raises(ValueError, match="read-only"):
        kept[0][0] = False
    calls = []
    again = cache.get(source.points, "skin", lambda w: calls.append(1), [])
    assert again is kept and not calls
