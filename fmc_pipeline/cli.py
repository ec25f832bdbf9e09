"""``fmc-pipeline``: validate a config, or run it.

Exit codes: 0 done, 2 bad config or input, 1 a run that failed, 130 interrupted; after an error
nothing is written. Errors are one line on stderr (``error: file: field: message``), never a
traceback; progress goes to stderr when it is a terminal, and ``--quiet`` silences everything but
errors.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from . import __version__
from .errors import FmcError


class _Progress:
    """One self-overwriting status line on a terminal; silent when stderr is not a terminal."""

    def __init__(self, enabled: bool):
        self.enabled = enabled and sys.stderr.isatty()

    def __call__(self, stage: str, done: int, total: int) -> None:
        if not self.enabled:
            return
        label = f"{done}/{total}" if stage == "transfer" else f"round {done}, {total} pairs"
        sys.stderr.write(f"\r\033[K{stage}: {label}")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\r\033[K")


def _say(quiet: bool, text: str) -> None:
    if not quiet:
        sys.stdout.write(text + "\n")


def _validate(args) -> int:
    from .config import load_config
    from .pipeline import prepare

    config = load_config(args.config)
    job = prepare(config)
    _say(args.quiet, f"ok: {config.path}: source {job.source.asset.mesh.vertex_count} vertices, "
                     f"{len(job.names)} shapes to clone; target "
                     f"{job.target.asset.mesh.vertex_count} vertices; {len(config.outputs)} "
                     f"output(s)")
    return 0


def _run(args) -> int:
    from .config import load_config
    from .outputs import clean
    from .pipeline import run

    config = load_config(args.config)
    progress = _Progress(not args.quiet)
    try:
        report = run(config, progress)
    finally:
        progress.close()
    t = report["timings_s"]
    _say(args.quiet, f"cloned {len(report['blendshapes'])} shapes: {report['moving_vertices']} "
                     f"moving vertices, {report['correspondences']} correspondences, "
                     f"{report['iterations']} refinement rounds; fit {t['fit']:.2f} s, clone "
                     f"{t['clone']:.2f} s, total {t['total']:.2f} s")
    for warning in report["warnings"]:
        _say(args.quiet, f"warning: {warning}")
    for path in report["outputs"] + [str(clean(config.report))]:
        _say(args.quiet, f"wrote {path}")
    return 0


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
        command.set_defaults(handler=handler)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as done:  # --help, --version, or a usage error (argparse printed it)
        return done.code if isinstance(done.code, int) else 2
    try:
        return args.handler(args)
    except FmcError as error:
        hint = f" (hint: {error.hint})" if error.hint else ""
        sys.stderr.write(f"error: {error}{hint}\n")
        return error.exit_code
    except KeyboardInterrupt as interrupt:
        # The pipeline renames staged files into place last; it lists any it already replaced.
        written = getattr(interrupt, "written", [])
        done = (f"{len(written)} file(s) already replaced: {', '.join(map(str, written))}; the "
                f"rest are unchanged" if written else "no output file was written or changed")
        sys.stderr.write(f"error: interrupted; {done}\n")
        return 130


if __name__ == "__main__":
    sys.exit(main())
