"""A long step's progress as one self-overwriting status line on a terminal.

The run's stages (the fit's refinement rounds, the transfer of each shape) and a detection's
(finding the face, the placement views) call it as ``progress(stage, done, total)``; when
stderr is not a terminal (a farm's log, a pipe) it writes nothing.
"""

from __future__ import annotations

import sys


class TerminalProgress:
    """``progress(stage, done, total)`` drawn on stderr's last line; :meth:`close` clears it."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        label = f"round {done}, {total} pairs" if stage == "refine" else f"{done}/{total}"
        sys.stderr.write(f"\r\033[K{stage}: {label}")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\r\033[K")
