"""FAPU measurement (reference section C) on hand-made faces with known distances."""

import json

import numpy as np
import pytest

from fmc_pipeline.errors import LandmarkError
from fmc_pipeline.mpeg4 import AU, Fapu, compute_fapu

# A face in the MPEG-4 frame (+X = face's left, +Y up, gaze +Z) with round distances:
# IRISD0 = 10, ES0 = 60, ENS0 = 45, MNS0 = 30, MW0 = 50.
FACE = {
    "3.1": (30.0, 50.0, 0.0), "3.3": (30.0, 40.0, 0.0),  # left upper/lower eyelid
    "3.2": (-30.0, 50.0, 0.0), "3.4": (-30.0, 40.0, 0.0),
    "3.5": (30.0, 45.0, 5.0), "3.6": (-30.0, 45.0, 5.0),  # pupils
    "3.11": (15.0, 43.0, 0.0), "3.8": (-15.0, 47.0, 0.0),  # inner eye corners, mean y = 45
    "9.15": (0.0, 0.0, 10.0), "2.2": (0.0, -30.0, 8.0),
    "8.3": (25.0, -30.0, 5.0), "8.4": (-25.0, -30.0, 5.0),
}


def without(*fdps):
    return {k: v for k, v in FACE.items() if k not in fdps}


def test_known_distances():
    fapu, warnings = compute_fapu(FACE)
    assert warnings == []
    assert (fapu.irisd0, fapu.es0, fapu.ens0, fapu.mns0, fapu.mw0) == (10, 60, 45, 30, 50)
    assert fapu.irisd == 10 / 1024 and fapu.es == 60 / 1024 and fapu.ens == 45 / 1024
    assert fapu.mns == 30 / 1024 and fapu.mw == 50 / 1024
    assert fapu.au == AU == 1e-5
    assert 1024 * fapu.mns == pytest.approx(fapu.mns0)  # open_jaw = 1024 lowers 2.1 by MNS0
    assert fapu.unit("MW") == fapu.mw and fapu.unit("AU") == 1e-5
    with pytest.raises(KeyError):
        fapu.unit("MM")


def test_scales_with_the_face():
    scaled = {k: tuple(2.5 * c for c in v) for k, v in FACE.items()}
    fapu, _ = compute_fapu(scaled)
    assert fapu.es0 == pytest.approx(150) and fapu.mns == pytest.approx(75 / 1024)
    assert fapu.au == 1e-5  # angles do not scale


def test_callable_and_dict_agree():
    arrays = {k: np.array(v) for k, v in FACE.items()}
    assert compute_fapu(arrays.__getitem__) == compute_fapu(FACE)


def test_callable_keyerror_means_absent():
    arrays = without("3.5", "3.6")
    fapu, warnings = compute_fapu(lambda fdp: arrays[fdp])
    assert fapu.es0 == 60 and len(warnings) == 2


def test_pupil_fallbacks_warn():
    fapu, warnings = compute_fapu(without("3.5", "3.6"))
    assert fapu.es0 == 60  # |3.1.x - 3.2.x|
    assert fapu.ens0 == 45  # mean(43, 47) - 0: neither corner alone gives 45
    assert len(warnings) == 2
    assert "ES0" in warnings[0] and "3.5 and 3.6 missing" in warnings[0] and "3.1.x" in warnings[0]
    assert "ENS0" in warnings[1] and "3.11" in warnings[1] and "3.8" in warnings[1]


def test_one_pupil_missing():
    fapu, warnings = compute_fapu(without("3.6"))
    assert fapu.ens0 == 45 and fapu.es0 == 60
    assert len(warnings) == 1 and warnings[0].startswith("ES0: 3.6 missing")


def test_pupil_preferred_over_fallback():
    face = dict(FACE, **{"3.2": (-40.0, 50.0, 0.0)})  # would give ES0 = 70
    fapu, warnings = compute_fapu(face)
    assert fapu.es0 == 60


def test_all_missing_points_in_one_error():
    with pytest.raises(LandmarkError, match=r"cannot measure the FAPUs: ") as info:
        compute_fapu(without("9.15", "8.4"))
    message = str(info.value)
    assert "ENS0 needs 3.5 + 9.15 or 3.11 + 3.8 + 9.15 (missing 9.15)" in message
    assert "MNS0 needs 9.15 + 2.2 (missing 9.15)" in message
    assert "MW0 needs 8.3 + 8.4 (missing 8.4)" in message
    assert "IRISD0" not in message and "ES0 needs" not in message
    with pytest.raises(LandmarkError, match=r"ES0 needs 3\.5 \+ 3\.6 or 3\.1 \+ 3\.2 "
                                            r"\(missing 3\.2, 3\.5, 3\.6\)"):
        compute_fapu(without("3.5", "3.6", "3.2"))


def test_zero_fapu_names_fdps():
    face = dict(FACE, **{"8.4": (25.0, -30.0, -5.0)})
    with pytest.raises(LandmarkError,
                       match=r"FAPU MW0 = \|8\.3\.x - 8\.4\.x\| is 0: FDPs 8\.3, 8\.4"):
        compute_fapu(face)
    face = dict(FACE, **{"3.3": FACE["3.1"]})
    with pytest.raises(LandmarkError, match=r"IRISD0.*3\.1, 3\.3"):
        compute_fapu(face)


def test_non_finite_position():
    with pytest.raises(LandmarkError, match=r"FDP 3\.1 position must be 3 finite numbers"):
        compute_fapu(dict(FACE, **{"3.1": (np.nan, 1.0, 0.0)}))
    with pytest.raises(LandmarkError, match=r"FDP 2\.2 position"):
        compute_fapu(dict(FACE, **{"2.2": (1.0, 2.0)}))


def test_swapped_left_right_warns():
    mirrored = {k: (-x, y, z) for k, (x, y, z) in FACE.items()}
    fapu, warnings = compute_fapu(mirrored)
    assert fapu == compute_fapu(FACE)[0]  # distances are absolute
    assert any("3.5 is not left of 3.6" in w for w in warnings)
    assert any("8.3 is not left of 8.4" in w for w in warnings)


def test_upside_down_warns():
    flipped = {k: (x, -y, z) for k, (x, y, z) in FACE.items()}
    _, warnings = compute_fapu(flipped)
    assert any("9.15 is not above 2.2" in w for w in warnings)
    assert any("3.1 is not above 3.3" in w for w in warnings)


def test_tilted_face_warns():
    angle = np.radians(40)  # turned about Y: the eye and mouth lines leave the X axis
    rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0],
                    [-np.sin(angle), 0, np.cos(angle)]])
    turned = {k: rot @ np.array(v) for k, v in FACE.items()}
    _, warnings = compute_fapu(turned)
    assert any("3.5-3.6 line is 40 degrees off the X axis" in w for w in warnings)


def test_fapu_rejects_bad_values():
    with pytest.raises(LandmarkError, match="FAPU ES0 must be a positive finite distance"):
        Fapu(1.0, 0.0, 1.0, 1.0, 1.0)
    with pytest.raises(LandmarkError, match="FAPU MW0"):
        Fapu(1.0, 1.0, 1.0, 1.0, float("inf"))


def test_to_dict_is_json_ready():
    fapu, _ = compute_fapu(FACE)
    data = json.loads(json.dumps(fapu.to_dict()))
    assert data["mns0"] == 30 and data["mns"] == 30 / 1024 and data["au"] == 1e-5
    assert set(data) == {"irisd0", "es0", "ens0", "mns0", "mw0",
                         "irisd", "es", "ens", "mns", "mw", "au"}
