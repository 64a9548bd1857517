"""Units at the edges and parameter TOML files.

* ``parse_quantity``: the datasheet strings of the issue, refusals (no unit, unknown unit, wrong
  dimension), and exact round trips through ``format_quantity``.
* The built-in ``paper`` set against the numbers typed here from Tables 1-3 and Fig. 4.
* TOML loading: ``base`` inheritance (built-in and relative file, loops refused), the valve
  table path relative to the TOML file, the orifice law section, the operating-point inheritance
  rules, and an exact ``write_parameter_file`` round trip.
* ParameterSet validation (non-positive values, chamber volume over the stroke, unknown names).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from pgnn_casadi.errors import InputFileError, ParameterError, PgnnError, UnitError
from pgnn_casadi.plant import (
    BAR,
    DIMENSIONS,
    LPM,
    PAPER_VALVE_CSV,
    PARAMETER_NAMES,
    OperatingPointSpec,
    ParameterSet,
    ValveLaw,
    format_quantity,
    load_parameters,
    parameter_units,
    parse_quantity,
    write_parameter_file,
)


# ------------------------------------------------------------------------------ units
@pytest.mark.parametrize(
    ("text", "kind", "si"),
    [
        ("1257 mm^2", "area", 1257e-6),
        ("55 bar", "pressure", 55e5),
        ("0.006 L/min/bar", "leakage", 0.006e-3 / 60 / 1e5),
        ("2000 N*s/m", "damping", 2000.0),
        ("14 %", "percent", 14.0),
        ("3.37 L/min", "flow", 3.37e-3 / 60),
        ("0.286634 L/min/%", "flow_gain", 0.286634e-3 / 60),
        ("2.136283e-4 m^3", "volume", 2.136283e-4),
        ("340 mm", "length", 0.34),
        ("2 ms", "time", 0.002),
        ("1.5 GPa", "pressure", 1.5e9),
        ("10 kg", "mass", 10.0),
    ],
)
def test_parse_quantity_to_si(text: str, kind: str, si: float) -> None:
    assert parse_quantity(text, kind) == pytest.approx(si, rel=1e-15)


def test_parse_quantity_is_exact_for_decimal_inputs() -> None:
    # rational arithmetic inside: the float nearest to the decimal value, not 1 ulp off
    assert parse_quantity("1257 mm^2", "area") == 0.001257
    assert parse_quantity("616 mm^2", "area") == 0.000616
    assert parse_quantity("55 bar", "pressure") == 5500000.0


@pytest.mark.parametrize(
    ("value", "kind", "message"),
    [
        ("55", "pressure", r"p_S = '55' in f.toml: a unit is missing; .*p_S = \"55 bar\""),
        (55.0, "pressure", r"p_S = 55.0 in f.toml: a unit is missing"),
        ("55 barr", "pressure", r"p_S = '55 barr' in f.toml: unknown unit"),
        (
            "55 m",
            "pressure",
            r"p_S = '55 m' in f.toml: expected a pressure \(e.g. \"55 bar\"\), got units "
            r"of \[length\]",
        ),
        ("14 %", "pressure", r"p_S = '14 %' in f.toml: a % does not belong in this unit; .*\"55 bar\""),
        # pint reads % as the number 0.01: a forgotten or extra % must not pass silently
        ("0.5 L/min", "flow_gain", r"the unit needs a %.*\"0.2866 L/min/%\""),
        ("15 L/min/%", "flow", r"a % does not belong in this unit"),
        ("inf bar", "pressure", r"the value is not finite; give a number"),
        ("0.5 L/min/%/%", "flow_gain", r"more than one % in the unit"),
        ("nan kg", "mass", r"the value is not finite"),
        (["55 bar"], "pressure", r"p_S in f.toml: expected a string with units"),
        (True, "pressure", r"expected a string with units"),
        ("55 bar", "pressur", r"unknown quantity kind 'pressur'; valid kinds: mass, area"),
    ],
)
def test_parse_quantity_refusals(value: object, kind: str, message: str) -> None:
    with pytest.raises(UnitError, match=message):
        parse_quantity(value, kind, name="p_S", source="f.toml")


@pytest.mark.parametrize(
    ("text", "kind"), [("40 bar", "flow"), ("1257 mm^2", "pressure"), ("55 bar", "area"), ("0.006 L/min/bar", "flow")]
)
def test_wrong_dimension_with_powers_gives_unit_error(text: str, kind: str) -> None:
    with pytest.raises(UnitError, match=rf"expected an? {kind}"):
        parse_quantity(text, kind, name="q")


def test_format_quantity_round_trips_exactly(rng: np.random.Generator) -> None:
    for kind in DIMENSIONS:
        if kind == "dimensionless":
            continue
        for v in rng.standard_normal(20) * 10.0 ** rng.uniform(-14, 9, 20):
            assert parse_quantity(format_quantity(float(v), kind), kind) == float(v)
    assert parse_quantity(format_quantity(5.5e6, "pressure", "bar"), "pressure") == 5.5e6


# ------------------------------------------------------------------------------ the paper set
def test_paper_set_matches_tables_1_to_3(paper: ParameterSet) -> None:
    table = {  # SI, typed from Tables 1 and 2 and Fig. 4 (C_i read as L/(min bar))
        "m": 10.0,
        "A_A": 1257e-6,
        "A_B": 616e-6,
        "beta": 1.5e9,
        "p_S": 55e5,
        "p_T": 1e5,
        "V_A0": 2.136283e-4,
        "V_B0": 1.089504e-4,
        "C_i": 0.006 * LPM / BAR,
        "C_e": 0.0,
        "sigma": 2000.0,
        "F_c0": 400.0,
        "F_s0": 300.0,
        "c_s": 0.001,
        "tau_ext": 0.002,
        "F_yield": 4000.0,
        "stroke": 0.34,
    }
    for name, value in table.items():
        assert getattr(paper, name) == pytest.approx(value, rel=1e-15), name
    op = paper.operating_point
    assert (op.u_hat, op.pL_hat) == (14.0, 20e5)
    assert op.QL_hat == pytest.approx(3.37 * LPM, rel=1e-15)
    assert op.C_q == pytest.approx(0.286634 * LPM, rel=1e-15)
    assert op.C_qp == pytest.approx(0.019195 * LPM / BAR, rel=1e-15)
    assert op.given
    assert paper.valve.law is ValveLaw.TABLE
    assert Path(paper.valve.source).resolve() == PAPER_VALVE_CSV.resolve()
    assert paper.A_bar == pytest.approx(0.5 * (1257e-6 + 616e-6))
    assert paper.V_t == pytest.approx(2.136283e-4 + 1.089504e-4)
    assert paper.vector().tolist() == [getattr(paper, n) for n in PARAMETER_NAMES]


def test_parameter_units_and_table(paper: ParameterSet) -> None:
    units = parameter_units()
    assert set(PARAMETER_NAMES) | {"stroke", "u_hat", "pL_hat", "QL_hat", "C_q", "C_qp"} == set(units)
    assert units["C_i"] == "m^3/(s*Pa)" and units["C_q"] == "m^3/s/%"
    md = paper.table()
    for name in PARAMETER_NAMES:
        assert f"| {name} |" in md
    assert "| C_i | 0.006 | L/min/bar |" in md


# ------------------------------------------------------------------------------ TOML loading
def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def _same_except(a: ParameterSet, b: ParameterSet, changed: dict[str, float]) -> None:
    for name in PARAMETER_NAMES + ("stroke",):
        expected = changed.get(name, getattr(b, name))
        assert getattr(a, name) == expected, name


def test_base_inheritance_from_the_builtin_set(tmp_path: Path, paper: ParameterSet) -> None:
    ps = load_parameters(_write(tmp_path / "mine.toml", 'base = "paper"\nsigma = "1800 N*s/m"\n'))
    _same_except(ps, paper, {"sigma": 1800.0})
    assert ps.valve == paper.valve
    assert ps.operating_point == paper.operating_point
    assert ps.name == "mine" and ps.source == str(tmp_path / "mine.toml")


def test_base_chain_through_a_relative_file(tmp_path: Path, paper: ParameterSet) -> None:
    _write(tmp_path / "sets" / "parent.toml", 'base = "paper"\nF_c0 = "350 N"\nsigma = "1 kN*s/m"\n')
    child = _write(tmp_path / "sets" / "runs" / "child.toml", 'base = "../parent.toml"\nsigma = "1800 N*s/m"\n')
    ps = load_parameters(child)
    _same_except(ps, paper, {"F_c0": 350.0, "sigma": 1800.0})  # the child's value wins


def test_base_loop_is_refused(tmp_path: Path) -> None:
    _write(tmp_path / "a.toml", 'base = "b.toml"\n')
    _write(tmp_path / "b.toml", 'base = "a.toml"\n')
    with pytest.raises(InputFileError, match=r"a.toml: 'base' chain loops back to itself"):
        load_parameters(tmp_path / "a.toml")


def test_valve_table_path_is_relative_to_the_toml_file(
    tmp_path: Path, paper: ParameterSet, monkeypatch: pytest.MonkeyPatch
) -> None:
    curves = tmp_path / "sets" / "curves" / "valve.csv"
    rows = "".join(f"{u},{dp},{2 * u * dp**0.5}\n" for u in (0, 10, 50, 100) for dp in (0, 1, 4, 9))
    _write(curves, "# my valve\nu_pct,dp_bar,Q_lpm\n" + rows)
    toml = _write(
        tmp_path / "sets" / "p.toml", 'base = "paper"\n[valve]\ntable = "curves/valve.csv"\ndp_smooth = "0.5 bar"\n'
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # the path must not depend on the working directory
    ps = load_parameters(Path("..") / "sets" / "p.toml")
    assert ps.valve.law is ValveLaw.TABLE
    assert ps.valve.u_pct == (0.0, 10.0, 50.0, 100.0) and ps.valve.dp_bar == (0.0, 1.0, 4.0, 9.0)
    assert ps.valve.Q_lpm[2] == (0.0, 100.0, 200.0, 300.0)
    assert ps.valve.dp_smooth == 0.5 * BAR
    assert Path(ps.valve.source).resolve() == curves.resolve()
    _same_except(ps, paper, {})
    assert toml.is_file()


def test_orifice_law_section(tmp_path: Path) -> None:
    ps = load_parameters(
        _write(tmp_path / "o.toml", 'base = "paper"\n[valve]\nlaw = "orifice"\nQ_nom = "40 L/min"\ndp_nom = "35 bar"\n')
    )
    v = ps.valve
    assert v.law is ValveLaw.ORIFICE
    assert v.Q_nom == pytest.approx(40 * LPM, rel=1e-15) and v.dp_nom == 35 * BAR
    assert v.dp_smooth == 1.0 * BAR  # the documented default


@pytest.mark.parametrize(
    ("valve", "message"),
    [
        ('law = "orifice"\nQ_nom = "40 L/min"\n', r'law = "orifice" needs dp_nom'),
        (
            'law = "orifice"\ntable = "v.csv"\nQ_nom = "40 L/min"\ndp_nom = "35 bar"\n',
            r"gives both table and law = 'orifice'; keep one",
        ),
        ('law = "spline"\n', r"needs table = \"file.csv\" or law = \"orifice\" \(got law = 'spline'\)"),
        (
            'law = "orifice"\nQ_nom = "40 L/min"\ndp_nom = "35 bar"\nflow = "1 L/min"\n',
            r"unknown \[valve\] key\(s\) 'flow'",
        ),
        ('law = "orifice"\nQ_nom = "40 m"\ndp_nom = "35 bar"\n', r"valve.Q_nom = '40 m'.*expected a flow"),
    ],
)
def test_valve_section_errors(tmp_path: Path, valve: str, message: str) -> None:
    path = _write(tmp_path / "v.toml", f'base = "paper"\n[valve]\n{valve}')
    with pytest.raises(PgnnError, match=message) as exc:  # ParameterError, or UnitError for units
        load_parameters(path)
    assert "v.toml" in str(exc.value)


# ------------------------------------------------------------------------------ operating point
_ORIFICE = '[valve]\nlaw = "orifice"\nQ_nom = "40 L/min"\ndp_nom = "35 bar"\n'


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        # no section: inherited whole while the valve is the base's ...
        ("", dict(u_hat=14.0, pL_hat=20e5, QL_hat="base", C_q="base", C_qp="base")),
        # ... but a new valve invalidates the base's Q_L, C_q, C_qp (they described the old valve)
        (_ORIFICE, dict(u_hat=14.0, pL_hat=20e5, QL_hat=None, C_q=None, C_qp=None)),
        # a section that keeps the point (no u_hat/pL_hat): the rest is inherited, given values win
        (
            '[operating_point]\nC_qp = "0.05 L/min/bar"\n',
            dict(u_hat=14.0, pL_hat=20e5, QL_hat="base", C_q="base", C_qp=0.05 * LPM / BAR),
        ),
        # moving the point drops the base's linearisation values
        ('[operating_point]\nu_hat = "10 %"\n', dict(u_hat=10.0, pL_hat=20e5, QL_hat=None, C_q=None, C_qp=None)),
        (
            '[operating_point]\npL_hat = "25 bar"\nC_q = "0.3 L/min/%"\n',
            dict(u_hat=14.0, pL_hat=25e5, QL_hat=None, C_q=0.3 * LPM, C_qp=None),
        ),
        # another supply or tank pressure: the base's values were for its Eq. 16 pressures
        ('p_S = "100 bar"\n', dict(u_hat=14.0, pL_hat=20e5, QL_hat=None, C_q=None, C_qp=None)),
        (
            'p_T = "2 bar"\n[operating_point]\nC_qp = "0.05 L/min/bar"\n',
            dict(u_hat=14.0, pL_hat=20e5, QL_hat=None, C_q=None, C_qp=0.05 * LPM / BAR),
        ),
        # restating the same supply or the same point changes nothing
        (
            'p_S = "55 bar"\n[operating_point]\nu_hat = "14 %"\npL_hat = "20 bar"\n',
            dict(u_hat=14.0, pL_hat=20e5, QL_hat="base", C_q="base", C_qp="base"),
        ),
        # a new valve with a section keeping the point: only what is given
        (
            _ORIFICE + '[operating_point]\nQL_hat = "3 L/min"\n',
            dict(u_hat=14.0, pL_hat=20e5, QL_hat=3 * LPM, C_q=None, C_qp=None),
        ),
    ],
)
def test_operating_point_inheritance(
    tmp_path: Path, paper: ParameterSet, body: str, expected: dict[str, object]
) -> None:
    ps = load_parameters(_write(tmp_path / "op.toml", 'base = "paper"\n' + body))
    op = ps.operating_point
    for key, want in expected.items():
        got = getattr(op, key)
        if want == "base":
            assert got == getattr(paper.operating_point, key), key
        elif want is None:
            assert got is None, key
        else:
            assert got == pytest.approx(want, rel=1e-15), key


def _full_set_without_base() -> str:
    lines = []
    for line in (Path(PAPER_VALVE_CSV).with_name("paper.toml")).read_text().splitlines():
        if line.startswith("table ="):
            line = f'table = "{PAPER_VALVE_CSV.as_posix()}"'
        lines.append(line)
    return "\n".join(lines) + "\n"


def test_operating_point_without_base(tmp_path: Path) -> None:
    text = _full_set_without_base()
    head = text[: text.index("[operating_point]")]
    ps = load_parameters(_write(tmp_path / "full.toml", text))
    assert ps.operating_point.given
    with pytest.raises(ParameterError, match=r"no \[operating_point\] section; give u_hat and pL_hat"):
        load_parameters(_write(tmp_path / "none.toml", head))
    with pytest.raises(ParameterError, match=r"\[operating_point\] needs pL_hat"):
        load_parameters(_write(tmp_path / "half.toml", head + '[operating_point]\nu_hat = "14 %"\n'))
    with pytest.raises(ParameterError, match=r"missing .*sigma.*inherit them with base = \"paper\""):
        load_parameters(
            _write(tmp_path / "nosigma.toml", "\n".join(ln for ln in text.splitlines() if not ln.startswith("sigma")))
        )


def test_operating_point_key_errors(tmp_path: Path) -> None:
    with pytest.raises(
        ParameterError,
        match=r"unknown \[operating_point\] key\(s\) 'u'; valid: u_hat, "
        r"pL_hat, QL_hat, C_q, C_qp",
    ):
        load_parameters(_write(tmp_path / "a.toml", 'base = "paper"\n[operating_point]\nu = "14 %"\n'))
    with pytest.raises(ParameterError, match=r"u_hat belongs in the \[operating_point\] section"):
        load_parameters(_write(tmp_path / "b.toml", 'base = "paper"\nu_hat = "14 %"\n'))
    with pytest.raises(ParameterError, match=r"pL_hat = 60 bar.*\|pL_hat\| < p_S = 55 bar"):
        load_parameters(_write(tmp_path / "c.toml", 'base = "paper"\n[operating_point]\npL_hat = "60 bar"\n'))


# ------------------------------------------------------------------------------ writing
def _assert_identical(a: ParameterSet, b: ParameterSet) -> None:
    for name in PARAMETER_NAMES + ("stroke",):
        assert getattr(a, name) == getattr(b, name), name
    assert dataclasses.astuple(a.operating_point) == dataclasses.astuple(b.operating_point)
    va, vb = a.valve, b.valve
    assert (va.law, va.u_pct, va.dp_bar, va.Q_lpm, va.Q_nom, va.dp_nom, va.dp_smooth) == (
        vb.law,
        vb.u_pct,
        vb.dp_bar,
        vb.Q_lpm,
        vb.Q_nom,
        vb.dp_nom,
        vb.dp_smooth,
    )


def test_write_parameter_file_round_trip_is_exact(
    tmp_path: Path, paper: ParameterSet, orifice_params: ParameterSet, rng: np.random.Generator
) -> None:
    written = write_parameter_file(paper, tmp_path / "paper_copy.toml", header="copy\nof paper")
    assert written == [tmp_path / "paper_copy.toml", tmp_path / "paper_copy_valve.csv"]
    assert written[0].read_text().startswith("# copy\n# of paper\n")
    _assert_identical(load_parameters(written[0]), paper)

    # awkward floats, an orifice valve and a partly given operating point
    odd = orifice_params.replace(
        **{
            n: getattr(orifice_params, n) * float(rng.uniform(0.9, 1.1))
            for n in ("m", "sigma", "F_c0", "c_s", "beta", "C_i")
        },
        V_B0=orifice_params.V_B0 * float(rng.uniform(1.0, 1.1)),
        C_e=1.2345678901234567e-13,
        operating_point=OperatingPointSpec(u_hat=13.999999999999998, pL_hat=2.1e6, C_q=4.7e-6),
    )
    written = write_parameter_file(odd, tmp_path / "odd.toml")
    assert written == [tmp_path / "odd.toml"]
    again = load_parameters(written[0])
    _assert_identical(again, odd)
    # and writing the re-loaded set gives the same file
    write_parameter_file(again, tmp_path / "odd2.toml")
    assert (tmp_path / "odd2.toml").read_text() == written[0].read_text()


# ------------------------------------------------------------------------------ validation
@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"A_A": 0.0}, r"A_A = 0.0 m\^2 .*must be positive \(piston-side area"),
        ({"m": -1.0}, r"m = -1.0 kg .*must be positive"),
        ({"C_i": -1e-12}, r"C_i = .* must not be negative"),
        ({"p_T": 60e5}, r"p_S = 55 bar <= p_T = 60 bar"),
        ({"sigma": math.nan}, r"sigma .*is not finite"),
        ({"V_B0": 1.0e-4}, r"V_B0 - A_B\*x = .* <= 0 at x = \+169.9 mm.*V_B0 must exceed"),
        ({"V_A0": 2.0e-4}, r"V_A0 \+ A_A\*x = .* <= 0 at x = -169.9 mm.*V_A0 must exceed"),
        ({"stroke": 0.4}, r"V_B0 must exceed"),
    ],
)
def test_parameter_set_validation(paper: ParameterSet, change: dict[str, float], message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        paper.replace(**change)


def test_end_stop_tolerance_admits_the_paper_volume(paper: ParameterSet) -> None:
    """V_A0 = A_A * 170 mm up to the rounding of A_A (pi (20 mm)^2 = 1256.6 mm^2 printed as 1257):
    chamber A empties 0.05 mm before its end stop, which the 0.1 mm tolerance admits."""
    assert paper.V_A0 == pytest.approx(paper.A_A * 0.17, rel=5e-4)
    assert paper.V_A0 - paper.A_A * 0.17 < 0 < paper.V_A0 - paper.A_A * 0.1699
    paper.replace(V_A0=paper.A_A * 0.16991)  # empties within 0.1 mm of the stop: accepted
    with pytest.raises(ParameterError):
        paper.replace(V_A0=paper.A_A * 0.1698)


def test_replace_and_with_vector(paper: ParameterSet) -> None:
    with pytest.raises(ParameterError, match=r"unknown parameter\(s\) sigmaa; valid names: m, A_A"):
        paper.replace(sigmaa=1.0)
    v = paper.vector()
    v[PARAMETER_NAMES.index("sigma")] = 1800.0
    assert paper.with_vector(v).sigma == 1800.0
    with pytest.raises(ParameterError, match="expected 16 values, got 3"):
        paper.with_vector(np.zeros(3))
    with pytest.raises(dataclasses.FrozenInstanceError):
        paper.sigma = 1.0  # type: ignore[misc]
