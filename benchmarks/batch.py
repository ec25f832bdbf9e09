"""The build farm's throughput: one source onto 20 targets, four ways, whole processes timed.

    python -m benchmarks.batch [--targets 20] [--repeat 3] [--ways W,W] [--json PATH]

Targets: the ICT skin remeshed to ~50 % (a new seed each, as the suite's remesh_50) and each of
those smoothly warped (the suite's warp), written as OBJ + landmarks files; the source is the
shipped ICT GLB with its 53 shapes; every item writes a .glb and a .usda (as the sample run).

Ways, run in turn within each repeat (in a rotating order, so load on a shared machine falls on
all of them alike), each a fresh process timed from start to exit:

* ``sequential``: one ``fmc-pipeline run`` per target, one after another, on the configs
  ``fmc-pipeline batch plan`` writes (what a farm does without the batch command);
* ``batch_1`` / ``batch_2``: ``fmc-pipeline batch --force --workers 1|2``;
* ``dask_2``: ``fmc-pipeline batch --force`` with ``executor: {dask: {workers: 2}}`` (a
  LocalCluster of 2 worker processes, started and stopped inside the timed process).

Reported per way (medians over the repeats): wall seconds, targets per minute, the speed-up over
``sequential``, and the per-item overhead: wall x workers / targets minus the median time an item
spends inside the pipeline (the pipeline's own ``timings_s.total`` from the reports), i.e. what
process start, imports and the driver add per target. Every way's outputs are compared byte for
byte with ``batch_1``'s.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from .cases import SAMPLE, SKIN, remeshed_ict, smooth_warp

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
WAYS = ("sequential", "batch_1", "batch_2", "dask_2")


def _write_obj(path: Path, points: np.ndarray, triangles: np.ndarray) -> None:
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in points]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in triangles]
    path.write_text("\n".join(lines) + "\n")


def make_targets(folder: Path, count: int) -> list[str]:
    """``count`` target OBJs + landmarks in ``folder``: remeshes and their warps."""
    names = []
    for k in range((count + 1) // 2):
        remeshed = remeshed_ict(SKIN // 2, 100 + k)
        mesh = remeshed.remeshed
        for warped in (False, True):
            if len(names) == count:
                break
            name = f"{'warp' if warped else 'remesh'}_{k:02d}"
            points = smooth_warp(mesh.points) if warped else mesh.points
            _write_obj(folder / f"{name}.obj", points, mesh.triangles)
            (folder / f"{name}.landmarks.json").write_text(json.dumps(
                {"version": 1, "points": {f: int(v) for f, v in remeshed.landmarks.items()}}))
            names.append(name)
    return names


def batch_document(folder: Path, out: str, dask: bool = False) -> dict:
    document = {
        "version": 1,
        "source": {"path": str(SAMPLE / "ict_face.glb"),
                   "landmarks": str(SAMPLE / "ict_face.landmarks.json")},
        "parts": [{"name": "eyes", "source": [f"{SKIN}:12549"]}],
        "targets": [{"glob": "targets/*.obj", "landmarks": "targets/{name}.landmarks.json"}],
        "outputs": [{"path": f"{out}/{{name}}/{{name}}.glb"},
                    {"path": f"{out}/{{name}}/{{name}}.usda"}],
    }
    if dask:
        document["executor"] = {"dask": {"workers": 2}}
    return document


def _cli(*args: str, cwd: Path) -> float:
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "fmc_pipeline.cli", *args], cwd=cwd, check=True,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - started


def _item_seconds(folder: Path) -> list[float]:
    return [json.loads(p.read_text())["timings_s"]["total"]
            for p in sorted(folder.rglob("*.report.json"))]


def _outputs(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.suffix in (".glb", ".usda")}


def run_way(way: str, root: Path) -> dict:
    if way == "sequential":
        plan = json.loads((root / "plan" / "plan.json").read_text())
        started = time.perf_counter()
        for item in plan["items"]:
            _cli("run", "-q", item["config"], cwd=root)
        wall = time.perf_counter() - started
        return {"wall_s": wall, "items": _item_seconds(root / "out_sequential")}
    batch = root / f"{way}.yaml"
    workers = ["--workers", way[-1]] if way.startswith("batch") else []
    wall = _cli("batch", str(batch), "--force", "-q", *workers, cwd=root)
    return {"wall_s": wall, "items": _item_seconds(root / f"out_{way}")}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.batch", description=__doc__)
    parser.add_argument("--targets", type=int, default=20)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--ways", default=",".join(WAYS),
                        help="a subset of " + ", ".join(WAYS) + " (batch_1 is the outputs' "
                             "reference, so it always runs)")
    parser.add_argument("--json", type=Path, default=RESULTS / "batch-latest.json")
    args = parser.parse_args(argv)
    ways = tuple(w for w in WAYS if w in {"batch_1", *args.ways.split(",")})
    with tempfile.TemporaryDirectory(prefix="fmc-batch-bench-") as temp:
        root = Path(temp)
        (root / "targets").mkdir()
        names = make_targets(root / "targets", args.targets)
        for way in ways:
            out = "out_sequential" if way == "sequential" else f"out_{way}"
            document = batch_document(root, out, dask=way.startswith("dask"))
            (root / f"{way}.yaml").write_text(yaml.safe_dump(document, sort_keys=False))
        if "sequential" in ways:
            _cli("batch", "plan", str(root / "sequential.yaml"), "-o", str(root / "plan"),
                 cwd=root)
        runs: dict[str, list[dict]] = {way: [] for way in ways}
        for repeat in range(args.repeat):
            order = ways[repeat % len(ways):] + ways[:repeat % len(ways)]
            for way in order:
                runs[way].append(run_way(way, root))
                sys.stderr.write(f"repeat {repeat + 1}: {way} {runs[way][-1]['wall_s']:.1f} s\n")
        reference = _outputs(root / "out_batch_1")
        identical = {way: _outputs(root / ("out_sequential" if way == "sequential"
                                           else f"out_{way}")) == reference for way in ways}
    record = summarise(runs, len(names), identical)
    record["machine"] = machine()
    record["command"] = "python -m benchmarks.batch " + " ".join(argv or sys.argv[1:])
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(record, indent=2) + "\n")
    sys.stdout.write(table(record) + "\n")
    return 0


def summarise(runs: dict[str, list[dict]], targets: int, identical: dict[str, bool]) -> dict:
    rows = {}
    for way, items in runs.items():
        wall = statistics.median(r["wall_s"] for r in items)
        item = statistics.median(s for r in items for s in r["items"])
        workers = 1 if way in ("sequential", "batch_1") else 2
        rows[way] = {"wall_s": round(wall, 2), "walls_s": [round(r["wall_s"], 2) for r in items],
                     "targets_per_min": round(60 * targets / wall, 2),
                     "median_item_pipeline_s": round(item, 3),
                     "overhead_per_item_s": round(wall * workers / targets - item, 3),
                     "outputs_identical_to_batch_1": identical[way]}
    base = rows["sequential"]["wall_s"] if "sequential" in rows else None
    for row in rows.values():
        row["speedup_vs_sequential"] = round(base / row["wall_s"], 2) if base else None
    if "dask_2" in rows and "batch_2" in rows:
        rows["dask_2"]["vs_batch_2"] = round(rows["dask_2"]["wall_s"] / rows["batch_2"]["wall_s"],
                                             3)
    return {"targets": targets, "repeats": len(next(iter(runs.values()))), "ways": rows}


def machine() -> dict:
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {"python": platform.python_version(), "platform": platform.platform(),
            "cores": os.cpu_count(), "load_average_at_end": load}


def table(record: dict) -> str:
    header = ("| way | wall s (median) | targets/min | speed-up | per-item overhead s | "
              "identical outputs |")
    lines = [header, "|---|---|---|---|---|---|"]
    for way, row in record["ways"].items():
        speedup = row["speedup_vs_sequential"]
        lines.append(f"| {way} | {row['wall_s']:.1f} | {row['targets_per_min']:.1f} | "
                     f"{f'{speedup:.2f}x' if speedup else '-'} | "
                     f"{row['overhead_per_item_s']:.2f} | "
                     f"{'yes' if row['outputs_identical_to_batch_1'] else 'NO'} |")
    line = f"\n{record['targets']} targets, {record['repeats']} repeats"
    if "vs_batch_2" in record["ways"].get("dask_2", {}):
        line += (f"; Dask wall / local pool wall (2 workers): "
                 f"{record['ways']['dask_2']['vs_batch_2']:.2f}")
    lines.append(line)
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
