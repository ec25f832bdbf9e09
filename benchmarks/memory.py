"""Peak memory of one call, without a second run: the largest resident set size (RSS) of the
process during the call, minus its RSS when the call started. Standard library only, so that the
Blender peer's script (another venv) can use it too.

How: on Linux the kernel keeps the process's RSS high-water mark (``VmHWM`` in
``/proc/self/status``), and writing ``5`` to ``/proc/self/clear_refs`` resets it to the current
RSS. So each call starts with ``malloc_trim`` (freed heap goes back to the OS: RSS then measures
live memory), a reset, and ends by reading the mark: exact, every native allocation included
(Embree's BVH, rtree), nothing running beside the call. Where the reset is not allowed, a
background thread samples RSS every 2 ms instead (it can miss a spike shorter than that).

The thread is never used inside Blender (``PeakRss(thread=False)``): a Python thread running
beside bpy's shape-key evaluation crashes the Blender process now and then (a segfault inside
libpython; with a 0.2 ms sampler it crashed within seconds three times out of three, and never
in 160 cases without the thread), and one crash lost the whole Blender peer of a suite run
("Blender run failed", return code -11).

Why not tracemalloc: it slows Python code down (so the timed runs can't be traced) and does not
see native allocations. Why not ru_maxrss of a subprocess per case: it is the peak of the whole
process, of which the interpreter, numpy, trimesh and the case's own data are most.
"""

from __future__ import annotations

import ctypes
import os
import threading
import time

_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


def rss_bytes() -> int:
    """Current resident set size of this process (Linux /proc; 0 where unavailable)."""
    try:
        with open("/proc/self/statm", "rb") as handle:
            return int(handle.read().split()[1]) * _PAGE
    except (OSError, IndexError, ValueError):
        return 0


def high_water_bytes() -> int:
    """The process's peak RSS since start or since the last :func:`reset_high_water` (VmHWM);
    0 where unavailable."""
    try:
        with open("/proc/self/status", "rb") as handle:
            for line in handle:
                if line.startswith(b"VmHWM:"):
                    return int(line.split()[1]) * 1024
    except (OSError, IndexError, ValueError):
        pass
    return 0


def reset_high_water() -> bool:
    """Reset VmHWM to the current RSS (Linux >= 4.0). False where that is not possible."""
    try:
        with open("/proc/self/clear_refs", "w") as handle:
            handle.write("5")
    except OSError:
        return False
    return 0 < high_water_bytes() <= rss_bytes() + 64 * _PAGE


def trim() -> None:
    """Give freed heap back to the OS (glibc), so RSS measures live memory."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


class PeakRss:
    """``with PeakRss() as peak: work()`` then ``peak.bytes``: the largest RSS during the block
    minus the RSS at its start; ``peak.absolute``: that largest RSS itself (interpreter,
    libraries and data included); ``peak.method``: ``"VmHWM"``, ``"sampled"`` (thread) or
    ``"start/end"`` (no thread allowed and no high-water mark: only the RSS at the end)."""

    def __init__(self, period: float = 0.002, thread: bool = True):
        self.period, self.thread = period, thread
        self.bytes = self.absolute = 0
        self.method = ""
        self._stop = threading.Event()
        self._thread = None

    def _sample(self):
        while not self._stop.is_set():
            self._peak = max(self._peak, rss_bytes())
            time.sleep(self.period)

    def __enter__(self):
        trim()
        self._start = rss_bytes()
        self._peak = self._start
        if reset_high_water():
            self.method = "VmHWM"
        elif self.thread:
            self.method = "sampled"
            self._thread = threading.Thread(target=self._sample, daemon=True)
            self._thread.start()
        else:
            self.method = "start/end"
        return self

    def __exit__(self, *exc):
        self._peak = max(self._peak, rss_bytes())
        if self.method == "VmHWM":
            self._peak = max(self._peak, high_water_bytes())
        if self._thread is not None:
            self._stop.set()
            self._thread.join()
        self.absolute = self._peak
        self.bytes = max(0, self._peak - self._start)
        return False
