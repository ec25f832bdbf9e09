"""``fmc-pipeline landmarks check|detect``: the feature-point commands.

Each command takes parsed arguments and returns (lines, warnings) to print; cli.py owns parsing,
printing and exit codes. :func:`add_commands` adds the ``landmarks`` command group to the CLI.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from ..errors import AssetError, ConfigError, blame
from ..io import ReadOptions, read_face
from ..io.atomic import atomic_write_bytes, atomic_write_text
from ..model import FaceAsset, Landmarks
from ..outputs import clean, input_set, refuse_destination, write_all_checked
from ..progress import TerminalProgress
from .io import hand_work, landmarks_beside, load_landmarks, validate_landmarks


def read_asset(path: Path, mesh: list[str] | None) -> FaceAsset:
    """The face a landmarks command works on (``--mesh`` chooses meshes/groups inside it)."""
    with blame(clean(path), "--mesh" if mesh else None):
        return read_face(clean(path), ReadOptions(mesh=mesh))


def _points_for(asset: FaceAsset, path: Path, landmarks: Path | None) -> Landmarks:
    """The file given; else the points the face stores (a USD mesh's); else the file beside
    the face (``head.landmarks.json``, where ``landmarks edit`` saves)."""
    if landmarks is not None:
        return load_landmarks(clean(landmarks))
    stored = asset.metadata.get("landmarks")
    if stored:
        return Landmarks(dict(stored), source=str(clean(path)))
    beside = landmarks_beside(clean(path))
    if beside.is_file():
        return load_landmarks(beside)
    raise ConfigError(f"{path.name} stores no feature points and there is no {beside.name} "
                      f"beside it; give a landmarks file", file=str(clean(path)),
                      field="LANDMARKS")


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
    ``landmarks check`` run first, so an implausible detection writes nothing. Where the
    outputs may go is decided before the detection: never onto anything the face reads (a
    .gltf's buffers and textures), never over hand-placed points unless ``--force``, and the
    file and the preview are written together or not at all."""
    from .checks import check_landmarks, enforce
    from .detect import DETECTED_BY, detect_landmarks, up_hint
    from .io import REQUIRED_FDPS, landmarks_text
    from .preview import preview_png

    output = clean(args.output)
    preview = None if args.preview is None else clean(args.preview)
    if output.suffix.lower() != ".json":
        raise ConfigError("landmarks are written as .json", file=str(output), field="--output")
    if preview is not None and preview.suffix.lower() != ".png":
        raise ConfigError("the preview is written as .png", file=str(preview),
                          field="--preview")
    inputs = input_set([args.face])
    for written, flag in ((output, "--output"), (preview, "--preview")):
        if written is not None:
            refuse_destination(written, inputs, flag)
    if not getattr(args, "force", False):
        _refuse_hand_placed(output)
    asset = read_asset(args.face, args.mesh)
    mesh, face = asset.mesh, clean(args.face)
    triangles = mesh.triangles()
    progress = TerminalProgress(not getattr(args, "quiet", False))
    try:
        with blame(face, "--mesh" if args.mesh else None):
            found = detect_landmarks(mesh.points, triangles, up=up_hint(asset),
                                     progress=lambda stage, done, total: progress(
                                         f"feature points, {stage}", done, total))
    finally:
        progress.close()
    missing = [f for f in REQUIRED_FDPS if f not in found.points]
    if missing:
        raise AssetError(f"could not place the required FDP(s) {', '.join(missing)}",
                         file=str(face))
    # refusals name the face: the file is not written
    landmarks = Landmarks(found.points, source=str(face), mesh=mesh.name,
                          detected_by=DETECTED_BY)
    validate_landmarks(landmarks, mesh.vertex_count, mesh_label=mesh.name)
    warnings: list[str] = []
    if not getattr(args, "no_landmark_checks", False):
        findings = check_landmarks(mesh.points, triangles, found.points)
        warnings = enforce(findings, file=str(face), mesh_label=mesh.name)
    text = landmarks_text(landmarks, mesh=mesh.name,
                          comment=detection_comment(args.face, args.mesh), file=str(output))
    items = [(output, "--output", _writer(lambda staged: atomic_write_text(staged, text)))]
    if preview is not None:
        png = preview_png(mesh.points, triangles, found.points, up=found.up,
                          gaze=found.gaze,
                          title=f"{Path(args.face).name}: {len(found.points)} detected FDPs")
        items.append((preview, "--preview",
                      _writer(lambda staged: atomic_write_bytes(staged, png))))
    written = write_all_checked(items, inputs)
    summary = (f"detected {len(found.points)} feature points on {mesh.name} "
               f"({mesh.vertex_count} vertices) in {found.seconds:.1f} s, "
               f"{found.views_used} views")
    return [summary, *(f"wrote {path}" for path in written)], warnings


def _writer(write):
    """A write_all_checked writer from a function that writes one file at the staged path."""
    def staged_file(staged: Path) -> list[Path]:
        write(staged)
        return [staged]
    return staged_file


def _refuse_hand_placed(output: Path) -> None:
    """A detection replaces an earlier one, not hand work (:func:`.io.hand_work`)."""
    why = hand_work(output) if output.exists() else None
    if why:
        raise ConfigError(f"{why}; --force replaces it", file=str(output), field="--output")


def detection_comment(face: Path, mesh: list[str] | None = None) -> str:
    """The file's comment: where the points came from, and which meshes they index (a file
    made with --mesh numbers the vertices of those meshes only)."""
    chosen = ("" if not mesh else f"; the vertex indices are of --mesh {', '.join(mesh)} "
              f"only: use it with target.mesh (or source.mesh): [{', '.join(mesh)}]")
    return (f"detected on {Path(face).name} by fmc-pipeline landmarks detect (MediaPipe Face "
            f"Mesh 0.10.14 on grey renders, back-projected; fmc_pipeline/landmarks/detect.py)"
            f"{chosen}")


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
                         help="landmarks JSON (default: the points stored on a USD face, else "
                              "FACE's stem .landmarks.json beside it)")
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
                          help="also write a PNG of the face, front and side and the mouth, nose "
                               "and eyes close up, every FDP labelled")
    detector.add_argument("--no-landmark-checks", action="store_true",
                          help="write the points without the plausibility checks (an unusual "
                               "face)")
    detector.add_argument("--force", action="store_true",
                          help="replace an existing output that holds hand work: points not "
                               "marked as detected, or a detection corrected in landmarks edit")
    detector.set_defaults(handler=handler_for(detect))
    for command in (checker, detector):
        command.add_argument("-q", "--quiet", action="store_true", help="print errors only")


def without_checks(config):
    """``config`` with the landmark plausibility checks off on both faces
    (``--no-landmark-checks``)."""
    return replace(config, source=replace(config.source, landmark_checks=False),
                   target=replace(config.target, landmark_checks=False))
