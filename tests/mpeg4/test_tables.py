"""The MPEG-4 tables against the reference (/work/shared/MPEG4-FBA.md, sections A, B, D, D2)."""

import pytest

import fmc_pipeline.mpeg4 as mpeg4
from fmc_pipeline.errors import AssetError, LandmarkError
from fmc_pipeline.mpeg4 import (
    EXPRESSIONS,
    FAPS,
    FDP_IDS,
    FDPS,
    FMC_CANDIDATES,
    FMC_EXCLUDED,
    GROUP_SIZES,
    MIRROR_NEGATES,
    UNITS,
    VISEMES,
    expression_weights,
    fap_by_name,
    mirrored,
    standard_order,
    viseme_weights,
)

# --- FAPs (table A) -------------------------------------------------------------------------


def test_68_faps_keyed_by_number():
    assert list(FAPS) == list(range(1, 69))
    assert all(fap.number == n for n, fap in FAPS.items())
    assert len({fap.name for fap in FAPS.values()}) == 68


@pytest.mark.parametrize(("number", "name", "unit", "bidirectional", "direction", "group", "fdps",
                          "qstep", "mirror"), [
    (3, "open_jaw", "MNS", False, "down", 2, ("2.1",), 4, None),
    (6, "stretch_l_cornerlip", "MW", True, "left", 2, ("2.4",), 2, 7),
    (7, "stretch_r_cornerlip", "MW", True, "right", 2, ("2.5",), 2, 6),
    (14, "thrust_jaw", "MNS", False, "forward", 2, ("2.1",), 1, None),
    (18, "depress_chin", "MNS", True, "up", 2, ("2.10",), 1, None),
    (19, "close_t_l_eyelid", "IRISD", True, "down", 3, ("3.1",), 1, 20),
    (23, "yaw_l_eyeball", "AU", True, "left", 3, ("3.5",), 128, 24),
    (24, "yaw_r_eyeball", "AU", True, "left", 3, ("3.6",), 128, 23),
    (27, "thrust_l_eyeball", "ES", True, "forward", 3, ("3.5",), 1, 28),
    (29, "dilate_l_pupil", "IRISD", True, "growing", 3, ("3.5",), 1, 30),
    (37, "squeeze_l_eyebrow", "ES", True, "right", 4, ("4.1",), 1, 38),
    (38, "squeeze_r_eyebrow", "ES", True, "left", 4, ("4.2",), 1, 37),
    (41, "lift_l_cheek", "ENS", False, "up", 5, ("5.3",), 2, 42),
    (45, "thrust_tongue_tip", "MW", True, "forward", 6, ("6.1",), 1, None),
    (47, "tongue_roll", "AU", False, "concave upward", 6, ("6.3", "6.4"), 512, None),
    (48, "head_pitch", "AU", True, "down", 7, ("7.1",), 170, None),
    (50, "head_roll", "AU", True, "right", 7, ("7.1",), 170, None),
    (53, "stretch_l_cornerlip_o", "MW", True, "left", 8, ("8.3",), 2, 54),
    (60, "raise_r_cornerlip_o", "MNS", True, "up", 8, ("8.4",), 2, 59),
    (64, "bend_nose", "ENS", True, "right", 9, ("9.3",), 1, None),
    (67, "pull_l_ear", "ENS", True, "left", 10, ("10.3",), 1, 68),
    (68, "pull_r_ear", "ENS", True, "right", 10, ("10.4",), 1, 67),
])
def test_fap_rows_match_reference(number, name, unit, bidirectional, direction, group, fdps,
                                  qstep, mirror):
    fap = FAPS[number]
    assert (fap.name, fap.unit, fap.bidirectional, fap.positive_direction, fap.group,
            fap.feature_points, fap.quant_step, fap.mirror) == (
        name, unit, bidirectional, direction, group, fdps, qstep, mirror)


def test_open_jaw_description():
    assert FAPS[3].description == "Vertical jaw displacement (does not affect mouth opening)"


def test_high_level_faps_have_no_unit():
    for number, name in ((1, "viseme"), (2, "expression")):
        fap = FAPS[number]
        assert fap.name == name and fap.group == 1 and fap.high_level
        assert fap.unit is None and fap.bidirectional is None and fap.quant_step is None
        assert fap.feature_points == () and fap.mirror is None
    assert not any(FAPS[n].high_level for n in range(3, 69))


def test_low_level_units_and_directions():
    assert set(UNITS) == {"IRISD", "ES", "ENS", "MNS", "MW", "AU"}
    assert {FAPS[n].unit for n in range(3, 69)} == set(UNITS)
    assert [n for n in range(3, 69) if not FAPS[n].bidirectional] == [3, 14, 41, 42, 47]
    angles = [n for n in range(3, 69) if FAPS[n].unit == "AU"]
    assert angles == [23, 24, 25, 26, 47, 48, 49, 50]


def test_fap_groups_follow_encoder_mask_index():
    # A2: mask_index = {0, 2, 18, 30, 38, 42, 47, 50, 60, 64, 68} (0-based ends of groups 1..10)
    bounds = [0, 2, 18, 30, 38, 42, 47, 50, 60, 64, 68]
    for group in range(1, 11):
        expected = list(range(bounds[group - 1] + 1, bounds[group] + 1))
        assert [n for n, f in FAPS.items() if f.group == group] == expected


def test_low_level_fap_group_is_its_fdp_group():
    for number in range(3, 69):
        fap = FAPS[number]
        for fdp in fap.feature_points:
            assert FDPS[fdp].group == fap.group, number


_SWAP = {"l": "r", "r": "l", "lm": "rm", "rm": "lm"}


def test_mirror_pairs_are_symmetric_and_swap_sides():
    pairs = {(n, f.mirror) for n, f in FAPS.items() if f.mirror is not None}
    assert (6, 7) in pairs and (7, 6) in pairs and (23, 24) in pairs and (24, 23) in pairs
    assert len(pairs) == 2 * 23
    for n, m in pairs:
        a, b = FAPS[n], FAPS[m]
        assert b.mirror == n and a.unit == b.unit and a.group == b.group
        tokens = a.name.split("_")
        assert b.name == "_".join(_SWAP.get(t, t) for t in tokens)
        sides = {FDPS[fdp].side for fdp in a.feature_points}
        assert sides == ({"L"} if {"l", "lm"} & set(tokens) else {"R"})


def test_mirrored_values():
    assert mirrored(6, 50) == (7, 50)  # stretch_l +left, stretch_r +right: same sign
    assert mirrored(23, 100) == (24, -100)  # both yaws are +left
    assert mirrored(15, 10) == (15, -10)  # shift_jaw is central with a lateral sense
    assert mirrored(3, 5) == (3, 5)
    assert MIRROR_NEGATES == {15, 23, 24, 43, 49, 50, 64}


def test_fap_by_name():
    for fap in FAPS.values():
        assert fap_by_name(fap.name) is fap
    assert fap_by_name("head_pitch").number == 48


def test_fap_by_name_unknown_suggests():
    with pytest.raises(AssetError, match=r"unknown FAP name 'open_jaws'.*'open_jaw'"):
        fap_by_name("open_jaws")
    with pytest.raises(AssetError, match=r"FAP 6 is 'stretch_l_cornerlip'"):
        fap_by_name("stretch_l_corner")  # BIFS spelling
    with pytest.raises(AssetError, match="unknown FAP name 'zzz'"):
        fap_by_name("zzz")


# --- FDPs (table D) -------------------------------------------------------------------------


def test_84_fdps_in_standard_order():
    assert len(FDPS) == 84 and FDP_IDS == tuple(FDPS)
    assert FDP_IDS == tuple(sorted(FDP_IDS, key=lambda f: tuple(map(int, f.split(".")))))
    assert FDP_IDS[:3] == ("2.1", "2.2", "2.3") and FDP_IDS[-1] == "11.6"
    for fdp_id, fdp in FDPS.items():
        assert fdp.id == fdp_id and f"{fdp.group}.{fdp.index}" == fdp_id
        assert fdp.side in ("L", "R", "C") and fdp.description


def test_group_sizes():
    sizes = [sum(1 for f in FDPS.values() if f.group == g) for g in range(2, 12)]
    assert sizes == [14, 14, 6, 4, 4, 1, 10, 15, 10, 6]
    assert GROUP_SIZES == dict(zip(range(2, 12), sizes, strict=True))
    for group, size in GROUP_SIZES.items():
        assert [FDPS[f].index for f in FDP_IDS if FDPS[f].group == group] == list(
            range(1, size + 1))


@pytest.mark.parametrize("fdp, side, description", [
    ("2.1", "C", "Bottom of the chin"),
    ("2.4", "L", "Left corner of inner lip contour"),
    ("2.5", "R", "Right corner of inner lip contour"),
    ("2.6", "L", "Midpoint between f.p. 2.2 and 2.4 in the inner upper lip contour"),
    ("3.5", "L", "Center of the pupil of left eye"),
    ("3.7", "L", "Left corner of left eye (outer corner)"),
    ("3.8", "R", "Left corner of right eye (inner corner)"),
    ("3.11", "L", "Right corner of left eye (inner corner)"),
    ("3.12", "R", "Right corner of right eye (outer corner)"),
    ("7.1", "C", "Top of spine (centre of head rotation)"),
    ("8.9", "R", "Right high point of Cupid's bow"),
    ("8.10", "L", "Left high point of Cupid's bow"),
    ("9.15", "C", "Bottom middle edge of nose"),
    ("11.2", "R", "Right border between hair and forehead"),
])
def test_fdp_rows_match_reference(fdp, side, description):
    assert (FDPS[fdp].side, FDPS[fdp].description) == (side, description)


def test_fmc_exclusion_rule():
    assert len(FMC_EXCLUDED) == 19 and len(FMC_CANDIDATES) == 65
    assert set(FMC_EXCLUDED) == (
        {f"6.{i}" for i in range(1, 5)} | {f"10.{i}" for i in range(1, 11)}
        | {"9.8", "9.9", "9.10", "9.11", "11.5"})
    assert set(FMC_EXCLUDED).isdisjoint(FMC_CANDIDATES)
    assert tuple(f for f in FDP_IDS if f in set(FMC_CANDIDATES)) == FMC_CANDIDATES
    assert tuple(f for f in FDP_IDS if f in set(FMC_EXCLUDED)) == FMC_EXCLUDED
    assert {"7.1", "9.7", "9.12", "11.4", "11.6", "3.5"} <= set(FMC_CANDIDATES)


def test_standard_order():
    assert standard_order(["2.10", "11.1", "2.2", "2.9", "2.2"]) == ("2.2", "2.9", "2.10", "11.1")
    with pytest.raises(LandmarkError, match="unknown FDP id.*'2.15'"):
        standard_order(["2.1", "2.15"])


# --- visemes and expressions (B1, B2) -------------------------------------------------------


def test_visemes():
    assert list(VISEMES) == list(range(15))
    assert [v.label for v in VISEMES.values()] == [
        "sil", "PP", "FF", "TH", "DD", "kk", "CH", "SS", "nn", "RR", "aa", "E", "ih", "oh", "ou"]
    assert VISEMES[0].phonemes == ()
    assert VISEMES[1].phonemes == ("p", "b", "m")
    assert VISEMES[6].phonemes == ("tS", "dZ", "S")
    assert VISEMES[13].phonemes == ("Q",)


def test_expressions():
    assert list(EXPRESSIONS) == list(range(7))
    assert [e.name for e in EXPRESSIONS.values()] == [
        "neutral", "joy", "sadness", "anger", "fear", "disgust", "surprise"]
    assert EXPRESSIONS[6].description.startswith("The eyebrows are raised.")


def test_viseme_blend_rule():
    assert viseme_weights(1, 0, 63) == {1: 1.0, 0: 0.0}  # 63 = pure viseme1
    assert viseme_weights(1, 2, 0) == {1: 0.0, 2: 1.0}  # 0 = pure viseme2
    weights = viseme_weights(3, 4, 21)
    assert weights[3] == pytest.approx(1 / 3) and weights[4] == pytest.approx(2 / 3)
    assert viseme_weights(5, 5, 10) == {5: pytest.approx(1.0)}
    with pytest.raises(AssetError, match=r"viseme_blend must be an integer in 0..63, got 64"):
        viseme_weights(1, 2, 64)
    with pytest.raises(AssetError, match="viseme_select1"):
        viseme_weights(15, 0, 0)


def test_expression_weights():
    assert expression_weights(1, 63, 0, 0) == {1: 1.0, 0: 0.0}
    weights = expression_weights(1, 21, 6, 42)
    assert weights == {1: pytest.approx(1 / 3), 6: pytest.approx(2 / 3)}
    with pytest.raises(AssetError, match="expression_select2"):
        expression_weights(1, 0, 7, 0)


def test_package_reexports():
    for name in mpeg4.__all__:
        assert getattr(mpeg4, name) is not None
    assert {"Fap", "FAPS", "fap_by_name", "Fdp", "FDPS", "FDP_IDS", "FMC_EXCLUDED",
            "FMC_CANDIDATES", "VISEMES", "EXPRESSIONS", "Fapu", "compute_fapu"} <= set(
        mpeg4.__all__)
