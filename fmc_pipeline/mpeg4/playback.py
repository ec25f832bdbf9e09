"""Play a FAP stream on MPEG-4 blendshapes: per-frame blendshape weights, and head/eye angles.

Shape metadata convention
-------------------------
Each blendshape of an MPEG-4 face says what it stands for in its metadata dict (other keys are
ignored; a shape with none of the keys below is not driven, weight 0, and is reported):

``{"fap": n, "amplitude": a}``  low-level FAP ``n`` (3..68, an int). The shape is the face
    with FAP n set to ``a``, counted in that FAP's own unit (FAPU table A: MNS, MW, ENS, ES,
    IRISD, or AU for 23-26 and 47-50). ``a`` is a non-zero finite number; its sign
    says which way the shape moves: ``{"fap": 4, "amplitude": -512}`` is lower_t_midlip
    raised (the negative side) by 512 MNS.
``{"viseme": k}``  viseme ``k`` of FAP 1 (0..14, table B1; 0 is silence).
``{"expression": k}``  expression ``k`` of FAP 2 (0..6, table B2; 0 is neutral).

Weights, per frame, from FAP value ``v`` (FAPU count):

* Low-level FAP with shapes on both sides (at least one shape of positive and one of negative
  amplitude): the sign of ``v`` picks the side. Shapes of that side get ``v / a`` (>= 0), the
  other side's get 0. Expected range [0, 1].
* Low-level FAP whose shapes all have one sign (the usual single shape): each gets ``v / a``
  for either sign of ``v`` - one shape used both ways, with a negative weight for the other
  side. Expected range [-1, 1] for a bidirectional FAP, [0, 1] for the five unidirectional ones
  (3, 14, 41, 42, 47).
* Several shapes for the same FAP side (e.g. one per sub-mesh) are all driven; they add up.
* FAP 1: ``viseme_weights(select1, select2, blend)``, i.e. ``viseme1 * blend/63 +
  viseme2 * (1 - blend/63)``; FAP 2: ``expression_weights``, intensity / 63 each, summed when
  both selects name the same expression. ``viseme_def``, ``init_face`` and ``expression_def``
  are not supported (reported when set). High- and low-level shapes simply add.

Nothing is clamped: a weight outside its expected range is kept and reported in the warnings.

Why FAPUs still matter: a FAP value counts FAPUs of the face that plays it (``v * FAPU``), and a
shape of amplitude ``a`` must be authored (or cloned) to move its feature point by
``a * FAPU`` of ITS face (:func:`authored_displacement`). Then weight ``v / a`` gives that face
``v * FAPU``, the motion the standard prescribes, so one stream means the same on faces of any
size and the weights themselves are dimensionless: FAPUs enter when shapes are made, not when
weights are computed. A shape cloned from a source face whose amplitude was set with the
source's FAPUs plays correctly only if cloning scaled it to the target's FAPUs.

Frames where a FAP is masked out: ``masked="hold"`` (default) keeps its last transmitted value
(0 before the first one), as VREng does and as a decoder is understood to do for FAPs it is not
sent (not verified against the standard's text); ``masked="zero"`` sets it to 0, as Xface does.
The two differ only for streams whose masks change with a FAP left non-zero. Rows are the
stream's frames as present (see ``FapStream.filled()`` for skipped frames).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Literal

import numpy as np

from ..errors import AssetError
from .faps import FAPS
from .fapstream import N_FAPS, FapStream
from .fapu import AU, Fapu
from .visemes import EXPRESSIONS, VISEMES, expression_weights, viseme_weights

ROTATION_FAPS = (23, 24, 25, 26, 48, 49, 50)  # eyeball yaw/pitch, head pitch/yaw/roll (AU)
UNIDIRECTIONAL = frozenset(n for n, f in FAPS.items() if f.bidirectional is False)
Masked = Literal["hold", "zero"]


@dataclass(frozen=True)
class ShapeBinding:
    """What one blendshape stands for: kind "fap" (code = FAP number, amplitude in its unit),
    "viseme" or "expression" (code = 0..14 / 0..6, amplitude None), or None (not MPEG-4)."""

    kind: Literal["fap", "viseme", "expression"] | None
    code: int | None = None
    amplitude: float | None = None

    def describe(self) -> str:
        if self.kind == "fap":
            return f"FAP {self.code} {FAPS[self.code].name}, amplitude {self.amplitude:g}"
        if self.kind == "viseme":
            return f"viseme {self.code} {VISEMES[self.code].label}"
        if self.kind == "expression":
            return f"expression {self.code} {EXPRESSIONS[self.code].name}"
        return "no MPEG-4 binding"


def _int_in(value, low: int, high: int) -> bool:
    return not isinstance(value, bool) and isinstance(value, Integral) and low <= value <= high


def parse_shape_metadata(metadata: Mapping | None, index: int = 0) -> ShapeBinding:
    """Validate one shape's metadata (see the module docstring); AssetError ``shapes[i]``."""
    where = f"shapes[{index}]"
    if metadata is None:
        return ShapeBinding(None)
    if not isinstance(metadata, Mapping):
        raise AssetError(f"shape metadata must be a dict, got {type(metadata).__name__}",
                         field=where)
    keys = [k for k in ("fap", "viseme", "expression") if k in metadata]
    if len(keys) > 1:
        raise AssetError(f"a shape stands for one thing: it has both {keys[0]!r} and "
                         f"{keys[1]!r}", field=where)
    if not keys:
        if "amplitude" in metadata:
            raise AssetError("'amplitude' without 'fap'", field=where)
        return ShapeBinding(None)
    kind = keys[0]
    code = metadata[kind]
    if kind == "fap":
        if _int_in(code, 1, 2):
            other = "viseme" if code == 1 else "expression"
            raise AssetError(f"FAP {code} is high-level: write {{'{other}': code}}, not "
                             f"{{'fap': {code}}}", field=where)
        if not _int_in(code, 3, N_FAPS):
            raise AssetError(f"'fap' must be a low-level FAP number, an int in 3..68, got "
                             f"{code!r}", field=where)
        if "amplitude" not in metadata:
            raise AssetError(f"FAP {code} {FAPS[code].name}: 'amplitude' missing (the FAP value "
                             f"the shape stands for, in {FAPS[code].unit})", field=where)
        amplitude = metadata["amplitude"]
        if isinstance(amplitude, bool) or not isinstance(amplitude, Real) \
                or not np.isfinite(amplitude) or amplitude == 0:
            raise AssetError(f"FAP {code} {FAPS[code].name}: 'amplitude' must be a non-zero "
                             f"finite number, got {amplitude!r}", field=where)
        return ShapeBinding("fap", int(code), float(amplitude))
    high = 14 if kind == "viseme" else 6
    if not _int_in(code, 0, high):
        raise AssetError(f"{kind!r} must be an int in 0..{high}, got {code!r}", field=where)
    if "amplitude" in metadata:
        raise AssetError(f"'amplitude' applies to low-level FAPs only, not to a {kind}",
                         field=where)
    return ShapeBinding(kind, int(code))


def authored_displacement(metadata: Mapping, fapu: Fapu) -> float:
    """How far a low-level shape must move its feature point on the face with these FAPUs:
    ``amplitude * FAPU`` in scene units (radians for the AU rotations), signed along the FAP's
    positive direction (table A). Use it to author or check shapes of a face."""
    binding = parse_shape_metadata(metadata)
    if binding.kind != "fap":
        raise AssetError("authored_displacement needs a low-level shape {'fap': n, 'amplitude': a}",
                         field="metadata")
    return binding.amplitude * fapu.unit(FAPS[binding.code].unit)


def _fill(matrix: np.ndarray, masked: Masked) -> np.ndarray:
    """NaN (masked out) -> last transmitted value ("hold") or 0 ("zero"); 0 before any value."""
    if masked not in ("hold", "zero"):
        raise AssetError(f"masked must be 'hold' or 'zero', got {masked!r}", field="masked")
    out = matrix.copy()
    if masked == "hold" and len(out):
        present = ~np.isnan(out)
        rows = np.where(present, np.arange(len(out))[:, None], 0)
        np.maximum.accumulate(rows, axis=0, out=rows)
        out = np.take_along_axis(out, rows, axis=0)
    return np.nan_to_num(out, nan=0.0)


def _held(items: list, masked: Masked) -> list:
    """Per-frame high-level payload with the masking rule applied."""
    if masked == "zero":
        return items
    out, last = [], None
    for item in items:
        last = item if item is not None else last
        out.append(last)
    return out


def low_level_values(stream: FapStream, masked: Masked = "hold") -> np.ndarray:
    """(n_frames, 68) FAP values with no NaN: ``low_level_matrix()`` with the masking rule."""
    return _fill(stream.low_level_matrix(), masked)


def rotations(stream: FapStream, masked: Masked = "hold") -> dict[str, np.ndarray]:
    """Eyeball and head rotation angles per frame, in radians (value * AU, AU = 1e-5 rad).

    Keys are the FAP names: yaw_l_eyeball, yaw_r_eyeball (both + = towards the face's left),
    pitch_l_eyeball, pitch_r_eyeball (+ = down), head_pitch (+ = down), head_yaw (+ = left),
    head_roll (+ = right), each (n_frames,); zeros for a FAP the stream never sends.
    """
    values = low_level_values(stream, masked)
    return {FAPS[n].name: values[:, n - 1] * AU for n in ROTATION_FAPS}


def _range_warning(index: int, binding: ShapeBinding, column: np.ndarray, low: float,
                   stream: FapStream) -> str | None:
    outside = (column < low - 1e-12) | (column > 1 + 1e-12)
    if not outside.any():
        return None
    rows = np.flatnonzero(outside)
    worst = rows[np.argmax(np.abs(column[rows]))]
    return (f"shape {index} ({binding.describe()}): weight outside [{low:g}, 1] in "
            f"{len(rows)} of {len(column)} frames (min {column.min():.4g}, max "
            f"{column.max():.4g}; worst {column[worst]:.4g} at frame "
            f"{stream.frames[worst].index}), kept unclamped")


def stream_weights(stream: FapStream, shapes_metadata: Sequence[Mapping | None],
                   masked: Masked = "hold") -> tuple[np.ndarray, list[str]]:
    """Blendshape weights (n_frames, n_shapes) for ``stream`` and a list of warnings.

    ``shapes_metadata[i]`` is shape i's metadata (module docstring). Warnings, one line each:
    shapes without a binding; FAPs the stream sends that no shape stands for (with the number
    of frames they are sent in; the rotations 23-26/48-50 are then in :func:`rotations`);
    visemes/expressions selected with no shape; unsupported def/init flags; weights outside
    their expected range (kept, never clamped).
    """
    bindings = [parse_shape_metadata(m, i) for i, m in enumerate(shapes_metadata)]
    n_frames = stream.n_frames
    weights = np.zeros((n_frames, len(bindings)))
    warnings: list[str] = []

    unbound = [i for i, b in enumerate(bindings) if b.kind is None]
    if unbound:
        warnings.append(f"{len(unbound)} shape(s) carry no 'fap', 'viseme' or 'expression' "
                        f"metadata and are not driven (weight 0): shapes "
                        f"{', '.join(map(str, unbound))}")

    # -- low-level FAPs
    raw_matrix = stream.low_level_matrix()
    values = _fill(raw_matrix, masked)
    counts = stream.masked_counts()
    by_fap: dict[int, list[int]] = {}
    for i, b in enumerate(bindings):
        if b.kind == "fap":
            by_fap.setdefault(b.code, []).append(i)
    low_bound: dict[int, float] = {}
    for fap, members in by_fap.items():
        v = values[:, fap - 1]
        signs = {np.sign(bindings[i].amplitude) for i in members}
        two_sided = len(signs) == 2
        for i in members:
            a = bindings[i].amplitude
            if two_sided:
                weights[:, i] = np.where(np.sign(v) == np.sign(a), v / a, 0.0)
                low_bound[i] = 0.0
            else:
                weights[:, i] = v / a
                low_bound[i] = 0.0 if fap in UNIDIRECTIONAL else -1.0
            if fap in UNIDIRECTIONAL and a < 0:
                warnings.append(f"shape {i} ({bindings[i].describe()}): FAP {fap} is "
                                f"unidirectional (values >= 0), a negative amplitude only "
                                f"plays values of the wrong sign")
    for fap, count in counts.items():
        if fap <= 2 or fap in by_fap:
            continue
        sent = raw_matrix[:, fap - 1]
        nonzero = int(np.count_nonzero(sent[~np.isnan(sent)]))
        line = (f"FAP {fap} {FAPS[fap].name}: sent in {count} of {n_frames} frames "
                f"(non-zero in {nonzero}), no shape stands for it")
        if fap in ROTATION_FAPS:
            line += f"; it is a rotation: see rotations(stream)['{FAPS[fap].name}']"
        warnings.append(line)

    # -- high-level FAPs
    for kind, attr, table, weigh in (
            ("viseme", "viseme", VISEMES, lambda p: viseme_weights(p[0], p[1], p[2])),
            ("expression", "expression", EXPRESSIONS,
             lambda p: expression_weights(p[0], p[1], p[2], p[3]))):
        raw = [getattr(f, attr) for f in stream.frames]
        payloads = _held(raw, masked)
        members: dict[int, list[int]] = {}
        for i, b in enumerate(bindings):
            if b.kind == kind:
                members.setdefault(b.code, []).append(i)
                low_bound[i] = 0.0
        unplayed: dict[int, int] = {}
        for row, payload in enumerate(payloads):
            if payload is None:
                continue
            for code, w in weigh(payload).items():
                for i in members.get(code, ()):
                    weights[row, i] += w
                if code != 0 and w > 0 and code not in members:
                    unplayed[code] = unplayed.get(code, 0) + 1
        for code, count in sorted(unplayed.items()):
            label = table[code].label if kind == "viseme" else table[code].name
            warnings.append(f"{kind} {code} {label}: weight > 0 in {count} of {n_frames} "
                            f"frames, no shape stands for it")
        flags = (("viseme_def", 3),) if kind == "viseme" else (("init_face", 4),
                                                               ("expression_def", 5))
        for name, position in flags:
            set_in = sum(1 for p in raw if p is not None and p[position])
            if set_in:
                warnings.append(f"{name} = 1 in {set_in} frame(s): not supported, played as an "
                                f"ordinary {kind} (the flag asks the decoder to (re)define its "
                                f"{kind} tables from the stream)")

    for i, b in enumerate(bindings):
        if i in low_bound:
            line = _range_warning(i, b, weights[:, i], low_bound[i], stream)
            if line:
                warnings.append(line)
    return weights, warnings
