"""Decision 004's table, each fit knob alone and together: ``python -m benchmarks.ablation``

Every variant is the default ``CloneSettings()`` with a few fields changed; each cell is the
overall motion error (%) on one benchmark case, with the sliding rounds run in brackets. Errors
are deterministic, so one run of each is enough. Prints a Markdown table and writes
``benchmarks/results/ablation-latest.json``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from fmc_pipeline.cloning.clone import CloneSettings, clone

from .run import CASES, RESULTS, _score

DEFAULT_CASES = ("remesh_50", "remesh_200", "warp", "paper_size")

VARIANTS: tuple[tuple[str, dict], ...] = (
    ("decision 003 (neither, smoothing 1)",
     {"slide_rounds": 0, "projection_closest_ratio": 0.0, "smoothing": 1.0}),
    ("closest_ratio 3 only, smoothing 1", {"slide_rounds": 0, "smoothing": 1.0}),
    ("slide 20 only, smoothing 1", {"projection_closest_ratio": 0.0, "smoothing": 1.0}),
    ("both, smoothing 1", {"smoothing": 1.0}),
    ("closest_ratio 3 only, smoothing 2", {"slide_rounds": 0}),
    ("slide 20 only, smoothing 2", {"projection_closest_ratio": 0.0}),
    ("both, smoothing 2 (default)", {}),
    ("both, smoothing 2, up to 100 rounds", {"slide_rounds": 100}),
    ("both, smoothing 0.5", {"smoothing": 0.5}),
    ("both, smoothing 4", {"smoothing": 4.0}),
    ("both, smoothing 0 (interpolating)", {"smoothing": 0.0}),
)


def run(case_names, progress=print) -> dict:
    cases = {name: CASES[name]() for name in case_names}
    rows = []
    for label, changes in VARIANTS:
        settings = dataclasses.replace(CloneSettings(), **changes)
        cells = {}
        for name, case in cases.items():
            started = time.perf_counter()
            result = clone(case.source, case.target, case.shapes, case.fit_fdps, settings,
                           parts=case.parts)
            metrics, _ = _score(case, result.deltas)
            cells[name] = {"motion": metrics["overall"]["motion"],
                           "slide_rounds": result.report["slide_rounds"],
                           "seconds": time.perf_counter() - started}
        progress(f"ran {label}", file=sys.stderr)
        rows.append({"variant": label, "settings": changes, "cases": cells})
    return {"command": "python -m benchmarks.ablation", "cases": list(case_names), "rows": rows}


def markdown(record: dict) -> str:
    names = record["cases"]
    lines = ["| variant | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for row in record["rows"]:
        cells = [f"{row['cases'][n]['motion']:.2f} ({row['cases'][n]['slide_rounds']})"
                 for n in names]
        lines.append(f"| {row['variant']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ablation",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--cases", nargs="+", choices=list(CASES), default=list(DEFAULT_CASES))
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    record = run(args.cases)
    print(markdown(record))
    args.out.mkdir(parents=True, exist_ok=True)
    path = args.out / "ablation-latest.json"
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
