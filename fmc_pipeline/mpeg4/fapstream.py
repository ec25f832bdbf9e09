"""ASCII FAP stream files (``.fap``), reference section E: read, write, and a dense view.

File layout (reference E1)::

    # comment lines start with '#'
    <version> <name> <fps> <nframes>          header; the name may contain spaces (Greta)
    <68 mask entries 0/1, FAP 1..68>          per frame: the mask line ...
    <frame_no> <values of the masked FAPs>    ... and the value line, in FAP order

A masked FAP 1 (viseme) takes 4 integers ``viseme_select1 viseme_select2 viseme_blend
viseme_def``, a masked FAP 2 (expression) 6 integers ``expression_select1 expression_intensity1
expression_select2 expression_intensity2 init_face expression_def``, every other FAP one number.

What the reader accepts, beyond the strict layout:

* versions 2.0, 2.1 and 2.2 (the version string is kept as written);
* the header's fps and frame count are the LAST two tokens, everything between the version and
  them is the name (Greta writes names with spaces);
* a 69th mask entry if it is 0 (Greta counts a phantom FAP 0), LF or CRLF, spaces or tabs,
  blank lines and ``#`` comment lines anywhere;
* decimal values (Xface reads them with ``atof``): kept as floats; the high-level fields must be
  integers;
* frames numbered from 0 or from 1, with gaps: ``FapFrame.index`` is the file's frame number minus
  the number of the file's first frame, which is kept as ``FapStream.first_frame``. A gap
  (skipped frames) stays a gap; ``FapStream.filled()`` closes them. The header's frame count
  must equal the number of frames in the file or their span (last - first + 1).

Values are NOT rescaled. In particular VREng divides every value of a version-2.0 file by 20
("I can't explain why", reference section C / Disagreements); here a 2.0 file's values are kept
as written and ``FapStream.version`` says "2.0". To play a file the way VREng does, use
``stream.scaled(1 / VRENG_V20_DIVISOR)``. (The 2.0 files in shared/data, e.g. VREng's jag.fap,
have magnitudes typical of plain FAPU counts: head yaw up to 56298 AU = 0.56 rad, open_jaw up to
573 MNS; divided by 20 they would be tiny.)

The writer emits the most portable form: version 2.1, no comments, whitespace in the name
replaced by ``_`` ("unnamed" when empty), 68-entry masks, consecutive frame numbers from 0,
integers wherever a value is integral, the shortest exact decimal otherwise, LF line ends.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from numbers import Integral, Real
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .. import budgets
from ..errors import AssetError, OutputError
from ..io import trust
from ..io.atomic import atomic_write_text
from .faps import FAPS

N_FAPS = 68
SUPPORTED_VERSIONS = ("2.0", "2.1", "2.2")
WRITE_VERSION = "2.1"
VRENG_V20_DIVISOR = 20.0  # VREng's bap.cpp: FAPV20_DIV; see the module docstring


class VisemeFap(NamedTuple):
    """The 4 fields of FAP 1, in file order (reference B1)."""

    select1: int
    select2: int
    blend: int
    viseme_def: int = 0


class ExpressionFap(NamedTuple):
    """The 6 fields of FAP 2, in file order (reference B2)."""

    select1: int
    intensity1: int
    select2: int
    intensity2: int
    init_face: int = 0
    expression_def: int = 0


# (field name, low, high) in file order; ranges from the reference encoder's set_ve_ranges.
_VISEME_FIELDS = (("viseme_select1", 0, 14), ("viseme_select2", 0, 14),
                  ("viseme_blend", 0, 63), ("viseme_def", 0, 1))
_EXPRESSION_FIELDS = (("expression_select1", 0, 6), ("expression_intensity1", 0, 63),
                      ("expression_select2", 0, 6), ("expression_intensity2", 0, 63),
                      ("init_face", 0, 1), ("expression_def", 0, 1))


def _high_level_problem(values, fields) -> str | None:
    """Why ``values`` is not a valid FAP 1/2 payload, or None."""
    if len(values) != len(fields):
        return f"needs {len(fields)} fields ({' '.join(f[0] for f in fields)}), got {len(values)}"
    for value, (name, low, high) in zip(values, fields, strict=True):
        if isinstance(value, bool) or not isinstance(value, Integral) or not low <= value <= high:
            return f"{name} must be an integer in {low}..{high}, got {value!r}"
    return None


@dataclass(frozen=True)
class FapFrame:
    """One frame of a FAP stream.

    index : frame number, 0-based (the file's number minus ``FapStream.first_frame``).
    values : FAP number (3..68) -> value in that FAP's unit (FAPU count, or AU = 1e-5 rad),
        for the low-level FAPs masked in this frame only. Kept sorted by FAP number; treat as
        read-only.
    viseme : FAP 1 if masked in this frame, else None.
    expression : FAP 2 if masked in this frame, else None.
    """

    index: int
    values: dict[int, float] = field(default_factory=dict)
    viseme: VisemeFap | None = None
    expression: ExpressionFap | None = None

    def __post_init__(self):
        where = f"frame {self.index}"
        if isinstance(self.index, bool) or not isinstance(self.index, Integral) or self.index < 0:
            raise AssetError(f"frame index must be a non-negative integer, got {self.index!r}",
                             field="frame")
        object.__setattr__(self, "index", int(self.index))
        if not isinstance(self.values, Mapping):
            raise AssetError(f"values must be a mapping FAP number -> value, got "
                             f"{type(self.values).__name__}", field=where)
        clean: dict[int, float] = {}
        for number in sorted(self.values):
            value = self.values[number]
            if isinstance(number, bool) or not isinstance(number, Integral) \
                    or not 3 <= number <= N_FAPS:
                raise AssetError(f"low-level FAP numbers are 3..68, got {number!r} (FAP 1 and 2 "
                                 f"go in viseme / expression)", field=where)
            if isinstance(value, bool) or not isinstance(value, Real) \
                    or not math.isfinite(value):
                raise AssetError(f"FAP {number} value must be a finite number, got {value!r}",
                                 field=where)
            clean[int(number)] = float(value)
        object.__setattr__(self, "values", clean)
        for name, cls, fields in (("viseme", VisemeFap, _VISEME_FIELDS),
                                  ("expression", ExpressionFap, _EXPRESSION_FIELDS)):
            payload = getattr(self, name)
            if payload is None:
                continue
            payload = tuple(payload)
            problem = _high_level_problem(payload, fields)
            if problem:
                raise AssetError(f"{name} {problem}", field=where)
            object.__setattr__(self, name, cls(*(int(v) for v in payload)))

    @property
    def mask(self) -> tuple[int, ...]:
        """68 entries, 1 where FAP 1..68 is present in this frame."""
        present = set(self.values)
        if self.viseme is not None:
            present.add(1)
        if self.expression is not None:
            present.add(2)
        return tuple(int(n in present) for n in range(1, N_FAPS + 1))


@dataclass(frozen=True)
class FapStream:
    """A FAP stream as read from / written to a ``.fap`` file.

    version : header version as written ("2.0", "2.1", "2.2"); values are never rescaled for it.
    name : header name (may contain spaces when read; the writer replaces them).
    fps : frames per second; frame ``index`` plays at ``index / fps`` seconds.
    frames : in increasing ``index`` order; gaps are skipped frames.
    first_frame : the file's number of its first frame (0 or 1 in practice).
    """

    version: str
    name: str
    fps: float
    frames: tuple[FapFrame, ...] = ()
    first_frame: int = 0

    def __post_init__(self):
        if not isinstance(self.version, str) or not self.version:
            raise AssetError(f"version must be a non-empty string, got {self.version!r}",
                             field="version")
        if not isinstance(self.name, str):
            raise AssetError(f"name must be a string, got {self.name!r}", field="name")
        if isinstance(self.fps, bool) or not isinstance(self.fps, Real) \
                or not (math.isfinite(self.fps) and self.fps > 0):
            raise AssetError(f"fps must be a positive finite number, got {self.fps!r}",
                             field="fps")
        object.__setattr__(self, "fps", float(self.fps))
        if isinstance(self.first_frame, bool) or not isinstance(self.first_frame, Integral) \
                or self.first_frame < 0:
            raise AssetError(f"first_frame must be a non-negative integer, got "
                             f"{self.first_frame!r}", field="first_frame")
        object.__setattr__(self, "first_frame", int(self.first_frame))
        frames = tuple(self.frames)
        previous = -1
        for frame in frames:
            if not isinstance(frame, FapFrame):
                raise AssetError(f"frames must be FapFrame objects, got "
                                 f"{type(frame).__name__}", field="frames")
            if frame.index <= previous:
                raise AssetError(f"frame indices must increase, got {frame.index} after "
                                 f"{previous}", field="frames")
            previous = frame.index
        object.__setattr__(self, "frames", frames)

    @property
    def n_frames(self) -> int:
        """Number of frames present (rows of the dense views)."""
        return len(self.frames)

    def indices(self) -> np.ndarray:
        """(n_frames,) int: each row's frame index."""
        return np.array([f.index for f in self.frames], dtype=np.int64)

    def times(self) -> np.ndarray:
        """(n_frames,) float: each row's time in seconds, ``index / fps``."""
        return self.indices() / self.fps

    @property
    def has_gaps(self) -> bool:
        """True if some frame between 0 and the last index is skipped."""
        return any(f.index != k for k, f in enumerate(self.frames))

    def low_level_matrix(self) -> np.ndarray:
        """(n_frames, 68) float: column j is FAP j+1; NaN where a FAP is masked out.

        Columns 0 and 1 (FAP 1 and 2, the high-level FAPs) are always NaN: see ``frames``.
        Rows are the frames present, in order (see :meth:`indices` when there are gaps).
        """
        out = np.full((len(self.frames), N_FAPS), np.nan)
        for row, frame in enumerate(self.frames):
            for number, value in frame.values.items():
                out[row, number - 1] = value
        return out

    def masked_counts(self) -> dict[int, int]:
        """FAP number -> number of frames in which it is present (only FAPs present at all)."""
        counts: dict[int, int] = {}
        for frame in self.frames:
            for number, flag in enumerate(frame.mask, start=1):
                if flag:
                    counts[number] = counts.get(number, 0) + 1
        return dict(sorted(counts.items()))

    def filled(self) -> FapStream:
        """A gap-free copy: each skipped frame repeats the frame before it (the decoder holds
        every FAP through skipped frames); frames skipped before the first one are empty
        (neutral face)."""
        frames: list[FapFrame] = []
        previous: FapFrame | None = None
        for frame in self.frames:
            for index in range(len(frames), frame.index):
                frames.append(FapFrame(index) if previous is None
                              else replace(previous, index=index))
            frames.append(frame)
            previous = frame
        return replace(self, frames=tuple(frames))

    def scaled(self, factor: float) -> FapStream:
        """Every low-level value times ``factor`` (FAP 1/2 untouched), e.g. ``1 / 20`` to read a
        version-2.0 file as VREng does."""
        factor = float(factor)
        if not math.isfinite(factor):
            raise AssetError(f"scale factor must be finite, got {factor!r}", field="factor")
        return replace(self, frames=tuple(
            replace(f, values={n: v * factor for n, v in f.values.items()}) for f in self.frames))


# ------------------------------------------------------------------------------------ reading

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_UINT = re.compile(r"\+?\d+")
_HEADER = re.compile(r"(\S+)(?:\s+(.*?))?\s+(\S+)\s+(\S+)")
_VERSION = re.compile(r"\d+(?:\.\d+)?")
_FPS_RANGE = (0.001, 100_000.0)  # a frame a quarter hour apart .. far beyond any capture


def _fail(source: str, line: int, message: str):
    raise AssetError(message, file=source, field=f"line {line}")


def _significant(text: str) -> Iterator[tuple[int, str]]:
    """(1-based line number, line without its line end) for each non-blank, non-comment line."""
    for number, line in enumerate(text.split("\n"), start=1):
        line = line.rstrip("\r")
        stripped = line.strip()
        if stripped and not stripped.startswith("#"):
            yield number, stripped


def _parse_header(source: str, number: int, line: str) -> tuple[str, str, float, int]:
    tokens = line.split()
    if len(tokens) >= N_FAPS and all(t in ("0", "1") for t in tokens):
        _fail(source, number, f"header missing: this is a mask line ({len(tokens)} entries); "
                              f"a FAP file starts with 'version name fps nframes'")
    match = _HEADER.fullmatch(line)
    if len(tokens) < 3 or match is None:
        _fail(source, number, f"header missing or short: expected 'version name fps nframes', "
                              f"got {line[:60]!r}")
    version, name, fps_token, count_token = match.groups()
    if not _VERSION.fullmatch(version) or \
            float(version) not in tuple(float(v) for v in SUPPORTED_VERSIONS):
        hint = " (3.x is a BAP body-animation file)" if version.startswith("3") else ""
        _fail(source, number, f"unsupported FAP file version {version!r}{hint}; accepted: "
                              f"{', '.join(SUPPORTED_VERSIONS)}")
    if not _NUMBER.fullmatch(fps_token) or not (
            math.isfinite(float(fps_token)) and float(fps_token) > 0):
        _fail(source, number, f"header fps {fps_token!r} is not a positive number "
                              f"(the header is 'version name fps nframes')")
    if not _FPS_RANGE[0] <= float(fps_token) <= _FPS_RANGE[1]:
        # 1e-300 fps puts frames at 1e300 s and beyond: times overflow to inf
        _fail(source, number, f"header fps {fps_token!r} is outside {_FPS_RANGE[0]:g}.."
                              f"{_FPS_RANGE[1]:g}")
    if len(count_token) > budgets.current().digits:
        _fail(source, number, f"header frame count has {len(count_token)} digits, more than the "
                              f"digits limit of {budgets.current().digits}")
    if not _UINT.fullmatch(count_token):
        _fail(source, number, f"header frame count {count_token!r} is not a non-negative "
                              f"integer (the header is 'version name fps nframes')")
    return version, name or "", float(fps_token), int(count_token)


def _parse_mask(source: str, number: int, line: str) -> list[int]:
    tokens = line.split()
    bad = next((t for t in tokens if t not in ("0", "1")), None)
    if bad is not None:
        _fail(source, number, f"mask line: entry {bad!r} is not 0 or 1 (expected a mask line of "
                              f"68 entries; is a line missing above?)")
    if len(tokens) == N_FAPS + 1:
        if tokens[-1] != "0":
            _fail(source, number, "mask line has 69 entries and the 69th is 1: only a trailing "
                                  "0 (Greta's phantom FAP) is accepted")
        tokens = tokens[:-1]
    if len(tokens) != N_FAPS:
        _fail(source, number, f"mask line has {len(tokens)} entries, expected 68 (one per FAP)")
    return [n for n, t in enumerate(tokens, start=1) if t == "1"]


def _int_field(source: str, number: int, token: str, what: str) -> int:
    value = float(token)
    if not value.is_integer():
        _fail(source, number, f"{what} must be an integer, got {token!r}")
    return int(value)


def _parse_values(source: str, number: int, line: str, present: list[int]
                  ) -> tuple[int, FapFrame]:
    tokens = line.split()
    if not _UINT.fullmatch(tokens[0]):
        _fail(source, number, f"value line: frame number {tokens[0]!r} is not a non-negative "
                              f"integer")
    if len(tokens[0]) > budgets.current().digits:
        _fail(source, number, f"value line: frame number has {len(tokens[0])} digits, more than "
                              f"the digits limit of {budgets.current().digits}")
    frame_no = int(tokens[0])
    values = tokens[1:]
    widths = {1: len(_VISEME_FIELDS), 2: len(_EXPRESSION_FIELDS)}
    expected = sum(widths.get(n, 1) for n in present)
    if len(values) != expected:
        what = "missing values" if len(values) < expected else "too many values"
        message = (f"value line of frame {frame_no}: {what}: {len(values)} values for "
                   f"{len(present)} masked FAPs, expected {expected}")
        if len(tokens) in (N_FAPS, N_FAPS + 1) and all(t in ("0", "1") for t in tokens):
            message += " (this looks like a mask line: is a value line missing above?)"
        elif 1 in present or 2 in present:
            message += " (FAP 1 takes 4 integers, FAP 2 takes 6"
            if len(values) == len(present):
                message += "; this file gives one token per FAP, as Greta and VREng write"
            message += ")"
        _fail(source, number, message)
    for position, token in enumerate(values, start=2):
        if not _NUMBER.fullmatch(token) or not math.isfinite(float(token)):
            _fail(source, number, f"value line of frame {frame_no}: token {position} {token!r} "
                                  f"is not a (finite) number")
    cursor = 0
    low: dict[int, float] = {}
    high: dict[int, tuple] = {}
    for fap in present:
        if fap in widths:
            fields = _VISEME_FIELDS if fap == 1 else _EXPRESSION_FIELDS
            payload = tuple(_int_field(source, number, t, name) for t, (name, *_)
                            in zip(values[cursor:cursor + widths[fap]], fields, strict=True))
            problem = _high_level_problem(payload, fields)
            if problem:
                _fail(source, number, f"frame {frame_no}: FAP {fap} {FAPS[fap].name}: {problem}")
            high[fap] = payload
            cursor += widths[fap]
        else:
            low[fap] = float(values[cursor])
            cursor += 1
    frame = FapFrame(frame_no, low, high.get(1), high.get(2))
    return frame_no, frame


def parse_fap(text: str, source: str = "<string>") -> FapStream:
    """Parse the text of a ``.fap`` file; errors are AssetError ``source: line N: ...``."""
    lines = _significant(text)
    first = next(lines, None)
    if first is None:
        _fail(source, 1, "header missing: the file is empty (expected 'version name fps "
                         "nframes')")
    header_line = first[0]
    version, name, fps, declared = _parse_header(source, *first)
    frame_budget = budgets.current().frames
    if declared > frame_budget:
        _fail(source, header_line, f"header declares {declared} frames, more than the frames "
                                   f"limit of {frame_budget} (raise it with --limit frames=N)")
    raw: list[tuple[int, FapFrame]] = []
    previous: int | None = None
    for mask_number, mask_line in lines:
        present = _parse_mask(source, mask_number, mask_line)
        value = next(lines, None)
        if value is None:
            _fail(source, mask_number, "mask line without a value line after it (file truncated?)")
        value_number, value_line = value
        frame_no, frame = _parse_values(source, value_number, value_line, present)
        if frame_no - (raw[0][0] if raw else frame_no) >= frame_budget:
            # filled() would make every skipped frame: a jump to 10^8 is 10^8 frames
            _fail(source, value_number, f"frame number {frame_no} spans more than the frames "
                                        f"limit of {frame_budget} frames (raise it with --limit "
                                        f"frames=N)")
        if previous is not None and frame_no <= previous:
            _fail(source, value_number, f"frame number {frame_no} after {previous}: frame numbers "
                                        f"must increase")
        previous = frame_no
        raw.append((frame_no, frame))
    base = raw[0][0] if raw else 0
    count = len(raw)
    span = raw[-1][0] - base + 1 if raw else 0
    if declared not in (count, span):
        numbered = f", numbered {base}..{raw[-1][0]}" if raw else ""
        _fail(source, header_line, f"header says {declared} frames, the file holds {count}"
                                   f"{numbered}")
    frames = tuple(replace(frame, index=no - base) for no, frame in raw)
    return FapStream(version, name, fps, frames, base)


def read_fap(path: str | os.PathLike) -> FapStream:
    """Read a ``.fap`` file (see the module docstring for what is accepted)."""
    path = Path(path)
    try:
        data = trust.read_bytes(path)
    except AssetError as exc:
        raise AssetError(f"cannot read FAP file: {exc.bare_message}", file=str(path)) from None
    if b"\0" in data:
        line = data[:data.index(b"\0")].count(b"\n") + 1
        _fail(str(path), line, "binary data (NUL byte): not an ASCII FAP file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        text = data.decode("latin-1")  # header names from Windows tools; numbers are ASCII
    return parse_fap(text, str(path))


# ------------------------------------------------------------------------------------ writing

def _format_number(value: float) -> str:
    """An integer where the value is integral, else the shortest decimal that reads back exactly."""
    if value.is_integer() and abs(value) < 1e15:
        return str(int(value))
    return repr(value)


def _header_name(name: str) -> str:
    return re.sub(r"\s+", "_", name.strip()) or "unnamed"


def format_fap(stream: FapStream) -> str:
    """The ``.fap`` text :func:`write_fap` writes. The stream must be gap-free from frame 0."""
    if stream.has_gaps:
        missing = next(k for k, f in enumerate(stream.frames) if f.index != k)
        raise OutputError(f"the stream skips frame {missing}: the writer numbers frames "
                          f"consecutively from 0; call stream.filled() first", field="frames")
    header = (f"{WRITE_VERSION} {_header_name(stream.name)} {_format_number(stream.fps)} "
              f"{len(stream.frames)}")
    lines = [header]
    for frame in stream.frames:
        lines.append(" ".join(str(m) for m in frame.mask))
        parts: list[str] = [str(frame.index)]
        if frame.viseme is not None:
            parts += (str(v) for v in frame.viseme)
        if frame.expression is not None:
            parts += (str(v) for v in frame.expression)
        parts += (_format_number(v) for v in frame.values.values())
        lines.append(" ".join(parts))
    return "\n".join(lines) + "\n"


def write_fap(path: str | os.PathLike, stream: FapStream) -> None:
    """Write ``stream`` atomically as a version-2.1 ``.fap`` file (see the module docstring).

    Round trip: ``read_fap`` gives back an equal stream, except that version becomes "2.1",
    the name loses its whitespace and first_frame becomes 0. Note that writing a "2.0" stream
    as 2.1 changes its meaning for VREng, which divides 2.0 values by 20 and 2.1 values by 1.
    """
    text = format_fap(stream)
    try:
        atomic_write_text(path, text)
    except OSError as exc:
        raise OutputError(f"cannot write FAP file: {exc.strerror or exc}",
                          file=str(path)) from exc

