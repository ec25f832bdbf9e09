"""Run one batch item in a worker process (a local pool's or a Dask worker's).

The item is plain data (its effective config and the hashes the driver took), so it pickles to
any worker; the result is the item's manifest entry. Nothing an item does raises out of
:func:`run_item`: a failure is an entry with ``status: failed`` and a one-line error, so one bad
target never stops the others.
"""

from __future__ import annotations

import os
import resource
import signal
import socket
import sys
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any

from .. import budgets
from ..blas_threads import one_thread_now
from ..config import config_from_data
from ..io import trust
from ..outputs import clean
from ..pipeline import PreparedSource, prepare_source, run
from .manifest import entry_base, file_hash, one_line

# Source key -> the source read and checked: once per worker process, not once per target.
# Two are kept so a batch whose targets override parts alternately does not thrash.
_SOURCES: OrderedDict[str, PreparedSource] = OrderedDict()
_KEEP = 2
_EXIT_ON_INTERRUPT = False
_BLAS_LIMIT = None


def init_local_worker() -> None:
    """A local pool worker: Ctrl-C is the driver's to handle; the driver's SIGTERM (stopping
    the batch) ends the item being run cleanly (its staged files removed), then the process.
    BLAS gets one thread unless the environment says otherwise (fmc_pipeline/blas_threads.py;
    the forkserver loaded numpy before the worker started, so threadpoolctl sets it; Dask's
    nanny starts its workers with ``OPENBLAS_NUM_THREADS=1`` already)."""
    global _EXIT_ON_INTERRUPT, _BLAS_LIMIT
    _EXIT_ON_INTERRUPT = True
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _interrupt)
    _BLAS_LIMIT = one_thread_now()  # kept: the limit holds while the object lives


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def _prepared(key: str, config) -> PreparedSource:
    if key in _SOURCES:
        _SOURCES.move_to_end(key)
        return _SOURCES[key]
    prepared = prepare_source(config)
    _SOURCES[key] = prepared
    while len(_SOURCES) > _KEEP:
        _SOURCES.popitem(last=False)
    return prepared


def run_item(payload: dict[str, Any]) -> dict[str, Any]:
    """Run one item through :func:`fmc_pipeline.pipeline.run`; returns its manifest entry.

    payload : name, data (effective config), batch (the batch file), inputs (path -> sha256),
        config_hash, source_key.
    """
    started = time.perf_counter()
    entry = entry_base(payload)
    try:
        with budgets.using(budgets.parse_limits(payload.get("limits") or None)), \
                trust.allowed_roots(payload.get("allow_roots") or []):
            config = config_from_data(payload["data"], Path(payload["batch"]))
            report = run(config, None, _prepared(payload["source_key"], config))
        report_path = str(clean(config.report))
        written = [*report["outputs"], *report["landmarks_detected"].values(),
                   *report["landmarks_matched"].values(), report_path]
        entry.update(status="done", report=report_path,
                     outputs={p: file_hash(p) for p in written})
        if report.get("detector_unavailable"):  # made without the detector it asked for
            entry["detector_unavailable"] = report["detector_unavailable"]
    except KeyboardInterrupt:
        if _EXIT_ON_INTERRUPT:  # the batch is stopping: the pipeline has cleaned up its staging
            sys.stderr.flush()
            os._exit(130)
        raise
    except Exception as error:  # noqa: BLE001 - every failure is the item's, never the batch's
        entry.update(status="failed", error=one_line(error))
    entry["seconds"] = round(time.perf_counter() - started, 3)
    # the worker's high-water mark so far (Linux reports KiB): an upper bound for this item
    entry["peak_memory_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    entry["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return entry
