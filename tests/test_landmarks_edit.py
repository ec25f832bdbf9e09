"""The landmark editor without a browser: picking, placing, undo, mirror, contours, saving, and
opening OBJ, glTF and USD heads (single and multi-mesh). The page itself is tested in a real
browser in test_landmarks_edit_browser.py."""

import json
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import trimesh

from fmc_pipeline.cloning.contours import MeshGraph, find_opening
from fmc_pipeline.errors import ConfigError, LandmarkError
from fmc_pipeline.io import read_face
from fmc_pipeline.landmarks import load_landmarks
from fmc_pipeline.landmarks.edit import default_output, open_session, views
from fmc_pipeline.landmarks.edit.session import MIRROR_PAIRS, EditSession
from fmc_pipeline.mpeg4 import FDP_IDS, FMC_CANDIDATES
from fmc_pipeline.mpeg4.fdps import FDPS

SAMPLE = Path(__file__).resolve().parents[1] / "configs" / "sample"
OBJ = SAMPLE / "mediapipe_face.obj"
USDA = SAMPLE / "mediapipe_face.usda"
GLB = SAMPLE / "ict_face.glb"
MP_LANDMARKS = SAMPLE / "mediapipe_face.landmarks.json"


@pytest.fixture
def session(tmp_path):
    return open_session(OBJ, landmarks=MP_LANDMARKS, output=tmp_path / "out.json")


def test_mirror_pairs_are_left_right_counterparts():
    for a, b in MIRROR_PAIRS.items():
        assert MIRROR_PAIRS[b] == a
        assert {FDPS[a].side, FDPS[b].side} == {"L", "R"}
        assert FDPS[a].group == FDPS[b].group
    # outer eye corners pair with each other, not with the inner corner next in the numbering
    assert MIRROR_PAIRS["3.7"] == "3.12" and MIRROR_PAIRS["3.11"] == "3.8"
    assert MIRROR_PAIRS["2.6"] == "2.7" and MIRROR_PAIRS["8.9"] == "8.10"
    assert all(FDPS[f].side in "LR" for f in MIRROR_PAIRS)
    assert not [f for f in FMC_CANDIDATES if FDPS[f].side in "LR" and f not in MIRROR_PAIRS]


def test_pick_lands_on_the_vertex_the_ray_passes_through(session):
    points = session.points
    for vertex in (13, 152, 4, 336):  # 2.2, 2.1, 9.3 and 4.1 of the sample, seen from the front
        target = points[vertex]
        origin = target + np.array([0.0, 0.0, 50.0])
        assert session.pick(origin, target - origin) == vertex
    # slightly off the vertex: still the nearest corner of the triangle hit
    origin = points[13] + np.array([1e-3, 1e-3, 50.0])
    assert session.pick(origin, [0, 0, -1]) == 13
    assert session.pick([1000.0, 0.0, 50.0], [0, 0, -1]) is None  # beside the head


def test_pick_takes_the_first_surface_along_the_ray(tmp_path):
    """Two copies of the face, one 10 units behind the other: a click from the front lands on
    the front copy, from behind on the back copy's vertex."""
    face = read_face(OBJ).mesh
    n = face.vertex_count
    points = np.concatenate([face.points, face.points - [0.0, 0.0, 10.0]])
    triangles = np.concatenate([face.triangles(), face.triangles() + n])
    session = EditSession(points, triangles, {}, output=tmp_path / "o.json", protected=[])
    target = points[4]
    assert session.pick(target + [0.0, 0.0, 50.0], [0.0, 0.0, -1.0]) == 4
    assert session.pick(target - [0.0, 0.0, 50.0], [0.0, 0.0, 1.0]) == 4 + n


def test_place_undo_and_dirty(session):
    first = dict(session.landmarks)
    assert not session.dirty
    session.place("2.2", 100)
    session.place("3.5", 101)
    assert session.landmarks["2.2"] == 100 and session.dirty
    assert list(session.landmarks) == [f for f in FDP_IDS if f in session.landmarks]
    assert session.undo() and "3.5" not in session.landmarks
    assert session.undo() and session.landmarks == first
    assert not session.undo()
    with pytest.raises(LandmarkError, match="outside the mesh's 468 vertices"):
        session.place("2.2", 468)
    with pytest.raises(LandmarkError, match="unknown FDP"):
        session.place("2.99", 1)


def test_findings_name_the_points_and_state_follows(session):
    assert session.findings() == []
    session.remove("2.2")
    findings = session.findings()
    assert [f.severity for f in findings] == ["error"]
    assert "2.2" in findings[0].fdps and "required" in findings[0].message
    assert session.state("2.2", findings) == "failing"
    assert session.state("2.6", findings) == "placed"
    session.place("2.6", session.landmarks["2.7"])  # two FDPs on one vertex
    findings = session.findings()
    assert set(findings[0].fdps) >= {"2.6", "2.7"}
    assert "share a vertex" in findings[0].message


def test_mirror_on_a_symmetric_mesh_finds_the_other_side(session):
    """The MediaPipe face is symmetric: mirroring the left eye corner lands on the vertex the
    sample file has for the right one (and back)."""
    known = dict(session.landmarks)
    for fdp in ("3.7", "3.11", "2.4", "4.5", "8.3"):
        session.remove(MIRROR_PAIRS[fdp])
        other, vertex = session.mirror(fdp)
        assert other == MIRROR_PAIRS[fdp] and vertex == known[other]
    with pytest.raises(LandmarkError, match="no other side"):
        session.mirror("9.3")


def test_mirror_refuses_where_the_mesh_is_not_symmetric(tmp_path):
    face = read_face(OBJ).mesh
    marks = dict(load_landmarks(MP_LANDMARKS).points)
    points = face.points.copy()
    corner = points[marks["3.12"]].copy()  # swell the right eye's outer corner forward
    near = np.linalg.norm(points - corner, axis=1) < 2.0
    points[near, 2] += 8.0
    del marks["3.12"]
    session = EditSession(points, face.triangles(), marks, output=tmp_path / "o.json",
                          protected=[])
    with pytest.raises(LandmarkError, match=r"not symmetric at 3\.7.*edge lengths away"):
        session.mirror("3.7")
    assert session.landmarks == marks  # nothing placed


def test_contours_follow_the_cloning_walk(session):
    paths, notes = session.contours()
    assert set(paths) == {f"{o}.{s}" for o in ("mouth", "eye_left", "eye_right")
                          for s in ("upper", "lower")}
    points, marks = session.points, session.landmarks
    walked = find_opening(MeshGraph(points, read_face(OBJ).mesh.triangles()), "mouth", marks)
    upper = paths["mouth.upper"]
    assert np.array_equal(upper, session.lifted(walked.upper))  # the cloning stage's own walk
    lift = 0.5 * session.edge_length * 1.0001
    assert np.linalg.norm(upper[0] - points[marks["2.5"]]) <= lift
    assert np.linalg.norm(upper[-1] - points[marks["2.4"]]) <= lift
    assert min(np.linalg.norm(upper - points[marks["2.2"]], axis=1)) <= lift
    session.remove("3.1")
    paths, notes = session.contours()
    assert "eye_left.upper" not in paths and any("place 3.1" in n for n in notes)


def test_save_is_a_file_load_landmarks_reads(session):
    session.place("2.2", 77)
    path = session.save()
    assert not session.dirty
    saved = load_landmarks(path)
    assert saved.points["2.2"] == 77 and len(saved.points) == 57
    assert json.loads(path.read_text())["mesh"] == "mediapipe_face"  # kept from the input file


def test_save_keeps_the_files_detected_by(tmp_path):
    """Points a detector placed stay marked as detected when corrected in the editor (they are
    fitted as such until the user removes the key); a hand-placed file stays unmarked."""
    detected = tmp_path / "detected.json"
    document = json.loads(MP_LANDMARKS.read_text())
    detected.write_text(json.dumps({**document, "detected_by": "a detector"}))
    session = open_session(OBJ, landmarks=detected, output=tmp_path / "out.json")
    session.place("2.2", 77)
    assert load_landmarks(session.save()).detected_by == "a detector"
    plain = open_session(OBJ, landmarks=MP_LANDMARKS, output=tmp_path / "plain.json")
    assert load_landmarks(plain.save()).detected_by is None
    # a detector's proposal marks the file; undoing it unmarks it again
    plain.replace_all({"2.1": 5, "2.2": 6}, "a detector")
    assert load_landmarks(plain.save()).detected_by == "a detector"
    assert plain.undo() and load_landmarks(plain.save()).detected_by is None
    assert load_landmarks(plain.save()).points == load_landmarks(MP_LANDMARKS).points


def test_hand_edits_of_a_detection_are_marked_and_undone_with_it(tmp_path):
    """Moving or removing a detected point marks it as hand work ("edited"), which a later
    detection will not replace unasked (landmarks/io.py hand_work); the marks survive a
    reopen, undo takes them back, and a new detection clears them."""
    from fmc_pipeline.landmarks.io import hand_work

    detected = tmp_path / "detected.json"
    document = json.loads(MP_LANDMARKS.read_text())
    detected.write_text(json.dumps({**document, "detected_by": "a detector"}))
    assert hand_work(detected) is None  # a detection as it came
    session = open_session(OBJ, landmarks=detected)
    session.place("2.2", 77)
    session.remove("9.3")
    session.place("3.7", document["points"]["3.7"])  # no move, no mark
    saved = load_landmarks(session.save())
    assert saved.edited == ("2.2", "9.3") and saved.detected_by == "a detector"
    assert hand_work(detected) == "holds a detection with 2 point(s) moved by hand (2.2, 9.3)"
    again = open_session(OBJ, landmarks=detected)
    assert again.undo() is False and again.edited == {"2.2", "9.3"}
    again.place("2.3", 78)
    assert again.undo() and again.edited == {"2.2", "9.3"}
    again.replace_all({**document["points"]}, "a detector")
    assert load_landmarks(again.save()).edited == ()
    plain = open_session(OBJ, landmarks=MP_LANDMARKS, output=tmp_path / "plain.json")
    plain.place("2.2", 77)  # hand-placed points are hand work already: no marks
    assert load_landmarks(plain.save()).edited == ()
    assert hand_work(tmp_path / "plain.json").startswith("holds 57 feature points not marked")


def test_refuses_to_save_over_the_mesh(tmp_path):
    face = tmp_path / "head.obj"
    shutil.copy(OBJ, face)
    before = face.read_bytes()
    with pytest.raises(ConfigError, match="would overwrite the mesh file"):
        open_session(face, output=face)
    with pytest.raises(ConfigError, match="saved as .json"):
        open_session(face, output=tmp_path / "head.txt")
    session = open_session(face, output=tmp_path / "x.json")
    session.output = face
    with pytest.raises(ConfigError, match="would overwrite the mesh file"):
        session.save()
    assert face.read_bytes() == before
    assert default_output(face) == tmp_path / "head.landmarks.json"


def test_refuses_a_file_made_for_another_mesh(tmp_path):
    with pytest.raises(LandmarkError, match="outside the mesh's 468 vertices.*another mesh"):
        open_session(OBJ, landmarks=SAMPLE / "ict_face.landmarks.json")


def _multi_mesh_obj(tmp_path) -> Path:
    """The sample head and a box in one OBJ, the box first so the head's indices shift."""
    box = trimesh.creation.box()
    lines = ["o box"] + [f"v {x} {y} {z}" for x, y, z in box.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in box.faces]
    head = [line for line in OBJ.read_text().splitlines() if line.startswith(("v ", "f "))]
    offset = len(box.vertices)
    lines.append("o head")
    for line in head:
        if line.startswith("f "):
            corners = [str(int(c.split("/")[0]) + offset) for c in line.split()[1:]]
            line = "f " + " ".join(corners)
        lines.append(line)
    path = tmp_path / "multi.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def _multi_mesh_usd(tmp_path) -> Path:
    from pxr import Usd, UsdGeom

    head = read_face(USDA).mesh
    stage = Usd.Stage.CreateNew(str(tmp_path / "multi.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    for name, points, counts, indices in (
            ("box", trimesh.creation.box().vertices, [3] * 12, trimesh.creation.box().faces),
            ("head", head.points, head.face_vertex_counts, head.face_vertex_indices)):
        mesh = UsdGeom.Mesh.Define(stage, f"/Root/{name}")
        mesh.CreatePointsAttr([tuple(map(float, p)) for p in points])
        mesh.CreateFaceVertexCountsAttr([int(c) for c in np.ravel(counts)])
        mesh.CreateFaceVertexIndicesAttr([int(i) for i in np.ravel(indices)])
    stage.GetRootLayer().Save()
    return tmp_path / "multi.usda"


def _multi_mesh_glb(tmp_path) -> Path:
    mesh = trimesh.load(OBJ, force="mesh", process=False)
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(), geom_name="box", node_name="box")
    scene.add_geometry(mesh, geom_name="head", node_name="head")
    path = tmp_path / "multi.glb"
    path.write_bytes(scene.export(file_type="glb"))
    return path


@pytest.mark.parametrize("make, selector, whole", [
    (_multi_mesh_obj, "head", 476), (_multi_mesh_usd, "/Root/head", 476),
    (_multi_mesh_glb, "head", 476)])
def test_opens_multi_mesh_files_by_mesh_name(tmp_path, make, selector, whole):
    """--mesh picks one mesh of a file as a config's target.mesh does; the sample's points fit
    it. Without --mesh, every format gives the whole file (head and box)."""
    path = make(tmp_path)
    session = open_session(path, mesh=selector, landmarks=MP_LANDMARKS,
                           output=tmp_path / "o.json")
    assert len(session.points) == 468
    # the sample file names its own mesh: the checks say so, and Save records the mesh in hand
    assert [(f.severity, f.message) for f in session.findings()] == [
        ("warning", f"the file was made for mesh 'mediapipe_face', it is used on '{selector}'")]
    session.save()
    assert json.loads((tmp_path / "o.json").read_text())["mesh"] == selector
    again = open_session(path, mesh=selector, landmarks=tmp_path / "o.json")
    assert again.findings() == [] and again.landmarks == session.landmarks
    assert open_session(path, output=tmp_path / "o.json").points.shape == (whole, 3)


@pytest.mark.parametrize("face, landmarks", [(OBJ, MP_LANDMARKS), (USDA, MP_LANDMARKS),
                                             (GLB, SAMPLE / "ict_face.landmarks.json")])
def test_opens_single_mesh_heads(tmp_path, face, landmarks):
    session = open_session(face, landmarks=landmarks, output=tmp_path / "o.json")
    assert session.findings() == []
    assert len(session.contours()[0]) == 6


def test_views_frame_the_face(session):
    points = session.points
    for view in (views.front(points), views.side(points), views.eyes(points, session.landmarks),
                 views.mouth(points, session.landmarks)):
        position, target = np.array(view.position), np.array(view.look_at)
        forward = (target - position) / np.linalg.norm(target - position)
        # every vertex the view is about lies inside the frustum
        assert np.linalg.norm(position - points.mean(axis=0)) > np.ptp(points, axis=0).max() / 2
        assert abs(forward @ np.array(view.up)) < 1e-9
    eyes = views.eyes(points, session.landmarks)
    assert np.ptp(points, axis=0).max() > 2 * abs(eyes.position[2] - eyes.look_at[2]) * np.tan(
        views.FOV / 2) * 0.5
    assert views.side(points).position[0] > points[:, 0].max()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _listening_addresses(port: int) -> list[str]:
    """IPv4 addresses listening on ``port``, from the kernel's socket table (/proc/net/tcp)."""
    found = []
    for line in Path("/proc/net/tcp").read_text().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if int(hex_port, 16) == port and state == "0A":  # 0A = LISTEN
            found.append(socket.inet_ntoa(bytes.fromhex(address)[::-1]))
    return found


def test_command_serves_on_loopback_and_refuses_bad_output(tmp_path):
    face = tmp_path / "head.obj"
    shutil.copy(OBJ, face)
    refused = subprocess.run([sys.executable, "-m", "fmc_pipeline.cli", "landmarks", "edit",
                              str(face), "-o", str(face)], capture_output=True, text=True)
    assert refused.returncode == 2
    assert refused.stderr.startswith(f"error: {face}: -o: would overwrite the mesh file")
    assert len(refused.stderr.splitlines()) == 1
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-m", "fmc_pipeline.cli", "landmarks", "edit",
                               str(face), "--port", str(port)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    try:
        line = server.stdout.readline()
        url = f"http://127.0.0.1:{port}/"
        assert url in line and str(tmp_path / "head.landmarks.json") in line
        deadline = time.monotonic() + 30
        while True:
            try:
                page = urllib.request.urlopen(url, timeout=5).read().decode()
                break
            except OSError:
                assert time.monotonic() < deadline
                time.sleep(0.2)
        assert "<html" in page.lower()
        assert _listening_addresses(port) == ["127.0.0.1"]  # loopback only
    finally:
        server.terminate()
        server.wait(timeout=10)
    assert not (tmp_path / "head.landmarks.json").exists()  # nothing saved unless asked
