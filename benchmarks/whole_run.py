"""A whole ``fmc-pipeline run`` against Blender's Surface Deform doing the same job in one process.

    python -m benchmarks.whole_run [--cases remesh_50,remesh_200,warp] [--repeat 5] [--json PATH]

Per case, two processes timed from start to exit (benchmarks/child.py: wall and CPU seconds, peak
memory):

* ``fmc``: ``fmc-pipeline run -q`` on a config cloning the shipped ICT GLB's 53 shapes onto the
  target (an OBJ and its landmarks file), writing a .glb and a .usdc;
* ``blender``: benchmarks/blender_whole_run.py in the bpy venv (``.venv-bpy`` or
  ``$FMC_BPY_PYTHON``): import the GLB and the OBJ, bind Surface Deform, evaluate the 53 shapes,
  export a GLB.

The two alternate within each repeat (fmc first on even repeats, Blender first on odd ones), so
load from others on a shared machine falls on both alike; reported are medians and the ratio
fmc / Blender of the medians (below 1.0: the pipeline is faster), for wall and for CPU time. CPU
time is the steadier measure on a loaded machine; wall time is what a user waits on an idle one.

The package is byte-compiled first, as a wheel install leaves it. Cases: the suite's
``remesh_50`` and ``remesh_200`` (ICT's skin remeshed, seeds 1 and 2) and
``warp`` (the whole ICT face under the suite's smooth warp; its eyeballs are a rigid part): they
lie where the source does, so Blender needs no alignment.
"""

from __future__ import annotations

import argparse
import compileall
import json
import statistics
import sys
import tempfile
from pathlib import Path

import yaml

from .batch import RESULTS, ROOT, _write_obj, machine
from .cases import SAMPLE, SKIN, ict, remeshed_ict, smooth_warp
from .child import measured
from .peers import blender_python

SCRIPT = Path(__file__).with_name("blender_whole_run.py")
CASES = ("remesh_50", "remesh_200", "warp")


def write_case(folder: Path, name: str) -> Path:
    """The target OBJ + landmarks and the run config of one case; returns the config."""
    parts = [{"name": "eyes", "source": [f"{SKIN}:12549"]}]
    if name == "warp":  # the whole face, eyeballs too (they hold the pupils' feature points)
        data = ict()
        points, triangles, landmarks = smooth_warp(data.points), data.triangles, data.landmarks
        parts[0]["target"] = [f"{SKIN}:12549"]
    else:
        remeshed = remeshed_ict(SKIN // 2 if name == "remesh_50" else 2 * SKIN,
                                1 if name == "remesh_50" else 2)
        points, triangles = remeshed.remeshed.points, remeshed.remeshed.triangles
        landmarks = remeshed.landmarks
    _write_obj(folder / f"{name}.obj", points, triangles)
    (folder / f"{name}.landmarks.json").write_text(json.dumps(
        {"version": 1, "points": {f: int(v) for f, v in landmarks.items()}}))
    config = {"version": 1,
              "source": {"path": str(SAMPLE / "ict_face.glb"),
                         "landmarks": str(SAMPLE / "ict_face.landmarks.json")},
              "target": {"path": f"{name}.obj", "landmarks": f"{name}.landmarks.json"},
              "parts": parts,
              "outputs": [{"path": f"out/{name}.glb"}, {"path": f"out/{name}.usdc"}]}
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(config, sort_keys=False))
    return path


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.whole_run", description=__doc__)
    parser.add_argument("--cases", default=",".join(CASES))
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--json", type=Path, default=RESULTS / "whole-run-latest.json")
    args = parser.parse_args(argv)
    python, version = blender_python()
    if python is None:
        sys.stderr.write(f"error: no Python with bpy ({version})\n")
        return 2
    # As a wheel install has it: the package byte-compiled (an editable install under
    # PYTHONDONTWRITEBYTECODE, as here, would compile ~40 modules anew in every run).
    compileall.compile_dir(str(ROOT / "fmc_pipeline"), quiet=1)
    cases = args.cases.split(",")
    runs: dict[str, dict[str, list[dict]]] = {c: {"fmc": [], "blender": []} for c in cases}
    with tempfile.TemporaryDirectory(prefix="fmc-whole-run-") as temp:
        root = Path(temp)
        configs = {c: write_case(root, c) for c in cases}
        for k in range(args.repeat):
            for case in cases:
                ways = {"fmc": [sys.executable, "-m", "fmc_pipeline.cli", "run", "-q",
                                str(configs[case])],
                        "blender": [python, str(SCRIPT), str(SAMPLE / "ict_face.glb"),
                                    f"{case}.obj", f"out/{case}.blender.glb"]}
                (root / "out").mkdir(exist_ok=True)
                for way in (("fmc", "blender") if k % 2 == 0 else ("blender", "fmc")):
                    runs[case][way].append(measured(ways[way], root))
                sys.stderr.write(f"repeat {k + 1}/{args.repeat} {case}: " + ", ".join(
                    f"{w} {runs[case][w][-1]['wall_s']:.1f} s" for w in ("fmc", "blender"))
                    + "\n")
    rows = []
    for case in cases:
        row = {"case": case}
        for way in ("fmc", "blender"):
            for key in ("wall_s", "cpu_s", "peak_rss_mb"):
                row[f"{way}_{key}"] = round(statistics.median(r[key] for r in runs[case][way]), 2)
        row["ratio_wall"] = round(row["fmc_wall_s"] / row["blender_wall_s"], 3)
        row["ratio_cpu"] = round(row["fmc_cpu_s"] / row["blender_cpu_s"], 3)
        rows.append(row)
    record = {"rows": rows, "runs": runs, "repeat": args.repeat, "blender": version,
              "machine": machine(),
              "command": "python -m benchmarks.whole_run " + " ".join(argv or sys.argv[1:])}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(record, indent=2) + "\n")
    sys.stdout.write("| case | fmc wall s | Blender wall s | wall ratio | fmc CPU s | "
                     "Blender CPU s | CPU ratio | fmc MiB | Blender MiB |\n" + "|---" * 9 + "|\n")
    for r in rows:
        sys.stdout.write(f"| {r['case']} | {r['fmc_wall_s']} | {r['blender_wall_s']} | "
                         f"{r['ratio_wall']} | {r['fmc_cpu_s']} | {r['blender_cpu_s']} | "
                         f"{r['ratio_cpu']} | {r['fmc_peak_rss_mb']} | "
                         f"{r['blender_peak_rss_mb']} |\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
