"""Which effect of the realistic rig biases the identification, one at a time.

The realistic virtual rig (``VirtualRig.realistic``) has effects the fitted model lacks: the
valves' spool overlap, edge tolerances and hysteresis, the I/O (DAC and ADC steps, a pressure
transducer lag, a one-period delay, the encoder's speed window), a pump and accumulator whose
pressure sags, 0.3 bar band-limited pressure noise and the PLC trace's clock. Each row here adds
one of them to the ideal preset (or, ``realistic``, takes them all), writes the quick
identification campaign (four valve steps from rest and a blocked-piston test,
``make_identification_campaign(quick=True)``) for each noise seed and fits it with the job written
there, as a user would. It reports the errors of the fit and of the pre-fit, whose force balance
and leakage drift need no valve model, and the balance checks (``FitResult.balance_checks``).

    python identification/rig_effects/effects.py [--seeds 1 2 3] [--full] [--json FILE]

``--full`` fits the full campaign (ten steps, as ``pgnn-fit reproduce``) of the realistic rig too.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from pgnn_casadi.identify import identify, load_job, make_identification_campaign
from pgnn_casadi.plant import Supply, ValveEffects, paper_parameters
from pgnn_casadi.sim import Instrumentation, TraceClock, VirtualRig
from pgnn_casadi.sim._rig import REALISTIC_INSTRUMENTS, REALISTIC_NOISE, REALISTIC_VALVE

PARAMS = paper_parameters()
REPORTED = ("sigma", "F_c0", "C_i")

#: Row name -> changes of the ideal preset (``None``: the realistic preset itself).
VARIANTS: dict[str, dict | None] = {
    "ideal": {},
    "+ overlap 1 %": {"valve": ValveEffects(overlap_pct=REALISTIC_VALVE.overlap_pct)},
    "+ edge gains": {"valve": ValveEffects(edge_gains=REALISTIC_VALVE.edge_gains)},
    "+ hysteresis 0.3 %": {"valve": ValveEffects(hysteresis_pct=REALISTIC_VALVE.hysteresis_pct)},
    "+ I/O (all)": {"instruments": REALISTIC_INSTRUMENTS},
    "+ delay 1 period": {"instruments": Instrumentation(delay_periods=REALISTIC_INSTRUMENTS.delay_periods)},
    "+ transducer lag 0.5 ms": {"instruments": Instrumentation(transducer_lag=REALISTIC_INSTRUMENTS.transducer_lag)},
    "+ supply (pump, accumulator)": {"supply": Supply()},
    "+ pressure noise 0.3 bar": {"noise": REALISTIC_NOISE},
    "+ trace clock": {"trace": TraceClock()},
    "realistic": None,
}


def rig_of(name: str) -> VirtualRig:
    """The rig of a row of :data:`VARIANTS`."""
    changes = VARIANTS[name]
    if changes is None:
        return VirtualRig.realistic(PARAMS)
    return VirtualRig.ideal(PARAMS, **changes) if changes else VirtualRig.ideal(PARAMS)


def run(name: str, seed: int, *, quick: bool = True) -> dict:
    """Campaign, fit and checks of one row and noise seed."""
    with tempfile.TemporaryDirectory(prefix="pgnn_effects_") as tmp:
        job = load_job(make_identification_campaign(Path(tmp) / "campaign", seed=seed, quick=quick, rig=rig_of(name)))
        t0 = time.perf_counter()
        res = identify(job)
        sec = time.perf_counter() - t0
    pre = res.prefit.values if res.prefit is not None else {}
    return {
        "variant": name,
        "seed": seed,
        "quick": quick,
        "converged": res.converged,
        "variance_factor": res.variance_factor,
        "seconds": sec,
        "fit_error": {n: res.estimates[n] / getattr(PARAMS, n) - 1.0 for n in REPORTED},
        "prefit_error": {n: pre[n] / getattr(PARAMS, n) - 1.0 for n in REPORTED if n in pre},
        "checks": {c.balance.value: c.to_json() for c in res.balance_checks},
        "warned": any("contradicts what the logs measure" in w for w in res.warnings),
    }


def _pct(d: dict, n: str) -> str:
    return f"{100 * d[n]:+.1f}" if n in d else "-"


def table(rows: list[dict]) -> str:
    """Markdown table of the rows, one line per run."""
    out = [
        "| rig | seed | fit sigma / F_c0 / C_i (%) | pre-fit sigma / F_c0 / C_i (%) "
        "| force | Stribeck | leakage | warned |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        ck = {}
        for k, c in r["checks"].items():
            tag = "" if c["reference"] else " (no reference)"
            mark = "**" if c["contradicts"] else ""
            ck[k] = f"{mark}{c['ratio']:.2f}{mark}{tag}" if c["ratio"] is not None else "-"
        fe, pe = r["fit_error"], r["prefit_error"]
        out.append(
            f"| {r['variant']}{'' if r['quick'] else ' (full campaign)'} | {r['seed']} | "
            f"{' / '.join(_pct(fe, n) for n in REPORTED)} | {' / '.join(_pct(pe, n) for n in REPORTED)} | "
            f"{ck.get('force', '-')} | {ck.get('stribeck', '-')} | {ck.get('leakage', '-')} | "
            f"{'yes' if r['warned'] else 'no'} |"
        )
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--full", action="store_true", help="also the full campaign of the realistic rig")
    ap.add_argument("--json", type=Path, help="write the rows here")
    a = ap.parse_args(argv)
    rows = []
    for name in VARIANTS:
        for seed in a.seeds:
            rows.append(run(name, seed))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    if a.full:
        for seed in a.seeds:
            rows.append(run("realistic", seed, quick=False))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(table(rows))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
