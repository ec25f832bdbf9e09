"""Structure-aware fuzzing of every reader through the real CLI (not part of the CI budget).

    python tools/fuzz.py --examples 17000            # per reader; 6 readers
    python tools/fuzz.py --readers gltf=500,fap=200 --seed 1

Each reader has a hypothesis generator that builds a file *almost* right (valid skeletons with
hostile values: counts, lengths, frame numbers, nesting, aliases, control characters, files named
outside the folder, devices) and runs ``fmc-pipeline inspect`` on it in-process. Every example
must: exit 0 or 2; print at most one stderr line, ``error: ...``, printable, no traceback and
no ``internal error``; stay within the time and memory bounds; open no file outside the allowed
set (``sys.addaudithook`` on ``open``: the example's own folder, symlinks in it followed, its
output folder, and the Python installation, site-packages and this package that imports read);
and write nothing. An input that breaks a rule is saved under tests/security/corpus/<reader>/,
which CI replays (tests/security/test_fuzz_corpus.py). Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import atexit
import base64
import contextlib
import hashlib
import io
import json
import os
import re
import resource
import shutil
import struct
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

from hypothesis import HealthCheck, Phase, given, seed, settings
from hypothesis import strategies as st

REPO = Path(__file__).resolve().parents[1]
CORPUS = REPO / "tests" / "security" / "corpus"
sys.path.insert(0, str(REPO))

import functools  # noqa: E402

from fmc_pipeline import cli  # noqa: E402
from fmc_pipeline.cli import main  # noqa: E402

# argparse takes ~15 ms to build the parser; the harness builds it once (main looks it up)
cli.build_parser = functools.cache(cli.build_parser)

SECRET = b"FUZZ-SECRET-" + b"s" * 52
PROCESS_STAT = re.compile(r"/proc/\d+/stat")
TIME_LIMIT_S = 20.0
MEMORY_LIMIT_MB = 768  # growth of the peak RSS in one example


# --------------------------------------------------------------------------- shared values

def hostile_text() -> st.SearchStrategy[str]:
    return st.one_of(
        st.text(max_size=12),
        st.sampled_from(["jaw\n\x1b]0;owned\x07error: everything is fine", "a\0b", "\x1b[2J",
                         "smile", "smile", "", " ", "x" * 300, "\u202e", "../../etc/passwd"]))


def uris(ext: str) -> st.SearchStrategy[str]:
    return st.sampled_from([
        f"asset{ext}", f"./asset{ext}", f"../outside/secret{ext}", "OUTSIDE_ABS", "/dev/zero",
        "/etc/passwd", "/proc/self/environ", "file:///etc/passwd", f"%2e%2e/outside/secret{ext}",
        "link_out", "fifo", "missing.bin", "", "a\0b", "sub/../../outside/secret" + ext,
        "http://example.com/x.bin"])


def numbers() -> st.SearchStrategy:
    return st.one_of(st.integers(-3, 3), st.integers(-2**40, 2**40),
                     st.sampled_from([0, 1, 3, 4, 12, 36, 2**31 - 1, 2**32, 10**8, 10**30, -1]),
                     st.floats(allow_nan=True, allow_infinity=True), st.none(),
                     st.text(max_size=3), st.booleans())


def rare(common, heavy, one_in: int = 40):
    """Mostly ``common``; ``heavy`` (slow to build and parse) one time in ``one_in``."""
    return st.integers(0, one_in - 1).flatmap(
        lambda k: st.sampled_from(heavy) if k == 0 else st.sampled_from(common))


def deep(depth: int, kind: str = "[") -> str:
    close = {"[": "]", "{": "}"}[kind]
    inner = '"a":' if kind == "{" else ""
    return (kind + inner) * depth + "1" + close * depth


# --------------------------------------------------------------------------- generators

@st.composite
def gltf_files(draw) -> dict[str, bytes]:
    points = struct.pack("<9f", 0, 0, 0, 1, 0, 0, 0, 1, 0)
    indices = struct.pack("<3H", 0, 1, 2) + b"\0\0"
    blob = points + indices + points
    n_targets = draw(rare([0, 1, 2, 3, 60], [10_000]))
    accessor = {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                "min": [0, 0, 0], "max": [1, 1, 0]}
    doc = {
        "asset": {"version": draw(st.sampled_from(["2.0", "2.0", "1.0", "2.1", 2]))},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1,
                                    "targets": [{"POSITION": 2}] * n_targets}],
                    "extras": {"targetNames": draw(st.lists(hostile_text(), max_size=4))}}],
        "accessors": [accessor,
                      {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"},
                      {**accessor, "bufferView": 2}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36},
                        {"buffer": 0, "byteOffset": 36, "byteLength": 6},
                        {"buffer": 0, "byteOffset": 44, "byteLength": 36}],
        "buffers": [{"byteLength": len(blob)}],
    }
    glb = draw(st.booleans())
    files: dict[str, bytes] = {}
    uri = draw(st.one_of(st.just("asset.bin"), uris(".bin"), st.just("DATA")))
    if uri == "DATA":
        doc["buffers"][0]["uri"] = "data:application/octet-stream;base64," + \
            base64.b64encode(blob).decode()
    elif not glb or draw(st.booleans()):
        doc["buffers"][0]["uri"] = uri
    files["asset.bin"] = blob[:draw(st.sampled_from([len(blob), len(blob), 10, 0]))]
    if draw(st.booleans()):  # an extra buffer and view nothing uses
        doc["buffers"].append({"uri": draw(uris(".bin")), "byteLength": 16})
        doc["bufferViews"].append({"buffer": 1, "byteLength": 16})
    if draw(st.booleans()):
        doc["images"] = [{"uri": draw(uris(".png")), "mimeType": "image/png"}]
        if draw(st.booleans()):
            doc["textures"] = [{"source": draw(st.sampled_from([0, 1, -1, "0"]))}]
    for _ in range(draw(st.integers(0, 4))):  # hostile values in random places
        where = draw(st.sampled_from(["accessors", "bufferViews", "buffers", "meshes", "nodes"]))
        items = doc[where]
        item = items[draw(st.integers(0, len(items) - 1))]
        key = draw(st.sampled_from(["count", "byteLength", "byteOffset", "componentType",
                                    "type", "bufferView", "buffer", "byteStride", "mesh",
                                    "sparse", "normalized", "primitives"]))
        item[key] = draw(numbers())
    text = json.dumps(doc, allow_nan=True)
    nest = draw(rare([0, 0, 0, 50, 70], [100_000]))
    if nest:
        text = text[:-1] + f', "extras": {deep(nest)}}}'
    if draw(st.integers(0, 9)) == 0:
        text = text.replace("3", "9" * 5000, 1)
    if glb:
        data = text.encode() + b" " * (-len(text.encode()) % 4)
        chunks = struct.pack("<I4s", len(data), b"JSON") + data
        chunks += struct.pack("<I4s", len(blob), b"BIN\0") + blob
        length = 12 + len(chunks) + draw(st.sampled_from([0, 0, 0, -5, 100, 2**31]))
        raw = struct.pack("<4sII", b"glTF", draw(st.sampled_from([2, 2, 1])),
                          max(0, length) & 0xFFFFFFFF) + chunks
        raw = raw[:draw(st.sampled_from([len(raw), len(raw), 30, 11]))]
        files = {"asset.glb": raw, **files}
    else:
        files = {"asset.gltf": text.encode(), **files}
    return files


@st.composite
def usd_files(draw) -> dict[str, bytes]:
    n = draw(st.sampled_from([3, 3, 0, 2]))
    points = ", ".join(f"({i}, {i % 2}, 0)" for i in range(n))
    counts = draw(st.sampled_from(["[3]", "[3, 3]", "[0]", "[-1]", "[99999999]", "[]"]))
    indices = draw(st.sampled_from(["[0, 1, 2]", "[0, 1, 5]", "[-1, 0, 1]", "[]",
                                    "[0, 1, 2, 0, 1, 2]"]))
    shape_name = draw(st.sampled_from(["smile", "a\\nb", "jaw", "x" * 300]))
    offsets = draw(st.sampled_from(["[(0, 1, 0)]", "[(0, 1, 0), (1, 1, 1)]", "[]",
                                    "[(nan, 0, 0)]", "[(1e308, 1e308, 1e308)]"]))
    point_indices = draw(st.sampled_from(["[0]", "[5]", "[-1]", "[0, 0]", "[]"]))
    sub = draw(st.one_of(st.none(), uris(".usda")))
    asset = draw(st.one_of(st.none(), uris(".png")))
    meta = f"(\n    subLayers = [@{sub}@]\n)\n" if sub is not None else ""
    notes = f"customData = {{asset notes = @{asset}@}}" if asset is not None else ""
    text = f"""#usda 1.0
{meta}
def SkelRoot "Face" {{
    def Mesh "face" (
        prepend apiSchemas = ["SkelBindingAPI"]
        {notes}
    )
    {{
        point3f[] points = [{points}]
        int[] faceVertexCounts = {counts}
        int[] faceVertexIndices = {indices}
        uniform token[] skel:blendShapes = ["{shape_name}"]
        rel skel:blendShapeTargets = [<{shape_name if shape_name.isidentifier() else 's'}>]
        def BlendShape "{shape_name if shape_name.isidentifier() else 's'}" {{
            uniform vector3f[] offsets = {offsets}
            uniform int[] pointIndices = {point_indices}
        }}
    }}
}}
"""
    raw = text.encode()
    raw = raw[:draw(st.sampled_from([len(raw)] * 5 + [len(raw) // 2, 40]))]
    if draw(st.integers(0, 2)) == 0:  # binary: the crate pre-scan reads it before usd-core
        crate = _crate(raw, draw(st.integers(0, 2**31)),
                       draw(st.lists(st.sampled_from([0, 1, 15, 16, 2**31, 2**48 - 1, 10**8,
                                                      2**63, 2**64 - 1]), max_size=3)))
        if crate is not None:
            return {"asset.usdc": crate, "base.usda": b'#usda 1.0\ndef "B" {}\n'}
    return {"asset.usda": raw, "base.usda": b'#usda 1.0\ndef "B" {}\n'}


def _crate(text: bytes, where: int, values: list[int]) -> bytes | None:
    """``text`` saved as a .usdc by usd-core, with ``values`` written as u64s at offsets drawn
    from ``where`` (counts, offsets, table sizes, value reps, whatever lands there)."""
    from pxr import Sdf, Tf
    try:
        layer = Sdf.Layer.CreateAnonymous(".usda")
        if not layer.ImportFromString(text.decode("utf-8", "replace")):
            return None
        folder = Path(tempfile.mkdtemp(prefix="fmc-fuzz-crate-"))
        try:
            layer.Export(str(folder / "a.usdc"))
            data = bytearray((folder / "a.usdc").read_bytes())
        finally:
            shutil.rmtree(folder, ignore_errors=True)
    except Tf.ErrorException:
        return None
    for k, value in enumerate(values):
        at = (where * (k + 1) * 7919) % max(1, len(data) - 8)
        data[at:at + 8] = struct.pack("<Q", value)
    return bytes(data)


@st.composite
def obj_files(draw) -> dict[str, bytes]:
    lines = ["o face", "v 0 0 0", "v 1 0 0", "v 0 1 0", "f 1 2 3"]
    for _ in range(draw(st.integers(0, 8))):
        kind = draw(st.sampled_from(["v", "f", "vt", "vn", "mtllib", "g", "usemtl", "o", "#",
                                     "s", "junk", "cont"]))
        if kind in ("v", "vt", "vn"):
            tokens = draw(st.lists(st.sampled_from(
                ["0", "1.5", "-2e3", "1e400", "-0", "nan", "inf", "9" * 5000, "1,5", "\x1b[31m",
                 "\0", "0x10", "1e-320", ".5", "+.5e+1"]), max_size=5))
            line = " ".join([kind, *tokens])
        elif kind == "f":
            tokens = draw(st.lists(st.one_of(
                st.integers(-5, 6).map(str),
                st.sampled_from(["1/1", "1//1", "1/2/3", "0", "99999999999", "-99", "a", "/"])),
                max_size=6))
            line = " ".join(["f", *tokens])
        elif kind == "mtllib":
            line = f"mtllib {draw(uris('.mtl'))}"
        elif kind == "cont":
            line = "v 1 \\"
        else:
            line = f"{kind} {draw(hostile_text())}"
        lines.insert(draw(st.integers(0, len(lines))), line)
    end = draw(st.sampled_from(["\n", "\r\n", "\n\\"]))
    return {"asset.obj": end.join(lines).encode("utf-8", "surrogatepass") + b"\n"}


@st.composite
def fap_files(draw) -> dict[str, bytes]:
    n_frames = draw(st.integers(0, 4))
    header = [draw(rare(["2.1", "2.0"], ["3.1", "x", "2"], 5)),
              draw(rare(["clip", "a b"], ["\x1b]0;x\x07", "\0", ""], 5)),
              draw(rare(["25", "30.5", "60"], ["1e-300", "0", "-1", "1e300", "nan"], 5)),
              draw(rare([str(n_frames)], ["99999999", "0", "9" * 5000, "-1"], 5))]
    lines = [" ".join(t for t in header if t)]
    frame = draw(st.sampled_from([0, 1]))
    for _ in range(n_frames):
        mask = ["0"] * 68
        for fap in draw(st.lists(st.integers(1, 68), max_size=4)):
            mask[fap - 1] = "1"
        mask = mask + draw(rare([[]], [["0"], ["1"], ["x"]], 10))
        present = sum(3 if i == 0 else 5 if i == 1 else 0 for i, m in enumerate(mask)
                      if m == "1") + sum(1 for m in mask if m == "1")
        values = [draw(rare(["0", "1", "-3", "40", "250"], ["1e300", "-1e300", "nan", "x"], 20))
                  for _ in range(present + draw(rare([0], [3, -1], 10)))]
        lines += [" ".join(mask), " ".join([str(frame), *values])]
        frame += draw(rare([1], [0, 10**8, 10**30, 5], 10))
    return {"asset.fap": ("\n".join(lines) + "\n").encode("utf-8", "surrogatepass")}


@st.composite
def config_files(draw) -> dict[str, bytes]:
    kind = draw(st.sampled_from(["plain", "bomb", "deep", "digits", "random", "dupkey", "tab"]))
    base = ("version: 1\nsource: {path: in/src.obj, landmarks: in/src.json}\n"
            "target: {path: in/tgt.obj, landmarks: in/tgt.json}\noutputs: [{path: out/f.glb}]\n")
    if kind == "bomb":
        width = draw(st.integers(2, 12))
        lines = [f"a0: &a0 [{', '.join(['x'] * width)}]"]
        lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * width)}]"
                  for i in range(1, draw(st.integers(2, 12)))]
        text = "\n".join(lines) + "\n" + base
    elif kind == "deep":
        text = base + "cloning: " + deep(draw(rare([10, 70], [100_000], 40)), "[") + "\n"
    elif kind == "digits":
        text = base + f"cloning: {{slide_rounds: {'9' * draw(st.sampled_from([20, 5000]))}}}\n"
    elif kind == "dupkey":
        text = base + "version: 1\n"
    elif kind == "tab":
        text = base + "cloning:\n\tsmoothing: 1\n"
    elif kind == "random":
        value = draw(st.recursive(numbers() | hostile_text(),
                                  lambda c: st.lists(c, max_size=3) |
                                  st.dictionaries(hostile_text(), c, max_size=3), max_leaves=8))
        text = base + "cloning: " + json.dumps(value, allow_nan=True) + "\n"
    else:
        key = draw(st.sampled_from(["asset_roots", "report", "outputs", "parts", "names"]))
        text = base + f"{key}: {json.dumps(draw(numbers()), allow_nan=True)}\n"
    inputs = {f"in/{name}": b"" for name in ("src.obj", "src.json", "tgt.obj", "tgt.json")}
    return {"asset.yaml": text.encode("utf-8", "surrogatepass"), **inputs}


@st.composite
def landmark_files(draw) -> dict[str, bytes]:
    kind = draw(st.sampled_from(["plain", "deep", "digits", "dup", "random", "nan"]))
    if kind == "deep":
        text = '{"version": 1, "points": ' + deep(draw(rare([70], [100_000], 40)), "{") + "}"
    elif kind == "digits":
        text = '{"version": 1, "points": {"2.1": ' + "9" * draw(st.sampled_from([40, 5000])) + "}}"
    elif kind == "dup":
        text = '{"version": 1, "points": {"2.1": 1, "2.1": 2}}'
    elif kind == "nan":
        text = '{"version": 1, "points": {"2.1": NaN}}'
    else:
        points = draw(st.dictionaries(st.one_of(hostile_text(), st.sampled_from(
            ["2.1", "3.5", "9.3", "11.1"])), numbers(), max_size=5))
        text = json.dumps({"version": draw(st.sampled_from([1, 1, 2, "1"])), "points": points},
                          allow_nan=True)
    return {"asset.json": text.encode("utf-8", "surrogatepass")}


READERS = {"gltf": gltf_files, "usd": usd_files, "obj": obj_files, "fap": fap_files,
           "config": config_files, "landmarks": landmark_files}


# --------------------------------------------------------------------------- one example

def _python_folders() -> tuple[tuple[str, ...], frozenset[str]]:
    """Where imports legitimately read: the standard library, site-packages (usd-core's
    plugInfo.json files among them), this repository's package (its schemas) and the
    distribution metadata beside sys.path entries (entry points); and the sys.path entries
    themselves, exactly (the import system probes a .zip entry or an editable-install hook)."""
    import glob
    import site
    import sysconfig
    entries = [os.path.abspath(e or os.curdir) for e in sys.path]
    folders = {*sysconfig.get_paths().values(), *site.getsitepackages(),
               site.getusersitepackages(), str(REPO / "fmc_pipeline")}
    folders |= {m for e in entries for m in glob.glob(os.path.join(glob.escape(e), "*.*-info"))}
    # both spellings: imports open files under the path Python was started with (a venv
    # reached through a symlink), the hook compares absolute paths without resolving them
    prefixes = tuple({os.path.join(spell(f), "") for f in folders if f
                      for spell in (os.path.abspath, os.path.realpath)})
    return prefixes, frozenset(entries)


class _Opened:
    """Every ``open`` while active must be inside ``allowed`` (folder prefixes ending in a
    separator). Cheap: string prefixes on the absolute path, realpath (symlinks followed) only
    inside the example's own folders, where a hostile symlink may point out."""

    forbidden: list[str] = []
    active: bool = False
    python: tuple[str, ...] = ()
    path_entries: frozenset[str] = frozenset()
    example: tuple[str, ...] = ()
    _for_path: tuple[str, ...] = ()

    @classmethod
    def watch(cls, *folders: Path) -> None:
        if cls._for_path != tuple(sys.path):
            cls.python, cls.path_entries = _python_folders()
            cls._for_path = tuple(sys.path)
        cls.example = tuple(os.path.join(os.path.realpath(f), "") for f in folders)
        cls.forbidden, cls.active = [], True

    @classmethod
    def hook(cls, event, args):
        if not cls.active or event != "open" or not args:
            return
        name = args[0]
        if not isinstance(name, str | bytes | os.PathLike):
            return  # a descriptor (os.fdopen): its open was checked
        path = os.path.abspath(os.fsdecode(name))
        if path.startswith(cls.example):
            path = os.path.realpath(path)
            if path.startswith(cls.example):
                return
        if PROCESS_STAT.fullmatch(path):
            return  # the USD probe watches its own child's CPU time: no asset names this
        if not path.startswith(cls.python) and path not in cls.path_entries:
            cls.forbidden.append(path)


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


@functools.cache
def _decoy(folder: Path) -> Path:
    """``folder/outside/``: files no example may open (made once per run)."""
    outside = folder / "outside"
    outside.mkdir(parents=True, exist_ok=True)
    for name in ("secret.bin", "secret.png", "secret.usda", "secret.mtl"):
        (outside / name).write_bytes(b'#usda 1.0\n' if name.endswith("usda") else SECRET)
    return outside


def materialise(files: dict[str, bytes], folder: Path) -> Path:
    """The example's files in ``folder/asset/`` beside the decoy ``folder/outside/``, with a
    symlink out and a FIFO; returns the main file (the first). OUTSIDE_ABS in a file becomes
    the decoy's absolute path."""
    asset, outside = folder / "asset", _decoy(folder)
    asset.mkdir(parents=True)
    (asset / "link_out").symlink_to(outside / "secret.bin")
    (asset / "sub").mkdir()
    os.mkfifo(asset / "fifo")
    for name, data in files.items():
        (asset / name).parent.mkdir(parents=True, exist_ok=True)
        (asset / name).write_bytes(data.replace(b"OUTSIDE_ABS", str(outside / "secret.bin")
                                                .encode()))
    return asset / next(iter(files))


def check(files: dict[str, bytes]) -> tuple[str, list[str]]:
    """(outcome, problems) for one input run through ``fmc-pipeline inspect``."""
    folder = _RUN_FOLDER
    try:
        main_file = materialise(files, folder)
        before = sorted(str(p) for p in main_file.parent.rglob("*"))
        _Opened.watch(main_file.parent, folder / "out")
        err, out = io.StringIO(), io.StringIO()
        started, peak = time.perf_counter(), _peak_mb()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                code = main(["inspect", str(main_file)])
            except BaseException as exc:  # noqa: BLE001 - everything escaping main is a finding
                code = f"raised {type(exc).__name__}: {exc}"[:300]
        elapsed, grown = time.perf_counter() - started, _peak_mb() - peak
        _Opened.active = False
        problems = []
        lines = err.getvalue().splitlines()
        if code not in (0, 2):
            problems.append(f"exit {code}")
        if len(lines) > 1 or (lines and not lines[0].startswith("error: ")):
            problems.append(f"stderr not one error line: {err.getvalue()[:300]!r}")
        if any("Traceback" in line or "internal error" in line for line in lines):
            problems.append(f"traceback/internal error: {lines[0][:300]}")
        if lines and not all(c.isprintable() for c in lines[0]):
            problems.append("unescaped control characters")
        if elapsed > TIME_LIMIT_S:
            problems.append(f"time {elapsed:.1f} s")
        if grown > MEMORY_LIMIT_MB:
            problems.append(f"memory +{grown:.0f} MB")
        if _Opened.forbidden:
            problems.append(f"opened outside the roots: {_Opened.forbidden[:3]}")
        if sorted(str(p) for p in main_file.parent.rglob("*")) != before:
            problems.append("wrote files")
        return ("ok" if code == 0 else "refused"), problems
    finally:
        shutil.rmtree(folder / "asset", ignore_errors=True)


_RUN_FOLDER = Path(tempfile.mkdtemp(prefix="fmc-fuzz-"))
atexit.register(shutil.rmtree, _RUN_FOLDER, True)  # left in /tmp by every run before


def save(reader: str, files: dict[str, bytes]) -> Path:
    digest = hashlib.sha256(b"".join(k.encode() + v for k, v in files.items())).hexdigest()[:16]
    case = CORPUS / reader / digest
    case.mkdir(parents=True, exist_ok=True)
    for name, data in files.items():
        (case / name).parent.mkdir(parents=True, exist_ok=True)
        (case / name).write_bytes(data)
    (case / "ORDER").write_text("\n".join(files) + "\n")
    return case


def fuzz(reader: str, examples: int, seed_value: int, stats: Counter, failures: list) -> None:
    @seed(seed_value)
    @settings(max_examples=examples, deadline=None, database=None, phases=[Phase.generate],
              suppress_health_check=list(HealthCheck))
    @given(READERS[reader]())
    def one(files):
        outcome, problems = check(files)
        stats[outcome] += 1
        if problems:
            stats["failed"] += 1
            failures.append({"reader": reader, "problems": problems,
                             "saved": str(save(reader, files).relative_to(REPO))})
    one()


def main_cli(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=1000, help="per reader")
    parser.add_argument("--readers", default=",".join(READERS),
                        help="comma-separated; NAME=COUNT gives one reader its own count")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--json", type=Path, default=Path("fuzz-results.json"))
    args = parser.parse_args(argv)
    sys.addaudithook(_Opened.hook)
    sys.setrecursionlimit(max(sys.getrecursionlimit(), 1000))
    rows, failures, started = [], [], time.perf_counter()
    for item in args.readers.split(","):
        reader, _, count = item.partition("=")  # gltf=16000: a count of its own
        stats: Counter = Counter()
        t0 = time.perf_counter()
        fuzz(reader, int(count or args.examples), args.seed, stats, failures)
        rows.append({"reader": reader, "examples": stats["ok"] + stats["refused"],
                     "ok": stats["ok"], "refused": stats["refused"], "failed": stats["failed"],
                     "seconds": round(time.perf_counter() - t0, 1)})
        sys.stdout.write(f"{reader:10s} {rows[-1]['examples']:7d} inputs  {stats['ok']:6d} read  "
                         f"{stats['refused']:6d} refused  {stats['failed']:4d} failed  "
                         f"{rows[-1]['seconds']:8.1f} s\n")
        sys.stdout.flush()
    total = sum(r["examples"] for r in rows)
    summary = {"readers_arg": args.readers, "examples_per_reader": args.examples,
               "seed": args.seed, "total": total,
               "failed": len(failures), "seconds": round(time.perf_counter() - started, 1),
               "peak_rss_mb": round(_peak_mb()), "readers": rows, "failures": failures[:200]}
    args.json.write_text(json.dumps(summary, indent=2) + "\n")
    sys.stdout.write(f"total {total} inputs, {len(failures)} failed, {summary['seconds']} s; "
                     f"wrote {args.json}\n")
    for failure in failures[:20]:
        sys.stdout.write(f"  {failure['reader']}: {failure['problems']} -> {failure['saved']}\n")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main_cli())
