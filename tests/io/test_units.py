"""Units and frames across formats (io/units.py): a USD asset authored in centimetres (the shipped
sample's target), Z-up, or under a transform is written as glTF in metres, Y-up, where the stage
puts it; a glTF face written as USD says metres, Y-up. Checked against the stage's own metadata
and world bounding boxes (UsdGeom.BBoxCache)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom

from fmc_pipeline.io import read_face, write_face
from fmc_pipeline.io.units import Z_UP_TO_Y_UP
from fmc_pipeline.model import BlendShape, FaceAsset

REPO = Path(__file__).resolve().parents[2]
SAMPLE = REPO / "configs" / "sample"


def _stage_box_in_metres_y_up(path: Path) -> np.ndarray:
    """(2, 3) world box of every mesh of the stage, in metres, turned Y-up."""
    stage = Usd.Stage.Open(str(path))
    cache = UsdGeom.BBoxCache(Usd.TimeCode.Default(), ["default"])
    corners = []
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            box = cache.ComputeWorldBound(prim).ComputeAlignedRange()
            corners += [[box.GetMin()[k] if (c >> k) & 1 == 0 else box.GetMax()[k]
                         for k in range(3)] for c in range(8)]
    corners = np.array(corners)
    corners *= UsdGeom.GetStageMetersPerUnit(stage)
    if UsdGeom.GetStageUpAxis(stage) == "Z":
        corners = corners @ Z_UP_TO_Y_UP.T
    return np.array([corners.min(axis=0), corners.max(axis=0)])


def _box(points: np.ndarray) -> np.ndarray:
    return np.array([points.min(axis=0), points.max(axis=0)])


@pytest.fixture(scope="module")
def sample():
    return read_face(SAMPLE / "mediapipe_face.usda")


def _with_shape(asset: FaceAsset) -> FaceAsset:
    deltas = np.zeros_like(asset.mesh.points)
    deltas[:, 1] = 0.5  # half a unit up, in the stage's units
    return FaceAsset(asset.mesh, (BlendShape("up", deltas),), asset.path, asset.format,
                     asset.document, asset.metadata)


def test_a_centimetre_usd_face_is_written_as_glb_in_metres(sample, tmp_path):
    assert sample.metadata["units"] == {"meters_per_unit": 0.01, "up_axis": "Y"}
    write_face(tmp_path / "face.glb", _with_shape(sample))
    glb = read_face(tmp_path / "face.glb")
    np.testing.assert_allclose(_box(glb.mesh.points),
                               _stage_box_in_metres_y_up(SAMPLE / "mediapipe_face.usda"),
                               rtol=0, atol=1e-6)
    assert 0.1 < np.ptp(glb.mesh.points[:, 0]) < 0.3  # a face's width in metres, not 15 m
    np.testing.assert_allclose(glb.mesh.points, 0.01 * sample.mesh.points, rtol=0, atol=1e-6)
    np.testing.assert_allclose(glb.blendshapes[0].deltas[:, 1], 0.005, rtol=0, atol=1e-7)
    # and back: the GLB's USD says metres, Y-up, and stands where the sample does
    write_face(tmp_path / "again.usda", glb)
    stage = Usd.Stage.Open(str(tmp_path / "again.usda"))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0 and UsdGeom.GetStageUpAxis(stage) == "Y"
    np.testing.assert_allclose(_stage_box_in_metres_y_up(tmp_path / "again.usda"),
                               _stage_box_in_metres_y_up(SAMPLE / "mediapipe_face.usda"),
                               rtol=0, atol=1e-6)


def test_a_z_up_stage_under_a_transform_lands_y_up_where_the_stage_puts_it(sample, tmp_path):
    """The sample turned Z-up (a DCC's convention) and moved by an xform on its mesh: the GLB
    holds the stage's world placement, turned Y-up, and the deltas turned with it."""
    stage = Usd.Stage.Open(str(SAMPLE / "mediapipe_face.usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    UsdGeom.Xformable(mesh).AddTransformOp().Set(
        Gf.Matrix4d().SetRotate(Gf.Rotation(Gf.Vec3d(1, 0, 0), 90))
        * Gf.Matrix4d().SetTranslate(Gf.Vec3d(3.0, -2.0, 150.0)))
    stage.GetRootLayer().Export(str(tmp_path / "z_up.usda"))
    face = read_face(tmp_path / "z_up.usda")
    assert face.metadata["units"]["up_axis"] == "Z"
    write_face(tmp_path / "z_up.glb", _with_shape(face))
    glb = read_face(tmp_path / "z_up.glb")
    np.testing.assert_allclose(_box(glb.mesh.points),
                               _stage_box_in_metres_y_up(tmp_path / "z_up.usda"),
                               rtol=0, atol=1e-6)
    # 1.5 m up in the stage's Z is 1.5 m up in glTF's Y; the face's own Y turned to the stage's Z
    # by the xform, then to glTF's Y: the "up" shape still points up, 5 mm
    assert 1.4 < np.median(glb.mesh.points[:, 1]) < 1.6
    expected = np.tile([0.0, 0.005, 0.0], (face.mesh.vertex_count, 1))
    np.testing.assert_allclose(glb.blendshapes[0].deltas, expected, rtol=0, atol=1e-7)
