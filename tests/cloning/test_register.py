"""Dense registration (cloning/register.py) and the transport modes, on known answers."""

import numpy as np
import pytest

from benchmarks.cases import ict, stored_remesh
from fmc_pipeline.cloning.clone import CloneSettings, Face, clone
from fmc_pipeline.cloning.raycast import Surface
from fmc_pipeline.cloning.register import deformation_gradients, register, rotations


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


@pytest.mark.parametrize("transport", ["morph", "registered", "rotation"])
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
    for name, deltas in shapes:
        np.testing.assert_allclose(morph.deltas[name], 1.5 * deltas, atol=1e-9)
        np.testing.assert_allclose(turned.deltas[name], deltas, atol=1e-9)


def test_an_unknown_transport_is_refused(small):
    from fmc_pipeline.errors import CloningError

    face, shapes = small
    with pytest.raises(CloningError, match="transport"):
        clone(face, face, shapes[:1], ict().fdps, CloneSettings(transport="sideways"))
