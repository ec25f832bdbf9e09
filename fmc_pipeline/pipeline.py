"""The ordered stages of a run: read > validate > fit and clone > write (after pyblish).

Everything that can fail on bad input fails before the first byte is written, and every output
is written atomically, so a failed run leaves the previous outputs exactly as they were.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import __version__
from .cloning.clone import CloneSettings, Face, PartPair, clone
from .config import Config, FaceSpec, selected_shape_names
from .errors import ConfigError
from .io import ReadOptions, read_face, write_face
from .io.atomic import atomic_write_text
from .landmarks import REQUIRED_FDPS, fitting_fdps, load_landmarks, validate_landmarks
from .model import BlendShape, FaceAsset, Landmarks

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class LoadedFace:
    asset: FaceAsset
    landmarks: Landmarks
    spec: FaceSpec


def load_face(spec: FaceSpec, label: str) -> LoadedFace:
    """Read a face and its feature points, and check they belong together."""
    asset = read_face(spec.path, ReadOptions(mesh=spec.mesh, blendshapes=spec.blendshapes))
    landmarks = load_landmarks(spec.landmarks)
    validate_landmarks(landmarks, asset.mesh.vertex_count, required=REQUIRED_FDPS,
                       mesh_label=label)
    return LoadedFace(asset, landmarks, spec)


_RANGE = re.compile(r"^(\d+):(\d+)$")


def _selector_vertices(selector: str, face: LoadedFace, config: Config, field: str) -> np.ndarray:
    """A part selector: a group name of the mesh, or a vertex range START:STOP (STOP excluded)."""
    groups, n = face.asset.mesh.groups, face.asset.mesh.vertex_count
    if selector in groups:
        return groups[selector]
    match = _RANGE.match(selector)
    if match:
        start, stop = int(match[1]), int(match[2])
        if not start < stop <= n:
            raise ConfigError(f"vertex range {selector} is outside 0:{n} of "
                              f"{face.spec.path.name}", file=str(config.path), field=field)
        return np.arange(start, stop)
    raise ConfigError(f"no group {selector!r} in {face.spec.path.name} (groups: "
                      f"{', '.join(sorted(groups)) or 'none'}; or give a vertex range START:STOP)",
                      file=str(config.path), field=field)


def _part_vertices(config: Config, face: LoadedFace, side: str) -> dict[str, np.ndarray]:
    """Part name -> vertex indices on one side; source-only parts are absent on the target."""
    parts = {}
    for k, part in enumerate(config.parts):
        selectors = getattr(part, side)
        if selectors:
            parts[part.name] = np.unique(np.concatenate(
                [_selector_vertices(s, face, config, f"parts[{k}].{side}") for s in selectors]))
    return parts


def _core_face(face: LoadedFace, parts: dict[str, np.ndarray], label: str) -> Face:
    return Face(face.asset.mesh.points, face.asset.mesh.triangles(), dict(face.landmarks.points),
                parts, label)


def settings_from(config: Config) -> CloneSettings:
    options = config.cloning
    return CloneSettings(
        moving_threshold=options.moving_threshold, ray_length=options.ray_length,
        refine=options.refine.enabled, pairs_per_round=options.refine.pairs_per_round,
        max_rounds=options.refine.max_rounds, min_spacing=options.refine.min_spacing,
        projection_ray_length=options.projection_ray_length)


def prepare(config: Config) -> tuple[LoadedFace, LoadedFace, list[str]]:
    """Read and validate both faces; returns them and the names of the shapes to clone."""
    source = load_face(config.source, "source")
    target = load_face(config.target, "target")
    names = selected_shape_names([s.name for s in source.asset.blendshapes], config.source)
    if not names:
        raise ConfigError(f"{config.source.path.name} has no blendshapes to clone",
                          file=str(config.path), field="source")
    _part_vertices(config, source, "source")
    _part_vertices(config, target, "target")
    return source, target, names


def run(config: Config, progress: Progress | None = None) -> dict:
    """Run the whole job; returns the report (also written to config.report)."""
    started = time.perf_counter()
    source, target, names = prepare(config)
    read_at = time.perf_counter()
    shapes = {s.name: s for s in source.asset.blendshapes}
    result = clone(
        _core_face(source, _part_vertices(config, source, "source"), "source"),
        _core_face(target, _part_vertices(config, target, "target"), "target"),
        [(n, shapes[n].deltas) for n in names],
        fitting_fdps(source.landmarks), settings_from(config),
        [PartPair(p.name, p.motion) for p in config.parts if p.target], progress)
    cloned_at = time.perf_counter()

    origin = {"cloned_from": config.source.path.name}
    cloned = [BlendShape(n, result.deltas[n], {**shapes[n].metadata, **origin, "source_shape": n})
              for n in names]
    kept = [s for s in target.asset.blendshapes if s.name not in result.deltas]
    output_asset = FaceAsset(target.asset.mesh, tuple(kept + cloned), target.asset.path,
                             target.asset.format, target.asset.document, target.asset.metadata)
    written: list[str] = []
    for output in config.outputs:
        written += [str(p) for p in write_face(output.path, output_asset, output.options)]
    finished = time.perf_counter()

    report = {
        "fmc_pipeline": __version__,
        "config": str(config.path),
        "source": {"path": str(config.source.path), "vertices": source.asset.mesh.vertex_count,
                   "blendshapes": len(source.asset.blendshapes)},
        "target": {"path": str(config.target.path), "vertices": target.asset.mesh.vertex_count},
        **{k: v for k, v in result.report.items() if k != "timings_s"},
        "timings_s": {**result.report["timings_s"], "read": read_at - started,
                      "write": finished - cloned_at, "total": finished - started},
        "blendshapes": names,
        "kept_target_blendshapes": [s.name for s in kept],
        "outputs": written,
        "warnings": result.warnings,
    }
    atomic_write_text(config.report, json.dumps(report, indent=2, default=_json_default) + "\n")
    return report


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
