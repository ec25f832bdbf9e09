"""Open an untrusted USD file in a forked child first, so that a layer which makes usd-core
abort (a C++ ``TF_FATAL_ERROR``, e.g. "Dereferenced an invalid SdfPrimSpec" on a crafted crate
that passes the crate pre-scan) becomes the one-line refusal instead of killing the run.

Why a fork: the child inherits the already imported usd-core, so the probe costs a few
milliseconds plus a second parse of the layers, where a fresh interpreter would pay usd-core's
import (1.2-1.3 s) on every read. usd-core writes a crash report (``st_<program>.<pid>`` in
``$TMPDIR`` or /var/tmp) before it aborts; the child's pid is known, so the parent removes it.
Hand-written because no library runs a C++ reader under a crash guard. Where ``os.fork`` does
not exist the probe is skipped (the read then runs unguarded, as before)."""

from __future__ import annotations

import faulthandler
import os
import signal
import time
import warnings
from collections.abc import Callable
from pathlib import Path

from ..errors import AssetError

PROBE_TIMEOUT_S = 120.0  # a child still working after this long is not a verdict
STALL_S = 1.0  # a child that used no CPU for this long is stuck, not slow
_CHILD_RAISED = 3


def guarded(open_all: Callable[[], object], file: str) -> None:
    """Run ``open_all`` (every usd-core step the real read takes) in a forked child; raise the
    one-line :class:`AssetError` if the child dies by a signal. A Python error in the child is
    left for the parent's own read to raise with its proper message."""
    if not hasattr(os, "fork"):
        return
    with warnings.catch_warnings():  # Python 3.12+ warns on fork in a threaded process
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:  # pragma: no cover - runs in the child, judged by its exit status
        _child(open_all)
    try:
        status = _wait(pid)
    finally:  # a stop (SIGTERM) or an error while waiting must not leave the child behind
        _reap(pid)
    if status is not None and os.WIFSIGNALED(status):
        _remove_crash_report(pid)
        number = os.WTERMSIG(status)
        raise AssetError(f"usd-core crashed reading this file ({signal.Signals(number).name}); "
                         "refused", file=file)


def _child(open_all: Callable[[], object]) -> None:  # pragma: no cover - child process
    code = _CHILD_RAISED
    try:
        for stop in (signal.SIGINT, signal.SIGTERM):  # the parent's handlers clean its staging
            signal.signal(stop, signal.SIG_DFL)
        faulthandler.disable()  # it would print a Python dump of the crash on its own fd
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, 1)  # usd-core's fatal message must not reach the user's terminal
        os.dup2(devnull, 2)
        open_all()
        code = 0
    except BaseException:  # noqa: BLE001 - any Python error: the parent's own read reports it
        code = _CHILD_RAISED
    finally:
        os._exit(code)  # no atexit handlers, no flushing of the parent's buffers


def _wait(pid: int) -> int | None:
    """The child's exit status, or None when it gives no verdict: still running after
    :data:`PROBE_TIMEOUT_S`, or stuck. Forking a process that has other threads (usd-core's
    worker pool) can leave the child waiting forever on a lock one of them held (seen 3 times
    in 17,000 fuzzed reads: a futex wait, no CPU); such a child is killed after :data:`STALL_S`
    without CPU progress, and the parent reads as it did before the probe."""
    started = time.monotonic()
    progress_at, cpu = started, _cpu_ticks(pid)
    pause = 0.001
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            return status
        now = time.monotonic()
        ticks = _cpu_ticks(pid)
        if ticks is None or ticks != cpu:
            progress_at, cpu = now, ticks
        if now - started > PROBE_TIMEOUT_S or (ticks is not None and now - progress_at > STALL_S):
            return None
        time.sleep(pause)
        pause = min(pause * 2, 0.02)


def _cpu_ticks(pid: int) -> int | None:
    """utime + stime of ``pid`` from /proc (None where there is no /proc: only the timeout)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as stat:
            fields = stat.read().rsplit(b")", 1)[1].split()
    except OSError:
        return None
    return int(fields[11]) + int(fields[12])


def _reap(pid: int) -> None:
    try:
        done, _ = os.waitpid(pid, os.WNOHANG)
        if not done:
            os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
    except ChildProcessError:
        pass  # already reaped by _wait


def _remove_crash_report(pid: int) -> None:
    folder = Path(os.environ.get("TMPDIR") or "/var/tmp")
    for report in folder.glob(f"st_*.{pid}"):
        try:
            report.unlink()
        except OSError:
            pass
