"""The batch manifest: one JSON line per finished item, and what a re-run may skip.

Lines are only ever appended, each in one ``write`` and fsynced, so a batch killed at any point
leaves every finished item's line whole (a torn last line is ignored on reading); the last line
of a target wins. An item is skipped on a re-run when its last line says ``done`` with the same
input hashes, effective config and tool version, and every file it wrote is still there with the
hash recorded for it; and unless it was made without a detector it asked for (MediaPipe missing
or unusable on its worker, ``detector_unavailable``): such an item is redone on every re-run,
so once the farm has the [detect] extra it is fitted as configured (where it still has not, the
re-run falls back again and writes the same outputs, the report's timings aside).
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

from .. import __version__
from ..errors import FmcError

_CHUNK = 1 << 20


def file_hash(path: str | os.PathLike[str]) -> str:
    """sha256 of a file's bytes, hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while chunk := handle.read(_CHUNK):
            digest.update(chunk)
    return digest.hexdigest()


class HashCache:
    """File hashes keyed by (path, size, mtime): the source shared by every item is read once."""

    def __init__(self) -> None:
        self._known: dict[str, tuple[int, int, str]] = {}

    def __call__(self, path: str | os.PathLike[str]) -> str:
        stat = os.stat(path)
        key = str(path)
        known = self._known.get(key)
        if known and known[:2] == (stat.st_size, stat.st_mtime_ns):
            return known[2]
        value = file_hash(path)
        self._known[key] = (stat.st_size, stat.st_mtime_ns, value)
        return value


def config_hash(data: dict[str, Any]) -> str:
    """sha256 of an effective config, independent of key order."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def read_manifest(path: Path) -> dict[str, dict[str, Any]]:
    """target -> its last whole entry; a missing manifest is empty."""
    entries: dict[str, dict[str, Any]] = {}
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return entries
    for line in text.splitlines():
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:  # the torn last line of a killed batch
            continue
        if isinstance(entry, dict) and isinstance(entry.get("target"), str):
            entries[entry["target"]] = entry
    return entries


def is_current(entry: dict[str, Any] | None, inputs: dict[str, str], config: str) -> bool:
    """Whether ``entry`` is a finished run of these inputs and config whose files are intact."""
    if not entry or entry.get("status") != "done" or entry.get("detector_unavailable"):
        return False
    if (entry.get("inputs") != inputs or entry.get("config_hash") != config
            or entry.get("tool_version") != __version__):
        return False
    outputs = entry.get("outputs")
    if not isinstance(outputs, dict) or not outputs:
        return False
    for path, recorded in outputs.items():
        try:
            if file_hash(path) != recorded:
                return False
        except OSError:
            return False
    return True


class ManifestWriter:
    """Appends entries to the manifest, one whole line each."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)
        if os.fstat(self._fd).st_size:
            self._end_torn_line()

    def _end_torn_line(self) -> None:
        # A batch killed mid-write may have left a line without its newline: end it, so the
        # next entry starts a line of its own (the torn one is then skipped on reading).
        with open(self.path, "rb") as handle:
            handle.seek(-1, os.SEEK_END)
            if handle.read(1) != b"\n":
                os.write(self._fd, b"\n")

    def append(self, entry: dict[str, Any]) -> None:
        line = json.dumps(entry, sort_keys=True, ensure_ascii=False) + "\n"
        os.write(self._fd, line.encode("utf-8"))
        os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


def one_line(error: BaseException) -> str:
    """An error as the CLI prints it, on one line."""
    if isinstance(error, FmcError):
        hint = f" (hint: {error.hint})" if error.hint else ""
        text = f"{error}{hint}"
    elif isinstance(error, OSError):
        where = f"{error.filename}: " if error.filename else ""
        text = f"{where}{error.strerror or error}"
    else:  # a bug: still one line in the manifest; the type says where to look
        text = f"internal error: {type(error).__name__}: {error}"
    return " ".join(text.split())


def failed_entry(payload: dict[str, Any], error: str, seconds: float = 0.0) -> dict[str, Any]:
    """The manifest entry of an item that failed before or outside a worker."""
    return {**entry_base(payload), "status": "failed", "error": error,
            "seconds": round(seconds, 3)}


def entry_base(payload: dict[str, Any]) -> dict[str, Any]:
    return {"target": payload["name"], "status": None, "error": None, "report": None,
            "seconds": None, "peak_memory_mb": None, "inputs": payload["inputs"],
            "outputs": {}, "tool_version": __version__, "config_hash": payload["config_hash"],
            "config": payload["data"]}
