"""Eye and inner-lip contours from the feature points (paper, section 5.1).

The contours pair the eye and mouth openings of both faces in the second RBF fit, and they tell
upper lip from lower lip (and upper lid from lower lid) so that the projection never glues the
two sides of an opening together (FINDINGS.md, pitfall 4).

Where an opening is a hole in the mesh, its boundary loop *is* the contour, and we follow it
exactly. Otherwise (lips or lids connected, as on the MediaPipe face, or feature points that sit
off the hole's edge, as on ICT) the contour is a walk on the mesh graph through the feature
points, with a warning: by default the shortest edge path (geodesic), which comes out alike on
two meshes of the same surface; or the paper's greedy walk, whose step-by-step choices differ
from mesh to mesh (measured: docs/decisions/002-contours.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import dijkstra

from ..errors import CloningError

# Eye contours (section 5.1): right eye 3.2 > 3.8 > 3.4 > 3.12 > 3.2, left eye
# 3.1 > 3.7 > 3.3 > 3.11 > 3.1. Here each opening is two paths between its corners (where the
# upper lid meets the lower), and every opening runs from its -X corner to its +X corner, like the
# mouth from 2.5 to 2.4 (+X is the face's own left).
EYES = {
    "eye_right": {"upper": "3.2", "lower": "3.4", "corners": ("3.12", "3.8")},
    "eye_left": {"upper": "3.1", "lower": "3.3", "corners": ("3.11", "3.7")},
}
# Inner lips: from the right corner 2.5 to the left corner 2.4, through 2.2 (upper) / 2.3 (lower).
MOUTH = {"upper": "2.2", "lower": "2.3", "corners": ("2.5", "2.4")}
OPENINGS = {"mouth": MOUTH, **EYES}


@dataclass(frozen=True)
class Opening:
    """One opening of the face: two vertex paths from corner a to corner b.

    upper, lower : (k,) int64 vertex indices, both starting at corners[0] and ending at corners[1].
    slit : True when the opening is a hole in the mesh (a boundary loop), False when closed.
    """

    name: str
    upper: np.ndarray
    lower: np.ndarray
    slit: bool

    @property
    def vertices(self) -> np.ndarray:
        return np.unique(np.concatenate([self.upper, self.lower]))


class MeshGraph:
    """Vertex adjacency of a triangle mesh, with its boundary edges."""

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        self.points = points
        self.scale = float(np.ptp(points, axis=0).max()) if len(points) else 1.0
        edges = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
        edges = np.sort(edges, axis=1)
        n = len(points)
        # One int64 key per edge: a 1-D unique is ~10x faster than np.unique(axis=0) on rows.
        keys, counts = np.unique(edges[:, 0] * n + edges[:, 1], return_counts=True)
        unique = np.stack([keys // n, keys % n], axis=1)
        self.edges = unique
        self.boundary_edges = unique[counts == 1]
        lengths = np.linalg.norm(points[unique[:, 0]] - points[unique[:, 1]], axis=1)
        graph = scipy.sparse.coo_matrix((lengths, (unique[:, 0], unique[:, 1])), shape=(n, n))
        self.weighted = (graph + graph.T).tocsr()

    def neighbours(self, vertex: int) -> np.ndarray:
        """The vertices sharing an edge with ``vertex`` (a view into the sparse graph: building a
        list of arrays for every vertex cost more than all the walks)."""
        start, end = self.weighted.indptr[vertex], self.weighted.indptr[vertex + 1]
        return self.weighted.indices[start:end]

    def boundary_loop_through(self, vertices: list[int]) -> np.ndarray | None:
        """The boundary loop (ordered vertex cycle) that contains every vertex given, if any."""
        if len(self.boundary_edges) == 0:
            return None
        n = len(self.points)
        b = self.boundary_edges
        adjacency = scipy.sparse.coo_matrix((np.ones(len(b)), (b[:, 0], b[:, 1])), shape=(n, n))
        adjacency = (adjacency + adjacency.T).tocsr()
        start = vertices[0]
        if adjacency.indptr[start + 1] - adjacency.indptr[start] != 2:
            return None  # not on a boundary, or on a non-manifold boundary vertex
        loop = [start]
        previous, current = -1, start
        while True:
            candidates = adjacency.indices[adjacency.indptr[current]:adjacency.indptr[current + 1]]
            if len(candidates) != 2:
                return None
            following = candidates[0] if candidates[0] != previous else candidates[1]
            if following == start:
                break
            loop.append(int(following))
            previous, current = current, following
            if len(loop) > n:
                return None
        loop = np.array(loop)
        return loop if np.isin(vertices, loop).all() else None

    def greedy_walk(self, start: int, goal: int, forbidden: set[int] = frozenset()) -> np.ndarray:
        """The paper's walk: step to the neighbour nearest to the goal until the goal is reached.

        Distances are measured in the xy plane (the face looks along +Z, section 5.1), so the walk
        runs along the opening instead of diving behind the lips. If the walk gets stuck (every
        neighbour is visited, forbidden or farther than the current vertex), the shortest edge
        path to the goal is used for the rest of the way.
        """
        goal_xy = self.points[goal, :2]
        path = [start]
        visited = {start}
        current = start
        while current != goal:
            candidates = [int(v) for v in self.neighbours(current)
                          if v not in visited and (v not in forbidden or v == goal)]
            if not candidates:
                return np.concatenate([np.array(path[:-1], dtype=np.int64),
                                       self.shortest_path(current, goal, forbidden)])
            distances = np.linalg.norm(self.points[candidates, :2] - goal_xy, axis=1)
            # Near-ties go to the lowest index, so round-off (a face and a copy of it moved to
            # another frame) never changes the path.
            tied = distances <= distances.min() * (1 + 1e-9) + 1e-12 * self.scale
            best = min(c for c, t in zip(candidates, tied) if t)
            if distances.min() >= np.linalg.norm(self.points[current, :2] - goal_xy):
                return np.concatenate([np.array(path[:-1], dtype=np.int64),
                                       self.shortest_path(current, goal, forbidden)])
            path.append(best)
            visited.add(best)
            current = best
        return np.array(path, dtype=np.int64)

    def shortest_path(self, start: int, goal: int, forbidden: set[int] = frozenset()) -> np.ndarray:
        graph = self.weighted
        if forbidden:
            keep = np.ones(len(self.points))
            keep[[v for v in forbidden if v not in (start, goal)]] = 0
            graph = scipy.sparse.diags(keep) @ graph @ scipy.sparse.diags(keep)
        _, predecessors = dijkstra(graph, indices=start, return_predecessors=True)
        if predecessors[goal] < 0 and goal != start:
            raise CloningError(f"vertices {start} and {goal} are not connected on the mesh")
        path = [goal]
        while path[-1] != start:
            path.append(int(predecessors[path[-1]]))
        return np.array(path[::-1], dtype=np.int64)


def _split_loop(loop: np.ndarray, a: int, b: int, through: int) -> tuple[np.ndarray, np.ndarray]:
    """Split a closed loop at a and b: (the arc from a to b through ``through``, the other)."""
    loop = np.roll(loop, -int(np.flatnonzero(loop == a)[0]))
    ib = int(np.flatnonzero(loop == b)[0])
    first = loop[:ib + 1]
    second = np.concatenate([[a], loop[ib:][::-1]])
    return (first, second) if through in first else (second, first)


def find_opening(graph: MeshGraph, name: str, landmarks: dict[str, int],
                 method: str = "geodesic") -> Opening:
    """Upper and lower contour of one opening (mouth, eye_left, eye_right)."""
    spec = OPENINGS[name]
    a, b = (landmarks[c] for c in spec["corners"])
    upper_mid, lower_mid = landmarks[spec["upper"]], landmarks[spec["lower"]]
    loop = graph.boundary_loop_through([a, b, upper_mid, lower_mid])
    if loop is not None:
        upper, lower = _split_loop(loop, a, b, upper_mid)
        if lower_mid in lower:
            return Opening(name, upper, lower, slit=True)
    walk = graph.greedy_walk if method == "greedy" else graph.shortest_path
    upper = np.concatenate([walk(a, upper_mid), walk(upper_mid, b)[1:]])
    inner = set(upper[1:-1].tolist())
    lower = np.concatenate([walk(a, lower_mid, inner), walk(lower_mid, b, inner)[1:]])
    return Opening(name, upper, lower, slit=False)


def find_openings(graph: MeshGraph, landmarks: dict[str, int], warnings: list[str],
                  label: str, method: str = "geodesic") -> dict[str, Opening]:
    """All three openings of a face; warns for each one the mesh keeps closed."""
    openings = {}
    for name in OPENINGS:
        opening = find_opening(graph, name, landmarks, method)
        if not opening.slit:
            what = "lips" if name == "mouth" else f"{name.replace('_', ' ')} lids"
            walk = "the paper's greedy walk" if method == "greedy" else "the shortest edge path"
            warnings.append(f"{label}: no mesh boundary runs through the feature points of the "
                            f"{what} (closed in the mesh, or the points sit off the hole's "
                            f"edge); the contour is {walk} through them")
        openings[name] = opening
    return openings
