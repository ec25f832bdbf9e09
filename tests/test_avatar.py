"""Whole avatars: a glTF target of several meshes with roles (static, follow, rigid), names
renamed to the target's convention, and every mesh written back with one consistent target list.

The target is the MediaPipe face (its own mesh) plus a hat above it (static), two brow strips
floating 1 mm off the skin (follow) and a target shape of its own named ``eyeBlinkLeft``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from fmc_pipeline.config import load_config
from fmc_pipeline.errors import ConfigError
from fmc_pipeline.geometry import vertex_normals
from fmc_pipeline.io import ReadOptions, read_face, write_face
from fmc_pipeline.model import BlendShape, FaceAsset, Mesh
from fmc_pipeline.names import preset_name, renames
from fmc_pipeline.pipeline import run

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "configs" / "sample"
SHAPES = ["jawOpen", "eyeBlink_L"]
BROW_VERTICES = [70, 63, 105, 66, 107, 336, 296, 334, 293, 300]  # MediaPipe's brow line


def _box(centre, size) -> tuple[np.ndarray, np.ndarray]:
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return (corners - 0.5) * size + centre, faces


def build_avatar(folder: Path) -> Path:
    face = read_face(SAMPLE / "mediapipe_face.obj").mesh
    points, triangles = face.points, face.triangles()
    top = points[np.argmax(points[:, 1])]
    hat_points, hat_faces = _box(top + [0.0, 2.0, 0.0], [12.0, 3.0, 12.0])
    normals = vertex_normals(points, triangles)
    brow = points[BROW_VERTICES] + 0.1 * normals[BROW_VERTICES]
    brow_points = np.vstack([brow, brow + [0.0, 0.2, 0.0]])
    n = len(BROW_VERTICES)
    brow_faces = np.array([[k, k + 1, n + k] for k in range(n - 1) if k != 4]
                          + [[k + 1, n + k + 1, n + k] for k in range(n - 1) if k != 4])
    all_points = np.vstack([points, hat_points, brow_points])
    hat_start, brow_start = len(points), len(points) + len(hat_points)
    all_faces = np.vstack([triangles, hat_faces + hat_start, brow_faces + brow_start])
    mesh = Mesh(all_points, np.full(len(all_faces), 3), all_faces.ravel(), name="face")
    own_blink = np.zeros_like(all_points)
    own_blink[:hat_start] = 0.05  # the asset's old blink, to be replaced by the clone
    pieces = [("face", np.arange(hat_start)), ("hat", np.arange(hat_start, brow_start)),
              ("brows", np.arange(brow_start, len(all_points)))]
    path = folder / "avatar.glb"
    write_face(path, FaceAsset(mesh, (BlendShape("eyeBlinkLeft", own_blink),)),
               {"pieces": pieces})
    return path


def write_config(folder: Path, **changes) -> Path:
    config = {"version": 1,
              "source": {"path": str(SAMPLE / "ict_face.glb"),
                         "landmarks": str(SAMPLE / "ict_face.landmarks.json"),
                         "include": SHAPES},
              "target": {"path": "avatar.glb",
                         "landmarks": str(SAMPLE / "mediapipe_face.landmarks.json")},
              "parts": [{"name": "eyes", "source": ["9409:12549"]},
                        {"name": "hat", "target": ["hat"], "role": "static"},
                        {"name": "brows", "target": ["brows"], "role": "follow"}],
              "names": {"preset": "arkit"},
              "outputs": [{"path": "out/avatar.glb"}]}
    config.update(changes)
    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


@pytest.fixture(scope="module")
def avatar_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("avatar")
    build_avatar(folder)
    report = run(load_config(write_config(folder, outputs=[{"path": "out/avatar.glb"},
                                                           {"path": "out/avatar.usda"}])))
    return folder, report, read_face(folder / "out" / "avatar.glb")


def test_static_parts_stay_exactly_still_and_the_rest_moves(avatar_run):
    folder, report, out = avatar_run
    hat = out.mesh.groups["hat"]
    shapes = {s.name: s.deltas for s in out.blendshapes}
    assert sorted(shapes) == ["eyeBlinkLeft", "jawOpen"]
    for name, deltas in shapes.items():
        assert np.abs(deltas[hat]).max() == 0.0, name
        assert np.abs(deltas[out.mesh.groups["face"]]).max() > 0.1, name  # > 1 mm: moves
    assert report["parts"]["hat"] == {"role": "static", "vertices": 8}


def test_without_roles_the_hat_is_deformed_by_the_clone(tmp_path):
    """The failure the roles exist for: cloned as skin, the hat moves with jawOpen (role
    defaults from the geometry off: tests/test_mesh_roles.py has them on)."""
    build_avatar(tmp_path)
    config = write_config(tmp_path, parts=[{"name": "eyes", "source": ["9409:12549"]}],
                          names=None)
    config_text = yaml.safe_load(config.read_text())
    config_text.pop("names")
    config_text["target"]["auto_roles"] = False
    config.write_text(yaml.safe_dump(config_text))
    run(load_config(config))
    out = read_face(tmp_path / "out" / "avatar.glb")
    jaw = {s.name: s.deltas for s in out.blendshapes}["jawOpen"]
    assert np.abs(jaw[out.mesh.groups["hat"]]).max() > 0.0


def test_followers_ride_the_skin_under_them(avatar_run):
    _, _, out = avatar_run
    face = read_face(SAMPLE / "mediapipe_face.obj").mesh
    brows = out.mesh.groups["brows"][:len(BROW_VERTICES)]  # the strip's lower edge
    for shape in out.blendshapes:
        # 1 mm off a vertex, the closest skin point is (almost) that vertex: it moves as it does
        skin = shape.deltas[BROW_VERTICES]
        np.testing.assert_allclose(shape.deltas[brows], skin, rtol=0,
                                   atol=0.05 * np.abs(skin).max() + 1e-6, err_msg=shape.name)
    blink = {s.name: s.deltas for s in out.blendshapes}["eyeBlinkLeft"]
    assert np.abs(blink[out.mesh.groups["brows"]]).max() > 0.0
    assert face.vertex_count == len(out.mesh.groups["face"])


def test_names_preset_renames_and_replaces_the_targets_own_shape(avatar_run):
    folder, report, out = avatar_run
    assert report["renamed"] == {"eyeBlink_L": "eyeBlinkLeft"}
    assert report["replaced_target_blendshapes"] == ["eyeBlinkLeft"]
    assert report["blendshapes"] == ["eyeBlinkLeft", "jawOpen"]  # the source's order
    blink = {s.name: s for s in out.blendshapes}["eyeBlinkLeft"]
    assert blink.metadata["source_shape"] == "eyeBlink_L"
    assert not np.allclose(blink.deltas[:10], 0.05)  # the clone, not the asset's old blink


def test_every_mesh_is_written_with_one_consistent_target_list(avatar_run):
    folder, _, _ = avatar_run
    glb = (folder / "out" / "avatar.glb").read_bytes()
    length = int.from_bytes(glb[12:16], "little")
    document = json.loads(glb[20:20 + length])
    lists = {m["name"]: m.get("extras", {}).get("targetNames") for m in document["meshes"]}
    assert set(lists) == {"face", "hat", "brows"}
    assert all(names == ["eyeBlinkLeft", "jawOpen"] for names in lists.values()), lists
    # and each mesh is read on its own, by name, with its own deltas
    hat = read_face(folder / "out" / "avatar.glb", ReadOptions(mesh="hat"))
    assert all(not s.deltas.any() for s in hat.blendshapes)


def test_the_usd_output_writes_every_mesh_each_with_its_own_shape_set(avatar_run):
    """One prim per glTF mesh, at the GLB's place; the face and the brows each carry the whole
    shape list (bound to one shared Skel/Anim), the static hat none; read back mesh by mesh,
    every mesh moves exactly as in the GLB."""
    from pxr import Usd, UsdGeom, UsdSkel

    folder, _, out = avatar_run
    stage = Usd.Stage.Open(str(folder / "out" / "avatar.usda"))
    meshes = {p.GetName(): p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)}
    assert set(meshes) == {"face", "hat", "brows"}
    lists = {name: list(UsdSkel.BindingAPI(p).GetBlendShapesAttr().Get() or [])
             for name, p in meshes.items()}
    assert lists == {"face": ["eyeBlinkLeft", "jawOpen"], "brows": ["eyeBlinkLeft", "jawOpen"],
                     "hat": []}
    assert not meshes["hat"].HasAPI(UsdSkel.BindingAPI)
    skeletons = {str(UsdSkel.BindingAPI(meshes[n]).GetInheritedSkeleton().GetPath())
                 for n in ("face", "brows")}
    assert len(skeletons) == 1
    animations = [p for p in stage.Traverse() if p.IsA(UsdSkel.Animation)]
    assert len(animations) == 1
    assert list(UsdSkel.Animation(animations[0]).GetBlendShapesAttr().Get()) == lists["face"]
    glb = {s.name: s.deltas for s in out.blendshapes}
    for name in ("face", "hat", "brows"):
        part = read_face(folder / "out" / "avatar.usda", ReadOptions(mesh=f"/Face/{name}"))
        vertices = out.mesh.groups[name]
        np.testing.assert_allclose(part.mesh.points, out.mesh.points[vertices], rtol=0,
                                   atol=1e-5)
        shapes = {s.name: s.deltas for s in part.blendshapes}
        assert sorted(shapes) == sorted(lists[name])
        for shape, deltas in shapes.items():
            np.testing.assert_allclose(deltas, glb[shape][vertices], rtol=0, atol=1e-5)
    face = read_face(folder / "out" / "avatar.usda", ReadOptions(mesh="/Face/face"))
    assert len(face.metadata["landmarks"]) > 20  # the feature points go on the skin mesh


def test_presets_spell_the_common_conventions():
    assert preset_name("eyeBlink_L", "arkit") == "eyeBlinkLeft"
    assert preset_name("mouthSmile_R", "arkit") == "mouthSmileRight"
    assert preset_name("jawOpen", "arkit") == "jawOpen"
    assert preset_name("eyeBlinkLeft", "lr_suffix") == "eyeBlink_L"
    assert preset_name("jawOpen", "mpeg4") == "open_jaw"
    assert preset_name("eyeBlink_R", "mpeg4") == "close_t_r_eyelid"
    assert preset_name("mouthFunnel", "mpeg4") == "mouthFunnel"
    assert renames(["a_L", "b"], "arkit", {"b": "c"}) == {"a_L": "aLeft", "b": "c"}
    with pytest.raises(ValueError, match="'a_L' and 'aLeft' would both be called 'aLeft'"):
        renames(["a_L", "aLeft"], "arkit")


def test_a_name_clash_or_an_unknown_rename_is_a_config_error(tmp_path):
    build_avatar(tmp_path)
    config = write_config(tmp_path, names={"map": {"jawOpen": "eyeBlinkLeft"},
                                           "preset": "arkit"})
    with pytest.raises(ConfigError, match=r"names\.map.*would both be called 'eyeBlinkLeft'"):
        run(load_config(config))
    config = write_config(tmp_path, names={"map": {"mouthClose": "x"}})
    with pytest.raises(ConfigError, match=r"names\.map.*'mouthClose' is not a shape"):
        run(load_config(config))


def test_a_rigid_part_needs_a_source_and_the_others_none(tmp_path):
    build_avatar(tmp_path)
    config = write_config(tmp_path, parts=[{"name": "hat"}])
    with pytest.raises(ConfigError, match=r"parts\[0\].*a rigid part needs `source`"):
        load_config(config)
    config = write_config(tmp_path, parts=[{"name": "hat", "source": ["9409:12549"],
                                            "target": ["hat"], "role": "static"}])
    with pytest.raises(ConfigError, match=r"parts\[0\]\.source.*a static part takes no motion"):
        load_config(config)


def test_evaluate_compares_the_meshes_the_config_chose(avatar_run, tmp_path, capsys):
    """A reference holding the whole avatar is read with the config's target.mesh, so a face-only
    config is scored on the face (it used to count every mesh's vertices and refuse)."""
    from fmc_pipeline.cli import main

    folder, _, _ = avatar_run
    build_avatar(tmp_path)
    config = write_config(tmp_path, parts=[{"name": "eyes", "source": ["9409:12549"]}],
                          target={"path": "avatar.glb", "mesh": ["face"],
                                  "landmarks": str(SAMPLE / "mediapipe_face.landmarks.json")})
    reference = folder / "out" / "avatar.glb"
    assert main(["evaluate", str(config), "--reference", str(reference), "--json",
                 str(tmp_path / "scores.json")]) == 0
    scores = json.loads((tmp_path / "scores.json").read_text())
    assert scores["shapes_scored"] == 2  # eyeBlinkLeft under its ARKit name, and jawOpen
    # stretch per part and closure per opening, the clone beside the reference: the reference
    # is the avatar run's own output, cloned the same way, so they agree
    blink = scores["avatar"]["eyeBlinkLeft"]
    assert set(blink["stretch"]) == {"face", "face/0"}
    assert blink["stretch"]["face"] == pytest.approx(blink["stretch_reference"]["face"], rel=1e-4)
    assert blink["closure"]["eye_left"] == pytest.approx(blink["closure_reference"]["eye_left"],
                                                         abs=1e-4)
    assert blink["closure"]["eye_left"] < 0.5 and blink["closure"]["eye_right"] > 0.9
    # --mesh overrides: the hat alone has another vertex count, refused by name
    assert main(["evaluate", str(config), "--reference", str(reference), "--mesh", "hat"]) == 2
    assert "has 8 vertices, the target 468" in capsys.readouterr().err
