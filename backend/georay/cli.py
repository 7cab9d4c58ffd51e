"""The ``georay`` command line: one sub-command per module of :mod:`georay.commands`.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args, reporter) -> dict`` (the outputs). This file only parses, dispatches and turns the
outcome into the progress protocol of DESIGN.md §2: exit code 0 only with a ``result`` event,
2 for bad input (with an ``error`` event whose message says what to fix), 1 for an internal
error, 130 when cancelled. Argument errors (a missing option, a value of the wrong type) are
bad input too: exit code 2, and an ``error`` event naming the option unless the output is a
terminal, which gets argparse's usual usage and message. Torch is imported late, by the
commands that need it.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import signal
import sys
import traceback

from georay import __version__
from georay.errors import BadInput, Cancelled, GeoRayError
from georay.progress import Reporter


class ArgumentsError(BadInput):
    """A command line argparse refuses; the message names the option (and the sub-command)."""

    def __init__(self, prog: str, message: str, usage: str = ""):
        super().__init__(f"{prog}: {message} (see {prog} --help)")
        self.prog, self.bare, self.usage = prog, message, usage


class _Parser(argparse.ArgumentParser):
    """An argument parser that raises :class:`ArgumentsError` instead of exiting (sub-parsers inherit it)."""

    def error(self, message):
        raise ArgumentsError(self.prog, message, self.format_usage())


def _command_modules():
    import georay.commands as package

    for info in sorted(pkgutil.iter_modules(package.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            yield importlib.import_module(f"georay.commands.{info.name}")


def build_parser() -> tuple[argparse.ArgumentParser, dict]:
    """The full argument parser and a map from command name to its module."""
    parser = _Parser(
        prog="georay",
        description="GeoRay: surface models from satellite images with RPC cameras.",
    )
    parser.add_argument("--version", action="version", version=f"georay {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    modules = {}
    for module in _command_modules():
        p = sub.add_parser(module.NAME, help=module.HELP, description=module.HELP)
        p.add_argument(
            "--progress",
            choices=("json", "bar", "quiet"),
            default=None,
            help="progress output: JSON lines (default when not on a terminal) or a bar",
        )
        module.add_arguments(p)
        modules[module.NAME] = module
    return parser, modules


class _Terminated(BaseException):
    """Raised in the main thread when the process receives SIGTERM (QGIS' Cancel)."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def _progress_mode(argv: list[str], given: str | None) -> str:
    """The progress mode: ``--progress`` (also read from a command line that did not parse), else by terminal."""
    if given is None:
        for i, arg in enumerate(argv):
            if arg.startswith("--progress="):
                given = arg.split("=", 1)[1]
            elif arg == "--progress" and i + 1 < len(argv):
                given = argv[i + 1]
    if given in ("json", "bar", "quiet"):
        return given
    return "bar" if sys.stderr.isatty() else "json"


def _refuse_arguments(exc: ArgumentsError, mode: str) -> int:
    """Report an argument error: an ``error`` event in JSON mode, argparse's usage and message otherwise."""
    if mode == "json":
        Reporter(mode).error(str(exc), exc.kind)
    else:
        sys.stderr.write(f"{exc.usage}{exc.prog}: error: {exc.bare}\n")
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the process exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser, modules = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        if extra:  # named by the sub-command they were given to, not by the top level
            prog = f"{parser.prog} {args.command}" if args.command else parser.prog
            raise ArgumentsError(prog, f"unrecognized arguments: {' '.join(extra)}")
    except ArgumentsError as exc:
        return _refuse_arguments(exc, _progress_mode(argv, None))
    if not args.command:
        if _progress_mode(argv, None) == "json":
            names = ", ".join(sorted(modules))
            return _refuse_arguments(ArgumentsError(parser.prog, f"no command given: choose one of {names}"), "json")
        parser.print_help()
        return 2
    mode = _progress_mode(argv, args.progress)
    reporter = Reporter(mode)
    signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        outputs = modules[args.command].run(args, reporter)
    except GeoRayError as exc:
        if isinstance(exc, Cancelled):
            reporter.error(str(exc) or "cancelled", exc.kind)
            return 130
        reporter.error(str(exc), exc.kind)
        return 2
    except (KeyboardInterrupt, _Terminated):
        reporter.error("cancelled by the user; no output was written", "Cancelled")
        return 130
    except Exception as exc:  # a bug, not bad input: say so, with the trace for a report
        reporter.log(traceback.format_exc(), "debug")
        reporter.error(f"internal error ({type(exc).__name__}: {exc}); please report it", "InternalError")
        return 1
    reporter.result(outputs or {})
    return 0


def entry_point() -> None:
    """Console-script entry point."""
    sys.exit(main())


if __name__ == "__main__":
    entry_point()
