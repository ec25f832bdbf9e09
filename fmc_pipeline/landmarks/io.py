"""Feature-point files: which MPEG-4 FDP sits on which vertex of a mesh.

Format (``schemas/landmarks.v1.schema.json``)::

    {"version": 1, "mesh": "head", "comment": "...", "detected_by": "...",
     "points": {"2.1": 1234, "3.5": 88}}

Indices are 0-based in the mesh file's own vertex order. Every error names the file and the JSON
path (``points.2.17``) so a user can fix the file without reading code.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from functools import lru_cache
from importlib import resources
from pathlib import Path

import jsonschema

from .. import budgets
from ..errors import LandmarkError, OutputError
from ..io import trust
from ..io.atomic import atomic_write_text
from ..model import Landmarks
from ..mpeg4.fdps import FDPS, FMC_CANDIDATES, FMC_EXCLUDED, GROUP_SIZES, standard_order

FORMAT_VERSION = 1
SCHEMA_NAME = "landmarks.v1.schema.json"

REQUIRED_FDPS: tuple[str, ...] = (
    "2.1", "2.2", "2.3", "2.4", "2.5",
    "3.1", "3.2", "3.3", "3.4", "3.7", "3.8", "3.11", "3.12",
    "4.1", "4.2", "4.5", "4.6",
    "8.1", "8.2", "8.3", "8.4",
    "9.3", "9.15",
)
"""FDPs a face must have for the pipeline to run.

* Eye contours 3.1-3.4, 3.7, 3.8, 3.11, 3.12 and inner-lip contour 2.2-2.5: they outline the eye
  and mouth openings, whose borders must stay separate when a motion is cloned.
* FAPU points (section C) 9.15, 8.3, 8.4, 2.2, 3.1, 3.3; pupils 3.5/3.6 are optional because
  :func:`~fmc_pipeline.mpeg4.fapu.compute_fapu` falls back to 3.1/3.2 and 3.11/3.8.
* A first RBF fit spread over all three axes: chin 2.1 (low), nose tip 9.3 (front), brows
  4.1/4.2/4.5/4.6 (high, wide) and outer lips 8.1-8.4.
"""

OPTIONAL_FDPS: tuple[str, ...] = tuple(f for f in FMC_CANDIDATES if f not in REQUIRED_FDPS)
"""The rest of the FMC candidates (reference D2): used for fitting when a file has them."""

IGNORED_FDPS: tuple[str, ...] = FMC_EXCLUDED
"""Tongue, teeth, ears, hair thickness (paper's exclusion rule): accepted, never fitted."""


def landmarks_beside(face: str | os.PathLike) -> Path:
    """``head.obj`` -> ``head.landmarks.json`` beside it: where ``landmarks edit`` saves by
    default and ``landmarks check`` looks when given no file."""
    face = Path(face)
    return face.with_name(face.stem + ".landmarks.json")


@lru_cache(maxsize=1)
def landmarks_schema() -> dict:
    """The v1 JSON schema, read from the installed package (``fmc_pipeline/schemas``)."""
    text = (resources.files("fmc_pipeline") / "schemas" / SCHEMA_NAME).read_text("utf-8")
    return json.loads(text)


def fitting_fdps(landmarks: Landmarks) -> tuple[str, ...]:
    """Ids of ``landmarks`` that take part in the fit (required + optional), in standard order."""
    return tuple(f for f in FMC_CANDIDATES if f in landmarks.points)


def load_landmarks(path: str | os.PathLike) -> Landmarks:
    """Read and check a landmarks file; indices are checked against a mesh by validate_landmarks."""
    source = str(path)
    try:
        trust.check_input(path, error=LandmarkError)
        # the size first: a landmarks file holds at most 84 points, a few KB
        budgets.check("config_kb", round(os.stat(path).st_size / 1024, 1), file=source,
                      field=None, error=LandmarkError, unit=" KB")
        text = Path(path).read_text("utf-8")
    except FileNotFoundError:
        raise LandmarkError("landmarks file not found", file=source) from None
    except UnicodeDecodeError as exc:
        raise LandmarkError(f"not UTF-8 text (byte {exc.start})", file=source) from None
    except OSError as exc:
        raise LandmarkError(f"cannot read: {exc.strerror}", file=source) from None
    document = _parse_json(text, source)
    _check_document(document, source)
    points = {f: int(document["points"][f]) for f in standard_order(document["points"])}
    mesh = document.get("mesh")
    try:
        edited = standard_order(document.get("edited", ()))
    except LandmarkError as error:
        raise LandmarkError(error.bare_message, file=source, field="edited") from None
    return Landmarks(points=points, source=source, mesh=mesh if isinstance(mesh, str) else None,
                     detected_by=document.get("detected_by"), edited=edited)


def hand_work(path: str | os.PathLike) -> str | None:
    """Why an existing file may not be replaced by a detection, or None when it may (an earlier
    detection nobody edited): it holds points placed by hand (no ``detected_by``), a detection
    a person corrected (``edited``), or no feature points at all."""
    try:
        earlier = load_landmarks(path)
    except LandmarkError:
        return "exists and is not a landmarks file"
    if earlier.detected_by is None:
        return (f"holds {len(earlier.points)} feature points not marked as detected (placed or "
                f"checked by hand)")
    if earlier.edited:
        return (f"holds a detection with {len(earlier.edited)} point(s) moved by hand "
                f"({', '.join(earlier.edited)})")
    return None


def _parse_json(text: str, source: str):
    def no_duplicates(pairs):
        keys = [k for k, _ in pairs]
        repeated = sorted({k for k in keys if keys.count(k) > 1})
        if repeated:
            raise LandmarkError(f"key {', '.join(map(repr, repeated))} appears more than once "
                                f"in one object", file=source)
        return dict(pairs)

    def no_constant(name):
        raise LandmarkError(f"{name} is not valid JSON", file=source)

    try:
        return budgets.load_json(text, file=source, field=None, error=LandmarkError,
                                 object_pairs_hook=no_duplicates, parse_constant=no_constant)
    except LandmarkError as exc:
        if exc.bare_message.startswith("invalid JSON: "):  # the message this file always gave
            raise LandmarkError("not valid JSON: " + exc.bare_message[14:], file=source) from None
        raise


def _check_document(document, source: str) -> None:
    """The checks with the clearest messages first, then the schema for everything else."""
    if isinstance(document, dict):
        version = document.get("version", FORMAT_VERSION)
        if type(version) is not int or version != FORMAT_VERSION:
            raise LandmarkError(f"unsupported landmarks version {version!r}: this fmc-pipeline "
                                f"reads version {FORMAT_VERSION}", file=source, field="version")
        points = document.get("points")
        if isinstance(points, dict):
            for fdp, index in points.items():
                if fdp not in FDPS:
                    raise LandmarkError(f"unknown FDP id {fdp!r}{_id_hint(fdp)}", file=source,
                                        field=f"points.{fdp}")
                if type(index) is int and index < 0:
                    raise LandmarkError(f"negative vertex index {index}", file=source,
                                        field=f"points.{fdp}")
    validator = jsonschema.Draft202012Validator(landmarks_schema())
    errors = sorted(validator.iter_errors(document), key=lambda e: list(map(str, e.path)))
    if errors:
        error = errors[0]
        where = ".".join(str(part) for part in error.absolute_path) or None
        raise LandmarkError(f"schema violation: {error.message}", file=source, field=where)


def _id_hint(fdp: str) -> str:
    group, _, index = fdp.partition(".")
    # isascii: str.isdigit() is True for '²', which int() refuses (found by tools/fuzz.py)
    if group.isascii() and group.isdigit() and len(group) < 4 and int(group) in GROUP_SIZES:
        return f" (group {group} has {group}.1 to {group}.{GROUP_SIZES[int(group)]})"
    return " (ids are 'group.index', groups 2 to 11, e.g. '2.1')"


def validate_landmarks(landmarks: Landmarks, vertex_count: int, *,
                       required: Iterable[str] = REQUIRED_FDPS,
                       mesh_label: str = "source") -> None:
    """Check ``landmarks`` against the mesh it annotates; raises LandmarkError on the first kind
    of problem, listing every instance of it.

    Two fitted FDPs on one vertex are an error: duplicate RBF centres make the fit singular.
    Ignored (excluded) points are only range-checked.
    """
    source = landmarks.source
    bad = [(f, i) for f, i in _ordered_items(landmarks) if not 0 <= i < vertex_count]
    if bad:
        listing = ", ".join(f"{f} -> {i}" for f, i in bad)
        raise LandmarkError(
            f"{len(bad)} FDP(s) outside the {mesh_label} mesh's {vertex_count} vertices "
            f"(valid 0..{vertex_count - 1}): {listing}", file=source,
            field=f"points.{bad[0][0]}" if len(bad) == 1 else "points")
    by_vertex: dict[int, list[str]] = {}
    for fdp in fitting_fdps(landmarks):
        by_vertex.setdefault(landmarks.points[fdp], []).append(fdp)
    shared = [(v, fdps) for v, fdps in by_vertex.items() if len(fdps) > 1]
    if shared:
        listing = "; ".join(f"{' and '.join(fdps)} on vertex {v}" for v, fdps in shared)
        raise LandmarkError(f"FDPs share a vertex of the {mesh_label} mesh: {listing} (each "
                            f"fitted feature point needs its own vertex)", file=source,
                            field="points")
    missing = [f for f in standard_order(required) if f not in landmarks.points]
    if missing:
        raise LandmarkError(f"the {mesh_label} landmarks lack {len(missing)} required FDP(s): "
                            f"{', '.join(missing)}", file=source, field="points")


def _ordered_items(landmarks: Landmarks) -> list[tuple[str, int]]:
    """(id, index) in standard order; unknown ids and non-integer indices are errors."""
    for fdp in landmarks.points:
        if fdp not in FDPS:
            raise LandmarkError(f"unknown FDP id {fdp!r}{_id_hint(str(fdp))}",
                                file=landmarks.source, field=f"points.{fdp}")
    items = []
    for fdp in standard_order(landmarks.points):
        index = landmarks.points[fdp]
        if isinstance(index, bool) or not hasattr(index, "__index__"):
            raise LandmarkError(f"vertex index must be an integer, got {index!r}",
                                file=landmarks.source, field=f"points.{fdp}")
        items.append((fdp, int(index)))
    return items


def write_landmarks(path: str | os.PathLike, landmarks: Landmarks, *, mesh: str | None = None,
                    comment: str | None = None) -> None:
    """Write a v1 file atomically, points in standard order (readable diffs); a detected set
    (``landmarks.detected_by``) says so in the file."""
    text = landmarks_text(landmarks, mesh=mesh, comment=comment, file=str(path))
    try:
        atomic_write_text(path, text)
    except OSError as exc:
        raise OutputError(f"cannot write landmarks: {exc.strerror}", file=str(path)) from None


def landmarks_text(landmarks: Landmarks, *, mesh: str | None = None, comment: str | None = None,
                   file: str = "landmarks") -> str:
    """The v1 file's text (write_landmarks), for a caller that stages it with other outputs."""
    document: dict = {"version": FORMAT_VERSION}
    if mesh is not None:
        document["mesh"] = mesh
    if comment is not None:
        document["comment"] = comment
    if landmarks.detected_by is not None:
        document["detected_by"] = landmarks.detected_by
    if landmarks.edited:
        document["edited"] = list(standard_order(landmarks.edited))
    document["points"] = dict(_ordered_items(landmarks))
    _check_document(document, file)  # never write a file load_landmarks would refuse
    return json.dumps(document, indent=2) + "\n"
