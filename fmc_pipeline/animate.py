"""Play a FAP stream on a face: per-frame blendshape weights plus head and eye rotations.

:func:`build_animation` turns a :class:`~fmc_pipeline.mpeg4.fapstream.FapStream` and a
:class:`~fmc_pipeline.model.FaceAsset` into an :class:`Animation`: plain arrays, no file format,
which a writer bakes (glTF: ``io/gltf_animation.py``, a ``weights`` channel plus node rotations;
USD: ``io/usd.py`` ``write_animated_usd``, a SkelAnimation with ``blendShapeWeights`` time
samples at ``timeCodesPerSecond = fps`` and the rotations as joints with rigid skinning, from
:func:`joint_bake`).

What is played
    Weights: :func:`~fmc_pipeline.mpeg4.playback.stream_weights` from each blendshape's metadata
    (``{"fap": n, "amplitude": a}``, ``{"viseme": k}``, ``{"expression": k}``), never clamped;
    its warnings are passed on.

    Head rotation, FAPs 48-50 (head_pitch, head_yaw, head_roll; AU = 1e-5 rad): the whole face
    turns about feature point 7.1 ("top of spine", the MPEG-4 centre of head rotation), taken
    from the landmarks, or about ``pivots["head"]``. Without either the head rotation is dropped,
    with a warning.

    Eye rotations, FAPs 23-26 (yaw_l/r_eyeball, pitch_l/r_eyeball): each eye part turns about its
    centre (a least-squares sphere fitted to its vertices, or ``pivots["eye_left"]`` ...). The
    parts are groups of the mesh (OBJ groups/materials, glTF mesh names) found by name (a word
    eye/eyeball/sclera/iris/cornea/pupil and a side left/l or right/r, and none of lid, lash,
    brow, ...: ``eye_left``, ``EyeRight``, ``M_ScleraLeft`` + ``M_IrisLeft``), or given with
    ``eyes={"left": [...], "right": [...]}`` as group names or vertex ranges ``START:STOP``. An
    eye the stream turns but the face does not have is dropped, with a warning.

    A rotation FAP that a blendshape stands for (``{"fap": 48, ...}``) is played by that shape
    and left out of the rotation.

Axes and order (the standard's text was not available: see /work/shared/MPEG4-FBA.md)
    The face is taken to be in the MPEG-4 neutral frame: +X = the face's own left, +Y up, gaze
    along +Z (checked against the landmarks when they have the eyes, 9.3 and 2.1; a warning
    says when it looks otherwise). Then pitch turns about +X (+ = down), yaw about +Y (+ = to
    the face's left), roll about +Z (+ = top of the head to the face's right), and
    ``R_head = R_y(yaw) R_x(pitch) R_z(roll)``, ``R_eye = R_y(yaw) R_x(pitch)``: yaw is applied
    last, about the neck's vertical axis (a choice; the reference does not fix the order).

Frames
    Skipped frames are filled first (``FapStream.filled()``: a decoder holds every FAP through
    them), so the rows are frames 0, 1, ..., at ``times = index / fps`` seconds. A FAP masked
    out of a frame keeps its last value (``masked="hold"``, the default) or plays 0
    (``masked="zero"``), as in :mod:`~fmc_pipeline.mpeg4.playback`.

Evaluation (:meth:`Animation.pose`, what every writer must reproduce at a frame)
    ``x = neutral + sum_s w[s] deltas[s]``; then each eye part ``x <- R_eye (x - c_eye) + c_eye``;
    then the head part (every vertex) ``x <- R_head (x - c_head) + c_head``. Rotations and
    pivots are in the face's own (mesh) space; the eyes turn inside the turning head.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from . import model
from .errors import AssetError, LandmarkError
from .model import FaceAsset, Landmarks
from .mpeg4.faps import FAPS
from .mpeg4.fapstream import FapStream
from .mpeg4.fapu import AU
from .mpeg4.playback import (
    ROTATION_FAPS,
    Masked,
    low_level_values,
    parse_shape_metadata,
    stream_weights,
)

HEAD, EYE_LEFT, EYE_RIGHT = "head", "eye_left", "eye_right"
PARTS = (HEAD, EYE_LEFT, EYE_RIGHT)
"""The rotating parts, parents first (USD joints head, head/eye_left, head/eye_right)."""
PARENTS: dict[str, str | None] = {HEAD: None, EYE_LEFT: HEAD, EYE_RIGHT: HEAD}
HEAD_PIVOT_FDP = "7.1"
# FAP numbers per part and angle (table A: 23/25 left eyeball, 24/26 right, 48-50 head).
_PART_FAPS: dict[str, dict[str, int]] = {
    HEAD: {"pitch": 48, "yaw": 49, "roll": 50},
    EYE_LEFT: {"yaw": 23, "pitch": 25},
    EYE_RIGHT: {"yaw": 24, "pitch": 26},
}
_SIDE_PARTS = {"left": EYE_LEFT, "right": EYE_RIGHT}


# ---------------------------------------------------------------------------------- the data


@dataclass(frozen=True, eq=False)
class Animation:
    """A FAP stream played on one face, as arrays (module docstring for the conventions).

    fps : frames per second of the stream (USD ``timeCodesPerSecond``).
    times : (F,) float64 seconds, strictly increasing, ``frames / fps``.
    frames : (F,) int64 the stream's frame index of each row.
    shape_names : (S,) the face's blendshapes, in ``FaceAsset.blendshapes`` order.
    weights : (F, S) float64, unclamped.
    rotations : part (``head``, ``eye_left``, ``eye_right``) -> (F, 3, 3) float64 rotation
        matrices in the face's space; only the parts that turn.
    pivots : part -> (3,) float64, the point it turns about, in the face's space.
    parts : part -> (K,) int64 indices of the face's vertices it turns (the head: all).
    n_vertices : vertex count of the face it was built for.
    name : a label for the clip (glTF animation name, USD prim name).
    """

    fps: float
    times: np.ndarray
    frames: np.ndarray
    shape_names: tuple[str, ...]
    weights: np.ndarray
    rotations: dict[str, np.ndarray] = field(default_factory=dict)
    pivots: dict[str, np.ndarray] = field(default_factory=dict)
    parts: dict[str, np.ndarray] = field(default_factory=dict)
    n_vertices: int = 0
    name: str = "fap"

    def __post_init__(self):
        def fail(what, message):
            raise AssetError(message, field=f"animation.{what}")

        if not (math.isfinite(self.fps) and self.fps > 0):
            fail("fps", f"must be a positive finite number, got {self.fps!r}")
        times = np.asarray(self.times, dtype=np.float64).reshape(-1)
        n = times.size
        if n == 0:
            fail("times", "an animation needs at least one frame")
        if not np.isfinite(times).all() or (np.diff(times) <= 0).any():
            fail("times", "must be finite and strictly increasing")
        frames = np.asarray(self.frames, dtype=np.int64).reshape(-1)
        if frames.size != n:
            fail("frames", f"has {frames.size} entries for {n} times")
        names = tuple(self.shape_names)
        weights = np.asarray(self.weights, dtype=np.float64)
        if weights.shape != (n, len(names)):
            fail("weights", f"must be (frames, shapes) = {(n, len(names))}, got {weights.shape}")
        if not np.isfinite(weights).all():
            fail("weights", "has non-finite values")
        rotations, pivots, parts = {}, {}, {}
        if set(self.rotations) != set(self.pivots) or set(self.rotations) != set(self.parts):
            fail("rotations", "rotations, pivots and parts must name the same parts")
        for part in PARTS:
            if part not in self.rotations:
                continue
            r = np.asarray(self.rotations[part], dtype=np.float64)
            if r.shape != (n, 3, 3) or not np.isfinite(r).all():
                fail(f"rotations.{part}", f"must be finite (frames, 3, 3), got {r.shape}")
            if np.abs(r @ r.transpose(0, 2, 1) - np.eye(3)).max() > 1e-6 \
                    or (np.linalg.det(r) < 0).any():
                fail(f"rotations.{part}", "must be rotation matrices")
            pivot = np.asarray(self.pivots[part], dtype=np.float64).reshape(-1)
            if pivot.shape != (3,) or not np.isfinite(pivot).all():
                fail(f"pivots.{part}", f"must be 3 finite numbers, got {self.pivots[part]!r}")
            indices = np.asarray(self.parts[part], dtype=np.int64).reshape(-1)
            if indices.size == 0 or indices.min() < 0 or indices.max() >= self.n_vertices:
                fail(f"parts.{part}", f"must be vertex indices in 0..{self.n_vertices - 1}")
            rotations[part], pivots[part], parts[part] = r, pivot, np.unique(indices)
        unknown = set(self.rotations) - set(PARTS)
        if unknown:
            fail("rotations", f"unknown part(s) {sorted(unknown)}; parts are {list(PARTS)}")
        for array in (times, frames, weights, *rotations.values(), *pivots.values(),
                      *parts.values()):
            array.setflags(write=False)
        for key, value in (("times", times), ("frames", frames), ("shape_names", names),
                           ("weights", weights), ("rotations", rotations), ("pivots", pivots),
                           ("parts", parts), ("fps", float(self.fps))):
            object.__setattr__(self, key, value)

    @property
    def n_frames(self) -> int:
        return len(self.times)

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return float(self.times[-1] - self.times[0])

    def quaternions(self, part: str) -> np.ndarray:
        """(F, 4) unit quaternions (x, y, z, w) of ``rotations[part]`` (glTF's order; USD's
        GfQuat is (w, x, y, z)), signs chosen so consecutive frames are on the same side
        (shortest-path interpolation between keyframes)."""
        q = matrix_to_quaternion(self.rotations[part])
        for k in range(1, len(q)):
            if np.dot(q[k], q[k - 1]) < 0:
                q[k] = -q[k]
        return q

    def pose(self, frame: int, points: np.ndarray, deltas: np.ndarray) -> np.ndarray:
        """(N, 3) the face at row ``frame``: ``points`` (N, 3) neutral, ``deltas`` (S, N, 3)
        one per shape in ``shape_names`` order (module docstring, Evaluation)."""
        points = np.asarray(points, dtype=np.float64)
        deltas = np.asarray(deltas, dtype=np.float64).reshape(len(self.shape_names),
                                                              *points.shape)
        out = points + np.tensordot(self.weights[frame], deltas, axes=1)
        for part in (EYE_LEFT, EYE_RIGHT, HEAD):
            if part in self.rotations:
                idx, pivot = self.parts[part], self.pivots[part]
                out[idx] = (out[idx] - pivot) @ self.rotations[part][frame].T + pivot
        return out

    def pose_asset(self, frame: int, asset: FaceAsset) -> np.ndarray:
        """:meth:`pose` with the neutral and shapes of ``asset`` (checked to match)."""
        check_matches(self, asset)
        deltas = np.stack([s.deltas for s in asset.blendshapes]) if asset.blendshapes else \
            np.zeros((0, asset.mesh.vertex_count, 3))
        return self.pose(frame, asset.mesh.points, deltas)


@dataclass(frozen=True, eq=False)
class JointBake:
    """The rotations of an :class:`Animation` as a joint hierarchy with rigid skinning, the shape
    UsdSkel (SkelAnimation + Skeleton + jointIndices/jointWeights) and glTF skins expect.

    joints : (J,) joint paths, parents first: ``head``, ``head/eye_left``, ``head/eye_right``
        (an eye without a turning head is a root: ``eye_left``).
    parents : (J,) index of each joint's parent, -1 for a root.
    translations : (J, 3) each joint's constant local translation (pivot minus its parent's).
    bind : (J, 4, 4) world rest matrices (row-major, column vectors: ``x' = M @ [x, 1]``):
        translations to the pivots, no rotation.
    rotations : (F, J, 4) local joint rotations per frame, unit quaternions (x, y, z, w)
        (USD GfQuatf wants (w, x, y, z): ``rotations[..., [3, 0, 1, 2]]``).
    vertex_joint : (N,) the joint that moves each vertex rigidly (weight 1), -1 for none.

    Skinning ``x' = W_j(t) bind_j^-1 x`` with ``W = W_parent T(translation) R(t)`` reproduces
    :meth:`Animation.pose` (the blendshapes applied first).
    """

    joints: tuple[str, ...]
    parents: np.ndarray
    translations: np.ndarray
    bind: np.ndarray
    rotations: np.ndarray
    vertex_joint: np.ndarray


def joint_bake(animation: Animation) -> JointBake:
    """:class:`JointBake` of ``animation``'s rotating parts (empty when none turns)."""
    present = [p for p in PARTS if p in animation.rotations]
    index = {part: k for k, part in enumerate(present)}
    joints, parents, translations = [], [], []
    for part in present:
        parent = PARENTS[part] if PARENTS[part] in index else None
        joints.append(part if parent is None else f"{joints[index[parent]]}/{part}")
        parents.append(-1 if parent is None else index[parent])
        base = np.zeros(3) if parent is None else animation.pivots[parent]
        translations.append(animation.pivots[part] - base)
    bind = np.tile(np.eye(4), (len(present), 1, 1))
    for k, part in enumerate(present):
        bind[k, :3, 3] = animation.pivots[part]
    rotations = np.stack([animation.quaternions(p) for p in present], axis=1) if present \
        else np.zeros((animation.n_frames, 0, 4))
    vertex_joint = np.full(animation.n_vertices, -1, dtype=np.int64)
    for part in present:  # parents first, so an eye's vertices end up on the eye joint
        vertex_joint[animation.parts[part]] = index[part]
    return JointBake(tuple(joints), np.array(parents, dtype=np.int64),
                     np.array(translations).reshape(-1, 3), bind, rotations, vertex_joint)


def check_matches(animation: Animation, asset: FaceAsset) -> None:
    """AssetError unless ``animation`` was built for a face like ``asset``."""
    names = tuple(s.name for s in asset.blendshapes)
    if names != animation.shape_names:
        raise AssetError(f"the animation drives shapes {list(animation.shape_names)[:5]}... "
                         f"({len(animation.shape_names)}), the face has {list(names)[:5]}... "
                         f"({len(names)}): build the animation for this face",
                         file=asset.path, field="blendshapes")
    if animation.n_vertices != asset.mesh.vertex_count:
        raise AssetError(f"the animation was built for {animation.n_vertices} vertices, the "
                         f"face has {asset.mesh.vertex_count}", file=asset.path, field="mesh")


def frame_deltas(animation: Animation, asset: FaceAsset,
                 rows: Sequence[int]) -> list[tuple[str, np.ndarray]]:
    """[(title, (N, 3) offsets from the neutral)] of the given rows, for
    :func:`fmc_pipeline.preview.render_strip`; titles read ``frame 12 (0.48 s)``."""
    out = []
    for row in rows:
        if not -animation.n_frames <= row < animation.n_frames:
            raise AssetError(f"frame {row} is outside 0..{animation.n_frames - 1}",
                             field="frames")
        posed = animation.pose_asset(row, asset)
        out.append((f"frame {int(animation.frames[row])} ({animation.times[row]:.2f} s)",
                    posed - asset.mesh.points))
    return out


# ---------------------------------------------------------------------------- rotation maths


def _axis_rotation(angles: np.ndarray, axis: int) -> np.ndarray:
    """(F, 3, 3) right-handed rotations by ``angles`` (radians) about coordinate axis 0/1/2."""
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros((len(angles), 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1.0
    out[:, i, i], out[:, i, j], out[:, j, i], out[:, j, j] = c, -s, s, c
    return out


def head_rotation(pitch: np.ndarray, yaw: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(F, 3, 3) ``R_y(yaw) R_x(pitch) R_z(roll)``, angles in radians (module docstring)."""
    return _axis_rotation(yaw, 1) @ _axis_rotation(pitch, 0) @ _axis_rotation(roll, 2)


def eye_rotation(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """(F, 3, 3) ``R_y(yaw) R_x(pitch)``, angles in radians."""
    return _axis_rotation(yaw, 1) @ _axis_rotation(pitch, 0)


def matrix_to_quaternion(matrices: np.ndarray) -> np.ndarray:
    """(F, 4) unit quaternions (x, y, z, w) of (F, 3, 3) rotation matrices (Shepperd's method:
    the largest of w, x, y, z is computed from the diagonal, the rest from it)."""
    m = np.asarray(matrices, dtype=np.float64).reshape(-1, 3, 3)
    trace = np.trace(m, axis1=1, axis2=2)
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2], trace], axis=1)
    pick = np.argmax(diag, axis=1)
    q = np.empty((len(m), 4))
    for k in range(len(m)):
        r = m[k]
        if pick[k] == 3:
            w = math.sqrt(max(1.0 + trace[k], 0.0)) / 2
            q[k] = [(r[2, 1] - r[1, 2]) / (4 * w), (r[0, 2] - r[2, 0]) / (4 * w),
                    (r[1, 0] - r[0, 1]) / (4 * w), w]
        else:
            i = int(pick[k])
            j, h = (i + 1) % 3, (i + 2) % 3
            v = math.sqrt(max(1.0 + r[i, i] - r[j, j] - r[h, h], 0.0)) / 2
            q[k, i] = v
            q[k, j] = (r[j, i] + r[i, j]) / (4 * v)
            q[k, h] = (r[h, i] + r[i, h]) / (4 * v)
            q[k, 3] = (r[h, j] - r[j, h]) / (4 * v)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def sphere_centre(points: np.ndarray) -> np.ndarray:
    """(3,) centre of the least-squares sphere through ``points`` (K, 3) (an eyeball); the
    bounding-box centre when the fit is degenerate or lands outside the box."""
    points = np.asarray(points, dtype=np.float64)
    low, high = points.min(axis=0), points.max(axis=0)
    box = (low + high) / 2
    if len(points) < 4:
        return box
    shifted = points - box  # conditioning
    a = np.hstack([2 * shifted, np.ones((len(points), 1))])
    b = (shifted ** 2).sum(axis=1)
    solution, _, rank, _ = np.linalg.lstsq(a, b, rcond=None)
    centre = solution[:3] + box
    if rank < 4 or not np.isfinite(centre).all() \
            or (centre < low - 1e-9).any() or (centre > high + 1e-9).any():
        return box
    return centre


# --------------------------------------------------------------------------- finding the eyes

_WORD = re.compile(r"[A-Z]+(?![a-z])|[A-Z]?[a-z]+|\d+")
_EYE_WORDS = frozenset({"eye", "eyes", "eyeball", "eyeballs", "sclera", "iris", "cornea",
                        "pupil"})
_NOT_EYE_WORDS = frozenset({"lid", "lids", "eyelid", "eyelids", "lash", "lashes", "eyelash",
                            "eyelashes", "brow", "brows", "eyebrow", "eyebrows", "socket",
                            "blink", "occlusion", "blend", "lacrimal", "fluid", "tear", "tears",
                            "shadow", "wet", "look", "squint", "wide", "caruncle", "meniscus"})
_SIDE_WORDS = {"left": "left", "l": "left", "lf": "left", "lft": "left",
               "right": "right", "r": "right", "rt": "right", "rgt": "right"}


def _words(name: str) -> list[str]:
    return [w.lower() for w in _WORD.findall(name)]


def eye_side(group: str) -> str | None:
    """"left" / "right" when a group name names one eyeball (module docstring), else None."""
    words = _words(group)
    if not _EYE_WORDS.intersection(words) or _NOT_EYE_WORDS.intersection(words):
        return None
    sides = {_SIDE_WORDS[w] for w in words if w in _SIDE_WORDS}
    return sides.pop() if len(sides) == 1 else None


def find_eyes(groups: Mapping[str, np.ndarray]) -> dict[str, list[str]]:
    """side -> the group names :func:`eye_side` assigns to it (sides without any left out)."""
    found: dict[str, list[str]] = {}
    for name in groups:
        side = eye_side(name)
        if side:
            found.setdefault(side, []).append(name)
    return found




def select_vertices(asset: FaceAsset, selectors: str | Sequence[str], where: str) -> np.ndarray:
    """Vertex indices of group names and ``START:STOP`` ranges (model.select_vertices)."""
    return model.select_vertices(asset.mesh, selectors, file=asset.path, field=where)


def _eye_parts(asset: FaceAsset, eyes, warnings: list[str]) -> dict[str, np.ndarray]:
    """part -> vertices for the eyes given or found (module docstring)."""
    if eyes is None:
        found = find_eyes(asset.mesh.groups)
        parts = {_SIDE_PARTS[side]: select_vertices(asset, names, f"eyes.{side}")
                 for side, names in found.items()}
        if EYE_LEFT in parts and EYE_RIGHT in parts \
                and np.intersect1d(parts[EYE_LEFT], parts[EYE_RIGHT]).size:
            warnings.append(f"the groups found for the left eye ({', '.join(found['left'])}) "
                            f"and the right eye ({', '.join(found['right'])}) share vertices; "
                            "no eye is turned (give eyes={'left': ..., 'right': ...})")
            return {}
        return parts
    if not isinstance(eyes, Mapping):
        raise AssetError(f"eyes must map 'left'/'right' to group names or vertex ranges, got "
                         f"{type(eyes).__name__}", field="eyes")
    parts = {}
    for key, selectors in eyes.items():
        side = {"left": "left", EYE_LEFT: "left", "right": "right", EYE_RIGHT: "right"}.get(key)
        if side is None:
            raise AssetError(f"eyes: unknown key {key!r} (use 'left' and 'right', the face's "
                             "own sides)", field="eyes")
        parts[_SIDE_PARTS[side]] = select_vertices(asset, selectors, f"eyes.{side}")
    if len(parts) == 2 and np.intersect1d(*parts.values()).size:
        raise AssetError("the left and right eye share vertices", field="eyes")
    return parts


# ------------------------------------------------------------------------------- the builder


def _landmark_points(landmarks, asset: FaceAsset) -> dict[str, int]:
    if landmarks is None:
        landmarks = asset.metadata.get("landmarks")  # the USD reader keeps them here
    if landmarks is None:
        return {}
    points = landmarks.points if isinstance(landmarks, Landmarks) else landmarks
    if not isinstance(points, Mapping):
        raise LandmarkError(f"landmarks must be Landmarks or a mapping FDP -> vertex index, got "
                            f"{type(landmarks).__name__}")
    n = asset.mesh.vertex_count
    for fdp, index in points.items():
        if isinstance(index, bool) or not isinstance(index, int | np.integer) \
                or not 0 <= index < n:
            raise LandmarkError(f"FDP {fdp}: vertex index {index!r} is outside 0..{n - 1}",
                                file=asset.path, field=f"points.{fdp}")
    return {str(k): int(v) for k, v in points.items()}


def _frame_warning(points: np.ndarray, marks: dict[str, int]) -> str | None:
    """A warning when the landmarks say the face is not in the MPEG-4 neutral frame."""
    pair = next(((a, b) for a, b in (("3.5", "3.6"), ("3.1", "3.2"), ("3.7", "3.12"),
                                     ("8.3", "8.4")) if a in marks and b in marks), None)
    if pair is None:
        return None
    left, right = points[marks[pair[0]]], points[marks[pair[1]]]
    middle = (left + right) / 2
    wrong = []
    if left[0] <= right[0]:
        wrong.append(f"its left side ({pair[0]}) is not on +X of its right ({pair[1]})")
    if "9.3" in marks and points[marks["9.3"]][2] <= middle[2]:
        wrong.append("the nose tip (9.3) is not in front (+Z) of the eyes")
    if "2.1" in marks and points[marks["2.1"]][1] >= middle[1]:
        wrong.append("the chin (2.1) is not below (-Y) the eyes")
    if not wrong:
        return None
    return ("the face does not look like it is in the MPEG-4 neutral frame (+X = its left, +Y "
            f"up, looking along +Z): {'; '.join(wrong)}. Head and eye rotations turn about "
            "those axes and will look wrong; rotate the face into that frame first")


def _describe_sent(stream: FapStream, values: dict[int, np.ndarray], faps) -> str:
    counts = stream.masked_counts()
    parts = []
    for fap in faps:
        if fap in counts:
            peak = float(np.degrees(np.abs(values[fap]).max()))
            parts.append(f"{fap} {FAPS[fap].name} in {counts[fap]} of {stream.n_frames} frames, "
                         f"up to {peak:.3g} deg")
    return "; ".join(parts)


def _clip_name(stream: FapStream) -> str:
    """The header's name without the folders some writers put in it (Xface: C:\\...\\TempFile)."""
    tail = re.split(r"[\\/]", stream.name.strip())[-1]
    return tail or "fap"


def _check_finite_animation(weights: np.ndarray, times: np.ndarray, rotations: dict) -> None:
    """Finite but huge FAP values (1e300) overflow on the way to weights and angles: an
    error, never an inf baked into a file."""
    for what, values in (("weights", weights), ("times", times),
                         *((f"{part} rotation", r) for part, r in rotations.items())):
        values = np.asarray(values, dtype=np.float64)
        # files store float32: beyond its range is inf there
        bad = ~(np.abs(values) <= np.finfo(np.float32).max)
        if values.size and bad.any():
            row = int(np.flatnonzero(bad.reshape(len(values), -1).any(axis=1))[0])
            raise AssetError(f"frame {row}: the stream's values give non-finite {what} (FAP "
                             f"values far out of range?)", field="frames")


def build_animation(asset: FaceAsset, stream: FapStream, *, landmarks=None,
                    eyes: Mapping[str, str | Sequence[str]] | None = None,
                    pivots: Mapping[str, Sequence[float]] | None = None,
                    masked: Masked = "hold", name: str | None = None
                    ) -> tuple[Animation, list[str]]:
    """Play ``stream`` on ``asset``: an :class:`Animation` and warnings (module docstring).

    landmarks : :class:`Landmarks` or {FDP: vertex index} of ``asset`` (default:
        ``asset.metadata["landmarks"]``); 7.1 gives the head pivot, the eyes / 9.3 / 2.1 check
        the face's orientation.
    eyes : {"left": selectors, "right": selectors} (group names, ``START:STOP``); None = find
        them by group name; {} = no eyes.
    pivots : {"head" | "eye_left" | "eye_right": (x, y, z)} overriding 7.1 / the eye centres.
    name : clip name (default: the stream header's name without folders).
    """
    if stream.n_frames == 0:
        raise AssetError("the FAP stream has no frames to play", field="frames")
    if stream.has_gaps:
        stream = stream.filled()
    points = asset.mesh.points
    marks = _landmark_points(landmarks, asset)
    pivots = dict(pivots or {})
    unknown = set(pivots) - set(PARTS)
    if unknown:
        raise AssetError(f"unknown pivot(s) {sorted(unknown)}; parts are {list(PARTS)}",
                         field="pivots")

    metadata = [s.metadata for s in asset.blendshapes]
    weights, stream_warnings = stream_weights(stream, metadata, masked)
    bound = {b.code for b in (parse_shape_metadata(m, i) for i, m in enumerate(metadata))
             if b.kind == "fap"}
    # The player's "no shape stands for it, it is a rotation" lines are answered here instead.
    rotation_lines = tuple(f"FAP {n} {FAPS[n].name}: sent in" for n in ROTATION_FAPS)
    warnings = [w for w in stream_warnings if not w.startswith(rotation_lines)]

    values_all = low_level_values(stream, masked)
    sent = stream.masked_counts()
    values = {n: (values_all[:, n - 1] * AU if n not in bound else np.zeros(stream.n_frames))
              for n in ROTATION_FAPS}

    candidates: dict[str, np.ndarray] = {HEAD: np.arange(asset.mesh.vertex_count)}
    candidates.update(_eye_parts(asset, eyes, warnings))
    rotations, part_pivots, parts = {}, {}, {}
    for part in PARTS:
        faps = [n for n in _PART_FAPS[part].values() if n in sent and n not in bound]
        if not faps:
            continue
        what = "head rotation" if part == HEAD else f"{part.replace('_', ' ')} rotation"
        if part not in candidates:
            warnings.append(f"{what} dropped: the face has no {part.replace('_', ' ')} part "
                            f"(a group named like eye_left / EyeLeft, or eyes={{...}}); the "
                            f"stream sends {_describe_sent(stream, values, faps)}")
            continue
        if part in pivots:
            pivot = np.asarray(pivots[part], dtype=np.float64).reshape(-1)
            if pivot.shape != (3,) or not np.isfinite(pivot).all():
                raise AssetError(f"must be 3 finite numbers, got {pivots[part]!r}",
                                 field=f"pivots.{part}")
        elif part == HEAD:
            if HEAD_PIVOT_FDP not in marks:
                warnings.append(f"head rotation dropped: no pivot (the landmarks have no "
                                f"{HEAD_PIVOT_FDP}, top of spine, and pivots has no 'head'); "
                                f"the stream sends {_describe_sent(stream, values, faps)}")
                continue
            pivot = points[marks[HEAD_PIVOT_FDP]]
        else:
            pivot = sphere_centre(points[candidates[part]])
        angles = {k: values[n] for k, n in _PART_FAPS[part].items()}
        rotations[part] = (head_rotation(angles["pitch"], angles["yaw"], angles["roll"])
                           if part == HEAD else eye_rotation(angles["yaw"], angles["pitch"]))
        part_pivots[part], parts[part] = pivot, candidates[part]

    for fap in sorted(bound & set(ROTATION_FAPS)):
        if fap in sent:
            warnings.append(f"FAP {fap} {FAPS[fap].name} is played by the blendshape that "
                            "stands for it, not as a rotation")
    if EYE_LEFT in part_pivots and EYE_RIGHT in part_pivots \
            and part_pivots[EYE_LEFT][0] <= part_pivots[EYE_RIGHT][0]:
        warnings.append("the left eye part is not on +X of the right one: in the MPEG-4 frame "
                        "the face's own left is +X (swap eyes['left'] and eyes['right']?)")
    if rotations:
        line = _frame_warning(points, marks)
        if line:
            warnings.append(line)

    _check_finite_animation(weights, stream.times(), rotations)
    animation = Animation(
        fps=stream.fps, times=stream.times(), frames=stream.indices(),
        shape_names=tuple(s.name for s in asset.blendshapes), weights=weights,
        rotations=rotations, pivots=part_pivots, parts=parts,
        n_vertices=asset.mesh.vertex_count, name=name or _clip_name(stream))
    return animation, warnings
