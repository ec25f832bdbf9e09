"""MPEG-4 morph targets solved from the face's own artist-made rig (ARKit/FACS-like shapes).

``synthesize`` builds each FAP shape from a geodesic bump; a studio face usually has a rig whose
shapes carry real skin folds, jaw rotation and cheek bulge. Here every MPEG-4 shape is a small
combination of the rig's shapes instead (docs/decisions/010-rig-solved-faps.md):

* **Targets at the feature points.** The synthesized shape of a FAP defines what it does at the
  feature points: its own point moves by the amplitude (in the face's FAPU) along table A's
  direction; the points that ride with it by the project's convention (the chin and lower lip on
  the jaw) move as the bump moves them; every other point stays. Only the *controlled* points
  count: feature points some low-level FAP moves (the ones a FAP stream sets). A viseme or an
  expression targets the sum of its recipe's FAP targets (value / amplitude each).
* **Sparse bounded least squares over the rig.** Forward selection adds, one at a time, the rig
  shape that lowers the weighted misfit most (own point weighted :data:`OWN_WEIGHT`), re-solving
  the weights with ``scipy.optimize.lsq_linear`` inside the rig's range [0, 1], and stops at
  :data:`MAX_SHAPES` or when a shape gains less than :data:`MIN_GAIN` of the misfit: one FAP
  uses few shapes, so it keeps the rig's smoothness instead of a tug of war between many.
* **Bump corrections where the rig cannot separate points.** ARKit shapes move inner and outer
  lip together; MPEG-4 moves them by separate FAPs. What is left beyond the tolerance
  (:data:`OWN_TOLERANCE`, :data:`OTHER_TOLERANCE` of the amplitude) is removed with the
  synthesized bumps of the points concerned (least squares over the bump shapes), the smallest
  correction that meets the tolerance. A FAP whose point the rig cannot move its way at all
  (less than :data:`FALLBACK_REACH` of the amplitude), or whose corrections would outweigh the
  rig's part (:data:`MAX_BUMP_SHARE`), is today's bump, said per FAP.

The result is a table ``{shape name: {rig shape or "bump:<shape>": weight}}`` that a TD can read
and edit (:func:`read_fap_table`), and the shapes it defines (:func:`apply_table`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse
from scipy.optimize import lsq_linear

from ..errors import AssetError, ConfigError
from ..model import BlendShape
from .expressions import EXPRESSION_RECIPES, VISEME_RECIPES
from .faps import FAPS
from .fapu import Fapu, compute_fapu
from .synthesize import _DIRECTIONS, expression_shape_name, synthesize, viseme_shape_name

BUMP_PREFIX = "bump:"     # table key naming a synthesized shape instead of a rig shape
OWN_WEIGHT = 10.0         # the FAP's own point counts this much more than any other point
MAX_SHAPES = 4            # at most this many rig shapes per low-level FAP shape
MAX_SHAPES_COMBINED = 8   # ... per viseme or expression (they move the whole face)
MIN_GAIN = 0.02           # a shape joins only if it removes this share of the misfit
RIG_RANGE = (0.0, 1.0)    # ARKit/FACS weights
OWN_TOLERANCE = 0.02      # own point within 2 % of the amplitude after correction
OTHER_TOLERANCE = 0.10    # other controlled points within 10 % of it
FALLBACK_REACH = 0.5      # the rig moves the own point less than half the amplitude: bump
# A FAP whose bump corrections outweigh its rig part (|bump part| / |shape| above this) is the
# bump alone: the rig's motion between the feature points would be left uncorrected there, and
# a stream summing such FAPs shows it (mouth corners pulled into points, a creased chin).
MAX_BUMP_SHARE = 0.5
MOVING = 1e-3             # roughness counts vertices moving more than this share of the maximum
TABLE_VERSION = 1
EYE_TURNS = (23, 24, 25, 26)  # yaw/pitch of the eyeballs: rows that must stay 0


# ----------------------------------------------------------------------------- measures


def graph_laplacian(triangles: np.ndarray, vertex_count: int) -> scipy.sparse.csr_matrix:
    """Uniform graph Laplacian ``L = I - D^-1 A`` of the triangle edges: ``(L d)_i`` is a
    vertex's displacement minus the mean of its neighbours'."""
    tri = np.asarray(triangles, dtype=np.int64)
    edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    edges = np.concatenate([edges, edges[:, ::-1]])
    adjacency = scipy.sparse.coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])),
                                        shape=(vertex_count, vertex_count)).tocsr()
    adjacency.data[:] = 1.0
    degree = np.asarray(adjacency.sum(axis=1)).ravel()
    inverse = scipy.sparse.diags(1.0 / np.maximum(degree, 1.0))
    return (scipy.sparse.identity(vertex_count, format="csr") - inverse @ adjacency).tocsr()


def roughness(deltas: np.ndarray, laplacian: scipy.sparse.csr_matrix) -> float:
    """``|L d| / |d|`` over the vertices moving more than :data:`MOVING` of the largest motion:
    0 for a translation, larger the more the field creases (bump open_jaw on ICT 0.060, ICT's
    sculpted jawOpen 0.016). nan for a shape that does not move."""
    deltas = np.asarray(deltas, dtype=np.float64)
    motion = np.linalg.norm(deltas, axis=1)
    if not motion.max(initial=0.0) > 0:
        return math.nan
    moving = motion > MOVING * motion.max()
    return float(np.linalg.norm((laplacian @ deltas)[moving]) / np.linalg.norm(deltas[moving]))


# ----------------------------------------------------------------------------- solver


def sparse_bounded_fit(matrix: np.ndarray, target: np.ndarray, row_weights: np.ndarray, *,
                       bounds: tuple[float, float] = RIG_RANGE, max_shapes: int = MAX_SHAPES,
                       min_gain: float = MIN_GAIN,
                       groups: Sequence[Sequence[int]] | None = None) -> np.ndarray:
    """Weights w in ``bounds`` with few non-zeros minimising ``|W (matrix w - target)|``.

    matrix : (R, K) float, column k = what shape k does to the R measured coordinates.
    target : (R,) float; row_weights : (R,) float >= 0.
    groups : candidate sets of columns that may join together (default: each column alone;
        :func:`mirror_groups` adds left/right pairs, so a symmetric target takes both sides).
    Forward selection: each round adds the candidate whose joint bounded fit lowers the misfit
    most, while it lowers it by at least ``min_gain`` of the misfit at w = 0 and the columns
    stay within ``max_shapes``.
    """
    a = np.asarray(matrix, dtype=np.float64) * row_weights[:, None]
    b = np.asarray(target, dtype=np.float64) * row_weights
    weights = np.zeros(a.shape[1])
    start = float(b @ b)
    if start == 0.0:
        return weights
    candidates = [tuple(g) for g in (groups or [[k] for k in range(a.shape[1])])]
    candidates = [g for g in candidates if any(np.any(a[:, k]) for k in g)]
    chosen: list[int] = []
    cost = start
    while True:
        best = None
        for group in candidates:
            columns = chosen + [k for k in group if k not in chosen]
            if len(columns) == len(chosen) or len(columns) > max_shapes:
                continue
            fit = lsq_linear(a[:, columns], b, bounds=bounds, method="bvls")
            trial = float(np.sum((a[:, columns] @ fit.x - b) ** 2))
            if best is None or trial < best[0]:
                best = (trial, columns, fit.x)
        if best is None or cost - best[0] < min_gain * start:
            break
        cost, chosen, x = best
        weights[:] = 0.0
        weights[chosen] = x
    weights[np.abs(weights) < 1e-6] = 0.0
    return weights


_SIDES = (("_L", "_R"), ("Left", "Right"), ("_l", "_r"), (".L", ".R"))


def mirror_groups(names: Sequence[str]) -> list[list[int]]:
    """Each shape alone, and each left/right pair of the rig's names (``browDown_L`` +
    ``browDown_R``, ``eyeBlinkLeft`` + ``eyeBlinkRight``) together."""
    index = {name: k for k, name in enumerate(names)}
    groups = [[k] for k in range(len(names))]
    for name, k in index.items():
        for left, right in _SIDES:
            if name.endswith(left) and name[:-len(left)] + right in index:
                groups.append([k, index[name[:-len(left)] + right]])
    return groups


@dataclass(frozen=True)
class _Target:
    """What one MPEG-4 shape must do to the FAP coordinates (one row per low-level FAP)."""

    name: str
    motion: np.ndarray          # (R,) target motion of each FAP's point along its direction
    scale: float                # amplitude (scene units) the errors are measured against
    own: int | None             # row of the FAP itself (None for visemes/expressions)


@dataclass
class RigSolve:
    """Solved MPEG-4 shapes and how they were made.

    shapes : the MPEG-4 shapes (low-level in FAP order, visemes, expressions), metadata as
        ``synthesize`` gives them plus ``{"made": "rig" | "rig+bump" | "bump" | "table"}``.
    table : shape name -> {rig shape | "bump:<shape>": weight}, the recipe of every shape.
    report : per shape the measures of :func:`measure` and how it was made; ``rig`` the
        roughness of the rig's own shapes.
    warnings : one line each (synthesize's, and every FAP that fell back to its bump).
    """

    shapes: list[BlendShape]
    table: dict[str, dict[str, float]]
    report: dict
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class FapCoordinates:
    """The FAP coordinates of a face: for each low-level FAP with a shape, its feature point's
    vertex and table A's direction. A displacement field read there is what a FAP encoder
    would read as FAP values; motion no FAP describes (a lip point's depth where no FAP moves
    it in depth) is not a FAP quantity and is left to the rig."""

    numbers: tuple[int, ...]
    vertices: np.ndarray        # (R,) int
    directions: np.ndarray      # (R, 3) unit vectors

    def read(self, deltas: np.ndarray) -> np.ndarray:
        """(R,) motion of each FAP's point along its direction."""
        return np.einsum("ij,ij->i", np.asarray(deltas)[self.vertices], self.directions)

    def label(self, row: int) -> str:
        return FAPS[self.numbers[row]].name


def fap_coordinates(landmarks: Mapping[str, int], numbers) -> FapCoordinates:
    """:class:`FapCoordinates` for the FAPs ``numbers`` (those with a shape on the face)."""
    numbers = tuple(sorted(numbers))
    vertices = np.array([landmarks[FAPS[n].feature_points[0]] for n in numbers], dtype=np.int64)
    directions = np.array([_DIRECTIONS[FAPS[n].positive_direction] for n in numbers],
                          dtype=np.float64).reshape(-1, 3)
    return FapCoordinates(numbers, vertices, directions)


def _targets(bumps: Sequence[BlendShape], coordinates: FapCoordinates,
             fapu: Fapu) -> dict[str, _Target]:
    low = {s.metadata["fap"]: s for s in bumps if "fap" in s.metadata}
    read = {n: coordinates.read(s.deltas) for n, s in low.items()}
    out: dict[str, _Target] = {}
    for number, shape in low.items():
        size = shape.metadata["amplitude"] * fapu.unit(FAPS[number].unit)
        out[shape.name] = _Target(shape.name, read[number], size,
                                  coordinates.numbers.index(number))
    for recipes, namer in ((VISEME_RECIPES, viseme_shape_name),
                           (EXPRESSION_RECIPES, expression_shape_name)):
        for code, recipe in recipes.items():
            motion = np.zeros(len(coordinates.numbers))
            for number, value in recipe.items():
                if number in low:
                    motion += value / low[number].metadata["amplitude"] * read[number]
            out[namer(code)] = _Target(namer(code), motion, float(np.abs(motion).max()), None)
    return out


def _tolerated_excess(residual: np.ndarray, target: _Target) -> np.ndarray:
    """The part of each row's residual beyond its tolerance (the smallest correction)."""
    limit = np.full(len(residual), OTHER_TOLERANCE * target.scale)
    if target.own is not None:
        limit[target.own] = OWN_TOLERANCE * target.scale
    return np.sign(residual) * np.clip(np.abs(residual) - limit, 0.0, None)


def _solve_one(target: _Target, rig_matrix: np.ndarray, rig_names: list[str],
               bump_matrix: np.ndarray, bump_names: list[str],
               groups: list[list[int]], held: np.ndarray) -> tuple[dict[str, float], str]:
    """Table entry and how it was made ("rig", "rig+bump", "bump") for one target."""
    scale = target.scale
    if not scale > 0:
        return {}, "rig"
    row_weights = np.ones(len(target.motion))
    row_weights[held] = OWN_WEIGHT  # the eyeball turns stay 0 as firmly as the own point moves
    if target.own is not None:
        row_weights[target.own] = OWN_WEIGHT
    weights = sparse_bounded_fit(rig_matrix / scale, target.motion / scale, row_weights,
                                 groups=groups, max_shapes=MAX_SHAPES if target.own is not None
                                 else MAX_SHAPES_COMBINED)
    got = rig_matrix @ weights
    if target.own is not None and got[target.own] / scale < FALLBACK_REACH:
        return {BUMP_PREFIX + target.name: 1.0}, "bump"
    entry = {rig_names[k]: float(weights[k]) for k in np.flatnonzero(weights > 1e-4)}
    excess = _tolerated_excess(target.motion - got, target)
    if not np.any(excess):
        return entry, "rig"
    # Least squares over every bump (their FAP coordinates are nearly the identity: each moves
    # its own point, the jaw carries its riders), weighted like the fit; then again over the
    # bumps that matter (|c| > 1e-3), so the table lists only those.
    columns = row_weights[:, None] * bump_matrix / scale
    wanted = row_weights * excess / scale
    correction = np.linalg.lstsq(columns, wanted, rcond=1e-9)[0]
    keep = np.flatnonzero(np.abs(correction) > 1e-3)
    correction[:] = 0.0
    correction[keep] = np.linalg.lstsq(columns[:, keep], wanted, rcond=1e-9)[0]
    for k in keep:
        entry[BUMP_PREFIX + bump_names[k]] = float(correction[k])
    return entry, "rig+bump"


def solve_from_rig(points, triangles, landmarks: Mapping[str, int], rig: Sequence[BlendShape], *,
                   skin_mask=None, amplitudes: Mapping[int, float] | None = None,
                   table: Mapping[str, Mapping[str, float]] | None = None) -> RigSolve:
    """MPEG-4 shapes of a neutral face from its rig ``rig`` (module docstring).

    points, triangles, landmarks, skin_mask, amplitudes : as for ``synthesize``.
    rig : the face's own blendshapes (deltas on the same vertices).
    table : shape name -> {rig shape | "bump:<shape>": weight} entries that replace the solved
        ones (a hand-edited table); the other shapes are solved.
    """
    bumps, warnings = synthesize(points, triangles, landmarks, skin_mask=skin_mask,
                                 amplitudes=amplitudes)
    points = np.asarray(points, dtype=np.float64)
    n = len(points)
    rig = [s for s in rig if s.deltas.shape == (n, 3)]
    fapu, _ = compute_fapu({k: points[v] for k, v in landmarks.items()})
    low = {s.metadata["fap"]: s for s in bumps if "fap" in s.metadata}
    # The eyeball rotations (23-26) are transforms, never shapes: their rows (the pupils'
    # motion) target 0, so a lid FAP does not borrow a rig's eye-look shape and turn the eye.
    coordinates = fap_coordinates(landmarks, [*low, *(n for n in EYE_TURNS
                                                      if FAPS[n].feature_points[0] in landmarks)])
    targets = _targets(bumps, coordinates, fapu)
    rig_names = [s.name for s in rig]
    rig_matrix = np.stack([coordinates.read(s.deltas) for s in rig], axis=1) if rig else \
        np.zeros((len(coordinates.numbers), 0))
    bump_names = [low[k].name for k in sorted(low)]
    bump_matrix = np.stack([coordinates.read(low[k].deltas) for k in sorted(low)], axis=1)

    groups = mirror_groups(rig_names)
    held = np.array([n in EYE_TURNS for n in coordinates.numbers], dtype=bool)
    given = dict(table or {})
    solved: dict[str, dict[str, float]] = {}
    made: dict[str, str] = {}
    for shape in bumps:
        if shape.name in given:
            solved[shape.name] = {k: float(v) for k, v in given[shape.name].items()}
            made[shape.name] = "table"
        elif not rig:
            solved[shape.name], made[shape.name] = {BUMP_PREFIX + shape.name: 1.0}, "bump"
        else:
            solved[shape.name], made[shape.name] = _solve_one(
                targets[shape.name], rig_matrix, rig_names, bump_matrix, bump_names, groups,
                held)
    by_bump = {s.name: s for s in bumps}
    shapes = apply_table(solved, bumps, rig)
    undone = []
    for shape in shapes:
        if made[shape.name] == "rig+bump" and "fap" in shape.metadata and \
                _bump_share(shape.deltas, solved[shape.name], by_bump) > MAX_BUMP_SHARE:
            undone.append(shape.name)
            solved[shape.name], made[shape.name] = {BUMP_PREFIX + shape.name: 1.0}, "bump"
    if undone:
        shapes = apply_table(solved, bumps, rig)
    shapes = [BlendShape(s.name, s.deltas, {**s.metadata, "made": made[s.name]}) for s in shapes]
    fallbacks = [name for name, how in made.items() if how == "bump" and rig
                 and name not in undone]
    if fallbacks:
        warnings.append(f"from the rig: no rig shape moves the feature point of "
                        f"{', '.join(fallbacks)} its way; synthesized bumps used")
    if undone:
        warnings.append(f"from the rig: the corrections would outweigh the rig's shapes in "
                        f"{', '.join(undone)} (bump share > {MAX_BUMP_SHARE}); synthesized "
                        f"bumps used")
    laplacian = graph_laplacian(np.asarray(triangles), n)
    report = {
        "shapes": {s.name: {"made": made[s.name], "weights": solved[s.name],
                            **measure(s.deltas, targets[s.name], coordinates, fapu, laplacian),
                            "bump_share": _bump_share(s.deltas, solved[s.name], by_bump)}
                   for s in shapes},
        "rig": {s.name: round(roughness(s.deltas, laplacian), 5) for s in rig},
    }
    return RigSolve(shapes, solved, report, warnings)


def _bump_share(deltas, entry, bumps) -> float:
    """|synthesized part| / |shape| (Frobenius): how much of the shape the bumps make."""
    part = np.zeros_like(deltas)
    for key, weight in entry.items():
        if key.startswith(BUMP_PREFIX):
            part += weight * bumps[key[len(BUMP_PREFIX):]].deltas
    total = np.linalg.norm(deltas)
    return round(float(np.linalg.norm(part) / total), 4) if total > 0 else 0.0


def apply_table(table: Mapping[str, Mapping[str, float]], bumps: Sequence[BlendShape],
                rig: Sequence[BlendShape]) -> list[BlendShape]:
    """The MPEG-4 shapes a table defines: each ``Σ weight × shape`` over rig shapes and
    ``bump:<name>`` synthesized shapes; metadata (FAP number, amplitude) from the bumps."""
    by_rig = {s.name: s for s in rig}
    by_bump = {s.name: s for s in bumps}
    out = []
    for shape in bumps:
        entry = table.get(shape.name, {BUMP_PREFIX + shape.name: 1.0})
        deltas = np.zeros_like(shape.deltas)
        for key, weight in entry.items():
            source = by_bump.get(key[len(BUMP_PREFIX):]) if key.startswith(BUMP_PREFIX) \
                else by_rig.get(key)
            if source is None:
                kind = "synthesized shape" if key.startswith(BUMP_PREFIX) else "rig shape"
                raise AssetError(f"{shape.name}: no {kind} {key!r} on this face",
                                 field="fap_table")
            deltas += float(weight) * source.deltas
        out.append(BlendShape(shape.name, deltas, dict(shape.metadata)))
    return out


def measure(deltas: np.ndarray, target: _Target, coordinates: FapCoordinates, fapu: Fapu,
            laplacian) -> dict:
    """Per shape: the FAP's own point's motion along table A's direction against the amplitude
    (FAPU units), the largest deviation of any other FAP coordinate from its target (% of the
    amplitude: motion the shape leaks into other FAPs), and the roughness. Visemes and
    expressions: the largest deviation over all FAP coordinates (% of the recipe's largest)."""
    got = coordinates.read(deltas)
    error = np.abs(got - target.motion) / target.scale * 100.0 if target.scale > 0 \
        else np.zeros(len(got))
    out: dict = {"roughness": round(roughness(deltas, laplacian), 5)}
    if target.own is not None:
        unit = fapu.unit(FAPS[coordinates.numbers[target.own]].unit)
        out["amplitude"] = round(target.scale / unit, 3)
        out["point_motion"] = round(float(got[target.own]) / unit, 3)
        out["point_error_pct"] = round(float(error[target.own]), 3)
        error = error.copy()
        error[target.own] = 0.0
    worst = int(np.argmax(error))
    out["other_max_pct"] = round(float(error[worst]), 3)
    out["other_worst"] = coordinates.label(worst)
    return out


# ----------------------------------------------------------------------------- tables


def write_fap_table(path: Path, table: Mapping[str, Mapping[str, float]], *,
                    rig_source: str = "") -> str:
    """The table as JSON text (written by the caller atomically): version, the rig it was
    solved on, and shape -> {rig shape | bump:<shape>: weight}, weights rounded to 1e-4."""
    body = {"version": TABLE_VERSION, "rig": rig_source,
            "shapes": {name: {k: round(v, 4) for k, v in entry.items()}
                       for name, entry in table.items()}}
    return json.dumps(body, indent=1) + "\n"


def parse_fap_table(data, source: str) -> dict[str, dict[str, float]]:
    """A hand-edited table (the JSON :func:`write_fap_table` writes, or the same as YAML),
    checked: version 1, every entry a mapping of names to finite numbers, every shape name an
    MPEG-4 shape."""
    known = {f.name for f in FAPS.values()} | {viseme_shape_name(c) for c in VISEME_RECIPES} \
        | {expression_shape_name(c) for c in EXPRESSION_RECIPES}
    if not isinstance(data, dict) or data.get("version") != TABLE_VERSION \
            or not isinstance(data.get("shapes"), dict):
        raise ConfigError(f"a FAP table is {{version: {TABLE_VERSION}, shapes: {{shape: "
                          f"{{rig shape: weight}}}}}}", file=source, field="shapes")
    out: dict[str, dict[str, float]] = {}
    for name, entry in data["shapes"].items():
        where = f"shapes.{name}"
        if name not in known:
            raise ConfigError("not an MPEG-4 shape name (a FAP name, viseme_<label> or "
                              "expression_<name>)", file=source, field=where)
        if not isinstance(entry, dict):
            raise ConfigError("must map shape names to weights", file=source, field=where)
        clean: dict[str, float] = {}
        for key, value in entry.items():
            if not isinstance(key, str) or isinstance(value, bool) \
                    or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ConfigError(f"{key!r}: the weight must be a finite number, got {value!r}",
                                  file=source, field=where)
            clean[key] = float(value)
        out[name] = clean
    return out


PRESET_PREFIX = "preset:"
PRESETS = {"ict-arkit": "ict-arkit.fap-table.json"}  # name -> file in mpeg4/presets/
_TABLE_LIMIT = 4 << 20  # bytes: a table of 76 shapes is about 10 kB


def load_fap_table(spec: str | Path) -> dict[str, dict[str, float]]:
    """A table from a .json/.yaml/.yml file, or a preset shipped with the package
    (``preset:ict-arkit``: solved on ICT FaceKit's 53 ARKit-named shapes)."""
    text_spec = str(spec)
    if text_spec.startswith(PRESET_PREFIX):
        from importlib.resources import files

        name = text_spec[len(PRESET_PREFIX):]
        if name not in PRESETS:
            raise ConfigError(f"no preset {name!r} (presets: {', '.join(sorted(PRESETS))})",
                              file=text_spec, field="fap_table")
        resource = files(__package__).joinpath("presets", PRESETS[name])
        return parse_fap_table(json.loads(resource.read_text(encoding="utf-8")), text_spec)
    path = Path(spec)
    try:
        size = path.stat().st_size
        if size > _TABLE_LIMIT:
            raise ConfigError(f"is {size} bytes; a FAP table is at most {_TABLE_LIMIT}",
                              file=str(path), field="fap_table")
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"cannot read the FAP table: {error}", file=str(path),
                          field="fap_table") from None
    # The same budgets as a config (nesting, YAML alias nodes, digits): a table is user input.
    from .. import budgets
    from ..config import parse_yaml

    if path.suffix.lower() in (".yaml", ".yml"):
        data = parse_yaml(text, str(path))
    else:
        data = budgets.load_json(text, file=str(path), field="fap_table", error=ConfigError)
    return parse_fap_table(data, str(path))
