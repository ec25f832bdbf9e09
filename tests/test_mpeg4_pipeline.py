"""The MPEG-4 sample end to end: synthesize on ICT, clone onto MediaPipe (configs/mpeg4.yaml),
bake a FAP stream (USD and glTF), and check the baked animation evaluates to the stream."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from pxr import Usd, UsdSkel

from fmc_pipeline.cli import main
from fmc_pipeline.io import read_face
from fmc_pipeline.mpeg4.fapstream import FapFrame, FapStream, write_fap
from fmc_pipeline.mpeg4.playback import stream_weights

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mpeg4_face(tmp_path_factory) -> Path:
    """configs/mpeg4.yaml run in a copy of configs/: the MediaPipe face with MPEG-4 shapes."""
    folder = tmp_path_factory.mktemp("mpeg4")
    shutil.copytree(REPO / "configs", folder / "configs")
    assert main(["run", "-q", str(folder / "configs" / "mpeg4.yaml")]) == 0
    return folder / "out"


def test_sample_writes_fap_named_shapes_with_their_fap(mpeg4_face):
    # the target is a centimetre stage: its USD keeps centimetres, glTF is metres
    for name, centimetre in (("mediapipe_mpeg4.glb", 0.01), ("mediapipe_mpeg4.usda", 1.0)):
        asset = read_face(mpeg4_face / name)
        by_name = {s.name: s for s in asset.blendshapes}
        assert {"open_jaw", "raise_b_midlip", "close_t_l_eyelid", "viseme_PP", "viseme_ou",
                "expression_joy", "expression_surprise"} <= set(by_name), name
        assert by_name["open_jaw"].metadata["fap"] == 3
        assert by_name["open_jaw"].metadata["amplitude"] > 0
        assert by_name["viseme_PP"].metadata["viseme"] == 1
        assert by_name["expression_joy"].metadata["expression"] == 1
        # open_jaw drops the target's chin (FDP 2.1 = MediaPipe landmark 152)
        assert by_name["open_jaw"].deltas[152, 1] < -0.1 * centimetre
    # ICT has a rig, so the config's `synthesize: {from: auto}` solved the shapes from it.
    report = json.loads((mpeg4_face / "mediapipe_mpeg4.report.json").read_text())
    jaw = report["rig_solve"]["shapes"]["open_jaw"]
    assert jaw["made"] == "rig+bump" and max(jaw["weights"], key=jaw["weights"].get) == "jawOpen"


def _stream() -> FapStream:
    frames = [FapFrame(0, {3: 0.0, 31: 0.0}), FapFrame(1, {3: 512.0, 31: 100.0}),
              FapFrame(2, {3: 1024.0, 31: -50.0})]
    return FapStream("2.1", "test", 25.0, tuple(frames))


def test_baked_usd_evaluates_to_the_stream(mpeg4_face, tmp_path, capsys):
    stream_file = tmp_path / "s.fap"
    write_fap(stream_file, _stream())
    out = tmp_path / "joy.usda"
    assert main(["animate", str(mpeg4_face / "mediapipe_mpeg4.usda"), str(stream_file),
                 "-o", str(out)]) == 0
    asset = read_face(mpeg4_face / "mediapipe_mpeg4.usda")
    weights, _ = stream_weights(_stream(), [s.metadata for s in asset.blendshapes])
    stage = Usd.Stage.Open(str(out))
    assert stage.GetTimeCodesPerSecond() == 25.0 and stage.GetEndTimeCode() == 2.0
    mesh = next(p for p in stage.Traverse() if p.GetTypeName() == "Mesh")
    binding = UsdSkel.BindingAPI(mesh)
    (anim,) = [UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation)]
    order = list(anim.GetBlendShapesAttr().Get())
    column = {s.name: k for k, s in enumerate(asset.blendshapes)}
    query = UsdSkel.BlendShapeQuery(binding)
    for frame in range(3):
        baked = np.array(anim.GetBlendShapeWeightsAttr().Get(Usd.TimeCode(frame)))
        expected = weights[frame, [column[n] for n in order]]
        np.testing.assert_allclose(baked, expected, atol=1e-6)
        # UsdSkel's own evaluation at frame k: neutral + sum of weight x delta
        from pxr import UsdGeom, Vt
        sub, shape_idx, sub_idx = query.ComputeSubShapeWeights(Vt.FloatArray(baked.tolist()))
        points = Vt.Vec3fArray(UsdGeom.Mesh(mesh).GetPointsAttr().Get())
        assert query.ComputeDeformedPoints(sub, shape_idx, sub_idx,
                                           query.ComputeBlendShapePointIndices(),
                                           query.ComputeSubShapePointOffsets(), points)
        want = asset.mesh.points + np.tensordot(weights[frame],
                                                np.stack([s.deltas for s in asset.blendshapes]), 1)
        np.testing.assert_allclose(np.array(points), want, atol=1e-4)
    assert weights[2, column["open_jaw"]] == pytest.approx(
        1024.0 / asset.blendshapes[column["open_jaw"]].metadata["amplitude"])


def test_baked_gltf_passes_the_validator(mpeg4_face, tmp_path, capsys, gltf_validator):
    out = tmp_path / "joy.glb"
    joy = REPO.parent / "shared" / "data" / "xface-mpeg4" / "Faps" / "joy.fap"
    assert main(["animate", str(mpeg4_face / "mediapipe_mpeg4.glb"), str(joy), "-o",
                 str(out)]) == 0
    printed = capsys.readouterr().out
    assert "baked 108 frames at 25 fps" in printed
    report = gltf_validator(out)
    assert report["issues"]["numErrors"] == 0 and report["issues"]["numWarnings"] == 0


def test_synthesize_command_writes_the_source_shapes(tmp_path, capsys):
    out = tmp_path / "ict_mpeg4.glb"
    assert main(["synthesize", str(REPO / "configs/sample/ict_face.glb"), "--landmarks",
                 str(REPO / "configs/sample/ict_face.landmarks.json"), "--rigid", "9409:12549",
                 "-o", str(out), "-q"]) == 0
    asset = read_face(out)
    assert len(asset.blendshapes) == 68
    eyes = np.arange(9409, 12549)
    # the eyeballs are not skin: only the eyeball thrusts (FAPs 27, 28) move them, rigidly
    moving_eyes = [s.name for s in asset.blendshapes if np.any(s.deltas[eyes])]
    assert moving_eyes == ["thrust_l_eyeball", "thrust_r_eyeball"]


def test_synthesize_with_shapes_given_is_a_config_error(tmp_path, capsys):
    config = tmp_path / "c.yaml"
    config.write_text(f"""version: 1
source:
  path: {REPO / 'configs/sample/ict_face.glb'}
  landmarks: {REPO / 'configs/sample/ict_face.landmarks.json'}
  synthesize: true
  blendshapes: [{REPO / 'configs/sample/mediapipe_face.obj'}]
target:
  path: {REPO / 'configs/sample/mediapipe_face.usda'}
outputs: [{{path: out.glb}}]
""")
    assert main(["validate", str(config)]) == 2
    assert "source.synthesize: line 5: synthesize makes the shapes" in capsys.readouterr().err
