"""The editor's state, without a web page: which FDP sits on which vertex, and what a click,
an undo or a mirror does to it.

The page (:mod:`.page`) only turns browser events into calls here and draws the result, so every
editing rule is testable without a browser. Frame: the pipeline's face frame (+Y up, the face
looks along +Z, its own left is +X; MPEG-4 section D).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree
from trimesh.ray.ray_pyembree import RayMeshIntersector

from ...cloning.contours import OPENINGS, MeshGraph, find_opening
from ...errors import ConfigError, FmcError, LandmarkError
from ...io.atomic import same_file
from ...model import Landmarks
from ...mpeg4.fdps import FDP_IDS, FDPS, FMC_CANDIDATES, standard_order
from ..checks import PAIRS, check_landmarks, face_frame
from ..io import validate_landmarks, write_landmarks

MIRROR_TOLERANCE_EDGES = 3.0
"""A mirrored point must have a vertex within this many median edge lengths of its mirror
image; farther means the mesh is not symmetric there, and the mirror is refused."""


@dataclass(frozen=True)
class Finding:
    """One problem with the points, as the page lists it (the shape of the checks' findings)."""

    severity: str  # "error" | "warning"
    fdps: tuple[str, ...]
    message: str


MIRROR_PAIRS: dict[str, str] = {**dict(PAIRS), **{right: left for left, right in PAIRS}}
"""Left/right counterparts (the checks' table), both ways."""


def _basic_findings(landmarks: Landmarks, vertex_count: int) -> list[Finding]:
    """The checks every run makes (indices in range, one vertex per FDP, required FDPs there)."""
    try:
        validate_landmarks(landmarks, vertex_count, mesh_label="face")
    except LandmarkError as error:
        words = {word.strip(",;:()") for word in error.bare_message.split()}
        named = tuple(f for f in FDP_IDS if f in words)
        return [Finding("error", named, error.bare_message)]
    return []


def run_checks(points: np.ndarray, triangles: np.ndarray, landmarks: Landmarks, *,
               mesh_name: str | None, file_mesh_name: str | None) -> list[Finding]:
    """Every check ``landmarks check`` makes, on the points as they are now (the one place the
    editor calls the checks). The session keeps every index in range, as they require."""
    geometric = check_landmarks(points, triangles, dict(landmarks.points), mesh_name=mesh_name,
                                file_mesh_name=file_mesh_name)
    return _basic_findings(landmarks, len(points)) + [
        Finding(f.severity, tuple(f.fdps), f.message) for f in geometric]


class EditSession:
    """The points being edited on one mesh, with an undo history and the file they save to.

    points : (N, 3) float64 vertex positions, triangles : (T, 3) int64, both of the face as read.
    """

    def __init__(self, points: np.ndarray, triangles: np.ndarray, landmarks: dict[str, int], *,
                 output: Path, protected: list[Path], mesh_name: str | None = None,
                 file_mesh_name: str | None = None, comment: str | None = None,
                 detected_by: str | None = None, edited: tuple[str, ...] = (),
                 checks: Callable[..., list[Finding]] = run_checks):
        self.points = np.asarray(points, dtype=np.float64)
        self.triangles = np.asarray(triangles, dtype=np.int64)
        self.landmarks = {f: int(landmarks[f]) for f in standard_order(landmarks)}
        self.output = Path(output)
        self.protected = list(protected)
        self.mesh_name = mesh_name
        self.file_mesh_name = file_mesh_name
        self.comment = comment
        self.detected_by = detected_by  # kept from the file, or set by the detect button
        # the detection's points a person moved or removed here (the file's "edited")
        self.edited = set(edited)
        self._checks = checks
        # (points, detected_by, edited) before each step: undoing a detection unmarks the file
        self._history: list[tuple[dict[str, int], str | None, set[str]]] = []
        self.saved = dict(self.landmarks)
        self._refuse_protected(self.output)
        mesh = trimesh.Trimesh(self.points, self.triangles, process=False)
        self._rays = RayMeshIntersector(mesh)
        self._tree = cKDTree(self.points)
        # Unit vertex normals, to lift markers and contours off the surface so it never hides them.
        self.normals = np.asarray(mesh.vertex_normals, dtype=np.float64)
        edges = mesh.edges_unique_length
        self.edge_length = float(np.median(edges)) if len(edges) else 1.0
        self._graph: MeshGraph | None = None
        self._openings: dict[tuple, object] = {}  # (name, its four vertices) -> Opening or error

    # -- what the page shows ------------------------------------------------------------------
    @property
    def fdps(self) -> tuple[str, ...]:
        """The FDPs the list shows: every one the fit can use, then any other the file holds."""
        return standard_order(set(FMC_CANDIDATES) | set(self.landmarks))

    @property
    def dirty(self) -> bool:
        return self.landmarks != self.saved

    def findings(self) -> list[Finding]:
        return self._checks(self.points, self.triangles,
                            Landmarks(points=dict(self.landmarks), source=str(self.output)),
                            mesh_name=self.mesh_name, file_mesh_name=self.file_mesh_name)

    def state(self, fdp: str, findings: list[Finding]) -> str:
        """"failing" (named by a check), "placed" or "missing"."""
        if fdp in self.landmarks and any(fdp in f.fdps for f in findings):
            return "failing"
        if fdp in self.landmarks:
            return "placed"
        return "failing" if any(fdp in f.fdps for f in findings) else "missing"

    # -- editing ------------------------------------------------------------------------------
    def pick(self, origin, direction) -> int | None:
        """The vertex under a click: the first triangle the view ray hits, then the corner of it
        nearest the hit point (the file stores vertices, not surface points). None on a miss."""
        origin = np.asarray(origin, dtype=np.float64).reshape(1, 3)
        direction = np.asarray(direction, dtype=np.float64).reshape(1, 3)
        locations, _, triangles = self._rays.intersects_location(origin, direction,
                                                                 multiple_hits=True)
        if len(triangles) == 0:
            return None
        nearest = int(np.argmin(np.linalg.norm(locations - origin, axis=1)))
        corners = self.triangles[triangles[nearest]]
        gaps = np.linalg.norm(self.points[corners] - locations[nearest], axis=1)
        return int(corners[int(np.argmin(gaps))])

    def place(self, fdp: str, vertex: int) -> None:
        if fdp not in FDPS:
            raise LandmarkError(f"unknown FDP id {fdp!r}")
        if not 0 <= vertex < len(self.points):
            raise LandmarkError(f"vertex {vertex} is outside the mesh's {len(self.points)} "
                                f"vertices")
        if self.landmarks.get(fdp) == vertex:
            return
        self._remember(fdp)
        self.landmarks[fdp] = int(vertex)
        self.landmarks = {f: self.landmarks[f] for f in standard_order(self.landmarks)}

    def remove(self, fdp: str) -> None:
        if fdp in self.landmarks:
            self._remember(fdp)
            del self.landmarks[fdp]

    def _remember(self, fdp: str) -> None:
        """Before a hand edit of ``fdp``: the undo step, and on a detection the mark that a
        person changed it (so a later detection does not replace the work unasked)."""
        self._history.append((dict(self.landmarks), self.detected_by, set(self.edited)))
        if self.detected_by is not None:
            self.edited.add(fdp)

    def replace_all(self, landmarks: dict[str, int], detected_by: str | None = None) -> None:
        """Take a whole proposal (the detector's, which names itself in ``detected_by``) as one
        undoable step."""
        self._history.append((dict(self.landmarks), self.detected_by, set(self.edited)))
        self.landmarks = {f: int(landmarks[f]) for f in standard_order(landmarks)}
        if detected_by is not None:
            self.detected_by, self.edited = detected_by, set()

    def undo(self) -> bool:
        if not self._history:
            return False
        self.landmarks, self.detected_by, self.edited = self._history.pop()
        return True

    def mirror_image(self, vertex: int) -> np.ndarray:
        """Where ``vertex`` lands reflected across the face's symmetry plane. With left/right
        pairs placed, the plane through their midpoints normal to their mean left-minus-right
        direction (exact on a symmetric face, and it turns with a turned head); else the plane
        the checks measure left and right from."""
        pairs = [(self.landmarks[a], self.landmarks[b]) for a, b in PAIRS
                 if a in self.landmarks and b in self.landmarks]
        if pairs:
            left, right = self.points[[a for a, _ in pairs]], self.points[[b for _, b in pairs]]
            normal = (left - right).sum(axis=0)
            normal /= np.linalg.norm(normal)
            origin = ((left + right) / 2).mean(axis=0)
        else:
            frame = face_frame(self.points, self.triangles, self.landmarks, normals=self.normals)
            normal, origin = frame.left, frame.origin
        return self.points[vertex] - 2 * ((self.points[vertex] - origin) @ normal) * normal

    def mirror(self, fdp: str) -> tuple[str, int]:
        """Place ``fdp``'s counterpart on the vertex nearest to ``fdp``'s mirror image."""
        if fdp not in MIRROR_PAIRS:
            raise LandmarkError(f"{fdp} ({FDPS[fdp].description}) has no other side to mirror to")
        if fdp not in self.landmarks:
            raise LandmarkError(f"{fdp} is not placed yet: place it, then mirror it")
        gap, vertex = self._tree.query(self.mirror_image(self.landmarks[fdp]))
        if gap > MIRROR_TOLERANCE_EDGES * self.edge_length:
            raise LandmarkError(f"the mesh is not symmetric at {fdp}: the nearest vertex to its "
                                f"mirror image is {gap / self.edge_length:.1f} edge lengths away "
                                f"(at most {MIRROR_TOLERANCE_EDGES:g}); place "
                                f"{MIRROR_PAIRS[fdp]} by hand")
        counterpart = MIRROR_PAIRS[fdp]
        self.place(counterpart, int(vertex))
        return counterpart, int(vertex)

    def lifted(self, vertices) -> np.ndarray:
        """Positions of ``vertices`` moved half an edge length off the surface along the normal
        (what the page draws: the vertex itself stays what the file stores)."""
        vertices = np.asarray(vertices, dtype=np.int64)
        return self.points[vertices] + 0.5 * self.edge_length * self.normals[vertices]

    # -- contours -----------------------------------------------------------------------------
    def contours(self) -> tuple[dict[str, np.ndarray], list[str]]:
        """The paths the cloning stage walks between the points (cloning/contours.py), as
        name -> (k, 3) positions per path, and a line per opening that cannot be walked yet."""
        if self._graph is None:
            self._graph = MeshGraph(self.points, self.triangles)
        paths, notes = {}, []
        for name, spec in OPENINGS.items():
            needed = (spec["upper"], spec["lower"], *spec["corners"])
            missing = [f for f in needed if f not in self.landmarks]
            if missing:
                notes.append(f"{name}: place {', '.join(missing)} to see its contour")
                continue
            key = (name, *(self.landmarks[f] for f in needed))
            if key not in self._openings:  # a walk costs ~0.2 s on a 12k-vertex face
                try:
                    self._openings[key] = find_opening(self._graph, name, self.landmarks)
                except FmcError as error:
                    self._openings[key] = error
            opening = self._openings[key]
            if isinstance(opening, FmcError):
                notes.append(f"{name}: {opening.bare_message}")
                continue
            paths[f"{name}.upper"] = self.lifted(opening.upper)
            paths[f"{name}.lower"] = self.lifted(opening.lower)
            if not opening.slit:
                notes.append(f"{name}: no mesh boundary runs through its points; the cloning "
                             f"stage walks the shortest edge path")
        return paths, notes

    # -- saving -------------------------------------------------------------------------------
    def _refuse_protected(self, path: Path) -> None:
        for item in self.protected:
            if same_file(path, item) or path.resolve() == item.resolve():
                raise ConfigError(f"would overwrite the mesh file {item}; save the landmarks "
                                  f"to a .json file", file=str(path), field="-o")
        if path.suffix.lower() != ".json":
            raise ConfigError("landmarks are saved as .json", file=str(path), field="-o")

    def save(self) -> Path:
        """Write the file atomically (a temp file renamed over it: never a half file)."""
        self._refuse_protected(self.output)
        write_landmarks(self.output, Landmarks(points=dict(self.landmarks),
                                               source=str(self.output),
                                               detected_by=self.detected_by,
                                               edited=tuple(standard_order(self.edited))),
                        mesh=self.mesh_name or self.file_mesh_name, comment=self.comment)
        self.saved = dict(self.landmarks)
        return self.output


def file_mesh_name(path: Path) -> tuple[str | None, str | None]:
    """The ``mesh`` and ``comment`` fields of a landmarks file load_landmarks has accepted."""
    document = json.loads(Path(path).read_text("utf-8"))
    return document.get("mesh"), document.get("comment")
