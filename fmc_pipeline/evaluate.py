"""Accuracy of a clone against reference shapes: the paper's eq. 11, the motion error, the worst
vertex, each per shape, overall and per face region (lips, eyelids). Pure numpy.

Everything is measured on the *target*: ``neutral`` (M, 3) are its rest points, and for every shape
name the reference and the cloned deltas are (M, 3) offsets from it (positions v = neutral + d).
Vector lengths |.| are Euclidean per vertex (the paper's eq. 11 writes |.| without saying; the
Euclidean norm does not depend on how the axes are turned).

* **eq. 11** (the paper's error): ``100 * sum_i |v_ref_i - v_i| / sum_i |v_ref_i|``. It divides
  by the summed vertex *positions*, so it depends on where the origin is and hides wrong motion
  (``../shared/FINDINGS.md``, pitfall 1); it is reported because the paper reports it.
* **motion error**: ``100 * sum_i |d_ref_i - d_i| / sum_i |d_ref_i|`` over the vertices that move
  in the reference, |d_ref_i| > ``moving_threshold`` x the target's bounding-box diagonal (default
  1e-4, about 4 um on a 38 cm head box). 0 is exact, 100 is as wrong as not moving at all, and
  50 is, for example, every vertex moving half as far as it should. Vertices that should not move
  but do are not counted here: the worst vertex error catches them.
* **max error**: the largest |v_ref_i - v_i| as % of the bounding-box diagonal of the evaluated
  target vertices, and which vertex it is.

Regions (:func:`face_regions`) follow the MPEG-4 face frame the cloning core uses: the face looks
along +Z, +Y is up. A region is a polygon in the xy plane through feature points, grown by a
margin, and cut in depth so that nothing far behind the polygon's points (the back of a head,
teeth, a mouth socket) counts:

* ``lips``: the outer lip contour, FDPs 8.1-8.10 (those present; 8.1-8.4 required), ordered by
  angle around their centroid; margin 0.15 x mouth width |8.3 - 8.4|; vertices no deeper than
  0.5 x mouth width behind the rearmost of those points.
* ``eyelid_left`` / ``eyelid_right``: the eye's contour FDPs 3.1 3.3 3.7 3.9 3.11 3.13 (left) and
  3.2 3.4 3.8 3.10 3.12 3.14 (right), pupils excluded, those present (the corners and the upper
  and lower middle points required); margin 0.25 x eye width (corner to corner), depth 0.5 x eye
  width. The margin reaches the lid crease and the top of the cheek, where blinks and squints move.

A region is only formed when its required points are in ``landmarks``; a region is intersected with
``vertices`` (the evaluated set). Shapes are matched by name; names found on one side only are
listed under ``missing`` and not scored.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .errors import AssetError
from .geometry import bounding_box_diagonal
from .io.atomic import atomic_write_bytes

FORMAT_VERSION = 1
MOVING_THRESHOLD = 1e-4
"""What moves: |d_ref| above this fraction of the target's bounding-box diagonal."""

LIP_FDPS = ("8.1", "8.2", "8.3", "8.4", "8.5", "8.6", "8.7", "8.8", "8.9", "8.10")
EYELID_FDPS = {
    "eyelid_left": ("3.1", "3.3", "3.7", "3.9", "3.11", "3.13"),
    "eyelid_right": ("3.2", "3.4", "3.8", "3.10", "3.12", "3.14"),
}
_REQUIRED = {
    "lips": ("8.1", "8.2", "8.3", "8.4"),
    "eyelid_left": ("3.1", "3.3", "3.7", "3.11"),
    "eyelid_right": ("3.2", "3.4", "3.8", "3.12"),
}
_CORNERS = {"lips": ("8.3", "8.4"), "eyelid_left": ("3.7", "3.11"),
            "eyelid_right": ("3.8", "3.12")}
_MARGIN = {"lips": 0.15, "eyelid_left": 0.25, "eyelid_right": 0.25}
_DEPTH = 0.5


# --- regions --------------------------------------------------------------------------------

def _inside_polygon(xy: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(N,) bool: even-odd rule for points xy (N, 2) against a closed polygon (K, 2)."""
    inside = np.zeros(len(xy), dtype=bool)
    x, y = xy[:, 0], xy[:, 1]
    for (x0, y0), (x1, y1) in zip(polygon, np.roll(polygon, -1, axis=0)):
        crosses = (y0 > y) != (y1 > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            at = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= crosses & (x < at)
    return inside


def _distance_to_polygon(xy: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(N,) distance from each point to the polygon's edges."""
    best = np.full(len(xy), np.inf)
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        edge = b - a
        length2 = float(edge @ edge)
        t = np.zeros(len(xy)) if length2 == 0 else np.clip((xy - a) @ edge / length2, 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(xy - (a + t[:, None] * edge), axis=1))
    return best


def polygon_region(points: np.ndarray, corners: np.ndarray, margin: float,
                   depth: float) -> np.ndarray:
    """(N,) bool: points inside the xy polygon through ``corners`` (K, 3) (ordered by angle around
    their centroid), or within ``margin`` of it, and at most ``depth`` behind (-Z) its rearmost
    corner."""
    centre = corners[:, :2].mean(axis=0)
    order = np.argsort(np.arctan2(corners[:, 1] - centre[1], corners[:, 0] - centre[0]))
    polygon = corners[order, :2]
    xy = points[:, :2]
    near = _inside_polygon(xy, polygon) | (_distance_to_polygon(xy, polygon) <= margin)
    return near & (points[:, 2] >= corners[:, 2].min() - depth)


def face_regions(points: np.ndarray, landmarks: Mapping[str, int]) -> dict[str, np.ndarray]:
    """Region name -> (N,) bool mask of ``points`` (the target's neutral), for every region whose
    required feature points are in ``landmarks`` (FDP -> vertex index). Rules: module docstring."""
    points = np.asarray(points, dtype=np.float64)
    groups = {"lips": LIP_FDPS, **EYELID_FDPS}
    regions = {}
    for name, fdps in groups.items():
        if not all(f in landmarks for f in _REQUIRED[name]):
            continue
        corners = points[[landmarks[f] for f in fdps if f in landmarks]]
        a, b = (points[landmarks[f]] for f in _CORNERS[name])
        width = float(np.linalg.norm(a - b))
        regions[name] = polygon_region(points, corners, _MARGIN[name] * width, _DEPTH * width)
    return regions


# --- metrics --------------------------------------------------------------------------------

def _sums(neutral: np.ndarray, reference: np.ndarray, cloned: np.ndarray,
          threshold: float) -> dict:
    """Raw sums on one vertex subset, so that shapes and regions can be pooled exactly."""
    error = np.linalg.norm(reference - cloned, axis=1)
    motion = np.linalg.norm(reference, axis=1)
    moving = motion > threshold
    return {
        "error": float(error.sum()),
        "position": float(np.linalg.norm(neutral + reference, axis=1).sum()),
        "moving_error": float(error[moving].sum()),
        "moving_motion": float(motion[moving].sum()),
        "moving": int(moving.sum()),
        "max": float(error.max()) if len(error) else 0.0,
        "argmax": int(np.argmax(error)) if len(error) else -1,
    }


def _ratio(numerator: float, denominator: float) -> float | None:
    return None if denominator <= 0 else 100.0 * numerator / denominator


def _metrics(sums: dict, diagonal: float, indices: np.ndarray) -> dict:
    return {
        "eq11": _ratio(sums["error"], sums["position"]),
        "motion": _ratio(sums["moving_error"], sums["moving_motion"]) if sums["moving"] else None,
        "max_error": _ratio(sums["max"], diagonal),
        "worst_vertex": int(indices[sums["argmax"]]) if sums["argmax"] >= 0 else None,
        "moving_vertices": sums["moving"],
    }


def _pool(parts: Sequence[tuple[dict, np.ndarray]]) -> tuple[dict, np.ndarray]:
    """Sum the raw sums of several shapes; the worst vertex is the worst over all of them."""
    total = {k: 0.0 for k in ("error", "position", "moving_error", "moving_motion")}
    total["moving"] = 0
    best, where = -1.0, None
    for sums, indices in parts:
        for k in total:
            total[k] += sums[k]
        if sums["argmax"] >= 0 and sums["max"] > best:
            best, where = sums["max"], int(indices[sums["argmax"]])
    total["max"] = max(best, 0.0)
    total["argmax"] = 0 if where is not None else -1
    return total, np.array([where if where is not None else -1])


def _check(name: str, array, count: int, side: str) -> np.ndarray:
    array = np.asarray(array, dtype=np.float64)
    if array.shape != (count, 3):
        raise AssetError(f"{side} deltas of '{name}' must be ({count}, 3), got {array.shape}",
                         field=f"{side}.{name}")
    if not np.isfinite(array).all():
        raise AssetError(f"{side} deltas of '{name}' are not all finite", field=f"{side}.{name}")
    return array


def evaluate(neutral: np.ndarray, reference: Mapping[str, np.ndarray],
             cloned: Mapping[str, np.ndarray], landmarks: Mapping[str, int] | None = None, *,
             vertices: np.ndarray | None = None, moving_threshold: float = MOVING_THRESHOLD,
             regions: Mapping[str, np.ndarray] | None = None) -> dict:
    """Score cloned shapes against reference shapes on the same target.

    neutral : (M, 3) target rest points. reference, cloned : shape name -> (M, 3) deltas.
    landmarks : FDP -> vertex index of the target, for the lip and eyelid regions (optional).
    vertices : (M,) bool mask or index array of the vertices to score (default all); e.g. the
        skin, leaving out rigid parts such as eyeballs.
    moving_threshold : what moves, as a fraction of the bounding-box diagonal of the scored
        vertices.
    regions : name -> (M,) bool mask, instead of (or when there are no) landmarks.

    Returns a JSON-able dict: ``shapes`` (per name: eq11, motion, max_error in %, worst_vertex,
    moving_vertices, and ``regions`` with the same per region), ``overall`` (the same, pooled over
    shapes: the sums of all shapes divided, the max over all, moving_vertices counted once per
    shape; plus mean/median/worst motion over shapes), ``regions`` (vertex counts), ``missing``
    and the thresholds used. A percentage with nothing to divide by (no moving vertex) is None.
    """
    neutral = np.asarray(neutral, dtype=np.float64)
    if neutral.ndim != 2 or neutral.shape[1] != 3:
        raise AssetError(f"neutral must be (M, 3), got {neutral.shape}", field="neutral")
    count = len(neutral)
    if vertices is None:
        indices = np.arange(count)
    else:
        vertices = np.asarray(vertices)
        indices = np.flatnonzero(vertices) if vertices.dtype == bool else np.unique(vertices)
    if len(indices) == 0:
        raise AssetError("no vertex to evaluate", field="vertices")
    diagonal = bounding_box_diagonal(neutral[indices])
    threshold = moving_threshold * diagonal

    if regions is None:
        regions = face_regions(neutral, landmarks) if landmarks else {}
    evaluated = np.zeros(count, dtype=bool)
    evaluated[indices] = True
    region_indices = {name: np.flatnonzero(np.asarray(mask, dtype=bool) & evaluated)
                      for name, mask in regions.items()}
    region_indices = {name: idx for name, idx in region_indices.items() if len(idx)}

    names = [n for n in reference if n in cloned]
    shapes: dict[str, dict] = {}
    pooled: dict[str, list] = {"all": [], **{r: [] for r in region_indices}}
    for name in names:
        ref = _check(name, reference[name], count, "reference")
        out = _check(name, cloned[name], count, "cloned")
        sums = _sums(neutral[indices], ref[indices], out[indices], threshold)
        pooled["all"].append((sums, indices))
        entry = _metrics(sums, diagonal, indices)
        entry["regions"] = {}
        for region, idx in region_indices.items():
            region_sums = _sums(neutral[idx], ref[idx], out[idx], threshold)
            pooled[region].append((region_sums, idx))
            entry["regions"][region] = _metrics(region_sums, diagonal, idx)
        shapes[name] = entry

    def overall(parts):
        if not parts:
            return {"eq11": None, "motion": None, "max_error": None, "worst_vertex": None,
                    "moving_vertices": 0}
        total, where = _pool(parts)
        return _metrics(total, diagonal, where)

    summary = overall(pooled["all"])
    motions = {n: s["motion"] for n, s in shapes.items() if s["motion"] is not None}
    summary.update({
        "mean_motion": float(np.mean(list(motions.values()))) if motions else None,
        "median_motion": float(np.median(list(motions.values()))) if motions else None,
        "worst_motion_shape": max(motions, key=motions.get) if motions else None,
        "worst_max_error_shape": (max(shapes, key=lambda n: shapes[n]["max_error"] or 0.0)
                                  if shapes else None),
        "regions": {r: overall(pooled[r]) for r in region_indices},
    })
    return {
        "version": FORMAT_VERSION,
        "vertices": count,
        "evaluated_vertices": int(len(indices)),
        "bbox_diagonal": diagonal,
        "moving_threshold": {"relative": moving_threshold, "absolute": threshold},
        "regions": {r: int(len(idx)) for r, idx in region_indices.items()},
        "shapes_scored": len(names),
        "missing": {"in_cloned": [n for n in reference if n not in cloned],
                    "in_reference": [n for n in cloned if n not in reference]},
        "shapes": shapes,
        "overall": summary,
    }


def vertex_errors(reference: Mapping[str, np.ndarray], cloned: Mapping[str, np.ndarray],
                  reduce: str = "max") -> np.ndarray:
    """(M,) per-vertex error |d_ref - d| over the shapes both sides have: the max (default) or
    the mean over shapes. Same units as the deltas."""
    names = [n for n in reference if n in cloned]
    if not names:
        raise AssetError("no shape name is on both sides", field="shapes")
    stack = np.stack([np.linalg.norm(np.asarray(reference[n], dtype=np.float64)
                                     - np.asarray(cloned[n], dtype=np.float64), axis=1)
                      for n in names])
    if reduce == "max":
        return stack.max(axis=0)
    if reduce == "mean":
        return stack.mean(axis=0)
    raise AssetError(f"reduce must be 'max' or 'mean', got {reduce!r}", field="reduce")


# --- presentation ---------------------------------------------------------------------------

def _pct(value: float | None, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if value != 0 and abs(value) < 10 ** -digits:
        return f"{value:.1e}"
    return f"{value:.{digits}f}"


def format_rows(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    """A plain-text table with right-aligned columns (the first column left-aligned)."""
    widths = [max(len(str(h)), *(len(str(r[k])) for r in rows)) if rows else len(str(h))
              for k, h in enumerate(headers)]

    def line(cells):
        return "  ".join(str(c).ljust(w) if k == 0 else str(c).rjust(w)
                         for k, (c, w) in enumerate(zip(cells, widths)))

    return "\n".join([line(headers), line(["-" * w for w in widths]), *(line(r) for r in rows)])


def format_table(result: dict, max_shapes: int | None = None, sort: str = "motion") -> str:
    """Human-readable table of an :func:`evaluate` result: one row per shape (worst first by
    ``sort``: "motion", "max_error", "eq11" or "name"; at most ``max_shapes``), then the overall
    row. Columns in %: eq. 11, motion error, max error (of the bbox diagonal), and the motion
    error per region."""
    regions = list(result["regions"])
    headers = ["shape", "eq11 %", "motion %", "max %", *(f"{r} motion %" for r in regions)]
    shapes = result["shapes"]
    if sort == "name":
        names = sorted(shapes)
    else:
        names = sorted(shapes, key=lambda n: -(shapes[n][sort] if shapes[n][sort] is not None
                                               else -1.0))
    shown = names if max_shapes is None else names[:max_shapes]

    def row(name, m):
        return [name, _pct(m["eq11"], 4), _pct(m["motion"]), _pct(m["max_error"]),
                *(_pct(m["regions"][r]["motion"]) if r in m["regions"] else "-" for r in regions)]

    rows = [row(n, shapes[n]) for n in shown]
    if len(shown) < len(names):
        rows.append([f"... {len(names) - len(shown)} more", *[""] * (len(headers) - 1)])
    rows.append(row("overall (pooled)", result["overall"]))
    text = format_rows(headers, rows)
    notes = []
    missing = result["missing"]
    if missing["in_cloned"]:
        notes.append("not cloned: " + ", ".join(missing["in_cloned"]))
    if missing["in_reference"]:
        notes.append("no reference: " + ", ".join(missing["in_reference"]))
    counts = ", ".join(f"{r} {n}" for r, n in result["regions"].items())
    notes.append(f"{result['evaluated_vertices']} of {result['vertices']} vertices scored"
                 + (f" (regions: {counts})" if counts else "")
                 + f"; moving: |d_ref| > {result['moving_threshold']['absolute']:.3g}")
    return text + "\n" + "\n".join(notes)


def plot_vertex_errors(points: np.ndarray, triangles: np.ndarray, errors: np.ndarray,
                       path: str | Path, *, scale: float | None = None,
                       title: str = "per-vertex error") -> Path:
    """Write a PNG of ``errors`` (M,) on the mesh, seen from the front (+Z) and the side (+X),
    with a colour bar in % of ``scale`` (default: the bounding-box diagonal of ``points``).

    Needs matplotlib (``pip install 'fmc-pipeline[preview]'``: not a dependency of the package)."""
    try:  # a Figure with its own Agg canvas: no pyplot, no global backend switch
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import PolyCollection
        from matplotlib.figure import Figure
    except ImportError:  # pragma: no cover - depends on the environment
        raise AssetError("plotting needs matplotlib",
                         hint="pip install 'fmc-pipeline[preview]'") from None
    points = np.asarray(points, dtype=np.float64)
    triangles = np.asarray(triangles, dtype=np.int64)
    scale = bounding_box_diagonal(points) if scale is None else scale
    values = 100.0 * np.asarray(errors, dtype=np.float64) / scale
    per_triangle = values[triangles].mean(axis=1)
    top = float(np.percentile(values, 99.5)) or 1.0
    figure = Figure(figsize=(10, 6))
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, 2, gridspec_kw={"width_ratios": [1, 0.8]})
    views = [((0, 1), 2, "front"), ((2, 1), 0, "side (+X)")]
    collection = None
    for axis, (plane, depth_axis, label) in zip(axes, views):
        corners = points[triangles][:, :, list(plane)]
        order = np.argsort(points[triangles][:, :, depth_axis].mean(axis=1))  # painter's order
        collection = PolyCollection(corners[order], array=per_triangle[order], cmap="inferno",
                                    edgecolors="face", linewidths=0.15)
        collection.set_clim(0.0, top)
        axis.add_collection(collection)
        axis.autoscale()
        axis.set_aspect("equal")
        axis.set_title(label)
        axis.axis("off")
    figure.colorbar(collection, ax=axes, label="error, % of the bounding-box diagonal "
                    f"(clipped at {top:.2g})", shrink=0.8)
    figure.suptitle(title)
    path = Path(path)
    png = io.BytesIO()
    figure.savefig(png, format="png", dpi=110)
    atomic_write_bytes(path, png.getvalue())
    return path


# ------------------------------------------------------------------------------------------
# Whole-avatar metrics: stretch per part, closure per opening


# The openings and the feature points at their contour mid-points (upper, lower).
OPENINGS = {"eye_left": ("3.1", "3.3"), "eye_right": ("3.2", "3.4"), "mouth": ("2.2", "2.3")}


def edges_of(triangles: np.ndarray) -> np.ndarray:
    """(E, 2) unique undirected edges of a triangle list."""
    pairs = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(pairs, axis=1), axis=0)


def stretch(points: np.ndarray, edges: np.ndarray, deltas: np.ndarray,
            parts: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Per part, the worst ratio of an edge's length in the shape to its neutral length (edges
    with both ends in the part): 1 for a part that only moves rigidly, large where a surface
    tears into curtains."""
    neutral = np.linalg.norm(points[edges[:, 0]] - points[edges[:, 1]], axis=1)
    moved = points + deltas
    shaped = np.linalg.norm(moved[edges[:, 0]] - moved[edges[:, 1]], axis=1)
    ratio = np.where(neutral > 0, shaped / np.where(neutral > 0, neutral, 1.0), 1.0)
    out = {}
    for name, vertices in parts.items():
        inside = np.zeros(len(points), dtype=bool)
        inside[vertices] = True
        chosen = inside[edges].all(axis=1)
        out[name] = float(ratio[chosen].max()) if chosen.any() else 1.0
    return out


# An opening whose neutral gap is below this fraction of its width is shut at rest (ICT's lips
# touch): its closure is the gap as a fraction of the width instead (cloning/contact.py).
SHUT_AT_REST = 0.05


def opening_width(points: np.ndarray, landmarks: Mapping[str, int], name: str) -> float | None:
    """Corner to corner of an opening, or None without its corner FDPs."""
    from .cloning.contours import OPENINGS as CONTOURS

    a, b = CONTOURS[name]["corners"]
    if a not in landmarks or b not in landmarks:
        return None
    return float(np.linalg.norm(points[landmarks[a]] - points[landmarks[b]]))


def _shut_direction(points: np.ndarray, landmarks: Mapping[str, int], name: str,
                    gap: np.ndarray) -> np.ndarray:
    """Unit direction a shut-at-rest opening's gap is measured along: for the mouth the normal
    of its plane (towards the eyes, as cloning/interior.py's mouth frame), since the lips' own
    rest gap points anywhere; else the rest gap's direction."""
    from .cloning.interior import mouth_frame

    needed = ("2.2", "2.3", "8.3", "8.4", "3.1", "3.2", "3.3", "3.4")
    if name == "mouth" and all(f in landmarks for f in needed):
        return mouth_frame(points, dict(landmarks), 1.0).up
    return gap / np.linalg.norm(gap)


def shut_openings(points: np.ndarray, landmarks: Mapping[str, int]) -> dict[str, np.ndarray]:
    """Openings shut at rest (neutral gap below ``SHUT_AT_REST`` of the width) -> the unit
    direction their gap is measured along."""
    out = {}
    for name, (upper, lower) in OPENINGS.items():
        if upper not in landmarks or lower not in landmarks:
            continue
        gap = points[landmarks[upper]] - points[landmarks[lower]]
        width = opening_width(points, landmarks, name)
        if width is not None and 0 < np.linalg.norm(gap) < SHUT_AT_REST * width:
            out[name] = _shut_direction(points, landmarks, name, gap)
    return out


def largest_openings(points: np.ndarray, shapes: Mapping[str, np.ndarray],
                     landmarks: Mapping[str, int],
                     names: Sequence[str] | None = None) -> dict[str, float]:
    """Per opening shut at rest (or per one of ``names``: the source's shut openings, so that
    a target whose remesh leaves its lips a little apart is measured the same way), the most
    any of ``shapes`` opens it beyond its rest gap (ICT's jawOpen for the lips): the length its
    closures are fractions of."""
    shut = shut_openings(points, landmarks)
    for name in names or ():
        if name not in shut and all(f in landmarks for f in OPENINGS[name]):
            a, b = (landmarks[f] for f in OPENINGS[name])
            gap = points[a] - points[b]
            if np.linalg.norm(gap) > 0:
                shut[name] = _shut_direction(points, landmarks, name, gap)
    out = {}
    for name, up in shut.items():
        if names is not None and name not in names:
            continue
        a, b = (landmarks[f] for f in OPENINGS[name])
        gaps = [float((d[a] - d[b]) @ up) for d in shapes.values()]
        if gaps and max(gaps) > 0:
            out[name] = max(gaps)
    return out


def closure(points: np.ndarray, deltas: np.ndarray, landmarks: Mapping[str, int],
            openings: Mapping[str, float] | None = None) -> dict[str, float]:
    """Per opening, the gap between its contour mid-points in the shape as a fraction of the
    neutral gap (1 = as open as at rest, 0 = closed, below 0 = crossed over): measured along the
    neutral gap's direction, so lids that meet read 0 even when they slide past each other.

    An opening shut at rest (neutral gap below ``SHUT_AT_REST`` of its corner-to-corner width:
    ICT's lips touch) has no gap to take a fraction of: its closure is how far the shape opens
    it beyond rest (along the mouth plane's normal) as a fraction of ``openings[name]``, the most
    the face's shapes open it (:func:`largest_openings`): 0 at rest, 1 for ICT's jawOpen, -0.26
    for jawOpen + mouthClose (ICT's lips press past each other); of the width when not given.
    An opening named in ``openings`` is measured so even where this face's own rest gap is
    wider (a remesh whose mid-points sit apart).
    """
    out = {}
    shut = shut_openings(points, landmarks)
    for name in openings or {}:
        if name not in shut and all(f in landmarks for f in OPENINGS[name]):
            gap = points[landmarks[OPENINGS[name][0]]] - points[landmarks[OPENINGS[name][1]]]
            if np.linalg.norm(gap) > 0:
                shut[name] = _shut_direction(points, landmarks, name, gap)
    for name, (upper, lower) in OPENINGS.items():
        if upper not in landmarks or lower not in landmarks:
            continue
        a, b = landmarks[upper], landmarks[lower]
        gap = points[a] - points[b]
        length = float(np.linalg.norm(gap))
        if length == 0:
            continue
        moved = (points[a] + deltas[a]) - (points[b] + deltas[b])
        if name in shut:
            scale = (openings or {}).get(name) or opening_width(points, landmarks, name)
            out[name] = float((moved - gap) @ shut[name] / scale)
        else:
            out[name] = float(moved @ gap / length ** 2)
    return out


def avatar_scores(points: np.ndarray, triangles: np.ndarray, groups: Mapping[str, np.ndarray],
                  reference: Mapping[str, np.ndarray], cloned: Mapping[str, np.ndarray],
                  landmarks: Mapping[str, int]) -> dict:
    """Per shape scored on both sides: worst edge stretch per part (the mesh's groups, or the
    whole mesh) and closure per opening, the clone beside the reference."""
    edges = edges_of(triangles)
    parts = dict(groups) or {"mesh": np.arange(len(points))}
    shapes = [name for name in reference if name in cloned]
    opened = {side: largest_openings(points, {n: deltas[n] for n in shapes}, landmarks)
              for side, deltas in (("clone", cloned), ("reference", reference))}
    out = {}
    for name in reference:
        if name not in cloned:
            continue
        out[name] = {"stretch": stretch(points, edges, cloned[name], parts),
                     "stretch_reference": stretch(points, edges, reference[name], parts),
                     "closure": closure(points, cloned[name], landmarks, opened["clone"]),
                     "closure_reference": closure(points, reference[name], landmarks,
                                                  opened["reference"])}
    return out
