"""All-or-nothing writing of a run's outputs and report.

Every output file (and what its writer adds beside it, such as ``face.bin`` or
``face_jawOpen.obj``) and the report go into hidden folders beside their destinations first; only
when all of them exist, and none would land on an input or on another output, are they renamed
into place. A failed run leaves the folders exactly as they were (only a killed process can leave
a ``.fmc-staging-*`` folder behind).
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
import tempfile
from collections.abc import Callable
from pathlib import Path

from .config import Config
from .errors import ConfigError, FmcError, OutputError
from .io import side_files, write_face
from .io.atomic import atomic_write_text, same_file
from .model import FaceAsset


def clean(path: str | os.PathLike[str]) -> Path:
    """``path`` with its folder resolved (no ``configs/../out``); the name itself is kept, so a
    symlinked file is shown, and replaced, as the link the user named."""
    path = Path(path).absolute()
    return path.parent.resolve() / path.name


def config_inputs(config: Config) -> list[Path]:
    """Every file a config reads: the config, meshes, landmarks, shape files, and what the mesh
    files themselves point to (a .gltf's buffers and images, an OBJ's material libraries)."""
    files = [config.path]
    for face in (config.source, config.target):
        files += [face.path, *([face.landmarks] if face.landmarks else []),
                  *(face.blendshapes or {}).values(), *side_files(face.path)]
    return [clean(p) for p in files]


def _check_destinations(config: Config, destinations: list[tuple[Path, str]]) -> None:
    """After staging, before any rename: no two files, and no input, in one place; no folder in
    the way (writers add files beside an output, e.g. ``face.bin`` or ``face_jawOpen.obj``)."""
    inputs = config_inputs(config)
    for k, (path, field) in enumerate(destinations):
        for other, other_field in destinations[:k]:
            if same_file(path, other):
                raise ConfigError(f"{path} would be written twice (also by {other_field})",
                                  file=str(config.path), field=field)
        for item in inputs:
            if same_file(path, item):
                raise ConfigError(f"writing {path.name} would overwrite the input {item}",
                                  file=str(config.path), field=field)
        if path.is_dir():
            raise OutputError(f"a folder is in the way of {path}", file=str(config.path),
                              field=field)
        if path.exists() and not path.stat().st_mode & 0o222:
            raise OutputError(f"{path} exists and is read-only", file=str(config.path),
                              field=field)


def _make_folder(folder: Path, created: list[Path]) -> None:
    """mkdir -p that remembers what it created, so a failed run can take it away again."""
    missing = [p for p in (folder, *folder.parents) if not p.exists()]
    for path in reversed(missing):
        path.mkdir()
        created.append(path)


class _Staging:
    """Files written into hidden folders beside their destinations, renamed into place together
    by :meth:`commit`; :meth:`clean_up` removes what is left (all of it, if nothing committed)."""

    def __init__(self) -> None:
        self.moves: list[tuple[Path, Path, str]] = []  # staged file, destination, config key
        self.current: tuple[Path, str] = (Path(), "")  # what is being written, for errors
        self._folders: list[Path] = []
        self._created: list[Path] = []
        self._committed = False

    def _folder(self, destination: Path, field: str) -> Path:
        self.current = (destination, field)
        _make_folder(destination.parent, self._created)
        if not destination.parent.is_dir():
            raise NotADirectoryError(errno.ENOTDIR, f"{destination.parent} is not a folder")
        self._folders.append(Path(tempfile.mkdtemp(prefix=".fmc-staging-",
                                                   dir=destination.parent)))
        return self._folders[-1]

    def face(self, destination: Path, asset: FaceAsset, options: dict, field: str) -> None:
        folder = self._folder(destination, field)
        try:
            # final_path: where the file ends up, for writers that store relative paths (a USD
            # layer's sublayer) while they write into the staging folder
            files = write_face(folder / destination.name, asset,
                               {**options, "final_path": str(destination)})
        except FmcError as error:  # it names the staged file: name the destination instead
            def unstaged(text):
                return text and text.replace(str(folder), str(destination.parent))
            raise type(error)(unstaged(error.bare_message), file=unstaged(error.file),
                              field=error.field or field, hint=error.hint) from None
        self.moves += [(f, destination.parent / f.name, field) for f in files]

    def text(self, destination: Path, text: str, field: str) -> None:
        staged = self._folder(destination, field) / destination.name
        atomic_write_text(staged, text)
        self.moves.append((staged, destination, field))

    def destinations(self) -> list[Path]:
        return [destination for _, destination, _ in self.moves]

    def commit(self) -> None:
        for staged, destination, field in self.moves:
            self.current = (destination, field)
            os.replace(staged, destination)
        self._committed = True

    def replaced(self) -> list[Path]:
        return [destination for staged, destination, _ in self.moves if not staged.exists()]

    def clean_up(self) -> None:
        for folder in self._folders:
            shutil.rmtree(folder, ignore_errors=True)
        if not self._committed:
            for folder in reversed(self._created):
                with contextlib.suppress(OSError):  # not empty: a file was replaced after all
                    folder.rmdir()


def write_all(config: Config, asset: FaceAsset,
              render_report: Callable[[list[Path]], str]) -> None:
    """Stage every output, then the report (which lists the outputs' final paths), check where
    they land, and rename them all into place."""
    staging = _Staging()
    try:
        for k, output in enumerate(config.outputs):
            staging.face(clean(output.path), asset, output.options, f"outputs[{k}].path")
        staging.text(clean(config.report), render_report(staging.destinations()), "report")
        _check_destinations(config, [(d, field) for _, d, field in staging.moves])
        staging.commit()
    except OSError as error:
        destination, field = staging.current
        raise OutputError(f"cannot write {destination}: {error.strerror or error}",
                          file=str(config.path), field=field) from None
    except KeyboardInterrupt as error:
        error.written = staging.replaced()  # the CLI says what was already replaced
        raise
    finally:
        staging.clean_up()
