"""``pgnn-fit simulate``: run the virtual plant and write an experiment log (+ PNG)."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from ..errors import ConfigurationError, LogFormatError, OutputExistsError
from ..plant import ConfigKind, ParameterSet, SpoolDynamics, load_parameters, make_configuration
from ..sim import (
    ErrorControl,
    SimulationSettings,
    Simulator,
    channel_for,
    hold_input,
    ramp_profile,
    read_log,
    step_profile,
)

__all__ = ["register"]

_INPUT_COLUMNS = {
    ConfigKind.FREE: {"u": "u_pct", "F_ext": "F_ext_N"},
    ConfigKind.PROCESS: {"u": "u_pct"},
    ConfigKind.RIG: {"u": "u_pct", "v_ref": "v_mm_s"},
    ConfigKind.PRESCRIBED: {"u": "u_pct", "x": "x_mm", "v": "v_mm_s"},
}


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``simulate`` subcommand."""
    p = sub.add_parser(
        "simulate",
        help="simulate the virtual plant and write an experiment log",
        description=(
            "Simulate one configuration of the virtual plant open-loop and write the experiment "
            "log (CSV in the documented log format) and a PNG of it beside the log. Inputs come "
            "from --input (a CSV with t_s,u_pct and, where the configuration needs them, F_ext_N, "
            "v_mm_s or x_mm; sample-and-hold between rows) or from a built-in --profile."
        ),
    )
    p.add_argument(
        "--config",
        required=True,
        choices=[k.value for k in ConfigKind],
        help="free: free cylinder (F_ext input, 0 by default); process: cylinder pushing "
        "the material (Eqs. 11-13); rig: two coupled cylinders, cylinder 2 holds "
        "--v-ref; prescribed: x(t), v(t) given, only pressures simulated",
    )
    p.add_argument(
        "--params", default="paper", metavar="FILE", help="parameter TOML file or built-in set name (default: paper)"
    )
    p.add_argument(
        "--input",
        metavar="CSV",
        help="input profile CSV with t_s,u_pct (+ F_ext_N | v_mm_s | x_mm); overrides "
        "--profile; the simulation covers t_s[0]..t_s[-1]",
    )
    p.add_argument(
        "--profile",
        choices=("step", "ramp"),
        default="step",
        help="built-in valve profile when no --input: step (0 %% until --t-step, then "
        "--u) or ramp (0 %% at --t-step to --u at the end); default step",
    )
    p.add_argument(
        "--u", type=float, default=14.0, metavar="PCT", help="valve opening of the built-in profile in %% (default 14)"
    )
    p.add_argument(
        "--t-step", type=float, default=0.1, metavar="S", help="time of the step / start of the ramp in s (default 0.1)"
    )
    p.add_argument(
        "--duration", type=float, default=2.0, metavar="S", help="length of the built-in profile in s (default 2)"
    )
    p.add_argument(
        "--F-ext",
        type=float,
        default=0.0,
        metavar="N",
        help="constant external force for --config free without an F_ext_N column (N)",
    )
    p.add_argument(
        "--v-ref",
        type=float,
        default=40.0,
        metavar="MM_S",
        help="constant velocity set-point of the rig's cylinder 2 without a v_mm_s column (mm/s, default 40)",
    )
    p.add_argument(
        "--x-mm",
        type=float,
        default=0.0,
        metavar="MM",
        help="constant piston position for --config prescribed without an x_mm column",
    )
    p.add_argument(
        "--init",
        default="",
        metavar="KEY=VAL,...",
        help="initial state in log units, e.g. x_mm=-150,v_mm_s=0,pA_bar=5,pB_bar=5 "
        "(rig also pA2_bar, pB2_bar); default: at rest at mid-stroke, 5 bar",
    )
    p.add_argument(
        "--fs",
        type=float,
        default=1000.0,
        metavar="HZ",
        help="logging rate in Hz (default 1000); inputs are held over each sample",
    )
    p.add_argument(
        "--max-step", type=float, default=1.25e-4, metavar="S", help="largest RK4 step in s (default 1.25e-4)"
    )
    p.add_argument(
        "--refine",
        type=int,
        default=ErrorControl().refine,
        metavar="L",
        help=f"levels of step refinement where the error estimate rejects a sub-step (0-4, default "
        f"{ErrorControl().refine}; each level splits a rejected step by 8): the default resolves a "
        "break-away from rest, a cavitating chamber, a stroke end; 0 takes the fixed sub-steps there, "
        "up to 1.4x faster and several %% of range off (measured accuracy per case: simulation guide, "
        "Refinement)",
    )
    p.add_argument(
        "--spool-tau",
        type=float,
        default=None,
        metavar="S",
        help="add first-order valve spool dynamics with this time constant (s)",
    )
    p.add_argument(
        "--out", required=True, metavar="LOG.csv", help="output log; a PNG with the same stem is written beside it"
    )
    p.add_argument("--force", action="store_true", help="overwrite an existing log and PNG")
    p.set_defaults(handler=_run)


def _parse_init(text: str, state_names: tuple[str, ...]) -> dict[str, float]:
    out: dict[str, float] = {}
    if not text.strip():
        return out
    for item in text.split(","):
        if "=" not in item:
            raise ConfigurationError(f"--init: expected KEY=VALUE items separated by commas, got {item!r}")
        key, val = (s.strip() for s in item.split("=", 1))
        try:
            ch = channel_for(key)
        except KeyError:
            raise ConfigurationError(
                f"--init: unknown key {key!r}; use log columns such as x_mm, v_mm_s, pA_bar, pB_bar"
            ) from None
        if ch.si_name not in state_names:
            raise ConfigurationError(
                f"--init: {key} is not a state of this configuration (states: "
                f"{', '.join(channel_for(s).column for s in state_names if _known(s))})"
            )
        try:
            v = float(val)
        except ValueError:
            raise ConfigurationError(f"--init: {key}={val!r} is not a number") from None
        if not math.isfinite(v):
            raise ConfigurationError(f"--init: {key}={val!r} must be a finite number")
        if key.endswith("_bar") and v < 0:
            raise ConfigurationError(
                f"--init: {key}={val} bar: pressures are absolute and cannot be "
                f"negative (add the ambient ~1.013 bar to a gauge reading)"
            )
        out[ch.si_name] = float(ch.to_si(v))
    return out


def _check_init(init: dict[str, float], params: ParameterSet) -> None:
    """Initial positions must lie on the stroke (|x| <= stroke/2, x from the stroke midpoint)."""
    half = params.stroke / 2
    for name in ("x", "x2"):
        if name in init and abs(init[name]) > half * (1 + 1e-12):
            raise ConfigurationError(
                f"--init: {channel_for(name).column}={init[name] * 1e3:g} mm is outside the stroke "
                f"(+-{half * 1e3:g} mm from the stroke midpoint of parameter set {params.name})"
            )


def _known(name: str) -> bool:
    try:
        channel_for(name)
    except KeyError:
        return False
    return True


def _run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    png = out.with_suffix(".png")
    for path in (out, png):
        if path.exists() and not args.force:
            raise OutputExistsError(f"{path} exists; refusing to overwrite it (use --force)")
    if args.input and Path(args.input).resolve() in (out.resolve(), png.resolve()):
        raise ConfigurationError(
            f"--out {out}: is the --input file; writing the log would replace the input profile. Choose another --out"
        )
    for opt in ("F_ext", "v_ref", "x_mm", "fs", "max_step"):
        v = getattr(args, opt, None)
        if v is not None and not math.isfinite(v):
            raise ConfigurationError(f"--{opt.replace('_', '-')} {v!r}: give a finite number")
    params = load_parameters(args.params)
    spool = SpoolDynamics.first_order(args.spool_tau) if args.spool_tau else None
    cfg = make_configuration(args.config, params, spool=spool)
    try:  # ErrorControl checks the range; the message names the option
        ec = ErrorControl(refine=args.refine)
    except ConfigurationError as exc:
        raise ConfigurationError(
            f"--refine {args.refine}: {exc} (the default 3 for accuracy, 0 for the unrefined steps)"
        ) from None
    settings = SimulationSettings(fs=args.fs, max_step=args.max_step, error_control=ec)
    columns = _INPUT_COLUMNS[cfg.kind]
    defaults = {"F_ext": args.F_ext, "v_ref": args.v_ref * 1e-3, "x": args.x_mm * 1e-3, "v": 0.0}

    if args.input:
        log = read_log(args.input)
        t0, t1 = float(log.t[0]), float(log.t[-1])
        n = int(math.floor((t1 - t0) * args.fs + 1e-9)) + 1
        t = t0 + np.arange(n) / args.fs
        inputs = {}
        for name, col in columns.items():
            if col in log:
                inputs[name] = hold_input(log.t, log.si(col), t)
            elif name == "u":
                raise LogFormatError(f"{args.input}: no u_pct column")
            elif name == "v" and "x_mm" in log:
                inputs[name] = np.gradient(hold_input(log.t, log.si("x_mm"), t), t)
            else:
                inputs[name] = np.full(n, defaults[name])
        if cfg.kind is ConfigKind.PRESCRIBED and "x_mm" not in log and "v_mm_s" in log:
            x_init = args.x_mm * 1e-3
            inputs["x"] = x_init + np.concatenate([[0.0], np.cumsum(inputs["v"][:-1]) / args.fs])
    else:
        for opt in ("u", "duration", "t_step"):
            if not math.isfinite(getattr(args, opt)):
                raise ConfigurationError(f"--{opt.replace('_', '-')} {getattr(args, opt)!r}: give a finite number")
        if args.duration <= 0:
            raise ConfigurationError(f"--duration must be positive, got {args.duration}")
        n = round(args.duration * args.fs)
        t0 = 0.0
        if args.profile == "step":
            u = step_profile(n, fs=args.fs, u=args.u, t_step=args.t_step)
        else:
            u = ramp_profile(n, fs=args.fs, u_end=args.u, t_start=args.t_step)
        inputs = {"u": u}
        for name in columns:
            if name != "u":
                inputs[name] = np.full(n, defaults[name])
    init = _parse_init(args.init, cfg.state_names)
    _check_init(init, params)
    if "x" in inputs:  # prescribed motion: the imposed position must stay on the stroke
        x_in = np.asarray(inputs["x"], dtype=float)
        if np.any(np.abs(x_in) > params.stroke / 2 * (1 + 1e-12)):
            raise ConfigurationError(
                f"the prescribed position reaches {np.max(np.abs(x_in)) * 1e3:g} mm from the stroke "
                f"midpoint, outside the stroke (+-{params.stroke / 2 * 1e3:g} mm of parameter set "
                f"{params.name}); check --x-mm or the x_mm column of --input"
            )
    x0 = cfg.state(**init)
    sim = Simulator(cfg, settings)
    tr = sim.run(
        inputs,
        x0=x0,
        t0=t0,
        metadata={
            "source": "pgnn-fit simulate",
            "input": args.input or f"{args.profile} to {args.u:g} %",
            "settings": (
                f"{settings.integrator.value} sub-steps of {settings.max_step:g} s, error control "
                f"{ec.pair.value} tolerance {ec.tolerance:g} refine {ec.refine}"
            ),
        },
    )
    tr.write(out, force=args.force)
    from ..plots.model import plot_trajectory

    plot_trajectory(tr, png, title=f"{cfg.kind.value} configuration, params {params.name}")
    print(f"wrote {out} ({len(tr)} samples at {args.fs:g} Hz) and {png}", file=sys.stderr)
    return 0
