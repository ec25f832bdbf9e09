"""Replays the fuzzing harness's regression corpus (tests/security/corpus/<reader>/<case>/):
every input tools/fuzz.py ever found breaking a rule, and the issue's hostile inputs, through
the same checks (exit 0 or 2, one printable line, no traceback, nothing opened outside the
roots, nothing written). Fast: a few dozen small files."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "tools"))

import fuzz  # noqa: E402

CASES = sorted(p for p in (REPO / "tests/security/corpus").glob("*/*") if p.is_dir())
sys.addaudithook(fuzz._Opened.hook)


def _files(case: Path) -> dict[str, bytes]:
    order = (case / "ORDER").read_text().split()
    return {name: (case / name).read_bytes() for name in order}


def test_the_corpus_covers_every_reader():
    assert {case.parent.name for case in CASES} == set(fuzz.READERS)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c.parent.name}/{c.name}")
def test_corpus_case(case):
    _, problems = fuzz.check(_files(case))  # read within the bounds (10,000 targets), or refused
    assert problems == []


def test_the_audit_hook_refuses_any_open_outside_the_allowed_set(tmp_path):
    """Not a list of forbidden places: anything outside the example's folders and the Python
    installation is a finding, also when reached through a symlink inside the example."""
    asset, elsewhere = tmp_path / "asset", tmp_path / "elsewhere"
    asset.mkdir()
    elsewhere.mkdir()
    (asset / "face.bin").write_bytes(b"ok")
    (elsewhere / "other.bin").write_bytes(b"private")
    (asset / "link.bin").symlink_to(elsewhere / "other.bin")
    fuzz._Opened.watch(asset, tmp_path / "out")
    try:
        for path in (asset / "face.bin", asset / "link.bin", elsewhere / "other.bin",
                     Path(json.__file__), Path(fuzz.__file__)):
            path.read_bytes()
    finally:
        fuzz._Opened.active = False
    assert fuzz._Opened.forbidden == [str(elsewhere / "other.bin")] * 2 + [str(fuzz.__file__)]
