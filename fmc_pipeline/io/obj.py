"""Wavefront OBJ reader and writer that keep every vertex where the file put it.

Hand-written on purpose: trimesh's OBJ loader splits vertices on UV seams (ICT's
generic_neutral_mesh.obj has 26,719 ``v`` lines, trimesh returns 257,701 vertices) and reorders
them, while blendshape OBJs are matched to their neutral by vertex order alone. Here vertex ``i``
is always the file's ``i``-th ``v`` statement.

Groups: every ``o`` name, ``g`` name and ``usemtl`` material becomes a ``Mesh.groups`` entry (one
namespace; equal names merge), holding the sorted vertices its faces reference.

Blendshape files written by :func:`write_obj` sit next to the neutral as
``<stem>_<shape>.obj`` (see :func:`shape_file_path`).
"""

from __future__ import annotations

import os
import re
from array import array
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from .. import budgets
from ..errors import AssetError, OutputError
from ..model import BlendShape, FaceAsset, Mesh
from . import Adapter, ReadOptions, register, trust
from .atomic import atomic_write_files

# surrogateescape: names in legacy 8-bit encodings survive a read/write round trip byte for byte.
_ENCODING = ("utf-8", "surrogateescape")
_GROUPING = ("o", "g", "usemtl", "s")
_TWO_SLASHES = re.compile(r"/[^\s/]*/")
_THREE_SLASHES = re.compile(r"/[^\s/]*/[^\s/]*/")
_INT = re.compile(r"[+-]?[0-9]{1,18}")  # 18 digits: no int64 overflow
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")
_CHUNK = 8_192  # statements parsed per bulk call: an error surfaces within this many
_BLOCK = 2**20  # bytes read and decoded at a time


@dataclass(frozen=True, eq=False)
class ObjDocument:
    """What :func:`write_obj` needs to put back everything the mesh does not hold.

    Face arrays describe the whole file (0-based, -1 = no texcoord/normal); ``source_*`` say
    which of its vertices and faces the returned mesh kept (faces None = all).
    """

    path: str
    lines: list[str]                 # statements, ``\\`` continuations joined
    vertex_lines: np.ndarray         # index into ``lines`` of each ``v``
    vertex_tails: dict[int, str]     # text after x y z (w, vertex colours) by file vertex
    texcoord_lines: list[str]
    normal_lines: list[str]
    mtllibs: list[str]
    states: list[tuple]              # (o, g names, material, smoothing), first-seen order
    face_states: np.ndarray          # (F,) index into ``states``
    face_counts: np.ndarray
    face_vertices: np.ndarray
    face_texcoords: np.ndarray
    face_normals: np.ndarray
    source_vertex_indices: np.ndarray
    source_face_indices: np.ndarray | None
    mesh_counts: np.ndarray          # the returned mesh's topology, to tell whether it changed
    mesh_indices: np.ndarray
    shape_paths: dict[str, str]

    @property
    def vertex_count(self) -> int:
        """Number of ``v`` statements in the file (before any selection)."""
        return len(self.vertex_lines)

    def mesh_pieces(self) -> list[tuple[str, np.ndarray]]:
        """The file's meshes, as a glTF's nodes are (for the role defaults, cloning/roles.py,
        and the writers of other formats): the ``o`` objects, else the ``g`` groups, else the
        ``usemtl`` materials, the first kind that splits the whole file into two or more
        pieces sharing no vertex (every face under exactly one name of that kind, every vertex
        used); (name, vertex indices) each, in first-seen order. Groups that share vertices
        (materials meeting at a seam, a face in two ``g`` groups) are no pieces: [] (the file
        is then one mesh), as for a read of some of the file's groups."""
        if self.source_face_indices is not None or not len(self.face_counts):
            return []
        n = self.vertex_count
        corner_face = np.repeat(np.arange(len(self.face_counts)), self.face_counts)
        corner_state = self.face_states[corner_face]
        for kind in range(3):
            labels = [(obj, grp[0] if len(grp) == 1 else None, mtl)[kind]
                      for obj, grp, mtl, _ in self.states]
            used = np.unique(self.face_states)
            if any(not labels[s] for s in used):
                continue
            names = list(dict.fromkeys(labels[s] for s in used))
            if len(names) < 2:
                continue
            label_of_state = np.array([names.index(x) if x in names else -1 for x in labels])
            label = label_of_state[corner_state]
            low = np.full(n, len(names))
            high = np.full(n, -1)
            np.minimum.at(low, self.face_vertices, label)
            np.maximum.at(high, self.face_vertices, label)
            if (high < 0).any() or (low != high).any():
                continue
            return [(name, np.flatnonzero(low == k)) for k, name in enumerate(names)]
        return []


@dataclass
class _Scan:
    """What one streamed pass keeps: the statements (for the writer's template), where each
    kind of statement sits, and the numbers parsed chunk by chunk (the tokens are dropped)."""

    lines: list[str]
    numbers: list[int] | None
    points: np.ndarray            # (N, 3) of the ``v`` statements
    tails: dict[int, str]
    v_pos: array
    vt_pos: array
    vn_pos: array
    f_counts: np.ndarray          # corners per ``f``
    f_corners: list               # (values, present) per v / vt / vn, as _corner_fields
    f_pos: array
    f_state: array
    states: list[tuple]
    mtllib_pos: array
    first_object: str | None

    def line_no(self, pos: int) -> int:
        return pos + 1 if self.numbers is None else self.numbers[pos]


# ----------------------------------------------------------------------------------- reading


def read_obj(path: Path, options: ReadOptions) -> FaceAsset:
    """Read a neutral OBJ (and its blendshape OBJs) keeping the file's vertex order."""
    path = Path(path)
    scan = _scan(path)
    points = scan.points
    counts, v, vt, vn = _faces(scan, path)
    group_faces = _group_faces(scan.states, np.asarray(scan.f_state, dtype=np.int64))
    face_sel, kept, mesh_counts, indices = _select(options.mesh, group_faces, counts, v,
                                                   len(points), path)
    face_mask = np.ones(len(counts), dtype=bool)
    if face_sel is not None:
        face_mask[:] = False
        face_mask[face_sel] = True
    groups = _groups(group_faces, face_mask, counts, v, kept, len(points))
    mesh = Mesh(points[kept], mesh_counts, indices, scan.first_object or path.stem, groups,
                str(path))
    shapes = _read_blendshapes(options.blendshapes or {}, points, kept, path)
    doc = ObjDocument(
        str(path), scan.lines, np.asarray(scan.v_pos, dtype=np.int64), scan.tails,
        [scan.lines[i].strip() for i in scan.vt_pos], [scan.lines[i].strip() for i in scan.vn_pos],
        [scan.lines[i].strip() for i in scan.mtllib_pos], scan.states,
        np.asarray(scan.f_state, dtype=np.int64), counts, v, vt, vn, kept, face_sel,
        mesh.face_vertex_counts, mesh.face_vertex_indices,
        {s.name: s.metadata["source"] for s in shapes})
    return FaceAsset(mesh, shapes, str(path), "obj", doc)


def _line_blocks(path: Path) -> Iterator[tuple[list[str], bool]]:
    """The file's lines in blocks of about 1 MB, streamed (split on ``\\n`` only, as
    ``str.split``: form feeds etc. must not shift line numbers; the last line is what follows
    the final newline, often ''), each block with whether it holds a backslash."""
    with trust.open_regular(path) as handle:
        left = os.fstat(handle.fileno()).st_size  # a file growing while read: no further
        carry, first = b"", True
        while left > 0:
            block = handle.read(min(_BLOCK, left))
            if not block:
                break
            left -= len(block)
            cut = block.rfind(b"\n") + 1
            if cut == 0:  # no line ends in this block
                carry += block
                continue
            text = (carry + block[:cut]).decode(*_ENCODING)
            carry = block[cut:]
            if first and text.startswith("\ufeff"):
                text = text[1:]
            first = False
            yield text.split("\n")[:-1], "\\" in text
        text = carry.decode(*_ENCODING)
        yield [text[1:] if first and text.startswith("\ufeff") else text], "\\" in text


def _statements(path: Path, numbers: list[int]) -> Iterator[str]:
    """Statements with ``\\`` continuations joined; ``numbers`` gets each one's first line
    number once the file has had a continuation (before that, statement i is line i + 1)."""
    pending, start, joined, count, i = None, 0, False, 0, -1
    for block, backslash in _line_blocks(path):
        if pending is None and not joined and not backslash:
            count += len(block)
            i += len(block)
            yield from block
            continue
        for line in block:
            i += 1
            if pending is None:
                start = i
            stripped = line.rstrip()
            if stripped.endswith("\\"):
                if not joined:
                    numbers.extend(range(1, count + 1))
                    joined = True
                pending = (pending or "") + stripped[:-1] + " "
                continue
            if joined:
                numbers.append(start + 1)
            count += 1
            yield line if pending is None else pending + line
            pending = None
    if pending is not None:
        numbers.append(start + 1)
        yield pending


class _Chunks:
    """Statements of one kind gathered ``_CHUNK`` at a time and parsed in bulk at C speed, so a
    broken statement is reported as soon as its chunk is full (not after the whole file) and
    no token list outlives its chunk."""

    def __init__(self, parse):
        self.parse, self.rows, self.pos, self.done = parse, [], [], []

    def add(self, tokens: list[str], pos: int) -> None:
        self.rows.append(tokens)
        self.pos.append(pos)
        if len(self.rows) >= _CHUNK:
            self.flush()

    def flush(self) -> None:
        if self.rows:
            self.done.append(self.parse(self.rows, self.pos))
            self.rows, self.pos = [], []


def _scan(path: Path, *, only_vertices: bool = False) -> _Scan:
    """One streamed pass over the statements, sorting them by keyword and parsing v and f
    chunk by chunk; the vertex budget is checked as ``v`` lines arrive. ``only_vertices``: a
    blendshape OBJ, whose other statements are neither kept nor checked."""
    file = str(path)
    numbers: list[int] = []
    lines: list[str] = []
    positions = {key: array("q") for key in ("v", "vt", "vn", "f", "f_state", "mtllib")}
    tails: dict[int, str] = {}
    counts = array("q")
    state_ids: dict[tuple, int] = {}
    obj = mtl = smooth = first_object = None
    grp: tuple[str, ...] = ()
    current = state_ids.setdefault((obj, grp, mtl, smooth), 0)
    cap = budgets.current().vertices

    def line_no(pos: int) -> int:
        return numbers[pos] if numbers else pos + 1

    vertices = _Chunks(lambda rows, pos: _vertex_points(rows, pos, line_no, path))
    faces = _Chunks(lambda rows, pos: _face_corners(rows, pos, line_no, path))
    v_pos, f_pos = positions["v"], positions["f"]
    for i, line in enumerate(_statements(path, numbers)):
        if not only_vertices:
            lines.append(line)
        if "#" in line:
            line = line[: line.index("#")]
        tokens = line.split()
        if not tokens:
            continue
        key = tokens[0]
        if key == "v":
            if len(v_pos) >= cap:
                raise AssetError(f"line {line_no(i)}: more than {cap} vertices exceeds the "
                                 f"vertices limit (raise it with --limit vertices=N if the "
                                 f"input is trusted)", file=file)
            if len(tokens) > 4:
                tails[len(v_pos)] = " ".join(tokens[4:])
            vertices.add(tokens, i)
            v_pos.append(i)
        elif only_vertices:
            continue
        elif key == "f":
            if len(tokens) < 4:
                raise AssetError(f"line {line_no(i)}: face has {len(tokens) - 1} vertices, "
                                 f"a polygon needs at least 3", file=file)
            faces.add(tokens, i)
            f_pos.append(i)
            counts.append(len(tokens) - 1)
            positions["f_state"].append(current)
        elif key in ("vt", "vn", "mtllib"):
            positions[key].append(i)
        elif key in _GROUPING:
            rest = line.split(None, 1)[1].strip() if len(tokens) > 1 else None
            if key == "o":
                obj = rest
                first_object = first_object or rest
            elif key == "g":
                grp = tuple(tokens[1:])
            elif key == "usemtl":
                mtl = rest
            else:
                smooth = rest
            current = state_ids.setdefault((obj, grp, mtl, smooth), len(state_ids))
    vertices.flush()
    faces.flush()
    if not v_pos:
        raise AssetError("no vertices ('v' lines): empty or not an OBJ file", file=file)
    points = np.concatenate(vertices.done)
    corners = [tuple(np.concatenate([chunk[j][k] for chunk in faces.done]) if faces.done
                     else np.zeros(0, dtype=np.int64 if k == 0 else bool) for k in (0, 1))
               for j in range(3)]
    return _Scan(lines, numbers or None, points, tails, v_pos, positions["vt"], positions["vn"],
                 np.frombuffer(counts, dtype=np.int64).copy(), corners, f_pos,
                 positions["f_state"], list(state_ids), positions["mtllib"], first_object)


def _floats(text: str) -> np.ndarray:
    """Whitespace-separated numbers at C speed; strict (ValueError on any junk)."""
    return np.fromstring(text, dtype=np.float64, sep=" ")


def _vertex_points(rows: list[list[str]], pos: list[int], line_no, path: Path) -> np.ndarray:
    """(n, 3) positions of a chunk of ``v`` statements; errors name the offending line."""
    try:
        points = _floats(" ".join([t for row in rows for t in row[1:4]]))
    except ValueError:
        points = None
    if points is None or points.size != 3 * len(rows):
        _raise_bad_vertex(rows, pos, line_no, path)
    points = points.reshape(-1, 3)
    bad = ~np.isfinite(points).all(axis=1)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        raise AssetError(f"line {line_no(pos[k])}: non-finite vertex coordinate "
                         f"'{' '.join(rows[k][1:4])}'", file=str(path))
    return points


def _raise_bad_vertex(rows, pos, line_no, path: Path) -> None:
    for row, at in zip(rows, pos):
        where = f"line {line_no(at)}"
        if len(row) < 4:
            raise AssetError(f"{where}: 'v' needs x y z, got {len(row) - 1} numbers",
                             file=str(path))
        try:
            _floats(" ".join(row[1:4]))
        except ValueError:
            raise AssetError(f"{where}: non-numeric vertex coordinate in "
                             f"'{' '.join(row[1:4])}'", file=str(path)) from None
    raise AssetError("unreadable vertex coordinates", file=str(path))  # pragma: no cover


def _face_corners(rows: list[list[str]], pos: list[int], line_no, path: Path):
    """Per corner (raw v, vt, vn) as (values, present) pairs of a chunk of ``f`` statements."""
    flat = [c for row in rows for c in row[1:]]
    try:
        return _corner_fields(flat)
    except _BadCorner as bad:
        ends = np.cumsum([len(row) - 1 for row in rows])
        face = int(np.searchsorted(ends, bad.corner, side="right"))
        raise AssetError(f"line {line_no(pos[face])}: bad face vertex "
                         f"'{flat[bad.corner]}' (expected v, v/vt, v//vn or v/vt/vn)",
                         file=str(path)) from None


def _faces(scan: _Scan, path: Path):
    """counts and 0-based v / vt / vn index per corner (-1 = none), all checked against the file."""
    counts = scan.f_counts
    elements = (("vertex", scan.v_pos), ("texture coordinate", scan.vt_pos),
                ("normal", scan.vn_pos))
    resolved = [_resolve(field, present, what, pos, counts, scan, path)
                for (field, present), (what, pos) in zip(scan.f_corners, elements)]
    if (resolved[0] < 0).any():  # pragma: no cover  (v is never optional)
        raise AssetError("face without a vertex index", file=str(path))
    return (counts, *resolved)


class _BadCorner(Exception):
    def __init__(self, corner: int):
        self.corner = corner


def _corner_fields(flat: list[str]):
    """Per corner (raw v, vt, vn) as (values, present) pairs; uniform files take a fast path."""
    n = len(flat)
    none = (np.zeros(n, dtype=np.int64), np.zeros(n, dtype=bool))
    joined = " ".join(flat)
    slashes = joined.count("/")
    if slashes == 0:
        layout, text = "v", joined
    elif slashes == n and not _TWO_SLASHES.search(joined):
        layout, text = "v/vt", joined.replace("/", " ")
    elif slashes == 2 * n and not _THREE_SLASHES.search(joined):
        doubles = joined.count("//")
        layout, text = (("v//vn", joined.replace("//", " ")) if doubles == n else
                        ("v/vt/vn", joined.replace("/", " ")) if doubles == 0 else (None, ""))
    else:
        layout, text = None, ""
    width = {"v": 1, "v/vt": 2, "v//vn": 2, "v/vt/vn": 3}.get(layout)
    if width:
        try:
            values = np.fromstring(text, dtype=np.int64, sep=" ")
        except ValueError:
            values = None
        if values is not None and values.size == width * n and _fits(values):
            cols = values.reshape(n, width).T
            present = np.ones(n, dtype=bool)
            pick = {"v": (0, None, None), "v/vt": (0, 1, None), "v//vn": (0, None, 1),
                    "v/vt/vn": (0, 1, 2)}[layout]
            return [none if c is None else (cols[c].copy(), present) for c in pick]
    return _corner_fields_slow(flat)


def _fits(values: np.ndarray) -> bool:
    """False when numpy saturated an overlong index (the slow path then names it)."""
    return values.size == 0 or int(np.abs(values).max()) < 10**18


def _corner_fields_slow(flat: list[str]):
    n = len(flat)
    values = np.zeros((3, n), dtype=np.int64)
    present = np.zeros((3, n), dtype=bool)
    for k, corner in enumerate(flat):
        parts = corner.split("/")
        if len(parts) > 3 or not parts[0]:
            raise _BadCorner(k)
        for j, part in enumerate(parts):
            if part:
                if not _INT.fullmatch(part):
                    raise _BadCorner(k)
                values[j, k] = int(part)
                present[j, k] = True
    return [(values[j], present[j]) for j in range(3)]


def _resolve(raw, present, what, element_pos, counts, scan, path) -> np.ndarray:
    """1-based and negative (relative) OBJ indices -> 0-based; -1 where the corner has none."""
    total = len(element_pos)
    out = np.where(raw > 0, raw - 1, -1)
    relative = present & (raw < 0)
    if relative.any():  # -1 is the last element defined *before* this face line
        before = np.searchsorted(np.asarray(element_pos), np.asarray(scan.f_pos))
        out = np.where(relative, np.repeat(before, counts) + raw, out)
    bad = present & ((raw == 0) | (out < 0) | (out >= total))
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        face = int(np.searchsorted(np.cumsum(counts), k, side="right"))
        pos = scan.f_pos[face]
        defined = int(np.searchsorted(np.asarray(element_pos), pos)) if raw[k] < 0 else total
        raise AssetError(f"line {scan.line_no(pos)}: {what} index {int(raw[k])} is out of range "
                         f"({defined} defined)", file=str(path))
    return np.where(present, out, -1)


def _group_faces(states: list[tuple], face_state: np.ndarray) -> dict[str, np.ndarray]:
    """Group name -> (F,) bool mask of the faces stated under it."""
    by_name: dict[str, list[int]] = {}
    for sid, (obj, grp, mtl, _smooth) in enumerate(states):
        for name in (obj, *grp, mtl):
            if name:
                by_name.setdefault(name, []).append(sid)
    return {name: np.isin(face_state, sids) for name, sids in by_name.items()}


def _select(wanted, group_faces, counts, v, n_points, path):
    """(kept faces or None, kept vertices, counts, remapped corners) for ``ReadOptions.mesh``."""
    if wanted is None:
        return None, np.arange(n_points), counts, v
    names = [wanted] if isinstance(wanted, str) else list(wanted)
    unknown = [n for n in names if n not in group_faces]
    if unknown or not names:
        available = ", ".join(sorted(group_faces)) or "(none: no o/g/usemtl statements)"
        what = f"no group named {', '.join(map(repr, unknown))}" if unknown else "empty selection"
        raise AssetError(f"{what}; available: {available}", file=str(path), field="mesh")
    face_mask = np.logical_or.reduce([group_faces[n] for n in names])
    kept, indices = _compact(n_points, v[np.repeat(face_mask, counts)])
    return np.flatnonzero(face_mask), kept, counts[face_mask], indices


def _compact(n_points: int, corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keep the referenced vertices in ascending file order; returns (kept, remapped corners)."""
    kept = np.unique(corners)
    remap = np.full(n_points, -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    return kept, remap[corners]


def _groups(group_faces, face_mask, counts, v, kept, n_points) -> dict[str, np.ndarray]:
    """Vertices (in the returned mesh's numbering) referenced by each group's selected faces."""
    remap = np.full(n_points, -1, dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    groups = {}
    for name, mask in group_faces.items():
        mask = mask & face_mask
        if mask.any():
            groups[name] = remap[np.unique(v[np.repeat(mask, counts)])]
    return groups


def _read_blendshapes(shapes: dict, neutral: np.ndarray, kept: np.ndarray,
                      neutral_path: Path) -> tuple[BlendShape, ...]:
    out = []
    for name, shape_path in shapes.items():
        shape_path = Path(shape_path)
        points = _shape_points(shape_path, len(neutral), neutral_path)
        out.append(BlendShape(name, points[kept] - neutral[kept], {"source": str(shape_path)}))
    return tuple(out)


def _shape_points(path: Path, expected: int, neutral_path: Path) -> np.ndarray:
    """Only the ``v`` lines of a blendshape OBJ (streamed like the neutral, statements not
    kept); stops at the first vertex over the neutral's count."""
    if not path.is_file():
        raise AssetError("blendshape file not found", file=str(path))
    with budgets.using(replace(budgets.current(), vertices=expected + 1)):
        try:
            points = _scan(path, only_vertices=True).points
            shown = str(len(points))
        except AssetError as exc:
            if "vertices limit" not in str(exc):
                raise
            points, shown = None, f"more than {expected + 1}"
    if points is None or len(points) != expected:
        raise AssetError(f"blendshape has {shown} vertices but the neutral {neutral_path} "
                         f"has {expected}; shape OBJs must list the same vertices in the same "
                         f"order", file=str(path))
    return points


# ----------------------------------------------------------------------------------- writing


def shape_file_path(path: str | os.PathLike, shape_name: str) -> Path:
    """Where :func:`write_obj` puts a blendshape: ``<stem>_<name><suffix>`` beside ``path``.

    Characters other than ASCII letters, digits, ``.``, ``_`` and ``-`` become ``_`` so any
    shape name is a portable file name (``smile left/1`` -> ``face_smile_left_1.obj``).
    """
    path = Path(path)
    safe = _UNSAFE.sub("_", shape_name) or "_"
    return path.with_name(f"{path.stem}_{safe}{path.suffix}")


def write_obj(path: Path, asset: FaceAsset, options: dict[str, Any]) -> list[Path]:
    """Write the neutral and one OBJ per blendshape, all with the neutral's polygons.

    When ``asset.document`` is the :class:`ObjDocument` of an unchanged topology, everything the
    source held (vt, vn, o/g/usemtl/s, mtllib, comments) is kept; a whole-file document is
    reproduced line for line except the ``v`` numbers. Either every file is written or none is
    changed (except if a final rename fails, which the pre-checks make very unlikely).
    """
    path = Path(path)
    # The folder the files end up in (the pipeline writes into a staging folder beside it).
    final = Path(options.get("final_path", path)).parent
    render = _renderer(asset, final)
    mesh = asset.mesh
    targets = [(path, mesh.points)]
    targets += [(shape_file_path(path, s.name), mesh.points + s.deltas) for s in asset.blendshapes]
    _check_targets([t for t, _ in targets], asset)
    _commit([(target, (lambda p=points: render(p))) for target, points in targets])
    return [target for target, _ in targets]


def _format_vertices(points: np.ndarray, tails: dict[int, str] | None = None,
                     source: np.ndarray | None = None) -> list[str]:
    """``v`` statements with 9 significant digits: float32 values round-trip exactly."""
    lines = ["v %.9g %.9g %.9g" % row for row in map(tuple, points.tolist())]
    if tails:
        for orig, tail in tails.items():
            k = orig if source is None else int(np.searchsorted(source, orig))
            if k < len(lines) and (source is None or source[k] == orig):
                lines[k] += " " + tail
    return lines


def _relocated(line: str, doc: ObjDocument, folder: Path) -> str:
    """An ``mtllib`` statement pointing from ``folder`` at the libraries the source used."""
    if not line.lstrip().startswith("mtllib"):
        return line
    source = Path(doc.path).parent
    names = [Path(os.path.relpath(source / name, folder)).as_posix()
             for name in line.split()[1:]]
    return " ".join(["mtllib", *names]) + ("\r" if line.endswith("\r") else "")


def _renderer(asset: FaceAsset, folder: Path) -> Callable[[np.ndarray], str]:
    """points -> file text, sharing everything but the ``v`` lines between neutral and shapes;
    material libraries stay reachable from ``folder``, where the files will be."""
    doc = _usable_document(asset)
    if doc is not None and doc.source_face_indices is None:
        doc = replace(doc, lines=[_relocated(line, doc, folder) for line in doc.lines])
        return lambda points: _render_template(doc, points)
    if doc is not None:
        doc = replace(doc, mtllibs=[_relocated(line, doc, folder) for line in doc.mtllibs])
    head, body = _structured_parts(asset.mesh, doc)
    tails = doc.vertex_tails if doc is not None else None
    source = doc.source_vertex_indices if doc is not None else None
    return lambda points: "\n".join([*head, *_format_vertices(points, tails, source), *body, ""])


def _usable_document(asset: FaceAsset) -> ObjDocument | None:
    """The source document, if it still describes this mesh's topology."""
    doc, mesh = asset.document, asset.mesh
    if not isinstance(doc, ObjDocument) or mesh.vertex_count != len(doc.source_vertex_indices):
        return None
    same = (np.array_equal(mesh.face_vertex_counts, doc.mesh_counts)
            and np.array_equal(mesh.face_vertex_indices, doc.mesh_indices))
    return doc if same else None


def _render_template(doc: ObjDocument, points: np.ndarray) -> str:
    """The source file's own statements with new ``v`` numbers (line endings kept)."""
    out = list(doc.lines)
    for pos, text in zip(doc.vertex_lines.tolist(), _format_vertices(points, doc.vertex_tails)):
        out[pos] = text + "\r" if out[pos].endswith("\r") else text
    return "\n".join(out)


def _structured_parts(mesh: Mesh, doc: ObjDocument | None) -> tuple[list[str], list[str]]:
    """Lines before and after the ``v`` block: mtllib, then vt/vn and faces with their groups."""
    head = ["# written by fmc-pipeline" + (f" from {Path(doc.path).name}" if doc else "")]
    if doc is None:
        starts = np.concatenate([[0], np.cumsum(mesh.face_vertex_counts)])
        corners = (mesh.face_vertex_indices + 1).astype(str).tolist()
        return head, [" ".join(["f", *corners[a:b]]) for a, b in _pairs(starts)]
    head += doc.mtllibs
    faces = doc.source_face_indices
    corner_mask = np.repeat(np.isin(np.arange(len(doc.face_counts)), faces), doc.face_counts)
    vt, vt_lines = _compact_optional(doc.face_texcoords[corner_mask], doc.texcoord_lines)
    vn, vn_lines = _compact_optional(doc.face_normals[corner_mask], doc.normal_lines)
    corners = _corner_strings(mesh.face_vertex_indices, vt, vn)
    starts = np.concatenate([[0], np.cumsum(mesh.face_vertex_counts)])
    body = vt_lines + vn_lines
    previous = (None, (), None, None)
    for face, (a, b) in zip(faces.tolist(), _pairs(starts)):
        state = doc.states[doc.face_states[face]]
        if state != previous:
            body += _state_lines(previous, state)
            previous = state
        body.append(" ".join(["f", *corners[a:b]]))
    return head, body


def _pairs(starts: np.ndarray) -> Sequence[tuple[int, int]]:
    bounds = starts.tolist()
    return list(zip(bounds[:-1], bounds[1:]))


def _compact_optional(indices: np.ndarray, lines: list[str]) -> tuple[np.ndarray, list[str]]:
    """Keep only the vt/vn statements the kept faces use, renumbered in file order."""
    used = np.unique(indices[indices >= 0])
    remap = np.full(len(lines), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    out = np.where(indices >= 0, remap[np.maximum(indices, 0)], -1) if len(lines) else indices
    return out, [lines[i] for i in used.tolist()]


def _corner_strings(v: np.ndarray, vt: np.ndarray, vn: np.ndarray) -> list[str]:
    vs = (v + 1).astype(str).tolist()
    if (vt < 0).all() and (vn < 0).all():
        return vs
    ts = np.where(vt >= 0, vt + 1, 0).tolist()
    ns = np.where(vn >= 0, vn + 1, 0).tolist()
    return [a + (f"/{t}" if t else "/" if n else "") + (f"/{n}" if n else "")
            for a, t, n in zip(vs, ts, ns)]


def _state_lines(before: tuple, after: tuple) -> list[str]:
    """The o / g / usemtl / s statements that turn one grouping state into the next."""
    out = []
    for key, old, new in zip(_GROUPING, before, after):
        if new != old:
            if key == "g":
                out.append(" ".join(["g", *new]))
            elif new is not None:
                out.append(f"{key} {new}")
    return out


def _check_targets(targets: list[Path], asset: FaceAsset) -> None:
    """Refuse before writing anything: name clashes, folders in the way, inputs overwritten."""
    seen: dict[str, Path] = {}
    for target in targets:
        key = str(target).lower()  # case-insensitive file systems would merge these
        if key in seen:
            raise OutputError(f"two outputs map to the same file name ({seen[key].name}); "
                              f"rename one of the blendshapes", file=str(target))
        seen[key] = target
        try:
            in_the_way = target.is_dir()
        except OSError as exc:  # e.g. a name too long for the file system
            raise OutputError(f"cannot write: {exc.strerror or exc}", file=str(target)) from None
        if in_the_way:
            raise OutputError("a folder is in the way of the output file", file=str(target))
    inputs = {asset.path, *(s.metadata.get("source") for s in asset.blendshapes)}
    if isinstance(asset.document, ObjDocument):
        inputs |= {asset.document.path, *asset.document.shape_paths.values()}
    resolved_inputs = {_resolved(p) for p in inputs if p}
    for target in targets:
        if _resolved(target) in resolved_inputs:
            raise OutputError("would overwrite an input file", file=str(target))


def _resolved(path: str | os.PathLike) -> Path:
    try:
        return Path(path).resolve()
    except OSError:  # pragma: no cover
        return Path(path).absolute()


def _commit(files: list[tuple[Path, Callable[[], str]]]) -> None:
    """All the files or none (atomic_write_files), each rendered as it is staged."""
    rendered = [(target, lambda render=render: render().encode(*_ENCODING))
                for target, render in files]
    try:
        atomic_write_files(rendered)
    except OSError as exc:
        raise OutputError(f"cannot write: {exc.strerror or exc}",
                          file=str(exc.filename or files[0][0])) from exc


register(Adapter("obj", (".obj",), read=read_obj, write=write_obj))
