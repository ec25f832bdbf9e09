"""The production case with known answers, small: ICT's full head with every one of its 17 parts
remeshed to ~15 % (stored: benchmarks/data/ict_head_small.npz, 4,584 vertices with the hat) and
the whole smoothly warped, cloned from ICT's face (the shipped sample). The answers are ICT's
own full-head shapes carried through the same remesh and warp (benchmarks/head.py); the full
size is `python -m benchmarks.avatars`. Pinned: the issue's targets, which the paper's method
(every vertex bound, no contact) misses on the same case.
"""

from __future__ import annotations

import pytest

from benchmarks import avatars, head
from fmc_pipeline.cloning.clone import CloneSettings

SHAPES = ["jawOpen", "mouthClose", "eyeBlink_L"]
SPEC = {"name": "head_small", "share": 0.15, "seed": 9, "warp": "smooth_warp"}


@pytest.fixture(scope="module")
def runs():
    if not head.ICT.is_dir():
        pytest.fail(f"{head.ICT} is missing: the tests need ../shared/data beside the checkout")
    remeshed = head.stored_small()
    return {on: avatars.production(SPEC, CloneSettings(interior=on, contact=on), remeshed,
                                   SHAPES) for on in (False, True)}


def test_every_part_is_remeshed_and_scored(runs):
    run = runs[True]
    assert set(run["parts"]) == {*head.PARTS, "Hat"}
    assert run["target_vertices"] == sum(run["parts"].values()) == 4584
    jaw = run["shapes"]["jawOpen"]["motion_error"]
    # every part the answer moves has its motion error: face, mouth socket, gums, teeth
    assert {"Face", "MouthSocket", "GumsTongue", "Teeth"} <= set(jaw)
    assert jaw["Face"] < 0.04  # the skin itself: 2.6 %


def test_the_mouth_socket_stretches_no_more_than_icts_own(runs):
    on, off = (runs[k]["shapes"]["jawOpen"] for k in (True, False))
    own = on["stretch_source"]["MouthSocket"]  # ICT's jawOpen on its own head: 2.61
    assert on["stretch"]["MouthSocket"] <= 1.25 * own  # 2.44
    # every vertex bound: the socket's curtains (3.24 at this size, 1.85x ICT's at 60 %)
    assert off["stretch"]["MouthSocket"] > 1.2 * on["stretch"]["MouthSocket"]
    assert on["stretch"]["Teeth"] == pytest.approx(1.0, abs=0.02)  # teeth rigid, tooth by tooth


def test_the_blink_and_the_lips_close_as_far_as_the_sources(runs):
    on, off = runs[True]["shapes"], runs[False]["shapes"]
    blink, lips = on["eyeBlink_L"], on[avatars.COMBINED]
    assert abs(blink["closure"]["eye_left"] - blink["closure_source"]["eye_left"]) <= 0.02
    assert abs(off["eyeBlink_L"]["closure"]["eye_left"]
               - blink["closure_source"]["eye_left"]) > 0.02  # G alone stops short
    # lips shut at rest: jawOpen + mouthClose, as a fraction of the widest opening (jawOpen's)
    assert lips["closure_source"]["mouth"] == pytest.approx(-0.23, abs=0.01)
    assert abs(lips["closure"]["mouth"] - lips["closure_source"]["mouth"]) <= 0.02
    assert all(runs[True]["targets"][k]["met"] for k in runs[True]["targets"])


def test_the_static_hat_does_not_move(runs):
    assert all(row["static_motion"] == 0.0 for row in runs[True]["shapes"].values())
