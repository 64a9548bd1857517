"""Bad inputs a user's own logs and files bring (issue 13, check 5): each gives a clear error
naming the file, row or parameter and the fix, through the CLI as well (exit status, no traceback)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from test_identify import GOOD_JOB, _write_job

from pgnn_casadi.cli import main
from pgnn_casadi.errors import PgnnError
from pgnn_casadi.identify import load_job
from pgnn_casadi.plant import ValveCharacteristic, load_parameters
from pgnn_casadi.sim import read_log

# table_check=False where the valve table check is not what a test is about: it refits with a second
# model and doubles a fit's time (tests/test_valve_interpolation.py and the CLI contract test keep it)


def _log_text(tmp: Path) -> list[str]:
    _write_job(tmp, GOOD_JOB)
    return (tmp / "step_14.csv").read_text().splitlines()


def _cli_error(tmp: Path, body: str, capsys) -> str:
    job = tmp / "job.toml"
    job.write_text(body, encoding="utf-8")
    status = main(["identify", str(job), "--out", str(tmp / "out"), "--no-plots"])
    err = capsys.readouterr().err
    assert status != 0 and "Traceback" not in err
    return err


def test_time_column_in_milliseconds(tmp_path, capsys):
    lines = _log_text(tmp_path)
    out = [lines[0]] if lines[0].startswith("#") else []
    for ln in lines:
        if ln.startswith("#"):
            continue
        if ln.startswith("t_s"):
            out.append(ln)
            continue
        f = ln.split(",")
        f[0] = repr(float(f[0]) * 1000.0)
        out.append(",".join(f))
    (tmp_path / "step_14.csv").write_text("\n".join(out) + "\n")
    err = _cli_error(tmp_path, GOOD_JOB, capsys)
    assert "milliseconds" in err and "step_14.csv" in err


def test_too_few_rows(tmp_path, capsys):
    lines = _log_text(tmp_path)
    data = [i for i, ln in enumerate(lines) if ln and not ln.startswith("#") and not ln.startswith("t_s")]
    (tmp_path / "step_14.csv").write_text("\n".join(lines[: data[0]] + lines[data[0] : data[0] + 3]) + "\n")
    err = _cli_error(tmp_path, GOOD_JOB, capsys)
    assert "only 3 samples" in err and "step_14.csv" in err


def test_a_gap_in_the_log_names_where_it_is(tmp_path, capsys):
    lines = _log_text(tmp_path)
    data = [i for i, ln in enumerate(lines) if ln and not ln.startswith("#") and not ln.startswith("t_s")]
    del lines[data[20] : data[23]]  # samples 21-23 lost: a step of four sample periods after sample 20
    (tmp_path / "step_14.csv").write_text("\n".join(lines) + "\n")
    err = _cli_error(tmp_path, GOOD_JOB, capsys)
    assert "not sampled at a constant rate" in err and "step_14.csv" in err
    assert "between samples 20 and 21" in err, err


def test_a_sample_beyond_any_physical_range_names_file_sample_and_column(tmp_path, capsys):
    lines = _log_text(tmp_path)
    data = [i for i, ln in enumerate(lines) if ln and not ln.startswith("#") and not ln.startswith("t_s")]
    header = next(ln for ln in lines if ln.startswith("t_s")).split(",")
    f = lines[data[10]].split(",")
    f[header.index("pA_bar")] = "1e300"
    lines[data[10]] = ",".join(f)
    (tmp_path / "step_14.csv").write_text("\n".join(lines) + "\n")
    err = _cli_error(tmp_path, GOOD_JOB, capsys)
    assert "step_14.csv" in err and "sample 11" in err and "pA_bar" in err and "experiment ?" not in err


def _scale_column(lines: list[str], column: str, factor: float) -> list[str]:
    header = next(ln for ln in lines if ln.startswith("t_s")).split(",")
    j = header.index(column)
    out = []
    for ln in lines:
        if ln and not ln.startswith("#") and not ln.startswith("t_s"):
            f = ln.split(",")
            f[j] = repr(float(f[j]) * factor)
            ln = ",".join(f)
        out.append(ln)
    return out


@pytest.mark.parametrize(
    ("column", "factor", "says"),
    [
        ("v_mm_s", 1e-3, "a velocity in m/s is 1000 times too small"),  # v logged in m/s
        ("x_mm", 1e-3, "a position in m is 1000 times too small"),  # x logged in m
        ("v_mm_s", -1.0, "opposite sign"),  # another sign convention for v
    ],
)
def test_a_velocity_that_disagrees_with_the_position_names_the_unit(tmp_path, capsys, column, factor, says):
    """A new user's log with v in m/s got "the model's sensitivities overflow at every start", nothing
    about the column; the slope of x against v (1 for a consistent log) now names it."""
    lines = _log_text(tmp_path)
    (tmp_path / "step_14.csv").write_text("\n".join(_scale_column(lines, column, factor)) + "\n")
    err = _cli_error(tmp_path, GOOD_JOB, capsys)
    assert "step_14.csv" in err and "v_mm_s" in err and says in err, err


def test_a_consistent_log_passes_the_velocity_check(tmp_path):
    """The same log unchanged, and with v 20 % off (a sensor's gain error is no unit error), loads."""
    lines = _log_text(tmp_path)
    load_job(tmp_path / "job.toml")
    (tmp_path / "step_14.csv").write_text("\n".join(_scale_column(lines, "v_mm_s", 1.2)) + "\n")
    load_job(tmp_path / "job.toml")


def test_a_clamped_piston_with_a_noisy_velocity_sensor_is_not_checked():
    """20 s of a clamped piston: x constant, v white noise of 0.2 mm/s (its absolute values sum to
    3 mm, its integral wanders by hundredths of a millimetre): no motion, so no unit check."""
    from pgnn_casadi.identify._job import check_velocity_against_position
    from pgnn_casadi.sim import Trajectory

    t = np.arange(20000) * 1e-3
    v = np.random.default_rng(3).normal(0.0, 2e-4, t.size)
    check_velocity_against_position(Trajectory.from_si(t, {"x": np.full(t.size, -0.1), "v": v}), "blocked.csv")


@pytest.mark.parametrize(("sep", "word"), [(";", "semicolon"), ("\t", "tab")])
def test_delimiter_hint(tmp_path, sep, word):
    p = tmp_path / "log.csv"
    p.write_text(f"t_s{sep}u_pct{sep}v_mm_s\n0{sep}0{sep}0\n0.001{sep}0{sep}0\n")
    with pytest.raises(PgnnError, match=f"{word}-delimited"):
        read_log(p)


def test_delimiter_hint_for_a_valve_table_and_a_time_column_in_ms(tmp_path):
    v = tmp_path / "valve.csv"
    v.write_text("u_pct;dp_bar;Q_lpm\n0;10;0\n100;10;40\n")
    with pytest.raises(PgnnError, match=r"valve\.csv.*semicolon-delimited"):
        ValveCharacteristic.from_csv(v)
    p = tmp_path / "log.csv"
    p.write_text("t_ms,u_pct,v_mm_s\n0,0,0\n1,0,0\n")
    with pytest.raises(PgnnError, match=r"rename the column t_s and divide its values by 1000"):
        read_log(p)


def test_names_that_write_the_same_figure_file(tmp_path, capsys):
    body = GOOD_JOB.replace('file = "step_14.csv"', 'file = "step_14.csv"\nname = "Lauf ä"')
    body += '\n[[experiment]]\nfile = "step_14.csv"\nname = "Lauf ö"\nkind = "free"\nfit = ["v_mm_s"]\n'
    body += 'initial_state = { v = "0 m/s" }\n'
    _write_job(tmp_path, GOOD_JOB)
    err = _cli_error(tmp_path, body, capsys)
    assert "Lauf ä" in err and "Lauf ö" in err and "figure" in err


@pytest.mark.parametrize(("key", "value"), [("m", "1e300 kg"), ("beta", "1e-300 Pa")])
def test_implausible_parameter_magnitudes(tmp_path, key, value):
    p = tmp_path / "params.toml"
    p.write_text(f'base = "paper"\n{key} = "{value}"\n')
    with pytest.raises(PgnnError, match=rf"{key} = .*no hydraulic cylinder"):
        load_parameters(p)


def test_valve_table_with_a_point_far_off_its_neighbours(tmp_path):
    v = ValveCharacteristic.from_csv(Path(load_parameters("paper").valve.source))
    u, dp = np.array(v.u_pct), np.array(v.dp_bar)
    Q = np.array(v.Q_lpm)
    Q[u.size // 2, dp.size // 2] *= 5.0  # one typo
    rows = ["u_pct,dp_bar,Q_lpm"] + [f"{a:g},{b:g},{Q[i, j]:.6f}" for i, a in enumerate(u) for j, b in enumerate(dp)]
    p = tmp_path / "valve.csv"
    p.write_text("\n".join(rows) + "\n")
    with pytest.raises(PgnnError, match=r"not monotone.*typo"):
        ValveCharacteristic.from_csv(p)


def test_valve_table_whose_flow_falls_as_the_valve_opens(tmp_path, capsys):
    """Two openings' rows swapped (flow not monotone in u): refused, naming the file, both grid
    points and the fix; through ``pgnn-fit identify`` as an error without a traceback."""
    v = ValveCharacteristic.from_csv(Path(load_parameters("paper").valve.source))
    u, dp = np.array(v.u_pct), np.array(v.dp_bar)
    Q = np.array(v.Q_lpm)
    k = u.size - 3
    Q[[k, k + 1]] = Q[[k + 1, k]]
    rows = ["u_pct,dp_bar,Q_lpm"] + [f"{a:g},{b:g},{Q[i, j]:.6f}" for i, a in enumerate(u) for j, b in enumerate(dp)]
    p = tmp_path / "valve.csv"
    p.write_text("\n".join(rows) + "\n")
    with pytest.raises(PgnnError, match=r"valve\.csv.*not monotone in u_pct.*u_pct = .*u_pct = .*typo"):
        ValveCharacteristic.from_csv(p)
    _write_job(tmp_path, GOOD_JOB)
    err = _cli_error(tmp_path, 'valve = "valve.csv"\n' + GOOD_JOB, capsys)
    assert "valve.csv" in err and "not monotone in u_pct" in err


def test_a_fit_that_never_moves_is_not_converged():
    """A start where the outputs do not depend on the parameters (friction far above any force in the
    log: the simulated piston never moves) must not be reported converged."""
    import dataclasses

    from test_identify import PS, step_experiments

    from pgnn_casadi.identify import FitOptions, IdentificationJob, identify

    exps = step_experiments(fs=500.0, max_step=2.5e-4, n=120, amps=(10.0,))
    job = IdentificationJob.build(
        PS,
        ("sigma", "F_c0"),
        exps,
        initial={"sigma": 2000.0, "F_c0": 50000.0},
        bounds={"sigma": (0.0, 1e6), "F_c0": (0.0, 1e6)},
        options=FitOptions(jit=False, max_step=2.5e-4, table_check=False, prefit=False),
    )
    res = identify(job)
    assert not res.converged
    assert all(np.isnan(res.std_error[n]) for n in res.names)  # unknown, never zero width
    assert dataclasses.asdict  # keep the import used


def test_load_job_still_accepts_the_shipped_campaign():
    job = load_job(Path(__file__).parents[1] / "identification" / "paper_rig" / "job.toml")
    assert job.initial_given == ("sigma", "F_c0", "F_s0", "c_s", "C_i")


def test_an_unexpected_exception_is_reported_as_a_bug_without_traceback(monkeypatch, capsys):
    """A bug of the toolkit (any exception that is not a PgnnError, OSError or Ctrl-C) gives
    ``pgnn-fit: internal error: ...`` and exit status 3, never a traceback or the status 1 that
    ``identify`` uses for "written, not converged"; ``PGNN_DEBUG=1`` re-raises it."""
    import argparse

    import pgnn_casadi.cli as cli

    def broken(_args):
        raise ValueError("cannot reshape array of size 0")

    def parser():
        p = argparse.ArgumentParser(prog="pgnn-fit")
        p.set_defaults(handler=broken)
        return p

    monkeypatch.setattr(cli, "build_parser", parser)
    monkeypatch.delenv("PGNN_DEBUG", raising=False)
    assert cli.main([]) == 3
    err = capsys.readouterr().err
    assert err.startswith("pgnn-fit: internal error: ValueError: cannot reshape") and "Traceback" not in err
    assert "report" in err
    monkeypatch.setenv("PGNN_DEBUG", "1")
    with pytest.raises(ValueError):
        cli.main([])
