"""``pgnn-fit dataset pgnn|benchmark``: training data from the virtual rig (Sec. 3.1 protocols)."""

from __future__ import annotations

import argparse
import dataclasses
import enum
import sys
from pathlib import Path

from ..errors import OutputExistsError
from ..learn import BenchmarkProtocol, PgnnProtocol, benchmark_dataset, pgnn_dataset
from ..plant import load_parameters
from ..sim import RigPreset, SimulationSettings, VirtualRig
from ._options import add_rig_options, number_list

__all__ = ["register", "DatasetKind"]


class DatasetKind(enum.Enum):
    """The two protocols of Sec. 3.1."""

    PGNN = "pgnn"
    BENCHMARK = "benchmark"


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``dataset`` subcommand."""
    p = sub.add_parser(
        "dataset",
        help="generate a training data set on the virtual rig",
        description=(
            "pgnn: the PGNN protocol of Sec. 3.1.2 (cylinder 1 follows randomised force ramps with an "
            "untuned PI, cylinder 2 holds the stroke speed and reverses at the stroke ends, 250 Hz, "
            "positive strokes only; a log CSV with a segment column). benchmark: the steady valve "
            "opening on a speed x force grid (Sec. 3.1.1; a table v_mm_s,F_N,u_pct,u_solve_pct with "
            "the rootfinder cross-check). The virtual rig adds 40 Hz spool dynamics and sensor noise."
        ),
    )
    p.add_argument("kind", choices=[k.value for k in DatasetKind], help="which protocol")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="output CSV")
    p.add_argument(
        "--params",
        default="paper",
        metavar="FILE",
        help="parameter TOML or built-in set of the rig's cylinders (default: paper)",
    )
    p.add_argument("--seed", type=int, default=1, help="seed of the force ramps and the noise (default 1)")
    p.add_argument("--strokes", type=int, default=3, help="pgnn: positive strokes kept (default 3)")
    p.add_argument("--speed", type=float, default=40.0, metavar="MM_S", help="pgnn: stroke speed in mm/s (default 40)")
    p.add_argument(
        "--force-range",
        default="1000,5000",
        metavar="LO,HI",
        help="pgnn: range of the force ramps in N (default 1000,5000)",
    )
    p.add_argument(
        "--speeds",
        default="",
        metavar="MM_S,...",
        help="benchmark: comma-separated speeds in mm/s (default 5,10,...,50)",
    )
    p.add_argument(
        "--forces",
        default="",
        metavar="N,...",
        help="benchmark: comma-separated forces in N (default 500,1000,...,6000)",
    )
    add_rig_options(p)
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.exists() and not args.force:
        raise OutputExistsError(f"{out} exists; refusing to overwrite it (use --force)")
    rig = VirtualRig.from_preset(RigPreset(args.rig), load_parameters(args.params))
    if args.ideal_rig:
        rig = rig.nominal()
    settings = SimulationSettings(jit=True)
    if DatasetKind(args.kind) is DatasetKind.PGNN:
        lo, hi = number_list(args.force_range, "--force-range", count=2)
        proto = PgnnProtocol(
            speed=args.speed * 1e-3,
            return_speed=args.speed * 1e-3,
            strokes=args.strokes,
            force_range=(lo, hi),
            seed=args.seed,
        )
        tr = pgnn_dataset(rig, proto, settings=settings)
        tr.write(out, force=args.force)
        print(f"wrote {out}: {len(tr)} samples in {args.strokes} positive strokes", file=sys.stderr)
    else:
        proto = BenchmarkProtocol()
        if args.speeds:
            speeds = tuple(v * 1e-3 for v in number_list(args.speeds, "--speeds"))
            proto = dataclasses.replace(proto, speeds=speeds)
        if args.forces:
            proto = dataclasses.replace(proto, forces=number_list(args.forces, "--forces"))
        table = benchmark_dataset(rig, proto, settings=settings, seed=args.seed)
        table.write(out, force=args.force)
        print(f"wrote {out}: {int(table.valid().sum())} of {len(table.u)} grid points reached", file=sys.stderr)
    return 0
