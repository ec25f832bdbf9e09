"""Parts that follow the skin, on hand-made geometry with known answers: a lash strip standing off a
lid that turns about a hinge swings with the lid as one piece; a part between two lids binds on
its own side of the slit."""

from __future__ import annotations

import numpy as np

from fmc_pipeline.cloning.follow import bind_to_skin, triangle_rotations
from fmc_pipeline.cloning.raycast import Surface


def _rotation_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _grid(xs, ys, z=0.0):
    points = np.array([[x, y, z] for y in ys for x in xs], float)
    n = len(xs)
    triangles = []
    for j in range(len(ys) - 1):
        for i in range(n - 1):
            a = j * n + i
            triangles += [[a, a + 1, a + n + 1], [a, a + n + 1, a + n]]
    return points, np.array(triangles)


def test_triangle_rotations_recover_a_known_turn():
    corners = np.array([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0.0, 0, 0], [0, 2, 0], [0, 0, 1]]])
    turn = _rotation_x(0.4)
    np.testing.assert_allclose(triangle_rotations(corners, corners @ turn.T), [turn, turn],
                               atol=1e-12)


def test_a_lash_strip_turns_with_the_lid_it_grows_from():
    """A lid (a flat patch) turns 0.5 rad about the x axis; a strip of 'lashes' grows 1 cm
    straight up off its edge. The lid moves rigidly, so the right answer is the strip turned
    with it: every lash vertex, roots and tips alike, lands where the rotation takes it."""
    lid, lid_triangles = _grid(np.linspace(-1, 1, 9), np.linspace(0, 1, 5))
    strip, strip_triangles = _grid(np.linspace(-0.8, 0.8, 5), [0.0, 0.5, 1.0])
    strip = strip[:, [0, 2, 1]] + [0.0, 1.0, 0.02]  # standing in the y = 1 plane, 0.2 mm off
    points = np.vstack([lid, strip])
    turn = _rotation_x(0.5)
    deltas = points @ turn.T - points
    skin = Surface(points, lid_triangles)
    part = np.arange(len(lid), len(points))
    binding = bind_to_skin(points[part], skin, len(points),
                           pieces=[np.arange(len(strip))])
    moved = binding(points, deltas)
    np.testing.assert_allclose(moved, deltas[part], atol=0.03)  # 0.2 mm off the lid's edge
    # bound point by point, the tips would take the lid's translation only: far off
    plain = bind_to_skin(points[part], skin, len(points))
    assert np.abs(plain(points, deltas) - deltas[part]).max() > 0.3


def test_a_part_between_two_lids_binds_on_its_own_side():
    upper, upper_triangles = _grid(np.linspace(-1, 1, 5), np.linspace(0.1, 1, 4))
    lower, lower_triangles = _grid(np.linspace(-1, 1, 5), np.linspace(-1, -0.1, 4))
    skin_points = np.vstack([upper, lower])
    triangles = np.vstack([upper_triangles, lower_triangles + len(upper)])
    sides = np.where(skin_points[triangles].mean(axis=1)[:, 1] > 0, 2, -2).astype(np.int8)
    # labelled lower (as a slit plane through lid mid-points may put it) but nearer the upper
    # lid's edge (0.08 away against 0.12)
    part = np.array([[0.0, 0.02, 0.0]])
    deltas = np.where(skin_points[:, 1:2] > 0, [0.0, -1.0, 0.0], [0.0, 0.0, 0.0])
    skin = Surface(skin_points, triangles)
    free = bind_to_skin(part, skin, len(skin_points))(skin_points, deltas)
    sided = bind_to_skin(part, skin, len(skin_points), np.array([-2], np.int8),
                         sides)(skin_points, deltas)
    assert free[0, 1] == -1.0  # the closest skin is the upper lid's edge
    assert sided[0, 1] == 0.0  # on the lower side it stays with the lower lid
