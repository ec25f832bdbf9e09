"""The detection preview: the face front and side with every feature point labelled.

So a person can check a detected (or typed) file at a glance. Rendered with :mod:`.render`'s
ray caster, in the face's own frame (``up``, ``gaze``), so a file's face that lies down or looks
sideways is still shown upright and square-on. Points hidden in a view (behind the nose in the
side view) are drawn hollow. matplotlib (the ``preview`` extra) lays out and encodes the PNG.
"""

from __future__ import annotations

import io

import numpy as np

from ..errors import FmcError
from .render import Camera, Scene

CELL_PX = 480
SIDE_YAW = 70.0      # degrees the side view turns towards the face's left
_DPI = 100


def _turn(vector: np.ndarray, axis: np.ndarray, degrees: float) -> np.ndarray:
    a = np.radians(degrees)
    axis = axis / np.linalg.norm(axis)
    return (vector * np.cos(a) + np.cross(axis, vector) * np.sin(a)
            + axis * float(axis @ vector) * (1 - np.cos(a)))


def preview_png(vertices: np.ndarray, faces: np.ndarray, points: dict[str, int], *,
                up: np.ndarray, gaze: np.ndarray, title: str) -> bytes:
    """The PNG: front view and side view side by side, each FDP a dot and its id."""
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise FmcError("the preview needs matplotlib, an optional extra",
                       hint="pip install 'fmc-pipeline[preview]'") from None
    scene = Scene(vertices, faces)
    marked = scene.vertices[list(points.values())]
    centre = marked.mean(axis=0)
    extent = float(np.ptp(marked @ np.stack([np.cross(up, gaze), up], axis=1), axis=0).max())
    half = extent / 2 * 1.35
    figure = Figure(figsize=(2 * CELL_PX / _DPI, (CELL_PX + 40) / _DPI), dpi=_DPI,
                    facecolor="white")
    FigureCanvasAgg(figure)
    figure.suptitle(title, fontsize=11)
    for column, (label, yaw) in enumerate((("front", 0.0), ("side (face's left)", SIDE_YAW))):
        view_gaze = _turn(np.asarray(gaze, float), np.asarray(up, float), yaw)
        camera = Camera.looking(view_gaze, up, scene.vertices, size=CELL_PX, centre=centre,
                                half=half)
        image, _ = scene.render(camera)
        axes = figure.add_axes((column / 2, 0, 0.5, CELL_PX / (CELL_PX + 40)))
        axes.imshow(image, interpolation="nearest")
        axes.set_axis_off()
        axes.set_title(label, fontsize=10)
        uv = camera.project(marked)
        hits = scene.cast(*camera.rays(uv[:, 0], uv[:, 1]))
        seen = np.linalg.norm(np.nan_to_num(hits.point, nan=np.inf) - marked, axis=1) \
            <= 0.01 * extent
        for (fdp, _), (u, v), visible in zip(points.items(), uv, seen):
            axes.plot(u, v, "o", markersize=4, markeredgewidth=1,
                      color="tab:red" if visible else "none", markeredgecolor="tab:red")
            if visible or column == 0:
                axes.annotate(fdp, (u, v), xytext=(3, 3), textcoords="offset points",
                              fontsize=6.5, color="navy")
        axes.set_xlim(0, CELL_PX)
        axes.set_ylim(CELL_PX, 0)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=_DPI, facecolor="white", metadata={"Software": None})
    return buffer.getvalue()
