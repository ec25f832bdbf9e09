"""glTF adapter on the Khronos morph samples and on hand-made files, checked by the real validator.

Files are decoded here independently of the adapter (plain numpy on the JSON and .bin) so a
shared misunderstanding cannot make reader and writer agree with each other but not with glTF.
"""

from __future__ import annotations

import base64
import json
import shutil
import struct
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fmc_pipeline import __version__
from fmc_pipeline.errors import AssetError, OutputError
from fmc_pipeline.io import ReadOptions, read_face, write_face
from fmc_pipeline.io.gltf import GltfDocument
from fmc_pipeline.model import BlendShape, FaceAsset, Mesh

sys.path.insert(0, str(Path(__file__).parents[1]))
from gltf_validator import assert_valid, load_three  # noqa: E402

SAMPLES_DIR = Path(__file__).parents[2].parent / "shared" / "data" / "gltf-khronos-morph"
SAMPLES = ["AnimatedMorphCube", "AnimatedMorphSphere", "MorphPrimitivesTest", "MorphStressTest",
           "SimpleMorph"]
F32 = np.finfo(np.float32).eps


def sample(name: str) -> Path:
    path = SAMPLES_DIR / name / "glTF" / f"{name}.gltf"
    if not path.is_file():
        pytest.fail(f"sample {path} is missing (shared/data/gltf-khronos-morph)")
    return path


# ----------------------------------------------------------------------------------------------
# Independent decoding of what a file holds


def load_json_and_bins(path: Path) -> tuple[dict, list[bytes]]:
    raw = path.read_bytes()
    if raw[:4] == b"glTF":
        json_len = struct.unpack_from("<I", raw, 12)[0]
        document = json.loads(raw[20:20 + json_len])
        rest = 20 + json_len
        blob = b""
        if rest < len(raw):
            blob = raw[rest + 8:rest + 8 + struct.unpack_from("<I", raw, rest)[0]]
        bins = [blob if "uri" not in b else (path.parent / b["uri"]).read_bytes()
                for b in document["buffers"]]
        return document, bins
    document = json.loads(raw)
    bins = []
    for buffer in document["buffers"]:
        uri = buffer["uri"]
        if uri.startswith("data:"):
            bins.append(base64.b64decode(uri.split(",", 1)[1]))
        else:
            bins.append((path.parent / uri).read_bytes())
    return document, bins


def raw_accessor(document: dict, bins: list[bytes], index: int) -> np.ndarray:
    """Accessor values (dense or sparse, any stride) as float64; no normalization."""
    acc = document["accessors"][index]
    width = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}[acc["type"]]
    dtypes = {5126: "<f4", 5121: "<u1", 5123: "<u2", 5125: "<u4"}
    dtype = np.dtype(dtypes[acc["componentType"]])

    def read(view_index, offset, count, w, dt):
        view = document["bufferViews"][view_index]
        stride = view.get("byteStride", dt.itemsize * w)
        start = view.get("byteOffset", 0) + offset
        data = bins[view["buffer"]]
        return np.array([np.frombuffer(data, dt, w, start + i * stride) for i in range(count)])

    if "bufferView" in acc:
        values = read(acc["bufferView"], acc.get("byteOffset", 0), acc["count"], width, dtype)
    else:
        values = np.zeros((acc["count"], width), dtype)
    if "sparse" in acc:
        sparse = acc["sparse"]
        rows = read(sparse["indices"]["bufferView"], sparse["indices"].get("byteOffset", 0),
                    sparse["count"], 1, np.dtype(dtypes[sparse["indices"]["componentType"]]))
        values[rows[:, 0]] = read(sparse["values"]["bufferView"],
                                  sparse["values"].get("byteOffset", 0), sparse["count"], width,
                                  dtype)
    return values.astype(np.float64)


def world_matrices(document: dict) -> dict[int, np.ndarray]:
    """node -> world matrix, from the scene's roots, with scipy doing the quaternions."""
    out = {}

    def local(node):
        if "matrix" in node:
            return np.array(node["matrix"], float).reshape(4, 4).T
        m = np.eye(4)
        m[:3, :3] = Rotation.from_quat(node.get("rotation", [0, 0, 0, 1])).as_matrix() @ np.diag(
            node.get("scale", [1, 1, 1]))
        m[:3, 3] = node.get("translation", [0, 0, 0])
        return m

    def visit(i, parent):
        out[i] = parent @ local(document["nodes"][i])
        for child in document["nodes"][i].get("children", []):
            visit(child, out[i])

    for root in document["scenes"][document.get("scene", 0)]["nodes"]:
        visit(root, np.eye(4))
    return out


def expected_names(mesh: dict) -> list[str]:
    count = max(len(p.get("targets", [])) for p in mesh["primitives"])
    names = mesh.get("extras", {}).get("targetNames", [])
    return [names[i] if i < len(names) else f"target_{i}" for i in range(count)]


def expected_face(path: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """World points and world deltas by name, in the adapter's documented order."""
    document, bins = load_json_and_bins(path)
    worlds = world_matrices(document)
    points, deltas, n = [], {}, 0
    for node_index in worlds:  # depth-first order, as the adapter documents
        node = document["nodes"][node_index]
        if "mesh" not in node:
            continue
        mesh, world = document["meshes"][node["mesh"]], worlds[node_index]
        names = expected_names(mesh)
        for prim in mesh["primitives"]:
            local = raw_accessor(document, bins, prim["attributes"]["POSITION"])
            points.append(local @ world[:3, :3].T + world[:3, 3])
            for t, target in enumerate(prim.get("targets", [])):
                d = raw_accessor(document, bins, target["POSITION"]) @ world[:3, :3].T
                deltas.setdefault(names[t], []).append((n, d))
            n += len(local)
    dense = {}
    for name, parts in deltas.items():
        dense[name] = np.zeros((n, 3))
        for start, d in parts:
            dense[name][start:start + len(d)] = d
    return np.concatenate(points), dense


def assert_deltas_close(actual, expected, scale: float = 1.0) -> None:
    np.testing.assert_allclose(actual, expected, rtol=0, atol=8 * F32 * max(scale, 1.0))


def by_name(asset: FaceAsset) -> dict[str, np.ndarray]:
    return {s.name: s.deltas for s in asset.blendshapes}


# ----------------------------------------------------------------------------------------------
# Khronos samples


@pytest.mark.parametrize("name", SAMPLES)
def test_reads_sample_as_its_json_says(name):
    path = sample(name)
    document = json.loads(path.read_text())
    asset = read_face(path)

    points, deltas = expected_face(path)
    assert asset.format == "gltf" and asset.path == str(path)
    assert isinstance(asset.document, GltfDocument)
    accessors = document["accessors"]
    assert asset.mesh.vertex_count == sum(accessors[p["attributes"]["POSITION"]]["count"]
                                          for m in document["meshes"] for p in m["primitives"])
    np.testing.assert_allclose(asset.mesh.points, points, atol=1e-9)
    names = [n for m in document["meshes"] for n in expected_names(m)]
    assert [s.name for s in asset.blendshapes] == list(dict.fromkeys(names))
    scale = np.abs(points).max()
    for shape in asset.blendshapes:
        assert_deltas_close(shape.deltas, deltas[shape.name], scale)
    assert (asset.mesh.face_vertex_counts == 3).all()
    for m, mesh in enumerate(document["meshes"]):
        mesh_name = mesh.get("name", f"mesh_{m}")
        assert mesh_name in asset.mesh.groups
        for p in range(len(mesh["primitives"])):
            assert f"{mesh_name}/{p}" in asset.mesh.groups


SUFFIXES = [".glb", ".gltf"]


@pytest.mark.parametrize("suffix", SUFFIXES)
@pytest.mark.parametrize("name", SAMPLES)
def test_sample_round_trip(name, suffix, tmp_path):
    source = sample(name)
    first = read_face(source)
    out = tmp_path / f"{name}{suffix}"
    written = write_face(out, first)

    assert written == ([out] if suffix == ".glb" else [out, out.with_suffix(".bin")])
    assert_valid(out)
    second = read_face(out)
    np.testing.assert_array_equal(second.mesh.points, first.mesh.points)  # neutral untouched
    assert [s.name for s in second.blendshapes] == [s.name for s in first.blendshapes]
    scale = np.abs(first.mesh.points).max()
    for before, after in zip(first.blendshapes, second.blendshapes, strict=True):
        assert_deltas_close(after.deltas, before.deltas, scale)

    original, _ = load_json_and_bins(source)
    result, _ = load_json_and_bins(out)
    for kind in ("materials", "animations", "textures", "images", "nodes", "meshes", "skins"):
        assert len(result.get(kind, [])) == len(original.get(kind, [])), kind
    assert result["asset"]["generator"] == f"fmc-pipeline {__version__}"
    for mesh in result["meshes"]:
        assert mesh["extras"]["targetNames"] == [s.name for s in first.blendshapes]
        assert len(mesh["weights"]) == len(first.blendshapes)


def test_round_trip_keeps_weights_and_animation_values(tmp_path):
    source = sample("MorphStressTest")
    out = tmp_path / "stress.gltf"
    write_face(out, read_face(source))
    assert_valid(out)

    original, original_bins = load_json_and_bins(source)
    result, result_bins = load_json_and_bins(out)
    for a, animation in enumerate(original["animations"]):
        for s, sampler in enumerate(animation["samplers"]):
            got = result["animations"][a]["samplers"][s]
            np.testing.assert_array_equal(raw_accessor(result, result_bins, got["output"]),
                                          raw_accessor(original, original_bins, sampler["output"]))
            np.testing.assert_array_equal(raw_accessor(result, result_bins, got["input"]),
                                          raw_accessor(original, original_bins, sampler["input"]))
    assert result["meshes"][0]["weights"] == original["meshes"][0]["weights"]


def test_new_targets_relay_animation_and_weights(tmp_path):
    """SimpleMorph animates 2 targets: keep target_1, drop target_0, add a new one."""
    source = sample("SimpleMorph")
    face = read_face(source)
    old = by_name(face)
    new_delta = np.zeros((3, 3))
    new_delta[0] = (0.0, 0.0, 0.25)
    shapes = (BlendShape("target_1", old["target_1"]), BlendShape("smile", new_delta))
    out = tmp_path / "relaid.glb"
    write_face(out, FaceAsset(face.mesh, shapes, document=face.document))
    assert_valid(out)

    original, original_bins = load_json_and_bins(source)
    result, result_bins = load_json_and_bins(out)
    assert result["meshes"][0]["weights"] == [0.5, 0.0]
    before = raw_accessor(original, original_bins,
                          original["animations"][0]["samplers"][0]["output"]).reshape(-1, 2)
    after = raw_accessor(result, result_bins,
                         result["animations"][0]["samplers"][0]["output"]).reshape(-1, 2)
    np.testing.assert_array_equal(after[:, 0], before[:, 1])
    np.testing.assert_array_equal(after[:, 1], 0.0)
    back = by_name(read_face(out))
    assert list(back) == ["target_1", "smile"]
    assert_deltas_close(back["smile"], new_delta)


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_embedded_images_survive_a_second_round_trip(suffix, tmp_path):
    first = tmp_path / "first.glb"
    write_face(first, read_face(sample("MorphPrimitivesTest")))  # the external .jpg is embedded
    second = tmp_path / f"second{suffix}"
    write_face(second, read_face(first))
    assert_valid(second)
    document, bins = load_json_and_bins(second)
    (image,) = document["images"]
    view = document["bufferViews"][image["bufferView"]]
    data = bins[0][view.get("byteOffset", 0):view.get("byteOffset", 0) + view["byteLength"]]
    assert image["mimeType"] == "image/jpeg" and "uri" not in image
    assert data == (sample("MorphPrimitivesTest").parent / "uv_texture.jpg").read_bytes()


def test_writing_no_shapes_removes_targets_and_their_animation(tmp_path):
    face = read_face(sample("SimpleMorph"))
    out = tmp_path / "neutral.glb"
    write_face(out, FaceAsset(face.mesh, (), document=face.document))
    assert_valid(out)
    document, _ = load_json_and_bins(out)
    assert "animations" not in document
    assert "targets" not in document["meshes"][0]["primitives"][0]
    assert read_face(out).blendshapes == ()


def test_mesh_option_selects_by_name():
    path = sample("MorphStressTest")
    assert read_face(path, ReadOptions(mesh="Cube")).mesh.vertex_count == 1528
    assert read_face(path, ReadOptions(mesh=["Cube"])).mesh.name == "Cube"


def test_unknown_mesh_name_lists_the_available_ones():
    path = sample("MorphStressTest")
    with pytest.raises(AssetError) as caught:
        read_face(path, ReadOptions(mesh=["Cube", "Head"]))
    message = str(caught.value)
    assert path.name in message and "meshes" in message
    assert "'Head'" in message and "'Cube'" in message


# ----------------------------------------------------------------------------------------------
# Faces built from scratch (as they come from OBJ / USD)


def grid_face() -> FaceAsset:
    """A 3x3-vertex quad grid plus one loose vertex on no face; 'jaw' moves most, 'blink' one."""
    xs, ys = np.meshgrid(np.arange(3.0), np.arange(3.0))
    points = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(9)])
    points = np.vstack([points, [5.0, 5.0, 5.0]])
    quads = [[0, 1, 4, 3], [1, 2, 5, 4], [3, 4, 7, 6], [4, 5, 8, 7]]
    mesh = Mesh(points, [4] * 4, np.ravel(quads), name="grid")
    jaw = np.zeros((10, 3))
    jaw[:7, 2] = np.linspace(0.1, 0.7, 7)
    blink = np.zeros((10, 3))
    blink[4] = (0.0, 0.0, 0.5)
    shapes = (BlendShape("jaw", jaw, {"fap": 3, "amplitude": np.float64(0.5)}),
              BlendShape("blink", blink))
    return FaceAsset(mesh, shapes, path="grid.obj", format="obj")


def test_a_gltf_and_its_bin_are_replaced_together_or_not_at_all(tmp_path):
    """The .bin is staged first; when the .gltf cannot be replaced, the old .bin stays too, so
    the old .gltf never points at new buffer bytes."""
    out = tmp_path / "face.gltf"
    write_face(out, grid_face())
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    out.chmod(0o444)
    moved = grid_face()
    moved = FaceAsset(Mesh(moved.mesh.points + 1.0, moved.mesh.face_vertex_counts,
                           moved.mesh.face_vertex_indices),
                      moved.blendshapes)
    with pytest.raises(OutputError, match=r"face\.gltf: cannot write: the file exists and is "
                                          r"read-only"):
        write_face(out, moved)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_fresh_face_writes_valid_minimal_document(suffix, tmp_path):
    face = grid_face()
    out = tmp_path / f"face{suffix}"
    write_face(out, face)
    assert_valid(out)

    document, bins = load_json_and_bins(out)
    assert len(document["scenes"]) == len(document["nodes"]) == len(document["meshes"]) == 1
    mesh = document["meshes"][0]
    assert mesh["name"] == "grid" and mesh["weights"] == [0.0, 0.0]
    assert mesh["extras"]["targetNames"] == ["jaw", "blink"]
    assert mesh["extras"]["fmc"] == [{"fap": 3, "amplitude": 0.5}, {}]
    prim = mesh["primitives"][0]
    assert document["accessors"][prim["indices"]]["componentType"] == 5123
    blink = document["accessors"][prim["targets"][1]["POSITION"]]
    jaw = document["accessors"][prim["targets"][0]["POSITION"]]
    assert blink["sparse"]["count"] == 1 and "bufferView" not in blink
    assert blink["min"] == [0.0, 0.0, 0.0] and blink["max"] == [0.0, 0.0, 0.5]
    assert "sparse" not in jaw and "min" in jaw
    for t, shape in enumerate(face.blendshapes):
        assert_deltas_close(raw_accessor(document, bins, prim["targets"][t]["POSITION"]),
                            shape.deltas)
    normals = raw_accessor(document, bins, prim["attributes"]["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(normals[9], (0.0, 0.0, 1.0))  # the loose vertex

    back = read_face(out)
    assert back.mesh.name == "grid"
    np.testing.assert_allclose(back.mesh.points, face.mesh.points, atol=8 * F32 * 5)
    assert [s.name for s in back.blendshapes] == ["jaw", "blink"]
    assert back.blendshapes[0].metadata == {"fap": 3, "amplitude": 0.5}
    for before, after in zip(face.blendshapes, back.blendshapes, strict=True):
        assert_deltas_close(after.deltas, before.deltas)


def test_normal_deltas_follow_the_moved_geometry(tmp_path):
    face = grid_face()
    out = tmp_path / "face.gltf"
    write_face(out, face)
    document, bins = load_json_and_bins(out)
    prim = document["meshes"][0]["primitives"][0]
    base = raw_accessor(document, bins, prim["attributes"]["NORMAL"])
    blink_normals = base + raw_accessor(document, bins, prim["targets"][1]["NORMAL"])
    # Raising vertex 4 (the centre) tilts every face around it; the loose vertex keeps (0, 0, 1).
    assert (np.linalg.norm(blink_normals[:9] - base[:9], axis=1) > 1e-3).sum() >= 4
    np.testing.assert_allclose(blink_normals[4], base[4], atol=1e-6)  # symmetric: stays up
    np.testing.assert_array_equal(blink_normals[9], base[9])


def test_three_js_loads_the_names_and_deltas(tmp_path):
    face = grid_face()
    out = tmp_path / "face.glb"
    write_face(out, face)
    assert_valid(out)
    seen = load_three(out, values=True)

    (mesh,) = seen["meshes"]
    assert mesh["morphTargetDictionary"] == {"jaw": 0, "blink": 1}
    assert mesh["morphTargetCount"] == mesh["morphNormalCount"] == 2
    assert mesh["morphTargetInfluences"] == [0, 0]
    for shape, values in zip(face.blendshapes, mesh["morphPositions"], strict=True):
        assert_deltas_close(np.reshape(values, (-1, 3)), shape.deltas)


def test_three_js_loads_a_rewritten_sample(tmp_path):
    out = tmp_path / "stress.glb"
    face = read_face(sample("MorphStressTest"))
    write_face(out, face)
    assert_valid(out)
    names = [s.name for s in face.blendshapes]
    for mesh in load_three(out)["meshes"]:
        assert mesh["morphTargetDictionary"] == {n: i for i, n in enumerate(names)}


def test_large_mesh_uses_uint32_indices(tmp_path):
    n = 70_002
    points = np.column_stack([np.arange(n) % 2, np.arange(n) // 2, np.zeros(n)]).astype(float)
    triangles = np.column_stack([np.arange(n - 2), np.arange(1, n - 1), np.arange(2, n)])
    triangles[1::2] = triangles[1::2][:, [0, 2, 1]]
    mesh = Mesh(points, np.full(len(triangles), 3), triangles.ravel(), name="strip")
    out = tmp_path / "strip.glb"
    write_face(out, FaceAsset(mesh))
    assert_valid(out)
    document, _ = load_json_and_bins(out)
    prim = document["meshes"][0]["primitives"][0]
    assert document["accessors"][prim["indices"]]["componentType"] == 5125
    assert read_face(out).mesh.vertex_count == n


# ----------------------------------------------------------------------------------------------
# Hand-made glTF files


class Builder:
    """Writes small glTF files by hand (data-URI or external buffer) for the cases samples lack."""

    def __init__(self):
        self.json = {"asset": {"version": "2.0"}, "buffers": [], "bufferViews": [],
                     "accessors": [], "meshes": [], "nodes": [], "scenes": [{"nodes": []}],
                     "scene": 0}
        self.bin = bytearray()

    def view(self, data: bytes, stride: int | None = None) -> int:
        self.bin += b"\0" * (-len(self.bin) % 4)
        view = {"buffer": 0, "byteOffset": len(self.bin), "byteLength": len(data)}
        if stride:
            view["byteStride"] = stride
        self.bin += data
        self.json["bufferViews"].append(view)
        return len(self.json["bufferViews"]) - 1

    def accessor(self, values, component=5126, kind="VEC3", bounds=False, **extra) -> int:
        dtype = {5126: "<f4", 5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5125: "<u4"}
        array = np.asarray(values, dtype[component])
        acc = {"bufferView": self.view(array.tobytes()), "componentType": component,
               "count": len(array), "type": kind, **extra}
        if bounds:
            acc["min"] = array.min(axis=0).astype(float).tolist()
            acc["max"] = array.max(axis=0).astype(float).tolist()
        self.json["accessors"].append(acc)
        return len(self.json["accessors"]) - 1

    def mesh(self, name, points, triangles, targets=(), target_names=None) -> int:
        prim = {"attributes": {"POSITION": self.accessor(points, bounds=True)},
                "indices": self.accessor(np.ravel(triangles), 5123, "SCALAR"),
                "targets": [{"POSITION": self.accessor(t, bounds=True)} for t in targets]}
        if not targets:
            del prim["targets"]
        mesh = {"name": name, "primitives": [prim]}
        if target_names is not None:
            mesh["extras"] = {"targetNames": target_names}
        self.json["meshes"].append(mesh)
        return len(self.json["meshes"]) - 1

    def node(self, root=True, **fields) -> int:
        self.json["nodes"].append(fields)
        index = len(self.json["nodes"]) - 1
        if root:
            self.json["scenes"][0]["nodes"].append(index)
        return index

    def save(self, path: Path, external: bool = False) -> Path:
        self.bin += b"\0" * (-len(self.bin) % 4)
        if external:
            path.with_suffix(".bin").write_bytes(bytes(self.bin))
            uri = path.with_suffix(".bin").name
        else:
            uri = "data:application/octet-stream;base64," + base64.b64encode(self.bin).decode()
        self.json["buffers"] = [{"uri": uri, "byteLength": len(self.bin)}]
        path.write_text(json.dumps(self.json))
        return path


TETRA = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
TETRA_FACES = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def transformed_scene(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray, np.ndarray]:
    """'face' under a TRS parent and a matrix child; 'teeth' used by no node; shared 'jaw'."""
    jaw = np.zeros((4, 3))
    jaw[3] = (0.0, 0.1, 0.2)
    blink = np.zeros((4, 3))
    blink[1] = (0.3, 0.0, 0.0)
    teeth_jaw = np.full((4, 3), 0.05)
    b = Builder()
    face = b.mesh("face", TETRA, TETRA_FACES, [jaw, blink], ["jaw", "blink"])
    b.mesh("teeth", TETRA + 10, TETRA_FACES, [teeth_jaw], ["jaw"])
    child_matrix = np.eye(4)
    child_matrix[:3, 3] = (0.0, 0.0, 1.0)
    child = b.node(root=False, mesh=face, matrix=child_matrix.T.ravel().tolist())
    rotation = Rotation.from_euler("xyz", [30, 45, 60], degrees=True)
    b.node(children=[child], translation=[1.0, 2.0, 3.0], rotation=rotation.as_quat().tolist(),
           scale=[2.0, 0.5, 3.0])
    path = b.save(tmp_path / "scene.gltf")
    world = np.eye(4)
    world[:3, :3] = rotation.as_matrix() @ np.diag([2.0, 0.5, 3.0])
    world[:3, 3] = (1.0, 2.0, 3.0)
    world = world @ child_matrix
    return path, world, np.stack([jaw, blink]), teeth_jaw


def test_node_transforms_read_in_world_space(tmp_path):
    path, world, (jaw, blink), teeth_jaw = transformed_scene(tmp_path)
    face = read_face(path)

    linear = world[:3, :3]
    assert face.mesh.vertex_count == 8
    np.testing.assert_allclose(face.mesh.points[:4], TETRA @ linear.T + world[:3, 3], atol=1e-12)
    np.testing.assert_allclose(face.mesh.points[4:], TETRA + 10, atol=1e-12)  # unused: identity
    shapes = by_name(face)
    assert list(shapes) == ["jaw", "blink"]
    np.testing.assert_allclose(shapes["jaw"][:4], jaw @ linear.T, atol=1e-7)
    np.testing.assert_allclose(shapes["jaw"][4:], teeth_jaw, atol=1e-7)  # merged by name
    np.testing.assert_allclose(shapes["blink"][4:], 0.0)
    assert face.mesh.groups["face"].tolist() == [0, 1, 2, 3]
    assert face.mesh.groups["teeth/0"].tolist() == [4, 5, 6, 7]
    spans = face.document.spans
    assert [(s.node, s.mesh, s.primitive, s.start, s.stop) for s in spans] == [
        (0, 0, 0, 0, 4), (None, 1, 0, 4, 8)]


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_node_transforms_write_deltas_back_in_local_space(suffix, tmp_path):
    path, world, (jaw, blink), teeth_jaw = transformed_scene(tmp_path)
    face = read_face(path)
    doubled = tuple(BlendShape(s.name, 2 * s.deltas) for s in face.blendshapes)
    out = tmp_path / f"out{suffix}"
    write_face(out, FaceAsset(face.mesh, doubled, document=face.document))
    assert_valid(out)

    document, bins = load_json_and_bins(out)
    face_targets = document["meshes"][0]["primitives"][0]["targets"]
    assert_deltas_close(raw_accessor(document, bins, face_targets[0]["POSITION"]), 2 * jaw)
    assert_deltas_close(raw_accessor(document, bins, face_targets[1]["POSITION"]), 2 * blink)
    teeth_targets = document["meshes"][1]["primitives"][0]["targets"]
    assert document["meshes"][1]["extras"]["targetNames"] == ["jaw", "blink"]
    assert_deltas_close(raw_accessor(document, bins, teeth_targets[0]["POSITION"]), 2 * teeth_jaw)
    np.testing.assert_array_equal(raw_accessor(document, bins, teeth_targets[1]["POSITION"]), 0)
    assert document["nodes"] == json.loads(path.read_text())["nodes"]

    again = read_face(out)
    np.testing.assert_array_equal(again.mesh.points, face.mesh.points)
    for before, after in zip(doubled, again.blendshapes, strict=True):
        assert_deltas_close(after.deltas, before.deltas, scale=6.0)


def test_only_the_selected_mesh_is_rewritten(tmp_path):
    path, *_ = transformed_scene(tmp_path)
    face = read_face(path, ReadOptions(mesh="face"))
    assert face.mesh.vertex_count == 4 and [s.name for s in face.blendshapes] == ["jaw", "blink"]
    out = tmp_path / "out.gltf"
    smile = BlendShape("smile", np.full((4, 3), 0.1))
    write_face(out, FaceAsset(face.mesh, (smile,), document=face.document))
    assert_valid(out)
    document, _ = load_json_and_bins(out)
    assert document["meshes"][0]["extras"]["targetNames"] == ["smile"]
    assert document["meshes"][1]["extras"]["targetNames"] == ["jaw"]  # untouched
    assert list(by_name(read_face(out))) == ["smile", "jaw"]


def test_mesh_instanced_twice_is_read_twice_and_written_from_the_first(tmp_path):
    delta = np.zeros((4, 3))
    delta[2] = (0.0, 0.0, 0.5)
    b = Builder()
    m = b.mesh("face", TETRA, TETRA_FACES, [delta], ["puff"])
    b.node(mesh=m, translation=[-2.0, 0.0, 0.0], weights=[0.25])
    b.node(mesh=m, translation=[2.0, 0.0, 0.0])
    path = b.save(tmp_path / "twice.gltf", external=True)
    face = read_face(path)
    assert face.mesh.vertex_count == 8
    np.testing.assert_allclose(face.mesh.points[4:] - face.mesh.points[:4], [[4.0, 0, 0]] * 4)
    assert face.mesh.groups["face"].tolist() == list(range(8))
    assert face.metadata["default_weights"] == {"puff": 0.25}  # node weights override

    deltas = face.blendshapes[0].deltas.copy()
    deltas[4:] = 9.0  # the second instance: documented as not written
    out = tmp_path / "out.glb"
    write_face(out, FaceAsset(face.mesh, (BlendShape("puff", deltas),), document=face.document))
    assert_valid(out)
    document, bins = load_json_and_bins(out)
    target = document["meshes"][0]["primitives"][0]["targets"][0]["POSITION"]
    assert_deltas_close(raw_accessor(document, bins, target), delta)
    assert document["nodes"][0]["weights"] == [0.25]  # pygltflib drops node.weights; kept here


def test_decodes_quantized_strided_and_sparse_accessors(tmp_path):
    """KHR_mesh_quantization: int16-normalized strided POSITION, int8-normalized sparse deltas."""
    b = Builder()
    b.json["extensionsUsed"] = b.json["extensionsRequired"] = ["KHR_mesh_quantization"]
    quantized = np.array([[0, 0, 0, 7], [32767, 0, 0, 7], [0, -32767, 0, 7], [0, 0, -32768, 7]],
                         "<i2")
    view = b.view(quantized.tobytes(), stride=8)
    b.json["accessors"].append({"bufferView": view, "componentType": 5122, "normalized": True,
                                "count": 4, "type": "VEC3", "min": [0, -32767, -32768],
                                "max": [32767, 0, 0]})
    rows = b.view(np.array([1, 3], "<u1").tobytes())
    vals = b.view(np.array([[127, 0, -127], [0, 64, 0]], "<i1").tobytes())
    base = b.view(np.full((4, 3), 10, "<i1").tobytes())
    sparse = {"count": 2, "indices": {"bufferView": rows, "componentType": 5121},
              "values": {"bufferView": vals}}
    b.json["accessors"].append({"bufferView": base, "componentType": 5120, "normalized": True,
                                "count": 4, "type": "VEC3", "sparse": sparse})
    b.json["accessors"].append({"componentType": 5126, "count": 4, "type": "VEC3", "sparse": {
        "count": 1, "indices": {"bufferView": b.view(np.array([2], "<u2").tobytes()),
                                "componentType": 5123},
        "values": {"bufferView": b.view(np.array([[0.0, 1.5, 0.0]], "<f4").tobytes())}}})
    b.json["meshes"].append({"name": "q", "primitives": [{"attributes": {"POSITION": 0},
                                                          "targets": [{"POSITION": 1},
                                                                      {"POSITION": 2}]}]})
    b.json["meshes"][0]["primitives"][0]["indices"] = b.accessor([0, 1, 2, 0, 2, 3], 5121,
                                                                 "SCALAR")
    b.node(mesh=0)
    face = read_face(b.save(tmp_path / "quantized.gltf"))

    np.testing.assert_allclose(face.mesh.points, [[0, 0, 0], [1, 0, 0], [0, -1, 0], [0, 0, -1]])
    jaw, other = face.blendshapes
    assert (jaw.name, other.name) == ("target_0", "target_1")
    expected = np.full((4, 3), 10 / 127)
    expected[1] = (1.0, 0.0, -1.0)
    expected[3] = (0.0, 64 / 127, 0.0)
    np.testing.assert_allclose(jaw.deltas, expected)
    np.testing.assert_allclose(other.deltas, [[0, 0, 0], [0, 0, 0], [0, 1.5, 0], [0, 0, 0]])


def skinned_quantized_scene(tmp_path: Path) -> tuple[Path, np.ndarray, np.ndarray]:
    """Two skinned, KHR_mesh_quantization'ed tetrahedra (int16 POSITION, dequantized by the
    inverse bind matrices as that extension says for skins) on two joints of one skeleton whose
    root stands 5 units up and is scaled 2x, plus a plain mesh beside them; the second mesh
    blends both joints half and half. Returns the path, the expected world points and the
    expected world deltas of its one morph target."""
    b = Builder()
    b.json["extensionsUsed"] = b.json["extensionsRequired"] = ["KHR_mesh_quantization"]
    quantized = np.round(TETRA * 1000).astype("<i2")  # 1 unit = 1000 steps
    dequantize = np.diag([1e-3, 1e-3, 1e-3, 1.0])
    delta = np.zeros((4, 3))
    delta[3] = (0.0, 0.0, 500.0)  # quantized steps, like the positions
    for k in range(2):
        padded = np.hstack([quantized, np.zeros((4, 1), "<i2")])  # 4-byte aligned rows
        b.json["accessors"].append({"bufferView": b.view(padded.tobytes(), stride=8),
                                    "componentType": 5122, "count": 4, "type": "VEC3",
                                    "min": quantized.min(axis=0).tolist(),
                                    "max": quantized.max(axis=0).tolist()})
        position = len(b.json["accessors"]) - 1
        joints = b.accessor(np.tile([0, k, 0, 0], (4, 1)), 5121, "VEC4")
        weights = b.accessor(np.tile([1.0, 0.0, 0, 0] if k == 0 else [0.5, 0.5, 0, 0], (4, 1)),
                             5126, "VEC4")  # part0: the child only; part1: child and root
        b.json["meshes"].append({"name": f"part{k}", "primitives": [{
            "attributes": {"POSITION": position, "JOINTS_0": joints, "WEIGHTS_0": weights},
            "indices": b.accessor(np.ravel(TETRA_FACES), 5123, "SCALAR"),
            "targets": [{"POSITION": b.accessor(delta, 5126, bounds=True)}]}],
            "extras": {"targetNames": ["jaw"]}})
    # Nodes: 0 = the child joint, 1 = the root joint; the skin lists [child, root].
    root_world = np.diag([2.0, 2.0, 2.0, 1.0])
    root_world[:3, 3] = (0.0, 5.0, 0.0)
    child_world = root_world.copy()
    child_world[:3, 3] += 2 * np.array([1.0, 0.0, 0.0])  # 1 unit along x under the root
    # Bind pose: the root at the origin unscaled and the child half a unit along x, so each
    # IBM = inverse(bind world) @ dequantize.
    child_bind = np.eye(4)
    child_bind[:3, 3] = (0.5, 0.0, 0.0)
    ibm = np.stack([np.linalg.inv(child_bind) @ dequantize, dequantize])
    ibm_accessor = b.accessor(ibm.transpose(0, 2, 1).reshape(-1, 16), 5126, "MAT4")
    child = b.node(root=False, name="child", translation=[1.0, 0.0, 0.0])
    b.node(name="root", translation=[0.0, 5.0, 0.0], scale=[2.0, 2.0, 2.0], children=[child])
    b.json["skins"] = [{"joints": [0, 1], "inverseBindMatrices": ibm_accessor}]
    b.node(mesh=0, skin=0)
    b.node(mesh=1, skin=0)
    on_child, on_root = child_world @ ibm[0], root_world @ ibm[1]
    blend = 0.5 * (on_child + on_root)
    homogeneous = np.hstack([quantized, np.ones((4, 1))])
    points = np.vstack([homogeneous @ on_child.T, homogeneous @ blend.T])[:, :3]
    deltas = np.vstack([delta @ on_child[:3, :3].T, delta @ blend[:3, :3].T])
    return b.save(tmp_path / "skinned.gltf"), points, deltas


def test_skinned_quantized_meshes_stand_where_their_skin_puts_them(tmp_path):
    path, expected, deltas = skinned_quantized_scene(tmp_path)
    face = read_face(path)
    # By hand: part0 rides the child joint, which moved 0.5 along x from its bind pose under a
    # parent now 5 up and scaled 2x: x2, +1 in x, +5 in y; part1 half that and half the root.
    np.testing.assert_allclose(face.mesh.points[:4], 2 * TETRA + [1.0, 5.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(face.mesh.points[4:], 2 * TETRA + [0.5, 5.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(face.mesh.points, expected, atol=1e-9)
    np.testing.assert_allclose(by_name(face)["jaw"], deltas, atol=1e-9)
    assert np.abs(deltas[3]).max() == pytest.approx(1.0)  # 500 steps x 1e-3 x 2
    assert face.metadata["units"] == {"meters_per_unit": 1.0, "up_axis": "Y"}

    # Written back, the deltas are in the quantized mesh space again; read, in world space.
    out = tmp_path / "out.glb"
    doubled = tuple(BlendShape(s.name, 2 * s.deltas) for s in face.blendshapes)
    write_face(out, FaceAsset(face.mesh, doubled, document=face.document))
    assert_valid(out)
    document, bins = load_json_and_bins(out)
    target = document["meshes"][0]["primitives"][0]["targets"][0]["POSITION"]
    np.testing.assert_allclose(raw_accessor(document, bins, target), 2 * np.array(
        [[0, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 500.0]]), atol=1e-3)
    again = read_face(out)
    np.testing.assert_allclose(again.mesh.points, face.mesh.points, atol=1e-9)
    np.testing.assert_allclose(by_name(again)["jaw"], 2 * deltas, atol=1e-5)


def test_a_skin_without_weights_is_refused_by_name(tmp_path):
    path, *_ = skinned_quantized_scene(tmp_path)
    edit_json(path, lambda d: d["meshes"][1]["primitives"][0]["attributes"].pop("WEIGHTS_0"))
    assert_asset_error(path, "meshes[1].primitives[0].attributes.JOINTS_0", "WEIGHTS_0")


# ----------------------------------------------------------------------------------------------
# Broken and hostile files


def copy_sample(tmp_path: Path, name: str = "SimpleMorph") -> Path:
    folder = tmp_path / name
    shutil.copytree(sample(name).parent, folder)
    for file in folder.iterdir():
        file.chmod(0o644)
    return folder / f"{name}.gltf"


def edit_json(path: Path, change) -> Path:
    document = json.loads(path.read_text())
    change(document)
    path.write_text(json.dumps(document))
    return path


def assert_asset_error(path: Path, *needles: str, options: ReadOptions | None = None) -> str:
    with pytest.raises(AssetError) as caught:
        read_face(path, options)
    message = str(caught.value)
    assert path.name in message, message
    for needle in needles:
        assert needle in message, message
    return message


def test_truncated_glb(tmp_path):
    out = tmp_path / "face.glb"
    write_face(out, grid_face())
    data = out.read_bytes()
    cut = tmp_path / "cut.glb"
    cut.write_bytes(data[:len(data) - 40])
    assert_asset_error(cut, "header.length", "truncated")
    cut.write_bytes(data[:10])
    assert_asset_error(cut, "header", "truncated")


def test_glb_chunk_running_past_the_end(tmp_path):
    out = tmp_path / "face.glb"
    write_face(out, grid_face())
    data = bytearray(out.read_bytes())
    struct.pack_into("<I", data, 12, len(data))  # JSON chunk claims the whole file
    out.write_bytes(bytes(data))
    assert_asset_error(out, "chunks[0]", "truncated")


def test_invalid_json(tmp_path):
    path = tmp_path / "broken.gltf"
    path.write_text('{"asset": {"version": "2.0"}, "meshes": [')
    assert_asset_error(path, "invalid JSON", "line 1 column")


def test_draco_required_says_how_to_decompress(tmp_path):
    path = edit_json(copy_sample(tmp_path), lambda d: d.update(
        extensionsUsed=["KHR_draco_mesh_compression"],
        extensionsRequired=["KHR_draco_mesh_compression"]))
    assert_asset_error(path, "extensionsRequired", "KHR_draco_mesh_compression",
                       "gltf-transform/cli copy")


def test_meshopt_required_says_how_to_decompress(tmp_path):
    path = edit_json(copy_sample(tmp_path), lambda d: d.update(
        extensionsUsed=["EXT_meshopt_compression"], extensionsRequired=["EXT_meshopt_compression"]))
    assert_asset_error(path, "extensionsRequired", "EXT_meshopt_compression", "decompress")


def test_unknown_required_extension(tmp_path):
    path = edit_json(copy_sample(tmp_path), lambda d: d.update(
        extensionsUsed=["VENDOR_magic"], extensionsRequired=["VENDOR_magic"]))
    assert_asset_error(path, "extensionsRequired", "VENDOR_magic")


def test_accessor_beyond_its_buffer(tmp_path):
    path = edit_json(copy_sample(tmp_path), lambda d: d["accessors"][1].update(count=1000))
    assert_asset_error(path, "accessors[1]", "beyond")


def test_buffer_view_beyond_its_buffer(tmp_path):
    path = edit_json(copy_sample(tmp_path), lambda d: d["bufferViews"][1].update(byteOffset=100))
    assert_asset_error(path, "bufferViews[1]", "beyond")


def test_missing_bin_file(tmp_path):
    path = copy_sample(tmp_path)
    (path.parent / "simpleMorphGeometry.bin").unlink()
    assert_asset_error(path, "buffers[0].uri", "simpleMorphGeometry.bin")


def test_index_out_of_range(tmp_path):
    b = Builder()
    b.mesh("bad", TETRA, [[0, 1, 7]])
    b.node(mesh=0)
    assert_asset_error(b.save(tmp_path / "index.gltf"), "accessors[1]", "out of range")


def test_nan_position(tmp_path):
    b = Builder()
    b.mesh("nan", np.array([[0, 0, 0], [1, 0, 0], [np.nan, 1, 0]]), [[0, 1, 2]])
    b.json["accessors"][0].pop("min")
    b.json["accessors"][0].pop("max")
    b.node(mesh=0)
    assert_asset_error(b.save(tmp_path / "nan.gltf"), "accessors[0]", "non-finite")


def test_non_triangle_mode_names_the_mesh(tmp_path):
    path = edit_json(copy_sample(tmp_path), lambda d: (
        d["meshes"][0].update(name="Lines"), d["meshes"][0]["primitives"][0].update(mode=1)))
    assert_asset_error(path, "meshes[0].primitives[0].mode", "'Lines'", "LINES")


def test_node_cycle(tmp_path):
    path = edit_json(copy_sample(tmp_path), lambda d: d.update(
        nodes=[{"mesh": 0, "children": [1]}, {"children": [0]}]))
    assert_asset_error(path, "nodes[0]", "twice")


def test_wrong_types_never_escape_as_raw_errors(tmp_path):
    path = edit_json(copy_sample(tmp_path), lambda d: d["accessors"][1].update(count=-3))
    assert_asset_error(path, "accessors[1].count")
    cases = [({"accessors": {"a": 1}}, "accessors:"), ({"nodes": [{}, {"mesh": "z"}]}, "nodes[1]"),
             ({"meshes": [{"primitives": [{"attributes": {"POSITION": 99}}]}]},
              "meshes[0].primitives[0].attributes.POSITION"),
             ({"nodes": [{"mesh": 0, "rotation": [0, 0, 0]}]}, "nodes[0].rotation"),
             ({"scene": 3}, "scene"), ({"nodes": [{"mesh": 4}]}, "nodes[0].mesh")]
    for i, (broken, field) in enumerate(cases):
        path = edit_json(copy_sample(tmp_path / str(i)), lambda d, broken=broken: d.update(broken))
        assert_asset_error(path, field)


# ----------------------------------------------------------------------------------------------
# Atomic writes


def test_model_rejects_nan_deltas():
    with pytest.raises(AssetError):
        BlendShape("bad", np.full((3, 3), np.nan))


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_failed_write_leaves_existing_output_untouched(suffix, tmp_path):
    out = tmp_path / f"face{suffix}"
    files = write_face(out, grid_face())
    before = {f: f.read_bytes() for f in files}

    face = grid_face()
    poisoned = BlendShape("poison", np.zeros((10, 3)))
    bad = np.zeros((10, 3))
    bad[3] = np.nan
    object.__setattr__(poisoned, "deltas", bad)  # smuggled past the model's own check
    with pytest.raises(OutputError, match="non-finite"):
        write_face(out, FaceAsset(face.mesh, face.blendshapes + (poisoned,)))

    with pytest.raises(OutputError, match="JSON"):
        write_face(out, FaceAsset(face.mesh, (BlendShape("x", np.zeros((10, 3)),
                                                         {"when": object()}),)))

    assert {f: f.read_bytes() for f in files} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f.name for f in files)


def test_writer_refuses_a_document_that_no_longer_matches(tmp_path):
    face = read_face(sample("SimpleMorph"))
    other = grid_face()
    with pytest.raises(OutputError, match="vertices"):
        write_face(tmp_path / "x.glb", FaceAsset(other.mesh, document=face.document))
