"""FAP values -> blendshape weights (fmc_pipeline.mpeg4.playback): hand-made streams with known
answers, and Xface's joy.fap on a made-up shape set."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fmc_pipeline.errors import AssetError
from fmc_pipeline.mpeg4 import (
    AU,
    ROTATION_FAPS,
    FapFrame,
    FapStream,
    Fapu,
    authored_displacement,
    parse_fap,
    parse_shape_metadata,
    read_fap,
    rotations,
    stream_weights,
)


def stream_of(*frames: FapFrame) -> FapStream:
    return FapStream("2.1", "hand-made", 25, tuple(frames))


def low(*columns: dict[int, float]) -> FapStream:
    """One frame per dict of low-level values."""
    return stream_of(*(FapFrame(k, values) for k, values in enumerate(columns)))


# ------------------------------------------------------------------------ low-level FAPs

def test_half_amplitude_is_half_weight():
    weights, warnings = stream_weights(low({3: 512}), [{"fap": 3, "amplitude": 1024}])
    assert weights.tolist() == [[0.5]]
    assert warnings == []


def test_bidirectional_two_shapes_sign_picks_the_shape():
    shapes = [{"fap": 4, "amplitude": 512}, {"fap": 4, "amplitude": -512}]
    weights, warnings = stream_weights(low({4: 256}, {4: -256}, {4: 0}, {4: -512}), shapes)
    assert weights.tolist() == [[0.5, 0.0], [0.0, 0.5], [0.0, 0.0], [0.0, 1.0]]
    assert warnings == []


def test_bidirectional_one_shape_used_both_ways():
    shapes = [{"fap": 4, "amplitude": 512}]
    weights, warnings = stream_weights(low({4: 256}, {4: -256}, {4: -512}), shapes)
    assert weights[:, 0].tolist() == [0.5, -0.5, -1.0]
    assert warnings == []  # [-1, 1] is in range for a one-shape bidirectional FAP
    # a negative-side shape alone is also used both ways
    weights, _ = stream_weights(low({4: 256}), [{"fap": 4, "amplitude": -512}])
    assert weights.tolist() == [[-0.5]]


def test_out_of_range_is_kept_and_reported():
    weights, warnings = stream_weights(low({4: -1024}, {4: 100}), [{"fap": 4, "amplitude": 512}])
    assert weights[:, 0].tolist() == [-2.0, 100 / 512]  # not clamped
    assert len(warnings) == 1
    assert "shape 0 (FAP 4 lower_t_midlip, amplitude 512)" in warnings[0]
    assert "outside [-1, 1] in 1 of 2 frames" in warnings[0] and "-2 at frame 0" in warnings[0]
    # unidirectional open_jaw: negative values are outside [0, 1]
    weights, warnings = stream_weights(low({3: -10}), [{"fap": 3, "amplitude": 1024}])
    assert weights.tolist() == [[-10 / 1024]]
    assert len(warnings) == 1 and "outside [0, 1]" in warnings[0]
    # two-sided shapes: [0, 1] each
    _, warnings = stream_weights(low({4: 2048}), [{"fap": 4, "amplitude": 1024},
                                                  {"fap": 4, "amplitude": -1024}])
    assert len(warnings) == 1 and "shape 0" in warnings[0] and "outside [0, 1]" in warnings[0]


def test_shapes_of_the_same_side_are_all_driven():
    shapes = [{"fap": 3, "amplitude": 1024}, {"fap": 3, "amplitude": 512, "mesh": "teeth"}]
    weights, warnings = stream_weights(low({3: 256}), shapes)
    assert weights.tolist() == [[0.25, 0.5]] and warnings == []


def test_fap_without_shape_warns_with_frame_count():
    stream = low({3: 100, 5: 7}, {3: 50, 5: 0}, {3: 0})
    weights, warnings = stream_weights(stream, [{"fap": 3, "amplitude": 1024}])
    assert weights.shape == (3, 1)
    assert warnings == [("FAP 5 raise_b_midlip: sent in 2 of 3 frames (non-zero in 1), "
                         "no shape stands for it")]


def test_rotation_without_shape_points_to_rotations():
    _, warnings = stream_weights(low({49: 1000}), [])
    assert warnings == [("FAP 49 head_yaw: sent in 1 of 1 frames (non-zero in 1), no shape "
                         "stands for it; it is a rotation: see rotations(stream)['head_yaw']")]


def test_unbound_shapes_are_reported_once():
    weights, warnings = stream_weights(low({3: 512}), [None, {"fap": 3, "amplitude": 1024},
                                                       {"name": "jawOpen"}])
    assert weights.tolist() == [[0.0, 0.5, 0.0]]
    assert warnings == [("2 shape(s) carry no 'fap', 'viseme' or 'expression' metadata and "
                         "are not driven (weight 0): shapes 0, 2")]


def test_masked_out_hold_or_zero():
    stream = low({3: 512}, {}, {3: 256})
    held, _ = stream_weights(stream, [{"fap": 3, "amplitude": 1024}])
    assert held[:, 0].tolist() == [0.5, 0.5, 0.25]
    zeroed, _ = stream_weights(stream, [{"fap": 3, "amplitude": 1024}], masked="zero")
    assert zeroed[:, 0].tolist() == [0.5, 0.0, 0.25]
    before, _ = stream_weights(low({}, {3: 1024}), [{"fap": 3, "amplitude": 1024}])
    assert before[:, 0].tolist() == [0.0, 1.0]  # neutral before the first value
    with pytest.raises(AssetError, match="hold"):
        stream_weights(stream, [], masked="interpolate")


def test_empty_stream_and_no_shapes():
    weights, warnings = stream_weights(stream_of(), [{"fap": 3, "amplitude": 1024}, {"viseme": 2}])
    assert weights.shape == (0, 2) and warnings == []
    assert all(a.shape == (0,) for a in rotations(stream_of()).values())
    weights, _ = stream_weights(low({3: 1}), [])
    assert weights.shape == (1, 0)


# ------------------------------------------------------------------------ visemes, expressions

VISEME_SHAPES = [{"viseme": 1}, {"viseme": 10}, {"viseme": 0}]


def test_viseme_blend_63_is_pure_viseme1():
    stream = stream_of(FapFrame(0, viseme=(1, 10, 63, 0)))
    weights, warnings = stream_weights(stream, VISEME_SHAPES)
    assert weights.tolist() == [[1.0, 0.0, 0.0]] and warnings == []


def test_viseme_blend_rule():
    stream = stream_of(FapFrame(0, viseme=(1, 10, 21, 0)), FapFrame(1, viseme=(1, 10, 0, 0)),
                       FapFrame(2, viseme=(10, 0, 42, 0)))
    weights, _ = stream_weights(stream, VISEME_SHAPES)
    assert weights[0] == pytest.approx([21 / 63, 42 / 63, 0])
    assert weights[1].tolist() == [0.0, 1.0, 0.0]  # blend 0: pure viseme2
    assert weights[2] == pytest.approx([0, 42 / 63, 21 / 63])  # viseme 0 is silence


def test_expression_intensity():
    stream = stream_of(FapFrame(0, expression=(1, 40, 0, 0, 0, 0)),
                       FapFrame(1, expression=(1, 40, 6, 63, 0, 0)))
    weights, warnings = stream_weights(stream, [{"expression": 1}, {"expression": 6}])
    assert weights[0].tolist() == [40 / 63, 0.0]
    assert weights[1].tolist() == [40 / 63, 1.0]
    assert warnings == []


def test_selected_viseme_without_shape_and_flags_warn():
    stream = stream_of(FapFrame(0, viseme=(4, 0, 63, 1)),
                       FapFrame(1, expression=(3, 10, 0, 0, 1, 0)))
    weights, warnings = stream_weights(stream, [{"viseme": 1}])
    assert weights.tolist() == [[0.0], [0.0]]
    assert "viseme 4 DD: weight > 0 in 2 of 2 frames, no shape stands for it" in warnings
    assert "expression 3 anger: weight > 0 in 1 of 2 frames, no shape stands for it" in warnings
    assert any(w.startswith("viseme_def = 1 in 1 frame(s): not supported") for w in warnings)
    assert any(w.startswith("init_face = 1 in 1 frame(s)") for w in warnings)


def test_reference_example_frame_end_to_end():
    mask = " ".join("1" if n <= 3 else "0" for n in range(1, 69))
    stream = parse_fap(f"2.1 example 25 1\n{mask}\n0 1 0 63 0 1 40 0 0 0 0 100\n")
    shapes = [{"viseme": 1}, {"expression": 1}, {"fap": 3, "amplitude": 1000}]
    weights, warnings = stream_weights(stream, shapes)
    assert weights[0] == pytest.approx([1.0, 40 / 63, 0.1])
    assert warnings == []


# ------------------------------------------------------------------------ rotations

def test_rotations_in_radians():
    stream = low({49: 314159, 48: -1000, 23: 500}, {})
    angles = rotations(stream)
    assert set(angles) == {"yaw_l_eyeball", "yaw_r_eyeball", "pitch_l_eyeball",
                           "pitch_r_eyeball", "head_pitch", "head_yaw", "head_roll"}
    assert len(ROTATION_FAPS) == 7 and AU == 1e-5
    assert angles["head_yaw"] == pytest.approx([math.pi, math.pi], abs=1e-5)  # held
    assert angles["head_pitch"][0] == pytest.approx(-0.01)
    assert angles["yaw_l_eyeball"][0] == pytest.approx(0.005)
    assert angles["head_roll"].tolist() == [0.0, 0.0]
    assert rotations(stream, masked="zero")["head_yaw"][1] == 0.0


# ------------------------------------------------------------------------ metadata and FAPU

BAD_METADATA = [
    ({"fap": 1, "amplitude": 1}, "high-level"),
    ({"fap": 69, "amplitude": 1}, "3..68"),
    ({"fap": "open_jaw", "amplitude": 1}, "3..68"),
    ({"fap": 3.0, "amplitude": 1}, "3..68"),
    ({"fap": 3}, "'amplitude' missing"),
    ({"fap": 3, "amplitude": 0}, "non-zero finite"),
    ({"fap": 3, "amplitude": float("nan")}, "non-zero finite"),
    ({"fap": 3, "amplitude": True}, "non-zero finite"),
    ({"viseme": 15}, "0..14"),
    ({"expression": 7}, "0..6"),
    ({"viseme": 1, "amplitude": 1}, "low-level FAPs only"),
    ({"viseme": 1, "expression": 1}, "stands for one thing"),
    ({"amplitude": 3}, "without 'fap'"),
    ("open_jaw", "must be a dict"),
]


@pytest.mark.parametrize("metadata, fragment", BAD_METADATA)
def test_bad_metadata(metadata, fragment):
    with pytest.raises(AssetError, match=fragment) as info:
        stream_weights(low({3: 1}), [{"fap": 3, "amplitude": 1}, metadata])
    assert str(info.value).startswith("shapes[1]: ")


def test_negative_amplitude_on_unidirectional_fap_warns():
    binding = parse_shape_metadata({"fap": 3, "amplitude": -1024})
    assert (binding.kind, binding.code, binding.amplitude) == ("fap", 3, -1024.0)
    _, warnings = stream_weights(low({3: 0}), [{"fap": 3, "amplitude": -1024}])
    assert any("unidirectional" in w for w in warnings)


def test_authored_displacement_scales_with_the_face():
    small = Fapu(irisd0=10, es0=60, ens0=45, mns0=30, mw0=50)
    large = Fapu(irisd0=20, es0=120, ens0=90, mns0=60, mw0=100)
    jaw = {"fap": 3, "amplitude": 1024}
    assert authored_displacement(jaw, small) == pytest.approx(30)  # 1024 MNS = MNS0
    assert authored_displacement(jaw, large) == pytest.approx(60)
    assert authored_displacement({"fap": 6, "amplitude": -512}, small) == pytest.approx(-25)
    assert authored_displacement({"fap": 49, "amplitude": 10000}, large) == pytest.approx(0.1)
    # the same stream gives the same (dimensionless) weights on both faces: the FAPU is in the
    # shapes, so the displacement played is v * FAPU of each face
    weights, _ = stream_weights(low({3: 512}), [jaw])
    assert weights[0, 0] * authored_displacement(jaw, large) == pytest.approx(512 * large.mns)
    with pytest.raises(AssetError, match="low-level"):
        authored_displacement({"viseme": 1}, small)


# ------------------------------------------------------------------------ a real stream

def test_joy_fap_on_a_made_up_shape_set(shared_data):
    path = shared_data / "xface-mpeg4/Faps/joy.fap"
    stream = read_fap(path)
    # the same numbers straight from the text: value line k holds frame k; its token 0 is the
    # frame number, then FAP 3, 4, ... (FAPs 3..26 are masked in every frame of joy.fap)
    rows = [line.split() for line in path.read_text().splitlines()[2::2]]
    assert [int(r[0]) for r in rows] == list(range(108))
    raw = {fap: np.array([float(r[fap - 2]) for r in rows]) for fap in (3, 4, 6, 19)}
    shapes = [
        {"fap": 3, "amplitude": 1024},    # open_jaw
        {"fap": 4, "amplitude": 512},     # lower_t_midlip, down
        {"fap": 4, "amplitude": -512},    # lower_t_midlip, up
        {"fap": 6, "amplitude": 200},     # stretch_l_cornerlip, used both ways
        {"fap": 19, "amplitude": 1024},   # close_t_l_eyelid
        {"viseme": 1},
        {"expression": 1},
        {"name": "not MPEG-4"},
    ]
    weights, warnings = stream_weights(stream, shapes)
    assert weights.shape == (108, 8)
    assert np.array_equal(weights[:, 0], raw[3] / 1024)
    assert np.array_equal(weights[:, 1], np.where(raw[4] > 0, raw[4] / 512, 0))
    assert np.array_equal(weights[:, 2], np.where(raw[4] < 0, raw[4] / -512, 0))
    assert np.array_equal(weights[:, 3], raw[6] / 200)
    assert np.array_equal(weights[:, 4], raw[19] / 1024)
    assert not weights[:, 5:].any()  # joy.fap sends no FAP 1/2
    # warnings: the unbound shape, every sent FAP without a shape (42 masked - 4 bound = 38),
    # and open_jaw's negative frames 78-79
    assert warnings[0].startswith("1 shape(s) carry no")
    missing = [w for w in warnings if w.startswith("FAP ")]
    assert len(missing) == 38
    assert all("sent in 108 of 108 frames" in w for w in missing)
    assert sum("it is a rotation" in w for w in missing) == 7
    assert any(w.startswith("FAP 5 raise_b_midlip:") for w in missing)
    out_of_range = [w for w in warnings if w.startswith("shape ")]
    assert len(out_of_range) == 1 and out_of_range[0].startswith("shape 0 (FAP 3 open_jaw")
    assert "in 2 of 108 frames" in out_of_range[0] and "at frame 79" in out_of_range[0]
    angles = rotations(stream)
    assert np.allclose(angles["head_roll"], stream.low_level_matrix()[:, 49] * 1e-5)
