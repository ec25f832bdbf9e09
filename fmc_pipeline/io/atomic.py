"""Write files so that a crash or an error never leaves a half-written or clobbered output."""

from __future__ import annotations

import errno
import os
import secrets
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

# A file's bytes, or its bytes in chunks written one after another.
Data = bytes | bytearray | memoryview | Sequence[bytes | bytearray | memoryview]


def _refuse(path: Path) -> None:
    """Destinations a rename cannot or must not replace, found before anything is written."""
    if path.is_dir():
        raise IsADirectoryError(errno.EISDIR, "a folder is in the way", str(path))
    if path.exists() and not path.stat().st_mode & 0o222:
        # os.replace would swap a read-only file out from under its owner (even as root, whom
        # os.access lets write anything, so the mode bits decide)
        raise PermissionError(errno.EACCES, "the file exists and is read-only", str(path))


def _mode_for(path: Path) -> int:
    """A replaced file's mode, else the mode a plain open() would give (0666 & ~umask)."""
    if path.exists():
        return path.stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def _staged(path: Path, data: Data, prefix: str) -> Path:
    """A new temp file beside ``path`` holding ``data``, fsynced, with the mode ``path`` should
    end with (mkstemp creates files 0600)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, _mode_for(path))
        with os.fdopen(fd, "wb") as handle:
            # a list of chunks is written one after another, so a big file (a GLB of hundreds
            # of morph targets) is never joined into one more copy in memory; a chunk with a
            # copy_to method writes itself (from a temp file)
            for chunk in (data,) if isinstance(data, bytes | bytearray | memoryview) else data:
                if hasattr(chunk, "copy_to"):
                    chunk.copy_to(handle)
                else:
                    handle.write(chunk)
            handle.flush()
            os.fsync(handle.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return Path(tmp)


def atomic_write_bytes(path: str | os.PathLike, data: Data) -> None:
    """Write ``data`` to a temp file beside ``path``, fsync it, then rename it over ``path``."""
    atomic_write_files([(path, data)])


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_files(files: Sequence[tuple[str | os.PathLike, Data | Callable[[], Data]]]
                       ) -> None:
    """Write several files that belong together (a .gltf and its .bin, an OBJ and its shapes):
    every file is staged beside its destination first, and only when all are staged are they
    renamed into place. Data may be given as a function, called when its file is staged, so
    only one file's bytes need be in memory at a time. A failure while staging (a full disk, a
    read-only file, an unwritable folder) leaves every destination as it was; only a rename
    failing after another has landed could leave a mix, and renames within a folder do not fail
    for want of space.
    """
    paths = [Path(path) for path, _ in files]
    for path in paths:
        _refuse(path)
    prefix = f".{secrets.token_hex(4)}."
    staged: list[Path] = []
    current = paths[0] if paths else Path()
    try:
        for path, (_, data) in zip(paths, files):
            current = path
            data = data() if callable(data) else data
            staged.append(_staged(path, data, f"{prefix}{path.name}."))
        for tmp, path in zip(staged, paths):
            current = path
            os.replace(tmp, path)
    except OSError as exc:
        if exc.errno is not None and exc.filename != str(current):
            # name the output, not the temp file or folder the failing call was given
            raise OSError(exc.errno, exc.strerror, str(current)) from exc
        raise
    finally:
        for tmp in staged:
            tmp.unlink(missing_ok=True)


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """True when two paths name one file (after symlinks; hard links count too)."""
    a, b = Path(a), Path(b)
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False
