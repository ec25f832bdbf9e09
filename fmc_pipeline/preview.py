"""PNG previews of faces, rendered by the tool itself: a shapes x faces grid and a strip of frames.

:func:`render_grid` lays out the paper's Figs. 6-9: one row per shape (expression or FAP), one
column per face (e.g. the source and its cloned target), each cell that face at weight 1 for that
shape. :func:`render_strip` shows frames of an animation on one face (see
:func:`fmc_pipeline.animate.frame_deltas`).

Rendering (:func:`render_face`, pure numpy): an orthographic front view, +Y up, looking along -Z
at the face (the MPEG-4 neutral frame: the face looks along +Z at the viewer), a z-buffer over
3 x 3 samples per pixel, two-sided smooth shading (interpolated vertex normals) under one light
from the upper left front plus ambient, grey on white, no edges. Each column of the grid (each
strip) keeps one framing for all its cells, fitted to every pose it shows, so cells compare
pixel for pixel: a shape whose deltas are zero renders exactly as the neutral.

matplotlib (only for the layout, the labels and the PNG encoding) is an optional extra,
imported when a PNG is written: ``pip install 'fmc-pipeline[preview]'``.
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import AssetError, FmcError
from .geometry import vertex_normals
from .io.atomic import atomic_write_bytes

SUPERSAMPLE = 3
BACKGROUND = np.array([1.0, 1.0, 1.0])
SURFACE = np.array([0.80, 0.80, 0.82])
EMPTY_CELL = np.array([0.93, 0.93, 0.93])
LIGHT = np.array([-0.35, 0.45, 1.0]) / np.linalg.norm([-0.35, 0.45, 1.0])
AMBIENT, DIFFUSE, SPECULAR, SHININESS = 0.16, 0.74, 0.10, 24.0
MARGIN = 0.06  # of the framed extent, on each side
_DPI = 100
_MAX_SAMPLES = 1 << 22  # candidate (triangle, pixel) pairs rasterised per chunk


# ----------------------------------------------------------------------------- input checks


def _points(value, what: str, n: int | None = None) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != 3 or (n is not None and len(array) != n):
        expected = f"({n}, 3)" if n is not None else "(N, 3)"
        raise AssetError(f"must be an {expected} array, got shape {array.shape}", field=what)
    if not np.isfinite(array).all():
        raise AssetError("has non-finite values", field=what)
    return array


def _triangles(value, n: int, what: str) -> np.ndarray:
    array = np.asarray(value)
    if array.ndim != 2 or array.shape[1] != 3 or not np.issubdtype(array.dtype, np.integer):
        raise AssetError(f"must be a (T, 3) integer array, got shape {array.shape} of "
                         f"{array.dtype}", field=what)
    if array.size and (array.min() < 0 or array.max() >= n):
        raise AssetError(f"has a vertex index outside 0..{n - 1}", field=what)
    return array.astype(np.int64)


# ---------------------------------------------------------------------------------- framing


@dataclass(frozen=True)
class View:
    """An orthographic front view: the square of half-width ``half`` around (cx, cy) in x/y."""

    cx: float
    cy: float
    half: float

    @staticmethod
    def fit(poses: Sequence[np.ndarray]) -> View:
        """The view that shows every pose (each (N, 3)) whole, with a margin."""
        stacked = np.concatenate([np.asarray(p)[:, :2] for p in poses])
        low, high = stacked.min(axis=0), stacked.max(axis=0)
        centre = (low + high) / 2
        half = max(float((high - low).max()) / 2, 1e-12) * (1 + 2 * MARGIN)
        return View(float(centre[0]), float(centre[1]), half)


# -------------------------------------------------------------------------------- rendering


def _rasterise(screen: np.ndarray, depth: np.ndarray, triangles: np.ndarray, size: int
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-buffer: per sample, the nearest triangle (-1 for none) and its barycentrics.

    screen : (N, 2) sample coordinates (x right, y down; sample centres at k + 0.5).
    depth : (N,) larger = nearer the viewer.
    """
    zbuf = np.full(size * size, -np.inf)
    owner = np.full(size * size, -1, dtype=np.int64)
    bary = np.zeros((size * size, 3))
    a, b, c = (screen[triangles[:, k]] for k in range(3))
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    corners = np.stack([a, b, c], axis=1)
    low = np.clip(np.ceil(corners.min(axis=1) - 0.5), 0, size).astype(np.int64)
    high = np.clip(np.floor(corners.max(axis=1) - 0.5), -1, size - 1).astype(np.int64)
    extent = high - low + 1
    keep = np.flatnonzero((np.abs(area) > 1e-12) & (extent > 0).all(axis=1))
    counts = extent[keep, 0] * extent[keep, 1]
    start = 0
    while start < len(keep):
        stop = start + max(1, int(np.searchsorted(np.cumsum(counts[start:]), _MAX_SAMPLES)))
        tris, n = keep[start:stop], counts[start:stop]
        tri = np.repeat(tris, n)
        local = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        width = extent[tri, 0]
        px = low[tri, 0] + local % width
        py = low[tri, 1] + local // width
        sx, sy = px + 0.5, py + 0.5
        ta, tb, tc = a[tri], b[tri], c[tri]
        w0 = (tb[:, 0] - sx) * (tc[:, 1] - sy) - (tb[:, 1] - sy) * (tc[:, 0] - sx)
        w1 = (tc[:, 0] - sx) * (ta[:, 1] - sy) - (tc[:, 1] - sy) * (ta[:, 0] - sx)
        w = np.stack([w0, w1, area[tri] - w0 - w1], axis=1) / area[tri, None]
        inside = (w >= -1e-9).all(axis=1)
        tri, w, pixel = tri[inside], w[inside], (py * size + px)[inside]
        z = (w * depth[triangles[tri]]).sum(axis=1)
        order = np.lexsort((z, pixel))  # by pixel, nearest last
        last = np.r_[pixel[order][1:] != pixel[order][:-1], True]
        best = order[last]
        pixel, z, tri, w = pixel[best], z[best], tri[best], w[best]
        nearer = z > zbuf[pixel]
        pixel = pixel[nearer]
        zbuf[pixel], owner[pixel], bary[pixel] = z[nearer], tri[nearer], w[nearer]
        start = stop
    return owner, bary, area


def render_face(points, triangles, *, size: int = 256, view: View | None = None) -> np.ndarray:
    """(size, size, 3) float RGB in [0, 1] of the mesh (module docstring); ``view`` defaults to
    one fitted to ``points``."""
    points = _points(points, "points")
    triangles = _triangles(triangles, len(points), "triangles")
    if isinstance(size, bool) or not isinstance(size, int) or size < 8:
        raise AssetError(f"must be an integer >= 8, got {size!r}", field="size")
    view = view or View.fit([points])
    samples = size * SUPERSAMPLE
    scale = samples / (2 * view.half)
    screen = np.stack([(points[:, 0] - view.cx) * scale + samples / 2,
                       samples / 2 - (points[:, 1] - view.cy) * scale], axis=1)
    owner, bary, area = _rasterise(screen, points[:, 2], triangles, samples)
    image = np.tile(BACKGROUND, (samples * samples, 1))
    hit = owner >= 0
    if hit.any():
        normals = vertex_normals(points, triangles)
        tri = owner[hit]
        n = (bary[hit, :, None] * normals[triangles[tri]]).sum(axis=1)
        # Screen y points down, so a counter-clockwise (front-facing) triangle has area < 0.
        n[area[tri] > 0] *= -1  # two-sided: a back face is lit as seen from the front
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        diffuse = np.clip(n @ LIGHT, 0, None)
        halfway = (LIGHT + [0, 0, 1]) / np.linalg.norm(LIGHT + [0, 0, 1])
        specular = np.clip(n @ halfway, 0, None) ** SHININESS
        shade = AMBIENT + DIFFUSE * diffuse
        image[hit] = np.clip(SURFACE * shade[:, None] + SPECULAR * specular[:, None], 0, 1)
    image = image.reshape(size, SUPERSAMPLE, size, SUPERSAMPLE, 3).mean(axis=(1, 3))
    return image


# --------------------------------------------------------------------------------- layouts


@dataclass(frozen=True)
class Layout:
    """Pixel geometry of a PNG: its size and where each cell's image sits (top-left corner)."""

    width: int
    height: int
    cell_px: int
    cells: dict[tuple[int, int], tuple[int, int]]

    def cell(self, row: int, column: int) -> tuple[slice, slice]:
        """(rows, columns) slices of a cell's image in the PNG array (row 0 at the top)."""
        top, left = self.cells[row, column]
        return slice(top, top + self.cell_px), slice(left, left + self.cell_px)


def _check_cell(cell_px) -> int:
    if isinstance(cell_px, bool) or not isinstance(cell_px, int) or not 32 <= cell_px <= 2048:
        raise AssetError(f"must be an integer in 32..2048, got {cell_px!r}", field="cell_px")
    return cell_px


def _label_sizes(cell_px: int) -> tuple[int, int, float]:
    """(header height, row-label width) in pixels and the label font size in points."""
    font = float(np.clip(cell_px / 19, 7, 14))
    return max(28, cell_px // 7), max(88, cell_px * 5 // 8), font


def grid_layout(n_faces: int, n_rows: int, cell_px: int = 256) -> Layout:
    """Where :func:`render_grid` puts things: a header row of face labels, a column of shape
    labels on the left, then ``n_rows`` x ``n_faces`` square cells of ``cell_px``."""
    cell_px = _check_cell(cell_px)
    header, label, _ = _label_sizes(cell_px)
    cells = {(r, c): (header + r * cell_px, label + c * cell_px)
             for r in range(n_rows) for c in range(n_faces)}
    return Layout(label + n_faces * cell_px, header + n_rows * cell_px, cell_px, cells)


def strip_layout(n_frames: int, cell_px: int = 256) -> Layout:
    """Where :func:`render_strip` puts things: a title line, a caption line per frame, then
    ``n_frames`` square cells side by side."""
    cell_px = _check_cell(cell_px)
    header, _, _ = _label_sizes(cell_px)
    cells = {(0, c): (2 * header, c * cell_px) for c in range(n_frames)}
    return Layout(n_frames * cell_px, 2 * header + cell_px, cell_px, cells)


# ------------------------------------------------------------------------------ PNG writing


def _matplotlib():
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError:
        raise FmcError("rendering previews needs matplotlib, an optional extra",
                       hint="pip install 'fmc-pipeline[preview]'") from None
    return Figure, FigureCanvasAgg


def _save(layout: Layout, images: dict[tuple[int, int], np.ndarray],
          texts: list[tuple[float, float, str, dict]], path: Path) -> Path:
    """Compose the cell images (placed pixel for pixel, no resampling) and labels; write the
    PNG atomically."""
    figure_class, canvas_class = _matplotlib()
    figure = figure_class(figsize=(layout.width / _DPI, layout.height / _DPI), dpi=_DPI,
                          facecolor="white")
    canvas_class(figure)
    for key, image in images.items():
        top, left = layout.cells[key]
        # figimage's origin is the bottom-left corner of the figure.
        figure.figimage(image, xo=left, yo=layout.height - top - layout.cell_px,
                        origin="upper", resize=False)
    for x, y, text, style in texts:
        figure.text(x / layout.width, 1 - y / layout.height, text, **style)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=_DPI, facecolor="white",
                   metadata={"Software": None})
    path = Path(path)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def _wrap(text: str, width: int) -> str:
    return "\n".join(textwrap.wrap(str(text), width=max(width, 4), break_long_words=True)
                     or [""])


FaceColumn = tuple  # (label, points, triangles, {shape: deltas}[, focus vertex indices])


def face_focus(asset) -> np.ndarray | None:
    """The vertices a view frames: of an asset of several glTF meshes (a whole avatar), the
    mesh the most shapes move (the face: teeth move with the jaw only, a hat with none; the
    larger on a tie, so the skin before a lash following it), not the body, hair or hat around
    it; else None, the whole mesh. A file's meshes are chosen first with ``--mesh``."""
    pieces = getattr(asset.document, "mesh_pieces", None)
    if pieces is None or not asset.blendshapes:
        return None
    meshes = pieces()
    if len(meshes) < 2:
        return None
    largest = [np.linalg.norm(s.deltas, axis=1) for s in asset.blendshapes]
    moved = {name: sum(int(m[v].max() > 0.01 * m.max() > 0) for m in largest)
             for name, v in meshes}
    name, vertices = max(meshes, key=lambda item: (moved[item[0]], len(item[1])))
    return vertices if moved[name] else None


def face_column(label: str, asset) -> FaceColumn:
    """A :func:`render_grid` column of a :class:`~fmc_pipeline.model.FaceAsset`: its neutral,
    triangles and every blendshape's deltas by name (add :func:`face_focus` as a fifth item to
    frame the face of a whole avatar)."""
    return (label, asset.mesh.points, asset.mesh.triangles(),
            {shape.name: shape.deltas for shape in asset.blendshapes})


def render_grid(faces: Sequence[FaceColumn], shape_names: Sequence[str], path: str | Path, *,
                cell_px: int = 256, neutral: bool = False, title: str | None = None) -> Path:
    """Write a PNG grid (module docstring): ``faces`` = [(label, points (N, 3), triangles
    (T, 3), {shape name: deltas (N, 3)}), ...] as columns, ``shape_names`` as rows. A face
    without a shape gets a grey "not in this face" cell. ``neutral=True`` adds a first row
    "neutral". ``title`` goes in the header's left corner. Size: :func:`grid_layout` (with one
    more row for the neutral)."""
    if not faces:
        raise AssetError("needs at least one face", field="faces")
    rows = (["neutral"] if neutral else []) + [str(s) for s in shape_names]
    if not rows:
        raise AssetError("needs at least one shape name (or neutral=True)", field="shape_names")
    layout = grid_layout(len(faces), len(rows), cell_px)
    header, label_width, font = _label_sizes(layout.cell_px)
    images: dict[tuple[int, int], np.ndarray] = {}
    texts: list[tuple[float, float, str, dict]] = []
    for column, face in enumerate(faces):
        if not (isinstance(face, Sequence) and len(face) in (4, 5)):
            raise AssetError("each face is (label, points, triangles, {shape: deltas}[, focus])",
                             field=f"faces[{column}]")
        label, points, triangles, shapes = face[:4]
        focus = face[4] if len(face) == 5 else None
        points = _points(points, f"faces[{column}].points")
        triangles = _triangles(triangles, len(points), f"faces[{column}].triangles")
        poses: dict[str, np.ndarray] = {}
        for name in rows:
            if neutral and name == "neutral" and name not in shapes:
                poses[name] = points
            elif name in shapes:
                poses[name] = points + _points(shapes[name], f"faces[{column}].{name}",
                                               len(points))
        view = View.fit([pose if focus is None else pose[focus]
                         for pose in (points, *poses.values())])
        for row, name in enumerate(rows):
            if name in poses:
                images[row, column] = render_face(poses[name], triangles, size=layout.cell_px,
                                                  view=view)
            else:
                images[row, column] = np.tile(EMPTY_CELL, (layout.cell_px, layout.cell_px, 1))
                top, left = layout.cells[row, column]
                texts.append((left + layout.cell_px / 2, top + layout.cell_px / 2,
                              "not in this face", {"ha": "center", "va": "center",
                                                   "fontsize": font * 0.85, "color": "0.45"}))
        top, left = layout.cells[0, column]
        texts.append((left + layout.cell_px / 2, header / 2, _wrap(label, 40),
                      {"ha": "center", "va": "center", "fontsize": font, "weight": "bold"}))
    characters = int(label_width / (font * _DPI / 72 * 0.6))
    for row, name in enumerate(rows):
        top, _ = layout.cells[row, 0]
        texts.append((label_width - 8, top + layout.cell_px / 2, _wrap(name, characters),
                      {"ha": "right", "va": "center", "fontsize": font}))
    if title:
        texts.append((8, header / 2, _wrap(title, characters),
                      {"ha": "left", "va": "center", "fontsize": font * 0.85, "color": "0.3"}))
    return _save(layout, images, texts, Path(path))


def render_strip(label: str, points, triangles, frames: Sequence[tuple[str, np.ndarray]],
                 path: str | Path, *, cell_px: int = 256, focus: np.ndarray | None = None
                 ) -> Path:
    """Write a PNG strip: ``label`` on top, then one cell per (title, deltas (N, 3)) of
    ``frames``, all framed alike (on the vertices ``focus``, default all). Size:
    :func:`strip_layout`."""
    points = _points(points, "points")
    triangles = _triangles(triangles, len(points), "triangles")
    if not frames:
        raise AssetError("needs at least one frame", field="frames")
    poses = [points + _points(deltas, f"frames[{k}]", len(points))
             for k, (_, deltas) in enumerate(frames)]
    layout = strip_layout(len(frames), cell_px)
    header, _, font = _label_sizes(layout.cell_px)
    view = View.fit([pose if focus is None else pose[focus] for pose in (points, *poses)])
    images = {(0, k): render_face(pose, triangles, size=layout.cell_px, view=view)
              for k, pose in enumerate(poses)}
    characters = int(layout.cell_px / (font * _DPI / 72 * 0.6))
    texts = [(layout.width / 2, header / 2, _wrap(label, 120),
              {"ha": "center", "va": "center", "fontsize": font, "weight": "bold"})]
    texts += [(k * layout.cell_px + layout.cell_px / 2, 1.5 * header,
               _wrap(title, characters).split("\n")[0],
               {"ha": "center", "va": "center", "fontsize": font * 0.9})
              for k, (title, _) in enumerate(frames)]
    return _save(layout, images, texts, Path(path))
