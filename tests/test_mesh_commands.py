"""Every command speaks meshes: ``preview``, ``animate`` and ``synthesize`` take ``--mesh`` as
``evaluate`` and the config's ``target.mesh`` do, and ``preview`` of a whole avatar frames the
face (the mesh its shapes move most), not the body around it. On ICT's parts as one avatar
(benchmarks/multimesh.py)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from matplotlib.image import imread

from benchmarks.multimesh import build_avatar, write_config
from fmc_pipeline.cli import main
from fmc_pipeline.config import load_config
from fmc_pipeline.io import ReadOptions, read_face
from fmc_pipeline.pipeline import run
from fmc_pipeline.preview import face_focus

BUT_THE_HAT = ["skin", "eyeLeft", "eyeRight", "teeth", "occlusion"]


@pytest.fixture(scope="module")
def avatar(tmp_path_factory):
    folder = tmp_path_factory.mktemp("mesh_commands")
    built = build_avatar(folder)
    run(load_config(write_config(folder, built, outputs=("out/avatar.glb",),
                                 shapes=["jawOpen", "eyeBlink_L"])))
    return folder, built


def _mesh_args(names):
    return [arg for name in names for arg in ("--mesh", name)]


def test_preview_frames_the_face_of_a_whole_avatar(avatar, tmp_path):
    folder, _ = avatar
    glb = folder / "out" / "avatar.glb"
    out = read_face(glb)
    np.testing.assert_array_equal(face_focus(out), out.mesh.groups["skin"])
    assert main(["preview", str(glb), "--shapes", "jawOpen", "-o", str(tmp_path / "all.png")]) == 0
    assert main(["preview", str(glb), "--shapes", "jawOpen", *_mesh_args(BUT_THE_HAT),
                 "-o", str(tmp_path / "no_hat.png")]) == 0
    everything, without_hat = imread(tmp_path / "all.png"), imread(tmp_path / "no_hat.png")
    # framed on the skin either way: the hat, 4 cm above the head, is out of the picture, so
    # leaving it out changes no pixel (framed on everything, the face would shrink)
    np.testing.assert_array_equal(everything, without_hat)


def test_synthesize_and_animate_work_on_the_meshes_named(avatar, tmp_path, capsys):
    folder, built = avatar
    made = tmp_path / "skin_mpeg4.glb"
    # the avatar's feature points index its skin, the first mesh: without the pupils (on the
    # eye meshes) they hold for --mesh skin
    marks = json.loads(built["landmarks"].read_text())
    for pupil in ("3.5", "3.6"):
        marks["points"].pop(pupil)
    (tmp_path / "skin.landmarks.json").write_text(json.dumps(marks))
    assert main(["synthesize", str(built["gltf"]), "--mesh", "skin", "--landmarks",
                 str(tmp_path / "skin.landmarks.json"), "-o", str(made)]) == 0
    skin = read_face(made, ReadOptions(mesh="skin"))
    assert skin.mesh.vertex_count == built["meshes"]["skin"]
    shapes = {s.name: s.deltas for s in skin.blendshapes}
    assert "open_jaw" in shapes and np.abs(shapes["open_jaw"]).max() > 0
    hat = read_face(made, ReadOptions(mesh="hat"))  # untouched: no MPEG-4 shape on it
    assert "open_jaw" not in {s.name for s in hat.blendshapes}
    stream = tmp_path / "jaw.fap"
    mask = ["0"] * 68
    mask[2] = "1"  # FAP 3, open_jaw
    stream.write_text("2.1 jaw 25 2\n" + " ".join(mask) + "\n0 0\n" + " ".join(mask)
                      + "\n1 600\n")
    animated = tmp_path / "anim.glb"
    assert main(["animate", str(made), str(stream), "--mesh", "skin", "-o", str(animated)]) == 0
    assert "baked 2 frames" in capsys.readouterr().out
    assert main(["animate", str(made), str(stream), "--mesh", "nose", "-o",
                 str(tmp_path / "x.glb")]) == 2
    assert "no mesh named 'nose'" in capsys.readouterr().err
