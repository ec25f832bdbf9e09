"""Default roles of a target's meshes, chosen from their geometry (issue 9, decision 015).

A whole avatar is many meshes: the head, eyes, teeth, lashes, hair, glasses, body. Cloned as one
skin, the hair moves with jawOpen and the glasses bend with a blink. Each mesh the config gives
no role gets one here, with the reason, in this order (lengths are fractions of the face width
W, the distance between the outer eye corners 3.7 and 3.12, so any unit works):

1. ``skin``: the mesh holding the most feature points (the largest on a tie).
2. ``follow``: a thin mesh lying on the skin: 90 % of its vertices within 0.1 W of the skin's
   surface (lashes, brows, eye occlusion, lacrimal fluid, a beard shell).
3. ``skin``: a mesh that continues the skin: triangles join it to the skin, or half of its
   open border runs along the skin's border, within 0.05 W (a back of the head and neck, a
   mouth bag, eye sockets): cloned with the skin, where the interior extension (interior.py)
   gives what has no honest surface.
4. ``rigid`` (eye): a mesh whose centre is within 0.25 W of an eye's centre (the mean of its
   four contour points) and which is smaller than 0.5 W: an eyeball. The run turns it with
   the source's eye in the same socket (a piece of a source part, found by the same rule);
   when the source has none it is held still (a lid's motion must not drag an eyeball).
5. ``rigid`` (mouth): a mesh whose centre is within 0.5 W of the inner-lip mid-points,
   smaller than 1 W: teeth, gums, tongue, moved piece by piece by the cloned motion around
   them.
6. ``static``: a mesh that never comes within 0.05 W of the face's skin region (the skin
   vertices within the feature points' box, grown by 0.1 W): hair, a hat, glasses, the body,
   shoes.
7. ``skin`` otherwise: a mesh touching the face, cloned with the skin.

Chosen on the ICT multi-mesh avatar (benchmarks/multimesh.py) and the small production head
(benchmarks/head.py: ICT's 17 parts remeshed and warped, a hat; the roles its author chose by
hand): every mesh gets the hand-chosen role. The raw full head (ICT's OBJ cut by its README's
vertex ranges) then put the head-and-neck static, which added "triangles join it" to rule 3;
all 17 parts match since. Checked, untuned, on the MediaPipe avatar of tests/test_avatar.py
(a hat, brow strips).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .raycast import Surface

FOLLOW_DISTANCE = 0.1
SEAM_DISTANCE = 0.05
SEAM_SHARE = 0.5
FOLLOW_SHARE = 0.9
EYE_DISTANCE = 0.25
EYE_SIZE = 0.5
MOUTH_DISTANCE = 0.5
MOUTH_SIZE = 1.0
STATIC_DISTANCE = 0.05
FACE_MARGIN = 0.1
EYES = {"eye_right": ("3.7", "3.11", "3.1", "3.3"), "eye_left": ("3.8", "3.12", "3.2", "3.4")}


@dataclass(frozen=True)
class RoleChoice:
    role: str  # skin, follow, rigid, static
    reason: str
    eye: str | None = None  # rigid eyes: which socket (eye_left / eye_right, the FDPs' sides)


def face_width(points: np.ndarray, landmarks: dict[str, int]) -> float:
    """W: the distance between the outer eye corners 3.7 and 3.12 (any unit)."""
    return float(np.linalg.norm(points[landmarks["3.7"]] - points[landmarks["3.12"]]))


def eye_of(points: np.ndarray, landmarks: dict[str, int], vertices: np.ndarray) -> str | None:
    """The eye socket a mesh (or a piece of one) is centred in and fits (rule 3), if any."""
    width = face_width(points, landmarks)
    at = points[vertices]
    centre = (at.min(axis=0) + at.max(axis=0)) / 2
    if float(np.ptp(at, axis=0).max()) > EYE_SIZE * width:
        return None
    for eye, fdps in EYES.items():
        if all(f in landmarks for f in fdps):
            socket = points[[landmarks[f] for f in fdps]].mean(axis=0)
            if np.linalg.norm(centre - socket) <= EYE_DISTANCE * width:
                return eye
    return None


def default_roles(points: np.ndarray, triangles: np.ndarray, meshes: dict[str, np.ndarray],
                  landmarks: dict[str, int]) -> dict[str, RoleChoice]:
    """A role and its reason for each mesh (name -> its vertex indices) of one face."""
    points = np.asarray(points, dtype=np.float64)
    width = face_width(points, landmarks)
    marks = np.array(sorted(set(landmarks.values())))
    held = {name: int(np.isin(marks, v).sum()) for name, v in meshes.items()}
    skin = max(meshes, key=lambda n: (held[n], len(meshes[n])))
    out = {skin: RoleChoice("skin", f"holds {held[skin]} of the {len(marks)} feature points")}
    owner = np.full(len(points), -1)
    owner[meshes[skin]] = 0
    skin_triangles = triangles[(owner[triangles] == 0).all(axis=1)]
    surface = Surface(points, skin_triangles)
    low = points[marks].min(axis=0) - FACE_MARGIN * width
    high = points[marks].max(axis=0) + FACE_MARGIN * width
    skin_points = points[meshes[skin]]
    in_box = ((skin_points >= low) & (skin_points <= high)).all(axis=1)
    face = Surface(points, skin_triangles[in_box[np.searchsorted(meshes[skin],
                                                                 skin_triangles)].all(axis=1)])
    lips = [f for f in ("2.2", "2.3") if f in landmarks]
    mouth = points[[landmarks[f] for f in lips]].mean(axis=0) if lips else None
    skin_border = _border_segments(points, skin_triangles)
    for name, vertices in meshes.items():
        if name == skin:
            continue
        at = points[vertices]
        centre = (at.min(axis=0) + at.max(axis=0)) / 2
        size = float(np.ptp(at, axis=0).max())
        near = surface.closest(at)
        on_skin = np.linalg.norm(at - near.point, axis=1)
        share = float((on_skin <= FOLLOW_DISTANCE * width).mean())
        if share >= FOLLOW_SHARE:
            out[name] = RoleChoice("follow", f"{100 * share:.0f} % of it lies within "
                                             f"{FOLLOW_DISTANCE:g} W of the skin")
            continue
        inside = np.isin(triangles, vertices)
        joined = int((inside.any(axis=1) & (owner[triangles] == 0).any(axis=1)).sum())
        if joined:
            out[name] = RoleChoice("skin", f"continues the skin: {joined} triangles join it to "
                                           "the skin")
            continue
        own = triangles[inside.all(axis=1)]
        border = np.unique(_border_segments(points, own, indices=True))
        if len(border) and len(skin_border):
            seam = _segment_distance(points[border], skin_border) <= SEAM_DISTANCE * width
            if seam.mean() >= SEAM_SHARE:
                out[name] = RoleChoice("skin", f"continues the skin: {100 * seam.mean():.0f} % "
                                               "of its border runs along the skin's")
                continue
        eye = eye_of(points, landmarks, vertices)
        if eye is not None:
            out[name] = RoleChoice("rigid", f"small ({size / width:.2f} W) and centred in the "
                                            f"{eye.replace('_', ' ')} socket", eye)
            continue
        if mouth is not None and size <= MOUTH_SIZE * width and \
                np.linalg.norm(centre - mouth) <= MOUTH_DISTANCE * width:
            out[name] = RoleChoice("rigid", f"{size / width:.2f} W, centred "
                                            f"{np.linalg.norm(centre - mouth) / width:.2f} W "
                                            "from the mouth, off the skin")
            continue
        gap = float(np.linalg.norm(at - face.closest(at).point, axis=1).min()) \
            if len(face.triangles) else np.inf
        if gap > STATIC_DISTANCE * width:
            out[name] = RoleChoice("static", f"never within {STATIC_DISTANCE:g} W of the face "
                                             f"(closest {gap / width:.2f} W)")
            continue
        out[name] = RoleChoice("skin", f"touches the face ({gap / width:.3f} W away)")
    return out


def _border_segments(points: np.ndarray, triangles: np.ndarray, *, indices: bool = False):
    """The open border of a triangle set: its edges used by one triangle only, as (E, 2, 3)
    end points, or (E, 2) vertex indices with ``indices``."""
    edges = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]],
                                    triangles[:, [2, 0]]]), axis=1)
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    border = unique[counts == 1]
    return border if indices else points[border]


def _segment_distance(at: np.ndarray, segments: np.ndarray, chunk: int = 256) -> np.ndarray:
    """(K,) distance of each point to the nearest of the (E, 2, 3) segments."""
    start, direction = segments[:, 0], segments[:, 1] - segments[:, 0]
    length2 = np.maximum(np.einsum("ij,ij->i", direction, direction), 1e-300)
    out = np.empty(len(at))
    for k in range(0, len(at), chunk):
        rel = at[k:k + chunk, None, :] - start[None]
        t = np.clip(np.einsum("kej,ej->ke", rel, direction) / length2, 0.0, 1.0)
        gap = rel - t[..., None] * direction[None]
        out[k:k + chunk] = np.sqrt(np.einsum("kej,kej->ke", gap, gap).min(axis=1))
    return out
