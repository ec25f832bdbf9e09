"""Transfer of a shape through the barycentric mapping, with and without normal offsets."""

import numpy as np
import pytest

from fmc_pipeline.cloning.project import Projection
from fmc_pipeline.cloning.rbf import fit_hardy_rbf
from fmc_pipeline.cloning.rigid import fit_affine, fit_rigid, transfer_part
from fmc_pipeline.cloning.transfer import Transfer


def plane(n=11):
    xs, ys = np.meshgrid(np.linspace(-1, 1, n), np.linspace(-1, 1, n))
    points = np.stack([xs.ravel(), ys.ravel(), np.zeros(n * n)], 1)
    triangles = []
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i
            triangles += [[a, b, c], [a, c, d]]
    return points, np.array(triangles)


def rotation_x(degrees):
    a = np.radians(degrees)
    return np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])


@pytest.mark.parametrize("normal_offsets", [False, True])
def test_plane_tilt_carries_targets_standing_off_the_surface(normal_offsets):
    points, triangles = plane()
    # G = identity, fitted on centres that span 3D (the plane plus one point off it)
    centres = np.vstack([points, [[0, 0, 3.0]]])
    rbf = fit_hardy_rbf(centres, centres)
    source = points.copy()
    # target vertices: the centres of a few triangles, lifted 0.1 above the plane
    chosen = np.array([10, 57, 120, 150])
    projection = Projection(chosen, np.full((4, 3), 1 / 3), np.zeros(4, dtype=bool))
    target = source[triangles[chosen]].mean(axis=1) + [0, 0, 0.1]
    weights = projection.weights(triangles, len(source))
    transfer = Transfer(rbf, source, source, triangles, weights, target, normal_offsets)
    rotation = rotation_x(20)
    deltas = source @ rotation.T - source
    got = transfer(deltas)
    flat = (target - [0, 0, 0.1]) @ rotation.T - (target - [0, 0, 0.1])
    if normal_offsets:  # the lifted points turn with the plane
        np.testing.assert_allclose(got, target @ rotation.T - target, atol=1e-9)
    else:  # the paper: the offset from the surface is translated, not turned
        np.testing.assert_allclose(got, flat, atol=1e-9)


def test_rigid_fit_recovers_a_rotation_and_affine_fit_a_shear():
    rng = np.random.default_rng(4)
    before = rng.normal(size=(50, 3))
    rotation = rotation_x(33)
    after = before @ rotation.T + [1, 2, 3]
    np.testing.assert_allclose(fit_rigid(before, after)[:3, :3], rotation, atol=1e-12)
    shear = np.array([[1, 0.3, 0], [0, 1.2, 0], [0.1, 0, 0.9]])
    np.testing.assert_allclose(fit_affine(before, before @ shear.T)[:3, :3], shear, atol=1e-12)


def test_part_motion_is_conjugated_by_the_local_affine_of_g():
    rng = np.random.default_rng(5)
    centres = rng.normal(size=(30, 3)) * 5
    matrix = np.diag([2.0, 1.0, 0.5])
    rbf = fit_hardy_rbf(centres, centres @ matrix.T)
    part = rng.normal(size=(40, 3))
    motion = part @ rotation_x(15).T + [0, 0.2, 0] - part
    got = transfer_part(rbf, part, motion, part @ matrix.T, "rigid")
    np.testing.assert_allclose(got, (part + motion) @ matrix.T - part @ matrix.T, atol=1e-9)


def test_small_moves_by_the_derivative_stay_within_second_order():
    """linear_below: vertices moved a little follow dG, the rest G itself; with G bent, the
    difference to G everywhere is second order in the move, and an affine G is exact."""
    points, triangles = plane()
    centres = np.vstack([points, [[0, 0, 3.0]]])
    bent = centres + 0.05 * np.sin(3 * centres[:, [1, 2, 0]])
    for targets, bound in ((bent, 1e-4), (centres @ rotation_x(20).T, 1e-12)):
        rbf = fit_hardy_rbf(centres, targets)
        fitted = rbf(points)
        chosen = np.arange(0, 200, 7)
        projection = Projection(chosen, np.full((len(chosen), 3), 1 / 3),
                                np.zeros(len(chosen), dtype=bool))
        weights = projection.weights(triangles, len(points))
        target = weights @ fitted
        deltas = np.random.default_rng(3).normal(size=points.shape) * 1e-3
        deltas[::5] *= 100  # some large moves, by G itself either way
        exact = Transfer(rbf, points, fitted, triangles, weights, target)(deltas)
        linear = Transfer(rbf, points, fitted, triangles, weights, target,
                          linear_below=0.01)(deltas)
        assert np.abs(linear - exact).max() <= bound * np.abs(exact).max()
        if bound > 1e-12:  # the derivative path was really taken, and differs a little
            assert np.abs(linear - exact).max() > 0
