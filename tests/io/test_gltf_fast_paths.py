"""The glTF adapter's fast paths give exactly what the plain ones give (issue 13: a rig of
hundreds of shapes): the direct decoding of accessors and bufferViews against pygltflib's own
decoder, the morph-target normals against the whole-mesh computation, and the vertex normals
against ``np.add.at``, bit for bit, so the files written are the same bytes as before."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from pygltflib import GLTF2

from fmc_pipeline.geometry import face_normals, vertex_normals
from fmc_pipeline.io import read_face
from fmc_pipeline.io.gltf import _decoded, _glb_json, _MorphNormals

ROOT = Path(__file__).parents[2]
SAMPLE = ROOT / "configs" / "sample" / "ict_face.glb"
KHRONOS = ROOT.parent / "shared" / "data" / "gltf-khronos-morph"


def _pygltflib(text: str) -> GLTF2:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return GLTF2.gltf_from_json(text)


def _same(got: GLTF2, want: GLTF2) -> None:
    assert got.accessors == want.accessors
    assert got.bufferViews == want.bufferViews
    assert repr(got) == repr(want)
    assert got.gltf_to_json() == want.gltf_to_json()


@pytest.mark.parametrize("name", ["ict_face", "MorphStressTest", "MorphPrimitivesTest",
                                  "AnimatedMorphSphere"])
def test_direct_decoding_is_pygltflibs(name):
    path = SAMPLE if name == "ict_face" else KHRONOS / name / "glTF" / f"{name}.gltf"
    raw = path.read_bytes()
    text = _glb_json(raw, str(path)) if raw[:4] == b"glTF" else raw.decode("utf-8")
    document = json.loads(text)
    assert document["accessors"] and document["bufferViews"]
    _same(_decoded(document, text), _pygltflib(text))


def test_unusual_values_are_left_to_pygltflib():
    """A count as a string, integer bounds, a sparse accessor, an unknown key, extras: what
    the direct path does not take is decoded by pygltflib, with its coercions."""
    document = {
        "asset": {"version": "2.0"},
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
             "max": [1, 2, 3], "min": [0.5, 0, 0], "extras": {"a": [1]}},
            {"componentType": 5126, "count": 4, "type": "VEC3",
             "sparse": {"count": 1, "indices": {"bufferView": 1, "componentType": 5123},
                        "values": {"bufferView": 2, "byteOffset": 4}}},
        ],
        "bufferViews": [{"buffer": 0, "byteLength": 36, "target": 34962},
                        {"buffer": 0, "byteLength": 2, "byteOffset": 36},
                        {"buffer": 0, "byteLength": 16, "byteOffset": 40, "name": "v"}],
    }
    plain = json.dumps(document)
    _same(_decoded(json.loads(plain), plain), _pygltflib(plain))
    for odd in ({"count": "3"}, {"someday": 1}, {"max": [True, 1, 2]}, {"name": None}):
        changed = json.loads(plain)
        changed["accessors"][0].update(odd)
        text = json.dumps(changed)
        _same(_decoded(json.loads(text), text), _pygltflib(text))


def _add_at_normals(points, triangles):
    """The vertex normals as geometry.vertex_normals computed them before issue 13."""
    a, b, c = (points[triangles[:, k]] for k in range(3))
    weighted = np.cross(b - a, c - a)
    normals = np.zeros_like(points, dtype=np.float64)
    for k in range(3):
        np.add.at(normals, triangles[:, k], weighted)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


@pytest.fixture(scope="module")
def ict():
    asset = read_face(SAMPLE)
    # one degenerate triangle and one vertex on no triangle, as real meshes have
    triangles = np.vstack([asset.mesh.triangles(), [[5, 5, 9]]])
    points = np.vstack([asset.mesh.points, [[0.0, 0.0, 0.0]]])
    shapes = [np.vstack([s.deltas, [[1.0, 0.0, 0.0]]]) for s in asset.blendshapes]
    return points, triangles, shapes


def test_vertex_normals_are_the_add_at_sums_bit_for_bit(ict):
    points, triangles, shapes = ict
    for deltas in shapes[:5]:
        moved = points + deltas
        assert vertex_normals(moved, triangles).tobytes() == \
            _add_at_normals(moved, triangles).tobytes()
    a, b, c = (points[triangles[:, k]] for k in range(3))
    assert face_normals(points, triangles).tobytes() == np.cross(b - a, c - a).tobytes()


def test_morph_normals_are_the_whole_mesh_difference_bit_for_bit(ict):
    points, triangles, shapes = ict
    normals = _MorphNormals(points, triangles)
    base = _add_at_normals(points, triangles)
    moving = [int(np.count_nonzero(d.any(axis=1))) for d in shapes]
    local = int(np.argmin(moving))  # a shape that moves a small part of the face
    dense = np.ones_like(points) * 1e-3
    one = np.zeros_like(points)
    one[100] = (0.0, 0.5, 0.0)
    for deltas in (shapes[local], shapes[0], dense, one):
        want = _add_at_normals(points + deltas, triangles) - base
        assert normals(deltas).tobytes() == want.tobytes()
    assert moving[local] < len(points) // 4
    assert not normals(np.zeros_like(points)).any()
    # only the ring of the moved vertex can change
    changed = np.flatnonzero(normals(one).any(axis=1))
    ring = np.unique(triangles[(triangles == 100).any(axis=1)])
    assert len(changed) and set(changed) <= set(ring)


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_big_views_staged_in_a_temp_file_write_the_same_bytes(tmp_path, monkeypatch, suffix):
    """Staged bufferViews from 64 KiB on wait in an unlinked temp file, not in memory: the file
    is the same as with every view in memory, and nothing is left beside it."""
    from fmc_pipeline.io import gltf, write_face

    asset = read_face(SAMPLE)
    assert asset.mesh.vertex_count * 12 > gltf._SPILL_FROM  # a dense morph target spills
    spilled, kept = tmp_path / "spilled", tmp_path / "kept"
    spilled.mkdir()
    kept.mkdir()
    files = write_face(spilled / f"face{suffix}", asset, {})
    monkeypatch.setattr(gltf, "_SPILL_FROM", 1 << 40)
    write_face(kept / f"face{suffix}", asset, {})
    assert sorted(p.name for p in spilled.iterdir()) == sorted(p.name for p in files)
    for path in files:
        assert path.read_bytes() == (kept / path.name).read_bytes()
