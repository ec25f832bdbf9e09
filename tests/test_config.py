"""Tests of the YAML run config: resolution, defaults, and every error message."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import textwrap
from contextlib import contextmanager
from pathlib import Path

import jsonschema
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fmc_pipeline.config import (
    CloningOptions,
    Config,
    ContourOptions,
    FaceSpec,
    InteriorOptions,
    NameOptions,
    OutputSpec,
    PartSpec,
    RefineOptions,
    RegisterOptions,
    config_schema,
    load_config,
    selected_shape_names,
)
from fmc_pipeline.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
SCHEMA_FILE = REPO / "schemas" / "config.v1.schema.json"

INPUT_FILES = ["ict_face.glb", "ict.landmarks.json", "target.obj", "target.landmarks.json",
               "shapes/jawOpen.obj", "shapes/mouthSmile_L.obj", "shapes/mouthSmile_R.obj",
               "shapes/browUp.obj"]

MINIMAL = """\
version: 1
source:
  path: ict_face.glb
  landmarks: ict.landmarks.json
target:
  path: target.obj
  landmarks: target.landmarks.json
outputs:
  - path: out/target.glb
"""

FULL = """\
version: 1
source:
  path: ict_face.glb
  mesh: M_Face
  landmarks: ict.landmarks.json
  blendshapes: "shapes/*.obj"
  include: [jawOpen, "mouth*"]
  exclude: [mouthSmile_R]
target:
  path: target.obj
  mesh: [head, scalp]
  landmarks: target.landmarks.json
parts:
  - name: eye_left
    source: [M_EyeLeft]
    target: eyeL
  - name: teeth
    source: M_Teeth
    target: [teeth_upper, teeth_lower]
    motion: affine
cloning:
  moving_threshold: 1e-3
  ray_length: 0.25
  refine:
    enabled: false
    pairs_per_round: 100
    max_rounds: 7
    min_spacing: 0.1
  projection: {ray_length: 0.5}
outputs:
  - path: out/target.glb
    options: {normal_deltas: false}
  - path: out/obj/target.obj
report: out/run.json
"""


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    tmp_path = tmp_path.resolve()  # the config's folder is resolved, so compare resolved paths
    for name in INPUT_FILES:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("stub\n")
    return tmp_path


def write(folder: Path, text: str, name: str = "config.yaml") -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def line_of(text: str, needle: str, occurrence: int = 1) -> int:
    """1-based line of the n-th line containing ``needle``."""
    hits = [i for i, line in enumerate(text.splitlines(), 1) if needle in line]
    return hits[occurrence - 1]


@contextmanager
def config_error(path: Path, field: str | None, message: str = "", line: int | None = None):
    """Expect one ConfigError naming the config file, the field, the line and ``message``."""
    with pytest.raises(ConfigError) as info:
        yield info
    error = info.value
    text = str(error)
    assert len(text.splitlines()) == 1, text
    assert error.file == str(path)
    assert text.startswith(f"{path}: "), text
    assert error.field == field, text
    if field is not None:
        assert text.startswith(f"{path}: {field}: "), text
    if line is not None:
        assert f"line {line}:" in text, text
        assert error.line == line
    assert re.search(message, text), f"{message!r} not in {text!r}"


# ------------------------------------------------------------------------------------------
# A valid config
# ------------------------------------------------------------------------------------------

def test_full_config_resolves_every_path_and_value(folder):
    path = write(folder, FULL)
    config = load_config(path)
    assert config.path == path
    assert config.source == FaceSpec(
        path=folder / "ict_face.glb",
        mesh=["M_Face"],
        landmarks=folder / "ict.landmarks.json",
        blendshapes={"browUp": folder / "shapes/browUp.obj",
                     "jawOpen": folder / "shapes/jawOpen.obj",
                     "mouthSmile_L": folder / "shapes/mouthSmile_L.obj",
                     "mouthSmile_R": folder / "shapes/mouthSmile_R.obj"},
        include=("jawOpen", "mouth*"),
        exclude=("mouthSmile_R",),
    )
    assert list(config.source.blendshapes) == ["browUp", "jawOpen", "mouthSmile_L",
                                               "mouthSmile_R"]  # sorted by name
    assert config.target == FaceSpec(path=folder / "target.obj", mesh=["head", "scalp"],
                                     landmarks=folder / "target.landmarks.json",
                                     blendshapes=None, include=(), exclude=())
    assert config.parts == (
        PartSpec(name="eye_left", source=["M_EyeLeft"], target=["eyeL"], motion="rigid"),
        PartSpec(name="teeth", source=["M_Teeth"], target=["teeth_upper", "teeth_lower"],
                 motion="affine"),
    )
    assert config.cloning == CloningOptions(
        moving_threshold=0.001, ray_length=0.25,
        refine=RefineOptions(enabled=False, pairs_per_round=100, max_rounds=7, min_spacing=0.1),
        projection_ray_length=0.5)
    assert config.outputs == (
        OutputSpec(path=folder / "out/target.glb",
                   options={"normal_deltas": False}),
        OutputSpec(path=folder / "out/obj/target.obj", options={}),
    )
    assert config.report == folder / "out/run.json"
    assert all(p.is_absolute() for p in (config.source.path, config.target.landmarks,
                                         config.outputs[1].path, config.report))


def test_minimal_config_takes_every_default(folder):
    config = load_config(write(folder, MINIMAL))
    assert config.source.mesh is None
    assert config.source.blendshapes is None
    assert config.source.include == () and config.source.exclude == ()
    assert config.parts == ()
    assert config.cloning == CloningOptions()
    assert config.cloning.projection_ray_length == config.cloning.ray_length == 0.3125
    assert config.cloning.refine == RefineOptions(False, 125, 20, 0.3)
    assert config.outputs == (OutputSpec(folder / "out/target.glb", {}),)
    # default report: next to the first output, <stem>.report.json
    assert config.report == folder / "out/target.report.json"


def test_value_types_are_the_annotated_ones(folder):
    text = MINIMAL + "cloning:\n  ray_length: 1\n  refine: {pairs_per_round: 50.0}\n"
    config = load_config(write(folder, text))
    assert type(config.cloning.ray_length) is float
    assert type(config.cloning.refine.pairs_per_round) is int
    assert config.cloning.projection_ray_length == 1.0


def test_slide_rounds_and_closest_ratio_are_read(folder):
    text = MINIMAL + "cloning:\n  slide_rounds: 3\n  projection: {closest_ratio: 1.5}\n"
    config = load_config(write(folder, text))
    assert config.cloning.slide_rounds == 3 and type(config.cloning.slide_rounds) is int
    assert config.cloning.projection_closest_ratio == 1.5
    with pytest.raises(ConfigError, match="slide_rounds"):
        load_config(write(folder, MINIMAL + "cloning: {slide_rounds: -1}\n"))


def test_projection_ray_length_follows_ray_length_unless_overridden(folder):
    config = load_config(write(folder, MINIMAL + "cloning: {ray_length: 0.2}\n"))
    assert config.cloning.projection_ray_length == 0.2
    assert CloningOptions(ray_length=0.4).projection_ray_length == 0.4
    assert CloningOptions(ray_length=0.4, projection_ray_length=0.1).projection_ray_length == 0.1


def test_paths_are_relative_to_the_config_folder_not_the_cwd(folder, tmp_path_factory,
                                                             monkeypatch):
    sub = folder / "configs"
    sub.mkdir()
    text = MINIMAL.replace("path: ict_face.glb", "path: ../ict_face.glb") \
        .replace("landmarks: ict.landmarks.json", f"landmarks: {folder / 'ict.landmarks.json'}") \
        .replace("path: target.obj", "path: ../target.obj") \
        .replace("landmarks: target.landmarks.json", "landmarks: ../target.landmarks.json")
    write(sub, text)
    monkeypatch.chdir(tmp_path_factory.mktemp("elsewhere"))
    config = load_config(os.path.relpath(sub / "config.yaml"))
    assert config.path == sub / "config.yaml"
    assert config.source.path == sub / "../ict_face.glb"
    assert config.source.path.resolve() == (folder / "ict_face.glb").resolve()
    assert config.source.landmarks == folder / "ict.landmarks.json"  # absolute kept
    assert config.outputs[0].path == sub / "out/target.glb"


def test_home_is_expanded(folder, monkeypatch):
    monkeypatch.setenv("HOME", str(folder))
    text = MINIMAL.replace("path: target.obj", "path: ~/target.obj") \
        .replace("- path: out/target.glb", "- path: ~/out/t.glb")
    config = load_config(write(folder, text))
    assert config.target.path == folder / "target.obj"
    assert config.outputs[0].path == folder / "out/t.glb"


def test_yaml_12_scalars(folder):
    # YAML 1.1 (PyYAML's default) would read 1e-3 as text and 010 as octal 8
    text = MINIMAL + "cloning:\n  moving_threshold: 1e-3\n  refine: {max_rounds: 010}\n"
    config = load_config(write(folder, text))
    assert config.cloning.moving_threshold == 0.001
    assert config.cloning.refine.max_rounds == 10


def test_shape_names_that_yaml_11_would_turn_into_booleans_stay_text(folder):
    text = MINIMAL.replace("  landmarks: ict.landmarks.json\n",
                           "  landmarks: ict.landmarks.json\n  include: [no, on, 2024-01-01]\n", 1)
    config = load_config(write(folder, text))
    assert config.source.include == ("no", "on", "2024-01-01")


def test_anchors_and_merge_keys(folder):
    text = MINIMAL + textwrap.dedent("""\
        parts:
          - &eye {name: eye_left, source: M_EyeLeft, target: eyeL, motion: affine}
          - <<: *eye
            name: eye_right
            source: M_EyeRight
            target: eyeR
        """)
    config = load_config(write(folder, text))
    assert config.parts[1] == PartSpec("eye_right", ["M_EyeRight"], ["eyeR"], "affine")


def test_utf8_bom_is_accepted(folder):
    path = folder / "config.yaml"
    path.write_bytes(b"\xef\xbb\xbf" + MINIMAL.encode())
    assert load_config(path).source.path == folder / "ict_face.glb"


# ------------------------------------------------------------------------------------------
# Blendshape sets
# ------------------------------------------------------------------------------------------

def _with_blendshapes(value: str) -> str:
    return MINIMAL.replace("  landmarks: ict.landmarks.json\n",
                           f"  landmarks: ict.landmarks.json\n  blendshapes: {value}\n", 1)


def test_blendshapes_as_mapping(folder):
    config = load_config(write(folder, _with_blendshapes(
        "{open: shapes/jawOpen.obj, 'mouth.L': shapes/mouthSmile_L.obj}")))
    assert config.source.blendshapes == {"open": folder / "shapes/jawOpen.obj",
                                         "mouth.L": folder / "shapes/mouthSmile_L.obj"}


def test_blendshapes_as_list_are_named_by_stem_in_list_order(folder):
    config = load_config(write(folder, _with_blendshapes(
        "[shapes/mouthSmile_L.obj, shapes/jawOpen.obj]")))
    assert config.source.blendshapes == {"mouthSmile_L": folder / "shapes/mouthSmile_L.obj",
                                         "jawOpen": folder / "shapes/jawOpen.obj"}


def test_blendshape_glob_in_a_folder_whose_name_has_glob_characters(folder):
    odd = folder / "shot[v2]"
    (odd / "shapes").mkdir(parents=True)
    for name in ("b.obj", "a.obj", "notes.txt"):
        (odd / "shapes" / name).write_text("stub\n")
    (odd / "shapes" / "dir.obj").mkdir()  # a folder is not a shape
    text = _with_blendshapes("shapes/*.obj").replace("ict_face.glb", "../ict_face.glb") \
        .replace("ict.landmarks", "../ict.landmarks").replace("target.obj", "../target.obj") \
        .replace("target.landmarks", "../target.landmarks")
    config = load_config(write(odd, text))
    assert config.source.blendshapes == {"a": odd / "shapes/a.obj", "b": odd / "shapes/b.obj"}


def test_blendshape_glob_recursive(folder):
    (folder / "shapes/deep").mkdir()
    (folder / "shapes/deep/cheekPuff.obj").write_text("stub\n")
    config = load_config(write(folder, _with_blendshapes('"shapes/**/*.obj"')))
    assert list(config.source.blendshapes)[:2] == ["browUp", "cheekPuff"]


def test_glob_that_matches_nothing(folder):
    text = _with_blendshapes('"shapes/*.fbx"')
    path = write(folder, text)
    with config_error(path, "source.blendshapes", r"no file matches 'shapes/\*\.fbx'",
                      line_of(text, "blendshapes")):
        load_config(path)


def test_blendshape_list_entry_that_does_not_exist(folder):
    text = _with_blendshapes("\n    - shapes/jawOpen.obj\n    - shapes/nope.obj")
    path = write(folder, text)
    with config_error(path, "source.blendshapes[1]", "file not found: .*nope.obj",
                      line_of(text, "nope.obj")):
        load_config(path)


def test_blendshape_mapping_entry_that_does_not_exist(folder):
    text = _with_blendshapes("\n    jawOpen: shapes/jawOpen.obj\n    'eye.blink': nope.obj")
    path = write(folder, text)
    with config_error(path, "source.blendshapes['eye.blink']", "file not found",
                      line_of(text, "nope.obj")):
        load_config(path)


def test_blendshape_files_with_the_same_stem(folder):
    (folder / "other").mkdir()
    (folder / "other/jawOpen.obj").write_text("stub\n")
    text = _with_blendshapes("[shapes/jawOpen.obj, other/jawOpen.obj]")
    path = write(folder, text)
    with config_error(path, "source.blendshapes[1]", "both named 'jawOpen'"):
        load_config(path)


# ------------------------------------------------------------------------------------------
# YAML-level errors
# ------------------------------------------------------------------------------------------

def test_yaml_syntax_error_names_the_line(folder):
    text = MINIMAL.replace("  path: target.obj", "  path: [target.obj")
    path = write(folder, text)
    with config_error(path, None, "invalid YAML", line_of(text, "landmarks: target")):
        load_config(path)


def test_tab_indentation_gets_a_hint(folder):
    text = MINIMAL.replace("  landmarks: target.landmarks.json", "\tlandmarks: x")
    path = write(folder, text)
    with config_error(path, None, "invalid YAML", line_of(text, "\tlandmarks")) as info:
        load_config(path)
    assert "tabs" in info.value.hint


def test_duplicate_key(folder):
    text = MINIMAL + "version: 1\n"
    path = write(folder, text)
    with config_error(path, None, "duplicate key 'version' \\(first on line 1\\)",
                      line_of(text, "version", 2)):
        load_config(path)


def test_key_that_is_not_text(folder):
    text = MINIMAL + "1: x\n"
    path = write(folder, text)
    with config_error(path, None, "key '1' must be text", line_of(text, "1: x")):
        load_config(path)


def test_empty_config(folder):
    path = write(folder, "# nothing yet\n")
    with config_error(path, None, "the config is empty"):
        load_config(path)


def test_config_that_is_not_a_mapping(folder):
    path = write(folder, "- version: 1\n")
    with config_error(path, None, "must be a mapping .* got a list", 1):
        load_config(path)


def test_two_yaml_documents(folder):
    text = MINIMAL + "---\nversion: 1\n"
    path = write(folder, text)
    with config_error(path, None, "invalid YAML: .*single document", line_of(text, "---")):
        load_config(path)


def test_unsafe_tag_is_refused(folder):
    text = MINIMAL + "report: !!python/object:os.system x\n"
    path = write(folder, text)
    with config_error(path, None, "invalid YAML", line_of(text, "report")):
        load_config(path)


def test_missing_config_file(tmp_path):
    path = tmp_path / "nope.yaml"
    with config_error(path, None, "config file not found"):
        load_config(path)


def test_config_not_utf8(tmp_path):
    path = tmp_path / "config.yaml"
    path.write_bytes(b"version: 1\nsource: \xff\n")
    with config_error(path, None, "not UTF-8"):
        load_config(path)


# ------------------------------------------------------------------------------------------
# Schema errors
# ------------------------------------------------------------------------------------------

def test_unknown_nested_key_says_which_and_the_allowed_ones(folder):
    text = MINIMAL + "cloning:\n  refine:\n    max_round: 3\n"
    path = write(folder, text)
    with config_error(path, "cloning.refine.max_round",
                      "unknown key 'max_round'; did you mean 'max_rounds'\\?; allowed: enabled, "
                      "pairs_per_round, max_rounds, min_spacing", line_of(text, "max_round")):
        load_config(path)


def test_unknown_key_in_a_list_item(folder):
    text = MINIMAL.replace("  - path: out/target.glb", "  - path: out/target.glb\n    fromat: glb")
    path = write(folder, text)
    with config_error(path, "outputs[0].fromat", "unknown key 'fromat'.*allowed: path, options",
                      line_of(text, "fromat")):
        load_config(path)


def test_unknown_target_key_blendshapes(folder):
    text = MINIMAL.replace("  landmarks: target.landmarks.json",
                           "  landmarks: target.landmarks.json\n  blendshapes: shapes/*.obj")
    path = write(folder, text)
    with config_error(path, "target.blendshapes", "unknown key 'blendshapes'; allowed: path, "
                      "mesh, landmarks, auto_roles, landmark_checks$",
                      line_of(text, "blendshapes")):
        load_config(path)


def test_wrong_type(folder):
    text = MINIMAL + "cloning:\n  refine:\n    max_rounds: ten\n"
    path = write(folder, text)
    with config_error(path, "cloning.refine.max_rounds", "expected an integer, got text 'ten'",
                      line_of(text, "max_rounds")):
        load_config(path)


def test_wrong_type_of_a_section(folder):
    text = MINIMAL.replace("source:\n  path: ict_face.glb\n  landmarks: ict.landmarks.json\n",
                           "source: ict_face.glb\n")
    path = write(folder, text)
    with config_error(path, "source", "expected a mapping, got text 'ict_face.glb'",
                      line_of(text, "source")):
        load_config(path)


def test_yaml_11_boolean_word_is_not_a_boolean(folder):
    text = MINIMAL + "cloning:\n  refine: {enabled: no}\n"
    path = write(folder, text)
    with config_error(path, "cloning.refine.enabled", "expected true or false, got text 'no'",
                      line_of(text, "enabled")):
        load_config(path)


def test_mesh_list_of_non_text(folder):
    text = MINIMAL.replace("  path: target.obj", "  path: target.obj\n  mesh: [head, 3]")
    path = write(folder, text)
    with config_error(path, "target.mesh[1]", "expected text, got the integer 3",
                      line_of(text, "mesh")):
        load_config(path)


def test_missing_required_key_points_at_its_section(folder):
    text = MINIMAL.replace("  path: ict_face.glb\n", "")
    path = write(folder, text)
    with config_error(path, "source.path", "missing required key 'path'",
                      line_of(text, "source")):
        load_config(path)


def test_landmarks_may_come_from_the_asset(folder):
    text = MINIMAL.replace("  landmarks: ict.landmarks.json\n", "")
    assert load_config(write(folder, text)).source.landmarks is None


def test_missing_top_level_key(folder):
    text = MINIMAL.split("outputs:")[0]
    path = write(folder, text)
    with config_error(path, "outputs", "missing required key 'outputs'"):
        load_config(path)


def test_no_outputs(folder):
    text = MINIMAL.split("outputs:")[0] + "outputs: []\n"
    path = write(folder, text)
    with config_error(path, "outputs", "must not be empty", line_of(text, "outputs")):
        load_config(path)


def test_enum(folder):
    text = MINIMAL + "parts:\n  - {name: eye, source: a, target: b, motion: rigidly}\n"
    path = write(folder, text)
    with config_error(path, "parts[0].motion", "must be one of rigid, affine; got text 'rigidly'",
                      line_of(text, "rigidly")):
        load_config(path)


def test_minimum(folder):
    text = MINIMAL + "cloning:\n  ray_length: 0\n"
    path = write(folder, text)
    with config_error(path, "cloning.ray_length", "must be > 0, got 0",
                      line_of(text, "ray_length")):
        load_config(path)


def test_not_finite(folder):
    text = MINIMAL + "cloning:\n  refine:\n    min_spacing: .nan\n"
    path = write(folder, text)
    with config_error(path, "cloning.refine.min_spacing", "must be a finite number",
                      line_of(text, "min_spacing")):
        load_config(path)


def test_first_problem_in_document_order_is_reported_with_a_count(folder):
    text = MINIMAL.replace("version: 1\n", "version: 1\nfoo: 1\n") + "bar: 2\n"
    path = write(folder, text)
    with config_error(path, "foo", "unknown key 'foo'.*\\(and 1 more problem\\)$", 2):
        load_config(path)


@pytest.mark.parametrize("version", ["2", "0", "1.5"])
def test_unsupported_version(folder, version):
    text = MINIMAL.replace("version: 1", f"version: {version}")
    path = write(folder, text)
    with config_error(path, "version", f"unsupported config version {version}; this "
                      "fmc-pipeline reads version 1", 1):
        load_config(path)


def test_version_as_text(folder):
    text = MINIMAL.replace("version: 1", "version: '1'")
    path = write(folder, text)
    with config_error(path, "version", "must be 1, got text '1'", 1):
        load_config(path)


def test_missing_version(folder):
    path = write(folder, MINIMAL.replace("version: 1\n", ""))
    with config_error(path, "version", "missing required key 'version'"):
        load_config(path)


# ------------------------------------------------------------------------------------------
# Files, parts, outputs
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("field,needle", [
    ("source.path", "ict_face.glb"),
    ("source.landmarks", "ict.landmarks.json"),
    ("target.path", "target.obj"),
    ("target.landmarks", "target.landmarks.json"),
])
def test_input_file_that_does_not_exist(folder, field, needle):
    (folder / needle).unlink()
    path = write(folder, MINIMAL)
    with config_error(path, field, f"file not found: {re.escape(str(folder / needle))}",
                      line_of(MINIMAL, needle)):
        load_config(path)


def test_input_that_is_a_folder(folder):
    (folder / "mesh.glb").mkdir()
    text = MINIMAL.replace("ict_face.glb", "mesh.glb")
    path = write(folder, text)
    with config_error(path, "source.path", "not a file", line_of(text, "mesh.glb")):
        load_config(path)


def test_duplicate_part_names(folder):
    text = MINIMAL + textwrap.dedent("""\
        parts:
          - {name: eye, source: M_EyeLeft, target: eyeL}
          - {name: eye, source: M_EyeRight, target: eyeR}
        """)
    path = write(folder, text)
    with config_error(path, "parts[1].name", f"duplicate part name 'eye' \\(also parts\\[0\\], "
                      f"line {line_of(text, 'M_EyeLeft')}\\)", line_of(text, "M_EyeRight")):
        load_config(path)


def test_group_in_two_parts(folder):
    text = MINIMAL + textwrap.dedent("""\
        parts:
          - {name: eye_left, source: M_Eyes, target: eyeL}
          - {name: eye_right, source: [M_Eyes], target: eyeR}
        """)
    path = write(folder, text)
    with config_error(path, "parts[1].source", "group 'M_Eyes' is already in part 'eye_left'",
                      line_of(text, "eye_right")):
        load_config(path)


@pytest.mark.parametrize("output,what", [
    ("ict_face.glb", "source.path"),
    ("./target.landmarks.json", "target.landmarks"),
    ("shapes/../target.obj", "target.path"),
    ("shapes/jawOpen.obj", "source.blendshapes"),
    ("config.yaml", "the config file itself"),
])
def test_output_that_would_overwrite_an_input(folder, output, what):
    text = _with_blendshapes("shapes/*.obj").replace("out/target.glb", output)
    path = write(folder, text)
    with config_error(path, "outputs[0].path", f"would overwrite an input \\({what}",
                      line_of(text, "- path")) as info:
        load_config(path)
    assert info.value.hint


def test_output_that_overwrites_an_input_through_a_symlink(folder):
    (folder / "linked").symlink_to(folder / "shapes")
    text = MINIMAL.replace("  landmarks: ict.landmarks.json\n",
                           "  landmarks: ict.landmarks.json\n  blendshapes: [linked/jawOpen.obj]\n",
                           1).replace("out/target.glb", "shapes/jawOpen.obj")
    path = write(folder, text)
    with config_error(path, "outputs[0].path", r"would overwrite an input \(source.blendshapes"):
        load_config(path)


def test_output_hard_linked_to_an_input(folder):
    os.link(folder / "target.obj", folder / "copy.obj")
    text = MINIMAL.replace("out/target.glb", "copy.obj")
    path = write(folder, text)
    with config_error(path, "outputs[0].path", r"would overwrite an input \(target.path"):
        load_config(path)


def test_two_outputs_with_the_same_path(folder):
    text = MINIMAL + "  - path: out/../out/target.glb\n"
    path = write(folder, text)
    with config_error(path, "outputs[1].path", r"same file as outputs\[0\].path",
                      line_of(text, "out/../out")):
        load_config(path)


def test_output_without_suffix(folder):
    text = MINIMAL.replace("out/target.glb", "out/target")
    path = write(folder, text)
    with config_error(path, "outputs[0].path", "has no suffix"):
        load_config(path)


def test_output_that_is_a_folder(folder):
    (folder / "out/t.glb").mkdir(parents=True)
    text = MINIMAL.replace("out/target.glb", "out/t.glb")
    path = write(folder, text)
    with config_error(path, "outputs[0].path", "is a folder"):
        load_config(path)


def test_report_that_would_overwrite_an_input(folder):
    text = MINIMAL + "report: target.landmarks.json\n"
    path = write(folder, text)
    with config_error(path, "report", r"would overwrite an input \(target.landmarks",
                      line_of(text, "report")):
        load_config(path)


def test_report_that_is_an_output(folder):
    text = MINIMAL + "report: out/target.glb\n"
    path = write(folder, text)
    with config_error(path, "report", r"same file as outputs\[0\].path", line_of(text, "report")):
        load_config(path)


# ------------------------------------------------------------------------------------------
# Shape selection
# ------------------------------------------------------------------------------------------

NAMES = ["jawOpen", "mouthSmile_L", "mouthSmile_R", "browUp", "MouthClose"]


def _spec(include=(), exclude=()) -> FaceSpec:
    return FaceSpec(Path("f.glb"), None, Path("f.json"), None, tuple(include), tuple(exclude))


def test_selection_default_is_everything_in_input_order():
    assert selected_shape_names(NAMES, _spec()) == NAMES


def test_selection_include_keeps_input_order_not_pattern_order():
    assert selected_shape_names(NAMES, _spec(["mouth*", "jawOpen"])) == \
        ["jawOpen", "mouthSmile_L", "mouthSmile_R"]


def test_selection_is_case_sensitive_on_every_platform():
    assert selected_shape_names(NAMES, _spec(["Mouth*"])) == ["MouthClose"]


def test_selection_exclude_after_include():
    assert selected_shape_names(NAMES, _spec(["mouth*"], ["*_R"])) == ["mouthSmile_L"]
    assert selected_shape_names(NAMES, _spec(exclude=["nothing*"])) == NAMES


def test_include_pattern_that_matches_nothing():
    with pytest.raises(ConfigError, match=r"^config.yaml: source.include\[1\]: 'eye\*' matches "
                                          r"no blendshape of the source \(it has jawOpen, "):
        selected_shape_names(NAMES, _spec(["jaw*", "eye*"]), file="config.yaml")


def test_include_on_a_face_without_shapes():
    with pytest.raises(ConfigError, match=r"source.include\[0\]: .*no blendshapes"):
        selected_shape_names([], _spec(["jaw*"]))


# ------------------------------------------------------------------------------------------
# The schema itself
# ------------------------------------------------------------------------------------------

def test_schema_is_valid_draft_2020_12():
    schema = json.loads(SCHEMA_FILE.read_text())
    jsonschema.Draft202012Validator.check_schema(schema)
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["$id"] == "https://fmc-pipeline.dev/schemas/config/1"


def test_packaged_schema_is_the_top_level_file():
    assert config_schema() == json.loads(SCHEMA_FILE.read_text())


def _object_schemas(schema: dict, where: str = "#"):
    """Every (location, subschema) that describes a mapping with named properties."""
    if "properties" in schema:
        yield where, schema
    for key in ("properties", "$defs"):
        for name, sub in schema.get(key, {}).items():
            yield from _object_schemas(sub, f"{where}/{key}/{name}")
    for key in ("items", "additionalProperties"):
        if isinstance(schema.get(key), dict):
            yield from _object_schemas(schema[key], f"{where}/{key}")


def test_schema_every_property_is_described_and_closed():
    objects = list(_object_schemas(config_schema()))
    assert len(objects) >= 8
    for where, schema in objects:
        assert schema.get("additionalProperties") is False, where
        for name, prop in schema["properties"].items():
            assert prop.get("description"), f"{where}/properties/{name}"
    # the one free-form object
    options = config_schema()["properties"]["outputs"]["items"]["properties"]["options"]
    assert options["type"] == "object" and options["additionalProperties"] is True


def _schema_at(*keys: str) -> dict:
    schema = config_schema()
    for index, key in enumerate(keys):
        schema = schema["properties"][key]
        if index < len(keys) - 1 and schema.get("type") == "array":
            schema = schema["items"]
    return schema


def test_schema_defaults_equal_the_dataclass_defaults():
    def default(*keys):
        return _schema_at(*keys)["default"]

    cloning, refine = CloningOptions(), RefineOptions()
    assert default("cloning", "moving_threshold") == cloning.moving_threshold
    assert default("cloning", "ray_length") == cloning.ray_length
    assert cloning.refine == refine
    for f in dataclasses.fields(RefineOptions):
        assert default("cloning", "refine", f.name) == getattr(refine, f.name), f.name
    assert "default" not in _schema_at("cloning", "projection", "ray_length")  # = ray_length
    assert cloning.projection_ray_length == cloning.ray_length
    assert default("cloning", "smoothing") == cloning.smoothing
    assert default("cloning", "detected_smoothing") == cloning.detected_smoothing
    assert default("cloning", "detected_outlier_scale") == cloning.detected_outlier_scale
    assert default("cloning", "detected_mouth_corners") == cloning.detected_mouth_corners
    assert default("cloning", "detect_both") == cloning.detect_both
    assert default("cloning", "slide_rounds") == cloning.slide_rounds
    assert default("cloning", "projection", "closest_ratio") == cloning.projection_closest_ratio
    assert default("parts", "motion") == PartSpec("n", [], []).motion
    assert default("parts", "role") == PartSpec("n", [], []).role
    for f in dataclasses.fields(InteriorOptions):
        assert default("cloning", "interior", f.name) == getattr(InteriorOptions(), f.name)
    assert default("names", "preset") == NameOptions().preset
    assert default("names", "map") == NameOptions().map
    assert default("outputs", "options") == OutputSpec(Path("x")).options
    spec = FaceSpec(Path("f"), None, Path("l"))
    assert default("source", "include") == list(spec.include)
    assert default("source", "exclude") == list(spec.exclude)
    # the sections whose absence means "all defaults"
    assert default("cloning") == {} and default("cloning", "refine") == {}
    assert default("cloning", "projection") == {} and default("parts") == []


def test_every_cloning_option_is_in_the_schema_and_back():
    props = _schema_at("cloning")["properties"]
    assert set(props) == {"moving_threshold", "ray_length", "refine", "projection",
                          "normal_offsets", "contours", "smoothing", "detected_smoothing",
                          "detected_outlier_scale", "detected_mouth_corners", "detect_both",
                          "slide_rounds", "register", "transport", "auto_residual", "interior",
                          "contact"}
    assert set(props["register"]["properties"]) == {f.name for f in
                                                    dataclasses.fields(RegisterOptions)}
    assert set(props["projection"]["properties"]) == {"ray_length", "closest_ratio"}
    assert set(props["contours"]["properties"]) == {f.name for f in
                                                    dataclasses.fields(ContourOptions)}
    assert set(props["refine"]["properties"]) == {f.name for f in dataclasses.fields(RefineOptions)}
    assert {f.name for f in dataclasses.fields(CloningOptions)} == \
        {"moving_threshold", "ray_length", "refine", "projection_ray_length", "normal_offsets",
         "contours", "smoothing", "detected_smoothing", "detected_outlier_scale",
         "detected_mouth_corners", "detect_both",
         "slide_rounds", "projection_closest_ratio", "register", "transport", "auto_residual",
         "interior", "contact"}


def test_config_fields():
    assert [f.name for f in dataclasses.fields(Config)] == \
        ["path", "source", "target", "parts", "cloning", "outputs", "report", "names",
         "asset_roots"]


# ------------------------------------------------------------------------------------------
# Property: any unknown top-level key is rejected by name
# ------------------------------------------------------------------------------------------

KNOWN_TOP_LEVEL = set(json.loads(SCHEMA_FILE.read_text())["properties"])


@settings(max_examples=150, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(key=st.text(max_size=40).filter(lambda k: k not in KNOWN_TOP_LEVEL))
def test_any_unknown_top_level_key_is_rejected_by_name(folder, key):
    # double-quoted, so the key is text whatever characters it holds
    extra = yaml.safe_dump({key: 1}, default_style='"', allow_unicode=True, width=1000)
    text = MINIMAL + extra
    path = write(folder, text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert len(message.splitlines()) == 1, message
    assert message.startswith(f"{path}: ")
    assert repr(key)[:77] in message  # long keys are shown cut short
    assert "allowed: version, source, target, parts, cloning, outputs, report" in message
    assert info.value.line == len(MINIMAL.splitlines()) + 1


def test_include_and_exclude_accept_one_name(folder):
    text = MINIMAL.replace("  landmarks: ict.landmarks.json\n",
                           "  landmarks: ict.landmarks.json\n  include: 'mouth*'\n"
                           "  exclude: mouthSmile_R\n", 1)
    config = load_config(write(folder, text))
    assert config.source.include == ("mouth*",) and config.source.exclude == ("mouthSmile_R",)


def test_empty_blendshape_name(folder):
    text = _with_blendshapes("{'': shapes/jawOpen.obj}")
    path = write(folder, text)
    with config_error(path, "source.blendshapes", "names must not be empty",
                      line_of(text, "blendshapes")):
        load_config(path)


def test_register_and_transport_keys_reach_the_core(folder):
    from fmc_pipeline.pipeline import settings_from

    path = folder / "config.yaml"
    path.write_text(MINIMAL + "cloning:\n  transport: rotation\n  register:\n    enabled: false\n"
                    "    stiffness: [10, 1]\n    max_distance: 0.5\n")
    settings = settings_from(load_config(path))
    assert settings.transport == "rotation" and not settings.register
    assert settings.register_stiffness == (10.0, 1.0) and settings.register_max_distance == 0.5
    path.write_text(MINIMAL + "cloning:\n  auto_residual: 0.02\n")
    settings = settings_from(load_config(path))
    assert settings.transport == "auto" and settings.auto_residual == 0.02
    path.write_text(MINIMAL + "cloning:\n  transport: sideways\n")
    with pytest.raises(ConfigError, match="transport"):
        load_config(path)


def test_detected_mouth_corners_reach_the_core_only_for_detected_points(folder):
    from fmc_pipeline.pipeline import settings_from

    path = folder / "config.yaml"
    path.write_text(MINIMAL)
    assert settings_from(load_config(path), detected=True).mouth_corners == "fit"
    assert settings_from(load_config(path)).mouth_corners == "points"  # typed points: as given
    # only the source's points detected: the fit is smoother, the typed target keeps its corners
    only_source = settings_from(load_config(path), detected=True, target_detected=False)
    assert only_source.mouth_corners == "points" and only_source.smoothing == 12.0
    path.write_text(MINIMAL + "cloning:\n  detected_mouth_corners: points\n")
    assert settings_from(load_config(path), detected=True).mouth_corners == "points"
    path.write_text(MINIMAL + "cloning:\n  detected_mouth_corners: nearest\n")
    with pytest.raises(ConfigError, match=r"cloning.detected_mouth_corners: .*'nearest'"):
        load_config(path)


def test_detect_both_is_read(folder):
    assert load_config(write(folder, MINIMAL)).cloning.detect_both is True
    config = load_config(write(folder, MINIMAL + "cloning: {detect_both: false}\n"))
    assert config.cloning.detect_both is False
    with pytest.raises(ConfigError, match="cloning.detect_both"):
        load_config(write(folder, MINIMAL + "cloning: {detect_both: sometimes}\n"))


def test_the_shipped_schemas_have_no_repeated_keys():
    """A JSON object with a key twice loads as its last copy: an edit to the first is lost."""
    def unique(pairs):
        keys = [key for key, _ in pairs]
        assert len(keys) == len(set(keys)), sorted({k for k in keys if keys.count(k) > 1})
        return dict(pairs)

    for path in sorted((REPO / "schemas").glob("*.json")):
        json.loads(path.read_text(), object_pairs_hook=unique)
