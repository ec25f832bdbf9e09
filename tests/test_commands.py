"""evaluate and preview through the real CLI, on the shipped sample."""

import json

import numpy as np
import pytest

from fmc_pipeline.cli import main
from fmc_pipeline.io import read_face, write_face
from fmc_pipeline.model import BlendShape, FaceAsset


def test_evaluate_against_the_runs_own_output_scores_zero(sample_run, capsys, tmp_path):
    config = str(sample_run.workspace.root / "config.yaml")
    scores = tmp_path / "scores.json"
    assert main(["evaluate", config, "--reference", str(sample_run.glb),
                 "--json", str(scores), "--max-shapes", "3"]) == 0
    out = capsys.readouterr().out
    assert "overall (pooled)" in out and "lips motion %" in out
    result = json.loads(scores.read_text())
    assert result["shapes_scored"] == 53
    assert result["overall"]["motion"] < 1e-3  # float32 storage only
    assert result["overall"]["eq11"] < 1e-4


def test_evaluate_sees_a_wrong_shape(sample_run, capsys, tmp_path):
    """Halve one reference shape: its motion error must come out near 50 % of the reference
    magnitude (|d - d/2| / |d/2| = 100 %), the others stay near zero."""
    reference = read_face(sample_run.glb)
    shapes = [BlendShape(s.name, s.deltas / 2 if s.name == "jawOpen" else s.deltas)
              for s in reference.blendshapes]
    halved = tmp_path / "halved.glb"
    write_face(halved, FaceAsset(reference.mesh, tuple(shapes)))
    scores = tmp_path / "scores.json"
    config = str(sample_run.workspace.root / "config.yaml")
    assert main(["evaluate", config, "--reference", str(halved), "--json", str(scores)]) == 0
    shapes = json.loads(scores.read_text())["shapes"]
    assert abs(shapes["jawOpen"]["motion"] - 100.0) < 0.1
    assert shapes["mouthSmile_L"]["motion"] < 1e-3


def test_evaluate_refuses_a_reference_of_another_mesh(sample_run, capsys, tmp_path):
    config = str(sample_run.workspace.root / "config.yaml")
    other = sample_run.workspace.path("in/ict_face.glb")
    assert main(["evaluate", config, "--reference", str(other)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "ict_face.glb: --reference: has 12549 vertices" in err


@pytest.mark.parametrize("victim", ["config.yaml", "in/mediapipe_face.obj",
                                    "in/mediapipe_face.landmarks.json", "in/ict_face.glb",
                                    "out/face.glb"])
def test_evaluate_never_writes_over_an_input(sample_run, capsys, victim):
    """Every file the config reads, and the reference, is refused as --json (exit 2)."""
    config = sample_run.workspace.root / "config.yaml"
    target = sample_run.workspace.root / victim
    before = target.read_bytes()
    assert main(["evaluate", str(config), "--reference", str(sample_run.glb),
                 "--json", str(target)]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert target.read_bytes() == before


def test_commands_refuse_their_own_inputs_as_outputs(sample_run, capsys, tmp_path):
    stream = tmp_path / "s.fap"
    stream.write_text("2.1 s 25 1\n" + " ".join(["0"] * 68) + "\n0\n")
    before = stream.read_bytes()
    assert main(["preview", str(sample_run.glb), "--stream", str(stream), "-o", str(stream)]) == 2
    assert "pictures are written as .png" in capsys.readouterr().err
    png = tmp_path / "s.png"
    png.write_bytes(b"not mine")
    assert main(["preview", str(sample_run.glb), str(png), "-o", str(png)]) == 2
    assert "would overwrite the input" in capsys.readouterr().err
    assert stream.read_bytes() == before and png.read_bytes() == b"not mine"


def test_a_read_only_output_is_refused_not_replaced(sample_run, capsys, tmp_path):
    locked = tmp_path / "locked.json"
    locked.write_text("{}")
    locked.chmod(0o444)
    config = str(sample_run.workspace.root / "config.yaml")
    assert main(["evaluate", config, "--reference", str(sample_run.glb),
                 "--json", str(locked)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "read-only" in err
    assert locked.read_text() == "{}"


def test_landmarks_of_another_mesh_name_the_file(tmp_path, capsys):
    from pathlib import Path

    sample = Path(__file__).resolve().parents[1] / "configs" / "sample"
    assert main(["synthesize", str(sample / "mediapipe_face.obj"), "--landmarks",
                 str(sample / "ict_face.landmarks.json"), "-o", str(tmp_path / "x.glb")]) == 2
    err = capsys.readouterr().err
    assert "ict_face.landmarks.json" in err and err.count("\n") == 1
    assert not (tmp_path / "x.glb").exists()


def test_preview_renders_source_and_clone_side_by_side(sample_run, capsys, tmp_path):
    from matplotlib.image import imread

    grid = tmp_path / "grid.png"
    source = sample_run.workspace.path("in/ict_face.glb")
    assert main(["preview", str(source), str(sample_run.glb), "--shapes",
                 "jawOpen,eyeBlink_L", "-o", str(grid)]) == 0
    image = imread(grid)
    assert image.shape[0] > image.shape[1] > 100  # 3 rows (neutral + 2 shapes) x 2 faces
    assert np.ptp(image[..., :3]) > 0.5


def test_preview_names_a_missing_shape(sample_run, capsys, tmp_path):
    assert main(["preview", str(sample_run.glb), "--shapes", "nope", "-o",
                 str(tmp_path / "g.png")]) == 2
    assert "--shapes: has no shape 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "g.png").exists()


def test_inspect_names_the_meshes_a_file_holds_and_what_a_landmarks_file_is(shared_data,
                                                                           capsys):
    """An OBJ's groups, the names --mesh (target.mesh) chooses, with their sizes: ICT's head
    is 12 material groups; and a landmarks file's mesh, and whether it was detected."""
    assert main(["inspect", str(shared_data / "ict-facekit" / "generic_neutral_mesh.obj")]) == 0
    line = capsys.readouterr().out
    assert line.count("\n") == 1
    assert "26719 vertices" in line and "12 groups (--mesh): M_Face (9409 vertices)," in line
    assert "M_EyeLashes (1368 vertices)" in line
    from conftest import SAMPLE

    assert main(["inspect", str(SAMPLE / "ict_face.landmarks.json")]) == 0
    assert capsys.readouterr().out.endswith(": 59 feature points for mesh 'ict_face'\n")
    assert main(["inspect", str(SAMPLE / "ict_face.glb")]) == 0  # its names: --mesh says them
    assert capsys.readouterr().out.endswith(": 12549 vertices, 24724 faces, 53 blendshapes\n")


def test_an_output_that_is_a_folder_or_under_a_file_is_refused_first(tmp_path, capsys):
    """Before any reading: one line, exit 2, nothing made (synthesize and animate share it)."""
    from conftest import SAMPLE

    (tmp_path / "x.glb").mkdir()
    (tmp_path / "blocker").write_text("")
    base = ["synthesize", str(SAMPLE / "mediapipe_face.obj"), "--landmarks",
            str(SAMPLE / "mediapipe_face.landmarks.json"), "-o"]
    assert main(base + [str(tmp_path / "x.glb")]) == 2
    assert capsys.readouterr().err == f"error: {tmp_path / 'x.glb'}: --output: is a folder\n"
    assert main(base + [str(tmp_path / "blocker" / "y.glb")]) == 2
    assert capsys.readouterr().err == (f"error: {tmp_path / 'blocker' / 'y.glb'}: --output: "
                                       f"{tmp_path / 'blocker'} is not a folder\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker", "x.glb"]
    assert not any((tmp_path / "x.glb").iterdir())
