"""Camera placements for the editor's view buttons, in the face frame (+Y up, face looks +Z)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

FOV = np.radians(30.0)
"""Vertical field of view of every view: narrow enough that a face is not distorted."""

_EYES = ("3.1", "3.2", "3.3", "3.4", "3.7", "3.8", "3.11", "3.12", "3.5", "3.6")
_MOUTH = ("2.2", "2.3", "2.4", "2.5", "8.1", "8.2", "8.3", "8.4")


@dataclass(frozen=True)
class View:
    """Where the camera is and what it looks at; up is +Y, fov is vertical, in radians."""

    position: tuple[float, float, float]
    look_at: tuple[float, float, float]
    fov: float = float(FOV)
    up: tuple[float, float, float] = (0.0, 1.0, 0.0)


def _framing(center: np.ndarray, half_size: float, direction: np.ndarray, depth: float) -> View:
    """The camera on ``direction`` from ``center``, far enough that a sphere of ``half_size``
    fills about 80 % of the height, and in front of the nearest surface."""
    distance = half_size / np.tan(FOV / 2) / 0.8 + depth
    position = center + distance * direction / np.linalg.norm(direction)
    return View(tuple(map(float, position)), tuple(map(float, center)))


def front(points: np.ndarray) -> View:
    low, high = points.min(axis=0), points.max(axis=0)
    center = (low + high) / 2
    return _framing(center, float(max(high[1] - low[1], high[0] - low[0]) / 2),
                    np.array([0.0, 0.0, 1.0]), float(high[2] - center[2]))


def side(points: np.ndarray) -> View:
    """From the face's own left (+X), so the profile faces the right of the screen."""
    low, high = points.min(axis=0), points.max(axis=0)
    center = (low + high) / 2
    return _framing(center, float(max(high[1] - low[1], high[2] - low[2]) / 2),
                    np.array([1.0, 0.0, 0.0]), float(high[0] - center[0]))


def _zoom(points: np.ndarray, landmarks: dict[str, int], fdps: tuple[str, ...],
          fallback_height: float) -> View:
    """Front view of the placed ``fdps`` (their box, with a margin); before any is placed, of a
    band of the mesh at ``fallback_height`` (0 = bottom, 1 = top), where faces have them."""
    placed = [points[landmarks[f]] for f in fdps if f in landmarks]
    low, high = points.min(axis=0), points.max(axis=0)
    if len(placed) >= 2:
        box = np.array(placed)
        center = (box.min(axis=0) + box.max(axis=0)) / 2
        half = float(max(np.ptp(box[:, 0]), np.ptp(box[:, 1])) / 2) * 1.6
    else:
        center = low + (high - low) * np.array([0.5, fallback_height, 0.5])
        half = float(high[0] - low[0]) / 4
    half = max(half, float(np.ptp(points, axis=0).max()) / 40)
    return _framing(center, half, np.array([0.0, 0.0, 1.0]), float(high[2] - center[2]))


def eyes(points: np.ndarray, landmarks: dict[str, int]) -> View:
    return _zoom(points, landmarks, _EYES, 0.6)


def mouth(points: np.ndarray, landmarks: dict[str, int]) -> View:
    return _zoom(points, landmarks, _MOUTH, 0.3)
