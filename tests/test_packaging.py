"""The wheel carries the JSON schemas the package loads with importlib.resources."""

import subprocess
import sys
import zipfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_wheel_ships_the_schemas(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp_path),
                    str(ROOT)], check=True, capture_output=True)
    (wheel,) = tmp_path.glob("fmc_pipeline-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    for schema in ("config.v1.schema.json", "landmarks.v1.schema.json"):
        packaged = zipfile.ZipFile(wheel).read(f"fmc_pipeline/schemas/{schema}")
        assert packaged == (ROOT / "schemas" / schema).read_bytes()
    assert "fmc_pipeline/cloning/rbf.py" in names
