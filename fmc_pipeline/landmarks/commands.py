"""``fmc-pipeline landmarks check|detect``: the feature-point commands.

Each command takes parsed arguments and returns (lines, warnings) to print; cli.py owns parsing,
printing and exit codes. :func:`add_commands` adds the ``landmarks`` command group to the CLI.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ..errors import ConfigError, blame
from ..io import ReadOptions, read_face
from ..model import FaceAsset, Landmarks
from ..outputs import clean
from .io import load_landmarks, validate_landmarks


def read_asset(path: Path, mesh: list[str] | None) -> FaceAsset:
    """The face a landmarks command works on (``--mesh`` chooses meshes/groups inside it)."""
    with blame(clean(path), "--mesh" if mesh else None):
        return read_face(clean(path), ReadOptions(mesh=mesh))


def _points_for(asset: FaceAsset, path: Path, landmarks: Path | None) -> Landmarks:
    if landmarks is not None:
        return load_landmarks(clean(landmarks))
    stored = asset.metadata.get("landmarks")
    if not stored:
        raise ConfigError(f"{path.name} stores no feature points; give a landmarks file",
                          file=str(clean(path)), field="LANDMARKS")
    return Landmarks(dict(stored), source=str(clean(path)))


def check(args) -> tuple[list[str], list[str]]:
    """Format and plausibility checks of a landmarks file on its face; errors raise (exit 2)."""
    from .checks import check_landmarks, enforce

    asset = read_asset(args.face, args.mesh)
    landmarks = _points_for(asset, args.face, args.landmarks)
    mesh = asset.mesh
    with blame(landmarks.source, None):
        validate_landmarks(landmarks, mesh.vertex_count, mesh_label=mesh.name)
        findings = check_landmarks(mesh.points, mesh.triangles(), dict(landmarks.points),
                                   mesh_name=mesh.name, file_mesh_name=landmarks.mesh)
        warnings = enforce(findings, file=landmarks.source, mesh_label=mesh.name,
                           file_mesh_name=landmarks.mesh, mesh_name=mesh.name)
    where = clean(landmarks.source) if landmarks.source else args.face
    summary = (f"ok: {where}: {len(landmarks.points)} feature points plausible on {mesh.name} "
               f"({mesh.vertex_count} vertices), {len(warnings)} warning(s)")
    return [summary], warnings


def add_commands(actions, handler_for) -> None:
    """``check`` into the CLI's ``landmarks`` group (``actions``, its subparsers);
    ``handler_for(function)`` wraps a command function into a CLI handler."""
    sub = actions
    checker = sub.add_parser(
        "check", help="check a landmarks file against its face",
        description="Check a landmarks file on its face: the format, the vertex range, and "
                    "where the points sit (left points at the face's left, midline points on "
                    "the symmetry plane, upper lip and lids above the lower, eye corners at "
                    "the ends of the lids, nose tip in front, nothing on the back of the "
                    "head, the file's mesh name). Severe problems are an error (exit 2), the "
                    "rest warnings.")
    checker.add_argument("face", type=Path, help="the face (.obj .gltf .glb .usd .usda .usdc)")
    checker.add_argument("landmarks", type=Path, nargs="?",
                         help="landmarks JSON (default: the points stored on a USD face)")
    checker.add_argument("--mesh", action="append", metavar="NAME",
                         help="the mesh/group inside FACE the points belong to; repeatable")
    checker.set_defaults(handler=handler_for(check))
    for command in (checker,):
        command.add_argument("-q", "--quiet", action="store_true", help="print errors only")


def without_checks(config):
    """``config`` with the landmark plausibility checks off on both faces
    (``--no-landmark-checks``)."""
    return replace(config, source=replace(config.source, landmark_checks=False),
                   target=replace(config.target, landmark_checks=False))
