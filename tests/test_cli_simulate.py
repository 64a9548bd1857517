"""``pgnn-fit`` and ``pgnn-fit simulate``: help texts (check 8), round trip through the CLI (check 8),
refused writes (check 7), input profiles, initial states and error handling.

The CLI runs in-process through :func:`pgnn_casadi.cli.main`; one test runs the installed console
script to prove the entry point exists.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pgnn_casadi.cli import build_parser, main
from pgnn_casadi.sim import Simulator, read_log, write_log


def _subparsers(parser: argparse.ArgumentParser) -> argparse._SubParsersAction:
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action


def _help_of(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 0
    return capsys.readouterr().out


# ------------------------------------------------------------------------------ help (check 8)
def test_top_level_help_describes_every_option_and_command(capsys: pytest.CaptureFixture[str]) -> None:
    parser = build_parser()
    text = _help_of(["--help"], capsys)
    assert text == parser.format_help()
    sub = _subparsers(parser)
    for action in parser._actions:
        if action is sub:
            continue
        assert action.help and action.help != argparse.SUPPRESS, action.option_strings
        for opt in action.option_strings:
            assert opt in text
    assert sub.choices, "no subcommands registered"
    for choice in sub._choices_actions:  # the COMMAND list: every subcommand with its help
        assert choice.help, f"subcommand {choice.dest} has no help text"
        assert choice.dest in text
    assert "simulate" in sub.choices


def test_simulate_help_describes_every_option(capsys: pytest.CaptureFixture[str]) -> None:
    sim_parser = _subparsers(build_parser()).choices["simulate"]
    text = _help_of(["simulate", "--help"], capsys)
    assert sim_parser.description and sim_parser.description.split()[0] in text
    options = [a for a in sim_parser._actions if a.option_strings]
    for action in options:
        assert action.help and action.help != argparse.SUPPRESS, action.option_strings
        for opt in action.option_strings:
            assert opt in text, opt
        for choice in action.choices or ():
            assert str(choice) in text
    # the options named in the issue, plus the built-in profile
    assert {a.dest for a in options} >= {
        "config",
        "params",
        "input",
        "init",
        "fs",
        "out",
        "force",
        "profile",
        "u",
        "duration",
    }


@pytest.mark.slow
def test_console_script_prints_help() -> None:
    path = os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")])
    exe = shutil.which("pgnn-fit", path=path)
    assert exe, "the pgnn-fit console script is not installed next to this Python"
    res = subprocess.run([exe, "simulate", "--help"], capture_output=True, text=True, timeout=120, check=False)
    assert res.returncode == 0, res.stderr
    assert "--config" in res.stdout and "--out" in res.stdout


# ------------------------------------------------------------------------------ round trip
def test_simulate_writes_a_log_that_reproduces_itself(
    tmp_path: Path, free_sim: Simulator, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs" / "step.csv"
    rc = main(
        [
            "simulate",
            "--config",
            "free",
            "--duration",
            "0.3",
            "--u",
            "20",
            "--t-step",
            "0.05",
            "--init",
            "x_mm=-100,pA_bar=6",
            "--out",
            str(out),
        ]
    )
    assert rc == 0
    assert "wrote" in capsys.readouterr().err
    tr = read_log(out)
    assert tr.metadata["config"] == "free" and tr.metadata["source"] == "pgnn-fit simulate"
    again = write_log(tr, tmp_path / "again.csv")
    assert again.read_bytes() == out.read_bytes()  # byte-identical re-write
    assert read_log(again).equals(tr)
    # the CLI log is the simulator's trajectory, bit for bit
    cfg = free_sim.config
    u = np.where(np.arange(300) / 1000.0 >= 0.05 - 1e-12, 20.0, 0.0)
    direct = free_sim.run({"u": u}, x0=cfg.state(x=-0.1, pA=6e5))
    assert tr.columns == direct.columns
    for column in direct.columns:
        np.testing.assert_array_equal(tr[column], direct[column], err_msg=column)
    np.testing.assert_array_equal(tr.t, direct.t)
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size < 500_000


# ------------------------------------------------------------------------------ refused writes
def test_simulate_refuses_to_overwrite(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "log.csv"
    png = out.with_suffix(".png")
    old = b"# an earlier experiment\nt_s,u_pct\n0,1\n1,2\n"
    out.write_bytes(old)
    argv = ["simulate", "--config", "free", "--duration", "0.05", "--out", str(out)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "pgnn-fit: error:" in err and "log.csv exists; refusing to overwrite it (use --force)" in err
    assert out.read_bytes() == old and not png.exists()

    # an existing PNG alone also blocks the run, and the log is not written
    out.unlink()
    png.write_bytes(b"old png")
    assert main(argv) == 2
    assert "log.png exists" in capsys.readouterr().err
    assert not out.exists() and png.read_bytes() == b"old png"

    assert main(argv + ["--force"]) == 0
    assert read_log(out).metadata["config"] == "free" and png.read_bytes() != b"old png"


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--params", "nowhere.toml"], "parameter file nowhere.toml: not found"),
        (["--init", "y_mm=3"], "--init: unknown key 'y_mm'"),
        (["--init", "F_N=3"], "--init: F_N is not a state of this configuration"),
        (["--init", "x_mm"], "--init: expected KEY=VALUE"),
        (["--duration", "0"], "--duration must be positive"),
        (["--u", "nan"], "--u nan: give a finite number"),
        (["--u", "inf"], "--u inf: give a finite number"),
        (["--init", "x_mm=-300"], "x_mm=-300 mm is outside the stroke (+-170 mm"),
        (["--init", "pA_bar=-1"], "pressures are absolute and cannot be negative"),
        (["--init", "v_mm_s=nan"], "must be a finite number"),
        (["--F-ext", "nan"], "--F-ext nan: give a finite number"),
        (["--config", "prescribed", "--x-mm", "400"], "the prescribed position reaches 400 mm"),
        (["--refine", "7"], "--refine 7: refine must be an integer number of levels from 0 to 4"),
    ],
)
def test_simulate_errors_write_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], message: str
) -> None:
    out = tmp_path / "log.csv"
    assert main(["simulate", "--config", "free", "--duration", "0.05", "--out", str(out), *extra]) == 2
    assert message in capsys.readouterr().err
    assert os.listdir(tmp_path) == []


def test_simulate_refuses_a_bad_input_profile(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    profile = tmp_path / "profile.csv"
    profile.write_text("t_s,u_pct\n0,0\n0.1,nan\n", encoding="utf-8")
    out = tmp_path / "log.csv"
    assert main(["simulate", "--config", "free", "--input", str(profile), "--out", str(out)]) == 2
    assert "profile.csv, line 3, column u_pct" in capsys.readouterr().err
    assert not out.exists()


def test_simulate_refine_rests_at_the_stroke_end(tmp_path: Path) -> None:
    """Into the +170 mm stop at 30 % with the valve open: --refine 0 settles into RK4's numerical
    limit cycle there (the chamber's pressure mode is too fast for 0.125 ms); the default (three
    levels) and --refine 2 refine the steps and the piston rests at the stop (simulation guide,
    Refinement)."""
    v_end = {}
    for refine in (None, 0, 2):
        out = tmp_path / f"end_{refine}.csv"
        argv = ["simulate", "--config", "free", "--u", "30", "--t-step", "0", "--duration", "0.3"]
        argv += ["--init", "x_mm=160,v_mm_s=0,pA_bar=5,pB_bar=5", "--out", str(out)]
        argv += [] if refine is None else ["--refine", str(refine)]
        assert main(argv) == 0
        log = read_log(out)
        v_end[refine] = float(np.abs(log["v_mm_s"][-50:]).max())
        assert log["x_mm"][-1] > 169.9
    assert max(v_end[None], v_end[2]) < 0.1 < v_end[0], v_end


# ------------------------------------------------------------------------------ input profiles
def test_input_profile_is_held_between_rows(tmp_path: Path) -> None:
    profile = tmp_path / "profile.csv"
    profile.write_text(
        "# a logged external force\nt_s,u_pct,F_ext_N\n0,0,0\n0.05,20,0\n0.1,20,800\n0.2,10,800\n", encoding="utf-8"
    )
    out = tmp_path / "log.csv"
    assert main(["simulate", "--config", "free", "--input", str(profile), "--out", str(out)]) == 0
    tr = read_log(out)
    assert len(tr) == 201 and tr.t[-1] == pytest.approx(0.2)
    t = tr.t
    np.testing.assert_array_equal(tr["u_pct"], np.select([t < 0.05 - 1e-9, t < 0.2 - 1e-9], [0, 20], 10))
    np.testing.assert_array_equal(tr["F_ext_N"], np.where(t < 0.1 - 1e-9, 0.0, 800.0))


def test_rig_and_prescribed_from_the_cli(tmp_path: Path) -> None:
    profile = tmp_path / "rig_in.csv"
    profile.write_text("t_s,u_pct,v_mm_s\n0,5,0\n0.02,5,20\n0.05,5,20\n", encoding="utf-8")
    out = tmp_path / "rig.csv"
    assert main(["simulate", "--config", "rig", "--input", str(profile), "--init", "x_mm=-50", "--out", str(out)]) == 0
    tr = read_log(out)
    assert {"pA2_bar", "pB2_bar", "u2_pct", "F2_N", "v2_mm_s", "F_N"} <= set(tr.columns)
    assert tr["x_mm"][0] == -50.0 and tr["v2_mm_s"][-1] == 20.0

    blocked = tmp_path / "blocked.csv"
    blocked.write_text("t_s,u_pct,x_mm\n0,5,10\n0.05,5,10\n", encoding="utf-8")
    out = tmp_path / "prescribed.csv"
    assert main(["simulate", "--config", "prescribed", "--input", str(blocked), "--out", str(out)]) == 0
    tr = read_log(out)
    assert np.all(tr["x_mm"] == 10.0)
    assert np.abs(tr["v_mm_s"]).max() < 1e-9  # v from the gradient of x (round-off only)
    assert np.all(np.diff(tr["pA_bar"]) >= 0) and tr["pA_bar"][-1] > 20.0  # blocked piston fills


@pytest.mark.parametrize(
    ("value", "message"),
    [
        ("1000", "expected two numbers LO,HI"),
        ("1,2,3", "expected two numbers LO,HI"),
        ("a,b", "expected comma-separated numbers"),
    ],
)
def test_dataset_force_range_needs_two_numbers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], value: str, message: str
) -> None:
    out = tmp_path / "d.csv"
    assert main(["dataset", "pgnn", "--force-range", value, "--out", str(out)]) == 2
    assert message in capsys.readouterr().err and not out.exists()
