"""Is a feature-point file plausible on its mesh? Geometric checks for typed and detected files.

A file can pass the format checks (:mod:`.io`) and still tear a mouth: inner-lip points 2.2 and
2.3 swapped, left and right mirrored, a file written for another mesh. These checks look at where
the points sit on the mesh, in the face's own frame, and say what looks wrong by FDP name.

Public API (the editor, ``landmarks check``, ``validate`` and ``run`` call it)::

    @dataclass(frozen=True)
    class Finding:
        severity: str            # "error" | "warning"
        fdps: tuple[str, ...]    # the feature points concerned, e.g. ("2.2", "2.3")
        message: str             # one line, e.g. "2.2 (upper inner lip) is below 2.3 ..."

    check_landmarks(vertices, faces, points, *, mesh_name=None, file_mesh_name=None,
                    up=None) -> list[Finding]

``vertices`` (N, 3) float, ``faces`` (F, 3) int triangles (callers triangulate n-gons),
``points`` FDP id -> vertex index (indices already range-checked by ``validate_landmarks``).

The frame. *Gaze* is the mean surface normal at the feature points (a face's front faces
forward; no label is trusted for it), *up* the asset's up axis when given, else from the chin
to the eyes and brows, and the face's own *left* is up x gaze (MPEG-4: +Y up, gaze +Z, +X is the
face's left). Neither depends on which side a point is labelled, so a mirrored file shows up as
every left point lying at the face's right. Lengths are in units of the eye-corner distance
|3.7 - 3.12| (``D`` below), so the limits hold at any scale.

Severity: an *error* is a point order no face has (upper lip below lower, left of right,
a corner inside its lid); a *warning* is odd but possible on an unusual face (a midline
point well off the symmetry plane, a mesh name that differs). The limits were set on the
shipped sample files and the ICT full head, whose points pass with a margin (tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LandmarkError
from ..mpeg4.fdps import FDPS, FMC_EXCLUDED

# (left, right) pairs of the face's own sides; the same table tools/derive_landmarks.py checks.
PAIRS: tuple[tuple[str, str], ...] = (
    ("2.4", "2.5"), ("2.6", "2.7"), ("2.8", "2.9"), ("2.11", "2.12"), ("2.13", "2.14"),
    ("3.1", "3.2"), ("3.3", "3.4"), ("3.5", "3.6"), ("3.7", "3.12"), ("3.9", "3.10"),
    ("3.11", "3.8"), ("3.13", "3.14"), ("4.1", "4.2"), ("4.3", "4.4"), ("4.5", "4.6"),
    ("5.1", "5.2"), ("5.3", "5.4"), ("8.3", "8.4"), ("8.5", "8.6"), ("8.7", "8.8"),
    ("8.10", "8.9"), ("9.1", "9.2"), ("9.5", "9.4"), ("9.7", "9.6"), ("9.13", "9.14"),
    ("11.3", "11.2"),
)

# Short names for messages; FDPS has the standard's long wording for the rest.
SHORT_NAMES: dict[str, str] = {
    "2.1": "chin bottom", "2.2": "upper inner lip", "2.3": "lower inner lip",
    "2.4": "left inner lip corner", "2.5": "right inner lip corner",
    "2.6": "upper inner lip, left", "2.7": "upper inner lip, right",
    "2.8": "lower inner lip, left", "2.9": "lower inner lip, right", "2.10": "chin boss",
    "3.1": "left upper lid", "3.2": "right upper lid", "3.3": "left lower lid",
    "3.4": "right lower lid", "3.5": "left pupil", "3.6": "right pupil",
    "3.7": "left eye outer corner", "3.8": "right eye inner corner",
    "3.9": "left lower outer lid", "3.10": "right lower outer lid",
    "3.11": "left eye inner corner", "3.12": "right eye outer corner",
    "3.13": "left upper outer lid", "3.14": "right upper outer lid",
    "4.1": "left brow inner", "4.2": "right brow inner", "4.3": "left brow top",
    "4.4": "right brow top", "4.5": "left brow outer", "4.6": "right brow outer",
    "8.1": "upper outer lip", "8.2": "lower outer lip", "8.3": "left outer lip corner",
    "8.4": "right outer lip corner", "8.5": "upper outer lip, left",
    "8.6": "upper outer lip, right", "8.7": "lower outer lip, left",
    "8.8": "lower outer lip, right", "9.3": "nose tip", "9.15": "nose base",
}

# (upper, lower, same kind?): the first must not be below the second. Same-kind pairs are the
# two sides of one opening, where "swapped?" is the likely story.
ABOVE: tuple[tuple[str, str, bool], ...] = (
    ("2.2", "2.3", True), ("2.6", "2.8", True), ("2.7", "2.9", True),
    ("8.1", "8.2", True), ("8.5", "8.7", True), ("8.6", "8.8", True),
    ("3.1", "3.3", True), ("3.2", "3.4", True), ("3.13", "3.9", True), ("3.14", "3.10", True),
    ("8.1", "2.2", False), ("2.3", "8.2", False), ("9.15", "8.1", False), ("9.3", "8.1", False),
    ("8.2", "2.1", False), ("3.13", "3.1", False), ("3.14", "3.2", False),
    ("3.3", "3.9", False), ("3.4", "3.10", False), ("4.3", "3.1", False), ("4.4", "3.2", False),
    ("4.1", "3.11", False), ("4.2", "3.8", False),
)

# Eye and brow rows from inner to outer: (inner end, middle points, outer end, what).
LID_ENDS: tuple[tuple[str, tuple[str, ...], str, str], ...] = (
    ("3.11", ("3.1", "3.3", "3.9", "3.13"), "3.7", "left eye"),
    ("3.8", ("3.2", "3.4", "3.10", "3.14"), "3.12", "right eye"),
)
BROW_ENDS: tuple[tuple[str, str, str], ...] = (("4.1", "4.5", "left brow"),
                                               ("4.2", "4.6", "right brow"))

# Limits in units of D = |3.7 - 3.12|.
SIDE_TOLERANCE = 0.01       # a lateral point this close to the midline plane counts as on it
MIDLINE_WARNING = 0.06      # midline point this far off the symmetry plane: unusual face?
MIDLINE_ERROR = 0.20        # ... this far: a lateral point given for a midline one
ORDER_TOLERANCE = 0.002     # upper below lower by more than this (ICT's closed lips: 0.0085)
PRESSED = 0.03              # closed inner lips may overlap this far (ICT's people: to 0.0066)
FACING = 0.5                # an inner-lip point faces the other lip: |normal . up| above this
# the inner lips' (upper, lower) pairs, where the surface says which lip a point is on: the
# upper lip's slit faces down, the lower's up (0.83-1.0 on ICT's faces, 0.51 on MediaPipe's)
INNER_LIPS = frozenset({("2.2", "2.3"), ("2.6", "2.8"), ("2.7", "2.9")})
LATERAL_TOLERANCE = 0.02    # inner lip corner outside the outer corner by more than this
NOSE_AHEAD = 0.1            # nose tip in front of the eye corners by at least this
BACK_DEPTH = 0.3            # behind the eye corners by more than this, facing backwards: back
MAX_LISTED = 3              # errors spelled out in the one-line error message
BACK_FACING = -0.3          # ... where the point's normal . gaze is below this
INSIDE_OUT = ("the mesh is inside out: its faces are wound inward, so its normals point into "
              "the head (the checks then read the points in the mesh's true frame)")


@dataclass(frozen=True)
class Finding:
    """One problem with a landmark file: how bad, which feature points, what looks wrong."""

    severity: str            # "error" | "warning"
    fdps: tuple[str, ...]
    message: str


@dataclass(frozen=True)
class FaceFrame:
    """The face's own axes (unit vectors) and scale: where a check measures left, up, front."""

    origin: np.ndarray       # (3,) a point of the symmetry plane
    left: np.ndarray         # (3,) towards the face's own left (+X in MPEG-4)
    up: np.ndarray           # (3,)
    gaze: np.ndarray         # (3,) out of the face
    scale: float             # D, the eye-corner distance |3.7 - 3.12| (or the points' extent)


def name(fdp: str) -> str:
    """``2.2 (upper inner lip)``: an FDP as messages spell it."""
    short = SHORT_NAMES.get(fdp) or (FDPS[fdp].description if fdp in FDPS else "")
    return f"{fdp} ({short})" if short else fdp


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) area-weighted vertex normals (unit; zero on vertices no triangle uses)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    normals = np.zeros_like(v)
    if len(f):
        face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        for k in range(3):
            np.add.at(normals, f[:, k], face_n)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return np.divide(normals, length, out=np.zeros_like(normals), where=length > 0)


def _unit(vector: np.ndarray) -> np.ndarray | None:
    length = float(np.linalg.norm(vector))
    return vector / length if length > 1e-12 else None


def face_frame(vertices: np.ndarray, faces: np.ndarray, points: dict[str, int], *,
               up: np.ndarray | None = None, normals: np.ndarray | None = None) -> FaceFrame:
    """The frame the checks measure in (see the module docstring for why each axis is so)."""
    v = np.asarray(vertices, dtype=np.float64)
    fitted = {f: i for f, i in points.items() if f not in FMC_EXCLUDED}
    where = {f: v[i] for f, i in fitted.items()}
    if normals is None:
        normals = vertex_normals(v, faces)
    at_points = normals[list(fitted.values())] if fitted else np.zeros((0, 3))
    gaze = _unit(at_points.sum(axis=0)) if len(at_points) else None
    if gaze is None:
        gaze = np.array([0.0, 0.0, 1.0])
    up_axis = None if up is None else _unit(np.asarray(up, dtype=np.float64))
    if up_axis is None:
        top = [where[f] for f in where if FDPS[f].group in (3, 4)]
        bottom = [where[f] for f in where if FDPS[f].group in (2, 8)]
        up_axis = (_unit(np.mean(top, axis=0) - np.mean(bottom, axis=0))
                   if top and bottom else None)
        if up_axis is None:
            up_axis = np.array([0.0, 1.0, 0.0])
    up_axis = _unit(up_axis - gaze * float(up_axis @ gaze))
    if up_axis is None:  # up along the gaze: a face lying on its back seen from above
        up_axis = _unit(np.cross(gaze, [1.0, 0.0, 0.0])) or _unit(np.cross(gaze, [0, 1.0, 0]))
    left = np.cross(up_axis, gaze)
    mids = [(where[a] + where[b]) / 2 for a, b in PAIRS if a in where and b in where]
    centre = [where[f] for f in where if FDPS[f].side == "C"]
    origin = np.mean(mids or centre or list(where.values()) or [np.zeros(3)], axis=0)
    if "3.7" in where and "3.12" in where:
        scale = float(np.linalg.norm(where["3.7"] - where["3.12"]))
    else:
        scale = 0.0
    if scale <= 0.0:
        extent = np.ptp(np.asarray(list(where.values()) or [np.zeros(3)]), axis=0)
        scale = float(extent.max()) / 2 or 1.0
    return FaceFrame(origin, left, up_axis, gaze, scale)


def check_landmarks(vertices: np.ndarray, faces: np.ndarray, points: dict[str, int], *,
                    mesh_name: str | None = None, file_mesh_name: str | None = None,
                    up: np.ndarray | None = None) -> list[Finding]:
    """Every plausibility problem of ``points`` on the mesh, errors first, in a stable order."""
    v = np.asarray(vertices, dtype=np.float64)
    normals = vertex_normals(v, faces)
    fitted = {f: int(i) for f, i in points.items() if f in FDPS and f not in FMC_EXCLUDED}
    frame = face_frame(v, faces, points, up=up, normals=normals)
    found: list[Finding] = []
    if _wound_inward(v, frame, fitted):
        normals = -normals
        frame = face_frame(v, faces, points, up=up, normals=normals)
        found.append(Finding("error", (), INSIDE_OUT))
    rel = {f: (v[i] - frame.origin) / frame.scale for f, i in fitted.items()}
    x = {f: float(p @ frame.left) for f, p in rel.items()}
    y = {f: float(p @ frame.up) for f, p in rel.items()}
    z = {f: float(p @ frame.gaze) for f, p in rel.items()}
    facing = {f: float(normals[i] @ frame.gaze) for f, i in fitted.items()}
    found += _sides(x)
    found += _midline(x)
    rise = {f: float(normals[i] @ frame.up) for f, i in fitted.items()}
    found += _vertical_order(y, rise)
    if not any(f.message.startswith("the file is mirrored") for f in found):
        found += _lips_inside(x) + _eye_and_brow_ends(x)  # else only the mirroring's echoes
    found += _front_and_back(z, facing)
    if mesh_name and file_mesh_name and mesh_name != file_mesh_name:
        found.append(Finding("warning", (), f"the file was made for mesh {file_mesh_name!r}, "
                                            f"it is used on {mesh_name!r}"))
    errors = [f for f in found if f.severity == "error"]
    return errors + [f for f in found if f.severity != "error"]


def _wound_inward(v: np.ndarray, frame: FaceFrame, fitted: dict[str, int]) -> bool:
    """The mesh's normals point into the head: its gaze (the mean normal) is backwards, so
    the nose tip lies behind the eye corners *and* nearly every left point at the face's
    right. A mirrored file on a sound mesh has its nose in front; a misplaced nose tip alone
    leaves the sides as they are."""
    corners = [f for f in ("3.7", "3.8", "3.11", "3.12") if f in fitted]
    if "9.3" not in fitted or not corners:
        return False
    depth = {f: float((v[i] - frame.origin) @ frame.gaze) / frame.scale
             for f, i in fitted.items()}
    if depth["9.3"] > np.mean([depth[f] for f in corners]) - NOSE_AHEAD:
        return False
    x = {f: float((v[i] - frame.origin) @ frame.left) / frame.scale for f, i in fitted.items()}
    present = [(a, b) for a, b in PAIRS if a in x and b in x]
    swapped = [(a, b) for a, b in present if x[a] < x[b] - SIDE_TOLERANCE]
    return len(present) >= 3 and len(swapped) >= 0.75 * len(present)


def _sides(x: dict[str, float]) -> list[Finding]:
    swapped = [(a, b) for a, b in PAIRS if a in x and b in x and x[a] < x[b] - SIDE_TOLERANCE]
    present = [(a, b) for a, b in PAIRS if a in x and b in x]
    if len(present) >= 3 and len(swapped) >= 0.75 * len(present):
        fdps = tuple(f for pair in swapped for f in pair)
        return [Finding("error", fdps,
                        f"the file is mirrored: {len(swapped)} of {len(present)} left/right pairs "
                        f"are swapped (e.g. {name(swapped[0][0])} lies at the face's right); "
                        f"FDP left and right are the face's own, not the viewer's")]
    found = [Finding("error", (a, b), f"{name(a)} is right of {name(b)}: left and right "
                                      f"swapped? (FDP sides are the face's own)")
             for a, b in swapped]
    paired = {f for pair in swapped for f in pair}
    for fdp, at in x.items():
        side = FDPS[fdp].side
        if side == "C" or fdp in paired:
            continue
        sign = 1.0 if side == "L" else -1.0
        where = "left" if side == "L" else "right"
        if sign * at < -SIDE_TOLERANCE:
            found.append(Finding("error", (fdp,), f"{name(fdp)} is on the face's "
                                                  f"{'right' if side == 'L' else 'left'} side"))
        elif sign * at < SIDE_TOLERANCE:
            found.append(Finding("warning", (fdp,), f"{name(fdp)} is on the symmetry plane, "
                                                    f"not at the face's {where}"))
    return found


def _midline(x: dict[str, float]) -> list[Finding]:
    found = []
    for fdp, at in x.items():
        if FDPS[fdp].side != "C" or abs(at) <= MIDLINE_WARNING:
            continue
        severity = "error" if abs(at) > MIDLINE_ERROR else "warning"
        found.append(Finding(severity, (fdp,), f"{name(fdp)} is {abs(at):.2f} eye-corner "
                                               f"distances off the face's symmetry plane"))
    return found


def _vertical_order(y: dict[str, float], rise: dict[str, float]) -> list[Finding]:
    """Upper points above lower ones. Closed inner lips press into each other, so there a
    little overlap is fine when each point's surface faces the other lip (people 1002, 1003
    and 1006 of ICT's model), and near-closed points that face the wrong way are a swap
    however they lie (apart by more than PRESSED, the heights alone decide)."""
    found = []
    for upper, lower, same_kind in ABOVE:
        if upper not in y or lower not in y:
            continue
        overlap = y[lower] - y[upper]
        if (upper, lower) in INNER_LIPS and abs(overlap) <= PRESSED:
            if rise[upper] < -FACING and rise[lower] > FACING:
                continue  # lips pressed together, each on its own side
            if overlap <= ORDER_TOLERANCE and rise[upper] > FACING and rise[lower] < -FACING:
                found.append(Finding("error", (upper, lower),
                                     f"{name(upper)} faces up and {name(lower)} down: "
                                     f"swapped?"))
                continue
        if overlap > ORDER_TOLERANCE:
            story = "swapped?" if same_kind else "misplaced?"
            found.append(Finding("error", (upper, lower),
                                 f"{name(upper)} is below {name(lower)}: {story}"))
    return found


def _lips_inside(x: dict[str, float]) -> list[Finding]:
    found = []
    for inner, outer, sign in (("2.4", "8.3", 1.0), ("2.5", "8.4", -1.0)):
        if inner in x and outer in x and sign * (x[inner] - x[outer]) > LATERAL_TOLERANCE:
            found.append(Finding("warning", (inner, outer),
                                 f"{name(inner)} is outside {name(outer)}: the inner lip "
                                 f"corner should lie inside the outer one"))
    return found


def _eye_and_brow_ends(x: dict[str, float]) -> list[Finding]:
    found = []
    for inner, middle, outer, what in LID_ENDS:
        sign = 1.0 if FDPS[outer].side == "L" else -1.0   # outward = away from the midline
        if inner in x and outer in x and sign * (x[outer] - x[inner]) < 0:
            found.append(Finding("error", (inner, outer), f"{name(inner)} is outside "
                                                          f"{name(outer)}: swapped?"))
            continue
        for point in middle:
            if point not in x:
                continue
            if outer in x and sign * (x[point] - x[outer]) > 0:
                found.append(Finding("error", (outer, point),
                                     f"{name(outer)} is not at the outer end of the {what}'s "
                                     f"lids: {name(point)} lies farther out"))
            if inner in x and sign * (x[inner] - x[point]) > 0:
                found.append(Finding("error", (inner, point),
                                     f"{name(inner)} is not at the inner end of the {what}'s "
                                     f"lids: {name(point)} lies farther in"))
    for inner, outer, what in BROW_ENDS:
        sign = 1.0 if FDPS[outer].side == "L" else -1.0
        if inner in x and outer in x and sign * (x[outer] - x[inner]) < 0:
            found.append(Finding("error", (inner, outer),
                                 f"{name(inner)} is outside {name(outer)} on the {what}: "
                                 f"swapped?"))
    return found


def _front_and_back(z: dict[str, float], facing: dict[str, float]) -> list[Finding]:
    found = []
    corners = [z[f] for f in ("3.7", "3.8", "3.11", "3.12") if f in z]
    eyes = float(np.mean(corners)) if corners else None
    if "9.3" in z and eyes is not None and z["9.3"] < eyes + NOSE_AHEAD:
        found.append(Finding("error", ("9.3",), f"{name('9.3')} is not in front of the eye "
                                                f"corners (is the mesh inside out?)"))
    if eyes is None:
        return found
    for fdp in z:
        if z[fdp] < eyes - BACK_DEPTH and facing[fdp] < BACK_FACING:
            found.append(Finding("error", (fdp,), f"{name(fdp)} is on the back of the head "
                                                  f"(behind the eyes, facing away)"))
    return found


def enforce(findings: list[Finding], *, file: str | None, mesh_label: str,
            file_mesh_name: str | None = None, mesh_name: str | None = None) -> list[str]:
    """Raise one LandmarkError naming every error finding (and the file); return the warnings
    as report lines (``<mesh_label>: landmarks: ...``)."""
    errors = [f for f in findings if f.severity == "error"]
    if errors:
        listing = "; ".join(f.message for f in errors[:MAX_LISTED])
        if len(errors) > MAX_LISTED:
            listing += f"; and {len(errors) - MAX_LISTED} more"
        made_for = (f"the file was made for mesh {file_mesh_name!r}, not {mesh_name!r}: "
                    if file_mesh_name and mesh_name and file_mesh_name != mesh_name else "")
        fdps = sorted({p for f in errors for p in f.fdps})
        raise LandmarkError(f"{made_for}{len(errors)} implausible feature point placement(s) "
                            f"on the {mesh_label} mesh: {listing}", file=file,
                            field=f"points.{fdps[0]}" if len(fdps) == 1 else "points",
                            hint=("fix the mesh's winding" if errors[0].message == INSIDE_OUT
                                  else "fix the file") + ", or turn the checks off for an "
                                 "unusual face (--no-landmark-checks, or landmark_checks: "
                                 "false)")
    return [f"{mesh_label}: landmarks: {f.message}" for f in findings]


def plausible(mesh, landmarks, mesh_label: str) -> list[str]:
    """Every check of ``landmarks`` (a model.Landmarks) on the Mesh it annotates, as validate and
    run make them: errors raise one LandmarkError (enforce), warnings are returned."""
    findings = check_landmarks(mesh.points, mesh.triangles(), dict(landmarks.points),
                               mesh_name=mesh.name, file_mesh_name=landmarks.mesh)
    return enforce(findings, file=landmarks.source, mesh_label=mesh_label,
                   file_mesh_name=landmarks.mesh, mesh_name=mesh.name)
