"""Foreign-data study of ``pgnn-fit identify`` (issue 13, acceptance check 1).

For each case: a random truth within +-50 % of Table 2, random initial values within a factor 2
of it, logs from the independent rig of ``foreign_rig.py`` (step campaign or stop-and-go), the job a
user writes from the manual; then the fit. Reports the success rate (converged), the errors of
sigma, F_c0, C_i, F_s0, c_s and how often the 95 % intervals contain the truth.

    python identification/foreign/study.py --cases 40 --kind steps --kind stop_and_go

Seeds are the case numbers (1, 2, ...), nothing is tuned per case; results go to stdout as a
table and, with ``--json FILE``, as JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import foreign_rig as fr  # noqa: E402

from pgnn_casadi.errors import PgnnError  # noqa: E402
from pgnn_casadi.identify import identify, load_job  # noqa: E402


def run_case(
    kind: str,
    seed: int,
    *,
    with_initial: bool = True,
    valve: fr.Valve = fr.Valve.TABLE,
    free_valve_gain: bool = False,
) -> dict:
    """Simulate and fit one case; returns truth, estimates, intervals and the outcome."""
    with tempfile.TemporaryDirectory(prefix="pgnn_foreign_") as tmp:
        case = fr.write_case(
            Path(tmp), kind, seed, with_initial=with_initial, valve=valve, free_valve_gain=free_valve_gain
        )
        job = load_job(Path(tmp) / "job.toml")
        t0 = time.perf_counter()
        try:
            res = identify(job)
        except PgnnError as exc:  # a refused fit is a failed case, reported as such
            return _failed(kind, seed, case, str(exc), time.perf_counter() - t0)
        sec = time.perf_counter() - t0
    truth = case["truth"]
    out = {
        "kind": kind,
        "valve": valve.value,
        "free_valve_gain": free_valve_gain,
        "valve_gain": res.estimates.get("valve_gain"),
        "seed": seed,
        "converged": res.converged,
        "seconds": sec,
        "message": res.message,
        "variance_factor": res.variance_factor,
        "warnings": list(res.warnings),
    }
    for n in fr.FREE:
        est = res.estimates[n]
        lo, hi = res.ci95[n]
        out[n] = {
            "truth": truth[n],
            "initial": case["initial"][n],
            "estimate": est,
            "error": est / truth[n] - 1.0,
            "ci95": [lo, hi] if math.isfinite(lo) and math.isfinite(hi) else None,
            "std_error": _num(res.std_error[n]),
            "std_error_gn": _num(res.std_error_gn[n]),
            "std_error_robust": _num(res.std_error_robust[n]),
            "ci_known": math.isfinite(lo) and math.isfinite(hi),
            "covered": bool(lo <= truth[n] <= hi) if math.isfinite(lo) and math.isfinite(hi) else None,
            # the noise part alone (without the valve table's interpolation shift)
            "covered_noise": (
                bool(res.ci95_noise[n][0] <= truth[n] <= res.ci95_noise[n][1])
                if math.isfinite(lo) and math.isfinite(hi)
                else None
            ),
            "table_shift": _num(res.valve_table_shift.get(n, math.nan)),
        }
    return out


def _num(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _failed(kind: str, seed: int, case: dict, message: str, sec: float) -> dict:
    out = {"kind": kind, "seed": seed, "converged": False, "seconds": sec, "message": message}
    for n in fr.FREE:
        out[n] = {
            "truth": case["truth"][n],
            "initial": case["initial"][n],
            "estimate": math.nan,
            "error": math.inf,
            "ci_known": False,
            "covered": None,
        }
    return out


def summary(rows: list[dict]) -> str:
    L = []
    for kind in sorted({r["kind"] for r in rows}):
        rs = [r for r in rows if r["kind"] == kind]
        conv = [r for r in rs if r["converged"]]
        L.append(f"## {kind}: {len(rs)} cases, {len(conv)} converged ({100 * len(conv) / len(rs):.0f} %)")
        L.append(
            "| parameter | |error| median | |error| 95th pct | within goal (all / converged) "
            "| CI known | CI covers truth | noise part alone covers | median |table shift| / noise half-width |"
        )
        L.append("|---|---|---|---|---|---|---|---|")
        goal = {"sigma": 0.03, "F_c0": 0.03, "C_i": 0.10}
        for n in fr.FREE:
            err = sorted(abs(r[n]["error"]) for r in rs)
            med = err[len(err) // 2]
            p95 = err[min(len(err) - 1, int(math.ceil(0.95 * len(err))) - 1)]
            g = goal.get(n)
            within = (
                f"{sum(abs(r[n]['error']) <= g for r in rs)}/{len(rs)} / "
                f"{sum(abs(r[n]['error']) <= g for r in conv)}/{len(conv)}"
                if g
                else "-"
            )
            known = [r for r in rs if r[n]["ci_known"]]
            cov = sum(bool(r[n]["covered"]) for r in known)
            noise = [r for r in known if r[n].get("covered_noise") is not None]
            cov_n = f"{sum(bool(r[n]['covered_noise']) for r in noise)}/{len(noise)}" if noise else "-"
            ratios = sorted(
                abs(r[n]["table_shift"]) / ((r[n]["ci95"][1] - r[n]["ci95"][0]) / 2 - abs(r[n]["table_shift"]))
                for r in noise
                if r[n].get("table_shift") is not None
                and r[n]["ci95"][1] - r[n]["ci95"][0] > 2 * abs(r[n]["table_shift"])
            )
            rat = f"{ratios[len(ratios) // 2]:.2f}" if ratios else "-"
            L.append(
                f"| {n} | {100 * med:.2f} % | {100 * p95:.2f} % | {within} | {len(known)}/{len(rs)} | "
                f"{cov}/{len(known)} | {cov_n} | {rat} |"
            )
        L.append(f"mean fit time {sum(r['seconds'] for r in rs) / len(rs):.1f} s")
        L.append("")
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=40, help="cases per kind (seeds FIRST..N)")
    ap.add_argument("--kind", action="append", choices=["steps", "stop_and_go"], help="default: both")
    ap.add_argument("--no-initial", action="store_true", help="write the jobs without [initial]")
    ap.add_argument("--json", type=Path, help="write every case's result here")
    ap.add_argument(
        "--valve",
        choices=[v.value for v in fr.Valve],
        default=fr.Valve.TABLE.value,
        help="the rig's valve: the datasheet table interpolated bilinearly (default), the law the table "
        "samples, evaluated exactly (a diagnostic without valve mismatch), or the table interpolated by "
        "monotone cubics (pchip: a third interpolant); the job gets the same table with each",
    )
    ap.add_argument(
        "--free-valve-gain", action="store_true", help="also fit valve_gain (a multiplier on the table's flows)"
    )
    ap.add_argument("--first", type=int, default=1, help="first seed (to split the seeds over processes)")
    ap.add_argument(
        "--summary", type=Path, nargs="+", metavar="JSON", help="only print the summary of these --json files"
    )
    args = ap.parse_args(argv)
    if args.summary:
        print(summary([r for f in args.summary for r in json.loads(f.read_text(encoding="utf-8"))]))
        return 0
    kinds = args.kind or ["steps", "stop_and_go"]
    rows = []
    for kind in kinds:
        for seed in range(args.first, args.cases + 1):
            r = run_case(
                kind,
                seed,
                with_initial=not args.no_initial,
                valve=fr.Valve(args.valve),
                free_valve_gain=args.free_valve_gain,
            )
            rows.append(r)
            print(
                f"{kind} seed {seed}: converged {r['converged']}, "
                + ", ".join(f"{n} {100 * r[n]['error']:+.2f} %" for n in fr.FREE)
                + f" ({r['seconds']:.1f} s)",
                flush=True,
            )
            if args.json:
                args.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    print(summary(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
