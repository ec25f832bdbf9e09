"""FAPUs: the face-relative units FAP values count, measured on a neutral face (section C).

A FAP value v moves its point by ``v * FAPU``, with ``FAPU = X0 / 1024`` for the five distances and
``AU = 1e-5 rad`` for angles, so FAP amplitudes transfer between faces of any size.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import LandmarkError
from .faps import UNITS
from .fdps import standard_order

AU = 1e-5  # rad; angles are not divided by 1024 (section C, ✔✔)
_DIVISOR = 1024.0
_DEGENERATE = 1e-9  # a FAPU below this fraction of the measured points' extent counts as zero
_MAX_TILT = 0.9  # |dx| / |d| below this: the pair is not horizontal, the frame may be wrong

Position = Callable[[str], np.ndarray] | Mapping[str, np.ndarray]


@dataclass(frozen=True)
class Fapu:
    """The five neutral-face distances X0 (scene units); properties give one unit, X0/1024."""

    irisd0: float
    es0: float
    ens0: float
    mns0: float
    mw0: float

    def __post_init__(self):
        for name, value in asdict(self).items():
            try:
                number = float(value)
            except (TypeError, ValueError):
                number = math.nan
            if not (math.isfinite(number) and number > 0):
                raise LandmarkError(f"FAPU {name.upper()} must be a positive finite distance, "
                                    f"got {value!r}")
            object.__setattr__(self, name, number)

    irisd = property(lambda self: self.irisd0 / _DIVISOR, doc="iris diameter unit")
    es = property(lambda self: self.es0 / _DIVISOR, doc="eye separation unit")
    ens = property(lambda self: self.ens0 / _DIVISOR, doc="eye-nose separation unit")
    mns = property(lambda self: self.mns0 / _DIVISOR, doc="mouth-nose separation unit")
    mw = property(lambda self: self.mw0 / _DIVISOR, doc="mouth width unit")
    au = property(lambda self: AU, doc="angle unit, 1e-5 rad")

    def unit(self, name: str) -> float:
        """Size of one unit named as in ``Fap.unit`` ("IRISD", "ES", "ENS", "MNS", "MW", "AU")."""
        if name not in UNITS:
            raise KeyError(f"unknown FAPU {name!r} (known: {', '.join(UNITS)})")
        return getattr(self, name.lower())

    def to_dict(self) -> dict[str, float]:
        """Raw X0 distances and unit sizes, for JSON reports."""
        out = asdict(self)
        out.update(irisd=self.irisd, es=self.es, ens=self.ens, mns=self.mns, mw=self.mw, au=AU)
        return out


def _getter(position: Position) -> Callable[[str], np.ndarray | None]:
    """Uniform lookup: None for an absent FDP (a callable signals absence with KeyError)."""
    def get(fdp: str) -> np.ndarray | None:
        if isinstance(position, Mapping):
            if fdp not in position:
                return None
            raw = position[fdp]
        else:
            try:
                raw = position(fdp)
            except KeyError:
                return None
        point = np.asarray(raw, dtype=np.float64).reshape(-1)
        if point.shape != (3,) or not np.isfinite(point).all():
            raise LandmarkError(f"FDP {fdp} position must be 3 finite numbers, got {raw!r}",
                                field=fdp)
        return point
    return get


def _dy(a, b):
    return abs(a[1] - b[1])


def _dx(a, b):
    return abs(a[0] - b[0])


# FAPU -> recipes in order of preference: (FDPs, formula, distance, why the fallback is used).
# Section C recommendation first; fallbacks for faces whose pupils (eyeball meshes) are unmarked.
_RECIPES = {
    "IRISD0": [(("3.1", "3.3"), "|3.1.y - 3.3.y|", _dy, None)],
    # vAcademia measures ES0 between the upper-eyelid centres 3.1/3.2.
    "ES0": [(("3.5", "3.6"), "|3.5.x - 3.6.x|", _dx, None),
            (("3.1", "3.2"), "|3.1.x - 3.2.x|", _dx, "between the upper-eyelid centres")],
    # visage and vAcademia use the inner corner 3.11; the mean with 3.8 cancels a head roll.
    "ENS0": [(("3.5", "9.15"), "|3.5.y - 9.15.y|", _dy, None),
             (("3.11", "3.8", "9.15"), "|mean(3.11.y, 3.8.y) - 9.15.y|",
              lambda a, b, c: abs((a[1] + b[1]) / 2 - c[1]), "from the inner eye corners")],
    "MNS0": [(("9.15", "2.2"), "|9.15.y - 2.2.y|", _dy, None)],
    "MW0": [(("8.3", "8.4"), "|8.3.x - 8.4.x|", _dx, None)],
}


def compute_fapu(position: Position) -> tuple[Fapu, list[str]]:
    """Measure the FAPUs on a neutral face whose axes are MPEG-4's (+X face-left, +Y up, gaze +Z).

    Section C's recommendation: ES0 = |3.5.x - 3.6.x|, ENS0 = |3.5.y - 9.15.y|,
    MNS0 = |9.15.y - 2.2.y|, MW0 = |8.3.x - 8.4.x|, IRISD0 = |3.1.y - 3.3.y|. Pupils often sit on a
    separate eyeball mesh, so without 3.5/3.6: ES0 from the upper-eyelid centres 3.1/3.2 and ENS0
    from the mean height of the inner eye corners 3.11/3.8; in a true neutral face these coincide
    (eyelids tangent to the iris). ``position`` is a dict or a callable raising KeyError for an
    absent FDP. Returns the FAPUs and warnings: one per fallback used, and one per check of the
    MPEG-4 frame that fails (e.g. left and right swapped).
    """
    get = _getter(position)
    cache: dict[str, np.ndarray | None] = {}

    def p(fdp: str) -> np.ndarray | None:
        if fdp not in cache:
            cache[fdp] = get(fdp)
        return cache[fdp]

    warnings: list[str] = []
    missing: list[str] = []
    chosen: dict[str, tuple[tuple[str, ...], str, float]] = {}
    for name, recipes in _RECIPES.items():
        for fdps, formula, distance, note in recipes:
            points = [p(f) for f in fdps]
            if all(q is not None for q in points):
                chosen[name] = (fdps, formula, float(distance(*points)))
                if note:
                    absent = [f for f in recipes[0][0] if p(f) is None]
                    warnings.append(f"{name}: {' and '.join(absent)} missing, measured {note} "
                                    f"instead: {formula}")
                break
        else:
            options = " or ".join(" + ".join(fdps) for fdps, *_ in recipes)
            absent = standard_order(f for fdps, *_ in recipes for f in fdps if p(f) is None)
            missing.append(f"{name} needs {options} (missing {', '.join(absent)})")
    if missing:
        raise LandmarkError("cannot measure the FAPUs: " + "; ".join(missing), field="points")

    extent = float(np.ptp(np.array([q for q in cache.values() if q is not None]), axis=0).max())
    for name, (fdps, formula, value) in chosen.items():
        if not math.isfinite(value) or value <= _DEGENERATE * extent:
            raise LandmarkError(f"FAPU {name} = {formula} is {value:g}: FDPs {', '.join(fdps)} "
                                f"do not span it (wrong points, or the face is not upright in "
                                f"the MPEG-4 frame)", field="points")
    warnings.extend(_frame_warnings(p, chosen["ES0"][0], chosen["ENS0"][0]))
    fapu = Fapu(*(chosen[n][2] for n in ("IRISD0", "ES0", "ENS0", "MNS0", "MW0")))
    return fapu, warnings


def _frame_warnings(p, es_pair, ens_points) -> list[str]:
    """Checks of the axis convention (reference header): +X is the face's own left, +Y is up."""
    eye = ens_points[0] if len(ens_points) == 2 else "3.11/3.8"
    eye_y = np.mean([p(f)[1] for f in ens_points[:-1]])
    # (name expected greater, name expected smaller, its coordinate, the other's, axis label)
    checks = [(*es_pair, p(es_pair[0])[0], p(es_pair[1])[0], "x"),
              ("8.3", "8.4", p("8.3")[0], p("8.4")[0], "x"),
              ("3.1", "3.3", p("3.1")[1], p("3.3")[1], "y"),
              (eye, "9.15", eye_y, p("9.15")[1], "y"),
              ("9.15", "2.2", p("9.15")[1], p("2.2")[1], "y")]
    out = []
    for high, low, a, b, axis in checks:
        if a < b:
            where = "left of" if axis == "x" else "above"
            out.append(f"{high} is not {where} {low} (+X is the face's own left, +Y is up): "
                       f"left/right may be swapped, or the mesh is not in the MPEG-4 frame")
    for a, b in (es_pair, ("8.3", "8.4")):
        d = p(a) - p(b)
        cosine = abs(d[0]) / np.linalg.norm(d)
        if cosine < _MAX_TILT:
            out.append(f"the {a}-{b} line is {math.degrees(math.acos(cosine)):.0f} degrees off "
                       f"the X axis: the FAPUs measured along X are too small")
    return out
