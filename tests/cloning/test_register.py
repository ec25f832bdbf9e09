"""Dense registration (cloning/register.py) and the transport modes, on known answers."""

import numpy as np
import pytest

from benchmarks.cases import ict, stored_remesh
from fmc_pipeline.cloning.clone import CloneSettings, Face, clone
from fmc_pipeline.cloning.raycast import Surface
from fmc_pipeline.cloning.register import (
    RegisterSettings,
    deformation_gradients,
    deformation_graph,
    register,
    rotations,
    smooth_map,
)


@pytest.fixture(scope="module")
def small():
    remeshed = stored_remesh()
    face = Face(remeshed.remeshed.points, remeshed.remeshed.triangles, remeshed.landmarks,
                label="small")
    return face, list(remeshed.shapes[:6])


def test_a_surface_registered_onto_itself_stays_put(small):
    face, _ = small
    vertices = np.array(sorted(face.landmarks.values()))
    out = register(face.points, face.triangles, Surface(face.points, face.triangles),
                   (vertices, face.points[vertices]), [])
    assert np.abs(out.points - face.points).max() < 1e-9
    assert out.paired.mean() > 0.9


def test_registration_follows_a_shifted_copy(small):
    face, _ = small
    shift = np.array([0.0, 0.0, 0.05])  # half a millimetre off the surface
    vertices = np.array(sorted(face.landmarks.values()))
    out = register(face.points, face.triangles, Surface(face.points + shift, face.triangles),
                   (vertices, face.points[vertices] + shift), [])
    moved = out.points[out.paired] - face.points[out.paired]
    # closest points pull along the normal only: the front-facing part follows the shift
    assert np.median(moved[:, 2]) > 0.8 * shift[2]


def test_registration_slides_back_a_tangential_drift(small):
    """A source dropped off its true place along the surface (what G gets wrong between people)
    is moved back by the smooth graph and the feature points."""
    face, _ = small
    vertices = np.array(sorted(face.landmarks.values()))
    drift = np.zeros_like(face.points)
    drift[:, 0] = 0.3 * np.exp(-((face.points[:, 1] - face.points[:, 1].mean()) / 6.0) ** 2)
    dropped = face.points + drift
    target = Surface(face.points, face.triangles)
    before = np.linalg.norm(drift, axis=1).mean()
    out = register(dropped, face.triangles, target, (vertices, face.points[vertices]), [],
                   RegisterSettings(spacing=1.0, landmark_weight=10.0))
    after = np.linalg.norm(out.points - face.points, axis=1).mean()
    assert after < 0.1 * before, (after, before)


def test_graph_nodes_are_spaced_and_weights_interpolate():
    rng = np.random.default_rng(1)
    points = rng.uniform(0, 10, size=(3000, 3)) * [1, 1, 0.05]
    used = np.ones(len(points), dtype=bool)
    labels = np.where(points[:, 1] > 5, 1, -1).astype(np.int8)
    graph = deformation_graph(points, used, 1.0, [labels])
    nodes = points[graph.nodes]
    gaps = np.linalg.norm(nodes[:, None] - nodes[None], axis=2) + 1e9 * np.eye(len(nodes))
    assert gaps.min() >= 1.0 - 1e-9  # no two nodes closer than the spacing
    np.testing.assert_allclose(np.asarray(graph.weights.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    # a constant displacement of the nodes moves every vertex by it (partition of unity)
    np.testing.assert_allclose(graph.weights @ np.ones(len(nodes)), 1.0, atol=1e-12)
    # no node of one side moves a vertex of the other
    rows, cols = graph.weights.nonzero()
    assert not np.any(labels[rows] * labels[graph.nodes][cols] < 0)
    # the bending of a constant field is zero
    assert np.abs(graph.bending @ np.ones(len(nodes))).max() < 1e-9


def test_gradients_and_rotations_of_known_maps():
    rng = np.random.default_rng(3)
    points = rng.normal(size=(4, 3))
    triangles = np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1]])
    turn, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    turn *= np.sign(np.linalg.det(turn))
    gradients = deformation_gradients(points, 2.0 * points @ turn.T, triangles)
    np.testing.assert_allclose(gradients, np.broadcast_to(2.0 * turn, gradients.shape),
                               atol=1e-12)
    np.testing.assert_allclose(rotations(gradients), np.broadcast_to(turn, gradients.shape),
                               atol=1e-12)


@pytest.mark.parametrize("transport", ["auto", "smooth", "morph", "registered", "rotation"])
def test_self_clone_stays_exact_with_registration_and_every_transport(small, transport):
    face, shapes = small
    result = clone(face, face, shapes, ict().fdps,
                   CloneSettings(register=True, transport=transport))
    for name, deltas in shapes:
        np.testing.assert_allclose(result.deltas[name], deltas, atol=1e-9)


def test_morph_scales_motion_and_rotation_keeps_its_length(small):
    face, shapes = small
    bigger = Face(1.5 * face.points, face.triangles, face.landmarks, label="bigger")
    morph = clone(face, bigger, shapes, ict().fdps, CloneSettings(transport="morph"))
    turned = clone(face, bigger, shapes, ict().fdps, CloneSettings(transport="rotation"))
    # a scaled copy is a smooth deformation of the source: auto carries motion through it
    auto = clone(face, bigger, shapes, ict().fdps, CloneSettings())
    assert auto.report["transport"]["chosen"] == "smooth"
    assert auto.report["transport"]["smooth_map_residual"] < 1e-9
    for name, deltas in shapes:
        np.testing.assert_allclose(morph.deltas[name], 1.5 * deltas, atol=1e-9)
        np.testing.assert_allclose(turned.deltas[name], deltas, atol=1e-9)
        np.testing.assert_allclose(auto.deltas[name], 1.5 * deltas, atol=1e-9)


def test_smooth_map_of_known_maps():
    rng = np.random.default_rng(5)
    points = rng.normal(size=(300, 3)) * [8.0, 10.0, 4.0] + [1.0, 150.0, 10.0]
    triangles = np.arange(300).reshape(-1, 3)
    linear = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.05, 0.0, 1.2]])
    fitted = smooth_map(points, points @ linear.T + [1.0, 2.0, 3.0], triangles)
    assert fitted.residual < 1e-9
    np.testing.assert_allclose(fitted.jacobian(points), np.broadcast_to(linear, (300, 3, 3)),
                               atol=1e-7)
    # a cubic is fitted exactly, and its derivative is the derivative
    x, y, z = points.T
    cubic = np.stack([x + 0.001 * x ** 2 * y, y - 0.002 * z ** 3, z + 0.01 * x * y], axis=1)
    fitted = smooth_map(points, cubic, triangles)
    assert fitted.residual < 1e-8 * np.ptp(points)
    expected = np.zeros((300, 3, 3))
    expected[:, 0] = np.stack([1 + 0.002 * x * y, 0.001 * x ** 2, 0 * x], axis=1)
    expected[:, 1] = np.stack([0 * x, 1 + 0 * x, -0.006 * z ** 2], axis=1)
    expected[:, 2] = np.stack([0.01 * y, 0.01 * x, 1 + 0 * x], axis=1)
    np.testing.assert_allclose(fitted.jacobian(points), expected, atol=1e-6)
    # a flat patch spans no depth: the z-derivative stays the identity's, not zero
    flat = points * [1.0, 1.0, 0.0]
    fitted = smooth_map(flat, flat * [1.1, 1.0, 1.0], triangles)
    np.testing.assert_allclose(fitted.jacobian(flat)[:, :, 2],
                               np.broadcast_to([0.0, 0.0, 1.0], (300, 3)), atol=1e-9)
    # a wiggle no cubic has leaves a residual of its size
    wiggle = points + [[0.0, 0.0, 0.3]] * np.sin(points[:, :1])
    assert smooth_map(points, wiggle, triangles).residual > 0.1


def test_an_unknown_transport_is_refused(small):
    from fmc_pipeline.errors import CloningError

    face, shapes = small
    with pytest.raises(CloningError, match="transport"):
        clone(face, face, shapes[:1], ict().fdps, CloneSettings(transport="sideways"))
