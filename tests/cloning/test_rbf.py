"""The Hardy RBF reproduces its data and any affine map, and rejects what it cannot solve."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmc_pipeline.cloning.rbf import fit_hardy_rbf, nearest_other_distance
from fmc_pipeline.errors import CloningError


def _smooth(p):
    """A known smooth, non-affine map for the ridge fits to follow."""
    return p + 0.3 * np.sin(p[:, [1, 2, 0]] / 3)


def _random_centres(seed, n=40):
    return np.random.default_rng(seed).normal(size=(n, 3)) * 5.0


def test_reproduces_its_centres_to_round_off():
    rng = np.random.default_rng(1)
    centres = _random_centres(1)
    targets = centres + rng.normal(size=centres.shape)
    rbf = fit_hardy_rbf(centres, targets)
    np.testing.assert_allclose(rbf(centres), targets, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), scale=st.floats(0.01, 100.0))
def test_reproduces_any_affine_map_exactly(seed, scale):
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(30, 3)) * scale
    matrix = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    shift = rng.normal(size=3) * scale
    rbf = fit_hardy_rbf(centres, centres @ matrix.T + shift)
    # Away from the centres too: the kernel weights must vanish, leaving the affine part.
    probes = rng.normal(size=(200, 3)) * scale * 2
    np.testing.assert_allclose(rbf(probes), probes @ matrix.T + shift,
                               atol=1e-8 * scale * np.abs(matrix).max() + 1e-9)
    assert np.abs(rbf.weights).max() < 1e-8 * max(1.0, np.abs(matrix).max())


def test_radius_is_distance_to_nearest_other_centre():
    centres = np.array([[0, 0, 0], [1, 0, 0], [0, 3, 0], [0, 0, 10.0]])
    np.testing.assert_allclose(nearest_other_distance(centres), [1, 1, 3, np.sqrt(100 - 0)])
    rbf = fit_hardy_rbf(centres, centres)
    np.testing.assert_allclose(rbf.radii, [1, 1, 3, 10])


def test_interpolates_smoothly_between_centres():
    # A bump: one centre displaced; points next to it move, far points barely do.
    centres = np.stack(np.meshgrid(*[np.linspace(-1, 1, 4)] * 3), -1).reshape(-1, 3)
    targets = centres.copy()
    targets[0] += [0, 0, 0.1]
    rbf = fit_hardy_rbf(centres, targets)
    near = rbf(centres[:1] * 0.9)[0] - centres[0] * 0.9
    assert 0 < near[2] < 0.1


def test_coincident_centres_are_rejected():
    centres = _random_centres(2, 10)
    centres[3] = centres[7]
    with pytest.raises(CloningError, match="coincides"):
        fit_hardy_rbf(centres, centres)


def test_planar_centres_are_rejected():
    centres = _random_centres(3, 20)
    centres[:, 2] = 0.0
    with pytest.raises(CloningError, match="singular|finite"):
        fit_hardy_rbf(centres, centres)


def test_too_few_and_mismatched_inputs():
    with pytest.raises(CloningError, match="at least 4"):
        fit_hardy_rbf(np.eye(3), np.eye(3))
    with pytest.raises(CloningError, match=r"must both be \(n, 3\)"):
        fit_hardy_rbf(np.zeros((5, 3)), np.zeros((4, 3)))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), smoothing=st.floats(0.01, 10.0),
       outlier_scale=st.one_of(st.just(0.0), st.floats(0.5, 5.0)))
def test_smoothing_and_outlier_weights_keep_affine_maps_exact(seed, smoothing, outlier_scale):
    rng = np.random.default_rng(seed)
    centres = rng.normal(size=(30, 3)) * 5
    matrix = rng.normal(size=(3, 3)) + 3 * np.eye(3)
    rbf = fit_hardy_rbf(centres, centres @ matrix.T + 1.0, smoothing=smoothing,
                        outlier_scale=outlier_scale)
    probes = rng.normal(size=(50, 3)) * 10
    np.testing.assert_allclose(rbf(probes), probes @ matrix.T + 1.0, atol=1e-8 * 50)


def test_smoothing_follows_the_trend_not_the_noise():
    """Noisy samples of a smooth map: the ridge fit stays nearer the map between the centres,
    and no longer passes through each noisy target."""
    rng = np.random.default_rng(7)
    centres = rng.uniform(-5, 5, size=(60, 3))

    noisy = _smooth(centres) + rng.normal(scale=0.05, size=centres.shape)
    probes = rng.uniform(-4, 4, size=(400, 3))
    exact = fit_hardy_rbf(centres, noisy)
    ridge = fit_hardy_rbf(centres, noisy, smoothing=2.0)
    error = lambda rbf: np.abs(rbf(probes) - _smooth(probes)).mean()  # noqa: E731
    assert error(ridge) < error(exact)
    np.testing.assert_allclose(exact(centres), noisy, atol=1e-8)
    assert np.abs(ridge(centres) - noisy).max() > 1e-3


def test_outlier_weights_let_the_fit_pass_a_misread_point_by():
    """Noisy samples of a smooth map with one target 1.5 units off (a misread detection): with
    outlier weights G stays nearer the map around that point and at it, and passes it farther;
    with none (outlier_scale 0) the fit is the plain ridge fit exactly."""
    rng = np.random.default_rng(11)
    centres = rng.uniform(-5, 5, size=(50, 3))

    noisy = _smooth(centres) + rng.normal(scale=0.05, size=centres.shape)
    noisy[0] += [1.5, 0.0, 0.0]
    near = centres[0] + rng.normal(scale=1.0, size=(200, 3))
    plain = fit_hardy_rbf(centres, noisy, smoothing=2.0)
    robust = fit_hardy_rbf(centres, noisy, smoothing=2.0, outlier_scale=2.0)
    error = lambda rbf, p: np.linalg.norm(rbf(p) - _smooth(p), axis=1).mean()  # noqa: E731
    assert error(robust, near) < 0.7 * error(plain, near)
    assert error(robust, centres[:1]) < 0.5 * error(plain, centres[:1])
    off = lambda rbf: np.linalg.norm(rbf(centres[:1]) - noisy[:1])  # noqa: E731
    assert off(robust) > off(plain)
    same = fit_hardy_rbf(centres, noisy, smoothing=2.0, outlier_scale=0.0)
    np.testing.assert_array_equal(same.weights, plain.weights)



@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**32 - 1))
def test_jacobian_matches_central_differences(seed):
    rng = np.random.default_rng(seed)
    centres = _random_centres(seed % 1000)
    rbf = fit_hardy_rbf(centres, centres + rng.normal(size=centres.shape))
    probes = rng.normal(size=(25, 3)) * 5.0
    step = 1e-5
    numeric = np.stack([(rbf(probes + step * e) - rbf(probes - step * e)) / (2 * step)
                        for e in np.eye(3)], axis=1)  # [p, k, j] = dG_j / dx_k
    np.testing.assert_allclose(rbf.jacobian(probes), numeric, rtol=1e-6, atol=1e-6)


def test_jacobian_of_an_affine_fit_is_its_matrix_everywhere():
    centres = _random_centres(4)
    matrix = np.array([[1.2, 0.1, 0.0], [0.0, 0.9, 0.3], [0.2, 0.0, 1.1]])
    rbf = fit_hardy_rbf(centres, centres @ matrix.T + 1.0)
    probes = np.random.default_rng(4).normal(size=(10, 3)) * 20
    np.testing.assert_allclose(rbf.jacobian(probes), np.broadcast_to(matrix.T, (10, 3, 3)),
                               atol=1e-9)
