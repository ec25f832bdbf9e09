"""The benchmark suite: ``python -m benchmarks`` (or ``python benchmarks/run.py``).

Builds every case (benchmarks/cases.py), runs each method on it ``--repeat`` times, scores the
last run with :func:`fmc_pipeline.evaluate.evaluate`, prints one compact table and writes the
whole record to ``benchmarks/results/<timestamp>.json`` and ``benchmarks/results/latest.json``.

Methods: this project's ``clone`` with default settings (``fmc``), with
``CloneSettings(refine=True)`` (``fmc_refine``) and with ``CloneSettings(normal_offsets=True)``
(``fmc_normal_offsets``), the nearest-vertex and Pandzic baselines
(benchmarks/baselines.py) and, when a Python with ``bpy`` is found, Blender's Surface Deform
(benchmarks/peers.py). Times are medians over the runs; each ratio divides a method's number by
``fmc``'s in the same run. The refinement row runs ``--refine-repeat`` times (default 1):
one run cost 15-30 s on the 12k-vertex cases with the paper's interpolating fit (2-4 s with the
ridge term of decision 003).
Peak memory: benchmarks/memory.py (RSS increase during the call: the kernel's high-water mark,
reset before the call). How time and memory grow with the target: ``python -m
benchmarks.scaling`` (benchmarks/scaling.py).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import sys
import time
from importlib import metadata
from pathlib import Path

if __package__ in (None, ""):  # python benchmarks/run.py
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    __package__ = "benchmarks"

import numpy as np  # noqa: E402

from fmc_pipeline.cloning.clone import CloneSettings, clone  # noqa: E402
from fmc_pipeline.evaluate import evaluate, face_regions, format_rows  # noqa: E402

from . import baselines, peers  # noqa: E402
from .cases import CASES, Case  # noqa: E402
from .memory import PeakRss, rss_bytes  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
QUICK_CASES = ("self_mediapipe", "remesh_50", "warp", "paper_size")
QUICK_SHAPES = ("jawOpen", "mouthClose", "mouthFunnel", "mouthRollLower", "mouthSmile_L",
                "mouthPucker", "eyeBlink_L", "eyeBlink_R", "eyeSquint_L", "browInnerUp_R",
                "cheekPuff_L", "noseSneer_R")
QUICK_REFINE_CASES = ("self_mediapipe", "paper_size")  # refinement is 2-4 s on the others

METHODS = {
    "fmc": "this project, default settings",
    "fmc_refine": "this project, CloneSettings(refine=True)",
    "fmc_normal_offsets": "this project, CloneSettings(normal_offsets=True)",
    "nearest_vertex": "baseline: nearest-vertex delta copy after a landmark similarity",
    "pandzic": "baseline: closest-point barycentric transfer after a landmark similarity",
    "blender": "peer: Blender Surface Deform (bpy) after a landmark similarity",
}


def _call(method: str, case: Case, progress=None):
    settings = {"fmc": CloneSettings(), "fmc_refine": CloneSettings(refine=True),
                "fmc_normal_offsets": CloneSettings(normal_offsets=True)}
    if method in settings:
        return clone(case.source, case.target, case.shapes, case.fit_fdps, settings[method],
                     parts=case.parts, progress=progress)
    if method == "nearest_vertex":
        return baselines.nearest_vertex(case.source, case.target, case.shapes, case.fit_fdps,
                                        case.parts)
    if method == "pandzic":
        return baselines.pandzic(case.source, case.target, case.shapes, case.fit_fdps,
                                 case.parts)
    raise KeyError(method)


def _timed(method: str, case: Case):
    marks: list[float] = []

    def progress(stage: str, done: int, total: int) -> None:
        if stage == "transfer":
            marks.append(time.perf_counter())

    with PeakRss() as peak:
        started = time.perf_counter()
        result = _call(method, case, progress if method.startswith("fmc") else None)
        total = time.perf_counter() - started
    timings = result.report["timings_s"]
    shapes = len(case.shapes)
    # Per shape: the core's transfer of one shape (from its progress callback: the time from the
    # first shape's end to the last's, over the shapes in between), the projection left out as
    # Blender's binding is; the baselines' clone / shapes.
    per_shape = ((marks[-1] - marks[0]) / (len(marks) - 1) if len(marks) > 1
                 else timings["clone"] / max(shapes, 1))
    return result, {"fit": timings["fit"], "clone": timings["clone"], "total": total,
                    "per_shape": per_shape, "peak_bytes": peak.bytes,
                    "peak_rss_bytes": peak.absolute, "memory_method": peak.method}


def _report(report: dict) -> dict:
    keys = ("moving_vertices", "correspondences", "iterations", "fallback_vertices")
    return {k: report.get(k) for k in keys}


def _median(runs: list[dict]) -> dict:
    out = {k: statistics.median(r[k] for r in runs) for k in ("fit", "clone", "total")}
    out["per_shape"] = statistics.median(r.get("per_shape", 0.0) for r in runs)
    return out | {"peak_mib": statistics.median(r["peak_bytes"] for r in runs) / 2 ** 20}


def _regions(case: Case) -> dict[str, np.ndarray]:
    regions = face_regions(case.target.points, case.target.landmarks)
    out = {}
    if "lips" in regions:
        out["lips"] = regions["lips"]
    lids = [regions[k] for k in ("eyelid_left", "eyelid_right") if k in regions]
    if lids:
        out["eyelids"] = np.logical_or.reduce(lids)
    return out


def _score(case: Case, deltas: dict[str, np.ndarray]) -> tuple[dict, int]:
    """evaluate() of the cloned deltas; non-finite deltas (a failure worth reporting) count as
    no motion, and how many vertices had them is returned beside."""
    bad = np.zeros(len(case.target.points), dtype=bool)
    clean = {}
    for name, d in deltas.items():
        finite = np.isfinite(d).all(axis=1)
        bad |= ~finite
        clean[name] = np.where(finite[:, None], d, 0.0)
    metrics = evaluate(case.target.points, case.reference, clean, vertices=case.skin,
                       regions=_regions(case))
    return metrics, int(bad.sum())


def _summary(metrics: dict) -> dict:
    overall = metrics["overall"]
    regions = overall["regions"]
    return {"eq11": overall["eq11"], "motion": overall["motion"],
            "max_error": overall["max_error"],
            "lips_motion": regions.get("lips", {}).get("motion"),
            "eyelids_motion": regions.get("eyelids", {}).get("motion"),
            "worst_motion_shape": overall["worst_motion_shape"],
            "median_shape_motion": overall["median_motion"]}


RATIO_FLOOR = 1e-6
"""An error below this (in %) is round-off (self-clones): no ratio is formed against it."""


def _ratio(value, reference, floor: float = 0.0):
    if value is None or reference is None or reference <= floor or value <= floor:
        return None
    return value / reference


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for package in ("numpy", "scipy", "trimesh", "embreex", "fast-simplification",
                    "fmc-pipeline"):
        try:
            out[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            out[package] = None
    return out


THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def _threads() -> dict:
    """The thread-count variables of the environment (None: unset, the libraries' default)."""
    return {k: os.environ.get(k) for k in THREAD_VARIABLES}


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _fmt(value, digits=2):
    if value is None:
        return "-"
    if value != 0 and abs(value) < 0.5 * 10 ** -digits:
        return f"{value:.0e}"
    return f"{value:,.{digits}f}"


def _seconds(value):
    return "-" if value is None else ("<0.01" if value < 0.005 else f"{value:.2f}")


HEADERS = ["case / method", "moving", "corr", "iter", "fit s", "clone s", "ms/shape", "total s",
           "x time",
           "peak MiB", "eq11 %", "motion %", "x motion", "max %", "lips %", "lids %"]


def markdown(record: dict) -> str:
    """The results as a Markdown table (for docs/benchmarks.md): python -m benchmarks --markdown
    benchmarks/results/latest.json"""
    lines = ["| " + " | ".join(HEADERS) + " |", "|" + "---|" * len(HEADERS)]
    for line in table(record, plain_rows=True):
        cells = [c.strip() for c in line]
        if all(c == "" for c in cells[1:]):
            cells[0] = f"**{cells[0]}**"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table(record: dict, plain_rows: bool = False):
    headers = HEADERS
    rows = []
    for name, case in record["cases"].items():
        sizes = case["sizes"]
        title = (f"{name} ({sizes['source_vertices']:,} > {sizes['target_vertices']:,} v, "
                 f"{sizes['shapes']} shapes)")
        rows.append([title, *[""] * (len(headers) - 1)])
        for method, entry in case["methods"].items():
            label = f"  {method}"
            if "skipped" in entry:
                rows.append([label, f"skipped: {entry['skipped']}", *[""] * (len(headers) - 2)])
                continue
            median, report, s, ratio = (entry["median"], entry["report"], entry["summary"],
                                        entry["ratio_to_fmc"])
            if entry.get("nonfinite_vertices"):
                label += f" ({entry['nonfinite_vertices']} NaN v)"
            if entry["runs_count"] == 1 and record["settings"]["repeat"] > 1:
                label += " [1 run]"
            rows.append([
                label, _fmt(report["moving_vertices"], 0), _fmt(report["correspondences"], 0),
                _fmt(report["iterations"], 0), _seconds(median["fit"]), _seconds(median["clone"]),
                _fmt(1e3 * median["per_shape"] if "per_shape" in median else None),
                _seconds(median["total"]), _fmt(ratio["total_s"]), _fmt(median["peak_mib"], 1),
                _fmt(s["eq11"], 4), _fmt(s["motion"]), _fmt(ratio["motion"]),
                _fmt(s["max_error"]), _fmt(s["lips_motion"]), _fmt(s["eyelids_motion"])])
    notes = [
        ("eq11: paper's error on positions; motion: sum|d_ref-d|/sum|d_ref| over moving "
         "vertices; max: worst vertex, % of bbox diagonal; lips/lids: motion error there"),
        ("x time, x motion: this row / fmc in the same run (total seconds, motion error); "
         f"times: median of {record['settings']['repeat']} run(s); ms/shape: the core's "
         "transfer of one shape (projection excluded, like Blender's binding), others clone / "
         "shapes; peak MiB: RSS increase during the call (benchmarks/memory.py)"),
    ]
    peer = record["peers"]["blender"]
    if not peer["available"]:
        notes.append(f"blender: skipped ({peer['reason']})")
    if plain_rows:
        return rows
    return format_rows(headers, rows) + "\n" + "\n".join(notes)


def parse(argv):
    parser = argparse.ArgumentParser(prog="python -m benchmarks",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true",
                        help=f"small fast run: cases {', '.join(QUICK_CASES)}, "
                             f"{len(QUICK_SHAPES)} shapes, 1 run, refinement only on "
                             f"{', '.join(QUICK_REFINE_CASES)}")
    parser.add_argument("--repeat", type=int, default=None,
                        help="runs per method (default 3; 1 with --quick)")
    parser.add_argument("--refine-repeat", type=int, default=1,
                        help="runs of the refinement row (default 1)")
    parser.add_argument("--cases", nargs="+", choices=list(CASES), help="only these cases")
    parser.add_argument("--methods", nargs="+", choices=list(METHODS), help="only these methods")
    parser.add_argument("--no-blender", action="store_true", help="skip the Blender peer")
    parser.add_argument("--plots", action="store_true",
                        help="also write a per-vertex error PNG per case and method "
                             "(needs matplotlib) under results/plots/")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    parser.add_argument("--markdown", type=Path, metavar="RESULT.json",
                        help="print the table of a stored result as Markdown, run nothing")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    if args.markdown:
        print(markdown(json.loads(args.markdown.read_text())))
        return 0
    repeat = args.repeat or (1 if args.quick else 3)
    # The noisy-landmark variants (*_ring1, *_ring2) are for benchmarks.ablation's noise curve;
    # name them with --cases to run them here.
    case_names = args.cases or (list(QUICK_CASES) if args.quick
                                else [c for c in CASES if "_ring" not in c])
    methods = args.methods or list(METHODS)
    names = QUICK_SHAPES if args.quick else None
    started = time.perf_counter()
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    record = {
        "version": 1, "timestamp": stamp,
        "command": "python -m benchmarks " + " ".join(sys.argv[1:] if argv is None else argv),
        "machine": {"cpu": _cpu(), "cores": os.cpu_count(), "platform": platform.platform(),
                    "load_average_at_start": list(os.getloadavg()), "threads": _threads(),
                    **_versions()},
        "settings": {"repeat": repeat, "refine_repeat": args.refine_repeat, "quick": args.quick,
                     "shapes": list(names) if names else "all"},
        "methods": {m: METHODS[m] for m in methods},
        "peers": {}, "cases": {},
    }
    if args.no_blender or "blender" not in methods:
        python, why = None, "--no-blender" if args.no_blender else "not among --methods"
    else:
        python, why = peers.blender_python()
    record["peers"]["blender"] = ({"available": True, "python": python, "version": why}
                                  if python else {"available": False, "reason": why})

    cases = []
    for name in case_names:
        built = time.perf_counter()
        case = CASES[name](names)
        cases.append(case)
        record["cases"][name] = {"description": case.description, "sizes": case.sizes(),
                                 "build_s": time.perf_counter() - built, "methods": {}}
        print(f"built {name}: {case.description} ({record['cases'][name]['build_s']:.1f} s)",
              file=sys.stderr, flush=True)

    # Warm-up (imports, Embree's first BVH, caches) on the smallest case, not recorded.
    smallest = min(cases, key=lambda c: len(c.target.points))
    for method in [m for m in methods if m in ("fmc", "nearest_vertex", "pandzic")]:
        _call(method, smallest)

    blender = {}
    if python:
        blender = peers.surface_deform(cases, python, repeat)

    for case in cases:
        entry = record["cases"][case.name]
        for method in methods:
            if method == "blender":
                if not python:
                    entry["methods"][method] = {"skipped": why}
                    continue
                outcome = blender[case.name]
                if "error" in outcome:
                    entry["methods"][method] = {"skipped": outcome["error"]}
                    continue
                runs, deltas, report = outcome["runs"], outcome["deltas"], outcome["report"]
            else:
                if method == "fmc_refine" and args.quick and case.name not in QUICK_REFINE_CASES:
                    entry["methods"][method] = {"skipped": "--quick"}
                    continue
                count = args.refine_repeat if method == "fmc_refine" else repeat
                runs = []
                for _ in range(count):
                    result, timing = _timed(method, case)
                    runs.append(timing)
                deltas, report = result.deltas, _report(result.report)
            metrics, nonfinite = _score(case, deltas)
            entry["methods"][method] = {
                "runs": runs, "runs_count": len(runs), "median": _median(runs), "report": report,
                "nonfinite_vertices": nonfinite, "summary": _summary(metrics), "metrics": metrics}
            if args.plots:
                _plot(case, deltas, method, args.out / "plots")
            print(f"ran {case.name} / {method}: {_median(runs)['total']:.2f} s, motion "
                  f"{_fmt(metrics['overall']['motion'])} %", file=sys.stderr, flush=True)
        fmc = entry["methods"].get("fmc", {})
        for data in entry["methods"].values():
            if "summary" not in data:
                continue
            base = fmc.get("summary", {})
            data["ratio_to_fmc"] = {
                "total_s": _ratio(data["median"]["total"], fmc.get("median", {}).get("total")),
                "motion": _ratio(data["summary"]["motion"], base.get("motion"), RATIO_FLOOR),
                "eq11": _ratio(data["summary"]["eq11"], base.get("eq11"), RATIO_FLOOR),
                "max_error": _ratio(data["summary"]["max_error"], base.get("max_error"),
                                    RATIO_FLOOR)}

    record["total_s"] = time.perf_counter() - started
    record["max_rss_mib"] = rss_bytes() / 2 ** 20
    text = table(record)
    print(text)
    print(f"total {record['total_s']:.0f} s")
    args.out.mkdir(parents=True, exist_ok=True)
    payload = json.dumps(_rounded(record), indent=1)
    (args.out / f"{stamp}.json").write_text(payload)
    (args.out / "latest.json").write_text(payload)
    print(f"wrote {args.out / (stamp + '.json')} and {args.out / 'latest.json'}")
    return 0


def _rounded(value, digits: int = 6):
    """Floats to ``digits`` significant digits (numpy scalars too), for a JSON half the size."""
    if isinstance(value, dict):
        return {k: _rounded(v, digits) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_rounded(v, digits) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(f"{float(value):.{digits}g}")
    if isinstance(value, np.integer):
        return int(value)
    return value


def _plot(case: Case, deltas: dict, method: str, folder: Path) -> None:
    from fmc_pipeline.evaluate import plot_vertex_errors, vertex_errors

    clean = {n: np.nan_to_num(d) for n, d in deltas.items()}
    errors = vertex_errors(case.reference, clean)
    skin = case.skin
    triangles = case.target.triangles[skin[case.target.triangles].all(axis=1)]
    scale = float(np.linalg.norm(np.ptp(case.target.points[skin], axis=0)))
    plot_vertex_errors(case.target.points, triangles, errors, folder / f"{case.name}-{method}.png",
                       scale=scale, title=f"{case.name} / {method}: max over shapes of |d_ref - d|")


if __name__ == "__main__":
    sys.exit(main())
