"""SIGKILL at real moments of real runs (issue 10, family 7): whatever a kill leaves, the next
run's roll-forward leaves the outputs of ONE run (never some of each), and no staging.

Run A writes face.glb, face.usda and the report with the shape ``jaw``; run B, the same with
the shape named ``mouth``; each file says which run wrote it. B runs as a child process and is
killed (SIGKILL) when its staging appears, when its commit journal appears, or after a delay;
then a third run whose report shares the folder (its outputs go elsewhere) rolls forward what
B left, and the folder is checked.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from fmc_pipeline.cli import main
from fmc_pipeline.io import read_face

OUTPUTS = [{"path": "out/face.glb"}, {"path": "out/face.usda"}]


def _run_names(out: Path) -> set[str]:
    """Which shape names the three outputs hold: one name when they come from one run."""
    names = {read_face(out / "face.glb").blendshapes[0].name,
             read_face(out / "face.usda").blendshapes[0].name}
    names.update(json.loads((out / "face.report.json").read_text())["blendshapes"])
    return names


def _kill_when(process: subprocess.Popen, out: Path, moment) -> str:
    """SIGKILL ``process`` at ``moment`` ("staging", "journal" or seconds); says what was seen."""
    deadline = time.monotonic() + 120
    while process.poll() is None and time.monotonic() < deadline:
        entries = [e.name for e in os.scandir(out)] if out.is_dir() else []
        seen = ("journal" if any(e.startswith(".fmc-commit-") for e in entries) else
                "staging" if any(e.startswith(".fmc-staging-") for e in entries) else None)
        if isinstance(moment, float):
            if time.monotonic() - process.started >= moment:
                seen = seen or "running"
                break
        elif seen == moment or (moment == "staging" and seen == "journal"):
            break
        time.sleep(0.0005)
    if process.poll() is not None:
        return "finished"
    process.send_signal(signal.SIGKILL)
    process.wait()
    return seen or "running"


def test_a_sigkill_at_any_moment_leaves_the_outputs_of_one_run(workspace):
    source = workspace.obj_source()
    run_a = workspace.small_config("a.yaml", outputs=OUTPUTS)
    run_b = workspace.small_config(
        "b.yaml", source={**source, "blendshapes": {"mouth": source["blendshapes"]["jaw"]}},
        outputs=OUTPUTS)
    after = workspace.small_config("c.yaml", outputs=[{"path": "other/face.glb"}],
                                   report="out/next.report.json")
    out = workspace.path("out")
    assert main(["run", run_a, "-q"]) == 0
    assert _run_names(out) == {"jaw"}
    seen = []
    for moment in ("staging", "journal", "staging", "journal", 0.5):
        config = run_b if _run_names(out) == {"jaw"} else run_a  # always the other run
        process = subprocess.Popen([sys.executable, "-m", "fmc_pipeline.cli", "run", config,
                                    "-q"], cwd=workspace.root, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL)
        process.started = time.monotonic()
        seen.append(_kill_when(process, out, moment))
        assert main(["run", after, "-q"]) == 0  # its roll-forward finishes what the kill left
        assert len(_run_names(out)) == 1, (moment, seen[-1], _run_names(out))
        left = [p.name for p in out.iterdir() if p.name.startswith((".fmc-staging-",
                                                                     ".fmc-commit-"))]
        assert left == [], (moment, seen[-1], left)
    assert "staging" in seen or "journal" in seen, seen  # at least one kill hit the writing
