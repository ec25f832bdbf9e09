"""Plain data the whole pipeline passes around: meshes, blendshapes, faces, landmarks.

Everything is a frozen dataclass of numpy arrays, validated once on construction so that the
numerical core can trust shapes, dtypes and finiteness without re-checking.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import AssetError


def _as_points(array, what: str, source: str | None) -> np.ndarray:
    points = np.asarray(array, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise AssetError(f"{what} must be an (N, 3) array, got shape {points.shape}", file=source)
    finite = np.isfinite(points)
    bad = ~finite.all(axis=1) if not finite.all() else None  # (rows only when some are bad)
    if bad is not None:
        first = int(np.flatnonzero(bad)[0])
        raise AssetError(f"{what} has {int(bad.sum())} non-finite rows (first: index {first})",
                         file=source)
    points.setflags(write=False)
    return points


@dataclass(frozen=True)
class Mesh:
    """A polygon mesh whose vertex order is exactly the file's.

    points : (N, 3) float64, scene units.
    face_vertex_counts : (F,) int64, 3 for triangles, 4 for quads, n for n-gons.
    face_vertex_indices : (sum(counts),) int64, polygons one after the other (USD's layout).
    groups : name -> (K,) int64 vertex indices (OBJ objects/materials, glTF primitives); parts of a
        face such as eyes or teeth are chosen by these names in the config.
    """

    points: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    name: str = "mesh"
    groups: dict[str, np.ndarray] = field(default_factory=dict)
    source: str | None = None

    def __post_init__(self):
        object.__setattr__(self, "points", _as_points(self.points, f"mesh '{self.name}' points",
                                                      self.source))
        counts = np.asarray(self.face_vertex_counts, dtype=np.int64).reshape(-1)
        indices = np.asarray(self.face_vertex_indices, dtype=np.int64).reshape(-1)
        if (counts < 3).any():
            raise AssetError(f"mesh '{self.name}' has a face with fewer than 3 vertices",
                             file=self.source, field="faces")
        if counts.sum() != indices.size:
            raise AssetError(f"mesh '{self.name}' face counts sum to {counts.sum()} but there are "
                             f"{indices.size} face indices", file=self.source, field="faces")
        if indices.size and (indices.min() < 0 or indices.max() >= len(self.points)):
            raise AssetError(f"mesh '{self.name}' has a face index outside "
                             f"0..{len(self.points) - 1}",
                             file=self.source, field="faces")
        for array in (counts, indices):
            array.setflags(write=False)
        object.__setattr__(self, "face_vertex_counts", counts)
        object.__setattr__(self, "face_vertex_indices", indices)

    @property
    def vertex_count(self) -> int:
        return len(self.points)

    def triangles(self) -> np.ndarray:
        """(T, 3) int64 fan triangulation of every polygon (the algorithm works on triangles)."""
        return fan_triangulate(self.face_vertex_counts, self.face_vertex_indices)

    def with_points(self, points: np.ndarray) -> Mesh:
        return Mesh(points, self.face_vertex_counts, self.face_vertex_indices, self.name,
                    self.groups, self.source)


def fan_triangulate(counts: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """Split each n-gon into n-2 triangles around its first vertex; vertex order is untouched."""
    counts = np.asarray(counts, dtype=np.int64)
    if counts.size == 0:
        return np.zeros((0, 3), dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    n_tris = counts - 2
    poly_of_tri = np.repeat(np.arange(len(counts)), n_tris)
    k = np.arange(n_tris.sum()) - np.repeat(np.cumsum(n_tris) - n_tris, n_tris)
    first = starts[poly_of_tri]
    return np.stack([indices[first], indices[first + k + 1], indices[first + k + 2]], axis=1)


@dataclass(frozen=True)
class BlendShape:
    """One morph target as per-vertex offsets from the neutral mesh.

    deltas : (N, 3) float64, dense (writers make them sparse where that is smaller).
    metadata : free-form facts carried to the output (FAP number, amplitude, origin).
    """

    name: str
    deltas: np.ndarray
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "deltas", _as_points(self.deltas, f"blendshape '{self.name}'",
                                                      None))

    def moving_vertices(self, threshold: float) -> np.ndarray:
        """(K,) int64 indices of vertices that move further than ``threshold``."""
        return np.flatnonzero(np.linalg.norm(self.deltas, axis=1) > threshold)


@dataclass(frozen=True)
class Landmarks:
    """MPEG-4 feature points on one mesh: FDP id ('2.1') -> vertex index."""

    points: dict[str, int]
    source: str | None = None
    mesh: str | None = None  # the mesh the file says it was made for (its "mesh" key)
    # The detector that placed the points (the file's "detected_by"); None: placed by hand. A
    # clone fits detected points more smoothly (cloning.detected_smoothing), and the file says
    # so, so a run repeated with the file its `landmarks: auto` wrote makes the same bytes.
    detected_by: str | None = None
    # FDPs a person moved or removed (landmarks edit) after the detection (the file's "edited"):
    # hand work that a later detection does not replace unless forced
    edited: tuple[str, ...] = ()

    def position(self, mesh_points: np.ndarray, fdp: str) -> np.ndarray:
        return mesh_points[self.points[fdp]]

    def __contains__(self, fdp: str) -> bool:
        return fdp in self.points


@dataclass(frozen=True)
class FaceAsset:
    """A face as read from disk: its mesh, its blendshapes, and where it came from.

    ``document`` is the adapter's own handle on the file (for example the parsed glTF), so a
    writer can put everything it did not touch back unchanged.
    """

    mesh: Mesh
    blendshapes: tuple[BlendShape, ...] = ()
    path: str | None = None
    format: str | None = None
    document: Any = None
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        n = self.mesh.vertex_count
        names = set()
        for shape in self.blendshapes:
            if shape.deltas.shape[0] != n:
                raise AssetError(f"blendshape '{shape.name}' has {shape.deltas.shape[0]} vertices, "
                                 f"the mesh has {n}", file=self.path, field="blendshapes")
            if shape.name in names:
                raise AssetError(f"blendshape name '{shape.name}' appears twice", file=self.path,
                                 field="blendshapes")
            names.add(shape.name)
        object.__setattr__(self, "blendshapes", tuple(self.blendshapes))


_RANGE = re.compile(r"^(\d+):(\d+)$")


def select_vertices(mesh: Mesh, selectors: str | Sequence[str], *, file: str | None = None,
                    field: str | None = None) -> np.ndarray:
    """(K,) sorted vertex indices of group names and ``START:STOP`` ranges (STOP excluded),
    united: how configs and commands name parts of a mesh (eyes, teeth) in any format."""
    selectors = [selectors] if isinstance(selectors, str) else list(selectors)
    groups, n = mesh.groups, mesh.vertex_count
    chosen = []
    for selector in selectors:
        match = _RANGE.match(selector) if isinstance(selector, str) else None
        if isinstance(selector, str) and selector in groups:
            chosen.append(np.asarray(groups[selector], dtype=np.int64))
        elif match and int(match[1]) < int(match[2]) <= n:
            chosen.append(np.arange(int(match[1]), int(match[2])))
        else:
            raise AssetError(f"{selector!r} is neither a group of the mesh ("
                             f"{', '.join(sorted(groups)) or 'it has none'}) nor a vertex range "
                             f"START:STOP within 0:{n}", file=file, field=field)
    if not chosen:
        raise AssetError("selects no vertices", file=file, field=field)
    return np.unique(np.concatenate(chosen))
