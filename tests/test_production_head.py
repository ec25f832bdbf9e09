"""The production case with known answers, small: ICT's full head with every one of its 17 parts
remeshed to ~15 % (stored: benchmarks/data/ict_head_small.npz, 4,584 vertices with the hat) and
the whole smoothly warped, cloned from ICT's face (the shipped sample). The answers are ICT's
own full-head shapes carried through the same remesh and warp (benchmarks/head.py); the full
size is `python -m benchmarks.avatars`. Pinned: the issue's targets, which the paper's method
(every vertex bound, no contact) misses on the same case.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from benchmarks import avatars, head
from fmc_pipeline.cli import main
from fmc_pipeline.cloning.clone import CloneSettings
from fmc_pipeline.io import read_face

REPO = Path(__file__).resolve().parents[1]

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
    assert lips["closure_source"]["mouth"] == pytest.approx(-0.26, abs=0.01)
    assert abs(lips["closure"]["mouth"] - lips["closure_source"]["mouth"]) <= 0.02
    assert all(runs[True]["targets"][k]["met"] for k in runs[True]["targets"])


def test_the_static_parts_do_not_move(runs):  # the hat and the eye blend meshes
    assert all(row["static_motion"] == 0.0 for row in runs[True]["shapes"].values())


def test_the_shipped_head_config_clones_the_exported_case(tmp_path):
    """configs/head.yaml (the README's picture grid) on the small case written as the README
    says: its roles are the benchmark's, and the run writes every shape onto every part with
    the static parts still."""
    config = yaml.safe_load((REPO / "configs" / "head.yaml").read_text())
    assert {p["name"]: p.get("role", "rigid") for p in config["parts"]} == head.ROLES
    head.export(tmp_path / "out" / "head_case", remeshed=head.stored_small())
    (tmp_path / "configs").mkdir()
    for side in ("path", "landmarks"):
        config["source"][side] = str(REPO / "configs" / config["source"][side])
    (tmp_path / "configs" / "head.yaml").write_text(yaml.safe_dump(config))
    assert main(["run", "--quiet", str(tmp_path / "configs" / "head.yaml")]) == 0
    out = read_face(tmp_path / "out" / "head_case" / "head.glb")
    assert out.mesh.vertex_count == 4584 and len(out.blendshapes) == 53
    shapes = {s.name: s.deltas for s in out.blendshapes}
    exported = read_face(tmp_path / "out" / "head_case" / "head.obj").mesh.groups
    # the glTF keeps the OBJ's vertex order: the groups index it
    for part in ("Hat", "EyeBlendLeft", "EyeBlendRight"):
        assert all(np.abs(d[exported[part]]).max() == 0 for d in shapes.values())
    assert np.abs(shapes["jawOpen"][exported["Teeth"]]).max() > 0.5  # the lower teeth drop


def test_points_detected_on_the_whole_head_clone_it_nearly_as_well_as_known_ones():
    """`landmarks: auto` on a production head: the real model on the whole multi-part mesh
    (lashes, occlusion and tear-line shells, mouth socket, teeth, a hat) and on the source, the
    points fitted as a run fits detected ones. The face's motion error stays within 1.25x of the
    known points' (measured 1.09x at this size) and the mouth's inside, which the interior
    steps move from the feature points' mouth corners, within 1.05x (0.99x)."""
    from benchmarks.landmarks import DETECTED, clone_scores
    from fmc_pipeline.landmarks import REQUIRED_FDPS
    from fmc_pipeline.landmarks.detect import detect_landmarks

    case = head.build(head.stored_small(), SHAPES)
    source = detect_landmarks(case.source.points, case.source.triangles).points
    target = detect_landmarks(case.target.points, case.target.triangles).points
    assert set(REQUIRED_FDPS) <= set(source) and set(REQUIRED_FDPS) <= set(target)
    known = clone_scores(case, case.source.landmarks, case.target.landmarks)
    detected = clone_scores(case, source, target, DETECTED)
    assert set(known) == set(detected) == {"skin", "interior"}
    assert known["skin"] < 0.1 * known["interior"]  # the two are scored apart: 2.2 and 37.6 %
    assert detected["skin"] <= 1.25 * known["skin"]
    assert detected["interior"] <= 1.05 * known["interior"]
