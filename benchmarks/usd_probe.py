"""What the USD crash guard costs a read: ``python -m benchmarks.usd_probe [--repeat 7]``.

Every USD read first runs usd-core's steps in a forked child (fmc_pipeline/io/usd_probe.py), once
per file version per process, so a file that aborts usd-core becomes a one-line refusal. This
times ``read_face`` of the same files in one process with the guard (its per-process memo
cleared before the read) and without it (the memo already holding the file, which is what a
second read of a file sees), alternating, and reports medians and their ratio.

Files: the shipped ICT face (12,549 vertices, 53 shapes) written by the tool as .usda and .usdc,
and the shipped MediaPipe face (.usda, 468 vertices, no shapes). The record goes to
``benchmarks/results/usd-probe-latest.json``.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from fmc_pipeline.io import read_face, usd_read, write_face

from .batch import RESULTS, machine
from .cases import SAMPLE


def _read_ms(path: Path, guarded: bool) -> float:
    key = usd_read._PROBED  # the memo of probed file versions
    if guarded:
        key.clear()
    started = time.perf_counter()
    read_face(path)
    return (time.perf_counter() - started) * 1000


def measure(path: Path, repeat: int) -> dict:
    read_face(path)  # warm: usd-core's plugins, the file in the page cache
    guarded, bare = [], []
    for _ in range(repeat):
        guarded.append(_read_ms(path, True))
        bare.append(_read_ms(path, False))
    with_guard, without = statistics.median(guarded), statistics.median(bare)
    return {"file": path.name, "bytes": path.stat().st_size, "read_ms": round(without, 1),
            "read_with_guard_ms": round(with_guard, 1),
            "guard_ms": round(with_guard - without, 1), "ratio": round(with_guard / without, 2)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--json", type=Path, default=RESULTS / "usd-probe-latest.json")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as folder:
        ict = read_face(SAMPLE / "ict_face.glb")
        files = []
        for suffix in (".usda", ".usdc"):
            write_face(Path(folder) / f"ict_face{suffix}", ict)
            files.append(Path(folder) / f"ict_face{suffix}")
        files.append(SAMPLE / "mediapipe_face.usda")
        rows = [measure(path, args.repeat) for path in files]
    print("| file | bytes | read ms | with guard ms | guard ms | ratio |")
    print("|---|---|---|---|---|---|")
    for row in rows:
        print(f"| {row['file']} | {row['bytes']:,} | {row['read_ms']} | "
              f"{row['read_with_guard_ms']} | {row['guard_ms']} | {row['ratio']}x |")
    record = {"benchmark": "usd_probe", "repeat": args.repeat, "machine": machine(),
              "rows": rows}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(record, indent=2) + "\n")
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
