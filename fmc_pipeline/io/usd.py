"""USD adapter (``.usd`` ``.usda`` ``.usdc`` ``.usdz``): UsdGeomMesh + UsdSkel blendshapes.

Reading
    ONE ``UsdGeomMesh`` becomes the :class:`Mesh`: ``ReadOptions.mesh`` names it by prim path
    (``/Face/Mesh``; a bare name such as ``Mesh`` is accepted when exactly one mesh has it).
    Without a name, the one mesh with ``SkelBindingAPI`` applied is read, else the one mesh of the
    stage; several candidates are an error that lists their paths. Points, faceVertexCounts and
    faceVertexIndices are read at the default time (a mesh whose points are only time-sampled is
    read at its earliest sample), in the mesh's LOCAL space: UsdSkel offsets live in that space,
    so shapes read and shapes written need no transform. The mesh's local-to-world matrix is kept
    in ``FaceAsset.document`` (and written back by the standalone writer). N-gons are kept;
    ``UsdGeomSubset`` children (face or point subsets) become ``Mesh.groups`` by prim name.
    No up-axis or unit conversion is made; ``FaceAsset.metadata["usd"]`` records ``up_axis``,
    ``meters_per_unit``, ``default_prim`` and the mesh path.

    Blendshapes come through ``SkelBindingAPI``: ``skel:blendShapes`` (the names) paired in order
    with the ``skel:blendShapeTargets`` BlendShape prims. ``offsets`` with ``pointIndices`` are
    sparse and densified into ``BlendShape.deltas`` (a repeated index adds up, as UsdSkel
    evaluates it); without ``pointIndices`` they are dense. A shape with only ``normalOffsets`` has
    zero deltas. What a dense (N, 3) delta cannot hold goes to ``BlendShape.metadata``:

    * ``"normal_offsets"``: (N, 3) float64 dense normal offsets, when authored;
    * ``"inbetweens"``: a list, sorted by weight, of ``{"name", "weight", "offsets",
      "normal_offsets"}`` (dense (N, 3) float64 arrays; ``normal_offsets`` may be None) from the
      ``inbetweens:NAME`` attributes and their ``weight`` metadata (negative weights too).

    :func:`evaluate_blendshapes` evaluates shapes with UsdSkel's rules from that metadata.
    ``customData`` of a BlendShape prim (strings, numbers, booleans) joins its metadata.
    ``FaceAsset.metadata["default_weights"]`` holds the default (non-animated) weights of the
    bound SkelAnimation by shape name, when it has them.

    Landmarks: two custom attributes on the mesh prim, written by this adapter and read back::

        custom uniform string[] fmc:landmarks:fdps = ["2.1", "2.2", ...]
        custom uniform int[] fmc:landmarks:indices = [1234, 1240, ...]

    pair by position (FDP id -> index into the mesh points) and are read into
    ``FaceAsset.metadata["landmarks"] = {fdp: index}``. Plain custom attributes rather than
    primvars: they are not to be interpolated or handed to renderers, and a DCC ignores them.

    A file that is not USD, a truncated crate file, a missing or non-mesh prim path, a mesh
    without points, non-finite values, inconsistent array sizes or out-of-range indices raise
    :class:`AssetError` naming the file and the prim path or attribute.

Writing (writer options; the pipeline passes ``outputs[k].options``)
    ``mode: standalone`` (default): a new stage ``/<Root>`` SkelRoot > ``Mesh`` (SkelBindingAPI,
    ``skel:skeleton``, ``skel:blendShapes``, ``skel:blendShapeTargets``, one BlendShape child per
    shape, landmarks attributes when ``asset.metadata["landmarks"]`` has them) + ``Skel``
    Skeleton (no joints; ``skel:animationSource``) > ``Anim`` SkelAnimation listing every shape
    with its default weight (0 unless ``asset.metadata["default_weights"]`` says otherwise).
    Offsets are float32, sparse (``pointIndices``) when a shape moves fewer than a third of the
    points. Per-shape metadata that is a string, number or boolean goes to the BlendShape's
    ``customData`` (arrays and nested values are left out); ``inbetweens`` and
    ``normal_offsets`` metadata of the mesh's own vertex count are written back as such.
    A target read from USD keeps its root prim name (the mesh's top-level ancestor, for a mesh at
    the root its defaultPrim) and mesh prim name (``/A/B/Face`` becomes ``/A/Face``), orientation,
    subdivision scheme, doubleSided, primvars (UVs, display colour; not ``normals`` nor
    ``skel:*`` joint influences, which would not follow the shapes) and its local-to-world
    matrix (as ``xformOp:transform`` on the mesh). A target from OBJ/glTF gets ``/Face/<mesh
    name>`` and ``subdivisionScheme = "none"`` (they are polygon render meshes).
    Stage metadata: ``up_axis`` (``"Y"``/``"Z"``) / ``meters_per_unit`` options when given,
    else the target's ``upAxis`` / ``metersPerUnit`` when it came from USD, else ``"Y"`` and
    ``0.01`` (centimetres). (The options only say what the coordinates mean: nothing is
    rotated or scaled.) ``.usd`` is written as crate (usdc). ``.usdz``: the stage is exported to a
    temp folder and packaged with ``UsdUtils.CreateNewUsdzPackage``.

    ``mode: layer``: a new layer that sublayers the target file (path relative to the output,
    see ``final_path``) and holds only the blendshape opinions over the target's mesh prim:
    SkelBindingAPI, ``skel:blendShapes``/``skel:blendShapeTargets``, BlendShape prims under the
    mesh (target shapes that are unchanged keep their prims; new and replaced ones get new
    prims), and an animation source: the mesh's inherited skeleton and its animation when it
    has them (the animation's ``blendShapes`` and weights, time samples too, are extended
    with zeros), else a new ``Skel`` + ``Anim`` under the SkelRoot. When the mesh is not under a
    SkelRoot, its parent prim (an Xform, Scope or typeless prim) is retyped SkelRoot in the
    layer, because UsdSkel only applies shapes below one. The layer carries the target's stage
    metadata (upAxis, metersPerUnit, defaultPrim, time codes), since a stage reads those from
    its root layer; ``up_axis`` / ``meters_per_unit`` only fill in what the target lacks.
    The target file is never modified. Needs a target read from USD (else
    :class:`OutputError`); ``.usdz`` packages the layer with the target inside.

    ``final_path``: where the file will finally live when the caller writes it elsewhere first
    and moves it (the pipeline's staging folder): relative asset paths are made from there.

    Every file is written to a temp file in the destination folder (``Sdf.Layer.Export`` for
    usda/usdc, the usdz packager for usdz), fsynced and renamed over the destination. Before
    that, the stage is checked with every registered ``UsdValidation`` validator (no error may
    be new in layer mode, where the target's own problems are not ours) and every BlendShape
    with ``UsdSkelBlendShape.ValidatePointIndices``; a failure is an :class:`OutputError`.

Not yet: joint skinning (skeletons, joint influences and skel animation other than blendshape
weights are neither read into the model nor written; in layer mode they are kept as the target
has them); time-varying topology and animated points; several meshes in one read; normals, UVs
and materials in the model (which has none: a standalone output of a USD target copies the
primvars, but not material bindings nor GeomSubsets, and ``Mesh.groups`` are not written);
cloning inbetweens and normal offsets (the core clones the full shapes; the writer computes no
normalOffsets, renderers recompute normals from the deformed points).
"""

from __future__ import annotations

import bisect
import hashlib
import math
import os
import re
import shutil
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdUtils, UsdValidation, Vt

from .. import __version__
from ..errors import AssetError, OutputError
from ..model import BlendShape, FaceAsset, Mesh
from . import Adapter, ReadOptions, register

LANDMARK_FDPS_ATTR = "fmc:landmarks:fdps"
LANDMARK_INDICES_ATTR = "fmc:landmarks:indices"
SUFFIXES = (".usd", ".usda", ".usdc", ".usdz")
DEFAULT_UP_AXIS = "Y"
DEFAULT_METERS_PER_UNIT = 0.01
SPARSE_FRACTION = 1.0 / 3.0
"""A shape is written sparse (pointIndices) when it moves fewer than this fraction of points."""

_MODES = ("standalone", "layer")
_MESH_ATTRS = ("orientation", "subdivisionScheme", "doubleSided")
_STAGE_KEYS = ("upAxis", "metersPerUnit", "defaultPrim", "timeCodesPerSecond",
               "framesPerSecond", "startTimeCode", "endTimeCode")
_SCALARS = (str, bool, int, float)


# ----------------------------------------------------------------------------------------------
# The handle a read leaves in FaceAsset.document


@dataclass(frozen=True)
class PrimvarData:
    """One primvar of the target mesh, copied by value for the standalone writer."""

    name: str
    type_name: str
    interpolation: str
    element_size: int
    value: Any
    indices: Any = None


@dataclass(frozen=True, eq=False)
class UsdDocument:
    """What a writer needs to write a face back over, or beside, the USD file it came from.

    Everything is copied out of the stage at read time (the stage itself is not kept, so a later
    change of the file cannot change what was read).

    path : the file read (absolute). mesh_path : the mesh prim read.
    stage_metadata : the root layer's upAxis, metersPerUnit, defaultPrim, time codes (as authored).
    local_to_world : (4, 4) row-vector matrix (``p_world = [p, 1] @ M``) at the default time.
    mesh_attributes : orientation / subdivisionScheme / doubleSided as authored.
    primvars : the mesh's primvars (not normals, not skel:*), for the standalone writer.
    shape_prims : shape name -> BlendShape prim path, as bound on the mesh.
    shape_digests : shape name -> digest of the deltas read, to tell unchanged shapes in layer mode.
    """

    path: Path
    mesh_path: str
    stage_metadata: dict[str, Any]
    local_to_world: np.ndarray
    mesh_attributes: dict[str, Any] = field(default_factory=dict)
    primvars: tuple[PrimvarData, ...] = ()
    shape_prims: dict[str, str] = field(default_factory=dict)
    shape_digests: dict[str, str] = field(default_factory=dict)

    @property
    def mesh_name(self) -> str:
        return Sdf.Path(self.mesh_path).name

    @property
    def root_name(self) -> str | None:
        """The mesh's top-level ancestor, else the defaultPrim: the standalone root."""
        prefixes = Sdf.Path(self.mesh_path).GetPrefixes()
        if len(prefixes) > 1:
            return prefixes[0].name
        return self.stage_metadata.get("defaultPrim") or None


def shape_digest(shape: BlendShape) -> str:
    """Digest of what a layer-mode write compares to tell a shape the target already has."""
    digest = hashlib.sha1(np.ascontiguousarray(shape.deltas, np.float64).tobytes())
    for inbetween in shape.metadata.get("inbetweens") or ():
        digest.update(repr((inbetween.get("name"), inbetween.get("weight"))).encode())
        digest.update(np.ascontiguousarray(inbetween.get("offsets"), np.float64).tobytes())
    return digest.hexdigest()


# ----------------------------------------------------------------------------------------------
# Opening a stage


def _usd_message(exc: BaseException) -> str:
    """The useful part of a Tf error: the quoted messages, without C++ file and line."""
    text = str(exc)
    quoted = re.findall(r": '(.*?)'\s*$", text, flags=re.M)
    message = "; ".join(dict.fromkeys(q for q in quoted if q)) or text.strip()
    return message[:500]


def open_stage(path: str | os.PathLike[str]) -> Usd.Stage:
    """Open ``path`` fresh: layers of it that this process has open already are reloaded from
    disk first (Sdf shares open layers by path, and a file may have been replaced since)."""
    file = str(path)
    loaded = {layer.identifier for layer in Sdf.Layer.GetLoadedLayers()}
    try:
        stage = Usd.Stage.Open(file, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise AssetError(f"cannot open as USD: {_usd_message(exc)}", file=file) from None
    if stage is None:
        raise AssetError("cannot open as USD", file=file)
    for layer in stage.GetUsedLayers():
        if layer.identifier in loaded and not layer.anonymous and not layer.dirty:
            try:
                layer.Reload(True)
            except Tf.ErrorException as exc:
                raise AssetError(f"cannot read {layer.identifier}: {_usd_message(exc)}",
                                 file=file) from None
    return stage


# ----------------------------------------------------------------------------------------------
# Reading


def _value_at_default(attr: Usd.Attribute):
    """The value at the default time; the earliest sample when only samples are authored."""
    value = attr.Get(Usd.TimeCode.Default())
    if value is None and attr.GetNumTimeSamples():
        value = attr.Get(Usd.TimeCode.EarliestTime())
    return value


def _array(value, dtype, width: int | None, where: str, file: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise AssetError(f"cannot be read as numbers ({exc})", file=file, field=where) from None
    if width is None:
        array = array.reshape(-1)
    elif array.size == 0:
        array = array.reshape(0, width)
    elif array.ndim != 2 or array.shape[1] != width:
        raise AssetError(f"expected {width}-vectors, got shape {array.shape}", file=file,
                         field=where)
    if array.dtype.kind == "f" and array.size:
        bad = ~np.isfinite(array).reshape(len(array), -1).all(axis=1)
        if bad.any():
            raise AssetError(f"has {int(bad.sum())} non-finite (NaN/inf) values (first: element "
                             f"{int(np.flatnonzero(bad)[0])})", file=file, field=where)
    return array


def _vec3(attr: Usd.Attribute, file: str, *, required: bool = False) -> np.ndarray | None:
    where = str(attr.GetPath())
    value = _value_at_default(attr) if attr else None
    if value is None:
        if required:
            raise AssetError("is not authored (no value)", file=file, field=where)
        return None
    return _array(value, np.float64, 3, where, file)


def _ints(attr: Usd.Attribute, file: str) -> np.ndarray | None:
    value = _value_at_default(attr) if attr else None
    if value is None:
        return None
    return _array(value, np.int64, None, str(attr.GetPath()), file)


def mesh_candidates(stage: Usd.Stage) -> list[Usd.Prim]:
    return [prim for prim in stage.Traverse() if prim.IsA(UsdGeom.Mesh)]


def find_mesh(stage: Usd.Stage, selector: str | list[str] | None, file: str) -> Usd.Prim:
    """The mesh prim ``selector`` names (module doc), or the only skinned / only mesh."""
    if isinstance(selector, list | tuple):
        if len(selector) != 1:
            raise AssetError(f"USD files are read one mesh at a time; {len(selector)} were named "
                             f"({', '.join(map(str, selector))})", file=file, field="mesh")
        selector = selector[0]
    meshes = mesh_candidates(stage)
    if selector is not None:
        selector = str(selector)
        if selector.startswith("/"):
            if not Sdf.Path.IsValidPathString(selector):
                raise AssetError(f"{selector!r} is not a valid prim path", file=file,
                                 field="mesh")
            prim = stage.GetPrimAtPath(selector)
            if not prim or not prim.IsActive():
                raise AssetError(f"no prim at {selector}", file=file, field=selector)
            if not prim.IsA(UsdGeom.Mesh):
                raise AssetError(f"{selector} is a {prim.GetTypeName() or 'typeless prim'}, not "
                                 "a Mesh", file=file, field=selector)
            return prim
        named = [m for m in meshes if m.GetName() == selector]
        if len(named) == 1:
            return named[0]
        listing = ", ".join(str(m.GetPath()) for m in (named or meshes)) or "none"
        raise AssetError(f"{len(named)} meshes are named {selector!r}; name one by prim path "
                         f"(meshes: {listing})", file=file, field="mesh")
    if not meshes:
        raise AssetError("the stage has no Mesh prim", file=file)
    skinned = [m for m in meshes if m.HasAPI(UsdSkel.BindingAPI)]
    for candidates in (skinned, meshes):
        if len(candidates) == 1:
            return candidates[0]
    candidates = skinned or meshes
    listing = ", ".join(str(m.GetPath()) for m in candidates)
    raise AssetError(f"the stage has {len(candidates)} {'skinned ' if skinned else ''}meshes; "
                     f"choose one by prim path (ReadOptions.mesh / the config's mesh): {listing}",
                     file=file, field="mesh")


def _read_mesh(prim: Usd.Prim, file: str) -> Mesh:
    mesh = UsdGeom.Mesh(prim)
    path = str(prim.GetPath())
    points = _vec3(mesh.GetPointsAttr(), file, required=True)
    if not len(points):
        raise AssetError("has no points", file=file, field=f"{path}.points")
    counts = _ints(mesh.GetFaceVertexCountsAttr(), file)
    indices = _ints(mesh.GetFaceVertexIndicesAttr(), file)
    if counts is None or indices is None:
        raise AssetError("has no faceVertexCounts/faceVertexIndices", file=file, field=path)
    n = len(points)
    if (counts < 3).any():
        raise AssetError(f"face {int(np.flatnonzero(counts < 3)[0])} has fewer than 3 vertices",
                         file=file, field=f"{path}.faceVertexCounts")
    if counts.sum() != indices.size:
        raise AssetError(f"faceVertexCounts sum to {int(counts.sum())} but faceVertexIndices "
                         f"holds {indices.size}", file=file, field=f"{path}.faceVertexIndices")
    if indices.size and (indices.min() < 0 or indices.max() >= n):
        raise AssetError(f"an index is outside 0..{n - 1}", file=file,
                         field=f"{path}.faceVertexIndices")
    return Mesh(points, counts, indices, name=prim.GetName(),
                groups=_subset_groups(prim, counts, indices, n, file), source=file)


def _subset_groups(prim, counts, indices, n: int, file: str) -> dict[str, np.ndarray]:
    groups: dict[str, np.ndarray] = {}
    starts = np.concatenate([[0], np.cumsum(counts)])
    for subset in UsdGeom.Subset.GetAllGeomSubsets(UsdGeom.Imageable(prim)):
        kind = subset.GetElementTypeAttr().Get()
        elements = _ints(subset.GetIndicesAttr(), file)
        if elements is None:
            continue
        where = str(subset.GetIndicesAttr().GetPath())
        limit = len(counts) if kind == UsdGeom.Tokens.face else n
        if kind not in (UsdGeom.Tokens.face, UsdGeom.Tokens.point):
            continue
        if elements.size and (elements.min() < 0 or elements.max() >= limit):
            raise AssetError(f"an index is outside 0..{limit - 1}", file=file, field=where)
        if kind == UsdGeom.Tokens.face:
            spans = [indices[starts[f]:starts[f + 1]] for f in elements]
            vertices = np.unique(np.concatenate(spans)) if spans else np.zeros(0, np.int64)
        else:
            vertices = np.unique(elements)
        groups[subset.GetPrim().GetName()] = vertices.astype(np.int64)
    return groups


def _dense(values: np.ndarray, point_indices: np.ndarray | None, n: int) -> np.ndarray:
    if point_indices is None:
        return values.astype(np.float64)
    out = np.zeros((n, 3))
    np.add.at(out, point_indices, values)  # a repeated index adds up, as in UsdSkel
    return out


def _sized(values: np.ndarray | None, expected: int, sparse: bool, where: str,
           file: str) -> np.ndarray | None:
    if values is not None and len(values) != expected:
        what = "pointIndices" if sparse else "mesh points"
        raise AssetError(f"has {len(values)} elements but there are {expected} {what}",
                         file=file, field=where)
    return values


def _custom_data(prim: Usd.Prim) -> dict[str, Any]:
    data = prim.GetAllAuthoredMetadata().get("customData") or {}  # not the schema's doc
    return {str(k): v for k, v in data.items()
            if isinstance(v, _SCALARS) and not (isinstance(v, float) and not math.isfinite(v))}


def _read_shape(name: str, prim: Usd.Prim, n: int, file: str) -> BlendShape:
    shape = UsdSkel.BlendShape(prim)
    path = str(prim.GetPath())
    point_indices = _ints(shape.GetPointIndicesAttr(), file)
    if point_indices is not None:
        ok, reason = UsdSkel.BlendShape.ValidatePointIndices(
            Vt.IntArray.FromNumpy(np.clip(point_indices, -2**31, 2**31 - 1).astype(np.int32)), n)
        if not ok or (point_indices.size and point_indices.min() < 0):
            raise AssetError(f"invalid for the mesh's {n} points: {reason or 'negative index'}",
                             file=file, field=f"{path}.pointIndices")
    sparse = point_indices is not None
    expected = len(point_indices) if sparse else n

    offsets = _sized(_vec3(shape.GetOffsetsAttr(), file), expected, sparse, f"{path}.offsets",
                     file)
    normal_offsets = _sized(_vec3(shape.GetNormalOffsetsAttr(), file), expected, sparse,
                            f"{path}.normalOffsets", file)
    metadata: dict[str, Any] = _custom_data(prim)
    if normal_offsets is not None:
        metadata["normal_offsets"] = _dense(normal_offsets, point_indices, n)
    inbetweens = []
    for inbetween in shape.GetInbetweens():
        attr = inbetween.GetAttr()
        where = str(attr.GetPath())
        weight = inbetween.GetWeight()
        if not inbetween.HasAuthoredWeight() or weight is None or not math.isfinite(weight):
            raise AssetError("inbetween has no finite 'weight' metadata", file=file, field=where)
        if weight in (0.0, 1.0):
            raise AssetError(f"inbetween weight {weight:g} coincides with the neutral or the full "
                             "shape", file=file, field=where)
        ib_offsets = _sized(_vec3(attr, file, required=True), expected, sparse, where, file)
        ib_normals = _sized(_vec3(inbetween.GetNormalOffsetsAttr(), file), expected, sparse,
                            f"{where}:normalOffsets", file)
        inbetweens.append({
            "name": attr.GetName().split(":", 1)[1],
            "weight": float(weight),
            "offsets": _dense(ib_offsets, point_indices, n),
            "normal_offsets": None if ib_normals is None else _dense(ib_normals, point_indices,
                                                                     n),
        })
    weights = [ib["weight"] for ib in inbetweens]
    if len(set(weights)) != len(weights):
        raise AssetError("two inbetweens have the same weight", file=file, field=path)
    if inbetweens:
        metadata["inbetweens"] = sorted(inbetweens, key=lambda ib: ib["weight"])
    deltas = np.zeros((n, 3)) if offsets is None else _dense(offsets, point_indices, n)
    return BlendShape(name, deltas, metadata)


def _read_shapes(prim: Usd.Prim, n: int, file: str) -> tuple[list[BlendShape], dict[str, str]]:
    binding = UsdSkel.BindingAPI(prim)
    path = str(prim.GetPath())
    names_attr = binding.GetBlendShapesAttr()
    names = list(names_attr.Get() or []) if names_attr else []
    rel = binding.GetBlendShapeTargetsRel()
    targets = list(rel.GetTargets()) if rel else []
    if len(names) != len(targets):
        raise AssetError(f"skel:blendShapes names {len(names)} shapes but "
                         f"skel:blendShapeTargets has {len(targets)} targets", file=file,
                         field=f"{path}.skel:blendShapeTargets")
    stage = prim.GetStage()
    shapes, prims = [], {}
    for k, (name, target) in enumerate(zip(names, targets)):
        shape_prim = stage.GetPrimAtPath(target)
        if not shape_prim or not shape_prim.IsA(UsdSkel.BlendShape):
            what = "no prim" if not shape_prim else f"a {shape_prim.GetTypeName() or 'typeless'}"
            raise AssetError(f"target {target} of shape {name!r} is {what}, not a BlendShape",
                             file=file, field=f"{path}.skel:blendShapeTargets[{k}]")
        shapes.append(_read_shape(str(name), shape_prim, n, file))
        prims[str(name)] = str(target)
    return shapes, prims


def _read_landmarks(prim: Usd.Prim, n: int, file: str) -> dict[str, int] | None:
    fdps_attr = prim.GetAttribute(LANDMARK_FDPS_ATTR)
    indices_attr = prim.GetAttribute(LANDMARK_INDICES_ATTR)
    fdps = fdps_attr.Get() if fdps_attr else None
    indices = _ints(indices_attr, file) if indices_attr else None
    path = str(prim.GetPath())
    if fdps is None and indices is None:
        return None
    if fdps is None or indices is None:
        missing = LANDMARK_FDPS_ATTR if fdps is None else LANDMARK_INDICES_ATTR
        raise AssetError(f"has landmarks but no {missing}", file=file, field=f"{path}.{missing}")
    fdps = [str(f) for f in fdps]
    if len(fdps) != len(indices):
        raise AssetError(f"{len(fdps)} FDP ids but {len(indices)} indices", file=file,
                         field=f"{path}.{LANDMARK_INDICES_ATTR}")
    if len(set(fdps)) != len(fdps):
        twice = sorted({f for f in fdps if fdps.count(f) > 1})
        raise AssetError(f"FDP ids appear twice: {', '.join(twice)}", file=file,
                         field=f"{path}.{LANDMARK_FDPS_ATTR}")
    if indices.size and (indices.min() < 0 or indices.max() >= n):
        raise AssetError(f"an index is outside the mesh's 0..{n - 1}", file=file,
                         field=f"{path}.{LANDMARK_INDICES_ATTR}")
    return {f: int(i) for f, i in zip(fdps, indices)}


def _skeleton_and_animation(prim: Usd.Prim) -> tuple[Usd.Prim | None, Usd.Prim | None]:
    skeleton = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
    if not skeleton or not skeleton.GetPrim().IsValid():
        return None, None
    animation = UsdSkel.BindingAPI(skeleton.GetPrim()).GetInheritedAnimationSource()
    if not animation or not animation.IsValid() or not animation.IsA(UsdSkel.Animation):
        animation = None
    return skeleton.GetPrim(), animation


def _default_weights(prim: Usd.Prim) -> dict[str, float] | None:
    _, animation = _skeleton_and_animation(prim)
    if animation is None:
        return None
    anim = UsdSkel.Animation(animation)
    names = anim.GetBlendShapesAttr().Get()
    weights = anim.GetBlendShapeWeightsAttr().Get(Usd.TimeCode.Default())
    if names is None or weights is None or len(names) != len(weights):
        return None
    return {str(n): float(w) for n, w in zip(names, weights) if math.isfinite(w)}


def _primvars(prim: Usd.Prim) -> tuple[PrimvarData, ...]:
    out = []
    for primvar in UsdGeom.PrimvarsAPI(prim).GetPrimvarsWithValues():
        name = str(primvar.GetPrimvarName())
        if name == "normals" or name.startswith("skel:"):
            continue
        value = _value_at_default(primvar.GetAttr())
        if value is None:
            continue
        indices = primvar.GetIndices() if primvar.IsIndexed() else None
        out.append(PrimvarData(name, str(primvar.GetTypeName()), str(primvar.GetInterpolation()),
                               int(primvar.GetElementSize()), value, indices))
    return tuple(out)


def stage_metadata(stage: Usd.Stage) -> dict[str, Any]:
    """The root layer's authored upAxis, metersPerUnit, defaultPrim and time-code settings."""
    layer = stage.GetRootLayer()
    info: dict[str, Any] = {}
    for key in _STAGE_KEYS:
        if key == "defaultPrim":
            if layer.defaultPrim:
                info[key] = layer.defaultPrim
        elif layer.pseudoRoot.HasInfo(key):
            info[key] = layer.pseudoRoot.GetInfo(key)
    return info


def read_prim(prim: Usd.Prim, file: str | None = None) -> FaceAsset:
    """Read one mesh prim of an open stage (module doc); ``document`` is a :class:`UsdDocument`
    whose ``path`` is the stage's root layer file (``None`` for an in-memory stage)."""
    stage = prim.GetStage()
    root = stage.GetRootLayer()
    file = file or (root.realPath or root.identifier)
    if not prim or not prim.IsA(UsdGeom.Mesh):
        raise AssetError("not a Mesh prim", file=file, field=str(prim.GetPath()))
    mesh = _read_mesh(prim, file)
    shapes, shape_prims = _read_shapes(prim, mesh.vertex_count, file)
    metadata: dict[str, Any] = {}
    landmarks = _read_landmarks(prim, mesh.vertex_count, file)
    if landmarks is not None:
        metadata["landmarks"] = landmarks
    weights = _default_weights(prim)
    if weights:
        metadata["default_weights"] = weights
    info = stage_metadata(stage)
    metadata["usd"] = {"up_axis": info.get("upAxis"), "meters_per_unit": info.get("metersPerUnit"),
                       "default_prim": info.get("defaultPrim"), "mesh": str(prim.GetPath())}
    matrix = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())
    attributes = {}
    for name in _MESH_ATTRS:
        attr = prim.GetAttribute(name)
        if attr and attr.HasAuthoredValue():
            attributes[name] = attr.Get()
    real = root.realPath.split("[", 1)[0] if root.realPath else ""  # a package: the .usdz
    document = UsdDocument(
        path=Path(real).absolute() if real else None,
        mesh_path=str(prim.GetPath()), stage_metadata=info,
        local_to_world=np.array(matrix, dtype=np.float64), mesh_attributes=attributes,
        primvars=_primvars(prim), shape_prims=shape_prims,
        shape_digests={s.name: shape_digest(s) for s in shapes})
    try:
        return FaceAsset(mesh, tuple(shapes), file, "usd", document, metadata)
    except AssetError as error:  # e.g. a name twice in skel:blendShapes
        raise AssetError(error.bare_message, file=file,
                         field=f"{prim.GetPath()}.skel:blendShapes") from None


def read_usd(path: Path, options: ReadOptions) -> FaceAsset:
    file = str(path)
    if options.blendshapes:
        raise AssetError("a USD file holds its own blendshapes; separate shape files are for OBJ",
                         file=file, field="blendshapes")
    stage = open_stage(path)
    try:
        prim = find_mesh(stage, options.mesh, file)
        return read_prim(prim, file)
    except Tf.ErrorException as exc:  # a value the file claims but cannot deliver (crate data)
        raise AssetError(f"cannot read: {_usd_message(exc)}", file=file) from None


# ----------------------------------------------------------------------------------------------
# UsdSkel's blendshape rules, on the model


def _subshape_coefficients(weight: float, sub_weights: list[float]) -> list[tuple[int, float]]:
    """UsdSkel: the sub-shapes (neutral at 0, inbetweens, the shape at 1) sorted by weight; a
    weight between two neighbours blends them linearly, one outside all of them extrapolates the
    first or last pair."""
    if weight == 0.0:
        return []
    hi = bisect.bisect_right(sub_weights, weight)
    hi = min(max(hi, 1), len(sub_weights) - 1)
    lo = hi - 1
    alpha = (weight - sub_weights[lo]) / (sub_weights[hi] - sub_weights[lo])
    return [(lo, 1.0 - alpha), (hi, alpha)]


def _subshapes(shape: BlendShape, key: str, n: int) -> tuple[list[float], list[np.ndarray | None]]:
    """(weights, per-sub-shape offsets) with the neutral (None) at 0 and the shape at 1."""
    primary = shape.deltas if key == "offsets" else shape.metadata.get("normal_offsets")
    subs: list[tuple[float, np.ndarray | None]] = [(0.0, None), (1.0, primary)]
    for inbetween in shape.metadata.get("inbetweens") or ():
        values = inbetween.get(key)
        if values is not None and np.shape(values) != (n, 3):
            raise ValueError(f"inbetween {inbetween.get('name')!r} of {shape.name!r} has "
                             f"{np.shape(values)[0]} offsets for {n} points")
        subs.append((float(inbetween["weight"]), values))
    subs.sort(key=lambda s: s[0])
    return [s[0] for s in subs], [s[1] for s in subs]


def evaluate_blendshapes(asset_or_shapes: FaceAsset | Sequence[BlendShape],
                         weights: Mapping[str, float] | Sequence[float], *,
                         base: np.ndarray | None = None, normals: np.ndarray | None = None):
    """Points (and normals) of shapes at ``weights``, by UsdSkel's rules, inbetweens included.

    asset_or_shapes : a FaceAsset (``base`` defaults to its mesh points) or BlendShapes (``base``
        defaults to zeros: the result is then the summed displacement).
    weights : name -> weight (missing names weigh 0), or one weight per shape in order.
    normals : (N, 3) neutral normals; when given, returns ``(points, normals)`` with each
        shape's ``normal_offsets`` (metadata) added the same way and the result normalized.
    """
    if isinstance(asset_or_shapes, FaceAsset):
        shapes = list(asset_or_shapes.blendshapes)
        if base is None:
            base = asset_or_shapes.mesh.points
    else:
        shapes = list(asset_or_shapes)
    if base is None:
        if not shapes:
            raise ValueError("no shapes and no base points")
        base = np.zeros_like(shapes[0].deltas)
    base = np.asarray(base, dtype=np.float64)
    n = len(base)
    if isinstance(weights, Mapping):
        unknown = set(weights) - {s.name for s in shapes}
        if unknown:
            raise KeyError(f"weights for unknown shapes: {', '.join(sorted(map(str, unknown)))}")
        values = [float(weights.get(s.name, 0.0)) for s in shapes]
    else:
        values = [float(w) for w in weights]
        if len(values) != len(shapes):
            raise ValueError(f"{len(values)} weights for {len(shapes)} shapes")
    points = base.copy()
    out_normals = None if normals is None else np.asarray(normals, dtype=np.float64).copy()
    for shape, weight in zip(shapes, values):
        if shape.deltas.shape != (n, 3):
            raise ValueError(f"shape {shape.name!r} has {len(shape.deltas)} deltas for {n} points")
        sub_weights, offsets = _subshapes(shape, "offsets", n)
        for index, coefficient in _subshape_coefficients(weight, sub_weights):
            if offsets[index] is not None:
                points += coefficient * offsets[index]
        if out_normals is not None:
            sub_weights, offsets = _subshapes(shape, "normal_offsets", n)
            for index, coefficient in _subshape_coefficients(weight, sub_weights):
                if offsets[index] is not None:
                    out_normals += coefficient * offsets[index]
    if out_normals is None:
        return points
    length = np.linalg.norm(out_normals, axis=1, keepdims=True)
    return points, np.divide(out_normals, length, out=np.zeros_like(out_normals),
                             where=length > 0)


# ----------------------------------------------------------------------------------------------
# Authoring blendshapes into a layer (shared by the writer and fmc_pipeline.authoring)


@dataclass(frozen=True)
class ShapeSpec:
    """One blendshape to author: dense (N, 3) offsets, optional normal offsets and inbetweens
    (name, weight, offsets, normal offsets), customData scalars, and an existing prim to point at
    instead of authoring one (layer mode, unchanged target shapes)."""

    name: str
    offsets: np.ndarray
    normal_offsets: np.ndarray | None = None
    inbetweens: tuple[tuple[str, float, np.ndarray, np.ndarray | None], ...] = ()
    custom_data: dict[str, Any] = field(default_factory=dict)
    existing: str | None = None
    default_weight: float = 0.0


def _scalar_metadata(metadata: Mapping[str, Any]) -> dict[str, Any]:
    out = {}
    for key, value in metadata.items():
        if isinstance(value, np.generic):
            value = value.item()
        if isinstance(value, _SCALARS) and not (isinstance(value, float)
                                                and not math.isfinite(value)):
            out[str(key)] = value
    return out


def shape_spec(shape: BlendShape, n: int, *, extra: Mapping[str, Any] | None = None,
               existing: str | None = None, default_weight: float = 0.0) -> ShapeSpec:
    """The spec of a model BlendShape: geometry metadata of another vertex count is left out
    (it belongs to another mesh, e.g. a source face's inbetweens copied onto a clone)."""
    def fits(values) -> bool:
        return values is not None and np.shape(values) == (n, 3)

    meta = shape.metadata
    inbetweens = tuple((str(ib["name"]), float(ib["weight"]), np.asarray(ib["offsets"]),
                        np.asarray(ib["normal_offsets"]) if fits(ib.get("normal_offsets"))
                        else None)
                       for ib in meta.get("inbetweens") or () if fits(ib.get("offsets")))
    normal_offsets = meta.get("normal_offsets")
    return ShapeSpec(shape.name, shape.deltas,
                     np.asarray(normal_offsets) if fits(normal_offsets) else None, inbetweens,
                     {**_scalar_metadata(meta), **_scalar_metadata(extra or {})}, existing,
                     default_weight)


@dataclass(frozen=True)
class _Plan:
    """What authoring reads from the composed stage before anything is written."""

    mesh: Usd.Prim
    n: int
    order: list[str]
    targets: dict[str, Sdf.Path]
    children: set[str]
    skel_root_retype: Sdf.Path | None
    skel_root: Sdf.Path
    skeleton: Sdf.Path | None
    animation: Sdf.Path | None
    anim_names: list[str]
    anim_default: list[float] | None
    anim_samples: dict[float, list[float]]
    mesh_has_api: bool
    skeleton_has_api: bool


def _mesh_point_count(prim: Usd.Prim, file: str) -> int:
    points = _value_at_default(UsdGeom.Mesh(prim).GetPointsAttr())
    if points is None or not len(points):
        raise AssetError("has no points", file=file, field=f"{prim.GetPath()}.points")
    return len(points)


def _plan(stage: Usd.Stage, mesh_path: Sdf.Path, file: str, fail) -> _Plan:
    prim = stage.GetPrimAtPath(mesh_path)
    if not prim or not prim.IsA(UsdGeom.Mesh):
        what = "no prim" if not prim else f"a {prim.GetTypeName() or 'typeless prim'}"
        raise AssetError(f"{mesh_path} is {what}, not a Mesh", file=file, field=str(mesh_path))
    n = _mesh_point_count(prim, file)
    binding = UsdSkel.BindingAPI(prim)
    names_attr = binding.GetBlendShapesAttr()
    names = [str(x) for x in (names_attr.Get() or [])] if names_attr else []
    rel = binding.GetBlendShapeTargetsRel()
    targets = list(rel.GetTargets()) if rel else []
    existing = dict(zip(names, targets)) if len(names) == len(targets) else {}

    skel_root = None
    ancestor = prim.GetParent()
    while ancestor and not ancestor.IsPseudoRoot():
        if ancestor.IsA(UsdSkel.Root):
            skel_root = ancestor.GetPath()
            break
        ancestor = ancestor.GetParent()
    retype = None
    if skel_root is None:
        parent = prim.GetParent()
        if parent.IsPseudoRoot():
            raise fail(f"{mesh_path} is a root prim; UsdSkel applies blendshapes only below a "
                       "SkelRoot, so the mesh needs a parent prim to become one", str(mesh_path))
        if parent.GetTypeName() not in ("", "Xform", "Scope"):
            raise fail(f"{mesh_path} is not under a SkelRoot and its parent is a "
                       f"{parent.GetTypeName()}, which cannot be made one", str(mesh_path))
        retype = skel_root = parent.GetPath()

    skeleton, animation = _skeleton_and_animation(prim)
    anim_names: list[str] = []
    anim_default = None
    anim_samples: dict[float, list[float]] = {}
    if animation is not None:
        anim = UsdSkel.Animation(animation)
        anim_names = [str(x) for x in (anim.GetBlendShapesAttr().Get() or [])]
        weights_attr = anim.GetBlendShapeWeightsAttr()
        value = weights_attr.Get(Usd.TimeCode.Default())
        anim_default = None if value is None else [float(w) for w in value]
        for time in weights_attr.GetTimeSamples():
            anim_samples[time] = [float(w) for w in weights_attr.Get(time)]
    return _Plan(prim, n, names, existing, {c.GetName() for c in prim.GetAllChildren()},
                 retype, skel_root, None if skeleton is None else skeleton.GetPath(),
                 None if animation is None else animation.GetPath(), anim_names, anim_default,
                 anim_samples, prim.HasAPI(UsdSkel.BindingAPI),
                 skeleton is not None and skeleton.HasAPI(UsdSkel.BindingAPI))


def _unique(name: str, taken: set[str]) -> str:
    base = Tf.MakeValidIdentifier(name) or "shape"
    candidate, k = base, 1
    while candidate in taken:
        candidate, k = f"{base}_{k}", k + 1
    taken.add(candidate)
    return candidate


def _spec(layer: Sdf.Layer, path: Sdf.Path, type_name: str | None = None, *,
          define: bool = False) -> Sdf.PrimSpec:
    spec = layer.GetPrimAtPath(path) or Sdf.CreatePrimInLayer(layer, path)
    if define:
        spec.specifier = Sdf.SpecifierDef
    if type_name is not None:
        spec.typeName = type_name
    return spec


def _set_attr(spec: Sdf.PrimSpec, name: str, type_name, value, *, uniform: bool = True,
              custom: bool = False, info: Mapping[str, Any] | None = None) -> Sdf.AttributeSpec:
    attr = spec.attributes.get(name) if name in spec.attributes else None
    if attr is not None and attr.typeName != type_name:
        spec.RemoveProperty(attr)
        attr = None
    if attr is None:
        attr = Sdf.AttributeSpec(spec, name, type_name,
                                 Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying,
                                 custom)
    attr.default = value
    for key, item in (info or {}).items():
        attr.SetInfo(key, item)
    return attr


def _set_rel(spec: Sdf.PrimSpec, name: str, targets: list[Sdf.Path]) -> None:
    rel = spec.relationships.get(name) if name in spec.relationships else None
    if rel is None:
        rel = Sdf.RelationshipSpec(spec, name, False)
    rel.targetPathList.ClearEditsAndMakeExplicit()
    rel.targetPathList.explicitItems = targets


def _apply_api(spec: Sdf.PrimSpec, api: str) -> None:
    current = spec.GetInfo("apiSchemas") if spec.HasInfo("apiSchemas") else Sdf.TokenListOp()
    listop = Sdf.TokenListOp()
    if current.isExplicit:
        listop.explicitItems = list(dict.fromkeys([*current.explicitItems, api]))
    else:
        listop.prependedItems = list(dict.fromkeys([*current.prependedItems, api]))
        listop.appendedItems = list(current.appendedItems)
        listop.deletedItems = [x for x in current.deletedItems if x != api]
    spec.SetInfo("apiSchemas", listop)


def _vec3f(values: np.ndarray) -> Vt.Vec3fArray:
    return Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(values, dtype=np.float32).reshape(-1, 3))


def _author_shape(layer: Sdf.Layer, path: Sdf.Path, spec: ShapeSpec, n: int) -> None:
    offsets = np.asarray(spec.offsets, np.float64).astype(np.float32)
    arrays = [offsets]
    arrays += [np.asarray(x, np.float32) for x in (spec.normal_offsets,) if x is not None]
    for _, _, ib_offsets, ib_normals in spec.inbetweens:
        arrays += [np.asarray(ib_offsets, np.float32)]
        arrays += [np.asarray(ib_normals, np.float32)] if ib_normals is not None else []
    moving = np.flatnonzero(np.any(np.stack([a != 0 for a in arrays]).any(axis=0), axis=1))
    sparse = len(moving) < SPARSE_FRACTION * n
    if sparse and not len(moving):
        moving = np.zeros(1, np.int64)  # an empty shape: one zero offset, for strict readers
    pick = moving if sparse else slice(None)
    prim = _spec(layer, path, "BlendShape", define=True)
    _set_attr(prim, "offsets", Sdf.ValueTypeNames.Vector3fArray, _vec3f(offsets[pick]))
    if sparse:
        _set_attr(prim, "pointIndices", Sdf.ValueTypeNames.IntArray,
                  Vt.IntArray.FromNumpy(moving.astype(np.int32)))
    if spec.normal_offsets is not None:
        _set_attr(prim, "normalOffsets", Sdf.ValueTypeNames.Vector3fArray,
                  _vec3f(np.asarray(spec.normal_offsets)[pick]))
    for name, weight, ib_offsets, ib_normals in spec.inbetweens:
        attr_name = f"inbetweens:{Tf.MakeValidIdentifier(name)}"
        _set_attr(prim, attr_name, Sdf.ValueTypeNames.Point3fArray,
                  _vec3f(np.asarray(ib_offsets)[pick]), info={"weight": float(weight)})
        if ib_normals is not None:
            _set_attr(prim, f"{attr_name}:normalOffsets", Sdf.ValueTypeNames.Vector3fArray,
                      _vec3f(np.asarray(ib_normals)[pick]), uniform=False)
    if spec.custom_data:
        prim.customData = dict(spec.custom_data)


def author_shapes(stage: Usd.Stage, mesh_path: str | Sdf.Path, specs: Sequence[ShapeSpec], *,
                  replace_list: bool = False, fail=None) -> list[Sdf.Path]:
    """Author ``specs`` onto the mesh at ``mesh_path`` in the stage's edit target (module doc,
    layer mode), inside one ``Sdf.ChangeBlock``; returns the BlendShape prim path of each spec.

    replace_list : the mesh's shape list becomes exactly ``specs`` (the writer); else the
        specs are added to the shapes the mesh has, a spec replacing the shape of its name.
    fail : ``(message, field) -> Exception`` for problems of the stage (default OutputError).
    """
    root = stage.GetRootLayer()
    file = root.realPath or root.identifier
    if fail is None:
        def fail(message, where):
            return OutputError(message, file=file, field=where)
    mesh_path = Sdf.Path(str(mesh_path))
    plan = _plan(stage, mesh_path, file, fail)
    n = plan.n
    for spec in specs:
        for label, values in (("offsets", spec.offsets), ("normal offsets", spec.normal_offsets),
                              *((f"inbetween {i[0]!r}", i[2]) for i in spec.inbetweens)):
            if values is None:
                continue
            if np.shape(values) != (n, 3):
                raise fail(f"shape {spec.name!r}: {label} have shape {np.shape(values)}, the mesh "
                           f"has {n} points", f"blendshapes.{spec.name}")
            if not np.isfinite(values).all():
                raise fail(f"shape {spec.name!r}: {label} are not finite",
                           f"blendshapes.{spec.name}")
    if len({s.name for s in specs}) != len(specs):
        raise fail("two shapes have the same name", "blendshapes")

    edit_target = stage.GetEditTarget()
    layer = edit_target.GetLayer()

    def mapped(path: Sdf.Path) -> Sdf.Path:
        return edit_target.MapToSpecPath(path)

    # Names and paths, decided before anything is written.
    taken = set(plan.children)
    paths: list[Sdf.Path] = []
    for spec in specs:
        if spec.existing is not None:
            paths.append(Sdf.Path(spec.existing))
        else:
            paths.append(mesh_path.AppendChild(_unique(spec.name, taken)))
    new_names = [s.name for s in specs]
    if replace_list:
        order = list(new_names)
        targets = dict(zip(new_names, paths))
    else:
        order = plan.order + [name for name in new_names if name not in plan.order]
        targets = {**plan.targets, **dict(zip(new_names, paths))}
    defaults = {s.name: float(s.default_weight) for s in specs}

    skeleton, animation = plan.skeleton, plan.animation
    new_skeleton = skeleton is None
    if new_skeleton:
        root_children = {c.GetName() for c in stage.GetPrimAtPath(plan.skel_root).GetAllChildren()
                         } if stage.GetPrimAtPath(plan.skel_root) else set()
        skeleton = plan.skel_root.AppendChild(_unique("Skel", root_children))
    new_animation = animation is None
    if new_animation:
        skel_prim = stage.GetPrimAtPath(skeleton)
        skel_children = {c.GetName() for c in skel_prim.GetAllChildren()} if skel_prim else set()
        animation = skeleton.AppendChild(_unique("Anim", skel_children))
        anim_names = list(order)
        anim_default = [defaults.get(name, 0.0) for name in order]
        anim_samples: dict[float, list[float]] = {}
    else:
        anim_names = plan.anim_names + [name for name in order if name not in plan.anim_names]
        extra = len(anim_names) - len(plan.anim_names)
        anim_default = None if plan.anim_default is None else plan.anim_default + [0.0] * extra
        if anim_default is None and not plan.anim_samples:
            anim_default = [0.0] * len(anim_names)
        anim_samples = {t: w + [0.0] * extra for t, w in plan.anim_samples.items()}

    with Sdf.ChangeBlock():
        if plan.skel_root_retype is not None:
            _spec(layer, mapped(plan.skel_root_retype), "SkelRoot")
        mesh_spec = _spec(layer, mapped(mesh_path))
        if not plan.mesh_has_api:
            _apply_api(mesh_spec, "SkelBindingAPI")
        for spec, path in zip(specs, paths):
            if spec.existing is None:
                _author_shape(layer, mapped(path), spec, n)
        _set_attr(mesh_spec, "skel:blendShapes", Sdf.ValueTypeNames.TokenArray,
                  Vt.TokenArray(order))
        _set_rel(mesh_spec, "skel:blendShapeTargets", [mapped(targets[name]) for name in order])
        if new_skeleton:
            _spec(layer, mapped(skeleton), "Skeleton", define=True)
            _set_rel(mesh_spec, "skel:skeleton", [mapped(skeleton)])
        skel_spec = _spec(layer, mapped(skeleton))
        anim_spec = _spec(layer, mapped(animation), "SkelAnimation" if new_animation else None,
                          define=new_animation)
        if new_animation:
            if not (plan.skeleton_has_api and not new_skeleton):
                _apply_api(skel_spec, "SkelBindingAPI")
            _set_rel(skel_spec, "skel:animationSource", [mapped(animation)])
        _set_attr(anim_spec, "blendShapes", Sdf.ValueTypeNames.TokenArray,
                  Vt.TokenArray(anim_names))
        weights = _set_attr(anim_spec, "blendShapeWeights", Sdf.ValueTypeNames.FloatArray,
                            None if anim_default is None else Vt.FloatArray(anim_default),
                            uniform=False)
        if anim_default is None:
            weights.ClearDefaultValue()
        for time, values in anim_samples.items():
            layer.SetTimeSample(weights.path, time, Vt.FloatArray(values))
    return paths


# ----------------------------------------------------------------------------------------------
# Validation


def validation_errors(stage: Usd.Stage) -> list[Any]:
    """Errors (not warnings) of every registered UsdValidation validator on ``stage``."""
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    context = UsdValidation.ValidationContext(validators)
    return [e for e in context.Validate(stage)
            if e.GetType() == UsdValidation.ValidationErrorType.Error]


def _error_key(error) -> tuple:
    sites = []
    for site in error.GetSites():
        if site.IsProperty():
            sites.append(str(site.GetProperty().GetPath()))
        elif site.IsPrim():
            sites.append(str(site.GetPrim().GetPath()))
    return (str(error.GetName()), tuple(sites))


def describe_error(error) -> str:
    return f"{error.GetName()}: {error.GetMessage()}"


def check_blendshapes(stage: Usd.Stage, paths: Sequence[Sdf.Path], n: int) -> list[str]:
    """``UsdSkelBlendShape.ValidatePointIndices`` on each shape; returns the problems."""
    problems = []
    for path in paths:
        shape = UsdSkel.BlendShape(stage.GetPrimAtPath(path))
        if not shape:
            problems.append(f"{path}: not a BlendShape")
            continue
        indices = shape.GetPointIndicesAttr().Get()
        if indices is not None:
            ok, reason = UsdSkel.BlendShape.ValidatePointIndices(indices, n)
            if not ok:
                problems.append(f"{path}.pointIndices: {reason}")
    return problems


# ----------------------------------------------------------------------------------------------
# Writing


def _option(options: Mapping[str, Any], key: str, kind, path: Path, choices=None):
    value = options.get(key)
    if value is None:
        return None
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise OutputError(f"writer option {key!r} must be a {getattr(kind, '__name__', kind)}, "
                          f"got {value!r}", file=str(path), field=f"options.{key}")
    if choices is not None and value not in choices:
        raise OutputError(f"writer option {key!r} must be one of {', '.join(choices)}, got "
                          f"{value!r}", file=str(path), field=f"options.{key}")
    return value


def _stage_settings(asset: FaceAsset, options, path: Path, *,
                    target_wins: bool = False) -> dict[str, Any]:
    """Stage metadata for the output (module doc); ``target_wins`` for layer mode."""
    document = asset.document if isinstance(asset.document, UsdDocument) else None
    known = dict(document.stage_metadata) if document else {}
    up_axis = _option(options, "up_axis", str, path, ("Y", "Z"))
    meters = _option(options, "meters_per_unit", int | float, path)
    if meters is not None and not (math.isfinite(meters) and meters > 0):
        raise OutputError("writer option 'meters_per_unit' must be a positive number",
                          file=str(path), field="options.meters_per_unit")
    if target_wins:
        up_axis = known.get("upAxis") or up_axis
        meters = known.get("metersPerUnit") or meters
    known["upAxis"] = up_axis or known.get("upAxis") or DEFAULT_UP_AXIS
    known["metersPerUnit"] = float(meters or known.get("metersPerUnit")
                                   or DEFAULT_METERS_PER_UNIT)
    return known


def _specs_for(asset: FaceAsset, n: int, *, reuse: Mapping[str, str] | None = None,
               digests: Mapping[str, str] | None = None) -> list[ShapeSpec]:
    defaults = asset.metadata.get("default_weights") or {}
    specs = []
    for shape in asset.blendshapes:
        existing = None
        if reuse and shape.name in reuse and digests and \
                digests.get(shape.name) == shape_digest(shape):
            existing = reuse[shape.name]
        weight = defaults.get(shape.name, 0.0)
        specs.append(shape_spec(shape, n, existing=existing,
                                default_weight=float(weight) if isinstance(weight, int | float)
                                and math.isfinite(weight) else 0.0))
    return specs


def _landmark_values(asset: FaceAsset, path: Path) -> tuple[list[str], np.ndarray] | None:
    landmarks = asset.metadata.get("landmarks")
    if not landmarks:
        return None
    points = getattr(landmarks, "points", landmarks)
    try:
        fdps = [str(f) for f in points]
        indices = np.array([int(points[f]) for f in points], dtype=np.int64)
    except (TypeError, ValueError) as exc:
        raise OutputError(f"landmarks metadata is not FDP -> vertex index ({exc})",
                          file=str(path), field="metadata.landmarks") from None
    n = asset.mesh.vertex_count
    if indices.size and (indices.min() < 0 or indices.max() >= n):
        raise OutputError(f"a landmark index is outside the mesh's 0..{n - 1}", file=str(path),
                          field="metadata.landmarks")
    return fdps, indices


def _author_landmarks(prim: Usd.Prim, values: tuple[list[str], np.ndarray]) -> None:
    fdps, indices = values
    prim.CreateAttribute(LANDMARK_FDPS_ATTR, Sdf.ValueTypeNames.StringArray, True,
                         Sdf.VariabilityUniform).Set(Vt.StringArray(fdps))
    prim.CreateAttribute(LANDMARK_INDICES_ATTR, Sdf.ValueTypeNames.IntArray, True,
                         Sdf.VariabilityUniform).Set(Vt.IntArray.FromNumpy(
                             indices.astype(np.int32)))


def _identifier(name: str | None, fallback: str) -> str:
    text = Tf.MakeValidIdentifier(name) if name else ""
    return text if text and text != "_" else fallback


def build_standalone(asset: FaceAsset, options: Mapping[str, Any], path: Path
                     ) -> tuple[Usd.Stage, list[Sdf.Path]]:
    """The standalone stage (module doc), in memory."""
    document = asset.document if isinstance(asset.document, UsdDocument) else None
    settings = _stage_settings(asset, options, path)
    mesh_model = asset.mesh
    if not len(mesh_model.face_vertex_counts):
        raise OutputError("the mesh has no faces to write", file=str(path), field="mesh")
    landmarks = _landmark_values(asset, path)
    stage = Usd.Stage.CreateInMemory()
    root_name = _identifier(document.root_name if document else None, "Face")
    mesh_name = _identifier(document.mesh_name if document else mesh_model.name, "Mesh")
    root = UsdSkel.Root.Define(stage, Sdf.Path.absoluteRootPath.AppendChild(root_name))
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.SetStageUpAxis(stage, settings["upAxis"])
    UsdGeom.SetStageMetersPerUnit(stage, settings["metersPerUnit"])
    for key in ("timeCodesPerSecond", "framesPerSecond"):
        if key in settings:
            stage.SetMetadata(key, settings[key])
    layer = stage.GetRootLayer()
    layer.customLayerData = {"fmc_pipeline": __version__}

    mesh = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild(mesh_name))
    points = _vec3f(mesh_model.points)
    mesh.CreatePointsAttr(points)
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(
        mesh_model.face_vertex_counts.astype(np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(
        mesh_model.face_vertex_indices.astype(np.int32)))
    mesh.CreateExtentAttr(UsdGeom.PointBased.ComputeExtent(points))
    attributes = dict(document.mesh_attributes) if document else {}
    attributes.setdefault("subdivisionScheme", "none")
    for name, value in attributes.items():
        mesh.GetPrim().GetAttribute(name).Set(value)
    if document is not None:
        if not np.allclose(document.local_to_world, np.eye(4), rtol=0, atol=1e-12):
            mesh.AddTransformOp().Set(Gf.Matrix4d(document.local_to_world.tolist()))
        api = UsdGeom.PrimvarsAPI(mesh.GetPrim())
        for pv in document.primvars:
            primvar = api.CreatePrimvar(pv.name, Sdf.ValueTypeNames.Find(pv.type_name),
                                        pv.interpolation, pv.element_size)
            primvar.Set(pv.value)
            if pv.indices is not None:
                primvar.SetIndices(pv.indices)
    if landmarks is not None:
        _author_landmarks(mesh.GetPrim(), landmarks)
    UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    paths = author_shapes(stage, mesh.GetPath(), _specs_for(asset, mesh_model.vertex_count),
                          replace_list=True,
                          fail=lambda m, f: OutputError(m, file=str(path), field=f))
    return stage, paths


def build_layer(asset: FaceAsset, options: Mapping[str, Any], path: Path
                ) -> tuple[Sdf.Layer, Usd.Stage, list[Sdf.Path], str]:
    """The layer-mode layer (module doc), sublayering the target by absolute path; returns it,
    the composed stage, the shape paths and the relative sublayer path to write."""
    document = asset.document
    if not isinstance(document, UsdDocument) or document.path is None:
        raise OutputError("mode 'layer' needs a target read from a USD file (this one came from "
                          f"{asset.format or 'elsewhere'}); use mode 'standalone'",
                          file=str(path), field="options.mode")
    target = document.path
    if not target.is_file():
        raise OutputError(f"the target {target} is gone", file=str(path), field="options.mode")
    anchor = Path(options.get("final_path") or path).absolute()
    if _same_path(anchor, target):
        raise OutputError("the layer would overwrite the target it sublayers", file=str(path))
    try:
        relative = os.path.relpath(target, anchor.parent).replace(os.sep, "/")
    except ValueError:
        relative = str(target)
    if not relative.startswith(("/", "./", "../")):
        relative = "./" + relative
    settings = _stage_settings(asset, options, path, target_wins=True)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths.append(str(target))
    layer.customLayerData = {"fmc_pipeline": __version__}
    stage = Usd.Stage.Open(layer)
    for key in _STAGE_KEYS:
        if key in settings:
            if key == "defaultPrim":
                layer.defaultPrim = settings[key]
            else:
                layer.pseudoRoot.SetInfo(key, settings[key])
    mesh_prim = stage.GetPrimAtPath(document.mesh_path)
    if not mesh_prim or not mesh_prim.IsA(UsdGeom.Mesh):
        raise OutputError(f"the target has no mesh at {document.mesh_path} any more",
                          file=str(path), field=document.mesh_path)
    n = _mesh_point_count(mesh_prim, str(target))
    if n != asset.mesh.vertex_count:
        raise OutputError(f"the face has {asset.mesh.vertex_count} vertices but the target mesh "
                          f"{document.mesh_path} now has {n}", file=str(path), field="mesh")
    landmarks = _landmark_values(asset, path)
    paths = author_shapes(stage, document.mesh_path,
                          _specs_for(asset, n, reuse=document.shape_prims,
                                     digests=document.shape_digests),
                          replace_list=True,
                          fail=lambda m, f: OutputError(m, file=str(path), field=f))
    if landmarks is not None and _read_landmarks(mesh_prim, n, str(target)) != dict(
            zip(landmarks[0], landmarks[1].tolist())):
        _author_landmarks(mesh_prim, landmarks)
    return layer, stage, paths, relative


def _same_path(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _check_stage(stage: Usd.Stage, paths, n: int, path: Path, baseline: set | None = None):
    errors = [e for e in validation_errors(stage)
              if baseline is None or _error_key(e) not in baseline]
    problems = [describe_error(e) for e in errors] + check_blendshapes(stage, paths, n)
    if problems:
        raise OutputError(f"the written stage fails validation: {'; '.join(problems[:5])}"
                          + (f" (and {len(problems) - 5} more)" if len(problems) > 5 else ""),
                          file=str(path))


def _temp_name(path: Path, suffix: str) -> Path:
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    return Path(name)


def _fsync_replace(temp: Path, path: Path) -> None:
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(temp, 0o666 & ~umask)
    with open(temp, "rb") as handle:
        os.fsync(handle.fileno())
    os.replace(temp, path)


def _export(layer: Sdf.Layer, path: Path, *, sublayer: str | None = None) -> None:
    """Export ``layer`` atomically to ``path`` (.usd -> crate); ``sublayer`` replaces the first
    sublayer path in the written file (a copy is exported, the open stage is not recomposed)."""
    suffix = path.suffix.lower()
    temp = _temp_name(path, suffix)
    try:
        if sublayer is not None:
            copy = Sdf.Layer.CreateAnonymous(suffix)
            copy.TransferContent(layer)
            copy.subLayerPaths[0] = sublayer
            layer = copy
        ok = layer.Export(str(temp), comment=f"fmc-pipeline {__version__}",
                          args={"format": "usdc"} if suffix == ".usd" else {})
        if not ok:
            raise OutputError("USD could not export the layer", file=str(path))
        _fsync_replace(temp, path)
    except Tf.ErrorException as exc:
        raise OutputError(f"cannot write: {_usd_message(exc)}", file=str(path)) from None
    finally:
        temp.unlink(missing_ok=True)


def _package(layer: Sdf.Layer, path: Path) -> None:
    """Export to a temp folder, package as .usdz into a temp file beside ``path``, rename (a
    layer-mode layer's target goes into the package too: the packager gathers dependencies)."""
    folder = Path(tempfile.mkdtemp(prefix=f".{path.stem}.", dir=path.parent))
    temp = _temp_name(path, ".usdz")
    try:
        inner = folder / f"{_identifier(path.stem, 'face')}.usdc"
        if not layer.Export(str(inner), comment=f"fmc-pipeline {__version__}"):
            raise OutputError("USD could not export the layer", file=str(path))
        temp.unlink()
        if not UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(inner)), str(temp)):
            raise OutputError("USD could not make the .usdz package", file=str(path))
        _check_package(temp, path)
        _fsync_replace(temp, path)
    except Tf.ErrorException as exc:
        raise OutputError(f"cannot write: {_usd_message(exc)}", file=str(path)) from None
    finally:
        temp.unlink(missing_ok=True)
        shutil.rmtree(folder, ignore_errors=True)


def _check_package(temp: Path, path: Path) -> None:
    stage = Usd.Stage.Open(str(temp))
    errors = validation_errors(stage)
    del stage
    # The package's layers must not stay registered under the temp name.
    if errors:
        raise OutputError("the .usdz package fails validation: "
                          + "; ".join(describe_error(e) for e in errors[:5]), file=str(path))


def write_usd(path: Path, asset: FaceAsset, options: dict[str, Any]) -> list[Path]:
    """Write ``asset`` as .usd/.usda/.usdc/.usdz (module doc); returns the file written."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise OutputError(f"USD output must end in {', '.join(SUFFIXES)}", file=str(path))
    mode = _option(options, "mode", str, path, _MODES) or "standalone"
    for shape in asset.blendshapes:
        if not np.isfinite(shape.deltas).all():
            raise OutputError(f"blendshape '{shape.name}' has non-finite deltas", file=str(path),
                              field="blendshapes")
    path.parent.mkdir(parents=True, exist_ok=True)
    n = asset.mesh.vertex_count
    try:
        if mode == "layer":
            layer, stage, paths, relative = build_layer(asset, options, path)
            target = asset.document.path
            baseline = {_error_key(e) for e in validation_errors(open_stage(target))}
            _check_stage(stage, paths, n, path, baseline)
            if suffix == ".usdz":
                _package(layer, path)
            else:
                _export(layer, path, sublayer=relative)
        else:
            stage, paths = build_standalone(asset, options, path)
            _check_stage(stage, paths, n, path)
            if suffix == ".usdz":
                _package(stage.GetRootLayer(), path)
            else:
                _export(stage.GetRootLayer(), path)
    except Tf.ErrorException as exc:
        raise OutputError(f"USD refused the data: {_usd_message(exc)}", file=str(path)) from None
    return [path]


register(Adapter("usd", SUFFIXES, read=read_usd, write=write_usd,
                 options={"mode": _MODES, "up_axis": ("Y", "Z"), "meters_per_unit": float}))


def _bake_joints(stage: Usd.Stage, animation) -> None:
    """Head and eye rotations as joints with rigid skinning (animate.joint_bake): a static
    ``root`` joint, under it ``head`` (about 7.1) and the eyes (about their centres); every
    vertex weighs 1 on one joint. Nothing is authored when nothing turns."""
    from ..animate import joint_bake

    bake = joint_bake(animation)
    if not bake.joints:
        return
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
    mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    joints = Vt.TokenArray(["root", *(f"root/{j}" for j in bake.joints)])
    # Gf matrices act on row vectors: the transpose of the bake's column-vector matrices.
    bind = [Gf.Matrix4d(1.0)] + [Gf.Matrix4d(m.T.tolist()) for m in bake.bind]
    rest = [Gf.Matrix4d(1.0)] + [Gf.Matrix4d(1.0).SetTranslate(Gf.Vec3d(*t.tolist()))
                                 for t in bake.translations]
    skel.CreateJointsAttr(joints)
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray(bind))
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray(rest))
    anim.CreateJointsAttr(joints)
    translations = np.vstack([np.zeros((1, 3)), bake.translations]).astype(np.float32)
    anim.CreateTranslationsAttr(Vt.Vec3fArray.FromNumpy(translations))
    anim.CreateScalesAttr(Vt.Vec3hArray([Gf.Vec3h(1, 1, 1)] * len(joints)))
    rotations = anim.CreateRotationsAttr()
    for frame in range(animation.n_frames):
        quats = [Gf.Quatf(1.0)] + [Gf.Quatf(float(q[3]), float(q[0]), float(q[1]), float(q[2]))
                                   for q in bake.rotations[frame]]
        rotations.Set(Vt.QuatfArray(quats), Usd.TimeCode(float(frame)))
    binding = UsdSkel.BindingAPI(mesh)
    indices = (np.where(bake.vertex_joint < 0, -1, bake.vertex_joint) + 1).astype(np.int32)
    binding.CreateJointIndicesPrimvar(False, 1).Set(Vt.IntArray.FromNumpy(indices))
    binding.CreateJointWeightsPrimvar(False, 1).Set(
        Vt.FloatArray.FromNumpy(np.ones(len(indices), dtype=np.float32)))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))


def write_animated_usd(path: Path, asset: FaceAsset, animation) -> tuple[list[Path], list[str]]:
    """A standalone stage (as :func:`write_usd`) whose SkelAnimation carries the weights of every
    frame as ``blendShapeWeights`` time samples (frame k at time code k, ``timeCodesPerSecond``
    = the stream's fps), and the head and eye rotations as joints with rigid skinning.

    animation : :class:`fmc_pipeline.animate.Animation` built for ``asset``.
    """
    path = Path(path)
    if path.suffix.lower() not in (".usd", ".usda", ".usdc"):
        raise OutputError("animated USD output must end in .usd, .usda or .usdc", file=str(path))
    warnings: list[str] = []
    try:
        stage, paths = build_standalone(asset, {}, path)
        _bake_joints(stage, animation)
        anims = [UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation)]
        if len(anims) != 1:
            raise OutputError(f"expected one SkelAnimation, found {len(anims)}", file=str(path))
        anim = anims[0]
        order = list(anim.GetBlendShapesAttr().Get())
        column = {name: k for k, name in enumerate(animation.shape_names)}
        attr = anim.GetBlendShapeWeightsAttr()
        weights = np.zeros((animation.n_frames, len(order)), dtype=np.float32)
        for k, name in enumerate(order):
            if name in column:
                weights[:, k] = animation.weights[:, column[name]]
        for frame in range(animation.n_frames):
            attr.Set(Vt.FloatArray.FromNumpy(weights[frame]), Usd.TimeCode(float(frame)))
        stage.SetTimeCodesPerSecond(float(animation.fps))
        stage.SetFramesPerSecond(float(animation.fps))
        stage.SetStartTimeCode(0.0)
        stage.SetEndTimeCode(float(max(0, animation.n_frames - 1)))
        _check_stage(stage, paths, asset.mesh.vertex_count, path)
        path.parent.mkdir(parents=True, exist_ok=True)
        _export(stage.GetRootLayer(), path)
    except Tf.ErrorException as exc:
        raise OutputError(f"USD refused the data: {_usd_message(exc)}", file=str(path)) from None
    return [path], warnings
