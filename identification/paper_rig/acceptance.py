"""Acceptance checks 1 and 2 of the identification issue on the full campaign (prints numbers).

Run from the repository root (about a minute once the model is compiled):

    python identification/paper_rig/acceptance.py

1. Noiseless data from the fitted model itself (same spool model, same RK4 step, no noise):
   every free parameter recovered to 1 %, or flagged by the identifiability warning.
2. The committed noisy campaign (``job.toml``, steps and blocked-piston test) and the steps-only
   job (``job_steps.toml``): relative errors and whether each truth lies inside its 95 % CI.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from pgnn_casadi.identify import (
    CAMPAIGN_NOISE,
    PAPER_RIG_CAMPAIGN,
    FitResult,
    identify,
    load_job,
    make_identification_campaign,
)
from pgnn_casadi.plant import MODEL_PARAMETERS, parameter_vector
from pgnn_casadi.sim import SensorNoise

HERE = Path(__file__).resolve().parent
TRUTH = dict(zip(MODEL_PARAMETERS, parameter_vector(PAPER_RIG_CAMPAIGN.params), strict=True))


def show(title: str, res: FitResult) -> None:
    print(
        f"== {title}: converged {res.converged} after {res.iterations} iterations, "
        f"{res.seconds:.1f} s, variance factor {res.variance_factor:.3g}"
    )
    for n in res.names:
        lo, hi = res.ci95[n]
        err = res.estimates[n] / TRUTH[n] - 1
        inside = lo <= TRUTH[n] <= hi
        flag = "  FLAGGED poorly identifiable" if n in res.poorly_identifiable else ""
        print(
            f"  {n:6s} estimate {res.estimates[n]:.6g}  error {100 * err:+8.3f} %  "
            f"std. error {100 * res.std_error[n] / max(abs(res.estimates[n]), 1e-300):7.3g} %  "
            f"truth in 95 % CI: {inside}{flag}"
        )


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        rig = dataclasses.replace(PAPER_RIG_CAMPAIGN, noise=SensorNoise(pressure=0.0, velocity=0.0, position=0.0))
        job = make_identification_campaign(
            Path(tmp) / "noiseless", seed=1, rig=rig, stated_noise=CAMPAIGN_NOISE, max_step=1.25e-4
        )  # CIs at the sensor noise
        show("check 1: noiseless data from the model itself", identify(load_job(job)))
    show("check 2: noisy virtual rig, steps + blocked piston (job.toml)", identify(load_job(HERE / "job.toml")))
    show("noisy virtual rig, steps only (job_steps.toml)", identify(load_job(HERE / "job_steps.toml")))


if __name__ == "__main__":
    main()
