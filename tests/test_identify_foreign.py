"""The foreign-data study in small (issue 13): logs from the independent rig of
``identification/foreign/foreign_rig.py`` (tanh friction, bilinear valve table with spool overlap,
leakage drift in the rests, datasheet noise, a clean quantised encoder), random truth within +-50 %
of Table 2, a job written from the manual without ``[initial]``. The full study is
``identification/foreign/study.py``."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "identification" / "foreign"))

import foreign_rig as fr

from pgnn_casadi.identify import identify, load_job
from pgnn_casadi.identify._prefit import prefit


def _case(tmp: Path, kind: str, seed: int = 1) -> dict:
    """A short case (steps of 0.4 s after 0.2 s rests, or 1.5 s of stop-and-go) without [initial]."""
    rng = np.random.default_rng(seed)
    truth = fr.random_truth(rng)
    fr.random_initial(truth, rng)  # the study's draw order: same truth and noise as its case
    rig = fr.ForeignRig(truth)
    logs = (
        fr.step_campaign(rig, rng, rest=0.2, duration=0.4) if kind == "steps" else fr.stop_and_go(rig, rng, seconds=1.5)
    )
    for name, cols in logs.items():
        (tmp / f"{name}.csv").write_text(fr.csv_text(cols, f"foreign rig, {kind} seed {seed}"), encoding="utf-8")
    (tmp / "valve.csv").write_text(fr.valve_csv_text(), encoding="utf-8")
    (tmp / "job.toml").write_text(fr.job_text(logs, None), encoding="utf-8")
    return truth


def test_the_prefit_finds_friction_and_leakage_from_the_data_alone(tmp_path):
    """No guess needed: the force balance on the sliding samples and the pressure drift in the rests
    give sigma, F_c0 within 5 % and C_i within 10 % of the foreign rig's truth, before any simulation."""
    truth = _case(tmp_path, "steps")
    pre = prefit(load_job(tmp_path / "job.toml"))
    assert pre is not None
    for n, tol in (("sigma", 0.05), ("F_c0", 0.05), ("C_i", 0.10)):
        assert abs(pre.values[n] / truth[n] - 1) <= tol, (n, pre.values[n], truth[n])


@pytest.mark.slow
def test_stop_and_go_without_initial_values(tmp_path):
    """Pulses both ways with rests between them, no [initial]: converged from the pre-fit, sigma and
    F_c0 within 3 %, C_i within 10 %; every interval either known (finite, positive width) or
    unknown with the reason as the first warning, none of zero width."""
    truth = _case(tmp_path, "stop_and_go")
    res = identify(load_job(tmp_path / "job.toml"))
    assert res.converged, res.message
    assert res.start == "pre-fit"
    for n, tol in (("sigma", 0.03), ("F_c0", 0.03), ("C_i", 0.10)):
        assert abs(res.estimates[n] / truth[n] - 1) <= tol, (n, res.estimates[n], truth[n])
    unknown = [n for n in res.names if math.isnan(res.std_error[n])]
    for n in res.names:
        lo, hi = res.ci95[n]
        if n in unknown:
            assert math.isnan(lo) and math.isnan(hi)
        else:
            assert hi > lo
    if unknown:
        assert res.warnings[0].startswith("confidence intervals unknown:")
    # a right fit on foreign data agrees with the force balance and the leakage drift of its logs
    assert {"force", "leakage"} <= {c.balance.value for c in res.balance_checks}
    assert not any(c.contradicts for c in res.balance_checks), res.balance_checks
    assert not any("contradicts what the logs measure" in w for w in res.warnings)


def test_a_velocity_only_fit_through_the_rests(tmp_path, capsys):
    """One step of the foreign rig fitted on the velocity alone (a user's first try): the rest before
    the step is a slow window that fits only pressures, so it has no fitted row; the CLI fits, writes
    and exits without a traceback (it used to end in a numpy reshape error, exit status 1)."""
    from pgnn_casadi.cli import main

    _case(tmp_path, "steps", seed=3)
    step = sorted(tmp_path.glob("step_p*.csv"))[0].name
    (tmp_path / "v_only.toml").write_text(
        'params = "paper"\nvalve = "valve.csv"\nfree = ["sigma", "F_c0", "C_i"]\n'
        '[noise]\npA_bar = "0.05 bar"\nv_mm_s = "0.2 mm/s"\n'
        f'[[experiment]]\nfile = "{step}"\nfit = ["v_mm_s"]\nx0 = ["pA", "pB"]\n'
        'initial_state = { v = "0 m/s" }\n',
        encoding="utf-8",
    )
    rc = main(["identify", str(tmp_path / "v_only.toml"), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc in (0, 1) and "Traceback" not in err, err
    assert (tmp_path / "out" / "params.json").is_file()


def test_a_clamped_piston_without_its_inputs_is_told_to_give_v_zero(tmp_path):
    """The foreign rig's blocked-piston log as a prescribed motion without ``inputs``: the logged
    (noisy) velocity drives the simulated pressures, the residuals exceed the noise, and the warning
    names the fix (a new user's case); with ``v = "0 m/s"`` that warning is absent."""
    _case(tmp_path, "steps", seed=3)
    body = (
        'params = "paper"\nvalve = "valve.csv"\nfree = ["C_i"]\n'
        '[noise]\npA_bar = "0.05 bar"\npB_bar = "0.05 bar"\nv_mm_s = "0.2 mm/s"\n'
        '[spool]\nf_n = "60 Hz"\nzeta = 0.8\n'
        '[[experiment]]\nfile = "blocked.csv"\nkind = "prescribed_motion"\nfit = ["pA_bar", "pB_bar"]\n'
        'x0 = ["pA", "pB"]\n'
    )
    (tmp_path / "b.toml").write_text(body, encoding="utf-8")
    res = identify(load_job(tmp_path / "b.toml"))
    assert res.variance_factor > 2.0
    assert any('v = "0 m/s"' in w and "logged velocity" in w for w in res.warnings), res.warnings
    (tmp_path / "b0.toml").write_text(body + 'inputs = { x = "0 mm", v = "0 m/s" }\n', encoding="utf-8")
    res0 = identify(load_job(tmp_path / "b0.toml"))
    assert not any("logged velocity" in w for w in res0.warnings), res0.warnings


def test_x_in_x0_of_a_log_that_starts_at_rest_is_said_to_be_unused(tmp_path):
    """A new user listed x0 = ["x", "pA", "pB"] (every step log starts with a rest) and the report's
    initial states showed only the pressures, without a word on x: the first window of such a log
    is a rest with the pressures as its only states, and each slide starts at its logged position.
    The fit's warnings now say so per experiment; with x0 = ["pA", "pB"] there is no such warning."""
    from pgnn_casadi.identify._fit import _unused_x0
    from pgnn_casadi.identify._problem import Problem

    _case(tmp_path, "steps")
    job_text = (tmp_path / "job.toml").read_text(encoding="utf-8")
    assert 'x0 = ["pA", "pB"]' in job_text
    (tmp_path / "x.toml").write_text(job_text.replace('x0 = ["pA", "pB"]', 'x0 = ["x", "pA", "pB"]'), encoding="utf-8")
    for name, expect in (("job.toml", False), ("x.toml", True)):
        job = load_job(tmp_path / name)
        problem = Problem(job, jit=False, max_step=job.options.max_step)
        warned = _unused_x0(problem)
        free_logs = [e.name for e in job.experiments if "x" in e.estimate_x0]
        assert bool(warned) is expect, warned
        if expect:
            # one warning naming every such experiment
            assert len(warned) == 1 and "x (in x0) is not estimated" in warned[0], warned
            assert all(n in warned[0] for n in free_logs), warned


def test_a_position_measured_from_the_retracted_end_is_refused(tmp_path):
    """A new user's logs with x_mm read from the retracted end (+170 mm) loaded and fitted without a
    word (variance factor about 470); the step from x = +150 mm now lies beyond the stroke, and the
    error names the file, the sample and the fix."""
    from pgnn_casadi.errors import PgnnError

    _case(tmp_path, "steps")
    logs = sorted(p for p in tmp_path.glob("*.csv") if p.name != "valve.csv" and p.name != "blocked.csv")
    shifted = None
    for p in logs:
        lines = p.read_text(encoding="utf-8").splitlines()
        header_at = next(i for i, ln in enumerate(lines) if ln.startswith("t_s"))
        j = lines[header_at].split(",").index("x_mm")
        rows = [ln.split(",") for ln in lines[header_at + 1 :] if ln]
        if max(float(r[j]) for r in rows) > 100.0:  # a step that starts at the extended end
            for r in rows:
                r[j] = repr(float(r[j]) + 170.0)
            p.write_text("\n".join(lines[: header_at + 1] + [",".join(r) for r in rows]) + "\n", encoding="utf-8")
            shifted = p.name
            break
    assert shifted is not None
    with pytest.raises(PgnnError, match=r"subtract 170 mm") as info:
        load_job(tmp_path / "job.toml")
    assert shifted in str(info.value) and "x_mm" in str(info.value)
