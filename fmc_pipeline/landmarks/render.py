"""Grey shaded views of a mesh by ray casting, and the same rays back from pixels to the mesh.

Why not fmc_pipeline/preview.py's z-buffer: it renders a 12.5k-vertex face at 256 px in about
3 s here (3 x 3 supersampling in numpy), and detection needs several views. One embree ray per
pixel (trimesh's intersector, already a dependency for projection) renders the same face at
384 px in about 0.2 s, and a landmark's pixel is cast back with exactly the ray that drew it,
so the render and the back-projection cannot disagree about the camera.

Camera: orthographic, a square of half-width ``half`` around ``centre``, looking along
``-forward`` where ``forward`` points from the face to the viewer (the face's gaze in a front
view). Pixel (u, v): u to the right, v down, centres at k + 0.5, in [0, size).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

LIGHT = np.array([-0.35, 0.45, 1.0]) / np.linalg.norm([-0.35, 0.45, 1.0])  # camera frame
AMBIENT, DIFFUSE = 0.18, 0.78
SURFACE = np.array([0.82, 0.82, 0.82])
BACKGROUND = np.array([1.0, 1.0, 1.0])


@dataclass(frozen=True)
class Camera:
    """An orthographic view of the mesh (module docstring)."""

    right: np.ndarray    # (3,) unit, image u direction
    up: np.ndarray       # (3,) unit, image -v direction
    forward: np.ndarray  # (3,) unit, towards the viewer (right x up)
    centre: np.ndarray   # (3,) the point at the image centre
    half: float          # half-width of the view, mesh units
    size: int            # pixels per side
    depth: float         # ray origins sit this far in front of centre (beyond the mesh)

    @staticmethod
    def looking(gaze: np.ndarray, up: np.ndarray, vertices: np.ndarray, *, size: int,
                centre: np.ndarray | None = None, half: float | None = None,
                margin: float = 0.08) -> Camera:
        """The camera that looks at the face along -gaze with ``up`` up, framing ``vertices``
        (or the given centre/half-width)."""
        forward = _unit(gaze)
        upward = _unit(up - forward * float(up @ forward))
        right = np.cross(upward, forward)
        coords = vertices @ np.stack([right, upward, forward], axis=1)
        low, high = coords.min(axis=0), coords.max(axis=0)
        if centre is None:
            mid = (low + high) / 2
            centre = mid[0] * right + mid[1] * upward + mid[2] * forward
        if half is None:
            half = max(float((high - low)[:2].max()) / 2, 1e-9) * (1 + 2 * margin)
        reach = float(np.linalg.norm(high - low)) + abs(float((centre @ forward))) + 1.0
        return Camera(right, upward, forward, np.asarray(centre, float), float(half), int(size),
                      reach)

    def rays(self, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Origins (K, 3) and directions (K, 3) of the rays through pixels (u, v)."""
        scale = 2 * self.half / self.size
        x = (np.asarray(u, float) - self.size / 2) * scale
        y = (self.size / 2 - np.asarray(v, float)) * scale
        origins = (self.centre + x[:, None] * self.right + y[:, None] * self.up
                   + self.depth * self.forward)
        return origins, np.tile(-self.forward, (len(origins), 1))

    def project(self, points: np.ndarray) -> np.ndarray:
        """(K, 2) pixel coordinates (u, v) of mesh-space points."""
        rel = np.asarray(points, float) - self.centre
        scale = self.size / (2 * self.half)
        return np.stack([rel @ self.right * scale + self.size / 2,
                         self.size / 2 - rel @ self.up * scale], axis=1)


@dataclass(frozen=True)
class Hits:
    """Where rays met the mesh: per ray the triangle (-1: missed), the point and the cosine of
    the triangle's normal to the ray back to the camera (1: head-on, near 0: grazing, < 0: the
    triangle's back, e.g. the inside of a head seen through its mouth)."""

    triangle: np.ndarray  # (K,) int64
    point: np.ndarray     # (K, 3) float64, NaN where missed
    facing: np.ndarray    # (K,) float64, -n . ray, 0 where missed


class Scene:
    """A mesh ready for ray casting: embree intersector, face and vertex normals."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        import trimesh

        self.vertices = np.asarray(vertices, dtype=np.float64)
        self.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.mesh = trimesh.Trimesh(self.vertices, self.faces, process=False, validate=False)
        normals = np.cross(self.vertices[self.faces[:, 1]] - self.vertices[self.faces[:, 0]],
                           self.vertices[self.faces[:, 2]] - self.vertices[self.faces[:, 0]])
        length = np.linalg.norm(normals, axis=1, keepdims=True)
        self.face_normals = np.divide(normals, length, out=np.zeros_like(normals),
                                      where=length > 0)
        vertex_n = np.zeros_like(self.vertices)
        for k in range(3):
            np.add.at(vertex_n, self.faces[:, k], normals)
        length = np.linalg.norm(vertex_n, axis=1, keepdims=True)
        self.vertex_normals = np.divide(vertex_n, length, out=np.zeros_like(vertex_n),
                                        where=length > 0)

    @cached_property
    def components(self) -> np.ndarray:
        """(N,) connected-component label per vertex (edges of the triangles): the skin, each
        eyeball, tooth or lash strip its own."""
        edges = np.concatenate([self.faces[:, [0, 1]], self.faces[:, [1, 2]],
                                self.faces[:, [2, 0]]])
        count = len(self.vertices)
        graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])),
                           shape=(count, count))
        return connected_components(graph, directed=False)[1]

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> Hits:
        """The first hit of each ray."""
        count = len(origins)
        triangle = np.full(count, -1, dtype=np.int64)
        point = np.full((count, 3), np.nan)
        facing = np.zeros(count)
        if count and len(self.faces):
            where, ray, tri = self.mesh.ray.intersects_location(origins, directions,
                                                                multiple_hits=False)
            triangle[ray], point[ray] = tri, where
            facing[ray] = -np.einsum("ij,ij->i", self.face_normals[tri], directions[ray])
        return Hits(triangle, point, facing)

    def render(self, camera: Camera) -> tuple[np.ndarray, np.ndarray]:
        """(size, size, 3) uint8 grey shaded image and (size, size) hit triangle per pixel."""
        size = camera.size
        v, u = np.mgrid[0:size, 0:size] + 0.5
        origins, directions = camera.rays(u.ravel(), v.ravel())
        hits = self.cast(origins, directions)
        image = np.tile(BACKGROUND, (size * size, 1))
        hit = hits.triangle >= 0
        if hit.any():
            tri = hits.triangle[hit]
            corners = self.vertices[self.faces[tri]]
            weights = _barycentric(hits.point[hit], corners)
            normal = (weights[:, :, None] * self.vertex_normals[self.faces[tri]]).sum(axis=1)
            normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
            in_camera = normal @ np.stack([camera.right, camera.up, camera.forward], axis=1)
            in_camera[in_camera[:, 2] < 0] *= -1  # two-sided: a back face lit as seen
            diffuse = np.clip(in_camera @ LIGHT, 0, None)
            shade = AMBIENT + DIFFUSE * diffuse
            image[hit] = np.clip(SURFACE * shade[:, None], 0, 1)
        pixels = (image.reshape(size, size, 3) * 255).round().astype(np.uint8)
        return pixels, hits.triangle.reshape(size, size)


def _barycentric(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """(K, 3) barycentric weights of points in triangles (K, 3, 3), clipped to the triangle."""
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    den = np.where(np.abs(den) > 1e-30, den, 1.0)
    wb = (d11 * d20 - d01 * d21) / den
    wc = (d00 * d21 - d01 * d20) / den
    weights = np.clip(np.stack([1 - wb - wc, wb, wc], axis=1), 0, 1)
    return weights / np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)


def _unit(vector) -> np.ndarray:
    vector = np.asarray(vector, dtype=np.float64)
    return vector / max(float(np.linalg.norm(vector)), 1e-12)
