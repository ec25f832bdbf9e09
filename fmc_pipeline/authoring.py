"""Author cloned blendshapes straight into open USD stages (for USD authoring scripts).

Two calls, both on live ``pxr`` objects, no files needed:

* :func:`author_blendshapes` writes blendshapes (UsdSkel BlendShape prims, the mesh's
  ``skel:blendShapes``/``skel:blendShapeTargets``, a Skeleton + SkelAnimation listing the shapes
  when the mesh has none) onto an existing mesh prim, in the stage's current edit target or in
  a given layer, inside one ``Sdf.ChangeBlock``.
* :func:`clone_prims` clones every blendshape of a source mesh prim onto a target mesh prim and
  authors them with :func:`author_blendshapes`.

Example: clone ICT's shapes onto the MediaPipe face into a new layer over the target asset
(both files written by the USD adapter, so their meshes carry ``fmc:landmarks:*``)::

    from pxr import Sdf, Usd
    from fmc_pipeline.authoring import clone_prims

    source = Usd.Stage.Open("ict_face.usda")
    layer = Sdf.Layer.CreateNew("mediapipe_face.shapes.usda")
    layer.subLayerPaths.append("./mediapipe_face.usda")   # the asset itself is not changed
    paths = clone_prims(source, "/Face/ict_face", layer, "/Face/mediapipe_face")
    layer.Save()
    print(f"{len(paths)} blendshapes, e.g. {paths[0]}")
    # Usd.Stage.Open("mediapipe_face.shapes.usda") now shows the face with its blendshapes
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from pxr import Sdf, Usd

from .cloning.clone import CloneSettings, Face, PartPair, clone
from .config import CloningOptions
from .errors import AssetError, LandmarkError
from .io.usd_author import author_shapes, shape_spec
from .io.usd_read import read_prim
from .landmarks import REQUIRED_FDPS, fitting_fdps, validate_landmarks
from .model import BlendShape, Landmarks

__all__ = ["author_blendshapes", "clone_prims"]


_STAGE_KEYS = ("upAxis", "metersPerUnit", "timeCodesPerSecond", "framesPerSecond")


def _stage_of(stage_or_layer) -> Usd.Stage:
    if isinstance(stage_or_layer, Usd.Stage):
        return stage_or_layer
    if isinstance(stage_or_layer, Sdf.Layer):
        # The layer composed with what it sublayers; edits go into the layer. A stage reads its
        # metadata from the root layer only: take what the layer lacks from its first sublayer.
        layer = stage_or_layer
        stage = Usd.Stage.Open(layer)
        first = None
        if layer.subLayerPaths:
            first = Sdf.Layer.FindOrOpenRelativeToLayer(layer, layer.subLayerPaths[0])
        if first is not None:
            for key in _STAGE_KEYS:
                if not layer.pseudoRoot.HasInfo(key) and first.pseudoRoot.HasInfo(key):
                    layer.pseudoRoot.SetInfo(key, first.pseudoRoot.GetInfo(key))
            if not layer.defaultPrim and first.defaultPrim:
                layer.defaultPrim = first.defaultPrim
        return stage
    raise TypeError(f"expected a Usd.Stage or an Sdf.Layer, got {type(stage_or_layer).__name__}")


def _as_shapes(shapes) -> list[BlendShape]:
    deltas = getattr(shapes, "deltas", None)  # a CloneResult
    if isinstance(deltas, Mapping):
        shapes = deltas
    if isinstance(shapes, Mapping):
        return [BlendShape(str(name), np.asarray(value)) for name, value in shapes.items()]
    out = list(shapes)
    for item in out:
        if not isinstance(item, BlendShape):
            raise TypeError("shapes must be BlendShapes or a mapping name -> (N, 3) deltas, "
                            f"got a {type(item).__name__}")
    return out


def author_blendshapes(stage_or_layer: Usd.Stage | Sdf.Layer, mesh_path: str | Sdf.Path,
                       shapes: Sequence[BlendShape] | Mapping[str, Any], *,
                       metadata: Mapping[str, Any] | None = None) -> list[Sdf.Path]:
    """Author ``shapes`` onto the existing mesh prim at ``mesh_path``; returns the BlendShape
    prim paths, one per shape in order.

    stage_or_layer : an open ``Usd.Stage`` (opinions go to its current edit target) or an
        ``Sdf.Layer`` (opinions go into it; the mesh is looked up in the layer composed with its
        sublayers, so a layer that sublayers the asset is the usual choice; upAxis,
        metersPerUnit, time codes and defaultPrim the layer lacks are copied from its first
        sublayer, since a stage reads them from its root layer only).
    shapes : BlendShapes, or a mapping name -> (N, 3) deltas (``CloneResult.deltas`` or the
        CloneResult itself). Shapes are added to those the mesh has; a shape with a name the mesh
        has already replaces it (in the shape list: the old prim is left where it is).
    metadata : strings / numbers / booleans written into every new prim's ``customData`` (with
        each BlendShape's own scalar metadata), e.g. ``{"cloned_from": "ict_face.usda"}``.

    What else is authored (see :mod:`fmc_pipeline.io.usd`, layer mode): ``SkelBindingAPI`` on the
    mesh; a Skeleton + SkelAnimation (weights 0) when the mesh has no skeleton, else the shapes
    are added to its animation; the mesh's parent becomes a SkelRoot when no ancestor is one.
    Raises AssetError when there is no mesh at ``mesh_path``, OutputError when the shapes do not
    fit it (vertex count, non-finite values) or the prim cannot be made a UsdSkel mesh.
    """
    stage = _stage_of(stage_or_layer)
    prim = stage.GetPrimAtPath(str(mesh_path))
    models = _as_shapes(shapes)
    n = None
    if prim:
        points = prim.GetAttribute("points").Get()
        n = None if points is None else len(points)
    specs = [shape_spec(shape, n if n is not None else len(shape.deltas), extra=metadata)
             for shape in models]
    return author_shapes(stage, mesh_path, specs)


def _landmarks(given, asset, label: str, stage: Usd.Stage) -> Landmarks:
    points, detected_by = getattr(given, "points", given), getattr(given, "detected_by", None)
    if points is None:
        points = asset.metadata.get("landmarks")
        detected_by = asset.metadata.get("landmarks_detected_by")
    file = stage.GetRootLayer().identifier
    if points is None:
        raise LandmarkError(f"the {label} mesh has no fmc:landmarks attributes and none were "
                            f"given ({label}_landmarks=)", file=file)
    landmarks = Landmarks({str(k): int(v) for k, v in dict(points).items()}, source=file,
                          detected_by=detected_by)
    validate_landmarks(landmarks, asset.mesh.vertex_count, required=REQUIRED_FDPS,
                       mesh_label=label)
    return landmarks


def _match_detection(source, source_lm: Landmarks, target_lm: Landmarks,
                     stage: Usd.Stage, prim_path) -> Landmarks:
    """A run's ``cloning.detect_both`` (pipeline._match_detection): the target's points
    detected and the source's typed, the source's are detected too, for the fit; when they
    cannot be, the typed ones are fitted, with a warning."""
    if source_lm.detected_by is not None or target_lm.detected_by is None:
        return source_lm
    from .landmarks.detect import Unmatched, detect_to_match

    found = detect_to_match(source, source=source_lm.source or str(prim_path))
    if isinstance(found, Unmatched):
        warnings.warn(f"{stage.GetRootLayer().identifier}: {prim_path}: detect_both: the "
                      f"source's typed points are fitted: {found.why}", stacklevel=3)
        return source_lm
    return found[0]


def _default_settings(source: Landmarks, target: Landmarks) -> CloneSettings:
    """A run's defaults: detected feature points on either face are fitted as a run fits them
    (CloningOptions.detected_settings: ``detected_smoothing``, ``detected_outlier_scale``,
    ``detected_mouth_corners``), so clone_prims and ``run`` agree."""
    detected = source.detected_by is not None or target.detected_by is not None
    return dataclasses.replace(CloneSettings(), **CloningOptions().detected_settings(
        detected, target.detected_by is not None))


def _parts(given: Mapping[str, Any] | None, asset, label: str) -> dict[str, np.ndarray]:
    out = {}
    for name, selector in (given or {}).items():
        if isinstance(selector, str):
            if selector not in asset.mesh.groups:
                raise AssetError(f"the {label} mesh has no subset {selector!r} (part {name!r}; "
                                 f"subsets: {', '.join(sorted(asset.mesh.groups)) or 'none'})",
                                 file=asset.path, field=f"{label}_parts.{name}")
            indices = asset.mesh.groups[selector]
        else:
            indices = np.asarray(list(selector), dtype=np.int64)
        n = asset.mesh.vertex_count
        if not indices.size or indices.min() < 0 or indices.max() >= n:
            raise AssetError(f"part {name!r} must be vertex indices within 0..{n - 1}",
                             file=asset.path, field=f"{label}_parts.{name}")
        out[str(name)] = indices
    return out


def clone_prims(source_stage: Usd.Stage, source_mesh_path: str | Sdf.Path,
                target_stage: Usd.Stage | Sdf.Layer, target_mesh_path: str | Sdf.Path, *,
                source_landmarks: Mapping[str, int] | Landmarks | None = None,
                target_landmarks: Mapping[str, int] | Landmarks | None = None,
                settings: CloneSettings | None = None,
                source_parts: Mapping[str, Any] | None = None,
                target_parts: Mapping[str, Any] | None = None,
                detect_both: bool | None = None) -> list[Sdf.Path]:
    """Clone every blendshape of the source mesh prim onto the target mesh prim.

    Both meshes are read as the USD adapter reads them (local space, default time); landmarks
    are FDP id -> vertex index, by default the prims' ``fmc:landmarks:*`` attributes. The shapes
    are cloned by :func:`fmc_pipeline.cloning.clone.clone` on the FDPs of
    :func:`fmc_pipeline.landmarks.fitting_fdps`, and authored with :func:`author_blendshapes`
    (``customData``: ``cloned_from`` = the source prim, ``source_shape``). Returns their paths.

    source_parts / target_parts : rigid parts, name -> vertex indices or the name of a
        GeomSubset of the mesh (as the config's ``parts``): a part of the source only is kept
        out of the skin fit (ICT's eyes), a part of both moves rigidly with the source's.
    detect_both : when the target's landmarks say they were detected (``detected_by``) and the
        source's do not, detect the source's too and fit detected to detected, as a run does
        (``cloning.detect_both``, default on; without the ``[detect]`` extra, or when no face
        is found, the typed points are fitted and a warning says why).
    """
    target = _stage_of(target_stage)
    source_prim = source_stage.GetPrimAtPath(str(source_mesh_path))
    target_prim = target.GetPrimAtPath(str(target_mesh_path))
    for prim, path, stage in ((source_prim, source_mesh_path, source_stage),
                              (target_prim, target_mesh_path, target)):
        if not prim:
            raise AssetError(f"no prim at {path}", file=stage.GetRootLayer().identifier,
                             field=str(path))
    source = read_prim(source_prim)
    target_asset = read_prim(target_prim)
    if not source.blendshapes:
        raise AssetError(f"{source_mesh_path} has no blendshapes to clone",
                         file=source_stage.GetRootLayer().identifier, field=str(source_mesh_path))
    source_lm = _landmarks(source_landmarks, source, "source", source_stage)
    target_lm = _landmarks(target_landmarks, target_asset, "target", target)
    if CloningOptions().detect_both if detect_both is None else detect_both:
        source_lm = _match_detection(source, source_lm, target_lm, source_stage,
                                     source_mesh_path)
    parts = {"source": _parts(source_parts, source, "source"),
             "target": _parts(target_parts, target_asset, "target")}
    result = clone(
        Face(source.mesh.points, source.mesh.triangles(), dict(source_lm.points),
             parts["source"], "source"),
        Face(target_asset.mesh.points, target_asset.mesh.triangles(), dict(target_lm.points),
             parts["target"], "target"),
        [(s.name, s.deltas) for s in source.blendshapes], fitting_fdps(source_lm),
        settings or _default_settings(source_lm, target_lm),
        [PartPair(name) for name in parts["source"] if name in parts["target"]])
    origin = f"{source_stage.GetRootLayer().identifier}:{source_mesh_path}"
    cloned = [BlendShape(s.name, result.deltas[s.name],
                         {"cloned_from": origin, "source_shape": s.name})
              for s in source.blendshapes]
    return author_blendshapes(target_stage, target_mesh_path, cloned)
