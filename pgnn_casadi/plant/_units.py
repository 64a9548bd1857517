"""Units at the edges: parse datasheet strings such as ``"55 bar"`` into SI floats.

Inside the toolkit every quantity is SI (m, kg, s, Pa, m^3/s, N) with one exception that the
paper forces on us: the valve opening ``u`` is kept in percent (its coefficients C_q are
"per %"). Strings are parsed with `pint <https://pint.readthedocs.io>`_.

Examples
--------
>>> parse_quantity("55 bar", "pressure")
5500000.0
>>> round(parse_quantity("0.006 L/min/bar", "leakage"), 18)
1e-12
>>> parse_quantity("14 %", "percent")
14.0
"""

from __future__ import annotations

import functools
import math
import re
from fractions import Fraction
from typing import Any

from ..errors import UnitError

__all__ = [
    "DIMENSIONS",
    "format_quantity",
    "parse_quantity",
    "registry",
    "to_unit",
]

#: Named physical kinds -> SI unit string used inside the toolkit.
DIMENSIONS: dict[str, str] = {
    "mass": "kg",
    "area": "m**2",
    "pressure": "Pa",
    "volume": "m**3",
    "leakage": "m**3/(s*Pa)",
    "damping": "N*s/m",
    "force": "N",
    "velocity": "m/s",
    "length": "m",
    "time": "s",
    "flow": "m**3/s",
    "flow_gain": "m**3/s/percent",
    "percent": "percent",
    "frequency": "Hz",
    "stiffness": "N/m",
    "dimensionless": "dimensionless",
}

#: Human-readable SI unit for each kind (used in JSON "units" blocks and reports).
SI_LABEL: dict[str, str] = {
    "mass": "kg",
    "area": "m^2",
    "pressure": "Pa",
    "volume": "m^3",
    "leakage": "m^3/(s*Pa)",
    "damping": "N*s/m",
    "force": "N",
    "velocity": "m/s",
    "length": "m",
    "time": "s",
    "flow": "m^3/s",
    "flow_gain": "m^3/s/%",
    "percent": "%",
    "frequency": "Hz",
    "stiffness": "N/m",
    "dimensionless": "1",
}

_EXAMPLES: dict[str, str] = {
    "mass": "10 kg",
    "area": "1257 mm^2",
    "pressure": "55 bar",
    "volume": "0.2136 L",
    "leakage": "0.006 L/min/bar",
    "damping": "2000 N*s/m",
    "force": "400 N",
    "velocity": "0.001 m/s",
    "length": "340 mm",
    "time": "0.002 s",
    "flow": "3.37 L/min",
    "flow_gain": "0.2866 L/min/%",
    "percent": "14 %",
    "frequency": "250 Hz",
    "stiffness": "1e8 N/m",
    "dimensionless": "0.5",
}


@functools.lru_cache(maxsize=1)
def registry() -> Any:
    """Return the shared pint ``UnitRegistry`` (created on first use)."""
    import pint

    # exact rational arithmetic: "1257 mm^2" becomes the float nearest to 1257e-6, not 1 ulp off
    return pint.UnitRegistry(non_int_type=Fraction)


_NUMBER_ONLY = re.compile(r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*$")


_NON_FINITE = re.compile(r"^\s*[-+]?(inf|infinity|nan)\b", re.IGNORECASE)


def parse_quantity(text: Any, kind: str, *, name: str = "value", source: str = "") -> float:
    """Parse a string with units into an SI float of the given physical kind.

    Parameters
    ----------
    text
        A string such as ``"55 bar"``. Bare numbers are refused: a unit must be given.
    kind
        One of :data:`DIMENSIONS` (``"pressure"``, ``"area"``, ...).
    name
        Name of the parameter, used in error messages.
    source
        File (or other origin) the value came from, used in error messages.

    Returns
    -------
    float
        The value in the SI unit of ``kind`` (percent for ``"percent"``).

    Raises
    ------
    UnitError
        If the unit is missing, unknown, or of the wrong dimension.

    Examples
    --------
    >>> parse_quantity("1257 mm^2", "area")
    0.001257
    >>> parse_quantity("55 m", "pressure", name="p_S")
    Traceback (most recent call last):
    ...
    pgnn_casadi.errors.UnitError: p_S = '55 m': expected a pressure (e.g. "55 bar"), got units of [length]
    """
    where = f" in {source}" if source else ""
    if kind not in DIMENSIONS:
        raise UnitError(f"unknown quantity kind {kind!r}; valid kinds: {', '.join(DIMENSIONS)}")
    example = _EXAMPLES[kind]
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise UnitError(f'{name}{where}: expected a string with units such as "{example}", got {text!r}')
    if isinstance(text, (int, float)) or _NUMBER_ONLY.match(str(text)):
        if kind == "dimensionless":
            return float(text)
        raise UnitError(
            f'{name} = {text!r}{where}: a unit is missing; write it as a string with units, e.g. {name} = "{example}"'
        )
    if _NON_FINITE.match(str(text)):
        raise UnitError(f'{name} = {text!r}{where}: the value is not finite; give a number, e.g. {name} = "{example}"')
    # pint reads "%" as the number 0.01, so a forgotten or extra "%" would pass silently
    n_pct = str(text).count("%") + str(text).count("percent")
    has_pct = n_pct > 0
    if n_pct > 1:
        raise UnitError(f'{name} = {text!r}{where}: more than one % in the unit; write e.g. "{example}"')
    wants_pct = "percent" in DIMENSIONS[kind]
    if kind != "dimensionless" and has_pct != wants_pct:
        raise UnitError(
            f"{name} = {text!r}{where}: "
            + (
                "the unit needs a % (per cent of the valve opening)"
                if wants_pct
                else "a % does not belong in this unit"
            )
            + f'; write e.g. "{example}"'
        )
    ureg = registry()
    import pint

    try:
        q = ureg.Quantity(str(text).strip())
    except (pint.errors.UndefinedUnitError, pint.errors.DefinitionSyntaxError) as exc:
        raise UnitError(f'{name} = {text!r}{where}: unknown unit ({exc}); write e.g. "{example}"') from None
    except Exception as exc:  # pint raises a zoo of parse errors
        raise UnitError(f'{name} = {text!r}{where}: cannot parse ({exc}); write e.g. "{example}"') from None
    target = ureg.Unit(DIMENSIONS[kind])
    if not isinstance(q, ureg.Quantity) or q.dimensionality != target.dimensionality:
        got = _dims_text(q.dimensionality) if isinstance(q, ureg.Quantity) else "a plain number"
        article = "an" if kind[0] in "aeiou" else "a"
        raise UnitError(
            f"{name} = {text!r}{where}: expected {article} {kind.replace('_', ' ')} "
            f'(e.g. "{example}"), got units of {got}'
        )
    value = float(q.to(target).magnitude)
    if not math.isfinite(value):
        raise UnitError(f"{name} = {text!r}{where}: value is not finite")
    return value


def _dims_text(dims: Any) -> str:
    """``[length] ** 2`` style text of a pint dimensionality (pint cannot format Fraction exponents)."""
    items = dict(dims).items()
    if not items:
        return "dimensionless"
    return " * ".join(k if v == 1 else f"{k} ** {float(v):g}" for k, v in items)


def to_unit(value_si: float, kind: str, unit: str) -> float:
    """Convert an SI value of ``kind`` into ``unit``.

    Examples
    --------
    >>> to_unit(5.5e6, "pressure", "bar")
    55.0
    """
    ureg = registry()
    return float(ureg.Quantity(Fraction(value_si), DIMENSIONS[kind]).to(unit).magnitude)


def format_quantity(value_si: float, kind: str, unit: str | None = None) -> str:
    """Format an SI value as a string with units that :func:`parse_quantity` reads back exactly.

    Examples
    --------
    >>> format_quantity(5.5e6, "pressure", "bar")
    '55.0 bar'
    >>> parse_quantity(format_quantity(1.2345678901234567e-12, "leakage"), "leakage")
    1.2345678901234567e-12
    """
    if unit is None:
        return f"{value_si!r} {DIMENSIONS[kind].replace('**', '^')}"
    return f"{to_unit(value_si, kind, unit)!r} {unit}"
