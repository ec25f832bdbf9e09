"""Declared sizes are bounded before anything is allocated, measured (issue 10, family 3).

Each hostile input runs through ``fmc-pipeline inspect`` in a child process that reports its own
peak RSS, beside a baseline child that reads a small valid file of the same format in the same
run: what is compared is the peak *above* that baseline, against what the hostile file
declares. The peak is ``VmHWM`` of /proc/self/status, not ``ru_maxrss``: Linux carries
ru_maxrss over an exec from the forked copy of the parent (pytest's own RSS). No wall-clock
asserts (the machine is shared).
"""

from __future__ import annotations

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

CHILD = """
import re, sys
from fmc_pipeline.cli import main
code = main(sys.argv[1:])
with open("/proc/self/status") as status:
    peak = re.search(r"VmHWM:\\s+(\\d+) kB", status.read()).group(1)
sys.stdout.write(f"\\nPEAK {peak}\\n")
sys.exit(code)
"""
MB = 2**20


def peak_of(*argv: str) -> tuple[int, str, float]:
    """(exit code, stderr, peak RSS in MB) of the CLI run in a fresh child."""
    done = subprocess.run([sys.executable, "-c", CHILD, *map(str, argv)], capture_output=True,
                          text=True, timeout=600)
    assert "PEAK " in done.stdout, done.stderr
    return done.returncode, done.stderr, int(done.stdout.rsplit("PEAK ", 1)[1]) / 1024


def refused(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


# ------------------------------------------------------------ glTF: accessors without bytes

def _gltf(folder: Path, name: str, position: dict, **extra) -> Path:
    """A one-triangle glTF whose POSITION accessor is ``position`` (its bytes are in the .bin)."""
    points = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
    indices = struct.pack("<3H", 0, 1, 2) + b"\0\0"
    (folder / f"{name}.bin").write_bytes(points + indices + points)
    primitive = {"attributes": {"POSITION": 0}, "indices": 1, **extra}
    document = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}], "meshes": [{"primitives": [primitive]}],
        "accessors": [{"componentType": 5126, "type": "VEC3", "min": [0, 0, 0],
                       "max": [1, 1, 0], **position},
                      {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"},
                      {"componentType": 5126, "count": 3, "type": "VEC3"}],
        "bufferViews": [{"buffer": 0, "byteLength": 36}, {"buffer": 0, "byteOffset": 36,
                                                          "byteLength": 6}],
        "buffers": [{"uri": f"{name}.bin", "byteLength": 80}],
    }
    path = folder / f"{name}.gltf"
    path.write_text(json.dumps(document))
    return path


def test_an_accessor_without_bytes_cannot_declare_millions_of_zeros(tmp_path):
    baseline = _gltf(tmp_path, "valid", {"bufferView": 0, "count": 3})
    # POSITION is 10,000,000 zeros the file does not hold (within the vertices budget):
    # decoded as float32 then float64, ~360 MB from a 1 KB file
    hostile = _gltf(tmp_path, "zeros", {"count": 10_000_000})
    code, err, base_mb = peak_of("inspect", baseline)
    assert code == 0, err
    code, err, peak_mb = peak_of("inspect", hostile)
    assert code == 2
    line = refused(err)
    assert "zeros.gltf: accessors[0].count: " in line and "no bufferView" in line
    assert peak_mb - base_mb < 30, (peak_mb, base_mb)  # the zeros would be 240+ MB
    # over the vertex budget it is charged like any vertex count
    code, err, _ = peak_of("inspect", hostile, "--limit", "vertices=1000")
    assert code == 2 and "vertices limit of 1000" in refused(err)


def test_a_morph_target_without_bytes_is_zeros_of_the_meshs_count(tmp_path):
    """What the glTF writer itself makes for a shape that moves nothing: still read."""
    ok = _gltf(tmp_path, "still", {"bufferView": 0, "count": 3}, targets=[{"POSITION": 2}])
    assert peak_of("inspect", ok)[0] == 0
    document = json.loads(ok.read_text())
    document["accessors"][2]["count"] = 5_000_000  # a target must match POSITION's 3
    ok.write_text(json.dumps(document))
    code, err, _ = peak_of("inspect", ok)
    assert code == 2 and "accessors[2].count: " in refused(err) and "needs 3" in err


# ------------------------------------------------------------------- OBJ: streamed, chunked

def _big_obj(path: Path, rows: int, broken_line: int | None = None) -> float:
    """A grid OBJ of ``rows`` x 100 vertices and its quads (tens of MB); ``broken_line`` holds a
    non-numeric coordinate. Returns the file's size in MB."""
    x, y = np.meshgrid(np.arange(100) * 0.01, np.arange(rows) * 0.01)
    vertices = [f"v {a:.6f} {b:.6f} 0.000000" for a, b in zip(x.ravel(), y.ravel())]
    base = (np.arange(rows - 1)[:, None] * 100 + np.arange(99)[None, :]).ravel() + 1
    faces = [f"f {a} {a + 1} {a + 101} {a + 100}" for a in base.tolist()]
    lines = ["# grid", "o grid", *vertices, *faces]
    if broken_line is not None:
        lines[broken_line - 1] = "v 0.5 0.5 zero"
    path.write_text("\n".join(lines) + "\n")
    return path.stat().st_size / MB


def test_an_obj_is_streamed_and_its_early_error_reads_no_further(tmp_path):
    small = tmp_path / "small.obj"
    small.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    code, err, base_mb = peak_of("inspect", small)
    assert code == 0, err
    hostile = tmp_path / "big.obj"
    size_mb = _big_obj(hostile, 4000, broken_line=1835)  # 400k vertices, ~27 MB
    code, err, peak_mb = peak_of("inspect", hostile)
    assert code == 2
    assert "big.obj: line 1835: non-numeric vertex coordinate in '0.5 0.5 zero'" in refused(err)
    # read whole, the file was decoded, split and tokenised: 10+ x its size
    assert peak_mb - base_mb < 0.75 * size_mb, (peak_mb, base_mb, size_mb)


def test_a_large_obj_reads_within_a_small_multiple_of_its_size(tmp_path):
    small = tmp_path / "small.obj"
    small.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    _, _, base_mb = peak_of("inspect", small)
    big = tmp_path / "big.obj"
    size_mb = _big_obj(big, 3000)
    code, err, peak_mb = peak_of("inspect", big)
    assert code == 0, err
    # kept: every statement as a str (the writer's template: ~3 x the file for 28-byte lines)
    # and the parsed numbers (corners, resolved indices); read whole and tokenised it was 23 x
    assert peak_mb - base_mb < 12 * size_mb, (peak_mb, base_mb, size_mb)
    # and the vertex budget is checked while the v lines stream in
    code, err, peak_mb = peak_of("inspect", big, "--limit", "vertices=20000")
    assert code == 2 and "line 20003: more than 20000 vertices" in refused(err)
    assert peak_mb - base_mb < 0.75 * size_mb, (peak_mb, base_mb, size_mb)
