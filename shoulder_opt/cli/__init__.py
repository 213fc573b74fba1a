"""Command-line interface ``shoulder-opt``.

Each sub-command lives in its own module of this package exposing ``register(subparsers)``,
which adds a parser whose ``func`` attribute runs the command and returns an exit code.
Angles on the command line are in degrees and legs are numbered 1..4 as in the paper; everything
inside the library is SI and radians, with legs 0..3 (see :mod:`shoulder_opt.cli.legs`).
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from shoulder_opt import __version__
from shoulder_opt.cli.commands import HELP, MODULE
from shoulder_opt.errors import ShoulderOptError

#: sub-command modules, in the order they appear in ``--help``
COMMAND_MODULES = tuple(dict.fromkeys(MODULE.values()))


def build_parser(command: str | None = None, full: bool = True) -> argparse.ArgumentParser:
    """The ``shoulder-opt`` parser.

    ``full``: every sub-command with its options. Otherwise only ``command``'s module is imported
    and registers its sub-commands; the others are listed with their help only (so ``--help``,
    ``--version`` and each command do not import the whole library).
    """
    parser = argparse.ArgumentParser(
        prog="shoulder-opt",
        description="Kinematics, estimation, force allocation and MPC for the Hydraulic Shoulder. "
        "Angles in degrees, lengths in metres, legs numbered 1..4 as in the paper.",
    )
    parser.add_argument(
        "--version", action="version", version=f"%(prog)s {__version__}", help="print the package version and exit"
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    modules = COMMAND_MODULES if full else (MODULE[command],) if command in MODULE else ()
    for name in modules:
        importlib.import_module(f"shoulder_opt.cli.{name}").register(sub)
    for name, text in HELP.items():
        if name not in sub.choices:
            sub.add_parser(name, help=text)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); the exit code (2: bad input).

    A closed standard output (``shoulder-opt ... | head -1``) ends the command quietly with exit
    code 1, as the Python docs' "Note on SIGPIPE" advises (it was ``error: [Errno 32] Broken pipe``,
    exit code 2, like a bad path)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    try:
        try:
            args = build_parser(command, full=False).parse_args(argv)  # --help prints here
            try:
                return int(args.func(args) or 0)
            except BrokenPipeError:
                raise
            except (ShoulderOptError, OSError) as exc:  # OSError: a path the user gave (unreadable, not writable)
                print(f"shoulder-opt {args.command}: error: {exc}", file=sys.stderr)
                return 2
        finally:
            sys.stdout.flush()  # a closed pipe raises here, not in the interpreter's flush at exit
    except BrokenPipeError:
        _stdout_to_devnull()
        return 1


def _stdout_to_devnull() -> None:
    """Point the standard output's file descriptor at devnull, so that Python's flush at exit does
    not raise BrokenPipeError again (the Python docs' "Note on SIGPIPE")."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # no file descriptor (a replaced sys.stdout): nothing flushes to the pipe
        pass


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
