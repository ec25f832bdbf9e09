"""``fmc-pipeline``: validate a config, run it, score it, and play FAP streams on faces.

Exit codes: 0 done, 2 bad config or input, 1 a run that failed, 130 interrupted; after an error
nothing is written. Errors are one line on stderr (``error: file: field: message``), never a
traceback; progress goes to stderr when it is a terminal, and ``--quiet`` silences everything but
errors.
"""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .errors import FmcError
from .progress import TerminalProgress


def _say(quiet: bool, text: str) -> None:
    if not quiet:
        sys.stdout.write(text + "\n")


def _checked(config, args):
    """The config, with the landmark plausibility checks off under --no-landmark-checks."""
    if not getattr(args, "no_landmark_checks", False):
        return config
    from .landmarks.commands import without_checks

    return without_checks(config)


def _validate(args) -> int:
    from .batch.spec import is_batch_file
    from .config import load_config

    if is_batch_file(args.config):
        from .batch.command import validate_batch

        return validate_batch(Path(args.config), args.quiet)
    from .pipeline import prepare

    config = _checked(load_config(args.config), args)
    progress = TerminalProgress(not args.quiet)  # landmarks: auto detects here too
    try:
        job = prepare(config, progress=progress)
    finally:
        progress.close()
    _say(args.quiet, f"ok: {config.path}: source {job.source.asset.mesh.vertex_count} vertices, "
                     f"{len(job.names)} shapes to clone; target "
                     f"{job.target.asset.mesh.vertex_count} vertices; {len(config.outputs)} "
                     f"output(s)")
    for warning in job.warnings:  # what run's report will warn of, seen before the run
        _say(args.quiet, f"warning: {warning}")
    return 0


def _run(args) -> int:
    from .config import load_config
    from .outputs import clean
    from .pipeline import run

    config = _checked(load_config(args.config), args)
    progress = TerminalProgress(not args.quiet)
    try:
        report = run(config, progress)
    finally:
        progress.close()
    t = report["timings_s"]
    _say(args.quiet, f"cloned {len(report['blendshapes'])} shapes: {report['moving_vertices']} "
                     f"moving vertices, {report['correspondences']} correspondences, "
                     f"{report['slide_rounds']} sliding and {report['iterations']} refinement "
                     f"rounds; fit {t['fit']:.2f} s, clone "
                     f"{t['clone']:.2f} s, total {t['total']:.2f} s")
    chosen = {m: r["role"] for m, r in report.get("mesh_roles", {}).items()
              if r["from"] == "geometry"}
    if chosen:
        _say(args.quiet, "mesh roles from the geometry (the report says why; parts override): "
                         + ", ".join(f"{mesh} {role}" for mesh, role in chosen.items()))
    chosen = {m: r["role"] for m, r in report.get("source_mesh_roles", {}).items()
              if r["from"] == "geometry"}
    if chosen:
        _say(args.quiet, "source mesh roles from the geometry (not skin: a source part): "
                         + ", ".join(f"{mesh} {role}" for mesh, role in chosen.items()))
    for warning in report["warnings"]:
        _say(args.quiet, f"warning: {warning}")
    for label in report.get("landmarks_matched", {}):
        _say(args.quiet, f"the {label}'s feature points were detected too, to match the "
                         f"target's detected ones (cloning.detect_both)")
    detected = [*report.get("landmarks_detected", {}).values(),
                *report.get("landmarks_matched", {}).values()]
    for path in report["outputs"] + [str(clean(config.report))] + detected:
        _say(args.quiet, f"wrote {path}")
    return 0


def _command(name: str):
    """A handler that runs commands.<name> and prints what it returns (lines, and warnings)."""
    def run_named(args):
        from . import commands

        return getattr(commands, name)(args)
    return _printing(run_named)


def _printing(function):
    """A handler that runs ``function(args)`` and prints what it returns (lines, warnings)."""
    def handler(args) -> int:
        done = function(args)
        lines, warnings = done if isinstance(done, tuple) else (done, [])
        for warning in warnings:
            _say(args.quiet, f"warning: {warning}")
        for line in lines:
            _say(args.quiet, line)
        return 0
    return handler


def _add_more_commands(commands) -> None:
    evaluate = commands.add_parser(
        "evaluate", help="clone as a config says and score it against reference shapes",
        description="Clone as CONFIG says (nothing is written but the score files) and compare "
                    "the cloned shapes, by name, with the target's reference shapes: the paper's "
                    "eq. 11, the motion error, the largest vertex error, per region.")
    evaluate.add_argument("config", type=Path)
    evaluate.add_argument("--reference", type=Path, required=True,
                          help="the target with reference blendshapes (any supported format)")
    evaluate.add_argument("--json", type=Path, help="write the scores as JSON here")
    evaluate.add_argument("--plot", type=Path, help="write a PNG of the per-vertex error here")
    evaluate.add_argument("--max-shapes", type=int, default=None, help="rows in the table")
    evaluate.add_argument("--mesh", action="append", default=None,
                          help="mesh(es) of the reference to compare (repeatable; default: the "
                               "config's target.mesh)")
    evaluate.set_defaults(handler=_command("evaluate"))

    animate = commands.add_parser(
        "animate", help="bake a FAP stream onto a face with MPEG-4 blendshapes",
        description="Bake an MPEG-4 FAP stream (.fap) onto a face whose blendshapes carry FAP "
                    "metadata: a glTF weights animation plus head/eye node rotations, or USD "
                    "blendShapeWeights time samples plus head/eye joints.")
    animate.add_argument("asset", type=Path)
    animate.add_argument("stream", type=Path)
    animate.add_argument("-o", "--output", type=Path, required=True, help=".glb .gltf .usd(a/c)")
    animate.add_argument("--landmarks", type=Path, help="feature points of the asset (for 7.1)")
    animate.add_argument("--mesh", action="append", default=None,
                         help="mesh(es) of the asset to animate (repeatable, as target.mesh in a "
                              "config; default: all)")
    animate.set_defaults(handler=_command("animate"))

    preview = commands.add_parser(
        "preview", help="render faces and their shapes to a PNG",
        description="A grid of faces (columns) by shapes (rows), like the paper's Figs. 6-9; "
                    "with --stream, a strip of frames of the FAP stream on the first face.")
    preview.add_argument("assets", type=Path, nargs="+")
    preview.add_argument("-o", "--output", type=Path, required=True)
    preview.add_argument("--shapes", help="comma-separated shape names (default: all)")
    preview.add_argument("--stream", type=Path, help="a .fap stream to show as a strip")
    preview.add_argument("--frames", type=int, default=8, help="frames in the strip")
    preview.add_argument("--mesh", action="append", default=None,
                         help="mesh(es) of each file to show (repeatable; default: all, framed "
                              "on the mesh the shapes move most: the face)")
    preview.set_defaults(handler=_command("preview"))
    synthesize = commands.add_parser(
        "synthesize", help="make the MPEG-4 morph targets on an annotated neutral face",
        description="Make every low-level FAP that deforms the face, the 14 visemes and the 6 "
                    "expressions as blendshapes with FAP metadata (docs/mpeg4-shapes.md).")
    synthesize.add_argument("asset", type=Path)
    synthesize.add_argument("-o", "--output", type=Path, required=True)
    synthesize.add_argument("--landmarks", type=Path, help="feature points (else on the asset)")
    synthesize.add_argument("--mesh", action="append", default=None,
                            help="mesh(es) of the asset that form the face (repeatable, as "
                                 "target.mesh in a config; default: all)")
    synthesize.add_argument("--rigid", action="append", metavar="GROUP|START:STOP",
                            help="vertices that are not skin (eyeballs, teeth); repeatable")
    synthesize.add_argument("--from-rig", action="store_true",
                            help="solve the shapes from the asset's own blendshapes (its rig); "
                                 "writes <output>.fap-table.json and <output>.rig-solve.json")
    synthesize.add_argument("--fap-table", metavar="TABLE|preset:NAME",
                            help="a (hand-edited) FAP table whose entries replace the solved "
                                 "ones, or a shipped preset (preset:ict-arkit); implies "
                                 "--from-rig")
    synthesize.set_defaults(handler=_command("synthesize"))
    inspect = commands.add_parser(
        "inspect", help="read one file (mesh, .fap, landmarks .json, config .yaml) and say what "
                        "it holds", description="Read FILE with the reader its suffix chooses "
                        "and print one line about it; writes nothing.")
    inspect.add_argument("file", type=Path)
    inspect.set_defaults(handler=_command("inspect"))
    for command in (evaluate, animate, preview, synthesize, inspect):
        command.add_argument("-q", "--quiet", action="store_true", help="print errors only")


def _edit_landmarks(args) -> int:
    from .landmarks.edit import edit_command

    return edit_command(args)


def _add_landmark_commands(commands) -> None:
    landmarks = commands.add_parser(
        "landmarks", help="feature-point files: check, detect, or see and fix them in a browser",
        description="Work on feature-point (landmarks) files.")
    actions = landmarks.add_subparsers(dest="action", required=True)
    from .landmarks.commands import add_commands as add_check_and_detect

    add_check_and_detect(actions, _printing)
    edit = actions.add_parser(
        "edit", help="see and fix feature points on a mesh in a web browser",
        description="Serve a page (on this machine only, unless --host says otherwise) that "
                    "shows FACE with its feature points: select one, click the mesh to place it "
                    "on the vertex under the click, see the checks, undo, mirror, save.")
    edit.add_argument("face", type=Path, help="the mesh (.obj .gltf .glb .usd .usda .usdc)")
    edit.add_argument("--mesh", help="which mesh inside the file (as target.mesh in a config)")
    edit.add_argument("--landmarks", type=Path, help="feature points to start from")
    edit.add_argument("-o", "--output", type=Path,
                      help="where Save writes (default: --landmarks, else FACE.landmarks.json)")
    edit.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080)")
    edit.add_argument("--host", default="127.0.0.1",
                      help="address to listen on (default 127.0.0.1: this machine only)")
    edit.set_defaults(handler=_edit_landmarks)


def _batch(args) -> int:
    from .batch import command

    words = args.arguments
    if args.workers is not None and args.workers < 1:
        raise _usage("batch --workers N: N must be at least 1")
    if args.resume and args.force:
        raise _usage("batch: --resume and --force exclude each other")
    if words[0] == "plan":
        if len(words) != 2 or args.output is None:
            raise _usage("batch plan BATCH.yaml -o DIR")
        return command.plan_batch(Path(words[1]), args.output, args.json, args.quiet)
    if len(words) != 1:
        raise _usage("batch BATCH.yaml [--workers N] [--scheduler ADDRESS] [--resume]")
    return command.run_batch(Path(words[0]), workers=args.workers, scheduler=args.scheduler,
                             resume=not args.force, quiet=args.quiet, log_json=args.log_json,
                             allow_roots=[str(p) for p in args.allow_root or []],
                             limits=list(args.limit or []))


def _usage(text: str):
    from .errors import ConfigError

    return ConfigError(f"usage: fmc-pipeline {text}", field="arguments")


def _add_batch_command(commands) -> None:
    batch = commands.add_parser(
        "batch", help="clone one source onto every target of a batch file",
        description="Run a batch file (schemas/batch.v1.schema.json): one source onto many "
                    "targets, on a local process pool or a Dask cluster, with a JSON-lines "
                    "manifest beside the outputs; a re-run skips the items that are up to date. "
                    "`batch plan BATCH.yaml -o DIR` writes one run config per item instead and "
                    "prints one `fmc-pipeline run` command per item.")
    batch.add_argument("arguments", nargs="+", metavar="[plan] BATCH.yaml")
    batch.add_argument("--workers", type=int, metavar="N",
                       help="local worker processes (default: the core count)")
    batch.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on the Dask scheduler at ADDRESS (tcp://host:8786)")
    batch.add_argument("--resume", action="store_true",
                       help="skip items done with the same inputs (the default)")
    batch.add_argument("--force", action="store_true", help="run every item again")
    batch.add_argument("--log-json", action="store_true",
                       help="one JSON object per event on stdout, for log collectors")
    batch.add_argument("-o", "--output", type=Path, metavar="DIR", help="plan: the folder")
    batch.add_argument("--json", action="store_true", help="plan: print the plan as JSON")
    batch.add_argument("-q", "--quiet", action="store_true", help="print errors only")
    batch.set_defaults(handler=_batch)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fmc-pipeline", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"fmc-pipeline {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)
    for name, handler, text in (
            ("validate", _validate, "check a config and its inputs; writes nothing"),
            ("run", _run, "clone the source's blendshapes onto the target")):
        command = commands.add_parser(name, help=text, description=text)
        command.add_argument("config", help="YAML config (schemas/config.v1.schema.json)")
        command.add_argument("-q", "--quiet", action="store_true", help="print errors only")
        command.add_argument("--no-landmark-checks", action="store_true",
                             help="skip the feature-point plausibility checks (unusual faces)")
        command.set_defaults(handler=handler)
    _add_more_commands(commands)
    _add_landmark_commands(commands)
    _add_batch_command(commands)
    _add_safety_flags(commands)
    return parser


def _add_safety_flags(commands) -> None:
    """The trust boundary's and the budgets' flags, and --debug, on every command."""
    for command in commands.choices.values():
        command.add_argument("--allow-root", action="append", type=Path, metavar="FOLDER",
                             help="files an asset names may also live under FOLDER (repeatable)")
        command.add_argument("--limit", action="append", metavar="NAME=VALUE",
                             help="raise or lower one input budget (README, Security)")
        command.add_argument("--debug", action="store_true",
                             help="show the traceback of an unexpected error")


class Stopped(KeyboardInterrupt):
    """SIGTERM (what a farm sends first), raised where the program is, so staging is cleaned."""

    signal_name = "SIGTERM"


def _on_sigterm(signum, frame):
    raise Stopped()


def _one_line(text: str) -> str:
    """Control characters (newlines, ESC/OSC sequences, NUL) escaped: one line, inert."""
    return "".join(c if c.isprintable() or c == " " else repr(c)[1:-1] for c in str(text))


def _error(text: str) -> None:
    sys.stderr.write(f"error: {_one_line(text)}\n")


def _stopped(interrupt: KeyboardInterrupt) -> int:
    name = getattr(interrupt, "signal_name", "interrupted")
    committed = getattr(interrupt, "committed", None)
    written = getattr(interrupt, "written", [])
    if committed:  # a stop during the renames waits for them: every output is from this run
        done = f"the commit had begun and was finished: {len(committed)} file(s) in place"
    elif written:
        done = (f"{len(written)} file(s) already replaced: {', '.join(map(str, written))}; the "
                f"rest are unchanged")
    else:
        done = "no output file was written or changed"
    head = "interrupted" if name == "interrupted" else f"stopped by {name}"
    _error(f"{head}; staging removed; {done}")
    return 143 if name == "SIGTERM" else 130


def main(argv: Sequence[str] | None = None) -> int:
    from .blas_threads import one_thread_before_numpy

    one_thread_before_numpy()
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:  # --help, --version, or a usage error (argparse printed it)
        return done.code if isinstance(done.code, int) else 2
    import signal

    from . import budgets
    from .io import trust

    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        with budgets.using(budgets.parse_limits(getattr(args, "limit", None))), \
                trust.allowed_roots(getattr(args, "allow_root", None) or []):
            return args.handler(args)
    except FmcError as error:
        hint = f" (hint: {error.hint})" if error.hint else ""
        _error(f"{error}{hint}")
        return error.exit_code
    except OSError as error:  # a writer the staging did not wrap: still one line, exit 1
        if getattr(args, "debug", False):
            raise
        where = f"{error.filename}: " if error.filename else ""
        _error(f"{where}cannot write: {error.strerror or error}")
        return 1
    except KeyboardInterrupt as interrupt:
        # The pipeline renames staged files into place last; it lists any it already replaced.
        return _stopped(interrupt)
    except (RecursionError, MemoryError) as error:
        if getattr(args, "debug", False):
            raise
        _error(f"the input is too large or too deeply nested for this machine "
               f"({type(error).__name__}); see the budgets (--limit) in the README")
        return 2
    except Exception as error:  # a bug: one line unless --debug asks for the traceback
        if getattr(args, "debug", False):
            raise
        _error(f"internal error: {type(error).__name__}: {error} (a bug: run again with --debug "
               f"and report the traceback)")
        return 1
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
