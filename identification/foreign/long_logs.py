"""Memory and time of ``pgnn-fit identify`` on long logs (issue 13, acceptance check 3).

A stop-and-go experiment of the independent rig (``foreign_rig.py``: pulses of 4-20 % in both
directions with rests between them, leakage drift, datasheet noise) at 1 kHz, 10 s and 100 s long,
same truth and seed; each is identified in a fresh process (``pgnn-fit identify`` as a user runs it,
the model compiled and cached beforehand), which reports its peak resident memory and the fit's
time. Check: the 100 s log within 1.5 GB peak, and its time within 2x of ten times the 10 s one.

    python identification/foreign/long_logs.py [--seconds 10 100] [--json FILE]

Figures vary with the machine's load: the two fits run one after the other, and the ratio is what
the check compares.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import foreign_rig as fr  # noqa: E402
import numpy as np  # noqa: E402

#: Seed of the truth, the initial values and the pulses (case 1 of the study's stop-and-go kind).
SEED = 1

_DRIVER = r"""
import json, resource, sys, time
from pgnn_casadi.identify import identify, load_job
job = load_job(sys.argv[1])
t0 = time.perf_counter()
res = identify(job)
sec = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
print(json.dumps({"seconds": sec, "peak_rss_bytes": rss, "converged": res.converged, "iterations": res.iterations,
                  "samples": int(sum(len(e.log) for e in job.experiments)), "unknowns": len(res.names),
                  "estimates": dict(res.estimates), "message": res.message}))
"""


def write_long_case(out: Path, seconds: float) -> dict:
    """The stop-and-go case of :data:`SEED`, ``seconds`` long, written as logs + job."""
    rng = np.random.default_rng(SEED)
    truth = fr.random_truth(rng)
    initial = fr.random_initial(truth, rng)
    rig = fr.ForeignRig(truth)
    logs = fr.stop_and_go(rig, rng, seconds=seconds)
    out.mkdir(parents=True, exist_ok=True)
    for name, cols in logs.items():
        (out / f"{name}.csv").write_text(fr.csv_text(cols, f"foreign rig, stop-and-go {seconds:g} s"), encoding="utf-8")
    (out / "valve.csv").write_text(fr.valve_csv_text(), encoding="utf-8")
    (out / "job.toml").write_text(fr.job_text(logs, initial), encoding="utf-8")
    return {"truth": truth, "initial": initial}


def measure(job: Path) -> dict:
    """Fit ``job`` in a fresh process; its peak RSS and fit time."""
    env = dict(os.environ)
    proc = subprocess.run(
        [sys.executable, "-c", _DRIVER, str(job)], capture_output=True, text=True, env=env, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"the fit of {job} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, nargs="+", default=[10.0, 100.0])
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    rows = {}
    with tempfile.TemporaryDirectory(prefix="pgnn_long_") as tmp:
        jobs = {}
        for s in args.seconds:
            t0 = time.perf_counter()
            case = write_long_case(Path(tmp) / f"s{s:g}", s)
            jobs[s] = (Path(tmp) / f"s{s:g}" / "job.toml", case)
            print(f"{s:g} s log simulated in {time.perf_counter() - t0:.1f} s", flush=True)
        measure(jobs[args.seconds[0]][0])  # compile and cache the model's Functions once
        for s in args.seconds:
            r = measure(jobs[s][0])
            truth = jobs[s][1]["truth"]
            r["errors"] = {n: r["estimates"][n] / truth[n] - 1.0 for n in truth}
            rows[f"{s:g}"] = r
            print(
                f"{s:g} s at 1 kHz: {r['samples']} samples, peak RSS {r['peak_rss_bytes'] / 2**20:.0f} MiB, "
                f"fit {r['seconds']:.1f} s, {r['iterations']} iterations, converged {r['converged']}; errors "
                + ", ".join(f"{n} {100 * e:+.2f} %" for n, e in r["errors"].items()),
                flush=True,
            )
    if len(args.seconds) >= 2:
        a, b = (f"{s:g}" for s in args.seconds[:2])
        ratio = rows[b]["seconds"] / (rows[a]["seconds"] * args.seconds[1] / args.seconds[0])
        print(
            f"time of the {b} s log / ({args.seconds[1] / args.seconds[0]:g} x the {a} s one): {ratio:.2f} (goal <= 2)"
        )
        rows["time_ratio"] = ratio
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
