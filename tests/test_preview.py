"""PNG previews: files of the promised size, pixels that follow the deltas, a front view with
+Y up and +X on the right, a real z-buffer, and a clear error without matplotlib."""

from __future__ import annotations

import struct
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

from fmc_pipeline.errors import AssetError, FmcError
from fmc_pipeline.io import read_face
from fmc_pipeline.preview import (
    BACKGROUND,
    View,
    grid_layout,
    render_face,
    render_grid,
    render_strip,
    strip_layout,
)

SAMPLE = Path(__file__).resolve().parents[1] / "configs" / "sample"


def read_png(path: Path) -> np.ndarray:
    """(H, W, C) uint8 pixels; the container is checked by hand first (signature, every
    chunk's CRC, IHDR size and an IEND), then matplotlib decodes the pixels."""
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    offset, kinds = 8, []
    while offset < len(data):
        length, kind = struct.unpack_from(">I4s", data, offset)
        body = data[offset + 8:offset + 8 + length]
        assert zlib.crc32(kind + body) == struct.unpack_from(">I", data, offset + 8 + length)[0]
        if kind == b"IHDR":
            width, height = struct.unpack(">II", body[:8])
        kinds.append(kind)
        offset += 12 + length
    assert kinds[0] == b"IHDR" and kinds[-1] == b"IEND" and b"IDAT" in kinds
    import matplotlib.image

    pixels = np.round(matplotlib.image.imread(path) * 255).astype(np.uint8)
    assert pixels.shape[:2] == (height, width)
    return pixels


@pytest.fixture(scope="module")
def mask():
    face = read_face(SAMPLE / "mediapipe_face.obj").mesh
    points, triangles = face.points, face.triangles()
    smile = np.zeros_like(points)
    lower = points[:, 1] < -2
    smile[lower, 1] = 0.8 * np.abs(points[lower, 0]) / 7  # the corners go up
    jaw = np.zeros_like(points)
    jaw[points[:, 1] < -4, 1] = -1.5
    return points, triangles, {"zero": np.zeros_like(points), "smile": smile, "jaw": jaw}


def test_grid_png_has_the_layout_size_and_pixels_follow_the_deltas(mask, tmp_path):
    points, triangles, shapes = mask
    small = points * 0.01 + [5, 5, 5]  # another size and place: framed on its own
    faces = [("source", points, triangles, shapes),
             ("target", small, triangles, {k: v * 0.01 for k, v in shapes.items()})]
    path = render_grid(faces, ["zero", "smile", "jaw"], tmp_path / "grid.png", cell_px=96,
                       neutral=True, title="test")
    assert path == tmp_path / "grid.png"
    layout = grid_layout(2, 4, 96)
    image = read_png(path)
    assert image.shape[:2] == (layout.height, layout.width)
    for column in (0, 1):
        neutral, zero, smile, jaw = (image[layout.cell(row, column)][..., :3] for row in range(4))
        assert (neutral != 255).any(axis=2).mean() > 0.3  # a face fills the cell
        np.testing.assert_array_equal(zero, neutral)
        assert (np.abs(smile.astype(int) - neutral).max(axis=2) > 8).sum() > 30
        assert (np.abs(jaw.astype(int) - neutral).max(axis=2) > 8).sum() > 30
    # Both columns are framed alike relative to their own face: the cells match closely.
    assert np.abs(image[layout.cell(2, 0)].astype(int) - image[layout.cell(2, 1)]).mean() < 2
    assert [p.name for p in tmp_path.iterdir()] == ["grid.png"]  # no temp file left


def test_a_face_without_a_shape_gets_an_empty_cell(mask, tmp_path):
    points, triangles, shapes = mask
    faces = [("a", points, triangles, shapes), ("b", points, triangles, {})]
    path = render_grid(faces, ["smile"], tmp_path / "g.png", cell_px=64)
    image = read_png(path)
    layout = grid_layout(2, 1, 64)
    cell = image[layout.cell(0, 1)][..., :3]
    grey = np.round(0.93 * 255)
    assert (np.abs(cell.astype(int) - grey) <= 1).mean() > 0.8  # the label covers the rest


def test_strip_png_size_and_frames(mask, tmp_path):
    points, triangles, shapes = mask
    frames = [("rest", shapes["zero"]), ("jaw", shapes["jaw"]), ("rest again", shapes["zero"])]
    path = render_strip("a strip", points, triangles, frames, tmp_path / "strip.png",
                        cell_px=80)
    layout = strip_layout(3, 80)
    image = read_png(path)
    assert image.shape[:2] == (layout.height, layout.width)
    first, moved, last = (image[layout.cell(0, k)] for k in range(3))
    np.testing.assert_array_equal(first, last)
    assert (np.abs(moved.astype(int) - first).max(axis=2) > 8).sum() > 30


def quad(z: float, normal_sign: int = 1, tilt: float = 0.0):
    """A unit square at depth z (tilted about Y by ``tilt`` rad), wound to face +Z or -Z."""
    c, s = np.cos(tilt), np.sin(tilt)
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    points = np.stack([corners[:, 0] * c, corners[:, 1], z - corners[:, 0] * s], axis=1)
    tris = np.array([[0, 1, 2], [0, 2, 3]]) if normal_sign > 0 else np.array([[0, 2, 1],
                                                                            [0, 3, 2]])
    return points, tris


def test_front_view_orientation_is_plus_y_up_plus_x_right():
    # A triangle in the upper right quadrant (x > 0, y > 0) of a square view.
    points = np.array([[0.2, 0.2, 0], [0.9, 0.2, 0], [0.9, 0.9, 0]], float)
    image = render_face(points, np.array([[0, 1, 2]]), size=64, view=View(0, 0, 1))
    drawn = (image != BACKGROUND).any(axis=2)
    rows, columns = np.nonzero(drawn)
    assert rows.max() < 32 and columns.min() >= 32  # top half (row 0 is the top), right half


def test_shading_is_two_sided_and_front_lit():
    front = render_face(*quad(0, +1), size=32, view=View(0, 0, 1.2))
    back = render_face(*quad(0, -1), size=32, view=View(0, 0, 1.2))
    centre = (slice(12, 20), slice(12, 20))
    np.testing.assert_allclose(front[centre], back[centre])  # the same flat square both ways
    assert 0.4 < front[centre].mean() < 0.99  # lit grey, not black, not background
    turned = render_face(*quad(0, +1, tilt=1.2), size=32, view=View(0, 0, 1.2))
    assert turned[16, 14:18].mean() < front[16, 14:18].mean()  # facing away from the light


def test_z_buffer_keeps_the_nearest_surface_whatever_the_triangle_order():
    near, near_tris = quad(1.0, +1, tilt=1.0)  # tilted, darker, in front
    far, far_tris = quad(-1.0, +1)  # facing the light, brighter, behind
    points = np.vstack([near, far])
    tris = np.vstack([near_tris, far_tris + 4])
    view = View(0, 0, 1.5)
    a = render_face(points, tris, size=48, view=view)
    b = render_face(points, tris[::-1], size=48, view=view)
    np.testing.assert_array_equal(a, b)
    only_near = render_face(near, near_tris, size=48, view=view)
    np.testing.assert_allclose(a[24, 22:26], only_near[24, 22:26])


def test_missing_matplotlib_is_a_clear_error(mask, tmp_path, monkeypatch):
    points, triangles, shapes = mask
    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)  # import now raises
    with pytest.raises(FmcError, match="rendering previews needs matplotlib") as caught:
        render_strip("x", points, triangles, [("a", shapes["zero"])], tmp_path / "s.png")
    assert caught.value.hint == "pip install 'fmc-pipeline[preview]'"
    assert not list(tmp_path.iterdir())


def test_bad_inputs_name_what_is_wrong(mask, tmp_path):
    points, triangles, shapes = mask
    with pytest.raises(AssetError, match=r"faces\[0\]\.smile: must be an \(468, 3\) array"):
        render_grid([("a", points, triangles, {"smile": shapes["smile"][:10]})], ["smile"],
                    tmp_path / "g.png")
    with pytest.raises(AssetError, match=r"faces\[0\]\.triangles: has a vertex index outside"):
        render_grid([("a", points, triangles + 1000, {})], ["x"], tmp_path / "g.png")
    with pytest.raises(AssetError, match="cell_px: must be an integer in 32..2048"):
        render_grid([("a", points, triangles, {})], ["x"], tmp_path / "g.png", cell_px=8)
    with pytest.raises(AssetError, match="frames: needs at least one frame"):
        render_strip("x", points, triangles, [], tmp_path / "s.png")
    with pytest.raises(AssetError, match="faces: needs at least one face"):
        render_grid([], ["x"], tmp_path / "g.png")
    assert not list(tmp_path.iterdir())


def test_face_column_of_an_asset(tmp_path):
    from fmc_pipeline.preview import face_column

    asset = read_face(SAMPLE / "mediapipe_face.obj")
    label, points, triangles, shapes = face_column("MediaPipe", asset)
    assert label == "MediaPipe" and shapes == {} and triangles.shape == (898, 3)
    path = render_grid([(label, points, triangles, shapes)], [], tmp_path / "n.png",
                       cell_px=48, neutral=True)
    assert read_png(path).shape[:2] == (grid_layout(1, 1, 48).height,
                                        grid_layout(1, 1, 48).width)
