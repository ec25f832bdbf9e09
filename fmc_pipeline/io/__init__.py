"""Format adapters behind one registry keyed by file suffix.

An adapter is a name, the suffixes it owns, and read/write functions (after OpenTimelineIO's
adapters). Built-ins are registered first; third-party adapters join through the entry-point group
``fmc_pipeline.adapters`` (each entry point returns an :class:`Adapter`).
"""

from __future__ import annotations

import importlib
import json
import urllib.parse
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from ..errors import AssetError, FmcError, OutputError
from ..model import FaceAsset


@dataclass(frozen=True)
class ReadOptions:
    """What to read from a file.

    mesh : which mesh inside the file (OBJ object/material group names, glTF mesh names, USD prim
        path); None = everything the file holds.
    blendshapes : for formats that keep shapes in separate files (OBJ): name -> path.
    """

    mesh: str | list[str] | None = None
    blendshapes: dict[str, Path] | None = None


@dataclass(frozen=True)
class Adapter:
    """A format: its suffixes, reader, writer, and the writer options it takes.

    options : option name -> a tuple of the allowed values, or the type a value must have; the
        pipeline checks a config's output options against it before any work.
    """

    name: str
    suffixes: tuple[str, ...]
    read: Callable[[Path, ReadOptions], FaceAsset] | None = None
    write: Callable[[Path, FaceAsset, dict[str, Any]], list[Path]] | None = None
    options: dict[str, tuple | type] = field(default_factory=dict)

    def option_problem(self, name: str, value: Any) -> str | None:
        """Why ``value`` is no good for option ``name``, or None."""
        if name not in self.options:
            known = ", ".join(sorted(self.options)) or "none"
            return f"unknown option for {self.name} output (options: {known})"
        allowed = self.options[name]
        if isinstance(allowed, tuple):
            return None if value in allowed else f"must be one of {', '.join(map(str, allowed))}"
        if allowed is float:
            ok = isinstance(value, int | float) and not isinstance(value, bool) and value > 0
            return None if ok else "must be a positive number"
        return None if isinstance(value, allowed) else f"must be a {allowed.__name__}"


_REGISTRY: dict[str, Adapter] = {}
_LOADED = False
# Built-in adapters by suffix, imported when a file of theirs is met: importing usd-core alone
# costs ~0.3 s, which a glTF/OBJ job need not pay. Each module registers itself on import.
_BUILTINS = {".obj": "obj", ".gltf": "gltf", ".glb": "gltf", ".usd": "usd", ".usda": "usd",
             ".usdc": "usd", ".usdz": "usd"}


def register(adapter: Adapter, *, replace: bool = False) -> None:
    """Own ``adapter``'s suffixes; a suffix that already has an adapter keeps it unless
    ``replace`` (third-party entry points replace built-ins, never the reverse)."""
    for suffix in adapter.suffixes:
        if replace or suffix.lower() not in _REGISTRY:
            _REGISTRY[suffix.lower()] = adapter


def _load() -> None:
    """Third-party adapters (entry points), once; they may override a built-in suffix."""
    global _LOADED
    if _LOADED:
        return
    _LOADED = True
    for entry in metadata.entry_points(group="fmc_pipeline.adapters"):
        register(entry.load()(), replace=True)


def adapter_for(path: str | Path) -> Adapter:
    _load()
    suffix = Path(path).suffix.lower()
    if suffix not in _REGISTRY and suffix in _BUILTINS:
        importlib.import_module(f"{__name__}.{_BUILTINS[suffix]}")
    try:
        return _REGISTRY[suffix]
    except KeyError:
        known = ", ".join(known_suffixes())
        raise AssetError(f"no reader/writer for '{suffix or '(no suffix)'}' files (known: {known})",
                         file=str(path)) from None


def read_face(path: str | Path, options: ReadOptions | None = None) -> FaceAsset:
    path = Path(path)
    adapter = adapter_for(path)
    if adapter.read is None:
        raise AssetError(f"the {adapter.name} adapter cannot read", file=str(path))
    if not path.exists():
        raise AssetError("file not found", file=str(path))
    from .trust import check_input

    check_input(path)  # a FIFO would block, a device never end
    return adapter.read(path, options or ReadOptions())


def write_face(path: str | Path, asset: FaceAsset,
               options: dict[str, Any] | None = None) -> list[Path]:
    """Write ``asset`` to ``path`` atomically; returns every file written."""
    path = Path(path)
    adapter = adapter_for(path)
    if adapter.write is None:
        raise OutputError(f"the {adapter.name} adapter cannot write", file=str(path))
    return adapter.write(path, asset, dict(options or {}))


def side_files(path: str | Path) -> list[Path]:
    """Files a mesh file reads besides itself, so that no output replaces them: a .gltf's
    external buffers and images, an OBJ's material libraries. Best effort: a file that cannot be
    parsed here names none (its reader reports what is wrong with it)."""
    path = Path(path)
    suffix = path.suffix.lower()
    found: list[str] = []
    try:
        if suffix == ".gltf":
            document = json.loads(path.read_text(encoding="utf-8"))
            found = [item.get("uri", "") for key in ("buffers", "images")
                     for item in document.get(key, []) if isinstance(item, dict)]
            found = [urllib.parse.unquote(u) for u in found if u and not u.startswith("data:")]
        elif suffix == ".obj":
            with path.open(encoding="utf-8", errors="replace") as lines:
                found = [name for line in lines if line.startswith("mtllib")
                         for name in line.split()[1:]]
        elif suffix in (".usd", ".usda", ".usdc", ".usdz") and path.is_file():
            from .usd_read import dependencies  # sublayers, references, payloads, asset paths

            return dependencies(path)[1:]
    except (OSError, ValueError, AttributeError, FmcError):
        return []
    return [path.parent / name for name in found]


def known_suffixes() -> list[str]:
    _load()
    return sorted(set(_REGISTRY) | set(_BUILTINS))
