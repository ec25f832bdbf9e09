"""A real peer: Blender's Surface Deform modifier, through ``bpy`` in its own venv.

Blender is looked for in ``$FMC_BPY_PYTHON``, else ``<repo>/.venv-bpy/bin/python``; when neither
imports bpy the peer is skipped and the benchmark says so (table and JSON), never silently.

The source is first aligned onto the target by the same landmark similarity as the baselines
(benchmarks/baselines.py): Surface Deform binds by proximity, so a user places the source over
the target before binding. Only the skin takes part; rigid parts get no motion (the scored cases'
reference shapes never move them).
"""

from __future__ import annotations

import os
import signal
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from .baselines import _Aligned
from .cases import ROOT, Case

SCRIPT = Path(__file__).with_name("blender_surface_deform.py")


def blender_python() -> tuple[str | None, str]:
    """(python with bpy, why not): the interpreter to use, or None and the reason."""
    candidates = [os.environ.get("FMC_BPY_PYTHON"), str(ROOT / ".venv-bpy" / "bin" / "python")]
    reasons = []
    for candidate in [c for c in candidates if c]:
        if not Path(candidate).exists():
            reasons.append(f"{candidate}: not found")
            continue
        probe = subprocess.run([candidate, "-c", "import bpy; print(bpy.app.version_string)"],
                               capture_output=True, text=True, timeout=120)
        if probe.returncode == 0:
            return candidate, probe.stdout.strip().splitlines()[-1]
        reasons.append(f"{candidate}: import bpy failed")
    return None, "; ".join(reasons) or "no interpreter with bpy"


def _failure(run: subprocess.CompletedProcess) -> str:
    """Why the Blender process failed, in one line: its exit code (or the signal that killed
    it: a crash leaves no Python traceback) and the last lines of stderr and stdout."""
    code = run.returncode
    if code < 0:
        try:
            what = f"killed by {signal.Signals(-code).name}"
        except ValueError:
            what = f"killed by signal {-code}"
    else:
        what = f"exit code {code}" if code else "exit code 0 but no output file"
    tail = [line for text in (run.stderr, run.stdout)
            for line in (text or "").strip().splitlines()[-2:] if line.strip()]
    return f"Blender run failed ({what})" + (": " + " | ".join(tail) if tail else "")


def _skin(face):
    mask = np.ones(len(face.points), dtype=bool)
    for indices in face.parts.values():
        mask[indices] = False
    triangles = face.triangles[mask[face.triangles].all(axis=1)]
    remap = np.full(len(face.points), -1)
    remap[np.flatnonzero(mask)] = np.arange(mask.sum())
    return np.flatnonzero(mask), remap[triangles]


def surface_deform(cases: list[Case], python: str, repeat: int) -> dict[str, dict]:
    """Run every case in one Blender process. Returns per case name either
    {"deltas": {name: (M, 3)}, "report": {...}, "runs": [...]} or {"error": "..."}."""
    payload, layout = {"cases": np.array([c.name for c in cases])}, {}
    for case in cases:
        aligned = _Aligned(case.source, case.target, case.fit_fdps)
        source_vertices, source_triangles = _skin(case.source)
        target_vertices, target_triangles = _skin(case.target)
        payload[f"{case.name}/source"] = aligned.points[source_vertices]
        payload[f"{case.name}/source_triangles"] = source_triangles
        payload[f"{case.name}/deltas"] = np.stack([aligned.deltas(d)[source_vertices]
                                                   for _, d in case.shapes])
        payload[f"{case.name}/target"] = case.target.points[target_vertices]
        payload[f"{case.name}/target_triangles"] = target_triangles
        layout[case.name] = (target_vertices, len(aligned.fdps))
    with tempfile.TemporaryDirectory() as folder:
        source_file, out_file = Path(folder) / "in.npz", Path(folder) / "out.npz"
        np.savez(source_file, **payload)
        run = subprocess.run([python, str(SCRIPT), str(source_file), str(out_file), str(repeat)],
                             capture_output=True, text=True, timeout=1800,
                             stdin=subprocess.DEVNULL)
        if run.returncode != 0 or not out_file.exists():
            return {c.name: {"error": _failure(run)} for c in cases}
        result = np.load(out_file)
        version = str(result["blender_version"])
        out = {}
        for case in cases:
            error = str(result[f"{case.name}/error"])
            if error:
                out[case.name] = {"error": error}
                continue
            target_vertices, correspondences = layout[case.name]
            stacked = result[f"{case.name}/deltas"]
            deltas = {}
            for k, (name, _) in enumerate(case.shapes):
                full = np.zeros_like(case.target.points)
                full[target_vertices] = stacked[k]
                deltas[name] = full
            binds = result[f"{case.name}/bind_s"].tolist()
            evaluations = result[f"{case.name}/evaluate_s"].tolist()
            peaks = result[f"{case.name}/peak_bytes"].tolist()
            memory = (str(result[f"{case.name}/memory_method"])
                      if f"{case.name}/memory_method" in result else "")
            out[case.name] = {
                "deltas": deltas, "version": version, "memory_method": memory,
                "runs": [{"fit": b, "clone": e, "total": b + e, "peak_bytes": p,
                          "per_shape": e / max(len(case.shapes), 1)}
                         for b, e, p in zip(binds, evaluations, peaks)],
                "report": {"moving_vertices": None, "correspondences": correspondences,
                           "iterations": 0},
            }
        return out
