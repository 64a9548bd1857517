"""``pgnn-fit reproduce``: the whole paper on the virtual rig, into results/."""

from __future__ import annotations

import argparse

from ..pipeline import STAGES, ReproduceSettings, reproduce

__all__ = ["register"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``reproduce`` subcommand."""
    p = sub.add_parser(
        "reproduce",
        help="reproduce the paper end to end on the virtual rig",
        description=(
            "Run every stage of the toolkit on the virtual rig and write figures, Markdown "
            "tables, REPORT.md (ours beside the paper's numbers) and summary.json. Stages: "
            + "; ".join(f"{s.name} ({s.title})" for s in STAGES)
            + "."
        ),
    )
    p.add_argument("--out", default="results", metavar="DIR", help="output directory (default: results)")
    p.add_argument("--quick", action="store_true", help="the same stages with smaller settings (for tests and CI)")
    p.add_argument("--seed", type=int, default=2025, help="seed of every random choice (default 2025)")
    p.add_argument("--force", action="store_true", help="replace an existing, non-empty DIR")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    reproduce(args.out, settings=ReproduceSettings(quick=args.quick, seed=args.seed), force=args.force)
    print(f"wrote {args.out}/REPORT.md and {args.out}/summary.json")
    return 0
