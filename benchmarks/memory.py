"""Peak memory of one call, without a second run: the process's resident set size (RSS), sampled
by a background thread, minus the RSS when the call started. Standard library only, so that the
Blender peer's script (another venv) can use it too.

Why not tracemalloc: it needs a run of its own (it slows Python code down, so the timed runs can't
be traced), a refinement run takes ~25 s, and it does not see native allocations (Embree's BVH,
rtree). Why not ru_maxrss of a subprocess per case: it is the peak of the whole process, of which
the interpreter, numpy, trimesh and the case's own data are most. RSS sampling sees everything the
call allocates, native or not; it can miss a spike shorter than the sampling period (2 ms), and
before each call ``malloc_trim`` hands freed heap back to the OS so that every call starts from
the same floor.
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


def trim() -> None:
    """Give freed heap back to the OS (glibc), so RSS measures live memory."""
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


class PeakRss:
    """``with PeakRss() as peak: work()`` then ``peak.bytes``: the largest RSS seen during the
    block minus the RSS at its start."""

    def __init__(self, period: float = 0.002):
        self.period = period
        self.bytes = 0
        self._stop = threading.Event()

    def _sample(self):
        while not self._stop.is_set():
            self._peak = max(self._peak, rss_bytes())
            time.sleep(self.period)

    def __enter__(self):
        trim()
        self._start = rss_bytes()
        self._peak = self._start
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._peak = max(self._peak, rss_bytes())
        self._stop.set()
        self._thread.join()
        self.bytes = max(0, self._peak - self._start)
        return False
