"""``pgnn-fit identify JOB.toml --out DIR``: grey-box identification from experiment logs.

Writes ``DIR/params.json``, ``DIR/params.toml`` (complete updated parameter set, usable as
``params = ...`` in later jobs), ``DIR/report.md`` and PNG figures. The job is validated before
anything runs, and the outputs are built in a temporary directory renamed into place at the end,
so a bad job or a failure writes nothing. A fit that stops at the iteration limit is still written
(flagged ``converged: false``), reported on stderr, and exits with status 1.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

from ..errors import ConfigurationError
from ..files import OutputDir
from ..identify import (
    FitResult,
    IdentificationJob,
    Iteration,
    Shooting,
    identify,
    load_job,
    model_parameter_units,
    write_outputs,
)

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``identify`` subcommand."""
    p = subparsers.add_parser(
        "identify",
        help="fit model parameters (friction, leakage, ...) to experiment logs",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "job", metavar="JOB.toml", type=Path, help="identification job file (paths inside are relative to it)"
    )
    p.add_argument(
        "--out", required=True, type=Path, metavar="DIR", help="output directory (must not exist unless --force)"
    )
    p.add_argument("--force", action="store_true", help="replace an existing output directory")
    p.add_argument(
        "--max-iter",
        type=int,
        default=None,
        metavar="N",
        help="iteration limit (overrides [solver] max_iter of the job)",
    )
    p.add_argument(
        "--shooting",
        choices=[s.value for s in Shooting],
        default=None,
        help="shooting method for every experiment (overrides the job)",
    )
    p.add_argument(
        "--no-jit", action="store_true", help="do not compile the model with the C compiler (slower, no compile wait)"
    )
    p.add_argument(
        "--threads",
        type=int,
        default=None,
        metavar="N",
        help="threads that simulate independent experiments at once (overrides [solver] threads; "
        "default: every CPU; the results do not depend on it)",
    )
    p.add_argument("--no-plots", action="store_true", help="write no figures")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr (warnings are still printed)")
    p.set_defaults(handler=run)


def _progress(quiet: bool):
    def show(msg: object) -> None:
        if quiet:
            return
        if isinstance(msg, Iteration):
            mark = "b" if msg.blocks else " " if msg.accepted else "x"  # b: the windows' own states
            extra = f"  |c| {msg.constraint:.2e}" if msg.constraint else ""
            print(
                f"  iter {msg.iteration:3d}{mark} cost {msg.cost:.10g}  step {msg.step:.2e}  "
                f"lambda {msg.lam:.1e}{extra}",
                file=sys.stderr,
                flush=True,
            )
        else:
            print(f"pgnn-fit identify: {msg}", file=sys.stderr, flush=True)

    return show


def _summary(result: FitResult) -> str:
    units = model_parameter_units()
    lines = [f"{'parameter':10s} {'estimate':>13s} {'std.err':>11s}   95 % CI   [SI unit]"]
    for n in result.names:
        e, s = result.estimates[n], result.std_error[n]
        lo, hi = result.ci95[n]
        # as report.md: NaN is an unknown interval (Jacobian no basis), inf an unbounded one (the
        # data leave the parameter undetermined: not identifiable)
        if math.isnan(s):
            se, ci = f"{'unknown':>11s}", "unknown"
        elif math.isinf(s):
            se, ci = f"{'unbounded':>11s}", "unbounded (not identifiable)"
        else:
            se, ci = f"{s:11.4g}", f"[{lo:.5g}, {hi:.5g}]"
        lines.append(f"{n:10s} {e:13.6g} {se}   {ci} {units[n]}")
    if result.valve_table_shift:
        lines.append(
            "95 % CI: the noise's interval widened by the valve table's interpolation shift ("
            + ", ".join(f"{n} {v:+.4g}" for n, v in result.valve_table_shift.items())
            + "; report.md, Estimates)"
        )
    lines.append(
        f"cost {result.cost:.8g}, variance factor {result.variance_factor:.3g}, "
        f"{result.iterations} iterations, {result.seconds:.1f} s, converged: "
        f"{str(result.converged).lower()}"
    )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Handler of ``pgnn-fit identify``; returns the exit status."""
    out: Path = args.out
    job = load_job(args.job)
    files = [args.job, *(e.source for e in job.experiments if e.source), job.params.source, job.params.valve.source]
    with OutputDir(out, force=args.force, inputs=[f for f in files if f and Path(f).is_file()]) as od:
        result = _fit(args, job)
        figures = None
        if not args.no_plots:
            from ..plots import plot_fit

            figures = plot_fit
        write_outputs(result, od, job=job, figures=figures)
    print(_summary(result))
    print(f"wrote {out}/params.json, params.toml, report.md" + ("" if args.no_plots else " and figures"))
    for w in result.warnings:
        print(f"pgnn-fit identify: warning: {w}", file=sys.stderr)
    if not result.converged:
        print(
            f"pgnn-fit identify: the fit did NOT converge ({result.message}); results written with converged: false",
            file=sys.stderr,
        )
        return 1
    return 0


def _fit(args: argparse.Namespace, job: IdentificationJob) -> FitResult:
    opts = job.options
    if args.max_iter is not None:
        if args.max_iter < 1:
            raise ConfigurationError(f"--max-iter must be a positive integer, got {args.max_iter}")
        opts = dataclasses.replace(opts, max_iter=args.max_iter)
    if args.threads is not None:
        if args.threads < 1:
            raise ConfigurationError(f"--threads must be a positive integer, got {args.threads}")
        opts = dataclasses.replace(opts, threads=args.threads)
    if args.no_jit:
        opts = dataclasses.replace(opts, jit=False)
    if args.shooting is not None:
        shoot = Shooting(args.shooting)
        job = dataclasses.replace(
            job, experiments=tuple(dataclasses.replace(e, shooting=shoot) for e in job.experiments)
        )
    return identify(job, options=opts, progress=_progress(args.quiet))
