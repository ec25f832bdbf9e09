"""What the cloned shapes are called on the target: a preset spelling plus explicit renames.

Rigs spell the same shape differently: ICT FaceKit writes ``eyeBlink_L``, ARKit assets
``eyeBlinkLeft``. A target that already holds ``eyeBlinkLeft`` and receives ``eyeBlink_L``
would carry two blinks; renaming the clones to the target's convention makes the new shape
replace the old one instead.

Presets (``names.preset``) rename mechanically, by the side suffix only:
``arkit`` ``X_L`` / ``X_R`` -> ``XLeft`` / ``XRight``; ``lr_suffix`` the reverse. ``mpeg4``
gives the shapes that are one low-level FAP's motion their 14496-2 FAP name (``jawOpen`` ->
``open_jaw``; table below); other names are kept. ``Left`` / ``_L`` is read as the face's own
left, as MPEG-4's ``l``. ``names.map`` (source name -> new name) wins over the preset.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

PRESETS = ("none", "arkit", "lr_suffix", "mpeg4")

# ARKit / ICT shapes that are the motion of one low-level FAP (mpeg4/faps.py names), both
# spellings of the sides.
_MPEG4 = {
    "jawOpen": "open_jaw",
    "jawForward": "thrust_jaw",
    "eyeBlink_L": "close_t_l_eyelid", "eyeBlinkLeft": "close_t_l_eyelid",
    "eyeBlink_R": "close_t_r_eyelid", "eyeBlinkRight": "close_t_r_eyelid",
}
_SUFFIX = re.compile(r"^(.+?)_([LR])$")
_WORD = re.compile(r"^(.+?)(Left|Right)$")


def preset_name(name: str, preset: str) -> str:
    """``name`` in the spelling of ``preset`` (module doc); unknown presets raise ValueError."""
    if preset == "none":
        return name
    if preset == "arkit":
        match = _SUFFIX.match(name)
        return f"{match[1]}{'Left' if match[2] == 'L' else 'Right'}" if match else name
    if preset == "lr_suffix":
        match = _WORD.match(name)
        return f"{match[1]}_{match[2][0]}" if match else name
    if preset == "mpeg4":
        return _MPEG4.get(name, name)
    raise ValueError(f"unknown names preset {preset!r} (known: {', '.join(PRESETS)})")


def renames(names: Iterable[str], preset: str = "none",
            explicit: Mapping[str, str] | None = None) -> dict[str, str]:
    """Source name -> output name for every name the preset or ``explicit`` changes.

    Raises ValueError when two shapes would end up with one name (the output would hold one
    of them twice, or lose one)."""
    explicit = dict(explicit or {})
    out: dict[str, str] = {}
    final: dict[str, str] = {}
    for name in names:
        new = explicit.get(name, preset_name(name, preset))
        if new in final:
            raise ValueError(f"{final[new]!r} and {name!r} would both be called {new!r}")
        final[new] = name
        if new != name:
            out[name] = new
    return out
