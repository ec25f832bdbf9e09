"""Parts carried by the cloned skin: lashes, brows, caruncles, eye occlusion.

Such a part has no counterpart on the source (ICT's lashes are not the target's lashes) and is
not rigid, but it sits on the skin and must move with it: each of its vertices is tied to the
closest point of the target's own skin (barycentric weights of that triangle) and takes the
skin's cloned motion there, its offset from that point turned as the triangle turns: a lash rides
its lid and swings down with it when the eye closes (carried without the turn, ICT's lashes stood
up out of the closed lid like a tent).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
from scipy.spatial import cKDTree

from .raycast import Surface


@dataclass(frozen=True)
class Binding:
    """Part vertices tied to the skin: ``weights`` (K, N) give each one's bound skin point,
    ``triangles`` (K, 3) the skin triangle it lies on, ``offsets`` (K, 3) the vertex minus
    that point at rest for a vertex that hangs off a root (0 for the roots)."""

    weights: scipy.sparse.csr_matrix
    triangles: np.ndarray
    offsets: np.ndarray

    def __call__(self, points: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """(K, 3) the part's deltas: the bound point's motion plus the offset's turn."""
        turn = triangle_rotations(points[self.triangles], (points + deltas)[self.triangles])
        return self.weights @ deltas + np.einsum("kij,kj->ki", turn, self.offsets) - self.offsets


def _frames(corners: np.ndarray) -> np.ndarray:
    """(K, 3, 3) columns: two edges and the unit normal of each triangle (K, 3, 3)."""
    first, second = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    normal = np.cross(first, second)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    return np.stack([first, second, normal], axis=2)


def triangle_rotations(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """(K, 3, 3) the rotation nearest each triangle's deformation (polar part of the map of
    its edges and normal; numpy has no batched polar decomposition, so via SVD)."""
    gradient = _frames(after) @ np.linalg.pinv(_frames(before))
    u, _, vt = np.linalg.svd(gradient)
    flip = np.linalg.det(u @ vt) < 0
    u[flip, :, -1] *= -1
    return u @ vt


# A piece's vertices this much farther from the skin than its closest one are not its roots:
# they hang off the roots (a lash's tip off its base on the lid margin), of the piece's extent.
ROOT_BAND = 0.15


def bind_to_skin(points: np.ndarray, skin: Surface, vertex_count: int,
                 point_sides: np.ndarray | None = None,
                 triangle_sides: np.ndarray | None = None,
                 pieces: list[np.ndarray] | None = None) -> Binding:
    """Each part vertex tied to the closest point of the skin (:class:`Binding`).

    point_sides, triangle_sides : slit side labels (cloning/interior.py ``sides``; 0 = no slit
        near) of the part's vertices and of the skin triangles: a labelled vertex binds only to
        a triangle of its own side, so an eye occlusion between the lids is never tied half to
        the upper lid and half to the lower across the eye.
    pieces : the part's connected pieces (indices into ``points``). A vertex of a piece that
        stands off the skin (farther than ``ROOT_BAND`` of the piece's extent beyond its
        closest vertex) takes the binding of its nearest root instead of its own closest
        point, so a lash strip turns as one with the lid margin it grows from: bound point by
        point, its tips sat on the upper lid, moved less than its base, and the strip folded
        into a tent when the eye closed.
    """
    rows, columns, values = [], [], []
    bound = np.zeros((len(points), 3), dtype=np.int64)
    distance = np.zeros(len(points))
    labels = np.zeros(len(points), np.int8) if point_sides is None else point_sides
    for label in np.unique(labels).tolist():
        chosen = np.flatnonzero(labels == label)
        surface = skin
        if label and triangle_sides is not None and (triangle_sides == label).any():
            surface = Surface(skin.points, skin.triangles[triangle_sides == label])
        near = surface.closest(points[chosen])
        barycentric = surface.barycentric(near.triangle, near.point)
        # closest points on a triangle have non-negative weights; round-off can leave -1e-17
        barycentric = np.clip(barycentric, 0.0, None)
        barycentric /= barycentric.sum(axis=1, keepdims=True)
        bound[chosen] = surface.triangles[near.triangle]
        distance[chosen] = np.linalg.norm(points[chosen] - near.point, axis=1)
        rows.append(np.repeat(chosen, 3))
        columns.append(bound[chosen].reshape(-1))
        values.append(barycentric.reshape(-1))
    weights = scipy.sparse.csr_matrix(
        (np.concatenate(values), (np.concatenate(rows), np.concatenate(columns))),
        shape=(len(points), vertex_count))
    anchor = weights @ skin.points
    take = np.arange(len(points))
    for piece in pieces or []:
        extent = float(np.ptp(points[piece], axis=0).max()) if len(piece) > 1 else 0.0
        roots = piece[distance[piece] <= distance[piece].min() + ROOT_BAND * extent]
        hanging = np.setdiff1d(piece, roots)
        if len(hanging):
            take[hanging] = roots[cKDTree(points[roots]).query(points[hanging])[1]]
    # a root keeps its own point's motion (as close to the skin as it is, its offset's turn
    # would only add the noise of one small triangle's rotation); what hangs off it turns
    offsets = np.where((take != np.arange(len(points)))[:, None], points - anchor[take], 0.0)
    return Binding(weights[take], bound[take], offsets)
