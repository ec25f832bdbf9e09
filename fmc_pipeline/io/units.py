"""Units and frames between formats, so that one run's outputs stand at the same size and place.

glTF has one convention (spec, "Coordinate System and Units"): metres, +Y up, and no stage
metadata to say otherwise. USD says what its coordinates mean in its stage metadata
(``metersPerUnit``, ``upAxis``), which the USD writer carries over. So a face whose coordinates
mean something else (a USD asset authored in centimetres, or Z-up, or under a transform) is
turned into glTF's frame when it is written as glTF: points x ``metersPerUnit``, Z-up turned
Y-up (x, y, z) -> (x, z, -y), and the mesh's own local-to-world matrix applied, with the
deltas (and normal offsets, turned only) taken along. The reverse needs no arithmetic: a face
read from glTF is recorded as metres, Y-up (``FaceAsset.metadata["units"]``), and the USD writer
says so in the stage it writes.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from ..model import BlendShape, FaceAsset

GLTF_UNITS = {"meters_per_unit": 1.0, "up_axis": "Y"}
# +Z up to +Y up, a right-handed turn of -90 degrees about X: (x, y, z) -> (x, z, -y).
Z_UP_TO_Y_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


def to_gltf_frame(asset: FaceAsset) -> np.ndarray | None:
    """The (4, 4) map from the face's coordinates to glTF's (metres, +Y up, world space), or
    None when they already are (or nothing says otherwise, as for OBJ)."""
    units = asset.metadata.get("units")
    if not isinstance(units, Mapping):
        return None
    matrix = np.eye(4)
    local_to_world = getattr(asset.document, "local_to_world", None)  # a USD mesh's xform
    if local_to_world is not None:
        # USD (Gf) matrices act on row vectors: the column-vector matrix is the transpose.
        matrix = np.asarray(local_to_world, dtype=np.float64).T @ matrix
    meters = units.get("meters_per_unit")
    if isinstance(meters, int | float) and np.isfinite(meters) and meters > 0:
        matrix = np.diag([float(meters)] * 3 + [1.0]) @ matrix
    if units.get("up_axis") == "Z":
        turn = np.eye(4)
        turn[:3, :3] = Z_UP_TO_Y_UP
        matrix = turn @ matrix
    return None if np.allclose(matrix, np.eye(4), rtol=0, atol=1e-15) else matrix


def transformed(asset: FaceAsset, matrix: np.ndarray) -> FaceAsset:
    """The face with its points mapped by ``matrix`` (4, 4) and its deltas by the linear part;
    normal offsets are turned only (they are changes of unit normals). Its units become glTF's,
    and its document is dropped: the file it came from is in the old frame."""
    linear, shift = matrix[:3, :3], matrix[:3, 3]
    turn = _rotation_of(linear)
    shapes = []
    for shape in asset.blendshapes:
        metadata = dict(shape.metadata)
        if metadata.get("normal_offsets") is not None:
            metadata["normal_offsets"] = np.asarray(metadata["normal_offsets"]) @ turn.T
        if metadata.get("inbetweens"):
            metadata["inbetweens"] = [
                {**ib, "offsets": np.asarray(ib["offsets"]) @ linear.T,
                 "normal_offsets": None if ib.get("normal_offsets") is None
                 else np.asarray(ib["normal_offsets"]) @ turn.T}
                for ib in metadata["inbetweens"]]
        shapes.append(BlendShape(shape.name, shape.deltas @ linear.T, metadata))
    mesh = asset.mesh.with_points(asset.mesh.points @ linear.T + shift)
    return FaceAsset(mesh, tuple(shapes), asset.path, asset.format, None,
                     {**asset.metadata, "units": dict(GLTF_UNITS)})


def transformed_animation(animation, matrix: np.ndarray):
    """An :class:`~fmc_pipeline.animate.Animation` in the frame ``matrix`` maps to: pivots
    mapped, rotations conjugated by the map's turn (a uniform scale leaves them as they are)."""
    turn = _rotation_of(matrix[:3, :3])
    pivots = {k: matrix[:3, :3] @ np.asarray(p) + matrix[:3, 3]
              for k, p in animation.pivots.items()}
    rotations = {k: turn @ np.asarray(r) @ turn.T for k, r in animation.rotations.items()}
    return dataclasses.replace(animation, pivots=pivots, rotations=rotations)


def _rotation_of(linear: np.ndarray) -> np.ndarray:
    """The rotation of a linear map (polar decomposition, through the SVD)."""
    u, _, vt = np.linalg.svd(linear)
    return u @ vt
