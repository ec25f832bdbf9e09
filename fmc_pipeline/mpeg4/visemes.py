"""High-level FAPs: the 15 visemes of FAP 1 and the 7 expressions of FAP 2 (section B).

Blend rules (section B1/B2), which :func:`viseme_weights` and :func:`expression_weights` apply:

* FAP 1 sends ``viseme_select1``, ``viseme_select2`` (0..14), ``viseme_blend`` (0..63) and
  ``viseme_def``. The face is ``viseme1 * blend/63 + viseme2 * (1 - blend/63)``: 63 is pure
  viseme1, 0 is pure viseme2 (visage ``FAP1.h`` and Xface's comment; Xface's own code uses
  ``0.5 * (1 - blend/63)``, which the reference calls a deviation: the standard rule is used).
* FAP 2 sends ``expression_select1``, ``expression_intensity1``, ``expression_select2``,
  ``expression_intensity2`` (selects 0..6, intensities 0..63), ``init_face`` and
  ``expression_def``, in that order. Each expression is applied as
  ``rest + intensity/63 * (target - rest)`` and the two offsets are added (Xface only, ✔).
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import AssetError

BLEND_MAX = 63  # viseme_blend and expression_intensity are 6-bit (encoder set_ve_ranges)


@dataclass(frozen=True)
class Viseme:
    """``phonemes`` are SAMPA-style symbols; viseme 0 (silence) has none."""

    code: int
    label: str
    phonemes: tuple[str, ...]
    examples: tuple[str, ...]


@dataclass(frozen=True)
class Expression:
    code: int
    name: str
    description: str


# Table B1 (labels from visage, ✔✔ with Xface's aliases).
VISEMES: dict[int, Viseme] = {v.code: v for v in (
    Viseme(0, "sil", (), ()),
    Viseme(1, "PP", ("p", "b", "m"), ("put", "bed", "mill")),
    Viseme(2, "FF", ("f", "v"), ("far", "voice")),
    Viseme(3, "TH", ("T", "D"), ("think", "that")),
    Viseme(4, "DD", ("t", "d"), ("tip", "doll")),
    Viseme(5, "kk", ("k", "g"), ("call", "gas")),
    Viseme(6, "CH", ("tS", "dZ", "S"), ("chair", "join", "she")),
    Viseme(7, "SS", ("s", "z"), ("sir", "zeal")),
    Viseme(8, "nn", ("n", "l"), ("lot", "not")),
    Viseme(9, "RR", ("r",), ("red",)),
    Viseme(10, "aa", ("A:",), ("car",)),
    Viseme(11, "E", ("e",), ("bed",)),
    Viseme(12, "ih", ("I",), ("tip",)),
    # visage FBAPs.h says "Q" (SAMPA), its FAP1.h says "O": the same vowel; SAMPA kept.
    Viseme(13, "oh", ("Q",), ("top",)),
    Viseme(14, "ou", ("U",), ("book",)),
)}

# Table B2 (visage ExpressionNames = the recalled Annex C wording).
EXPRESSIONS: dict[int, Expression] = {e.code: e for e in (
    Expression(0, "neutral", "neutral face, no expression"),
    Expression(1, "joy", "The eyebrows are relaxed. The mouth is open and the mouth corners "
               "pulled back toward the ears."),
    Expression(2, "sadness", "The inner eyebrows are bent upward. The eyes are slightly closed. "
               "The mouth is relaxed."),
    Expression(3, "anger", "The inner eyebrows are pulled downward and together. The eyes are "
               "wide open. The lips are pressed against each other or opened to expose the "
               "teeth."),
    Expression(4, "fear", "The eyebrows are raised and pulled together. The inner eyebrows are "
               "bent upward. The eyes are tense and alert."),
    Expression(5, "disgust", "The eyebrows and eyelids are relaxed. The upper lip is raised and "
               "curled, often asymmetrically."),
    Expression(6, "surprise", "The eyebrows are raised. The upper eyelids are wide open, the "
               "lower relaxed. The jaw is opened."),
)}


def _check(value: int, low: int, high: int, what: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise AssetError(f"{what} must be an integer in {low}..{high}, got {value!r}", field=what)


def viseme_weights(select1: int, select2: int, blend: int) -> dict[int, float]:
    """Viseme code -> weight for one FAP 1 value (weights sum to 1; see module docstring)."""
    _check(select1, 0, 14, "viseme_select1")
    _check(select2, 0, 14, "viseme_select2")
    _check(blend, 0, BLEND_MAX, "viseme_blend")
    weights = {select1: blend / BLEND_MAX}
    weights[select2] = weights.get(select2, 0.0) + 1.0 - blend / BLEND_MAX
    return weights


def expression_weights(select1: int, intensity1: int, select2: int,
                       intensity2: int) -> dict[int, float]:
    """Expression code -> weight of its offset from the rest face for one FAP 2 value."""
    _check(select1, 0, 6, "expression_select1")
    _check(intensity1, 0, BLEND_MAX, "expression_intensity1")
    _check(select2, 0, 6, "expression_select2")
    _check(intensity2, 0, BLEND_MAX, "expression_intensity2")
    weights = {select1: intensity1 / BLEND_MAX}
    weights[select2] = weights.get(select2, 0.0) + intensity2 / BLEND_MAX
    return weights
