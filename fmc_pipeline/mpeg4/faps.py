"""The 68 MPEG-4 Facial Animation Parameters (ISO/IEC 14496-2 Annex C), keyed by number.

Everything downstream keys FAPs by *number*: sources spell names differently (BIFS node fields,
vendor typos), so only the 14496-2 names of reference table A are accepted here, exactly once
each (reference "Disagreements": BIFS field names, name typos).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Literal

from ..errors import AssetError

Unit = Literal["IRISD", "ES", "ENS", "MNS", "MW", "AU"]
UNITS: tuple[Unit, ...] = ("IRISD", "ES", "ENS", "MNS", "MW", "AU")


@dataclass(frozen=True)
class Fap:
    """One FAP row of reference table A.

    unit : FAPU the integer value counts (section C); None for the high-level FAPs 1 and 2.
    bidirectional : False for the five one-sided FAPs (3, 14, 41, 42, 47).
    positive_direction : motion for positive values, in the face's own frame ("left" = +X).
    feature_points : FDPs the FAP moves (for eyeball/head rotations: the pivot, see below).
    quant_step : ``QP[i]`` of the reference encoder; the effective step is ``QP[i] * fap_quant``.
    mirror : number of the left/right partner FAP, None for central FAPs.
    """

    number: int
    name: str
    description: str
    unit: Unit | None
    bidirectional: bool | None
    positive_direction: str | None
    group: int
    feature_points: tuple[str, ...]
    quant_step: int | None
    mirror: int | None

    @property
    def high_level(self) -> bool:
        """FAP 1 (viseme) and 2 (expression) carry select/blend fields, not a displacement."""
        return self.group == 1


# Table A. Columns: number, name, unit, U/B, +dir, group, FDPs, qstep, mirror, description.
# Names, numbers, descriptions, unit, U/B, +dir, FDP and group: 2+ code bases agree (✔✔).
# Reference doubts, kept as stated:
# * qstep comes from one code family only (visage's copy of the reference encoder, ✔).
# * FDPs of 23-28 (3.5/3.6) and 48-50 (7.1) are the rotation pivots used by vAcademia/Greta;
#   Annex C is recalled to list "na" there ((m), memory only). Treat them as pivots.
# * 41/42 are unidirectional per vAcademia; Greta's editor gives them two-sided sliders.
# * 24 yaw_r_eyeball is +left like 23 (both ✔✔): mirroring negates it, see MIRROR_NEGATES.
_ROWS = (
    (3, "open_jaw", "MNS", "U", "down", 2, ("2.1",), 4, None,
     "Vertical jaw displacement (does not affect mouth opening)"),
    (4, "lower_t_midlip", "MNS", "B", "down", 2, ("2.2",), 2, None,
     "Vertical top middle inner lip displacement"),
    (5, "raise_b_midlip", "MNS", "B", "up", 2, ("2.3",), 2, None,
     "Vertical bottom middle inner lip displacement"),
    (6, "stretch_l_cornerlip", "MW", "B", "left", 2, ("2.4",), 2, 7,
     "Horizontal displacement of left inner lip corner"),
    (7, "stretch_r_cornerlip", "MW", "B", "right", 2, ("2.5",), 2, 6,
     "Horizontal displacement of right inner lip corner"),
    (8, "lower_t_lip_lm", "MNS", "B", "down", 2, ("2.6",), 2, 9,
     "Vertical displacement of midpoint between left corner and middle of top inner lip"),
    (9, "lower_t_lip_rm", "MNS", "B", "down", 2, ("2.7",), 2, 8,
     "Vertical displacement of midpoint between right corner and middle of top inner lip"),
    (10, "raise_b_lip_lm", "MNS", "B", "up", 2, ("2.8",), 2, 11,
     "Vertical displacement of midpoint between left corner and middle of bottom inner lip"),
    (11, "raise_b_lip_rm", "MNS", "B", "up", 2, ("2.9",), 2, 10,
     "Vertical displacement of midpoint between right corner and middle of bottom inner lip"),
    (12, "raise_l_cornerlip", "MNS", "B", "up", 2, ("2.4",), 2, 13,
     "Vertical displacement of left inner lip corner"),
    (13, "raise_r_cornerlip", "MNS", "B", "up", 2, ("2.5",), 2, 12,
     "Vertical displacement of right inner lip corner"),
    (14, "thrust_jaw", "MNS", "U", "forward", 2, ("2.1",), 1, None,
     "Depth displacement of jaw"),
    (15, "shift_jaw", "MW", "B", "right", 2, ("2.1",), 1, None,
     "Side to side displacement of jaw"),
    (16, "push_b_lip", "MNS", "B", "forward", 2, ("2.3",), 1, None,
     "Depth displacement of bottom middle lip"),
    (17, "push_t_lip", "MNS", "B", "forward", 2, ("2.2",), 1, None,
     "Depth displacement of top middle lip"),
    (18, "depress_chin", "MNS", "B", "up", 2, ("2.10",), 1, None,
     "Upward and compressing movement of the chin (like in sadness)"),
    (19, "close_t_l_eyelid", "IRISD", "B", "down", 3, ("3.1",), 1, 20,
     "Vertical displacement of top left eyelid"),
    (20, "close_t_r_eyelid", "IRISD", "B", "down", 3, ("3.2",), 1, 19,
     "Vertical displacement of top right eyelid"),
    (21, "close_b_l_eyelid", "IRISD", "B", "up", 3, ("3.3",), 1, 22,
     "Vertical displacement of bottom left eyelid"),
    (22, "close_b_r_eyelid", "IRISD", "B", "up", 3, ("3.4",), 1, 21,
     "Vertical displacement of bottom right eyelid"),
    (23, "yaw_l_eyeball", "AU", "B", "left", 3, ("3.5",), 128, 24,
     "Horizontal orientation of left eyeball"),
    (24, "yaw_r_eyeball", "AU", "B", "left", 3, ("3.6",), 128, 23,
     "Horizontal orientation of right eyeball"),
    (25, "pitch_l_eyeball", "AU", "B", "down", 3, ("3.5",), 128, 26,
     "Vertical orientation of left eyeball"),
    (26, "pitch_r_eyeball", "AU", "B", "down", 3, ("3.6",), 128, 25,
     "Vertical orientation of right eyeball"),
    (27, "thrust_l_eyeball", "ES", "B", "forward", 3, ("3.5",), 1, 28,
     "Depth displacement of left eyeball"),
    (28, "thrust_r_eyeball", "ES", "B", "forward", 3, ("3.6",), 1, 27,
     "Depth displacement of right eyeball"),
    (29, "dilate_l_pupil", "IRISD", "B", "growing", 3, ("3.5",), 1, 30,
     "Dilation of left pupil"),
    (30, "dilate_r_pupil", "IRISD", "B", "growing", 3, ("3.6",), 1, 29,
     "Dilation of right pupil"),
    (31, "raise_l_i_eyebrow", "ENS", "B", "up", 4, ("4.1",), 2, 32,
     "Vertical displacement of left inner eyebrow"),
    (32, "raise_r_i_eyebrow", "ENS", "B", "up", 4, ("4.2",), 2, 31,
     "Vertical displacement of right inner eyebrow"),
    (33, "raise_l_m_eyebrow", "ENS", "B", "up", 4, ("4.3",), 2, 34,
     "Vertical displacement of left middle eyebrow"),
    (34, "raise_r_m_eyebrow", "ENS", "B", "up", 4, ("4.4",), 2, 33,
     "Vertical displacement of right middle eyebrow"),
    (35, "raise_l_o_eyebrow", "ENS", "B", "up", 4, ("4.5",), 2, 36,
     "Vertical displacement of left outer eyebrow"),
    (36, "raise_r_o_eyebrow", "ENS", "B", "up", 4, ("4.6",), 2, 35,
     "Vertical displacement of right outer eyebrow"),
    (37, "squeeze_l_eyebrow", "ES", "B", "right", 4, ("4.1",), 1, 38,
     "Horizontal displacement of left eyebrow"),
    (38, "squeeze_r_eyebrow", "ES", "B", "left", 4, ("4.2",), 1, 37,
     "Horizontal displacement of right eyebrow"),
    (39, "puff_l_cheek", "ES", "B", "left", 5, ("5.1",), 2, 40,
     "Horizontal displacement of left cheek"),
    (40, "puff_r_cheek", "ES", "B", "right", 5, ("5.2",), 2, 39,
     "Horizontal displacement of right cheek"),
    (41, "lift_l_cheek", "ENS", "U", "up", 5, ("5.3",), 2, 42,
     "Vertical displacement of left cheek"),
    (42, "lift_r_cheek", "ENS", "U", "up", 5, ("5.4",), 2, 41,
     "Vertical displacement of right cheek"),
    (43, "shift_tongue_tip", "MW", "B", "right", 6, ("6.1",), 1, None,
     "Horizontal displacement of tongue tip"),
    (44, "raise_tongue_tip", "MNS", "B", "up", 6, ("6.1",), 1, None,
     "Vertical displacement of tongue tip"),
    (45, "thrust_tongue_tip", "MW", "B", "forward", 6, ("6.1",), 1, None,
     "Depth displacement of tongue tip"),
    (46, "raise_tongue", "MNS", "B", "up", 6, ("6.2",), 1, None,
     "Vertical displacement of tongue"),
    (47, "tongue_roll", "AU", "U", "concave upward", 6, ("6.3", "6.4"), 512, None,
     "Rolling of the tongue into U shape"),
    (48, "head_pitch", "AU", "B", "down", 7, ("7.1",), 170, None,
     "Head pitch angle from top of spine"),
    (49, "head_yaw", "AU", "B", "left", 7, ("7.1",), 170, None,
     "Head yaw angle from top of spine"),
    (50, "head_roll", "AU", "B", "right", 7, ("7.1",), 170, None,
     "Head roll angle from top of spine"),
    (51, "lower_t_midlip_o", "MNS", "B", "down", 8, ("8.1",), 2, None,
     "Vertical top middle outer lip displacement"),
    (52, "raise_b_midlip_o", "MNS", "B", "up", 8, ("8.2",), 2, None,
     "Vertical bottom middle outer lip displacement"),
    (53, "stretch_l_cornerlip_o", "MW", "B", "left", 8, ("8.3",), 2, 54,
     "Horizontal displacement of left outer lip corner"),
    (54, "stretch_r_cornerlip_o", "MW", "B", "right", 8, ("8.4",), 2, 53,
     "Horizontal displacement of right outer lip corner"),
    (55, "lower_t_lip_lm_o", "MNS", "B", "down", 8, ("8.5",), 2, 56,
     "Vertical displacement of midpoint between left corner and middle of top outer lip"),
    (56, "lower_t_lip_rm_o", "MNS", "B", "down", 8, ("8.6",), 2, 55,
     "Vertical displacement of midpoint between right corner and middle of top outer lip"),
    (57, "raise_b_lip_lm_o", "MNS", "B", "up", 8, ("8.7",), 2, 58,
     "Vertical displacement of midpoint between left corner and middle of bottom outer lip"),
    (58, "raise_b_lip_rm_o", "MNS", "B", "up", 8, ("8.8",), 2, 57,
     "Vertical displacement of midpoint between right corner and middle of bottom outer lip"),
    (59, "raise_l_cornerlip_o", "MNS", "B", "up", 8, ("8.3",), 2, 60,
     "Vertical displacement of left outer lip corner"),
    (60, "raise_r_cornerlip_o", "MNS", "B", "up", 8, ("8.4",), 2, 59,
     "Vertical displacement of right outer lip corner"),
    (61, "stretch_l_nose", "ENS", "B", "left", 9, ("9.1",), 1, 62,
     "Horizontal displacement of left side of nose"),
    (62, "stretch_r_nose", "ENS", "B", "right", 9, ("9.2",), 1, 61,
     "Horizontal displacement of right side of nose"),
    (63, "raise_nose", "ENS", "B", "up", 9, ("9.3",), 1, None,
     "Vertical displacement of nose tip"),
    (64, "bend_nose", "ENS", "B", "right", 9, ("9.3",), 1, None,
     "Horizontal displacement of nose tip"),
    (65, "raise_l_ear", "ENS", "B", "up", 10, ("10.1",), 1, 66,
     "Vertical displacement of left ear"),
    (66, "raise_r_ear", "ENS", "B", "up", 10, ("10.2",), 1, 65,
     "Vertical displacement of right ear"),
    (67, "pull_l_ear", "ENS", "B", "left", 10, ("10.3",), 1, 68,
     "Horizontal displacement of left ear"),
    (68, "pull_r_ear", "ENS", "B", "right", 10, ("10.4",), 1, 67,
     "Horizontal displacement of right ear"),
)

# Section A, "Mirror and sign": FAPs whose value changes sign under a left<->right mirror. Both
# eyeball yaws are +left; the central FAPs listed have a lateral sense. All other pairs use the
# same sign for a symmetric motion (stretch_l +left / stretch_r +right, squeeze both inward).
MIRROR_NEGATES = frozenset({15, 23, 24, 43, 49, 50, 64})

# Spellings from other sources that are *not* table A names, for a helpful error only
# ("Disagreements": BIFS node field names). Never resolved silently: BIFS uses
# stretch_l_cornerlip for FAP 53, which is FAP 6's 14496-2 name.
_FOREIGN_SPELLINGS = {
    "stretch_l_corner": 6, "stretch_r_corner": 7,
    "lower_b_lip_lm": 10, "lower_b_lip_rm": 11,
    "thrust_r_eyebal": 28,
}


def _build() -> dict[int, Fap]:
    faps = {
        1: Fap(1, "viseme", "Viseme (high-level; blend of two visemes, see visemes.VISEMES)",
               None, None, None, 1, (), None, None),
        2: Fap(2, "expression",
               "Expression (high-level; blend of two expressions, see visemes.EXPRESSIONS)",
               None, None, None, 1, (), None, None),
    }
    for number, name, unit, ub, direction, group, fdps, qstep, mirror, description in _ROWS:
        faps[number] = Fap(number, name, description, unit, ub == "B", direction, group, fdps,
                           qstep, mirror)
    return faps


FAPS: dict[int, Fap] = _build()
_BY_NAME: dict[str, Fap] = {fap.name: fap for fap in FAPS.values()}


def fap_by_name(name: str) -> Fap:
    """The FAP with this exact 14496-2 name; an unknown name is an AssetError with suggestions."""
    try:
        return _BY_NAME[name]
    except KeyError:
        pass
    if name in _FOREIGN_SPELLINGS:
        number = _FOREIGN_SPELLINGS[name]
        hint = (f"'{name}' is another source's spelling; the 14496-2 name of FAP {number} is "
                f"'{FAPS[number].name}'")
    else:
        close = difflib.get_close_matches(name, _BY_NAME, n=3)
        hint = f"did you mean {', '.join(repr(c) for c in close)}?" if close else None
    message = f"unknown FAP name '{name}'"
    if hint:
        message += f" ({hint})"
    raise AssetError(message, field="fap")


def mirrored(number: int, value: float) -> tuple[int, float]:
    """The FAP and value that perform the left/right mirror image of ``value`` on FAP ``number``.

    Used to build a missing side from the other (section A, "Mirror and sign").
    """
    fap = FAPS[number]
    partner = fap.mirror if fap.mirror is not None else number
    return partner, -value if number in MIRROR_NEGATES else value
