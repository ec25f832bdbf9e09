"""Synthesize the MPEG-4 morph targets of a neutral face from its feature points.

The FMC paper clones a *source* face's MPEG-4 morph targets: one per low-level FAP, plus the
visemes and expressions. This module makes that source set for any face annotated with FDPs:

* one shape per low-level FAP that deforms the face, named with table A's name
  (``open_jaw``, ``raise_b_midlip``, ...), at the amplitude of :data:`AMPLITUDES`, with metadata
  ``{"fap": n, "amplitude": a}`` (playback's convention). A bidirectional FAP gets one shape at
  a positive amplitude; playback drives it with negative weights for the other side. No shapes
  for the head and eyeball rotations 23-26 and 48-50 (transforms; ``playback.rotations``).
* ``viseme_<label>`` for visemes 1..14 (table B1 labels: ``viseme_PP`` ...; 0 = sil has none)
  and ``expression_<name>`` for expressions 1..6 (``expression_joy`` ...; no neutral), with
  metadata ``{"viseme": k}`` / ``{"expression": k}``: sums of the low-level shapes scaled by
  value / amplitude, with the recipes of :mod:`.expressions`.

How a low-level shape moves the face (docs/mpeg4-shapes.md has the tables and the reasoning).
Every weight below is in [0, 1], 1 at the FAP's own feature point:

* Translational FAPs move their feature point by exactly ``amplitude * FAPU`` along table A's
  +dir (MPEG-4 frame: +X face's own left, +Y up, +Z forward), and the skin around it by the same
  vector times a weight: a raised cosine of the geodesic (mesh-edge, Dijkstra) distance from the
  point, radius :data:`FALLOFF_RADII`. The edge graph is cut between the upper and lower contours
  of the mouth and eyes, so geodesics from one lip (lid) reach the other only round the corners.
* Lips and brows, where their feature points form a contour (2.5-2.7-2.2-2.6-2.4, 8.4-...-8.3,
  4.1-4.3-4.5), use that contour instead of a round bump: along it the weights are raised-cosine
  hats between neighbouring feature points (they sum to 1, so equal values move the contour
  evenly); across the lip, inner-contour and outer-contour FAPs share the lip between them (they
  sum to 1 again); the outer lip and the brows carry the skin beyond with :data:`SKIN_REACH`.
* Anatomy: lower-lip (and chin) FAPs never move upper-lip vertices and the reverse (side labels
  of :mod:`fmc_pipeline.cloning.regions`); the same for the lids, brows (never the lower lid) and
  cheeks (never the upper lid), which fade out across the line between the lids. A left FAP
  moves only vertices at x >= midline - d, fading over the midline (left + right fades sum to
  1), d = :data:`MIDLINE_FADE` MW. ``push_t_lip``/``push_b_lip`` move their whole lip forward.
* Eyelids (19-22): each margin vertex gets its share of the gap to the other lid and moves that
  share of the FAP's displacement in y, along a circle about the eyeball's centre (axis parallel
  to X): at 1024 IRISD the lid closes along its whole length over the eyeball, and 3.1 drops by
  exactly IRISD0, onto 3.3's height.
* ``open_jaw`` (3) rotates the jaw region about a horizontal axis through an estimated
  temporomandibular joint (:func:`jaw_axis`); the angle is chosen so that 2.1 drops by
  ``amplitude * MNS``. The same jaw weights carry ``thrust_jaw`` (14) and ``shift_jaw`` (15). The
  lower lip rides on the jaw (weight 1), the upper lip does not (0), the corners take a mix.
* Eyeball thrust (27/28) moves the separate eyeball (the mesh piece holding 3.5/3.6 and the
  pieces inside it) rigidly, if there is one.

Everything is skipped with a warning where the face does not allow it: a missing feature point,
a point off the skin, the tongue/ears without their points, pupil dilation and tongue roll (not
displacements of a point).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse
from scipy.sparse.csgraph import connected_components, dijkstra

from ..cloning.contours import MeshGraph, Opening, find_opening
from ..cloning.regions import LOWER, UPPER, side_labels
from ..errors import AssetError, LandmarkError
from ..model import BlendShape
from .expressions import EXPRESSION_RECIPES, VISEME_RECIPES
from .faps import FAPS
from .fapu import Fapu, compute_fapu
from .fdps import FDPS
from .visemes import EXPRESSIONS, VISEMES

# ----------------------------------------------------------------------------- naming


def fap_shape_name(number: int) -> str:
    """Name of the low-level shape of FAP ``number``: table A's name, e.g. ``open_jaw``."""
    return FAPS[number].name


def viseme_shape_name(code: int) -> str:
    """``viseme_<label>`` with table B1's label, e.g. ``viseme_PP`` (code 1)."""
    return f"viseme_{VISEMES[code].label}"


def expression_shape_name(code: int) -> str:
    """``expression_<name>`` with table B2's name, e.g. ``expression_joy`` (code 1)."""
    return f"expression_{EXPRESSIONS[code].name}"


# ----------------------------------------------------------------------------- tables

# Amplitude of each low-level shape, in the FAP's own unit (table A), all positive. 1024 is one
# full FAPU distance; smaller where a full unit is beyond what the face can do (docs table).
AMPLITUDES: dict[int, int] = {
    3: 1024,                                    # open_jaw: 2.1 drops by MNS0
    **{n: 512 for n in (4, 5, 8, 9, 10, 11, 12, 13)},  # inner lip, vertical, MNS
    6: 256, 7: 256,                             # inner lip corners, horizontal, MW
    14: 512, 15: 128,                           # thrust_jaw MNS, shift_jaw MW
    16: 512, 17: 512, 18: 512,                  # push lips, depress_chin, MNS
    **{n: 1024 for n in (19, 20, 21, 22)},      # eyelids: 3.1 onto 3.3 (IRISD0 = 1024 IRISD)
    27: 64, 28: 64,                             # eyeball thrust, ES
    **{n: 256 for n in range(31, 37)},          # eyebrows, vertical, ENS
    37: 128, 38: 128,                           # squeeze eyebrows, ES
    39: 128, 40: 128,                           # puff cheeks, ES
    41: 256, 42: 256,                           # lift cheeks, ENS
    43: 512, 44: 512, 45: 512, 46: 512,         # tongue (only with its points), MW/MNS
    **{n: 512 for n in (51, 52, 55, 56, 57, 58, 59, 60)},  # outer lip, vertical, MNS
    53: 256, 54: 256,                           # outer lip corners, horizontal, MW
    **{n: 128 for n in (61, 62, 63, 64)},       # nose, ENS
    **{n: 256 for n in (65, 66, 67, 68)},       # ears (only with their points), ENS
}

# Radius of the raised-cosine geodesic falloff around the feature point, (value, FAPU). For lips
# and brows this is the fallback when their contour's points are incomplete.
FALLOFF_RADII: dict[int, tuple[float, str]] = {
    **{n: (256, "MW") for n in (4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 16, 17)},  # inner lip
    18: (768, "MNS"),                                                         # chin boss
    **{n: (600, "ES") for n in range(31, 39)},                                # eyebrows
    39: (400, "ES"), 40: (400, "ES"), 41: (600, "ES"), 42: (600, "ES"),       # cheeks
    **{n: (256, "MW") for n in (43, 44, 45, 46)},                             # tongue
    **{n: (330, "MW") for n in range(51, 61)},                                # outer lip
    61: (150, "ENS"), 62: (150, "ENS"), 63: (300, "ENS"), 64: (300, "ENS"),   # nose
    **{n: (400, "ENS") for n in (65, 66, 67, 68)},                            # ears
}

# How far the skin beyond a contour follows it, (value, FAPU): outer lip (mid points and
# corners) beyond the outer lip contour, brows on both sides of the brow line, the lids beyond
# their margin (upper lid up to the crease and brow, lower lid down the cheek).
SKIN_REACH: dict[str, tuple[float, str]] = {
    "outer_lip": (640, "MNS"), "outer_corner": (330, "MW"), "brow": (600, "ES"),
    "upper_lid": (1536, "IRISD"), "lower_lid": (1024, "IRISD"),
}

# Brows leave the upper lid margin in place, easing in over this distance from it.
BROW_LID_PIN = (768.0, "IRISD")
# Distance from the lid margins over which a brow/cheek FAP's fade between the lids eases out.
EYE_SIDE_REACH = (2048.0, "IRISD")
# Half-width of the fade across the midline for left/right FAPs, MW (0.1 MW0): a left FAP
# moves nothing at x < midline - MIDLINE_FADE.
MIDLINE_FADE = 102.0

# Jaw (FAP 3, 14, 15): axis parallel to X through the estimated temporomandibular joint, at the
# height midway between nose tip 9.3 and nose base 9.15 (about the ala, the ala-tragus line) and
# JAW_PIVOT_DEPTH behind 9.15. Measured on ICT's own sculpted jawOpen (a rigid fit of its lower
# teeth: axis X, pivot y -0.55, z 1.82): this rule gives y -0.56, z 1.72 there.
JAW_PIVOT_DEPTH = (1536.0, "ES")
JAW_LIP_TRANSITION = (512.0, "MNS")  # width of the jaw/skull fade beside the lip line (arc)
JAW_CHIN_FADE = (1536.0, "MNS")      # arc below 2.1 over which the under-chin fades to 0
JAW_LIP_BAND = (768.0, "MNS")        # lips within this of their contour follow their side
JAW_CORNER_BLEND = (300.0, "MW")     # ... easing in from the corners, which take the jaw/skull mix
# Eyeball radius behind the lid centres when the face has no eyeball mesh (IRISD).
EYEBALL_RADIUS = 1280.0

ROTATIONS = (23, 24, 25, 26, 48, 49, 50)
_NOT_DISPLACEMENTS = {29: "pupil dilation", 30: "pupil dilation", 47: "tongue roll"}
_DIRECTIONS = {"down": (0.0, -1.0, 0.0), "up": (0.0, 1.0, 0.0), "left": (1.0, 0.0, 0.0),
               "right": (-1.0, 0.0, 0.0), "forward": (0.0, 0.0, 1.0)}
_JAW_FAPS = (3, 14, 15)
_EYELIDS = {19: ("eye_left", "upper"), 20: ("eye_right", "upper"),
            21: ("eye_left", "lower"), 22: ("eye_right", "lower")}
_EYEBALLS = (27, 28)
_LIP_FAPS = frozenset((4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 16, 17, *range(51, 61)))
_BROW_FAPS = frozenset(range(31, 39))
# FAP -> (opening, side it must never move) for the anatomical separation.
_FORBIDDEN: dict[int, tuple[tuple[str, int], ...]] = {
    **{n: (("mouth", LOWER),) for n in (4, 8, 9, 17, 51, 55, 56, 61, 62, 63, 64)},
    **{n: (("mouth", UPPER),) for n in (5, 10, 11, 16, 18, 52, 57, 58)},
    **{n: (("eye_left", LOWER),) for n in (31, 33, 35, 37)},
    **{n: (("eye_right", LOWER),) for n in (32, 34, 36, 38)},
    41: (("eye_left", UPPER),), 42: (("eye_right", UPPER),),
}
# Contours as feature-point chains: openings from their -X end to their +X end, brows from the
# inner end out.
_CHAINS = {
    "inner_upper": ("2.5", "2.7", "2.2", "2.6", "2.4"),
    "inner_lower": ("2.5", "2.9", "2.3", "2.8", "2.4"),
    "outer_upper": ("8.4", "8.6", "8.1", "8.5", "8.3"),
    "outer_lower": ("8.4", "8.8", "8.2", "8.7", "8.3"),
    "eye_left_upper": ("3.11", "3.1", "3.7"), "eye_left_lower": ("3.11", "3.3", "3.7"),
    "eye_right_upper": ("3.12", "3.2", "3.8"), "eye_right_lower": ("3.12", "3.4", "3.8"),
    "brow_left": ("4.1", "4.3", "4.5"), "brow_right": ("4.2", "4.4", "4.6"),
}
_MOUTH_FDPS = ("2.2", "2.3", "2.4", "2.5")
_OPENING_WORDS = {"mouth": "lips", "eye_left": "left eyelids", "eye_right": "right eyelids"}
_INNER_FDPS = {"upper": ("2.2", "2.6", "2.7"), "lower": ("2.3", "2.8", "2.9")}
_OUTER_FDPS = {"upper": ("8.1", "8.5", "8.6"), "lower": ("8.2", "8.7", "8.8")}
_INNER_CORNERS = ("2.4", "2.5")
_OUTER_CORNERS = ("8.3", "8.4")


def _raised_cosine(distance: np.ndarray, radius: float) -> np.ndarray:
    """1 at 0, 0 from ``radius`` on, 0.5 * (1 + cos(pi d / r)) between; inf and nan -> 0."""
    with np.errstate(invalid="ignore"):
        t = np.nan_to_num(np.asarray(distance, dtype=np.float64) / radius, nan=1.0, posinf=1.0)
    return 0.5 * (1.0 + np.cos(np.pi * np.clip(t, 0.0, 1.0)))


def _smoothstep(t: np.ndarray) -> np.ndarray:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@dataclass(frozen=True)
class _Chain:
    """A contour through feature points: its vertex path, the arc length at each path vertex,
    and the arc length of each feature point, in order."""

    path: np.ndarray
    arclength: np.ndarray
    stops: tuple[tuple[str, float], ...]

    def project(self, points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
        """Arc length of the point of the path (a polyline through ``points[path]``) nearest
        to each of ``points[vertices]``, in 3-D. Used for the position along the contour: the
        nearest vertex along the surface jumps between path vertices where two are about as far
        (above a brow), the projection does not."""
        a, b = points[self.path[:-1]], points[self.path[1:]]
        segment = b - a
        length2 = np.maximum((segment * segment).sum(axis=1), 1e-300)
        q = points[vertices][:, None, :]
        t = np.clip(((q - a) * segment).sum(axis=2) / length2, 0.0, 1.0)
        foot = a + t[..., None] * segment
        best = np.argmin(((q - foot) ** 2).sum(axis=2), axis=1)
        steps = np.sqrt(length2)
        rows = np.arange(len(vertices))
        return self.arclength[best] + t[rows, best] * steps[best]

    def hat(self, s: np.ndarray, fdp: str) -> np.ndarray:
        """Raised-cosine hat of ``fdp`` over arc length ``s``: 1 at the point, 0 at its
        neighbouring points; the end points keep 1 beyond the ends. Hats sum to 1."""
        names = [name for name, _ in self.stops]
        at = [position for _, position in self.stops]
        k = names.index(fdp)
        s = np.asarray(s, dtype=np.float64)
        out = np.zeros_like(s)
        ok = np.isfinite(s)
        before = ok & (s <= at[k])
        after = ok & (s > at[k])
        out[before] = 1.0 if k == 0 else _raised_cosine(at[k] - s[before], at[k] - at[k - 1])
        out[after] = 1.0 if k == len(at) - 1 else \
            _raised_cosine(s[after] - at[k], at[k + 1] - at[k])
        return out


@dataclass
class _Face:
    points: np.ndarray
    landmarks: dict[str, int]
    skin: np.ndarray
    fapu: Fapu
    graph: scipy.sparse.csr_matrix  # skin edges + diagonals, cut between the sides of openings
    edges: scipy.sparse.csr_matrix  # the plain skin edge graph
    chains: dict[str, _Chain]
    openings: dict[str, Opening]
    labels: dict[str, np.ndarray]
    skin_pieces: np.ndarray         # (N,) component id of the cut skin graph
    all_pieces: np.ndarray          # (N,) component id over every triangle
    midline: float
    cache: dict = field(default_factory=dict)

    def unit(self, spec: tuple[float, str]) -> float:
        value, unit = spec
        return value * self.fapu.unit(unit)

    def distances(self, sources, limit: float = np.inf) -> np.ndarray:
        return dijkstra(self.graph, indices=np.atleast_1d(sources), min_only=True, limit=limit)

    def nearest_on(self, chain: _Chain, limit: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """(geodesic distance to the chain, arc length of the chain's nearest point; nan where
        the chain is out of reach)."""
        distance = self.distances(chain.path, limit=limit)
        position = np.full(len(self.points), np.nan)
        reached = np.flatnonzero(np.isfinite(distance))
        position[reached] = chain.project(self.points, reached)
        position[chain.path] = chain.arclength
        return distance, position

    def lid_distances(self, eye: str) -> tuple[np.ndarray, np.ndarray]:
        """Geodesic distances to the inner vertices of the upper and lower lid margins."""
        key = f"lids:{eye}"
        if key not in self.cache:
            opening = self.openings[eye]
            self.cache[key] = (self.distances(opening.upper[1:-1]),
                               self.distances(opening.lower[1:-1]))
        return self.cache[key]

    def piece_of(self, vertex: int) -> np.ndarray:
        """(N,) float 0/1: the skin vertices connected to ``vertex``."""
        return ((self.skin_pieces == self.skin_pieces[vertex]) & self.skin).astype(np.float64)


# ----------------------------------------------------------------------------- set-up


def _check_inputs(points, triangles, landmarks, skin_mask):
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or not np.isfinite(points).all():
        raise AssetError(f"points must be a finite (N, 3) array, got shape {points.shape}",
                         field="points")
    triangles = np.asarray(triangles)
    if triangles.ndim != 2 or triangles.shape[1] != 3 or \
            not np.issubdtype(triangles.dtype, np.integer):
        raise AssetError(f"triangles must be an integer (T, 3) array, got {triangles.shape} "
                         f"{triangles.dtype}", field="triangles")
    n = len(points)
    if triangles.size and (triangles.min() < 0 or triangles.max() >= n):
        raise AssetError(f"triangles index outside 0..{n - 1}", field="triangles")
    clean: dict[str, int] = {}
    for fdp, index in landmarks.items():
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)) \
                or not 0 <= index < n:
            raise LandmarkError(f"FDP {fdp}: vertex index must be an int in 0..{n - 1}, "
                                f"got {index!r}", field=str(fdp))
        clean[str(fdp)] = int(index)
    if skin_mask is None:
        skin = np.ones(n, dtype=bool)
    else:
        skin = np.asarray(skin_mask)
        if skin.shape != (n,) or skin.dtype != bool:
            raise AssetError(f"skin_mask must be a ({n},) bool array, got {skin.shape} "
                             f"{skin.dtype}", field="skin_mask")
    return points, triangles.astype(np.int64), clean, skin


def _chain(graph: MeshGraph, landmarks: dict[str, int], name: str,
           forbidden: set[int] = frozenset()) -> _Chain | None:
    """Shortest edge path through the chain's feature points, or None if one is missing. On a
    mesh whose lips roll inward (ICT) the paper's walk in the xy plane wanders off the lip edge
    and is not mirror-symmetric; the path through the points stays on the edge."""
    fdps = _CHAINS[name]
    if not all(f in landmarks for f in fdps):
        return None
    path = [landmarks[fdps[0]]]
    stops = [(fdps[0], 0)]
    for a, b in zip(fdps[:-1], fdps[1:]):
        path.extend(graph.shortest_path(landmarks[a], landmarks[b], forbidden)[1:].tolist())
        stops.append((b, len(path) - 1))
    path = np.array(path, dtype=np.int64)
    steps = np.linalg.norm(np.diff(graph.points[path], axis=0), axis=1)
    arclength = np.concatenate([[0.0], np.cumsum(steps)])
    return _Chain(path, arclength, tuple((f, float(arclength[i])) for f, i in stops))


def _openings(graph: MeshGraph, landmarks: dict[str, int], skin: np.ndarray,
              warnings: list[str]) -> tuple[dict[str, Opening], dict[str, _Chain]]:
    chains: dict[str, _Chain] = {}
    openings: dict[str, Opening] = {}
    for opening, (upper_name, lower_name) in {
            "mouth": ("inner_upper", "inner_lower"),
            "eye_left": ("eye_left_upper", "eye_left_lower"),
            "eye_right": ("eye_right_upper", "eye_right_lower")}.items():
        needed = sorted(set(_CHAINS[upper_name] + _CHAINS[lower_name]))
        absent = [f for f in needed if f not in landmarks or not skin[landmarks[f]]]
        if absent and opening == "mouth":
            if any(f not in landmarks for f in _MOUTH_FDPS):
                raise LandmarkError(f"the mouth contour needs FDPs {', '.join(_MOUTH_FDPS)}",
                                    field="points")
            openings["mouth"] = find_opening(graph, "mouth", landmarks)
            warnings.append(f"mouth: FDPs {', '.join(absent)} missing or off the skin: the lip "
                            f"contours come from the walk, the lip FAPs use round falloffs")
            continue
        if absent:
            warnings.append(f"{_OPENING_WORDS[opening]}: FDPs {', '.join(absent)} missing or "
                            f"off the skin: no eyelid shapes, and the lids are not kept apart")
            continue
        upper = _chain(graph, landmarks, upper_name)
        lower = _chain(graph, landmarks, lower_name, set(upper.path[1:-1].tolist()))
        chains[upper_name], chains[lower_name] = upper, lower
        openings[opening] = Opening(opening, upper.path, lower.path, slit=False)
    for name in ("outer_upper", "outer_lower", "brow_left", "brow_right"):
        chain = _chain(graph, landmarks, name)
        if chain is not None and skin[chain.path].all():
            chains[name] = chain
    return openings, chains


def _distance_graph(points: np.ndarray, triangles: np.ndarray,
                    openings: dict[str, Opening]) -> scipy.sparse.csr_matrix:
    """Edges plus the other diagonal of every pair of triangles sharing an edge, minus anything
    joining the two sides of an opening (a closed mesh's lips or lids), so that geodesics from
    one lip reach the other only round the corners.

    The diagonals matter: on a mesh of split quads, edge paths along the missing diagonal are up
    to 41 % too long, and a mirror-symmetric face split the other way on one side would get
    visibly asymmetric falloffs (ICT: 816 of 37,267 edges have no mirror image)."""
    glued = np.zeros(len(points), dtype=np.int8)
    for opening in openings.values():
        glued[opening.upper[1:-1]] |= 1
        glued[opening.lower[1:-1]] |= 2
    across = (np.bitwise_or.reduce(glued[triangles], axis=1) == 3) | \
        ((glued[triangles] == 3).any(axis=1))
    sides = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    opposite = np.concatenate([triangles[:, 2], triangles[:, 0], triangles[:, 1]])
    owner = np.tile(np.arange(len(triangles)), 3)
    key = np.sort(sides, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, opposite, owner = key[order], opposite[order], owner[order]
    pair = np.flatnonzero((key[1:] == key[:-1]).all(axis=1))
    pair = pair[~(across[owner[pair]] | across[owner[pair + 1]])]
    diagonals = np.stack([opposite[pair], opposite[pair + 1]], axis=1)
    edges = np.concatenate([key, diagonals])
    edges = edges[edges[:, 0] != edges[:, 1]]
    # Per opening, never an edge from one side's interior to the other's.
    first, second = glued[edges[:, 0]], glued[edges[:, 1]]
    edges = edges[~(((first | second) == 3) & (first != 0) & (second != 0) & (first != second))]
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    lengths = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    n = len(points)
    graph = scipy.sparse.coo_matrix((lengths, (edges[:, 0], edges[:, 1])), shape=(n, n))
    return (graph + graph.T).tocsr()


def _prepare(points, triangles, landmarks, skin, warnings) -> _Face:
    fapu, notes = compute_fapu({k: points[v] for k, v in landmarks.items()})
    warnings.extend(notes)
    off_skin = [f for f in _MOUTH_FDPS if f in landmarks and not skin[landmarks[f]]]
    if off_skin:
        raise LandmarkError(f"FDPs {', '.join(off_skin)} are not on the skin", field="points")
    skin_triangles = triangles[skin[triangles].all(axis=1)]
    graph = MeshGraph(points, skin_triangles)
    openings, chains = _openings(graph, landmarks, skin, warnings)
    bands = {"mouth": JAW_LIP_BAND[0] * fapu.mns, "eye_left": fapu.irisd0,
             "eye_right": fapu.irisd0}
    labels = {name: side_labels(graph, opening, bands[name]) for name, opening in openings.items()}
    cut = _distance_graph(points, skin_triangles, openings)
    for name, opening in openings.items():
        upper, lower = opening.upper[1:-1], opening.lower[1:-1]
        spanning = int((np.isin(skin_triangles, upper).any(axis=1)
                        & np.isin(skin_triangles, lower).any(axis=1)).sum())
        if spanning:
            what = _OPENING_WORDS[name]
            warnings.append(f"the {what} are connected in the mesh: {spanning} triangles span "
                            f"the opening and stretch when it opens")
    _, skin_pieces = connected_components(cut, directed=False)
    n = len(points)
    full = scipy.sparse.coo_matrix(
        (np.ones(3 * len(triangles)),
         (triangles[:, [0, 1, 2]].ravel(), triangles[:, [1, 2, 0]].ravel())), shape=(n, n))
    _, all_pieces = connected_components(full, directed=False)
    central = [f for f in ("2.1", "2.2", "2.3", "2.10", "8.1", "8.2", "9.3", "9.15")
               if f in landmarks]
    midline = float(np.mean(points[[landmarks[f] for f in central], 0]))
    return _Face(points, landmarks, skin, fapu, cut, graph.weighted, chains, openings, labels,
                 skin_pieces, all_pieces, midline)


# ----------------------------------------------------------------------------- weights


def _side_fade(face: _Face, side: str) -> np.ndarray:
    """1 on the FAP's own side, 0 beyond the midline: smoothstep over midline +- d. The left
    and right fades add up to 1, so a symmetric pair leaves no seam on the midline."""
    if side not in ("L", "R"):
        return np.ones(len(face.points))
    d = MIDLINE_FADE * face.fapu.mw
    left = _smoothstep((face.points[:, 0] - face.midline + d) / (2 * d))
    return left if side == "L" else 1.0 - left


def _anatomy_mask(face: _Face, number: int, fdp: str) -> np.ndarray:
    """The skin piece of the feature point, minus the sides of openings the FAP must not move,
    times the midline fade of a left/right FAP.

    At the mouth the forbidden lip's labelled vertices are cut to 0 (lip and chin FAPs fade out
    before the corners anyway). At the eyes a brow or cheek FAP reaches past the corners, so
    it fades out across the line between the lids instead: with s = (d_other - d_own) /
    (d_other + d_own) from the two lid margins (1 on its own side, -1 on the other lid), the
    factor is smoothstep((s + 1/4) / (1/2)), exactly 0 on the other lid's margin, eased back to
    1 over EYE_SIDE_REACH from the eye."""
    mask = face.piece_of(face.landmarks[fdp])
    for opening, side in _FORBIDDEN.get(number, ()):
        if opening not in face.labels:
            continue
        if opening == "mouth":
            mask[face.labels[opening] == side] = 0.0
            continue
        d_upper, d_lower = face.lid_distances(opening)
        with np.errstate(invalid="ignore"):
            toward_upper = np.nan_to_num((d_lower - d_upper) / (d_lower + d_upper), nan=0.0)
        own = toward_upper if side == LOWER else -toward_upper
        near = _raised_cosine(np.minimum(d_upper, d_lower), face.unit(EYE_SIDE_REACH))
        mask *= 1.0 - (1.0 - _smoothstep((own + 0.25) / 0.5)) * near
    return mask * _side_fade(face, FDPS[fdp].side)


def _local_weights(face: _Face, number: int, fdp: str) -> np.ndarray:
    radius = face.unit(FALLOFF_RADII[number])
    distance = face.distances(face.landmarks[fdp], limit=radius)
    return _raised_cosine(distance, radius)


class _LipRig:
    """Distances and arc lengths of every vertex to the four lip contours, and which vertices
    lie inside the outer contour (the lips and, on ICT, the inner lip surfaces)."""

    def __init__(self, face: _Face):
        self.near = {name: face.nearest_on(face.chains[name])
                     for name in ("inner_upper", "inner_lower", "outer_upper", "outer_lower")}
        outer = np.concatenate([face.chains["outer_upper"].path, face.chains["outer_lower"].path])
        # On the plain edge graph (diagonals would step over the contour) of the skin.
        coo = face.edges.tocoo()
        keep = ~(np.isin(coo.row, outer) | np.isin(coo.col, outer))
        walls = scipy.sparse.csr_matrix((coo.data[keep], (coo.row[keep], coo.col[keep])),
                                        shape=coo.shape)
        _, pieces = connected_components(walls, directed=False)
        self.inside = pieces == pieces[face.landmarks["2.2"]]
        self.inside[outer] = True
        d_upper, d_lower = self.near["inner_upper"][0], self.near["inner_lower"][0]
        self.side = {"upper": d_upper <= d_lower, "lower": d_lower <= d_upper}

    def push_weights(self, face: _Face, lip: str) -> np.ndarray:
        """push_t_lip / push_b_lip (17/16): the whole lip goes forward (no other FAP moves a
        lip in depth), fading towards the corners along the outer contour (1 minus the corner
        hats) and beyond the outer contour with the outer lip's reach."""
        d_out, s_out = self.near[f"outer_{lip}"]
        chain = face.chains[f"outer_{lip}"]
        along = np.clip(1.0 - sum(chain.hat(s_out, c) for c in _OUTER_CORNERS), 0.0, 1.0)
        reach = face.unit(SKIN_REACH["outer_lip"])
        across = np.where(self.inside, 1.0, _raised_cosine(d_out, reach))
        return np.where(self.side[lip], along * across, 0.0)

    def weights(self, face: _Face, fdp: str) -> np.ndarray:
        inner = fdp in _INNER_CORNERS or fdp.startswith("2.")
        corner = fdp in _INNER_CORNERS or fdp in _OUTER_CORNERS
        lips = ("upper", "lower") if corner else \
            [lip for lip, fdps in (_INNER_FDPS if inner else _OUTER_FDPS).items() if fdp in fdps]
        reach = face.unit(SKIN_REACH["outer_corner" if corner else "outer_lip"])
        out = np.zeros(len(face.points))
        for lip in lips:
            d_in, s_in = self.near[f"inner_{lip}"]
            d_out, s_out = self.near[f"outer_{lip}"]
            with np.errstate(invalid="ignore", divide="ignore"):
                across = np.nan_to_num(d_in / (d_in + d_out), nan=1.0)
            across[d_in == 0] = 0.0
            share_inner = _raised_cosine(across, 1.0)
            if inner:
                along = face.chains[f"inner_{lip}"].hat(s_in, fdp)
                across_weight = np.where(self.inside, share_inner, 0.0)
            else:
                along = face.chains[f"outer_{lip}"].hat(s_out, fdp)
                across_weight = np.where(self.inside, 1.0 - share_inner,
                                         _raised_cosine(d_out, reach))
            out = np.maximum(out, np.where(self.side[lip], along * across_weight, 0.0))
        return out


def _brow_weights(face: _Face, fdp: str, squeeze: bool = False) -> np.ndarray | None:
    """Hats along the brow line 4.1-4.3-4.5 and a raised cosine of the distance from it (the
    inner point keeps 1 towards the glabella, where the midline fade takes over); 0 on the
    upper lid margin, easing in over BROW_LID_PIN."""
    name = "brow_left" if FDPS[fdp].side == "L" else "brow_right"
    chain = face.chains.get(name)
    if chain is None:
        return None
    reach = face.unit(SKIN_REACH["brow"])
    distance, position = face.nearest_on(chain, limit=reach)
    weights = chain.hat(position, fdp) * _raised_cosine(distance, reach)
    if squeeze:
        # Brows pulled together (37/38) must not push the glabella across the midline: medial
        # of the inner point the weight tapers (smoothstep) to 0 on the midline, which stays
        # put, so two squeezes compress the skin between the brows (the frown furrow).
        inner_x = face.points[face.landmarks[fdp], 0]
        sign = 1.0 if inner_x >= face.midline else -1.0
        lateral = sign * (face.points[:, 0] - face.midline)
        span = sign * (inner_x - face.midline)
        medial = lateral < span
        weights[medial] *= _smoothstep(lateral[medial] / span)
    eye = "eye_left" if name == "brow_left" else "eye_right"
    if eye in face.openings:
        # The lid margin hangs on the tarsus and its levator (FAPs 19/20), not on the brow.
        weights *= _smoothstep(face.lid_distances(eye)[0] / face.unit(BROW_LID_PIN))
    return weights


@dataclass(frozen=True)
class Axis:
    """A rotation axis parallel to +X through ``pivot``."""

    pivot: np.ndarray


def _rotate_about_x(points: np.ndarray, pivot: np.ndarray, angles) -> np.ndarray:
    """Deltas of ``points`` turned about the X axis through ``pivot`` by ``angles`` (scalar or
    per point). A positive angle turns +Y towards +Z and +Z towards -Y: a point in front of
    the pivot goes down (the chin down and back, an upper lid down over the eyeball)."""
    rel = points - pivot
    c, s = np.cos(angles), np.sin(angles)
    moved = np.stack([rel[:, 0], c * rel[:, 1] - s * rel[:, 2], s * rel[:, 1] + c * rel[:, 2]],
                     axis=1)
    return moved - rel


def angle_for_drop(point: np.ndarray, pivot: np.ndarray, dy: float, what: str) -> float:
    """The rotation about the X axis through ``pivot`` that moves ``point`` by ``dy`` in y
    (negative: down), keeping it in front of the pivot."""
    rel = point - pivot
    radius = math.hypot(rel[1], rel[2])
    target = (rel[1] + dy) / radius
    if not -1.0 <= target <= 1.0:
        raise AssetError(f"{what}: moving its point by {dy:g} in y is more than a rotation about "
                         f"its axis can do (radius {radius:g})", field="amplitudes")
    # (y, z) = radius * (cos b, sin b): b is measured from +Y towards +Z; turning by +a moves
    # the point to b + a, where its height is radius * cos(b + a).
    start = math.atan2(rel[2], rel[1])
    return math.acos(target) - start


def jaw_axis(points: np.ndarray, landmarks: Mapping[str, int], fapu: Fapu) -> Axis:
    """The jaw axis: parallel to X, at the height midway between 9.3 and 9.15 (9.15 alone when
    9.3 is missing), JAW_PIVOT_DEPTH behind 9.15."""
    base = points[landmarks["9.15"]]
    tip_y = points[landmarks["9.3"], 1] if "9.3" in landmarks else base[1]
    depth = JAW_PIVOT_DEPTH[0] * fapu.unit(JAW_PIVOT_DEPTH[1])
    return Axis(np.array([base[0], 0.5 * (tip_y + base[1]), base[2] - depth]))


def _jaw_weights(face: _Face, axis: Axis) -> np.ndarray:
    """1 on the jaw (below the lips, above the chin line), 0 on the skull; fades beside the lip
    line and under the chin; lower lip 1 and upper lip 0 near the mouth contour. Angles are
    about the jaw axis, from straight down towards +Z (chin ~50 deg, lips ~70 deg on ICT)."""
    lm, points = face.landmarks, face.points
    rel = points - axis.pivot
    theta, rho = np.arctan2(rel[:, 2], -rel[:, 1]), np.hypot(rel[:, 1], rel[:, 2])
    corners = [lm["2.4"], lm["2.5"]]
    theta_corner = float(theta[corners].mean())
    theta_mid = float(theta[[lm["2.2"], lm["2.3"]]].mean())
    half = face.unit(JAW_LIP_TRANSITION) / float(rho[corners].mean())
    low, high = min(theta_corner, theta_mid) - half, max(theta_corner, theta_mid) + half
    weights = 1.0 - _smoothstep((theta - low) / (high - low))
    theta_chin = float(theta[lm["2.1"]])
    chin_fade = face.unit(JAW_CHIN_FADE) / float(rho[lm["2.1"]])
    below = theta < theta_chin
    weights[below] *= _raised_cosine(theta_chin - theta[below], chin_fade)

    # Near the mouth contour each lip follows its side: the lower lip rides on the jaw, the
    # upper lip stays; towards the corners both take the jaw/skull mix above.
    mouth = face.openings["mouth"]
    band = face.unit(JAW_LIP_BAND)
    labels = face.labels["mouth"]
    to_upper = face.distances(mouth.upper[1:-1], limit=band)
    to_lower = face.distances(mouth.lower[1:-1], limit=band)
    blend = _smoothstep(face.distances(corners) / face.unit(JAW_CORNER_BLEND))
    for side, distance, target in ((UPPER, to_upper, 0.0), (LOWER, to_lower, 1.0)):
        here = labels == side
        alpha = (1.0 - _smoothstep(distance[here] / band)) * blend[here]
        weights[here] += (target - weights[here]) * alpha
    weights[mouth.upper[1:-1]] = 0.0
    weights[mouth.lower[1:-1]] = 1.0
    weights[lm["2.1"]] = 1.0
    return np.clip(weights, 0.0, 1.0) * face.piece_of(lm["2.2"])


def _eyeball(face: _Face, fdp: str) -> np.ndarray | None:
    """(N,) bool: the separate mesh piece holding ``fdp`` (3.5/3.6) and every other piece whose
    centre lies inside it (an iris inside its sclera); None if ``fdp`` is on the face itself."""
    pieces = face.all_pieces
    own = pieces == pieces[face.landmarks[fdp]]
    if own[face.landmarks["2.2"]]:
        return None
    centre = face.points[own].mean(axis=0)
    radius = np.linalg.norm(face.points[own] - centre, axis=1).max()
    for piece in np.unique(pieces):
        members = pieces == piece
        if not own[members].any() and not members[face.landmarks["2.2"]] and \
                np.linalg.norm(face.points[members].mean(axis=0) - centre) < radius:
            own |= members
    return own


def _eye_centre(face: _Face, eye: str) -> np.ndarray:
    """Centre of the eyeball the lids slide over: a least-squares sphere through the eyeball
    mesh holding the pupil (3.5/3.6) if there is one, else EYEBALL_RADIUS behind the lids."""
    pupil = "3.5" if eye == "eye_left" else "3.6"
    if pupil in face.landmarks:
        ball = _eyeball(face, pupil)
        if ball is not None:
            own = face.all_pieces == face.all_pieces[face.landmarks[pupil]]
            x = face.points[own]
            system = np.c_[2 * x, np.ones(len(x))]
            solution = np.linalg.lstsq(system, (x * x).sum(axis=1), rcond=None)[0]
            return solution[:3]
    lids = face.points[[face.landmarks[f] for f in _CHAINS[f"{eye}_upper"][1:2]
                        + _CHAINS[f"{eye}_lower"][1:2]]]
    centre = lids.mean(axis=0)
    centre[2] -= EYEBALL_RADIUS * face.fapu.irisd
    return centre


def _eyelid_shape(face: _Face, eye: str, lid: str, fdp: str, dy: float, name: str) -> np.ndarray:
    """Deltas of an eyelid FAP moving ``fdp`` by ``dy`` (signed, y). Weights: each margin vertex
    its share of the gap to the other lid (1 at the point, 0 at the corners); the lid beyond the
    margin its nearest margin point's share, fading with the distance (SKIN_REACH) and towards
    the line between the lids beyond the corners. A vertex of weight w moves w * dy in y along
    a circle about the eyeball's centre (axis parallel to X)."""
    own_chain = face.chains[f"{eye}_{lid}"]
    other_chain = face.chains[f"{eye}_{'lower' if lid == 'upper' else 'upper'}"]
    own, other = own_chain.path, other_chain.path
    points = face.points
    order = np.argsort(points[other, 0])
    other_y = np.interp(points[own, 0], points[other[order], 0], points[other[order], 1])
    gap = np.abs(points[own, 1] - other_y)
    gap[[0, -1]] = 0.0
    reference = gap[int(np.flatnonzero(own == face.landmarks[fdp])[0])]
    share = np.clip(gap / max(reference, 1e-12), 0.0, 1.0)
    reach = face.unit(SKIN_REACH[f"{lid}_lid"])
    distance, position = face.nearest_on(own_chain, limit=reach)
    to_other = face.distances(other[1:-1], limit=np.inf)
    lookup = np.interp(position, own_chain.arclength, share)
    with np.errstate(invalid="ignore", divide="ignore"):
        sideness = np.nan_to_num((to_other - distance) / (to_other + distance), nan=0.0)
    weights = np.nan_to_num(lookup) * _raised_cosine(distance, reach) * \
        _smoothstep(sideness / 0.5)
    weights[own] = share
    weights[other[1:-1]] = 0.0
    weights[face.labels[eye] == (LOWER if lid == "upper" else UPPER)] = 0.0
    weights *= face.piece_of(face.landmarks[fdp]) * _side_fade(face, FDPS[fdp].side)
    centre = _eye_centre(face, eye)
    angle_for_drop(points[face.landmarks[fdp]], centre, dy, name)  # reachable at the point?
    # Each vertex goes round the eyeball's centre until it has moved weight * dy in y, like a
    # translation of that weight would move it, but over the eyeball instead of through it.
    rel = points - centre
    radius = np.maximum(np.hypot(rel[:, 1], rel[:, 2]), 1e-12)
    start = np.arctan2(rel[:, 2], rel[:, 1])
    target = np.clip((rel[:, 1] + weights * dy) / radius, -1.0, 1.0)
    angles = np.where(weights > 0, np.arccos(target) - start, 0.0)
    return _rotate_about_x(points, centre, angles)


# ----------------------------------------------------------------------------- API


def _amplitudes(overrides: Mapping[int, float] | None) -> dict[int, float]:
    out = {n: float(a) for n, a in AMPLITUDES.items()}
    for number, value in (overrides or {}).items():
        if number not in AMPLITUDES:
            raise AssetError(f"amplitudes: FAP {number!r} has no synthesized shape (FAPs 3..68 "
                             f"except the rotations {', '.join(map(str, ROTATIONS))} and "
                             f"{', '.join(map(str, _NOT_DISPLACEMENTS))})", field="amplitudes")
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) \
                or not math.isfinite(value) or value <= 0:
            raise AssetError(f"amplitudes: FAP {number} {FAPS[number].name}: the amplitude must "
                             f"be a positive finite FAP value, got {value!r}", field="amplitudes")
        out[number] = float(value)
    return out


def synthesize(points, triangles, landmarks: Mapping[str, int], *, skin_mask=None,
               amplitudes: Mapping[int, float] | None = None
               ) -> tuple[list[BlendShape], list[str]]:
    """MPEG-4 morph targets for a neutral face (module docstring; docs/mpeg4-shapes.md).

    points : (N, 3) float, scene units, in the MPEG-4 frame (+X face's own left, +Y up, gaze +Z).
    triangles : (T, 3) int vertex indices (``Mesh.triangles()``).
    landmarks : FDP id -> vertex index; 2.2-2.5 and the FAPU points are required.
    skin_mask : (N,) bool, the vertices the skin FAPs may move (default: all); rigid parts
        such as eyeballs or teeth are False. Eyeball thrust moves its own separate piece.
    amplitudes : FAP number -> positive amplitude (FAPU count) replacing :data:`AMPLITUDES`.

    Returns the shapes (low-level in FAP order, then visemes 1..14, expressions 1..6) and
    warnings (one line each: skipped FAPs and why, FAPU measurement notes).
    """
    points, triangles, landmarks, skin = _check_inputs(points, triangles, landmarks, skin_mask)
    amplitude_of = _amplitudes(amplitudes)
    warnings: list[str] = []
    face = _prepare(points, triangles, landmarks, skin, warnings)
    n = len(points)
    lips = _LipRig(face) if all(c in face.chains for c in
                                ("inner_upper", "inner_lower", "outer_upper", "outer_lower")) \
        else None
    if lips is None and "inner_upper" in face.chains:
        warnings.append("outer lip contour: FDPs 8.1-8.8 incomplete: the lip FAPs use round "
                        "falloffs around their points")
    jaw = None
    low: dict[int, BlendShape] = {}
    for number in range(3, 69):
        fap = FAPS[number]
        name = fap.name
        if number in ROTATIONS:
            continue
        if number in _NOT_DISPLACEMENTS:
            warnings.append(f"FAP {number} {name}: {_NOT_DISPLACEMENTS[number]} is not a "
                            f"displacement of a feature point; no shape")
            continue
        amplitude = amplitude_of[number]
        fdp = fap.feature_points[0]
        if fdp not in landmarks:
            warnings.append(f"FAP {number} {name}: feature point {fdp} is not in the landmarks; "
                            f"no shape")
            continue
        size = amplitude * face.fapu.unit(fap.unit)
        direction = np.array(_DIRECTIONS.get(fap.positive_direction, (0.0, 0.0, 0.0)))
        if number in _EYEBALLS:
            ball = _eyeball(face, fdp)
            if ball is None:
                warnings.append(f"FAP {number} {name}: {fdp} lies on the face's own surface, "
                                f"not on a separate eyeball; no shape")
                continue
            deltas = np.zeros((n, 3))
            deltas[ball] = size * direction
        elif not skin[landmarks[fdp]]:
            warnings.append(f"FAP {number} {name}: feature point {fdp} (vertex "
                            f"{landmarks[fdp]}) is not on the skin; no shape")
            continue
        elif number in _JAW_FAPS:
            if jaw is None:
                axis = jaw_axis(points, landmarks, face.fapu)
                jaw = (axis, _jaw_weights(face, axis))
            axis, weights = jaw
            if number == 3:
                angle = angle_for_drop(points[landmarks["2.1"]], axis.pivot, -size, name)
                deltas = weights[:, None] * _rotate_about_x(points, axis.pivot, angle)
            else:
                # A thrust or shift of the jaw swings it about the joints: the motion grows
                # with the distance from the jaw axis, full at 2.1, so the skin near the ears
                # is not sheared across the narrow jaw/skull band there.
                rel = points - axis.pivot
                rho = np.hypot(rel[:, 1], rel[:, 2])
                scale = np.clip(rho / rho[landmarks["2.1"]], 0.0, 1.0)
                deltas = (weights * scale)[:, None] * (size * direction)
        elif number in _EYELIDS:
            eye, lid = _EYELIDS[number]
            if eye not in face.openings:
                warnings.append(f"FAP {number} {name}: the {_OPENING_WORDS[eye]} contours are "
                                f"not available; no shape")
                continue
            deltas = _eyelid_shape(face, eye, lid, fdp, size * direction[1], name)
        else:
            weights = None
            if number in (16, 17) and lips is not None:
                weights = lips.push_weights(face, "upper" if number == 17 else "lower")
            elif number in _LIP_FAPS and lips is not None:
                weights = lips.weights(face, fdp)
            elif number in _BROW_FAPS:
                weights = _brow_weights(face, fdp, squeeze=number in (37, 38))
            if weights is None:
                weights = _local_weights(face, number, fdp)
            weights = weights * _anatomy_mask(face, number, fdp)
            weights[landmarks[fdp]] = 1.0
            deltas = weights[:, None] * (size * direction)
        low[number] = BlendShape(name, deltas, {"fap": number, "amplitude": _number(amplitude)})

    shapes = [low[k] for k in sorted(low)]
    for kind, recipes, namer in (("viseme", VISEME_RECIPES, viseme_shape_name),
                                 ("expression", EXPRESSION_RECIPES, expression_shape_name)):
        for code, recipe in recipes.items():
            deltas = np.zeros((n, 3))
            left_out = []
            for number, value in recipe.items():
                if number in low:
                    deltas += (value / amplitude_of[number]) * low[number].deltas
                else:
                    left_out.append(str(number))
            if left_out:
                warnings.append(f"{namer(code)}: FAPs {', '.join(left_out)} of its recipe have "
                                f"no shape on this face and are left out")
            shapes.append(BlendShape(namer(code), deltas, {kind: code}))
    return shapes, warnings


def _number(value: float) -> int | float:
    """Amplitudes as ints where they are whole, so metadata reads {"amplitude": 1024}."""
    return int(value) if float(value).is_integer() else float(value)
