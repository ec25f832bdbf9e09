"""atomic_write_files: several files land together or not at all."""

from __future__ import annotations

import os
import stat

import pytest

from fmc_pipeline.io.atomic import atomic_write_bytes, atomic_write_files


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_all_files_land_with_their_data_and_nothing_else(tmp_path):
    atomic_write_files([(tmp_path / "a.gltf", b"json"), (tmp_path / "sub" / "a.bin", lambda: b"b")])
    assert (tmp_path / "a.gltf").read_bytes() == b"json"
    assert (tmp_path / "sub" / "a.bin").read_bytes() == b"b"
    assert _names(tmp_path) == ["a.gltf", "sub"] and _names(tmp_path / "sub") == ["a.bin"]


@pytest.mark.parametrize("blocker", ["read-only", "folder", "failing data"])
def test_a_bad_later_file_leaves_every_earlier_one_as_it_was(tmp_path, blocker):
    first, second = tmp_path / "face.bin", tmp_path / "face.gltf"
    first.write_bytes(b"old bin")
    data = b"new gltf"
    if blocker == "read-only":
        second.write_bytes(b"old gltf")
        second.chmod(0o444)
    elif blocker == "folder":
        second.mkdir()
    else:
        def data():
            raise OSError(28, "No space left on device")
    with pytest.raises(OSError) as caught:
        atomic_write_files([(first, b"new bin"), (second, data)])
    assert caught.value.filename == str(second)  # the output, not a temp file
    assert first.read_bytes() == b"old bin"
    left = ["face.bin"] if blocker == "failing data" else ["face.bin", "face.gltf"]
    assert _names(tmp_path) == left  # and no temp file


def test_modes_are_kept_for_replaced_files_and_umask_defaults_for_new(tmp_path):
    kept = tmp_path / "kept.obj"
    kept.write_text("old")
    kept.chmod(0o640)
    umask = os.umask(0o022)
    try:
        atomic_write_files([(kept, b"new"), (tmp_path / "new.obj", b"new")])
    finally:
        os.umask(umask)
    assert stat.S_IMODE(kept.stat().st_mode) == 0o640
    assert stat.S_IMODE((tmp_path / "new.obj").stat().st_mode) == 0o644


def test_one_file_is_the_same_path(tmp_path):
    path = tmp_path / "x.glb"
    atomic_write_bytes(path, b"1")
    atomic_write_bytes(path, b"22")
    assert path.read_bytes() == b"22" and _names(tmp_path) == ["x.glb"]
