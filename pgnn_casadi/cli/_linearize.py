"""``pgnn-fit linearize``: operating point, reduced model (Eqs. 27-35) and discrete inverse (Eqs. 46-50).

Prints a human-readable table by default; ``--json`` prints one JSON object, SI throughout (p_L in
Pa, u in %), with the keys ``operating_point``, ``coefficients``, ``discrete`` and ``units``.
Nothing is written to disk.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any

from ..errors import UnitError
from ..plant import BAR, LPM, load_parameters
from ..reduce import (
    COEFFICIENT_NAMES,
    COEFFICIENT_UNITS,
    DEFAULT_TS,
    REGRESSOR,
    THETA_UNITS,
    DiscreteInverse,
    InverseScheme,
    OperatingPoint,
    ReducedModel,
)
from ._options import quantity_option

__all__ = ["JSON_UNITS", "build_report", "register"]

#: Units of the JSON output (SI, u in %).
JSON_UNITS: dict[str, Any] = {
    "u_hat": "%",
    "pL_hat": "Pa",
    "QL_hat": "m^3/s",
    "C_q": "m^3/(s*%)",
    "C_qp": "m^3/(s*Pa)",
    **COEFFICIENT_UNITS,
    "Ts": "s",
    "A_prime": "1",
    "B_prime": "Pa/%",
    "D_prime": "Pa",
    "theta_phy": dict(zip(REGRESSOR, THETA_UNITS, strict=True)),
    "u_pole": "1",
    "steady_state_gain": "Pa/%",
    "steady_state_offset": "Pa",
    "regressor": {"pL[k+1]": "Pa", "pL[k]": "Pa", "pL[k-1]": "Pa", "pL[k-2]": "Pa", "u[k-1]": "%", "1": "1"},
}


def _finite(value: float, name: str) -> float:
    if not math.isfinite(value):
        raise UnitError(f"{name} = {value!r} is not finite")
    return value


def build_report(
    *,
    params: str,
    u_hat: str | None,
    pL_hat: str | None,
    from_valve: bool,
    Ts: str,
    scheme: InverseScheme,
) -> tuple[dict[str, Any], OperatingPoint, ReducedModel, DiscreteInverse]:
    """Compute everything ``linearize`` prints; returns the JSON dict and the three values."""
    ps = load_parameters(params)
    u = None if u_hat is None else _finite(quantity_option(u_hat, "percent", "%", name="--u-hat"), "--u-hat")
    pL = None if pL_hat is None else _finite(quantity_option(pL_hat, "pressure", "bar", name="--pL-hat"), "--pL-hat")
    ts = _finite(quantity_option(Ts, "time", "s", name="--Ts"), "--Ts")
    op = OperatingPoint.from_params(ps, u_hat=u, pL_hat=pL, from_valve=from_valve)
    model = ReducedModel.from_parameters(ps, op)
    inv = DiscreteInverse.from_reduced(model, Ts=ts, scheme=scheme)
    report = {
        "params": ps.name or ps.source,
        "operating_point": op.as_dict(),
        "coefficients": model.coefficients(),
        "continuous": {
            "dc_gain": model.dc_gain,
            "pL_offset": model.pL_offset,
            "natural_frequency": model.natural_frequency,
            "damping_ratio": model.damping_ratio,
        },
        "discrete": inv.as_dict(),
        "units": {
            **JSON_UNITS,
            "dc_gain": "Pa/%",
            "pL_offset": "Pa",
            "natural_frequency": "rad/s",
            "damping_ratio": "1",
        },
    }
    return report, op, model, inv


def _table(report: dict[str, Any], op: OperatingPoint, model: ReducedModel, inv: DiscreteInverse) -> str:
    src = f"source: {op.source.value}" + (
        f"; {', '.join(op.computed)} computed from the valve, {op.valve}" if op.computed else ""
    )
    lines = [
        f"Reduced model of parameter set {report['params']!r}",
        "",
        f"Operating point ({src})",
        f"  u_hat   = {op.u_hat:.6g} %",
        f"  pL_hat  = {op.pL_hat / BAR:.6g} bar",
        f"  QL_hat  = {op.QL_hat / LPM:.6g} L/min",
        f"  C_q     = {op.C_q / LPM:.6g} L/min/%",
        f"  C_qp    = {op.C_qp / LPM * BAR:.6g} L/min/bar   (C_qp = -dQ_L/dp_L)",
        "",
        "Coefficients (Eqs. 31, 34; SI, u in %)",
    ]
    for n in COEFFICIENT_NAMES:
        lines.append(f"  {n:<3} = {getattr(model, n): .10g}  {COEFFICIENT_UNITS[n]}")
    lines += [
        f"  Eq. 35: gain B0/A0 = {model.dc_gain / BAR:.6g} bar/%, offset C/A0 = "
        f"{model.pL_offset / BAR:.6g} bar, omega_n = {model.natural_frequency:.6g} rad/s, "
        f"zeta = {model.damping_ratio:.4g}",
        "",
        f"Discrete inverse (Eqs. 46-50), scheme {inv.scheme.value}, Ts = {inv.Ts:g} s",
        "  A' = " + ", ".join(f"{a:.10g}" for a in inv.A_prime),
        "  B' = " + ", ".join(f"{b:.10g}" for b in inv.B_prime) + "  Pa/%",
        f"  D' = {inv.D_prime:.10g} Pa",
        "  u[k] = theta_phy . phi[k]:",
    ]
    for name, th, unit in zip(inv.regressor, inv.theta_phy, THETA_UNITS, strict=True):
        lines.append(f"    {name:<8} {th: .10g}  {unit}")
    lines += [
        f"  u_pole = -B'1/B'0 = {inv.u_pole:.6g} (stable)",
        f"  steady-state gain (B'0+B'1)/sum A' = {inv.steady_state_gain / BAR:.6g} bar/% "
        f"(Eq. 35: {model.dc_gain / BAR:.6g})",
    ]
    return "\n".join(lines)


def _handler(args: argparse.Namespace) -> int:
    report, op, model, inv = build_report(
        params=args.params,
        u_hat=args.u_hat,
        pL_hat=args.pL_hat,
        from_valve=args.from_valve,
        Ts=args.Ts,
        scheme=InverseScheme(args.scheme),
    )
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(_table(report, op, model, inv))
    return 0


def register(subparsers: Any) -> None:
    """Add the ``linearize`` subcommand."""
    p = subparsers.add_parser(
        "linearize",
        help="operating point, reduced model (Eqs. 27-35) and discrete inverse theta_phy (Eqs. 46-50)",
        description=(
            "Linearise the load flow at an operating point, print the reduced model's coefficients "
            "C1..C7, A1, A0, B1, B0, C and the discrete inverse u[k] = theta_phy . phi[k] with "
            "phi[k] = [pL[k+1], pL[k], pL[k-1], pL[k-2], u[k-1], 1]."
        ),
    )
    p.add_argument(
        "--params", default="paper", metavar="FILE", help="parameter TOML file or built-in set name (default: paper)"
    )
    p.add_argument(
        "--u-hat",
        dest="u_hat",
        default=None,
        metavar="PCT",
        help="operating-point valve opening in %% (default: the set's, 14 %% for paper)",
    )
    p.add_argument(
        "--pL-hat",
        dest="pL_hat",
        default=None,
        metavar="BAR",
        help="operating-point load pressure in bar, or with a unit ('2 MPa') (default: the set's, 20 bar for paper)",
    )
    p.add_argument(
        "--from-valve",
        dest="from_valve",
        action="store_true",
        help="compute QL_hat, C_q, C_qp from the valve characteristic (exact AD) even "
        "when the parameter set gives them",
    )
    p.add_argument(
        "--Ts",
        dest="Ts",
        default=repr(DEFAULT_TS),
        metavar="S",
        help=f"sampling period of the discrete inverse in s, or with a unit ('4 ms') "
        f"(default: {DEFAULT_TS:g} s = 250 Hz)",
    )
    p.add_argument(
        "--scheme",
        choices=[s.value for s in InverseScheme if s is not InverseScheme.IDENTIFIED],
        default=InverseScheme.CONSISTENT.value,
        help="consistent: backward differences + half-sample shift, derived (default); "
        "paper: Eq. 47 as printed (steady-state gain half of Eq. 35's); "
        "unshifted: Eq. 46 without the shift",
    )
    p.add_argument(
        "--json", action="store_true", help="print one JSON object (SI: pL in Pa, u in %%) instead of the table"
    )
    p.set_defaults(handler=_handler)
