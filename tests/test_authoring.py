"""The stage-authoring API on real usd-core stages: author, evaluate with UsdSkel, validate."""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np
import pytest
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

from fmc_pipeline import authoring
from fmc_pipeline.authoring import author_blendshapes, clone_prims
from fmc_pipeline.cloning.clone import CloneSettings, Face, clone
from fmc_pipeline.config import CloningOptions
from fmc_pipeline.errors import AssetError, LandmarkError, OutputError
from fmc_pipeline.io import read_face, write_face
from fmc_pipeline.landmarks import fitting_fdps, load_landmarks
from fmc_pipeline.model import BlendShape, FaceAsset, Landmarks

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "configs" / "sample"
F32 = float(np.finfo(np.float32).eps)


def validation_errors(stage: Usd.Stage) -> list[str]:
    context = UsdValidation.ValidationContext(
        UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    return [f"{e.GetName()}: {e.GetMessage()}" for e in context.Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error]


def usdskel_points(stage: Usd.Stage, mesh_path: str, weights: dict[str, float]) -> np.ndarray:
    prim = stage.GetPrimAtPath(mesh_path)
    binding = UsdSkel.BindingAPI(prim)
    query = UsdSkel.BlendShapeQuery(binding)
    order = [str(n) for n in binding.GetBlendShapesAttr().Get()]
    sub, shapes, subs = query.ComputeSubShapeWeights(
        Vt.FloatArray([weights.get(name, 0.0) for name in order]))
    points = Vt.Vec3fArray(UsdGeom.Mesh(prim).GetPointsAttr().Get())
    assert query.ComputeDeformedPoints(sub, shapes, subs, query.ComputeBlendShapePointIndices(),
                                       query.ComputeSubShapePointOffsets(), points)
    return np.array(points, dtype=np.float64)


def assert_f32_close(actual, expected, scale=1.0):
    np.testing.assert_allclose(actual, expected, rtol=0, atol=8 * F32 * scale)


def quad_stage(parent_type: str = "Xform") -> Usd.Stage:
    """An in-memory stage: /Head (``parent_type``) > /Head/Face, a 2x2-quad grid mesh."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    head = stage.DefinePrim("/Head", parent_type)
    stage.SetDefaultPrim(head)
    mesh = UsdGeom.Mesh.Define(stage, "/Head/Face")
    mesh.CreatePointsAttr([(x, y, 0) for y in range(3) for x in range(3)])
    mesh.CreateFaceVertexCountsAttr([4] * 4)
    mesh.CreateFaceVertexIndicesAttr([0, 1, 4, 3, 1, 2, 5, 4, 3, 4, 7, 6, 4, 5, 8, 7])
    mesh.CreateSubdivisionSchemeAttr("none")
    return stage


def neutral(stage, path="/Head/Face") -> np.ndarray:
    return np.array(UsdGeom.Mesh(stage.GetPrimAtPath(path)).GetPointsAttr().Get(), np.float64)


def shapes_for(n: int) -> list[BlendShape]:
    lift = np.zeros((n, 3))
    lift[4, 2] = 0.5
    wave = np.random.default_rng(3).normal(size=(n, 3)) * 0.1
    return [BlendShape("lift", lift, {"fap": 19}), BlendShape("wave", wave)]


class Notices:
    """Counts Usd.Notice.ObjectsChanged on a stage (one Sdf.ChangeBlock sends one)."""

    def __init__(self, stage):
        self.count = 0
        self._key = Tf.Notice.Register(Usd.Notice.ObjectsChanged, self._seen, stage)

    def _seen(self, notice, sender):
        self.count += 1

    def revoke(self):
        self._key.Revoke()


def test_author_onto_an_in_memory_stage_evaluates_and_validates():
    stage = quad_stage()
    shapes = shapes_for(9)
    notices = Notices(stage)
    paths = author_blendshapes(stage, "/Head/Face", shapes,
                               metadata={"cloned_from": "test", "bad": [1, 2]})
    notices.revoke()
    assert notices.count == 1  # everything in one Sdf.ChangeBlock
    assert paths == [Sdf.Path("/Head/Face/lift"), Sdf.Path("/Head/Face/wave")]
    assert validation_errors(stage) == []
    assert stage.GetPrimAtPath("/Head").IsA(UsdSkel.Root)  # UsdSkel needs one above the mesh
    base = neutral(stage)
    for shape in shapes:
        assert_f32_close(usdskel_points(stage, "/Head/Face", {shape.name: 1.0}),
                         base + shape.deltas, scale=3)
    assert_f32_close(usdskel_points(stage, "/Head/Face", {"lift": 0.5, "wave": -1.0}),
                     base + 0.5 * shapes[0].deltas - shapes[1].deltas, scale=3)
    lift = UsdSkel.BlendShape(stage.GetPrimAtPath(paths[0]))
    assert list(lift.GetPointIndicesAttr().Get()) == [4]
    assert UsdSkel.BlendShape.ValidatePointIndices(lift.GetPointIndicesAttr().Get(), 9)[0]
    assert lift.GetPrim().GetAllAuthoredMetadata()["customData"] == {"fap": 19,
                                                                     "cloned_from": "test"}
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Head/Face"))
    anim = UsdSkel.Animation(UsdSkel.BindingAPI(binding.GetSkeleton().GetPrim())
                             .GetAnimationSource())
    assert list(anim.GetBlendShapesAttr().Get()) == ["lift", "wave"]
    assert list(anim.GetBlendShapeWeightsAttr().Get()) == [0, 0]


def test_shapes_may_be_a_mapping_or_a_clone_result_and_add_to_what_is_there():
    stage = quad_stage("SkelRoot")
    first = author_blendshapes(stage, "/Head/Face", {"lift": shapes_for(9)[0].deltas})

    class Result:  # CloneResult-like: .deltas is name -> (N, 3)
        deltas = {"wave": shapes_for(9)[1].deltas, "lift": 2 * shapes_for(9)[0].deltas}

    second = author_blendshapes(stage, "/Head/Face", Result())
    assert first == [Sdf.Path("/Head/Face/lift")]
    assert second == [Sdf.Path("/Head/Face/wave"), Sdf.Path("/Head/Face/lift_1")]
    binding = UsdSkel.BindingAPI(stage.GetPrimAtPath("/Head/Face"))
    assert list(binding.GetBlendShapesAttr().Get()) == ["lift", "wave"]  # lift replaced
    assert binding.GetBlendShapeTargetsRel().GetTargets() == [Sdf.Path("/Head/Face/lift_1"),
                                                              Sdf.Path("/Head/Face/wave")]
    assert_f32_close(usdskel_points(stage, "/Head/Face", {"lift": 1.0}),
                     neutral(stage) + 2 * shapes_for(9)[0].deltas, scale=3)
    anim = UsdSkel.Animation(stage.GetPrimAtPath("/Head/Skel/Anim"))
    assert list(anim.GetBlendShapesAttr().Get()) == ["lift", "wave"]
    assert validation_errors(stage) == []


def test_author_into_a_layer_that_sublayers_the_asset(tmp_path):
    asset_path = tmp_path / "face.usda"
    stage = quad_stage()  # kept alive: GetRootLayer() is a weak handle
    stage.GetRootLayer().Export(str(asset_path))
    before = asset_path.read_bytes()
    layer = Sdf.Layer.CreateNew(str(tmp_path / "face.shapes.usda"))
    layer.subLayerPaths.append("./face.usda")
    paths = author_blendshapes(layer, "/Head/Face", shapes_for(9))
    layer.Save()
    assert asset_path.read_bytes() == before
    assert layer.GetPrimAtPath("/Head/Face").specifier == Sdf.SpecifierOver
    assert layer.GetPrimAtPath("/Head").typeName == "SkelRoot"  # the retype, in the layer
    assert layer.pseudoRoot.GetInfo("metersPerUnit") == 0.01 and layer.defaultPrim == "Head"
    stage = Usd.Stage.Open(str(tmp_path / "face.shapes.usda"))
    assert validation_errors(stage) == []
    assert [str(p) for p in paths] == ["/Head/Face/lift", "/Head/Face/wave"]
    assert_f32_close(usdskel_points(stage, "/Head/Face", {"wave": 1.0}),
                     neutral(stage) + shapes_for(9)[1].deltas, scale=3)


def test_author_into_the_edit_target_of_a_stage(tmp_path):
    stage = quad_stage()
    session = stage.GetSessionLayer()
    stage.SetEditTarget(session)
    author_blendshapes(stage, "/Head/Face", shapes_for(9))
    assert not stage.GetRootLayer().GetPrimAtPath("/Head/Face/lift")
    assert session.GetPrimAtPath("/Head/Face/lift")
    assert validation_errors(stage) == []


def test_bad_calls_fail_with_the_path_and_write_nothing():
    stage = quad_stage()
    text = stage.GetRootLayer().ExportToString()
    with pytest.raises(AssetError, match="/Head/Nose is no prim"):
        author_blendshapes(stage, "/Head/Nose", shapes_for(9))
    with pytest.raises(AssetError, match="/Head is a Xform, not a Mesh"):
        author_blendshapes(stage, "/Head", shapes_for(9))
    with pytest.raises(OutputError, match=re.escape("have shape (8, 3), the mesh has 9 points")):
        author_blendshapes(stage, "/Head/Face", {"x": np.zeros((8, 3))})
    with pytest.raises(TypeError):
        author_blendshapes(stage, "/Head/Face", [np.zeros((9, 3))])
    root_mesh = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(root_mesh, "/Face")
    mesh.CreatePointsAttr([(0, 0, 0), (1, 0, 0), (0, 1, 0)])
    with pytest.raises(OutputError, match="root prim"):
        author_blendshapes(root_mesh, "/Face", {"x": np.ones((3, 3))})
    assert stage.GetRootLayer().ExportToString() == text


# ----------------------------------------------------------------------------------------------
# clone_prims


@pytest.fixture(scope="module")
def usd_faces(tmp_path_factory) -> Path:
    """ict_face.usda and mediapipe_face.usda, written by the USD adapter with their landmarks."""
    folder = tmp_path_factory.mktemp("faces")
    for stem in ("ict_face", "mediapipe_face"):
        source = SAMPLE / (f"{stem}.glb" if stem == "ict_face" else f"{stem}.obj")
        asset = read_face(source)
        points = load_landmarks(SAMPLE / f"{stem}.landmarks.json").points
        write_face(folder / f"{stem}.usda",
                   FaceAsset(asset.mesh, asset.blendshapes, metadata={"landmarks": points}))
    return folder


def test_clone_prims_authors_what_the_core_clones(usd_faces):
    source = Usd.Stage.Open(str(usd_faces / "ict_face.usda"))
    # An in-memory copy of the target: nothing is written anywhere.
    target_copy = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(usd_faces /
                                                               "mediapipe_face.usda")))
    paths = clone_prims(source, "/Face/ict_face", target_copy, "/Face/mediapipe_face",
                        source_parts={"eyes": range(9409, 12549)})
    assert validation_errors(target_copy) == []
    source_asset = read_face(usd_faces / "ict_face.usda")
    target_asset = read_face(usd_faces / "mediapipe_face.usda")
    assert len(paths) == len(source_asset.blendshapes) == 53
    src_lm = load_landmarks(SAMPLE / "ict_face.landmarks.json")
    tgt_lm = load_landmarks(SAMPLE / "mediapipe_face.landmarks.json")
    expected = clone(
        Face(source_asset.mesh.points, source_asset.mesh.triangles(), dict(src_lm.points),
             {"eyes": np.arange(9409, 12549)}, "source"),
        Face(target_asset.mesh.points, target_asset.mesh.triangles(), dict(tgt_lm.points),
             label="target"),
        [(s.name, s.deltas) for s in source_asset.blendshapes], fitting_fdps(src_lm),
        CloneSettings(), [])
    base = neutral(target_copy, "/Face/mediapipe_face")
    scale = float(np.abs(base).max())
    for name in ("jawOpen", "eyeBlink_L", "mouthSmile_R"):
        assert_f32_close(usdskel_points(target_copy, "/Face/mediapipe_face", {name: 1.0}),
                         base + expected.deltas[name], scale=scale)
    prim = target_copy.GetPrimAtPath(paths[0])
    data = prim.GetAllAuthoredMetadata()["customData"]
    assert data["source_shape"] == source_asset.blendshapes[0].name
    assert data["cloned_from"].endswith("ict_face.usda:/Face/ict_face")


def test_clone_prims_fits_detected_points_as_a_run_does(usd_faces):
    """Landmarks that say they were detected get a run's detected settings (detected_smoothing
    and its outlier weights, the lip corners from the fit), and the other prim's typed points
    are detected too (detect_both), as in ``run``; ``detect_both=False`` fits the typed ones."""
    from fmc_pipeline.authoring import _default_settings
    from fmc_pipeline.landmarks.detect import detect_face_landmarks

    tgt_lm = load_landmarks(SAMPLE / "mediapipe_face.landmarks.json")
    detected = Landmarks(dict(tgt_lm.points), detected_by="a detector")
    source_asset = read_face(usd_faces / "ict_face.usda")
    target_asset = read_face(usd_faces / "mediapipe_face.usda")
    src_lm = load_landmarks(SAMPLE / "ict_face.landmarks.json")
    jaw = [s for s in source_asset.blendshapes if s.name == "jawOpen"]
    as_detected = CloneSettings(**CloningOptions().detected_settings(True))
    assert _default_settings(src_lm, detected) == as_detected
    assert _default_settings(src_lm, tgt_lm) == CloneSettings()
    assert _default_settings(detected, src_lm) == dataclasses.replace(  # a typed target's corners
        CloneSettings(), smoothing=CloningOptions().detected_smoothing,
        outlier_scale=CloningOptions().detected_outlier_scale)

    def core(source_points, settings):
        return clone(
            Face(source_asset.mesh.points, source_asset.mesh.triangles(), dict(source_points),
                 {"eyes": np.arange(9409, 12549)}, "source"),
            Face(target_asset.mesh.points, target_asset.mesh.triangles(),
                 dict(tgt_lm.points), label="target"),
            [(s.name, s.deltas) for s in jaw], fitting_fdps(src_lm), settings,
            []).deltas["jawOpen"]

    source_detected = detect_face_landmarks(source_asset, source="ict_face.usda").points
    assert source_detected != src_lm.points
    for detect_both, source_points in ((True, source_detected), (False, src_lm.points)):
        target = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(usd_faces / "mediapipe_face.usda")))
        clone_prims(Usd.Stage.Open(str(usd_faces / "ict_face.usda")), "/Face/ict_face", target,
                    "/Face/mediapipe_face", target_landmarks=detected,
                    source_parts={"eyes": range(9409, 12549)}, detect_both=detect_both)
        authored = usdskel_points(target, "/Face/mediapipe_face", {"jawOpen": 1.0})
        base = neutral(target, "/Face/mediapipe_face")
        scale = float(np.abs(base).max())
        assert_f32_close(authored, base + core(source_points, as_detected), scale=scale)
        # and not the typed settings
        assert np.abs(core(source_points, CloneSettings()) - (authored - base)).max() \
            > 1e-4 * scale


def test_clone_prims_needs_landmarks(usd_faces):
    source = Usd.Stage.Open(str(usd_faces / "ict_face.usda"))
    bare = quad_stage()
    with pytest.raises(LandmarkError, match="no fmc:landmarks attributes"):
        clone_prims(source, "/Face/ict_face", bare, "/Head/Face")
    with pytest.raises(AssetError, match="no prim at /Nope"):
        clone_prims(source, "/Nope", bare, "/Head/Face")


def test_the_module_example_runs_as_written(usd_faces, tmp_path, monkeypatch):
    """The docstring's example (copied into the README) runs verbatim on the sample faces."""
    for name in ("ict_face.usda", "mediapipe_face.usda"):
        (tmp_path / name).write_bytes((usd_faces / name).read_bytes())
    before = (tmp_path / "mediapipe_face.usda").read_bytes()
    doc = authoring.__doc__
    code = doc[doc.index("::\n\n") + 4:]
    lines = [line[4:] for line in code.splitlines()]
    example = "\n".join(lines).strip()
    assert len(example.splitlines()) <= 10
    monkeypatch.chdir(tmp_path)
    printed = []
    exec(compile(example, "authoring example", "exec"), {"print": printed.append})
    assert printed == ["53 blendshapes, e.g. /Face/mediapipe_face/browDown_L"]
    assert (tmp_path / "mediapipe_face.usda").read_bytes() == before
    stage = Usd.Stage.Open(str(tmp_path / "mediapipe_face.shapes.usda"))
    assert validation_errors(stage) == []
    assert len(read_face(tmp_path / "mediapipe_face.shapes.usda").blendshapes) == 53
    assert sorted(os.listdir(tmp_path)) == ["ict_face.usda", "mediapipe_face.shapes.usda",
                                            "mediapipe_face.usda"]
