"""``fmc-pipeline landmarks check|detect``: the feature-point commands.

Each command takes parsed arguments and returns (lines, warnings) to print; cli.py owns parsing,
printing and exit codes. :func:`add_commands` adds the ``landmarks`` command group to the CLI.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ..errors import AssetError, ConfigError, blame
from ..io import ReadOptions, read_face
from ..io.atomic import same_file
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


def detect(args) -> tuple[list[str], list[str]]:
    """Detect the feature points of a face and write them (and a preview); the same checks as
    ``landmarks check`` run first, so an implausible detection writes nothing."""
    from .checks import check_landmarks, enforce
    from .detect import DETECTED_BY, detect_landmarks, up_hint
    from .io import REQUIRED_FDPS, write_landmarks

    output = clean(args.output)
    if output.suffix.lower() != ".json":
        raise ConfigError("landmarks are written as .json", file=str(output), field="--output")
    if args.preview is not None and args.preview.suffix.lower() != ".png":
        raise ConfigError("the preview is written as .png", file=str(args.preview),
                          field="--preview")
    for written, flag in ((output, "--output"), (args.preview, "--preview")):
        if written is not None and same_file(written, args.face):
            raise ConfigError(f"would overwrite the input {args.face}", file=str(written),
                              field=flag)
    asset = read_asset(args.face, args.mesh)
    mesh = asset.mesh
    with blame(clean(args.face), "--mesh" if args.mesh else None):
        found = detect_landmarks(mesh.points, mesh.triangles(), up=up_hint(asset))
    missing = [f for f in REQUIRED_FDPS if f not in found.points]
    if missing:
        raise AssetError(f"could not place the required FDP(s) {', '.join(missing)}",
                         file=str(clean(args.face)))
    landmarks = Landmarks(found.points, source=str(output), mesh=mesh.name,
                          detected_by=DETECTED_BY)
    validate_landmarks(landmarks, mesh.vertex_count, mesh_label=mesh.name)
    findings = check_landmarks(mesh.points, mesh.triangles(), found.points)
    warnings = enforce(findings, file=str(output), mesh_label=mesh.name)
    write_landmarks(output, landmarks, mesh=mesh.name, comment=detection_comment(args.face))
    summary = (f"detected {len(found.points)} feature points on {mesh.name} "
               f"({mesh.vertex_count} vertices) in {found.seconds:.1f} s, "
               f"{found.views_used} views")
    lines = [summary, f"wrote {output}"]
    if args.preview is not None:
        from .preview import write_preview

        path = write_preview(clean(args.preview), mesh.points, mesh.triangles(), found.points,
                             up=found.up, gaze=found.gaze,
                             title=f"{Path(args.face).name}: {len(found.points)} detected FDPs")
        lines.append(f"wrote {path}")
    return lines, warnings


def detection_comment(face: Path) -> str:
    return (f"detected on {Path(face).name} by fmc-pipeline landmarks detect (MediaPipe Face "
            f"Mesh 0.10.14 on grey renders, back-projected; fmc_pipeline/landmarks/detect.py)")


def add_commands(actions, handler_for) -> None:
    """``check`` and ``detect`` into the CLI's ``landmarks`` group (``actions``, its subparsers);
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
    detector = sub.add_parser(
        "detect", help="detect the feature points of a face (MediaPipe Face Mesh)",
        description="Detect the MPEG-4 feature points of a face: MediaPipe Face Mesh on grey "
                    "renders of the mesh from several views, cast back onto the mesh, combined "
                    "per point; eye and lip points snap to the openings, pupils to the eye "
                    "meshes. Needs the [detect] extra. The result is checked like 'landmarks "
                    "check' before it is written.")
    detector.add_argument("face", type=Path, help="the face (.obj .gltf .glb .usd .usda .usdc)")
    detector.add_argument("-o", "--output", type=Path, required=True,
                          help="the landmarks JSON to write")
    detector.add_argument("--mesh", action="append", metavar="NAME",
                          help="the mesh/group inside FACE that is the head; repeatable")
    detector.add_argument("--preview", type=Path,
                          help="also write a PNG of the face, front and side, every FDP labelled")
    detector.set_defaults(handler=handler_for(detect))
    for command in (checker, detector):
        command.add_argument("-q", "--quiet", action="store_true", help="print errors only")


def without_checks(config):
    """``config`` with the landmark plausibility checks off on both faces
    (``--no-landmark-checks``)."""
    return replace(config, source=replace(config.source, landmark_checks=False),
                   target=replace(config.target, landmark_checks=False))
