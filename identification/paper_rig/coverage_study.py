"""Coverage study of the paper_rig campaign: refit the campaign for many noise seeds.

Run from the repository root (takes about 20 s per seed once the model is compiled):

    python identification/paper_rig/coverage_study.py --seeds 20 --spool rig
    python identification/paper_rig/coverage_study.py --seeds 20 --spool zeta07

It prints one line per seed (relative errors, and whether each truth lies in its 95 % CI) and a
summary: per parameter the fraction of seeds whose CI covers the truth and the mean |error|.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np

from pgnn_casadi.identify import (
    CAMPAIGN_MAX_STEP,
    PAPER_RIG_CAMPAIGN,
    SpoolChoice,
    identify,
    load_job,
    make_identification_campaign,
    spool_tau,
)
from pgnn_casadi.plant import MODEL_PARAMETERS, SpoolDynamics, parameter_vector

SPOOLS = {
    "rig": SpoolChoice.SAME_AS_RIG,  # the rig's own spool (the committed job)
    "zeta07": SpoolDynamics.second_order(60.0, 0.7),  # datasheet f_n, damping guessed 0.7
    "fn55": SpoolDynamics.second_order(55.0, 0.8),  # f_n 8 % low
    "first_order": SpoolDynamics.first_order(spool_tau(PAPER_RIG_CAMPAIGN.spool)),  # 2 zeta / omega
    "none": None,  # spool lag not modelled
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20, help="number of noise seeds (1..N)")
    ap.add_argument("--spool", choices=sorted(SPOOLS), default="rig", help="spool model declared in the job")
    ap.add_argument("--steps-only", action="store_true", help="fit job_steps.toml (no blocked-piston test)")
    ap.add_argument(
        "--rig-step",
        type=float,
        default=None,
        help="RK4 step (s) of the virtual rig (default 1/32 ms; 1.25e-4 = the fitted model's)",
    )
    ap.add_argument("--json", type=Path, default=None, help="also write the per-seed results here")
    args = ap.parse_args()
    rig = PAPER_RIG_CAMPAIGN
    max_step = CAMPAIGN_MAX_STEP if args.rig_step is None else args.rig_step
    truth = dict(zip(MODEL_PARAMETERS, parameter_vector(rig.params), strict=True))
    rows = []
    for seed in range(1, args.seeds + 1):
        with tempfile.TemporaryDirectory() as tmp:
            job_path = make_identification_campaign(
                Path(tmp) / "c", seed=seed, rig=rig, declared_spool=SPOOLS[args.spool], max_step=max_step
            )
            if args.steps_only:
                job_path = job_path.with_name("job_steps.toml")
            res = identify(load_job(job_path))
        row = {
            "seed": seed,
            "converged": res.converged,
            "variance_factor": res.variance_factor,
            "error": {n: res.estimates[n] / truth[n] - 1 for n in res.names},
            "covered": {n: bool(res.ci95[n][0] <= truth[n] <= res.ci95[n][1]) for n in res.names},
            "rel_se": {n: res.std_error[n] / max(abs(res.estimates[n]), 1e-300) for n in res.names},
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    names = list(rows[0]["error"])
    print(
        f"spool declared: {args.spool}; seeds: {len(rows)}; all converged: "
        f"{all(r['converged'] for r in rows)}; mean variance factor "
        f"{np.mean([r['variance_factor'] for r in rows]):.3g}"
    )
    print(f"all five truths covered in {sum(all(r['covered'].values()) for r in rows)}/{len(rows)} seeds")
    for n in names:
        cov = np.mean([r["covered"][n] for r in rows])
        err = np.mean([abs(r["error"][n]) for r in rows])
        se = np.mean([r["rel_se"][n] for r in rows])
        print(
            f"  {n:6s} coverage {100 * cov:5.1f} %   mean |error| {100 * err:7.3f} %   "
            f"mean reported rel. std. error {100 * se:7.3f} %"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
