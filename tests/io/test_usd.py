"""USD adapter: OpenUSD's own UsdSkel blendshape tests as the reference, UsdSkel and
UsdValidation (real usd-core, no mocks) as the judges of what the writer produces.

The reader plus :func:`evaluate_blendshapes` must reproduce the points that OpenUSD's baking
wrote (``*.baked.usda``) at every time sample, with the weights of the files' SkelAnimations;
UsdSkel's own ``BlendShapeQuery`` is a second, independent oracle for every file.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

from fmc_pipeline.errors import AssetError, OutputError
from fmc_pipeline.io import ReadOptions, read_face, write_face
from fmc_pipeline.io.trust import allowed_roots
from fmc_pipeline.io.usd_read import (
    LANDMARK_FDPS_ATTR,
    LANDMARK_INDICES_ATTR,
    UsdDocument,
    evaluate_blendshapes,
)
from fmc_pipeline.landmarks import load_landmarks, write_landmarks
from fmc_pipeline.model import BlendShape, FaceAsset, Landmarks

REPO = Path(__file__).resolve().parents[2]
DATA = REPO.parent / "shared" / "data" / "usd-openusd-blendshapes"
SAMPLE = REPO / "configs" / "sample"
F32 = float(np.finfo(np.float32).eps)
CONFORMANCE = ["blendshapes", "blendshapesWithNormals", "imagingGL_blendshapes"]


def data_file(name: str) -> Path:
    path = DATA / name
    if not path.is_file():
        pytest.fail(f"{path} is missing (shared/data/usd-openusd-blendshapes, next to the repo)")
    return path


# ----------------------------------------------------------------------------------------------
# Oracles, straight on pxr


def animation_weights(stage: Usd.Stage, mesh_path: str, time) -> dict[str, float]:
    """The bound SkelAnimation's blendshape weights at ``time``, by name."""
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh_path))
    skeleton = binding.GetInheritedSkeleton()
    animation = UsdSkel.BindingAPI(skeleton.GetPrim()).GetInheritedAnimationSource()
    anim = UsdSkel.Animation(animation)
    names = [str(n) for n in anim.GetBlendShapesAttr().Get()]
    return dict(zip(names, map(float, anim.GetBlendShapeWeightsAttr().Get(time))))


def animation_times(stage: Usd.Stage, mesh_path: str) -> list[float]:
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh_path))
    skeleton = binding.GetInheritedSkeleton()
    animation = UsdSkel.BindingAPI(skeleton.GetPrim()).GetInheritedAnimationSource()
    return list(UsdSkel.Animation(animation).GetBlendShapeWeightsAttr().GetTimeSamples())


def usdskel_points(stage: Usd.Stage, mesh_path: str, weights: dict[str, float]) -> np.ndarray:
    """UsdSkel's own evaluation: BlendShapeQuery sub-shape weights, then ComputeDeformedPoints."""
    prim = stage.GetPrimAtPath(mesh_path)
    binding = UsdSkel.BindingAPI(prim)
    query = UsdSkel.BlendShapeQuery(binding)
    order = [str(n) for n in binding.GetBlendShapesAttr().Get()]
    unknown = set(weights) - set(order)
    assert not unknown, unknown
    sub_weights, shape_indices, sub_indices = query.ComputeSubShapeWeights(
        Vt.FloatArray([weights.get(name, 0.0) for name in order]))
    points = Vt.Vec3fArray(UsdGeom.Mesh(prim).GetPointsAttr().Get())
    assert query.ComputeDeformedPoints(sub_weights, shape_indices, sub_indices,
                                       query.ComputeBlendShapePointIndices(),
                                       query.ComputeSubShapePointOffsets(), points)
    return np.array(points, dtype=np.float64)


def validation_errors(stage: Usd.Stage) -> list[str]:
    context = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [f"{e.GetName()}: {e.GetMessage()}" for e in context.Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error]


def assert_f32_close(actual, expected, scale: float | None = None):
    expected = np.asarray(expected, dtype=np.float64)
    scale = scale if scale is not None else max(1.0, float(np.abs(expected).max()))
    np.testing.assert_allclose(actual, expected, rtol=0, atol=8 * F32 * scale)


# ----------------------------------------------------------------------------------------------
# Conformance: OpenUSD's UsdSkel blendshape tests


def test_the_conformance_folder_holds_the_files_these_tests_cover():
    found = sorted(p.stem for p in DATA.glob("*.usda") if not p.name.endswith(".baked.usda"))
    if not DATA.is_dir():
        pytest.fail(f"{DATA} is missing (shared/data/usd-openusd-blendshapes)")
    assert found == sorted(CONFORMANCE), "a new file in the folder needs a case here"


@pytest.mark.parametrize("name", CONFORMANCE)
def test_reader_and_evaluator_reproduce_usdskel_at_every_time_sample(name):
    path = data_file(f"{name}.usda")
    asset = read_face(path)
    stage = Usd.Stage.Open(str(path))
    mesh_path = asset.document.mesh_path
    assert mesh_path == "/TestPlane/Mesh"  # the one skinned mesh; GroundTruth is not
    baked_path = DATA / f"{name}.baked.usda"
    baked_stage = Usd.Stage.Open(str(baked_path)) if baked_path.is_file() else None
    baked = UsdGeom.Mesh(baked_stage.GetPrimAtPath(mesh_path)) if baked_stage else None
    times = animation_times(stage, mesh_path)
    if baked is not None:
        baked_times = baked.GetPointsAttr().GetTimeSamples()
        assert baked_times, baked_path
        times = sorted(set(times) | set(baked_times))
    assert len(times) >= 3
    neutral_normals = None
    if baked is not None and baked.GetNormalsAttr().GetTimeSamples():
        neutral_normals = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path))
                                   .GetNormalsAttr().Get(), dtype=np.float64)
    for time in times:
        weights = animation_weights(stage, mesh_path, time)
        if neutral_normals is None:
            points = evaluate_blendshapes(asset, weights)
        else:
            points, normals = evaluate_blendshapes(asset, weights, normals=neutral_normals)
            expected_normals = np.array(baked.GetNormalsAttr().Get(time), dtype=np.float64)
            assert_f32_close(normals, expected_normals, scale=1.0)
        assert_f32_close(points, usdskel_points(stage, mesh_path, weights))
        if baked is not None:
            assert_f32_close(points, baked.GetPointsAttr().Get(time))


def test_the_file_without_a_baked_twin_matches_its_ground_truth_mesh():
    """imagingGL_blendshapes.usda has no .baked.usda: its GroundTruth mesh (authored in a DCC to
    about 1e-5 of the plane's size, hence the looser bound) holds the expected points."""
    path = data_file("imagingGL_blendshapes.usda")
    asset = read_face(path)
    stage = Usd.Stage.Open(str(path))
    truth = UsdGeom.Mesh(stage.GetPrimAtPath("/GroundTruth/Mesh"))
    for time in truth.GetPointsAttr().GetTimeSamples():
        points = evaluate_blendshapes(asset, animation_weights(stage, "/TestPlane/Mesh", time))
        expected = np.array(truth.GetPointsAttr().Get(time), dtype=np.float64)
        np.testing.assert_allclose(points, expected, rtol=0, atol=1e-4)


def test_inbetweens_and_negative_weights_are_read_into_the_metadata():
    asset = read_face(data_file("blendshapes.usda"))
    shapes = {s.name: s for s in asset.blendshapes}
    assert list(shapes) == ["targetA", "targetB", "targetC", "targetD", "targetE", "targetF"]
    weights = {name: [ib["weight"] for ib in s.metadata.get("inbetweens", [])]
               for name, s in shapes.items()}
    assert weights["targetA"] == weights["targetB"] == []
    assert weights["targetC"] == [0.5, 1.5]
    assert weights["targetD"] == [0.5] and weights["targetE"] == [1.5]
    assert weights["targetF"] == [pytest.approx(-0.499)]
    inbetween = shapes["targetF"].metadata["inbetweens"][0]
    assert inbetween["name"] == "targetF_negative0point499"
    assert inbetween["offsets"].shape == (121, 3) and inbetween["normal_offsets"] is None
    # Evaluator rules: at an inbetween's weight the inbetween itself; between it and 0 a blend.
    assert_f32_close(evaluate_blendshapes([shapes["targetF"]], [-0.499]), inbetween["offsets"])
    assert_f32_close(evaluate_blendshapes([shapes["targetF"]], [-0.2495]),
                     0.5 * inbetween["offsets"])
    # Below the lowest sub-shape the first pair (inbetween, neutral) extrapolates.
    assert_f32_close(evaluate_blendshapes([shapes["targetF"]], [-0.998]),
                     2 * inbetween["offsets"])


def test_sparse_offsets_are_densified_with_zeros_elsewhere():
    path = data_file("blendshapes.usda")
    asset = read_face(path)
    stage = Usd.Stage.Open(str(path))
    shape = UsdSkel.BlendShape(stage.GetPrimAtPath("/TestPlane/Mesh/targetB"))
    indices = np.array(shape.GetPointIndicesAttr().Get())
    offsets = np.array(shape.GetOffsetsAttr().Get(), dtype=np.float64)
    deltas = asset.blendshapes[1].deltas
    assert len(indices) < asset.mesh.vertex_count
    np.testing.assert_array_equal(deltas[indices], offsets)
    rest = np.setdiff1d(np.arange(asset.mesh.vertex_count), indices)
    assert not deltas[rest].any()


def test_unsigned_point_indices_read_like_signed_ones():
    a = read_face(data_file("blendshapes.usda"))
    b = read_face(data_file("imagingGL_blendshapes.usda"))  # uint[] pointIndices
    for x, y in zip(a.blendshapes, b.blendshapes):
        np.testing.assert_array_equal(x.deltas, y.deltas)


def test_shapes_with_only_normal_offsets_read_without_error():
    asset = read_face(data_file("blendshapesWithNormals.usda"))
    assert [s.name for s in asset.blendshapes] == ["twirl_a", "twirl_b", "twirl_c", "twirl_d"]
    for shape in asset.blendshapes:
        assert not shape.deltas.any()
        assert shape.metadata["normal_offsets"].shape == (100, 3)
        (inbetween,) = shape.metadata["inbetweens"]
        assert inbetween["weight"] == 0.5 and inbetween["normal_offsets"].any()
    assert asset.metadata["usd"]["up_axis"] is None  # the file sets none


def test_points_are_local_and_the_transform_is_kept():
    asset = read_face(data_file("imagingGL_blendshapes.usda"))
    stage = Usd.Stage.Open(str(data_file("imagingGL_blendshapes.usda")))
    local = np.array(UsdGeom.Mesh(stage.GetPrimAtPath("/TestPlane/Mesh")).GetPointsAttr().Get())
    np.testing.assert_array_equal(asset.mesh.points, local)
    expected = np.diag([1.0, -1.0, -1.0, 1.0])  # SkelRoot rotateX 180
    np.testing.assert_allclose(asset.document.local_to_world, expected, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# Choosing the mesh


def test_the_skinned_mesh_is_chosen_and_others_are_reachable_by_path():
    path = data_file("blendshapes.usda")
    assert read_face(path).document.mesh_path == "/TestPlane/Mesh"
    truth = read_face(path, ReadOptions(mesh="/GroundTruth/Mesh"))
    assert truth.blendshapes == () and truth.mesh.vertex_count == 121
    # Only time samples there: the earliest one is read.
    stage = Usd.Stage.Open(str(path))
    first = UsdGeom.Mesh(stage.GetPrimAtPath("/GroundTruth/Mesh")).GetPointsAttr().Get(1)
    np.testing.assert_array_equal(truth.mesh.points, np.array(first))
    assert read_face(path, ReadOptions(mesh=["/TestPlane/Mesh"])).mesh.vertex_count == 121


def _two_plain_meshes(path: Path) -> Path:
    stage = Usd.Stage.CreateNew(str(path))
    for name in ("A", "B"):
        mesh = UsdGeom.Mesh.Define(stage, f"/Root/{name}")
        mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
        mesh.CreateFaceVertexCountsAttr([3])
        mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.Save()
    return path


def test_several_meshes_and_no_path_are_read_as_one_face_or_one_by_name(tmp_path):
    """The whole asset (tests/io/test_usd_avatar.py), or the one mesh the selector names."""
    path = _two_plain_meshes(tmp_path / "two.usda")
    both = read_face(path)
    assert [p.mesh_path for p in both.document.parts] == ["/Root/A", "/Root/B"]
    assert both.mesh.vertex_count == 6
    assert read_face(path, ReadOptions(mesh="B")).document.mesh_path == "/Root/B"
    assert read_face(path, ReadOptions(mesh=["/Root/A", "B"])).mesh.vertex_count == 6


@pytest.mark.parametrize("selector, words", [
    ("/Root/C", ["no prim at /Root/C"]),
    ("/Root", ["/Root is a", "not a Mesh"]),
    ("C", ["no mesh named 'C'; the stage has: /Root/A, /Root/B"]),
    (["/Root/A", "/Root/C"], ["no prim at /Root/C"]),
])
def test_a_bad_mesh_selector_names_what_is_there(tmp_path, selector, words):
    path = _two_plain_meshes(tmp_path / "two.usda")
    with pytest.raises(AssetError) as error:
        read_face(path, ReadOptions(mesh=selector))
    for word in words:
        assert word in str(error.value)
    assert str(error.value).startswith(str(path))


# ----------------------------------------------------------------------------------------------
# Topology, subsets, landmarks


def test_ngons_subsets_and_landmarks_are_read(tmp_path):
    path = tmp_path / "ngon.usda"
    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/Face")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0),
                           (1.5, 2, 0)])
    mesh.CreateFaceVertexCountsAttr([4, 5])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2, 3, 1, 4, 5, 6, 2])
    UsdGeom.Subset.CreateGeomSubset(mesh, "right", UsdGeom.Tokens.face, Vt.IntArray([1]))
    prim = mesh.GetPrim()
    prim.CreateAttribute(LANDMARK_FDPS_ATTR, Sdf.ValueTypeNames.StringArray, True).Set(
        ["2.1", "9.3"])
    prim.CreateAttribute(LANDMARK_INDICES_ATTR, Sdf.ValueTypeNames.IntArray, True).Set([6, 0])
    stage.Save()
    asset = read_face(path)
    np.testing.assert_array_equal(asset.mesh.face_vertex_counts, [4, 5])
    np.testing.assert_array_equal(asset.mesh.face_vertex_indices, [0, 1, 2, 3, 1, 4, 5, 6, 2])
    np.testing.assert_array_equal(asset.mesh.groups["right"], [1, 2, 4, 5, 6])
    assert asset.metadata["landmarks"] == {"2.1": 6, "9.3": 0}
    assert asset.blendshapes == ()


# ----------------------------------------------------------------------------------------------
# Broken and hostile files


def _good_file(path: Path) -> Path:
    stage = Usd.Stage.CreateNew(str(path))
    root = UsdSkel.Root.Define(stage, "/Root")
    mesh = UsdGeom.Mesh.Define(stage, "/Root/Mesh")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 3, 2])
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    shape = UsdSkel.BlendShape.Define(stage, "/Root/Mesh/up")
    shape.CreateOffsetsAttr([(0, 0, 1)])
    shape.CreatePointIndicesAttr([3])
    binding.CreateBlendShapesAttr(["up"])
    binding.CreateBlendShapeTargetsRel().SetTargets([shape.GetPath()])
    stage.SetDefaultPrim(root.GetPrim())
    stage.Save()
    return path


def _edit(path: Path, edit) -> Path:
    stage = Usd.Stage.Open(str(path))
    edit(stage)
    stage.Save()
    return path


def _broken(kind: str, tmp_path: Path) -> tuple[Path, list[str]]:
    good = _good_file(tmp_path / "good.usda")
    if kind == "not usd":
        path = tmp_path / "face.usda"
        path.write_text("this is not a USD file\n")
        return path, ["cannot open as USD"]
    if kind == "random bytes":
        path = tmp_path / "face.usdc"
        path.write_bytes(np.random.default_rng(1).bytes(4096))
        return path, ["cannot open as USD"]
    if kind == "truncated usdc":
        crate = tmp_path / "full.usdc"
        stage = Usd.Stage.Open(str(good))  # kept: GetRootLayer() is a weak handle
        stage.GetRootLayer().Export(str(crate))
        path = tmp_path / "face.usdc"
        path.write_bytes(crate.read_bytes()[: crate.stat().st_size // 2])
        return path, ["cannot open as USD", "truncated"]
    if kind == "usdz of garbage":
        path = tmp_path / "face.usdz"
        path.write_bytes(b"PK\x03\x04" + b"\0" * 100)
        return path, ["cannot open as USD"]
    if kind == "mesh without points":
        return _edit(good, lambda s: s.GetPrimAtPath("/Root/Mesh").GetAttribute("points")
                     .Clear()), ["/Root/Mesh.points"]
    if kind == "empty points":
        return _edit(good, lambda s: s.GetPrimAtPath("/Root/Mesh").GetAttribute("points")
                     .Set(Vt.Vec3fArray())), ["/Root/Mesh.points", "no points"]
    if kind == "NaN points":
        return _edit(good, lambda s: s.GetPrimAtPath("/Root/Mesh").GetAttribute("points").Set(
            [(0, 0, 0), (1, float("nan"), 0), (0, 1, 0), (1, 1, 0)])), \
            ["/Root/Mesh.points", "non-finite", "element 1"]
    if kind == "face index out of range":
        return _edit(good, lambda s: s.GetPrimAtPath("/Root/Mesh")
                     .GetAttribute("faceVertexIndices").Set([0, 1, 3, 9])), \
            ["/Root/Mesh.faceVertexIndices"]
    if kind == "offsets and indices differ":
        return _edit(good, lambda s: s.GetPrimAtPath("/Root/Mesh/up").GetAttribute("offsets")
                     .Set([(0, 0, 1), (0, 0, 1)])), ["/Root/Mesh/up.offsets", "2 elements"]
    if kind == "point index out of range":
        return _edit(good, lambda s: s.GetPrimAtPath("/Root/Mesh/up")
                     .GetAttribute("pointIndices").Set([7])), ["/Root/Mesh/up.pointIndices"]
    if kind == "inf offsets":
        return _edit(good, lambda s: s.GetPrimAtPath("/Root/Mesh/up").GetAttribute("offsets")
                     .Set([(0, float("inf"), 1)])), ["/Root/Mesh/up.offsets", "non-finite"]
    if kind == "target is not a BlendShape":
        return _edit(good, lambda s: UsdSkel.BindingAPI(s.GetPrimAtPath("/Root/Mesh"))
                     .GetBlendShapeTargetsRel().SetTargets(["/Root"])), \
            ["skel:blendShapeTargets[0]", "not a BlendShape"]
    if kind == "names and targets differ":
        return _edit(good, lambda s: UsdSkel.BindingAPI(s.GetPrimAtPath("/Root/Mesh"))
                     .GetBlendShapesAttr().Set(["up", "down"])), ["skel:blendShapeTargets"]
    if kind == "inbetween without weight":
        def edit(stage):
            stage.GetPrimAtPath("/Root/Mesh/up").CreateAttribute(
                "inbetweens:half", Sdf.ValueTypeNames.Point3fArray).Set([(0, 0, 0.5)])
        return _edit(good, edit), ["/Root/Mesh/up.inbetweens:half", "weight"]
    if kind == "landmarks of the wrong length":
        def edit(stage):
            prim = stage.GetPrimAtPath("/Root/Mesh")
            prim.CreateAttribute(LANDMARK_FDPS_ATTR, Sdf.ValueTypeNames.StringArray, True).Set(
                ["2.1", "2.2"])
            prim.CreateAttribute(LANDMARK_INDICES_ATTR, Sdf.ValueTypeNames.IntArray, True).Set(
                [0])
        return _edit(good, edit), [f"/Root/Mesh.{LANDMARK_INDICES_ATTR}"]
    if kind == "landmark out of range":
        def edit(stage):
            prim = stage.GetPrimAtPath("/Root/Mesh")
            prim.CreateAttribute(LANDMARK_FDPS_ATTR, Sdf.ValueTypeNames.StringArray, True).Set(
                ["2.1"])
            prim.CreateAttribute(LANDMARK_INDICES_ATTR, Sdf.ValueTypeNames.IntArray, True).Set(
                [4])
        return _edit(good, edit), [f"/Root/Mesh.{LANDMARK_INDICES_ATTR}", "outside"]
    raise AssertionError(kind)


BROKEN = ["not usd", "random bytes", "truncated usdc", "usdz of garbage", "mesh without points",
          "empty points", "NaN points", "face index out of range", "offsets and indices differ",
          "point index out of range", "inf offsets", "target is not a BlendShape",
          "names and targets differ", "inbetween without weight",
          "landmarks of the wrong length", "landmark out of range"]


@pytest.mark.parametrize("kind", BROKEN)
def test_a_broken_file_is_an_asset_error_naming_file_and_place(kind, tmp_path):
    path, words = _broken(kind, tmp_path)
    with pytest.raises(AssetError) as error:
        read_face(path)
    message = str(error.value)
    assert error.value.file == str(path), message
    for word in words:
        assert word in message, message
    assert "Error in '" not in message and ".cpp" not in message  # no C++ internals


def test_a_file_replaced_on_disk_is_read_anew(tmp_path):
    """Sdf shares open layers by path: a file replaced while an earlier read's layer is still
    alive must not be read from that stale layer."""
    path = _good_file(tmp_path / "face.usda")
    keep_alive = Usd.Stage.Open(str(path))
    before = read_face(path)
    other = tmp_path / "other.usda"
    _good_file(other)
    _edit(other, lambda s: s.GetPrimAtPath("/Root/Mesh").GetAttribute("points").Set(
        [(5, 0, 0), (6, 0, 0), (5, 1, 0), (6, 1, 0)]))
    os.replace(other, path)
    after = read_face(path)
    assert before.mesh.points[0, 0] == 0 and after.mesh.points[0, 0] == 5
    assert keep_alive.GetPrimAtPath("/Root/Mesh")


# ----------------------------------------------------------------------------------------------
# Writing: standalone


@pytest.fixture(scope="module")
def mediapipe() -> FaceAsset:
    """The MediaPipe face (OBJ) with two shapes, one sparse and one dense, and its landmarks."""
    face = read_face(SAMPLE / "mediapipe_face.obj")
    landmarks = load_landmarks(SAMPLE / "mediapipe_face.landmarks.json")
    n = face.mesh.vertex_count
    rng = np.random.default_rng(7)
    sparse = np.zeros((n, 3))
    sparse[[13, 14, 78, 308]] = [0, -0.3, 0.05]
    dense = 0.01 * rng.normal(size=(n, 3))
    return FaceAsset(face.mesh, (BlendShape("jawOpen", sparse, {"cloned_from": "ict_face.glb",
                                                                "source_shape": "jawOpen",
                                                                "fap": 3, "amplitude": 0.5,
                                                                "array": np.ones(3)}),
                                 BlendShape("noise", dense)),
                     face.path, face.format, face.document, {"landmarks": landmarks.points})


def _stage(path: Path) -> Usd.Stage:
    stage = Usd.Stage.Open(str(path))
    assert stage is not None
    return stage


def assert_written_shapes_evaluate(stage: Usd.Stage, mesh_path: str, neutral: np.ndarray,
                                   shapes) -> None:
    """UsdSkel at weight 1 for each shape k gives neutral + delta_k (float32)."""
    for shape in shapes:
        points = usdskel_points(stage, mesh_path, {shape.name: 1.0})
        assert_f32_close(points, neutral + shape.deltas, scale=max(1.0, np.abs(neutral).max()))
    assert_f32_close(usdskel_points(stage, mesh_path, {}), neutral)


@pytest.mark.parametrize("suffix", [".usda", ".usdc", ".usd", ".usdz"])
def test_standalone_output_is_a_valid_skinned_stage(mediapipe, tmp_path, suffix):
    path = tmp_path / f"face{suffix}"
    assert write_face(path, mediapipe) == [path]
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]  # no temp files left
    stage = _stage(path)
    assert validation_errors(stage) == []
    assert stage.GetMetadata("upAxis") == "Y" and stage.GetMetadata("metersPerUnit") == 0.01
    root = stage.GetDefaultPrim()
    assert root.GetPath() == Sdf.Path("/Face") and root.IsA(UsdSkel.Root)
    mesh_path = "/Face/mediapipe_face"
    mesh = stage.GetPrimAtPath(mesh_path)
    assert mesh.IsA(UsdGeom.Mesh) and mesh.HasAPI(UsdSkel.BindingAPI)
    binding = UsdSkel.BindingAPI(mesh)
    assert list(binding.GetBlendShapesAttr().Get()) == ["jawOpen", "noise"]
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert targets == [Sdf.Path(f"{mesh_path}/jawOpen"), Sdf.Path(f"{mesh_path}/noise")]
    skeleton = binding.GetSkeleton()
    assert skeleton and skeleton.GetPrim().GetParent() == root
    animation = UsdSkel.BindingAPI(skeleton.GetPrim()).GetAnimationSource()
    anim = UsdSkel.Animation(animation)
    assert list(anim.GetBlendShapesAttr().Get()) == ["jawOpen", "noise"]
    assert list(anim.GetBlendShapeWeightsAttr().Get()) == [0, 0]
    # Sparse where few points move, dense otherwise; float32 offsets; customData of scalars.
    jaw, noise = (UsdSkel.BlendShape(stage.GetPrimAtPath(t)) for t in targets)
    assert list(jaw.GetPointIndicesAttr().Get()) == [13, 14, 78, 308]
    assert not noise.GetPointIndicesAttr().HasAuthoredValue()
    assert len(noise.GetOffsetsAttr().Get()) == mediapipe.mesh.vertex_count
    assert jaw.GetOffsetsAttr().GetTypeName() == Sdf.ValueTypeNames.Vector3fArray
    for shape in (jaw, noise):
        indices = shape.GetPointIndicesAttr().Get()
        if indices is not None:
            assert UsdSkel.BlendShape.ValidatePointIndices(indices,
                                                           mediapipe.mesh.vertex_count)[0]
    data = jaw.GetPrim().GetAllAuthoredMetadata()["customData"]
    assert data == {"cloned_from": "ict_face.glb", "source_shape": "jawOpen", "fap": 3,
                    "amplitude": 0.5}
    # Landmarks, topology and UsdSkel's own evaluation.
    assert list(mesh.GetAttribute(LANDMARK_FDPS_ATTR).Get()) == list(
        mediapipe.metadata["landmarks"])
    assert UsdGeom.Mesh(mesh).GetSubdivisionSchemeAttr().Get() == "none"
    neutral = np.array(UsdGeom.Mesh(mesh).GetPointsAttr().Get(), dtype=np.float64)
    assert_f32_close(neutral, mediapipe.mesh.points)
    assert_written_shapes_evaluate(stage, mesh_path, neutral, mediapipe.blendshapes)
    if suffix == ".usd":
        assert path.read_bytes()[:8] == b"PXR-USDC"
    if suffix == ".usdz":
        assert zipfile.ZipFile(path).namelist() == ["face.usdc"]


@pytest.mark.parametrize("suffix", [".usda", ".usdz"])
def test_standalone_round_trip_keeps_everything_the_model_has(mediapipe, tmp_path, suffix):
    path = tmp_path / f"face{suffix}"
    write_face(path, mediapipe)
    back = read_face(path)
    np.testing.assert_array_equal(back.mesh.face_vertex_counts, mediapipe.mesh.face_vertex_counts)
    np.testing.assert_array_equal(back.mesh.face_vertex_indices,
                                  mediapipe.mesh.face_vertex_indices)
    assert_f32_close(back.mesh.points, mediapipe.mesh.points)
    assert [s.name for s in back.blendshapes] == ["jawOpen", "noise"]
    for read, written in zip(back.blendshapes, mediapipe.blendshapes):
        assert_f32_close(read.deltas, written.deltas, scale=1.0)
    assert back.blendshapes[0].metadata == {"cloned_from": "ict_face.glb",
                                            "source_shape": "jawOpen", "fap": 3,
                                            "amplitude": 0.5}
    assert back.metadata["landmarks"] == mediapipe.metadata["landmarks"]
    assert back.metadata["default_weights"] == {"jawOpen": 0.0, "noise": 0.0}


def test_a_gltf_face_becomes_a_stage_in_metres_y_up(tmp_path):
    """glTF's coordinates are metres, +Y up (spec): a stage written from a glTF face says so,
    where an OBJ face (no unit) keeps the centimetre default; the options still win."""
    glb = read_face(SAMPLE / "ict_face.glb")
    assert glb.metadata["units"] == {"meters_per_unit": 1.0, "up_axis": "Y"}
    write_face(tmp_path / "from_gltf.usda", glb)
    stage = _stage(tmp_path / "from_gltf.usda")
    assert stage.GetMetadata("upAxis") == "Y" and stage.GetMetadata("metersPerUnit") == 1.0
    assert read_face(tmp_path / "from_gltf.usda").metadata["units"] == glb.metadata["units"]
    write_face(tmp_path / "from_obj.usda", read_face(SAMPLE / "mediapipe_face.obj"))
    assert _stage(tmp_path / "from_obj.usda").GetMetadata("metersPerUnit") == 0.01
    write_face(tmp_path / "optioned.usda", glb, {"meters_per_unit": 0.01, "up_axis": "Z"})
    stage = _stage(tmp_path / "optioned.usda")
    assert stage.GetMetadata("upAxis") == "Z" and stage.GetMetadata("metersPerUnit") == 0.01


def test_writer_options_set_the_stage_metadata(mediapipe, tmp_path):
    path = tmp_path / "face.usda"
    write_face(path, mediapipe, {"up_axis": "Z", "meters_per_unit": 1.0})
    stage = _stage(path)
    assert stage.GetMetadata("upAxis") == "Z" and stage.GetMetadata("metersPerUnit") == 1.0
    for options, word in (({"up_axis": "X"}, "up_axis"), ({"meters_per_unit": -1}, "meters"),
                          ({"mode": "overlay"}, "mode"), ({"meters_per_unit": "cm"}, "meters")):
        with pytest.raises(OutputError) as error:
            write_face(tmp_path / "bad.usda", mediapipe, options)
        assert word in str(error.value)
    assert not (tmp_path / "bad.usda").exists()


def test_a_usd_target_keeps_its_metadata_inbetweens_and_normal_offsets(tmp_path):
    """Standalone from a USD target: Z-up, defaultPrim, transform, inbetweens and normal
    offsets carried over; UsdSkel on the output agrees with UsdSkel on the original."""
    for name in ("imagingGL_blendshapes", "blendshapesWithNormals"):
        source = data_file(f"{name}.usda")
        asset = read_face(source)
        path = tmp_path / f"{name}.usda"
        write_face(path, asset)
        stage, original = _stage(path), Usd.Stage.Open(str(source))
        assert validation_errors(stage) == []
        mesh_path = "/TestPlane/Mesh"
        assert stage.GetDefaultPrim().GetName() == "TestPlane"
        assert stage.GetMetadata("upAxis") == (original.GetMetadata("upAxis")
                                               if name.startswith("imaging") else "Y")
        world = UsdGeom.Xformable(stage.GetPrimAtPath(mesh_path)).ComputeLocalToWorldTransform(
            Usd.TimeCode.Default())
        np.testing.assert_allclose(np.array(world), asset.document.local_to_world, atol=1e-12)
        for weights in ({"targetC": 1.2}, {"targetF": -0.8}, {"targetD": -0.5, "targetE": 1.7},
                        {"twirl_a": 0.5}):
            weights = {k: v for k, v in weights.items()
                       if k in {s.name for s in asset.blendshapes}}
            assert_f32_close(usdskel_points(stage, mesh_path, weights),
                             usdskel_points(original, mesh_path, weights))
        back = read_face(path)
        for a, b in zip(asset.blendshapes, back.blendshapes):
            assert [ib["weight"] for ib in a.metadata.get("inbetweens", [])] == \
                [ib["weight"] for ib in b.metadata.get("inbetweens", [])]
            if "normal_offsets" in a.metadata:
                np.testing.assert_array_equal(a.metadata["normal_offsets"],
                                              b.metadata["normal_offsets"])


def test_geometry_metadata_of_another_mesh_is_not_written(mediapipe, tmp_path):
    """A clone may carry its source's inbetweens (another vertex count): they are left out."""
    shape = mediapipe.blendshapes[0]
    foreign = {**shape.metadata, "inbetweens": [{"name": "half", "weight": 0.5,
                                                 "offsets": np.ones((10, 3)),
                                                 "normal_offsets": None}],
               "normal_offsets": np.ones((10, 3))}
    asset = FaceAsset(mediapipe.mesh, (BlendShape(shape.name, shape.deltas, foreign),))
    write_face(tmp_path / "face.usda", asset)
    stage = _stage(tmp_path / "face.usda")
    prim = stage.GetPrimAtPath("/Face/mediapipe_face/jawOpen")
    assert not UsdSkel.BlendShape(prim).GetInbetweens()
    assert not prim.GetAttribute("normalOffsets").HasAuthoredValue()


def test_a_failed_write_leaves_the_old_file_and_no_temp_file(mediapipe, tmp_path, monkeypatch):
    from fmc_pipeline.io import usd

    path = tmp_path / "face.usda"
    write_face(path, mediapipe)
    before = path.read_bytes()
    with pytest.raises(OutputError) as error:  # refused before anything is built
        write_face(path, mediapipe, {"mode": "layer"})
    assert path.read_bytes() == before

    class Refusal:  # what a validator reports, to see the writer stop before the rename
        def GetName(self):
            return "SomeRule"

        def GetMessage(self):
            return "refused"

        def GetSites(self):
            return []

    for suffix in (".usda", ".usdz"):
        target = path.with_suffix(suffix)
        write_face(target, mediapipe)
        before = target.read_bytes()
        monkeypatch.setattr(usd, "validation_errors", lambda stage: [Refusal()])
        with pytest.raises(OutputError) as error:
            write_face(target, FaceAsset(mediapipe.mesh, mediapipe.blendshapes[:1]))
        monkeypatch.undo()
        assert "SomeRule: refused" in str(error.value)
        assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["face.usda", "face.usdz"]


def test_a_mesh_of_a_shape_with_no_motion_still_validates(mediapipe, tmp_path):
    n = mediapipe.mesh.vertex_count
    asset = FaceAsset(mediapipe.mesh, (BlendShape("still", np.zeros((n, 3))),))
    write_face(tmp_path / "face.usda", asset)
    stage = _stage(tmp_path / "face.usda")
    assert validation_errors(stage) == []
    shape = UsdSkel.BlendShape(stage.GetPrimAtPath("/Face/mediapipe_face/still"))
    assert list(shape.GetPointIndicesAttr().Get()) == [0]
    assert_f32_close(usdskel_points(stage, "/Face/mediapipe_face", {"still": 1}),
                     mediapipe.mesh.points)


def test_odd_shape_names_get_valid_prim_names_and_keep_their_own(mediapipe, tmp_path):
    n = mediapipe.mesh.vertex_count
    deltas = np.zeros((n, 3))
    deltas[0] = 1
    names = ["mouth smile.L", "mouth_smile_L", "3.4", "éé"]
    asset = FaceAsset(mediapipe.mesh, tuple(BlendShape(x, deltas * (k + 1))
                                            for k, x in enumerate(names)))
    write_face(tmp_path / "face.usda", asset)
    stage = _stage(tmp_path / "face.usda")
    assert validation_errors(stage) == []
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Face/mediapipe_face"))
    assert list(binding.GetBlendShapesAttr().Get()) == names
    prim_names = [t.name for t in binding.GetBlendShapeTargetsRel().GetTargets()]
    assert len(set(prim_names)) == 4 and all(Sdf.Path.IsValidIdentifier(x) for x in prim_names)
    assert [s.name for s in read_face(tmp_path / "face.usda").blendshapes] == names


# ----------------------------------------------------------------------------------------------
# Writing: layer mode


@pytest.fixture
def usd_target(mediapipe, tmp_path) -> tuple[Path, FaceAsset]:
    """The MediaPipe face written as a standalone USD target in tmp_path/assets, read back."""
    folder = tmp_path / "assets"
    folder.mkdir()
    path = folder / "mediapipe_face.usda"
    write_face(path, FaceAsset(mediapipe.mesh, mediapipe.blendshapes[:1],
                               metadata=mediapipe.metadata))
    return path, read_face(path)


def _with_shapes(asset: FaceAsset, shapes) -> FaceAsset:
    return FaceAsset(asset.mesh, tuple(shapes), asset.path, asset.format, asset.document,
                     asset.metadata)


def test_layer_mode_adds_only_blendshape_opinions_over_the_target(usd_target, mediapipe,
                                                                  tmp_path):
    target_path, target = usd_target
    before = target_path.read_bytes()
    new = BlendShape("smile", 0.5 * mediapipe.blendshapes[1].deltas, {"cloned_from": "x"})
    replaced = BlendShape("jawOpen", 2 * mediapipe.blendshapes[0].deltas)
    asset = _with_shapes(target, [replaced, new])
    out = tmp_path / "out" / "face.shapes.usda"
    assert write_face(out, asset, {"mode": "layer"}) == [out]
    assert target_path.read_bytes() == before  # never modified
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    assert list(layer.subLayerPaths) == ["../assets/mediapipe_face.usda"]
    text = out.read_text()
    assert "point3f[] points" not in text and "faceVertexIndices" not in text
    mesh_spec = layer.GetPrimAtPath("/Face/mediapipe_face")
    assert mesh_spec.specifier == Sdf.SpecifierOver
    stage = _stage(out)
    assert validation_errors(stage) == []
    mesh_path = "/Face/mediapipe_face"
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath(mesh_path))
    assert list(binding.GetBlendShapesAttr().Get()) == ["jawOpen", "smile"]
    # The replaced shape gets a new prim; the target's prim stays as it was, unbound.
    targets = binding.GetBlendShapeTargetsRel().GetTargets()
    assert targets[0] != Sdf.Path(f"{mesh_path}/jawOpen") and stage.GetPrimAtPath(
        f"{mesh_path}/jawOpen")
    anim = UsdSkel.Animation(UsdSkel.BindingAPI(binding.GetSkeleton().GetPrim())
                             .GetAnimationSource())
    assert list(anim.GetBlendShapesAttr().Get()) == ["jawOpen", "smile"]
    neutral = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path)).GetPointsAttr().Get(),
                       dtype=np.float64)
    assert_written_shapes_evaluate(stage, mesh_path, neutral, [replaced, new])
    with pytest.raises(AssetError, match="outside the asset's folder"):
        read_face(out)  # the target lives in a sibling folder: the trust boundary says so
    with allowed_roots([target_path.parent]):
        back = read_face(out)
    assert [s.name for s in back.blendshapes] == ["jawOpen", "smile"]
    assert back.metadata["landmarks"] == mediapipe.metadata["landmarks"]


def test_layer_mode_keeps_unchanged_target_shapes_on_their_prims(usd_target, mediapipe,
                                                                 tmp_path):
    target_path, target = usd_target
    asset = _with_shapes(target, [*target.blendshapes, BlendShape("noise",
                                                                  mediapipe.blendshapes[1].deltas)])
    out = tmp_path / "face.shapes.usdc"
    write_face(out, asset, {"mode": "layer"})
    layer = Sdf.Layer.OpenAsAnonymous(str(out))
    assert not layer.GetPrimAtPath("/Face/mediapipe_face/jawOpen")  # reused, not re-authored
    assert layer.GetPrimAtPath("/Face/mediapipe_face/noise")
    stage = _stage(out)
    assert validation_errors(stage) == []
    targets = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Face/mediapipe_face")) \
        .GetBlendShapeTargetsRel().GetTargets()
    assert targets == [Sdf.Path("/Face/mediapipe_face/jawOpen"),
                       Sdf.Path("/Face/mediapipe_face/noise")]


def test_layer_mode_extends_an_existing_animation_and_its_time_samples(tmp_path):
    target = read_face(data_file("blendshapes.usda"))
    n = target.mesh.vertex_count
    deltas = np.zeros((n, 3))
    deltas[:5, 2] = 1.0
    asset = _with_shapes(target, [*target.blendshapes, BlendShape("lift", deltas)])
    out = tmp_path / "planes.shapes.usda"
    write_face(out, asset, {"mode": "layer", "final_path": str(out)})
    stage, original = _stage(out), Usd.Stage.Open(str(data_file("blendshapes.usda")))
    assert stage.GetMetadata("upAxis") == "Z" and stage.GetEndTimeCode() == 131
    assert stage.GetDefaultPrim().GetName() == "TestPlane"
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/TestPlane/Skel/Anim"))
    assert list(anim.GetBlendShapesAttr().Get())[-1] == "lift"
    for time in (1, 21, 31, 91, 131):
        weights = animation_weights(stage, "/TestPlane/Mesh", time)
        assert weights.pop("lift") == 0.0
        assert weights == animation_weights(original, "/TestPlane/Mesh", time)
        assert_f32_close(usdskel_points(stage, "/TestPlane/Mesh", weights),
                         usdskel_points(original, "/TestPlane/Mesh", weights))
    lifted = usdskel_points(stage, "/TestPlane/Mesh", {"lift": 1.0})
    assert_f32_close(lifted, target.mesh.points + deltas)
    # The target's own validation errors (no metersPerUnit) are fixed, none is added.
    assert stage.GetMetadata("metersPerUnit") == 0.01
    assert validation_errors(stage) == []


def test_layer_mode_makes_the_parent_a_skel_root_when_there_is_none(tmp_path):
    path = tmp_path / "plain.usda"
    stage = Usd.Stage.CreateNew(str(path))
    root = UsdGeom.Xform.Define(stage, "/Head")
    root.AddTranslateOp().Set(Gf.Vec3d(0, 10, 0))
    mesh = UsdGeom.Mesh.Define(stage, "/Head/Face")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([4])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 3, 2])
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.SetStageUpAxis(stage, "Z")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.Save()
    target = read_face(path)
    deltas = np.zeros((4, 3))
    deltas[3, 2] = 0.25
    out = tmp_path / "plain.shapes.usda"
    write_face(out, _with_shapes(target, [BlendShape("bulge", deltas)]), {"mode": "layer"})
    composed = _stage(out)
    assert composed.GetPrimAtPath("/Head").IsA(UsdSkel.Root)
    assert Sdf.Layer.FindOrOpen(str(path)).GetPrimAtPath("/Head").typeName == "Xform"
    assert validation_errors(composed) == []
    assert_f32_close(usdskel_points(composed, "/Head/Face", {"bulge": 1}),
                     target.mesh.points + deltas)
    assert composed.GetMetadata("metersPerUnit") == 1.0


def test_layer_mode_needs_a_usd_target_and_a_mesh_below_a_prim(mediapipe, tmp_path):
    with pytest.raises(OutputError) as error:
        write_face(tmp_path / "x.usda", mediapipe, {"mode": "layer"})
    assert "needs a target read from a USD file" in str(error.value)
    path = tmp_path / "rootmesh.usda"
    stage = Usd.Stage.CreateNew(str(path))
    mesh = UsdGeom.Mesh.Define(stage, "/Face")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    mesh.CreateFaceVertexCountsAttr([3])
    mesh.CreateFaceVertexIndicesAttr([0, 1, 2])
    stage.Save()
    target = read_face(path)
    with pytest.raises(OutputError) as error:
        write_face(tmp_path / "y.usda", _with_shapes(target, [BlendShape("a", np.ones((3, 3)))]),
                   {"mode": "layer"})
    assert "root prim" in str(error.value)
    assert not (tmp_path / "y.usda").exists()


def test_layer_mode_paths_are_relative_to_the_final_place(usd_target, mediapipe, tmp_path):
    """The pipeline writes into a staging folder and moves the file: ``final_path`` says where
    it lands, so the sublayer path is right there."""
    target_path, target = usd_target
    staging = tmp_path / "out" / ".staging"
    staging.mkdir(parents=True)
    final = tmp_path / "out" / "face.usda"
    write_face(staging / "face.usda", _with_shapes(target, mediapipe.blendshapes),
               {"mode": "layer", "final_path": str(final)})
    os.replace(staging / "face.usda", final)
    stage = _stage(final)
    assert validation_errors(stage) == []
    assert len(UsdSkel.BindingAPI(stage.GetPrimAtPath("/Face/mediapipe_face"))
               .GetBlendShapesAttr().Get()) == 2


def test_layer_mode_usdz_packages_the_target_too(usd_target, mediapipe, tmp_path):
    target_path, target = usd_target
    out = tmp_path / "face.usdz"
    write_face(out, _with_shapes(target, mediapipe.blendshapes), {"mode": "layer"})
    names = zipfile.ZipFile(out).namelist()
    assert names[0] == "face.usdc" and any(n.endswith("mediapipe_face.usda") for n in names)
    target_path.unlink()  # self-contained
    stage = _stage(out)
    assert validation_errors(stage) == []
    assert_written_shapes_evaluate(stage, "/Face/mediapipe_face",
                                   np.array(UsdGeom.Mesh(stage.GetPrimAtPath(
                                       "/Face/mediapipe_face")).GetPointsAttr().Get(),
                                            dtype=np.float64), mediapipe.blendshapes)


def test_layer_mode_over_a_usdz_target_sublayers_the_package(mediapipe, tmp_path):
    package = tmp_path / "face.usdz"
    write_face(package, FaceAsset(mediapipe.mesh, metadata=mediapipe.metadata))
    target = read_face(package)
    assert target.document.path == package
    out = tmp_path / "face.shapes.usda"
    write_face(out, _with_shapes(target, mediapipe.blendshapes), {"mode": "layer"})
    assert list(Sdf.Layer.OpenAsAnonymous(str(out)).subLayerPaths) == ["./face.usdz"]
    stage = _stage(out)
    assert validation_errors(stage) == []
    assert_written_shapes_evaluate(stage, "/Face/mediapipe_face", mediapipe.mesh.points,
                                   mediapipe.blendshapes)


def test_the_document_records_what_the_writer_needs(usd_target):
    path, asset = usd_target
    document = asset.document
    assert isinstance(document, UsdDocument)
    assert document.path == path and document.mesh_path == "/Face/mediapipe_face"
    assert document.stage_metadata["upAxis"] == "Y"
    assert document.shape_prims == {"jawOpen": "/Face/mediapipe_face/jawOpen"}
    assert asset.metadata["usd"] == {"up_axis": "Y", "meters_per_unit": 0.01,
                                     "default_prim": "Face", "mesh": "/Face/mediapipe_face"}


def test_a_mesh_from_usd_keeps_its_uvs(tmp_path):
    path = _good_file(tmp_path / "uv.usda")
    stage = Usd.Stage.Open(str(path))
    primvar = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Root/Mesh")).CreatePrimvar(
        "st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
    primvar.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    stage.GetPrimAtPath("/Root/Mesh").GetAttribute("orientation").Set("leftHanded")
    stage.Save()
    out = tmp_path / "uv.out.usda"
    write_face(out, read_face(path))
    stage = _stage(out)
    written = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/Root/Mesh")).GetPrimvar("st")
    assert written.GetInterpolation() == UsdGeom.Tokens.faceVarying
    assert list(written.Get()) == [Gf.Vec2f(0, 0), Gf.Vec2f(1, 0), Gf.Vec2f(1, 1),
                                   Gf.Vec2f(0, 1)]
    assert stage.GetPrimAtPath("/Root/Mesh").GetAttribute("orientation").Get() == "leftHanded"


# ----------------------------------------------------------------------------------------------
# Round trips through the pipeline: USD > clone > USD, USD > clone > glTF, glTF > clone > USD


def usd_copy(source: Path, landmarks: Path, destination: Path, **options) -> FaceAsset:
    """``source`` (the sample GLB / OBJ) written as standalone USD with its landmarks on the
    mesh; returns the asset read back from it."""
    asset = read_face(source)
    points = load_landmarks(landmarks).points
    write_face(destination, FaceAsset(asset.mesh, asset.blendshapes, metadata={
        "landmarks": points}), options)
    return read_face(destination)


def run_config(folder: Path, document: dict) -> dict:
    import yaml

    from fmc_pipeline.config import load_config
    from fmc_pipeline.pipeline import run

    path = folder / "config.yaml"
    path.write_text(yaml.safe_dump(document, sort_keys=False), encoding="utf-8")
    return run(load_config(path))


def deltas_by_name(asset: FaceAsset) -> dict[str, np.ndarray]:
    return {s.name: s.deltas for s in asset.blendshapes}


@pytest.fixture(scope="module")
def round_trips(tmp_path_factory):
    """One USD-source run (outputs: standalone USD, glTF) and one glTF-source run (outputs:
    USD, glTF as the reference), both onto the MediaPipe face stored as USD."""
    folder = tmp_path_factory.mktemp("roundtrip")
    (folder / "in").mkdir()
    source = usd_copy(SAMPLE / "ict_face.glb", SAMPLE / "ict_face.landmarks.json",
                      folder / "in" / "ict_face.usdc")
    target = usd_copy(SAMPLE / "mediapipe_face.obj", SAMPLE / "mediapipe_face.landmarks.json",
                      folder / "in" / "mediapipe_face.usda")
    faces = {"source": {"path": "in/ict_face.usdc",
                        "landmarks": str(SAMPLE / "ict_face.landmarks.json")},
             "target": {"path": "in/mediapipe_face.usda",
                        "landmarks": str(SAMPLE / "mediapipe_face.landmarks.json")},
             "parts": [{"name": "eyes", "source": ["9409:12549"]}]}
    from_usd = run_config(folder, {"version": 1, **faces, "outputs": [
        {"path": "out/usd/face.usda"}, {"path": "out/usd/face.glb"}]})
    faces["source"] = {"path": str(SAMPLE / "ict_face.glb"),
                       "landmarks": str(SAMPLE / "ict_face.landmarks.json")}
    from_gltf = run_config(folder, {"version": 1, **faces, "outputs": [
        {"path": "out/gltf/face.usdz"}, {"path": "out/gltf/face.glb"}]})
    return folder, source, target, from_usd, from_gltf


def test_usd_to_usd_and_gltf_outputs_hold_the_same_cloned_shapes(round_trips):
    folder, source, target, report, _ = round_trips
    usd_out = read_face(folder / "out/usd/face.usda")
    glb_out = read_face(folder / "out/usd/face.glb")
    names = [s.name for s in source.blendshapes]
    assert len(names) == 53 and report["blendshapes"] == names
    assert [s.name for s in usd_out.blendshapes] == names == [s.name for s in glb_out.blendshapes]
    # the target is a centimetre stage (from OBJ); glTF is metres (io/units.py)
    assert usd_out.metadata["units"]["meters_per_unit"] == 0.01
    for name, deltas in deltas_by_name(usd_out).items():
        assert_f32_close(0.01 * deltas, deltas_by_name(glb_out)[name], scale=0.01)
    shape = usd_out.blendshapes[names.index("jawOpen")]
    assert shape.metadata["cloned_from"] == "ict_face.usdc"
    assert shape.metadata["source_shape"] == "jawOpen"
    stage = _stage(folder / "out/usd/face.usda")
    assert validation_errors(stage) == []
    mesh_path = usd_out.document.mesh_path
    neutral = np.array(UsdGeom.Mesh(stage.GetPrimAtPath(mesh_path)).GetPointsAttr().Get(),
                       dtype=np.float64)
    assert_written_shapes_evaluate(stage, mesh_path, neutral, usd_out.blendshapes[:5])
    # The target came from USD: its root, mesh prim, landmarks and stage metadata are kept.
    assert mesh_path == target.document.mesh_path == "/Face/mediapipe_face"
    assert usd_out.metadata["landmarks"] == target.metadata["landmarks"]


def test_gltf_to_usd_matches_gltf_to_gltf(round_trips):
    folder, source, _, from_usd, from_gltf = round_trips
    usdz = read_face(folder / "out/gltf/face.usdz")
    glb = read_face(folder / "out/gltf/face.glb")
    assert [s.name for s in usdz.blendshapes] == [s.name for s in glb.blendshapes]
    for name, deltas in deltas_by_name(usdz).items():  # centimetres in the stage, metres in glTF
        assert_f32_close(0.01 * deltas, deltas_by_name(glb)[name], scale=0.01)
    # The USD source (float32 copy of the GLB) clones what the GLB clones.
    usd_run = deltas_by_name(read_face(folder / "out/usd/face.glb"))
    for name, deltas in deltas_by_name(glb).items():
        np.testing.assert_allclose(usd_run[name], deltas, rtol=0, atol=1e-5)
    stage = _stage(folder / "out/gltf/face.usdz")
    assert validation_errors(stage) == []
    assert from_usd["outputs"] and from_gltf["outputs"]


def test_layer_output_through_the_pipeline_composes_over_the_target(round_trips, tmp_path):
    """mode: layer as a config output option. The pipeline stages files in a hidden folder and
    renames them, so it must tell the writer the final place (``final_path``)."""
    folder = round_trips[0]
    work = tmp_path / "job"
    (work / "in").mkdir(parents=True)
    target = usd_copy(SAMPLE / "mediapipe_face.obj", SAMPLE / "mediapipe_face.landmarks.json",
                      work / "in" / "mediapipe_face.usda")
    before = (work / "in" / "mediapipe_face.usda").read_bytes()
    run_config(work, {
        "version": 1,
        "source": {"path": str(folder / "in/ict_face.usdc"),
                   "landmarks": str(SAMPLE / "ict_face.landmarks.json"),
                   "include": ["jaw*", "mouthSmile*"]},
        "target": {"path": "in/mediapipe_face.usda",
                   "landmarks": str(SAMPLE / "mediapipe_face.landmarks.json")},
        "outputs": [{"path": "out/face.shapes.usda", "options": {"mode": "layer"}}]})
    assert (work / "in" / "mediapipe_face.usda").read_bytes() == before
    layer = Sdf.Layer.OpenAsAnonymous(str(work / "out/face.shapes.usda"))
    assert list(layer.subLayerPaths) == ["../in/mediapipe_face.usda"]
    stage = _stage(work / "out/face.shapes.usda")
    assert validation_errors(stage) == []
    with allowed_roots([work / "in"]):
        composed = read_face(work / "out/face.shapes.usda")
    assert composed.mesh.vertex_count == target.mesh.vertex_count
    assert {s.name for s in composed.blendshapes} >= {"jawOpen", "mouthSmile_L"}


def test_landmarks_stored_on_usd_assets_replace_the_sidecar_files(tmp_path):
    """A USD target annotated with fmc:landmarks:* needs no landmarks file, and the output
    carries the target's feature points on to the next step."""
    usd_copy(SAMPLE / "mediapipe_face.obj", SAMPLE / "mediapipe_face.landmarks.json",
             tmp_path / "target.usda")
    report = run_config(tmp_path, {
        "version": 1,
        "source": {"path": str(SAMPLE / "ict_face.glb"),
                   "landmarks": str(SAMPLE / "ict_face.landmarks.json"),
                   "include": ["jawOpen", "eyeBlink_L"]},
        "target": {"path": "target.usda"},
        "parts": [{"name": "eyes", "source": ["9409:12549"]}],
        "outputs": [{"path": "out/face.usda"}]})
    assert report["blendshapes"] == ["eyeBlink_L", "jawOpen"]  # in the source's order
    written = read_face(tmp_path / "out/face.usda")
    assert written.metadata["landmarks"] == load_landmarks(
        SAMPLE / "mediapipe_face.landmarks.json").points


def test_detected_feature_points_stay_detected_through_a_usd_output(tmp_path):
    """A target whose feature points were detected: its USD output says so on the mesh, a run
    onto that output (no landmarks file) fits them as detected points, a layer over it with
    typed points blocks the claim, and a malformed claim is refused naming the attribute."""
    source = {"path": str(SAMPLE / "ict_face.glb"), "include": ["jawOpen"],
              "landmarks": str(SAMPLE / "ict_face.landmarks.json")}
    parts = [{"name": "eyes", "source": ["9409:12549"]}]
    detected = tmp_path / "detected.json"
    document = load_landmarks(SAMPLE / "mediapipe_face.landmarks.json")
    write_landmarks(detected, Landmarks(dict(document.points), detected_by="a detector"))
    usd_copy(SAMPLE / "mediapipe_face.obj", SAMPLE / "mediapipe_face.landmarks.json",
             tmp_path / "target.usda")
    report = run_config(tmp_path, {"version": 1, "source": source, "parts": parts,
                                   "target": {"path": "target.usda", "landmarks": str(detected)},
                                   "outputs": [{"path": "out/face.usda"}]})
    assert report["smoothing"]["setting"] == "detected_smoothing"
    written = read_face(tmp_path / "out/face.usda")
    assert written.metadata["landmarks_detected_by"] == "a detector"
    again = run_config(tmp_path, {"version": 1, "source": source, "parts": parts,
                                  "target": {"path": "out/face.usda"},
                                  "outputs": [{"path": "again/face.usda"},
                                              {"path": "again/face.layer.usda",
                                               "options": {"mode": "layer"}}]})
    assert again["smoothing"]["setting"] == "detected_smoothing"
    # typed points over the detected output: the layer takes the claim back
    typed = run_config(tmp_path, {"version": 1, "source": source, "parts": parts,
                                  "target": {"path": "out/face.usda", "landmarks": str(
                                      SAMPLE / "mediapipe_face.landmarks.json")},
                                  "outputs": [{"path": "typed/face.layer.usda",
                                               "options": {"mode": "layer"}}]})
    assert typed["smoothing"]["setting"] == "smoothing"
    with allowed_roots([tmp_path]):
        assert "landmarks_detected_by" not in read_face(
            tmp_path / "typed/face.layer.usda").metadata
    stage = Usd.Stage.Open(str(tmp_path / "out/face.usda"))
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    mesh.GetAttribute("fmc:landmarks:detectedBy").Set("x" * 501)
    stage.GetRootLayer().Export(str(tmp_path / "bad.usda"))
    with pytest.raises(AssetError, match="must be text of 1 to 500") as caught:
        read_face(tmp_path / "bad.usda")
    assert caught.value.field.endswith(".fmc:landmarks:detectedBy")


def test_a_target_without_landmarks_anywhere_is_a_config_error(tmp_path):
    from fmc_pipeline.errors import ConfigError

    asset = read_face(SAMPLE / "mediapipe_face.obj")
    write_face(tmp_path / "bare.usda", asset)
    with pytest.raises(ConfigError, match=r"bare\.usda: target\.landmarks: .*stores no feature"):
        run_config(tmp_path, {
            "version": 1,
            "source": {"path": str(SAMPLE / "ict_face.glb"),
                       "landmarks": str(SAMPLE / "ict_face.landmarks.json")},
            "target": {"path": "bare.usda"},
            "outputs": [{"path": "out/face.glb"}]})
