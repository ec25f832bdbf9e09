"""FAP stream -> Animation -> animated glTF, checked against hand-computed values and by evaluating
the written file three ways: our own accessor reading and interpolation, the Khronos validator,
and three.js's GLTFLoader + AnimationMixer (tests/node/load_three_animation.mjs)."""

from __future__ import annotations

import json
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
from gltf_validator import NODE_DIR, _node_script, assert_valid
from scipy.spatial.transform import Rotation, Slerp

from fmc_pipeline.animate import (
    EYE_LEFT,
    EYE_RIGHT,
    HEAD,
    Animation,
    build_animation,
    eye_side,
    frame_deltas,
    joint_bake,
    sphere_centre,
)
from fmc_pipeline.errors import AssetError, OutputError
from fmc_pipeline.io import ReadOptions, read_face, write_face
from fmc_pipeline.io.gltf_animation import write_animated_gltf
from fmc_pipeline.model import BlendShape, FaceAsset, Mesh
from fmc_pipeline.mpeg4 import ExpressionFap, FapFrame, FapStream, VisemeFap, read_fap

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "configs" / "sample"
AU = 1e-5
EYE_CENTRES = {EYE_LEFT: np.array([3.15, 2.6, 2.4]), EYE_RIGHT: np.array([-3.15, 2.6, 2.4])}


# ------------------------------------------------------------------------------ the test face


def uv_sphere(centre, radius: float, rings: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A closed, outward-wound UV sphere: (V, 3) points and (T, 3) triangles."""
    segments = 2 * rings
    theta = np.linspace(0, np.pi, rings + 1)[1:-1]
    phi = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.outer(np.sin(theta), np.cos(phi)), np.outer(np.sin(theta), np.sin(phi)),
                     np.repeat(np.cos(theta)[:, None], segments, axis=1)], axis=-1).reshape(-1, 3)
    points = np.vstack([[0, 0, 1], ring, [0, 0, -1]]) * radius + centre
    tris = [[0, 1 + j, 1 + (j + 1) % segments] for j in range(segments)]
    for i in range(rings - 2):
        for j in range(segments):
            a, b = 1 + i * segments + j, 1 + i * segments + (j + 1) % segments
            tris += [[a, a + segments, b], [b, a + segments, b + segments]]
    last, base = len(points) - 1, 1 + (rings - 2) * segments
    tris += [[last, base + (j + 1) % segments, base + j] for j in range(segments)]
    return points, np.array(tris)


def landmarks() -> dict[str, int]:
    marks = json.loads((SAMPLE / "mediapipe_face.landmarks.json").read_text())["points"]
    return {**marks, "7.1": marks["2.1"]}  # the mask has no neck: turn the head about its chin


@pytest.fixture(scope="module")
def face() -> FaceAsset:
    """The MediaPipe face + two eyeball spheres (groups eye_left / eye_right, last), and three
    shapes standing for FAP 3 (amplitude 1024), viseme 1 and expression 1."""
    mask = read_face(SAMPLE / "mediapipe_face.obj").mesh
    skin, skin_tris = mask.points, mask.triangles()
    left, left_tris = uv_sphere(EYE_CENTRES[EYE_LEFT], 1.1)
    right, right_tris = uv_sphere(EYE_CENTRES[EYE_RIGHT], 1.1)
    n0, n1 = len(skin), len(skin) + len(left)
    points = np.vstack([skin, left, right])
    tris = np.vstack([skin_tris, left_tris + n0, right_tris + n1])
    groups = {"skin": np.arange(n0), "eye_left": np.arange(n0, n1),
              "eye_right": np.arange(n1, len(points))}
    mesh = Mesh(points, np.full(len(tris), 3), tris.reshape(-1), name="face", groups=groups)
    rng = np.random.default_rng(7)
    jaw, viseme, joy = (np.zeros_like(points) for _ in range(3))
    jaw[:n0][skin[:, 1] < -3, 1] = -1.5
    viseme[:n0][np.abs(skin[:, 0]) < 2.5, 2] = 0.4
    joy[:n0] = rng.normal(scale=0.2, size=(n0, 3))
    shapes = (BlendShape("jaw", jaw, {"fap": 3, "amplitude": 1024}),
              BlendShape("pp", viseme, {"viseme": 1}),
              BlendShape("joy", joy, {"expression": 1}))
    return FaceAsset(mesh, shapes, path="face.obj", format="obj")


# Frame 3 is skipped (filled from frame 2); frames 2-4 send no high-level FAP (held).
ANGLES = {1: {48: 10000, 49: -20000, 50: 5000, 23: 30000, 25: -10000, 24: 25000, 26: 15000},
          4: {49: 50000}}
STREAM = FapStream("2.1", "hand made", 10, (
    FapFrame(0, {3: 0}, VisemeFap(0, 0, 0), ExpressionFap(1, 0, 0, 0)),
    FapFrame(1, {3: 512, **ANGLES[1]}, VisemeFap(1, 0, 63), ExpressionFap(1, 63, 0, 0)),
    FapFrame(2, {3: 1024}, VisemeFap(1, 0, 21), ExpressionFap(1, 21, 1, 21)),
    FapFrame(4, {3: 2048, **ANGLES[4]}),
))
# Rows = frames 0..4 after filling; columns = jaw (v / 1024), viseme 1, expression 1.
EXPECTED_WEIGHTS = np.array([[0, 0, 0], [0.5, 1, 1], [1, 1 / 3, 2 / 3], [1, 1 / 3, 2 / 3],
                             [2, 1 / 3, 2 / 3]])


def expected_angles() -> dict[int, np.ndarray]:
    """FAP -> (5,) radians per filled frame, the hold rule by hand."""
    out = {}
    for fap in (23, 24, 25, 26, 48, 49, 50):
        first = ANGLES[1].get(fap, 0) * AU
        last = ANGLES[4].get(fap, ANGLES[1].get(fap, 0)) * AU
        out[fap] = np.array([0, first, first, first, last])
    return out


def expected_rotations() -> dict[str, np.ndarray]:
    """Independently of animate.py: yaw about +Y applied last, then pitch (+X), then roll (+Z)."""
    a = expected_angles()
    head = Rotation.from_euler("YXZ", np.stack([a[49], a[48], a[50]], axis=1)).as_matrix()
    left = Rotation.from_euler("YX", np.stack([a[23], a[25]], axis=1)).as_matrix()
    right = Rotation.from_euler("YX", np.stack([a[24], a[26]], axis=1)).as_matrix()
    return {HEAD: head, EYE_LEFT: left, EYE_RIGHT: right}


def expected_pose(face: FaceAsset, row: int, weights: np.ndarray | None = None,
                  rotations: dict[str, np.ndarray] | None = None) -> np.ndarray:
    """The face at a row of the hand-made stream (or with the weights / rotations given)."""
    weights = EXPECTED_WEIGHTS[row] if weights is None else weights
    if rotations is None:
        rotations = {part: m[row] for part, m in expected_rotations().items()}
    points = face.mesh.points + sum(w * s.deltas for w, s in zip(weights, face.blendshapes))
    head_pivot = face.mesh.points[landmarks()["7.1"]]
    for part, centre in EYE_CENTRES.items():
        idx = face.mesh.groups[part]
        points[idx] = (points[idx] - centre) @ rotations[part].T + centre
    return (points - head_pivot) @ rotations[HEAD].T + head_pivot


# ----------------------------------------------------------------- reading a glTF back, by hand


def load_glb(path: Path) -> tuple[dict, bytes]:
    raw = path.read_bytes()
    magic, _, _ = struct.unpack_from("<4sII", raw)
    assert magic == b"glTF"
    json_length = struct.unpack_from("<I", raw, 12)[0]
    document = json.loads(raw[20:20 + json_length])
    rest = 20 + json_length
    blob_length = struct.unpack_from("<I", raw, rest)[0]
    return document, raw[rest + 8:rest + 8 + blob_length]


def accessor(document: dict, blob: bytes, index: int) -> np.ndarray:
    """(count, width) float64 of a tightly packed float32/uint accessor, dense or sparse."""
    acc = document["accessors"][index]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4}[acc["type"]]
    types = {5126: np.float32, 5123: np.uint16, 5125: np.uint32, 5121: np.uint8}

    def view(number, dtype, count, w, offset=0):
        bv = document["bufferViews"][number]
        assert "byteStride" not in bv
        start = bv.get("byteOffset", 0) + offset
        return np.frombuffer(blob, dtype, count * w, start).reshape(count, w).astype(np.float64)

    dtype = types[acc["componentType"]]
    values = (view(acc["bufferView"], dtype, acc["count"], width, acc.get("byteOffset", 0))
              if "bufferView" in acc else np.zeros((acc["count"], width)))
    if "sparse" in acc:
        sparse = acc["sparse"]
        rows = view(sparse["indices"]["bufferView"], types[sparse["indices"]["componentType"]],
                    sparse["count"], 1)[:, 0].astype(int)
        values[rows] = view(sparse["values"]["bufferView"], dtype, sparse["count"], width)
    return values


def sample_channel(document, blob, sampler: dict, time: float, path: str) -> np.ndarray:
    """A LINEAR sampler at ``time``: lerp (weights, translation) or slerp (rotation)."""
    assert sampler["interpolation"] == "LINEAR"
    times = accessor(document, blob, sampler["input"])[:, 0]
    values = accessor(document, blob, sampler["output"])
    values = values.reshape(len(times), -1)
    k = int(np.clip(np.searchsorted(times, time, side="right") - 1, 0, len(times) - 1))
    if k == len(times) - 1 or time <= times[0]:
        return values[k if time > times[0] else 0]
    u = (time - times[k]) / (times[k + 1] - times[k])
    if path == "rotation":
        return Slerp([0, 1], Rotation.from_quat(values[k:k + 2]))([u]).as_quat()[0]
    return (1 - u) * values[k] + u * values[k + 1]


def evaluate_gltf(path: Path, time: float, animation: int = 0) -> np.ndarray:
    """Every mesh vertex in world space at ``time`` of one animation, in depth-first node order
    (the glTF reader's vertex order): morph targets weighted, then node transforms."""
    document, blob = load_glb(path)
    nodes = document["nodes"]
    overrides: dict[tuple[int, str], np.ndarray] = {}
    clip = document["animations"][animation]
    for channel in clip["channels"]:
        target = channel["target"]
        overrides[target["node"], target["path"]] = sample_channel(
            document, blob, clip["samplers"][channel["sampler"]], time, target["path"])

    def local(i: int) -> np.ndarray:
        node = nodes[i]
        if "matrix" in node:
            return np.array(node["matrix"]).reshape(4, 4).T
        q = overrides.get((i, "rotation"), node.get("rotation", [0, 0, 0, 1]))
        t = overrides.get((i, "translation"), node.get("translation", [0, 0, 0]))
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(q).as_matrix() * node.get("scale", [1, 1, 1])
        m[:3, 3] = t
        return m

    out = []

    def visit(i: int, parent: np.ndarray) -> None:
        world = parent @ local(i)
        node = nodes[i]
        if "mesh" in node:
            mesh = document["meshes"][node["mesh"]]
            weights = overrides.get((i, "weights"), node.get("weights", mesh.get("weights")))
            for prim in mesh["primitives"]:
                points = accessor(document, blob, prim["attributes"]["POSITION"])
                for w, target in zip(weights if weights is not None else [],
                                     prim.get("targets", [])):
                    points = points + w * accessor(document, blob, target["POSITION"])
                out.append(points @ world[:3, :3].T + world[:3, 3])
        for child in node.get("children", []):
            visit(child, world)

    for root in document["scenes"][document.get("scene", 0)]["nodes"]:
        visit(root, np.eye(4))
    return np.concatenate(out)


def three_animation(path: Path, times: list[float] | None = None) -> dict:
    args = [str(path)] + (["--at", ",".join(f"{t!r}" for t in times)] if times else [])
    return _node_script("load_three_animation.mjs", *args)


# ------------------------------------------------------------------------------------- tests


def test_weights_rotations_and_pivots_from_a_hand_made_stream(face):
    animation, warnings = build_animation(face, STREAM, landmarks=landmarks())
    assert animation.fps == 10
    np.testing.assert_allclose(animation.times, [0, 0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(animation.frames, [0, 1, 2, 3, 4])
    assert animation.shape_names == ("jaw", "pp", "joy")
    np.testing.assert_allclose(animation.weights, EXPECTED_WEIGHTS, atol=1e-12)
    for part, matrices in expected_rotations().items():
        np.testing.assert_allclose(animation.rotations[part], matrices, atol=1e-12)
    np.testing.assert_allclose(animation.pivots[HEAD], face.mesh.points[landmarks()["7.1"]])
    for part, centre in EYE_CENTRES.items():
        np.testing.assert_allclose(animation.pivots[part], centre, atol=1e-9)
        np.testing.assert_array_equal(animation.parts[part], face.mesh.groups[part])
    assert animation.parts[HEAD].size == face.mesh.vertex_count
    # The jaw weight 2 is kept and reported, not clamped; the rotations are not "unplayed".
    assert any("weight outside [0, 1]" in w and "kept unclamped" in w for w in warnings)
    assert not any("rotation" in w for w in warnings), warnings
    for row in range(animation.n_frames):
        np.testing.assert_allclose(animation.pose_asset(row, face), expected_pose(face, row),
                                   atol=1e-9)


def test_baked_glb_evaluates_to_the_weighted_shapes_at_every_frame(face, tmp_path):
    animation, _ = build_animation(face, STREAM, landmarks=landmarks())
    paths, warnings = write_animated_gltf(tmp_path / "face.glb", face, animation)
    assert paths == [tmp_path / "face.glb"] and warnings == []
    assert_valid(paths[0])
    document, blob = load_glb(paths[0])
    [clip] = document["animations"]
    assert clip["name"] == "hand made"
    weights_channels = [c for c in clip["channels"] if c["target"]["path"] == "weights"]
    [weights_channel] = weights_channels  # the eye meshes have no targets: no shape moves them
    sampler = clip["samplers"][weights_channel["sampler"]]
    np.testing.assert_allclose(accessor(document, blob, sampler["input"])[:, 0],
                               animation.times, rtol=1e-7)
    table = accessor(document, blob, sampler["output"]).reshape(5, 3)
    np.testing.assert_allclose(table, EXPECTED_WEIGHTS, rtol=1e-7)  # 2.0 kept: not clamped
    scale = np.ptp(face.mesh.points, axis=0).max()
    for row, time in enumerate(animation.times):
        np.testing.assert_allclose(evaluate_gltf(paths[0], time), expected_pose(face, row),
                                   atol=2e-6 * scale)
    # Half-way between two keys: weights lerped, rotations slerped, pivots fixed.
    halfway = {part: Slerp([0, 1], Rotation.from_matrix(m[:2]))([0.5]).as_matrix()[0]
               for part, m in expected_rotations().items()}
    expected = expected_pose(face, 0, EXPECTED_WEIGHTS[:2].mean(axis=0), halfway)
    np.testing.assert_allclose(evaluate_gltf(paths[0], 0.05), expected, atol=2e-6 * scale)


def test_three_js_plays_the_clip_to_the_same_poses(face, tmp_path):
    animation, _ = build_animation(face, STREAM, landmarks=landmarks())
    [path], _ = write_animated_gltf(tmp_path / "face.glb", face, animation)
    seen = three_animation(path, [float(t) for t in animation.times])
    [clip] = seen["animations"]
    tracks = {t["name"]: t for t in clip["tracks"]}
    assert set(tracks) == {"face.morphTargetInfluences", "head_pivot.quaternion",
                           "eye_left_pivot.quaternion", "eye_right_pivot.quaternion"}
    assert all(t["keyframes"] == animation.n_frames for t in tracks.values())
    assert tracks["face.morphTargetInfluences"]["valueSize"] == 3
    assert clip["duration"] == pytest.approx(0.4)
    scale = np.ptp(face.mesh.points, axis=0).max()
    for row, pose in enumerate(seen["poses"]):
        assert [m["name"] for m in pose["meshes"]] == ["face", "eye_left", "eye_right"]
        points = np.concatenate([np.reshape(m["positions"], (-1, 3)) for m in pose["meshes"]])
        np.testing.assert_allclose(points, expected_pose(face, row), atol=2e-6 * scale)


def test_rewriting_a_gltf_face_under_a_transformed_root(face, tmp_path):
    """A face read from glTF whose nodes hang under a rotated, scaled, moved root that also
    holds a prop the face does not include: the pivots go in below the root, in its frame; the
    face moves as expected in world space and the prop stays put."""
    pieces = [("skin", face.mesh.groups["skin"]), ("eye_left", face.mesh.groups["eye_left"]),
              ("eye_right", face.mesh.groups["eye_right"])]
    plain = tmp_path / "plain.gltf"
    write_face(plain, face, {"pieces": pieces})
    document = json.loads(plain.read_text())
    document["meshes"].append({**document["meshes"][1], "name": "prop"})
    document["nodes"].append({"name": "prop", "mesh": 3, "translation": [0, 9, 0]})
    root = {"name": "root", "children": [0, 1, 2, 3], "translation": [1.0, -2.0, 0.5],
            "rotation": Rotation.from_euler("z", 20, degrees=True).as_quat().tolist(),
            "scale": [1.5, 1.5, 1.5]}
    document["nodes"].append(root)
    document["scenes"] = [{"nodes": [4]}]
    source = tmp_path / "rooted.gltf"
    source.write_text(json.dumps(document))
    asset = read_face(source, ReadOptions(mesh=["skin", "eye_left", "eye_right"]))
    world = np.eye(4)
    world[:3, :3] = Rotation.from_quat(root["rotation"]).as_matrix() * 1.5
    world[:3, 3] = root["translation"]
    np.testing.assert_allclose(asset.mesh.points, face.mesh.points @ world[:3, :3].T
                               + world[:3, 3], atol=1e-5)
    animation, warnings = build_animation(asset, STREAM, landmarks=landmarks())
    assert not any("rotation" in w for w in warnings), warnings
    [out], written = write_animated_gltf(tmp_path / "animated.glb", asset, animation)
    assert written == []
    assert_valid(out)
    nodes = load_glb(out)[0]["nodes"]
    names = {i: n.get("name") for i, n in enumerate(nodes)}
    assert [names[c] for c in nodes[4]["children"]] == ["head_pivot", "prop"]
    prop_rest = evaluate_gltf(out, 0.0)[asset.mesh.vertex_count:]
    n = asset.mesh.vertex_count
    for row, time in enumerate(animation.times):
        posed = evaluate_gltf(out, time)
        np.testing.assert_allclose(posed[:n], animation.pose_asset(row, asset), atol=1e-5)
        np.testing.assert_allclose(posed[n:], prop_rest, atol=1e-6)
    three = three_animation(out, [float(animation.times[-1])])
    points = np.concatenate([np.reshape(m["positions"], (-1, 3))
                             for m in three["poses"][0]["meshes"]])
    np.testing.assert_allclose(points[:n], animation.pose_asset(4, asset), atol=1e-5)


def test_animating_an_animated_file_again_reuses_its_pivots(face, tmp_path):
    animation, _ = build_animation(face, STREAM, landmarks=landmarks())
    [first], _ = write_animated_gltf(tmp_path / "first.glb", face, animation)
    again = read_face(first)
    animation2, _ = build_animation(again, STREAM, landmarks=landmarks(), name="second")
    [second], warnings = write_animated_gltf(tmp_path / "second.glb", again, animation2)
    assert warnings == []
    assert_valid(second)
    before, after = load_glb(first)[0], load_glb(second)[0]
    assert len(after["nodes"]) == len(before["nodes"])
    assert [a["name"] for a in after["animations"]] == ["hand made", "second"]
    for clip in (0, 1):
        for row, time in enumerate(animation.times):
            np.testing.assert_allclose(evaluate_gltf(second, time, clip),
                                       expected_pose(face, row), atol=1e-5)


def test_joy_fap_bakes_validates_and_three_js_sees_every_keyframe(face, shared_data, tmp_path):
    stream = read_fap(shared_data / "xface-mpeg4" / "Faps" / "joy.fap")
    animation, warnings = build_animation(face, stream, landmarks=landmarks())
    assert animation.n_frames == stream.filled().n_frames == 108
    assert set(animation.rotations) == {HEAD, EYE_LEFT, EYE_RIGHT}  # joy sends 23-26 and 48-50
    assert not any("rotation" in w for w in warnings)
    assert any(w.startswith("FAP 4 lower_t_midlip") for w in warnings)  # no shape for it
    [path], written = write_animated_gltf(tmp_path / "joy.glb", face, animation)
    assert written == []
    report = assert_valid(path)
    assert report["info"]["animationCount"] == 1
    [clip] = three_animation(path)["animations"]
    assert clip["name"] == "TempFile"  # the header's name without its Windows folders
    assert len(clip["tracks"]) == 4
    assert all(t["keyframes"] == 108 for t in clip["tracks"])
    assert clip["duration"] == pytest.approx(107 / 25)


def test_missing_pivot_and_eyes_drop_the_rotations_with_warnings(face, tmp_path):
    bare = FaceAsset(Mesh(face.mesh.points, face.mesh.face_vertex_counts,
                          face.mesh.face_vertex_indices, name="face"), face.blendshapes)
    marks = {k: v for k, v in landmarks().items() if k != "7.1"}
    animation, warnings = build_animation(bare, STREAM, landmarks=marks)
    assert animation.rotations == {}
    text = "\n".join(warnings)
    assert "head rotation dropped: no pivot (the landmarks have no 7.1" in text
    assert "48 head_pitch in 1 of 5 frames, up to 5.73 deg" in text
    assert "eye left rotation dropped: the face has no eye left part" in text
    assert "eye right rotation dropped" in text
    [path], written = write_animated_gltf(tmp_path / "weights_only.glb", bare, animation)
    assert written == []
    assert_valid(path)
    channels = load_glb(path)[0]["animations"][0]["channels"]
    assert [c["target"]["path"] for c in channels] == ["weights"]
    # An explicit pivot stands in for 7.1.
    turned, warnings = build_animation(bare, STREAM, landmarks=marks,
                                       pivots={"head": [0, -9, 0]})
    assert set(turned.rotations) == {HEAD}
    np.testing.assert_allclose(turned.pivots[HEAD], [0, -9, 0])


def test_eyes_sharing_a_gltf_mesh_with_the_skin_are_reported_not_written(face, tmp_path):
    """One glTF mesh, one primitive per part: groups face/1, face/2 are the eyes, but no node
    transform can turn them alone."""
    single = tmp_path / "single.glb"
    write_face(single, face)
    asset = read_face(single)
    eyes = {"left": f"{face.mesh.groups['eye_left'][0]}:{face.mesh.groups['eye_left'][-1] + 1}",
            "right": [f"{face.mesh.groups['eye_right'][0]}:{face.mesh.vertex_count}"]}
    animation, warnings = build_animation(asset, STREAM, landmarks=landmarks(), eyes=eyes)
    assert set(animation.rotations) == {HEAD, EYE_LEFT, EYE_RIGHT} and warnings[1:] == []
    [path], written = write_animated_gltf(tmp_path / "out.glb", asset, animation)
    assert len(written) == 2, written
    assert all("rotation not written: no set of glTF nodes draws exactly its 114 vertices"
               in w for w in written), written
    assert_valid(path)
    channels = load_glb(path)[0]["animations"][0]["channels"]
    assert sorted(c["target"]["path"] for c in channels) == ["rotation", "weights"]


def test_a_triangle_joining_an_eye_to_the_skin_keeps_it_in_the_face_mesh(face, tmp_path):
    tris = np.vstack([face.mesh.triangles(), [[0, 1, int(face.mesh.groups["eye_left"][0])]]])
    joined = FaceAsset(Mesh(face.mesh.points, np.full(len(tris), 3), tris.reshape(-1),
                            name="face", groups=face.mesh.groups), face.blendshapes)
    animation, _ = build_animation(joined, STREAM, landmarks=landmarks())
    [path], written = write_animated_gltf(tmp_path / "joined.glb", joined, animation)
    assert written == [("eye_left rotation not written: 1 triangle(s) join its vertices to "
                        "vertices outside it, so it cannot be a mesh of its own that turns")]
    assert_valid(path)
    names = [m["name"] for m in load_glb(path)[0]["meshes"]]
    assert names == ["face", "eye_right"]


def test_a_rotation_fap_a_shape_stands_for_is_played_by_the_shape(face):
    nod = BlendShape("nod", face.blendshapes[0].deltas, {"fap": 48, "amplitude": 10000})
    asset = FaceAsset(face.mesh, (*face.blendshapes, nod))
    animation, warnings = build_animation(asset, STREAM, landmarks=landmarks())
    np.testing.assert_allclose(animation.weights[:, 3], [0, 1, 1, 1, 1])
    expected = Rotation.from_euler("YXZ", np.stack(
        [expected_angles()[49], 0 * expected_angles()[48], expected_angles()[50]], 1))
    np.testing.assert_allclose(animation.rotations[HEAD], expected.as_matrix(), atol=1e-12)
    assert ("FAP 48 head_pitch is played by the blendshape that stands for it, not as a "
            "rotation") in warnings


def test_a_face_not_in_the_mpeg4_frame_is_warned_about(face):
    mirrored = FaceAsset(face.mesh.with_points(face.mesh.points * [-1, 1, 1]), face.blendshapes)
    _, warnings = build_animation(mirrored, STREAM, landmarks=landmarks())
    text = "\n".join(warnings)
    assert "its left side (3.1) is not on +X of its right (3.2)" in text
    assert "the left eye part is not on +X of the right one" in text


def test_eye_groups_are_found_by_name():
    assert [eye_side(n) for n in ("eye_left", "EyeRight", "M_ScleraLeft", "M_IrisRight",
                                  "LeftEyeball/0", "Eye_L", "r_eye")] == \
        ["left", "right", "left", "right", "left", "left", "right"]
    assert [eye_side(n) for n in ("M_EyeLashes", "eyelid_L", "eyes", "M_EyeOcclusion",
                                  "eyeBlink_L", "browLeft", "face")] == [None] * 7


def test_sphere_centre_of_a_capped_eyeball():
    rng = np.random.default_rng(1)
    directions = rng.normal(size=(400, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    points = directions[directions[:, 2] < 0.7] * 1.2 + [3, 2, 1]  # the front is cut open
    np.testing.assert_allclose(sphere_centre(points), [3, 2, 1], atol=1e-9)
    np.testing.assert_allclose(sphere_centre(np.array([[0, 0, 0], [2, 0, 0.0]])), [1, 0, 0])


def test_joint_bake_skins_to_the_same_pose(face):
    """What a USD writer bakes (SkelAnimation joints + rigid jointIndices) poses the face as
    Animation.pose does."""
    animation, _ = build_animation(face, STREAM, landmarks=landmarks())
    bake = joint_bake(animation)
    assert bake.joints == ("head", "head/eye_left", "head/eye_right")
    np.testing.assert_array_equal(bake.parents, [-1, 0, 0])
    np.testing.assert_allclose(bake.translations[1], EYE_CENTRES[EYE_LEFT]
                               - face.mesh.points[landmarks()["7.1"]], atol=1e-9)
    assert (bake.vertex_joint[face.mesh.groups["eye_right"]] == 2).all()
    assert (bake.vertex_joint[face.mesh.groups["skin"]] == 0).all()
    deltas = np.stack([s.deltas for s in face.blendshapes])
    for row in range(animation.n_frames):
        worlds = []
        for j in range(len(bake.joints)):
            local = np.eye(4)
            local[:3, :3] = Rotation.from_quat(bake.rotations[row, j]).as_matrix()
            local[:3, 3] = bake.translations[j]
            worlds.append(local if bake.parents[j] < 0 else worlds[bake.parents[j]] @ local)
        skin = np.stack([w @ np.linalg.inv(b) for w, b in zip(worlds, bake.bind)])
        shaped = face.mesh.points + np.tensordot(animation.weights[row], deltas, axes=1)
        m = skin[bake.vertex_joint]
        posed = np.einsum("nij,nj->ni", m[:, :3, :3], shaped) + m[:, :3, 3]
        np.testing.assert_allclose(posed, expected_pose(face, row), atol=1e-9)


def test_frame_deltas_for_a_strip(face):
    animation, _ = build_animation(face, STREAM, landmarks=landmarks())
    [(title, deltas)] = frame_deltas(animation, face, [4])
    assert title == "frame 4 (0.40 s)"
    np.testing.assert_allclose(face.mesh.points + deltas, expected_pose(face, 4), atol=1e-9)


def test_bad_inputs_are_errors_that_say_what_is_wrong(face, tmp_path):
    with pytest.raises(AssetError, match="the FAP stream has no frames to play"):
        build_animation(face, FapStream("2.1", "empty", 25))
    with pytest.raises(AssetError, match=r"'nose' is neither a group of the mesh \(eye_left"):
        build_animation(face, STREAM, eyes={"left": "nose"})
    with pytest.raises(AssetError, match="eyes: unknown key 'middle'"):
        build_animation(face, STREAM, eyes={"middle": "eye_left"})
    with pytest.raises(AssetError, match=r"unknown pivot\(s\) \['nose'\]"):
        build_animation(face, STREAM, pivots={"nose": [0, 0, 0]})
    with pytest.raises(AssetError, match="animation.weights: must be"):
        Animation(25, [0, 0.04], [0, 1], ("a",), np.zeros((2, 2)))
    with pytest.raises(AssetError, match="animation.times: must be finite and strictly"):
        Animation(25, [0, 0], [0, 1], (), np.zeros((2, 0)))
    with pytest.raises(AssetError, match="rotation matrices"):
        Animation(25, [0], [0], (), np.zeros((1, 0)), {HEAD: np.full((1, 3, 3), 2.0)},
                  {HEAD: [0, 0, 0]}, {HEAD: [0]}, n_vertices=1)
    animation, _ = build_animation(face, STREAM, landmarks=landmarks())
    other = FaceAsset(face.mesh, face.blendshapes[:2])
    with pytest.raises(AssetError, match="build the animation for this face"):
        write_animated_gltf(tmp_path / "x.glb", other, animation)
    with pytest.raises(OutputError, match="glTF output must end in .gltf or .glb"):
        write_animated_gltf(tmp_path / "x.obj", face, animation)
    still = FaceAsset(face.mesh)
    nothing, _ = build_animation(still, FapStream("2.1", "x", 25, (FapFrame(0, {3: 5}),)))
    with pytest.raises(OutputError, match="nothing to animate"):
        write_animated_gltf(tmp_path / "x.glb", still, nothing)
    assert not list(tmp_path.iterdir())


def test_node_script_for_animations_is_shipped():
    assert (NODE_DIR / "load_three_animation.mjs").is_file()
    done = subprocess.run(["node", str(NODE_DIR / "load_three_animation.mjs")],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 2 and "usage" in done.stderr


def test_the_gltf_writer_checks_its_pieces_option(face, tmp_path):
    groups, n = face.mesh.groups, face.mesh.vertex_count
    cases = [
        ([("a", groups["skin"]), ("b", groups["skin"])], "piece 'b' shares vertices"),
        ([("a", groups["skin"])], "228 vertices are in no piece"),
        ([("a", np.arange(n - 1)), ("b", [n - 1])], "triangles join vertices of different"),
        ([("a", np.arange(n)), ("b", [n])], f"piece 'b' must list vertex indices in 0..{n - 1}"),
    ]
    for pieces, message in cases:
        with pytest.raises(OutputError, match=message):
            write_face(tmp_path / "x.glb", face, {"pieces": pieces})
    assert not list(tmp_path.iterdir())
    [path] = write_face(tmp_path / "split.glb", face, {"pieces": [
        ("skin", groups["skin"]), ("eyes", np.concatenate([groups["eye_left"],
                                                           groups["eye_right"]]))]})
    assert_valid(path)
    back = read_face(path)
    np.testing.assert_allclose(back.mesh.points, face.mesh.points, atol=1e-6)
    for mine, theirs in zip(face.blendshapes, back.blendshapes):
        np.testing.assert_allclose(theirs.deltas, mine.deltas, atol=1e-6)
        assert theirs.metadata == mine.metadata


def test_usd_bakes_the_rotations_as_joints(face, tmp_path):
    """write_animated_usd: at frame k, UsdSkel's own evaluation (blendshapes, then skinning by the
    baked joints) gives Animation.pose(k): the shapes, the eyes turned about their centres, the
    head about 7.1; and the stage passes the validators."""
    from pxr import Usd, UsdGeom, UsdSkel, Vt

    from fmc_pipeline.io.usd import write_animated_usd
    from fmc_pipeline.io.usd_author import validation_errors

    animation, _ = build_animation(face, STREAM, landmarks=landmarks())
    assert set(animation.rotations) == {HEAD, EYE_LEFT, EYE_RIGHT}
    [path], warnings = write_animated_usd(tmp_path / "turn.usda", face, animation)
    assert warnings == []
    stage = Usd.Stage.Open(str(path))
    assert validation_errors(stage) == []
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    (root,) = [p for p in stage.Traverse() if p.IsA(UsdSkel.Root)]
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(root), Usd.PrimDefaultPredicate)
    skinning = cache.GetSkinningQuery(mesh)
    binding = UsdSkel.BindingAPI(mesh)
    skel_query = cache.GetSkelQuery(binding.GetInheritedSkeleton())
    shapes = UsdSkel.BlendShapeQuery(binding)
    anim = skel_query.GetAnimQuery()
    for frame in range(animation.n_frames):
        time = Usd.TimeCode(float(frame))
        weights = anim.ComputeBlendShapeWeights(time)
        order = list(anim.GetBlendShapeOrder())
        by_name = dict(zip(order, weights))
        weights = Vt.FloatArray([float(by_name[n]) for n in binding.GetBlendShapesAttr().Get()])
        sub, shape_idx, sub_idx = shapes.ComputeSubShapeWeights(weights)
        points = Vt.Vec3fArray(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
        assert shapes.ComputeDeformedPoints(sub, shape_idx, sub_idx,
                                            shapes.ComputeBlendShapePointIndices(),
                                            shapes.ComputeSubShapePointOffsets(), points)
        xforms = skel_query.ComputeSkinningTransforms(time)
        assert skinning.ComputeSkinnedPoints(xforms, points, time)
        want = animation.pose_asset(frame, face)
        np.testing.assert_allclose(np.array(points), want, atol=2e-4, err_msg=f"frame {frame}")
