"""Landmark detection with the real MediaPipe model (fmc_pipeline/landmarks/detect.py).

Known answers: on MediaPipe's canonical face, vertex i IS Face Mesh landmark i, so the sample's
file (configs/sample/mediapipe_face.landmarks.json) is the right answer for every FDP. The mesh
has 468 vertices, which keeps these real-model runs to about a second each; the accuracy on the
ICT face and head is measured by ``python -m benchmarks.landmarks``, not here.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import SAMPLE
from scipy.spatial.transform import Rotation

from fmc_pipeline.cli import main
from fmc_pipeline.errors import AssetError
from fmc_pipeline.io import read_face
from fmc_pipeline.landmarks import REQUIRED_FDPS, load_landmarks
from fmc_pipeline.landmarks.checks import check_landmarks
from fmc_pipeline.landmarks.detect import (
    DETECTED_BY,
    MEDIAPIPE_INDEX,
    OUTLINE_FDPS,
    detect_landmarks,
)

MP = SAMPLE / "mediapipe_face.obj"
KNOWN = load_landmarks(SAMPLE / "mediapipe_face.landmarks.json").points


@pytest.fixture(scope="module")
def face():
    asset = read_face(MP)
    return asset.mesh.points, asset.mesh.triangles()


@pytest.fixture(scope="module")
def upright(face):
    return detect_landmarks(*face)


def errors_in_eye_corner_distances(vertices, points):
    scale = np.linalg.norm(vertices[KNOWN["3.7"]] - vertices[KNOWN["3.12"]])
    return {f: float(np.linalg.norm(vertices[points[f]] - vertices[KNOWN[f]]) / scale)
            for f in KNOWN if f in points}


def test_the_mapping_is_the_sample_files(face):
    """MediaPipe index -> FDP is the canonical face's file, where vertex i is landmark i."""
    assert MEDIAPIPE_INDEX == KNOWN


def test_the_canonical_face_gets_every_fdp_near_its_own_landmark(face, upright):
    vertices, triangles = face
    # no eye meshes: no pupils; the jaw corners on the outline are left out; nothing else missing
    assert set(upright.points) == set(KNOWN) - OUTLINE_FDPS
    assert len(set(upright.points.values())) == len(upright.points)
    error = errors_in_eye_corner_distances(vertices, upright.points)
    required = [error[f] for f in REQUIRED_FDPS]
    # measured 0.06 median, 0.17 worst (one front view, nearest vertex: about 0.05-0.06)
    assert np.median(required) < 0.08
    assert max(required) < 0.25
    assert check_landmarks(vertices, triangles, upright.points) == []
    assert upright.up @ [0, 1, 0] > 0.95 and upright.gaze @ [0, 0, 1] > 0.95
    assert all(d.views >= 1 for d in upright.diagnostics.values())


TURNS = {"lying on its back": ("x", -90), "turned 90 degrees": ("y", 90),
         # between two axis views: MediaPipe finds it from neither (the views half-way do)
         "turned 45 degrees": ("y", 45), "turned -50 degrees": ("y", -50)}


@pytest.mark.parametrize("turn", TURNS)
def test_a_face_lying_down_or_turned_is_found_the_same(face, upright, turn):
    vertices, triangles = face
    rotation = Rotation.from_euler(*TURNS[turn], degrees=True)
    found = detect_landmarks(vertices @ rotation.as_matrix().T * 10.0, triangles)
    assert found.views_searched > 1  # the upright front view saw no face
    assert rotation.apply([0.0, 1.0, 0.0]) @ found.up > 0.95
    error = errors_in_eye_corner_distances(vertices, found.points)
    upright_error = errors_in_eye_corner_distances(vertices, upright.points)
    assert np.median([error[f] for f in REQUIRED_FDPS]) < 0.08
    assert np.median(list(error.values())) < np.median(list(upright_error.values())) + 0.02


def test_a_head_on_a_body_is_found_close_up(face):
    """The face on a body four times its height, one mesh (a character not split into
    meshes): too small in any view of the whole for MediaPipe, it is found in a view of the
    mesh's top, and every point lies on the face, not the body."""
    import trimesh

    vertices, triangles = face
    height = float(np.ptp(vertices[:, 1]))
    body = trimesh.creation.capsule(height=4 * height, radius=height / 2, count=[32, 32])
    below = np.asarray(body.vertices)[:, [0, 2, 1]]  # standing along +Y
    below[:, 1] += vertices[:, 1].min() - below[:, 1].max() + 0.05 * height
    below[:, 2] += vertices[:, 2].min() - 0.3 * below[:, 2].max()
    found = detect_landmarks(np.vstack([vertices, below]),
                             np.vstack([triangles, np.asarray(body.faces) + len(vertices)]))
    assert found.views_searched > 72  # not in any view of the whole figure
    assert set(REQUIRED_FDPS) <= set(found.points)
    assert max(found.points.values()) < len(vertices)
    error = errors_in_eye_corner_distances(vertices, found.points)
    assert np.median([error[f] for f in REQUIRED_FDPS]) < 0.08  # measured 0.027


def test_no_face_is_a_clear_error():
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=3)
    with pytest.raises(AssetError, match=r"^no face found in any of 120 views; is it a head\? "
                                         r"choose the head mesh \(--mesh, or mesh: in a "
                                         r"config\)$"):
        detect_landmarks(ball.vertices, ball.faces)


def test_no_face_on_the_source_is_the_assets_matter_not_the_machines(tmp_path):
    """detect_both's detection of a source with no face says why and that MediaPipe ran: a
    batch keeps such an item current (only a missing or unusable MediaPipe makes it redo)."""
    import trimesh

    from fmc_pipeline.landmarks.detect import Unmatched, detect_to_match

    path = tmp_path / "ball.obj"
    trimesh.creation.icosphere(subdivisions=3).export(path)
    found = detect_to_match(read_face(path), source=str(path))
    assert isinstance(found, Unmatched) and not found.detector_unavailable
    assert found.why.startswith("no face found in any of 120 views")


def _two_objects(tmp_path):
    """The MediaPipe face and a box beside it, as one OBJ with two objects."""
    lines = MP.read_text().splitlines()
    count = sum(line.startswith("v ") for line in lines)
    box = [f"v {x} {y} {z}" for x in (12, 16) for y in (-2, 2) for z in (-2, 2)]
    quads = [(1, 2, 4, 3), (5, 7, 8, 6), (1, 5, 6, 2), (3, 4, 8, 7), (1, 3, 7, 5), (2, 6, 8, 4)]
    path = tmp_path / "two.obj"
    path.write_text("\n".join(["o face", *lines, "o box", *box,
                               *(f"f {' '.join(str(count + i) for i in q)}" for q in quads)])
                    + "\n")
    return path


def test_detect_command_writes_a_file_that_passes_its_checks_and_a_preview(tmp_path, capsys):
    out, picture = tmp_path / "face.landmarks.json", tmp_path / "face.png"
    assert main(["landmarks", "detect", str(MP), "-o", str(out), "--preview", str(picture)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("detected 55 feature points on mediapipe_face (468 vertices)")
    document = json.loads(out.read_text())
    assert document["mesh"] == "mediapipe_face" and len(document["points"]) == 55
    assert document["detected_by"] == DETECTED_BY
    assert main(["landmarks", "check", str(MP), str(out)]) == 0
    assert picture.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_detect_on_a_multi_mesh_file(tmp_path):
    """Two objects, --mesh chooses the face: the indices are the chosen object's."""
    out = tmp_path / "two.landmarks.json"
    argv = ["landmarks", "detect", str(_two_objects(tmp_path)), "-o", str(out), "-q"]
    assert main(argv + ["--mesh", "face"]) == 0
    assert json.loads(out.read_text())["mesh"] == "face"
    assert json.loads(out.read_text())["comment"].endswith(  # the indices are the object's
        "; the vertex indices are of --mesh face only: use it with target.mesh (or "
        "source.mesh): [face]")
    points = json.loads(out.read_text())["points"]
    vertices = read_face(MP).mesh.points  # the face comes first in both vertex orders
    error = errors_in_eye_corner_distances(vertices, points)
    assert np.median([error[f] for f in REQUIRED_FDPS]) < 0.08


def test_detect_on_usd_and_gltf(tmp_path):
    """The USD copy of the face, and a glTF written from it: the same points come out."""
    usd_out, gltf_out = tmp_path / "usd.json", tmp_path / "gltf.json"
    assert main(["landmarks", "detect", str(SAMPLE / "mediapipe_face.usda"), "-o",
                 str(usd_out), "-q"]) == 0
    from fmc_pipeline.io import write_face

    glb = tmp_path / "face.glb"
    write_face(glb, read_face(MP))
    assert main(["landmarks", "detect", str(glb), "-o", str(gltf_out), "-q"]) == 0
    usd_points = json.loads(usd_out.read_text())["points"]
    gltf_points = json.loads(gltf_out.read_text())["points"]
    same = sum(usd_points[f] == gltf_points[f] for f in usd_points)
    assert same >= 0.9 * len(usd_points)


def test_detect_writes_json_only(tmp_path, capsys):
    assert main(["landmarks", "detect", str(MP), "-o", str(tmp_path / "face.obj")]) == 2
    assert capsys.readouterr().err == (f"error: {tmp_path / 'face.obj'}: --output: landmarks "
                                       f"are written as .json\n")


def _gltf_with_files(folder):
    """The face as a .gltf whose buffer is ``geom.json`` and which names an image ``tex.png``:
    files the face reads that a careless output could replace."""
    from fmc_pipeline.io import write_face

    write_face(folder / "face.gltf", read_face(MP))
    document = json.loads((folder / "face.gltf").read_text())
    (folder / "face.bin").rename(folder / "geom.json")
    document["buffers"][0]["uri"] = "geom.json"
    document["images"] = [{"uri": "tex.png"}]
    (folder / "face.gltf").write_text(json.dumps(document))
    (folder / "tex.png").write_bytes(b"\x89PNG\r\n\x1a\n the asset's own texture")
    return folder / "face.gltf"


@pytest.mark.parametrize("flag, name", [("--preview", "tex.png"), ("-o", "geom.json")])
def test_detect_never_writes_over_a_file_the_face_reads(tmp_path, capsys, flag, name):
    face = _gltf_with_files(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    argv = ["landmarks", "detect", str(face), "-o", str(tmp_path / "out.json"), flag,
            str(tmp_path / name)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and f"would overwrite the input {tmp_path / name}" in err
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_detect_refuses_an_unwritable_place_before_detecting_and_writes_nothing(tmp_path,
                                                                                capsys):
    (tmp_path / "blocker").write_text("a file, not a folder")
    out = tmp_path / "face.landmarks.json"
    argv = ["landmarks", "detect", str(MP), "-o", str(out), "--preview",
            str(tmp_path / "blocker" / "face.png")]
    assert main(argv) == 2
    assert capsys.readouterr().err == (f"error: {tmp_path / 'blocker' / 'face.png'}: "
                                       f"--preview: {tmp_path / 'blocker'} is not a folder\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker"]


def test_detect_writes_its_two_files_together_or_neither(tmp_path, capsys, monkeypatch):
    """The preview's staging folder cannot be made (the disk's doing, injected at the second
    mkdtemp, after the points are staged): nothing is written, the earlier detection stays,
    and a replaced file keeps its permissions; a read-only one is refused, even forced."""
    import tempfile

    from fmc_pipeline import outputs

    out, picture = tmp_path / "face.landmarks.json", tmp_path / "face.png"
    argv = ["landmarks", "detect", str(MP), "-o", str(out), "-q"]
    assert main(argv) == 0
    out.chmod(0o640)
    earlier = out.read_bytes()
    calls = []

    def second_fails(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise OSError(28, "No space left on device")
        return tempfile.mkdtemp(*args, **kwargs)

    monkeypatch.setattr(outputs.tempfile, "mkdtemp", second_fails)
    assert main(argv + ["--preview", str(picture)]) == 1
    assert "No space left on device" in capsys.readouterr().err
    assert out.read_bytes() == earlier and not picture.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.landmarks.json"]
    monkeypatch.undo()
    assert main(argv + ["--preview", str(picture)]) == 0
    assert out.stat().st_mode & 0o777 == 0o640 and picture.exists()
    out.chmod(0o444)
    assert main(argv + ["--force"]) == 1
    assert "exists and is read-only" in capsys.readouterr().err


def test_detect_replaces_a_detection_but_not_hand_placed_points_unless_forced(tmp_path,
                                                                              capsys):
    out = tmp_path / "face.landmarks.json"
    typed = (SAMPLE / "mediapipe_face.landmarks.json").read_bytes()  # no detected_by
    out.write_bytes(typed)
    argv = ["landmarks", "detect", str(MP), "-o", str(out), "-q"]
    assert main(argv) == 2
    assert capsys.readouterr().err.startswith(
        f"error: {out}: --output: holds 57 feature points not marked as detected (placed or "
        f"checked by hand); --force replaces it")
    assert out.read_bytes() == typed
    assert main(argv + ["--force"]) == 0
    assert json.loads(out.read_text())["detected_by"] == DETECTED_BY
    out.write_text(out.read_text().replace('"comment": "', '"comment": "run 1: '))
    assert main(argv) == 0  # an earlier detection is replaced as it is
    assert "run 1" not in out.read_text()
    corrected = json.loads(out.read_text())  # ... but not once a person moved a point
    out.write_text(json.dumps({**corrected, "edited": ["2.2"]}))
    assert main(argv) == 2
    assert capsys.readouterr().err.startswith(
        f"error: {out}: --output: holds a detection with 1 point(s) moved by hand (2.2); "
        f"--force replaces it")
    assert json.loads(out.read_text())["edited"] == ["2.2"]
    (tmp_path / "notes.json").write_text("{}")
    assert main(["landmarks", "detect", str(MP), "-o", str(tmp_path / "notes.json")]) == 2
    assert "exists and is not a landmarks file; --force replaces it" in capsys.readouterr().err
    assert (tmp_path / "notes.json").read_text() == "{}"


def test_detect_on_a_mesh_wound_inside_out_names_the_mesh_and_its_winding(tmp_path, capsys):
    """The detection sees through the winding; the checks then refuse the mesh (not the
    file, which is not written), and --no-landmark-checks writes the points anyway."""
    lines = [line if not line.startswith("f ") else " ".join(["f", *line.split()[:0:-1]])
             for line in MP.read_text().splitlines()]
    inward = tmp_path / "inward.obj"
    inward.write_text("\n".join(lines) + "\n")
    out = tmp_path / "inward.landmarks.json"
    assert main(["landmarks", "detect", str(inward), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {inward}: points: 1 implausible feature point placement(s) "
                          f"on the inward mesh: the mesh is inside out")
    assert "(hint: fix the mesh's winding, or turn the checks off" in err
    assert not out.exists()
    assert main(["landmarks", "detect", str(inward), "-o", str(out), "-q",
                 "--no-landmark-checks"]) == 0
    points = load_landmarks(out).points
    error = errors_in_eye_corner_distances(read_face(MP).mesh.points, points)
    assert np.median([error[f] for f in REQUIRED_FDPS]) < 0.08  # the right points, unmirrored


def test_landmarks_auto_detects_writes_beside_the_report_and_repeats(workspace, capsys):
    target = {"path": "in/mediapipe_face.obj", "landmarks": "auto"}
    config = workspace.small_config(target=target)
    assert main(["validate", "-q", config]) == 0
    assert not workspace.path("out").exists()  # validate detects, and writes nothing
    assert main(["run", config]) == 0
    detected = workspace.path("out/mediapipe_face.target.landmarks.json")
    assert f"wrote {detected}" in capsys.readouterr().out
    report = json.loads(workspace.path("out/face.report.json").read_text())
    assert report["landmarks_detected"] == {"target": str(detected)}
    points = load_landmarks(detected)
    assert points.mesh == "mediapipe_face" and set(REQUIRED_FDPS) <= set(points.points)
    assert points.detected_by == DETECTED_BY  # the file says its points were detected ...
    assert report["smoothing"] == {
        "value": 12.0, "setting": "detected_smoothing", "outlier_scale": 2.0,
        "why": "feature points detected on the target, and on the source to match them "
               "(cloning.detect_both)"}
    assert report["mouth_corners"]["from"] == "fit"  # the lip contours start where G says
    # ... so a run repeated with it fits them as detected points too: the same bytes
    again = workspace.small_config("again.yaml", target={
        "path": "in/mediapipe_face.obj", "landmarks": "out/mediapipe_face.target.landmarks.json"},
        outputs=[{"path": "again/face.glb"}])
    assert main(["validate", "-q", again]) == 0
    assert main(["run", "-q", again]) == 0
    first = workspace.path("out/face.glb").read_bytes()
    assert workspace.path("again/face.glb").read_bytes() == first
    # the same points without "detected_by" are fitted as typed ones (cloning.smoothing)
    typed = json.loads(detected.read_text())
    del typed["detected_by"]
    workspace.path("in/typed.landmarks.json").write_text(json.dumps(typed))
    by_hand = workspace.small_config("typed.yaml", target={
        "path": "in/mediapipe_face.obj", "landmarks": "in/typed.landmarks.json"},
        outputs=[{"path": "typed/face.glb"}])
    assert main(["run", "-q", by_hand]) == 0
    assert json.loads(workspace.path("typed/face.report.json").read_text())["smoothing"][
        "setting"] == "smoothing"
    assert workspace.path("typed/face.glb").read_bytes() != first
    # checked by hand where it lies (the key deleted): the auto run no longer replaces it
    detected.write_text(json.dumps(typed))
    kept = {p: p.read_bytes() for p in workspace.path("out").iterdir()}
    for command in ("validate", "run"):
        assert main([command, "-q", config]) == 2
        err = capsys.readouterr().err
        refusal = (f"the detected points would be written to {detected}, which holds 55 "
                   f"feature points not marked as detected")
        assert err.count("\n") == 1 and refusal in err
    assert {p: p.read_bytes() for p in workspace.path("out").iterdir()} == kept


def test_a_run_reports_its_detections_progress(workspace):
    """landmarks: auto on the target and detect_both's detection of the typed source show as
    stages of the run's progress (a terminal's status line), each view counted."""
    from fmc_pipeline.config import load_config
    from fmc_pipeline.pipeline import run

    config = load_config(workspace.small_config(target={"path": "in/mediapipe_face.obj",
                                                        "landmarks": "auto"}))
    calls: list[tuple[str, int, int]] = []
    run(config, progress=lambda stage, done, total: calls.append((stage, done, total)))
    seen = {stage: (done, total) for stage, done, total in calls}  # each stage's last
    for label in ("target", "source"):
        assert seen[f"{label} feature points, detect"] == (9, 9)  # the nine placement views
        assert seen[f"{label} feature points, find face"][0] >= 1
    assert all(1 <= done <= total for _, done, total in calls)
    assert "transfer" in seen  # the clone's own stages follow


def test_a_typed_source_is_detected_too_when_the_target_is(workspace, capsys):
    """cloning.detect_both: a typed source and a detected target clone as if both were
    detected (the same bytes), the source's own file is left alone and the points fitted are
    written beside the report; with detect_both off the typed points are fitted (other bytes)."""
    auto_target = {"path": "in/mediapipe_face.obj", "landmarks": "auto"}
    typed = workspace.small_config(target=auto_target)
    source_file = workspace.path("in/small.landmarks.json")
    before = source_file.read_bytes()
    assert main(["run", typed]) == 0
    out = capsys.readouterr().out
    matched = workspace.path("out/face.source.matched.landmarks.json")
    assert "the source's feature points were detected too" in out and f"wrote {matched}" in out
    report = json.loads(workspace.path("out/face.report.json").read_text())
    assert report["landmarks_matched"] == {"source": str(matched)}
    assert source_file.read_bytes() == before
    fitted = load_landmarks(matched)
    assert fitted.detected_by == DETECTED_BY and fitted.mesh == "small"
    assert report["feature_points_used"] == [f for f in report["feature_points_used"]
                                             if f in fitted.points]
    both = workspace.small_config(
        "both.yaml", source={**workspace.obj_source(), "landmarks": "auto"}, target=auto_target,
        outputs=[{"path": "both/face.glb"}])
    assert main(["run", "-q", both]) == 0
    both_report = json.loads(workspace.path("both/face.report.json").read_text())
    assert both_report["landmarks_matched"] == {}
    assert load_landmarks(workspace.path("both/small.source.landmarks.json")).points == \
        fitted.points
    first = workspace.path("out/face.glb").read_bytes()
    assert workspace.path("both/face.glb").read_bytes() == first
    off = workspace.small_config("off.yaml", target=auto_target, cloning={"detect_both": False},
                                 outputs=[{"path": "off/face.glb"}])
    assert main(["run", "-q", off]) == 0
    assert json.loads(workspace.path("off/face.report.json").read_text())[
        "landmarks_matched"] == {}
    assert not workspace.path("off/face.source.matched.landmarks.json").exists()
    assert workspace.path("off/face.glb").read_bytes() != first


def test_a_detected_source_onto_a_typed_target_keeps_the_targets_points(workspace):
    """The other way round the target's own points clone better (decision 017): nothing more
    is detected, and the typed target keeps its lip corners."""
    config = workspace.small_config(source={**workspace.obj_source(), "landmarks": "auto"})
    assert main(["run", "-q", config]) == 0
    report = json.loads(workspace.path("out/face.report.json").read_text())
    assert report["landmarks_matched"] == {}
    assert report["mouth_corners"] == {"from": "points", "moved": {}}
    assert report["smoothing"]["why"] == "feature points detected on the source"


def test_detected_points_never_write_over_the_report_or_an_input(workspace, capsys):
    """landmarks: auto's file named like the report, and detect_both's like an input: validate
    and run refuse each in one line naming the key, exit 2, and nothing is written."""
    auto_target = {"path": "in/mediapipe_face.obj", "landmarks": "auto"}
    over_report = workspace.small_config(target=auto_target,
                                         report="out/mediapipe_face.target.landmarks.json")
    workspace.path("rig").mkdir()
    (workspace.path("rig") / "face.source.matched.landmarks.json").write_bytes(
        workspace.path("in/mediapipe_face.landmarks.json").read_bytes())
    over_input = workspace.small_config(
        "input.yaml", target=auto_target, report="rig/face.report.json",
        source={**workspace.obj_source(), "landmarks": "rig/face.source.matched.landmarks.json"},
        outputs=[{"path": "rig/face.glb"}])
    before = workspace.files()
    for config, key, why in ((over_report, "target.landmarks", "is the report"),
                             (over_input, "cloning.detect_both", "which is the input")):
        for command in ("validate", "run"):
            assert main([command, "-q", config]) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and f": {key}: " in err and why in err, err
    assert workspace.files() == before


@pytest.mark.parametrize("mediapipe", [
    "None",  # not installed: the import fails
    "types.ModuleType('mediapipe')",  # another release, without mp.solutions
])
def test_without_a_usable_mediapipe_detect_both_fits_the_typed_source_and_says_so(workspace,
                                                                                 mediapipe):
    """An environment without a working [detect] extra (MediaPipe's import blocked, or a module
    without Face Mesh, in a child process) running a config whose target file says its points
    were detected: the run still works, on the typed source points, and its report says why."""
    import subprocess
    import sys

    detected = json.loads(workspace.path("in/mediapipe_face.landmarks.json").read_text())
    detected["detected_by"] = "another detector"
    workspace.path("in/detected.landmarks.json").write_text(json.dumps(detected))
    config = workspace.small_config(target={"path": "in/mediapipe_face.obj",
                                            "landmarks": "in/detected.landmarks.json"})
    code = (f"import sys, types; sys.modules['mediapipe'] = {mediapipe}\n"
            "from fmc_pipeline.cli import main\n"
            f"sys.exit(main(['run', '-q', {config!r}]))")
    validated = subprocess.run([sys.executable, "-c", code.replace("'run', '-q'", "'validate'")],
                               capture_output=True, text=True)
    assert validated.returncode == 0, validated.stderr
    assert "warning: cloning.detect_both: the source's typed points are fitted" in \
        validated.stdout  # seen before the run
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    report = json.loads(workspace.path("out/face.report.json").read_text())
    assert report["landmarks_matched"] == {}
    assert any(w.startswith("cloning.detect_both: the source's typed points are fitted")
               and "MediaPipe" in w for w in report["warnings"]), report["warnings"]
    assert "MediaPipe" in report["detector_unavailable"]  # the machine's: a batch redoes it


def test_a_failed_run_writes_no_detected_points(workspace, capsys):
    """landmarks: auto and detect_both's files are staged with the outputs: when an output
    cannot be written, neither landmarks file appears."""
    import os

    config = workspace.small_config(target={"path": "in/mediapipe_face.obj", "landmarks": "auto"})
    workspace.path("out").mkdir()
    locked = workspace.path("out/face.glb")
    locked.write_bytes(b"an older output")
    os.chmod(locked, 0o444)
    before = workspace.files()
    assert main(["run", "-q", config]) == 1
    assert "read-only" in capsys.readouterr().err
    assert workspace.files() == before and locked.read_bytes() == b"an older output"


def _face_behind_a_box():
    """The MediaPipe face and, first in the file, a box in front of it that hides it: a detector
    that saw both meshes would find no face, and indices counted over both would be off by 8."""
    import trimesh

    face = read_face(MP).mesh
    points, triangles = face.points, face.triangles()
    low, high = points.min(axis=0), points.max(axis=0)
    box = trimesh.creation.box(bounds=[[low[0] - 1, low[1] - 1, high[2] + 1],
                                       [high[0] + 1, high[1] + 1, high[2] + 3]])
    return (np.asarray(box.vertices), np.asarray(box.faces)), (points, triangles)


def test_detect_chooses_one_mesh_of_a_multi_mesh_gltf(tmp_path):
    import trimesh

    (box_v, box_f), (face_v, face_f) = _face_behind_a_box()
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.Trimesh(box_v, box_f, process=False), geom_name="box",
                       node_name="box")
    scene.add_geometry(trimesh.Trimesh(face_v, face_f, process=False), geom_name="face",
                       node_name="face")
    glb = tmp_path / "two.glb"
    glb.write_bytes(scene.export(file_type="glb"))
    out = tmp_path / "two.landmarks.json"
    assert main(["landmarks", "detect", str(glb), "--mesh", "face", "-o", str(out), "-q"]) == 0
    document = json.loads(out.read_text())
    assert document["mesh"] == "face"
    error = errors_in_eye_corner_distances(face_v, document["points"])
    assert np.median([error[f] for f in REQUIRED_FDPS]) < 0.08


def test_detect_chooses_one_mesh_of_a_multi_mesh_usd_stage(tmp_path, capsys):
    from pxr import Usd, UsdGeom

    (box_v, box_f), (face_v, face_f) = _face_behind_a_box()
    path = tmp_path / "two.usda"
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/Head").GetPrim())
    for name, (v, f) in (("Box", (box_v, box_f)), ("Face", (face_v, face_f))):
        mesh = UsdGeom.Mesh.Define(stage, f"/Head/{name}")
        mesh.CreatePointsAttr([tuple(map(float, p)) for p in v])
        mesh.CreateFaceVertexCountsAttr([3] * len(f))
        mesh.CreateFaceVertexIndicesAttr([int(i) for i in np.asarray(f).ravel()])
    stage.Save()
    out = tmp_path / "two.landmarks.json"
    # two meshes and no --mesh: the stage is read whole (issue 9), box and face, as a glTF is
    from fmc_pipeline.io import read_face

    assert read_face(path).mesh.vertex_count == len(box_v) + len(face_v)
    assert main(["landmarks", "detect", str(path), "--mesh", "/Head/Face", "-o", str(out),
                 "-q"]) == 0
    document = json.loads(out.read_text())
    error = errors_in_eye_corner_distances(face_v, document["points"])
    assert np.median([error[f] for f in REQUIRED_FDPS]) < 0.08
    assert main(["landmarks", "check", str(path), str(out), "--mesh", "/Head/Face"]) == 0


def test_a_prepared_source_is_detected_once_for_every_detected_target(workspace, monkeypatch):
    """A batch worker keeps one PreparedSource per source: detect_both detects the source for
    the first detected target only (the real detector, counted)."""
    from fmc_pipeline.config import load_config
    from fmc_pipeline.landmarks import detect
    from fmc_pipeline.pipeline import prepare, prepare_source

    calls = []
    real = detect.detect_face_landmarks

    def counted(asset, **kwargs):
        calls.append(kwargs.get("what"))
        return real(asset, **kwargs)

    monkeypatch.setattr(detect, "detect_face_landmarks", counted)
    config = load_config(workspace.small_config(
        target={"path": "in/mediapipe_face.obj", "landmarks": "auto"}))
    prepared = prepare_source(config)
    jobs = [prepare(config, prepared) for _ in range(2)]
    assert calls.count("detection") == 1  # the source, once; the target each time
    assert calls.count(None) == 2  # landmarks: auto, its default wording
    assert jobs[0].source.matched.points == jobs[1].source.matched.points


def test_a_production_heads_eye_rules_see_past_its_lashes_and_occlusion_meshes(shared_data):
    """ICT's full head (../shared/data/ict-facekit: lashes, eye occlusion and tear-line shells
    over the lids, teeth, a mouth socket): the outer eye corners are found at the ends of the
    openings and the lids' mid-points on their margins, as on the bare face, and all six land
    within 2.5 % of the eye-corner distance of the head's known points (measured 0.0-1.9 %;
    before the eye rules looked past the open shells, the corners stayed 3.3 and 5.2 % off)."""
    from conftest import TESTS

    asset = read_face(shared_data / "ict-facekit" / "generic_neutral_mesh.obj")
    known = load_landmarks(TESTS / "data" / "ict_full.landmarks.json").points
    vertices = asset.mesh.points
    found = detect_landmarks(vertices, asset.mesh.triangles())
    scale = np.linalg.norm(vertices[known["3.7"]] - vertices[known["3.12"]])
    for fdp, how in (("3.7", "eye end"), ("3.12", "eye end"), ("3.1", "lid edge"),
                     ("3.2", "lid edge"), ("3.3", "lid edge"), ("3.4", "lid edge")):
        assert found.diagnostics[fdp].snapped == how, (fdp, found.diagnostics[fdp])
        error = np.linalg.norm(vertices[found.points[fdp]] - vertices[known[fdp]]) / scale
        assert error < 0.025, (fdp, error)
