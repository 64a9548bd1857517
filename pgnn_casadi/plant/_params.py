"""Physical parameters of the actuator and the material, loaded from TOML with units.

A :class:`ParameterSet` is frozen and validated on construction. Values are SI inside
(valve opening in percent). Files give every value as a string with units; see
``docs/formats/parameter-file.md`` in the manual for the layout::

    base = "paper"                 # optional: inherit every value not given here
    sigma = "1800 N*s/m"           # flat canonical names, each a string with units
    [valve]
    table = "valve.csv"            # relative to this file; or law = "orifice", Q_nom, dp_nom
    [operating_point]
    u_hat = "14 %"                 # pL_hat, and optionally QL_hat, C_q, C_qp

Examples
--------
>>> p = paper_parameters()
>>> p.A_A, p.p_S, p.operating_point.u_hat
(0.001257, 5500000.0, 14.0)
>>> p.replace(sigma=1800.0).sigma
1800.0
"""

from __future__ import annotations

import dataclasses
import math
import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputFileError, ParameterError, UnitError
from ..files import read_user_text
from ._units import SI_LABEL, parse_quantity
from ._valve import BAR, LPM, ValveCharacteristic, ValveInterpolation, ValveLaw

__all__ = [
    "DISPLAY_UNITS",
    "END_STOP_TOLERANCE",
    "OPERATING_POINT_NAMES",
    "PARAMETER_DESCRIPTIONS",
    "PARAMETER_KINDS",
    "PARAMETER_NAMES",
    "OperatingPointSpec",
    "ParameterSet",
    "load_parameters",
    "paper_parameters",
    "parameter_units",
    "write_parameter_file",
]

#: Canonical parameter names, in the order of the symbolic parameter vector ``p``.
PARAMETER_NAMES: tuple[str, ...] = (
    "m",
    "A_A",
    "A_B",
    "beta",
    "p_S",
    "p_T",
    "V_A0",
    "V_B0",
    "C_i",
    "C_e",
    "sigma",
    "F_c0",
    "F_s0",
    "c_s",
    "tau_ext",
    "F_yield",
)

#: Physical kind of each parameter (see :data:`pgnn_casadi.plant.DIMENSIONS`).
PARAMETER_KINDS: dict[str, str] = {
    "m": "mass",
    "A_A": "area",
    "A_B": "area",
    "beta": "pressure",
    "p_S": "pressure",
    "p_T": "pressure",
    "V_A0": "volume",
    "V_B0": "volume",
    "C_i": "leakage",
    "C_e": "leakage",
    "sigma": "damping",
    "F_c0": "force",
    "F_s0": "force",
    "c_s": "velocity",
    "tau_ext": "time",
    "F_yield": "force",
    "stroke": "length",
}

PARAMETER_DESCRIPTIONS: dict[str, str] = {
    "m": "moving mass of piston and attached parts (Eq. 1)",
    "A_A": "piston-side area (Eq. 3)",
    "A_B": "rod-side area (Eq. 3)",
    "beta": "bulk modulus of the oil (Eqs. 4-5)",
    "p_S": "supply pressure, absolute",
    "p_T": "tank pressure, absolute",
    "V_A0": "piston-side chamber volume at mid-stroke (Eq. 6)",
    "V_B0": "rod-side chamber volume at mid-stroke (Eq. 7)",
    "C_i": "internal leakage coefficient A<->B (Eqs. 4-5)",
    "C_e": "external leakage coefficient of chamber B (Eq. 5)",
    "sigma": "viscous friction (Eq. 9)",
    "F_c0": "Coulomb friction (Eq. 9)",
    "F_s0": "static (Stribeck) friction excess (Eq. 9)",
    "c_s": "Stribeck velocity (Eq. 9)",
    "tau_ext": "time constant of the material's resistive-force lag (Eq. 13)",
    "F_yield": "pushing-force threshold of the material (Eq. 11)",
    "stroke": "cylinder stroke; x is measured from its midpoint",
}

#: Datasheet units used in human-readable tables and reports.
DISPLAY_UNITS: dict[str, str] = {
    "m": "kg",
    "A_A": "mm^2",
    "A_B": "mm^2",
    "beta": "Pa",
    "p_S": "bar",
    "p_T": "bar",
    "V_A0": "m^3",
    "V_B0": "m^3",
    "C_i": "L/min/bar",
    "C_e": "L/min/bar",
    "sigma": "N*s/m",
    "F_c0": "N",
    "F_s0": "N",
    "c_s": "m/s",
    "tau_ext": "s",
    "F_yield": "N",
    "stroke": "mm",
    "u_hat": "%",
    "pL_hat": "bar",
    "QL_hat": "L/min",
    "C_q": "L/min/%",
    "C_qp": "L/min/bar",
}

OPERATING_POINT_NAMES: tuple[str, ...] = ("u_hat", "pL_hat", "QL_hat", "C_q", "C_qp")
_OP_KINDS = {"u_hat": "percent", "pL_hat": "pressure", "QL_hat": "flow", "C_q": "flow_gain", "C_qp": "leakage"}

#: A chamber may empty within this distance (m) of its own end stop (see ParameterSet).
END_STOP_TOLERANCE = 1e-4

_BUILTIN = {"paper": Path(__file__).with_name("data") / "paper.toml"}


def parameter_units() -> dict[str, str]:
    """SI unit label of every canonical parameter and operating-point value.

    Examples
    --------
    >>> parameter_units()["C_i"]
    'm^3/(s*Pa)'
    """
    out = {n: SI_LABEL[PARAMETER_KINDS[n]] for n in PARAMETER_NAMES}
    out["stroke"] = "m"
    out.update({n: SI_LABEL[k] for n, k in _OP_KINDS.items()})
    return out


@dataclasses.dataclass(frozen=True)
class OperatingPointSpec:
    """The operating point stored with a parameter set (SI; ``u_hat`` in %).

    ``QL_hat``, ``C_q`` and ``C_qp`` are optional: ``None`` means "compute from the valve".
    ``C_qp`` follows the physical sign convention ``C_qp = -dQ_L/dp_L > 0`` (Eq. 17).
    """

    u_hat: float
    pL_hat: float
    QL_hat: float | None = None
    C_q: float | None = None
    C_qp: float | None = None

    @property
    def given(self) -> bool:
        """True when Q_L, C_q and C_qp are all given explicitly."""
        return None not in (self.QL_hat, self.C_q, self.C_qp)


#: Ranges (SI) outside which a value is a unit or typing mistake, not a hydraulic cylinder
#: (generous: from a bench-top cylinder to a press).
_PLAUSIBLE: dict[str, tuple[float, float]] = {
    "m": (1e-3, 1e6),
    "A_A": (1e-7, 10.0),
    "A_B": (1e-7, 10.0),
    "beta": (1e7, 1e11),
    "p_S": (1e4, 1e9),
    "p_T": (0.0, 1e8),
    "V_A0": (1e-9, 100.0),
    "V_B0": (1e-9, 100.0),
    "C_i": (0.0, 1e-6),
    "C_e": (0.0, 1e-6),
    "sigma": (0.0, 1e9),
    "F_c0": (0.0, 1e8),
    "F_s0": (0.0, 1e8),
    "c_s": (1e-9, 100.0),
}


def _field_names() -> tuple[str, ...]:
    return PARAMETER_NAMES + ("stroke",)


@dataclasses.dataclass(frozen=True)
class ParameterSet:
    """Frozen, validated physical parameters (SI) with valve and operating point.

    The canonical names are :data:`PARAMETER_NAMES`; ``stroke`` (default 340 mm) is an extra
    geometric value used for the end stops and the chamber-volume check. Pressures are absolute.

    Raises
    ------
    ParameterError
        On non-positive masses, areas or volumes, ``p_S <= p_T``, negative leakage or friction,
        or a chamber volume ``V_A0 + A_A x`` / ``V_B0 - A_B x`` that is not positive somewhere on
        the stroke ``|x| <= stroke/2`` (each chamber may empty within :data:`END_STOP_TOLERANCE`
        of its own end stop: the paper's ``V_A0`` is exactly ``A_A * 170 mm`` up to the rounding
        of ``A_A``).
    """

    m: float
    A_A: float
    A_B: float
    beta: float
    p_S: float
    p_T: float
    V_A0: float
    V_B0: float
    C_i: float
    C_e: float
    sigma: float
    F_c0: float
    F_s0: float
    c_s: float
    tau_ext: float
    F_yield: float
    valve: ValveCharacteristic
    operating_point: OperatingPointSpec
    stroke: float = 0.34
    name: str = ""
    source: str = ""

    def __post_init__(self) -> None:
        where = f" (parameter set {self.name or self.source or 'unnamed'})"
        for n in _field_names():
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)):
                raise ParameterError(f"{n}{where}: expected a number, got {v!r}")
            if not math.isfinite(float(v)):
                raise ParameterError(f"{n}{where}: value {v!r} is not finite")
            object.__setattr__(self, n, float(v))
        for n in ("m", "A_A", "A_B", "beta", "V_A0", "V_B0", "c_s", "tau_ext", "stroke", "p_S"):
            if getattr(self, n) <= 0:
                raise ParameterError(
                    f"{n} = {getattr(self, n)!r} {parameter_units()[n]}{where}: must be positive "
                    f"({PARAMETER_DESCRIPTIONS[n]})"
                )
        for n in ("C_i", "C_e", "sigma", "F_c0", "F_s0", "F_yield", "p_T"):
            if getattr(self, n) < 0:
                raise ParameterError(
                    f"{n} = {getattr(self, n)!r} {parameter_units()[n]}{where}: must not be "
                    f"negative ({PARAMETER_DESCRIPTIONS[n]})"
                )
        for n, (lo, hi) in _PLAUSIBLE.items():
            v = getattr(self, n)
            if not lo <= v <= hi:
                raise ParameterError(
                    f"{n} = {v!r} {parameter_units()[n]}{where}: no hydraulic cylinder has this "
                    f"({PARAMETER_DESCRIPTIONS[n]}; plausible {lo:g} .. {hi:g} {parameter_units()[n]}); "
                    f"check the value and its unit"
                )
        if self.p_S <= self.p_T:
            raise ParameterError(
                f"p_S = {self.p_S / BAR:g} bar <= p_T = {self.p_T / BAR:g} bar{where}: the supply "
                f"pressure must exceed the tank pressure (both absolute)"
            )
        half = 0.5 * self.stroke - END_STOP_TOLERANCE
        vb = self.V_B0 - self.A_B * half
        if vb <= 0:
            raise ParameterError(
                f"chamber volume V_B0 - A_B*x = {vb:.4g} m^3 <= 0 at x = +{half * 1e3:.1f} mm"
                f"{where}: with A_B = {self.A_B * 1e6:g} mm^2 and a {self.stroke * 1e3:g} mm "
                f"stroke, V_B0 must exceed {self.A_B * half:.6g} m^3 (or check A_B and stroke)"
            )
        va = self.V_A0 - self.A_A * half
        if va <= 0:
            raise ParameterError(
                f"chamber volume V_A0 + A_A*x = {va:.4g} m^3 <= 0 at x = -{half * 1e3:.1f} mm"
                f"{where}: with A_A = {self.A_A * 1e6:g} mm^2 and a {self.stroke * 1e3:g} mm "
                f"stroke, V_A0 must exceed {self.A_A * half:.6g} m^3 (or check A_A and stroke)"
            )
        op = self.operating_point
        if not (op.u_hat > 0):
            raise ParameterError(
                f"operating_point.u_hat = {op.u_hat!r} %{where}: the reduced model linearises "
                f"about an opening u_hat > 0 (the paper uses 14 %)"
            )
        if not (abs(op.pL_hat) < self.p_S):
            raise ParameterError(
                f"operating_point.pL_hat = {op.pL_hat / BAR:g} bar{where}: must satisfy "
                f"|pL_hat| < p_S = {self.p_S / BAR:g} bar (the paper uses 20 bar)"
            )

    # -------------------------------------------------------------- derived values
    @property
    def A_bar(self) -> float:
        """Average effective piston area ``0.5 (A_A + A_B)`` (Eq. 21)."""
        return 0.5 * (self.A_A + self.A_B)

    @property
    def V_t(self) -> float:
        """Total actuator volume ``V_A0 + V_B0`` (Eq. 21)."""
        return self.V_A0 + self.V_B0

    def vector(self) -> np.ndarray:
        """The parameter vector in the order of :data:`PARAMETER_NAMES`."""
        return np.array([getattr(self, n) for n in PARAMETER_NAMES], dtype=float)

    def as_dict(self) -> dict[str, float]:
        """Canonical parameters (and ``stroke``) as a plain dict of SI floats."""
        return {n: getattr(self, n) for n in _field_names()}

    def replace(self, **changes: Any) -> ParameterSet:
        """A validated copy with some values changed (SI floats, or ``valve=``/``operating_point=``).

        Raises
        ------
        ParameterError
            If a name is not a canonical parameter.
        """
        valid = set(_field_names()) | {"valve", "operating_point", "name", "source"}
        unknown = sorted(set(changes) - valid)
        if unknown:
            raise ParameterError(f"unknown parameter(s) {', '.join(unknown)}; valid names: {', '.join(_field_names())}")
        return dataclasses.replace(self, **changes)

    def with_vector(self, p: np.ndarray) -> ParameterSet:
        """A copy with all canonical parameters taken from a vector ordered as PARAMETER_NAMES."""
        p = np.asarray(p, dtype=float).ravel()
        if p.size != len(PARAMETER_NAMES):
            raise ParameterError(f"expected {len(PARAMETER_NAMES)} values, got {p.size}")
        return self.replace(**{n: float(v) for n, v in zip(PARAMETER_NAMES, p, strict=True)})

    def table(self) -> str:
        """A Markdown table of the parameters in datasheet units."""
        from ._units import to_unit

        lines = ["| parameter | value | unit | meaning |", "|---|---|---|---|"]
        for n in _field_names():
            v = to_unit(getattr(self, n), PARAMETER_KINDS[n], DISPLAY_UNITS[n])
            lines.append(f"| {n} | {v:.6g} | {DISPLAY_UNITS[n]} | {PARAMETER_DESCRIPTIONS[n]} |")
        return "\n".join(lines)


# ---------------------------------------------------------------------- loading
_TOP_LEVEL_EXTRA = ("base",)
_SECTIONS = ("valve", "operating_point")


def _valid_names_text() -> str:
    return ", ".join(_field_names())


def paper_parameters() -> ParameterSet:
    """The built-in ``paper`` set: Tables 1-3, ``tau_ext = 0.002 s``, ``F_yield = 4000 N`` (Fig. 4).

    Table 2 prints ``C_i = 0.006 L/bar``; it is read as 0.006 L/(min*bar).
    """
    return load_parameters("paper")


def load_parameters(source: str | os.PathLike[str]) -> ParameterSet:
    """Load a parameter set: a built-in name (``"paper"``) or a TOML file path.

    Parameters
    ----------
    source
        ``"paper"`` or the path of a parameter TOML file (layout in the module docstring).

    Raises
    ------
    InputFileError
        If the file does not exist or is not valid TOML.
    ParameterError
        If a name is unknown (the message lists the valid ones) or a value is impossible.
    UnitError
        If a value has no unit, an unknown unit, or the wrong dimension.

    Examples
    --------
    >>> load_parameters("paper").name
    'paper'
    """
    return _load(source, chain=())


def _load(source: str | os.PathLike[str], chain: tuple[str, ...]) -> ParameterSet:
    key = str(source)
    if key in _BUILTIN:
        path = _BUILTIN[key]
        name = key
    else:
        path = Path(source)
        name = path.stem
        if not path.is_file():
            raise InputFileError(
                f"parameter file {path}: not found; give a TOML file path or a built-in set ({', '.join(_BUILTIN)})"
            )
    resolved = str(path.resolve())
    if resolved in chain:
        raise InputFileError(f"parameter file {path}: 'base' chain loops back to itself")
    try:
        data = tomllib.loads(read_user_text(path, "parameter file"))
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(f"parameter file {path}: not valid TOML ({exc})") from None
    return _from_mapping(data, path=path, name=name, chain=chain + (resolved,))


def _from_mapping(data: Mapping[str, Any], *, path: Path, name: str, chain: tuple[str, ...]) -> ParameterSet:
    src = str(path)
    allowed = set(_field_names()) | set(_TOP_LEVEL_EXTRA) | set(_SECTIONS)
    unknown = [k for k in data if k not in allowed]
    if unknown:
        hint = ""
        for k in unknown:
            if k in OPERATING_POINT_NAMES:
                hint = f" ({k} belongs in the [operating_point] section)"
        raise ParameterError(
            f"parameter file {src}: unknown name(s) {', '.join(map(repr, unknown))}{hint}; valid "
            f"names: {_valid_names_text()}, sections [valve] and [operating_point], and 'base'"
        )
    base: ParameterSet | None = None
    if "base" in data:
        b = data["base"]
        if not isinstance(b, str):
            raise ParameterError(f"parameter file {src}: base must be a string (a built-in name or a path), got {b!r}")
        base_source: str | Path = b if b in _BUILTIN else (path.parent / b)
        base = _load(base_source, chain)

    values: dict[str, float] = {}
    for n in _field_names():
        if n in data:
            values[n] = parse_quantity(data[n], PARAMETER_KINDS[n], name=n, source=src)
        elif base is not None:
            values[n] = getattr(base, n)
        elif n == "stroke":
            values[n] = 0.34
        else:
            missing = [k for k in PARAMETER_NAMES if k not in data]
            raise ParameterError(
                f"parameter file {src}: missing {', '.join(missing)}; give every canonical name "
                f'or inherit them with base = "paper"'
            )

    valve_section = data.get("valve")
    if valve_section is not None:
        valve = _parse_valve(valve_section, path)
    elif base is not None:
        valve = base.valve
    else:
        raise ParameterError(
            f'parameter file {src}: no [valve] section; give table = "valve.csv" or '
            f'law = "orifice" with Q_nom and dp_nom, or inherit it with base = "paper"'
        )

    op_section = data.get("operating_point")
    # Q_L, C_q, C_qp of the base belong to its valve at its supply and tank pressures (Eq. 16)
    flows_changed = valve_section is not None or (
        base is not None and (values["p_S"] != base.p_S or values["p_T"] != base.p_T)
    )
    op = _parse_operating_point(op_section, base, valve_changed=flows_changed, src=src)
    return ParameterSet(**values, valve=valve, operating_point=op, name=name, source=src)


def _parse_valve(section: Any, path: Path) -> ValveCharacteristic:
    src = str(path)
    if not isinstance(section, Mapping):
        raise ParameterError(f"parameter file {src}: [valve] must be a table")
    allowed = {"table", "law", "Q_nom", "dp_nom", "dp_smooth", "interpolation"}
    unknown = [k for k in section if k not in allowed]
    if unknown:
        raise ParameterError(
            f"parameter file {src}: unknown [valve] key(s) {', '.join(map(repr, unknown))}; valid: "
            f'table (and optional interpolation), or law = "orifice" with Q_nom, dp_nom (and optional dp_smooth)'
        )
    interp = section.get("interpolation", ValveInterpolation.SPLINE.value)
    if interp not in {m.value for m in ValveInterpolation}:
        raise ParameterError(
            f"parameter file {src}: [valve] interpolation = {interp!r}; give "
            + " or ".join(repr(m.value) for m in ValveInterpolation)
            + ' (default "spline": the cubic spline in (u, sqrt(dp)); "linear": bilinear in (u, dp))'
        )
    if "interpolation" in section and "table" not in section:
        raise ParameterError(
            f'parameter file {src}: [valve] interpolation applies to a table; remove it or give table = "file.csv"'
        )
    dp_smooth = (
        parse_quantity(section["dp_smooth"], "pressure", name="valve.dp_smooth", source=src)
        if "dp_smooth" in section
        else 1.0 * BAR
    )
    if "table" in section:
        if "law" in section and section["law"] != "table":
            raise ParameterError(
                f"parameter file {src}: [valve] gives both table and law = {section['law']!r}; keep one"
            )
        t = section["table"]
        if not isinstance(t, str):
            raise ParameterError(f"parameter file {src}: [valve] table must be a file path string")
        table_path = (path.parent / t) if not Path(t).is_absolute() else Path(t)
        v = ValveCharacteristic.from_csv(table_path)
        return dataclasses.replace(v, dp_smooth=dp_smooth, interpolation=ValveInterpolation(interp))
    law = section.get("law")
    if law == ValveLaw.ORIFICE.value:
        for k in ("Q_nom", "dp_nom"):
            if k not in section:
                raise ParameterError(
                    f'parameter file {src}: [valve] law = "orifice" needs {k} (e.g. '
                    f'Q_nom = "40 L/min", dp_nom = "35 bar": flow of one edge at 100 % and dp_nom)'
                )
        return ValveCharacteristic.orifice(
            Q_nom=parse_quantity(section["Q_nom"], "flow", name="valve.Q_nom", source=src),
            dp_nom=parse_quantity(section["dp_nom"], "pressure", name="valve.dp_nom", source=src),
            dp_smooth=dp_smooth,
            source=f"{src} [valve]",
        )
    raise ParameterError(
        f'parameter file {src}: [valve] needs table = "file.csv" or law = "orifice" (got law = {law!r})'
    )


def _parse_operating_point(
    section: Any, base: ParameterSet | None, *, valve_changed: bool, src: str
) -> OperatingPointSpec:
    if section is None:
        if base is None:
            raise ParameterError(
                f"parameter file {src}: no [operating_point] section; give u_hat and pL_hat "
                f'(e.g. u_hat = "14 %", pL_hat = "20 bar") or inherit with base = "paper"'
            )
        op = base.operating_point
        if valve_changed:  # values given for the base's valve do not describe the new valve
            return OperatingPointSpec(op.u_hat, op.pL_hat)
        return op
    if not isinstance(section, Mapping):
        raise ParameterError(f"parameter file {src}: [operating_point] must be a table")
    unknown = [k for k in section if k not in OPERATING_POINT_NAMES]
    if unknown:
        raise ParameterError(
            f"parameter file {src}: unknown [operating_point] key(s) {', '.join(map(repr, unknown))}"
            f"; valid: {', '.join(OPERATING_POINT_NAMES)}"
        )
    vals: dict[str, float | None] = {
        k: parse_quantity(section[k], _OP_KINDS[k], name=f"operating_point.{k}", source=src)
        for k in OPERATING_POINT_NAMES
        if k in section
    }
    moved = base is not None and any(
        k in vals and vals[k] != getattr(base.operating_point, k) for k in ("u_hat", "pL_hat")
    )
    for k in ("u_hat", "pL_hat"):
        if k not in vals:
            if base is None:
                raise ParameterError(f"parameter file {src}: [operating_point] needs {k}")
            vals[k] = getattr(base.operating_point, k)
    for k in ("QL_hat", "C_q", "C_qp"):
        if k not in vals:
            inherit = base is not None and not moved and not valve_changed
            vals[k] = getattr(base.operating_point, k) if inherit else None
    return OperatingPointSpec(**vals)  # type: ignore[arg-type]


# ---------------------------------------------------------------------- writing
def write_parameter_file(params: ParameterSet, path: str | os.PathLike[str], *, header: str = "") -> list[Path]:
    """Write a complete, self-contained parameter TOML (and its valve CSV beside it).

    Values are written in SI with full precision, so loading the file gives back the same
    floats. Returns the list of files written.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> _ = write_parameter_file(paper_parameters(), d / "p.toml")
    >>> load_parameters(d / "p.toml").vector().tolist() == paper_parameters().vector().tolist()
    True
    """
    path = Path(path)
    written = [path]
    units = parameter_units()
    lines = []
    if header:
        lines += [f"# {ln}" for ln in header.splitlines()]
    lines.append("# Complete parameter set written by pgnn-casadi (SI units, full precision).")
    for n in _field_names():
        lines.append(f'{n} = "{getattr(params, n)!r} {units[n]}"')
    lines.append("")
    lines.append("[valve]")
    v = params.valve
    if v.law is ValveLaw.TABLE:
        csv_path = path.with_name(path.stem + "_valve.csv")
        csv_path.write_text(v.to_csv_text(), encoding="utf-8")
        written.append(csv_path)
        lines.append(f'table = "{csv_path.name}"')
        if v.interpolation is not ValveInterpolation.SPLINE:
            lines.append(f'interpolation = "{v.interpolation.value}"')
    else:
        lines.append('law = "orifice"')
        lines.append(f'Q_nom = "{v.Q_nom!r} m^3/s"')
        lines.append(f'dp_nom = "{v.dp_nom!r} Pa"')
    lines.append(f'dp_smooth = "{v.dp_smooth!r} Pa"')
    lines.append("")
    lines.append("[operating_point]")
    op = params.operating_point
    for k in OPERATING_POINT_NAMES:
        val = getattr(op, k)
        if val is not None:
            unit = units[k].replace("%", "percent")
            lines.append(f'{k} = "{val!r} {unit}"')
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return written


def _check_units_roundtrip() -> None:  # pragma: no cover - developer helper
    for n, k in PARAMETER_KINDS.items():
        parse_quantity(f"1 {SI_LABEL[k].replace('%', 'percent')}", k, name=n)


_ = (LPM, UnitError)  # re-exported names used in docs
