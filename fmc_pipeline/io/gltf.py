"""glTF 2.0 adapter: ``.gltf`` (external ``.bin`` files or data URIs) and ``.glb``.

Reading
    Every TRIANGLES primitive that has POSITION, of every mesh (or of the meshes named by
    ``ReadOptions.mesh``), once per node that instances it in the default scene (all root nodes
    when the file names no scene), in depth-first node order; meshes that no node of that
    hierarchy uses follow in mesh order, untransformed. All of it becomes ONE :class:`Mesh` in
    world space: node matrices / TRS are composed down the hierarchy, except on skinned nodes
    (the spec ignores their transform), whose vertices are placed by linear blend skinning at
    the pose the file's nodes stand in (joint world matrix x inverse bind matrix, JOINTS_k /
    WEIGHTS_k), and their morph deltas turned with them: a quantized or bind-space mesh lands
    where a viewer shows it. The stage convention of glTF (metres, +Y up) is recorded in
    ``FaceAsset.metadata["units"]`` for writers of other formats.
    Instances whose world transform mirrors get their triangle winding flipped, so that faces are
    counter-clockwise in world space as the spec's renderers show them.

    Morph target names come from ``mesh.extras.targetNames`` (the convention of Blender, three.js
    and Babylon.js). A target without a name there is called ``target_<i>`` (``i`` = its index in
    the mesh); a name repeated within one mesh gets ``_<i>`` appended. Targets of different meshes
    with the same name merge into one :class:`BlendShape`. ``mesh.extras.fmc`` (written by this
    adapter) gives each shape back its metadata; ``FaceAsset.metadata["default_weights"]`` holds
    the file's default weights by name.

Writing
    A face read from glTF is written back into its own document: everything but the morph targets
    (and the weights that depend on them) is kept, the neutral included. Other faces get a new
    minimal document. Either way the output holds exactly ``asset.blendshapes`` as morph targets
    (float32 POSITION deltas, sparse when few vertices move, and NORMAL deltas recomputed from the
    geometry), and all binary data goes in one buffer: the GLB's binary chunk, or ``<stem>.bin``
    next to a ``.gltf``. External images are embedded in that buffer so the output is
    self-contained. A new document is in glTF's frame: a face whose units say otherwise (a USD
    asset in centimetres, Z-up, under a transform) is scaled, turned and placed (io/units.py).

    Writer option ``pieces`` (new documents only): ``[(name, vertex indices), ...]`` partitioning
    the face into one mesh and node each (an eye that must turn by its node, say); the first
    piece holds every morph target, the others only when some shape moves them.
    :func:`build_gltf` assembles the document in memory (a :class:`GltfBuild`) for callers that
    add to it before saving, such as ``io/gltf_animation.py``.

Left out: reading EXT_meshopt_compression / KHR_draco_mesh_compression data (decompress first),
EXT_mesh_gpu_instancing instances, primitive modes other than TRIANGLES.
"""

from __future__ import annotations

import base64
import binascii
import copy
import errno
import json
import os
import struct
import tempfile
import urllib.parse
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pygltflib
from pygltflib import (
    GLTF2,
    Accessor,
    AccessorSparseIndices,
    AccessorSparseValues,
    Attributes,
    Buffer,
    BufferView,
    Node,
    Primitive,
    Scene,
    Sparse,
)

from .. import __version__, budgets
from ..errors import AssetError, OutputError
from ..geometry import corner_sums, face_normals, nonzero_rows, unit_rows, vertex_normals
from ..model import BlendShape, FaceAsset, Mesh
from . import Adapter, ReadOptions, register, trust
from .atomic import atomic_write_bytes, atomic_write_files
from .units import GLTF_UNITS, to_gltf_frame, transformed

_DTYPES = {5120: "<i1", 5121: "<u1", 5122: "<i2", 5123: "<u2", 5124: "<i4", 5125: "<u4",
           5126: "<f4"}
# glTF 2.0 spec, "Animations" / KHR_mesh_quantization: normalized integer c -> float.
_NORMALIZE_SIGNED = {5120: 127.0, 5122: 32767.0}
_NORMALIZE_UNSIGNED = {5121: 255.0, 5123: 65535.0}
_INDEX_TYPES = (5121, 5123, 5125)
_WIDTHS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
_MODES = {0: "POINTS", 1: "LINES", 2: "LINE_LOOP", 3: "LINE_STRIP", 4: "TRIANGLES",
          5: "TRIANGLE_STRIP", 6: "TRIANGLE_FAN"}
_TRIANGLES = 4
_FLOAT = 5126
_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963
_MAX_ELEMENTS = 1 << 28  # more than any face mesh; stops a hostile count from allocating terabytes
# An accessor with no bufferView whose count nothing else fixes (a base POSITION, indices, an
# animation's times) may hold this many zero elements per sparse value it stores, plus a few.
_ZERO_FILL_RATIO = 4
_ZERO_FILL_SLACK = 64

_COMPRESSION = ("EXT_meshopt_compression", "KHR_meshopt_compression",
                "KHR_draco_mesh_compression")
_DECOMPRESS_HINT = ("decompress it first, e.g. with glTF-Transform: "
                    "`npx @gltf-transform/cli copy in.glb out.glb` (copying decodes Draco); "
                    "for meshopt, `gltfpack -i in.glb -o out.glb` without -c/-cc also works")
# Required extensions that do not change how geometry is stored, so reading can ignore them.
_REQUIRED_OK = ("KHR_mesh_quantization", "KHR_materials_", "KHR_texture_", "EXT_texture_",
                "KHR_lights_punctual", "KHR_xmp_json_ld", "KHR_node_visibility")
# Extensions known to hold no accessor/bufferView index we do not remap, so the writer may
# renumber accessors and bufferViews to drop the morph data it replaced.
_RENUMBER_SAFE = _REQUIRED_OK + ("EXT_mesh_gpu_instancing", "KHR_animation_pointer")
_IMAGE_MAGIC = ((b"\x89PNG", "image/png"), (b"\xff\xd8\xff", "image/jpeg"),
                (b"\xabKTX 20", "image/ktx2"))


# ----------------------------------------------------------------------------------------------
# The handle a read leaves in FaceAsset.document


@dataclass(frozen=True, eq=False)
class PrimitiveSpan:
    """Where one instance of one primitive landed in the concatenated mesh.

    node : the instancing node, or None for a mesh no node uses. world : its (4, 4) world matrix
    (identity for skinned nodes and unused meshes); points[start:stop] = POSITION under it.
    skin_linear : for a skinned instance, each vertex's linear part of its skinning matrix at
    the rest pose (the writer turns world deltas back into mesh space with its inverse).
    """

    node: int | None
    mesh: int
    primitive: int
    start: int
    stop: int
    world: np.ndarray
    skin_linear: np.ndarray | None = None  # (stop - start, 3, 3) per-vertex skinning, or None


@dataclass(frozen=True, eq=False)
class GltfDocument:
    """What the writer needs to put a face back into the file it came from.

    gltf : the parsed pygltflib document, never modified (the writer works on a deep copy).
    json : the raw JSON, for the properties pygltflib does not model (node.weights,
        sampler.name), which the writer puts back.
    buffers : the bytes of each ``gltf.buffers[i]`` (a GLB's binary chunk too), as long as its
        byteLength says.
    spans : how the concatenated vertex ranges map back to (node, mesh, primitive, world matrix).
    source : the file read; external images are resolved next to it.
    """

    gltf: GLTF2
    json: dict[str, Any]
    buffers: tuple[bytes, ...]
    spans: tuple[PrimitiveSpan, ...]
    source: Path

    @property
    def vertex_count(self) -> int:
        return self.spans[-1].stop if self.spans else 0

    def mesh_pieces(self) -> list[tuple[str, np.ndarray]]:
        """(mesh name, vertex indices) per node instance of a mesh: the avatar's meshes as a
        writer of another format or the role defaults (cloning/roles.py) see them; a mesh
        used by two nodes is two pieces (``name``, ``name_2``)."""
        spans: dict[tuple, list[PrimitiveSpan]] = {}
        for span in self.spans:
            spans.setdefault((span.node, span.mesh), []).append(span)
        pieces, taken = [], set()
        for (_, m), group in spans.items():
            name = base = _mesh_name(self.gltf.meshes[m], m)
            k = 1
            while name in taken:
                k += 1
                name = f"{base}_{k}"
            taken.add(name)
            pieces.append((name, np.concatenate([np.arange(s.start, s.stop) for s in group])))
        return pieces


# ----------------------------------------------------------------------------------------------
# Accessor decoding (pygltflib parses the JSON and GLB container but decodes no accessor data)


class _Decoder:
    """Bounds-checked accessor reads; every failure is an AssetError naming the JSON path."""

    def __init__(self, gltf: GLTF2, buffers: tuple[bytes, ...], file: str):
        self.gltf, self.buffers, self.file = gltf, buffers, file

    def fail(self, field: str, message: str) -> AssetError:
        return AssetError(message, file=self.file, field=field)

    def integer(self, value, field: str, minimum: int = 0, default: int | None = None) -> int:
        if value is None and default is not None:
            return default
        if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
            raise self.fail(field, f"must be an integer >= {minimum}, got {value!r}")
        return value

    def item(self, kind: str, index, referrer: str):
        items = getattr(self.gltf, kind) or []
        if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < len(items):
            raise self.fail(referrer, f"refers to {kind}[{index!r}], but the file has "
                                      f"{len(items)} {kind}")
        return items[index]

    def accessor(self, index, referrer: str, *, finite: bool = False,
                 count: int | None = None) -> np.ndarray:
        """(count, width) float64 (floats, normalized ints) or int64 (plain ints). ``count``:
        the element count the mesh needs (a morph target's or a skin attribute's is
        POSITION's), checked before anything is allocated."""
        expected = count
        acc = self.item("accessors", index, referrer)
        where = f"accessors[{index}]"
        if acc.componentType not in _DTYPES:
            raise self.fail(f"{where}.componentType",
                            f"unknown componentType {acc.componentType!r} (used by {referrer})")
        width = _WIDTHS.get(acc.type)
        if width is None:
            raise self.fail(f"{where}.type", f"type {acc.type!r} cannot be read here "
                                             f"(used by {referrer})")
        count = self.integer(acc.count, f"{where}.count", 1)
        if count * width > _MAX_ELEMENTS:
            raise self.fail(f"{where}.count", f"count {count} is implausibly large")
        if expected is not None and count != expected:
            raise self.fail(f"{where}.count", f"{referrer} has {count} elements, the mesh "
                                              f"needs {expected}")
        dtype = np.dtype(_DTYPES[acc.componentType])
        if acc.bufferView is None:
            self._check_zero_fill(acc, count, where, referrer, fixed=expected is not None)
            values = np.zeros((count, width), dtype)
        else:
            values = self._strided(acc.bufferView, acc.byteOffset, count, width, dtype, where)
        if acc.sparse is not None:
            self._apply_sparse(values, acc.sparse, dtype, where)
        out = self._normalize(values, acc.componentType, bool(acc.normalized), where)
        if finite:
            self._check_finite(out, where)
        return out

    def _check_zero_fill(self, acc, count: int, where: str, referrer: str, *,
                         fixed: bool) -> None:
        """An accessor with no bufferView is zeros (plus its sparse values) made from no bytes
        of the file: a 1 KB file could declare a 10-million-element one. Its count is charged
        to the vertex budget; and unless the mesh fixes it (a morph target has POSITION's
        count), it may not exceed ``_ZERO_FILL_RATIO`` x its sparse values, which are bytes
        present."""
        budgets.check("vertices", count, file=self.file, field=f"{where}.count")
        if fixed:
            return
        sparse = acc.sparse.count if acc.sparse is not None else 0
        stored = sparse if isinstance(sparse, int) and not isinstance(sparse, bool) else 0
        allowed = _ZERO_FILL_RATIO * stored + _ZERO_FILL_SLACK
        if count > allowed:
            raise self.fail(f"{where}.count",
                            f"{referrer} has no bufferView: its {count} elements would be "
                            f"zeros made from {stored} stored sparse values (at most "
                            f"{_ZERO_FILL_RATIO} per stored value + {_ZERO_FILL_SLACK} "
                            "without a bufferView)")

    def _view_bytes(self, view_index, referrer: str) -> memoryview:
        view = self.item("bufferViews", view_index, referrer)
        where = f"bufferViews[{view_index}]"
        buffer = self.integer(view.buffer, f"{where}.buffer")
        if buffer >= len(self.buffers):
            raise self.fail(f"{where}.buffer", f"refers to buffers[{buffer}], but the file has "
                                               f"{len(self.buffers)} buffers")
        start = self.integer(view.byteOffset, f"{where}.byteOffset", default=0)
        length = self.integer(view.byteLength, f"{where}.byteLength", 1)
        size = len(self.buffers[buffer])
        if start + length > size:
            raise self.fail(where, f"bytes {start}..{start + length} reach beyond "
                                   f"buffers[{buffer}], which holds {size} bytes")
        return memoryview(self.buffers[buffer])[start:start + length]

    def _strided(self, view_index, byte_offset, count: int, width: int, dtype: np.dtype,
                 where: str, *, packed: bool = False) -> np.ndarray:
        data = self._view_bytes(view_index, f"{where}.bufferView")
        view = self.gltf.bufferViews[view_index]
        offset = self.integer(byte_offset, f"{where}.byteOffset", default=0)
        element = dtype.itemsize * width
        stride = element
        if not packed and view.byteStride is not None:
            stride = self.integer(view.byteStride, f"bufferViews[{view_index}].byteStride", 1)
        if stride < element:
            raise self.fail(f"bufferViews[{view_index}].byteStride",
                            f"byteStride {stride} is shorter than one element of {where} "
                            f"({element} bytes)")
        needed = offset + stride * (count - 1) + element
        if needed > len(data):
            raise self.fail(where, f"needs {needed} bytes of bufferViews[{view_index}], which "
                                   f"holds {len(data)}: it reaches beyond its buffer view")
        return np.ndarray((count, width), dtype, buffer=data, offset=offset,
                          strides=(stride, dtype.itemsize)).copy()

    def _apply_sparse(self, values: np.ndarray, sparse, dtype: np.dtype, where: str) -> None:
        where = f"{where}.sparse"
        count = self.integer(sparse.count, f"{where}.count", 1)
        if count > len(values):
            raise self.fail(f"{where}.count", f"{count} sparse values for {len(values)} elements")
        indices, vals = sparse.indices, sparse.values
        if indices is None or vals is None:
            raise self.fail(where, "needs both indices and values")
        if indices.componentType not in _INDEX_TYPES:
            raise self.fail(f"{where}.indices.componentType",
                            f"must be 5121, 5123 or 5125, got {indices.componentType!r}")
        rows = self._strided(indices.bufferView, indices.byteOffset, count, 1,
                             np.dtype(_DTYPES[indices.componentType]), f"{where}.indices",
                             packed=True)[:, 0].astype(np.int64)
        if rows.max() >= len(values):
            raise self.fail(f"{where}.indices", f"index {int(rows.max())} is outside the "
                                                f"accessor's {len(values)} elements")
        values[rows] = self._strided(vals.bufferView, vals.byteOffset, count, values.shape[1],
                                     dtype, f"{where}.values", packed=True)

    def _normalize(self, values: np.ndarray, component: int, normalized: bool,
                   where: str) -> np.ndarray:
        if not normalized:
            return values.astype(np.float64 if component == _FLOAT else np.int64)
        if component in _NORMALIZE_SIGNED:
            return np.maximum(values / _NORMALIZE_SIGNED[component], -1.0)
        if component in _NORMALIZE_UNSIGNED:
            return values / _NORMALIZE_UNSIGNED[component]
        raise self.fail(f"{where}.normalized", "normalized is only defined for 8- and 16-bit "
                                               "integer components")

    def _check_finite(self, values: np.ndarray, where: str) -> None:
        bad = ~np.isfinite(values).all(axis=1)
        if bad.any():
            raise self.fail(where, f"has {int(bad.sum())} non-finite (NaN/inf) elements "
                                   f"(first: element {int(np.flatnonzero(bad)[0])})")

    def positions(self, index, referrer: str, count: int | None = None) -> np.ndarray:
        points = self.accessor(index, referrer, finite=True, count=count)
        if points.shape[1] != 3:
            raise self.fail(f"accessors[{index}].type", f"{referrer} must be VEC3")
        return points.astype(np.float64)

    def triangles(self, prim: Primitive, where: str, n_vertices: int) -> np.ndarray:
        """(T, 3) int64 local triangles: from the indices, or sequential when there are none."""
        if prim.indices is None:
            if n_vertices % 3:
                raise self.fail(where, f"has {n_vertices} vertices and no indices; TRIANGLES "
                                       "needs a multiple of 3")
            return np.arange(n_vertices, dtype=np.int64).reshape(-1, 3)
        acc_where = f"accessors[{prim.indices}]"
        flat = self.accessor(prim.indices, f"{where}.indices")
        acc = self.gltf.accessors[prim.indices]
        if acc.componentType not in _INDEX_TYPES or acc.normalized or flat.shape[1] != 1:
            raise self.fail(acc_where, "indices must be unsigned-integer SCALARs")
        flat = flat[:, 0]
        if flat.size % 3:
            raise self.fail(acc_where, f"holds {flat.size} indices, not a multiple of 3 "
                                       "(TRIANGLES)")
        if flat.size and flat.max() >= n_vertices:
            raise self.fail(acc_where, f"index {int(flat.max())} is out of range: {where} has "
                                       f"{n_vertices} vertices")
        return flat.reshape(-1, 3)


def _attribute(attributes, key: str):
    """Attributes are pygltflib objects for primitives but plain dicts for morph targets."""
    if isinstance(attributes, dict):
        return attributes.get(key)
    return getattr(attributes, key, None)


# ----------------------------------------------------------------------------------------------
# Loading a file into (GLTF2, buffer bytes)


def _load(path: Path) -> tuple[GLTF2, dict[str, Any], tuple[bytes, ...]]:
    file = str(path)
    raw = trust.read_bytes(path)
    if raw[:4] == b"glTF" or path.suffix.lower() == ".glb":
        text = _glb_json(raw, file)
    else:
        try:
            text = raw.decode("utf-8-sig")
        except UnicodeDecodeError as exc:
            raise AssetError(f"not UTF-8 JSON: {exc.reason} at byte {exc.start}", file=file,
                             field="(JSON)") from exc
    document = _check_json(text, file)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if raw[:4] == b"glTF":
                chunks = _glb_chunks(raw, file)
                if [kind for kind, _ in chunks].count(b"JSON") == 1:
                    # pygltflib keeps the last BIN chunk (load_from_bytes): so do we
                    gltf = _decoded(document, text)
                    blob = next((data for kind, data in reversed(chunks) if kind == b"BIN\0"),
                                None)
                else:
                    gltf = GLTF2.load_from_bytes(raw)
                    blob = gltf.binary_blob()
            else:
                gltf, blob = _decoded(document, text), None
    except Exception as exc:  # pygltflib raises whatever dataclasses-json hits on odd types
        raise AssetError(f"not a glTF 2.0 document ({type(exc).__name__}: {exc})", file=file,
                         field=_unparsable(document)) from exc
    _check_extensions(gltf, file)
    for i, image in enumerate(gltf.images or []):  # read when written: refused now, as input
        if isinstance(image.uri, str) and not image.uri.startswith("data:"):
            trust.named_file(image.uri, path, f"images[{i}].uri")
    return gltf, document, _buffers(gltf, blob, path)


# The fields of the objects a rig has one or more of per shape (an accessor and a bufferView per
# morph target attribute): JSON type -> how pygltflib's decoder (dataclasses-json) stores it.
_PLAIN_FIELDS: dict[type, dict[str, Any]] = {
    AccessorSparseIndices: {"bufferView": int, "byteOffset": int, "componentType": int},
    AccessorSparseValues: {"bufferView": int, "byteOffset": int},
}
_PLAIN_FIELDS[Sparse] = {"count": int, "indices": AccessorSparseIndices,
                         "values": AccessorSparseValues}
_PLAIN_FIELDS[Accessor] = {"bufferView": int, "byteOffset": int, "componentType": int,
                           "normalized": bool, "count": int, "type": str, "sparse": Sparse,
                           "max": list, "min": list, "name": str}
_PLAIN_FIELDS[BufferView] = {"buffer": int, "byteOffset": int, "byteLength": int,
                             "byteStride": int, "target": int, "name": str}
_PLAIN_LISTS = {"accessors": Accessor, "bufferViews": BufferView}


def _plain(kind: type, item) -> Any:
    """``item`` as pygltflib would decode it into ``kind``, when every key is one ``kind`` has
    and every value has the JSON type it declares (else None: the caller lets pygltflib decode,
    with its coercions, whatever is unusual)."""
    if type(item) is not dict:
        return None
    fields = _PLAIN_FIELDS[kind]
    values: dict[str, Any] = {}
    for key, value in item.items():
        want = dict if key in ("extensions", "extras") else fields.get(key)
        if want is list:  # min/max: List[float]
            if type(value) is not list or not all(type(x) in (int, float) for x in value):
                return None
            value = [float(x) for x in value]
        elif want in _PLAIN_FIELDS:
            value = _plain(want, value)
            if value is None:
                return None
        elif want is None or type(value) is not want:
            return None
        elif want is dict:
            value = dict(value)
        values[key] = value
    return kind(**values)


def _decoded(document: dict[str, Any], text: str) -> GLTF2:
    """pygltflib's ``GLTF2`` of the document. Its decoder spends milliseconds on each object:
    minutes on a rig of hundreds of shapes (an accessor and a view per morph target
    attribute), so plain accessors and bufferViews are built here directly (the same objects,
    checked by the tests against pygltflib's own); the rest is pygltflib's."""
    plain = {}
    for key, kind in _PLAIN_LISTS.items():
        items = document.get(key, [])
        made = [_plain(kind, item) for item in items] if type(items) is list else [None]
        if any(item is None for item in made):
            return GLTF2.gltf_from_json(text)
        plain[key] = made
    if not any(plain.values()):
        return GLTF2.gltf_from_json(text)
    gltf = GLTF2.gltf_from_json(json.dumps({k: v for k, v in document.items()
                                            if k not in plain}))
    for key, made in plain.items():
        setattr(gltf, key, made)
    return gltf


def _parses(fragment: dict[str, Any]) -> bool:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            GLTF2.gltf_from_json(json.dumps(fragment))
        return True
    except Exception:  # same reason as in _load
        return False


def _unparsable(document: dict[str, Any]) -> str | None:
    """The JSON path (``nodes[2]``) of the first part pygltflib cannot parse, for the message."""
    for key, value in document.items():
        if _parses({key: value}):
            continue
        if isinstance(value, list):
            bad = next((i for i, item in enumerate(value) if not _parses({key: [item]})), None)
            return key if bad is None else f"{key}[{bad}]"
        return key
    return None


def _glb_json(raw: bytes, file: str) -> str:
    """Check the GLB container and return its JSON chunk.

    pygltflib parses GLB but trusts every length in it, so truncation would surface as
    struct.error or silently short data: the lengths are checked here first.
    """
    chunks = _glb_chunks(raw, file)
    try:
        return bytes(chunks[0][1]).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise AssetError(f"JSON chunk is not UTF-8 ({exc.reason})", file=file,
                         field="chunks[0]") from exc


def _glb_chunks(raw: bytes, file: str) -> list[tuple[bytes, memoryview]]:
    """The GLB container's (type, data) chunks, every length checked; the first is JSON."""
    def fail(field, message):
        return AssetError(message, file=file, field=field)

    if len(raw) < 20:
        raise fail("header", f"truncated GLB: {len(raw)} bytes, too short for a header")
    magic, version, length = struct.unpack_from("<4sII", raw)
    if magic != b"glTF":
        raise fail("header.magic", "not a GLB file (the magic is not 'glTF')")
    if version != 2:
        raise fail("header.version", f"GLB version {version}; only version 2 is supported")
    if length > len(raw):
        raise fail("header.length", f"truncated GLB: the header says {length} bytes, the file "
                                    f"has {len(raw)}")
    offset, chunks = 12, []
    while offset < length:
        if offset + 8 > length:
            raise fail(f"chunks[{len(chunks)}]", "truncated GLB: incomplete chunk header")
        size, kind = struct.unpack_from("<I4s", raw, offset)
        if offset + 8 + size > length:
            raise fail(f"chunks[{len(chunks)}]", f"truncated GLB: a {size}-byte chunk runs past "
                                                 f"the end of the file ({length} bytes)")
        chunks.append((kind, memoryview(raw)[offset + 8:offset + 8 + size]))
        offset += 8 + size
    if not chunks or chunks[0][0] != b"JSON":
        raise fail("chunks[0]", "the first GLB chunk must be JSON")
    return chunks


def _check_json(text: str, file: str) -> dict[str, Any]:
    document = budgets.load_json(text, file=file)
    if not isinstance(document, dict):
        raise AssetError("the JSON top level must be an object", file=file, field="(root)")
    asset = document.get("asset")
    version = str(asset.get("version", "")) if isinstance(asset, dict) else ""
    if not version.startswith("2."):
        raise AssetError(f"glTF version {version or '(missing)'}; only 2.x is supported",
                         file=file, field="asset.version")
    return document


def _check_extensions(gltf: GLTF2, file: str) -> None:
    for name in gltf.extensionsRequired or []:
        if name in _COMPRESSION:
            raise AssetError(f"requires {name}, which this reader does not decode; "
                             f"{_DECOMPRESS_HINT}", file=file, field="extensionsRequired")
        if not isinstance(name, str) or not name.startswith(_REQUIRED_OK):
            raise AssetError(f"requires extension {name!r}, which this reader does not support "
                             f"(supported: KHR_mesh_quantization and material/texture "
                             f"extensions)", file=file, field="extensionsRequired")
    for name in gltf.extensionsUsed or []:
        if name in _COMPRESSION:  # optional, but its fallback buffers usually hold no data
            raise AssetError(f"uses {name}, which this reader does not decode; {_DECOMPRESS_HINT}",
                             file=file, field="extensionsUsed")


def _buffers(gltf: GLTF2, blob: bytes | None, path: Path) -> tuple[bytes, ...]:
    out = []
    for i, buffer in enumerate(gltf.buffers or []):
        where = f"buffers[{i}]"
        length = _Decoder(gltf, (), str(path)).integer(buffer.byteLength, f"{where}.byteLength", 1)
        data = _buffer_bytes(buffer.uri, i, blob, path, where)
        if len(data) < length:
            raise AssetError(f"holds {len(data)} bytes but byteLength is {length} (truncated?)",
                             file=str(path), field=where)
        out.append(bytes(data[:length]))
    return tuple(out)


def _buffer_bytes(uri, index: int, blob: bytes | None, path: Path, where: str) -> bytes:
    file = str(path)
    if uri is None:
        if index == 0 and blob is not None:
            return blob
        raise AssetError("has no uri and there is no GLB binary chunk for it", file=file,
                         field=where)
    if not isinstance(uri, str):
        raise AssetError(f"uri must be a string, got {uri!r}", file=file, field=f"{where}.uri")
    if uri.startswith("data:"):
        return _data_uri(uri, file, f"{where}.uri")
    return _read_relative(uri, path, f"{where}.uri", AssetError)


def _data_uri(uri: str, file: str, field: str) -> bytes:
    header, _, payload = uri.partition(",")
    if not header.endswith(";base64"):
        raise AssetError("only base64 data URIs are supported", file=file, field=field)
    try:
        return base64.b64decode(payload, validate=True)
    except (binascii.Error, ValueError) as exc:
        raise AssetError(f"bad base64 data URI ({exc})", file=file, field=field) from exc


def _read_relative(uri: str, document: Path, field: str, error: type) -> bytes:
    return trust.read_named(uri, document, field, error=error)


# ----------------------------------------------------------------------------------------------
# Scene traversal


def _floats(dec: _Decoder, value, size: int, field: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        array = np.zeros(0)
    if array.size != size or not np.isfinite(array).all():
        raise dec.fail(field, f"must be {size} finite numbers, got {value!r}")
    return array


def _quaternion_matrix(dec: _Decoder, q: np.ndarray, field: str) -> np.ndarray:
    norm = np.linalg.norm(q)
    if norm == 0:
        raise dec.fail(field, "rotation quaternion has zero length")
    x, y, z, w = q / norm
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _local_matrix(dec: _Decoder, node: Node, index: int) -> np.ndarray:
    where = f"nodes[{index}]"
    if node.matrix is not None:
        return _floats(dec, node.matrix, 16, f"{where}.matrix").reshape(4, 4).T  # column-major
    t = _floats(dec, node.translation if node.translation is not None else [0, 0, 0], 3,
                f"{where}.translation")
    q = _floats(dec, node.rotation if node.rotation is not None else [0, 0, 0, 1], 4,
                f"{where}.rotation")
    s = _floats(dec, node.scale if node.scale is not None else [1, 1, 1], 3, f"{where}.scale")
    matrix = np.eye(4)
    matrix[:3, :3] = _quaternion_matrix(dec, q, f"{where}.rotation") * s  # R @ diag(S)
    matrix[:3, 3] = t
    return matrix


def _roots(dec: _Decoder) -> tuple[list[int], str]:
    gltf = dec.gltf
    if gltf.scene is not None:
        scene = dec.item("scenes", gltf.scene, "scene")
        return list(scene.nodes or []), f"scenes[{gltf.scene}].nodes"
    children = {c for node in gltf.nodes or [] for c in node.children or []}
    return [i for i in range(len(gltf.nodes or [])) if i not in children], "nodes"


def _node_worlds(dec: _Decoder) -> list[tuple[int, np.ndarray]]:
    """(node index, world matrix) for every node of the scene, depth first."""
    roots, referrer = _roots(dec)
    stack = [(root, np.eye(4), referrer) for root in reversed(roots)]
    seen, out = set(), []
    while stack:
        index, parent, referrer = stack.pop()
        node = dec.item("nodes", index, referrer)
        if index in seen:
            raise dec.fail(f"nodes[{index}]", "appears twice in the node hierarchy (a cycle or "
                                              "a node with two parents)")
        seen.add(index)
        world = parent @ _local_matrix(dec, node, index)
        out.append((index, world))
        stack.extend((child, world, f"nodes[{index}].children")
                     for child in reversed(node.children or []))
    return out


def _mesh_name(mesh, index: int) -> str:
    return mesh.name if isinstance(mesh.name, str) and mesh.name else f"mesh_{index}"


def _selected_meshes(dec: _Decoder, wanted) -> list[int]:
    names = [_mesh_name(mesh, i) for i, mesh in enumerate(dec.gltf.meshes or [])]
    if wanted is None:
        return list(range(len(names)))
    wanted = [wanted] if isinstance(wanted, str) else list(wanted)
    missing = [w for w in wanted if w not in names]
    if missing:
        raise dec.fail("meshes", f"no mesh named {', '.join(map(repr, missing))}; the file has: "
                                 f"{', '.join(map(repr, names)) or '(no meshes)'}")
    return [i for i, name in enumerate(names) if name in wanted]


def _instances(dec: _Decoder, meshes: list[int]
               ) -> list[tuple[int | None, int, np.ndarray, np.ndarray | None]]:
    """(node, mesh, world, joint matrices) for each use of a selected mesh; unused meshes last,
    untransformed. A skinned node's own transform is ignored (spec); its vertices are placed
    by its skin instead (:func:`_joint_matrices`)."""
    selected, out = set(meshes), []
    worlds = _node_worlds(dec)
    by_node = dict(worlds)
    for index, world in worlds:
        node = dec.gltf.nodes[index]
        if node.mesh is None:
            continue
        dec.item("meshes", node.mesh, f"nodes[{index}].mesh")
        if node.mesh in selected:
            if node.skin is None:
                out.append((index, node.mesh, world, None))
            else:
                out.append((index, node.mesh, np.eye(4),
                            _joint_matrices(dec, node.skin, index, by_node)))
    used = {mesh for _, mesh, _, _ in out}
    out.extend((None, mesh, np.eye(4), None) for mesh in meshes if mesh not in used)
    return out


def _joint_matrices(dec: _Decoder, skin_index, node_index: int,
                    worlds: dict[int, np.ndarray]) -> np.ndarray:
    """(J, 4, 4) world(joint) @ inverseBindMatrix per joint: the skinning matrices of the rest
    pose the file's nodes stand in. A skinned mesh stores its vertices in bind space, which is
    world space only when every joint's world matrix is the inverse of its bind matrix; a
    quantized skinned mesh (KHR_mesh_quantization) keeps its dequantization there too, so the
    stored positions alone would put it in its quantized frame."""
    skin = dec.item("skins", skin_index, f"nodes[{node_index}].skin")
    where = f"skins[{skin_index}]"
    joints = skin.joints or []
    if not joints:
        raise dec.fail(f"{where}.joints", "a skin needs at least one joint")
    for k, joint in enumerate(joints):
        dec.item("nodes", joint, f"{where}.joints[{k}]")
        if joint not in worlds:
            raise dec.fail(f"{where}.joints[{k}]", f"joint nodes[{joint}] is not in the scene")
    if skin.inverseBindMatrices is None:
        inverse = np.broadcast_to(np.eye(4), (len(joints), 4, 4))
    else:
        values = dec.accessor(skin.inverseBindMatrices, f"{where}.inverseBindMatrices",
                              finite=True, count=len(joints))
        acc = dec.gltf.accessors[skin.inverseBindMatrices]
        if acc.type != "MAT4" or len(values) != len(joints):
            raise dec.fail(f"{where}.inverseBindMatrices",
                           f"must be {len(joints)} MAT4s (one per joint)")
        inverse = values.reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
    return np.stack([worlds[j] for j in joints]) @ inverse


def _skinning(dec: _Decoder, prim, where: str, n: int, joint_matrices: np.ndarray
              ) -> np.ndarray:
    """(n, 4, 4) each vertex's weighted sum of its joints' skinning matrices (linear blend
    skinning, JOINTS_k / WEIGHTS_k sets), weights normalised to sum 1 as the spec asks."""
    blended = np.zeros((n, 4, 4))
    total = np.zeros(n)
    k = 0
    while _attribute(prim.attributes, f"JOINTS_{k}") is not None:
        joints_at = f"{where}.attributes.JOINTS_{k}"
        joints = dec.accessor(_attribute(prim.attributes, f"JOINTS_{k}"), joints_at, count=n)
        weights_index = _attribute(prim.attributes, f"WEIGHTS_{k}")
        if weights_index is None:
            raise dec.fail(joints_at, f"has no WEIGHTS_{k} beside it")
        weights = dec.accessor(weights_index, f"{where}.attributes.WEIGHTS_{k}", finite=True,
                               count=n)
        if len(joints) != n or len(weights) != n or joints.shape[1] != 4 or \
                weights.shape[1] != 4:
            raise dec.fail(joints_at, f"JOINTS_{k} / WEIGHTS_{k} must be {n} VEC4s")
        if joints.min() < 0 or joints.max() >= len(joint_matrices):
            raise dec.fail(joints_at, f"joint {int(joints.max())} is outside the skin's "
                                      f"{len(joint_matrices)} joints")
        for c in range(4):
            blended += weights[:, c, None, None] * joint_matrices[joints[:, c]]
        total += weights.sum(axis=1)
        k += 1
    if k == 0:
        raise dec.fail(f"{where}.attributes", "the node has a skin but the primitive has no "
                                              "JOINTS_0 / WEIGHTS_0")
    if (total <= 0).any():
        raise dec.fail(f"{where}.attributes.WEIGHTS_0",
                       f"{int((total <= 0).sum())} vertices have no joint weight")
    return blended / total[:, None, None]


# ----------------------------------------------------------------------------------------------
# Reading


def _target_count(mesh) -> int:
    return max((len(p.targets or []) for p in mesh.primitives or []), default=0)


def _target_names(mesh, index: int = 0, file: str | None = None) -> list[str]:
    """Names from mesh.extras.targetNames; ``target_<i>`` where missing (``_<i>`` added when that
    is taken). A name given twice is refused."""
    extras = mesh.extras if isinstance(mesh.extras, dict) else {}
    given = extras.get("targetNames")
    given = given if isinstance(given, list) else []
    count = _target_count(mesh)
    explicit: dict[str, int] = {}
    for i, name in enumerate(given[:count]):
        if isinstance(name, str) and name:
            if name in explicit:
                # renaming one of them would move a name onto other data
                raise AssetError(f"{trust._quoted(name)} is also targetNames[{explicit[name]}]; "
                                 f"shape names must be unique", file=file,
                                 field=f"meshes[{index}].extras.targetNames[{i}]")
            explicit[name] = i
    names: list[str] = []
    taken = set(explicit)  # a set: 10,000 targets must not take n^2 steps
    for i in range(count):
        name = given[i] if i < len(given) and isinstance(given[i], str) and given[i] else None
        if name is None:  # generated names give way to every given one
            name = f"target_{i}"
            while name in taken:
                name = f"{name}_{i}"
            taken.add(name)
        names.append(name)
    return names


class _ShapeCollector:
    """Gathers each named target's world-space deltas, instance by instance."""

    def __init__(self):
        self.parts: dict[str, list[tuple[int, np.ndarray]]] = {}
        self.metadata: dict[str, dict] = {}
        self.weights: dict[str, float] = {}

    def add(self, name: str, start: int, deltas: np.ndarray) -> None:
        self.parts.setdefault(name, []).append((start, deltas))

    def describe(self, names: list[str], mesh, node_weights) -> None:
        extras = mesh.extras if isinstance(mesh.extras, dict) else {}
        meta = extras.get("fmc") if isinstance(extras.get("fmc"), list) else []
        weights = node_weights if isinstance(node_weights, list) else mesh.weights
        for i, name in enumerate(names):
            self.parts.setdefault(name, [])  # a target with no POSITION is still a shape
            if name not in self.metadata and i < len(meta) and isinstance(meta[i], dict):
                self.metadata[name] = meta[i]
            if name not in self.weights and weights and i < len(weights):
                if isinstance(weights[i], (int, float)) and not isinstance(weights[i], bool):
                    self.weights[name] = float(weights[i])

    def shapes(self, n_vertices: int) -> list[BlendShape]:
        out = []
        for name, parts in self.parts.items():
            deltas = np.zeros((n_vertices, 3))
            for start, part in parts:
                deltas[start:start + len(part)] = part
            out.append(BlendShape(name, deltas, dict(self.metadata.get(name, {}))))
        return out


def _read_primitive(dec, prim, where, world, names, start, shapes, joint_matrices=None):
    """World points, triangles and per-vertex skinning (or None) of one primitive instance;
    records its targets' deltas."""
    points = dec.positions(_attribute(prim.attributes, "POSITION"), f"{where}.attributes.POSITION")
    triangles = dec.triangles(prim, where, len(points))
    if joint_matrices is not None:
        skin = _skinning(dec, prim, where, len(points), joint_matrices)
        return _read_skinned(dec, prim, where, names, start, shapes, points, triangles, skin)
    linear = world[:3, :3]
    if np.linalg.det(linear) < 0:
        triangles = triangles[:, [0, 2, 1]]
    _add_targets(dec, prim, where, names, start, shapes, len(points),
                 lambda deltas: deltas @ linear.T)
    return points @ linear.T + world[:3, 3], triangles + start, None


def _add_targets(dec, prim, where, names, start, shapes, n_points, turn):
    """Each named POSITION morph target of ``prim``, turned into the scene frame by ``turn``."""
    for t, target in enumerate(prim.targets or []):
        index = _attribute(target, "POSITION")
        if index is None or t >= len(names):
            continue
        deltas = dec.positions(index, f"{where}.targets[{t}].POSITION", count=n_points)
        shapes.add(names[t], start, turn(deltas))


def _read_skinned(dec, prim, where, names, start, shapes, points, triangles, skin):
    """A skinned primitive placed by its per-vertex skinning matrices; a morph delta turns with
    its vertex's linear part (glTF morphs apply before skinning)."""
    linear = skin[:, :3, :3]
    mirrored = np.linalg.det(linear)[triangles].mean(axis=1) < 0
    triangles = np.where(mirrored[:, None], triangles[:, [0, 2, 1]], triangles)
    _add_targets(dec, prim, where, names, start, shapes, len(points),
                 lambda deltas: np.einsum("nij,nj->ni", linear, deltas))
    placed = np.einsum("nij,nj->ni", linear, points) + skin[:, :3, 3]
    return placed, triangles + start, linear


def read_gltf(path: Path, options: ReadOptions) -> FaceAsset:
    """Read every triangle mesh instance of ``path`` into one world-space face (module doc)."""
    path = Path(path)
    try:
        gltf, document, buffers = _load(path)
        return _read(_Decoder(gltf, buffers, str(path)), document, path, options)
    except AssetError:
        raise
    except (IndexError, KeyError, TypeError, ValueError, AttributeError) as exc:
        # Explicit checks cover the known ways a file can be broken; this catches the rest.
        raise AssetError(f"malformed glTF ({type(exc).__name__}: {exc})", file=str(path)) from exc


def _node_json(document: dict[str, Any], index: int | None) -> dict[str, Any]:
    nodes = document.get("nodes") if isinstance(document.get("nodes"), list) else []
    node = nodes[index] if index is not None and index < len(nodes) else None
    return node if isinstance(node, dict) else {}


def _read(dec: _Decoder, document: dict[str, Any], path: Path, options: ReadOptions) -> FaceAsset:
    gltf = dec.gltf
    points, triangles, spans, groups = [], [], [], {}
    shapes, start = _ShapeCollector(), 0
    instances = _instances(dec, _selected_meshes(dec, options.mesh))
    _check_declared(dec, instances, str(path))
    for node, m, world, joints in instances:
        mesh, name = gltf.meshes[m], _mesh_name(gltf.meshes[m], m)
        names = _target_names(mesh, m, str(path))
        shapes.describe(names, mesh, _node_json(document, node).get("weights"))
        for p, prim in enumerate(mesh.primitives or []):
            where = f"meshes[{m}].primitives[{p}]"
            mode = _TRIANGLES if prim.mode is None else prim.mode
            if mode != _TRIANGLES:
                raise dec.fail(f"{where}.mode", f"mesh '{name}' uses mode {mode} "
                                                f"({_MODES.get(mode, 'unknown')}); only "
                                                "TRIANGLES (4) can be read")
            if _attribute(prim.attributes, "POSITION") is None:
                continue
            pts, tris, skin = _read_primitive(dec, prim, where, world, names, start, shapes,
                                              joints)
            stop = start + len(pts)
            spans.append(PrimitiveSpan(node, m, p, start, stop, world, skin))
            for group in (name, f"{name}/{p}"):
                groups.setdefault(group, []).append(np.arange(start, stop))
            points.append(pts)
            triangles.append(tris)
            start = stop
    if not spans:
        raise dec.fail("meshes", "no TRIANGLES primitive with POSITION to read")
    face = _face_mesh(points, triangles, groups, spans, gltf, path)
    handle = GltfDocument(gltf, document, dec.buffers, tuple(spans), path)
    return FaceAsset(face, tuple(shapes.shapes(face.vertex_count)), path=str(path),
                     format="gltf", document=handle,
                     metadata={"default_weights": shapes.weights, "units": dict(GLTF_UNITS)})


def _check_declared(dec: _Decoder, instances, file: str) -> None:
    """Budgets from the declared counts, before any accessor is decoded: targets reusing a few
    accessors can declare gigabytes of deltas in a file of kilobytes."""
    vertices = 0
    shape_names: set[str] = set()
    values = 0
    for _, m, *_ in instances:
        mesh = dec.gltf.meshes[m]
        targets = _target_count(mesh)
        shape_names.update(_target_names(mesh, m, file))
        for prim in mesh.primitives or []:
            index = _attribute(prim.attributes, "POSITION")
            accessors = dec.gltf.accessors or []
            if isinstance(index, int) and not isinstance(index, bool) and \
                    0 <= index < len(accessors) and isinstance(accessors[index].count, int):
                count = accessors[index].count
                vertices += count
                values += count * targets
    budgets.check("vertices", vertices, file=file, field="meshes")
    budgets.check("shapes", len(shape_names), file=file, field="meshes")
    # parts per instance, then dense per shape: twice the declared values
    budgets.check("shape_memory_mb", round((values + len(shape_names) * vertices) * 24 / 2**20, 1),
                  file=file, field="meshes", unit=" MB")


def _face_mesh(points, triangles, groups, spans, gltf, path) -> Mesh:
    names = {_mesh_name(gltf.meshes[s.mesh], s.mesh) for s in spans}
    tris = np.concatenate(triangles)
    return Mesh(np.concatenate(points), np.full(len(tris), 3), tris.reshape(-1),
                name=names.pop() if len(names) == 1 else path.stem,
                groups={k: np.concatenate(v) for k, v in groups.items()}, source=str(path))


# ----------------------------------------------------------------------------------------------
# Writing: staging new binary data, then packing everything into one buffer


class _Spilled:
    """Bytes of a staged bufferView kept in the stage's temp file, not in memory."""

    def __init__(self, file, offset: int, length: int):
        self.file, self.offset, self.length = file, offset, length

    def __len__(self) -> int:
        return self.length

    def copy_to(self, handle) -> None:
        """Write the bytes to ``handle`` in blocks (io/atomic.py writes chunks with this)."""
        done = 0
        while done < self.length:
            block = os.pread(self.file.fileno(), min(_BLOCK, self.length - done),
                             self.offset + done)
            if not block:
                raise OSError(errno.EIO, "the glTF writer's temp file is short")
            handle.write(block)
            done += len(block)


# Staged bufferViews from this size on go to a temp file: a rig of hundreds of shapes onto a
# dense target is a GLB of hundreds of MB, which need not be in memory while it is built.
_SPILL_FROM = 1 << 16
_BLOCK = 1 << 23


class _Stage:
    """Appends accessors and bufferViews whose bytes are packed into the single output buffer.

    spill_dir : where the temp file of big views goes (unlinked at once: nothing stays behind).
    """

    def __init__(self, gltf: GLTF2, spill_dir: Path | None = None):
        self.gltf = gltf
        # id(BufferView) -> its bytes, for the new views
        self.data: dict[int, bytes | _Spilled] = {}
        self._spill_dir = spill_dir if spill_dir is not None and spill_dir.is_dir() else None
        self._spill = None

    def view(self, data: bytes, target: int | None = None) -> int:
        view = BufferView(buffer=0, byteOffset=0, byteLength=len(data), target=target)
        self.gltf.bufferViews.append(view)
        self.data[id(view)] = self._kept(data)
        return len(self.gltf.bufferViews) - 1

    def _kept(self, data: bytes) -> bytes | _Spilled:
        if len(data) < _SPILL_FROM:
            return data
        if self._spill is None:
            self._spill = tempfile.TemporaryFile(prefix=".fmc-gltf-", dir=self._spill_dir)
        offset = self._spill.seek(0, os.SEEK_END)
        self._spill.write(data)
        self._spill.flush()
        return _Spilled(self._spill, offset, len(data))

    def close(self) -> None:
        if self._spill is not None:
            self._spill.close()
            self._spill = None

    def accessor(self, **fields) -> int:
        self.gltf.accessors.append(Accessor(**fields))
        return len(self.gltf.accessors) - 1

    def dense(self, values: np.ndarray, kind: str, target: int | None = _ARRAY_BUFFER,
              bounds: bool = False) -> int:
        values = np.ascontiguousarray(values, dtype=np.float32)
        extra = _bounds(values) if bounds else {}
        return self.accessor(bufferView=self.view(values.tobytes(), target), componentType=_FLOAT,
                             count=len(values), type=kind, **extra)

    def indices(self, triangles: np.ndarray, n_vertices: int) -> int:
        # 65535 / 2**32-1 are primitive-restart values, which glTF forbids in indices.
        dtype, ctype = (np.uint16, 5123) if n_vertices <= 65535 else (np.uint32, 5125)
        flat = np.ascontiguousarray(triangles.reshape(-1), dtype=dtype)
        return self.accessor(bufferView=self.view(flat.tobytes(), _ELEMENT_ARRAY_BUFFER),
                             componentType=ctype, count=len(flat), type="SCALAR")

    def delta(self, deltas: np.ndarray, bounds: bool) -> int:
        """A VEC3 morph delta: sparse when under a third of the vertices move, else dense."""
        values = np.ascontiguousarray(deltas, dtype=np.float32)
        moving = np.flatnonzero(nonzero_rows(values))
        extra = _bounds(values) if bounds else {}
        if moving.size * 3 >= len(values):
            return self.dense(values, "VEC3", bounds=bounds)
        sparse = None
        if moving.size:  # no moving vertex: no bufferView and no sparse means all zeros
            dtype, ctype = next((d, c) for d, c in ((np.uint8, 5121), (np.uint16, 5123),
                                                    (np.uint32, 5125))
                                if moving[-1] <= np.iinfo(d).max)
            rows = self.view(moving.astype(dtype).tobytes())
            vals = self.view(np.ascontiguousarray(values[moving]).tobytes())
            sparse = Sparse(count=int(moving.size),
                            indices=AccessorSparseIndices(bufferView=rows, componentType=ctype),
                            values=AccessorSparseValues(bufferView=vals))
        return self.accessor(byteOffset=None, componentType=_FLOAT, count=len(values),
                             type="VEC3", sparse=sparse, **extra)


@dataclass(eq=False)
class GltfBuild:
    """A document being written: everything :func:`write_gltf` puts in the file, in memory.

    gltf : the document (a deep copy when it was rewritten from the face's own file).
    node_vertices : node index -> the face's vertex indices that node draws, in the order of
        its primitives' POSITION (only nodes that draw the face).
    morph_nodes : the nodes whose mesh holds the face's morph targets, one per blendshape in
        ``FaceAsset.blendshapes`` order (what a ``weights`` animation channel targets).
    """

    gltf: GLTF2
    stage: _Stage
    sources: tuple[bytes, ...]
    patches: dict[tuple, Any]
    node_vertices: dict[int, np.ndarray]
    morph_nodes: tuple[int, ...]

    def data(self, values: np.ndarray, kind: str, *, bounds: bool = False) -> int:
        """A new float32 accessor of ``values`` (rows of width 1/3/4 for SCALAR/VEC3/VEC4)
        on a bufferView with no target, as animation samplers need; returns its index."""
        values = np.asarray(values, dtype=np.float32).reshape(len(values), _WIDTHS[kind])
        return self.stage.dense(values, kind, target=None, bounds=bounds)

    def save(self, path: Path) -> list[Path]:
        """Pack every buffer view into one buffer and write the file(s) atomically."""
        self.gltf.asset.generator = f"fmc-pipeline {__version__}"
        try:
            blob = _pack(self.gltf, self.sources, self.stage)
            return _save(self.gltf, blob, self.patches, Path(path))
        finally:
            self.stage.close()


def _bounds(values: np.ndarray) -> dict[str, list[float]]:
    """min/max exactly as the validator recomputes them from the float32 data."""
    # along rows of the transpose: numpy reduces a 3-wide axis 0 some 30x slower
    columns = np.ascontiguousarray(values.T)
    return {"min": [float(v) for v in columns.min(axis=1)],
            "max": [float(v) for v in columns.max(axis=1)]}


def _pack(gltf: GLTF2, sources: tuple[bytes, ...], stage: _Stage) -> list[Any]:
    """Lay every bufferView (old or staged) into one buffer, 4-byte aligned, and point at it;
    returns the buffer as its chunks in order (joined only by the file write: one copy fewer of
    hundreds of MB for a rig of hundreds of shapes)."""
    align = gltf.required_alignment()
    chunks: list[Any] = []  # bytes, memoryviews and _Spilled
    length = 0
    for view in gltf.bufferViews:
        data = stage.data.get(id(view))
        if data is None:
            start = view.byteOffset or 0
            data = memoryview(sources[view.buffer])[start:start + view.byteLength]
        if -length % align:
            chunks.append(b"\0" * (-length % align))
            length += len(chunks[-1])
        view.buffer, view.byteOffset = 0, length
        chunks.append(data)
        length += len(data)
    if -length % 4:
        chunks.append(b"\0" * (-length % 4))
    return chunks


class _MorphNormals:
    """The NORMAL deltas of a piece's morph targets: the unit vertex normals of the moved piece
    minus the base's, exactly as ``vertex_normals(points + deltas) - base`` (the same sums in the
    same order, so the same bytes), but only where they can change: a vertex's normal moves
    only when a triangle at it has a moving corner. Most shapes of a rig move a part of the
    face, and this was 4/5 of writing a rig of hundreds of shapes."""

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        self.points, self.triangles = points, triangles
        self.face = face_normals(points, triangles)
        self.base = unit_rows(corner_sums(self.face, triangles, len(points)))
        self.corner_vertex = triangles.T.reshape(-1)
        self.columns = [np.ascontiguousarray(triangles[:, k]) for k in range(3)]

    def __call__(self, deltas: np.ndarray) -> np.ndarray:
        out = np.zeros_like(self.base)
        moving = nonzero_rows(deltas)
        touched = np.flatnonzero(np.logical_or.reduce([np.take(moving, column)
                                                      for column in self.columns]))
        if not len(touched):
            return out
        moved = self.points + deltas
        if 2 * len(touched) > len(self.triangles):  # most of the mesh: the plain sums
            # (a vertex no moving corner reaches gets its base normal back, bit for bit: 0)
            return unit_rows(corner_sums(face_normals(moved, self.triangles), self.triangles,
                                         len(self.points))) - self.base
        face = self.face.copy()
        corners = np.take(self.triangles, touched, axis=0)
        face[touched] = face_normals(moved, corners)
        changed = np.zeros(len(self.points), dtype=bool)
        changed[corners] = True
        # every corner at a changed vertex, in their order: the same sums as the whole mesh's
        summed = corner_sums(face, self.triangles, len(self.points),
                             np.flatnonzero(changed[self.corner_vertex]))
        out[changed] = unit_rows(summed[changed]) - self.base[changed]
        return out


def _target(stage: _Stage, deltas, normals: _MorphNormals | None) -> dict[str, int]:
    """POSITION (+ NORMAL when the base has normals) accessors of one morph target."""
    target = {"POSITION": stage.delta(deltas, bounds=True)}
    if normals is not None:
        target["NORMAL"] = stage.delta(normals(deltas), bounds=False)
    return target


def _unit_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Vertex normals with (0, 0, 1) for vertices on no triangle: glTF needs unit normals."""
    normals = vertex_normals(points, triangles)
    normals[np.linalg.norm(normals, axis=1) == 0] = (0.0, 0.0, 1.0)
    return normals


def _jsonable(value):
    if isinstance(value, np.generic | np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _check_writable(asset: FaceAsset, path: Path) -> list[Any] | None:
    """Fail before any byte is written; returns the shapes' metadata as plain JSON values."""
    for shape in asset.blendshapes:
        if not np.isfinite(shape.deltas).all():
            raise OutputError(f"blendshape '{shape.name}' has non-finite deltas", file=str(path),
                              field="blendshapes")
    if not any(shape.metadata for shape in asset.blendshapes):
        return None
    try:
        return json.loads(json.dumps([s.metadata for s in asset.blendshapes], allow_nan=False,
                                     default=_jsonable))
    except (TypeError, ValueError) as exc:
        raise OutputError(f"blendshape metadata is not JSON-serialisable ({exc})",
                          file=str(path), field="blendshapes.metadata") from exc


def _set_targets_extras(mesh, names: list[str], metadata: list[Any] | None) -> None:
    extras = dict(mesh.extras) if isinstance(mesh.extras, dict) else {}
    extras.pop("fmc", None)
    extras.pop("targetNames", None)
    if names:
        extras["targetNames"] = names
    if metadata is not None:
        extras["fmc"] = metadata
    mesh.extras = extras


def _default_weights(asset: FaceAsset) -> list[float]:
    known = asset.metadata.get("default_weights") or {}
    return [float(known.get(s.name, 0.0)) for s in asset.blendshapes]


def _pieces(asset: FaceAsset, options: dict[str, Any], path: Path) -> list[tuple[str, np.ndarray]]:
    """Writer option ``pieces``: [(mesh name, vertex indices), ...] splitting the face into one
    mesh (and node) per piece, e.g. so that an eye can turn by its node's transform; the first
    piece is the main mesh. Default: one piece, the whole face."""
    n = asset.mesh.vertex_count
    given = options.get("pieces")
    if not given:
        return [(asset.mesh.name, np.arange(n))]
    pieces = [(str(name), np.asarray(indices, dtype=np.int64).reshape(-1))
              for name, indices in given]
    owner = np.full(n, -1)
    for k, (name, indices) in enumerate(pieces):
        if indices.size == 0 or indices.min() < 0 or indices.max() >= n:
            raise OutputError(f"piece '{name}' must list vertex indices in 0..{n - 1}",
                              file=str(path), field="options.pieces")
        if (owner[indices] != -1).any() or np.unique(indices).size != indices.size:
            raise OutputError(f"piece '{name}' shares vertices with another piece",
                              file=str(path), field="options.pieces")
        owner[indices] = k
    if (owner == -1).any():
        raise OutputError(f"{int((owner == -1).sum())} vertices are in no piece",
                          file=str(path), field="options.pieces")
    return pieces


def _fresh(asset: FaceAsset, metadata, path: Path, options: dict[str, Any]) -> GltfBuild:
    """A new document for a face that did not come from glTF: one node and one mesh of one
    primitive per piece (:func:`_pieces`; by default a single one). The main piece holds every
    morph target; another piece holds them only if some shape moves one of its vertices."""
    gltf = GLTF2()
    stage = _Stage(gltf, Path(path).parent)
    points, triangles = asset.mesh.points, asset.mesh.triangles()
    if not len(triangles):
        raise OutputError("the mesh has no faces to write", file=str(path), field="mesh")
    pieces = _pieces(asset, options, path)
    owner = np.zeros(len(points), dtype=np.int64)
    for k, (_, indices) in enumerate(pieces):
        owner[indices] = k
    tri_owner = owner[triangles]
    straddling = (tri_owner != tri_owner[:, :1]).any(axis=1)
    if straddling.any():
        raise OutputError(f"{int(straddling.sum())} triangles join vertices of different "
                          "pieces", file=str(path), field="options.pieces")
    names = [s.name for s in asset.blendshapes]
    node_vertices, morph_nodes = {}, []
    gltf.nodes, gltf.meshes = [], []
    for k, (name, indices) in enumerate(pieces):
        local = np.full(len(points), -1, dtype=np.int64)
        local[indices] = np.arange(indices.size)
        tris = local[triangles[tri_owner[:, 0] == k]]
        if not len(tris):
            raise OutputError(f"piece '{name}' has no triangles", file=str(path),
                              field="options.pieces")
        whole = len(pieces) == 1
        pts = points if whole else points[indices]

        def deltas(shape, indices=indices, whole=whole):  # no copy of every shape at once
            return shape.deltas if whole else shape.deltas[indices]

        shaped = k == 0 or any(deltas(s).any() for s in asset.blendshapes)
        # Option normal_deltas=False leaves NORMAL out of the targets (a source-only asset
        # needs none).
        normals = _MorphNormals(pts, tris) if options.get("normal_deltas", True) and shaped \
            else None
        attributes = Attributes(POSITION=stage.dense(pts, "VEC3", bounds=True),
                                NORMAL=stage.dense(_unit_normals(pts, tris), "VEC3"))
        targets = [_target(stage, deltas(s), normals) for s in asset.blendshapes] \
            if shaped else []
        mesh = pygltflib.Mesh(name=name, primitives=[Primitive(
            attributes=attributes, indices=stage.indices(tris, len(pts)), mode=_TRIANGLES,
            targets=targets)])
        if shaped:
            mesh.weights = _default_weights(asset)
            _set_targets_extras(mesh, names, metadata)
            if names:
                morph_nodes.append(len(gltf.nodes))
        node_vertices[len(gltf.nodes)] = indices
        gltf.meshes.append(mesh)
        gltf.nodes.append(Node(mesh=k, name=name))
    gltf.scenes = [Scene(nodes=list(range(len(pieces))))]
    gltf.scene = 0
    return GltfBuild(gltf, stage, (), {}, node_vertices, tuple(morph_nodes))


# ----------------------------------------------------------------------------------------------
# Writing back into the source document


def _first_instances(doc: GltfDocument) -> dict[int, list[PrimitiveSpan]]:
    """mesh -> the spans of its first instance (later instances' deltas are not written)."""
    out: dict[int, list[PrimitiveSpan]] = {}
    first_node: dict[int, int | None] = {}
    for span in doc.spans:
        if first_node.setdefault(span.mesh, span.node) == span.node:
            out.setdefault(span.mesh, []).append(span)
    return out


def _inverse_linear(span: PrimitiveSpan, path: Path) -> np.ndarray:
    linear = span.world[:3, :3]
    if abs(np.linalg.det(linear)) < 1e-300:
        raise OutputError(f"nodes[{span.node}] has a singular world transform; its deltas "
                          "cannot be put back in mesh space", file=str(path),
                          field=f"nodes[{span.node}]")
    return np.linalg.inv(linear)


def _to_mesh_space(span: PrimitiveSpan, deltas: np.ndarray, path: Path) -> np.ndarray:
    """World-space deltas of one span back in its mesh's own space (the read's inverse)."""
    if span.skin_linear is None:
        return deltas @ _inverse_linear(span, path).T
    if (np.abs(np.linalg.det(span.skin_linear)) < 1e-300).any():
        raise OutputError(f"nodes[{span.node}] has vertices whose skinning matrix is singular; "
                          "their deltas cannot be put back in mesh space", file=str(path),
                          field=f"nodes[{span.node}].skin")
    return np.linalg.solve(span.skin_linear, deltas[..., None])[..., 0]


def _rewrite_mesh(dec, stage, gltf, m, spans, asset, metadata, path) -> list[str]:
    """Replace mesh m's targets on every covered primitive; returns its old target names."""
    mesh = gltf.meshes[m]
    old = _target_names(dec.gltf.meshes[m])
    for span in spans:
        prim = mesh.primitives[span.primitive]
        where = f"meshes[{m}].primitives[{span.primitive}]"
        points = dec.positions(_attribute(prim.attributes, "POSITION"),
                               f"{where}.attributes.POSITION")
        triangles = dec.triangles(prim, where, len(points))
        normals = None
        if _attribute(prim.attributes, "NORMAL") is not None:
            normals = _MorphNormals(points, triangles)
        prim.targets = [_target(stage, _to_mesh_space(span, s.deltas[span.start:span.stop],
                                                      path), normals)
                        for s in asset.blendshapes]
    names = [s.name for s in asset.blendshapes]
    mesh.weights = _relaid(mesh.weights, old, names)
    _set_targets_extras(mesh, names, metadata)
    return old


def _relaid(weights, old: list[str], new: list[str]) -> list[float]:
    """Weights per new name: the old value for a name that stays, 0 for a new one."""
    weights = list(weights or [])
    by_name = {name: weights[i] for i, name in enumerate(old) if i < len(weights)}
    return [float(by_name.get(name, 0.0)) for name in new]


def _relay_animations(dec, stage, gltf, relaid: dict[int, tuple[list[str], list[str]]],
                      path: Path) -> None:
    """Re-lay every weights sampler of a rewritten mesh's node for the new target list."""
    for a, animation in enumerate(gltf.animations or []):
        done: set[int] = set()
        channels = list(animation.channels or [])
        for channel in channels:
            target = channel.target
            if target is None or target.path != "weights" or target.node is None:
                continue
            mesh = gltf.nodes[target.node].mesh
            if mesh not in relaid or relaid[mesh][0] == relaid[mesh][1]:
                continue
            if not relaid[mesh][1]:
                animation.channels.remove(channel)
            elif channel.sampler not in done:
                done.add(channel.sampler)
                _relay_sampler(dec, stage, animation.samplers[channel.sampler], *relaid[mesh],
                               f"animations[{a}].samplers[{channel.sampler}]", path)
        if len(animation.channels) < len(channels):
            _drop_unused_samplers(animation)
    gltf.animations = [a for a in gltf.animations or [] if a.channels]


def _relay_sampler(dec, stage, sampler, old, new, where: str, path: Path) -> None:
    frames = dec.accessor(sampler.input, f"{where}.input").shape[0]
    values = dec.accessor(sampler.output, f"{where}.output")[:, 0]
    rows = frames * (3 if sampler.interpolation == "CUBICSPLINE" else 1)
    if values.size != rows * len(old):
        raise OutputError(f"output has {values.size} values, expected {rows} x {len(old)} "
                          "weights", file=str(path), field=where)
    table = values.reshape(rows, len(old))
    out = np.zeros((rows, len(new)), np.float32)
    for j, name in enumerate(new):
        if name in old:
            out[:, j] = table[:, old.index(name)]
    sampler.output = stage.dense(out.reshape(-1, 1), "SCALAR", target=None)


def _drop_unused_samplers(animation) -> None:
    """Remove the samplers a shape-less rewrite left without a channel."""
    used = sorted({c.sampler for c in animation.channels})
    renumber = {old: new for new, old in enumerate(used)}
    animation.samplers = [animation.samplers[i] for i in used]
    for channel in animation.channels:
        channel.sampler = renumber[channel.sampler]


def _unmodelled(doc: GltfDocument, relaid) -> dict[tuple, Any]:
    """What pygltflib drops, to patch back into the JSON: node.weights (re-laid), sampler names."""
    patches: dict[tuple, Any] = {}
    for i, node in enumerate(doc.json.get("nodes") or []):
        if isinstance(node, dict) and isinstance(node.get("weights"), list):
            weights = node["weights"]
            if node.get("mesh") in relaid:
                weights = _relaid(weights, *relaid[node["mesh"]])
            if weights:  # a mesh left without targets takes no weights
                patches[("nodes", i, "weights")] = weights
    for i, sampler in enumerate(doc.json.get("samplers") or []):
        if isinstance(sampler, dict) and isinstance(sampler.get("name"), str):
            patches[("samplers", i, "name")] = sampler["name"]
    return patches


def _embed_images(gltf: GLTF2, stage: _Stage, source: Path, path: Path) -> None:
    """External image files go into the buffer: the output must not depend on its folder."""
    for i, image in enumerate(gltf.images or []):
        if not isinstance(image.uri, str) or image.uri.startswith("data:"):
            continue
        data = _read_relative(image.uri, source, f"images[{i}].uri", OutputError)
        mime = image.mimeType or next((m for magic, m in _IMAGE_MAGIC if data.startswith(magic)),
                                      "image/webp" if data[8:12] == b"WEBP" else None)
        if mime is None:
            raise OutputError(f"cannot tell the type of image '{image.uri}'", file=str(path),
                              field=f"images[{i}]")
        image.uri, image.mimeType, image.bufferView = None, mime, stage.view(data)


def _rewrite(doc: GltfDocument, asset: FaceAsset, metadata, path: Path) -> GltfBuild:
    """The source document with the covered meshes' morph targets replaced (module doc)."""
    if doc.vertex_count != asset.mesh.vertex_count:
        raise OutputError(f"the face has {asset.mesh.vertex_count} vertices but its glTF "
                          f"document covers {doc.vertex_count}", file=str(path), field="mesh")
    gltf = copy.deepcopy(doc.gltf)
    dec = _Decoder(doc.gltf, doc.buffers, str(doc.source))
    stage = _Stage(gltf, Path(path).parent)
    names = [s.name for s in asset.blendshapes]
    relaid = {m: (_rewrite_mesh(dec, stage, gltf, m, spans, asset, metadata, path), names)
              for m, spans in _first_instances(doc).items()}
    _relay_animations(dec, stage, gltf, relaid, path)
    renumber_safe = all(name.startswith(_RENUMBER_SAFE) for name in gltf.extensionsUsed or [])
    if renumber_safe:
        _drop_unused_images(gltf)
    _embed_images(gltf, stage, doc.source, path)
    if renumber_safe:
        # everything nobody references goes, not only what the rewrite orphaned: bytes the
        # output does not use must not ride along (a view onto another file, say)
        _drop_orphans(gltf, (set(range(len(gltf.accessors))), set(range(len(gltf.bufferViews)))))
    for accessor in gltf.accessors:  # pygltflib fills in byteOffset 0, invalid without a view
        if accessor.bufferView is None:
            accessor.byteOffset = None
    node_vertices: dict[int, list[np.ndarray]] = {}
    for span in doc.spans:
        if span.node is not None:
            node_vertices.setdefault(span.node, []).append(np.arange(span.start, span.stop))
    morph_nodes = tuple(node_vertices) if names else ()
    return GltfBuild(gltf, stage, doc.buffers, _unmodelled(doc, relaid),
                     {n: np.concatenate(v) for n, v in node_vertices.items()}, morph_nodes)


# ----------------------------------------------------------------------------------------------
# Dropping the accessors / bufferViews the rewrite orphaned (renumbering every reference)


def _accessor_slots(gltf: GLTF2) -> list[tuple[Any, str]]:
    """(holder, key) of every accessor index in the core schema and EXT_mesh_gpu_instancing."""
    slots: list[tuple[Any, str]] = []
    for mesh in gltf.meshes or []:
        for prim in mesh.primitives or []:
            attributes = prim.attributes
            holder = attributes if isinstance(attributes, dict) else attributes.__dict__
            slots += [(holder, k) for k, v in holder.items() if v is not None]
            slots += [(prim.__dict__, "indices")] if prim.indices is not None else []
            slots += [(t, k) for t in prim.targets or [] for k in t]
    for animation in gltf.animations or []:
        for sampler in animation.samplers or []:
            slots += [(sampler.__dict__, "input"), (sampler.__dict__, "output")]
    for skin in gltf.skins or []:
        if skin.inverseBindMatrices is not None:
            slots.append((skin.__dict__, "inverseBindMatrices"))
    for node in gltf.nodes or []:
        instancing = (node.extensions or {}).get("EXT_mesh_gpu_instancing") or {}
        holder = instancing.get("attributes") or {}
        slots += [(holder, k) for k in holder]
    return slots


def _view_slots(gltf: GLTF2) -> list[tuple[Any, str]]:
    slots: list[tuple[Any, str]] = []
    for accessor in gltf.accessors:
        if accessor.bufferView is not None:
            slots.append((accessor.__dict__, "bufferView"))
        if accessor.sparse is not None:
            slots += [(accessor.sparse.indices.__dict__, "bufferView"),
                      (accessor.sparse.values.__dict__, "bufferView")]
    slots += [(image.__dict__, "bufferView") for image in gltf.images or []
              if image.bufferView is not None]
    return slots


def _drop_orphans(gltf: GLTF2, before: tuple[set[int], set[int]]) -> None:
    """Remove what was referenced before the rewrite and is not now; other unused objects stay."""
    used = {h[k] for h, k in _accessor_slots(gltf)}
    keep = [i for i in range(len(gltf.accessors)) if i in used or i not in before[0]]
    _renumber(gltf, "accessors", keep, _accessor_slots(gltf))
    used = {h[k] for h, k in _view_slots(gltf)}
    keep = [i for i in range(len(gltf.bufferViews)) if i in used or i not in before[1]]
    _renumber(gltf, "bufferViews", keep, _view_slots(gltf))


def _image_slots(gltf: GLTF2) -> list[tuple[Any, str]]:
    """(holder, key) of every image index: texture sources, and the texture extensions'."""
    slots: list[tuple[Any, str]] = []
    for texture in gltf.textures or []:
        if isinstance(texture.source, int):
            slots.append((texture.__dict__, "source"))
        for extension in (texture.extensions or {}).values():
            if isinstance(extension, dict) and isinstance(extension.get("source"), int):
                slots.append((extension, "source"))
    return slots


def _drop_unused_images(gltf: GLTF2) -> None:
    """Images no texture uses are not read, embedded or carried into the output."""
    if not gltf.images:
        return
    slots = _image_slots(gltf)
    used = {holder[key] for holder, key in slots}
    _renumber(gltf, "images", [i for i in range(len(gltf.images)) if i in used], slots)


def _renumber(gltf: GLTF2, kind: str, keep: list[int], slots) -> None:
    mapping = {old: new for new, old in enumerate(keep)}
    items = getattr(gltf, kind)
    setattr(gltf, kind, [items[i] for i in keep])
    for holder, key in slots:
        holder[key] = mapping[holder[key]]


# ----------------------------------------------------------------------------------------------
# Entry point and serialisation


def build_gltf(path: Path, asset: FaceAsset, options: dict[str, Any]) -> GltfBuild:
    """The document :func:`write_gltf` would write for ``asset``, assembled in memory (nothing is
    written), for callers that add to it (animations) before :meth:`GltfBuild.save`."""
    path = Path(path)
    if path.suffix.lower() not in (".gltf", ".glb"):
        raise OutputError("glTF output must end in .gltf or .glb", file=str(path))
    metadata = _check_writable(asset, path)
    if isinstance(asset.document, GltfDocument):
        try:
            return _rewrite(asset.document, asset, metadata, path)
        except (IndexError, KeyError, TypeError, AttributeError) as exc:
            # The reader checked what it read; parts it never touched may still be broken.
            raise OutputError(f"the source glTF {asset.document.source} is malformed outside "
                              f"its meshes ({type(exc).__name__}: {exc})", file=str(path)) from exc
    meshes = getattr(asset.document, "mesh_pieces", None)  # a USD asset read whole, OBJ objects
    if meshes is not None and not options.get("pieces") and \
            asset.document.vertex_count == asset.mesh.vertex_count and len(meshes()) > 1:
        options = {**options, "pieces": meshes()}  # every mesh its own node, as in the asset
    frame = to_gltf_frame(asset)
    if frame is not None:  # e.g. a USD asset in centimetres: written in metres, Y-up (units.py)
        asset = transformed(asset, frame)
    return _fresh(asset, metadata, path, options)


def write_gltf(path: Path, asset: FaceAsset, options: dict[str, Any]) -> list[Path]:
    """Write ``asset`` as .gltf (+ <stem>.bin) or .glb; every file is replaced atomically.

    A face read from glTF goes back into its document; a mesh instanced by several nodes takes
    its deltas from the first instance only (the others would be the same shape transformed).
    """
    return build_gltf(path, asset, options).save(path)


def _json_text(gltf: GLTF2, patches: dict[tuple, Any]) -> str:
    """pygltflib's JSON, plus the properties it does not model."""
    # gltf_to_json's data without its indentation (indent forces json's pure-Python encoder)
    document = json.loads(gltf.to_json(default=pygltflib.json_serial, allow_nan=False,
                                       skipkeys=True))
    for (kind, index, key), value in patches.items():
        document[kind][index][key] = value
    return json.dumps(document, allow_nan=False, separators=(",", ":"))


def _glb(text: str, blob: list[Any]) -> list[Any]:
    """The GLB container, written here because pygltflib's own would drop the patched JSON."""
    data = text.encode("utf-8")
    data += b" " * (-len(data) % 4)
    size = sum(len(chunk) for chunk in blob)
    head = struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(data) + 8 + size)
    return [head, struct.pack("<I4s", len(data), b"JSON"), data,
            struct.pack("<I4s", size, b"BIN\0"), *blob]


def _save(gltf: GLTF2, blob: list[Any], patches: dict[tuple, Any],
          path: Path) -> list[Path]:
    """Serialise fully in memory first, so a failure leaves every existing file untouched."""
    glb = path.suffix.lower() == ".glb"
    bin_path = path.with_name(f"{path.stem}.bin")
    uri = None if glb else urllib.parse.quote(bin_path.name)
    gltf.buffers = [Buffer(uri=uri, byteLength=sum(len(chunk) for chunk in blob))]
    try:
        text = _json_text(gltf, patches)
    except (TypeError, ValueError) as exc:
        raise OutputError(f"cannot serialise the glTF document ({exc})", file=str(path)) from exc
    try:
        if glb:
            atomic_write_bytes(path, _glb(text, blob))
            return [path]
        # both or neither: a .gltf must never point at a .bin of another write
        atomic_write_files([(bin_path, blob), (path, text.encode("utf-8"))])
    except OSError as exc:
        raise OutputError(f"cannot write: {exc.strerror or exc}",
                          file=str(exc.filename or path)) from exc
    return [path, bin_path]


register(Adapter("gltf", (".gltf", ".glb"), read=read_gltf, write=write_gltf,
                 options={"normal_deltas": bool}))
