"""The Khronos glTF validator and three.js's GLTFLoader, run through Node for the glTF tests.

Both are npm packages pinned by tests/node/package-lock.json. Missing node_modules is a test
FAILURE, not a skip: a validator that silently does not run would let broken files through.
Tests call ``assert_valid`` / ``load_three`` (or use the ``gltf_validator`` / ``three_loader``
fixtures once a conftest registers this module as a plugin).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

NODE_DIR = Path(__file__).parent / "node"
_INSTALL = f"run `npm ci --prefix {NODE_DIR.relative_to(NODE_DIR.parents[1])}` first"
_TIMEOUT = 120


def _node_script(script: str, *args: str) -> dict[str, Any]:
    node = shutil.which("node")
    if node is None:
        pytest.fail(f"Node.js is not installed; install it, then {_INSTALL}")
    for package in ("gltf-validator", "three"):
        if not (NODE_DIR / "node_modules" / package).is_dir():
            pytest.fail(f"tests/node/node_modules/{package} is missing: {_INSTALL}")
    done = subprocess.run([node, str(NODE_DIR / script), *args], capture_output=True, text=True,
                          timeout=_TIMEOUT, check=False)
    if done.returncode != 0:
        pytest.fail(f"{script} {' '.join(args)} exited {done.returncode}:\n{done.stderr}")
    return json.loads(done.stdout)


def validate(path: str | Path) -> dict[str, Any]:
    """The validator's JSON report for ``path`` (external .bin / images resolved beside it)."""
    return _node_script("validate.mjs", str(path))


def load_three(path: str | Path, values: bool = False) -> dict[str, Any]:
    """What three.js's GLTFLoader sees in a .glb: {"meshes": [{name, morphTargetDictionary..}]}."""
    return _node_script("load_three.mjs", str(path), *(["--values"] if values else []))


def problems(report: dict[str, Any]) -> list[str]:
    """Errors and warnings (severity 0 and 1) as 'CODE at pointer: message' lines."""
    return [f"{m['code']} at {m.get('pointer', '?')}: {m['message']}"
            for m in report["issues"]["messages"] if m["severity"] <= 1]


def assert_valid(path: str | Path) -> dict[str, Any]:
    """Validate ``path``; fail with the issues unless it has 0 errors and 0 warnings."""
    report = validate(path)
    issues = report["issues"]
    assert (issues["numErrors"], issues["numWarnings"]) == (0, 0), (
        f"{path}: {issues['numErrors']} errors, {issues['numWarnings']} warnings:\n"
        + "\n".join(problems(report)))
    return report


@pytest.fixture
def gltf_validator() -> Callable[[str | Path], dict[str, Any]]:
    """assert_valid: runs the real Khronos validator, returns its report."""
    return assert_valid


@pytest.fixture
def three_loader() -> Callable[..., dict[str, Any]]:
    return load_three
