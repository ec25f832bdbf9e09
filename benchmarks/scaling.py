"""How the core's time and memory grow with the target: ``python -m benchmarks.scaling``.

The ICT sample face (12,549 vertices: 9,409 skin + 3,140 eyeball vertices kept out of the fit as a
rigid part with no target; 53 dense shapes) is cloned onto its own skin remeshed to about 10k, 25k,
50k and 100k vertices (benchmarks/remesh.py: subdivided once or twice, decimated, every vertex
slid and put back ON the source surface, so the reference shapes are known and the motion error
is scored too). Landmarks of each target as in the suite (benchmarks/cases.py).

Per size: fit, clone (projection + transfer of every shape) and total seconds, split of the clone
into projection and transfer (the transfer's per-shape cost from the core's progress callback:
(time of the last shape - time of the first) / (shapes - 1), times the shape count; projection =
clone - transfer), peak memory (benchmarks/memory.py: the RSS increase during the call, and the
process's whole RSS at its peak), and clone microseconds per (target vertex x shape), which stays
flat when the clone grows linearly (and its growth from one size to the next per added
(vertex x shape), the marginal cost). On the smallest target the whole command is also run as a
user runs it (``fmc-pipeline run -q`` in a fresh process: wall time and max RSS; skip with
``--no-pipeline``). Times are medians of ``--repeat`` runs (default 3), after an
untimed warm-up on the smallest size; ``--repeat-largest`` (default: as ``--repeat``) sets the
runs of the largest size. The record goes to ``benchmarks/results/scaling-<timestamp>.json`` and
``benchmarks/results/scaling-latest.json``; ``--markdown FILE`` prints a stored one as Markdown.
"""

from __future__ import annotations

import argparse
import datetime as dt
import gc
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from fmc_pipeline.cloning.clone import CloneSettings, Face, clone
from fmc_pipeline.evaluate import format_rows

from .cases import SKIN, Case, complete, ict
from .memory import PeakRss, trim
from .remesh import remesh
from .run import RESULTS, _cpu, _rounded, _score, _threads, _versions

SIZES = (10_000, 25_000, 50_000, 100_000)
SEED = 40  # seed of size k (0-based): SEED + k


def build(vertex_count: int, seed: int) -> tuple[Case, float]:
    """(the case, seconds to build it): ICT onto its skin remeshed to ``vertex_count``."""
    started = time.perf_counter()
    data = ict()
    new = complete(remesh(data.points[:SKIN], data.skin_triangles, vertex_count, seed=seed))
    mesh = new.remeshed
    target = Face(mesh.points, mesh.triangles, new.landmarks, label=f"ict_{vertex_count}")
    source = Face(data.points, data.triangles, data.landmarks,
                  {"eyes": np.arange(SKIN, len(data.points))}, "ict")
    case = Case(f"ict_to_{len(mesh.points)}", f"ICT (12,549 v, 53 shapes) onto its skin remeshed "
                f"to {len(mesh.points):,} vertices", source, target, list(data.shapes),
                dict(new.shapes), data.fdps)
    return case, time.perf_counter() - started


def run_once(case: Case, settings: CloneSettings) -> tuple[object, dict]:
    marks: list[float] = []

    def progress(stage: str, done: int, total: int) -> None:
        if stage == "transfer":
            marks.append(time.perf_counter())

    with PeakRss() as peak:
        started = time.perf_counter()
        result = clone(case.source, case.target, case.shapes, case.fit_fdps, settings,
                       progress=progress)
        total = time.perf_counter() - started
    timings = result.report["timings_s"]
    shapes = len(case.shapes)
    per_shape = (marks[-1] - marks[0]) / (shapes - 1) if shapes > 1 else timings["clone"]
    transfer = min(per_shape * shapes, timings["clone"])
    return result, {"fit": timings["fit"], "clone": timings["clone"], "total": total,
                    "project": timings["clone"] - transfer, "transfer": transfer,
                    "peak_bytes": peak.bytes, "peak_rss_bytes": peak.absolute,
                    "memory_method": peak.method}


KEYS = ("fit", "project", "transfer", "clone", "total")

PIPELINE_CONFIG = """version: 1
source:
  path: {sample}/ict_face.glb
  landmarks: {sample}/ict_face.landmarks.json
target:
  path: target.obj
  landmarks: target.landmarks.json
parts:
  - name: eyes
    source: ["9409:12549"]
outputs:
  - path: out/target.glb
report: out/report.json
"""


def pipeline(case: Case, repeat: int) -> dict:
    """The whole command on this target, as a user runs it: ``fmc-pipeline run -q`` in a fresh
    process (read the 6 MB ICT GLB and the target OBJ, validate, clone, write a GLB and the
    report). Wall seconds and the child process's max RSS (its own rusage), medians."""
    import subprocess
    import tempfile

    from .cases import SAMPLE

    runs = []
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        mesh = case.target
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in mesh.points]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.triangles]
        (folder / "target.obj").write_text("\n".join(lines) + "\n")
        (folder / "target.landmarks.json").write_text(json.dumps(
            {"version": 1, "points": {k: int(v) for k, v in mesh.landmarks.items()}}))
        config = folder / "config.yaml"
        config.write_text(PIPELINE_CONFIG.format(sample=SAMPLE))
        entry = "import sys; from fmc_pipeline.cli import main; sys.exit(main())"
        command = [sys.executable, "-c", entry, "run", "-q", str(config)]
        for _ in range(repeat):
            with open(folder / "stderr.txt", "w+b") as stderr:
                started = time.perf_counter()
                child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=stderr,
                                         stdin=subprocess.DEVNULL)
                _, status, usage = os.wait4(child.pid, 0)
                wall = time.perf_counter() - started
                child.returncode = os.waitstatus_to_exitcode(status)
                if child.returncode != 0:
                    stderr.seek(0)
                    tail = stderr.read().decode(errors="replace").strip()[-300:]
                    return {"error": f"exit {child.returncode}: {tail}"}
            runs.append({"wall_s": wall, "max_rss_mib": usage.ru_maxrss / 1024})
        report = json.loads((folder / "out" / "report.json").read_text())
    return {"command": "fmc-pipeline run -q CONFIG (target OBJ + landmarks JSON, source "
                       "configs/sample/ict_face.glb, one GLB written)",
            "runs": runs, "runs_count": len(runs),
            "wall_s": statistics.median(r["wall_s"] for r in runs),
            "max_rss_mib": statistics.median(r["max_rss_mib"] for r in runs),
            "report_timings_s": report.get("timings_s")}


def measure(case: Case, repeat: int, settings: CloneSettings) -> dict:
    runs, result = [], None
    for _ in range(repeat):
        result = None  # the previous run's deltas are freed before the next run is measured
        gc.collect()
        trim()
        result, timing = run_once(case, settings)
        runs.append(timing)
    median = {k: statistics.median(r[k] for r in runs) for k in KEYS}
    median["peak_mib"] = statistics.median(r["peak_bytes"] for r in runs) / 2 ** 20
    median["peak_rss_mib"] = statistics.median(r["peak_rss_bytes"] for r in runs) / 2 ** 20
    metrics, nonfinite = _score(case, result.deltas)
    vertices, shapes = len(case.target.points), len(case.shapes)
    overall = metrics["overall"]
    return {
        "description": case.description,
        "target_vertices": vertices, "target_triangles": len(case.target.triangles),
        "source_vertices": len(case.source.points), "shapes": shapes,
        "runs": runs, "runs_count": len(runs), "median": median,
        "clone_us_per_vertex_shape": 1e6 * median["clone"] / (vertices * shapes),
        "transfer_us_per_vertex_shape": 1e6 * median["transfer"] / (vertices * shapes),
        "total_us_per_vertex_shape": 1e6 * median["total"] / (vertices * shapes),
        "report": {k: result.report[k] for k in ("moving_vertices", "correspondences",
                                                 "iterations", "fallback_vertices")},
        "nonfinite_vertices": nonfinite,
        "motion": overall["motion"], "eq11": overall["eq11"], "max_error": overall["max_error"],
    }


HEADERS = ["target v", "runs", "fit s", "project s", "transfer s", "clone s", "total s",
           "clone us/(v x shape)", "marginal us/(v x shape)", "peak MiB", "RSS MiB",
           "fallback v", "motion %", "max %"]


def rows(record: dict) -> list[list[str]]:
    """One row per size. marginal: the clone's growth from the previous size per added
    (target vertex x shape); constant when the clone is linear in the target (plus a fixed
    part: G at the source's moving vertices, once per shape)."""
    out, previous = [], None
    for entry in record["sizes"].values():
        m = entry["median"]
        marginal = "-"
        if previous is not None:
            added = (entry["target_vertices"] - previous["target_vertices"]) * entry["shapes"]
            marginal = f"{1e6 * (m['clone'] - previous['median']['clone']) / added:.3f}"
        out.append([f"{entry['target_vertices']:,}", str(entry["runs_count"]),
                    f"{m['fit']:.2f}", f"{m['project']:.2f}", f"{m['transfer']:.2f}",
                    f"{m['clone']:.2f}", f"{m['total']:.2f}",
                    f"{entry['clone_us_per_vertex_shape']:.3f}", marginal,
                    f"{m['peak_mib']:.0f}", f"{m['peak_rss_mib']:.0f}",
                    f"{entry['report']['fallback_vertices']:,}", f"{entry['motion']:.2f}",
                    f"{entry['max_error']:.2f}"])
        previous = entry
    return out


def notes(record: dict) -> list[str]:
    out = [("times: median of the runs (column runs); project/transfer: the clone split by the "
            "per-shape transfer time; peak MiB: RSS increase during the call; RSS MiB: the "
            "process's whole RSS at that peak; motion/max: against the known reference; "
            f"settings: {record['settings']['clone_settings']}; thread variables: "
            f"{record['machine'].get('threads')}")]
    for entry in record["sizes"].values():
        run = entry.get("pipeline")
        if run is None:
            continue
        if "error" in run:
            out.append(f"fmc-pipeline run on {entry['target_vertices']:,} v failed: "
                       f"{run['error']}")
        else:
            out.append(f"fmc-pipeline run -q on the {entry['target_vertices']:,}-vertex target "
                       f"(whole process: read, clone, write a GLB): {run['wall_s']:.2f} s wall, "
                       f"{run['max_rss_mib']:.0f} MiB max RSS (median of {run['runs_count']})")
    return out


def markdown(record: dict) -> str:
    lines = ["| " + " | ".join(HEADERS) + " |", "|" + "---|" * len(HEADERS)]
    lines += ["| " + " | ".join(r) + " |" for r in rows(record)]
    return "\n".join(lines + [""] + notes(record))


def parse(argv):
    parser = argparse.ArgumentParser(prog="python -m benchmarks.scaling",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=list(SIZES),
                        help="target vertex counts (default: 10000 25000 50000 100000)")
    parser.add_argument("--repeat", type=int, default=3, help="runs per size (default 3)")
    parser.add_argument("--repeat-largest", type=int, default=None,
                        help="runs of the largest size (default: --repeat)")
    parser.add_argument("--normal-offsets", action="store_true",
                        help="CloneSettings(normal_offsets=True) instead of the defaults")
    parser.add_argument("--no-pipeline", action="store_true",
                        help="skip the end-to-end fmc-pipeline run on the smallest target")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    parser.add_argument("--markdown", type=Path, metavar="RESULT.json",
                        help="print the table of a stored result as Markdown, run nothing")
    return parser.parse_args(argv)


def main(argv=None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    if args.markdown:
        print(markdown(json.loads(args.markdown.read_text())))
        return 0
    settings = CloneSettings(normal_offsets=args.normal_offsets)
    sizes = sorted(args.sizes)
    started = time.perf_counter()
    stamp = dt.datetime.now(dt.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
    record = {
        "version": 1, "timestamp": stamp,
        "command": "python -m benchmarks.scaling "
                   + " ".join(sys.argv[1:] if argv is None else argv),
        "machine": {"cpu": _cpu(), "cores": os.cpu_count(), "platform": platform.platform(),
                    "load_average_at_start": list(os.getloadavg()), "threads": _threads(),
                    **_versions()},
        "settings": {"repeat": args.repeat,
                     "repeat_largest": args.repeat_largest or args.repeat,
                     "clone_settings": "normal_offsets=True" if args.normal_offsets
                     else "defaults", "sizes": sizes},
        "sizes": {},
    }
    warm = True
    for k, size in enumerate(sizes):
        case, build_s = build(size, SEED + k)
        print(f"built {case.name}: {case.description} ({build_s:.1f} s)", file=sys.stderr,
              flush=True)
        if warm:  # imports, Embree's first BVH, caches: not recorded
            run_once(case, settings)
            warm = False
        repeat = (args.repeat_largest or args.repeat) if size == sizes[-1] else args.repeat
        entry = measure(case, repeat, settings)
        entry["build_s"] = build_s
        if size == sizes[0] and not args.no_pipeline:
            entry["pipeline"] = pipeline(case, args.repeat)
            if "error" not in entry["pipeline"]:
                print(f"ran fmc-pipeline on {case.name}: {entry['pipeline']['wall_s']:.2f} s "
                      f"wall, {entry['pipeline']['max_rss_mib']:.0f} MiB max RSS",
                      file=sys.stderr, flush=True)
        record["sizes"][str(size)] = entry
        print(f"ran {case.name}: total {entry['median']['total']:.2f} s, "
              f"motion {entry['motion']:.2f} %", file=sys.stderr, flush=True)
        del case
        gc.collect()
    record["total_s"] = time.perf_counter() - started
    print(format_rows(HEADERS, rows(record)))
    print("\n".join(notes(record)))
    print(f"total {record['total_s']:.0f} s")
    args.out.mkdir(parents=True, exist_ok=True)
    payload = json.dumps(_rounded(record), indent=1)
    (args.out / f"scaling-{stamp}.json").write_text(payload)
    (args.out / "scaling-latest.json").write_text(payload)
    print(f"wrote {args.out / ('scaling-' + stamp + '.json')} and "
          f"{args.out / 'scaling-latest.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
