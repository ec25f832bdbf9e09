"""Array sizes of a binary USD layer (.usdc, or one inside a .usdz), read before usd-core opens it.

A crate file stores int and float arrays compressed: 10^8 zero pointIndices fit in 99 KB, and
usd-core allocates the whole array when a value is read, before any check of ours can run. This
module reads only the file's table of contents and the value representations (8 bytes per
field; OpenUSD's ``crateFile.cpp`` is the format's reference) and refuses a layer whose
compressed arrays declare more elements than the budget allows, so nothing is unpacked.

Written by hand because no library reads a crate's structure without unpacking its values (the
Python bindings only give values, after decompression); ``lz4`` decompresses the one compressed
table needed (``TfFastCompression`` is LZ4 blocks behind a one-byte chunk count).

The rule (decision 011): a compressed array may hold at most 8 x the points the layer stores in
its uncompressed vector arrays (crate never compresses vectors, so those are backed by bytes
present in the file), with a floor of ``FLOOR_POINTS`` (a layer of overrides stores no points),
and never more than 8 x the ``vertices`` budget: the same 8 x cap the reader applies after
reading, now before anything is allocated.
"""

from __future__ import annotations

import mmap
import os
import struct
import zipfile
from pathlib import Path

import lz4.block

from .. import budgets
from ..errors import AssetError

MAGIC = b"PXR-USDC"
FLOOR_POINTS = 65_536
_HEADER = struct.Struct("<8s8sq")  # magic, version bytes (major, minor, patch, ...), toc offset
_SECTION = struct.Struct("<16sqq")  # name, start, size
_COMPRESSIBLE = {3: "int", 4: "uint", 5: "int64", 6: "uint64", 7: "half", 8: "float",
                 9: "double"}
_VECTOR_BYTES = {23: 24, 24: 12, 25: 6}  # Vec3d, Vec3f, Vec3h: what points are stored as
_TIME_SAMPLES = 46
# Values that are a uint64 count then that many items of at least this many bytes (usd-core
# sizes its vector from the count before it reads): Dictionary, PathVector, TokenVector,
# VariantSelectionMap, DoubleVector, LayerOffsetVector, StringVector
_COUNTED = {31: 4, 40: 4, 41: 4, 45: 8, 48: 8, 49: 16, 50: 4}
# List ops: a header byte, then one counted list per flag: item bytes (0: variable, >= 4)
_LIST_OPS = {32: 4, 33: 4, 34: 4, 35: 0, 36: 4, 37: 8, 38: 4, 39: 8, 54: 0, 55: 0}
_MIN_COMPRESSED = 16  # shorter arrays are stored uncompressed even when flagged
_LZ4_MAX_RATIO = 255  # an LZ4 block expands at most ~255 x: bounds a declared table size
_ARRAY, _INLINED, _COMPRESSED = 1 << 63, 1 << 62, 1 << 61
_PAYLOAD = (1 << 48) - 1


class _Crate:
    """The crate bytes ``data[start:start + size]`` (offsets in the file are relative to
    ``start``: a .usdz member is a crate at an offset)."""

    def __init__(self, data, start: int, size: int, file: str, field: str):
        self.data, self.start, self.size, self.file, self.field = data, start, size, file, field

    def fail(self, message: str) -> AssetError:
        return AssetError(message, file=self.file, field=self.field)

    def malformed(self, what: str) -> AssetError:
        """A structure usd-core could not read either (it would refuse the layer too)."""
        return self.fail(f"cannot open as USD: truncated or malformed crate: {what}")

    def unpack(self, fmt: struct.Struct | str, offset: int):
        layout = fmt if isinstance(fmt, struct.Struct) else struct.Struct(fmt)
        if not 0 <= offset <= self.size - layout.size:
            raise self.malformed(f"offset {offset} is outside its {self.size} bytes")
        return layout.unpack_from(self.data, self.start + offset)

    def u64(self, offset: int) -> int:
        return self.unpack("<Q", offset)[0]

    def bytes(self, offset: int, length: int) -> bytes:
        if not (0 <= offset and 0 <= length <= self.size - offset):
            raise self.malformed(f"{length} bytes at {offset} are outside its "
                            f"{self.size} bytes")
        return bytes(self.data[self.start + offset:self.start + offset + length])


def check_layer(path: str | os.PathLike[str], file: str) -> None:
    """Refuse ``path`` (a layer about to be opened) when a binary layer in it declares compressed
    arrays over the budget; text layers (.usda) are parsed by usd-core within their own size."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            if os.fstat(handle.fileno()).st_size < len(MAGIC):
                return
            with mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ) as data:
                if data[:len(MAGIC)] == MAGIC:
                    _check(_Crate(data, 0, len(data), file, f"{path.name}: crate"))
                elif data[:4] == b"PK\x03\x04":
                    _check_package(path, data, file)
    except OSError:
        return  # usd-core reports an unreadable layer in its own words


def _check_package(path: Path, data, file: str) -> None:
    """Every crate stored in a .usdz (a zip whose members are stored, not deflated)."""
    try:
        members = zipfile.ZipFile(path).infolist()
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, struct.error,
            NotImplementedError):
        return  # usd-core refuses a broken package itself
    for member in members:
        if member.compress_type != zipfile.ZIP_STORED or member.file_size < len(MAGIC):
            continue
        local = member.header_offset
        if local + 30 > len(data):
            continue
        name_length, extra_length = struct.unpack_from("<HH", data, local + 26)
        start = local + 30 + name_length + extra_length
        if start + member.file_size <= len(data) and \
                data[start:start + len(MAGIC)] == MAGIC:
            _check(_Crate(data, start, member.file_size, file,
                          f"{path.name}[{member.filename}]: crate"))


def _check(crate: _Crate) -> None:
    reps = _field_reps(crate)
    reps += _time_sample_reps(crate, reps)
    _check_counted(crate, reps)
    compressed, points = _arrays(crate, reps)
    budget = budgets.current().vertices
    cap = 8 * min(max(points, FLOOR_POINTS), budget)
    for count, kind in compressed:
        if count > cap:
            limit = (f"8 x the vertices limit ({cap}; raise it with --limit vertices=N if the "
                     "input is trusted)") if cap == 8 * budget else \
                f"8 x max(the {points} points this layer stores, {FLOOR_POINTS})"
            raise crate.fail(f"a compressed {kind} array declares {count} elements, more than "
                             f"{limit}; refused before it is unpacked")


def _version(crate: _Crate) -> tuple[int, int, int]:
    magic, version, _ = crate.unpack(_HEADER, 0)
    return version[0], version[1], version[2]


def _sections(crate: _Crate) -> dict[str, tuple[int, int]]:
    _, _, toc = crate.unpack(_HEADER, 0)
    count = crate.u64(toc)
    if count > 64:
        raise crate.malformed(f"{count} sections")
    sections = {}
    for i in range(count):
        name, start, size = crate.unpack(_SECTION, toc + 8 + i * _SECTION.size)
        if not (0 <= start and 0 <= size <= crate.size - start):
            # usd-core would map or prefetch the range it declares (and say so on stderr)
            raise crate.malformed(f"section {i} spans bytes {start}..{start + size} of "
                                  f"{crate.size}")
        sections[name.split(b"\0", 1)[0].decode("ascii", "replace")] = (start, size)
    return sections


def _decompress(crate: _Crate, blob: bytes, size: int) -> bytes:
    """``TfFastCompression``: byte 0 is the chunk count (0: one LZ4 block follows), else each
    chunk is an int32 length and an LZ4 block."""
    if not blob:
        raise crate.malformed("empty compressed table")
    try:
        if blob[0] == 0:
            out = lz4.block.decompress(blob[1:], uncompressed_size=size)
        else:
            parts, at = [], 1
            for _ in range(blob[0]):
                (length,) = struct.unpack_from("<i", blob, at)
                parts.append(lz4.block.decompress(blob[at + 4:at + 4 + length],
                                                  uncompressed_size=size - sum(map(len, parts))))
                at += 4 + length
            out = b"".join(parts)
    except (lz4.block.LZ4BlockError, struct.error, ValueError) as exc:
        raise crate.malformed(f"{exc}") from None
    if len(out) != size:
        raise crate.malformed(f"a table holds {len(out)} bytes, {size} declared")
    return out


def _field_reps(crate: _Crate) -> list[int]:
    """The value representation of every field (FIELDS section, crate 0.4.0 and later)."""
    major, minor, _ = _version(crate)
    if (major, minor) < (0, 4):
        raise crate.fail(f"crate version {major}.{minor} predates compressed tables and cannot "
                         "be bounded before reading; re-save the layer with a current USD")
    section = _sections(crate).get("FIELDS")
    if section is None:
        raise crate.malformed("no FIELDS section")
    start, size = section
    fields = crate.u64(start)
    at = start + 8
    at += 8 + crate.u64(at)  # the fields' token indices (compressed ints): not needed
    reps_size = crate.u64(at)
    if reps_size > start + size - at - 8 or fields * 8 > _LZ4_MAX_RATIO * reps_size + 64:
        raise crate.malformed(f"{fields} fields in a table of {reps_size} bytes")
    raw = _decompress(crate, crate.bytes(at + 8, reps_size), fields * 8)
    return list(struct.unpack(f"<{fields}Q", raw))


def _time_sample_reps(crate: _Crate, reps: list[int]) -> list[int]:
    """The value reps of every time-sampled value (each sample can be an array of its own)."""
    found = []
    for rep in dict.fromkeys(reps):
        if (rep >> 48) & 0xFF != _TIME_SAMPLES or rep & (_INLINED | _ARRAY):
            continue
        at = rep & _PAYLOAD
        times = at + crate.unpack("<q", at)[0]  # an offset to the times' rep, from here
        found.append(crate.u64(times))
        values = times + 8
        values += crate.unpack("<q", values)[0]  # an offset to the values, from here
        count = crate.u64(values)
        if count * 8 > crate.size - values - 8:
            raise crate.malformed(f"{count} time samples in {crate.size} bytes")
        found += struct.unpack(f"<{count}Q", crate.bytes(values + 8, count * 8))
    return found


def _check_counted(crate: _Crate, reps: list[int]) -> None:
    """Vectors, dictionaries and list ops declare a count that must fit in the bytes after it
    (a 1 KB layer declared 251,658,245 tokens: usd-core reserved 2 GB before reading)."""
    for rep in dict.fromkeys(reps):
        kind, offset = (rep >> 48) & 0xFF, rep & _PAYLOAD
        if rep & (_INLINED | _ARRAY) or offset == 0:
            continue
        if kind in _COUNTED:
            _fits(crate, offset, _COUNTED[kind], kind)
        elif kind in _LIST_OPS:
            (header,) = crate.unpack("<B", offset)
            at, size = offset + 1, _LIST_OPS[kind]
            for _ in range(bin(header & 0b1111110).count("1")):
                count = _fits(crate, at, size or 4, kind)
                if not size:
                    break  # items of varying size: the next list cannot be found
                at += 8 + count * size


def _fits(crate: _Crate, at: int, item: int, kind: int) -> int:
    count = crate.u64(at)
    if count * item > crate.size - at - 8:
        raise crate.malformed(f"a value of type {kind} declares {count} items of {item}+ "
                              f"bytes at {at}, beyond the file's {crate.size} bytes")
    return count


def _arrays(crate: _Crate, reps: list[int]) -> tuple[list[tuple[int, str]], int]:
    """(declared count, element type) of every compressed array, and the largest uncompressed
    vector array (the points the layer stores)."""
    wide = _version(crate) >= (0, 7, 0)  # array counts were uint32 before 0.7.0
    compressed, points = [], 0
    for rep in reps:  # repeats kept: every field that names an array unpacks it
        kind = (rep >> 48) & 0xFF
        offset = rep & _PAYLOAD
        if not rep & _ARRAY or rep & _INLINED or offset == 0:
            continue
        count = crate.u64(offset) if wide else crate.unpack("<I", offset)[0]
        if rep & _COMPRESSED and kind in _COMPRESSIBLE and count >= _MIN_COMPRESSED:
            compressed.append((count, _COMPRESSIBLE[kind]))
        elif kind in _VECTOR_BYTES and count * _VECTOR_BYTES[kind] <= crate.size - offset:
            points = max(points, count)
    return compressed, points
