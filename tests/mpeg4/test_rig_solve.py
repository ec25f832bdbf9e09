"""MPEG-4 shapes solved from a face's own rig (fmc_pipeline.mpeg4.rig_solve): the solver on known
answers, the table round trip, and the issue's targets on the shipped ICT face and its 53 ARKit
shapes."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse

from fmc_pipeline.cli import main
from fmc_pipeline.config import load_config
from fmc_pipeline.errors import AssetError, ConfigError
from fmc_pipeline.io import read_face
from fmc_pipeline.model import BlendShape
from fmc_pipeline.mpeg4.rig_solve import (
    BUMP_PREFIX,
    apply_table,
    graph_laplacian,
    load_fap_table,
    parse_fap_table,
    roughness,
    solve_from_rig,
    sparse_bounded_fit,
    write_fap_table,
)
from fmc_pipeline.mpeg4.synthesize import synthesize

SAMPLE = Path(__file__).resolve().parents[2] / "configs" / "sample"
ICT_FACE_VERTICES = 9409


# ----------------------------------------------------------------------------- the fit


def test_sparse_fit_recovers_a_known_combination():
    rng = np.random.default_rng(3)
    matrix = rng.normal(size=(40, 12))
    truth = np.zeros(12)
    truth[[2, 7]] = (0.3, 0.8)
    weights = sparse_bounded_fit(matrix, matrix @ truth, np.ones(40))
    np.testing.assert_allclose(weights, truth, atol=1e-9)


def test_sparse_fit_keeps_the_rig_range_and_few_shapes():
    rng = np.random.default_rng(4)
    matrix = rng.normal(size=(30, 10))
    weights = sparse_bounded_fit(matrix, 2.5 * matrix[:, 4], np.ones(30))
    assert weights[4] == pytest.approx(1.0)           # clipped at the top of [0, 1]
    assert weights.min() >= 0.0 and weights.max() <= 1.0
    # A target no column explains is fitted with at most MAX_SHAPES columns.
    dense = sparse_bounded_fit(matrix, rng.normal(size=30), np.ones(30), max_shapes=3)
    assert np.count_nonzero(dense) <= 3


def test_row_weights_favour_the_own_point():
    # Two columns: one hits row 0 exactly but disturbs row 1, the other the reverse.
    matrix = np.array([[1.0, 0.5], [0.5, 0.0]])
    target = np.array([1.0, 0.0])
    heavy = sparse_bounded_fit(matrix, target, np.array([100.0, 1.0]))
    assert (matrix @ heavy)[0] == pytest.approx(1.0, abs=1e-3)


def test_roughness_known_answers():
    # A 3x3 grid of vertices: a translation is perfectly smooth, a spike at the centre is not.
    points = np.array([(x, y, 0.0) for y in range(3) for x in range(3)], dtype=float)
    triangles = np.array([(0, 1, 4), (0, 4, 3), (1, 2, 5), (1, 5, 4), (3, 4, 7), (3, 7, 6),
                          (4, 5, 8), (4, 8, 7)])
    laplacian = graph_laplacian(triangles, len(points))
    assert isinstance(laplacian, scipy.sparse.csr_matrix)
    assert roughness(np.tile([0.0, 0.0, 1.0], (9, 1)), laplacian) == pytest.approx(0.0)
    spike = np.zeros((9, 3))
    spike[4, 2] = 1.0
    assert roughness(spike, laplacian) == pytest.approx(1.0)   # only the centre moves; L d = d
    assert np.isnan(roughness(np.zeros((9, 3)), laplacian))


# ----------------------------------------------------------------------------- on ICT


@pytest.fixture(scope="module")
def ict():
    asset = read_face(SAMPLE / "ict_face.glb")
    landmarks = json.loads((SAMPLE / "ict_face.landmarks.json").read_text())["points"]
    skin = np.arange(asset.mesh.vertex_count) < ICT_FACE_VERTICES
    return asset, landmarks, skin


@pytest.fixture(scope="module")
def solved(ict):
    asset, landmarks, skin = ict
    return solve_from_rig(asset.mesh.points, asset.mesh.triangles(), landmarks,
                          asset.blendshapes, skin_mask=skin)


def test_a_rig_holding_the_answer_is_found(ict):
    """Known answer on the real face: a rig whose shapes are some of the synthesized shapes
    themselves (renamed) plus decoys gives those FAPs exactly their own shape, weight 1."""
    asset, landmarks, skin = ict
    bumps, _ = synthesize(asset.mesh.points, asset.mesh.triangles(), landmarks, skin_mask=skin)
    by_name = {s.name: s for s in bumps}
    answers = ("open_jaw", "raise_b_midlip", "close_t_l_eyelid", "raise_l_i_eyebrow")
    rig = [BlendShape(f"rig_{name}", by_name[name].deltas) for name in answers]
    rig += [s for s in asset.blendshapes if s.name in ("jawOpen", "browInnerUp_L", "eyeBlink_L")]
    result = solve_from_rig(asset.mesh.points, asset.mesh.triangles(), landmarks, rig,
                            skin_mask=skin)
    for name in answers:
        assert result.table[name] == pytest.approx({f"rig_{name}": 1.0}, abs=1e-6), name
        assert result.report["shapes"][name]["made"] == "rig"
        shape = next(s for s in result.shapes if s.name == name)
        np.testing.assert_allclose(shape.deltas, by_name[name].deltas, atol=1e-9)


def test_ict_faps_meet_the_standard(solved):
    """Every FAP the rig can produce moves its point within 5 % of its amplitude and leaks at
    most 15 % of it into any other FAP's coordinate."""
    low = {n: m for n, m in solved.report["shapes"].items() if "point_motion" in m}
    from_rig = {n: m for n, m in low.items() if m["made"] != "bump"}
    assert {"open_jaw", "thrust_jaw", "shift_jaw", "close_t_l_eyelid", "close_t_r_eyelid",
            "close_b_l_eyelid", "lift_l_cheek", "stretch_l_cornerlip_o"} <= set(from_rig)
    assert len(from_rig) >= 14, sorted(set(low) - set(from_rig))
    for name, m in from_rig.items():
        assert abs(m["point_motion"] - m["amplitude"]) <= 0.05 * m["amplitude"], name
        assert m["other_max_pct"] <= 15.0, (name, m["other_worst"])
        assert m["bump_share"] <= 0.5, name   # the rig does most of the work
    # The rig makes the big ones itself: the jaw from jawOpen, the lids from eyeBlink.
    assert max(solved.table["open_jaw"], key=solved.table["open_jaw"].get) == "jawOpen"
    assert max(solved.table["close_t_l_eyelid"],
               key=solved.table["close_t_l_eyelid"].get) == "eyeBlink_L"
    for name, entry in solved.table.items():
        rig_weights = [w for k, w in entry.items() if not k.startswith(BUMP_PREFIX)]
        assert all(0.0 <= w <= 1.0 for w in rig_weights)
        assert len(rig_weights) <= (4 if name in low else 8), name


def test_ict_visemes_and_expressions_are_as_smooth_as_the_rig(solved):
    rig_median = statistics.median(solved.report["rig"].values())
    shapes = solved.report["shapes"]
    combined = [m["roughness"] for n, m in shapes.items() if n.startswith(("viseme_",
                                                                            "expression_"))]
    assert len(combined) == 20
    assert statistics.median(combined) <= 1.5 * rig_median
    assert shapes["open_jaw"]["roughness"] <= 2.0 * solved.report["rig"]["jawOpen"]


def test_ict_fallbacks_are_named(solved):
    fallbacks = [n for n, m in solved.report["shapes"].items() if m["made"] == "bump"]
    assert solved.table["thrust_l_eyeball"] == {"bump:thrust_l_eyeball": 1.0}
    assert "thrust_l_eyeball" in fallbacks
    lines = " ".join(w for w in solved.warnings if w.startswith("from the rig:"))
    assert all(name in lines for name in fallbacks)
    assert "no rig shape moves the feature point of lower_t_midlip" in lines
    assert "corrections would outweigh the rig's shapes in " in lines
    for name in fallbacks:   # exactly the synthesized shape
        assert solved.report["shapes"][name]["bump_share"] == 1.0


def test_table_round_trip_and_hand_edit(ict, solved, tmp_path):
    asset, landmarks, skin = ict
    text = write_fap_table(tmp_path / "t.json", solved.table, rig_source="ict_face.glb")
    table = parse_fap_table(json.loads(text), "t.json")
    assert table.keys() == solved.table.keys()
    # A TD sets open_jaw to jawOpen alone: only that shape changes, exactly to 0.5 jawOpen.
    edited = solve_from_rig(asset.mesh.points, asset.mesh.triangles(), landmarks,
                            asset.blendshapes, skin_mask=skin,
                            table={**table, "open_jaw": {"jawOpen": 0.5}})
    jaw = next(s for s in edited.shapes if s.name == "open_jaw")
    rig_jaw = next(s for s in asset.blendshapes if s.name == "jawOpen")
    np.testing.assert_allclose(jaw.deltas, 0.5 * rig_jaw.deltas)
    assert edited.report["shapes"]["open_jaw"]["made"] == "table"
    for a, b in zip(edited.shapes, solved.shapes):
        if a.name != "open_jaw":
            # the table stores weights to 1e-4
            np.testing.assert_allclose(a.deltas, b.deltas, atol=2e-3 * np.abs(b.deltas).max())


@pytest.mark.parametrize(("data", "match"), [
    ({"version": 2, "shapes": {}}, "a FAP table is"),
    ({"version": 1, "shapes": {"open_mouth": {}}}, "not an MPEG-4 shape name"),
    ({"version": 1, "shapes": {"open_jaw": [1]}}, "must map shape names"),
    ({"version": 1, "shapes": {"open_jaw": {"jawOpen": "x"}}}, "finite number"),
    ({"version": 1, "shapes": {"open_jaw": {"jawOpen": float("nan")}}}, "finite number"),
])
def test_bad_tables_are_refused(data, match):
    with pytest.raises(ConfigError, match=match):
        parse_fap_table(data, "t.json")


def test_a_table_naming_a_missing_shape_is_refused(ict):
    asset, landmarks, skin = ict
    bumps, _ = synthesize(asset.mesh.points, asset.mesh.triangles(), landmarks, skin_mask=skin)
    with pytest.raises(AssetError, match="open_jaw: no rig shape 'jawDrop'"):
        apply_table({"open_jaw": {"jawDrop": 1.0}}, bumps, asset.blendshapes)


def test_the_shipped_preset_is_the_ict_solve(solved):
    preset = load_fap_table("preset:ict-arkit")
    assert preset.keys() == solved.table.keys()
    for name, entry in solved.table.items():
        assert preset[name].keys() == entry.keys(), name
        for key, weight in entry.items():
            assert preset[name][key] == pytest.approx(weight, abs=1e-4), (name, key)
    with pytest.raises(ConfigError, match="no preset 'arkit52'"):
        load_fap_table("preset:arkit52")


HOSTILE_TABLES = {
    # 9 levels of 9 aliases: a 1 kB file that PyYAML alone expands to 9^9 weights
    "bomb.yaml": "a: &a [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]\n" + "".join(
        f"{chr(98 + i)}: &{chr(98 + i)} [" + ", ".join([f"*{chr(97 + i)}"] * 9) + "]\n"
        for i in range(8)),
    "deep.json": "[" * 100_000 + "]" * 100_000,
    "digits.json": '{"version": 1, "shapes": {"open_jaw": {"jawOpen": 1' + "0" * 5000 + "}}}",
}


@pytest.mark.parametrize("name", sorted(HOSTILE_TABLES))
def test_hostile_tables_are_refused_in_one_line(tmp_path, name):
    """A FAP table is user input: the config's budgets apply (alias nodes, nesting, digits)."""
    path = tmp_path / name
    path.write_text(HOSTILE_TABLES[name])
    with pytest.raises(ConfigError) as refused:
        load_fap_table(path)
    message = str(refused.value)
    assert str(path) in message and "\n" not in message
    assert any(word in message for word in ("alias", "nodes", "nest", "digits")), message


# ----------------------------------------------------------------------------- commands


def test_synthesize_command_from_a_table(tmp_path, capsys):
    """``synthesize --fap-table preset:ict-arkit``: the shapes the table defines, the table and
    the report beside the output."""
    out = tmp_path / "ict_rig.glb"
    assert main(["synthesize", str(SAMPLE / "ict_face.glb"), "--landmarks",
                 str(SAMPLE / "ict_face.landmarks.json"), "--rigid", "9409:12549",
                 "--fap-table", "preset:ict-arkit", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert ("made 68 MPEG-4 shapes from the rig: 0 rig only, 0 rig with bump corrections, "
            "0 synthesized bumps, 68 from the table") in printed
    table = load_fap_table(tmp_path / "ict_rig.fap-table.json")
    assert table == load_fap_table("preset:ict-arkit")
    report = json.loads((tmp_path / "ict_rig.rig-solve.json").read_text())
    assert report["shapes"]["open_jaw"]["point_error_pct"] <= 5.0
    asset = read_face(out)
    source = read_face(SAMPLE / "ict_face.glb")
    jaw = next(s for s in asset.blendshapes if s.name == "open_jaw")
    assert jaw.metadata["fap"] == 3 and jaw.metadata["made"] == "table"
    rig_jaw = next(s for s in source.blendshapes if s.name == "jawOpen").deltas
    assert np.corrcoef(jaw.deltas.ravel(), rig_jaw.ravel())[0, 1] > 0.99


def test_from_rig_needs_a_rig(tmp_path, capsys):
    out = tmp_path / "mp.glb"
    assert main(["synthesize", str(SAMPLE / "mediapipe_face.obj"), "--landmarks",
                 str(SAMPLE / "mediapipe_face.landmarks.json"), "--from-rig", "-o",
                 str(out)]) == 2
    assert "--from-rig: has no blendshapes to solve from" in capsys.readouterr().err
    assert not out.exists()


def _config(tmp_path, synthesize: str, source: str = "ict_face.glb",
            landmarks: str = "ict_face.landmarks.json") -> Path:
    config = tmp_path / "c.yaml"
    config.write_text(f"""version: 1
source:
  path: {SAMPLE / source}
  landmarks: {SAMPLE / landmarks}
  synthesize: {synthesize}
target:
  path: {SAMPLE / 'mediapipe_face.usda'}
outputs: [{{path: out.glb}}]
""")
    return config


def test_config_synthesize_from(tmp_path):
    assert load_config(_config(tmp_path, "true")).source.synthesize_from == "bumps"
    spec = load_config(_config(tmp_path, "{from: rig, fap_table: 'preset:ict-arkit'}")).source
    assert spec.synthesize and spec.synthesize_from == "rig"
    assert spec.fap_table == Path("preset:ict-arkit")
    assert load_config(_config(tmp_path, "{}")).source.synthesize_from == "auto"


def test_config_from_rig_without_a_rig_is_refused(tmp_path, capsys):
    config = _config(tmp_path, "{from: rig}", "mediapipe_face.obj",
                     "mediapipe_face.landmarks.json")
    assert main(["validate", str(config)]) == 2
    assert "has no blendshapes to solve the MPEG-4 shapes from" in capsys.readouterr().err
    assert main(["validate", str(_config(tmp_path, "{from: skin}"))]) == 2
    assert "source.synthesize" in capsys.readouterr().err
