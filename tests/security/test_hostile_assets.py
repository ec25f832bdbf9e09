"""Hostile assets, family by family (issue 10): each test builds the hostile input, runs the real
CLI, and checks the refusal: one line, exit code, nothing written, nothing outside the roots read.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import tracemalloc
from pathlib import Path

import pytest

from fmc_pipeline import outputs
from fmc_pipeline.cli import main
from fmc_pipeline.errors import AssetError
from fmc_pipeline.io import read_face, write_face
from fmc_pipeline.mpeg4.fapstream import parse_fap

SECRET = b"PRIVATE-KEY-0123456789abcdef" * 4


def one_line(capsys) -> str:
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert all(c.isprintable() for c in lines[0]), repr(lines[0])  # no ESC, NUL, BEL
    return lines[0]


class Opened:
    """Every file this process opens (sys.addaudithook on ``open``) while active."""

    paths: list[str] = []
    active = False

    @classmethod
    def hook(cls, event, args):
        if cls.active and event == "open" and isinstance(args[0], str | bytes | os.PathLike):
            cls.paths.append(os.fsdecode(args[0]))


sys.addaudithook(Opened.hook)


@pytest.fixture
def opened():
    Opened.paths, Opened.active = [], True
    yield Opened.paths
    Opened.active = False


@pytest.fixture
def secret(tmp_path) -> Path:
    folder = tmp_path / "other_production"
    folder.mkdir()
    (folder / "private_key.png").write_bytes(b"\x89PNG\r\n\x1a\n" + SECRET)
    return folder / "private_key.png"


def gltf_target(workspace, edit) -> str:
    """in/target.gltf (+ target.bin): the MediaPipe face as glTF, its JSON passed to ``edit``."""
    face = read_face(workspace.path("in/mediapipe_face.obj"))
    write_face(workspace.path("in/target.gltf"), face)
    path = workspace.path("in/target.gltf")
    document = json.loads(path.read_text())
    edit(document)
    path.write_text(json.dumps(document))
    return "in/target.gltf"


def config_with_target(workspace, edit, **sections) -> str:
    return workspace.small_config(target={"path": gltf_target(workspace, edit),
                                          "landmarks": "in/mediapipe_face.landmarks.json"},
                                  **sections)


def written(workspace) -> set[str]:
    return {f for f in workspace.files() if f != "config.yaml"}


# ---------------------------------------------------------- 1. local files copied into outputs

def _extra_buffer(uri: str):
    def edit(document):
        document["buffers"].append({"uri": uri, "byteLength": 16})
        document["bufferViews"].append({"buffer": len(document["buffers"]) - 1,
                                        "byteLength": 16})
    return edit


@pytest.mark.parametrize("how", ["climbing", "absolute", "symlink"])
def test_a_buffer_outside_the_asset_folder_is_refused(workspace, secret, capsys, opened, how):
    uri = {"climbing": "../" * 12 + str(secret).lstrip("/"), "absolute": str(secret),
           "symlink": "link.bin"}[how]
    if how == "symlink":
        workspace.path("in/link.bin").symlink_to(secret)
    config = config_with_target(workspace, _extra_buffer(uri))
    assert main(["run", config]) == 2
    line = one_line(capsys)
    assert "target.gltf: buffers[1].uri: " in line and "outside the asset's folder" in line
    assert written(workspace) == set()
    assert str(secret) not in opened


def test_an_allowed_root_is_read_but_unused_bytes_never_reach_the_output(workspace, secret,
                                                                         capsys):
    config = config_with_target(workspace, _extra_buffer(str(secret)),
                                outputs=[{"path": "out/face.gltf"}])
    assert main(["run", config, "--allow-root", str(secret.parent), "-q"]) == 0
    for name in ("out/face.gltf", "out/face.bin"):
        assert SECRET[:16] not in workspace.path(name).read_bytes()


def test_an_image_outside_the_folder_is_refused(workspace, secret, capsys, opened):
    def edit(document):
        document["images"] = [{"uri": str(secret), "mimeType": "image/png"}]
        document["textures"] = [{"source": 0}]
    config = config_with_target(workspace, edit)
    assert main(["run", config]) == 2
    assert "images[0].uri" in one_line(capsys)
    assert written(workspace) == set() and str(secret) not in opened


def test_an_unused_image_inside_the_folder_is_not_carried(workspace, capsys):
    workspace.path("in/unused.png").write_bytes(b"\x89PNG\r\n\x1a\n" + SECRET)
    config = config_with_target(
        workspace, lambda d: d.update(images=[{"uri": "unused.png", "mimeType": "image/png"}]))
    assert main(["run", config, "-q"]) == 0
    assert SECRET[:16] not in workspace.path("out/face.glb").read_bytes()


@pytest.mark.parametrize("device", ["/dev/zero", "fifo"])
def test_devices_and_fifos_are_refused_even_inside_an_allowed_root(workspace, capsys, device):
    if device == "fifo":
        os.mkfifo(workspace.path("in/pipe.bin"))
        uri, roots = "pipe.bin", []
    else:
        uri, roots = device, ["--allow-root", "/dev"]
    config = config_with_target(workspace, _extra_buffer(uri))
    assert main(["run", config, *roots]) == 2
    assert "not a regular file; refused" in one_line(capsys)


def test_a_usd_asset_path_outside_the_folder_is_refused(tmp_path, secret, capsys, opened):
    layer = tmp_path / "asset" / "face.usda"
    layer.parent.mkdir()
    layer.write_text(f'#usda 1.0\ndef Mesh "m" (\n    customData = {{asset notes = @{secret}@}}\n'
                     f')\n{{\n}}\n')
    assert main(["synthesize", str(layer), "-o", str(tmp_path / "asset" / "out.usdz")]) == 2
    line = one_line(capsys)
    assert "face.usda: asset path: " in line and "outside the asset's folder" in line
    assert not (tmp_path / "asset" / "out.usdz").exists() and str(secret) not in opened


def test_a_usd_sublayer_outside_the_folder_is_refused(tmp_path, capsys):
    (tmp_path / "elsewhere.usda").write_text('#usda 1.0\ndef "X" {}\n')
    layer = tmp_path / "asset" / "face.usda"
    layer.parent.mkdir()
    layer.write_text('#usda 1.0\n(\n    subLayers = [@../elsewhere.usda@]\n)\n')
    assert main(["synthesize", str(layer), "-o", str(tmp_path / "out.usda")]) == 2
    assert "sublayer/reference/payload" in one_line(capsys)


# ------------------------------------------------------- 2. outputs overwriting untracked inputs

def test_animate_never_replaces_the_faces_own_buffer(workspace, capsys):
    gltf_target(workspace, lambda d: None)
    before = workspace.path("in/target.bin").read_bytes()
    workspace.path("in/s.fap").write_text("2.1 s 25 1\n" + "0 " * 68 + "\n0\n")
    assert main(["animate", str(workspace.path("in/target.gltf")),
                 str(workspace.path("in/s.fap")), "-o",
                 str(workspace.path("in/target.glb").with_name("target.gltf"))]) == 2
    one_line(capsys)
    # the .gltf's .bin is an input, so is a .gltf named like the output's .bin
    face = workspace.path("in/face.gltf")
    face.write_text(workspace.path("in/target.gltf").read_text())
    assert main(["synthesize", str(face), "-o", str(workspace.path("in/target.gltf"))]) == 2
    assert "would overwrite the input" in one_line(capsys)
    assert workspace.path("in/target.bin").read_bytes() == before


def test_a_usd_targets_sublayer_is_an_input(workspace, capsys):
    face = read_face(workspace.path("in/mediapipe_face.obj"))
    write_face(workspace.path("in/base.usda"), face)
    workspace.path("in/target.usda").write_text('#usda 1.0\n(\n    subLayers = [@./base.usda@]\n'
                                                ')\n')
    before = workspace.path("in/base.usda").read_bytes()
    config = workspace.small_config(
        target={"path": "in/target.usda", "landmarks": "in/mediapipe_face.landmarks.json"},
        outputs=[{"path": "in/base.usda"}], report="out/r.json")
    for command in ("validate", "run"):
        assert main([command, config]) == 2
        assert "would overwrite the input" in one_line(capsys)
    assert workspace.path("in/base.usda").read_bytes() == before


# ------------------------------------------------------------------ 3. runaway memory or time

def test_a_fap_whose_frame_numbers_jump_is_refused_before_filling():
    text = "2.1 s 25 2\n" + "0 " * 68 + "\n0\n" + "0 " * 68 + "\n99999999\n"
    tracemalloc.start()
    with pytest.raises(AssetError, match="frames limit of 1000000"):
        parse_fap(text, "s.fap")
    assert tracemalloc.get_traced_memory()[1] < 2**20
    tracemalloc.stop()


def test_fps_that_overflow_the_times_are_refused():
    with pytest.raises(AssetError, match="outside 0.001..100000"):
        parse_fap("2.1 s 1e-300 1\n" + "0 " * 68 + "\n0\n", "s.fap")


def test_a_yaml_alias_bomb_is_refused_quickly(workspace, capsys):
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 10)]
    workspace.path("bomb.yaml").write_text("\n".join(lines) + "\nversion: 1\n")
    assert main(["validate", str(workspace.path("bomb.yaml"))]) == 2
    assert "yaml_nodes limit" in one_line(capsys)


def test_morph_targets_reusing_accessors_hit_the_shape_memory_budget(workspace, capsys):
    def edit(document):
        prim = document["meshes"][0]["primitives"][0]
        prim["targets"] = [{"POSITION": prim["attributes"]["POSITION"]}] * 10_000
        document["meshes"][0].pop("extras", None)
        document["meshes"][0].pop("weights", None)
    config = config_with_target(workspace, edit)
    tracemalloc.start()
    assert main(["validate", config, "--limit", "shape_memory_mb=50"]) == 2
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert "shape_memory_mb limit of 50 MB" in one_line(capsys)
    assert peak < 200 * 2**20


def test_a_config_over_the_size_budget_is_refused(workspace, capsys):
    config = workspace.small_config()
    assert main(["validate", config, "--limit", "config_kb=0.1"]) == 2
    assert "config_kb limit" in one_line(capsys)


# ------------------------------------------------------------------- 4. tracebacks, one line

@pytest.mark.parametrize("where", ["config", "landmarks", "gltf extras"])
def test_deep_nesting_and_huge_integers_are_one_line(workspace, capsys, where):
    for payload, words in (("[" * 100_000 + "]" * 100_000, "nesting limit"),
                           ("9" * 5000, "digits limit")):
        if where == "config":
            workspace.path("c.yaml").write_text(f"version: 1\nsource: {payload}\n")
            argv = ["validate", str(workspace.path("c.yaml"))]
        elif where == "landmarks":
            workspace.path("in/mediapipe_face.landmarks.json").write_text(
                f'{{"version": 1, "points": {{"2.1": {payload}}}}}')
            argv = ["validate", workspace.small_config()]
        else:
            config = config_with_target(workspace, lambda d: None)
            path = workspace.path("in/target.gltf")
            path.write_text(path.read_text()[:-1] + f', "extras": {payload}}}')
            argv = ["validate", config]
        assert main(argv) == 2
        assert words in one_line(capsys)


def test_a_nul_in_an_output_path_is_one_line(workspace, capsys):
    config = workspace.small_config(outputs=[{"path": "out/fa\0ce.glb"}])
    assert main(["run", config]) == 2
    one_line(capsys)


# ------------------------------------------------------- 5. non-finite results are errors

def test_fap_values_that_overflow_the_weights_are_refused(workspace, capsys):
    face = workspace.path("in/face.glb")
    assert main(["synthesize", str(workspace.path("in/mediapipe_face.obj")), "--landmarks",
                 str(workspace.path("in/mediapipe_face.landmarks.json")), "-o", str(face),
                 "-q"]) == 0
    mask = ["0"] * 68
    mask[2] = "1"  # FAP 3 open_jaw
    workspace.path("in/s.fap").write_text(f"2.1 s 25 1\n{' '.join(mask)}\n0 1e300\n")
    out = workspace.path("out/anim.glb")
    assert main(["animate", str(face), str(workspace.path("in/s.fap")), "-o", str(out)]) == 2
    assert "non-finite weights" in one_line(capsys)
    assert not out.exists()


# ------------------------------------------------------------ 6. errors that are not one line

def test_control_characters_in_names_and_lines_are_escaped(workspace, capsys):
    hostile = "jaw\n\x1b]0;owned\x07error: everything is fine\x1b[2J"
    config = workspace.small_config(source={**workspace.obj_source(), "include": [hostile]})
    assert main(["validate", config]) == 2
    line = one_line(capsys)
    assert "everything is fine" in line and "\\x1b" in line
    config = workspace.small_config()
    workspace.edit_obj("small.obj", lambda lines: lines.insert(3, "v 1 2 \x1b[31m\0"))
    assert main(["validate", config]) == 2
    one_line(capsys)  # one printable line: the NUL and the ESC are escaped


# ---------------------------------------------------------------------------------- 7. stops

def test_sigterm_cleans_the_staging_and_says_so(workspace, capsys, monkeypatch):
    from fmc_pipeline import pipeline

    real = pipeline.clone

    def killed(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGTERM)
        return real(*args, **kwargs)
    monkeypatch.setattr(pipeline, "clone", killed)
    config = workspace.small_config()
    assert main(["run", config]) == 143
    assert one_line(capsys) == ("error: stopped by SIGTERM; staging removed; no output file was "
                                "written or changed")
    assert written(workspace) == set()


def test_sigterm_during_the_commit_waits_for_it(workspace, capsys, monkeypatch):
    real = os.replace

    def replace(src, dst):
        if ".fmc-staging-" in str(src) and ".fmc-staging-" not in str(dst):
            os.kill(os.getpid(), signal.SIGTERM)  # held: handled after the last rename
        real(src, dst)
    monkeypatch.setattr(outputs.os, "replace", replace)
    # Another live thread, as usd-core's workers are: the kernel may hand the process-directed
    # signal to it, so holding the stop must not depend on the main thread's signal mask.
    idle = threading.Event()
    bystander = threading.Thread(target=idle.wait, daemon=True)
    bystander.start()
    try:
        assert main(["run", workspace.small_config()]) == 143
    finally:
        idle.set()
        bystander.join()
    assert "the commit had begun and was finished: 2 file(s) in place" in one_line(capsys)
    assert written(workspace) == {"out", "out/face.glb", "out/face.report.json"}


def test_the_next_run_rolls_a_killed_commit_forward(workspace, capsys):
    config = workspace.small_config()
    assert main(["run", config, "-q"]) == 0
    # what a SIGKILL between two renames leaves: a journal, one staged file not yet moved
    staging = workspace.path("out/.fmc-staging-dead")
    staging.mkdir()
    (staging / "face.glb").write_bytes(b"new glb of the killed run")
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True)
    workspace.path("out/.fmc-commit-x.json").write_text(json.dumps(
        {"pid": int(dead.stdout), "host": os.uname().nodename,
         "moves": [[str(staging / "face.glb"), str(workspace.path("out/face.glb"))]]}))
    import socket
    assert socket.gethostname() == os.uname().nodename
    rolled = outputs.roll_forward(workspace.path("out"))
    assert rolled == [workspace.path("out/face.glb")]
    assert workspace.path("out/face.glb").read_bytes() == b"new glb of the killed run"
    assert written(workspace) == {"out", "out/face.glb", "out/face.report.json"}


# ------------------------------------------------------------------- 8. validate == run

def test_shape_file_names_validate_refuses_like_run(workspace, capsys):
    long_name = "s" * 300
    source = workspace.obj_source()
    workspace.path(f"in/{long_name[:200]}.obj").write_text(
        workspace.path("in/small_jaw.obj").read_text())
    for shapes, words in (({"jaw": source["blendshapes"]["jaw"],
                            long_name: f"in/{long_name[:200]}.obj"}, "255"),
                          ({"a b": source["blendshapes"]["jaw"],
                            "a_b": source["blendshapes"]["jaw"]}, "written twice")):
        config = workspace.small_config(source={**source, "blendshapes": shapes},
                                        outputs=[{"path": "out/face.obj"}])
        for command in ("validate", "run"):
            assert main([command, config]) == 2
            assert words in one_line(capsys)
        assert written(workspace) == set()


def test_duplicate_target_names_are_refused(workspace, capsys):
    def edit(document):
        prim = document["meshes"][0]["primitives"][0]
        prim["targets"] = [{"POSITION": prim["attributes"]["POSITION"]}] * 2
        document["meshes"][0]["extras"] = {"targetNames": ["smile", "smile"]}
    config = config_with_target(workspace, edit)
    assert main(["validate", config]) == 2
    assert "targetNames[1]: 'smile' is also targetNames[0]" in one_line(capsys)

