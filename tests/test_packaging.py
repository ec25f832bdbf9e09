"""The wheel carries the JSON schemas the package loads with importlib.resources."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_ships_the_schemas(tmp_path):
    # Built from a copy: setuptools writes build/ and egg-info beside the sources. pip's build
    # isolation fetches setuptools>=68 from the package index (a venv's own may be older).
    source = tmp_path / "src"
    shutil.copytree(ROOT, source, symlinks=True, ignore=shutil.ignore_patterns(
        ".git", ".venv*", "node_modules", "out", "build", "*.egg-info", "__pycache__",
        "benchmarks"))
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels),
                    str(source)], check=True, capture_output=True)
    (wheel,) = wheels.glob("fmc_pipeline-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for schema in ("config.v1.schema.json", "landmarks.v1.schema.json"):
        packaged = zipfile.ZipFile(wheel).read(f"fmc_pipeline/schemas/{schema}")
        assert packaged == (ROOT / "schemas" / schema).read_bytes()
    assert "fmc_pipeline/cloning/rbf.py" in names
