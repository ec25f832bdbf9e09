"""Decision tables, each knob alone and together: ``python -m benchmarks.ablation``

``--table fit`` (default): decision 004's fit knobs. ``--table transport``: decisions 005/006, the
registration stage and ``cloning.transport`` on every kind of case (``--cases``: the split; the
defaults were chosen on CHOOSE_CASES and are reported on the others). ``--table timing``: the
registration's cost against the clone without it, interleaved runs, medians. Every variant is the
default ``CloneSettings()`` with a few fields changed; each cell is the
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


# Decisions 005/006: chosen on these cases, reported on REPORT_CASES (the split).
CHOOSE_CASES = ("people_1001", "people_1002", "warp_remesh_70", "remesh_50")
REPORT_CASES = ("people_1003", "people_1004", "people_1005", "people_1006", "warp2_remesh_70",
                "remesh_200", "remesh_200_detail", "warp", "paper_size", "self_ict",
                "self_mediapipe", "people_1004_ring1", "people_1004_ring2",
                "warp_remesh_70_ring1", "warp_remesh_70_ring2", "remesh_50_ring1",
                "remesh_50_ring2")

TRANSPORT_VARIANTS: tuple[tuple[str, dict], ...] = (
    ("morph (the paper), no registration", {"transport": "morph", "register": False}),
    ("rotation, no registration", {"transport": "rotation", "register": False}),
    ("morph + registration", {"transport": "morph", "register": True}),
    ("registered + registration", {"transport": "registered", "register": True}),
    ("rotation + registration", {"transport": "rotation", "register": True}),
    ("rotation + registration, no sliding", {"transport": "rotation", "register": True,
                                             "slide_rounds": 0}),
    ("smooth + registration", {"transport": "smooth", "register": True}),
    ("auto + registration (default)", {"transport": "auto", "register": True}),
    ("auto + registration, smoothing 4", {"transport": "auto", "register": True,
                                          "smoothing": 4.0}),
    ("auto + registration, smoothing 8", {"transport": "auto", "register": True,
                                          "smoothing": 8.0}),
)
# ``--table timing``: the registration's cost, each variant run ``--repeat`` times in turn
# (interleaved, so both see the same load), medians of the clone's own stage timings.
TIMING_VARIANTS: tuple[tuple[str, dict], ...] = (
    ("no registration", {"register": False}),
    ("registration", {"register": True}),
)
TIMING_CASES = ("people_1001", "remesh_200")
TABLES = {"fit": (VARIANTS, DEFAULT_CASES),
          "transport": (TRANSPORT_VARIANTS, CHOOSE_CASES + REPORT_CASES),
          "timing": (TIMING_VARIANTS, TIMING_CASES)}


def timing(case_names, repeat: int, progress=print) -> dict:
    """Median seconds of each stage (the report's fit / register / clone timings, and the
    whole call), with and without the registration, and their ratio."""
    import statistics

    cases = {name: CASES[name]() for name in case_names}
    rows = []
    for name, case in cases.items():
        samples: dict[str, list[dict]] = {label: [] for label, _ in TIMING_VARIANTS}
        for _ in range(repeat):
            for label, changes in TIMING_VARIANTS:
                settings = dataclasses.replace(CloneSettings(), **changes)
                started = time.perf_counter()
                result = clone(case.source, case.target, case.shapes, case.fit_fdps, settings,
                               parts=case.parts)
                stages = dict(result.report["timings_s"], whole=time.perf_counter() - started)
                samples[label].append(stages)
        medians = {label: {k: statistics.median(s[k] for s in runs) for k in runs[0]}
                   for label, runs in samples.items()}
        on, off = medians["registration"], medians["no registration"]
        rows.append({"case": name, "medians_s": medians, "repeat": repeat,
                     "whole_ratio": on["whole"] / off["whole"]})
        progress(f"timed {name}: register {on['register']:.2f} s, whole {on['whole']:.2f} s "
                 f"against {off['whole']:.2f} s", file=sys.stderr, flush=True)
    return {"command": f"python -m benchmarks.ablation --table timing --repeat {repeat}",
            "cases": list(case_names), "rows": rows}


def timing_markdown(record: dict) -> str:
    lines = ["| case | register s | whole clone s, with | without | ratio |",
             "|---|---|---|---|---|"]
    for row in record["rows"]:
        on, off = row["medians_s"]["registration"], row["medians_s"]["no registration"]
        lines.append(f"| {row['case']} | {on['register']:.2f} | {on['whole']:.2f} | "
                     f"{off['whole']:.2f} | {row['whole_ratio']:.2f} |")
    return "\n".join(lines)


def run(case_names, progress=print, variants=VARIANTS) -> dict:
    cases = {name: CASES[name]() for name in case_names}
    rows = []
    for label, changes in variants:
        settings = dataclasses.replace(CloneSettings(), **changes)
        cells = {}
        for name, case in cases.items():
            started = time.perf_counter()
            result = clone(case.source, case.target, case.shapes, case.fit_fdps, settings,
                           parts=case.parts)
            metrics, _ = _score(case, result.deltas)
            regions = metrics["overall"]["regions"]
            cells[name] = {"motion": metrics["overall"]["motion"],
                           "max_error": metrics["overall"]["max_error"],
                           "lips": regions.get("lips", {}).get("motion"),
                           "eyelids": regions.get("eyelids", {}).get("motion"),
                           "slide_rounds": result.report["slide_rounds"],
                           "transport": result.report["transport"],
                           "seconds": time.perf_counter() - started}
        progress(f"ran {label}: " + ", ".join(f"{n} {c['motion']:.2f}" for n, c in cells.items()),
                 file=sys.stderr, flush=True)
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
    parser.add_argument("--table", choices=list(TABLES), default="fit")
    parser.add_argument("--cases", nargs="+", choices=list(CASES))
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    parser.add_argument("--repeat", type=int, default=5, help="runs per cell (--table timing)")
    parser.add_argument("--only", nargs="+", metavar="VARIANT",
                        help="run only the variants whose labels contain one of these words, "
                             "and replace just their rows in the table's record (the other "
                             "rows stay as last run: for re-running what a change touched)")
    args = parser.parse_args(argv)
    variants, default_cases = TABLES[args.table]
    path = args.out / ("ablation-latest.json" if args.table == "fit"
                       else f"ablation-{args.table}-latest.json")
    if args.table == "timing":
        record = timing(args.cases or list(default_cases), args.repeat)
        print(timing_markdown(record))
    else:
        if args.only:
            variants = tuple(v for v in variants if any(word in v[0] for word in args.only))
        record = run(args.cases or list(default_cases), variants=variants)
        if args.only and path.exists():
            kept = json.loads(path.read_text())
            fresh = {row["variant"]: row for row in record["rows"]}
            order = [label for label, _ in TABLES[args.table][0]]
            rows = {row["variant"]: row for row in kept["rows"]}
            for label, row in fresh.items():  # cell by cell: --cases may name a few
                rows[label] = dict(row, cases=rows.get(label, {}).get("cases", {}) | row["cases"])
            record = dict(kept, rows=[rows[label] for label in order if label in rows],
                          command=kept["command"])
        print(markdown(record))
    record["table"] = args.table
    args.out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
