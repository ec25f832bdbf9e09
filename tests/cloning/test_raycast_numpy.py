"""raycast's own ray casts, closest points and barycentric coordinates give trimesh's floats.

raycast.py writes out the three trimesh routines a clone uses so that a run need not import
trimesh; the written outputs stay byte-identical only if every value is the same float, so these
compare bit for bit (``array_equal``, not a tolerance) with trimesh itself, still installed for
the landmark renderer and editor.
"""

from __future__ import annotations

import numpy as np
import trimesh
from conftest import SAMPLE
from synthetic import bowl
from trimesh.ray.ray_pyembree import RayMeshIntersector

from fmc_pipeline.cloning.raycast import Surface, _Rays, closest_on_triangles
from fmc_pipeline.io import read_face


def _sample_face():
    mesh = read_face(SAMPLE / "mediapipe_face.obj").mesh
    return np.asarray(mesh.points, dtype=np.float64), np.asarray(mesh.triangles(), dtype=np.int64)


def _meshes():
    points, triangles = bowl(9)
    degenerate = np.vstack([triangles, [[0, 0, 1], [2, 2, 2]]])  # zero-area faces: zero normals
    unused = np.vstack([points, [[50.0, -40.0, 9.0]]])  # a vertex no face uses: not in the scale
    return [_sample_face(), (points, degenerate), (unused, triangles)]


def _rays(points, count, seed):
    rng = np.random.default_rng(seed)
    low, high = points.min(axis=0), points.max(axis=0)
    origins = rng.uniform(low - 0.2 * (high - low), high + 0.2 * (high - low), size=(count, 3))
    origins[: count // 4] = points[rng.integers(0, len(points), count // 4)]  # on vertices
    directions = rng.normal(size=(count, 3))
    directions[1] = 0.0  # a zero direction stays zero
    return origins, directions


def test_ray_hits_are_trimesh_s():
    for k, (points, triangles) in enumerate(_meshes()):
        ours = _Rays(points, triangles)
        theirs = RayMeshIntersector(trimesh.Trimesh(points, triangles, process=False,
                                                    validate=False))
        origins, directions = _rays(points, 3000, k)
        for multiple in (False, True):
            got = ours.intersects_id(origins, directions, multiple_hits=multiple, max_hits=16)
            want = theirs.intersects_id(origins, directions, multiple_hits=multiple,
                                        max_hits=16, return_locations=True)
            assert len(want[0]) > 100  # the rays do hit
            for mine, trimesh_s in zip(got, want, strict=True):
                assert mine.dtype == trimesh_s.dtype
                assert np.array_equal(mine, trimesh_s)


def test_closest_points_and_barycentrics_are_trimesh_s():
    points, triangles = _sample_face()
    rng = np.random.default_rng(3)
    corners = points[triangles[rng.integers(0, len(triangles), 5000)]]
    corners[:40, 1] = corners[:40, 0]  # A == B: the triangle is a segment
    corners[40:50, 1:] = corners[40:50, :1]  # a point
    queries = corners.mean(axis=1) + rng.normal(scale=0.05, size=(len(corners), 3))
    queries[50:60] = corners[50:60, 2]  # exactly on a corner
    assert np.array_equal(closest_on_triangles(corners, queries),
                          trimesh.triangles.closest_point(corners, queries))
    surface = Surface(points, triangles)
    chosen = rng.integers(0, len(triangles), 2000)
    on = points[triangles[chosen]].mean(axis=1) + rng.normal(scale=1e-3, size=(2000, 3))
    assert np.array_equal(surface.barycentric(chosen, on), trimesh.triangles.points_to_barycentric(
        points[triangles[chosen]], on, method="cramer"))


def test_a_run_does_not_import_trimesh():
    import subprocess
    import sys

    code = ("import sys; from fmc_pipeline import pipeline; "
            "from fmc_pipeline.cloning import raycast; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'trimesh'))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
