"""Plausibility checks of landmark files (fmc_pipeline/landmarks/checks.py) and their commands.

Known answers: the shipped sample files and the ICT full head pass; a swapped pair, a mirrored
file and a file made for another mesh fail, naming the feature points; the same holds in any
pose and at any scale, since the checks measure in the face's own frame.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import REPO, SAMPLE
from scipy.spatial.transform import Rotation

from fmc_pipeline.cli import main
from fmc_pipeline.io import read_face
from fmc_pipeline.landmarks import load_landmarks
from fmc_pipeline.landmarks.checks import PAIRS, check_landmarks, face_frame
from fmc_pipeline.mpeg4.fdps import FDPS

ICT = SAMPLE / "ict_face.glb"
MP = SAMPLE / "mediapipe_face.obj"
ICT_POINTS = SAMPLE / "ict_face.landmarks.json"
MP_POINTS = SAMPLE / "mediapipe_face.landmarks.json"


@pytest.fixture(scope="module")
def faces():
    ict, mp = read_face(ICT), read_face(MP)
    return {"ict": (ict.mesh.points, ict.mesh.triangles(), load_landmarks(ICT_POINTS).points),
            "mp": (mp.mesh.points, mp.mesh.triangles(), load_landmarks(MP_POINTS).points)}


def errors(findings):
    return [f for f in findings if f.severity == "error"]


def mirrored(points):
    out = dict(points)
    for left, right in PAIRS:
        if left in points:
            out[left], out[right] = points[right], points[left]
    return out


@pytest.mark.parametrize("name", ["ict", "mp"])
def test_the_sample_files_pass_without_a_finding(faces, name):
    vertices, triangles, points = faces[name]
    assert check_landmarks(vertices, triangles, points) == []


def test_the_ict_full_head_passes(shared_data):
    head = read_face(shared_data / "ict-facekit" / "generic_neutral_mesh.obj")
    points = load_landmarks(REPO / "tests" / "data" / "ict_full.landmarks.json")
    assert check_landmarks(head.mesh.points, head.mesh.triangles(), points.points,
                           mesh_name=head.mesh.name, file_mesh_name=points.mesh) == []


def test_the_frame_is_mpeg4s_on_the_samples(faces):
    """+X is the face's own left, +Y up, gaze +Z on both sample faces (docs/landmarks.md)."""
    for vertices, triangles, points in faces.values():
        frame = face_frame(vertices, triangles, points)
        assert frame.left @ [1, 0, 0] > 0.99
        assert frame.up @ [0, 1, 0] > 0.99
        assert frame.gaze @ [0, 0, 1] > 0.99
        assert frame.scale == pytest.approx(
            np.linalg.norm(vertices[points["3.7"]] - vertices[points["3.12"]]))


@pytest.mark.parametrize("name", ["ict", "mp"])
def test_swapped_inner_lips_are_an_error_naming_both(faces, name):
    vertices, triangles, points = faces[name]
    swapped = {**points, "2.2": points["2.3"], "2.3": points["2.2"]}
    (only,) = check_landmarks(vertices, triangles, swapped)
    assert only.severity == "error" and only.fdps == ("2.2", "2.3")
    assert only.message == "2.2 (upper inner lip) is below 2.3 (lower inner lip): swapped?"


@pytest.mark.parametrize("person", range(1001, 1007))
def test_closed_lips_pressed_together_pass_and_their_swaps_do_not(faces, shared_data, person):
    """ICT's six other people (../shared/data: their known points are the sample's): on three
    of them (1002, 1003, 1006) the closed inner lips overlap by up to 0.0066 D, so upper lies a
    little below lower although each point is on its own lip; the surface says which (the
    upper lip's slit faces down). A swap of 2.2/2.3 or 2.6/2.8 is caught on all six, by the
    height where the lips part and by the facing where they press together."""
    from benchmarks.cases import identity_points

    _, triangles, points = faces["ict"]
    vertices = identity_points(person)
    assert errors(check_landmarks(vertices, triangles, points)) == []
    for upper, lower in (("2.2", "2.3"), ("2.6", "2.8")):
        swapped = {**points, upper: points[lower], lower: points[upper]}
        (only,) = errors(check_landmarks(vertices, triangles, swapped))
        assert only.fdps == (upper, lower) and only.message.endswith(": swapped?")


@pytest.mark.parametrize("name", ["ict", "mp"])
def test_a_mesh_wound_inside_out_is_one_error_that_says_so_not_a_mirrored_file(faces, name):
    """Triangles reversed: the normals point into the head, so the frame's gaze is backwards
    and every pair reads mirrored; the checks say what is wrong with the mesh instead, and
    still read the file in the mesh's true frame (a swap on it is caught as well)."""
    from fmc_pipeline.landmarks.checks import INSIDE_OUT

    vertices, triangles, points = faces[name]
    inward = triangles[:, ::-1]
    (only,) = check_landmarks(vertices, inward, points)
    assert only.severity == "error" and only.message == INSIDE_OUT
    swapped = {**points, "2.2": points["2.3"], "2.3": points["2.2"]}
    assert [f.fdps for f in errors(check_landmarks(vertices, inward, swapped))] == [
        (), ("2.2", "2.3")]
    # a mirrored file on the sound mesh is still the mirrored file (its nose is in front)
    (mirror,) = check_landmarks(vertices, triangles, mirrored(points))
    assert mirror.message.startswith("the file is mirrored")


@pytest.mark.parametrize("pair, words", [
    (("3.1", "3.3"), "3.1 (left upper lid) is below 3.3 (left lower lid)"),
    (("3.7", "3.11"), "3.11 (left eye inner corner) is outside 3.7 (left eye outer corner)"),
    (("8.3", "8.4"), "8.3 (left outer lip corner) is right of 8.4 (right outer lip corner)"),
])
def test_other_swaps_are_errors(faces, pair, words):
    vertices, triangles, points = faces["ict"]
    a, b = pair
    found = errors(check_landmarks(vertices, triangles, {**points, a: points[b], b: points[a]}))
    assert any(words in f.message for f in found), found


@pytest.mark.parametrize("name", ["ict", "mp"])
def test_a_mirrored_file_is_one_error_that_says_so(faces, name):
    vertices, triangles, points = faces[name]
    found = check_landmarks(vertices, triangles, mirrored(points))
    assert [f.severity for f in found] == ["error"]
    assert found[0].message.startswith("the file is mirrored: ")
    assert {"3.7", "3.12", "2.4", "2.5"} <= set(found[0].fdps)


def test_a_file_made_for_another_mesh_fails_and_names_the_mesh(faces):
    """The MediaPipe face's file on the ICT face: every index is in range, nothing fits."""
    vertices, triangles, _ = faces["ict"]
    found = check_landmarks(vertices, triangles, faces["mp"][2], mesh_name="ict_face",
                            file_mesh_name="mediapipe_face")
    assert len(errors(found)) > 10
    assert found[-1].severity == "warning"
    assert found[-1].message == ("the file was made for mesh 'mediapipe_face', it is used on "
                                 "'ict_face'")


def test_a_midline_point_off_the_plane_and_a_point_on_the_back(faces):
    vertices, triangles, points = faces["ict"]
    moved = {**points, "9.3": points["5.1"]}
    found = errors(check_landmarks(vertices, triangles, moved))
    assert any(f.fdps == ("9.3",) and "off the face's symmetry plane" in f.message
               for f in found)
    back = int(np.argmin(vertices[:9409, 2]))  # the rearmost vertex of the ICT face mesh
    found = errors(check_landmarks(vertices, triangles, {**points, "5.3": back}))
    assert any(f.fdps == ("5.3",) and "back of the head" in f.message for f in found), found


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_checks_do_not_depend_on_pose_or_scale(faces, seed):
    """Turned, lying down, scaled and shifted: the same verdicts (the frame is the face's)."""
    vertices, triangles, points = faces["mp"]
    turn = Rotation.random(random_state=seed).as_matrix()
    posed = (vertices @ turn.T) * 37.0 + [5.0, -2.0, 100.0]
    assert check_landmarks(posed, triangles, points) == []
    swapped = {**points, "2.2": points["2.3"], "2.3": points["2.2"]}
    assert [f.fdps for f in check_landmarks(posed, triangles, swapped)] == [("2.2", "2.3")]
    assert check_landmarks(posed, triangles, mirrored(points))[0].message.startswith(
        "the file is mirrored")


def test_every_finding_names_known_fdps(faces):
    vertices, triangles, _ = faces["ict"]
    for finding in check_landmarks(vertices, triangles, faces["mp"][2]):
        assert finding.severity in ("error", "warning")
        assert all(f in FDPS for f in finding.fdps)
        assert "\n" not in finding.message


# --- the commands -------------------------------------------------------------------------------


def test_landmarks_check_command_passes_the_samples(capsys):
    assert main(["landmarks", "check", str(ICT), str(ICT_POINTS)]) == 0
    assert "ok: " in capsys.readouterr().out
    # the USD copy of the target carries its points on the mesh
    assert main(["landmarks", "check", str(SAMPLE / "mediapipe_face.usda")]) == 0


def test_landmarks_check_command_refuses_a_swap_in_one_line(tmp_path, capsys):
    document = json.loads(ICT_POINTS.read_text())
    document["points"]["2.2"], document["points"]["2.3"] = (document["points"]["2.3"],
                                                            document["points"]["2.2"])
    bad = tmp_path / "swapped.landmarks.json"
    bad.write_text(json.dumps(document))
    assert main(["landmarks", "check", str(ICT), str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"error: {bad}: points: 1 implausible feature point placement(s) on "
                          f"the ict_face mesh: 2.2 (upper inner lip) is below 2.3 (lower inner "
                          f"lip): swapped?")


def test_run_and_validate_stop_on_a_swapped_target_file_unless_told(workspace, capsys):
    def swap(points):
        points["2.2"], points["2.3"] = points["2.3"], points["2.2"]

    config = workspace.small_config()  # (copies the target's file as the source's first)
    workspace.edit_landmarks("mediapipe_face", swap)
    for command in ("validate", "run"):
        assert main([command, "-q", config]) == 2
        err = capsys.readouterr().err
        assert "mediapipe_face.landmarks.json: points: " in err
        assert "2.2 (upper inner lip) is below 2.3 (lower inner lip): swapped?" in err
    assert not workspace.path("out").exists()
    assert main(["validate", "-q", "--no-landmark-checks", config]) == 0
    small = {"path": "in/small.obj", "landmarks": "in/small.landmarks.json",
             "blendshapes": {"jaw": "in/small_jaw.obj"}}
    off = workspace.config("off.yaml", source=small, parts=None, target={
        "path": "in/mediapipe_face.obj", "landmarks": "in/mediapipe_face.landmarks.json",
        "landmark_checks": False})
    assert main(["validate", "-q", off]) == 0


def test_soft_findings_go_to_the_report_as_warnings(workspace):
    """A midline point 0.1 D off the symmetry plane is odd, not impossible: a warning in the
    report, and the run goes on."""
    def nudge(points):
        points["9.12"] = 399  # 0.9 cm left of the nose bridge (D = 8.9 cm)

    report = workspace.path("out/report.json")
    config = workspace.small_config(report=str(report))
    workspace.edit_landmarks("mediapipe_face", nudge)
    assert main(["run", "-q", config]) == 0
    warnings = json.loads(report.read_text())["warnings"]
    assert ("target: landmarks: 9.12 (Middle lower edge of nose bone (or nose bump)) is 0.10 "
            "eye-corner distances off the face's symmetry plane") in warnings


def test_landmarks_check_finds_the_file_beside_the_face(tmp_path, capsys):
    """No file given and none stored on the mesh: FACE's stem .landmarks.json beside it (where
    landmarks edit saves), or one line saying neither is there."""
    import shutil

    face = tmp_path / "mediapipe_face.obj"
    shutil.copyfile(MP, face)
    assert main(["landmarks", "check", str(face)]) == 2
    assert capsys.readouterr().err == (
        f"error: {face}: LANDMARKS: mediapipe_face.obj stores no feature points and there is no "
        f"mediapipe_face.landmarks.json beside it; give a landmarks file\n")
    shutil.copyfile(MP_POINTS, tmp_path / "mediapipe_face.landmarks.json")
    assert main(["landmarks", "check", str(face)]) == 0
    assert capsys.readouterr().out.startswith(
        f"ok: {tmp_path / 'mediapipe_face.landmarks.json'}: 57 feature points plausible")
