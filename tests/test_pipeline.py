"""What a run writes: the report, the output files, their morph target names, staging."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pygltflib
import pytest
from gltf_validator import assert_valid

from fmc_pipeline.cli import main
from fmc_pipeline.cloning.clone import CloneSettings
from fmc_pipeline.config import load_config
from fmc_pipeline.outputs import clean
from fmc_pipeline.pipeline import prepare, settings_from

REPO = Path(__file__).resolve().parents[1]
SOURCE_GLB = REPO / "configs" / "sample" / "ict_face.glb"


def _target_names(path: Path) -> list[str]:
    return [name for mesh in pygltflib.GLTF2.load(str(path)).meshes
            for name in (mesh.extras or {}).get("targetNames", [])]


def test_the_report_holds_the_run(sample_run):
    report = sample_run.report
    assert sample_run.exit_code == 0
    for key in ("moving_vertices", "correspondences", "iterations", "fallback_vertices"):
        assert type(report[key]) is int and report[key] >= 0, key
    assert report["correspondences"] > 0 and report["moving_vertices"] > 0
    timings = report["timings_s"]
    for key in ("fit", "clone", "total"):
        assert isinstance(timings[key], float) and timings[key] >= 0, key
    assert timings["total"] >= timings["fit"] + timings["clone"]
    assert report["blendshapes"] == _target_names(SOURCE_GLB)
    assert isinstance(report["warnings"], list)
    assert all(isinstance(w, str) for w in report["warnings"])
    for face in ("source", "target"):
        fapu = report["fapu"][face]
        for unit in ("irisd0", "es0", "ens0", "mns0", "mw0"):
            assert isinstance(fapu[unit], float) and fapu[unit] > 0, (face, unit)
    assert report["outputs"] == [str(sample_run.glb)]


def test_the_glb_has_the_source_shapes_in_order(sample_run):
    names = _target_names(SOURCE_GLB)
    assert len(names) == 53
    assert _target_names(sample_run.glb) == names


def test_the_glb_passes_the_khronos_validator(sample_run):
    assert_valid(sample_run.glb)  # 0 errors, 0 warnings


def test_every_output_and_its_companion_files_land_together(workspace, capsys):
    config = workspace.small_config(outputs=[{"path": "out/face.obj"},
                                             {"path": "out/gltf/face.gltf"}])
    assert main(["run", config]) == 0
    written = [workspace.path(p) for p in ("out/face.obj", "out/face_jaw.obj",
                                           "out/gltf/face.gltf", "out/gltf/face.bin")]
    report = json.loads(workspace.path("out/face.report.json").read_text())
    assert report["outputs"] == [str(p) for p in written]
    assert capsys.readouterr().out.splitlines()[-5:] == [
        f"wrote {p}" for p in [*written, workspace.path("out/face.report.json")]]
    assert workspace.files() == {"config.yaml", "out", "out/gltf", "out/face.obj",
                                 "out/face_jaw.obj", "out/gltf/face.gltf", "out/gltf/face.bin",
                                 "out/face.report.json"}  # no staging folder left
    assert_valid(workspace.path("out/gltf/face.gltf"))
    gltf = pygltflib.GLTF2.load(str(workspace.path("out/gltf/face.gltf")))
    assert gltf.meshes[0].extras["targetNames"] == ["jaw"]
    assert gltf.meshes[0].extras["fmc"] == [{"cloned_from": "small.obj", "source_shape": "jaw"}]
    assert str(workspace.root) not in workspace.path("out/gltf/face.gltf").read_text()


def test_prepare_reads_and_checks_without_writing(workspace):
    job = prepare(load_config(workspace.config()))
    assert len(job.names) == 53
    assert job.source.asset.mesh.vertex_count == 12549
    assert job.target.asset.mesh.vertex_count == 468
    assert list(job.source_parts) == ["eyes"] and len(job.source_parts["eyes"]) == 3140
    assert job.target_parts == {}
    assert workspace.files() == {"config.yaml"}


def test_every_cloning_option_reaches_the_core(workspace):
    cloning = {"moving_threshold": 0.002, "ray_length": 0.25, "normal_offsets": True,
               "projection": {"ray_length": 0.5, "closest_ratio": 0.0}, "slide_rounds": 0,
               "refine": {"enabled": True, "pairs_per_round": 7, "max_rounds": 3,
                          "min_spacing": 0.01},
               "contours": {"walk": "greedy", "pairs": True, "spacing": 0.1},
               "smoothing": 0.5, "detected_smoothing": 7.0, "detected_outlier_scale": 3.0,
               "detected_mouth_corners": "fit",
               "transport": "rotation",
               "auto_residual": 0.02,
               "register": {"enabled": False, "stiffness": [10, 1], "iterations": 2,
                            "landmark_weight": 0.5, "max_distance": 0.2, "contour_weight": 3,
                            "spacing": 0.3, "fine_spacing": 0.1, "fine_stiffness": [2, 0.5]},
               "interior": {"enabled": False, "max_distance": 0.5, "fade": 2.0, "width": 0.2},
               "contact": False}
    config = load_config(workspace.config(cloning=cloning))
    settings = settings_from(config)
    # detected feature points on either face: the same, but detected_smoothing, its outlier
    # weights and the lip contours' corners from the fit
    detected = settings_from(config, detected=True)
    assert detected == dataclasses.replace(settings, smoothing=7.0, outlier_scale=3.0,
                                           mouth_corners="fit")
    assert settings == CloneSettings(
        moving_threshold=0.002, ray_length=0.25, refine=True, pairs_per_round=7, max_rounds=3,
        min_spacing=0.01, projection_ray_length=0.5, normal_offsets=True, contour_pairs=True,
        contour_walk="greedy", contour_spacing=0.1, smoothing=0.5, slide_rounds=0,
        projection_closest_ratio=0.0, transport="rotation", auto_residual=0.02, register=False,
        register_stiffness=(10.0, 1.0), register_iterations=2, register_landmark_weight=0.5,
        register_max_distance=0.2, register_contour_weight=3.0, register_spacing=0.3,
        register_fine_spacing=0.1, register_fine_stiffness=(2.0, 0.5),
        interior=False, interior_max_distance=0.5, interior_fade=2.0, interior_width=0.2,
        contact=False)
    defaults = CloneSettings()
    unchanged = [name for name in CloneSettings.__dataclass_fields__
                 if getattr(settings, name) == getattr(defaults, name)
                 and getattr(detected, name) == getattr(defaults, name)]
    assert unchanged == [], f"set these in the test config too: {unchanged}"


def test_clean_resolves_the_folder_and_keeps_the_name(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").symlink_to(tmp_path / "a")
    (tmp_path / "a" / "file").write_text("")
    (tmp_path / "link").symlink_to(tmp_path / "a" / "file")
    assert clean(tmp_path / "a" / ".." / "out" / "x.glb") == tmp_path / "out" / "x.glb"
    assert clean(tmp_path / "b" / "x.glb") == tmp_path / "a" / "x.glb"
    assert clean(tmp_path / "link") == tmp_path / "link"  # a symlinked file stays the link


def test_shared_data_is_found(shared_data):
    assert shared_data.is_dir() and shared_data.name == "data"


def test_shared_data_missing_is_a_failure_not_a_skip(tmp_path):
    from conftest import shared_data_folder

    with pytest.raises(pytest.fail.Exception, match="shared data folder .* is missing"):
        shared_data_folder(tmp_path / "nowhere")
