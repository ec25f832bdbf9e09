"""``fmc-pipeline batch``: run, validate and plan a batch file (what the CLI calls).

Exit codes: 0 every item done (or up to date), 1 some item failed (a summary line names them),
2 a bad batch file (nothing ran), 130 stopped by Ctrl-C / SIGTERM (the manifest holds every item
that finished, so the same command resumes).
"""

from __future__ import annotations

import contextlib
import json
import signal
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ..config import Config
from ..errors import ConfigError, FmcError
from ..io import side_files
from ..outputs import clean, config_inputs
from .manifest import (
    HashCache,
    ManifestWriter,
    config_hash,
    failed_entry,
    is_current,
    one_line,
    read_manifest,
)
from .spec import Batch, Item, load_batch

# ------------------------------------------------------------------------------- payloads

def _source_files(config: Config) -> list[str]:
    source = config.source
    files = [source.path, *([source.landmarks] if source.landmarks else []),
             *(source.blendshapes or {}).values(), *side_files(source.path)]
    return [str(clean(p)) for p in files]


def payload(batch: Batch, item: Item, hashes: HashCache) -> dict[str, Any]:
    """What a worker needs for one item: plain data, with the hashes of every input."""
    assert item.config is not None
    inputs = {str(p): hashes(p) for p in config_inputs(item.config)[1:]}  # [0]: the batch file
    source = {p: inputs[p] for p in _source_files(item.config) if p in inputs}
    source_key = config_hash({"files": source, "source": item.data["source"],
                              "parts": item.data.get("parts")})
    return {"name": item.name, "data": item.data, "batch": str(batch.path), "inputs": inputs,
            "config_hash": config_hash(item.data), "source_key": source_key}


# ------------------------------------------------------------------------------ reporting

class _Events:
    """Progress for people (a bar on a terminal) and for log collectors (--log-json: one JSON
    object per event on stdout)."""

    def __init__(self, total: int, quiet: bool, log_json: bool):
        self.quiet, self.log_json = quiet, log_json
        self._bar = None
        if not quiet and not log_json and sys.stderr.isatty() and total:
            from tqdm import tqdm

            self._bar = tqdm(total=total, unit="target", file=sys.stderr, dynamic_ncols=True)

    def emit(self, event: str, **fields) -> None:
        if self.log_json:
            record = {"event": event, "time": round(time.time(), 3), **fields}
            sys.stdout.write(json.dumps(record, sort_keys=True) + "\n")
            sys.stdout.flush()

    def say(self, text: str, error: bool = False) -> None:
        if self.log_json or (self.quiet and not error):
            return
        stream = sys.stderr if error else sys.stdout
        if self._bar is not None:
            self._bar.write(text, file=stream)
        else:
            stream.write(text + "\n")

    def step(self, name: str) -> None:
        if self._bar is not None:
            self._bar.set_postfix_str(name, refresh=False)
            self._bar.update(1)

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()


@contextlib.contextmanager
def _sigterm_as_interrupt() -> Iterator[None]:
    """SIGTERM (a farm's kill) stops the batch like Ctrl-C: the manifest stays resumable."""
    def interrupt(signum, frame):
        raise KeyboardInterrupt
    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


# ------------------------------------------------------------------------------------ run

def executor_for(batch: Batch, workers: int | None, scheduler: str | None):
    """--scheduler / --workers, else the batch file's executor, else a local pool."""
    from .executors import DaskExecutor, LocalPool, core_count

    dask = batch.executor.get("dask")
    if scheduler or dask is not None:
        dask = dict(dask or {})
        return DaskExecutor(scheduler or dask.get("scheduler"),
                            workers or dask.get("workers"), dask.get("retries", 1),
                            dask.get("resources"))
    return LocalPool(workers or batch.executor.get("workers") or core_count())


def run_batch(path: Path, *, workers: int | None = None, scheduler: str | None = None,
              resume: bool = True, quiet: bool = False, log_json: bool = False,
              allow_roots: list[str] | None = None, limits: list[str] | None = None) -> int:
    batch = load_batch(path)
    # the trust roots and budgets the command line gave apply in every worker too
    safety = {"allow_roots": list(allow_roots or []), "limits": list(limits or [])}
    hashes = HashCache()
    previous = read_manifest(batch.manifest) if resume else {}
    failed: list[str] = []
    todo: list[dict[str, Any]] = []
    skipped: list[str] = []
    late: list[dict[str, Any]] = []  # items that failed before running
    for item in batch.items:
        if item.config is None:
            late.append({"name": item.name, "error": one_line(item.error), "data": item.data})
            continue
        try:
            work = {**payload(batch, item, hashes), **safety}
        except OSError as error:  # an input vanished between loading and hashing
            late.append({"name": item.name, "data": item.data,
                         "error": f"{error.filename}: {error.strerror or error}"})
            continue
        if is_current(previous.get(item.name), work["inputs"], work["config_hash"]):
            skipped.append(item.name)
        else:
            todo.append(work)
    executor = executor_for(batch, workers, scheduler)
    events = _Events(len(todo) + len(late), quiet, log_json)
    events.emit("batch_start", batch=str(batch.path), manifest=str(batch.manifest),
                items=len(batch.items), to_run=len(todo), up_to_date=skipped,
                executor=executor.name)
    writer = ManifestWriter(batch.manifest)
    done = 0
    try:
        for bad in late:
            entry = _failed_before_running(bad)
            writer.append(entry)
            failed.append(bad["name"])
            events.emit("item", **_event_fields(entry))
            events.say(f"error: {bad['name']}: {entry['error']}", error=True)
            events.step(bad["name"])
        with _sigterm_as_interrupt():
            try:
                for entry in executor.run(todo):
                    writer.append(entry)
                    events.emit("item", **_event_fields(entry))
                    if entry["status"] == "done":
                        done += 1
                        redo = (" without MediaPipe, redone on the next run: "
                                f"{entry['detector_unavailable']}"
                                if entry.get("detector_unavailable") else "")
                        events.say(f"done {entry['target']} ({entry['seconds']:.2f} s){redo}")
                    else:
                        failed.append(entry["target"])
                        events.say(f"error: {entry['target']}: {entry['error']}", error=True)
                    events.step(entry["target"])
            except KeyboardInterrupt:
                executor.stop()
                left = len(todo) - done - (len(failed) - len(late))
                events.close()
                events.emit("batch_interrupted", done=done, failed=len(failed), not_run=left)
                sys.stderr.write(f"error: interrupted; {done} item(s) done, {left} not finished; "
                                 f"run the same command again to resume ({batch.manifest})\n")
                return 130
    finally:
        writer.close()
        events.close()
    events.emit("batch_done", done=done, up_to_date=len(skipped), failed=sorted(failed),
                manifest=str(batch.manifest))
    summary = (f"batch: {done} done, {len(skipped)} up to date, {len(failed)} failed"
               + (f": {', '.join(sorted(failed))}" if failed else "")
               + f"; manifest {batch.manifest}")
    if failed and not log_json:
        sys.stderr.write(summary + "\n")
    elif not quiet and not log_json:
        sys.stdout.write(summary + "\n")
    return 1 if failed else 0


def _failed_before_running(bad: dict[str, Any]) -> dict[str, Any]:
    return failed_entry({"name": bad["name"], "data": bad["data"], "inputs": {},
                         "config_hash": config_hash(bad["data"])}, bad["error"])


def _event_fields(entry: dict[str, Any]) -> dict[str, Any]:
    keep = ("target", "status", "error", "report", "seconds", "peak_memory_mb", "worker")
    fields = {k: entry.get(k) for k in keep}
    if entry.get("detector_unavailable"):  # why a resume will redo it
        fields["detector_unavailable"] = entry["detector_unavailable"]
    return fields


# ------------------------------------------------------------------------------- validate

def validate_batch(path: Path, quiet: bool = False) -> int:
    """Every item checked as ``fmc-pipeline validate`` checks a config (faces read, feature
    points and parts checked), the source once; nothing is written. Exit 2 if any is bad."""
    from ..pipeline import prepare, prepare_source

    batch = load_batch(path)
    bad = 0
    sources: dict[str, Any] = {}
    hashes = HashCache()
    for item in batch.items:
        if item.config is None:
            bad += 1
            sys.stderr.write(f"error: {item.name}: {one_line(item.error)}\n")
            continue
        try:
            key = payload(batch, item, hashes)["source_key"]
            if key not in sources:
                sources[key] = prepare_source(item.config)
            job = prepare(item.config, sources[key])
        except (FmcError, OSError) as error:
            bad += 1
            sys.stderr.write(f"error: {item.name}: {one_line(error)}\n")
            continue
        if not quiet:
            sys.stdout.write(f"ok: {item.name}: target {job.target.asset.mesh.vertex_count} "
                             f"vertices, {len(job.names)} shapes to clone\n")
    if not quiet or bad:
        stream = sys.stderr if bad else sys.stdout
        stream.write(f"{batch.path}: {len(batch.items) - bad} of {len(batch.items)} item(s) "
                     f"ok\n")
    return 2 if bad else 0


# ----------------------------------------------------------------------------------- plan

def plan_batch(path: Path, out: Path, as_json: bool = False, quiet: bool = False) -> int:
    """One self-contained run config per item in ``out`` and one command line per item (also
    ``out/plan.json``), for farm managers that schedule their own tasks."""
    import shlex

    import yaml

    from ..io.atomic import atomic_write_text

    batch = load_batch(path)
    broken = [i for i in batch.items if i.config is None]
    if broken:
        raise broken[0].error
    out = clean(out)
    if out.exists() and not out.is_dir():
        raise ConfigError("is a file, not a folder", file=str(out), field="-o")
    inputs = {p for item in batch.items for p in config_inputs(item.config)}
    items = []
    for item in batch.items:
        config_path = out / f"{item.name}.yaml"
        if config_path in inputs:
            raise ConfigError(f"writing {config_path.name} would overwrite an input",
                              file=str(config_path), field="-o")
        command = ["fmc-pipeline", "run", str(config_path)]
        items.append({"name": item.name, "config": str(config_path), "command": command,
                      "command_line": shlex.join(command), "config_hash": config_hash(item.data),
                      "outputs": [str(o.path) for o in item.config.outputs],
                      "report": str(item.config.report)})
    out.mkdir(parents=True, exist_ok=True)
    for item, planned in zip(batch.items, items):
        header = (f"# fmc-pipeline batch plan: item {item.name!r} of {batch.path}\n"
                  f"# run: {planned['command_line']}\n")
        atomic_write_text(planned["config"], header + yaml.safe_dump(item.data, sort_keys=False))
    plan = {"version": 1, "batch": str(batch.path), "items": items}
    text = json.dumps(plan, indent=2) + "\n"
    atomic_write_text(out / "plan.json", text)
    if as_json:
        sys.stdout.write(text)
    elif not quiet:
        for planned in items:
            sys.stdout.write(planned["command_line"] + "\n")
    return 0
