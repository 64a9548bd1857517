"""``pgnn-fit closed-loop mill-cycle``: the mill's entrance cycle (Sec. 2.3, Fig. 7), scored per cycle."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["run_mill"]

#: ``--ff`` value -> controller row name (the same names as the other closed-loop experiments).
ROW_NAMES = {
    "none": "PI",
    "benchmark": "PI + benchmark NN",
    "pgnn": "PI + PGNN",
    "nn": "PI + standalone NN",
    "physical": "PI + physical model",
}


def run_mill(args: argparse.Namespace) -> int:
    """Run ``--cycles`` handovers for every ``--ff``, write the per-cycle table, summary and figures."""
    from ..closed_loop import MILL_MAX_STEP, mill_study, write_mill_table
    from ..errors import ConfigurationError
    from ..feedforward import FeedforwardKind
    from ..files import OutputDir
    from ..learn import load_model
    from ..plant import load_mill
    from ..plots import plot_mill_cycle, plot_mill_handover
    from ..sim import RigPreset, SimulationSettings, VirtualRig

    given = [o for o, v in (("--duration", args.duration), ("--speed", args.speed), ("--seed", args.seed)) if v]
    given += ["--speed-filter"] if args.speed_filter is not None else []
    given += ["--params"] if args.params != "paper" else []
    if given:
        raise ConfigurationError(
            f"{', '.join(given)} do not apply to mill-cycle; the mill's cylinders and billet come from --mill "
            f"(default: the built-in mill preset), the seeds from --noise-seed and --draws"
        )
    if args.cycles < 1:
        raise ConfigurationError(f"--cycles {args.cycles}: give at least one cycle (10 for a judgement)")
    if args.noise_seed < 0 or args.draws < 0 or args.draws == 1:
        raise ConfigurationError("--noise-seed must be >= 0 and --draws 0 (one run) or 2 or more")
    kinds = args.ff or ["none"]
    need = [k for k in kinds if k != "none"]
    if len(need) != len(args.model):
        raise ConfigurationError(
            f"{len(need)} --ff option(s) need a model ({', '.join(need) or 'none'}) but {len(args.model)} --model "
            f"DIR given; give one --model per --ff other than none, in order"
        )
    mill = load_mill(args.mill)
    models = iter(args.model)
    ffs = {}
    for k in kinds:
        name = ROW_NAMES[k]
        if k == "none":
            ffs[name] = None
            continue
        mdir = next(models)
        if name in ffs:
            name = f"{name} ({Path(mdir).name})"
        tm = load_model(mdir, kind=FeedforwardKind(k))
        A = tm.plant.get("A_bar_m2")
        if isinstance(A, int | float) and abs(A - mill.cylinder.A_bar) > 1e-9 * mill.cylinder.A_bar:
            raise ConfigurationError(
                f"{mdir}: trained for A_bar = {A * 1e6:.6g} mm^2, but the mill's cylinders of --mill {args.mill} have "
                f"A_bar = {mill.cylinder.A_bar * 1e6:.6g} mm^2; give the mill file of the training cylinder or retrain"
            )
        ffs[name] = tm.spec
    rig = VirtualRig.from_preset(RigPreset(args.rig), mill.cylinder)
    if args.ideal_rig:
        rig = rig.nominal()
    seeds: tuple[int | None, ...]
    if args.ideal_rig:
        seeds = (None,)
    else:
        seeds = tuple(range(args.noise_seed, args.noise_seed + max(args.draws, 1)))
    inputs = [*args.model, *([args.mill] if Path(args.mill).is_file() else [])]
    with OutputDir(Path(args.out), force=args.force, inputs=inputs) as od:
        study = mill_study(
            mill,
            ffs,
            seeds=seeds,
            cycles=args.cycles,
            rig=rig,
            settings=SimulationSettings(jit=args.jit, max_step=MILL_MAX_STEP),
        )
        write_mill_table(study, od.path)
        first = [runs[0] for runs in study.runs.values()]
        plot_mill_cycle(first, od.path / "fig07_mill_cycle.png", first=2 if args.cycles >= 3 else 1)
        plot_mill_handover(first, od.path / "fig07_mill_handover.png", cycle=min(2, args.cycles))
    print(
        f"mill entrance cycle: {args.cycles} cycles x {len(seeds)} seed(s), {mill.describe()}; medians over the seeds "
        f"of each run's mean over the cycles (max_* and ripple: largest):"
    )
    print(study.markdown())
    rt = study.summary()["real_time_factor"]
    print("simulated / wall-clock time (graph build excluded): " + ", ".join(f"{k} {v:.0f}x" for k, v in rt.items()))
    print(f"wrote {args.out}", file=sys.stderr)
    return 0
