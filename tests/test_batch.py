"""``fmc-pipeline batch``: real worker processes, a real Dask LocalCluster, real files.

The sample's ICT face (53 shapes, cut to a few here for time) is cloned onto three MediaPipe
heads (the face itself, a scaled copy, a moved copy) and one broken item whose landmarks belong
to the other face. Every run is the real CLI in a subprocess.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from fmc_pipeline.batch.manifest import ManifestWriter, read_manifest
from fmc_pipeline.cli import main
from fmc_pipeline.landmarks import load_landmarks

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "configs" / "sample"
SHAPES = ["jawOpen", "mouthSmile_L", "eyeBlink_L", "browInnerUp_R"]


def cli(*args: str, cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "fmc_pipeline.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def _head(path: Path, scale: float, shift: float) -> None:
    """The MediaPipe face scaled and moved (its landmarks stay valid: same vertex order)."""
    lines = []
    for line in (SAMPLE / "mediapipe_face.obj").read_text().splitlines():
        if line.startswith("v "):
            x, y, z = (float(v) for v in line.split()[1:4])
            line = f"v {x * scale + shift:.6f} {y * scale:.6f} {z * scale:.6f}"
        lines.append(line)
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def farm(tmp_path: Path) -> Path:
    root = tmp_path / "farm"
    (root / "in").mkdir(parents=True)
    (root / "heads").mkdir()
    for name in ("ict_face.glb", "ict_face.landmarks.json"):
        (root / "in" / name).write_bytes((SAMPLE / name).read_bytes())
    landmarks = (SAMPLE / "mediapipe_face.landmarks.json").read_text()
    for name, scale, shift in (("ann", 1.0, 0.0), ("bob", 1.15, 0.0), ("cid", 0.9, 3.0)):
        _head(root / "heads" / f"{name}.obj", scale, shift)
        (root / "heads" / f"{name}.landmarks.json").write_text(landmarks)
    return root


def batch_file(root: Path, name: str = "batch.yaml", out: str = "out", broken: bool = True,
               shapes: list[str] | None = SHAPES, **extra) -> Path:
    source = {"path": "in/ict_face.glb", "landmarks": "in/ict_face.landmarks.json"}
    if shapes:
        source["include"] = shapes
    targets = [{"glob": "heads/*.obj", "landmarks": "heads/{name}.landmarks.json"}]
    if broken:  # the source's landmarks on a 468-vertex target: indices out of range
        targets.append({"path": "heads/ann.obj", "name": "broken",
                        "landmarks": "in/ict_face.landmarks.json"})
    document = {"version": 1, "source": source,
                "parts": [{"name": "eyes", "source": ["9409:12549"]}], "targets": targets,
                "outputs": [{"path": f"{out}/{{name}}/{{name}}.glb"},
                            {"path": f"{out}/{{name}}/{{name}}.usda"}], **extra}
    path = root / name
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


def outputs(root: Path, out: str) -> dict[str, bytes]:
    """Every mesh file of a batch, by its path below the output folder."""
    folder = root / out
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.suffix in (".glb", ".usda")}


def manifest_lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# --------------------------------------------------------------------- executors and manifest

def test_local_dask_workers_start_without_malloc_trim_and_the_cluster_polls_less():
    """Dask's nanny starts workers with MALLOC_TRIM_THRESHOLD_ set, which turns off glibc's
    adaptive mmap threshold (a clone ran 1.45x slower there); the LocalCluster of a batch
    starts its workers without it, keeps Dask's one BLAS thread, polls less (QUIET_LOCAL_CLUSTER)
    and puts the settings back."""
    import functools

    import dask

    from fmc_pipeline.batch.executors import NANNY_TRIM, QUIET_LOCAL_CLUSTER, DaskExecutor

    executor = DaskExecutor(workers=1)  # imports distributed, which adds its config
    before = dask.config.get(NANNY_TRIM)
    tick = "distributed.admin.tick.interval"
    tick_before = dask.config.get(tick)
    try:
        client = executor._connect()
        trim = client.run(functools.partial(os.getenv, "MALLOC_TRIM_THRESHOLD_"))
        blas = client.run(functools.partial(os.getenv, "OPENBLAS_NUM_THREADS"))
        worker_tick = client.run(functools.partial(dask.config.get, tick))
        profiling = client.run(lambda dask_worker: "profile" in dask_worker.periodic_callbacks)
        stealing = client.run_on_scheduler(
            lambda dask_scheduler: "stealing" in dask_scheduler.extensions)
    finally:
        executor.stop()
    assert list(trim.values()) == [None] and list(blas.values()) == ["1"]
    assert before is not None and dask.config.get(NANNY_TRIM) == before
    # the quieter polling reaches the workers and the scheduler, and the driver's config is back
    assert list(worker_tick.values()) == [QUIET_LOCAL_CLUSTER[tick]] != [tick_before]
    assert list(profiling.values()) == [False]  # no stack sampling every 10 ms
    assert stealing is False and dask.config.get(tick) == tick_before


def test_a_detected_source_is_written_beside_each_items_report(farm):
    """source landmarks: auto in a batch: one worker detects once and keeps the source, and
    every item still writes the detected points beside its own report and names them there."""
    path = batch_file(farm, "auto.yaml", "outa", broken=False, shapes=["jawOpen"])
    document = yaml.safe_load(path.read_text())
    document["source"]["landmarks"] = "auto"
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    done = cli("batch", str(path), "--workers", "1", "-q", cwd=farm)
    assert done.returncode == 0, done.stderr
    entries = manifest_lines(farm / "outa" / "auto.manifest.jsonl")
    assert len(entries) == 3 and len({e["worker"] for e in entries}) == 1
    written = set()
    for name in ("ann", "bob", "cid"):
        report = json.loads((farm / "outa" / name / f"{name}.report.json").read_text())
        detected = Path(report["landmarks_detected"]["source"])
        assert detected.parent == farm / "outa" / name and detected.is_file(), name
        assert report["smoothing"]["setting"] == "detected_smoothing"
        written.add(detected.read_text())
    assert len(written) == 1  # the same detection, written three times


def test_one_worker_clones_a_typed_source_onto_typed_and_detected_targets_as_alone(farm):
    """cloning.detect_both in a batch: after a typed target, the worker detects its typed
    source once for the detected targets (the source's cached contours are per set of points,
    so none of the typed target's are reused), and each item writes the points it fitted
    beside its own report: each item's files are those of a batch of it alone."""
    def batch(name: str, out: str, targets: list[str]) -> Path:
        path = batch_file(farm, name, out, broken=False, shapes=["jawOpen"])
        document = yaml.safe_load(path.read_text())
        document["targets"] = [
            {"path": f"heads/{t}.obj", "name": t,
             "landmarks": f"heads/{t}.landmarks.json" if t == "ann" else "auto"}
            for t in targets]
        path.write_text(yaml.safe_dump(document, sort_keys=False))
        done = cli("batch", str(path), "--workers", "1", "-q", cwd=farm)
        assert done.returncode == 0, done.stderr
        return farm / out

    together = outputs(farm, batch("all.yaml", "all", ["ann", "bob", "cid"]).name)
    for name in ("bob", "cid"):
        alone = outputs(farm, batch(f"{name}.yaml", f"only_{name}", [name]).name)
        assert alone and alone == {k: v for k, v in together.items()
                                   if k.startswith(f"{name}/")}, name
    reports = {name: json.loads((farm / "all" / name / f"{name}.report.json").read_text())
               for name in ("ann", "bob", "cid")}
    entries = {e["target"]: e for e in manifest_lines(farm / "all" / "all.manifest.jsonl")}
    fitted = set()
    for name in ("bob", "cid"):
        matched = farm / "all" / name / f"{name}.source.matched.landmarks.json"
        assert reports[name]["landmarks_matched"] == {"source": str(matched)}
        assert str(matched) in entries[name]["outputs"]  # hashed for resume
        fitted.add(json.dumps(load_landmarks(matched).points))
    assert len(fitted) == 1  # one detection of the source
    assert reports["ann"]["landmarks_matched"] == {}
    assert reports["ann"]["smoothing"]["setting"] == "smoothing"


def test_an_item_made_without_a_usable_mediapipe_is_redone_once_it_is_usable(farm):
    """A detected target with a typed source on a worker whose MediaPipe cannot run (another
    release, without Face Mesh: a module ahead on PYTHONPATH, which the pool's workers inherit)
    falls back to the typed source points and says so in its report and manifest entry; a
    re-run redoes it, and where MediaPipe runs it is fitted to the source's detection."""
    path = batch_file(farm, "fallback.yaml", "outf", broken=False, shapes=["jawOpen"])
    document = yaml.safe_load(path.read_text())
    detected = json.loads((farm / "heads" / "ann.landmarks.json").read_text())
    detected["detected_by"] = "another detector"
    (farm / "heads" / "ann.detected.json").write_text(json.dumps(detected))
    document["targets"] = [{"path": "heads/ann.obj", "name": "ann",
                            "landmarks": "heads/ann.detected.json"},
                           {"path": "heads/bob.obj", "name": "bob",
                            "landmarks": "heads/bob.landmarks.json"}]
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    stub = farm / "stub" / "mediapipe"
    stub.mkdir(parents=True)
    (stub / "__init__.py").write_text("__version__ = '0.99'\n")
    manifest = farm / "outf" / "fallback.manifest.jsonl"
    without = subprocess.run(
        [sys.executable, "-m", "fmc_pipeline.cli", "batch", str(path), "--workers", "1",
         "--log-json"],
        cwd=farm, capture_output=True, text=True, timeout=300,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(
            [str(farm / "stub"), os.environ.get("PYTHONPATH", "")])})
    assert without.returncode == 0, without.stderr
    events = {e["target"]: e for e in map(json.loads, without.stdout.splitlines())
              if e["event"] == "item"}
    assert "Face Mesh" in events["ann"]["detector_unavailable"]  # the farm's log says why
    assert "detector_unavailable" not in events["bob"]
    report = json.loads((farm / "outf" / "ann" / "ann.report.json").read_text())
    assert report["landmarks_matched"] == {} and "Face Mesh" in report["detector_unavailable"]
    entries = {e["target"]: e for e in manifest_lines(manifest)}
    assert entries["ann"]["status"] == "done" and entries["ann"]["detector_unavailable"]
    assert "detector_unavailable" not in entries["bob"]  # a typed target detects nothing
    fallen_back = (farm / "outf" / "ann" / "ann.glb").read_bytes()

    again = cli("batch", str(path), "--workers", "1", cwd=farm)
    assert again.returncode == 0, again.stderr
    assert "1 done, 1 up to date, 0 failed" in again.stdout  # ann redone, bob kept
    report = json.loads((farm / "outf" / "ann" / "ann.report.json").read_text())
    matched = farm / "outf" / "ann" / "ann.source.matched.landmarks.json"
    assert report["landmarks_matched"] == {"source": str(matched)}
    assert "detector_unavailable" not in report
    assert (farm / "outf" / "ann" / "ann.glb").read_bytes() != fallen_back
    assert "0 done, 2 up to date" in cli("batch", str(path), cwd=farm).stdout


def test_two_detected_targets_never_share_a_landmarks_file(farm):
    """Reports in one folder and two meshes of one file name, both landmarks: auto: the second's
    detected points would replace the first's. Refused before anything runs, in one line."""
    for name in ("x", "y"):
        (farm / "heads" / name).mkdir()
        (farm / "heads" / name / "face.obj").write_bytes((farm / "heads" / "ann.obj").read_bytes())
    path = batch_file(farm, "shared.yaml", "outs", broken=False, shapes=["jawOpen"],
                      report="outs/{name}.report.json")
    document = yaml.safe_load(path.read_text())
    document["targets"] = [{"glob": "heads/*.obj", "landmarks": "heads/{name}.landmarks.json"},
                           *({"path": f"heads/{n}/face.obj", "name": n, "landmarks": "auto"}
                             for n in ("x", "y"))]
    document["outputs"] = [{"path": "outs/{name}.glb"}]
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    done = cli("batch", str(path), "--workers", "1", "-q", cwd=farm)
    assert done.returncode == 2
    # the entry's index in targets (the glob's three heads come first)
    assert done.stderr.count("\n") == 1 and "targets[2].landmarks" in done.stderr
    assert "'x' and 'y' would both write their detected points" in done.stderr
    assert not (farm / "outs").exists()


def test_the_batch_driver_does_not_import_the_pipeline():
    """Workers import the pipeline; the driver only hashes and hands out payloads, so it must
    not pay for numpy's linear algebra and scipy before any worker starts."""
    heavy = ("scipy", "fmc_pipeline.pipeline", "fmc_pipeline.batch.worker")
    code = ("import sys, fmc_pipeline.cli, fmc_pipeline.batch.command, "
            "fmc_pipeline.batch.executors\n"
            f"print(sorted(m for m in {heavy!r} if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                            check=True)
    assert result.stdout.strip() == "[]"

def test_dask_and_local_pools_make_byte_identical_outputs_and_one_failure_stops_nothing(farm):
    local2 = cli("batch", str(batch_file(farm, "local2.yaml", "out2")), "--workers", "2",
                 cwd=farm)
    local1 = cli("batch", str(batch_file(farm, "local1.yaml", "out1")), "--workers", "1",
                 cwd=farm)
    dask = cli("batch", str(batch_file(farm, "dask.yaml", "outd",
                                       executor={"dask": {"workers": 2}})), cwd=farm)
    for done in (local2, local1, dask):
        assert done.returncode == 1, done.stderr
        assert "3 done, 0 up to date, 1 failed: broken" in done.stderr
        assert "error: broken: " in done.stderr and "outside the target mesh" in done.stderr
    reference = outputs(farm, "out1")
    assert sorted(reference) == [f"{n}/{n}.{s}" for n in ("ann", "bob", "cid")
                                 for s in ("glb", "usda")]
    assert outputs(farm, "out2") == reference
    assert outputs(farm, "outd") == reference
    assert reference["ann/ann.glb"] != reference["bob/bob.glb"]  # the heads differ

    entries = manifest_lines(farm / "outd" / "dask.manifest.jsonl")
    assert sorted((e["target"], e["status"]) for e in entries) == [
        ("ann", "done"), ("bob", "done"), ("broken", "failed"), ("cid", "done")]
    for entry in entries:
        assert entry["tool_version"] and entry["config"]["version"] == 1
        assert entry["seconds"] >= 0
        if entry["status"] == "done":
            assert entry["error"] is None and entry["peak_memory_mb"] > 50
            assert Path(entry["report"]).is_file()
            assert str(farm / "in" / "ict_face.glb") in entry["inputs"]
            name = entry["target"]
            assert set(entry["outputs"]) == {str(farm / "outd" / name / f"{name}.{s}")
                                             for s in ("glb", "usda", "report.json")}
        else:
            assert "\n" not in entry["error"] and entry["outputs"] == {}

    # the batch item is the same job as `fmc-pipeline run` on the config `batch plan` writes
    planned = cli("batch", "plan", str(batch_file(farm, "good.yaml", "outp", broken=False)),
                  "-o", "plan", cwd=farm)
    assert planned.returncode == 0, planned.stderr
    commands = planned.stdout.splitlines()
    assert len(commands) == 3 and all(c.startswith("fmc-pipeline run ") for c in commands)
    listed = json.loads((farm / "plan" / "plan.json").read_text())
    assert [i["name"] for i in listed["items"]] == ["ann", "bob", "cid"]
    (farm / "elsewhere").mkdir()
    ran = cli(*listed["items"][1]["command"][1:], cwd=farm / "elsewhere")  # self-contained
    assert ran.returncode == 0, ran.stderr
    assert (farm / "outp" / "bob" / "bob.glb").read_bytes() == reference["bob/bob.glb"]
    assert (farm / "outp" / "bob" / "bob.usda").read_bytes() == reference["bob/bob.usda"]


def test_a_killed_batch_resumes_where_it_stopped(farm):
    path = batch_file(farm, broken=False, shapes=None)  # all 53 shapes: items take seconds
    manifest = farm / "out" / "batch.manifest.jsonl"
    driver = subprocess.Popen([sys.executable, "-m", "fmc_pipeline.cli", "batch", str(path),
                               "--workers", "1"], cwd=farm, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while not (manifest.exists() and manifest.read_text().count("\n") >= 1):
        assert driver.poll() is None, driver.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    driver.send_signal(signal.SIGTERM)
    _, stderr = driver.communicate(timeout=120)
    assert driver.returncode == 130, stderr
    assert "run the same command again to resume" in stderr
    first = manifest_lines(manifest)
    assert len(first) in (1, 2) and all(e["status"] == "done" for e in first)
    assert not [p for p in farm.rglob(".fmc-staging-*")]  # the killed item cleaned up
    finished = {e["target"] for e in first}
    kept = {n: (farm / "out" / n / f"{n}.glb").stat().st_mtime_ns for n in finished}

    resumed = cli("batch", str(path), cwd=farm)
    assert resumed.returncode == 0, resumed.stderr
    assert f"{3 - len(finished)} done, {len(finished)} up to date, 0 failed" in resumed.stdout
    assert {n: (farm / "out" / n / f"{n}.glb").stat().st_mtime_ns for n in finished} == kept
    assert {e["target"] for e in manifest_lines(manifest)} == {"ann", "bob", "cid"}

    # nothing changed: nothing runs; a changed input or a damaged output reruns its item only
    assert "0 done, 3 up to date" in cli("batch", str(path), cwd=farm).stdout
    landmarks = farm / "heads" / "bob.landmarks.json"
    landmarks.write_text(landmarks.read_text() + "\n")
    (farm / "out" / "cid" / "cid.usda").write_text("#usda 1.0\n")
    again = cli("batch", str(path), "--log-json", cwd=farm)
    events = [json.loads(line) for line in again.stdout.splitlines()]
    assert again.returncode == 0 and again.stderr == ""
    assert events[0]["event"] == "batch_start" and events[0]["up_to_date"] == ["ann"]
    assert sorted(e["target"] for e in events if e["event"] == "item") == ["bob", "cid"]
    assert events[-1] == {**events[-1], "event": "batch_done", "done": 2, "failed": []}
    forced = cli("batch", str(path), "--force", "-q", cwd=farm)
    assert forced.returncode == 0 and forced.stdout == ""
    assert len(manifest_lines(manifest)) == len(first) + (3 - len(finished)) + 2 + 3


def test_a_torn_manifest_line_is_ignored_and_ended(tmp_path):
    path = tmp_path / "m.jsonl"
    path.write_text(json.dumps({"target": "a", "status": "done"}) + "\n{\"target\": \"b\", \"sta")
    assert list(read_manifest(path)) == ["a"]
    writer = ManifestWriter(path)
    writer.append({"target": "c", "status": "failed"})
    writer.close()
    assert list(read_manifest(path)) == ["a", "c"]
    assert path.read_text().splitlines()[-1] == json.dumps({"status": "failed", "target": "c"})


# --------------------------------------------------------------------------- the batch file

@pytest.mark.parametrize("change, field, words", [
    ({"targets": []}, "targets", "must not be empty"),
    ({"targets": [{"glob": "nowhere/*.obj"}]}, "targets[0].glob", "no file matches"),
    ({"targets": [{"path": "heads/ann.obj"}, {"path": "heads/ann.obj"}]}, "targets[1]",
     "both named 'ann'"),
    ({"outputs": [{"path": "out/face.glb"}]}, "outputs[0].path", "has no {name}"),
    ({"version": 2}, "version", "unsupported batch version 2"),
    ({"executor": {"dask": {"retries": -1}}}, "executor.dask.retries", "must be >= 0"),
    ({"targets": [{"path": "heads/ann.obj", "glob": "heads/*.obj"}]}, "targets[0]", ""),
])
def test_a_bad_batch_file_is_one_error_line_exit_2_and_nothing_runs(farm, change, field, words,
                                                                    capsys):
    path = batch_file(farm)
    document = yaml.safe_load(path.read_text())
    document.update(change)
    path.write_text(yaml.safe_dump(document))
    for command in (("batch", str(path)), ("validate", str(path))):
        assert main(list(command)) == 2
        stderr = capsys.readouterr().err
        assert stderr.startswith(f"error: {path}: ") and stderr.count("\n") == 1
        assert f": {field}: " in stderr and words in stderr
    assert not (farm / "out").exists()


def test_validate_checks_every_item_and_writes_nothing(farm, capsys):
    assert main(["validate", str(batch_file(farm))]) == 2
    done = capsys.readouterr()
    assert done.out.splitlines() == [f"ok: {n}: target 468 vertices, 4 shapes to clone"
                                     for n in ("ann", "bob", "cid")]
    assert "error: broken: " in done.err and "3 of 4 item(s) ok" in done.err
    assert main(["validate", str(batch_file(farm, broken=False)), "-q"]) == 0
    assert not (farm / "out").exists()


def test_a_missing_target_file_fails_its_item_only(farm):
    path = batch_file(farm, broken=False)
    document = yaml.safe_load(path.read_text())
    document["targets"] = [{"path": "heads/ann.obj", "landmarks": "heads/ann.landmarks.json"},
                           {"path": "heads/gone.obj"}]
    path.write_text(yaml.safe_dump(document))
    done = cli("batch", str(path), "--workers", "1", cwd=farm)
    assert done.returncode == 1
    assert "error: gone: " in done.stderr and "targets[1].path: file not found" in done.stderr
    assert "1 done, 0 up to date, 1 failed: gone" in done.stderr
    assert os.path.isfile(farm / "out" / "ann" / "ann.glb")
    plan = cli("batch", "plan", str(path), "-o", "plan", cwd=farm)  # plan refuses it
    assert plan.returncode == 2 and not (farm / "plan").exists()
    assert plan.stderr == f"error: {path}: targets[1].path: file not found: {farm}/heads/gone.obj\n"


def test_the_readme_batch_file_follows_the_schema():
    from fmc_pipeline.batch.spec import _validator

    text = (REPO / "README.md").read_text()
    block = text.split("## Build farm", 1)[1].split("```yaml\n", 1)[1].split("```", 1)[0]
    document = yaml.safe_load(block)
    assert [e.message for e in _validator().iter_errors(document)] == []
    assert {"glob", "path"} <= {key for t in document["targets"] for key in t}
    broken = {**document, "targets": [{"glob": "x/*.obj", "name": "one"}]}  # glob takes no name
    assert list(_validator().iter_errors(broken))

