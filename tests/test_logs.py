"""Data formats: the table of bad inputs (check 7), refused writes, and exact round trips (check 8).

Every bad input below must raise a specific :class:`~pgnn_casadi.errors.PgnnError` whose message
names the file and the offending line/column/parameter and says what to do. The table covers
experiment logs, parameter TOML files and valve tables.
"""

from __future__ import annotations

import os
import stat
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from pgnn_casadi.errors import (
    InputFileError,
    LogFormatError,
    OutputExistsError,
    ParameterError,
    PgnnError,
    UnitError,
    ValveTableError,
)
from pgnn_casadi.files import atomic_write_text
from pgnn_casadi.plant import PARAMETER_NAMES, load_parameters
from pgnn_casadi.sim import CHANNELS, Simulator, Trajectory, channel_for, read_log, write_log

LOG_HEADER = "t_s,u_pct,x_mm,pA_bar,pB_bar\n"
GOOD_ROWS = "0.000,0,0,5,5\n0.001,14,0.1,5.2,4.9\n0.002,14,0.2,5.4,4.8\n"


def _log(text: str) -> tuple[str, str]:
    return "log.csv", text


def _params(line: str) -> tuple[str, str]:
    return "params.toml", 'base = "paper"\n' + line


# (id, (file name, content), extra files, reader, exception, substrings that must appear)
BAD_INPUTS: list[tuple[str, tuple[str, str], dict[str, str], str, type[PgnnError], tuple[str, ...]]] = [
    (
        "log: missing t_s",
        _log("time,u_pct\n0,0\n1,14\n"),
        {},
        "log",
        LogFormatError,
        ("log.csv", "line 1", "no t_s column", "found time, u_pct"),
    ),
    (
        "log: unsorted time",
        _log(LOG_HEADER + "0.000,0,0,5,5\n0.002,14,0,5,5\n0.001,14,0,5,5\n"),
        {},
        "log",
        LogFormatError,
        (
            "log.csv",
            "line 4",
            "column t_s",
            "0.001",
            "does not increase",
            "line 3",
            "sort the rows and drop duplicates",
        ),
    ),
    (
        "log: duplicate time",
        _log(LOG_HEADER + "0.000,0,0,5,5\n0.000,14,0,5,5\n"),
        {},
        "log",
        LogFormatError,
        ("line 3", "column t_s", "strictly increasing"),
    ),
    (
        "log: NaN",
        _log(LOG_HEADER + "0.000,0,0,5,5\n0.001,14,0,nan,5\n"),
        {},
        "log",
        LogFormatError,
        ("log.csv", "line 3", "column pA_bar", "'nan' is not finite", "remove or interpolate"),
    ),
    (
        "log: not a number",
        _log(LOG_HEADER + "0.000,0,0,5,5\n0.001,14,0,5,5 bar\n"),
        {},
        "log",
        LogFormatError,
        ("line 3", "column pB_bar", "'5 bar' is not a number"),
    ),
    ("log: empty file", _log(""), {}, "log", LogFormatError, ("log.csv", "file is empty", "expected a header")),
    ("log: only comments", _log("# config: free\n\n# fs_hz: 1000\n"), {}, "log", LogFormatError, ("file is empty",)),
    (
        "log: one row",
        _log(LOG_HEADER + "0.000,0,0,5,5\n"),
        {},
        "log",
        LogFormatError,
        ("1 data row(s)", "at least 2 samples"),
    ),
    (
        "log: negative absolute pressure",
        _log(LOG_HEADER + "0.000,0,0,5,5\n0.001,14,0,5,-0.4\n"),
        {},
        "log",
        LogFormatError,
        ("log.csv", "line 3", "column pB_bar", "-0.4", "bar is negative", "pressures are absolute"),
    ),
    (
        "log: ragged row",
        _log(LOG_HEADER + "0.000,0,0,5,5\n0.001,14,0,5\n"),
        {},
        "log",
        LogFormatError,
        ("line 3", "4 fields, the header has 5"),
    ),
    (
        "log: missing u_pct",
        _log("t_s,x_mm\n0,0\n1,1\n"),
        {},
        "log",
        LogFormatError,
        ("line 1", "missing required column(s) u_pct"),
    ),
    (
        "log: duplicate column",
        _log("t_s,u_pct,u_pct\n0,0,0\n1,1,1\n"),
        {},
        "log",
        LogFormatError,
        ("line 1", "duplicate column 'u_pct'"),
    ),
    (
        "params: unknown unit",
        _params('sigma = "1800 N*s/mtr"\n'),
        {},
        "params",
        UnitError,
        ("params.toml", "sigma = '1800 N*s/mtr'", "unknown unit", '"2000 N*s/m"'),
    ),
    (
        "params: wrong dimension",
        _params('p_S = "55 m"\n'),
        {},
        "params",
        UnitError,
        ("params.toml", "p_S = '55 m'", "expected a pressure", "[length]"),
    ),
    (
        "params: missing unit (string)",
        _params('sigma = "1800"\n'),
        {},
        "params",
        UnitError,
        ("params.toml", "sigma = '1800'", "a unit is missing", 'sigma = "2000 N*s/m"'),
    ),
    (
        "params: missing unit (number)",
        _params("F_c0 = 400\n"),
        {},
        "params",
        UnitError,
        ("params.toml", "F_c0 = 400", "a unit is missing"),
    ),
    (
        "params: unknown name",
        _params('sigmaa = "1800 N*s/m"\n'),
        {},
        "params",
        ParameterError,
        ("params.toml", "unknown name(s) 'sigmaa'", "valid names: " + ", ".join(PARAMETER_NAMES)),
    ),
    (
        "params: negative chamber volume",
        _params('V_B0 = "0.05 L"\n'),
        {},
        "params",
        ParameterError,
        ("V_B0 - A_B*x", "<= 0 at x = +169.9 mm", "V_B0 must exceed"),
    ),
    (
        "params: non-positive area",
        _params('A_B = "0 mm^2"\n'),
        {},
        "params",
        ParameterError,
        ("A_B = 0.0", "must be positive", "rod-side area"),
    ),
    (
        "params: not TOML",
        _params('sigma = "1800 N*s/m\n'),
        {},
        "params",
        InputFileError,
        ("params.toml", "not valid TOML"),
    ),
    (
        "params: missing base file",
        ("params.toml", 'base = "nowhere.toml"\n'),
        {},
        "params",
        InputFileError,
        ("nowhere.toml", "not found", "built-in set (paper)"),
    ),
    (
        "valve: non-rectangular table",
        _params('[valve]\ntable = "valve.csv"\n'),
        {
            "valve.csv": "u_pct,dp_bar,Q_lpm\n"
            + "".join(f"{u},{d},{u * d}\n" for u in (0, 10, 20) for d in (0, 1, 2) if (u, d) != (20, 2))
        },
        "params",
        ValveTableError,
        (
            "valve.csv",
            "not rectangular",
            "3 openings x 3 pressure drops need 9 rows, found 8",
            "(u_pct=20.0, dp_bar=2.0)",
        ),
    ),
    (
        "valve: missing table file",
        _params('[valve]\ntable = "curves.csv"\n'),
        {},
        "params",
        ValveTableError,
        ("curves.csv", "file not found"),
    ),
    (
        "valve: empty table",
        _params('[valve]\ntable = "valve.csv"\n'),
        {"valve.csv": "# nothing\n"},
        "params",
        ValveTableError,
        ("valve.csv", "file is empty", "u_pct,dp_bar,Q_lpm"),
    ),
]

READERS: dict[str, Callable[[Path], object]] = {"log": read_log, "params": load_parameters}


@pytest.mark.parametrize(
    ("main", "extra", "reader", "error", "needles"),
    [case[1:] for case in BAD_INPUTS],
    ids=[case[0] for case in BAD_INPUTS],
)
def test_bad_inputs_fail_with_a_clear_message(
    tmp_path: Path,
    main: tuple[str, str],
    extra: dict[str, str],
    reader: str,
    error: type[PgnnError],
    needles: tuple[str, ...],
) -> None:
    name, text = main
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    for other, content in extra.items():
        (tmp_path / other).write_text(content, encoding="utf-8")
    with pytest.raises(error) as exc:
        READERS[reader](path)
    message = str(exc.value)
    for needle in needles:
        assert needle in message, f"{needle!r} not in {message!r}"
    assert len(BAD_INPUTS) >= 8


def test_log_messages_show_plain_numbers(tmp_path: Path) -> None:
    path = tmp_path / "log.csv"
    for rows in ("0.000,0,0,5,5\n0.002,14,0,5,5\n0.001,14,0,5,5\n", "0.000,0,0,5,5\n0.001,14,0,5,-0.4\n"):
        path.write_text(LOG_HEADER + rows, encoding="utf-8")
        with pytest.raises(LogFormatError) as exc:
            read_log(path)
        assert "np.float64" not in str(exc.value)


def test_missing_log_file(tmp_path: Path) -> None:
    with pytest.raises(LogFormatError, match=r"nothere.csv: file not found"):
        read_log(tmp_path / "nothere.csv")


# ------------------------------------------------------------------------------ refused writes
def _trajectory(n: int = 5) -> Trajectory:
    t = np.arange(n) * 1e-3
    return Trajectory.from_si(
        t, {"u": np.full(n, 14.0), "x": np.linspace(0, 1e-3, n), "pA": np.full(n, 5e5)}, {"config": "free"}
    )


def test_refused_write_leaves_the_old_file_byte_identical(tmp_path: Path) -> None:
    path = tmp_path / "run.csv"
    old = b"# precious: yes\nt_s,u_pct\n0,0\n1,1\n"
    path.write_bytes(old)
    before = sorted(os.listdir(tmp_path))
    for attempt in (
        lambda: write_log(_trajectory(), path),
        lambda: _trajectory().write(path),
        lambda: atomic_write_text(path, "new"),
    ):
        with pytest.raises(OutputExistsError, match=r"run.csv exists; refusing to overwrite it"):
            attempt()
        assert path.read_bytes() == old
    assert sorted(os.listdir(tmp_path)) == before  # no temporary files left behind
    write_log(_trajectory(), path, force=True)
    assert read_log(path).equals(_trajectory())


def test_failed_forced_write_keeps_the_old_file(tmp_path: Path) -> None:
    """A write that fails half-way (text that cannot be encoded) must not truncate the target."""
    path = tmp_path / "run.csv"
    path.write_bytes(b"old content\n")
    with pytest.raises(UnicodeEncodeError):
        atomic_write_text(path, "t_s\n" + "0\n" * 10000 + "\udc80", force=True)
    assert path.read_bytes() == b"old content\n"
    assert os.listdir(tmp_path) == ["run.csv"]


def test_written_files_get_the_usual_permissions(tmp_path: Path) -> None:
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    atomic = atomic_write_text(tmp_path / "atomic.txt", "x")
    assert stat.S_IMODE(atomic.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode)


# ------------------------------------------------------------------------------ round trips
def test_simulated_log_round_trip_is_exact(tmp_path: Path, free_sim: Simulator) -> None:
    cfg = free_sim.config
    W = np.column_stack([np.r_[np.zeros(20), np.full(180, 14.0)], np.linspace(0, 300, 200)])
    tr = free_sim.run(W, x0=cfg.state(x=-0.1), metadata={"experiment": "round trip: step"})
    first = tr.write(tmp_path / "a.csv")
    back = read_log(first)
    assert back.equals(tr)
    assert back.metadata == {"config": "free", "fs_hz": "1000", "params": "paper", "experiment": "round trip: step"}
    second = write_log(back, tmp_path / "b.csv")
    assert second.read_bytes() == first.read_bytes()
    # the values are the simulator's floats, bit for bit
    for column in tr.columns:
        assert np.array_equal(back[column], tr[column])


def test_round_trip_of_awkward_floats_and_unknown_columns(tmp_path: Path) -> None:
    t = np.array([0.0, 0.1, 0.30000000000000004, 1e-300 + 1.0, 2.5])
    odd = np.array([-0.0, 1e-310, -1.7976931348623157e308, 123456789.12345679, np.pi])
    tr = Trajectory(
        t,
        {"u_pct": odd, "segment": np.array([0.0, 0, 1, 1, -1]), "x_mm": odd[::-1]},
        {"note": "colons: fine, commas, too", "k": ""},
    )
    path = tr.write(tmp_path / "odd.csv")
    back = read_log(path)
    assert back.equals(tr)
    assert back.columns == ("u_pct", "segment", "x_mm")  # unknown column kept, order kept
    assert np.signbit(back["u_pct"][0])
    assert write_log(back, tmp_path / "odd2.csv").read_bytes() == path.read_bytes()


def test_reader_accepts_comments_blank_lines_bom_and_spaces(tmp_path: Path) -> None:
    text = (
        "\ufeff# config: rig\n# operator: A. N. Other\n#no colon here\n\n"
        " t_s , u_pct , v2_mm_s , pA2_bar \n0, 1, 40, 5\n# mid-file comment\n\n0.004, 2, 40, 6\n"
    )
    path = tmp_path / "rig.csv"
    path.write_text(text, encoding="utf-8")
    tr = read_log(path)
    assert tr.metadata == {"config": "rig", "operator": "A. N. Other"}
    assert tr.columns == ("u_pct", "v2_mm_s", "pA2_bar")
    assert tr.t.tolist() == [0.0, 0.004] and tr.si("v2_ref").tolist() == [0.04, 0.04]
    assert tr.si("pA2") == pytest.approx([5e5, 6e5], rel=1e-15) and tr.fs == pytest.approx(250.0)


def test_channels_carry_their_units() -> None:
    units = {c.column: c.unit for c in CHANNELS}
    for column, unit in units.items():
        suffix = {"s": "_s", "%": "_pct", "mm": "_mm", "mm/s": "_mm_s", "bar": "_bar", "N": "_N"}[unit]
        assert column.endswith(suffix), column
    assert channel_for("x").scale == 1e3 and channel_for("pA_bar").scale == 1e-5
    tr = Trajectory.from_si([0.0, 1.0], {"pA": [1e5, 2e5], "v": [0.01, 0.02]})
    assert tr["pA_bar"].tolist() == [1.0, 2.0] and tr["v_mm_s"].tolist() == [10.0, 20.0]
    with pytest.raises(KeyError, match=r"log has no column 'F_N'; columns: t_s, pA_bar, v_mm_s"):
        tr["F_N"]
    with pytest.raises(LogFormatError, match=r"column u_pct has 3 samples, t_s has 2"):
        Trajectory(np.array([0.0, 1.0]), {"u_pct": np.zeros(3)})
