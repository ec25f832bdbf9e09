"""Target vertices with no honest counterpart on the source surface: no binding, a motion field.

A real head carries surfaces the source face does not have: the mouth bag and throat behind the
lips, the eye sockets behind the lids, the neck and scalp beyond the face's edge. Projected onto
the fitted source like the skin, each such vertex binds to whatever lip or chin triangle its ray
or closest point reaches, some upper, some lower, and the mouth bag tears into curtains when the
jaw opens (FINDINGS.md, pitfall 9).

Here a target vertex counts as *interior* when its bound point on the fitted source is far
(more than ``max_distance``), or off the surface and facing another way (normals more than
~70 degrees apart: the inner wall of the mouth bag faces back, the lip it reaches faces
forward). Interior vertices
take the motion of the honest skin near them instead: a normalised Gaussian average of the
cloned motion of their nearest honest vertices in space (a smooth volumetric extension),
restricted near the mouth to vertices on the same side of the mouth slit (upper or lower, so
the lower mouth bag follows the jaw), and faded to exactly nothing within ``3 x fade`` of the
honest surface (the neck and scalp beyond the source's face stay still).

Rigid parts with no source part (teeth of a target whose source has none) move piece by piece
(each connected piece, a tooth) by the rigid motion that best fits that field over the piece,
all of the piece on the side of the mouth its centre is on: lower teeth with the jaw, upper
teeth with the skull.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
import scipy.sparse.csgraph
from scipy.spatial import cKDTree

# Neighbours averaged per interior vertex: enough for a smooth field over a coarse skin.
_NEIGHBOURS = 16
# The side rule blends out along a slit's corner line between these fractions of its half-width.
BLEND = (0.6, 1.2)


@dataclass(frozen=True)
class MouthFrame:
    """A slit (the mouth, or an eye between its lids) as a plane: through ``centre`` (between
    the contour mid-points), ``up`` its unit normal (to the upper lip or lid). Within ``radius``
    of the centre, interior vertices take motion from their own side only (labels +``label`` /
    -``label``). Near the slit's ``corners`` the two sides move together: there the side's field
    is blended into the unrestricted one (``strength``), or the lips' corners tear the socket
    behind them (ICT's remeshed, warped head: stretch 4.6 against ICT's own 2.6 on jawOpen)."""

    centre: np.ndarray
    up: np.ndarray
    radius: float
    corners: np.ndarray | None = None  # (2, 3)
    label: int = 1

    def side(self, points: np.ndarray) -> np.ndarray:
        """(N,) +label above the slit, -label below, 0 outside the radius (either side lends)."""
        offset = points - self.centre
        side = np.where(offset @ self.up >= 0, self.label, -self.label)
        return np.where(np.linalg.norm(offset, axis=1) <= self.radius, side, 0).astype(np.int8)

    def strength(self, points: np.ndarray) -> np.ndarray:
        """(N,) 1 where the side rule holds fully (across the slit's middle), falling smoothly
        to 0 towards and beyond its corners (along the corner line, from ``BLEND[0]`` to
        ``BLEND[1]`` of the half-width): the side walls behind the corners move as one."""
        if self.corners is None:
            return np.ones(len(points))
        across = self.corners[1] - self.corners[0]
        half = 0.5 * np.linalg.norm(across)
        along = np.abs((points - self.corners.mean(axis=0)) @ (across / (2 * half))) / half
        t = np.clip((BLEND[1] - along) / (BLEND[1] - BLEND[0]), 0.0, 1.0)
        return t * t * (3 - 2 * t)


def _frame(at: dict, upper: str, lower: str, corners: tuple[str, str], radius: float,
           label: int, up_from: np.ndarray | None = None) -> MouthFrame:
    centre = 0.5 * (at[upper] + at[lower])
    across = at[corners[1]] - at[corners[0]]
    across = across / np.linalg.norm(across)
    up = at[upper] - at[lower] if up_from is None else up_from - centre
    up = up - (up @ across) * across
    return MouthFrame(centre, up / np.linalg.norm(up), radius,
                      np.array([at[corners[0]], at[corners[1]]]), label)


MOUTH_FRAME_FDPS = ("2.2", "2.3", "8.3", "8.4", "3.1", "3.2", "3.3", "3.4")


def mouth_frame(points: np.ndarray, landmarks: dict[str, int], radius: float) -> MouthFrame:
    """The target's mouth plane from its feature points: inner-lip mid-points 2.2 / 2.3, mouth
    corners 8.3 / 8.4, the inner-lip corners 2.4 / 2.5 (where the sides blend; the outer ones
    without them) and the eyes' lid mid-points 3.1-3.4 (for "up": the lips' own gap is ~0)."""
    at = {f: points[v] for f, v in landmarks.items()}
    eyes = np.mean([at[f] for f in ("3.1", "3.2", "3.3", "3.4")], axis=0)
    frame = _frame(at, "2.2", "2.3", ("8.3", "8.4"), radius, 1, up_from=eyes)
    inner = ("2.5", "2.4") if "2.4" in at and "2.5" in at else ("8.3", "8.4")
    return MouthFrame(frame.centre, frame.up, radius, np.array([at[f] for f in inner]), 1)


# Eye slits: (upper, lower mid-point, corners, label); labels 2, 3 beside the mouth's 1.
_EYES = (("3.1", "3.3", ("3.11", "3.7"), 2), ("3.2", "3.4", ("3.12", "3.8"), 3))


def slit_frames(points: np.ndarray, landmarks: dict[str, int], mouth_radius: float
                ) -> list[MouthFrame]:
    """The mouth's frame and each eye's whose FDPs are placed (radius: the eye's width, so the
    socket behind the lids is split by lid side as the mouth bag is by lip)."""
    frames = ([mouth_frame(points, landmarks, mouth_radius)]
              if all(f in landmarks for f in MOUTH_FRAME_FDPS) else [])
    at = {f: points[v] for f, v in landmarks.items()}
    for upper, lower, corners, label in _EYES:
        if all(f in at for f in (upper, lower, *corners)) and \
                np.linalg.norm(at[upper] - at[lower]) > 0:
            width = float(np.linalg.norm(at[corners[1]] - at[corners[0]]))
            frames.append(_frame(at, upper, lower, corners, width, label))
    return frames


def sides(frames: list[MouthFrame], points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N,) side labels (0: no slit near) and (N,) strengths, from the nearest frame (relative
    to its radius) whose radius holds the point."""
    label = np.zeros(len(points), dtype=np.int8)
    strength = np.ones(len(points))
    best = np.full(len(points), np.inf)
    for frame in frames:
        near = np.linalg.norm(points - frame.centre, axis=1) / frame.radius
        take = (near <= 1) & (near < best)
        label[take] = frame.side(points[take])
        strength[take] = frame.strength(points[take])
        best[take] = near[take]
    return label, strength


def honest(distance: np.ndarray, cosine: np.ndarray, max_distance: float,
           min_cosine: float = 0.35) -> np.ndarray:
    """(M,) bool: vertices whose bound source point is near and faces the same way. A vertex
    on the surface (within 5 % of ``max_distance``) is honest whatever its normal: at a lid
    margin or a lip edge a vertex normal may point anywhere, and a self-clone binds every
    vertex to itself."""
    on_surface = distance <= 0.05 * max_distance
    return on_surface | ((distance <= max_distance) & (cosine >= min_cosine))


def extension_weights(interior_points: np.ndarray, honest_points: np.ndarray,
                      interior_side: np.ndarray, honest_side: np.ndarray, width: float,
                      fade: float, strength: np.ndarray | None = None
                      ) -> scipy.sparse.csr_matrix:
    """(K, H) weights: interior vertex k moves by ``weights[k] @ honest deltas``.

    width : the Gaussian's radius beyond the nearest honest vertex (smoothness of the field).
    fade : the motion is scaled by exp(-(r / fade)^2), r = distance to the nearest honest
        vertex, and is exactly 0 where r > 3 fade.
    strength : (K,) how much of a labelled vertex's field comes from its own side (the rest
        from every honest vertex): 1 (the default) keeps the side rule whole.
    """
    if strength is not None and (strength < 1).any():
        own = extension_weights(interior_points, honest_points, interior_side, honest_side,
                                width, fade)
        anyone = extension_weights(interior_points, honest_points,
                                   np.zeros_like(interior_side), honest_side, width, fade)
        return (scipy.sparse.diags(strength) @ own
                + scipy.sparse.diags(1.0 - strength) @ anyone).tocsr()
    rows, columns, values = [], [], []
    for side in np.unique(interior_side).tolist():
        chosen = np.flatnonzero(interior_side == side)
        if not len(chosen):
            continue
        # a side's interior vertices lean on that side's honest vertices (and on the
        # unlabelled ones, outside the mouth); outside the mouth every honest vertex lends
        lenders = np.flatnonzero(honest_side != -side) if side else np.arange(len(honest_side))
        if not len(lenders):
            continue
        k = min(_NEIGHBOURS, len(lenders))
        distance, nearest = cKDTree(honest_points[lenders]).query(interior_points[chosen], k=k)
        distance, nearest = distance.reshape(len(chosen), k), nearest.reshape(len(chosen), k)
        sigma = distance[:, :1] + width
        weight = np.exp(-((distance - distance[:, :1]) / sigma) ** 2)
        weight /= weight.sum(axis=1, keepdims=True)
        first = distance[:, 0]
        scale = np.where(first > 3 * fade, 0.0, np.exp(-(first / fade) ** 2))
        rows.append(np.repeat(chosen, k))
        columns.append(lenders[nearest].reshape(-1))
        values.append((weight * scale[:, None]).reshape(-1))
    if not rows:
        return scipy.sparse.csr_matrix((len(interior_points), len(honest_points)))
    return scipy.sparse.csr_matrix(
        (np.concatenate(values), (np.concatenate(rows), np.concatenate(columns))),
        shape=(len(interior_points), len(honest_points)))


def pieces(vertices: np.ndarray, triangles: np.ndarray, vertex_count: int) -> list[np.ndarray]:
    """The connected pieces of a part (each tooth of a set), as arrays of its vertices."""
    inside = np.zeros(vertex_count, dtype=bool)
    inside[vertices] = True
    own = triangles[inside[triangles].all(axis=1)]
    graph = scipy.sparse.coo_matrix(
        (np.ones(own.size), (own.reshape(-1), np.roll(own, 1, axis=1).reshape(-1))),
        shape=(vertex_count, vertex_count))
    _, label = scipy.sparse.csgraph.connected_components(graph, directed=False)
    label = label[vertices]
    return [vertices[label == k] for k in np.unique(label)]


def piece_weights(pieces_: list[np.ndarray], points: np.ndarray, honest_points: np.ndarray,
                  frame: MouthFrame, honest_side: np.ndarray, width: float,
                  fade: float) -> list[scipy.sparse.csr_matrix]:
    """Per piece, extension weights (as :func:`extension_weights`) for its vertices, all taking
    the side of the mouth its centre is on: a lower tooth follows the jaw as a whole."""
    out = []
    for piece in pieces_:
        side = frame.side(points[piece].mean(axis=0, keepdims=True))[0]
        out.append(extension_weights(points[piece], honest_points,
                                     np.full(len(piece), side, np.int8), honest_side,
                                     width, fade))
    return out
