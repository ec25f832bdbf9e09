"""The landmark benchmark's own arithmetic (benchmarks/landmarks.py), on known answers; the
benchmark itself runs the model and is not run here."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from benchmarks.landmarks import TURN_DEGREES, constant_shift_floor, turns_of


def test_the_best_constant_shift_is_the_smallest_ball_around_the_faces_offsets():
    """Offsets at a regular tetrahedron's corners (radius 0.05 about a centre 0.1 away) and one
    inside, near a corner (so their mean is not the centre): the best constant correction is
    that centre and leaves 0.05; the MediaPipe face and turned poses are not in the set of faces
    in ICT's topology, so their (huge) offsets change nothing."""
    centre = np.array([0.1, -0.02, 0.03])
    corners = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]]) / np.sqrt(3) * 0.05
    rows = [{"face": name, "pose": "upright", "offsets": {"4.6": list(centre + corner)}}
            for name, corner in zip(("ict_face", "ict_full_head", "person_1001", "person_1002"),
                                    corners)]
    rows.append({"face": "person_1003", "pose": "upright",
                 "offsets": {"4.6": list(centre + 0.9 * corners[0])}})
    rows[0]["offsets"]["2.1"] = [0.2, 0.0, 0.0]  # on one face only: no ball
    rows += [{"face": "mediapipe_face", "pose": "upright", "offsets": {"4.6": [9.0, 9.0, 9.0]}},
             {"face": "ict_face", "pose": "turned 90 deg", "offsets": {"4.6": [-9.0, 0, 0]}}]
    floor = constant_shift_floor(rows)
    assert set(floor) == {"4.6"}  # FDPs with offsets on fewer than two faces are left out
    found = floor["4.6"]
    assert found["faces"] == 5
    assert abs(found["best_constant_shift_worst"] - 0.05) < 1e-6
    assert np.allclose(found["shift"], centre, atol=1e-5)
    assert abs(found["worst_now"] - max(np.linalg.norm(centre + c) for c in corners)) < 1e-12
    mean = np.mean([r["offsets"]["4.6"] for r in rows[:5]], axis=0)
    assert max(np.linalg.norm(centre + c - mean) for c in corners) > 0.053  # the mean is no answer


def test_the_whole_heads_bound_counts_only_the_whole_heads():
    """Over the full head and the people's whole heads (full_head_*), not the cuts nor the
    MediaPipe face: two offsets 0.1 apart leave 0.05 about their midpoint."""
    rows = [{"face": "ict_full_head", "pose": "upright", "offsets": {"4.6": [0.0, 0.0, 0.0]}},
            {"face": "full_head_1001", "pose": "upright", "offsets": {"4.6": [0.1, 0.0, 0.0]}},
            {"face": "person_1001", "pose": "upright", "offsets": {"4.6": [5.0, 0.0, 0.0]}},
            {"face": "ict_face", "pose": "upright", "offsets": {"4.6": [-5.0, 0.0, 0.0]}}]
    whole = constant_shift_floor(rows, whole_heads=True)["4.6"]
    assert whole["faces"] == 2 and abs(whole["best_constant_shift_worst"] - 0.05) < 1e-6
    assert np.allclose(whole["shift"], [0.05, 0, 0], atol=1e-5)
    assert constant_shift_floor(rows)["4.6"]["faces"] == 3  # the cuts' bound: ict_, person_


def test_turned_repeats_start_upright_turn_each_axis_at_most_a_degree_and_repeat_each_run():
    """The motion part's turned repeats: the first detection is the upright one the record's
    main table has, the others small turns (each Euler angle within TURN_DEGREES), distinct,
    and the same in every run so that two records compare."""
    turns = turns_of(5)
    assert len(turns) == 5 and np.array_equal(turns[0], np.eye(3))
    for rotation in turns[1:]:
        angles = Rotation.from_matrix(rotation).as_euler("xyz", degrees=True)
        assert np.all(np.abs(angles) <= TURN_DEGREES + 1e-9)
        assert np.abs(angles).max() > 0.05  # a turn, not the identity again
        assert np.allclose(rotation @ rotation.T, np.eye(3))
    assert len({r.tobytes() for r in turns}) == 5
    assert all(np.array_equal(a, b) for a, b in zip(turns, turns_of(5)))
    assert all(np.array_equal(a, b) for a, b in zip(turns_of(3), turns[:3]))
