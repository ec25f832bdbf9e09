"""A whole avatar as one USD stage (benchmarks/multimesh.py ``build_usd_avatar``: ICT's parts
in centimetres under a SkelRoot 1.6 m up, the eyes under their own Xform, each mesh with its own
jawOpen, the hat with none) run end to end: every mesh read, cloned by its role and written to
GLB, a standalone USD and a USD layer over the asset.

The same avatar as glTF is the known answer: the USD run must clone exactly what the glTF run
clones (the clone is the same up to units). The source's left eye turns on eyeLookOut_L
(``write_turning_source``), so the rigid eye has something to follow. The same avatar as an
OBJ of one object per part gets the same roles and the same clone.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from pxr import Usd, UsdGeom, UsdSkel

from benchmarks.multimesh import (
    CENTIMETRE,
    EYE_TURN,
    build_obj_avatar,
    build_usd_avatar,
    write_config,
    write_turning_source,
)
from fmc_pipeline.cloning.rigid import fit_rigid
from fmc_pipeline.config import load_config
from fmc_pipeline.io import read_face
from fmc_pipeline.io.trust import allowed_roots
from fmc_pipeline.landmarks import load_landmarks
from fmc_pipeline.pipeline import run

OUTPUTS = ("out/avatar.glb", "out/avatar.usda", "out/layer.usda")
MESHES = ["skin", "eyeLeft", "eyeRight", "teeth", "occlusion", "hat"]


def _config(folder: Path, built: dict, source: Path, *, geometry: bool = False) -> Path:
    config = write_config(folder, built, outputs=OUTPUTS, source=source)
    document = yaml.safe_load(config.read_text())
    document["outputs"][2]["options"] = {"mode": "layer"}
    if geometry:  # no target parts: the roles come from the geometry
        document["parts"] = [{"name": "eyes", "source": ["9409:12549"]}]
    config.write_text(yaml.safe_dump(document))
    return config


def _shapes(path: Path) -> dict[str, np.ndarray]:
    with allowed_roots([path.parent.parent]):  # the layer sublayers ../avatar.usda
        return {s.name: s.deltas for s in read_face(path).blendshapes}


@pytest.fixture(scope="module")
def usd_runs(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("usd_avatar")
    built = build_usd_avatar(folder)
    source = write_turning_source(folder)
    runs = {"built": built, "folder": folder}
    runs["report"] = run(load_config(_config(folder, built, source)))
    runs["out"] = {name: folder / name for name in OUTPUTS}
    # the same avatar as glTF, the same run: the known answer
    runs["gltf_report"] = run(load_config(write_config(
        folder, {k: v for k, v in built.items() if k != "usd"}, outputs=("out/gltf.glb",),
        source=source)))
    geometry = tmp_path_factory.mktemp("usd_avatar_roles")
    built_g = build_usd_avatar(geometry)
    runs["geometry_report"] = run(load_config(_config(geometry, built_g, source,
                                                      geometry=True)))
    runs["geometry_out"] = geometry / "out" / "avatar.glb"
    obj = tmp_path_factory.mktemp("obj_avatar")
    built_o = build_obj_avatar(obj)
    config = _config(obj, built_o, source, geometry=True)
    document = yaml.safe_load(config.read_text())
    document["outputs"] = document["outputs"][:2]  # no layer: the target is no USD
    config.write_text(yaml.safe_dump(document))
    runs["obj_report"] = run(load_config(config))
    runs["obj_out"] = {name: obj / name for name in OUTPUTS[:2]}
    return runs


def test_every_mesh_is_read_cloned_and_written(usd_runs):
    report = usd_runs["report"]
    assert list(report["mesh_roles"]) == MESHES
    assert report["replaced_target_blendshapes"] == ["jawOpen"]
    glb = read_face(usd_runs["out"]["out/avatar.glb"])
    assert [name for name, _ in glb.document.mesh_pieces()] == MESHES
    for name in ("out/avatar.usda", "out/layer.usda"):
        stage = Usd.Stage.Open(str(usd_runs["out"][name]))
        meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
        assert [p.GetName() for p in meshes] == MESHES, name
        lists = {p.GetName(): sorted(UsdSkel.BindingAPI(p).GetBlendShapesAttr().Get() or [])
                 for p in meshes}
        # one consistent list per mesh: all the run's shapes, or none (the static hat)
        assert all(shapes in ([], sorted(report["blendshapes"])) for shapes in lists.values())
        assert lists["hat"] == [] and lists["skin"] == lists["eyeLeft"] == lists["teeth"] \
            == sorted(report["blendshapes"]), name
    # every mesh carries its own feature points (the pupils on the eyes): they read back whole
    marks = dict(load_landmarks(usd_runs["built"]["landmarks"]).points)
    for name in ("out/avatar.usda", "out/layer.usda"):
        with allowed_roots([usd_runs["folder"]]):
            assert read_face(usd_runs["out"][name]).metadata["landmarks"] == marks, name
    # the layer writes over every mesh that had shapes (the right eye had its own jawOpen);
    # the standalone stage gives none to a mesh no shape moves
    layer = Usd.Stage.Open(str(usd_runs["out"]["out/layer.usda"]))
    assert sorted(UsdSkel.BindingAPI(layer.GetPrimAtPath("/Avatar/Eyes/eyeRight"))
                  .GetBlendShapesAttr().Get()) == sorted(report["blendshapes"])


def test_the_usd_avatar_clones_exactly_what_the_gltf_avatar_clones(usd_runs):
    """Same parts, same roles, the USD in centimetres and the glTF in metres: every output of
    the USD run holds the glTF run's deltas (scaled), every mesh, to float32."""
    answer = {s.name: s.deltas for s in read_face(usd_runs["folder"] / "out" / "gltf.glb")
              .blendshapes}
    for name, path in usd_runs["out"].items():
        shapes = _shapes(path)
        scale = 1.0 if name.endswith(".glb") else CENTIMETRE  # the USD stages are in cm
        assert sorted(shapes) == sorted(answer), name
        for shape, deltas in answer.items():
            np.testing.assert_allclose(shapes[shape] * scale, deltas, rtol=0, atol=2e-7,
                                       err_msg=f"{name} {shape}")


def test_the_skin_is_cloned_the_hat_stays_exactly_still_and_the_eye_turns(usd_runs):
    glb = read_face(usd_runs["out"]["out/avatar.glb"])
    meshes = dict(glb.document.mesh_pieces())
    shapes = {s.name: s.deltas for s in glb.blendshapes}
    motion = {name: {s: float(np.linalg.norm(d[v], axis=1).max()) for s, d in shapes.items()}
              for name, v in meshes.items()}
    assert motion["skin"]["jawOpen"] > 0.01 and motion["skin"]["eyeBlink_L"] > 0.003
    assert all(m == 0.0 for m in motion["hat"].values())  # exactly
    assert motion["teeth"]["jawOpen"] > 0.005 and motion["eyeRight"]["eyeLookOut_L"] == 0.0
    # the left eye turns rigidly with the source's, by the source's angle
    eye = glb.mesh.points[meshes["eyeLeft"]]
    moved = eye + shapes["eyeLookOut_L"][meshes["eyeLeft"]]
    matrix = fit_rigid(eye, moved)
    residual = np.abs(eye @ matrix[:3, :3].T + matrix[:3, 3] - moved).max()
    assert residual < 1e-3 * np.ptp(eye, axis=0).max()  # rigid (the source's turn, conjugated)
    angle = np.degrees(np.arccos((np.trace(matrix[:3, :3]) - 1) / 2))
    assert abs(angle - EYE_TURN) < 0.5, angle


def test_the_geometry_gives_the_usd_avatar_the_hand_written_roles(usd_runs):
    roles = usd_runs["geometry_report"]["mesh_roles"]
    assert {name: entry["role"] for name, entry in roles.items()} == {
        "skin": "skin", "eyeLeft": "rigid", "eyeRight": "rigid", "teeth": "rigid",
        "occlusion": "follow", "hat": "static"}
    assert all(entry["from"] == "geometry" for entry in roles.values())
    by_config = {s.name: s.deltas for s in read_face(usd_runs["out"]["out/avatar.glb"])
                 .blendshapes}
    by_geometry = {s.name: s.deltas for s in read_face(usd_runs["geometry_out"]).blendshapes}
    for name, deltas in by_config.items():
        np.testing.assert_allclose(by_geometry[name], deltas, rtol=0, atol=1e-9, err_msg=name)


def test_an_obj_avatar_split_by_its_objects_gets_the_same_roles_and_clone(usd_runs):
    """OBJ objects are meshes as glTF nodes and USD prims are (ObjDocument.mesh_pieces): the
    roles from the geometry, the clone (the OBJ in centimetres, written so), and every mesh
    written to the GLB and the USD."""
    roles = usd_runs["obj_report"]["mesh_roles"]
    assert {name: entry["role"] for name, entry in roles.items()} == \
        {name: entry["role"] for name, entry in usd_runs["geometry_report"]["mesh_roles"]
         .items()}
    glb = read_face(usd_runs["obj_out"]["out/avatar.glb"])
    assert [name for name, _ in glb.document.mesh_pieces()] == MESHES
    answer = {s.name: s.deltas for s in read_face(usd_runs["geometry_out"]).blendshapes}
    for shape in glb.blendshapes:
        np.testing.assert_allclose(shape.deltas * CENTIMETRE, answer[shape.name], rtol=0,
                                   atol=2e-7, err_msg=shape.name)
    stage = Usd.Stage.Open(str(usd_runs["obj_out"]["out/avatar.usda"]))
    assert [p.GetName() for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)] == MESHES
