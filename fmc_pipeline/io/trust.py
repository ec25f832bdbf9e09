"""The trust boundary: the one place where a file that an asset (or a config) names is opened.

Assets come from vendors, scans and the web, and the tool runs as root on farm nodes next to
other productions' files. So a file an asset names (a glTF buffer or image, an OBJ ``mtllib``, a
USD sublayer/reference/payload/asset path) is read only when it resolves, after symlinks, inside
the asset's own folder or a root the user allowed (``asset_roots`` in the config,
``--allow-root`` on the command line); and every input, named or given, must be a regular file
(never a device, FIFO or socket: ``/dev/zero`` as a buffer is endless) no larger than the
``file_mb`` budget. The file is opened first and checked on its descriptor, so a swap between
check and read cannot slip a device in.
"""

from __future__ import annotations

import contextlib
import contextvars
import io
import os
import stat
import urllib.parse
from collections.abc import Iterable, Iterator
from pathlib import Path

from .. import budgets
from ..errors import AssetError, FmcError

_EXTRA_ROOTS: contextvars.ContextVar[tuple[Path, ...]] = contextvars.ContextVar(
    "fmc_asset_roots", default=())
WIDEN_HINT = "allow its folder with --allow-root or the config key asset_roots if it is trusted"


@contextlib.contextmanager
def allowed_roots(roots: Iterable[str | os.PathLike[str]]) -> Iterator[tuple[Path, ...]]:
    """Within the block, files under ``roots`` may be named by any asset (added to the roots
    already allowed)."""
    extra = tuple(Path(r).expanduser().absolute().resolve() for r in roots)
    token = _EXTRA_ROOTS.set(tuple(dict.fromkeys((*_EXTRA_ROOTS.get(), *extra))))
    try:
        yield _EXTRA_ROOTS.get()
    finally:
        _EXTRA_ROOTS.reset(token)


def roots_for(asset: str | os.PathLike[str]) -> tuple[Path, ...]:
    """Where files named by ``asset`` may live: its own folder, then the allowed roots."""
    return (Path(asset).absolute().parent.resolve(), *_EXTRA_ROOTS.get())


def inside_roots(path: str | os.PathLike[str], roots: Iterable[Path]) -> bool:
    resolved = Path(path).absolute().resolve()
    return any(resolved == root or resolved.is_relative_to(root) for root in roots)


def _kind(mode: int) -> str:
    for test, word in ((stat.S_ISDIR, "a folder"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return word
    return "not a regular file"


def named_file(reference: str, asset: str | os.PathLike[str], field: str, *,
               error: type[FmcError] = AssetError, uri: bool = True, must_exist: bool = True,
               root_asset: str | os.PathLike[str] | None = None) -> Path:
    """The file ``reference`` (a URI when ``uri``, else a plain path) names from ``asset``,
    resolved; refused when it is outside the roots (of ``root_asset``, default ``asset``: a USD
    layer's sublayer may reach anywhere inside the root layer's folder) or not a regular file.
    ``must_exist=False``: a missing file is returned, not refused (an OBJ's absent .mtl)."""
    file = str(asset)
    shown = _quoted(reference)
    if not isinstance(reference, str) or not reference or "\0" in reference:
        raise error(f"{shown} is not a usable file name", file=file, field=field)
    if uri:
        if urllib.parse.urlsplit(reference).scheme:
            raise error(f"only relative file URIs and data URIs are supported, got {shown}",
                        file=file, field=field)
        reference = urllib.parse.unquote(reference)
        if "\0" in reference:
            raise error(f"{shown} is not a usable file name", file=file, field=field)
    roots = roots_for(asset if root_asset is None else root_asset)
    target = (Path(asset).absolute().parent / reference)
    try:
        resolved = target.resolve()
    except (OSError, RuntimeError) as exc:  # a symlink loop
        raise error(f"cannot resolve {shown}: {exc}", file=file, field=field) from None
    if not inside_roots(resolved, roots):
        raise error(f"{shown} resolves to {resolved}, outside the asset's folder "
                    f"{roots[0]}{' and the allowed roots' if len(roots) > 1 else ''}; refused "
                    f"({WIDEN_HINT})", file=file, field=field)
    try:
        mode = os.stat(resolved).st_mode
    except FileNotFoundError:
        if not must_exist:
            return resolved
        raise error(f"cannot read '{target}': No such file or directory", file=file,
                    field=field) from None
    except OSError as exc:
        raise error(f"cannot read '{target}': {exc.strerror}", file=file, field=field) from None
    if not stat.S_ISREG(mode):
        raise error(f"{shown} is {_kind(mode)}, not a regular file; refused", file=file,
                    field=field)
    return resolved


def _quoted(text) -> str:
    """A quoted, shortened, control-character-free form of ``text`` for a message."""
    text = str(text)
    return repr(text[:80] + ("..." if len(text) > 80 else ""))


def read_bytes(path: str | os.PathLike[str], *, file: str | None = None,
               field: str | None = None, error: type[FmcError] = AssetError) -> bytes:
    """The bytes of the regular file ``path`` under the ``file_mb`` budget (the checks of
    :func:`open_regular`). Errors name ``file`` (default: ``path``) and ``field``."""
    with open_regular(path, file=file, field=field, error=error) as handle:
        size = os.fstat(handle.fileno()).st_size
        data = handle.read(size + 1)
    return data[:size]  # grew while read: take no more than was checked


@contextlib.contextmanager
def open_regular(path: str | os.PathLike[str], *, file: str | None = None,
                 field: str | None = None, error: type[FmcError] = AssetError
                 ) -> Iterator[io.BufferedReader]:
    """``path`` opened for streaming (binary): a regular file, checked on its descriptor (so a
    swap after the check cannot slip a FIFO or device in), within the ``file_mb`` budget."""
    file = str(path) if file is None else file
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise error("file not found", file=file, field=field) from None
    except OSError as exc:
        raise error(f"cannot read: {exc.strerror or exc}", file=file, field=field) from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"is {_kind(info.st_mode)}, not a regular file; refused", file=file,
                        field=field)
        budgets.check("file_mb", round(info.st_size / 2**20, 1), file=file, field=field,
                      error=error, unit=" MB")
        handle = os.fdopen(fd, "rb", buffering=2**20)
    except BaseException:
        os.close(fd)
        raise
    with handle:
        try:
            yield handle
        except OSError as exc:
            raise error(f"cannot read: {exc.strerror or exc}", file=file, field=field) from None


def read_named(reference: str, asset: str | os.PathLike[str], field: str, *,
               error: type[FmcError] = AssetError, uri: bool = True) -> bytes:
    """The bytes of the file ``reference`` names from ``asset`` (see :func:`named_file`)."""
    path = named_file(reference, asset, field, error=error, uri=uri)
    return read_bytes(path, file=str(asset), field=field, error=error)


def check_input(path: str | os.PathLike[str], *, field: str | None = None,
                error: type[FmcError] = AssetError) -> None:
    """An input the user gave must be a regular file (a FIFO would block, a device never end)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return  # the reader says "not found" in its own words
    if not stat.S_ISREG(mode):
        raise error(f"is {_kind(mode)}, not a regular file; refused", file=str(path), field=field)
