"""Shared fixtures: the shared data folder, the glTF validator, and throw-away workspaces built
from the shipped sample (configs/sample) for tests that run the real CLI."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
SAMPLE = REPO / "configs" / "sample"

# Helper modules beside the tests (gltf_validator) import as top-level modules.
if str(TESTS) not in sys.path:
    sys.path.insert(0, str(TESTS))

from gltf_validator import gltf_validator, three_loader  # noqa: E402,F401  (fixtures)


def shared_data_folder(folder: Path) -> Path:
    """``folder`` if it exists; otherwise the test FAILS: data that silently is not there would
    turn every test that needs it into a skip nobody reads."""
    if not folder.is_dir():
        pytest.fail(f"shared data folder {folder} is missing: the tests need the checkout's "
                    f"sibling folder shared/data (../shared/data from the repository)")
    return folder


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``<repo>/../shared/data``: reference data shared between projects."""
    return shared_data_folder(Path(__file__).resolve().parents[1].parent / "shared" / "data")


# ---------------------------------------------------------------------------- workspaces

SAMPLE_FILES = ("ict_face.glb", "ict_face.landmarks.json", "mediapipe_face.obj",
                "mediapipe_face.landmarks.json")


@dataclass
class Workspace:
    """A folder with copies of the sample under ``in/`` and configs written by :meth:`config`.

    The default config is configs/example.yaml's job (ICT GLB -> MediaPipe OBJ) writing
    ``out/face.glb`` and ``out/face.report.json``.
    """

    root: Path

    def __post_init__(self):
        (self.root / "in").mkdir(parents=True)
        for name in SAMPLE_FILES:  # copyfile: the sample's read-only modes would stop edits
            shutil.copyfile(SAMPLE / name, self.root / "in" / name)

    def path(self, relative: str) -> Path:
        return self.root / relative

    def config(self, name: str = "config.yaml", **sections) -> str:
        """Write a config (the default job, top-level ``sections`` replaced; None drops one)."""
        document = {
            "version": 1,
            "source": {"path": "in/ict_face.glb", "landmarks": "in/ict_face.landmarks.json"},
            "target": {"path": "in/mediapipe_face.obj",
                       "landmarks": "in/mediapipe_face.landmarks.json"},
            "parts": [{"name": "eyes", "source": ["9409:12549"]}],
            "outputs": [{"path": "out/face.glb"}],
        }
        document.update(sections)
        document = {k: v for k, v in document.items() if v is not None}
        path = self.root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(yaml.safe_dump(document, sort_keys=False), encoding="utf-8")
        return str(path)

    def edit_landmarks(self, name: str, edit: Callable[[dict], None]) -> None:
        """``edit`` the ``points`` of in/<name>.landmarks.json in place."""
        path = self.path(f"in/{name}.landmarks.json")
        document = json.loads(path.read_text())
        edit(document["points"])
        path.write_text(json.dumps(document, indent=2))

    def edit_obj(self, name: str, edit: Callable[[list[str]], None]) -> None:
        """``edit`` the lines of in/<name> in place."""
        path = self.path(f"in/{name}")
        lines = path.read_text().splitlines()
        edit(lines)
        path.write_text("\n".join(lines) + "\n")

    def obj_source(self, vertex_count: int | None = None) -> dict:
        """A small OBJ source: the MediaPipe face with one OBJ shape ``jaw`` (its lips moved
        down), optionally cut to ``vertex_count`` vertices; returns the config's ``source``."""
        lines = self.path("in/mediapipe_face.obj").read_text().splitlines()
        shape = []
        for k, line in enumerate(line for line in lines if line.startswith("v ")):
            x, y, z = map(float, line.split()[1:4])
            shape.append(f"v {x} {y - 0.3 if k in (13, 14, 78, 308) else y} {z}")
        shutil.copyfile(self.path("in/mediapipe_face.obj"), self.path("in/small.obj"))
        shutil.copyfile(self.path("in/mediapipe_face.landmarks.json"),
                        self.path("in/small.landmarks.json"))
        self.path("in/small_jaw.obj").write_text("\n".join(shape[:vertex_count]) + "\n")
        return {"path": "in/small.obj", "landmarks": "in/small.landmarks.json",
                "blendshapes": {"jaw": "in/small_jaw.obj"}}

    def small_config(self, name: str = "config.yaml", **sections) -> str:
        """The fast job (0.1 s): the small OBJ source onto the MediaPipe face, no parts."""
        return self.config(name, **{"source": self.obj_source(), "parts": None, **sections})

    def files(self) -> set[str]:
        """Every file and folder outside in/ and every hidden one inside it (a staging folder),
        relative to the root."""
        return {str(p.relative_to(self.root)) for p in self.root.rglob("*")
                if p.relative_to(self.root).parts[0] != "in" or p.name.startswith(".")}


@pytest.fixture
def workspace(tmp_path: Path) -> Workspace:
    return Workspace(tmp_path / "ws")


@dataclass(frozen=True)
class SampleRun:
    """One run of the default job through ``cli.main``, shared by the tests that inspect it."""

    workspace: Workspace
    exit_code: int
    stdout: str
    stderr: str
    glb: Path
    report_path: Path
    report: dict


@pytest.fixture(scope="session")
def sample_run(tmp_path_factory) -> SampleRun:
    from fmc_pipeline.cli import main

    ws = Workspace(tmp_path_factory.mktemp("sample") / "ws")
    config = ws.config()
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["run", config])
    report_path = ws.path("out/face.report.json")
    report = json.loads(report_path.read_text()) if report_path.exists() else {}
    return SampleRun(ws, code, out.getvalue(), err.getvalue(), ws.path("out/face.glb"),
                     report_path, report)
