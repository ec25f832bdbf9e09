"""Landmark files: schema, loading errors, mesh validation, round trips."""

import json
import tempfile
from importlib import resources
from pathlib import Path

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmc_pipeline.errors import LandmarkError
from fmc_pipeline.landmarks import (
    IGNORED_FDPS,
    OPTIONAL_FDPS,
    REQUIRED_FDPS,
    fitting_fdps,
    landmarks_schema,
    load_landmarks,
    validate_landmarks,
    write_landmarks,
)
from fmc_pipeline.model import Landmarks
from fmc_pipeline.mpeg4 import FDP_IDS, FMC_CANDIDATES, FMC_EXCLUDED

FULL = {fdp: k for k, fdp in enumerate(REQUIRED_FDPS)}  # every required FDP on its own vertex


def write_json(tmp_path, document, name="lm.json"):
    path = tmp_path / name
    path.write_text(document if isinstance(document, str) else json.dumps(document))
    return path


# --- schema and constants -------------------------------------------------------------------


def test_schema_from_package_resources():
    path = resources.files("fmc_pipeline") / "schemas" / "landmarks.v1.schema.json"
    schema = json.loads(path.read_text("utf-8"))
    assert schema == landmarks_schema()
    assert schema["$schema"] == "https://json-schema.org/draft/2020-12/schema"
    assert schema["$id"].endswith("/1")
    jsonschema.Draft202012Validator.check_schema(schema)
    assert tuple(schema["properties"]["points"]["propertyNames"]["enum"]) == FDP_IDS
    assert schema["additionalProperties"] is False
    assert set(schema["properties"]) == {"version", "mesh", "comment", "detected_by", "edited",
                                         "points"}


def test_fdp_sets():
    assert REQUIRED_FDPS == ("2.1", "2.2", "2.3", "2.4", "2.5", "3.1", "3.2", "3.3", "3.4", "3.7",
                             "3.8", "3.11", "3.12", "4.1", "4.2", "4.5", "4.6", "8.1", "8.2",
                             "8.3", "8.4", "9.3", "9.15")
    assert set(REQUIRED_FDPS) <= set(FMC_CANDIDATES)
    assert set(REQUIRED_FDPS) | set(OPTIONAL_FDPS) == set(FMC_CANDIDATES)
    assert len(OPTIONAL_FDPS) == 65 - 23 and set(OPTIONAL_FDPS).isdisjoint(REQUIRED_FDPS)
    assert IGNORED_FDPS == FMC_EXCLUDED
    # the FAPU points (section C) other than the optional pupils are required
    assert {"9.15", "8.3", "8.4", "2.2", "3.1", "3.3"} <= set(REQUIRED_FDPS)


def test_fitting_fdps_standard_order_without_excluded():
    landmarks = Landmarks({"9.15": 1, "6.1": 2, "2.10": 3, "2.2": 4, "11.5": 5, "7.1": 6})
    assert fitting_fdps(landmarks) == ("2.2", "2.10", "7.1", "9.15")


# --- load -----------------------------------------------------------------------------------


def test_load_valid(tmp_path):
    path = write_json(tmp_path, {"version": 1, "mesh": "head", "comment": "by hand",
                                 "points": {"9.15": 7, "2.10": 3, "2.2": 5, "10.1": 9}})
    landmarks = load_landmarks(path)
    assert landmarks.points == {"2.2": 5, "2.10": 3, "9.15": 7, "10.1": 9}
    assert list(landmarks.points) == ["2.2", "2.10", "9.15", "10.1"]
    assert landmarks.source == str(path)


@pytest.mark.parametrize("text, field, message", [
    ('{"version": 1,\n "points": {]}', None, r"not valid JSON: .* at line 2 column 13"),
    ("", None, r"not valid JSON: .* line 1 column 1"),
    ('{"version": 1, "points": {"2.1": NaN}}', None, "NaN is not valid JSON"),
    ('{"version": 1, "points": {"2.1": 1, "2.1": 2}}', None, "key '2.1' appears more than once"),
    ('{"version": 2, "points": {}}', "version", "unsupported landmarks version 2"),
    ('{"version": "1", "points": {}}', "version", "unsupported landmarks version '1'"),
    ('{"version": 1, "points": {"2.17": 4}}', "points.2.17",
     r"unknown FDP id '2.17' \(group 2 has 2.1 to 2.14\)"),
    ('{"version": 1, "points": {"chin": 4}}', "points.chin", "unknown FDP id 'chin'"),
    ('{"version": 1, "points": {"2.1": -3}}', "points.2.1", "negative vertex index -3"),
    ('{"version": 1, "points": {"2.1": "12"}}', "points.2.1",
     "schema violation: '12' is not of type 'integer'"),
    ('{"version": 1, "points": {"2.1": 1.5}}', "points.2.1", "schema violation: 1.5 is not"),
    ('{"version": 1}', None, "schema violation: 'points' is a required property"),
    ('{"points": {}}', None, "schema violation: 'version' is a required property"),
    ('{"version": 1, "points": {}, "scale": 2}', None, r"'scale' was unexpected"),
    ('{"version": 1, "points": {}, "mesh": 3}', "mesh", "schema violation: 3 is not of type"),
    ('{"version": 1, "points": []}', "points", "schema violation: .* is not of type 'object'"),
    ("[1, 2]", None, "is not of type 'object'"),
])
def test_load_errors(tmp_path, text, field, message):
    path = write_json(tmp_path, text)
    with pytest.raises(LandmarkError, match=message) as info:
        load_landmarks(path)
    assert info.value.file == str(path)
    assert info.value.field == field
    assert str(info.value).startswith(str(path))


def test_load_missing_file(tmp_path):
    with pytest.raises(LandmarkError, match="landmarks file not found"):
        load_landmarks(tmp_path / "nope.json")


def test_load_not_utf8(tmp_path):
    path = tmp_path / "lm.json"
    path.write_bytes(b'{"version": 1, "comment": "\xff", "points": {}}')
    with pytest.raises(LandmarkError, match="not UTF-8"):
        load_landmarks(path)


# --- validate -------------------------------------------------------------------------------


def test_validate_ok():
    validate_landmarks(Landmarks(dict(FULL)), len(FULL))


def test_validate_out_of_range():
    points = dict(FULL, **{"2.1": 500})
    with pytest.raises(LandmarkError, match=r"outside the target mesh's 100 vertices "
                                            r"\(valid 0..99\): 2.1 -> 500") as info:
        validate_landmarks(Landmarks(points, source="t.json"), 100, mesh_label="target")
    assert info.value.field == "points.2.1" and info.value.file == "t.json"
    points = dict(FULL, **{"2.1": 500, "9.15": -1})
    with pytest.raises(LandmarkError, match=r"2 FDP\(s\) outside .*2.1 -> 500, 9.15 -> -1"):
        validate_landmarks(Landmarks(points), 100)


def test_validate_excluded_points_are_range_checked():
    with pytest.raises(LandmarkError, match=r"10.1 -> 100"):
        validate_landmarks(Landmarks(dict(FULL, **{"10.1": 100})), 100)


def test_validate_shared_vertex_names_both():
    points = dict(FULL, **{"2.3": FULL["2.2"]})
    with pytest.raises(LandmarkError, match=r"source mesh: 2.2 and 2.3 on vertex 1\b"):
        validate_landmarks(Landmarks(points), 100)


def test_validate_excluded_points_may_share_a_vertex():
    points = dict(FULL, **{"9.10": 50, "9.11": 50, "6.1": FULL["2.1"]})  # teeth touch when closed
    validate_landmarks(Landmarks(points), 100)


def test_validate_lists_all_missing_in_one_message():
    points = {k: v for k, v in FULL.items() if k not in ("2.1", "3.12", "9.15")}
    with pytest.raises(LandmarkError, match=r"the source landmarks lack 3 required FDP\(s\): "
                                            r"2.1, 3.12, 9.15$"):
        validate_landmarks(Landmarks(points), 100)


def test_validate_custom_required():
    validate_landmarks(Landmarks({"2.1": 0}), 1, required=("2.1",))
    with pytest.raises(LandmarkError, match=r"lack 1 required FDP\(s\): 3.5"):
        validate_landmarks(Landmarks({"2.1": 0}), 1, required=("3.5", "2.1"))


def test_validate_unknown_id_and_bad_index():
    with pytest.raises(LandmarkError, match="unknown FDP id.*'12.1'"):
        validate_landmarks(Landmarks({"12.1": 0}), 10, required=())
    with pytest.raises(LandmarkError, match="vertex index must be an integer, got 1.5"):
        validate_landmarks(Landmarks({"2.1": 1.5}), 10, required=())


# --- write ----------------------------------------------------------------------------------


def test_write_load_round_trip(tmp_path):
    landmarks = Landmarks({"9.15": 7, "2.10": 3, "2.2": 5, "6.1": 11})
    path = tmp_path / "sub" / "out.json"
    write_landmarks(path, landmarks, mesh="head", comment="made by a test")
    document = json.loads(path.read_text())
    assert document == {"version": 1, "mesh": "head", "comment": "made by a test",
                        "points": {"2.2": 5, "2.10": 3, "9.15": 7, "6.1": 11}}
    assert list(document["points"]) == ["2.2", "2.10", "6.1", "9.15"]
    jsonschema.validate(document, landmarks_schema())
    back = load_landmarks(path)
    assert back.points == landmarks.points and back.source == str(path)
    assert [p.name for p in path.parent.iterdir()] == ["out.json"]  # no temp file left


def test_a_detected_set_says_so_in_its_file(tmp_path):
    """detected_by round-trips (a clone fits detected points more smoothly, so a run repeated
    with the file must know); hand-placed files have no such key."""
    path = tmp_path / "detected.json"
    write_landmarks(path, Landmarks({"2.1": 4}, detected_by="a detector"))
    assert json.loads(path.read_text())["detected_by"] == "a detector"
    assert load_landmarks(path).detected_by == "a detector"
    write_landmarks(path, Landmarks({"2.1": 4}))
    assert "detected_by" not in json.loads(path.read_text())
    assert load_landmarks(path).detected_by is None
    for bad in (True, "", 7):
        path.write_text(json.dumps({"version": 1, "detected_by": bad, "points": {"2.1": 4}}))
        with pytest.raises(LandmarkError, match="schema violation") as caught:
            load_landmarks(path)
        assert caught.value.field == "detected_by"


def test_write_refuses_invalid(tmp_path):
    with pytest.raises(LandmarkError, match="negative vertex index -1"):
        write_landmarks(tmp_path / "a.json", Landmarks({"2.1": -1}))
    with pytest.raises(LandmarkError, match="unknown FDP id '1.1'"):
        write_landmarks(tmp_path / "b.json", Landmarks({"1.1": 0}))
    assert list(tmp_path.iterdir()) == []


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_any_distinct_indices_round_trip(data):
    ids = data.draw(st.lists(st.sampled_from(FDP_IDS), unique=True, max_size=len(FDP_IDS)))
    vertex_count = data.draw(st.integers(min_value=len(ids), max_value=len(ids) + 1000))
    indices = data.draw(st.permutations(range(vertex_count)))[:len(ids)]
    landmarks = Landmarks(dict(zip(ids, indices, strict=True)))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "lm.json"
        write_landmarks(path, landmarks)
        back = load_landmarks(path)
    assert back.points == landmarks.points
    assert list(back.points) == [f for f in FDP_IDS if f in landmarks.points]
    validate_landmarks(back, vertex_count, required=ids)
    assert fitting_fdps(back) == tuple(f for f in FMC_CANDIDATES if f in ids)


def test_a_landmarks_file_over_the_size_budget_is_refused_before_it_is_read(tmp_path):
    """A landmarks file holds a few KB; one of 2 MB (say a mesh saved under the wrong name) is
    refused by its size, in one line naming it (budgets.config_kb, 1024 KB)."""
    big = tmp_path / "huge.landmarks.json"
    big.write_text('{"version": 1, "points": {}, "comment": "' + "x" * (2 << 20) + '"}')
    with pytest.raises(LandmarkError, match=r"1024") as caught:
        load_landmarks(big)
    assert caught.value.file == str(big)
