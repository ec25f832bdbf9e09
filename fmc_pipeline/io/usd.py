"""USD adapter (``.usd`` ``.usda`` ``.usdc`` ``.usdz``): UsdGeomMesh + UsdSkel blendshapes.

Reading
    ``ReadOptions.mesh`` names one ``UsdGeomMesh`` by prim path (``/Face/Mesh``; a bare name
    such as ``Mesh`` is accepted when exactly one mesh has it), or several (a list). Without a
    name, a stage of one mesh is read as that mesh; a stage of several is read whole, as the
    glTF reader reads every node: the meshes under the defaultPrim (without one, under the one
    SkelRoot that holds the skinned meshes, else every mesh), guide and proxy meshes left out
    (:func:`usd_read.asset_meshes`). Several meshes become one face (``read_prims``): each is
    read and checked as one mesh is (below), then put in world space by its own local-to-world
    matrix (stage units and up axis, which ``metadata["units"]`` records and units.py maps
    from) and concatenated in traversal order; ``Mesh.groups`` names each mesh by prim name
    (its path too; the path where two share a name) and its subsets as ``mesh/subset``, and
    ``FaceAsset.document`` is a :class:`UsdAvatarDocument` whose ``mesh_pieces`` the role
    defaults (cloning/roles.py) and the writers use. A shape some meshes lack is zero on them.
    The rest of this paragraph is about one mesh. Points, faceVertexCounts and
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
    ``FaceAsset.metadata["landmarks"] = {fdp: index}``; ``custom uniform string
    fmc:landmarks:detectedBy`` (metadata ``landmarks_detected_by``) says a detector placed them,
    as a landmarks file's ``detected_by`` does. Plain custom attributes rather than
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
    A face read from glTF is written as every mesh of the asset: one Mesh prim per node
    instance, named after its glTF mesh, at its world-space place (:func:`mesh_pieces`). Each
    mesh some shape moves carries the whole shape list (one consistent set per mesh, as the
    glTF writer gives every mesh the same targets), all bound to the first mesh's Skeleton and
    SkelAnimation; a mesh no shape moves (a static hat, hair) gets no shapes and no binding.
    Each mesh carries the feature points on it (the skin most, the eyes their pupils); the
    reader puts them together again.
    A USD asset read whole is written the same way, one Mesh prim per mesh, each back in its
    own space under its own local-to-world matrix (``xformOp:transform``), with its own
    attributes and primvars.
    A target read from USD keeps its root prim name (the mesh's top-level ancestor, for a mesh at
    the root its defaultPrim) and mesh prim name (``/A/B/Face`` becomes ``/A/Face``), orientation,
    subdivision scheme, doubleSided, primvars (UVs, display colour; not ``normals`` nor
    ``skel:*`` joint influences, which would not follow the shapes) and its local-to-world
    matrix (as ``xformOp:transform`` on the mesh). A target from OBJ/glTF gets ``/Face/<mesh
    name>`` and ``subdivisionScheme = "none"`` (they are polygon render meshes).
    Stage metadata: ``up_axis`` (``"Y"``/``"Z"``) / ``meters_per_unit`` options when given,
    else the target's ``upAxis`` / ``metersPerUnit`` when it came from USD, else its format's
    convention (``asset.metadata["units"]``; glTF: ``"Y"`` and ``1``), else ``"Y"`` and
    ``0.01`` (centimetres, for OBJ, which says nothing). (The options only say what the
    coordinates mean: nothing is rotated or scaled.) ``.usd`` is written as crate (usdc).
    ``.usdz``: the stage is exported to a temp folder and packaged with
    ``UsdUtils.CreateNewUsdzPackage``.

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
    A USD asset read whole gets such opinions over each of its meshes that a shape moves or
    that had shapes (each in its own space; a static mesh without shapes is left as it is),
    the meshes of one SkelRoot bound to the first one's Skeleton and animation, each mesh with
    the feature points on it.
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
has them); time-varying topology and animated points; meshes inside instances (instance
proxies are not traversed); normals, UVs and materials in the
model (which has none: a standalone output of a USD target copies the
primvars, but not material bindings nor GeomSubsets, and ``Mesh.groups`` are not written);
cloning inbetweens and normal offsets (the core clones the full shapes; the writer computes no
normalOffsets, renderers recompute normals from the deformed points).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdUtils, Vt

from .. import __version__
from ..errors import OutputError
from ..model import BlendShape, FaceAsset
from . import Adapter, register
from .usd_author import (
    ShapeSpec,
    _error_key,
    _mesh_point_count,
    _vec3f,
    author_shapes,
    check_blendshapes,
    describe_error,
    shape_spec,
    validation_errors,
)
from .usd_read import (
    _MODES,
    _STAGE_KEYS,
    DEFAULT_METERS_PER_UNIT,
    DEFAULT_UP_AXIS,
    LANDMARK_DETECTED_ATTR,
    LANDMARK_FDPS_ATTR,
    LANDMARK_INDICES_ATTR,
    SUFFIXES,
    UsdAvatarDocument,
    UsdDocument,
    _read_landmarks,
    _skel_root,
    _usd_message,
    open_stage,
    read_usd,
    shape_digest,
)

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
    document = asset.document if isinstance(asset.document, UsdDocument | UsdAvatarDocument) \
        else None
    known = dict(document.stage_metadata) if document else {}
    # A face from another format says what its coordinates mean (glTF: metres, Y-up), so the
    # stage stands at the same size and place as that file does in a DCC.
    units = asset.metadata.get("units") if not document else None
    if isinstance(units, Mapping):
        if units.get("up_axis") in ("Y", "Z"):
            known["upAxis"] = units["up_axis"]
        meters_known = units.get("meters_per_unit")
        if isinstance(meters_known, int | float) and math.isfinite(meters_known) \
                and meters_known > 0:
            known["metersPerUnit"] = float(meters_known)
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


def _specs_for(asset: FaceAsset, n: int, shapes: list[BlendShape] | None = None, *,
               reuse: Mapping[str, str] | None = None,
               digests: Mapping[str, str] | None = None,
               compared: list[BlendShape] | None = None) -> list[ShapeSpec]:
    """Specs of ``shapes`` (default: the face's own) on a mesh of ``n`` points; ``compared``:
    the shapes whose digests tell an unchanged one (default: ``shapes``)."""
    defaults = asset.metadata.get("default_weights") or {}
    specs = []
    shapes = list(asset.blendshapes if shapes is None else shapes)
    for shape, told in zip(shapes, shapes if compared is None else compared):
        existing = None
        if reuse and shape.name in reuse and digests and \
                digests.get(shape.name) == shape_digest(told):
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


def _author_detected_by(prim: Usd.Prim, asset: FaceAsset) -> None:
    """Say on the mesh whether its feature points were detected (a clone fits detected points
    more smoothly, so a run on this file must know); over a stage that says otherwise, a
    layer writes the new value or blocks the old one."""
    detected_by = asset.metadata.get("landmarks_detected_by")
    attr = prim.GetAttribute(LANDMARK_DETECTED_ATTR)
    if detected_by is None:
        if attr and attr.Get() is not None:
            attr.Block()
        return
    if attr and attr.Get() == detected_by:
        return
    prim.CreateAttribute(LANDMARK_DETECTED_ATTR, Sdf.ValueTypeNames.String, True,
                         Sdf.VariabilityUniform).Set(str(detected_by))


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


def mesh_pieces(asset: FaceAsset) -> list[tuple[str, np.ndarray]]:
    """The meshes a standalone stage holds: one per node instance of a face read from glTF
    (named after its mesh; every mesh of the avatar stays its own prim, as in the GLB), one per
    mesh of a USD asset read whole (UsdAvatarDocument) or object of an OBJ that its objects
    split (ObjDocument.mesh_pieces), else the one mesh. (name, sorted
    vertex indices of ``asset.mesh``) each."""
    document, n = asset.document, asset.mesh.vertex_count
    pieces = document.mesh_pieces() if hasattr(document, "mesh_pieces") and \
        document.vertex_count == n else []
    return pieces if len(pieces) > 1 else [(asset.mesh.name, np.arange(n))]


def _piece_faces(mesh_model, indices: np.ndarray, name: str, path: Path
                 ) -> tuple[np.ndarray, np.ndarray]:
    """The polygons of one piece, as (counts, indices) local to it; a polygon joining two
    pieces cannot be written and is an error."""
    counts, flat = mesh_model.face_vertex_counts, mesh_model.face_vertex_indices
    local = np.full(mesh_model.vertex_count, -1, dtype=np.int64)
    local[indices] = np.arange(len(indices))
    polygon = np.repeat(np.arange(len(counts)), counts)
    inside = local[flat] >= 0
    whole = np.bincount(polygon, inside, len(counts)) == counts
    touched = np.bincount(polygon, inside, len(counts)) > 0
    if (touched & ~whole).any():
        raise OutputError(f"{int((touched & ~whole).sum())} faces join mesh {name!r} to another "
                          "mesh", file=str(path), field="mesh")
    return counts[whole], local[flat[whole[polygon]]]


def _shaped_pieces(asset: FaceAsset, pieces) -> list[bool]:
    """Which meshes get the shape set: each a shape moves, all of them or none (one consistent
    list per mesh, as glTF writes it); a mesh no shape moves (static: hair, a hat) gets none.
    A single mesh always gets it, and so does the first when nothing moves anywhere."""
    if len(pieces) == 1:
        return [True]
    shaped = [any(np.any(s.deltas[indices]) for s in asset.blendshapes)
              for _, indices in pieces]
    if not any(shaped):
        shaped[0] = True
    return shaped


def _piece_landmarks(landmarks, indices: np.ndarray) -> tuple[list[str], np.ndarray] | None:
    """The feature points on one mesh (``indices``: its sorted vertices of the face), local
    to it; None when it has none. Each mesh carries its own (the pupils on the eyes), and the
    reader puts them together again."""
    if landmarks is None:
        return None
    inside = np.isin(landmarks[1], indices)
    if not inside.any():
        return None
    return ([f for f, keep in zip(landmarks[0], inside) if keep],
            np.searchsorted(indices, landmarks[1][inside]))


def build_standalone(asset: FaceAsset, options: Mapping[str, Any], path: Path
                     ) -> tuple[Usd.Stage, list[Sdf.Path]]:
    """The standalone stage (module doc), in memory."""
    stage, paths, _ = _build_standalone(asset, options, path)
    return stage, paths


def _build_standalone(asset: FaceAsset, options: Mapping[str, Any], path: Path
                      ) -> tuple[Usd.Stage, list[Sdf.Path],
                                 list[tuple[Usd.Prim, np.ndarray, list[Sdf.Path]]]]:
    """The standalone stage, its shape paths, and per mesh: its prim, its vertices of
    ``asset.mesh`` and its shape paths."""
    document = asset.document if isinstance(asset.document, UsdDocument) else None
    avatar = asset.document if isinstance(asset.document, UsdAvatarDocument) and \
        asset.document.vertex_count == asset.mesh.vertex_count else None
    settings = _stage_settings(asset, options, path)
    mesh_model = asset.mesh
    if not len(mesh_model.face_vertex_counts):
        raise OutputError("the mesh has no faces to write", file=str(path), field="mesh")
    landmarks = _landmark_values(asset, path)
    stage = Usd.Stage.CreateInMemory()
    root_name = _identifier((document or avatar).root_name if document or avatar else None,
                            "Face")
    root = UsdSkel.Root.Define(stage, Sdf.Path.absoluteRootPath.AppendChild(root_name))
    stage.SetDefaultPrim(root.GetPrim())
    UsdGeom.SetStageUpAxis(stage, settings["upAxis"])
    UsdGeom.SetStageMetersPerUnit(stage, settings["metersPerUnit"])
    for key in ("timeCodesPerSecond", "framesPerSecond"):
        if key in settings:
            stage.SetMetadata(key, settings[key])
    layer = stage.GetRootLayer()
    layer.customLayerData = {"fmc_pipeline": __version__}

    pieces = mesh_pieces(asset) if document is None else [(document.mesh_name,
                                                            np.arange(mesh_model.vertex_count))]
    shaped = _shaped_pieces(asset, pieces)
    taken: set[str] = set()
    paths: list[Sdf.Path] = []
    prims: list[tuple[Usd.Prim, np.ndarray, list[Sdf.Path]]] = []
    skeleton = None
    for k, (name, indices) in enumerate(pieces):
        whole = len(pieces) == 1
        counts, faces = ((mesh_model.face_vertex_counts, mesh_model.face_vertex_indices) if whole
                         else _piece_faces(mesh_model, indices, name, path))
        mesh_name = _identifier(name, "Mesh")
        while mesh_name in taken:
            mesh_name = f"{mesh_name}_{k}"
        taken.add(mesh_name)
        mesh = UsdGeom.Mesh.Define(stage, root.GetPath().AppendChild(mesh_name))
        part = avatar.parts[k] if avatar else document  # the mesh's own prim as read, if USD
        shapes = None if whole else _sliced_shapes(asset, indices)
        points = mesh_model.points[indices]
        if avatar:  # back into the mesh's own space, under its own transform
            points, shapes = _in_local(points, shapes, part.local_to_world)
        points = _vec3f(points)
        mesh.CreatePointsAttr(points)
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.astype(np.int32)))
        mesh.CreateExtentAttr(UsdGeom.PointBased.ComputeExtent(points))
        attributes = dict(part.mesh_attributes) if part else {}
        attributes.setdefault("subdivisionScheme", "none")
        for attr_name, value in attributes.items():
            mesh.GetPrim().GetAttribute(attr_name).Set(value)
        if part is not None:
            if not np.allclose(part.local_to_world, np.eye(4), rtol=0, atol=1e-12):
                mesh.AddTransformOp().Set(Gf.Matrix4d(part.local_to_world.tolist()))
            api = UsdGeom.PrimvarsAPI(mesh.GetPrim())
            for pv in part.primvars:
                primvar = api.CreatePrimvar(pv.name, Sdf.ValueTypeNames.Find(pv.type_name),
                                            pv.interpolation, pv.element_size)
                primvar.Set(pv.value)
                if pv.indices is not None:
                    primvar.SetIndices(pv.indices)
        marks = _piece_landmarks(landmarks, indices)
        if marks is not None:
            _author_landmarks(mesh.GetPrim(), marks)
            _author_detected_by(mesh.GetPrim(), asset)
        if not shaped[k]:
            prims.append((mesh.GetPrim(), indices, []))
            continue
        binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
        if skeleton is not None:  # the later meshes share the first one's Skel and Anim
            binding.CreateSkeletonRel().SetTargets([skeleton])
        mesh_paths = author_shapes(stage, mesh.GetPath(),
                                   _specs_for(asset, len(indices), shapes), replace_list=True,
                                   fail=lambda m, f: OutputError(m, file=str(path), field=f))
        paths += mesh_paths
        prims.append((mesh.GetPrim(), indices, mesh_paths))
        if skeleton is None:
            skeleton = UsdSkel.BindingAPI(mesh.GetPrim()).GetInheritedSkeleton().GetPath()
    return stage, paths, prims


def _in_local(points: np.ndarray, shapes: list[BlendShape] | None, local_to_world: np.ndarray
              ) -> tuple[np.ndarray, list[BlendShape] | None]:
    """World-space points and shapes of one mesh back in its local space (the inverse of its
    row-vector ``local_to_world``; normal offsets turned back only)."""
    inverse = np.linalg.inv(local_to_world[:3, :3])
    u, _, vt = np.linalg.svd(local_to_world[:3, :3])
    turn_back = (u @ vt).T
    local = (points - local_to_world[3, :3]) @ inverse
    if shapes is None:
        return local, None
    out = []
    for shape in shapes:
        metadata = dict(shape.metadata)
        if metadata.get("normal_offsets") is not None:
            metadata["normal_offsets"] = np.asarray(metadata["normal_offsets"]) @ turn_back
        if metadata.get("inbetweens"):
            metadata["inbetweens"] = [
                {**ib, "offsets": np.asarray(ib["offsets"]) @ inverse,
                 "normal_offsets": None if ib.get("normal_offsets") is None
                 else np.asarray(ib["normal_offsets"]) @ turn_back}
                for ib in metadata["inbetweens"]]
        out.append(BlendShape(shape.name, shape.deltas @ inverse, metadata))
    return local, out


def _sliced_shapes(asset: FaceAsset, indices: np.ndarray) -> list[BlendShape]:
    """The face's shapes on some of its vertices (one mesh of a multi-mesh stage), with their
    per-vertex normal offsets and inbetweens cut the same way."""
    n = asset.mesh.vertex_count

    def cut(values):
        return None if np.shape(values) != (n, 3) else np.asarray(values)[indices]

    shapes = []
    for shape in asset.blendshapes:
        metadata = {k: v for k, v in shape.metadata.items()
                    if k not in ("normal_offsets", "inbetweens")}
        if cut(shape.metadata.get("normal_offsets")) is not None:
            metadata["normal_offsets"] = cut(shape.metadata["normal_offsets"])
        inbetweens = [{**ib, "offsets": cut(ib["offsets"]),
                       "normal_offsets": cut(ib.get("normal_offsets"))}
                      for ib in shape.metadata.get("inbetweens") or ()
                      if cut(ib.get("offsets")) is not None]
        if inbetweens:
            metadata["inbetweens"] = inbetweens
        shapes.append(BlendShape(shape.name, shape.deltas[indices], metadata))
    return shapes


def build_layer(asset: FaceAsset, options: Mapping[str, Any], path: Path
                ) -> tuple[Sdf.Layer, Usd.Stage, list[Sdf.Path], str]:
    """The layer-mode layer (module doc), sublayering the target by absolute path; returns it,
    the composed stage, the shape paths and the relative sublayer path to write."""
    layer, stage, groups, relative = _build_layer(asset, options, path)
    return layer, stage, [p for paths, _ in groups for p in paths], relative


def _build_layer(asset: FaceAsset, options: Mapping[str, Any], path: Path
                 ) -> tuple[Sdf.Layer, Usd.Stage, list[tuple[list[Sdf.Path], int]], str]:
    """build_layer, with the shape paths per mesh and the mesh's point count."""
    document = asset.document
    if not isinstance(document, UsdDocument | UsdAvatarDocument) or document.path is None:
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
    if isinstance(document, UsdAvatarDocument):
        return layer, stage, _author_avatar(stage, asset, document, path), relative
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
    if landmarks is not None:
        _author_detected_by(mesh_prim, asset)
    return layer, stage, [(paths, n)], relative


def _target_mesh(stage: Usd.Stage, part: UsdDocument, count: int, path: Path) -> Usd.Prim:
    """The target's mesh prim a layer writes over, still as it was read."""
    prim = stage.GetPrimAtPath(part.mesh_path)
    if not prim or not prim.IsA(UsdGeom.Mesh):
        raise OutputError(f"the target has no mesh at {part.mesh_path} any more",
                          file=str(path), field=part.mesh_path)
    n = _mesh_point_count(prim, str(part.path))
    if n != count:
        raise OutputError(f"the face has {count} vertices on {part.mesh_path} but the target "
                          f"mesh now has {n}", file=str(path), field="mesh")
    return prim


def _author_avatar(stage: Usd.Stage, asset: FaceAsset, document: UsdAvatarDocument,
                   path: Path) -> list[tuple[list[Sdf.Path], int]]:
    """Layer mode over every mesh of a USD asset read whole: each mesh some shape moves, or
    that had shapes, gets the whole shape list in its own space (a shape it holds unchanged
    keeps its prim); a mesh neither moved nor shaped (static hair, a hat) is left as it is.
    Meshes under one SkelRoot share the first one's Skeleton and SkelAnimation. Each mesh
    carries the feature points on it."""
    if document.vertex_count != asset.mesh.vertex_count:
        raise OutputError(f"the face has {asset.mesh.vertex_count} vertices but the target's "
                          f"meshes have {document.vertex_count}", file=str(path), field="mesh")
    landmarks = _landmark_values(asset, path)
    pieces = document.mesh_pieces()
    skeletons: dict[Sdf.Path, Sdf.Path] = {}  # SkelRoot -> the skeleton its meshes share
    groups = []
    for (_, indices), part in zip(pieces, document.parts):
        prim = _target_mesh(stage, part, len(indices), path)
        shapes = _sliced_shapes(asset, indices)
        moved = any(np.any(s.deltas) for s in shapes)
        if moved or part.shape_prims:
            _, local = _in_local(asset.mesh.points[indices], shapes, part.local_to_world)
            root = _skel_root(prim)
            binding = UsdSkel.BindingAPI(prim)
            if root in skeletons and not binding.GetInheritedSkeleton():
                UsdSkel.BindingAPI.Apply(prim).CreateSkeletonRel().SetTargets(
                    [skeletons[root]])
            # unchanged shapes are told by their world-space deltas, as read (no round trip)
            specs = _specs_for(asset, len(indices), local, reuse=part.shape_prims,
                               digests=part.shape_digests, compared=shapes)
            paths = author_shapes(stage, part.mesh_path, specs, replace_list=True,
                                  fail=lambda m, f: OutputError(m, file=str(path), field=f))
            skeleton = UsdSkel.BindingAPI(prim).GetInheritedSkeleton()
            root = _skel_root(prim)
            if skeleton and root is not None:
                skeletons.setdefault(root, skeleton.GetPath())
            groups.append((paths, len(indices)))
        marks = _piece_landmarks(landmarks, indices)
        if marks is not None and _read_landmarks(prim, len(indices), str(part.path)) != dict(
                zip(marks[0], marks[1].tolist())):
            _author_landmarks(prim, marks)
        if marks is not None:
            _author_detected_by(prim, asset)
    return groups


def _same_path(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def _check_stage(stage: Usd.Stage, groups: list[tuple[list[Sdf.Path], int]], path: Path,
                 baseline: set | None = None):
    """Every validator, and each mesh's shapes' pointIndices against that mesh's point count
    (``groups``: (shape paths, point count) per mesh)."""
    errors = [e for e in validation_errors(stage)
              if baseline is None or _error_key(e) not in baseline]
    problems = [describe_error(e) for e in errors]
    for shapes, n in groups:
        problems += check_blendshapes(stage, shapes, n)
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
    try:
        if mode == "layer":
            layer, stage, groups, relative = _build_layer(asset, options, path)
            target = asset.document.path
            baseline = {_error_key(e) for e in validation_errors(open_stage(target))}
            _check_stage(stage, groups, path, baseline)
            if suffix == ".usdz":
                _package(layer, path)
            else:
                _export(layer, path, sublayer=relative)
        else:
            stage, _, meshes = _build_standalone(asset, options, path)
            _check_stage(stage, [(shapes, len(indices)) for _, indices, shapes in meshes], path)
            if suffix == ".usdz":
                _package(stage.GetRootLayer(), path)
            else:
                _export(stage.GetRootLayer(), path)
    except Tf.ErrorException as exc:
        raise OutputError(f"USD refused the data: {_usd_message(exc)}", file=str(path)) from None
    return [path]


register(Adapter("usd", SUFFIXES, read=read_usd, write=write_usd,
                 options={"mode": _MODES, "up_axis": ("Y", "Z"), "meters_per_unit": float}))


def _bake_joints(stage: Usd.Stage, animation,
                 meshes: list[tuple[Usd.Prim, np.ndarray]]) -> None:
    """Head and eye rotations as joints with rigid skinning (animate.joint_bake): a static
    ``root`` joint, under it ``head`` (about 7.1) and the eyes (about their centres); every
    vertex of every mesh weighs 1 on one joint (a mesh without shapes is bound to the skeleton
    for this too). Nothing is authored when nothing turns."""
    from ..animate import joint_bake

    bake = joint_bake(animation)
    if not bake.joints:
        return
    skel = next(UsdSkel.Skeleton(p) for p in stage.Traverse() if p.IsA(UsdSkel.Skeleton))
    anim = next(UsdSkel.Animation(p) for p in stage.Traverse() if p.IsA(UsdSkel.Animation))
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
    joint_of = (np.where(bake.vertex_joint < 0, -1, bake.vertex_joint) + 1).astype(np.int32)
    for mesh, vertices in meshes:
        binding = UsdSkel.BindingAPI.Apply(mesh)
        if not UsdSkel.BindingAPI(mesh).GetInheritedSkeleton():
            binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
        indices = joint_of[vertices]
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
        stage, _, meshes = _build_standalone(asset, {}, path)
        _bake_joints(stage, animation, [(prim, indices) for prim, indices, _ in meshes])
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
        _check_stage(stage, [(shapes, len(indices)) for _, indices, shapes in meshes], path)
        path.parent.mkdir(parents=True, exist_ok=True)
        _export(stage.GetRootLayer(), path)
    except Tf.ErrorException as exc:
        raise OutputError(f"USD refused the data: {_usd_message(exc)}", file=str(path)) from None
    return [path], warnings
