"""Hardy multiquadric volume morph with an affine term (paper, section 3, eqs. 2-10).

    G(P) = sum_i w_i * sqrt(|P - P_i|^2 + r_i^2) + A P + b

with one radius per centre, r_i = distance from P_i to its nearest other centre (the paper's
choice: it makes the kernel's width follow the local density of correspondences). The weights
and the affine part come from one (n+4) x (n+4) linear system whose last four rows force the
weights to be orthogonal to affine functions, so an affine map is reproduced exactly.

We do not use scipy.interpolate.RBFInterpolator: it has one shape parameter for all centres, and
the paper's per-centre radius is what this method is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from ..errors import CloningError

# Rows of the distance matrix evaluated at once; bounds memory at ~CHUNK x n x 8 bytes.
_CHUNK = 4096


def nearest_other_distance(centres: np.ndarray) -> np.ndarray:
    """(n,) distance from each centre to its nearest other centre (the paper's r_i)."""
    if len(centres) < 2:
        return np.ones(len(centres))
    distances, _ = cKDTree(centres).query(centres, k=2)
    return distances[:, 1]


def _kernel(points: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(m, n) Hardy multiquadric h_i(P_j) = sqrt(|P_j - P_i|^2 + r_i^2).

    cdist sums the squared differences in one C loop: 2.5x faster than |P|^2 + |C|^2 - 2 P.C
    with numpy on a shape's moving vertices, and free of that form's cancellation.
    """
    squared = cdist(points, centres, "sqeuclidean")
    squared += radii[None, :] ** 2
    return np.sqrt(squared, out=squared)


@dataclass(frozen=True)
class HardyRBF:
    """A fitted morph G. centres (n, 3), radii (n,), weights (n, 3), affine (4, 3) = [A^T; b]."""

    centres: np.ndarray
    radii: np.ndarray
    weights: np.ndarray
    affine: np.ndarray

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """G applied to (m, 3) points -> (m, 3)."""
        points = np.asarray(points, dtype=np.float64)
        out = points @ self.affine[:3] + self.affine[3]
        for start in range(0, len(points), _CHUNK):
            block = points[start:start + _CHUNK]
            out[start:start + _CHUNK] += _kernel(block, self.centres, self.radii) @ self.weights
        return out

    def jacobian(self, points: np.ndarray) -> np.ndarray:
        """(m, 3, 3) derivative of G at each point, J[p, k, j] = dG_j / dx_k, so that a small
        move d of point p moves G(p) by d @ J[p]."""
        points = np.asarray(points, dtype=np.float64)
        out = np.broadcast_to(self.affine[:3], (len(points), 3, 3)).copy()
        # d h_i / dx = (x - c_i) / h_i, so dG/dx = A + sum_i (x - c_i) w_i^T / h_i
        weighted_centres = (self.centres[:, :, None] * self.weights[:, None, :]).reshape(-1, 9)
        for start in range(0, len(points), _CHUNK):
            block = points[start:start + _CHUNK]
            inverse = 1.0 / _kernel(block, self.centres, self.radii)
            out[start:start + _CHUNK] += (block[:, :, None] * (inverse @ self.weights)[:, None, :]
                                          - (inverse @ weighted_centres).reshape(-1, 3, 3))
        return out

    @property
    def size(self) -> int:
        return len(self.centres)


# Rounds of reweighting for ``outlier_scale`` (set a priori; decision 017, twelfth round).
OUTLIER_ROUNDS = 3


def fit_hardy_rbf(centres: np.ndarray, targets: np.ndarray,
                  radii: np.ndarray | None = None, smoothing: float = 0.0,
                  outlier_scale: float = 0.0) -> HardyRBF:
    """Solve for G with G(centres[i]) = targets[i] (eqs. 7-10).

    centres, targets : (n, 3) float64; radii : (n,) or None for the paper's nearest-centre rule.
    smoothing : >= 0, scene units. 0 interpolates (the paper). Otherwise G passes near, not
        through, each target (ridge regression, beyond the paper): hand-placed feature points sit
        up to half an edge off, and an interpolating G turns that into bumps whose slope carries
        into every shape's motion. The multiquadric kernel is conditionally *negative* definite
        (Micchelli), so the ridge term is subtracted from its diagonal; adding it would push the
        system towards singular. Targets an affine map explains are still met exactly (their
        kernel weights are zero either way), so self- and affine clones stay exact.
    outlier_scale : > 0 (with smoothing): a point G misses by more than outlier_scale x the
        median miss gets a ridge term that much larger, refitted OUTLIER_ROUNDS times (a Huber
        weight, beyond the paper). Detected points miss by 1-2 % of the eye-corner distance, but
        now and then one view-to-view misreading puts one 5 % off; the shared ridge bends G
        towards it, this lets G pass it by. 0: every point weighs alike.
    Raises CloningError for coincident centres or a system that is singular (e.g. all centres on
    one plane, where the affine term is not determined).
    """
    centres = np.asarray(centres, dtype=np.float64)
    targets = np.asarray(targets, dtype=np.float64)
    if centres.shape != targets.shape or centres.ndim != 2 or centres.shape[1] != 3:
        raise CloningError(f"centres {centres.shape} and targets {targets.shape} "
                           "must both be (n, 3)")
    n = len(centres)
    if n < 4:
        raise CloningError(f"an RBF with an affine term needs at least 4 correspondences, got {n}")
    if radii is None:
        radii = nearest_other_distance(centres)
    radii = np.asarray(radii, dtype=np.float64)
    if (radii <= 0).any():
        duplicate = int(np.flatnonzero(radii <= 0)[0])
        raise CloningError(f"correspondence {duplicate} coincides with another centre; "
                           "each feature point must be a distinct vertex")
    kernel = _kernel(centres, centres, radii)
    ridge = np.full(n, float(smoothing))
    rbf = _solve(centres, targets, radii, kernel, ridge)
    if outlier_scale > 0 and smoothing > 0:
        for _ in range(OUTLIER_ROUNDS):
            miss = np.linalg.norm(rbf(centres) - targets, axis=1)
            typical = outlier_scale * float(np.median(miss))
            if typical <= 0:
                break
            ridge = smoothing * np.maximum(1.0, miss / typical)
            rbf = _solve(centres, targets, radii, kernel, ridge)
    return rbf


def _solve(centres: np.ndarray, targets: np.ndarray, radii: np.ndarray, kernel: np.ndarray,
           ridge: np.ndarray) -> HardyRBF:
    n = len(centres)
    homogeneous = np.hstack([centres, np.ones((n, 1))])
    system = np.zeros((n + 4, n + 4))
    system[:n, :n] = kernel
    system[np.arange(n), np.arange(n)] -= ridge
    system[:n, n:] = homogeneous
    system[n:, :n] = homogeneous.T
    rhs = np.zeros((n + 4, 3))
    rhs[:n] = targets
    try:
        solution = scipy.linalg.solve(system, rhs, check_finite=False)
    except (np.linalg.LinAlgError, scipy.linalg.LinAlgError) as exc:
        raise CloningError(f"the RBF system with {n} correspondences is singular ({exc}); "
                           "are the feature points all on one plane?") from None
    if not np.isfinite(solution).all():
        raise CloningError(f"the RBF system with {n} correspondences has no finite solution")
    return HardyRBF(centres.copy(), radii.copy(), solution[:n], solution[n:])
