"""The ``fmc-pipeline`` command: exit codes, one-line errors, nothing written on failure, quiet
and terminal output. Everything goes through ``cli.main`` in-process, except one test of the
installed console script."""

from __future__ import annotations

import json
import os
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest

from fmc_pipeline import outputs, pipeline
from fmc_pipeline.cli import main

REPO = Path(__file__).resolve().parents[1]
EXAMPLE = REPO / "configs" / "example.yaml"


def one_error_line(capsys) -> str:
    """The only thing printed: one ``error:`` line on stderr."""
    out, err = capsys.readouterr()
    assert out == ""
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def assert_error(line: str, file: str | Path, field: str, message: str) -> None:
    """``error: <file>: <field>: <message>``; ``message`` is a regex."""
    prefix = f"error: {file}: {field}: "
    assert line.startswith(prefix), f"{line!r} does not start with {prefix!r}"
    assert re.search(message, line[len(prefix):]), f"{message!r} not in {line!r}"


# -------------------------------------------------------------------------------- validate

def test_main_returns_the_exit_code_of_a_usage_error(capsys):
    assert main(["run"]) == 2  # argparse's own message, no SystemExit out of main
    assert "the following arguments are required: config" in capsys.readouterr().err
    assert main(["--version"]) == 0


def test_validate_the_shipped_example_prints_one_ok_line(capsys):
    assert main(["validate", str(EXAMPLE)]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert out.splitlines() == [(f"ok: {EXAMPLE}: source 12549 vertices, 53 shapes to clone; "
                                 f"target 468 vertices; 3 output(s)")]


def test_validate_writes_nothing(workspace, capsys):
    config = workspace.config()
    before = workspace.files()
    assert main(["validate", config]) == 0
    assert workspace.files() == before  # no out/, no report, no staging folder
    assert capsys.readouterr().out.startswith("ok: ")


def test_validate_quiet_prints_nothing(workspace, capsys):
    assert main(["validate", "--quiet", workspace.config()]) == 0
    assert capsys.readouterr() == ("", "")


# -------------------------------------------------------------------------- bad input: exit 2

def _drop(*fdps):
    return lambda points: [points.pop(f) for f in fdps]


def _zero_area(lines: list[str], count: int | None) -> None:
    """Turn the first ``count`` faces (all if None) into zero-area triangles (a vertex twice)."""
    faces = [k for k, line in enumerate(lines) if line.startswith("f ")]
    for k in faces[:count]:
        corners = lines[k].split()[1:]
        lines[k] = f"f {corners[0]} {corners[0]} {corners[2]}"


def _nan_vertex(lines: list[str]) -> None:
    k = [k for k, line in enumerate(lines) if line.startswith("v ")][3]
    lines[k] = "v nan 0.5 1.0"


def _landmarks_case(edit):
    return lambda ws: (ws.edit_landmarks("mediapipe_face", edit), ws.config())[1]


def _obj_case(edit):
    return lambda ws: (ws.edit_obj("mediapipe_face.obj", edit), ws.config())[1]


def _write(relative: str, data: bytes | str):
    def make(ws):
        path = ws.path(relative)
        path.write_bytes(data(path) if callable(data) else
                         data if isinstance(data, bytes) else data.encode())
        return ws.config()
    return make


TARGET_LANDMARKS = "in/mediapipe_face.landmarks.json"
TARGET = "in/mediapipe_face.obj"
CONFIG = "config.yaml"

BAD_INPUTS = {
    # id: (make the config, file named, field named, message regex)
    "missing FDPs, all listed": (
        _landmarks_case(_drop("2.1", "3.1", "9.3")), TARGET_LANDMARKS, "points",
        r"the target landmarks lack 3 required FDP\(s\): 2\.1, 3\.1, 9\.3$"),
    "two FDPs on one vertex": (
        _landmarks_case(lambda p: p.update({"2.1": p["2.2"]})), TARGET_LANDMARKS, "points",
        r"FDPs share a vertex of the target mesh: 2\.1 and 2\.2 on vertex 13"),
    "unknown FDP id": (
        _landmarks_case(lambda p: p.update({"2.99": 5})), TARGET_LANDMARKS, "points.2.99",
        r"unknown FDP id '2\.99' \(group 2 has 2\.1 to 2\.14\)"),
    "index out of range": (
        _landmarks_case(lambda p: p.update({"2.1": 468})), TARGET_LANDMARKS, "points.2.1",
        r"outside the target mesh's 468 vertices \(valid 0\.\.467\): 2\.1 -> 468"),
    "OBJ blendshape with another vertex count": (
        lambda ws: ws.config(source=ws.obj_source(vertex_count=400), parts=None),
        "in/small_jaw.obj", "source.blendshapes",
        r"blendshape has 400 vertices but the neutral .*small\.obj has 468"),
    "NaN coordinate in an OBJ": (
        _obj_case(_nan_vertex), TARGET, "target.path",
        r"line \d+: non-finite vertex coordinate 'nan 0\.5 1\.0'"),
    "every triangle zero-area": (
        _obj_case(lambda lines: _zero_area(lines, None)), TARGET, "faces",
        r"none of the 898 triangles of the mesh has a non-zero area"),
    "truncated GLB": (
        _write("in/ict_face.glb", lambda p: p.read_bytes()[:100_000]), "in/ict_face.glb",
        "header.length", r"truncated GLB: the header says \d+ bytes, the file has 100000"),
    "binary garbage as OBJ": (
        _write(TARGET, random.Random(0).randbytes(8192)), TARGET, "target.path",
        r"no vertices \('v' lines\): empty or not an OBJ file"),
    "landmarks that are not JSON": (
        _write(TARGET_LANDMARKS, '{"version": 1, "points": {"2.1": 152,'), TARGET_LANDMARKS,
        "target.landmarks", r"not valid JSON: .* at line 1 column \d+"),
    "unknown config key": (
        lambda ws: ws.config(colour="blue"), CONFIG, "colour",
        r"line \d+: unknown key 'colour'; allowed: version, source, target"),
    "output path equal to an input": (
        lambda ws: ws.config(outputs=[{"path": "in/mediapipe_face.obj"}]), CONFIG,
        "outputs[0].path", r"would overwrite an input \(target\.path: .*mediapipe_face\.obj\)"),
    "part naming an unknown group": (
        lambda ws: ws.config(parts=[{"name": "eyes", "source": ["eyeballs"]}]), CONFIG,
        "parts[0].source", (r"'eyeballs' is neither a group of the mesh \(ict_face, "
                            r"ict_face/0\) nor a vertex range START:STOP within 0:12549 in "
                            r"ict_face\.glb")),
    "part with an out-of-range vertex range": (
        lambda ws: ws.config(parts=[{"name": "eyes", "source": ["9409:20000"]}]), CONFIG,
        "parts[0].source", (r"'9409:20000' is neither a group .* nor a vertex range "
                            r"START:STOP within 0:12549 in ict_face\.glb")),
    "output suffix without a writer": (
        lambda ws: ws.config(outputs=[{"path": "out/face.glb"}, {"path": "out/face.fbx"}]),
        CONFIG, "outputs[1].path", r"no reader/writer for '\.fbx' files \(known: .*\.glb"),
    "report path is a folder": (
        lambda ws: (ws.path("out/report").mkdir(parents=True), ws.config(report="out/report"))[1],
        CONFIG, "report", r"is a folder: .*out/report$"),
}


@pytest.mark.parametrize("command", ["run", "validate"])
@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_is_one_error_line_exit_2_and_nothing_written(case, command, workspace,
                                                                capsys):
    make, file, field, message = BAD_INPUTS[case]
    config = make(workspace)
    before = workspace.files()
    assert main([command, config]) == 2
    assert_error(one_error_line(capsys), workspace.path(file), field, message)
    assert workspace.files() == before


def test_a_hint_stays_on_the_error_line(workspace, capsys):
    config = workspace.config(outputs=[{"path": "in/ict_face.glb"}])
    assert main(["run", config]) == 2
    assert one_error_line(capsys).endswith("(hint: write outputs to a folder of their own, "
                                           "e.g. out/)")


def test_a_failing_run_never_touches_the_earlier_output(workspace, capsys):
    config = workspace.config()
    assert main(["run", config]) == 0
    capsys.readouterr()
    glb, report = workspace.path("out/face.glb"), workspace.path("out/face.report.json")
    earlier = glb.read_bytes(), report.read_bytes()
    before = workspace.files()
    workspace.edit_landmarks("mediapipe_face", _drop("9.3"))
    assert main(["run", config]) == 2
    assert_error(one_error_line(capsys), workspace.path(TARGET_LANDMARKS), "points",
                 r"lack 1 required FDP\(s\): 9\.3")
    assert (glb.read_bytes(), report.read_bytes()) == earlier
    assert workspace.files() == before


def test_writers_are_checked_before_any_work(workspace, capsys, monkeypatch):
    def no_reading(*args, **kwargs):
        raise AssertionError("read a face before checking the outputs")
    monkeypatch.setattr(pipeline, "read_face", no_reading)
    config = workspace.config(outputs=[{"path": "out/face.glb"}, {"path": "out/face.fbx"}])
    assert main(["validate", config]) == 2
    assert_error(one_error_line(capsys), workspace.path(CONFIG), "outputs[1].path",
                 r"no reader/writer for '\.fbx'")


def test_files_a_writer_adds_beside_an_output_must_not_collide(workspace, capsys):
    # out/face.obj brings out/face_jaw.obj along, which outputs[1] writes too.
    config = workspace.small_config(outputs=[{"path": "out/face.obj"},
                                             {"path": "out/face_jaw.obj"}])
    before = workspace.files()
    assert main(["run", "--quiet", config]) == 2
    assert_error(one_error_line(capsys), workspace.path(CONFIG), "outputs[1].path",
                 r"out/face_jaw\.obj would be written twice \(also by outputs\[0\]\.path\)")
    assert workspace.files() == before


def test_files_a_writer_adds_beside_an_output_must_not_overwrite_an_input(workspace, capsys):
    # in/other.obj brings in/other_jaw.obj along: the source's own shape file.
    source = {**workspace.obj_source(), "blendshapes": {"jaw": "in/other_jaw.obj"}}
    workspace.path("in/small_jaw.obj").rename(workspace.path("in/other_jaw.obj"))
    shape = workspace.path("in/other_jaw.obj").read_bytes()
    config = workspace.config(source=source, parts=None, outputs=[{"path": "in/other.obj"}],
                              report="out/report.json")
    before = workspace.files()
    assert main(["run", config]) == 2
    assert_error(one_error_line(capsys), workspace.path(CONFIG), "outputs[0].path",
                 r"writing other_jaw\.obj would overwrite the input .*in/other_jaw\.obj$")
    assert workspace.path("in/other_jaw.obj").read_bytes() == shape
    assert not workspace.path("in/other.obj").exists()
    assert workspace.files() == before


def test_a_few_zero_area_triangles_are_a_warning(workspace, capsys):
    config = workspace.small_config()  # the source is a copy made before the edit
    workspace.edit_obj("mediapipe_face.obj", lambda lines: _zero_area(lines, 3))
    assert main(["run", config]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    assert "warning: target: 3 zero-area triangles ignored" in out.splitlines()
    report = json.loads(workspace.path("out/face.report.json").read_text())
    assert "target: 3 zero-area triangles ignored" in report["warnings"]
    assert not any("source: " in w and "zero-area" in w for w in report["warnings"])


# ---------------------------------------------------------------------- failed run: exit 1

def test_an_unwritable_output_fails_with_exit_1_and_writes_nothing(workspace, capsys):
    config = workspace.small_config()
    assert main(["run", config]) == 0
    capsys.readouterr()
    earlier = b"what an earlier run wrote"  # a new run would write the same bytes again
    workspace.path("out/face.glb").write_bytes(earlier)
    workspace.path("blocker").write_text("a file where a folder should be")
    before = workspace.files()
    # outputs[0] is staged fine; outputs[1] cannot be: neither may appear.
    config = workspace.small_config(outputs=[{"path": "out/face.glb"},
                                             {"path": "blocker/new/face.glb"}])
    assert main(["run", config]) == 1
    assert_error(one_error_line(capsys), workspace.path(CONFIG), "outputs[1].path",
                 r"cannot write .*blocker/new/face\.glb: Not a directory")
    assert workspace.path("out/face.glb").read_bytes() == earlier
    assert workspace.files() == before  # no staging folder, no report


def test_folders_made_for_a_failed_run_are_removed(workspace, capsys):
    workspace.path("blocker").write_text("")
    config = workspace.small_config(outputs=[{"path": "new/deep/face.glb"},
                                             {"path": "blocker/face.glb"}])
    before = workspace.files()
    assert main(["run", config]) == 1
    assert_error(one_error_line(capsys), workspace.path(CONFIG), "outputs[1].path",
                 r"blocker is not a folder")
    assert workspace.files() == before  # new/ and new/deep/ are gone again


# ---------------------------------------------------------------------------------- output

def test_run_prints_only_the_final_lines_when_stderr_is_not_a_terminal(sample_run):
    assert sample_run.exit_code == 0
    assert sample_run.stderr == ""
    lines = sample_run.stdout.splitlines()
    assert re.fullmatch(r"cloned 53 shapes: \d+ moving vertices, \d+ correspondences, \d+ "
                        r"sliding and \d+ refinement rounds; fit [\d.]+ s, clone [\d.]+ s, "
                        r"total [\d.]+ s",
                        lines[0])
    assert all(line.startswith("warning: ") for line in lines[1:-2])
    assert lines[-2:] == [f"wrote {sample_run.glb}", f"wrote {sample_run.report_path}"]


def _terminal(monkeypatch):
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)


def test_progress_shows_on_a_terminal(workspace, capsys, monkeypatch):
    config = workspace.small_config()
    _terminal(monkeypatch)
    assert main(["run", config]) == 0
    out, err = capsys.readouterr()
    assert err == "\r\033[Ktransfer: 1/1\r\033[K"  # the line is cleared before the summary
    assert out.startswith("cloned 1 shapes: ")


def test_a_detections_progress_shows_on_a_terminal(workspace, capsys, monkeypatch):
    """landmarks: auto in validate, and landmarks detect: the search and the placement views
    on the status line, cleared when done; nothing of it with --quiet or in a pipe."""
    from conftest import SAMPLE

    config = workspace.small_config(target={"path": "in/mediapipe_face.obj",
                                            "landmarks": "auto"})
    _terminal(monkeypatch)
    assert main(["validate", config]) == 0
    err = capsys.readouterr().err
    assert "\r\033[Ktarget feature points, find face: 1/24" in err
    assert "\r\033[Ktarget feature points, detect: 9/9" in err and err.endswith("\r\033[K")
    out = workspace.path("face.landmarks.json")
    assert main(["landmarks", "detect", str(SAMPLE / "mediapipe_face.obj"), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "\r\033[Kfeature points, detect: 9/9" in err and err.endswith("\r\033[K")
    assert main(["landmarks", "detect", str(SAMPLE / "mediapipe_face.obj"), "-o", str(out),
                 "-q"]) == 0
    assert capsys.readouterr() == ("", "")


def test_quiet_prints_nothing_even_on_a_terminal(workspace, capsys, monkeypatch):
    config = workspace.small_config()
    _terminal(monkeypatch)
    assert main(["run", "--quiet", config]) == 0
    assert capsys.readouterr() == ("", "")
    assert workspace.path("out/face.glb").is_file()


def test_progress_is_off_when_stderr_is_not_a_terminal(monkeypatch):
    from fmc_pipeline.progress import TerminalProgress

    monkeypatch.setattr(sys.stderr, "isatty", lambda: False)
    assert not TerminalProgress(True).enabled
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert TerminalProgress(True).enabled and not TerminalProgress(False).enabled


def test_printed_paths_are_normalised(workspace, capsys):
    section = {"source": {"path": "../in/ict_face.glb",
                          "landmarks": "../in/ict_face.landmarks.json"},
               "target": {"path": "../in/mediapipe_face.obj",
                          "landmarks": "../in/mediapipe_face.landmarks.json"},
               "outputs": [{"path": "../out/face.glb"}]}
    config = workspace.config("configs/job.yaml", **section)
    assert main(["run", config]) == 0
    out = capsys.readouterr().out
    assert f"wrote {workspace.path('out/face.glb')}\n" in out
    assert f"wrote {workspace.path('out/face.report.json')}\n" in out
    assert "/../" not in out
    report = json.loads(workspace.path("out/face.report.json").read_text())
    assert report["outputs"] == [str(workspace.path("out/face.glb"))]
    assert "/../" not in json.dumps(report)

    workspace.path(TARGET_LANDMARKS).write_text("[")
    assert main(["run", config]) == 2
    assert_error(one_error_line(capsys), workspace.path(TARGET_LANDMARKS), "target.landmarks",
                 "not valid JSON")


# ------------------------------------------------------------------------------- Ctrl-C

def test_interrupt_before_writing_says_nothing_was_written(workspace, capsys, monkeypatch):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt
    monkeypatch.setattr(pipeline, "clone", interrupted)
    config = workspace.small_config()
    before = workspace.files()
    assert main(["run", config]) == 130
    assert one_error_line(capsys) == ("error: interrupted; staging removed; no output file was "
                                      "written or changed")
    assert workspace.files() == before


def test_interrupt_while_replacing_finishes_the_commit(workspace, capsys, monkeypatch):
    real_replace = os.replace

    def replace(src, dst):  # the second rename out of a staging folder is interrupted
        if ".fmc-staging-" in str(src) and ".fmc-staging-" not in str(dst):
            replace.moves += 1
            if replace.moves == 2:
                raise KeyboardInterrupt
        real_replace(src, dst)
    replace.moves = 0
    monkeypatch.setattr(outputs.os, "replace", replace)
    config = workspace.small_config()
    assert main(["run", config]) == 130
    glb = workspace.path("out/face.glb")
    # the stop waits for the commit: never the new output beside the old report
    assert one_error_line(capsys) == ("error: interrupted; staging removed; the commit had begun "
                                      "and was finished: 2 file(s) in place")
    assert glb.is_file() and workspace.path("out/face.report.json").is_file()
    assert workspace.files() == {"config.yaml", "out", "out/face.glb", "out/face.report.json"}


# ---------------------------------------------------------------------- the console script

def test_the_installed_console_script(workspace):
    script = Path(sys.executable).with_name("fmc-pipeline")
    if not script.is_file():
        pytest.fail(f"{script} is missing: install the package (pip install -e .) first")
    workspace.edit_landmarks("mediapipe_face", _drop("2.1"))
    config = workspace.config()
    done = subprocess.run([str(script), "run", config], capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 2
    assert done.stdout == ""
    assert done.stderr == (f"error: {workspace.path(TARGET_LANDMARKS)}: points: the target "
                           f"landmarks lack 1 required FDP(s): 2.1\n")
    assert workspace.files() == {"config.yaml"}


@pytest.mark.parametrize("options, field, message", [
    ({"mode": "bogus"}, "mode", "must be one of standalone, layer"),
    ({"up_axis": "Q"}, "up_axis", "must be one of Y, Z"),
    ({"meters_per_unit": -1}, "meters_per_unit", "must be a positive number"),
    ({"typo": 1}, "typo", "unknown option for usd output"),
    ({"mode": "layer"}, "mode", "a layer goes over a USD target"),
])
def test_writer_options_are_checked_before_any_work(workspace, capsys, options, field, message):
    config = workspace.config(outputs=[{"path": "out/face.usda", "options": options}])
    assert main(["validate", config]) == 2
    err = one_error_line(capsys)
    assert f"outputs[0].options.{field}: {message}" in err
    assert not workspace.path("out").exists()


def test_gltf_option_types_are_checked(workspace, capsys):
    config = workspace.config(outputs=[{"path": "out/face.glb",
                                        "options": {"normal_deltas": "no"}}])
    assert main(["validate", config]) == 2
    assert "outputs[0].options.normal_deltas: must be a bool, got 'no'" in one_error_line(capsys)
