"""The detection preview (fmc_pipeline/landmarks/preview.py): which views it draws and that its
close-ups spread the crowded points apart, on the shipped MediaPipe face and its known points."""

from __future__ import annotations

import struct

import numpy as np
from conftest import SAMPLE

from fmc_pipeline.io import read_face
from fmc_pipeline.landmarks import load_landmarks
from fmc_pipeline.landmarks.preview import CELL_PX, cells, preview_png
from fmc_pipeline.mpeg4.fdps import FDPS

UP, GAZE = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])


def _nearest_px(camera, where):
    uv = camera.project(where)
    apart = np.linalg.norm(uv[:, None] - uv[None], axis=2)
    np.fill_diagonal(apart, np.inf)
    return uv, float(np.median(apart.min(axis=1)))


def test_close_ups_frame_the_mouth_nose_and_each_eye_and_spread_their_points():
    vertices = read_face(SAMPLE / "mediapipe_face.obj").mesh.points
    points = dict(load_landmarks(SAMPLE / "mediapipe_face.landmarks.json").points)
    views = cells(vertices, points, up=UP, gaze=GAZE)
    assert [v.title for v in views] == ["front", "side (face's left)", "mouth", "nose",
                                        "right eye", "left eye"]
    assert views[0].labelled == tuple(points)
    close = {v.title: v for v in views[2:]}
    # every lip, nose and eye point is in a close-up, on the side it belongs to
    crowded = {f for f in points if FDPS[f].group in (3, 8, 9) or f in
               ("2.2", "2.3", "2.4", "2.5", "2.6", "2.7", "2.8", "2.9")}
    assert set().union(*(v.labelled for v in close.values())) == crowded
    assert all(FDPS[f].side == "R" for f in close["right eye"].labelled)
    for view in close.values():
        where = vertices[[points[f] for f in view.labelled]]
        uv, spread = _nearest_px(view.camera, where)
        assert ((uv > 0) & (uv < CELL_PX)).all()  # all in the picture
        # measured 2.3-4.7x the spacing the same points have in the front view
        assert spread >= 2 * _nearest_px(views[0].camera, where)[1]


def test_the_png_has_the_six_views_two_to_a_row():
    face = read_face(SAMPLE / "mediapipe_face.obj").mesh
    points = dict(load_landmarks(SAMPLE / "mediapipe_face.landmarks.json").points)
    png = preview_png(face.points, face.triangles(), points, up=UP, gaze=GAZE, title="t")
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    width, height = struct.unpack(">II", png[16:24])
    assert (width, height) == (2 * CELL_PX, 3 * (CELL_PX + 30) + 30)
