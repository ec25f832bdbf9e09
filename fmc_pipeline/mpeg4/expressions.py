"""The 14 visemes and 6 expressions as recipes of low-level FAPs: {FAP number: value in FAPU}.

A recipe is played linearly: the viseme/expression shape is the sum of the low-level shapes,
each scaled by value / amplitude (``synthesize.synthesize``). Values count the FAP's own unit
(table A: MNS, MW, ENS, ES, IRISD), exactly like a FAP stream, so one recipe fits faces of any
size. docs/mpeg4-shapes.md has the sources and the reasoning for every number.

Expressions (FAP 2, table B2) come from Greta (isir/greta @ 48345c5,
``bin/BehaviorRealizer/BehaviorLexicon/``, GPL-3.0; copy at /work/shared/data/greta-faps): its
facelibrary.xml composes each expression from FACS action units with intensities, and its
aulibrary.xml gives each action unit as FAP values. Only those numbers are taken (facts); the
files are not part of this repository. ``GRETA_ACTION_UNITS`` holds the action units the six
expressions use, ``GRETA_EXPRESSIONS`` the compositions, and ``EXPRESSION_RECIPES`` their sums.

Visemes (FAP 1, table B1): the standard gives only the phonemes (p b m, f v, ...), and Greta's
libraries hold no visemes, so ``VISEME_RECIPES`` are this project's own articulatory settings of
jaw opening, lip closure, rounding/spreading and protrusion for each phoneme class (see the
docs for the table and the reasoning). They are a plausible default, not standard data.
"""

from __future__ import annotations

from types import MappingProxyType

# Greta aulibrary.xml: action unit -> {FAP: value}. Only the action units used below; AU9 (nose
# wrinkler) is composed into Greta's disgust but aulibrary.xml does not define it (see below).
GRETA_ACTION_UNITS: dict[str, dict[int, int]] = {
    "AU1": {31: 370, 32: 370, 33: 250, 34: 250, 35: 50, 36: 50},
    "AU2": {31: 90, 32: 90, 33: 310, 34: 270, 35: 360, 36: 360},
    "AU4": {31: -195, 32: -195, 33: -195, 34: -195, 37: 150, 38: 150},
    "AU5": {19: -450, 20: -450},
    "AU6": {21: 100, 22: 100, 39: -100, 40: -100, 41: 400, 42: 400},
    "AU7": {19: 130, 20: 130, 21: 650, 22: 650},
    "AU10": {4: -195, 5: 26, 8: -600, 9: -600, 10: 30, 11: 30, 51: -138, 52: 24, 55: -130,
             56: -182, 57: 20, 58: 20, 61: 60, 62: 60},
    "AU12": {4: -74, 5: 104, 6: 80, 7: 101, 8: -50, 9: -46, 10: 130, 11: 138, 12: 156, 13: 130,
             39: 50, 40: 50, 51: 33, 52: 89, 53: 150, 54: 150, 57: 176, 58: 189, 59: 300,
             60: 300},
    "AU15": {4: 9, 5: 18, 8: -50, 9: -50, 10: 100, 11: 100, 12: -220, 13: -220, 51: 112,
             52: 167, 53: -20, 54: 20, 55: 150, 56: 150, 57: 75, 58: 75, 59: -350, 60: -350},
    "AU16": {5: -383, 10: -450, 11: -441, 16: 340, 52: -178, 57: -314, 58: -314},
    "AU20": {6: 130, 7: 130, 51: 50, 52: 130, 53: 130, 54: 130, 55: 80, 56: 80, 57: 700,
             58: 700, 61: 26, 62: 26},
    "AU23": {4: -10, 5: 162, 8: -290, 9: -290, 10: 182, 11: 182, 16: -170, 17: -330, 51: 50,
             52: 330, 55: 200, 56: 200, 57: 609, 58: 609},
    "AU26": {3: 220, 4: -100, 5: -557, 8: -55, 9: -55, 10: -620, 11: -620, 18: 220, 41: 220,
             42: 220, 51: -24, 52: -400, 55: -12, 56: -12, 57: -433, 58: -433},
}

# Greta facelibrary.xml, class "faceexp": expression -> (action unit, intensity); intensity 1
# where the file gives none. Keys are the names of table B2 (visemes.EXPRESSIONS).
GRETA_EXPRESSIONS: dict[str, tuple[tuple[str, float], ...]] = {
    "joy": (("AU6", 1.0), ("AU12", 1.0)),
    "sadness": (("AU1", 1.0), ("AU4", 1.0), ("AU15", 1.0)),
    "anger": (("AU4", 0.8), ("AU5", 0.3), ("AU7", 0.3), ("AU23", 1.0)),
    "fear": (("AU1", 1.0), ("AU2", 1.0), ("AU4", 1.0), ("AU5", 1.0), ("AU20", 0.3),
             ("AU26", 1.0)),
    # Greta: AU9 0.6, AU6 0.6, AU15, AU16. AU9 has no FAP values in aulibrary.xml; AU10 (upper
    # lip raiser) at the same intensity stands in for it, because table B2 says "the upper lip
    # is raised" and FACS lists the upper-lip raise among AU9's appearance changes. Ours.
    "disgust": (("AU10", 0.6), ("AU6", 0.6), ("AU15", 1.0), ("AU16", 1.0)),
    "surprise": (("AU1", 1.0), ("AU2", 1.0), ("AU5", 1.0), ("AU26", 1.0)),
}

_EXPRESSION_CODES = {"joy": 1, "sadness": 2, "anger": 3, "fear": 4, "disgust": 5, "surprise": 6}


def compose(actions: tuple[tuple[str, float], ...]) -> dict[int, float]:
    """Sum of action units scaled by their intensities, {FAP: value}, zero terms dropped."""
    total: dict[int, float] = {}
    for unit, intensity in actions:
        for fap, value in GRETA_ACTION_UNITS[unit].items():
            total[fap] = total.get(fap, 0.0) + intensity * value
    return {fap: round(value, 6) for fap, value in sorted(total.items()) if value != 0}


# Expression code (table B2, 1..6) -> {FAP: value}.
EXPRESSION_RECIPES: MappingProxyType = MappingProxyType({
    code: MappingProxyType(compose(GRETA_EXPRESSIONS[name]))
    for name, code in sorted(_EXPRESSION_CODES.items(), key=lambda item: item[1])
})

# Viseme code (table B1, 1..14) -> {FAP: value}. Ours (module docstring, docs/mpeg4-shapes.md).
# FAP 3 open_jaw carries the lower lip (synthesize), so the lip values are what the lips do on
# top of the jaw: negative 5/10/11 = lower lip lowered further, positive 4/8/9 = upper lip down.
# 6/7 and 53/54 are MW (+ = corners outward, - = rounded), 16/17 MNS forward (protrusion).
_LOWER_INNER = (5, 10, 11)
_UPPER_INNER = (4, 8, 9)
_LOWER_OUTER = (52, 57, 58)
_UPPER_OUTER = (51, 55, 56)


def _lips(upper: float = 0, lower: float = 0, upper_o: float = 0, lower_o: float = 0,
          spread: float = 0, spread_o: float = 0, corners_up: float = 0, protrude_t: float = 0,
          protrude_b: float = 0, jaw: float = 0) -> dict[int, float]:
    recipe: dict[int, float] = {}
    for faps, value in ((_UPPER_INNER, upper), (_LOWER_INNER, lower), (_UPPER_OUTER, upper_o),
                        (_LOWER_OUTER, lower_o), ((6, 7), spread), ((53, 54), spread_o),
                        ((12, 13, 59, 60), corners_up), ((17,), protrude_t), ((16,), protrude_b),
                        ((3,), jaw)):
        for fap in faps:
            if value:
                recipe[fap] = float(value)
    return dict(sorted(recipe.items()))


_VISEMES = {
    # 1 PP (p b m): lips closed and pressed: inner lips meet, outer contours pushed together.
    1: _lips(upper=40, lower=40, upper_o=120, lower_o=120),
    # 2 FF (f v): lower lip up and back under the upper incisors, upper lip slightly raised.
    2: _lips(jaw=80, upper=-60, lower=120, upper_o=-40, lower_o=160, protrude_b=-200),
    # 3 TH (T D): tongue tip between the teeth: teeth apart, lips slightly parted.
    3: _lips(jaw=160, upper=-40, lower=-60),
    # 4 DD (t d): tongue at the alveolar ridge: small opening, lips neutral to slightly spread.
    4: _lips(jaw=120, upper=-30, lower=-40, spread=40, spread_o=30),
    # 5 kk (k g): back of the tongue raised: jaw a little more open, lips relaxed.
    5: _lips(jaw=200, upper=-20, lower=-40, spread=30, spread_o=20),
    # 6 CH (tS dZ S): lips protruded and funnelled, teeth close together.
    6: _lips(jaw=80, upper=-120, lower=-120, spread=-80, spread_o=-60, protrude_t=220,
             protrude_b=200),
    # 7 SS (s z): teeth nearly closed, lips spread and slightly parted.
    7: _lips(jaw=50, upper=-40, lower=-50, spread=80, spread_o=60),
    # 8 nn (n l): like DD, tongue tip up: small opening.
    8: _lips(jaw=150, upper=-20, lower=-50, spread=20),
    # 9 RR (r): slight rounding and protrusion.
    9: _lips(jaw=100, upper=-40, lower=-60, spread=-60, spread_o=-50, protrude_t=150,
             protrude_b=120),
    # 10 aa (A:, car): open vowel: jaw wide open.
    10: _lips(jaw=700, upper=-60, lower=-150, spread=30),
    # 11 E (e, bed): mid-open, spread.
    11: _lips(jaw=350, upper=-60, lower=-80, spread=120, spread_o=100, corners_up=40),
    # 12 ih (I, tip): close front vowel: small opening, spread.
    12: _lips(jaw=200, upper=-40, lower=-60, spread=150, spread_o=120, corners_up=50),
    # 13 oh (Q, top): open rounded vowel; the lower lip pushed out past what the jaw takes back.
    13: _lips(jaw=500, upper=-40, lower=-80, spread=-100, spread_o=-80, protrude_t=200,
              protrude_b=320),
    # 14 ou (U, book): close rounded vowel: small round opening, lips protruded.
    14: _lips(jaw=200, upper=-60, lower=-60, spread=-150, spread_o=-130, protrude_t=280,
              protrude_b=250, upper_o=-40, lower_o=-40),
}
VISEME_RECIPES: MappingProxyType = MappingProxyType(
    {code: MappingProxyType(recipe) for code, recipe in _VISEMES.items()})
