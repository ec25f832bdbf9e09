"""Contact: where a source shape closes an opening, the target closes its own by the same fraction.

A blink carried through G moves the target's lids by the source lids' motion, mapped; when the
target's eyes are shaped differently (a taller opening, another lid curve) the lids stop short of
meeting or pass through each other. The paper's contours are the handle: each opening's upper
and lower contour mid-points (3.1 / 3.3, 3.2 / 3.4, 2.2 / 2.3). For a shape in which the source's
opening closes to a fraction c of its neutral gap (c below ``closing``; measured along the
neutral gap), the target's gap at its mid-points is made c of *its* neutral gap: the missing
motion is added to the two lids in the share the source moved them, spread over each lid by a
smooth falloff around its mid-point (zero at the corners, which do not move apart).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .contours import OPENINGS, Opening
from .regions import LOWER, UPPER

# A source opening that closes below this fraction of its neutral gap is a contact to match.
CLOSING = 0.5
# An opening whose neutral gap is below this fraction of its width (corner to corner) is shut
# at rest (ICT's lips): its shapes' fractions of that gap are noise, and scaled onto a target
# whose mouth is open at rest they would throw the lips centimetres.
MIN_GAP = 0.05
# Closure residuals smaller than this (of the neutral gap) are left alone (close_like_the_source).
TOLERANCE = 1e-3
# Lips shut at rest: a shape that moves them together by more than this fraction of the widest
# opening the source's shapes make (mouthClose: -1.09 of jawOpen's) is a contact to match.
SHUT_CLOSING = -0.25


@dataclass(frozen=True)
class Handle:
    """One opening of both faces: the mid-point vertices and the target's correction weights."""

    name: str
    source_mids: tuple[int, int]  # (upper, lower) source vertices
    source_width: float  # corner to corner on the source
    target_mids: tuple[int, int]
    upper: tuple[np.ndarray, np.ndarray]  # target vertices of the upper lid, their weights
    lower: tuple[np.ndarray, np.ndarray]

    def gap(self, points: np.ndarray, deltas: np.ndarray | None, mids: tuple[int, int]
            ) -> tuple[np.ndarray, np.ndarray]:
        """(neutral gap vector upper - lower, gap vector in the shape)."""
        neutral = points[mids[0]] - points[mids[1]]
        if deltas is None:
            return neutral, neutral
        return neutral, neutral + deltas[mids[0]] - deltas[mids[1]]


def _lid_weights(points: np.ndarray, labels: np.ndarray, side: int, mid: int,
                 corners: tuple[int, int], contour: np.ndarray, band: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """A lid's vertices and weights: 1 at the mid-point, falling off smoothly towards the
    corners (0 at half the corner distance from the mid-point, so at the corners) and away from
    the contour (0 at the labelled band's edge, so nothing steps there)."""
    vertices = np.flatnonzero(labels == side)
    if mid not in set(vertices.tolist()):
        vertices = np.append(vertices, mid)
    half = 0.5 * np.linalg.norm(points[corners[0]] - points[corners[1]])
    along = np.linalg.norm(points[vertices] - points[mid], axis=1) / half
    away = np.min(np.linalg.norm(points[vertices][:, None] - points[contour][None], axis=2),
                  axis=1) / band
    weight = np.clip(1 - along ** 2, 0, None) ** 2 * np.clip(1 - away ** 2, 0, None) ** 2
    return vertices, weight


def handles(source_points: np.ndarray, source_landmarks: dict[str, int],
            target_points: np.ndarray,
            target_landmarks: dict[str, int], target_openings: dict[str, Opening],
            target_labels: list[np.ndarray], bands: dict[str, float]) -> list[Handle]:
    """A handle per opening found on the target (labels in ``target_openings``' order; bands:
    how far from its contour each opening's sides were labelled)."""
    out = []
    for (name, opening), labels in zip(target_openings.items(), target_labels):
        spec = OPENINGS[name]
        fdps = (spec["upper"], spec["lower"])
        if not all(f in source_landmarks and f in target_landmarks
                   for f in (*fdps, *spec["corners"])):
            continue
        mids = tuple(target_landmarks[f] for f in fdps)
        corners = tuple(target_landmarks[f] for f in spec["corners"])
        width = float(np.linalg.norm(np.subtract(*source_points[
            [source_landmarks[f] for f in spec["corners"]]])))
        out.append(Handle(name, tuple(source_landmarks[f] for f in fdps), width, mids,
                          _lid_weights(target_points, labels, UPPER, mids[0], corners,
                                       np.asarray(opening.upper), bands[name]),
                          _lid_weights(target_points, labels, LOWER, mids[1], corners,
                                       np.asarray(opening.lower), bands[name])))
    return out


def close_like_the_source(handle: Handle, source_points: np.ndarray, source_deltas: np.ndarray,
                          target_points: np.ndarray, target_deltas: np.ndarray,
                          closing: float = CLOSING) -> dict | None:
    """Correct ``target_deltas`` in place for one opening; returns what was done, or None when
    the source does not close it in this shape.

    Gaps are measured in the target's own frame, along its neutral gap: under a shear the
    mapped blink of an affine copy closes to another fraction (ICT under the test's shear:
    0.089 against 0.069) and is corrected too. A residual below ``TOLERANCE`` is left alone."""
    source_neutral, source_shaped = handle.gap(source_points, source_deltas, handle.source_mids)
    length2 = float(source_neutral @ source_neutral)
    if length2 <= (MIN_GAP * handle.source_width) ** 2:
        return None  # lips that meet at rest: a fraction of nothing says nothing
    fraction = float(source_shaped @ source_neutral) / length2
    if fraction >= closing:
        return None
    target_neutral, target_shaped = handle.gap(target_points, target_deltas, handle.target_mids)
    target_length2 = float(target_neutral @ target_neutral)
    if target_length2 == 0:
        return None
    before = float(target_shaped @ target_neutral) / target_length2
    if abs(fraction - before) < TOLERANCE:
        return None
    # the motion that takes the target's gap (along its neutral gap) to the source's fraction
    missing = (fraction - before) * target_neutral
    # shared by the lids as the source moved them (a blink is mostly the upper lid)
    upper_move = float(source_deltas[handle.source_mids[0]] @ -source_neutral)
    lower_move = float(source_deltas[handle.source_mids[1]] @ source_neutral)
    total = upper_move + lower_move
    share = 0.5 if total <= 0 else min(max(upper_move / total, 0.0), 1.0)
    for (vertices, weight), part in ((handle.upper, share), (handle.lower, share - 1.0)):
        target_deltas[vertices] += part * weight[:, None] * missing
    return {"source": fraction, "before": before, "after": fraction}


@dataclass(frozen=True)
class ShutOpening:
    """An opening shut at rest (ICT's lips): its gap is measured along each face's mouth-plane
    normal, as a fraction of the widest opening the source's shapes make (``source_opening``;
    the target's, ``target_opening``, is the same shape cloned). A fraction of the neutral gap
    would be a fraction of nothing."""

    handle: Handle
    source_up: np.ndarray
    target_up: np.ndarray
    opening_shape: int  # index of the source shape that opens it widest
    source_opening: float
    target_opening: float = 0.0


def shut_at_rest(handle: Handle, source_points: np.ndarray) -> bool:
    neutral, _ = handle.gap(source_points, None, handle.source_mids)
    return float(neutral @ neutral) <= (MIN_GAP * handle.source_width) ** 2


def shut_opening(handle: Handle, source_points: np.ndarray, source_up: np.ndarray,
                 target_up: np.ndarray, shapes: list[np.ndarray]) -> ShutOpening | None:
    """The shut opening's setup, or None when no source shape opens it by ``MIN_GAP`` of its
    width (nothing to take fractions of)."""
    upper, lower = handle.source_mids
    gaps = [float((d[upper] - d[lower]) @ source_up) for d in shapes]
    if not gaps or max(gaps) <= MIN_GAP * handle.source_width:
        return None
    widest = int(np.argmax(gaps))
    return ShutOpening(handle, source_up, target_up, widest, gaps[widest])


def close_shut_like_the_source(shut: ShutOpening, source_deltas: np.ndarray,
                               target_deltas: np.ndarray,
                               closing: float = SHUT_CLOSING) -> dict | None:
    """Correct ``target_deltas`` in place for a shut-at-rest opening: a shape that moves the
    source's lips together by a fraction f (below ``closing``) of the source's widest opening
    moves the target's by f of the target's own widest opening (so jawOpen + mouthClose meets on
    both). Returns what was done, or None."""
    handle = shut.handle
    su, sl = handle.source_mids
    fraction = float((source_deltas[su] - source_deltas[sl]) @ shut.source_up) / \
        shut.source_opening
    if fraction >= closing or shut.target_opening <= 0:
        return None
    tu, tl = handle.target_mids
    before = float((target_deltas[tu] - target_deltas[tl]) @ shut.target_up) / \
        shut.target_opening
    if abs(fraction - before) < TOLERANCE:
        return None
    missing = (fraction - before) * shut.target_opening * shut.target_up
    upper_move = max(float(source_deltas[su] @ -shut.source_up), 0.0)
    lower_move = max(float(source_deltas[sl] @ shut.source_up), 0.0)
    total = upper_move + lower_move
    share = 0.5 if total <= 0 else upper_move / total
    for (vertices, weight), part in ((handle.upper, share), (handle.lower, share - 1.0)):
        target_deltas[vertices] += part * weight[:, None] * missing
    return {"source": fraction, "before": before, "after": fraction, "of": "widest opening"}
