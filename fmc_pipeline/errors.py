"""One exception tree for everything the user can get wrong.

The CLI turns any FmcError into a one-line ``error: ...`` with exit code 2 (bad input) or 1
(a run that failed); anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


class FmcError(Exception):
    """Base of all errors the tool reports to the user. ``exit_code`` is what the CLI returns."""

    exit_code = 2

    def __init__(self, message: str, *, file: str | None = None, field: str | None = None,
                 hint: str | None = None):
        self.file = None if file is None else str(file)
        self.field = field
        self.hint = hint
        self.bare_message = message
        super().__init__(self._compose())

    def _compose(self) -> str:
        where = ""
        if self.file and self.field:
            where = f"{self.file}: {self.field}: "
        elif self.file:
            where = f"{self.file}: "
        elif self.field:
            where = f"{self.field}: "
        return where + self.bare_message


class ConfigError(FmcError):
    """The YAML config is malformed, violates the schema, or names files that do not exist."""


class AssetError(FmcError):
    """A mesh / blendshape file cannot be read, or holds data the algorithm cannot use."""


class LandmarkError(FmcError):
    """Feature points are missing, duplicated, unknown or out of range."""


class DetectorUnavailable(FmcError):
    """MediaPipe, the optional landmark detector, is missing or cannot run here: a matter of the
    machine, not of the asset, so a result made without it is redone where it can run."""


class CloningError(FmcError):
    """The fit or the transfer failed on valid input (singular system, nothing to project)."""

    exit_code = 1


class OutputError(FmcError):
    """An output cannot be written (would overwrite an input, unwritable folder, writer failure)."""

    exit_code = 1


def located(error: FmcError, file: str | None, field: str | None) -> FmcError:
    """``error``, or a copy that names ``file`` and ``field`` where it named none."""
    if (error.file or not file) and (error.field or not field):
        return error
    return type(error)(error.bare_message, file=error.file or str(file),
                       field=error.field or field, hint=error.hint)


@contextlib.contextmanager
def blame(file, field: str | None) -> Iterator[None]:
    """Errors raised inside name ``file`` and ``field`` unless they already name their own."""
    try:
        yield
    except FmcError as error:
        raise located(error, None if file is None else str(file), field) from None
