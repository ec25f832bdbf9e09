"""Role defaults from the geometry (cloning/roles.py, decision 015): every mesh of a multi-mesh
glTF target that no part names gets a role, and the report says which and why.

Chosen on ICT's parts as one avatar (benchmarks/multimesh.py): the run with no target parts must
give each mesh the role the hand-written config gives it, and clone exactly what that config
clones. Checked on the MediaPipe avatar of tests/test_avatar.py (a hat, brow strips 1 mm off the
skin), which the rules were not tuned on.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from benchmarks.multimesh import SOURCE_ROLES, build_avatar, write_config, write_split_source
from fmc_pipeline.config import load_config
from fmc_pipeline.io import read_face
from fmc_pipeline.pipeline import run

sys.path.insert(0, str(Path(__file__).resolve().parent))
import test_avatar  # noqa: E402  (the MediaPipe avatar's builder)

SOURCE_EYES = [{"name": "eyes", "source": ["9409:12549"]}]


def _deltas(path: Path) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    face = read_face(path)
    return {s.name: s.deltas for s in face.blendshapes}, face.mesh.groups


@pytest.fixture(scope="module")
def ict_runs(tmp_path_factory):
    """The ICT avatar run twice: with the hand-written parts, and with only the source's eyes."""
    runs = {}
    for label in ("config", "geometry"):
        folder = tmp_path_factory.mktemp(label)
        built = build_avatar(folder)
        config = write_config(folder, built, outputs=("out/avatar.glb",))
        if label == "geometry":
            document = yaml.safe_load(config.read_text())
            document["parts"] = SOURCE_EYES
            config.write_text(yaml.safe_dump(document))
        runs[label] = (run(load_config(config)), *_deltas(folder / "out" / "avatar.glb"))
    return runs


def test_the_geometry_gives_each_ict_part_the_role_a_td_would(ict_runs):
    roles = ict_runs["geometry"][0]["mesh_roles"]
    assert {name: entry["role"] for name, entry in roles.items()} == {
        "skin": "skin", "eyeLeft": "rigid", "eyeRight": "rigid", "teeth": "rigid",
        "occlusion": "follow", "hat": "static"}
    assert all(entry["from"] == "geometry" for entry in roles.values())
    assert "feature points" in roles["skin"]["why"]
    assert "socket" in roles["eyeLeft"]["why"] and "turns with the source's" in \
        roles["eyeLeft"]["why"]
    assert "never within" in roles["hat"]["why"]
    # the hand-written config's parts are reported as the config's
    written = ict_runs["config"][0]["mesh_roles"]
    assert written["hat"] == {"role": "static", "why": "the config's part hat", "from": "config"}


def test_the_default_roles_clone_what_the_hand_written_config_clones(ict_runs):
    _, by_config, groups = ict_runs["config"]
    _, by_geometry, _ = ict_runs["geometry"]
    assert sorted(by_config) == sorted(by_geometry)
    for name, deltas in by_config.items():
        np.testing.assert_allclose(by_geometry[name], deltas, rtol=0, atol=1e-9, err_msg=name)
        assert not by_geometry[name][groups["hat"]].any(), name  # static: exactly 0
    # and that is not nothing: the teeth go down with the jaw, the eye occlusion with the lid
    assert np.abs(by_geometry["jawOpen"][groups["teeth"]]).max() > 0.01
    assert np.abs(by_geometry["eyeBlink_L"][groups["occlusion"]]).max() > 0.002


def test_a_multi_mesh_source_needs_no_parts_either(ict_runs, tmp_path, capsys):
    """The ICT sample as three meshes (face, two eyeballs) and the avatar with no parts at all:
    the source's eyes are found (source_mesh_roles) and left out of its skin as the
    hand-written ranges leave them, the target's eyes pair with them, and the clone is the
    hand-written config's."""
    built = build_avatar(tmp_path)
    config = write_config(tmp_path, built, outputs=("out/avatar.glb",),
                          source=write_split_source(tmp_path))
    document = yaml.safe_load(config.read_text())
    del document["parts"]
    config.write_text(yaml.safe_dump(document))
    from fmc_pipeline.cli import main

    assert main(["run", str(config)]) == 0
    assert ("source mesh roles from the geometry (not skin: a source part): face skin, "
            "eyeLeft rigid, eyeRight rigid") in capsys.readouterr().out
    report = json.loads(load_config(config).report.read_text())
    assert {n: e["role"] for n, e in report["source_mesh_roles"].items()} == SOURCE_ROLES
    assert all(e["from"] == "geometry" for e in report["source_mesh_roles"].values())
    roles = report["mesh_roles"]
    assert "turns with the source's eye" in roles["eyeLeft"]["why"]
    _, by_config, _ = ict_runs["config"]
    by_geometry, _ = _deltas(tmp_path / "out" / "avatar.glb")
    for name, deltas in by_config.items():
        np.testing.assert_allclose(by_geometry[name], deltas, rtol=0, atol=1e-9, err_msg=name)
    # off: the eyeballs are skin, the target's eyes have no source eye to turn with
    document["source"]["auto_roles"] = False
    config.write_text(yaml.safe_dump(document))
    off = run(load_config(config))
    assert {n: e["role"] for n, e in off["source_mesh_roles"].items()} == dict.fromkeys(
        SOURCE_ROLES, "skin")
    assert off["mesh_roles"]["eyeLeft"]["role"] == "static"


def test_on_the_mediapipe_avatar_the_hat_is_static_and_the_brows_follow(tmp_path, capsys):
    from fmc_pipeline.cli import main

    test_avatar.build_avatar(tmp_path)
    config = test_avatar.write_config(tmp_path, parts=SOURCE_EYES,
                                      report=str(tmp_path / "report.json"))
    assert main(["run", str(config)]) == 0
    assert ("mesh roles from the geometry (the report says why; parts override): face skin, "
            "hat static, brows follow") in capsys.readouterr().out
    report = json.loads((tmp_path / "report.json").read_text())
    roles = report["mesh_roles"]
    assert {name: entry["role"] for name, entry in roles.items()} == {
        "face": "skin", "hat": "static", "brows": "follow"}
    shapes, groups = _deltas(tmp_path / "out" / "avatar.glb")
    for name, deltas in shapes.items():
        assert not deltas[groups["hat"]].any(), name
    # off, every mesh no part names is skin again: the hat moves with the jaw
    document = yaml.safe_load(config.read_text())
    document["target"]["auto_roles"] = False
    config.write_text(yaml.safe_dump(document))
    report = run(load_config(config))
    assert report["mesh_roles"]["hat"]["role"] == "skin"
    shapes, groups = _deltas(tmp_path / "out" / "avatar.glb")
    assert np.abs(shapes["jawOpen"][groups["hat"]]).max() > 0.0


# benchmarks/head.py's parts as its author first chose them by hand. (The eye blend strips are
# static there now, because ICT's own shapes never move them: a fact of ICT's rig that the
# geometry cannot show; as thin strips on the lids they follow here.)
HEAD_ROLES = {"EyeballLeft": "rigid", "EyeballRight": "rigid", "Teeth": "rigid",
              "LacrimalFluidLeft": "follow", "LacrimalFluidRight": "follow",
              "EyeBlendLeft": "follow", "EyeBlendRight": "follow",
              "EyeOcclusionLeft": "follow", "EyeOcclusionRight": "follow",
              "EyelashesLeft": "follow", "EyelashesRight": "follow", "Hat": "static"}


def test_on_the_production_head_every_part_gets_the_role_its_author_chose():
    """benchmarks/head.py's small head: ICT's 17 parts remeshed and warped, and a hat (skin for
    face, head and neck, mouth socket, eye sockets, gums; rigid eyeballs and teeth; follow for
    the lacrimal fluid, eye blend, occlusion and lashes; the hat static)."""
    from benchmarks.head import build, stored_small
    from fmc_pipeline.cloning.roles import default_roles

    case = build(stored_small(), shapes=["jawOpen"])
    target = case.target
    chosen = default_roles(target.points, target.triangles, case.groups, target.landmarks)
    assert {name: choice.role for name, choice in chosen.items()} == \
        {name: HEAD_ROLES.get(name, "skin") for name in case.groups}
    assert "continues the skin" in chosen["MouthSocket"].reason
