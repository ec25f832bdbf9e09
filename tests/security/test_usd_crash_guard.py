"""A layer that makes usd-core abort (a C++ fatal error, found by the fuzzer: a crate that
passes the pre-scan and kills the process in GetCompositionAssetDependencies) is refused in
one line, exit 2, nothing written, and usd-core's crash report removed."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fmc_pipeline.io import usd_probe

CRASH = Path(__file__).parent / "corpus" / "usd" / "c9aad9b4c6f301d1"


def _run(*args: str, cwd: Path, tmpdir: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "TMPDIR": str(tmpdir)}
    script = Path(sys.executable).with_name("fmc-pipeline")
    return subprocess.run([str(script), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300)


def test_the_input_still_aborts_usd_core_without_the_guard(tmp_path):
    """Keeps the test honest: the file really kills a plain usd-core process."""
    shutil.copytree(CRASH, tmp_path / "case")
    code = ("from pxr import Sdf; "
            f"Sdf.Layer.FindOrOpen({str(tmp_path / 'case' / 'asset.usdc')!r})"
            ".GetCompositionAssetDependencies()")
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          timeout=120)
    assert done.returncode < 0 or done.returncode == 134, done.stderr
    assert "FATAL ERROR" in done.stderr


@pytest.mark.parametrize("command", ["inspect", "run"])
def test_a_file_that_aborts_usd_core_is_refused_in_one_line(tmp_path, command):
    case = tmp_path / "case"
    shutil.copytree(CRASH, case)
    reports = tmp_path / "reports"
    reports.mkdir()
    if command == "inspect":
        args = ("inspect", "case/asset.usdc")
    else:
        sample = Path(__file__).resolve().parents[2] / "configs" / "sample"
        for name in ("ict_face.glb", "ict_face.landmarks.json"):
            shutil.copy(sample / name, tmp_path / name)
        (tmp_path / "run.yaml").write_text(
            "version: 1\n"
            "source: {path: ict_face.glb, landmarks: ict_face.landmarks.json}\n"
            "target: {path: case/asset.usdc}\n"
            "outputs: [{path: out/face.glb}]\n"
            "report: out/face.report.json\n")
        args = ("run", "run.yaml")
    before = sorted(p.name for p in tmp_path.rglob("*"))
    done = _run(*args, cwd=tmp_path, tmpdir=reports)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    if command == "inspect":
        assert "usd-core crashed reading this file (SIGABRT)" in lines[0]
    assert "FATAL" not in done.stderr + done.stdout
    assert list(reports.iterdir()) == []  # usd-core's st_<program>.<pid> crash report removed
    assert sorted(p.name for p in tmp_path.rglob("*")) == before


def test_the_guard_passes_a_good_read_and_reports_a_signal(tmp_path):
    usd_probe.guarded(lambda: None, "good.usda")  # a child that finishes is no verdict
    usd_probe.guarded(lambda: 1 / 0, "raises.usda")  # a Python error is left to the real read
    with pytest.raises(Exception, match=r"bad\.usda: usd-core crashed.*SIGSEGV"):
        usd_probe.guarded(lambda: os.kill(os.getpid(), 11), "bad.usda")


def test_raw_writes_to_descriptor_2_while_usd_reads_never_reach_the_terminal():
    """usd-core prints some messages (``failed call to posix_madvise``) straight to fd 2; while
    it reads, fd 2 is a scratch file, and afterwards the real stderr is back."""
    code = ("import os\n"
            "from fmc_pipeline.io import usd_read\n"
            "with usd_read._usd_warnings_held():\n"
            "    os.write(2, b'failed call to posix_madvise\\n')\n"
            "    with usd_read._usd_warnings_held():\n"
            "        os.write(2, b'nested\\n')\n"
            "    os.write(2, b'still held\\n')\n"
            "os.write(2, b'error: the one line\\n')\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stderr == "error: the one line\n"


def _children() -> list[int]:
    """Processes whose parent is this one (from /proc/<pid>/stat's ppid field)."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_bytes()
            except OSError:
                continue
            if int(stat.rsplit(b")", 1)[1].split()[1]) == os.getpid():
                found.append(int(entry))
    return found


def test_a_child_stuck_on_a_lock_held_at_fork_gives_no_verdict_and_is_reaped():
    """Forking beside other threads can leave the child waiting on a lock one of them held
    (seen in the fuzz run): the probe kills it after a second without CPU progress and lets the
    parent read, instead of waiting out the timeout."""
    import threading
    import time

    lock, holding = threading.Lock(), threading.Event()

    def hold():
        with lock:
            holding.set()
            time.sleep(20)

    threading.Thread(target=hold, daemon=True).start()
    holding.wait()
    before = set(_children())  # other tests' processes, if any are still about
    started = time.monotonic()
    usd_probe.guarded(lambda: lock.acquire(), "stuck.usda")  # no exception: no verdict
    assert time.monotonic() - started < usd_probe.PROBE_TIMEOUT_S / 2
    assert set(_children()) <= before  # the stuck child was killed and reaped, not left behind
    busy = usd_probe._cpu_ticks(os.getpid())
    assert busy is not None and busy >= 0
