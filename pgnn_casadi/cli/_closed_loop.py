"""``pgnn-fit closed-loop``: run an experiment of Sec. 3.2 on the virtual rig, write logs, ISE and figures."""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import enum
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from ._options import add_rig_options

if TYPE_CHECKING:  # the stage is imported lazily, when the command runs
    from concurrent.futures import Executor

    from ..closed_loop import ConstantForceSpeedSteps, ExperimentResult, RandomForceRamps
    from ..feedforward import FeedforwardSpec
    from ..plant import ParameterSet

__all__ = ["register"]

#: Seconds ``--scheduler`` waits for the Dask scheduler to answer.
SCHEDULER_TIMEOUT = 5.0


class _FF(enum.Enum):
    NONE = "none"
    BENCHMARK = "benchmark"
    PGNN = "pgnn"
    NN = "nn"
    PHYSICAL = "physical"


_ROW_NAMES = {
    _FF.NONE: "PI",
    _FF.BENCHMARK: "PI + benchmark NN",
    _FF.PGNN: "PI + PGNN",
    _FF.NN: "PI + standalone NN",
    _FF.PHYSICAL: "PI + physical model",
}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``closed-loop`` subcommand."""
    p = sub.add_parser(
        "closed-loop",
        help="run a closed-loop experiment of Sec. 3.2 (PI + feedforward) on the virtual rig",
        description=(
            "Run the force controller of Fig. 8 (discrete PI, the same gains for every variant, plus "
            "a feedforward) on the virtual two-cylinder rig and write, into --out, one log per "
            "controller (<controller>.csv), ise.json (ISE = integral of (F_ref - F)^2 dt over the "
            "experiment's window, in kN^2 s, with the paper's values beside) and figures. "
            "EXPERIMENT: constant-force (Sec. 3.2.1: 1000 N while cylinder 2 steps 0 -> 20 mm/s) or "
            "force-ramps (Sec. 3.2.2: random ramps 1-5 kN at 40 mm/s); 3.2.1 / 3.2.2 also work. "
            "mill-cycle: the mill's entrance device (Sec. 2.3, Fig. 7: two cylinders handing a 5 kN push "
            "over, force/velocity/position modes, feedforward in force mode only) for --cycles handovers; "
            "writes mill_cycles.csv (scores per cycle), mill_cycle.json and the Fig. 7 analogue."
        ),
    )
    p.add_argument(
        "experiment", metavar="EXPERIMENT", help="constant-force | force-ramps (or 3.2.1 | 3.2.2) | mill-cycle"
    )
    p.add_argument(
        "--ff",
        action="append",
        choices=[f.value for f in _FF],
        metavar="KIND",
        help="feedforward of one controller row: none (PI alone), benchmark, pgnn, nn "
        "(standalone NN), physical; repeat for several rows (default: none)",
    )
    p.add_argument(
        "--model",
        action="append",
        default=[],
        metavar="DIR",
        help="model directory (from 'pgnn-fit train') for each --ff other than none, in the same order",
    )
    p.add_argument(
        "--out",
        required=True,
        metavar="DIR",
        help="output directory (built in a temporary sibling and renamed into place)",
    )
    p.add_argument("--force", action="store_true", help="replace --out if it exists and is not empty")
    p.add_argument(
        "--params",
        default="paper",
        metavar="FILE",
        help="parameter TOML of the rig or built-in set name (default: paper)",
    )
    add_rig_options(p)
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="force-ramps: length of the ISE window in s (default 6)",
    )
    p.add_argument(
        "--speed",
        default=None,
        metavar="SPEED",
        help="force-ramps: cylinder 2 speed (default 40 mm/s); constant-force: final "
        "speed of the stair (default 20 mm/s); a bare number is in mm/s, or give a "
        "unit ('0.04 m/s')",
    )
    p.add_argument("--seed", type=int, default=None, help="force-ramps: seed of the random ramps (default 11)")
    p.add_argument(
        "--noise-seed", type=int, default=5, help="seed of the sensor noise, the same for every controller (default 5)"
    )
    p.add_argument(
        "--speed-filter",
        default=None,
        metavar="TAU",
        help="time constant of the first-order low-pass on the measured speed fed to the "
        "benchmark NN (default 20 ms; 0 = the raw speed sample); a bare number is in "
        "ms, or give a unit ('0.02 s')",
    )
    p.add_argument(
        "--draws",
        type=int,
        default=0,
        metavar="N",
        help="also repeat the experiment over N draws (force-ramps: ramp seeds SEED..SEED+N-1; constant-force: "
        "noise seeds NOISE_SEED..NOISE_SEED+N-1) and write draws.json with each controller's ratio to the PI "
        "(median, 5 %%, 95 %%, max); default 0: the one run only",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="run the runs of --draws on the Dask cluster of this scheduler (e.g. tcp://127.0.0.1:8786; its "
        "workers need pgnn-casadi installed), one task per draw and controller; the numbers equal those of the "
        'serial run. Needs the optional extra: pip install "pgnn-casadi[dask]"',
    )
    p.add_argument(
        "--jit", action="store_true", help="compile the closed loop with the C compiler (faster for long runs)"
    )
    p.add_argument(
        "--cycles", type=int, default=10, metavar="N", help="mill-cycle: handovers simulated and scored (default 10)"
    )
    p.add_argument(
        "--mill",
        default="mill",
        metavar="FILE",
        help="mill-cycle: mill parameter TOML (a parameter file with a [mill] section) or the built-in mill "
        "(default: mill); --draws N runs the noise seeds NOISE_SEED..NOISE_SEED+N-1",
    )
    p.set_defaults(handler=_run)


def _experiment(args: argparse.Namespace) -> ConstantForceSpeedSteps | RandomForceRamps:
    from ..closed_loop import ExperimentKind, default_experiment
    from ..errors import ConfigurationError
    from ._options import quantity_option

    kind = ExperimentKind.parse(args.experiment)
    speed = None if args.speed is None else quantity_option(args.speed, "velocity", "mm/s", name="--speed")
    exp = default_experiment(kind)
    changes = {}
    if kind is ExperimentKind.FORCE_RAMPS:
        if args.duration is not None:
            changes["duration"] = args.duration
        if speed is not None:
            changes["speed"] = speed
        if args.seed is not None:
            changes["seed"] = args.seed
    else:
        if args.duration is not None or args.seed is not None:
            raise ConfigurationError("--duration and --seed apply to force-ramps only")
        if speed is not None:
            changes["speed_max"] = speed
    return dataclasses.replace(exp, **changes)


def _run(args: argparse.Namespace) -> int:
    from ..closed_loop import ExperimentKind, write_experiment
    from ..errors import ConfigurationError
    from ..files import OutputDir
    from ..learn import load_model
    from ..plant import load_parameters
    from ..plots.closed_loop import plot_experiment

    if args.scheduler is not None and (args.experiment == "mill-cycle" or not args.draws):
        raise ConfigurationError(
            "--scheduler runs the draws of --draws N on a Dask cluster; give --draws N (2 or more) with "
            "constant-force or force-ramps, or leave --scheduler out"
        )
    if args.experiment == "mill-cycle":
        from ._mill import run_mill

        return run_mill(args)
    try:
        ExperimentKind.parse(args.experiment)
    except ConfigurationError:
        raise ConfigurationError(
            f"unknown experiment {args.experiment!r}; choose one of constant-force (3.2.1), force-ramps (3.2.2), "
            "mill-cycle"
        ) from None
    for opt in ("seed", "noise_seed", "draws"):
        if getattr(args, opt) is not None and getattr(args, opt) < 0:
            raise ConfigurationError(f"--{opt.replace('_', '-')} {getattr(args, opt)}: give a non-negative integer")
    if args.draws == 1:
        raise ConfigurationError("--draws 1: the one run is already made; give 2 or more draws (10 for a judgement)")
    exp = _experiment(args)
    kinds = [_FF(k) for k in (args.ff or ["none"])]
    need = [k for k in kinds if k is not _FF.NONE]
    if len(need) != len(args.model):
        raise ConfigurationError(
            f"{len(need)} --ff option(s) need a model ({', '.join(k.value for k in need) or 'none'}) but "
            f"{len(args.model)} --model DIR given; give one --model per --ff other than none, in order"
        )
    models = iter(args.model)
    ffs = {}
    trained_for: list[tuple[str, dict]] = []
    for k in kinds:
        if k is _FF.NONE:
            ffs[_ROW_NAMES[k]] = None
            continue
        from ..feedforward import FeedforwardKind

        mdir = next(models)
        name = _ROW_NAMES[k]
        if name in ffs:  # two models of one kind (e.g. PGNNs with different physics): name by directory
            name = f"{name} ({Path(mdir).name})"
        if name in ffs:
            raise ConfigurationError(
                f"two --model directories named {Path(mdir).name!r} for --ff {k.value}; rename one"
            )
        tm = load_model(mdir, kind=FeedforwardKind(k.value))
        trained_for.append((mdir, tm.plant))
        ffs[name] = tm.spec
    out = Path(args.out)
    params = load_parameters(args.params)
    with (
        _dask_executor(args.scheduler) as executor,
        OutputDir(
            out, force=args.force, inputs=[*args.model, *([args.params] if Path(args.params).is_file() else [])]
        ) as od,
    ):
        result, draws = _simulate(args, exp, ffs, trained_for, params, executor)
        write_experiment(result, od.path)
        plot_experiment(result, od.path, prefix=exp.kind.value)
        if draws is not None:
            (od.path / "draws.json").write_text(json.dumps(draws, indent=1) + "\n", encoding="utf-8")
    d = result.to_dict()
    print(
        f"experiment {exp.section} ({exp.kind.value}); ISE [kN^2 s] over "
        f"{result.runs[0].window[0]:g}..{result.runs[0].window[1]:g} s:"
    )
    paper = d.get("paper_ise", {})
    for name, value in result.ise.items():
        ratio = d.get("ise_ratio_to_pi", {}).get(name)
        extra = f"  ratio to PI {ratio:.3f}" if ratio is not None else ""
        extra += f"  (paper: {paper[name]:g})" if name in paper else ""
        print(f"  {name:22s} {value:.4g}{extra}")
    if draws is not None:
        what = "ramps" if draws["variation"] == "ramps" else "sensor noise"
        print(f"ratio to the PI over {args.draws} draws of the {what}: median [5 %, 95 %], max")
        for name, q in draws["ratio_to_pi_summary"].items():
            print(f"  {name:22s} {q['median']:.3f} [{q['p05']:.3f}, {q['p95']:.3f}], {q['max']:.3f}")
    print(f"wrote {out}", file=sys.stderr)
    return 0


@contextlib.contextmanager
def _dask_executor(address: str | None) -> Iterator[Executor | None]:
    """The executor of a Dask client connected to ``address`` (closed on exit); ``None`` without an address."""
    if address is None:
        yield None
        return
    from ..errors import ConfigurationError, optional_import

    distributed = optional_import(
        "distributed", extra="dask", purpose="--scheduler (the draws on a Dask cluster)"
    )  # dask.distributed is this package
    try:
        client = distributed.Client(address, timeout=SCHEDULER_TIMEOUT)
    except (OSError, ValueError, TimeoutError) as exc:
        raise ConfigurationError(
            f"--scheduler {address}: no Dask scheduler answered within {SCHEDULER_TIMEOUT:g} s ({exc}); start one "
            "(`dask scheduler`, then `dask worker ADDRESS` on each machine) and give its address as "
            "tcp://HOST:PORT, or leave --scheduler out to run the draws here"
        ) from None
    try:
        yield client.get_executor()
    finally:
        client.close()


def _simulate(
    args: argparse.Namespace,
    exp: ConstantForceSpeedSteps | RandomForceRamps,
    ffs: dict[str, FeedforwardSpec | None],
    trained_for: list[tuple[str, dict]],
    params: ParameterSet,
    executor: Executor | None = None,
) -> tuple[ExperimentResult, dict | None]:
    """Check the models against the rig of ``params``, run the experiment, and the draws of ``--draws``
    (on ``executor`` when given)."""
    from ..closed_loop import run_experiment
    from ..errors import ConfigurationError
    from ..sim import RigPreset, SimulationSettings, VirtualRig

    for mdir, plant in trained_for:
        A = plant.get("A_bar_m2")
        if isinstance(A, int | float) and abs(A - params.A_bar) > 1e-9 * params.A_bar:
            raise ConfigurationError(
                f"{mdir}: trained for A_bar = {A * 1e6:.6g} mm^2 (parameter set {plant.get('params')!r}), "
                f"but the rig of --params {args.params} has A_bar = {params.A_bar * 1e6:.6g} mm^2; the "
                f"feedforward would see F_ref / A_bar on the wrong scale. Give --params of the training "
                f"rig, or retrain on this rig's data"
            )
        pS = plant.get("p_S_Pa")
        if isinstance(pS, int | float) and abs(pS - params.p_S) > 1e-9 * params.p_S:
            print(
                f"pgnn-fit closed-loop: warning: {mdir} was trained for p_S = {pS / 1e5:g} bar, the rig has "
                f"{params.p_S / 1e5:g} bar; its openings are those of the other supply",
                file=sys.stderr,
            )
        if not plant:
            print(
                f"pgnn-fit closed-loop: warning: {mdir} has no training record (artefact.json 'plant', "
                f"models trained before pgnn-casadi recorded it); its A_bar cannot be checked against the rig",
                file=sys.stderr,
            )
    rig = VirtualRig.from_preset(RigPreset(args.rig), params)
    if args.ideal_rig:
        rig = rig.nominal()
    settings = SimulationSettings(fs=250.0, jit=args.jit)
    from ..closed_loop import DEFAULT_SPEED_FILTER
    from ._options import quantity_option

    tau = (
        DEFAULT_SPEED_FILTER
        if args.speed_filter is None
        else quantity_option(args.speed_filter, "time", "ms", name="--speed-filter")
    )
    noise_seed = None if args.ideal_rig else args.noise_seed
    result = run_experiment(exp, ffs, rig, settings=settings, noise_seed=noise_seed, speed_filter=tau)
    if not args.draws:
        return result, None
    from ..closed_loop import RandomForceRamps, SeedVariation, seed_study

    if isinstance(exp, RandomForceRamps):
        seeds = tuple(range(exp.seed, exp.seed + args.draws))
        st = seed_study(
            exp,
            ffs,
            rig,
            seeds=seeds,
            settings=settings,
            noise_seed=args.noise_seed,
            speed_filter=tau,
            executor=executor,
        )
    else:
        if args.ideal_rig:
            raise ConfigurationError("--draws on constant-force varies the sensor noise: the nominal rig has none")
        seeds = tuple(range(args.noise_seed, args.noise_seed + args.draws))
        st = seed_study(
            exp,
            ffs,
            rig,
            seeds=seeds,
            variation=SeedVariation.NOISE,
            settings=settings,
            speed_filter=tau,
            executor=executor,
        )
    return result, st.to_dict()
