"""A production-size rig: up to 700 shapes onto a 50,000-vertex target, whole processes timed.

    python -m benchmarks.many_shapes [--counts 53,175,350,700] [--vertices 50000] [--json PATH]

The source is the shipped ICT face whose 53 shapes are mixed into more (shape j is a seeded
random combination of three of the 53, so every shape moves a different set of vertices by a
different amount); the target is the ICT skin remeshed to ``--vertices`` vertices. For each
shape count, one ``fmc-pipeline run`` writes a .glb and a .usdc; reported: wall seconds, CPU seconds
(user + system) and the process's peak resident memory (benchmarks/child.py: the run alone),
and the output sizes.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from fmc_pipeline.io import read_face, write_face
from fmc_pipeline.model import BlendShape

from .batch import RESULTS, _write_obj, machine
from .cases import SAMPLE, SKIN, remeshed_ict
from .child import measured


def mixed_source(path: Path, count: int, seed: int = 7) -> list[str]:
    """The ICT sample with ``count`` shapes (the 53, then seeded mixes of three), as a GLB."""
    asset = read_face(SAMPLE / "ict_face.glb")
    base = list(asset.blendshapes)
    rng = np.random.default_rng(seed)
    shapes = list(base)
    while len(shapes) < count:
        picked = rng.choice(len(base), size=3, replace=False)
        weights = rng.uniform(0.2, 1.0, size=3)
        deltas = sum(w * base[k].deltas for w, k in zip(weights, picked))
        shapes.append(BlendShape(f"mix_{len(shapes):04d}", deltas.astype(np.float64)))
    write_face(path, replace(asset, blendshapes=tuple(shapes[:count])))
    return [s.name for s in shapes[:count]]


def timed_run(config: Path) -> dict:
    # CPU seconds too: on a shared machine the wall time is inflated by the others' load
    usage = measured([sys.executable, "-m", "fmc_pipeline.cli", "run", "-q", str(config)],
                     config.parent)
    return {"wall_s": round(usage["wall_s"], 2), "cpu_s": round(usage["cpu_s"], 2),
            "peak_rss_mb": round(usage["peak_rss_mb"], 1)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.many_shapes",
                                     description=__doc__)
    parser.add_argument("--counts", default="53,175,350,700")
    parser.add_argument("--vertices", type=int, default=50000)
    parser.add_argument("--json", type=Path, default=RESULTS / "many-shapes-latest.json")
    args = parser.parse_args(argv)
    counts = [int(c) for c in args.counts.split(",")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="fmc-many-shapes-") as temp:
        root = Path(temp)
        names = mixed_source(root / "source.glb", max(counts))
        target = remeshed_ict(args.vertices, 31)
        _write_obj(root / "target.obj", target.remeshed.points, target.remeshed.triangles)
        (root / "target.landmarks.json").write_text(json.dumps(
            {"version": 1, "points": {f: int(v) for f, v in target.landmarks.items()}}))
        for count in counts:
            config = {"version": 1,
                      "source": {"path": "source.glb",
                                 "landmarks": str(SAMPLE / "ict_face.landmarks.json"),
                                 "include": names[:count]},
                      "target": {"path": "target.obj", "landmarks": "target.landmarks.json"},
                      "parts": [{"name": "eyes", "source": [f"{SKIN}:12549"]}],
                      "outputs": [{"path": f"out/{count}.glb"}, {"path": f"out/{count}.usdc"}]}
            path = root / f"run_{count}.yaml"
            path.write_text(yaml.safe_dump(config, sort_keys=False))
            row = {"shapes": count, "target_vertices": len(target.remeshed.points),
                   **timed_run(path)}
            report = json.loads((root / "out" / f"{count}.report.json").read_text())
            row["timings_s"] = {k: round(v, 2) for k, v in report["timings_s"].items()}
            row["output_mb"] = {s: round((root / "out" / f"{count}.{s}").stat().st_size / 2**20, 1)
                                for s in ("glb", "usdc")}
            rows.append(row)
            sys.stderr.write(f"{count} shapes: {row['wall_s']} s, {row['peak_rss_mb']} MiB\n")
    record = {"rows": rows, "machine": machine(),
              "command": "python -m benchmarks.many_shapes " + " ".join(argv or sys.argv[1:])}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(record, indent=2) + "\n")
    sys.stdout.write("| shapes | target vertices | wall s | CPU s | peak MiB | clone s | write s | "
                     "glb MiB | usdc MiB |\n|---|---|---|---|---|---|---|---|---|\n")
    for row in rows:
        t = row["timings_s"]
        sys.stdout.write(f"| {row['shapes']} | {row['target_vertices']:,} | {row['wall_s']} | "
                         f"{row['cpu_s']} | {row['peak_rss_mb']} | {t.get('clone')} | "
                         f"{t.get('write')} | "
                         f"{row['output_mb']['glb']} | {row['output_mb']['usdc']} |\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
