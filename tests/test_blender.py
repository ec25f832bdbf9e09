"""Blender as a real client: cloned shapes written as USD (standalone and layer) and as GLB are
imported by Blender's own importers, and must come back as shape keys with the right names and
deltas.

bpy (the Blender module from PyPI, about 1 GB, pins numpy 1.26) lives in its own virtual
environment, never in the project's: ``<repo>/.venv-bpy``, created here on first use
(``python -m venv`` + ``pip install bpy==5.0.1``, unattended, so CI does it too) and reused
after. The scripts in tests/blender/ run in that environment and print what Blender imported as
JSON. Blender converts USD's Y-up to its Z-up with an object rotation (and metersPerUnit with an
object scale), and glTF's Y-up by rewriting the vertex coordinates: deltas are compared after
that axis change.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from fmc_pipeline.io import read_face
from fmc_pipeline.model import FaceAsset

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "configs" / "sample"
SCRIPTS = Path(__file__).resolve().parent / "blender"
BPY_VENV = REPO / ".venv-bpy"
BPY_REQUIREMENT = "bpy==5.0.1"
BPY_VERSION = "5.0.1"
INSTALL_TIMEOUT = 3600
RUN_TIMEOUT = 600
# Blender's USD importer turns a Y-up stage Z-up by rotating +90 degrees about X.
Y_UP_TO_Z_UP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def _bpy_works(python: Path) -> bool:
    if not python.is_file():
        return False
    try:
        done = subprocess.run([str(python), "-c", "import bpy; print(bpy.app.version_string)"],
                              capture_output=True, text=True, timeout=RUN_TIMEOUT)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return done.returncode == 0 and done.stdout.strip().endswith(BPY_VERSION)


def _base_python() -> str:
    """A Python 3.11 to make the venv from: bpy 5.0.1 has wheels for 3.11 only."""
    if sys.version_info[:2] == (3, 11):
        return sys.executable
    found = shutil.which("python3.11")
    if found is None:
        pytest.fail(f"{BPY_REQUIREMENT} needs Python 3.11 and none is on PATH (this is "
                    f"{sys.version.split()[0]})")
    return found


def _run(command: list[str], timeout: int) -> None:
    done = subprocess.run(command, capture_output=True, text=True, timeout=timeout,
                          stdin=subprocess.DEVNULL)
    if done.returncode:
        pytest.fail(f"{' '.join(command)} failed ({done.returncode}):\n"
                    f"{done.stdout[-3000:]}\n{done.stderr[-3000:]}")


@pytest.fixture(scope="session")
def bpy_python() -> Path:
    """The venv's python with bpy; made (under a lock, for parallel runs) when missing/broken."""
    python = BPY_VENV / "bin" / "python"
    if _bpy_works(python):
        return python
    key = hashlib.sha1(str(BPY_VENV).encode()).hexdigest()[:12]
    lock_path = Path(tempfile.gettempdir()) / f"fmc-venv-bpy-{key}.lock"
    with open(lock_path, "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not _bpy_works(python):
            started = time.perf_counter()
            shutil.rmtree(BPY_VENV, ignore_errors=True)
            _run([_base_python(), "-m", "venv", str(BPY_VENV)], 600)
            _run([str(python), "-m", "pip", "install", "--disable-pip-version-check",
                  "--no-input", BPY_REQUIREMENT], INSTALL_TIMEOUT)
            if not _bpy_works(python):
                pytest.fail(f"{BPY_VENV} has no working {BPY_REQUIREMENT} after installing it")
            sys.stderr.write(f"made {BPY_VENV} in {time.perf_counter() - started:.0f} s\n")
    return python


def blender_import(python: Path, script: str, *paths: Path) -> dict:
    done = subprocess.run([str(python), str(SCRIPTS / script), *map(str, paths)],
                          capture_output=True, text=True, timeout=RUN_TIMEOUT,
                          stdin=subprocess.DEVNULL, cwd=paths[0].parent)
    lines = [line for line in done.stdout.splitlines() if line.startswith("FMC-JSON ")]
    if done.returncode or len(lines) != 1:
        pytest.fail(f"Blender {script} failed ({done.returncode}):\n{done.stdout[-3000:]}\n"
                    f"{done.stderr[-3000:]}")
    return json.loads(lines[0][len("FMC-JSON "):])


# ----------------------------------------------------------------------------------------------
# The files Blender imports


@pytest.fixture(scope="module")
def outputs(tmp_path_factory) -> dict:
    """The shipped sample's outputs (configs/example.yaml, run in a copy of configs/): ICT's 53
    shapes on the MediaPipe face as a standalone USD (Y-up, centimetres), a GLB, and a layer over
    the USD copy of the target."""
    from fmc_pipeline.config import load_config
    from fmc_pipeline.pipeline import run

    folder = tmp_path_factory.mktemp("blender")
    shutil.copytree(REPO / "configs", folder / "configs")
    run(load_config(folder / "configs" / "example.yaml"))
    out = folder / "out"
    return {"usd": out / "mediapipe_face.usda", "glb": out / "mediapipe_face.glb",
            "layer": out / "mediapipe_face.shapes.usda",
            "asset": read_face(out / "mediapipe_face.usda")}


def _one_mesh(report: dict, path: Path) -> dict:
    entry = report[str(path)]
    assert entry["result"] == ["FINISHED"], entry["result"]
    meshes = [m for m in entry["meshes"] if m["shape_keys"]]
    assert len(meshes) == 1, [m["name"] for m in entry["meshes"]]
    return meshes[0]


def _assert_usd_shape_keys(mesh: dict, asset: FaceAsset, names: list[str]) -> None:
    assert mesh["vertices"] == asset.mesh.vertex_count
    assert list(mesh["shape_keys"]) == names
    # The basis is the neutral in USD's own (mesh-local) coordinates; the Z-up turn and the
    # centimetre scale sit in the object's matrix.
    np.testing.assert_allclose(mesh["basis"], asset.mesh.points, rtol=0, atol=1e-5)
    world = np.array(mesh["matrix_world"])[:3, :3]
    np.testing.assert_allclose(world, 0.01 * Y_UP_TO_Z_UP, rtol=0, atol=1e-7)
    for shape in asset.blendshapes:
        if shape.name not in names:
            continue
        local = np.array(mesh["shape_keys"][shape.name])
        np.testing.assert_allclose(local, shape.deltas, rtol=0, atol=1e-5, err_msg=shape.name)
        # After the axis change, in Blender's world: the same motion turned Z-up.
        np.testing.assert_allclose(local @ world.T, 0.01 * shape.deltas @ Y_UP_TO_Z_UP.T,
                                   rtol=0, atol=1e-7, err_msg=shape.name)


def test_blender_imports_every_cloned_usd_shape_as_a_shape_key(bpy_python, outputs):
    report = blender_import(bpy_python, "import_shape_keys.py", outputs["usd"], outputs["layer"])
    asset = outputs["asset"]
    names = [s.name for s in asset.blendshapes]
    assert len(names) == 53
    _assert_usd_shape_keys(_one_mesh(report, outputs["usd"]), asset, names)
    # The layer: Blender composes the target file it sublayers with the layer's shapes.
    _assert_usd_shape_keys(_one_mesh(report, outputs["layer"]), asset, names)


def test_blender_imports_every_cloned_gltf_shape_as_a_shape_key(bpy_python, outputs):
    report = blender_import(bpy_python, "import_shape_keys.py", outputs["glb"], outputs["usd"])
    mesh = _one_mesh(report, outputs["glb"])
    glb = read_face(outputs["glb"])
    assert list(mesh["shape_keys"]) == [s.name for s in glb.blendshapes]
    # Blender's glTF importer writes Y-up as Z-up into the coordinates: (x, y, z) -> (x, -z, y).
    def to_blender(points):
        return np.asarray(points) @ Y_UP_TO_Z_UP.T

    basis = np.array(mesh["basis"])
    expected_basis = to_blender(glb.mesh.points)
    # It may split or reorder vertices: match each Blender vertex to a glTF one by position.
    distance, match = cKDTree(expected_basis).query(basis)
    assert distance.max() < 1e-5
    assert set(match) == set(range(glb.mesh.vertex_count))
    for shape in glb.blendshapes:
        np.testing.assert_allclose(np.array(mesh["shape_keys"][shape.name]),
                                   to_blender(shape.deltas)[match], rtol=0, atol=1e-5,
                                   err_msg=shape.name)
    # And the glTF run cloned what the USD run did, in metres: the target is a centimetre USD
    # asset, and the GLB stands where its USD does in Blender, at the same size (io/units.py).
    usd = {s.name: s.deltas for s in outputs["asset"].blendshapes}
    for shape in glb.blendshapes:
        np.testing.assert_allclose(shape.deltas, 0.01 * usd[shape.name], rtol=0, atol=1e-7)
    glb_world, _ = _world(mesh)
    usd_world, _ = _world(_one_mesh(report, outputs["usd"]))
    for corner in (np.min, np.max):
        np.testing.assert_allclose(corner(glb_world, axis=0), corner(usd_world, axis=0), rtol=0,
                                   atol=1e-6)
    assert 0.1 < np.ptp(glb_world[:, 0]) < 0.3  # a face's width in metres, not 100x


def test_the_bpy_environment_is_kept_out_of_the_project(bpy_python):
    assert bpy_python.is_relative_to(BPY_VENV)
    ignored = subprocess.run(["git", "check-ignore", "-q", str(BPY_VENV / "x")], cwd=REPO)
    assert ignored.returncode == 0, f"{BPY_VENV.name}/ must be in .gitignore"


# ----------------------------------------------------------------------------------------------
# Units and frames: the glTF and the USD output of one run stand at the same size and place


@pytest.fixture(scope="module")
def gltf_target_outputs(tmp_path_factory) -> dict:
    """A run onto a glTF target whose face sits under a node (a head 1.6 m up, authored in
    centimetres and scaled to metres by its node, turned 20 degrees), written as GLB and USD."""
    import yaml
    from scipy.spatial.transform import Rotation

    from fmc_pipeline.config import load_config
    from fmc_pipeline.io import write_face
    from fmc_pipeline.pipeline import run

    folder = tmp_path_factory.mktemp("units")
    face = read_face(SAMPLE / "mediapipe_face.obj")
    write_face(folder / "avatar.gltf", FaceAsset(face.mesh))
    document = json.loads((folder / "avatar.gltf").read_text())
    document["nodes"][0].update(translation=[0.05, 1.6, 0.02], scale=[0.01, 0.01, 0.01],
                                rotation=Rotation.from_euler("y", 20, degrees=True)
                                .as_quat().tolist())
    (folder / "avatar.gltf").write_text(json.dumps(document))
    config = {"version": 1,
              "source": {"path": str(SAMPLE / "ict_face.glb"),
                         "landmarks": str(SAMPLE / "ict_face.landmarks.json"),
                         "include": ["jawOpen", "eyeBlink_L"]},
              "target": {"path": "avatar.gltf",
                         "landmarks": str(SAMPLE / "mediapipe_face.landmarks.json")},
              "parts": [{"name": "eyes", "source": ["9409:12549"]}],
              "outputs": [{"path": "out/avatar.glb"}, {"path": "out/avatar.usda"}]}
    (folder / "config.yaml").write_text(yaml.safe_dump(config))
    run(load_config(folder / "config.yaml"))
    return {"glb": folder / "out" / "avatar.glb", "usd": folder / "out" / "avatar.usda",
            "world": read_face(folder / "avatar.gltf").mesh.points}


def _world(mesh: dict) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Blender world-space basis and shape-key deltas of an imported mesh."""
    matrix = np.array(mesh["matrix_world"])
    basis = np.array(mesh["basis"]) @ matrix[:3, :3].T + matrix[:3, 3]
    return basis, {name: np.array(d) @ matrix[:3, :3].T for name, d in mesh["shape_keys"].items()}


def test_gltf_and_usd_outputs_stand_at_the_same_size_and_place_in_blender(bpy_python,
                                                                          gltf_target_outputs):
    paths = gltf_target_outputs
    report = blender_import(bpy_python, "import_shape_keys.py", paths["glb"], paths["usd"])
    glb_basis, glb_keys = _world(_one_mesh(report, paths["glb"]))
    usd_basis, usd_keys = _world(_one_mesh(report, paths["usd"]))
    # In metres, Z-up: the head stands 1.6 m up (Blender's +Y-up-to-Z-up turn) and is a face's
    # size, about 15 cm across, not 100x off.
    assert 1.5 < np.median(usd_basis[:, 2]) < 1.7
    assert 0.1 < np.ptp(usd_basis[:, 0]) < 0.3
    np.testing.assert_allclose(usd_basis, paths["world"] @ Y_UP_TO_Z_UP.T, rtol=0, atol=1e-6)
    distance, match = cKDTree(usd_basis).query(glb_basis)
    assert distance.max() < 1e-6
    assert sorted(glb_keys) == sorted(usd_keys) == ["eyeBlink_L", "jawOpen"]
    for name in glb_keys:
        assert np.abs(usd_keys[name]).max() > 1e-3, name  # the shape moves millimetres
        np.testing.assert_allclose(glb_keys[name], usd_keys[name][match], rtol=0, atol=1e-6,
                                   err_msg=name)


# ----------------------------------------------------------------------------------------------
# A whole avatar: ICT FaceKit's parts as a multi-mesh glTF (benchmarks/multimesh.py), one run
# cloning its skin, follow, rigid and static meshes, written as GLB and USD


@pytest.fixture(scope="module")
def avatar_outputs(tmp_path_factory) -> dict:
    from benchmarks.multimesh import build_avatar, write_config
    from fmc_pipeline.config import load_config
    from fmc_pipeline.pipeline import run

    folder = tmp_path_factory.mktemp("ict_avatar")
    built = build_avatar(folder)
    report = run(load_config(write_config(folder, built)))
    return {"glb": folder / "out" / "avatar.glb", "usd": folder / "out" / "avatar.usda",
            "built": built, "report": report}


def _meshes(report: dict, path: Path) -> dict[str, dict]:
    entry = report[str(path)]
    assert entry["result"] == ["FINISHED"], entry["result"]
    return {m["name"]: m for m in entry["meshes"]}


def test_blender_opens_the_whole_avatar_mesh_by_mesh_at_one_size_and_place(bpy_python,
                                                                           avatar_outputs):
    """Every mesh of the avatar comes in from both files with one shape-key set (the GLB gives
    every mesh the run's list; the USD each mesh a shape moves, the static hat none), the hat
    moves exactly 0, and each mesh's world-space box and motion agree between GLB and USD."""
    paths = avatar_outputs
    assert paths["report"]["replaced_target_blendshapes"] == ["jawOpen"]
    names = sorted(paths["report"]["blendshapes"])
    report = blender_import(bpy_python, "import_shape_keys.py", paths["glb"], paths["usd"])
    glb, usd = _meshes(report, paths["glb"]), _meshes(report, paths["usd"])
    assert set(glb) == set(usd) == set(paths["built"]["meshes"])
    for name, count in paths["built"]["meshes"].items():
        assert usd[name]["vertices"] == count, name
        glb_basis, glb_keys = _world(glb[name])
        usd_basis, usd_keys = _world(usd[name])
        # same size and place: metres, the head 1.6 m up (Z-up in Blender), per mesh
        for corner in (np.min, np.max):
            np.testing.assert_allclose(corner(glb_basis, axis=0), corner(usd_basis, axis=0),
                                       rtol=0, atol=1e-6, err_msg=name)
        assert sorted(glb_keys) == names, name  # no second jawOpen: the avatar's own replaced
        moved = any(np.abs(d).max() > 0 for d in glb_keys.values())
        assert sorted(usd_keys) == (names if moved else []), name
        distance, match = cKDTree(usd_basis).query(glb_basis)
        assert distance.max() < 1e-6, name
        for key, deltas in usd_keys.items():
            np.testing.assert_allclose(glb_keys[key], deltas[match], rtol=0, atol=1e-6,
                                       err_msg=f"{name} {key}")
    skin, _ = _world(usd["skin"])
    assert 1.5 < np.median(skin[:, 2]) < 1.7 and 0.1 < np.ptp(skin[:, 0]) < 0.3
    # the static hat: exactly still in every key; the others move as their roles say
    assert all(np.abs(d).max() == 0.0 for d in _world(glb["hat"])[1].values())
    motion = {name: {k: np.linalg.norm(d, axis=1).max() for k, d in _world(glb[name])[1].items()}
              for name in glb}
    assert motion["skin"]["jawOpen"] > 0.01  # the chin drops centimetres
    assert motion["teeth"]["jawOpen"] > 0.005  # the lower teeth go with it, rigidly
    assert motion["occlusion"]["eyeBlink_L"] > 0.002  # the lid's shadow rides the lid


# The same avatar as one USD stage (centimetres, a SkelRoot 1.6 m up, the eyes under their own
# Xform): every mesh read as a part, written to GLB, a standalone USD and a layer over it


@pytest.fixture(scope="module")
def usd_avatar_outputs(tmp_path_factory) -> dict:
    import yaml

    from benchmarks.multimesh import build_usd_avatar, write_config, write_turning_source
    from fmc_pipeline.config import load_config
    from fmc_pipeline.pipeline import run

    folder = tmp_path_factory.mktemp("usd_avatar")
    built = build_usd_avatar(folder)
    config = write_config(folder, built, outputs=("out/avatar.glb", "out/avatar.usda",
                                                  "out/layer.usda"),
                          source=write_turning_source(folder))
    document = yaml.safe_load(config.read_text())
    document["outputs"][2]["options"] = {"mode": "layer"}
    config.write_text(yaml.safe_dump(document))
    report = run(load_config(config))
    return {"glb": folder / "out" / "avatar.glb", "usd": folder / "out" / "avatar.usda",
            "layer": folder / "out" / "layer.usda", "built": built, "report": report}


def test_blender_opens_the_usd_avatar_outputs_mesh_by_mesh_at_one_size_and_place(
        bpy_python, usd_avatar_outputs):
    """A USD target of six meshes: Blender imports all six from the GLB, the standalone USD
    and the layer over the target, each at the same world box in all three (metres, the head
    1.6 m up), with one shape-key set per mesh (the run's shapes, or none where nothing moves
    it), the same world-space keys where two files have them, and the hat exactly still."""
    paths = usd_avatar_outputs
    names = sorted(paths["report"]["blendshapes"])
    report = blender_import(bpy_python, "import_shape_keys.py", paths["glb"], paths["usd"],
                            paths["layer"])
    files = {kind: _meshes(report, paths[kind]) for kind in ("glb", "usd", "layer")}
    for kind, meshes in files.items():
        assert set(meshes) == set(paths["built"]["meshes"]), kind
    for name, count in paths["built"]["meshes"].items():
        worlds = {kind: _world(files[kind][name]) for kind in files}
        glb_basis, glb_keys = worlds["glb"]
        for kind, (basis, keys) in worlds.items():
            assert len(basis) == count, (kind, name)
            for corner in (np.min, np.max):
                np.testing.assert_allclose(corner(basis, axis=0), corner(glb_basis, axis=0),
                                           rtol=0, atol=1e-6, err_msg=f"{kind} {name}")
            assert sorted(keys) in ([], names), (kind, name)
            distance, match = cKDTree(basis).query(glb_basis)
            assert distance.max() < 1e-6, (kind, name)
            for key in set(keys) & set(glb_keys):
                np.testing.assert_allclose(glb_keys[key], keys[key][match], rtol=0, atol=1e-6,
                                           err_msg=f"{kind} {name} {key}")
    skin, skin_keys = _world(files["usd"]["skin"])
    assert 1.5 < np.median(skin[:, 2]) < 1.7 and 0.1 < np.ptp(skin[:, 0]) < 0.3
    assert sorted(skin_keys) == names and np.linalg.norm(skin_keys["jawOpen"], axis=1).max() \
        > 0.01
    assert all(not _world(files[kind]["hat"])[1] or
               all(np.abs(d).max() == 0.0 for d in _world(files[kind]["hat"])[1].values())
               for kind in files)
    eye_keys = _world(files["glb"]["eyeLeft"])[1]
    assert np.linalg.norm(eye_keys["eyeLookOut_L"], axis=1).max() > 0.001  # the eye turns
