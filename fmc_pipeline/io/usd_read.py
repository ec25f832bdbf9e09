"""USD reading: one UsdGeomMesh and its UsdSkel blendshapes into a FaceAsset, or every mesh of
an asset as one face in world space, and a straightforward evaluator of UsdSkel blendshapes
(see io/usd.py for the format's rules)."""

from __future__ import annotations

import bisect
import contextlib
import dataclasses
import hashlib
import math
import os
import re
import sys
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdUtils, Vt

from .. import budgets
from ..errors import AssetError
from ..model import BlendShape, FaceAsset, Mesh
from . import ReadOptions, trust, usd_crate, usd_probe

LANDMARK_FDPS_ATTR = "fmc:landmarks:fdps"
LANDMARK_INDICES_ATTR = "fmc:landmarks:indices"
# what a landmarks file's "detected_by" says (model.Landmarks), kept on the mesh with its points
LANDMARK_DETECTED_ATTR = "fmc:landmarks:detectedBy"
DETECTED_BY_LIMIT = 500  # characters, as the landmarks schema allows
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


@dataclass(frozen=True, eq=False)
class UsdAvatarDocument:
    """A USD asset read as several meshes (every Mesh prim of it, or the ones named): the face
    is their concatenation in world space (stage units, stage up axis), in this order.

    parts : one :class:`UsdDocument` per mesh, as :func:`read_prim` reads it (its own
        local-to-world matrix, attributes, primvars, shape prims); its ``shape_digests`` are
        of the mesh's world-space deltas (what a writer compares, without a round trip).
    names : each mesh's name in the face (its prim name; its path where two share a name).
    starts : where each mesh's vertices begin in the face (and the total at the end).
    """

    path: Path | None
    stage_metadata: dict[str, Any]
    parts: tuple[UsdDocument, ...]
    names: tuple[str, ...]
    starts: tuple[int, ...]

    @property
    def vertex_count(self) -> int:
        return self.starts[-1]

    @property
    def local_to_world(self) -> np.ndarray:
        """The face is in world space already (units.py maps it from there)."""
        return np.eye(4)

    @property
    def root_name(self) -> str | None:
        return self.parts[0].root_name

    def mesh_pieces(self) -> list[tuple[str, np.ndarray]]:
        """(mesh name, vertex indices) per mesh, as GltfDocument gives its meshes: what the
        role defaults (cloning/roles.py), the preview and the writers see."""
        return [(name, np.arange(a, b))
                for name, a, b in zip(self.names, self.starts, self.starts[1:])]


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


def _package_file(reference: str) -> str:
    """``pkg.usdz[inner.usda]`` names a file inside a package: the package is what is read."""
    return reference.split("[", 1)[0] if reference.endswith("]") else reference


@contextlib.contextmanager
def _usd_warnings_held() -> Iterator[None]:
    """USD prints its warnings (unresolved asset paths, sublayer cycles) straight to the
    terminal, which would break the one-line error; while a delegate is installed it does not.
    What matters is reported by our own checks."""
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        with _raw_stderr_held():
            yield
    finally:
        del delegate


@contextlib.contextmanager
def _raw_stderr_held() -> Iterator[None]:
    """Some usd-core messages bypass its diagnostic system and go to file descriptor 2 (a
    hostile crate made it print ``failed call to posix_madvise(...)`` beside the one-line error);
    while usd-core reads, descriptor 2 points at a scratch file that is then dropped. Nested
    holds keep the outermost one."""
    global _STDERR_HELD
    if _STDERR_HELD:
        yield
        return
    sys.stderr.flush()
    saved = os.dup(2)
    # an anonymous in-memory file: no path is opened (nothing outside the roots, nothing left)
    scratch = (os.memfd_create("fmc-usd-stderr") if hasattr(os, "memfd_create")
               else os.dup(tempfile.TemporaryFile().fileno()))
    try:
        os.dup2(scratch, 2)
        _STDERR_HELD = True
        try:
            yield
        finally:
            _STDERR_HELD = False
            os.dup2(saved, 2)
    finally:
        os.close(scratch)
        os.close(saved)


_STDERR_HELD = False


def dependencies(path: str | os.PathLike[str]) -> list[Path]:
    """Every file the stage at ``path`` reads (its layers, then asset paths such as textures),
    each checked by the trust boundary before it is opened: a sublayer, reference or payload
    must resolve inside the root layer's folder or an allowed root, and so must every asset path
    (a .usdz packager would otherwise pack whatever file a layer names)."""
    _probe_once(path)
    with _usd_warnings_held():
        try:
            return _dependencies(Path(path).absolute(), str(path))
        except Tf.ErrorException as exc:  # a corrupt crate value met while listing layers
            raise AssetError(f"cannot open as USD: {_usd_message(exc)}", file=str(path)) from None


_PROBED: set[tuple[str, int, int]] = set()


def _probe_once(path: str | os.PathLike[str]) -> None:
    """Every usd-core step of a read (listing the layers, composing the stage, walking its
    prims) first runs in a forked child (:mod:`usd_probe`): a file that aborts usd-core is
    refused in one line. Once per file version per process."""
    try:
        info = os.stat(path)
    except OSError:
        return  # the trust boundary names what is wrong
    key = (str(Path(path).resolve()), info.st_mtime_ns, info.st_size)
    if key in _PROBED:
        return

    def open_all() -> None:
        with _usd_warnings_held():
            _dependencies(Path(path).absolute(), str(path))
            stage = Usd.Stage.Open(str(path), Usd.Stage.LoadAll)
            for prim in stage.Traverse():
                prim.GetPropertyNames()

    usd_probe.guarded(open_all, str(path))
    _PROBED.add(key)


def _dependencies(root: Path, file: str) -> list[Path]:
    trust.check_input(root)
    layers: dict[Path, None] = {root.parent.resolve() / root.name: None}
    queue = [root]
    while queue:
        current = queue.pop()
        usd_crate.check_layer(current, file)  # compressed arrays bounded before USD reads any
        try:
            layer = Sdf.Layer.FindOrOpen(str(current))
        except Tf.ErrorException as exc:
            raise AssetError(f"cannot open as USD: {_usd_message(exc)}", file=file) from None
        if layer is None:
            where = "" if current == root else f" {current}"
            raise AssetError(f"cannot open{where} as USD", file=file)
        if not layer.dirty and not layer.anonymous:
            layer.Reload()  # Sdf shares open layers by path; the file may have changed
        for reference in sorted(layer.GetCompositionAssetDependencies()):
            if not reference:
                continue
            named = trust.named_file(_package_file(reference), current,
                                     f"{current.name}: sublayer/reference/payload",
                                     uri=False, root_asset=root)
            if named not in layers:
                layers[named] = None
                queue.append(named)
    try:
        _, assets, _ = UsdUtils.ComputeAllDependencies(Sdf.AssetPath(str(root)))
    except Tf.ErrorException as exc:
        raise AssetError(f"cannot open as USD: {_usd_message(exc)}", file=file) from None
    found = [*layers]
    for asset in assets:
        asset = Sdf.AssetPath(asset).path if not isinstance(asset, str) else asset
        named = trust.named_file(_package_file(asset), root, "asset path", uri=False,
                                 must_exist=False)
        if named not in layers:
            found.append(named)
    return found


def open_stage(path: str | os.PathLike[str]) -> Usd.Stage:
    """Open ``path`` fresh: layers of it that this process has open already are reloaded from
    disk first (Sdf shares open layers by path, and a file may have been replaced since). Every
    file it names passes the trust boundary first (:func:`dependencies`)."""
    with _usd_warnings_held():
        return _open_stage(path)


def _open_stage(path: str | os.PathLike[str]) -> Usd.Stage:
    file = str(path)
    dependencies(path)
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
    # compressed crate arrays were bounded before the layer was opened (usd_crate); this caps
    # text layers' arrays and the copy and everything built from it (decision 011)
    cap = 8 * budgets.current().vertices  # face-vertex indices run ~6x the vertices
    if hasattr(value, "__len__") and len(value) > cap:
        raise AssetError(f"holds {len(value)} elements, more than 8 x the vertices limit "
                         f"({cap}; raise it with --limit vertices=N)", file=file, field=where)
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
        listing = ", ".join(str(m.GetPath()) for m in (named or meshes)) or "(no meshes)"
        if not named:  # worded as the glTF reader words it
            raise AssetError(f"no mesh named {selector!r}; the stage has: {listing}", file=file,
                             field="mesh")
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


def _read_detected_by(prim: Usd.Prim, file: str) -> str | None:
    """The detector that placed the prim's feature points, or None (placed by hand)."""
    attr = prim.GetAttribute(LANDMARK_DETECTED_ATTR)
    value = _value_at_default(attr) if attr else None
    if value is None:
        return None
    field = f"{prim.GetPath()}.{LANDMARK_DETECTED_ATTR}"
    if not isinstance(value, str) or not 0 < len(value) <= DETECTED_BY_LIMIT:
        raise AssetError(f"must be text of 1 to {DETECTED_BY_LIMIT} characters", file=file,
                         field=field)
    return value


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
        detected_by = _read_detected_by(prim, file)
        if detected_by is not None:
            metadata["landmarks_detected_by"] = detected_by
    weights = _default_weights(prim)
    if weights:
        metadata["default_weights"] = weights
    info = stage_metadata(stage)
    metadata["usd"] = {"up_axis": info.get("upAxis"), "meters_per_unit": info.get("metersPerUnit"),
                       "default_prim": info.get("defaultPrim"), "mesh": str(prim.GetPath())}
    # What the coordinates mean, with UsdGeom's fallbacks where the stage authors nothing.
    metadata["units"] = {"meters_per_unit": float(UsdGeom.GetStageMetersPerUnit(stage)),
                         "up_axis": str(UsdGeom.GetStageUpAxis(stage))}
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


def find_meshes(stage: Usd.Stage, selector: str | list[str] | None, file: str
                ) -> list[Usd.Prim]:
    """The mesh prims that form the face: the ones ``selector`` names (each as
    :func:`find_mesh` finds one), else the whole asset (:func:`asset_meshes`)."""
    if isinstance(selector, list | tuple) and len(selector) > 1:
        prims = [find_mesh(stage, item, file) for item in selector]
        paths = [str(p.GetPath()) for p in prims]
        twice = sorted({p for p in paths if paths.count(p) > 1})
        if twice:
            raise AssetError(f"{', '.join(twice)} is named twice", file=file, field="mesh")
        return prims
    if selector is not None and not (isinstance(selector, list | tuple) and not selector):
        return [find_mesh(stage, selector, file)]
    return asset_meshes(stage, file)


def asset_meshes(stage: Usd.Stage, file: str) -> list[Usd.Prim]:
    """Every mesh of the asset, when no mesh is named: the meshes under the defaultPrim (what
    a reference to the file brings in), else the meshes under the one SkelRoot that holds the
    skinned meshes, else every mesh of the stage; guide and proxy meshes are left out (they
    are not rendered) unless nothing else is there."""
    meshes = mesh_candidates(stage)
    if not meshes:
        raise AssetError("the stage has no Mesh prim", file=file)
    if len(meshes) == 1:
        return meshes
    default = stage.GetDefaultPrim()
    if default and default.IsValid():
        scope = [m for m in meshes if m.GetPath().HasPrefix(default.GetPath())] or meshes
    else:
        roots = {_skel_root(m) for m in meshes if m.HasAPI(UsdSkel.BindingAPI)}
        scope = meshes
        if len(roots) == 1 and None not in roots:
            (root,) = roots
            scope = [m for m in meshes if m.GetPath().HasPrefix(root)]
    rendered = [m for m in scope if UsdGeom.Imageable(m).ComputePurpose()
                in (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)]
    return rendered or scope


def _skel_root(prim: Usd.Prim) -> Sdf.Path | None:
    ancestor = prim.GetParent()
    while ancestor and not ancestor.IsPseudoRoot():
        if ancestor.IsA(UsdSkel.Root):
            return ancestor.GetPath()
        ancestor = ancestor.GetParent()
    return None


def read_prims(prims: Sequence[Usd.Prim], file: str | None = None) -> FaceAsset:
    """Several mesh prims of one stage as one face (:class:`UsdAvatarDocument`): each read by
    :func:`read_prim` (every check of one mesh applies), then put in world space by its own
    local-to-world matrix and concatenated, as the glTF reader concatenates its nodes. A shape
    some meshes lack is zero on them; an inbetween some meshes lack is, on them, the shape at
    that weight (UsdSkel's linear blend without it, so every mesh evaluates as before)."""
    if len(prims) == 1:
        return read_prim(prims[0], file)
    stage = prims[0].GetStage()
    root = stage.GetRootLayer()
    file = file or (root.realPath or root.identifier)
    assets, names_seen, total = [], {}, 0
    for prim in prims:  # the budgets count the whole asset, mesh by mesh as it is read
        assets.append(read_prim(prim, file))
        total += assets[-1].mesh.vertex_count
        names_seen.update(dict.fromkeys(s.name for s in assets[-1].blendshapes))
        budgets.check_shape_memory(len(names_seen), total, file=file)
    counts = [a.mesh.vertex_count for a in assets]
    starts = tuple(int(x) for x in np.concatenate([[0], np.cumsum(counts)]))
    order = list(names_seen)
    worlds = [a.document.local_to_world for a in assets]
    names = _piece_names([str(p.GetPath()) for p in prims])
    points, counts_all, indices_all, groups = [], [], [], {}
    for k, (asset, world) in enumerate(zip(assets, worlds)):
        mesh, span = asset.mesh, np.arange(starts[k], starts[k + 1])
        points.append(mesh.points @ world[:3, :3] + world[3, :3])
        counts_all.append(mesh.face_vertex_counts)
        indices_all.append(mesh.face_vertex_indices + starts[k])
        groups[names[k]] = span
        groups.setdefault(asset.document.mesh_path, span)
        for group, vertices in mesh.groups.items():
            groups[f"{names[k]}/{group}"] = vertices + starts[k]
    shapes = [_merged_shape(name, assets, worlds, starts) for name in order]
    metadata = dict(assets[0].metadata)
    metadata.pop("landmarks", None)
    metadata.pop("landmarks_detected_by", None)
    detected = [a.metadata["landmarks_detected_by"] for a in assets
                if "landmarks_detected_by" in a.metadata]
    if detected:
        metadata["landmarks_detected_by"] = detected[0]
    metadata["usd"] = {**metadata["usd"], "mesh": [a.document.mesh_path for a in assets]}
    landmarks: dict[str, int] = {}
    weights: dict[str, float] = {}
    for k, asset in enumerate(assets):
        for fdp, index in (asset.metadata.get("landmarks") or {}).items():
            if fdp in landmarks:
                raise AssetError(f"feature point {fdp} is on two meshes",
                                 file=file, field=f"{asset.document.mesh_path}."
                                 f"{LANDMARK_FDPS_ATTR}")
            landmarks[fdp] = index + starts[k]
        for shape, weight in (asset.metadata.get("default_weights") or {}).items():
            weights.setdefault(shape, weight)
    if landmarks:
        metadata["landmarks"] = landmarks
    metadata.pop("default_weights", None)
    if weights:
        metadata["default_weights"] = weights
    parts = tuple(dataclasses.replace(a.document, shape_digests={
        s.name: shape_digest(_slice(s, starts[k], starts[k + 1]))
        for s in shapes}) for k, a in enumerate(assets))
    document = UsdAvatarDocument(assets[0].document.path, assets[0].document.stage_metadata,
                                 parts, tuple(names), starts)
    default = stage.GetDefaultPrim()
    face = Mesh(np.vstack(points), np.concatenate(counts_all), np.concatenate(indices_all),
                name=default.GetName() if default else Path(file).stem, groups=groups,
                source=file)
    return FaceAsset(face, tuple(shapes), file, "usd", document, metadata)


def _piece_names(paths: list[str]) -> list[str]:
    """Each mesh's prim name, or its path where two meshes share the name."""
    names = [Sdf.Path(p).name for p in paths]
    return [n if names.count(n) == 1 else p for n, p in zip(names, paths)]


def _slice(shape: BlendShape, start: int, stop: int) -> BlendShape:
    """One mesh's part of a shape of the face (deltas, normal offsets, inbetweens)."""
    metadata = dict(shape.metadata)
    if metadata.get("normal_offsets") is not None:
        metadata["normal_offsets"] = np.asarray(metadata["normal_offsets"])[start:stop]
    if metadata.get("inbetweens"):
        metadata["inbetweens"] = [
            {**ib, "offsets": np.asarray(ib["offsets"])[start:stop],
             "normal_offsets": None if ib.get("normal_offsets") is None
             else np.asarray(ib["normal_offsets"])[start:stop]}
            for ib in metadata["inbetweens"]]
    return BlendShape(shape.name, shape.deltas[start:stop], metadata)


def _merged_shape(name: str, assets: list[FaceAsset], worlds: list[np.ndarray],
                  starts: tuple[int, ...]) -> BlendShape:
    """Shape ``name`` over every mesh, in world space (read_prims)."""
    total = starts[-1]
    deltas = np.zeros((total, 3))
    normals = None
    inbetweens: dict[float, dict[str, Any]] = {}
    metadata: dict[str, Any] = {}
    own = [next((s for s in a.blendshapes if s.name == name), None) for a in assets]
    for shape in own:
        for ib in (shape.metadata.get("inbetweens") or ()) if shape else ():
            inbetweens.setdefault(ib["weight"], {"name": ib["name"], "weight": ib["weight"],
                                                 "offsets": np.zeros((total, 3)),
                                                 "normal_offsets": None})
    for k, (shape, world) in enumerate(zip(own, worlds)):
        if shape is None:
            continue
        span = slice(starts[k], starts[k + 1])
        linear, turn = world[:3, :3], _rotation(world[:3, :3])
        for key, value in shape.metadata.items():
            if key not in ("normal_offsets", "inbetweens"):
                metadata.setdefault(key, value)
        deltas[span] = shape.deltas @ linear
        shape_normals = shape.metadata.get("normal_offsets")
        if shape_normals is not None:
            normals = np.zeros((total, 3)) if normals is None else normals
            normals[span] = np.asarray(shape_normals) @ turn
        given = {ib["weight"]: ib for ib in shape.metadata.get("inbetweens") or ()}
        for weight, merged in inbetweens.items():
            ib = given.get(weight)
            offsets = ib["offsets"] if ib else weight * shape.deltas
            merged["offsets"][span] = np.asarray(offsets) @ linear
            ib_normals = ib.get("normal_offsets") if ib else (
                None if shape_normals is None else weight * np.asarray(shape_normals))
            if ib_normals is not None:
                if merged["normal_offsets"] is None:
                    merged["normal_offsets"] = np.zeros((total, 3))
                merged["normal_offsets"][span] = np.asarray(ib_normals) @ turn
    if normals is not None:
        metadata["normal_offsets"] = normals
    if inbetweens:
        metadata["inbetweens"] = [inbetweens[w] for w in sorted(inbetweens)]
    return BlendShape(name, deltas, metadata)


def _rotation(linear: np.ndarray) -> np.ndarray:
    """The rotation of a linear map (polar decomposition): how normal offsets turn."""
    u, _, vt = np.linalg.svd(linear)
    return u @ vt


def read_usd(path: Path, options: ReadOptions) -> FaceAsset:
    """Read the face (module doc of io/usd.py): one mesh, or the asset's meshes as one face."""
    file = str(path)
    if options.blendshapes:
        raise AssetError("a USD file holds its own blendshapes; separate shape files are for OBJ",
                         file=file, field="blendshapes")
    stage = open_stage(path)
    try:
        with _usd_warnings_held():
            return read_prims(find_meshes(stage, options.mesh, file), file)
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
