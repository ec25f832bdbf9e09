"""The 84 MPEG-4 feature points (FDPs) in standard order, and the FMC paper's selection.

Ids are strings "group.index" (2.1 .. 11.6); sorting them as text puts 2.10 before 2.2, so use
``FDP_IDS`` / :func:`standard_order` wherever order matters.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from ..errors import LandmarkError

Side = Literal["L", "R", "C"]


@dataclass(frozen=True)
class Fdp:
    """One feature point. ``side`` is from the face's own point of view: L is +X (section D)."""

    id: str
    group: int
    index: int
    description: str
    side: Side


# Section D: group sizes 14,14,6,4,4,1,10,15,10,6 for groups 2..11. Only visage states them
# (✔ + (m)); the highest indices used by Greta, vAcademia and visage fit these sizes.
GROUP_SIZES: dict[int, int] = {2: 14, 3: 14, 4: 6, 5: 4, 6: 4, 7: 1, 8: 10, 9: 15, 10: 10, 11: 6}

# Table D (id, side, description). The number<->wording pairing of the rows marked "(m)" is
# memory only. The sides of 8.9/8.10, 9.4/9.5, 9.6/9.7 and 11.2/11.3 reverse the usual
# odd = left rule in the recalled names; the reference asks to check them against the
# standard's figure before building mirror tables on them, so no FDP mirror table is given.
_ROWS = (
    ("2.1", "C", "Bottom of the chin"),
    ("2.2", "C", "Middle point of inner upper lip contour"),
    ("2.3", "C", "Middle point of inner lower lip contour"),
    ("2.4", "L", "Left corner of inner lip contour"),
    ("2.5", "R", "Right corner of inner lip contour"),
    ("2.6", "L", "Midpoint between f.p. 2.2 and 2.4 in the inner upper lip contour"),
    ("2.7", "R", "Midpoint between f.p. 2.2 and 2.5 in the inner upper lip contour"),
    ("2.8", "L", "Midpoint between f.p. 2.3 and 2.4 in the inner lower lip contour"),
    ("2.9", "R", "Midpoint between f.p. 2.3 and 2.5 in the inner lower lip contour"),
    ("2.10", "C", "Chin boss"),
    ("2.11", "L", "Chin left corner"),
    ("2.12", "R", "Chin right corner"),
    ("2.13", "L", "Left corner of jaw bone"),
    ("2.14", "R", "Right corner of jaw bone"),
    ("3.1", "L", "Center of upper inner left eyelid"),
    ("3.2", "R", "Center of upper inner right eyelid"),
    ("3.3", "L", "Center of lower inner left eyelid"),
    ("3.4", "R", "Center of lower inner right eyelid"),
    ("3.5", "L", "Center of the pupil of left eye"),
    ("3.6", "R", "Center of the pupil of right eye"),
    ("3.7", "L", "Left corner of left eye (outer corner)"),
    ("3.8", "R", "Left corner of right eye (inner corner)"),
    ("3.9", "L", "Center of lower outer left eyelid"),
    ("3.10", "R", "Center of lower outer right eyelid"),
    ("3.11", "L", "Right corner of left eye (inner corner)"),
    ("3.12", "R", "Right corner of right eye (outer corner)"),
    ("3.13", "L", "Center of upper outer left eyelid"),
    ("3.14", "R", "Center of upper outer right eyelid"),
    ("4.1", "L", "Right corner of left eyebrow (inner)"),
    ("4.2", "R", "Left corner of right eyebrow (inner)"),
    ("4.3", "L", "Uppermost point of the left eyebrow"),
    ("4.4", "R", "Uppermost point of the right eyebrow"),
    ("4.5", "L", "Left corner of left eyebrow (outer)"),
    ("4.6", "R", "Right corner of right eyebrow (outer)"),
    ("5.1", "L", "Center of the left cheek"),
    ("5.2", "R", "Center of the right cheek"),
    ("5.3", "L", "Left cheek bone"),
    ("5.4", "R", "Right cheek bone"),
    ("6.1", "C", "Tip of the tongue"),
    ("6.2", "C", "Center of the tongue body"),
    ("6.3", "L", "Left border of the tongue"),
    ("6.4", "R", "Right border of the tongue"),
    ("7.1", "C", "Top of spine (centre of head rotation)"),
    ("8.1", "C", "Middle point of outer upper lip contour"),
    ("8.2", "C", "Middle point of outer lower lip contour"),
    ("8.3", "L", "Left corner of outer lip contour"),
    ("8.4", "R", "Right corner of outer lip contour"),
    ("8.5", "L", "Midpoint between f.p. 8.3 and 8.1 in outer upper lip contour"),
    ("8.6", "R", "Midpoint between f.p. 8.4 and 8.1 in outer upper lip contour"),
    ("8.7", "L", "Midpoint between f.p. 8.3 and 8.2 in outer lower lip contour"),
    ("8.8", "R", "Midpoint between f.p. 8.4 and 8.2 in outer lower lip contour"),
    ("8.9", "R", "Right high point of Cupid's bow"),
    ("8.10", "L", "Left high point of Cupid's bow"),
    ("9.1", "L", "Left nostril border"),
    ("9.2", "R", "Right nostril border"),
    ("9.3", "C", "Nose tip"),
    ("9.4", "R", "Bottom right edge of nose"),
    ("9.5", "L", "Bottom left edge of nose"),
    ("9.6", "R", "Right upper edge of nose bone"),
    ("9.7", "L", "Left upper edge of nose bone"),
    ("9.8", "C", "Top of the upper teeth"),  # (m) memory only
    ("9.9", "C", "Bottom of the lower teeth"),  # (m) memory only
    ("9.10", "C", "Bottom of the upper teeth"),  # (m) memory only
    ("9.11", "C", "Top of the lower teeth"),  # (m) memory only
    ("9.12", "C", "Middle lower edge of nose bone (or nose bump)"),
    ("9.13", "L", "Left lower edge of nose bone"),
    ("9.14", "R", "Right lower edge of nose bone"),
    ("9.15", "C", "Bottom middle edge of nose"),
    ("10.1", "L", "Top of left ear"),
    ("10.2", "R", "Top of right ear"),
    ("10.3", "L", "Back of left ear"),
    ("10.4", "R", "Back of right ear"),
    ("10.5", "L", "Bottom of left ear lobe"),  # (m) memory only
    ("10.6", "R", "Bottom of right ear lobe"),  # (m) memory only
    ("10.7", "L", "Lower contact point between left lobe and face"),
    ("10.8", "R", "Lower contact point between right lobe and face"),
    ("10.9", "L", "Upper contact point between left ear and face"),
    ("10.10", "R", "Upper contact point between right ear and face"),
    ("11.1", "C", "Middle border between hair and forehead"),
    ("11.2", "R", "Right border between hair and forehead"),
    ("11.3", "L", "Left border between hair and forehead"),
    ("11.4", "C", "Top of skull"),
    ("11.5", "C", "Hair thickness over f.p. 11.4"),  # (m) memory only
    ("11.6", "C", "Back of skull"),  # (m) memory only
)

FDPS: dict[str, Fdp] = {
    fdp_id: Fdp(fdp_id, int(fdp_id.split(".")[0]), int(fdp_id.split(".")[1]), description, side)
    for fdp_id, side, description in _ROWS
}
FDP_IDS: tuple[str, ...] = tuple(FDPS)
_ORDER = {fdp_id: k for k, fdp_id in enumerate(FDP_IDS)}

# Section D2: the paper's rule drops group 10 (ears), group 6 (tongue), 9.8-9.11 (teeth) and 11.5
# ("top of the head"): 19 points. That leaves 65, not the paper's stated 48; which 48 the paper
# means is unresolved (D2, open item 4), so the pipeline uses all 65 as candidates.
FMC_EXCLUDED: tuple[str, ...] = tuple(
    f for f in FDP_IDS
    if FDPS[f].group in (6, 10) or f in ("9.8", "9.9", "9.10", "9.11", "11.5"))
FMC_CANDIDATES: tuple[str, ...] = tuple(f for f in FDP_IDS if f not in FMC_EXCLUDED)


def is_fdp_id(value: object) -> bool:
    return isinstance(value, str) and value in _ORDER


def standard_order(ids: Iterable[str]) -> tuple[str, ...]:
    """``ids`` without repeats, in standard order; an unknown id is a LandmarkError."""
    ids = set(ids)
    unknown = sorted(i for i in ids if i not in _ORDER)
    if unknown:
        raise LandmarkError(f"unknown FDP id(s): {', '.join(map(repr, unknown))}")
    return tuple(sorted(ids, key=_ORDER.__getitem__))
