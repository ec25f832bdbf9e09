"""Wall time, CPU time and peak memory of one whole command, measured cleanly.

    python benchmarks/child.py COMMAND...   (prints one JSON object; used by measured())

``ru_maxrss`` from ``wait4`` is the child's high-water mark, but Linux carries the mark over
fork and exec: a command started straight from a benchmark process that holds hundreds of MB
(cases, meshes) reports at least that much. So the command is started from this small,
freshly started process (standard library only, a few MB), which waits for it and reports.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path


def measured(command: list[str], cwd: Path) -> dict:
    """Run ``command`` in ``cwd`` (stdout discarded) and return wall_s, cpu_s, peak_rss_mb;
    raises RuntimeError with the end of its stderr when it fails."""
    run = subprocess.run([sys.executable, "-S", str(Path(__file__).resolve()), *command],
                         cwd=cwd, capture_output=True, text=True)
    if run.returncode:
        raise RuntimeError(f"{' '.join(command)} failed: {run.stderr[-2000:]}")
    return json.loads(run.stdout.strip().splitlines()[-1])


def main(command: list[str]) -> int:
    started = time.perf_counter()
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(child.pid, 0)
    wall = time.perf_counter() - started
    code = os.waitstatus_to_exitcode(status)
    if code:
        sys.stderr.write(f"exit {code}\n")
        return 1
    sys.stdout.write(json.dumps({"wall_s": wall, "cpu_s": usage.ru_utime + usage.ru_stime,
                                 "peak_rss_mb": usage.ru_maxrss / 1024}) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
