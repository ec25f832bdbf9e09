"""Rigid parts (eyes, teeth, tongue) move by one transform per shape, not by the skin method.

The paper's final step (after Pandzic): fit the motion of the source part in each blendshape and
apply it to the matching target part. The motion lives in source space, so it is carried into
target space by the local affine approximation M of G over the part: T_target = M T_source M^-1.
A self-clone has M = I, and a target that is an affine copy of the source gets exactly that
affine's conjugate, as it should.
"""

from __future__ import annotations

import numpy as np

from ..errors import CloningError
from .rbf import HardyRBF


def _homogeneous(points: np.ndarray) -> np.ndarray:
    return np.hstack([points, np.ones((len(points), 1))])


def fit_affine(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """4x4 least-squares affine map with after ~ M @ before (homogeneous)."""
    if len(before) < 4:
        raise CloningError(f"a part needs at least 4 vertices to fit its motion, got {len(before)}")
    solution, *_ = np.linalg.lstsq(_homogeneous(before), after, rcond=None)
    matrix = np.eye(4)
    matrix[:3] = solution.T
    return matrix


def fit_rigid(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    """4x4 best rotation + translation (Kabsch) with after ~ R before + t."""
    mean_b, mean_a = before.mean(axis=0), after.mean(axis=0)
    u, _, vt = np.linalg.svd((before - mean_b).T @ (after - mean_a))
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rotation = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = mean_a - rotation @ mean_b
    return matrix


def transfer_part(rbf: HardyRBF, source_part: np.ndarray, source_deltas: np.ndarray,
                  target_part: np.ndarray, motion: str) -> np.ndarray:
    """(k_target, 3) deltas of a target part for one shape of the source part."""
    if not np.any(source_deltas):
        return np.zeros_like(target_part)
    fit = fit_rigid if motion == "rigid" else fit_affine
    source_motion = fit(source_part, source_part + source_deltas)
    local = fit_affine(source_part, rbf(source_part))
    target_motion = local @ source_motion @ np.linalg.inv(local)
    moved = _homogeneous(target_part) @ target_motion.T
    return moved[:, :3] - target_part
