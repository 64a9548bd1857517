"""``pgnn-fit``: the command-line interface.

Each subcommand lives in its own private module ``pgnn_casadi.cli._<name>`` exposing
``register(subparsers)``; this module only assembles them. Commands are thin: parse, call a
stage of the package, print, write. Errors of the toolkit (:class:`~pgnn_casadi.errors.PgnnError`)
are printed as ``pgnn-fit: error: ...`` with exit status 2; nothing is written on error.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from collections.abc import Sequence

from .. import __version__
from ..errors import PgnnError

__all__ = ["SUBCOMMANDS", "build_parser", "main"]

#: Subcommands in the order of the data flow.
SUBCOMMANDS: tuple[str, ...] = (
    "example",
    "simulate",
    "identify",
    "linearize",
    "dataset",
    "train",
    "closed_loop",
    "export",
    "reproduce",
)


def build_parser() -> argparse.ArgumentParser:
    """The complete argument parser (also used to generate and check the CLI reference of the docs)."""
    parser = argparse.ArgumentParser(
        prog="pgnn-fit",
        description=(
            "Physics-guided neural-network feedforward for hydraulic force control: simulate the "
            "virtual rig, identify friction and leakage, linearise and invert the reduced model, "
            "train the PGNN and its baselines, run the closed loop and export PLC code."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Run 'pgnn-fit COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"pgnn-casadi {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in SUBCOMMANDS:
        modname = f"{__name__}._{name}"
        try:
            module = importlib.import_module(modname)
        except ModuleNotFoundError as exc:  # a stage not built yet
            if exc.name == modname:
                continue
            raise
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``pgnn-fit``; returns the exit status.

    Errors of the toolkit (:class:`~pgnn_casadi.errors.PgnnError`) print ``pgnn-fit: error: ...`` and
    return 2; an operating-system error (disk full, permission denied) prints its message and returns
    1; Ctrl-C at any moment after start-up prints ``pgnn-fit: interrupted`` and returns 130; any other
    exception is a bug of the toolkit, printed as ``pgnn-fit: internal error: ...`` with status 3
    (``PGNN_DEBUG=1`` re-raises it). No traceback reaches the user, and an interrupted command leaves
    its ``--out`` as it was (:class:`~pgnn_casadi.files.OutputDir`).
    """
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        status = args.handler(args)
    except PgnnError as exc:
        print(f"pgnn-fit: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C during shutdown prints nothing either
        print("pgnn-fit: interrupted", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"pgnn-fit: error: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:  # a bug of the toolkit: said as such, never a traceback or status 1
        if os.environ.get("PGNN_DEBUG"):
            raise
        print(
            f"pgnn-fit: internal error: {type(exc).__name__}: {exc}. This is a bug of pgnn-casadi, not of "
            f"your input; nothing was written. Please report it with the command and its input files "
            f"(PGNN_DEBUG=1 shows the traceback).",
            file=sys.stderr,
        )
        return 3
    return int(status or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
