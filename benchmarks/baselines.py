"""Two simple competitors, implemented here only (never part of the package).

Both first align the source onto the target by the similarity (rotation, uniform scale,
translation) that best maps the source's feature points onto the target's in least squares
(Umeyama 1991), on the same feature points the core fits on. Source deltas are carried into the
target frame by the same rotation and scale.

* ``nearest_vertex``: each target skin vertex takes the delta of the nearest aligned source skin
  vertex.
* ``pandzic``: each target skin vertex takes the source deltas interpolated (barycentric) at the
  closest point of the aligned source skin surface, as in Pandzic's facial motion cloning
  (I. S. Pandzic, "Facial motion cloning", Graphical Models 65(6), 2003), minus its per-region
  mappings.

Rigid parts present on both faces (eyeballs) take the nearest source vertex of the same part.
Each returns an object with ``deltas`` and a ``report`` holding the Table 1 timing columns.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from fmc_pipeline.cloning.clone import Face, PartPair


@dataclass
class BaselineResult:
    deltas: dict[str, np.ndarray]
    report: dict


def similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(scale, rotation (3, 3), shift (3,)) minimising sum |s R source_i + t - target_i|^2."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    a, b = source - mu_s, target - mu_t
    u, sigma, vt = np.linalg.svd(b.T @ a / len(a))
    d = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[-1] = -1.0
    rotation = u @ np.diag(d) @ vt
    scale = float((sigma * d).sum() / (a ** 2).sum(axis=1).mean())
    return scale, rotation, mu_t - scale * rotation @ mu_s


def _skin_mask(face: Face) -> np.ndarray:
    mask = np.ones(len(face.points), dtype=bool)
    for indices in face.parts.values():
        mask[indices] = False
    return mask


class _Aligned:
    """The source in the target's frame, with its skin and parts."""

    def __init__(self, source: Face, target: Face, fit_fdps: Sequence[str]):
        source_skin, target_skin = _skin_mask(source), _skin_mask(target)
        fdps = [f for f in fit_fdps if f in source.landmarks and f in target.landmarks
                and source_skin[source.landmarks[f]] and target_skin[target.landmarks[f]]]
        self.fdps = fdps
        self.scale, self.rotation, self.shift = similarity(
            source.points[[source.landmarks[f] for f in fdps]],
            target.points[[target.landmarks[f] for f in fdps]])
        self.linear = self.scale * self.rotation
        self.points = source.points @ self.linear.T + self.shift
        self.source_skin = np.flatnonzero(source_skin)
        self.target_skin = np.flatnonzero(target_skin)

    def deltas(self, deltas: np.ndarray) -> np.ndarray:
        return deltas @ self.linear.T


def _part_maps(aligned: _Aligned, source: Face, target: Face, parts: Sequence[PartPair]):
    maps = []
    for part in parts:
        if part.name in source.parts and part.name in target.parts:
            src, tgt = source.parts[part.name], target.parts[part.name]
            _, nearest = cKDTree(aligned.points[src]).query(target.points[tgt])
            maps.append((tgt, src[nearest]))
    return maps


def _run(source, target, shapes, fit_fdps, parts, bind):
    started = time.perf_counter()
    aligned = _Aligned(source, target, fit_fdps)
    transfer = bind(aligned)  # (source deltas in the target frame) -> target skin deltas
    part_maps = _part_maps(aligned, source, target, parts)
    bound = time.perf_counter()
    out = {}
    for name, deltas in shapes:
        moved = aligned.deltas(deltas)
        target_deltas = np.zeros_like(target.points)
        target_deltas[aligned.target_skin] = transfer(moved)
        for tgt, src in part_maps:
            target_deltas[tgt] = moved[src]
        out[name] = target_deltas
    finished = time.perf_counter()
    return BaselineResult(out, {"moving_vertices": None, "correspondences": len(aligned.fdps),
                                "iterations": 0,
                                "timings_s": {"fit": bound - started, "clone": finished - bound}})


def nearest_vertex(source: Face, target: Face, shapes, fit_fdps, parts: Sequence[PartPair] = ()):
    def bind(aligned: _Aligned):
        skin = aligned.source_skin
        _, nearest = cKDTree(aligned.points[skin]).query(target.points[aligned.target_skin])
        chosen = skin[nearest]
        return lambda moved: moved[chosen]

    return _run(source, target, shapes, fit_fdps, parts, bind)


def pandzic(source: Face, target: Face, shapes, fit_fdps, parts: Sequence[PartPair] = ()):
    def bind(aligned: _Aligned):
        skin = _skin_mask(source)
        triangles = source.triangles[skin[source.triangles].all(axis=1)]
        mesh = trimesh.Trimesh(aligned.points, triangles, process=False, validate=False)
        where, _, triangle = trimesh.proximity.closest_point(mesh,
                                                             target.points[aligned.target_skin])
        corners = triangles[triangle]
        weights = trimesh.triangles.points_to_barycentric(aligned.points[corners], where,
                                                          method="cramer")
        return lambda moved: np.einsum("kj,kjd->kd", weights, moved[corners])

    return _run(source, target, shapes, fit_fdps, parts, bind)
