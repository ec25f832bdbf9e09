"""Authoring UsdSkel blendshapes into a layer over a mesh prim, and validating the stage: shared
by the USD writer (io/usd.py) and the stage-authoring API (fmc_pipeline/authoring.py)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSkel, UsdValidation, Vt

from ..errors import AssetError, OutputError
from ..model import BlendShape
from .usd_read import _SCALARS, SPARSE_FRACTION, _skeleton_and_animation, _value_at_default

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
