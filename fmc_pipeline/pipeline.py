"""The ordered stages of a run: check > read > validate > fit and clone > write (after pyblish).

Everything that can fail on bad input fails before the first byte is written; writing itself is
all or nothing (:mod:`fmc_pipeline.outputs`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import __version__
from .cloning.clone import CloneResult, CloneSettings, Face, PartPair, clone
from .cloning.source_cache import SourceCache
from .config import Config, FaceSpec, selected_shape_names
from .errors import AssetError, ConfigError, FmcError, blame, located
from .geometry import face_normals
from .io import ReadOptions, adapter_for, read_face, trust
from .landmarks import REQUIRED_FDPS, fitting_fdps, load_landmarks, validate_landmarks
from .landmarks.checks import plausible
from .model import BlendShape, FaceAsset, Landmarks, select_vertices
from .mpeg4.fapu import compute_fapu
from .names import renames
from .outputs import (
    check_planned,
    clean,
    detected_landmarks_path,
    matched_landmarks_path,
    write_all,
)

if TYPE_CHECKING:
    from .landmarks.detect import Unmatched

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class LoadedFace:
    asset: FaceAsset
    landmarks: Landmarks
    spec: FaceSpec
    warnings: tuple[str, ...] = ()  # soft landmark-check findings, for the report
    detected: Path | None = None  # landmarks: auto - where the detected points are written
    # cloning.detect_both: a typed source's points detected too, because the target's were;
    # the clone fits these (``landmarks``, its own, stay for the checks and the roles)
    matched: Landmarks | None = None
    # ... and why it was not, when that was for want of a usable MediaPipe on this machine
    detector_unavailable: str | None = None

    @property
    def fit_landmarks(self) -> Landmarks:
        """The points the clone fits: the matched detection when there is one."""
        return self.matched if self.matched is not None else self.landmarks


@dataclass(frozen=True)
class Job:
    """What :func:`prepare` checked: both faces, the shapes to clone and the parts' vertices."""

    source: LoadedFace
    target: LoadedFace
    names: list[str]
    source_parts: dict[str, np.ndarray]
    target_parts: dict[str, np.ndarray]
    warnings: tuple[str, ...] = ()
    renamed: dict[str, str] = field(default_factory=dict)  # source name -> output name
    rig_solve: dict | None = None  # source.synthesize from the rig: table and per-shape measures
    # target meshes' roles: mesh -> {"role", "why", "from"}; the geometry's picks are parts too
    mesh_roles: dict[str, dict] = field(default_factory=dict)
    auto_parts: tuple[tuple[str, str], ...] = ()  # (part name, role) chosen from the geometry
    source_mesh_roles: dict[str, dict] = field(default_factory=dict)  # PreparedSource's
    # what clones of this source worked out from it alone (a batch worker's, per source)
    source_cache: SourceCache | None = None

    def output_name(self, name: str) -> str:
        return self.renamed.get(name, name)


# --------------------------------------------------------------------------------- reading

def load_face(spec: FaceSpec, label: str, *, detected_to: Path | None = None,
              progress: Progress | None = None) -> LoadedFace:
    """Read a face and its feature points, and check they belong together.

    An error that names no field gets the config key that named the file (``target.path``).
    """
    path = clean(spec.path)
    shapes = None if spec.blendshapes is None else {n: clean(p)
                                                     for n, p in spec.blendshapes.items()}
    try:
        asset = read_face(path, ReadOptions(mesh=spec.mesh, blendshapes=shapes))
    except FmcError as error:
        shape_files = [str(p) for p in (shapes or {}).values()]
        key = f"{label}.blendshapes" if error.file in shape_files else f"{label}.path"
        raise located(error, path, key) from None
    if spec.landmarks_auto:
        landmarks = _detected(asset, path, label, detected_to, progress)
        where = (path, f"{label}.landmarks")
    else:
        landmarks, where = _landmarks(spec, asset, path, label)
    with blame(*where):
        validate_landmarks(landmarks, asset.mesh.vertex_count, required=REQUIRED_FDPS,
                           mesh_label=label)
        # measured again by the core; here an error can still name the file
        compute_fapu({f: asset.mesh.points[v] for f, v in landmarks.points.items()})
        warnings = plausible(asset.mesh, landmarks, label) if spec.landmark_checks else []
    _check_surface(asset, path)
    return LoadedFace(asset, landmarks, spec, tuple(warnings),
                      detected_to if spec.landmarks_auto else None)


def _detected(asset: FaceAsset, path: Path, label: str, detected_to: Path | None,
              progress: Progress | None = None) -> Landmarks:
    """landmarks: auto - the feature points detected on the face (landmarks/detect.py)."""
    from .landmarks.detect import detect_face_landmarks

    with blame(path, f"{label}.landmarks"):
        return detect_face_landmarks(asset, source=str(detected_to or path),
                                     progress=_detection_progress(progress, label))


def _detection_progress(progress: Progress | None, label: str) -> Progress | None:
    """A detection's stages ("find face", "detect") as the run's progress shows them."""
    if progress is None:
        return None
    return lambda stage, done, total: progress(f"{label} feature points, {stage}", done, total)


def _check_side_file(config: Config, path: Path, field: str, what: str) -> None:
    """A landmarks file a run writes beside the report (``landmarks: auto``,
    ``cloning.detect_both``): never over an input, the report or an output, never onto a
    folder. write_all checks again when it stages them; this lets validate refuse it too."""
    from .io.atomic import same_file
    from .outputs import config_inputs

    taken = [(item, f"is the input {item}") for item in config_inputs(config)]
    taken += [(clean(config.report), "is the report")]
    taken += [(clean(output.path), f"is outputs[{k}].path")
              for k, output in enumerate(config.outputs)]
    problem = "is a folder" if path.is_dir() else next(
        (why for item, why in taken if same_file(path, item)), None)
    if problem is None and path.is_file():
        problem = _not_a_detection(path)
    if problem:
        raise ConfigError(f"the {what} would be written to {path}, which {problem}",
                          file=str(config.path), field=field)


def _not_a_detection(path: Path) -> str | None:
    """Why an existing file beside the report may not be replaced by a detection (hand work,
    :func:`~fmc_pipeline.landmarks.io.hand_work`), with what to do instead."""
    from .landmarks.io import hand_work

    why = hand_work(path)
    return why and f"{why}; name it in landmarks: instead of auto, or move it away"


def _check_detected_paths(config: Config) -> None:
    """landmarks: auto writes beside the report (_check_side_file)."""
    for spec, label in ((config.source, "source"), (config.target, "target")):
        if spec.landmarks_auto:
            _check_side_file(config, detected_landmarks_path(config, spec, label),
                             f"{label}.landmarks", "detected points")


def _match_detection(config: Config, source: LoadedFace, target: LoadedFace,
                     prepared: PreparedSource, warnings: list[str],
                     progress: Progress | None = None) -> LoadedFace:
    """``cloning.detect_both``: when the target's feature points were detected and the
    source's typed, the source's are detected too, and the clone fits detected to detected;
    returns the source (with ``matched`` when it was).

    Why: a detector misses each point in much the same way on two faces, so two detections
    agree with each other better than either agrees with hand-placed points: against the known
    source, the source detected too cuts the motion error on 5 of 7 benchmark cases, both
    choosing ones among them (remesh_200 1.51 -> 0.30 %, paper_size 5.80 -> 3.45; the two
    people lose 0.13-0.16 points; decision 017). Not the other way round: a detected source
    onto a typed target clones better with the target's own points on 4 of 7 cases, both people
    among them (people_1001 5.05 against 6.09). The source's own points stay what the checks
    and roles use. A batch worker detects a source once (``prepared``). When the source cannot
    be detected (MediaPipe missing or unusable, no face found, points that fail the checks) its
    typed points are fitted, with a warning.
    """
    if (not config.cloning.detect_both or source.landmarks.detected_by is not None
            or target.landmarks.detected_by is None):
        return source
    path = matched_landmarks_path(config)
    _check_side_file(config, path, "cloning.detect_both", "source's detected points")
    from .landmarks.detect import Unmatched, detect_to_match

    if "source" not in prepared.detections:
        prepared.detections["source"] = detect_to_match(
            source.asset, source=str(source.spec.path), checks=source.spec.landmark_checks,
            progress=_detection_progress(progress, "source"))
    found = prepared.detections["source"]
    if isinstance(found, Unmatched):
        warnings.append(f"cloning.detect_both: the source's typed points are fitted against the "
                        f"target's detected ones: {found.why}")
        return (dataclasses.replace(source, detector_unavailable=found.why)
                if found.detector_unavailable else source)
    matched, notes = found
    warnings.extend(f"cloning.detect_both: {note}" for note in notes)
    return dataclasses.replace(source, matched=dataclasses.replace(matched, source=str(path)))


def _landmarks(spec: FaceSpec, asset: FaceAsset, path: Path,
               label: str) -> tuple[Landmarks, tuple[Path, str]]:
    """The landmarks file when the config names one, else the points stored on the asset (USD);
    returns them with the (file, field) to blame for what is wrong with them."""
    if spec.landmarks is not None:
        landmarks_path = clean(spec.landmarks)
        with blame(landmarks_path, f"{label}.landmarks"):
            return load_landmarks(landmarks_path), (landmarks_path, f"{label}.landmarks")
    stored = asset.metadata.get("landmarks")
    if not stored:
        raise ConfigError(f"{path.name} stores no feature points; give {label}.landmarks",
                          file=str(path), field=f"{label}.landmarks")
    return (Landmarks(dict(stored), source=str(path),
                      detected_by=asset.metadata.get("landmarks_detected_by")),
            (path, "fmc:landmarks"))


def _check_surface(asset: FaceAsset, path: Path) -> None:
    """A mesh without one triangle of non-zero area has no surface to fit or project onto (a few
    degenerate triangles are fine: the core skips them and says so in the report)."""
    points = asset.mesh.points
    area2 = np.linalg.norm(face_normals(points, asset.mesh.triangles()), axis=1)
    scale = float(np.ptp(points, axis=0).max()) if len(points) else 0.0
    if not (area2 > 1e-12 * scale * scale).any():
        raise AssetError(f"none of the {len(area2)} triangles of the mesh has a non-zero area",
                         file=str(path), field="faces")


def _selector_vertices(selectors: list[str], face: LoadedFace, config: Config,
                      field: str) -> np.ndarray:
    """A part's vertices (model.select_vertices), as a config error naming the part's key."""
    try:
        return select_vertices(face.asset.mesh, selectors)
    except AssetError as error:
        raise ConfigError(f"{error.bare_message} in {face.spec.path.name}",
                          file=str(config.path), field=field) from None


def _part_vertices(config: Config, face: LoadedFace, side: str) -> dict[str, np.ndarray]:
    """Part name -> vertex indices on one side; source-only parts are absent on the target."""
    parts = {}
    for k, part in enumerate(config.parts):
        selectors = getattr(part, side)
        if selectors:
            parts[part.name] = _selector_vertices(selectors, face, config, f"parts[{k}].{side}")
    return parts


def check_outputs(config: Config) -> None:
    """Every output suffix has a writer (the config loader leaves formats to the adapters), and
    the report is not a folder."""
    for k, output in enumerate(config.outputs):
        field = f"outputs[{k}].path"
        try:
            adapter = adapter_for(output.path)
        except FmcError as error:
            raise ConfigError(error.bare_message, file=str(config.path), field=field) from None
        if adapter.write is None:
            raise ConfigError(f"the {adapter.name} adapter cannot write {output.path.suffix} "
                              f"files", file=str(config.path), field=field)
        for name, value in output.options.items():
            problem = adapter.option_problem(name, value)
            if problem:
                raise ConfigError(f"{problem}, got {value!r}", file=str(config.path),
                                  field=f"outputs[{k}].options.{name}")
    if config.report.is_dir():
        raise ConfigError(f"is a folder: {clean(config.report)}", file=str(config.path),
                          field="report")


def _within_asset_roots(function):
    """Files the config's assets name may also live under its ``asset_roots`` (io/trust.py)."""
    @functools.wraps(function)
    def wrapper(config: Config, *args, **kwargs):
        with trust.allowed_roots(config.asset_roots):
            return function(config, *args, **kwargs)
    return wrapper


@dataclass(frozen=True)
class PreparedSource:
    """The source face read and checked, its parts' vertices and the warnings of making it: what
    a batch keeps per worker and reuses for every target with the same source (and parts)."""

    face: LoadedFace
    parts: dict[str, np.ndarray]
    warnings: tuple[str, ...] = ()
    rig_solve: dict | None = None
    # the clone's source side, filled by the first target and reused by the next
    clone_cache: SourceCache = field(default_factory=SourceCache)
    # source meshes' roles (source.auto_roles): mesh -> {"role", "why", "from"}
    mesh_roles: dict[str, dict] = field(default_factory=dict)
    # the source's points detected for cloning.detect_both by the first target that asked, with
    # the soft checks' warnings (or why they could not be)
    detections: dict[str, tuple[Landmarks, list[str]] | Unmatched] = field(default_factory=dict)


@_within_asset_roots
def prepare_source(config: Config, progress: Progress | None = None) -> PreparedSource:
    """Read and check the source face and its parts (synthesizing its shapes if asked)."""
    source = load_face(config.source, "source",
                       detected_to=detected_landmarks_path(config, config.source, "source"),
                       progress=progress)
    source_parts = _part_vertices(config, source, "source")
    mesh_roles = _source_mesh_roles(config, source, source_parts)
    # Nothing is written into the source's file: its document (a GLB's whole buffer, hundreds
    # of MB for a rig of hundreds of shapes) is not kept.
    source = dataclasses.replace(source, asset=dataclasses.replace(source.asset, document=None))
    warnings: list[str] = []
    rig_solve: dict | None = None
    if config.source.synthesize:
        source, rig_solve = _synthesized(source, source_parts, warnings)
    return PreparedSource(source, source_parts, tuple(warnings), rig_solve,
                          mesh_roles=mesh_roles)


def _mesh_pieces(face: LoadedFace) -> dict[str, np.ndarray]:
    """The file's meshes (its document's ``mesh_pieces``: glTF nodes, a USD asset's meshes,
    OBJ objects), when it has two or more."""
    document = face.asset.document
    if not hasattr(document, "mesh_pieces") or \
            document.vertex_count != face.asset.mesh.vertex_count:
        return {}
    pieces = dict(document.mesh_pieces())
    return pieces if len(pieces) > 1 else {}


def _source_mesh_roles(config: Config, source: LoadedFace, parts: dict[str, np.ndarray]
                       ) -> dict[str, dict]:
    """Each mesh of a multi-mesh source with its role: the config's part when one covers it,
    else (``source.auto_roles``) the geometry's, by the target's rules (cloning/roles.py). A
    mesh that is not skin becomes a source part named after it (added to ``parts``): left out
    of the skin the target binds to, and a rigid eye there turns the target's eye in its
    socket (:func:`_source_eyes`). Skin needs no part."""
    meshes = _mesh_pieces(source)
    if not meshes:
        return {}
    named = np.zeros(source.asset.mesh.vertex_count, dtype=bool)
    for vertices in parts.values():
        named[vertices] = True
    out: dict[str, dict] = {}
    free = [name for name, vertices in meshes.items() if not named[vertices].any()]
    for name in meshes:
        if name not in free:
            out[name] = {"role": "part", "why": "a source part of the config covers it",
                         "from": "config"}
    if not free:
        return out
    if not config.source.auto_roles:
        return {**out, **{n: {"role": "skin", "why": "no part names it (source.auto_roles: "
                                                     "false)", "from": "config"} for n in free}}
    from .cloning.roles import default_roles

    mesh = source.asset.mesh
    chosen = default_roles(mesh.points, mesh.triangles(), meshes, dict(source.landmarks.points))
    for name in free:
        choice = chosen[name]
        out[name] = {"role": choice.role, "why": choice.reason, "from": "geometry"}
        if choice.role != "skin":
            parts[name if name not in parts else f"{name}_mesh"] = meshes[name]
    return {n: out[n] for n in meshes}


@_within_asset_roots
def prepare(config: Config, prepared: PreparedSource | None = None,
            progress: Progress | None = None) -> Job:
    """Every check that needs no fitting: outputs first, then both faces and the parts.

    prepared : the source as :func:`prepare_source` made it for this config (a batch's cache).
    progress : called with a detection's stages (``landmarks: auto``, ``detect_both``).
    """
    check_outputs(config)
    _check_detected_paths(config)
    reused = prepared is not None
    prepared = prepared or prepare_source(config, progress)
    source, source_parts, warnings = prepared.face, dict(prepared.parts), list(prepared.warnings)
    if reused and source.detected is not None:
        # A source prepared for an earlier item: its detected points go beside this item's
        # report, not the item's that prepared it.
        detected = detected_landmarks_path(config, config.source, "source")
        source = dataclasses.replace(source, detected=detected, landmarks=dataclasses.replace(
            source.landmarks, source=str(detected)))
    rig_solve = prepared.rig_solve
    target = load_face(config.target, "target",
                       detected_to=detected_landmarks_path(config, config.target, "target"),
                       progress=progress)
    for k, output in enumerate(config.outputs):
        if output.options.get("mode") == "layer" and target.asset.format != "usd":
            raise ConfigError("a layer goes over a USD target; this target is "
                              f"{config.target.path.name}", file=str(config.path),
                              field=f"outputs[{k}].options.mode")
    names = selected_shape_names([s.name for s in source.asset.blendshapes], config.source,
                                 file=config.path)
    if not names:
        raise ConfigError(f"{config.source.path.name} has no blendshapes to clone",
                          file=str(config.path), field="source")
    output_names = _renames(config, names)
    check_planned(config, list(dict.fromkeys([*(s.name for s in target.asset.blendshapes),
                                              *(output_names.get(n, n) for n in names)])))
    warnings = [*source.warnings, *target.warnings, *warnings]
    target_parts = _part_vertices(config, target, "target")
    mesh_roles, auto_parts = _mesh_roles(config, target, target_parts, source, source_parts)
    source = _match_detection(config, source, target, prepared, warnings, progress)
    return Job(source, target, names, source_parts, target_parts, tuple(warnings), output_names,
               rig_solve, mesh_roles, auto_parts,
               source_cache=prepared.clone_cache if reused else None,
               source_mesh_roles=prepared.mesh_roles)


def _mesh_roles(config: Config, target: LoadedFace, parts: dict[str, np.ndarray],
                source: LoadedFace, source_parts: dict[str, np.ndarray]
                ) -> tuple[dict[str, dict], tuple[tuple[str, str], ...]]:
    """Each mesh of a multi-mesh target (glTF nodes, a USD asset's meshes: its document's
    ``mesh_pieces``) with its role and why: the config's part when one covers it, else
    (``target.auto_roles``) the geometry's choice (cloning/roles.py), added to ``parts`` as a
    target part named after the mesh (skin needs no part). An eye is paired with the source's
    eye in its socket (added to ``source_parts`` under the same name), or held still when the
    source has none."""
    document = target.asset.document
    if not hasattr(document, "mesh_pieces") or \
            document.vertex_count != target.asset.mesh.vertex_count:
        return {}, ()
    meshes = dict(document.mesh_pieces())
    if len(meshes) < 2:
        return {}, ()
    owner: dict[int, str] = {}
    for part in config.parts:
        if part.name in parts:
            owner.update(dict.fromkeys(parts[part.name].tolist(), part.name))
    roles = {p.name: p.role for p in config.parts}
    out: dict[str, dict] = {}
    free: dict[str, np.ndarray] = {}
    for name, vertices in meshes.items():
        named = {owner[v] for v in vertices.tolist() if v in owner}
        if named:
            out[name] = {"role": "/".join(sorted({roles[n] for n in named})),
                         "why": f"the config's part {', '.join(sorted(named))}",
                         "from": "config"}
        else:
            free[name] = vertices
    if not free:
        return out, ()
    if not config.target.auto_roles:
        out.update({n: {"role": "skin", "why": "no part names it (target.auto_roles: false)",
                        "from": "config"} for n in free})
        return out, ()
    from .cloning.roles import default_roles

    mesh = target.asset.mesh
    # every mesh is measured (the skin is the one with the feature points, whoever names it);
    # the choices are taken for the meshes no part names
    chosen = default_roles(mesh.points, mesh.triangles(), meshes, dict(target.landmarks.points))
    source_eyes = _source_eyes(source, source_parts)
    auto = []
    for name in free:
        choice = chosen[name]
        role, why = choice.role, choice.reason
        part = name if name not in parts and name not in source_parts else f"{name}_mesh"
        if choice.eye is not None:
            if choice.eye in source_eyes:
                source_parts[part] = source_eyes[choice.eye]
                why += f"; turns with the source's {choice.eye.replace('_', ' ')}"
            else:
                role = "static"
                why += "; the source has no eye part there to turn it with, so it is held still"
        out[name] = {"role": role, "why": why, "from": "geometry"}
        if role != "skin":
            parts[part] = free[name]
            auto.append((part, role))
    return {n: out[n] for n in meshes}, tuple(auto)


def _source_eyes(source: LoadedFace, source_parts: dict[str, np.ndarray]
                 ) -> dict[str, np.ndarray]:
    """eye_left / eye_right -> the source's vertices in that socket: the connected pieces of
    its parts (an eyeball, an iris) that the eye rule of cloning/roles.py places there."""
    from .cloning.interior import pieces
    from .cloning.roles import eye_of

    mesh = source.asset.mesh
    triangles = mesh.triangles()
    marks = dict(source.landmarks.points)
    found: dict[str, list[np.ndarray]] = {}
    for vertices in source_parts.values():
        for piece in pieces(vertices, triangles, mesh.vertex_count):
            eye = eye_of(mesh.points, marks, piece)
            if eye is not None:
                found.setdefault(eye, []).append(piece)
    return {eye: np.unique(np.concatenate(p)) for eye, p in found.items()}


def _renames(config: Config, names: list[str]) -> dict[str, str]:
    """The output names of the shapes to clone (config ``names``), checked for clashes."""
    unknown = sorted(set(config.names.map) - set(names))
    if unknown:
        raise ConfigError(f"{', '.join(map(repr, unknown))} is not a shape this run clones",
                          file=str(config.path), field="names.map")
    try:
        return renames(names, config.names.preset, config.names.map)
    except ValueError as error:
        raise ConfigError(str(error), file=str(config.path),
                          field="names.map" if config.names.map else "names.preset") from None


def _synthesized(face: LoadedFace, parts: dict[str, np.ndarray],
                 warnings: list[str]) -> tuple[LoadedFace, dict | None]:
    """The source with the MPEG-4 morph targets made on its skin (source.synthesize): bumps,
    or solved from the source's own shapes (``from: rig``, or ``auto`` when it has shapes);
    with the rig, also the solve's report (table and measures per shape)."""
    from .mpeg4.synthesize import synthesize

    mesh = face.asset.mesh
    spec = face.spec
    skin = np.ones(mesh.vertex_count, dtype=bool)
    for indices in parts.values():
        skin[indices] = False
    rig = face.asset.blendshapes
    use_rig = spec.synthesize_from == "rig" or (spec.synthesize_from == "auto" and rig)
    if spec.synthesize_from == "rig" and not rig:
        raise ConfigError(f"{spec.path.name} has no blendshapes to solve the MPEG-4 shapes "
                          f"from; use synthesize: true (bumps)", file=str(clean(spec.path)),
                          field="source.synthesize.from")
    report = None
    with blame(clean(spec.path), "source.synthesize"):
        if use_rig:
            from .mpeg4.rig_solve import load_fap_table, solve_from_rig

            table = load_fap_table(spec.fap_table) if spec.fap_table else None
            result = solve_from_rig(mesh.points, mesh.triangles(), dict(face.landmarks.points),
                                    rig, skin_mask=skin, table=table)
            shapes, notes = result.shapes, result.warnings
            report = {"rig": spec.path.name, **result.report}
        else:
            shapes, notes = synthesize(mesh.points, mesh.triangles(),
                                       dict(face.landmarks.points), skin_mask=skin)
    warnings.extend(f"source: synthesize: {note}" for note in notes)
    asset = face.asset
    return LoadedFace(FaceAsset(mesh, tuple(shapes), asset.path, asset.format, asset.document,
                                asset.metadata), face.landmarks, face.spec, face.warnings,
                      face.detected), report


# ------------------------------------------------------------------------------- cloning

# Source shape metadata that does not carry over to a clone: "source" is the file the shape came
# from (an absolute path of this machine), inbetweens and normal offsets are per source vertex.
_NOT_CARRIED = ("source", "inbetweens", "normal_offsets")


def _carried(metadata: dict) -> dict:
    return {k: v for k, v in metadata.items() if k not in _NOT_CARRIED}


def _core_face(face: LoadedFace, parts: dict[str, np.ndarray], label: str) -> Face:
    return Face(face.asset.mesh.points, face.asset.mesh.triangles(),
                dict(face.fit_landmarks.points), parts, label)


def detected_sides(job: Job) -> list[str]:
    """The faces whose fitted feature points a detector placed (this run's ``landmarks: auto``,
    a file whose ``detected_by`` says so, or ``cloning.detect_both``)."""
    return [label for label, face in (("source", job.source), ("target", job.target))
            if face.fit_landmarks.detected_by is not None]


def settings_from(config: Config, detected: bool = False,
                  target_detected: bool | None = None) -> CloneSettings:
    """The core's settings; ``detected``: either face's feature points were detected, so the
    fit takes ``cloning.detected_smoothing`` and ``detected_outlier_scale``, and when the
    target's were (``target_detected``, default ``detected``) its lip contours start at
    ``cloning.detected_mouth_corners`` (decision 017)."""
    options = config.cloning
    return CloneSettings(
        moving_threshold=options.moving_threshold, ray_length=options.ray_length,
        refine=options.refine.enabled, pairs_per_round=options.refine.pairs_per_round,
        max_rounds=options.refine.max_rounds, min_spacing=options.refine.min_spacing,
        projection_ray_length=options.projection_ray_length,
        normal_offsets=options.normal_offsets, contour_pairs=options.contours.pairs,
        contour_walk=options.contours.walk, contour_spacing=options.contours.spacing,
        **options.detected_settings(detected, target_detected),
        slide_rounds=options.slide_rounds,
        projection_closest_ratio=options.projection_closest_ratio,
        register=options.register.enabled, register_stiffness=options.register.stiffness,
        register_iterations=options.register.iterations,
        register_landmark_weight=options.register.landmark_weight,
        register_max_distance=options.register.max_distance,
        register_contour_weight=options.register.contour_weight,
        register_spacing=options.register.spacing,
        register_fine_spacing=options.register.fine_spacing,
        register_fine_stiffness=options.register.fine_stiffness, transport=options.transport,
        auto_residual=options.auto_residual,
        interior=options.interior.enabled, interior_max_distance=options.interior.max_distance,
        interior_fade=options.interior.fade, interior_width=options.interior.width,
        contact=options.contact)


def _output_metadata(target: LoadedFace) -> dict:
    """The target's metadata with the feature points the run used (and whether they were
    detected), so an annotated output (USD) needs no sidecar file."""
    metadata = {**target.asset.metadata, "landmarks": dict(target.landmarks.points)}
    metadata.pop("landmarks_detected_by", None)
    if target.landmarks.detected_by is not None:
        metadata["landmarks_detected_by"] = target.landmarks.detected_by
    return metadata


def _smoothing_report(config: Config, job: Job) -> dict:
    detected = detected_sides(job)
    setting, value = config.cloning.smoothing_for(bool(detected))
    matched = [label for label, face in (("source", job.source), ("target", job.target))
               if face.matched is not None]
    own = [label for label in detected if label not in matched]
    why = (f"feature points detected on the {' and the '.join(own)}" if own
           else "no feature points were detected")
    if matched:
        why += f", and on the {matched[0]} to match them (cloning.detect_both)"
    report = {"value": value, "setting": setting, "why": why}
    if detected:  # the weights need a ridge to weigh (rbf.py)
        report["outlier_scale"] = config.cloning.detected_outlier_scale if value > 0 else 0.0
    return report


def clone_job(config: Config, job: Job, progress: Progress | None = None) -> CloneResult:
    """The core on a prepared job (nothing is written)."""
    shapes = {s.name: s for s in job.source.asset.blendshapes}
    detected = detected_sides(job)
    # The core's errors know no file: they are about the pair of faces this config names.
    with blame(config.path, None):
        return clone(
            _core_face(job.source, job.source_parts, "source"),
            _core_face(job.target, job.target_parts, "target"),
            [(n, shapes[n].deltas) for n in job.names],
            fitting_fdps(job.source.fit_landmarks),
            settings_from(config, bool(detected), "target" in detected),
            [*(PartPair(p.name, p.motion, p.role) for p in config.parts if p.target),
             *(PartPair(name, "rigid", role) for name, role in job.auto_parts)], progress,
            job.source_cache)


@_within_asset_roots
def run(config: Config, progress: Progress | None = None,
        prepared: PreparedSource | None = None) -> dict:
    """Run the whole job; returns the report (also written to config.report).

    prepared : the source already read for this config (:func:`prepare_source`), as a batch
    worker keeps it.
    """
    started = time.perf_counter()
    job = prepare(config, prepared, progress)
    source, target, names = job.source, job.target, job.names
    read_at = time.perf_counter()
    shapes = {s.name: s for s in source.asset.blendshapes}
    result = clone_job(config, job, progress)
    cloned_at = time.perf_counter()

    cloned = [BlendShape(job.output_name(n), result.deltas[n],
                         {**_carried(shapes[n].metadata), "cloned_from": config.source.path.name,
                          "source_shape": n})
              for n in names]
    # A target shape of a cloned name is replaced by the clone, never duplicated.
    cloned_names = {s.name for s in cloned}
    kept = [s for s in target.asset.blendshapes if s.name not in cloned_names]
    replaced = [s.name for s in target.asset.blendshapes if s.name in cloned_names]
    # The target's feature points go along, so an annotated output (USD) needs no sidecar file.
    output_asset = FaceAsset(target.asset.mesh, tuple(kept + cloned), target.asset.path,
                             target.asset.format, target.asset.document,
                             _output_metadata(target))
    report = {
        "fmc_pipeline": __version__,
        "config": str(config.path),
        "source": {"path": str(clean(config.source.path)),
                   "vertices": source.asset.mesh.vertex_count,
                   "blendshapes": len(source.asset.blendshapes)},
        "target": {"path": str(clean(config.target.path)),
                   "vertices": target.asset.mesh.vertex_count},
        **{k: v for k, v in result.report.items() if k != "timings_s"},
        "timings_s": {**result.report["timings_s"], "read": read_at - started},
        "blendshapes": [job.output_name(n) for n in names],
        "renamed": dict(job.renamed),
        "replaced_target_blendshapes": replaced,
        **({"mesh_roles": job.mesh_roles} if job.mesh_roles else {}),
        **({"source_mesh_roles": job.source_mesh_roles} if job.source_mesh_roles else {}),
        "kept_target_blendshapes": [s.name for s in kept],
        "outputs": [],
        "warnings": [*job.warnings, *result.warnings],
        **({"rig_solve": job.rig_solve} if job.rig_solve else {}),
        "smoothing": _smoothing_report(config, job),
    }

    def render(outputs: list[Path]) -> str:
        report["outputs"] = [str(p) for p in outputs]
        finished = time.perf_counter()
        report["timings_s"].update(write=finished - cloned_at, total=finished - started)
        return json.dumps(report, indent=2, default=_json_default) + "\n"

    report["landmarks_detected"] = {label: str(face.detected) for label, face in
                                    (("source", source), ("target", target)) if face.detected}
    report["landmarks_matched"] = {"source": source.matched.source} if source.matched else {}
    if source.detector_unavailable:  # a batch redoes this item where MediaPipe runs
        report["detector_unavailable"] = source.detector_unavailable
    write_all(config, output_asset, render, _detected_files(source, target))
    return report


def _detected_files(source: LoadedFace, target: LoadedFace) -> list[tuple[Path, str, str]]:
    """The landmarks files a run writes with its outputs (staged with them, so a failed run
    writes none): ``landmarks: auto``'s, so the run can be repeated with them, and
    ``cloning.detect_both``'s, so a person can see what the clone fitted."""
    from .landmarks.io import landmarks_text

    files = []
    for label, face in (("source", source), ("target", target)):
        if face.detected is not None:
            files.append((face.detected, landmarks_text(
                face.landmarks, mesh=face.asset.mesh.name, file=str(face.detected),
                comment=f"detected on {face.spec.path.name} by landmarks: auto "
                        f"(MediaPipe Face Mesh 0.10.14; fmc_pipeline/landmarks/detect.py)"),
                f"{label}.landmarks"))
    if source.matched is not None:
        path = Path(source.matched.source)
        files.append((path, landmarks_text(
            source.matched, mesh=source.asset.mesh.name, file=str(path),
            comment=f"detected on {source.spec.path.name} by cloning.detect_both, because the "
                    f"target's points were detected: the points the clone fitted (the source's "
                    f"own stay {source.landmarks.source})"), "cloning.detect_both"))
    return files


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
