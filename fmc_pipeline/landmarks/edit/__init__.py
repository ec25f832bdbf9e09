"""``fmc-pipeline landmarks edit``: see and fix feature points on a mesh in a web browser.

:mod:`.session` holds the editing rules (pick, place, undo, mirror, contours, save) with no web
code; :mod:`.page` draws them with viser (optional extra ``[edit]``); :mod:`.views` places the
camera for the view buttons. This module wires a command line to them.
"""

from __future__ import annotations

import importlib.util
import sys
import time
from pathlib import Path

from ...errors import AssetError, LandmarkError
from ...io import ReadOptions, read_face, side_files
from ..io import landmarks_beside, load_landmarks
from .session import EditSession, file_mesh_name


def default_output(face: Path) -> Path:
    """``head.obj`` -> ``head.landmarks.json`` beside it (the name ``landmarks detect`` uses)."""
    return landmarks_beside(face)


def open_session(face: Path, *, mesh: str | None = None, landmarks: Path | None = None,
                 output: Path | None = None) -> EditSession:
    """Read the face (and its landmarks) and refuse, before any page opens, what cannot work."""
    asset = read_face(face, ReadOptions(mesh=mesh))
    points = asset.mesh.points
    if len(points) == 0 or len(asset.mesh.triangles()) == 0:
        raise AssetError("has no triangles to show", file=str(face))
    start: dict[str, int] = {}
    named = comment = detected_by = None
    edited: tuple[str, ...] = ()
    if landmarks is not None:
        loaded = load_landmarks(landmarks)
        start, detected_by, edited = dict(loaded.points), loaded.detected_by, loaded.edited
        named, comment = file_mesh_name(landmarks)
        outside = [f"{f} -> {i}" for f, i in start.items() if i >= len(points)]
        if outside:
            raise LandmarkError(f"{len(outside)} FDP(s) outside the mesh's {len(points)} "
                                f"vertices ({', '.join(outside[:5])}): is the file made for "
                                f"another mesh? use --mesh", file=str(landmarks), field="points")
    target = output or landmarks or default_output(face)
    return EditSession(points, asset.mesh.triangles(), start, output=Path(target),
                       protected=[face, *side_files(face)],
                       # the OBJ reader names a selected mesh after the file's first object
                       mesh_name=mesh if isinstance(mesh, str) else asset.mesh.name,
                       file_mesh_name=named, comment=comment, detected_by=detected_by,
                       edited=edited)


def detector_for(session: EditSession):
    """The "detect" button's work on the session's mesh (``landmarks detect``'s detector), or
    None when the ``[detect]`` extra (mediapipe) is not installed."""
    if importlib.util.find_spec("mediapipe") is None:
        return None

    def detect() -> tuple[dict[str, int], tuple[str, ...]]:
        from ..detect import DETECTED_BY, detect_landmarks

        found = detect_landmarks(session.points, session.triangles)
        return dict(found.points), tuple(found.missing), DETECTED_BY
    return detect


def edit_command(args) -> int:
    """Serve the page until interrupted (Ctrl-C); says where it saved, or what is unsaved."""
    from .page import EditorPage

    session = open_session(args.face, mesh=args.mesh, landmarks=args.landmarks,
                           output=args.output)
    page = EditorPage(session, title=f"{args.face.name}" + (f" ({args.mesh})" if args.mesh
                                                             else ""),
                      host=args.host, port=args.port, detector=detector_for(session))
    sys.stdout.write(f"landmark editor for {args.face} at {page.url} (Ctrl-C to stop); "
                     f"saves to {session.output}\n")
    sys.stdout.flush()
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        page.stop()
    if session.dirty:
        sys.stderr.write(f"warning: stopped with unsaved changes; {session.output} is as it "
                         f"was last saved\n")
    return 0
