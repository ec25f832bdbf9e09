"""Compressed USD arrays are bounded before usd-core unpacks them (issue 10, family 3).

A .usdc stores int arrays compressed (2 x 10^7 zero pointIndices take ~20 KB); usd-core allocates
the whole array as soon as the value is read. The bombs are made by usd-core itself in a child
process, then read three ways in fresh children, peak RSS (VmHWM) measured: plain usd-core
reading the attribute (the cost the bomb carries), ``fmc-pipeline inspect`` (refused from the
file's table of contents), and a small valid layer (the baseline).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from test_memory_bounds import peak_of, refused

from fmc_pipeline.io import read_face, write_face

COUNT = 20_000_000
MAKE = """
import sys
import numpy as np
from pxr import Sdf, Usd, UsdGeom, UsdSkel, UsdUtils, Vt
path, how, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
stage = Usd.Stage.CreateNew(path if how != "usdz" else path[:-1] + "c")
mesh = UsdGeom.Mesh.Define(stage, "/Face/face")
if how == "grid":  # count points, a triangle fan over them: a valid mesh
    angle = np.linspace(0, 6, count)
    points = np.stack([np.cos(angle) * angle, np.sin(angle) * angle, 0 * angle], 1)
    fan = np.stack([np.zeros(count - 2), np.arange(1, count - 1), np.arange(2, count)], 1)
    mesh.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray.FromNumpy(np.full(count - 2, 3, np.int32)))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray.FromNumpy(fan.astype(np.int32).ravel()))
else:
    mesh.GetPointsAttr().Set(Vt.Vec3fArray([(0, 0, 0), (1, 0, 0), (0, 1, 0)]))
    mesh.GetFaceVertexCountsAttr().Set(Vt.IntArray([3]))
    mesh.GetFaceVertexIndicesAttr().Set(Vt.IntArray([0, 1, 2]))
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateBlendShapesAttr().Set(["smile"])
    binding.CreateBlendShapeTargetsRel().SetTargets(["/Face/face/smile"])
    shape = UsdSkel.BlendShape.Define(stage, "/Face/face/smile")
    shape.CreateOffsetsAttr().Set(Vt.Vec3fArray([(0, 1, 0)]))
    indices = Vt.IntArray.FromNumpy(np.zeros(count, np.int32))
    if how == "samples":
        shape.CreatePointIndicesAttr().Set(indices, 1.0)
    else:
        shape.CreatePointIndicesAttr().Set(indices)
stage.GetRootLayer().Save()
if how == "usdz":
    assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(path[:-1] + "c"), path)
"""
UNPACK = """
import re, sys
from pxr import Usd
stage = Usd.Stage.Open(sys.argv[1])
attr = stage.GetPrimAtPath("/Face/face/smile").GetAttribute("pointIndices")
value = attr.Get(1.0) if attr.GetNumTimeSamples() else attr.Get()
with open("/proc/self/status") as status:
    peak = re.search(r"VmHWM:\\s+(\\d+) kB", status.read()).group(1)
print(len(value), int(peak) / 1024)
"""


def _make(path: Path, how: str, count: int = COUNT) -> Path:
    subprocess.run([sys.executable, "-c", MAKE, str(path), how, str(count)], check=True,
                   timeout=300)
    return path


def _unpacked(path: Path) -> tuple[int, float]:
    """(elements, peak MB) of plain usd-core reading the shape's pointIndices."""
    out = subprocess.run([sys.executable, "-c", UNPACK, str(path)], capture_output=True,
                         text=True, check=True, timeout=300).stdout.split()
    return int(out[0]), float(out[1])


@pytest.mark.parametrize("how", ["default", "samples", "usdz"])
def test_a_compressed_array_bomb_is_refused_before_unpacking(tmp_path, how):
    bomb = _make(tmp_path / ("bomb.usdz" if how == "usdz" else "bomb.usdc"), how)
    assert bomb.stat().st_size < 200_000  # 80 MB of ints in a few KB
    small = _make(tmp_path / "small.usdc", "default", 1)
    code, err, base_mb = peak_of("inspect", small)
    assert code == 0, err
    count, unpacked_mb = _unpacked(bomb)
    _, plain_mb = _unpacked(small)
    assert count == COUNT and unpacked_mb - plain_mb > 60  # the bomb is real: 80 MB of ints
    code, err, peak_mb = peak_of("inspect", bomb)
    assert code == 2
    line = refused(err)
    assert f"a compressed int array declares {COUNT} elements" in line
    assert ": crate: " in line and "refused before it is unpacked" in line
    assert peak_mb - base_mb < 20, (peak_mb, base_mb)


def test_the_vertices_limit_caps_compressed_arrays_of_a_layer_with_many_points(tmp_path):
    grid = _make(tmp_path / "grid.usdc", "grid", 100_000)  # 299,994 compressed indices
    assert peak_of("inspect", grid)[0] == 0  # within 8 x the 100,000 points it stores
    code, err, _ = peak_of("inspect", grid, "--limit", "vertices=1000")
    assert code == 2 and "more than 8 x the vertices limit (8000" in refused(err)


def test_a_real_face_written_as_usdc_and_usdz_passes_the_prescan(workspace, tmp_path):
    face = read_face(workspace.path("in/mediapipe_face.obj"))
    for suffix in (".usdc", ".usdz"):
        path = tmp_path / f"face{suffix}"
        write_face(path, face)
        again = read_face(path)
        assert again.mesh.vertex_count == face.mesh.vertex_count
