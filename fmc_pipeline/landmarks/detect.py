"""Feature points without hand work: MediaPipe Face Mesh on renders of the mesh, cast back.

Public API (``landmarks detect``, ``landmarks: auto`` and the editor call it)::

    detect_landmarks(vertices, faces, *, up=None, gaze=None, progress=None,
                     size=DETECT_SIZE) -> Detection
    Detection.points       # FDP id -> vertex index (what a landmarks file holds)
    Detection.diagnostics  # FDP id -> PointDiagnostics (views used, spread, how it was snapped)
    Detection.up, .gaze    # (3,) unit vectors of the face found

``vertices`` (N, 3) float, ``faces`` (F, 3) int triangles (callers triangulate n-gons);
``up``/``gaze`` are hints (the asset's up axis); ``progress(stage, done, total)``.

How (issue 11; FINDINGS.md item 8 measured one front view and nearest vertex at 5-6 % of the
eye-corner distance, with misses over the openings):

1. *Find the face.* Grey renders (:mod:`.render`) along the hinted view first, then along every
   axis direction with every axis up (24 views), until MediaPipe finds a face whose depth
   estimate agrees with the mesh's (:func:`_find_face`: rolled, upside-down and hollow-mask
   "faces" do not); the face's own up, left and gaze then come from its landmarks cast onto
   the mesh, so a head turned +-90 degrees or lying down is found and then seen square-on.
2. *Views.* Yaw 0/+-20 degrees by pitch 0/+-15 degrees about the face found (nine), framed on
   the face; each detection's 478 pixels are cast back along the very rays that drew them
   (brow points from their landmark's pixel moved by a measured offset, BIAS).
3. *Combine.* Per landmark the median of its hits over the views, after dropping views where the
   hit is grazing (n . ray < 0.3), lands off the skin (an eyeball behind a lid, a tooth behind
   the lips) or on the inside of the head (seen through the mouth), then hits far from that
   median (another surface in front: hidden).
4. *Map and snap.* MediaPipe index -> FDP as on the canonical face, where vertex i is landmark i
   (configs/sample/mediapipe_face.landmarks.json, docs/landmarks.md); the nearest skin vertex,
   each FDP its own; the nose tip the most frontal skin vertex near it, the nose base (9.15)
   the concave corner of the profile between it and the upper lip, the alae (9.1/9.2) the
   widest point of the nose in front of its base, the inner-lip mid-points (2.2/2.3) the edges
   of the slit in the midline profile between the outer lip mid-points, the inner-lip corners
   (2.4/2.5) the fold in a column of rays through the detected corner, the outer eye corners
   (3.7/3.12) the lateral end of the eye opening and the lids' mid-points (3.1-3.4) its edges;
   the jaw corners
   (2.13/2.14, on the outline) are not detected. Eye and inner-lip points whose rays mostly
   pass through an opening of the mesh take the opening's boundary beside those rays, pooled
   with the views that landed on the skin (one view more or less then moves the point a
   little instead of switching how it is placed); eye and lip corners keep their skin hits
   whenever they have any (CORNER_FDPS); the pupils (refined iris
   centres) to the front pole of the eye mesh they hit, and are left out when the eyes are not
   separate meshes.

MediaPipe (``mediapipe==0.10.14``, the ``[detect]`` extra) ships its models inside the wheel and
runs offline; it is imported only here, only when detecting.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import AssetError, DetectorUnavailable, FmcError
from .render import Camera, Hits, Scene

Progress = Callable[[str, int, int], None]
# What a landmarks file's "detected_by" says of the points placed here (model.Landmarks).
DETECTED_BY = "fmc-pipeline landmarks/detect.py, MediaPipe Face Mesh 0.10.14"

# FDP -> MediaPipe Face Mesh landmark: configs/sample/mediapipe_face.landmarks.json, whose mesh
# is MediaPipe's canonical face (vertex i = landmark i); a test keeps the two equal.
MEDIAPIPE_INDEX: dict[str, int] = {
    "2.1": 152, "2.2": 13, "2.3": 14, "2.4": 308, "2.5": 78, "2.6": 311,
    "2.7": 81, "2.8": 402, "2.9": 178, "2.10": 199, "2.11": 377, "2.12": 148,
    "2.13": 397, "2.14": 172, "3.1": 386, "3.2": 159, "3.3": 374, "3.4": 145,
    "3.7": 263, "3.8": 133, "3.9": 253, "3.10": 23, "3.11": 362, "3.12": 33,
    "3.13": 257, "3.14": 27, "4.1": 336, "4.2": 107, "4.3": 334, "4.4": 105,
    "4.5": 300, "4.6": 70, "5.1": 432, "5.2": 212, "5.3": 330, "5.4": 101,
    "8.1": 0, "8.2": 17, "8.3": 291, "8.4": 61, "8.5": 269, "8.6": 39,
    "8.7": 405, "8.8": 181, "8.9": 37, "8.10": 267, "9.1": 331, "9.2": 102,
    "9.3": 4, "9.4": 98, "9.5": 327, "9.6": 193, "9.7": 417, "9.12": 197,
    "9.13": 412, "9.14": 188, "9.15": 2,
}
# refine_landmarks=True adds the iris centres: 473 in the face's left eye (with 263/362), 468 in
# its right (with 33/133).
PUPIL_INDEX: dict[str, int] = {"3.5": 473, "3.6": 468}
UPPER_FDPS = frozenset({"2.2", "2.6", "2.7", "3.1", "3.2"})
LOWER_FDPS = frozenset({"2.3", "2.8", "2.9", "3.3", "3.4"})
_OPPOSITE = {"2.2": "2.3", "2.6": "2.8", "2.7": "2.9", "3.1": "3.3", "3.2": "3.4"}
_OPPOSITE.update({lower: upper for upper, lower in list(_OPPOSITE.items())})
# The jaw corners (MediaPipe 397/172) lie on the face's outline, seen edge-on in every view: on
# the ICT face and its remeshes they landed 14-27 % of the eye-corner distance off, and leaving
# them out cut the warp benchmark's motion error with detected points from 8.1 to 4.9 %
# (decision 017). They are not detected; a user adds them by hand if a rig needs them.
OUTLINE_FDPS = frozenset({"2.13", "2.14"})
# FDP -> (left, up) offset in the image, x the eye-corner distance in that view: the FDP's ray
# starts this far from its MediaPipe landmark's and is cast like the others, so the point lands
# on the surface. On untextured renders MediaPipe puts the brows 4-10 % low, and its
# "uppermost" brow points (334/105) about 9 % lateral of MPEG-4's 4.3/4.4. The offsets are the
# median over the ICT sample face and ICT FaceKit identities 1001-1003, each component kept only
# where all four agree in sign and it is at least 2 %; identities 1004-1006, the full ICT head
# and MediaPipe's own face are where it is reported (decision 017). The outer corners' outward
# 3 % (4.5 to the face's left, 4.6 to its right) is the value of 0, 1.5, 2, ..., 4, 6 % with the
# least summed 4.5 + 4.6 error over those same four faces (decision 017, sixth round).
BROW_OUTWARD = 0.03
BIAS: dict[str, tuple[float, float]] = {
    "4.1": (-0.032, 0.057), "4.2": (0.0, 0.052), "4.3": (-0.098, 0.058),
    "4.4": (0.078, 0.082), "4.5": (BROW_OUTWARD, 0.045), "4.6": (-BROW_OUTWARD, 0.059),
}
# Where each FDP's ray comes from in a view's rays: its landmark, or a shifted copy after the
# 478 landmarks (BIAS).
_RAY = {**{f: i for f, i in MEDIAPIPE_INDEX.items() if f not in BIAS},
        **{f: 478 + k for k, f in enumerate(BIAS)}}
OPENING_FDPS = frozenset({"2.2", "2.3", "2.4", "2.5", "2.6", "2.7", "2.8", "2.9",
                          "3.1", "3.2", "3.3", "3.4", "3.7", "3.8", "3.11", "3.12"})
# Corners of the eyes and of the inner lips: where the lids or lips meet, so a ray near one lands
# on the skin on one side or the other; the snap beside a ray through the opening (front-most
# vertex, above or below it) has no side for them and took a lid vertex 5-7 % of the eye-corner
# distance off (3.12 on the warped ICT face, identity 1004, the full head) where most views
# looked through the eye. A corner keeps its skin hits whenever it has any (decision 017).
CORNER_FDPS = frozenset({"2.4", "2.5", "3.7", "3.8", "3.11", "3.12"})
# Landmarks that give the face's frame: eye corners, chin (152) and forehead top (10).
_LEFT_EYE, _RIGHT_EYE, _CHIN, _TOP = (263, 362), (33, 133), 152, 10

SEARCH_SIZE = 256           # px, views that look for the face
DETECT_SIZE = 512           # px, views that place the points: on the sample faces 512 px
#                             beat 384 and 256 (required median: ICT 1.9/2.0/2.5 %, MediaPipe
#                             2.7/4.0/6.0 %) at about 4x the render time of 256
# (yaw, pitch) degrees: the 3 x 3 grid of yaw 0/+-20 and pitch 0/+-15. Against the five views
# of the cross (front, yaw +-20, pitch +-15) it cut the motion error with points detected on
# both faces on every benchmark case (warp 6.2 -> 5.8 %, remesh_50 3.8 -> 2.9, remesh_200
# 4.5 -> 2.0, paper_size 8.7 -> 5.7) at 9/5 of the placement time (decision 017).
VIEWS = tuple((yaw, pitch) for pitch in (0.0, 15.0, -15.0) for yaw in (0.0, 20.0, -20.0))
GRAZING = 0.3               # |n . ray| below this: the view sees the point edge-on
HIDDEN = 0.04               # x eye-corner distance: a hit this far from the median is another
#                             surface in front of the point (or a bad detection)
SLIT_REACH = 0.03           # x eye-corner distance: how near a ray an opening's edge must be
SLIT_DEPTH = 0.1            # x eye-corner distance: how far behind the ray's hit it may be
OPENING_DEPTH = 0.3         # x eye-corner distance: how far behind the skin around it
GOOD_DEPTH = 0.9            # depth agreement of a view that surely shows the face upright
FAIR_DEPTH = 0.8            # the least agreement of a view accepted after trying all 24
FRONTAL = 0.7              # a face found in a view must look at it within ~45 degrees
FACE_MARGIN = 0.25          # framing around the detected face, of its extent
NOSE_REACH = 0.25           # x eye-corner distance: the nose tip is the most frontal skin
#                             vertex this near the detected one (decision 017)
NOSE_BASE_RAYS = 41         # rays along the chord nose tip - upper lip that find 9.15
LIP_SLIT_RAYS = 81          # rays along the chord 8.1 - 8.2 that find the slit (0.2-0.3 % of
#                             the eye-corner distance apart: a closed slit is a few rays wide),
#                             and along each column of CORNER_SPAN below (0.2 % apart)
LIP_REACH = 0.1             # x eye-corner distance: how far a lip or eye point found by the
#                             geometry may lie from the detected one (the moves measured were
#                             0-4 %; decision 017, eighth round)
CORNER_SPAN = 0.08          # x eye-corner distance: a column of rays through a detected inner
#                             lip corner (or beside an outer eye corner) reaches this far above
#                             and below it ...
LIP_CORNER_FOLD = 0.01      # ... and finds a lip fold there if it is this much deeper than the
#                             column's ends (set a priori; 0.005 placed the same corners on
#                             all 9 faces measured, 0.02 on 8: decision 017, eighth round)
# The outer eye corners' columns, as fractions of the way from the inner corner to the detected
# outer one (0.0125 of an eye's width is about 0.4 % of the eye-corner distance).
EYE_END_STEPS = tuple(np.round(np.arange(0.6, 1.30001, 0.0125), 4))
_EYES = (("3.7", "3.11"), ("3.12", "3.8"))  # (outer, inner) corner of the face's left, right eye
_LIDS = (("3.1", "3.3"), ("3.2", "3.4"))    # (upper, lower) lid mid-point of the left, right eye
ALA_REACH = 0.25            # x eye-corner distance: the ala (9.1/9.2) is searched this near
#                             the detected point ...
ALA_SLACK = 0.02            # ... and no more than this lateral of it (decision 017)


@dataclass(frozen=True)
class PointDiagnostics:
    """How one FDP was placed."""

    fdp: str
    vertex: int
    mediapipe_index: int
    views: int          # views whose hit was used
    spread: float       # median distance of those hits from their median, x eye-corner dist.
    offset: float       # from the combined point to the chosen vertex, x eye-corner distance
    snapped: str        # "nearest vertex" | "opening boundary" | "eye front pole" |
    #                     "most frontal" (the nose tip) | "nose base" (9.15) | "ala" |
    #                     "lip slit" (2.2/2.3) | "lip fold" (2.4/2.5) | "eye end" (3.7/3.12) |
    #                     "lid edge" (3.1-3.4)


@dataclass(frozen=True)
class Detection:
    """Detected feature points on a mesh and how each was found."""

    points: dict[str, int]
    diagnostics: dict[str, PointDiagnostics]
    up: np.ndarray
    gaze: np.ndarray
    scale: float                       # eye-corner distance of the detected face, mesh units
    views_searched: int                # renders until the face was found
    views_used: int                    # of the placement views, those with a face
    seconds: float
    missing: tuple[str, ...] = field(default=())  # FDPs no view could place


def detect_landmarks(vertices: np.ndarray, faces: np.ndarray, *, up: np.ndarray | None = None,
                     gaze: np.ndarray | None = None, progress: Progress | None = None,
                     size: int = DETECT_SIZE) -> Detection:
    """Detect the MPEG-4 feature points of the face mesh (module docstring)."""
    started = time.perf_counter()
    scene = Scene(vertices, faces)
    if not len(scene.faces):
        raise AssetError("the mesh has no faces to render", field="faces")
    step = progress or (lambda stage, done, total: None)
    with _FaceMesh() as model:
        found, searched = _find_face(scene, model, up, gaze, step)
        if found is None:
            raise AssetError(f"no face found in any of {searched} views; is it a head? "
                             f"choose the head mesh with --mesh")
        frame_up, frame_gaze, scale, centre, half = found
        hits, used = _placement_hits(scene, model, frame_up, frame_gaze, centre, half, size,
                                     scale, step)
    points, diagnostics, missing = _place(scene, hits, scale, frame_up, frame_gaze)
    return Detection(points, diagnostics, frame_up, frame_gaze, scale, searched, used,
                     time.perf_counter() - started, missing)


def detect_face_landmarks(asset, *, source: str, what: str = "landmarks: auto"):
    """The :class:`~fmc_pipeline.model.Landmarks` detected on a FaceAsset's mesh (its file's up
    axis as the hint), marked ``detected_by``; a LandmarkError names the required FDPs no view
    could place. ``source``: the file the points will be written to (or read from)."""
    from ..errors import LandmarkError
    from ..model import Landmarks
    from .io import REQUIRED_FDPS

    found = detect_landmarks(asset.mesh.points, asset.mesh.triangles(), up=up_hint(asset))
    missing = [f for f in REQUIRED_FDPS if f not in found.points]
    if missing:
        raise LandmarkError(f"{what} could not place the required FDP(s) {', '.join(missing)}")
    return Landmarks(found.points, source=source, mesh=asset.mesh.name, detected_by=DETECTED_BY)


@dataclass(frozen=True)
class Unmatched:
    """Why :func:`detect_to_match` found no points: ``why`` in one line; ``detector_unavailable``
    when it is the machine's (MediaPipe missing or unusable), not the face's (no face found,
    points that fail the checks), so that a batch redoes the item where MediaPipe runs."""

    why: str
    detector_unavailable: bool


def detect_to_match(asset, *, source: str, checks: bool = True):
    """``cloning.detect_both``'s detection of a face whose points are typed: its checked
    Landmarks and the soft checks' warnings, or :class:`Unmatched` saying why there are none,
    for the caller to warn with and fit the typed points instead."""
    from .checks import plausible
    from .io import validate_landmarks

    notes: list[str] = []
    try:
        found = detect_face_landmarks(asset, source=source, what="detection")
        validate_landmarks(found, asset.mesh.vertex_count, mesh_label="source")
        if checks:
            notes = plausible(asset.mesh, found, "source")
    except FmcError as error:
        return Unmatched(error.bare_message + (f" ({error.hint})" if error.hint else ""),
                         isinstance(error, DetectorUnavailable))
    return found, notes


def up_hint(asset) -> np.ndarray | None:
    """The up axis a :class:`~fmc_pipeline.model.FaceAsset`'s file declares: glTF is +Y up by
    the standard, USD says in its stage metadata; OBJ says nothing (None)."""
    if asset.format == "gltf":
        return np.array([0.0, 1.0, 0.0])
    axis = (asset.metadata.get("usd") or {}).get("up_axis")
    if axis in ("Y", "Z"):
        return np.eye(3)["XYZ".index(axis)]
    return None


# ------------------------------------------------------------------------------- MediaPipe


@contextlib.contextmanager
def _quiet_stderr():
    """MediaPipe's C++ (TFLite, absl) logs straight to file descriptor 2, past Python: an info
    line and two warnings per model, noise among the tool's one-line messages. Point fd 2 at
    /dev/null while MediaPipe runs."""
    sys.stderr.flush()
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


class _FaceMesh:
    """MediaPipe Face Mesh in static-image mode with iris refinement (models in the wheel)."""

    def __enter__(self):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                import mediapipe as mp
        except ImportError:
            raise DetectorUnavailable("detecting landmarks needs MediaPipe, an optional extra",
                                      hint="pip install 'fmc-pipeline[detect]'") from None
        except Exception as error:  # noqa: BLE001 - a broken install (protobuf mismatch, ...)
            raise _unusable(error) from None
        # Quiet for the model's whole life: its graph threads log when they please.
        self._quiet = _quiet_stderr()
        self._quiet.__enter__()
        try:
            self._mesh = mp.solutions.face_mesh.FaceMesh(static_image_mode=True,
                                                         refine_landmarks=True, max_num_faces=1)
        except BaseException as error:
            self._quiet.__exit__(None, None, None)
            if isinstance(error, Exception):  # another release (no mp.solutions), no model
                raise _unusable(error) from None
            raise
        return self

    def __exit__(self, *exc):
        try:
            self._mesh.close()
        finally:
            self._quiet.__exit__(None, None, None)

    def landmarks(self, image: np.ndarray) -> np.ndarray | None:
        """(478, 3) pixel coordinates (u, v) of the face's landmarks and MediaPipe's depth
        estimate (pixels, smaller = nearer the camera), or None."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                result = self._mesh.process(image)
            except (RuntimeError, ValueError) as error:  # the graph's own failures
                raise _unusable(error) from None
        if not result.multi_face_landmarks:
            return None
        marks = result.multi_face_landmarks[0].landmark
        height, width = image.shape[:2]
        return np.array([[m.x * width, m.y * height, m.z * width] for m in marks])


def _unusable(error: Exception) -> DetectorUnavailable:
    """MediaPipe is installed but cannot run Face Mesh: said in one line, as a missing MediaPipe
    is, so a caller that can do without detection (cloning.detect_both) falls back."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        installed = version("mediapipe")
    except PackageNotFoundError:
        installed = "of unknown version"
    return DetectorUnavailable(
        f"detecting landmarks needs MediaPipe 0.10.14's Face Mesh; mediapipe {installed} "
        f"failed: {type(error).__name__}: {' '.join(str(error).split())}",
        hint="pip install 'fmc-pipeline[detect]'")


# ----------------------------------------------------------------------------- finding it


def _axis_views(up: np.ndarray | None, gaze: np.ndarray | None):
    """(gaze, up) pairs to try: the hint (or MPEG-4's +Z gaze, +Y up) first, then all 24
    axis-aligned ones."""
    axes = [np.eye(3)[k] * s for k in range(3) for s in (1.0, -1.0)]
    first_up = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, float)
    if gaze is not None:
        first_gaze = np.asarray(gaze, float)
    elif up is None or abs(first_up[1]) > 0.5:
        first_gaze = np.array([0.0, 0.0, 1.0])
    else:  # Z up (USD/Blender): faces look along -Y
        first_gaze = np.array([0.0, -1.0, 0.0])
    yield first_gaze, first_up
    for g in axes:
        for u in axes:
            if abs(g @ u) < 0.5 and not (np.allclose(g, first_gaze) and np.allclose(u, first_up)):
                yield g, u


def _find_face(scene: Scene, model: _FaceMesh, up, gaze, step: Progress):
    """The face's (up, gaze, eye-corner distance, centre, half-width), or None; and the number
    of views rendered.

    MediaPipe also "finds" faces in views rolled by 90 or 180 degrees and in the hollow back of
    a face mask, with landmarks in the wrong places. Its per-landmark depth estimate tells them
    apart: against the depth of the landmarks cast onto the mesh it correlates by 0.9-0.97 in
    the right views, 0.5-0.77 in rolled or upside-down ones and below 0 from behind (measured on
    the sample faces). The first view that correlates by GOOD_DEPTH wins; else the best one
    above FAIR_DEPTH.
    """
    searched, best = 0, None
    for view_gaze, view_up in _axis_views(up, gaze):
        searched += 1
        step("find face", searched, 24)
        camera = Camera.looking(view_gaze, view_up, scene.vertices, size=SEARCH_SIZE)
        found = _framed_landmarks(scene, model, camera)
        if found is None:
            continue
        marks, frame = found
        agreement = _depth_agreement(scene, camera, marks)
        if best is None or agreement > best[0]:
            best = (agreement, camera, marks, frame)
        if agreement >= GOOD_DEPTH:
            break
    if best is None or best[0] < FAIR_DEPTH:
        return None, searched
    _, camera, marks, (frame_up, frame_gaze, scale) = best
    # Look again square-on (the file's face may be turned by any angle), framed on the face.
    for _ in range(2):
        camera = _face_camera(scene, camera, marks, frame_up, frame_gaze, SEARCH_SIZE)
        searched += 1
        found = _framed_landmarks(scene, model, camera)
        if found is None:
            break
        marks, (frame_up, frame_gaze, scale) = found
    return (frame_up, frame_gaze, scale, camera.centre, camera.half), searched


def _depth_agreement(scene: Scene, camera: Camera, marks: np.ndarray) -> float:
    """Correlation of MediaPipe's depth estimate with the depth of the cast landmarks."""
    hits = scene.cast(*camera.rays(marks[:, 0], marks[:, 1]))
    on = ~np.isnan(hits.point[:, 0])
    if on.sum() < 10:
        return -1.0
    depth = -(hits.point[on] @ camera.forward)
    if np.ptp(depth) <= 0 or np.ptp(marks[on, 2]) <= 0:
        return -1.0
    return float(np.corrcoef(marks[on, 2], depth)[0, 1])


def _framed_landmarks(scene, model, camera):
    """MediaPipe's landmarks in ``camera``'s render and the face frame they give, or None when
    either is missing (no face, or landmarks that do not land on the mesh)."""
    marks = model.landmarks(scene.render(camera)[0])
    if marks is None:
        return None
    frame = _frame(scene, camera, marks)
    return None if frame is None else (marks, frame)


def _frame(scene: Scene, camera: Camera, marks: np.ndarray):
    """(up, gaze, eye-corner distance) from landmarks cast onto the mesh, or None."""
    wanted = [*_LEFT_EYE, *_RIGHT_EYE, _CHIN, _TOP]
    hits = scene.cast(*camera.rays(marks[wanted, 0], marks[wanted, 1]))
    if np.isnan(hits.point).any():
        return None
    p = dict(zip(wanted, hits.point))
    left_eye = (p[_LEFT_EYE[0]] + p[_LEFT_EYE[1]]) / 2
    right_eye = (p[_RIGHT_EYE[0]] + p[_RIGHT_EYE[1]]) / 2
    left = left_eye - right_eye
    scale = float(np.linalg.norm(p[263] - p[33]))
    if scale <= 0:
        return None
    left /= np.linalg.norm(left)
    up = p[_TOP] - p[_CHIN]
    up = up - left * float(up @ left)
    if np.linalg.norm(up) <= 1e-12:
        return None
    up /= np.linalg.norm(up)
    gaze = np.cross(left, up)
    if gaze @ camera.forward < 0:  # a mirrored mesh: trust the camera for the front
        gaze = -gaze
    if gaze @ camera.forward < FRONTAL:
        return None  # a "face" in a profile or oblique view: its landmarks are guesses
    return up, gaze, scale


def _face_camera(scene: Scene, camera: Camera, marks: np.ndarray, up: np.ndarray,
                 gaze: np.ndarray, size: int, yaw: float = 0.0, pitch: float = 0.0) -> Camera:
    """A camera looking at the detected face square-on (then turned by yaw/pitch degrees),
    framed on the face's landmarks with a margin."""
    hits = scene.cast(*camera.rays(marks[:, 0], marks[:, 1]))
    on = hits.point[~np.isnan(hits.point).any(axis=1)]
    centre = on.mean(axis=0)
    view_gaze = _turn(gaze, up, yaw)
    left = np.cross(up, gaze)
    view_gaze = _turn(view_gaze, left, -pitch)
    view_up = _turn(up, left, -pitch)
    right = np.cross(view_up, view_gaze)
    right /= np.linalg.norm(right)
    rel = on - centre
    extent = max(float(np.ptp(rel @ right)), float(np.ptp(rel @ view_up)))
    half = extent / 2 * (1 + 2 * FACE_MARGIN)
    return Camera.looking(view_gaze, view_up, scene.vertices, size=size, centre=centre,
                          half=half)


def _turn(vector: np.ndarray, axis: np.ndarray, degrees: float) -> np.ndarray:
    """``vector`` rotated about unit ``axis`` (Rodrigues)."""
    if degrees == 0.0:
        return vector
    a = np.radians(degrees)
    axis = axis / np.linalg.norm(axis)
    return (vector * np.cos(a) + np.cross(axis, vector) * np.sin(a)
            + axis * float(axis @ vector) * (1 - np.cos(a)))


# ------------------------------------------------------------------------------ placement


@dataclass
class _Hits:
    """Per landmark, the points the views put it at: (views, 478, 3) with NaN for no hit, and
    per view and landmark the hit triangle and cosine."""

    points: list[np.ndarray] = field(default_factory=list)
    triangles: list[np.ndarray] = field(default_factory=list)
    facing: list[np.ndarray] = field(default_factory=list)
    origins: list[np.ndarray] = field(default_factory=list)
    directions: list[np.ndarray] = field(default_factory=list)

    def add_view(self, cast, origins: np.ndarray, directions: np.ndarray) -> None:
        """One view's cast rays (a :meth:`Scene.cast` result) and the rays themselves."""
        self.points.append(cast.point)
        self.triangles.append(cast.triangle)
        self.facing.append(cast.facing)
        self.origins.append(origins)
        self.directions.append(directions)


def _placement_hits(scene: Scene, model: _FaceMesh, up, gaze, centre, half, size, scale,
                    step: Progress) -> tuple[_Hits, int]:
    hits = _Hits()
    used = 0
    front = Camera.looking(gaze, up, scene.vertices, size=size, centre=centre, half=half)
    for k, (yaw, pitch) in enumerate(VIEWS):
        step("detect", k + 1, len(VIEWS))
        camera = front
        if (yaw, pitch) != (0.0, 0.0):
            view_gaze = _turn(gaze, up, yaw)
            left = np.cross(up, gaze)
            view_gaze = _turn(view_gaze, left, -pitch)
            view_up = _turn(up, left, -pitch)
            camera = Camera.looking(view_gaze, view_up, scene.vertices, size=size,
                                    centre=centre, half=half)
        marks = model.landmarks(scene.render(camera)[0])
        if marks is None:
            continue
        used += 1
        origins, directions = camera.rays(marks[:, 0], marks[:, 1])
        origins, directions = _shifted_rays(camera, origins, directions)
        hits.add_view(scene.cast(origins, directions), origins, directions)
    if not used:
        raise AssetError(f"the face found while searching is lost in all {len(VIEWS)} "
                         f"placement views")
    return hits, used


def _shifted_rays(camera: Camera, origins: np.ndarray, directions: np.ndarray):
    """The 478 landmark rays and after them one per BIAS entry, moved across the image from its
    landmark's by the offset times this view's eye-corner distance."""
    if not BIAS:
        return origins, directions
    span = float(np.linalg.norm(origins[263] - origins[33]))
    moved = np.array([origins[MEDIAPIPE_INDEX[f]] + span * (x * camera.right + y * camera.up)
                      for f, (x, y) in BIAS.items()])
    return (np.concatenate([origins, moved]),
            np.concatenate([directions, np.tile(directions[0], (len(moved), 1))]))


def _components(scene: Scene) -> np.ndarray:
    """(N,) connected-component label per vertex (edges of the triangles)."""
    f = scene.faces
    n = len(scene.vertices)
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def _place(scene: Scene, hits: _Hits, scale: float, up: np.ndarray,
           gaze: np.ndarray | None = None):
    component = _components(scene)
    tri_component = component[scene.faces[:, 0]]
    points = np.stack(hits.points)                      # (V, 478, 3)
    triangles = np.stack(hits.triangles)                # (V, 478)
    facing = np.stack(hits.facing)
    origins, directions = np.stack(hits.origins), np.stack(hits.directions)
    on_mesh = triangles >= 0
    # Which side of the triangles is the outside: the side most landmark hits see (a mesh wound
    # inside out has its normals inward). A hit on the other side is the inside of the head
    # seen through an opening, never the point itself.
    outside = 1.0 if (facing[on_mesh] >= 0).mean() >= 0.5 else -1.0
    facing = facing * outside
    mapped = [_RAY[f] for f in MEDIAPIPE_INDEX]
    labels = tri_component[triangles[:, mapped][on_mesh[:, mapped]]]
    skin = int(np.bincount(labels).argmax())
    used_vertices = np.unique(scene.faces)
    skin_vertices = used_vertices[component[used_vertices] == skin]
    skin_tree = cKDTree(scene.vertices[skin_vertices])

    combined: dict[str, tuple[np.ndarray, int, float, str, int]] = {}
    for fdp, index in {**_RAY, **PUPIL_INDEX}.items():
        if fdp in OUTLINE_FDPS:
            continue
        is_pupil = fdp in PUPIL_INDEX
        tri = triangles[:, index]
        hit_component = np.where(tri >= 0, tri_component[np.maximum(tri, 0)], -1)
        good = (tri >= 0) & (facing[:, index] >= GRAZING)
        how = "nearest vertex"
        if is_pupil:
            good &= (hit_component != skin) & (hit_component >= 0)
            how = "eye front pole"
            if not good.any():
                continue  # no eye meshes behind the lids: no pupils
            candidates = points[good, index]
        else:
            # through the opening: past the skin onto another mesh, nothing, or the inside
            through = (hit_component != skin) | (facing[:, index] < 0)
            candidates = points[good & ~through, index]
            corner_on_skin = fdp in CORNER_FDPS and len(candidates)
            if fdp in OPENING_FDPS and through.sum() > len(candidates) and not corner_on_skin:
                # Most rays pass through the opening (a slit or a hole): take the front-most
                # skin vertex beside each ray, on the side of the opening the FDP belongs to,
                # pooled with the rays that did land on the skin (module docstring, 4).
                side = 1.0 if fdp in UPPER_FDPS else -1.0 if fdp in LOWER_FDPS else 0.0
                snapped = []
                for reach in (1, 2, 4):  # a coarse mesh's edge may sit further from the ray
                    snapped = [_beside_ray(scene.vertices, skin_vertices, origins[v, index],
                                           directions[v, index], up, side,
                                           reach * SLIT_REACH * scale,
                                           _stop(scene.vertices, skin_vertices,
                                                 points[v, index], origins[v, index],
                                                 directions[v, index], scale))
                               for v in np.flatnonzero(through)]
                    snapped = [i for i in snapped if i is not None]
                    if snapped:
                        break
                if snapped:
                    candidates = np.concatenate([candidates, scene.vertices[snapped]])
                how = "opening boundary"
        if not len(candidates):
            continue
        centre, spread, count = _robust_median(candidates, HIDDEN * scale)
        combined[fdp] = (centre, count, spread / scale, how, MEDIAPIPE_INDEX.get(fdp, index))
    if gaze is not None and "9.3" in combined:
        combined["9.3"] = _nose_tip(scene.vertices, skin_vertices, combined["9.3"], gaze,
                                    NOSE_REACH * scale)
    on_skin = tri_component == skin
    if gaze is not None and all(f in combined for f in ("9.15", "9.3", "8.1")):
        combined["9.15"] = _nose_base(scene, on_skin, combined, up, gaze, outside=outside)
    if gaze is not None:
        for ala, base, side in (("9.1", "9.5", 1.0), ("9.2", "9.4", -1.0)):
            if all(f in combined for f in (ala, base, "9.15", "9.3")):
                combined[ala] = _ala(scene.vertices, skin_vertices, combined, ala, base,
                                     side * np.cross(up, gaze), up, gaze, scale)
    if gaze is not None and all(f in combined for f in ("2.2", "2.3", "8.1", "8.2")):
        slit = _lip_slit(scene, on_skin, combined, up, gaze, scale, outside=outside)
        combined.update(slit)
        if "2.2" in slit and "2.3" in slit:  # a mouth whose slit is seen: its corners' folds
            combined.update(_lip_corners(scene, on_skin, combined, up, gaze, scale,
                                         outside=outside))
    if gaze is not None:
        combined.update(_eye_outer_corners(scene, on_skin, combined, up, gaze, scale,
                                           outside=outside))
        combined.update(_lid_edges(scene, on_skin, combined, up, gaze, scale, outside=outside))
    return _assign(scene, combined, component, skin_vertices, skin_tree, scale, up)


def _nose_tip(vertices: np.ndarray, skin: np.ndarray, placed: tuple, gaze: np.ndarray,
              reach: float) -> tuple:
    """9.3 is defined by the geometry (MPEG-4: the nose tip): the most frontal skin vertex
    within ``reach`` of the detected point. MediaPipe's landmark 4 sits a few per cent of the
    eye-corner distance above it and wanders with the view; the extremum does not."""
    centre, count, spread, _, index = placed
    near = skin[np.linalg.norm(vertices[skin] - centre, axis=1) <= reach]
    if not len(near):
        return placed
    tip = vertices[near[np.argmax(vertices[near] @ gaze)]]
    return tip, count, spread, "most frontal", index


def _nose_base(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
               gaze: np.ndarray, rays: int = NOSE_BASE_RAYS, *, outside: float) -> tuple:
    """9.15 is the concave corner of the midline profile between the nose tip 9.3 and the
    upper lip 8.1 (subnasale; the rule the sample's points were derived by, docs/landmarks.md).
    Rays from the front and below (45 degrees: the corner faces that way) through the chord
    9.3-8.1, the hit deepest behind the chord. MediaPipe's landmark 2 lands on the columella or
    the lip, up to 13 % of the eye-corner distance off (identity 1004); rays through the
    chord see only the midline's outside, never the inside of a nostril (decision 017)."""
    placed = combined["9.15"]
    tip, lip = combined["9.3"][0], combined["8.1"][0]
    chord = lip - tip
    length = float(np.linalg.norm(chord))
    if length <= 0:
        return placed
    chord = chord / length
    direction = -(gaze - up) / np.linalg.norm(gaze - up)
    along = tip + np.outer(np.linspace(0.05, 0.95, rays), lip - tip)
    hits = scene.cast(along - direction * 2 * length, np.tile(direction, (rays, 1)))
    ok = _landed(hits, on_skin, outside=outside)
    if not ok.any():
        return placed
    rel = hits.point[ok] - tip
    across = rel - np.outer(rel @ chord, chord)
    outward = gaze - chord * float(gaze @ chord)  # in the profile's plane, out of the face
    depth = -(across @ (outward / np.linalg.norm(outward)))
    if depth.max() <= 0.01 * length:
        return placed  # no concave corner: keep the detected point
    _, count, spread, _, index = placed
    return hits.point[ok][int(np.argmax(depth))], count, spread, "nose base", index


def _ala(vertices: np.ndarray, skin: np.ndarray, combined: dict, ala: str, base: str,
         outward: np.ndarray, up: np.ndarray, gaze: np.ndarray, scale: float) -> tuple:
    """9.1/9.2 (nostril outer border) is the widest point of the ala: the most lateral skin
    vertex between the heights of 9.15 and 9.3 in front of the alar base 9.5/9.4 (the rule the
    sample's points were derived by, docs/landmarks.md), within ALA_REACH of the detected point
    and at most ALA_SLACK more lateral than it. MediaPipe's 331/102 sit in the alar-facial
    groove, up to 11 % of the eye-corner distance off (median 7 % over the faces measured),
    mostly behind the ala; the bound keeps out a cheek that bulges in front of a detected base
    that is too deep (identity 1002) (decision 017)."""
    placed = combined[ala]
    point = vertices[skin]
    low, high = sorted((float(combined["9.15"][0] @ up), float(combined["9.3"][0] @ up)))
    lateral = point @ outward
    near = ((np.linalg.norm(point - placed[0], axis=1) <= ALA_REACH * scale)
            & (point @ up >= low) & (point @ up <= high)
            & (point @ gaze >= float(combined[base][0] @ gaze))
            & (lateral <= float(placed[0] @ outward) + ALA_SLACK * scale))
    if not near.any():
        return placed
    _, count, spread, _, index = placed
    return point[np.flatnonzero(near)[np.argmax(lateral[near])]], count, spread, "ala", index


def _landed(hits: Hits, on_skin: np.ndarray, *, outside: float) -> np.ndarray:
    """Which rays met the skin from the outside (``outside``: -1 for a mesh wound inside out,
    as _place finds it): not an eyeball, a tooth, the inside of the head, or nothing."""
    landed = (hits.triangle >= 0) & (hits.facing * outside > 0)
    landed[landed] &= on_skin[hits.triangle[landed]]
    return landed


def _lip_slit(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
              gaze: np.ndarray, scale: float, rays: int = LIP_SLIT_RAYS, *,
              outside: float) -> dict:
    """2.2/2.3 are the middle points of the inner lip contours (MPEG-4): where the lips part or
    meet in the midline. MediaPipe's 13/14 lie on that line in the image, but a ray through
    them lands on the lip's front face, up to 4 % of the eye-corner distance in front of it
    (the identities). Rays from the front through the chord 8.1-8.2 find it (_slit_edges).
    Each point keeps its detected sideways position (a coarse mesh has no vertex on the
    midline) and takes the nearest skin vertex on its own side of the slit, within LIP_REACH
    of the detected point. On lips welded along one crease row both cannot have it (each FDP
    is its own vertex): one takes the next row."""
    found = _slit_edges(scene, on_skin, combined["8.1"][0], combined["8.2"][0], up, gaze,
                        scale, rays, outside=outside)
    if found is None:
        return {}
    edges, slit = found
    skin = np.unique(scene.faces[on_skin])
    return _edge_vertices(scene, skin, float(slit @ up), combined, edges,
                          {"2.2": 1.0, "2.3": -1.0}, up, gaze, scale, "lip slit")


def _edge_vertices(scene: Scene, skin: np.ndarray, cut: float, combined: dict, edges: dict,
                   sides: dict, up: np.ndarray, gaze: np.ndarray, scale: float,
                   how: str) -> dict:
    """Each FDP of ``sides`` (+1: above the height ``cut``, -1: below it) keeps its detected
    sideways position on its edge point (a coarse mesh has no vertex under the column or on the
    midline) and takes the nearest skin vertex on its own side, within LIP_REACH of the
    detected point; a vertex on the cut (a crease row) belongs to both sides."""
    sideways = np.cross(up, gaze)
    sideways /= np.linalg.norm(sideways)
    height = scene.vertices[skin] @ up - cut
    placed = {}
    for fdp, sign in sides.items():
        centre, count, spread, _, index = combined[fdp]
        target = edges[fdp] + sideways * float((centre - edges[fdp]) @ sideways)
        side = skin[sign * height >= -1e-6 * scale]
        if not len(side):
            continue
        vertex = side[np.argmin(np.linalg.norm(scene.vertices[side] - target, axis=1))]
        if np.linalg.norm(scene.vertices[vertex] - centre) <= LIP_REACH * scale:
            placed[fdp] = (scene.vertices[vertex], count, spread, how, index)
    return placed


def _slit_edges(scene: Scene, on_skin: np.ndarray, top: np.ndarray, bottom: np.ndarray,
                up: np.ndarray, gaze: np.ndarray, scale: float, rays: int, outside: float):
    """The slit between the lips on the chord ``top``-``bottom`` (8.1-8.2), seen from the
    front: ({"2.2": upper edge, "2.3": lower edge}, the slit's point), or None. Where one run
    of rays passes into the mouth (misses the skin: teeth and tongue are other meshes, or it
    sees the skin's inside) the edges are the hits either side of it; where every ray lands
    (lips closed) both are the deepest hit. Either must lie more than 1 % of the chord and at
    most SLIT_DEPTH behind the chord (not the back of a mouth cavity that is part of the
    skin). None for lips upside down, an end of the chord off the skin, or more than one run
    (skin between the lips)."""
    length = float(np.linalg.norm(bottom - top))
    if length <= 0 or float((top - bottom) @ up) <= 0:
        return None
    chord = (bottom - top) / length
    along = top + np.outer(np.linspace(0.05, 0.95, rays), bottom - top)
    hits = scene.cast(along + gaze * 2 * length, np.tile(-gaze, (rays, 1)))  # from in front
    landed = _landed(hits, on_skin, outside=outside)
    if not (landed[0] and landed[-1]):
        return None
    rel = hits.point - top
    across = rel - np.outer(rel @ chord, chord)
    outward = gaze - chord * float(gaze @ chord)
    depth = -(across @ (outward / np.linalg.norm(outward)))  # behind the chord
    missed = np.flatnonzero(~landed)
    if not len(missed):
        deepest = int(np.argmax(depth))
        upper = lower = deepest
        slit = hits.point[deepest]
    elif len(missed) == missed[-1] - missed[0] + 1:
        upper, lower = missed[0] - 1, missed[-1] + 1
        slit = along[(missed[0] + missed[-1]) // 2]
    else:
        return None
    if not all(0.01 * length < depth[i] <= SLIT_DEPTH * scale for i in (upper, lower)):
        return None
    return {"2.2": hits.point[upper], "2.3": hits.point[lower]}, slit


def _column(scene: Scene, on_skin: np.ndarray, point: np.ndarray, up: np.ndarray,
            gaze: np.ndarray, scale: float, rays: int, *, outside: float):
    """A vertical column of rays from the front through ``point``, CORNER_SPAN above and below
    it: (hits, the first and last ray of the one run that did not land on the skin, or None
    when all did). None for the whole answer when an end of the column missed or more than one
    run did (the column is not across a single opening)."""
    span = np.linspace(-CORNER_SPAN, CORNER_SPAN, rays) * scale
    # from one eye-corner distance in front of the point, far outside any lip or lid
    hits = scene.cast(point + gaze * scale + np.outer(span, up), np.tile(-gaze, (rays, 1)))
    landed = _landed(hits, on_skin, outside=outside)
    missed = np.flatnonzero(~landed)
    if not (landed[0] and landed[-1]) or (len(missed) and
                                          len(missed) != missed[-1] - missed[0] + 1):
        return None
    return hits, (missed[0], missed[-1]) if len(missed) else None


def _lip_corners(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
                 gaze: np.ndarray, scale: float, rays: int = LIP_SLIT_RAYS, *,
                 outside: float) -> dict:
    """2.4/2.5, the inner lip contour's corners, lie in the fold where the lips meet; the rays
    through MediaPipe's 308/78 meet the lips first, up to 3 % of the eye-corner distance in
    front of it (decision 017, eighth round). A column of rays from the front through the
    detected corner (_column) finds the fold: the deepest hit of the column's middle half if
    it is LIP_CORNER_FOLD deeper than the column's ends. Where the column passes into an open
    mouth the lips do not meet there yet: columns further out along the mouth (from the slit
    2.2-2.3 through the corner), 1 % of the eye-corner distance apart, are tried until one is
    closed. The skin vertex nearest the fold is then taken (_assign); a corner with no fold
    within LIP_REACH stays as detected."""
    placed = {}
    middle = slice(rays // 4, rays - rays // 4)
    slit = (combined["2.2"][0] + combined["2.3"][0]) / 2
    for fdp in ("2.4", "2.5"):
        if fdp not in combined:
            continue
        centre, count, spread, _, index = combined[fdp]
        out = (centre - slit) - gaze * float((centre - slit) @ gaze)
        out /= max(float(np.linalg.norm(out)), 1e-12)
        for step in np.arange(0.0, LIP_REACH + 1e-9, 0.01):
            point = centre + out * step * scale
            column = _column(scene, on_skin, point, up, gaze, scale, rays, outside=outside)
            if column is None or column[1] is None:
                break
        if column is None or column[1] is not None:
            continue  # off the lips, or open all the way
        hits = column[0]
        depth = -((hits.point - point) @ gaze)
        deepest = middle.start + int(np.argmax(depth[middle]))
        if depth[deepest] - max(depth[0], depth[-1]) <= LIP_CORNER_FOLD * scale:
            continue
        fold = hits.point[deepest]
        if np.linalg.norm(fold - centre) <= LIP_REACH * scale:
            placed[fdp] = (fold, count, spread, "lip fold", index)
    return placed


def _eye_outer_corners(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
                       gaze: np.ndarray, scale: float, rays: int = LIP_SLIT_RAYS, *,
                       outside: float) -> dict:
    """3.7/3.12, the outer eye corners, are where the lids meet at the lateral end of the eye
    opening (ICT's are on the lid-margin ring, docs/landmarks.md); MediaPipe's 263/33 rays land
    up to 5 % of the eye-corner distance beside it. Columns of rays (_column) are cast at
    EYE_END_STEPS of the way from the inner corner through the detected outer one; the corner
    is the middle of the last column, going out, whose rays pass into the opening (onto an
    eyeball or through a hole), if the next one is closed. An end not seen keeps the point:
    eyes closed over by the mesh (MediaPipe's face), a column not across a single opening
    (lashes or an occlusion mesh over it, as on ICT's full head), an opening still open at the
    last step, or a corner farther than LIP_REACH. The inner corners keep theirs: the medial
    canthus lies on the skin medial of the opening's end (docs/landmarks.md), and moving them
    too was worse (decision 017)."""
    placed = {}
    for outer, inner in _EYES:
        if outer not in combined or inner not in combined:
            continue
        corner, start = combined[outer][0], combined[inner][0]
        end = None
        for step in EYE_END_STEPS:
            column = _column(scene, on_skin, start + step * (corner - start), up, gaze, scale,
                             rays, outside=outside)
            if column is None:  # not across a single opening (a lash, a lid's edge): unseen
                end = None
                break
            if column[1] is None:
                if end is not None:
                    break  # the opening's end, seen: the first closed column after open ones
                continue
            hits, run = column
            end = (hits.point[run[0] - 1] + hits.point[run[1] + 1]) / 2
        else:
            end = None  # still open at the last step: the end was not seen
        if end is not None and np.linalg.norm(end - corner) <= LIP_REACH * scale:
            _, count, spread, _, index = combined[outer]
            placed[outer] = (end, count, spread, "eye end", index)
    return placed


def _lid_edges(scene: Scene, on_skin: np.ndarray, combined: dict, up: np.ndarray,
               gaze: np.ndarray, scale: float, rays: int = LIP_SLIT_RAYS, *,
               outside: float) -> dict:
    """3.1-3.4, the lids' mid-points, are on the lid margins: the edges of the eye opening.
    As for the lips (_lip_slit), a column of rays from the front through the middle of the
    detected upper and lower point (_column) finds them: the hits just above and below the run
    that passes into the opening (onto the eyeball), each no more than SLIT_DEPTH behind the
    column's front end. Each point keeps its detected sideways position and takes the nearest
    skin vertex on its own side of the opening, within LIP_REACH. Eyes closed over by the mesh,
    or a column not across a single opening (lashes or an occlusion mesh over it), keep their
    points."""
    skin = np.unique(scene.faces[on_skin])
    placed = {}
    for upper, lower in _LIDS:
        if upper not in combined or lower not in combined:
            continue
        middle = (combined[upper][0] + combined[lower][0]) / 2
        column = _column(scene, on_skin, middle, up, gaze, scale, rays, outside=outside)
        if column is None or column[1] is None:
            continue
        hits, (first, last) = column  # the rays run from below the point to above it
        depth = -((hits.point - middle) @ gaze)
        front = min(depth[0], depth[-1])
        edges = {upper: hits.point[last + 1], lower: hits.point[first - 1]}
        if max(depth[last + 1], depth[first - 1]) - front > SLIT_DEPTH * scale:
            continue
        cut = float((edges[upper] + edges[lower]) @ up) / 2
        placed.update(_edge_vertices(scene, skin, cut, combined, edges,
                                     {upper: 1.0, lower: -1.0}, up, gaze, scale, "lid edge"))
    return placed


def _stop(vertices: np.ndarray, pool: np.ndarray, hit: np.ndarray, origin: np.ndarray,
          direction: np.ndarray, scale: float) -> float:
    """How far along a ray an opening's edge may lie: SLIT_DEPTH past what the ray hit (an
    eyeball, teeth, the inside of the head), and OPENING_DEPTH past the front quarter of the
    skin around the opening (within 0.25 eye-corner distances of the ray), so that a ray
    through a hole that meets nothing cannot take a vertex deep in a socket or on the back of
    the head."""
    rel = vertices[pool] - origin
    along = rel @ direction
    off = rel - along[:, None] * direction
    around = np.einsum("ij,ij->i", off, off) <= (0.25 * scale) ** 2
    stop = (float(np.percentile(along[around], 25)) + OPENING_DEPTH * scale if around.any()
            else np.inf)
    if not np.isnan(hit).any():
        stop = min(stop, float((hit - origin) @ direction) + SLIT_DEPTH * scale)
    return stop


def _beside_ray(vertices: np.ndarray, pool: np.ndarray, origin: np.ndarray,
                direction: np.ndarray, up: np.ndarray, side: float, reach: float,
                stop: float = np.inf) -> int | None:
    """The front-most vertex of ``pool`` within ``reach`` of the ray (the edge of the opening
    the ray passes through) and no further along it than ``stop`` (not the back of the head
    behind the eyeball it hit), above the ray for side +1, below for -1; None if none is
    near."""
    rel = vertices[pool] - origin
    along = rel @ direction
    off = rel - along[:, None] * direction
    near = (np.einsum("ij,ij->i", off, off) <= reach * reach) & (along <= stop)
    if side:
        near &= side * (off @ up) >= 0
    if not near.any():
        return None
    candidates = np.flatnonzero(near)
    return int(pool[candidates[np.argmin(along[candidates])]])


def _robust_median(candidates: np.ndarray, reach: float) -> tuple[np.ndarray, float, int]:
    """Median of the candidate points, again over those within ``reach`` of the first median
    (hidden or mis-detected views fall out); returns (point, median spread, points kept)."""
    centre = np.median(candidates, axis=0)
    near = np.linalg.norm(candidates - centre, axis=1) <= reach
    if near.any():
        centre = np.median(candidates[near], axis=0)
    kept = candidates[near] if near.any() else candidates
    spread = float(np.median(np.linalg.norm(kept - centre, axis=1)))
    return centre, spread, int(len(kept))


def _assign(scene: Scene, combined, component, skin_vertices, skin_tree, scale, up):
    """Each FDP its own vertex, nearest first: skin vertices (opening points on the opening's
    boundary, pupils on their eye mesh's front pole)."""
    taken: set[int] = set()
    points: dict[str, int] = {}
    diagnostics: dict[str, PointDiagnostics] = {}
    order = sorted(combined, key=lambda f: _first_distance(skin_tree, combined[f][0]))
    for fdp in order:
        centre, count, spread, how, index = combined[fdp]
        if how == "eye front pole":
            vertex = _front_pole(scene, component, centre, scale, taken)
        else:
            _, nearest = skin_tree.query(centre, k=min(16, len(skin_vertices)))
            pool = [int(skin_vertices[j]) for j in np.atleast_1d(nearest)
                    if int(skin_vertices[j]) not in taken]
            partner = _OPPOSITE.get(fdp)
            if partner in points:  # an upper lip/lid point stays above its lower partner
                sign = 1.0 if fdp in UPPER_FDPS else -1.0
                level = float(scene.vertices[points[partner]] @ up)
                ordered = [i for i in pool if sign * (scene.vertices[i] @ up - level) > 0]
                pool = ordered or pool
            vertex = pool[0] if pool else None
        if vertex is None:
            continue
        taken.add(vertex)
        points[fdp] = vertex
        offset = float(np.linalg.norm(scene.vertices[vertex] - centre)) / scale
        diagnostics[fdp] = PointDiagnostics(fdp, vertex, index, count, spread, offset, how)
    from ..mpeg4.fdps import standard_order

    ordered = {f: points[f] for f in standard_order(points)}
    missing = tuple(f for f in standard_order([*MEDIAPIPE_INDEX])
                    if f not in points and f not in OUTLINE_FDPS)
    return ordered, {f: diagnostics[f] for f in ordered}, missing


def _first_distance(tree: cKDTree, point: np.ndarray) -> float:
    return float(tree.query(point)[0])


def _front_pole(scene: Scene, component: np.ndarray, centre: np.ndarray, scale: float,
                taken: set[int]) -> int | None:
    """The vertex of the eye mesh under ``centre`` where a UV sphere's meridians meet (the
    most-shared vertex within 5 % of the eye-corner distance), else its nearest vertex."""
    distance = np.linalg.norm(scene.vertices - centre, axis=1)
    nearest = int(np.argmin(distance))
    eye = component == component[nearest]
    near = np.flatnonzero(eye & (distance <= 0.05 * scale))
    valence = np.bincount(scene.faces.ravel(), minlength=len(scene.vertices))
    if len(near):
        best = near[np.lexsort((distance[near], -valence[near]))]
        if valence[best[0]] > 2 * np.median(valence[eye]):
            nearest = int(best[0])
    return None if nearest in taken else nearest
