"""A USD asset of several meshes read whole (io/usd_read.py ``read_prims``) and written back
mesh by mesh (io/usd.py): real usd-core stages, UsdSkel's own BlendShapeQuery and the composed
stage's world transforms as the judges.

The stage below has three meshes: ``face`` (under a scaled, moved Xform, with shape ``smile``
that has an inbetween, and ``blink``), ``eye`` (under its own turned Xform, ``smile`` without
the inbetween) and ``hat`` (no shapes, at the root of the asset).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, Vt

from fmc_pipeline import budgets
from fmc_pipeline.errors import AssetError
from fmc_pipeline.io import ReadOptions, read_face, write_face
from fmc_pipeline.io.trust import allowed_roots
from fmc_pipeline.io.usd_read import (
    LANDMARK_FDPS_ATTR,
    LANDMARK_INDICES_ATTR,
    UsdAvatarDocument,
    UsdDocument,
    evaluate_blendshapes,
)
from fmc_pipeline.model import BlendShape, FaceAsset

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_usd import usdskel_points, validation_errors  # noqa: E402  (UsdSkel's own oracle)

RNG = np.random.default_rng(9)


def _grid(n: int = 4) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float))
    points = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], axis=1)
    quads = [[r * n + c, r * n + c + 1, (r + 1) * n + c + 1, (r + 1) * n + c]
             for r in range(n - 1) for c in range(n - 1)]
    return points, np.array(quads)


def _mesh(stage, path, points, quads) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray([4] * len(quads)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(quads.reshape(-1).astype(np.int32)))
    return mesh


def _shapes(stage, mesh: UsdGeom.Mesh, skeleton, shapes: dict[str, tuple]) -> None:
    paths = []
    for name, (offsets, inbetween) in shapes.items():
        shape = UsdSkel.BlendShape.Define(stage, mesh.GetPath().AppendChild(name))
        shape.CreateOffsetsAttr(Vt.Vec3fArray.FromNumpy(offsets.astype(np.float32)))
        if inbetween is not None:
            half = shape.CreateInbetween("half")
            half.SetOffsets(Vt.Vec3fArray.FromNumpy(inbetween.astype(np.float32)))
            half.SetWeight(0.5)
        paths.append(shape.GetPath())
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skeleton.GetPath()])
    binding.CreateBlendShapesAttr(Vt.TokenArray(list(shapes)))
    binding.CreateBlendShapeTargetsRel().SetTargets(paths)


def three_meshes(path: Path, *, landmarks_twice: bool = False) -> Path:
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    root = UsdSkel.Root.Define(stage, "/Asset")
    stage.SetDefaultPrim(root.GetPrim())
    skeleton = UsdSkel.Skeleton.Define(stage, "/Asset/Skel")
    anim = UsdSkel.Animation.Define(stage, "/Asset/Skel/Anim")
    anim.CreateBlendShapesAttr(Vt.TokenArray(["smile", "blink"]))
    anim.CreateBlendShapeWeightsAttr(Vt.FloatArray([0.25, 0.0]))
    UsdSkel.BindingAPI.Apply(skeleton.GetPrim()).CreateAnimationSourceRel().SetTargets(
        [anim.GetPath()])
    points, quads = _grid()
    head = UsdGeom.Xform.Define(stage, "/Asset/Head")
    head.AddTranslateOp().Set(Gf.Vec3d(10, 20, 30))
    head.AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
    face = _mesh(stage, "/Asset/Head/face", points, quads)
    smile = RNG.normal(size=points.shape)
    _shapes(stage, face, skeleton, {"smile": (smile, 0.3 * smile + 0.1),
                                    "blink": (RNG.normal(size=points.shape), None)})
    face.GetPrim().CreateAttribute(LANDMARK_FDPS_ATTR, Sdf.ValueTypeNames.StringArray,
                                   True).Set(["2.1", "9.3"])
    face.GetPrim().CreateAttribute(LANDMARK_INDICES_ATTR, Sdf.ValueTypeNames.IntArray,
                                   True).Set([5, 0])
    eyes = UsdGeom.Xform.Define(stage, "/Asset/Head/Eyes")
    eyes.AddRotateYOp().Set(30.0)
    eye = _mesh(stage, "/Asset/Head/Eyes/eye", points * 0.5 + [0, 0, 1], quads)
    _shapes(stage, eye, skeleton, {"smile": (RNG.normal(size=points.shape), None)})
    UsdGeom.PrimvarsAPI(eye).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                      UsdGeom.Tokens.vertex).Set(Vt.Vec2fArray.FromNumpy(
                          points[:, :2].astype(np.float32)))
    if landmarks_twice:
        eye.GetPrim().CreateAttribute(LANDMARK_FDPS_ATTR, Sdf.ValueTypeNames.StringArray,
                                      True).Set(["2.1"])
        eye.GetPrim().CreateAttribute(LANDMARK_INDICES_ATTR, Sdf.ValueTypeNames.IntArray,
                                      True).Set([1])
    _mesh(stage, "/Asset/hat", points + [0, 0, 5], quads)
    guide = _mesh(stage, "/Asset/guide", points, quads)
    UsdGeom.Imageable(guide).CreatePurposeAttr(UsdGeom.Tokens.guide)
    _mesh(stage, "/Elsewhere/ground", points, quads)  # outside the defaultPrim
    stage.GetRootLayer().Save()
    return path


def _world(stage: Usd.Stage, mesh_path: str, points: np.ndarray) -> np.ndarray:
    matrix = np.array(UsdGeom.Xformable(stage.GetPrimAtPath(mesh_path))
                      .ComputeLocalToWorldTransform(Usd.TimeCode.Default()))
    return points @ matrix[:3, :3] + matrix[3, :3]


MESHES = ["/Asset/Head/face", "/Asset/Head/Eyes/eye", "/Asset/hat"]


@pytest.fixture()
def asset_file(tmp_path) -> Path:
    return three_meshes(tmp_path / "asset.usda")


def test_the_asset_is_every_rendered_mesh_under_the_default_prim_in_world_space(asset_file):
    asset = read_face(asset_file)
    document = asset.document
    assert isinstance(document, UsdAvatarDocument)
    assert [p.mesh_path for p in document.parts] == MESHES  # no guide, nothing elsewhere
    assert [name for name, _ in document.mesh_pieces()] == ["face", "eye", "hat"]
    assert asset.mesh.vertex_count == 48 and len(asset.mesh.face_vertex_counts) == 27
    stage = Usd.Stage.Open(str(asset_file))
    for (name, vertices), mesh_path in zip(document.mesh_pieces(), MESHES):
        local = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path)).GetPointsAttr().Get())
        np.testing.assert_allclose(asset.mesh.points[vertices], _world(stage, mesh_path, local),
                                   atol=1e-12)
        np.testing.assert_array_equal(asset.mesh.groups[name], vertices)
        np.testing.assert_array_equal(asset.mesh.groups[mesh_path], vertices)
    # the stage's units: the face is in its world space, which units.py maps from
    assert asset.metadata["units"] == {"meters_per_unit": 0.01, "up_axis": "Z"}
    np.testing.assert_array_equal(document.local_to_world, np.eye(4))
    assert asset.metadata["landmarks"] == {"2.1": 5, "9.3": 0}
    assert asset.metadata["default_weights"] == {"smile": 0.25, "blink": 0.0}


def test_every_mesh_evaluates_as_usdskel_evaluates_it(asset_file):
    """A shape some meshes lack is zero there; an inbetween only the face has leaves the eye's
    smile linear, as UsdSkel evaluates the eye without it: per mesh, at weights inside and
    outside [0, 1], the face's points equal UsdSkel's own, in world space."""
    asset = read_face(asset_file)
    stage = Usd.Stage.Open(str(asset_file))
    assert [s.name for s in asset.blendshapes] == ["smile", "blink"]
    for weights in ({"smile": 0.5}, {"smile": 0.2, "blink": 1.0}, {"smile": 1.6},
                    {"smile": -0.4, "blink": 0.7}):
        points = evaluate_blendshapes(asset, weights)
        for (_, vertices), mesh_path in zip(asset.document.mesh_pieces(), MESHES):
            prim = stage.GetPrimAtPath(mesh_path)
            if not prim.HasAPI(UsdSkel.BindingAPI):
                np.testing.assert_allclose(points[vertices], asset.mesh.points[vertices])
                continue
            names = list(UsdSkel.BindingAPI(prim).GetBlendShapesAttr().Get())
            expected = usdskel_points(stage, mesh_path,
                                      {k: v for k, v in weights.items() if k in names})
            np.testing.assert_allclose(points[vertices], _world(stage, mesh_path, expected),
                                       atol=1e-5, err_msg=f"{mesh_path} {weights}")
    blink = dict((s.name, s) for s in asset.blendshapes)["blink"]
    assert not blink.deltas[16:].any() and blink.deltas[:16].any()


def test_a_named_mesh_or_a_single_mesh_is_read_as_before(asset_file, tmp_path):
    one = read_face(asset_file, ReadOptions(mesh="eye"))
    assert isinstance(one.document, UsdDocument) and one.mesh.vertex_count == 16
    stage = Usd.Stage.Open(str(asset_file))
    local = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(MESHES[1])).GetPointsAttr().Get())
    np.testing.assert_array_equal(one.mesh.points, local)  # local space, the xform kept
    two = read_face(asset_file, ReadOptions(mesh=["hat", "/Asset/Head/face"]))
    assert [p.mesh_path for p in two.document.parts] == ["/Asset/hat", MESHES[0]]
    with pytest.raises(AssetError, match="named twice"):
        read_face(asset_file, ReadOptions(mesh=["hat", "/Asset/hat"]))


def test_a_feature_point_on_two_meshes_is_refused(tmp_path):
    path = three_meshes(tmp_path / "twice.usda", landmarks_twice=True)
    with pytest.raises(AssetError) as error:
        read_face(path)
    assert str(error.value).startswith(f"{path}: /Asset/Head/Eyes/eye.{LANDMARK_FDPS_ATTR}:")
    assert "feature point 2.1 is on two meshes" in str(error.value)


def test_the_budgets_count_the_whole_asset(asset_file):
    """Each mesh (16 points) is within a 40-vertex budget, the three together are not."""
    with budgets.using(dataclasses.replace(budgets.Budgets(), vertices=40)):
        assert read_face(asset_file, ReadOptions(mesh="face")).mesh.vertex_count == 16
        with pytest.raises(AssetError) as error:
            read_face(asset_file)
    assert str(error.value) == (f"{asset_file}: vertices: 48 exceeds the vertices limit of 40 "
                                "(raise it with --limit vertices=N if the input is trusted)")


def _cloned(asset: FaceAsset) -> FaceAsset:
    """As the pipeline leaves a target: the face's shapes replaced and one more, which moves
    the face and the eye but not the hat."""
    n = asset.mesh.vertex_count
    moved = RNG.normal(size=(n, 3))
    moved[32:] = 0.0
    shapes = (*asset.blendshapes[:1], BlendShape("jawOpen", moved))
    return FaceAsset(asset.mesh, shapes, asset.path, asset.format, asset.document,
                     asset.metadata)


def test_standalone_output_writes_every_mesh_in_its_own_space_and_place(asset_file, tmp_path):
    asset = _cloned(read_face(asset_file))
    out = tmp_path / "out.usda"
    write_face(out, asset)
    stage = Usd.Stage.Open(str(out))
    assert not validation_errors(stage)
    assert UsdGeom.GetStageMetersPerUnit(stage) == 0.01 and UsdGeom.GetStageUpAxis(stage) == "Z"
    meshes = {p.GetName(): p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)}
    assert sorted(meshes) == ["eye", "face", "hat"]
    # the eye keeps its UVs; the hat, which no shape moves, gets no shapes
    assert UsdGeom.PrimvarsAPI(meshes["eye"]).HasPrimvar("st")
    assert not meshes["hat"].HasAPI(UsdSkel.BindingAPI)
    back = read_face(out)
    assert [n for n, _ in back.document.mesh_pieces()] == ["face", "eye", "hat"]
    np.testing.assert_allclose(back.mesh.points, asset.mesh.points, atol=1e-5)
    for shape in asset.blendshapes:
        again = dict((s.name, s) for s in back.blendshapes)[shape.name]
        np.testing.assert_allclose(again.deltas, shape.deltas, atol=1e-5, err_msg=shape.name)
    # each mesh in its own space: the eye's points as authored, under its turned transform
    source = Usd.Stage.Open(str(asset_file))
    np.testing.assert_allclose(
        np.array(UsdGeom.Mesh(meshes["eye"]).GetPointsAttr().Get()),
        np.array(UsdGeom.Mesh(source.GetPrimAtPath(MESHES[1])).GetPointsAttr().Get()),
        atol=1e-6)
    # the glTF output: every mesh its own node, in metres and Y-up, where the stage puts it
    glb = tmp_path / "out.glb"
    write_face(glb, asset)
    gltf = read_face(glb)
    assert [n for n, _ in gltf.document.mesh_pieces()] == ["face", "eye", "hat"]
    expected = asset.mesh.points * 0.01 @ np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0.0]])
    np.testing.assert_allclose(gltf.mesh.points, expected, atol=1e-7)


def test_layer_output_writes_over_every_mesh_and_shares_one_skeleton(asset_file, tmp_path):
    asset = _cloned(read_face(asset_file))
    out = tmp_path / "layer.usda"
    write_face(out, asset, {"mode": "layer"})
    with allowed_roots([tmp_path]):
        back = read_face(out)
    stage = Usd.Stage.Open(str(out))
    assert not validation_errors(stage)
    for shape in asset.blendshapes:
        again = dict((s.name, s) for s in back.blendshapes)[shape.name]
        np.testing.assert_allclose(again.deltas, shape.deltas, atol=1e-5, err_msg=shape.name)
    skeletons = set()
    for mesh_path in MESHES[:2]:
        binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh_path))
        assert list(binding.GetBlendShapesAttr().Get()) == ["smile", "jawOpen"], mesh_path
        skeletons.add(binding.GetInheritedSkeleton().GetPath())
    assert skeletons == {Sdf.Path("/Asset/Skel")}
    hat = stage.GetPrimAtPath("/Asset/hat")
    assert not hat.HasAPI(UsdSkel.BindingAPI)  # static: left as it was
    layer = Sdf.Layer.FindOrOpen(str(out))
    assert layer.GetPrimAtPath("/Asset/hat") is None
    # the face's smile is unchanged: it keeps its prim (and inbetween); the blink is dropped
    face = UsdSkel.BindingAPI(stage.GetPrimAtPath(MESHES[0]))
    assert Sdf.Path(f"{MESHES[0]}/smile") in face.GetBlendShapeTargetsRel().GetTargets()
    assert layer.GetPrimAtPath(f"{MESHES[0]}/smile") is None
