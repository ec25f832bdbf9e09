"""Contact: a blink closes the target's eye by the fraction of its own opening the source's
closes, on ICT's face onto a smooth warp of itself (whose lids, carried through G alone, stop
2.3 % of the opening short of the source's closure; measured without the registration, which
brings them to 1.8 % short)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.cases import case_warp
from fmc_pipeline.cloning.clone import CloneSettings, clone
from fmc_pipeline.evaluate import closure, largest_openings

SHAPES = ["eyeBlink_L", "eyeBlink_R", "jawOpen", "mouthClose"]


@pytest.fixture(scope="module")
def warp_clones():
    case = case_warp(SHAPES)
    return case, {on: clone(case.source, case.target, case.shapes, case.fit_fdps,
                            CloneSettings(contact=on, register=False), case.parts)
                      for on in (False, True)}


def test_a_blink_closes_the_targets_eye_as_far_as_the_sources(warp_clones):
    case, results = warp_clones
    source = closure(case.source.points, dict(case.shapes)["eyeBlink_L"], case.source.landmarks)
    bound = closure(case.target.points, results[False].deltas["eyeBlink_L"],
                    case.target.landmarks)
    closed = closure(case.target.points, results[True].deltas["eyeBlink_L"],
                     case.target.landmarks)
    assert source["eye_left"] == pytest.approx(0.0695, abs=1e-3)  # ICT's own blink: 7 % open
    assert bound["eye_left"] - source["eye_left"] > 0.02  # through G alone: 2.3 % short
    assert closed["eye_left"] == pytest.approx(source["eye_left"], abs=1e-9)
    assert closed["eye_right"] == pytest.approx(1.0, abs=1e-3)  # the other eye stays open
    report = results[True].report["closed_like_the_source"]
    assert set(report["eyeBlink_L"]) == {"eye_left"}
    assert report["eyeBlink_L"]["eye_left"]["before"] == pytest.approx(bound["eye_left"])


def test_the_correction_is_smooth_and_stays_on_the_lid(warp_clones):
    case, results = warp_clones
    change = results[True].deltas["eyeBlink_L"] - results[False].deltas["eyeBlink_L"]
    moved = np.linalg.norm(change, axis=1)
    marks = case.target.landmarks
    for corner in ("3.7", "3.11"):  # the eye's corners do not move apart
        assert moved[marks[corner]] == pytest.approx(0.0, abs=1e-12)
    upper_mid = marks["3.1"]
    assert moved[upper_mid] == pytest.approx(moved.max())  # most at the mid-point of the lid
    # nothing beyond one iris diameter of the eye
    irisd = results[True].report["fapu"]["source"]["irisd0"]
    far = np.linalg.norm(case.target.points - case.target.points[upper_mid], axis=1) > 3 * irisd
    assert (moved[far] == 0).all()
    # a small fix on top of the carried blink (its motion error on the warp: 2.55 -> 3.24 %)
    assert 0 < moved.max() < 0.05 * np.linalg.norm(case.reference["eyeBlink_L"], axis=1).max()


def test_lips_that_meet_at_rest_close_by_the_fraction_of_their_widest_opening(warp_clones):
    """ICT's lips touch in the neutral pose (gap 0.08 cm): a fraction of that gap means
    nothing, so a shut opening is measured along the mouth plane's normal as a fraction of the
    widest opening the shapes make (jawOpen's). mouthClose moves the source's lips together by
    1.26 of that; the target's are made to do the same of its own, so jawOpen + mouthClose
    meets on both; jawOpen itself (an opening, not a contact) is left as G carried it."""
    case, results = warp_clones
    report = results[True].report["closed_like_the_source"]
    assert "jawOpen" not in report
    np.testing.assert_array_equal(results[True].deltas["jawOpen"],
                                  results[False].deltas["jawOpen"])
    done = report["mouthClose"]["mouth"]
    assert done["source"] == pytest.approx(-1.26, abs=0.01)
    assert done["after"] == done["source"] and done["before"] != done["source"]
    source_shapes = dict(case.shapes)
    both = {"source": closure(case.source.points,
                              source_shapes["jawOpen"] + source_shapes["mouthClose"],
                              case.source.landmarks,
                              largest_openings(case.source.points, source_shapes,
                                               case.source.landmarks))}
    for on in (False, True):
        deltas = results[on].deltas
        both[on] = closure(case.target.points, deltas["jawOpen"] + deltas["mouthClose"],
                           case.target.landmarks,
                           largest_openings(case.target.points, deltas, case.target.landmarks))
    assert both["source"]["mouth"] == pytest.approx(-0.26, abs=0.01)  # ICT's lips cross a little
    assert abs(both[True]["mouth"] - both["source"]["mouth"]) < 0.005
    assert abs(both[True]["mouth"] - both["source"]["mouth"]) < \
        abs(both[False]["mouth"] - both["source"]["mouth"])
