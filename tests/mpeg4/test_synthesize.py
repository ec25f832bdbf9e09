"""MPEG-4 morph targets synthesized from feature points (fmc_pipeline.mpeg4.synthesize), checked
on the shipped ICT face (symmetric, open mouth and eyes, separate eyeballs) and the MediaPipe face
(lips and lids closed by triangles, no eyeballs)."""

from __future__ import annotations

import json
import math
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fmc_pipeline.cloning.contours import MeshGraph
from fmc_pipeline.errors import AssetError, LandmarkError
from fmc_pipeline.io import read_face
from fmc_pipeline.mpeg4 import (
    EXPRESSIONS,
    FAPS,
    FDPS,
    VISEMES,
    FapFrame,
    FapStream,
    compute_fapu,
    parse_shape_metadata,
    stream_weights,
)
from fmc_pipeline.mpeg4.expressions import (
    EXPRESSION_RECIPES,
    GRETA_ACTION_UNITS,
    GRETA_EXPRESSIONS,
    VISEME_RECIPES,
)
from fmc_pipeline.mpeg4.synthesize import (
    AMPLITUDES,
    MIDLINE_FADE,
    ROTATIONS,
    angle_for_drop,
    expression_shape_name,
    jaw_axis,
    synthesize,
    viseme_shape_name,
)

SAMPLE = Path(__file__).resolve().parents[2] / "configs" / "sample"
ICT_FACE_VERTICES = 9409  # face 0..9408, eyeballs 9409..12548
TONGUE_EARS = (43, 44, 45, 46, 65, 66, 67, 68)  # no 6.x / 10.x points on the sample faces
NOT_DISPLACEMENTS = (29, 30, 47)
ROTATIONAL = (3, 19, 20, 21, 22)  # open_jaw turns about the jaw axis, the lids over the eyeball
DIRECTIONS = {"down": (0, -1, 0), "up": (0, 1, 0), "left": (1, 0, 0), "right": (-1, 0, 0),
              "forward": (0, 0, 1)}


class Face:
    def __init__(self, stem: str, skin_below: int | None = None):
        asset = read_face(SAMPLE / f"{stem}.{'glb' if stem == 'ict_face' else 'obj'}")
        self.points = asset.mesh.points
        self.triangles = asset.mesh.triangles()
        self.landmarks = json.loads((SAMPLE / f"{stem}.landmarks.json").read_text())["points"]
        n = len(self.points)
        self.skin = None if skin_below is None else np.arange(n) < skin_below
        started = time.perf_counter()
        shapes, self.warnings = synthesize(self.points, self.triangles, self.landmarks,
                                           skin_mask=self.skin)
        self.seconds = time.perf_counter() - started
        self.shapes = {s.name: s for s in shapes}
        self.ordered = shapes
        self.fapu, _ = compute_fapu({k: self.points[v] for k, v in self.landmarks.items()})
        skin_triangles = self.triangles if self.skin is None else \
            self.triangles[self.skin[self.triangles].all(axis=1)]
        self.graph = MeshGraph(self.points, skin_triangles)

    def p(self, fdp: str) -> np.ndarray:
        return self.points[self.landmarks[fdp]]

    def d(self, name: str, fdp: str) -> np.ndarray:
        return self.shapes[name].deltas[self.landmarks[fdp]]

    def contour(self, *fdps: str, avoid=()) -> np.ndarray:
        """Shortest edge path through the points (the lip and lid edges of docs/landmarks.md)."""
        path = [self.landmarks[fdps[0]]]
        for a, b in zip(fdps[:-1], fdps[1:]):
            path.extend(self.graph.shortest_path(self.landmarks[a], self.landmarks[b],
                                                 set(avoid))[1:].tolist())
        return np.array(path)

    def lips(self) -> tuple[np.ndarray, np.ndarray]:
        upper = self.contour("2.5", "2.7", "2.2", "2.6", "2.4")
        lower = self.contour("2.5", "2.9", "2.3", "2.8", "2.4", avoid=upper[1:-1])
        return upper[1:-1], lower[1:-1]

    def lids(self, eye: str) -> tuple[np.ndarray, np.ndarray]:
        a, up, low, b = ("3.11", "3.1", "3.3", "3.7") if eye == "left" else \
            ("3.12", "3.2", "3.4", "3.8")
        upper = self.contour(a, up, b)
        lower = self.contour(a, low, b, avoid=upper[1:-1])
        return upper[1:-1], lower[1:-1]


@pytest.fixture(scope="module")
def ict() -> Face:
    return Face("ict_face", skin_below=ICT_FACE_VERTICES)


@pytest.fixture(scope="module")
def mediapipe() -> Face:
    return Face("mediapipe_face")


def low_level(face: Face) -> dict[int, object]:
    return {s.metadata["fap"]: s for s in face.ordered if "fap" in s.metadata}


def unit_of(face: Face, number: int) -> float:
    return face.fapu.unit(FAPS[number].unit)


# ----------------------------------------------------------------------------- naming, metadata

def test_one_shape_per_deforming_fap_named_as_table_a(ict):
    shapes = low_level(ict)
    expected = set(range(3, 69)) - set(ROTATIONS) - set(NOT_DISPLACEMENTS) - set(TONGUE_EARS)
    assert set(shapes) == expected
    for number, shape in shapes.items():
        assert shape.name == FAPS[number].name
        assert shape.metadata == {"fap": number, "amplitude": AMPLITUDES[number]}
        assert AMPLITUDES[number] > 0
        assert parse_shape_metadata(shape.metadata).kind == "fap"
    # low-level shapes in FAP order, then visemes 1..14, then expressions 1..6
    numbers = [s.metadata["fap"] for s in ict.ordered if "fap" in s.metadata]
    assert numbers == sorted(numbers)
    assert [s.name for s in ict.ordered[len(numbers):]] == \
        [viseme_shape_name(k) for k in range(1, 15)] + \
        [expression_shape_name(k) for k in range(1, 7)]


def test_visemes_and_expressions_are_named_and_bound(ict):
    visemes = [s for s in ict.ordered if "viseme" in s.metadata]
    expressions = [s for s in ict.ordered if "expression" in s.metadata]
    assert len(visemes) == 14 and len(expressions) == 6
    assert [s.name for s in visemes] == [f"viseme_{VISEMES[k].label}" for k in range(1, 15)]
    assert [s.name for s in expressions] == \
        [f"expression_{EXPRESSIONS[k].name}" for k in range(1, 7)]
    assert visemes[0].name == "viseme_PP" and expressions[0].name == "expression_joy"
    for s in visemes + expressions:
        binding = parse_shape_metadata(s.metadata)
        assert binding.kind in ("viseme", "expression") and binding.code >= 1


def test_skipped_faps_are_warned_about(ict):
    text = "\n".join(ict.warnings)
    for number in TONGUE_EARS + NOT_DISPLACEMENTS:
        assert f"FAP {number} {FAPS[number].name}:" in text
    assert "6.1 is not in the landmarks" in text and "10.1 is not in the landmarks" in text
    for number in ROTATIONS:  # transforms by design: no shape, no warning
        assert f"FAP {number} " not in text


def test_missing_feature_point_skips_its_fap_with_a_warning(ict):
    landmarks = {k: v for k, v in ict.landmarks.items() if k not in ("4.5", "5.2")}
    shapes, warnings = synthesize(ict.points, ict.triangles, landmarks, skin_mask=ict.skin)
    names = {s.name for s in shapes}
    assert "raise_l_o_eyebrow" not in names and "puff_r_cheek" not in names
    assert "raise_l_m_eyebrow" in names  # the brow falls back to a round falloff
    assert any("FAP 35 raise_l_o_eyebrow: feature point 4.5" in w for w in warnings)
    assert any("FAP 40 puff_r_cheek: feature point 5.2" in w for w in warnings)


def test_playback_drives_the_synthesized_shapes(ict):
    metadata = [s.metadata for s in ict.ordered]
    stream = FapStream("2.1", "t", 25, (FapFrame(0, {3: 512, 19: -256}),))
    weights, warnings = stream_weights(stream, metadata)
    column = {s.name: i for i, s in enumerate(ict.ordered)}
    assert weights[0, column["open_jaw"]] == pytest.approx(0.5)
    assert weights[0, column["close_t_l_eyelid"]] == pytest.approx(-0.25)
    assert not any("carry no" in w for w in warnings)


# ----------------------------------------------------------------------------- low-level motion

@pytest.mark.parametrize("amplitude", [None, 512])
def test_open_jaw_lowers_the_chin_by_the_amplitude_and_opens_the_lips(ict, amplitude):
    if amplitude is None:
        face_shape, a = ict.shapes["open_jaw"], AMPLITUDES[3]
    else:
        shapes, _ = synthesize(ict.points, ict.triangles, ict.landmarks, skin_mask=ict.skin,
                               amplitudes={3: amplitude})
        face_shape, a = next(s for s in shapes if s.name == "open_jaw"), amplitude
        assert face_shape.metadata == {"fap": 3, "amplitude": amplitude}
    drop = a * ict.fapu.mns
    chin = face_shape.deltas[ict.landmarks["2.1"]]
    assert chin[1] == pytest.approx(-drop, rel=0.02)
    lower = face_shape.deltas[ict.landmarks["2.3"]]
    upper = face_shape.deltas[ict.landmarks["2.2"]]
    assert lower[1] < -0.8 * drop  # the lower lip rides on the jaw
    assert np.linalg.norm(upper) < 0.02 * drop  # the upper lip stays
    assert abs(chin[0]) < 1e-9  # no sideways motion of a midline point


def test_open_jaw_is_a_rotation_no_vertex_beyond_its_chord(ict):
    deltas = ict.shapes["open_jaw"].deltas
    axis = jaw_axis(ict.points, ict.landmarks, ict.fapu)
    angle = angle_for_drop(ict.p("2.1"), axis.pivot, -AMPLITUDES[3] * ict.fapu.mns, "open_jaw")
    assert 0 < angle < math.radians(30)
    rel = ict.points - axis.pivot
    chord = 2 * np.hypot(rel[:, 1], rel[:, 2]) * math.sin(angle / 2)
    assert (np.linalg.norm(deltas, axis=1) <= chord * (1 + 1e-9) + 1e-12).all()
    assert np.abs(deltas[:, 0]).max() < 1e-12  # about an axis parallel to X


def test_upper_eyelid_closes_onto_the_lower(ict):
    for number, top, bottom, eye in ((19, "3.1", "3.3", "left"), (20, "3.2", "3.4", "right"),
                                     (21, "3.3", "3.1", "left"), (22, "3.4", "3.2", "right")):
        name = FAPS[number].name
        assert AMPLITUDES[number] == 1024  # IRISD0 = |3.1.y - 3.3.y| = 1024 IRISD
        moved = ict.p(top) + ict.d(name, top)
        assert np.linalg.norm(moved - ict.p(bottom)) < 0.1 * ict.fapu.irisd0, name
        assert abs(moved[1] - ict.p(bottom)[1]) < 0.01 * ict.fapu.irisd0, name
        # ... along the whole lid: every margin vertex meets the other margin's height
        upper, lower = ict.lids(eye)
        own, other = (upper, lower) if number in (19, 20) else (lower, upper)
        new_y = ict.points[own, 1] + ict.shapes[name].deltas[own, 1]
        order = np.argsort(ict.points[other, 0])
        target = np.interp(ict.points[own, 0], ict.points[other[order], 0],
                           ict.points[other[order], 1])
        assert np.abs(new_y - target).max() < 0.1 * ict.fapu.irisd0, name


def test_translational_faps_move_their_point_exactly_and_nothing_further(ict):
    for number, shape in low_level(ict).items():
        a = AMPLITUDES[number] * unit_of(ict, number)
        magnitude = np.linalg.norm(shape.deltas, axis=1)
        if number == 3:
            continue  # test_open_jaw_is_a_rotation_no_vertex_beyond_its_chord
        if number in ROTATIONAL:  # lids: w * a in y, round the eyeball
            assert np.abs(shape.deltas[:, 1]).max() <= a * (1 + 1e-9), shape.name
            assert magnitude.max() <= 1.1 * a, shape.name
            continue
        assert magnitude.max() <= a * (1 + 1e-9), shape.name
        direction = np.array(DIRECTIONS[FAPS[number].positive_direction], dtype=float)
        moved = shape.deltas[ict.landmarks[FAPS[number].feature_points[0]]]
        assert moved == pytest.approx(a * direction, abs=1e-9 * a), shape.name


def test_left_and_right_faps_are_mirror_images(ict):
    """ICT is symmetric: the mirror of vertex i is the nearest vertex to (-x, y, z)."""
    distance, mirror = cKDTree(ict.points).query(ict.points * [-1, 1, 1])
    assert distance.max() < 0.01
    shapes = low_level(ict)
    checked = 0
    for number, shape in shapes.items():
        partner = FAPS[number].mirror or number
        if partner not in shapes or partner < number:
            continue
        flipped = shapes[partner].deltas[mirror] * [-1, 1, 1]
        if partner == number and number in (15, 64):  # central, with a lateral sense
            flipped = -flipped
        error = np.linalg.norm(shape.deltas - flipped, axis=1).max()
        assert error <= 0.08 * np.linalg.norm(shape.deltas, axis=1).max(), shape.name
        checked += 1
    assert checked == 30  # 18 left/right pairs and 12 central FAPs


def test_lower_lip_faps_never_move_the_upper_lip_and_the_reverse(ict, mediapipe):
    for face in (ict, mediapipe):
        upper, lower = face.lips()
        for number in (4, 8, 9, 17, 51, 55, 56):
            assert np.abs(face.shapes[FAPS[number].name].deltas[lower]).max() == 0, number
        for number in (5, 10, 11, 16, 52, 57, 58, 18):
            assert np.abs(face.shapes[FAPS[number].name].deltas[upper]).max() == 0, number


def test_lids_and_brows_keep_to_their_side(ict):
    for eye, top, bottom, brows in (("left", (19,), (21, 41), (31, 33, 35, 37)),
                                    ("right", (20,), (22, 42), (32, 34, 36, 38))):
        upper, lower = ict.lids(eye)
        for number in top + brows:
            assert np.abs(ict.shapes[FAPS[number].name].deltas[lower]).max() == 0, number
        for number in bottom:
            assert np.abs(ict.shapes[FAPS[number].name].deltas[upper]).max() == 0, number


def test_left_faps_move_nothing_right_of_the_midline(ict):
    small = MIDLINE_FADE * ict.fapu.mw
    x = ict.points[:, 0]
    for number, shape in low_level(ict).items():
        side = FDPS[FAPS[number].feature_points[0]].side
        if side == "C":
            continue
        beyond = x < -small if side == "L" else x > small
        assert np.abs(shape.deltas[beyond]).max() == 0, shape.name


def test_eyeball_thrust_moves_the_eyeball_rigidly(ict):
    deltas = ict.shapes["thrust_l_eyeball"].deltas
    a = AMPLITUDES[27] * ict.fapu.es
    moving = np.flatnonzero(np.linalg.norm(deltas, axis=1) > 0)
    assert moving.min() >= ICT_FACE_VERTICES  # no skin
    assert len(moving) == 1570  # the left sclera and the iris inside it
    assert np.allclose(deltas[moving], [0, 0, a])
    assert (ict.points[moving, 0] > 0).all()


def test_skin_mask_keeps_other_parts_still(ict):
    for shape in ict.ordered:
        if shape.metadata.get("fap") in (27, 28):
            continue
        assert np.abs(shape.deltas[ICT_FACE_VERTICES:]).max() == 0, shape.name


# ----------------------------------------------------------------------------- visemes, expressions

def test_visemes_and_expressions_are_the_linear_sums_of_their_recipes(ict):
    shapes = low_level(ict)
    for recipes, namer in ((VISEME_RECIPES, viseme_shape_name),
                           (EXPRESSION_RECIPES, expression_shape_name)):
        assert set(recipes) == set(range(1, len(recipes) + 1))
        for code, recipe in recipes.items():
            expected = sum((value / AMPLITUDES[n]) * shapes[n].deltas
                           for n, value in recipe.items())
            assert np.allclose(ict.shapes[namer(code)].deltas, expected, atol=1e-12)
    assert len(VISEME_RECIPES) == 14 and len(EXPRESSION_RECIPES) == 6


def lip_gap(face: Face, name: str | None = None) -> tuple[float, float]:
    """(inner gap 2.2-2.3 in y, outer lip height 8.1-8.2) after the shape."""
    def y(fdp):
        return face.p(fdp)[1] + (face.d(name, fdp)[1] if name else 0.0)
    return y("2.2") - y("2.3"), y("8.1") - y("8.2")


def test_visemes_do_what_their_phonemes_need(ict):
    neutral_gap, neutral_height = lip_gap(ict)
    gap, height = lip_gap(ict, "viseme_PP")  # p b m: lips closed and pressed
    assert gap < neutral_gap - 0.01 and gap < 0.02 * ict.fapu.mns0
    assert height < neutral_height
    open_gap, _ = lip_gap(ict, "viseme_aa")  # A: wide open
    assert open_gap > 0.6 * ict.fapu.mns0
    gaps = {k: lip_gap(ict, viseme_shape_name(k))[0] for k in range(1, 15)}
    assert max(gaps, key=gaps.get) == 10 and min(gaps, key=gaps.get) == 1
    width = np.linalg.norm(ict.p("8.3") - ict.p("8.4"))
    for code in (6, 13, 14):  # CH, oh, ou: rounded, protruded
        name = viseme_shape_name(code)
        rounded = np.linalg.norm(ict.p("8.3") + ict.d(name, "8.3") - ict.p("8.4")
                                 - ict.d(name, "8.4"))
        assert rounded < width, name
        assert ict.d(name, "8.1")[2] > 0 and ict.d(name, "8.2")[2] > 0, name
    for code in (7, 11, 12):  # SS, E, ih: spread
        name = viseme_shape_name(code)
        assert ict.d(name, "8.3")[0] > 0 > ict.d(name, "8.4")[0], name
    assert ict.d("viseme_FF", "2.3")[2] < 0  # lower lip drawn back under the teeth


def test_expressions_do_what_table_b2_says(ict):
    def moved(name, fdp):
        return ict.d(name, fdp)
    # joy: mouth corners pulled back and up
    assert moved("expression_joy", "8.3")[1] > 0 and moved("expression_joy", "8.3")[0] > 0
    # sadness: inner brows bent upward, mouth corners down
    assert moved("expression_sadness", "4.1")[1] > 0 and moved("expression_sadness", "8.3")[1] < 0
    # anger: inner brows down and together, lips pressed
    anger = "expression_anger"
    assert moved(anger, "4.1")[1] < 0 and moved(anger, "4.1")[0] < 0 < moved(anger, "4.2")[0]
    assert lip_gap(ict, anger)[0] < lip_gap(ict)[0]
    # fear: brows raised, inner brows up
    assert moved("expression_fear", "4.1")[1] > 0 and moved("expression_fear", "4.3")[1] > 0
    # disgust: upper lip raised
    assert moved("expression_disgust", "2.6")[1] > 0
    # surprise: brows raised, upper lids wide open, jaw opened
    surprise = "expression_surprise"
    assert moved(surprise, "4.3")[1] > 0 and moved(surprise, "3.1")[1] > 0
    assert moved(surprise, "2.1")[1] < 0


def test_greta_numbers_are_transcribed_exactly(shared_data):
    folder = shared_data / "greta-faps"
    units = {}
    for action in ET.parse(folder / "aulibrary.xml").getroot():
        units[action.get("name")] = {int(f.get("num")): int(f.get("value")) for f in action}
    for name, faps in GRETA_ACTION_UNITS.items():
        assert units[name] == faps, name
    assert "AU9" not in units  # why disgust uses AU10 in its place
    library = {}
    for expression in ET.parse(folder / "facelibrary.xml").getroot():
        library[expression.get("instance")] = tuple(
            (a.get("name"), float(a.get("intensity", 1))) for a in expression)
    for name, actions in GRETA_EXPRESSIONS.items():
        source = library[name]
        if name == "disgust":
            source = tuple(("AU10", i) if unit == "AU9" else (unit, i) for unit, i in source)
        assert sorted(actions) == sorted(source), name


# ----------------------------------------------------------------------------- other faces, errors

def test_closed_mouth_face_works_and_says_so(mediapipe):
    assert any("lips are connected in the mesh" in w for w in mediapipe.warnings)
    assert any("3.5 and 3.6 missing" in w for w in mediapipe.warnings)
    assert "thrust_l_eyeball" not in mediapipe.shapes
    drop = AMPLITUDES[3] * mediapipe.fapu.mns
    assert mediapipe.d("open_jaw", "2.1")[1] == pytest.approx(-drop, rel=0.02)
    assert mediapipe.d("open_jaw", "2.3")[1] < -0.8 * drop
    assert np.linalg.norm(mediapipe.d("open_jaw", "2.2")) < 0.02 * drop
    moved = mediapipe.p("3.1") + mediapipe.d("close_t_l_eyelid", "3.1")
    assert abs(moved[1] - mediapipe.p("3.3")[1]) < 0.01 * mediapipe.fapu.irisd0


def test_all_shapes_are_made(ict):
    assert len(ict.ordered) == 68


def test_bad_input_is_named(ict):
    with pytest.raises(LandmarkError, match="FDP 2.1: vertex index must be an int"):
        synthesize(ict.points, ict.triangles, {**ict.landmarks, "2.1": len(ict.points)})
    with pytest.raises(AssetError, match="skin_mask must be a"):
        synthesize(ict.points, ict.triangles, ict.landmarks, skin_mask=np.ones(3, dtype=bool))
    with pytest.raises(LandmarkError, match="mouth contour needs FDPs"):
        synthesize(ict.points, ict.triangles,
                   {k: v for k, v in ict.landmarks.items() if k != "2.5"})
    with pytest.raises(AssetError, match="FAP 23 has no synthesized shape"):
        synthesize(ict.points, ict.triangles, ict.landmarks, amplitudes={23: 100})
    with pytest.raises(AssetError, match="must be a positive finite FAP value"):
        synthesize(ict.points, ict.triangles, ict.landmarks, amplitudes={4: -512})
    with pytest.raises(AssetError, match="more than a rotation about its axis can do"):
        synthesize(ict.points, ict.triangles, ict.landmarks, skin_mask=ict.skin,
                   amplitudes={3: 10_000})
