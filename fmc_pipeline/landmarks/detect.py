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
   When the axis views' face, seen again square-on, does not agree surely (GOOD_DEPTH), the
   48 views half-way between two axes follow: a head turned by 40-55 degrees lies outside
   what MediaPipe finds from either axis, and may show an upside-down "face" that agrees
   fairly. When no view of the whole mesh shows a face, the top of the mesh is searched close
   up in each axis view (a head on a body, in one mesh or a file read without --mesh).
2. *Views.* Yaw 0/+-20 degrees by pitch 0/+-15 degrees about the face found (nine), framed on
   the face; each detection's 478 pixels are cast back along the very rays that drew them
   (brow points from their landmark's pixel moved by a measured offset, BIAS).
3. *Combine.* Per landmark the median of its hits over the views, after dropping views where the
   hit is grazing (n . ray < 0.3), lands off the skin (an eyeball behind a lid, a tooth behind
   the lips) or on the inside of the head (seen through the mouth), then hits far from that
   median (another surface in front: hidden).
4. *Map and snap.* MediaPipe index -> FDP as on the canonical face, where vertex i is landmark i
   (configs/sample/mediapipe_face.landmarks.json, docs/landmarks.md); the nearest skin vertex,
   each FDP its own. Fourteen points the standard defines by the geometry are moved onto it
   first (:mod:`.rules`): the nose tip, nose base and alae, the inner lips' mid-points and
   corners, the outer eye corners and the lids' mid-points. The jaw corners (2.13/2.14, on the
   outline) are not detected. Eye and inner-lip points whose rays mostly pass through an
   opening of the mesh take the opening's boundary beside those rays, pooled with the views
   that landed on the skin (one view more or less then moves the point a little instead of
   switching how it is placed); eye and lip corners keep their skin hits whenever they have
   any (CORNER_FDPS); the pupils (refined iris centres) go to the front pole of the eye mesh
   they hit, and are left out when the eyes are not separate meshes.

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
from scipy.spatial import cKDTree

from ..errors import AssetError, DetectorUnavailable, FmcError
from .render import Camera, Scene
from .rules import SLIT_DEPTH, refine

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
OPENING_DEPTH = 0.3         # x eye-corner distance: how far behind the skin around it
GOOD_DEPTH = 0.9            # depth agreement of a view that surely shows the face upright
FAIR_DEPTH = 0.8            # the least agreement of a view accepted after trying all 24
FRONTAL = 0.7              # a face found in a view must look at it within ~45 degrees
FACE_MARGIN = 0.25          # framing around the detected face, of its extent
WINDOWS = (0.4, 0.2)        # top windows searched last, x the mesh's largest extent (a body)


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
                             f"choose the head mesh (--mesh, or mesh: in a config)")
        frame_up, frame_gaze, scale, centre, half = found
        hits, used = _placement_hits(scene, model, frame_up, frame_gaze, centre, half, size,
                                     scale, step)
    points, diagnostics, missing = _place(scene, hits, scale, frame_up, frame_gaze)
    return Detection(points, diagnostics, frame_up, frame_gaze, scale, searched, used,
                     time.perf_counter() - started, missing)


def detect_face_landmarks(asset, *, source: str, what: str = "landmarks: auto",
                          progress: Progress | None = None):
    """The :class:`~fmc_pipeline.model.Landmarks` detected on a FaceAsset's mesh (its file's up
    axis as the hint), marked ``detected_by``; a LandmarkError names the required FDPs no view
    could place. ``source``: the file the points will be written to (or read from)."""
    from ..errors import LandmarkError
    from ..model import Landmarks
    from .io import REQUIRED_FDPS

    found = detect_landmarks(asset.mesh.points, asset.mesh.triangles(), up=up_hint(asset),
                             progress=progress)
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


def detect_to_match(asset, *, source: str, checks: bool = True,
                    progress: Progress | None = None):
    """``cloning.detect_both``'s detection of a face whose points are typed: its checked
    Landmarks and the soft checks' warnings, or :class:`Unmatched` saying why there are none,
    for the caller to warn with and fit the typed points instead."""
    from .checks import plausible
    from .io import validate_landmarks

    notes: list[str] = []
    try:
        found = detect_face_landmarks(asset, source=source, what="detection",
                                      progress=progress)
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


def _between_views():
    """(gaze, up) pairs half-way between two axes: each of the 12 gazes with the four ups at
    right angles to it that are axes or half-way ones (48)."""
    axes = np.eye(3)
    for a, b in ((0, 1), (0, 2), (1, 2)):
        third = axes[3 - a - b]
        for sa in (1.0, -1.0):
            for sb in (1.0, -1.0):
                gaze = (sa * axes[a] + sb * axes[b]) / np.sqrt(2)
                across = (sa * axes[a] - sb * axes[b]) / np.sqrt(2)
                for view_up in (third, -third, across, -across):
                    yield gaze, view_up


def _top_windows(scene: Scene, views):
    """Cameras on the top of the mesh in each (gaze, up) view, a square WINDOWS of its largest
    extent wide, its top edge at the mesh's: a head on a body (one mesh, or one file without
    --mesh) is too small in a view of the whole figure for MediaPipe to find."""
    for view_gaze, view_up in views:
        whole = Camera.looking(view_gaze, view_up, scene.vertices, size=SEARCH_SIZE, margin=0.0)
        coords = (scene.vertices - whole.centre) @ np.stack([whole.right, whole.up], axis=1)
        top, largest = float(coords[:, 1].max()), float(np.ptp(scene.vertices, axis=0).max())
        for share in WINDOWS:
            half = largest * share / 2
            centre = whole.centre + whole.up * (top - half)
            yield Camera.looking(view_gaze, view_up, scene.vertices, size=SEARCH_SIZE,
                                 centre=centre, half=half)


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
    above FAIR_DEPTH. Seen again square-on, a right face agrees by GOOD_DEPTH; when the axis
    views' face does not, the views half-way between axes are searched too (a head turned by
    40-55 degrees: from the axes MediaPipe sees no face, or an upside-down one that agrees
    fairly), and their face is taken if it does. When neither shows a face at all, the top of
    the mesh is searched close up in each axis view (:func:`_top_windows`: a head on a body).
    """
    searched, tried, fallback = 0, 0, None

    def whole(views):  # cameras on the whole mesh
        return (Camera.looking(g, u, scene.vertices, size=SEARCH_SIZE) for g, u in views)

    tiers = ((whole(_axis_views(up, gaze)), 24), (whole(_between_views()), 72),
             (_top_windows(scene, _axis_views(up, gaze)), 72 + 24 * len(WINDOWS)))
    for tier, (cameras, total) in enumerate(tiers):
        if tier == 2 and fallback is not None:
            break  # a face was seen whole: no need to look for a small one
        best = None
        for camera in cameras:
            searched += 1
            tried += 1  # the views of the search, not the square-on looks
            step("find face", tried, total)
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
            continue
        face, agreement, looks = _square_on(scene, model, *best[1:])
        searched += looks
        if agreement >= GOOD_DEPTH:
            return face, searched
        fallback = fallback or face
    return fallback, searched


def _square_on(scene: Scene, model: _FaceMesh, camera: Camera, marks: np.ndarray, frame):
    """Look again square-on at a face found (the file's face may be turned by any angle),
    framed on it, twice: the face's (up, gaze, scale, centre, half-width), how well the last
    view's depth agrees, and the views rendered."""
    frame_up, frame_gaze, scale = frame
    looks = 0
    framed = camera
    for _ in range(2):
        # framed on the face the last reading found, even when this look finds none
        framed = _face_camera(scene, camera, marks, frame_up, frame_gaze, SEARCH_SIZE)
        looks += 1
        found = _framed_landmarks(scene, model, framed)
        if found is None:
            break
        camera, (marks, (frame_up, frame_gaze, scale)) = framed, found
    agreement = _depth_agreement(scene, camera, marks)
    return (frame_up, frame_gaze, scale, framed.centre, framed.half), agreement, looks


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


def _place(scene: Scene, hits: _Hits, scale: float, up: np.ndarray,
           gaze: np.ndarray | None = None):
    component = scene.components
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
    if gaze is not None:  # the rules need the face's gaze (rules.py)
        on_skin = tri_component == skin
        combined = refine(scene, combined, on_skin, skin_vertices, up, gaze, scale,
                          outside=outside)
    return _assign(scene, combined, component, skin_vertices, skin_tree, scale, up)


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
