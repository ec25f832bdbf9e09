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
import json
import os
import secrets
import shutil
import signal
import socket
import tempfile
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

from .config import Config, FaceSpec
from .errors import ConfigError, FmcError, OutputError
from .io import side_files, write_face
from .io.atomic import atomic_write_text, same_file
from .model import FaceAsset


def clean(path: str | os.PathLike[str]) -> Path:
    """``path`` with its folder resolved (no ``configs/../out``); the name itself is kept, so a
    symlinked file is shown, and replaced, as the link the user named."""
    path = Path(path).absolute()
    return path.parent.resolve() / path.name


def detected_landmarks_path(config: Config, spec: FaceSpec, label: str) -> Path:
    """Where a run writes the points it detected for ``landmarks: auto``: beside the report."""
    return clean(config.report).parent / f"{clean(spec.path).stem}.{label}.landmarks.json"


def matched_landmarks_path(config: Config) -> Path:
    """Where a run writes the source's points ``cloning.detect_both`` detected: beside the
    report and named after it (one per report, so batch items never share one)."""
    report = clean(config.report)
    stem = report.name[:-len(".report.json")] if report.name.endswith(".report.json") \
        else report.stem
    return report.parent / f"{stem}.source.matched.landmarks.json"


def config_inputs(config: Config) -> list[Path]:
    """Every file a config reads: the config, meshes, landmarks, shape files, and what the mesh
    files themselves point to (a .gltf's buffers and images, an OBJ's material libraries)."""
    files = [config.path]
    for face in (config.source, config.target):
        files += [face.path, *([face.landmarks] if face.landmarks else []),
                  *(face.blendshapes or {}).values(), *side_files(face.path)]
    return [clean(p) for p in files]


def input_set(paths: list[Path | None]) -> list[Path]:
    """``paths`` and everything they read besides themselves (a .gltf's .bin, a USD layer's
    sublayers and references, an OBJ's .mtl): what no output may replace."""
    out: list[Path] = []
    for path in paths:
        if path is not None:
            out += [clean(path), *(clean(p) for p in side_files(path))]
    return out


def refuse_destination(output: Path, inputs: list[Path | None], flag: str) -> None:
    """Early, before any reading or work: a command's output (and what its writer adds beside
    it, a .gltf's .bin) may not land on an input, be a folder or lie under a file."""
    output = Path(output)
    for planned in planned_files(output, []):
        for item in inputs:
            if item is not None and same_file(planned, item):
                raise ConfigError(f"would overwrite the input {item}", file=str(output),
                                  field=flag)
    if output.is_dir():
        raise ConfigError("is a folder", file=str(output), field=flag)
    above = next((p for p in output.absolute().parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise ConfigError(f"{above} is not a folder", file=str(output), field=flag)


def write_checked(destination: Path, field: str, inputs: list[Path],
                  write: Callable[[Path], list[Path]]) -> list[Path]:
    """A command's output: ``write(staged_path)`` writes it (and whatever its writer adds beside
    it) into a hidden folder beside ``destination``; every file is checked against ``inputs``
    before anything is renamed into place. Returns the final paths."""
    return write_all_checked([(destination, field, write)], inputs)


def write_all_checked(items: list[tuple[Path, str, Callable[[Path], list[Path]]]],
                      inputs: list[Path]) -> list[Path]:
    """:func:`write_checked` for several outputs of one command (destination, field, write):
    all are staged and checked before any is renamed into place, so a failure writes none."""
    staging = _Staging()
    named: dict[Path, Path] = {}  # each file written -> the destination that asked for it
    try:
        for destination, field, write in items:
            destination = clean(destination)
            folder = staging._folder(destination, field)
            files = write(folder / destination.name)
            staging.moves += [(f, destination.parent / f.name, field) for f in files]
            named.update({destination.parent / f.name: destination for f in files})
        check_destinations([(final, field) for _, final, field in staging.moves], inputs,
                           named.__getitem__)
        staging.commit()
    except OSError as error:
        destination, field = staging.current
        raise OutputError(f"cannot write {destination}: {error.strerror or error}",
                          file=str(destination), field=field) from None
    finally:
        staging.clean_up()
    return staging.destinations()


def planned_files(path: Path, shape_names: list[str]) -> list[Path]:
    """The files a writer will make for ``path`` (an OBJ's one per shape, a .gltf's .bin)."""
    suffix = path.suffix.lower()
    if suffix == ".obj":
        from .io.obj import shape_file_path

        return [path, *(shape_file_path(path, name) for name in shape_names)]
    if suffix == ".gltf":
        return [path, path.with_name(f"{path.stem}.bin")]
    return [path]


def check_planned(config: Config, shape_names: list[str]) -> None:
    """What validate can decide before the clone, exactly as run would refuse it: file names
    the writers will make that collide (also case-insensitively), are too long for a file
    system, or land on an input."""
    inputs = config_inputs(config)
    seen: dict[str, str] = {}
    for k, output in enumerate(config.outputs):
        field = f"outputs[{k}].path"
        for planned in planned_files(clean(output.path), shape_names):
            length = len(os.fsencode(planned.name))
            if length > 255:
                raise ConfigError(f"the output file name {planned.name[:40]}... is {length} "
                                  f"bytes; file systems allow 255 (shorten the shape name)",
                                  file=str(config.path), field=field)
            key = str(planned).lower()  # case-insensitive file systems would merge these
            if key in seen:
                raise ConfigError(f"{planned} would be written twice (also by "
                                  f"{seen[key]}); rename one of the blendshapes",
                                  file=str(config.path), field=field)
            seen[key] = field
            for item in inputs:
                if same_file(planned, item):
                    raise ConfigError(f"writing {planned.name} would overwrite the input {item}",
                                      file=str(config.path), field=field)


def _check_destinations(config: Config, destinations: list[tuple[Path, str]]) -> None:
    """A run's :func:`check_destinations`, its errors naming the config."""
    check_destinations(destinations, config_inputs(config), lambda _: config.path)


def check_destinations(destinations: list[tuple[Path, str]], inputs: list[Path],
                       named: Callable[[Path], Path]) -> None:
    """After staging, before any rename: no two files, and no input, in one place; no folder in
    the way (writers add files beside an output, e.g. ``face.bin`` or ``face_jawOpen.obj``);
    nothing read-only replaced. ``named(path)``: the file an error names."""
    for k, (path, field) in enumerate(destinations):
        where = str(named(path))
        for other, other_field in destinations[:k]:
            if same_file(path, other):
                raise ConfigError(f"{path} would be written twice (also by {other_field})",
                                  file=where, field=field)
        for item in inputs:
            if same_file(path, item):
                raise ConfigError(f"writing {path.name} would overwrite the input {item}",
                                  file=where, field=field)
        if path.is_dir():
            raise OutputError(f"a folder is in the way of {path}", file=where, field=field)
        if path.exists() and not path.stat().st_mode & 0o222:
            raise OutputError(f"{path} exists and is read-only", file=where, field=field)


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
        self._folders.append(Path(tempfile.mkdtemp(prefix=_staging_prefix(),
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

    def commit(self, journal_folder: Path | None = None) -> None:
        """Rename every staged file into place. A journal listing the renames is written first
        (when ``journal_folder`` is given) so that the next run finishes a commit a SIGKILL cut
        short; a SIGINT/SIGTERM arriving mid-commit is held until the renames are done, so no
        stop can leave outputs of two runs side by side."""
        journal = _write_journal(journal_folder, self.moves) if journal_folder else None
        held: list = []
        interrupted: BaseException | None = None
        with _stops_held(held):
            for staged, destination, field in self.moves:
                self.current = (destination, field)
                with contextlib.suppress(OSError):  # a replaced file keeps its permissions
                    shutil.copymode(destination, staged)
                while staged.exists():
                    try:
                        os.replace(staged, destination)
                    except KeyboardInterrupt as stop:  # raised by other code: finish first
                        interrupted = interrupted or stop
            self._committed = True
        if journal is not None:
            journal.unlink(missing_ok=True)
        try:
            if interrupted is not None:
                raise interrupted
            _deliver(held)
        except KeyboardInterrupt as stop:  # the held stop: the outputs are all in place
            stop.committed = self.destinations()
            raise

    def replaced(self) -> list[Path]:
        return [destination for staged, destination, _ in self.moves if not staged.exists()]

    def clean_up(self) -> None:
        for folder in self._folders:
            shutil.rmtree(folder, ignore_errors=True)
        if not self._committed:
            for folder in reversed(self._created):
                with contextlib.suppress(OSError):  # not empty: a file was replaced after all
                    folder.rmdir()


@contextlib.contextmanager
def _stops_held(held: list):
    """Hold SIGINT/SIGTERM while the block runs; on exit ``held`` lists (signal, handler) pairs.

    Python-level handlers, not ``pthread_sigmask``: a signal sent to the process goes to any
    thread that does not block it (usd-core's worker threads among them), and Python then runs
    the handler in the main thread at once, so a mask on the main thread alone holds nothing.
    Handlers can only be set from the main thread; elsewhere no stop reaches this code anyway.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    stops = (signal.SIGINT, signal.SIGTERM)
    previous = {stop: signal.signal(stop, lambda signum, _frame: held.append(signum))
                for stop in stops}
    try:
        yield
    finally:
        for stop, handler in previous.items():
            signal.signal(stop, handler)
        held[:] = [(signum, previous[signum]) for signum in dict.fromkeys(held)]


def _deliver(held: list) -> None:
    """Run the handler each held stop would have run (SIG_DFL: the default action)."""
    for signum, handler in held:
        if callable(handler):
            handler(signum, None)
        elif handler == signal.SIG_DFL:
            signal.raise_signal(signum)


_JOURNAL = ".fmc-commit-"
_STAGING = ".fmc-staging-"


def _staging_prefix() -> str:
    """``.fmc-staging-<pid>@<host>-``: whose staging folder it is, so that the next run can
    remove one a SIGKILL left behind without touching a live run's (on any host)."""
    return f"{_STAGING}{os.getpid()}@{socket.gethostname()}-"


def remove_orphaned_staging(folder: Path) -> list[Path]:
    """Remove staging folders in ``folder`` whose run is dead (killed before its commit began:
    nothing of it was put in place). Folders of live runs, of other hosts, and of unknown
    shape are left alone. Returns what was removed."""
    removed = []
    for staging in folder.glob(f"{_STAGING}*@*"):
        owner = staging.name[len(_STAGING):]
        pid, _, rest = owner.partition("@")
        host = rest.rsplit("-", 1)[0]
        if not pid.isdigit() or host != socket.gethostname() or _alive(int(pid)) or \
                not staging.is_dir():
            continue
        shutil.rmtree(staging, ignore_errors=True)
        removed.append(staging)
    return removed


def _write_journal(folder: Path, moves: list[tuple[Path, Path, str]]) -> Path:
    """``folder/.fmc-commit-<pid>-<token>.json``: the renames about to happen (fsynced)."""
    body = {"pid": os.getpid(), "host": socket.gethostname(),
            "moves": [[str(staged), str(destination)] for staged, destination, _ in moves]}
    path = folder / f"{_JOURNAL}{os.getpid()}-{secrets.token_hex(4)}.json"
    atomic_write_text(path, json.dumps(body))
    return path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def roll_forward(folder: Path) -> list[Path]:
    """Finish the commits that a killed run left journalled in ``folder``: every staged file
    still there is renamed into place (all were complete before the journal was written), then
    the staging folders and the journal go. Journals of live processes on this host are left
    alone. Returns the files put in place."""
    done: list[Path] = []
    for journal in sorted(folder.glob(f"{_JOURNAL}*.json")):
        try:
            body = json.loads(journal.read_text(encoding="utf-8"))
            moves = [(Path(a), Path(b)) for a, b in body["moves"]]
            if body.get("host") == socket.gethostname() and _alive(int(body["pid"])):
                continue
        except (OSError, ValueError, KeyError, TypeError):
            continue  # not ours to judge: left as it is
        for staged, destination in moves:
            if staged.is_file() and staged.parent.name.startswith(_STAGING):
                os.replace(staged, destination)
                done.append(destination)
        for staged, _ in moves:
            if staged.parent.name.startswith(_STAGING):
                shutil.rmtree(staged.parent, ignore_errors=True)
        journal.unlink(missing_ok=True)
    return done


def write_all(config: Config, asset: FaceAsset,
              render_report: Callable[[list[Path]], str],
              side_files: Sequence[tuple[Path, str, str]] = ()) -> None:
    """Stage every output, the side files (path, text, config field: the landmarks a run
    detected), then the report (which lists the outputs' final paths), check where they land,
    and rename them all into place (journalled beside the report)."""
    staging = _Staging()
    report_folder = clean(config.report).parent
    if report_folder.is_dir():
        roll_forward(report_folder)
    for folder in {report_folder, *(clean(output.path).parent for output in config.outputs)}:
        if folder.is_dir():
            remove_orphaned_staging(folder)
    try:
        for k, output in enumerate(config.outputs):
            staging.face(clean(output.path), asset, output.options, f"outputs[{k}].path")
        outputs = staging.destinations()
        for path, text, field in side_files:
            staging.text(clean(path), text, field)
        staging.text(clean(config.report), render_report(outputs), "report")
        _check_destinations(config, [(d, field) for _, d, field in staging.moves])
        staging.commit(report_folder)
    except OSError as error:
        destination, field = staging.current
        raise OutputError(f"cannot write {destination}: {error.strerror or error}",
                          file=str(config.path), field=field) from None
    except KeyboardInterrupt as error:
        error.written = staging.replaced()  # the CLI says what was already replaced
        raise
    finally:
        staging.clean_up()
