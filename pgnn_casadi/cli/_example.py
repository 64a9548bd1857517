"""``pgnn-fit example NAME DIR``: copy a shipped example (the paper-rig campaign) out of the installed package."""

from __future__ import annotations

import argparse
from pathlib import Path

__all__ = ["register"]

_NAMES = ("paper-rig",)  # identify.Example values (kept literal so that --help imports nothing heavy)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``example`` subcommand."""
    p = subparsers.add_parser(
        "example",
        help="copy a shipped example (the paper-rig identification campaign) into a directory",
        description="Copy a shipped example out of the installed package, so the tour runs in any directory. "
        "paper-rig: the virtual-rig identification campaign (ten valve steps from rest and a blocked-piston "
        "test, with job.toml and job_steps.toml); then run 'pgnn-fit identify DIR/job.toml --out fit'.",
    )
    p.add_argument("name", choices=_NAMES, help="which example")
    p.add_argument("out", metavar="DIR", help="directory to create (published whole)")
    p.add_argument("--force", action="store_true", help="replace DIR if it exists and is not empty")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from ..identify import Example, copy_example

    out = copy_example(Example(args.name), args.out, force=args.force)
    files = sorted(p.name for p in out.iterdir())
    print(f"wrote {len(files)} files to {out}: {', '.join(files)}")
    if (out / "job.toml").is_file():
        print(f"next: pgnn-fit identify {Path(args.out) / 'job.toml'} --out fit")
    return 0
