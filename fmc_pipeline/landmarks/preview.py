"""The detection preview: the face front and side, and close-ups of the mouth, the nose and
each eye, with every feature point labelled.

So a person can check a detected (or typed) file at a glance: in the whole-face views the lip
and lid points lie a few pixels apart and their labels overlap, so the mouth, the nose and
each eye get views of their own, upper points labelled above their dot and lower ones below.
Rendered with :mod:`.render`'s ray caster, in the face's own frame (``up``, ``gaze``), so a
file's face that lies down or looks sideways is still shown upright and square-on. Points
hidden in a view (behind the nose in the side view) are drawn hollow. matplotlib (the
``preview`` extra) lays out and encodes the PNG.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np

from ..errors import FmcError
from ..mpeg4.fdps import FDPS
from .render import Camera, Scene

CELL_PX = 480
SIDE_YAW = 70.0      # degrees the side view turns towards the face's left
CLOSE_MARGIN = 0.3   # a close-up frames its points' extent with this much room on each side
_DPI = 100
# where a close-up puts a point's label (offset in points from its dot): upper lip and lid
# points above, lower ones below, the ends of a row outwards, the rest to the right
_ABOVE, _BELOW, _RIGHT, _LEFT = (-6, 7), (-6, -14), (6, -3), (-22, -3)
_CLOSE_LABEL = {**dict.fromkeys(("2.2", "2.6", "2.7", "2.4", "2.5", "8.1", "8.5", "8.6", "8.9",
                                 "8.10", "3.13", "3.14", "9.6", "9.7"), _ABOVE),
                **dict.fromkeys(("2.3", "2.8", "2.9", "8.2", "8.7", "8.8", "3.9", "3.10",
                                 "9.15"), _BELOW),
                # the face's right is the image's left
                **dict.fromkeys(("8.4", "3.12", "3.11", "9.2", "9.4", "9.14"), _LEFT)}


@dataclass(frozen=True)
class Cell:
    """One view of the preview: its title, camera, and the points it labels."""

    title: str
    camera: Camera
    labelled: tuple[str, ...]


def _turn(vector: np.ndarray, axis: np.ndarray, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    axis = axis / np.linalg.norm(axis)
    return (vector * np.cos(a) + np.cross(axis, vector) * np.sin(a)
            + axis * float(axis @ vector) * (1 - np.cos(a)))


def cells(vertices: np.ndarray, points: dict[str, int], *, up: np.ndarray,
          gaze: np.ndarray) -> list[Cell]:
    """The preview's views: front and side of the whole face, then the mouth (FDP group 8 and
    the inner lips), the nose (group 9) and each eye (group 3) close up, where they have
    points."""
    vertices = np.asarray(vertices, float)
    up, gaze = np.asarray(up, float), np.asarray(gaze, float)
    right = np.cross(up, gaze)
    marked = vertices[list(points.values())]
    centre = marked.mean(axis=0)
    extent = float(np.ptp(marked @ np.stack([right, up], axis=1), axis=0).max())
    out = []
    for title, yaw in (("front", 0.0), ("side (face's left)", SIDE_YAW)):
        camera = Camera.looking(_turn(gaze, up, yaw), up, vertices, size=CELL_PX,
                                centre=centre, half=extent / 2 * 1.35)
        out.append(Cell(title, camera, tuple(points)))
    groups = (("mouth", lambda f: FDPS[f].group == 8 or f in ("2.2", "2.3", "2.4", "2.5", "2.6",
                                                             "2.7", "2.8", "2.9")),
              ("nose", lambda f: FDPS[f].group == 9),
              ("right eye", lambda f: FDPS[f].group == 3 and FDPS[f].side == "R"),
              ("left eye", lambda f: FDPS[f].group == 3 and FDPS[f].side == "L"))
    for title, member in groups:
        chosen = tuple(f for f in points if f in FDPS and member(f))
        if len(chosen) < 2:
            continue
        where = vertices[[points[f] for f in chosen]]
        span = float(np.ptp(where @ np.stack([right, up], axis=1), axis=0).max())
        camera = Camera.looking(gaze, up, vertices, size=CELL_PX, centre=where.mean(axis=0),
                                half=max(span, 1e-9) / 2 * (1 + 2 * CLOSE_MARGIN))
        out.append(Cell(title, camera, chosen))
    return out


def preview_png(vertices: np.ndarray, faces: np.ndarray, points: dict[str, int], *,
                up: np.ndarray, gaze: np.ndarray, title: str) -> bytes:
    """The PNG: the :func:`cells` two to a row, each FDP a dot and its id."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise FmcError("the preview needs matplotlib, an optional extra",
                       hint="pip install 'fmc-pipeline[preview]'") from None
    scene = Scene(vertices, faces)
    views = cells(scene.vertices, points, up=up, gaze=gaze)
    rows = (len(views) + 1) // 2
    height = rows * (CELL_PX + 30) + 30
    figure = Figure(figsize=(2 * CELL_PX / _DPI, height / _DPI), dpi=_DPI, facecolor="white")
    FigureCanvasAgg(figure)
    figure.suptitle(title, fontsize=11)
    extent = float(np.ptp(scene.vertices[list(points.values())], axis=0).max())
    for k, view in enumerate(views):
        row, column = divmod(k, 2)
        bottom = (rows - 1 - row) * (CELL_PX + 30) / height
        axes = figure.add_axes((column / 2, bottom, 0.5, CELL_PX / height))
        camera = view.camera
        axes.imshow(scene.render(camera)[0], interpolation="nearest")
        axes.set_axis_off()
        axes.set_title(view.title, fontsize=10)
        close = k >= 2
        fdps = list(points) if not close else list(view.labelled)
        marked = scene.vertices[[points[f] for f in fdps]]
        uv = camera.project(marked)
        hits = scene.cast(*camera.rays(uv[:, 0], uv[:, 1]))
        seen = np.linalg.norm(np.nan_to_num(hits.point, nan=np.inf) - marked, axis=1) \
            <= 0.01 * extent
        for fdp, (u, v), visible in zip(fdps, uv, seen):
            axes.plot(u, v, "o", markersize=5 if close else 4, markeredgewidth=1,
                      color="tab:red" if visible else "none", markeredgecolor="tab:red")
            if visible or column == 0 or close:
                offset = _CLOSE_LABEL.get(fdp, _RIGHT) if close else (3, 3)
                axes.annotate(fdp, (u, v), xytext=offset, textcoords="offset points",
                              fontsize=8 if close else 6.5, color="navy")
        axes.set_xlim(0, CELL_PX)
        axes.set_ylim(CELL_PX, 0)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=_DPI, facecolor="white", metadata={"Software": None})
    return buffer.getvalue()
