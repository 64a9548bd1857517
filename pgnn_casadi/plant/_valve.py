"""Valve characteristic of the proportional 4/3 directional valve (paper Eq. 8, Fig. 1).

Two laws are offered:

* :attr:`ValveLaw.TABLE` -- manufacturer-style curves: flow across **one metering edge**
  ``Q_lpm`` for opening ``u_pct >= 0`` at pressure drop ``dp_bar >= 0`` on a rectangular grid
  (CSV in long format ``u_pct,dp_bar,Q_lpm``). The four edges of the valve are taken as
  identical. The table is interpolated in the coordinates
  ``(u, sqrt(dp))``: orifice-like curves are nearly linear in ``sqrt(dp)``, so the spline is
  accurate on coarse grids. The interpolant is the tensor-product not-a-knot cubic spline of the
  table, evaluated as plain CasADi SX arithmetic (see ``_spline_terms``), so it is C2, AD works
  through it, and it generates compact C code. :attr:`ValveInterpolation.LINEAR` instead
  interpolates the table piecewise linearly in its own axes ``(u, dp)`` (bilinear, as the 2-D
  lookup tables of most simulators and PLCs do); the identification refits with the other
  interpolant to measure how much the table's resolution moves its estimates.
* :attr:`ValveLaw.ORIFICE` -- the analytic square-root law of Eq. 15 per edge,
  ``Q = Q_nom * (u / 100 %) * sqrt(dp / dp_nom)``.

Sign conventions (the paper's Eqs. 4-5): ``Q_A`` flows *into* chamber A, ``Q_B`` flows *out of*
chamber B. For ``u >= 0`` the valve connects P->A and B->T; for ``u < 0`` it connects P->B and
A->T. The flow across an edge follows the sign of its pressure drop. Near ``dp = 0`` the square
root is replaced inside ``|dp| < dp_smooth`` (default 1 bar, a laminar-like band that keeps
the pressure equations non-stiff for fixed-step RK4) by the odd cubic
``sqrt(d) * (1.25 x - 0.25 x^3)``, ``x = dp / d``, which matches value and slope at ``|dp| = d``;
outside that band the law is exact.

Examples
--------
>>> v = ValveCharacteristic.orifice(Q_nom=40 / 60000, dp_nom=35e5)
>>> round(float(v.edge_flow_function()(100.0, 35e5)) * 60000, 9)
40.0
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import functools
import io
import itertools
import math
import os
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ParameterError, ValveTableError, delimiter_hint
from ..files import read_user_text

__all__ = [
    "BAR",
    "LPM",
    "PAPER_VALVE_CSV",
    "ValveCharacteristic",
    "ValveInterpolation",
    "ValveLaw",
    "paper_valve",
    "signed_sqrt",
]

LPM = 1.0 / 60000.0  #: one litre per minute in m^3/s
BAR = 1.0e5  #: one bar in Pa

#: The datasheet-style table shipped with the ``paper`` parameter set.
PAPER_VALVE_CSV = Path(__file__).with_name("data") / "paper_valve.csv"


class ValveLaw(enum.Enum):
    """How the edge flow Q(u, dp) is described."""

    TABLE = "table"
    ORIFICE = "orifice"


class ValveInterpolation(enum.Enum):
    """How a :attr:`ValveLaw.TABLE` characteristic is interpolated between its grid points.

    Examples
    --------
    >>> ValveInterpolation("linear").other
    <ValveInterpolation.SPLINE: 'spline'>
    """

    #: the tensor-product not-a-knot cubic spline in ``(u, sqrt(dp))`` (C2; the default)
    SPLINE = "spline"
    #: piecewise linear in ``u`` and in ``dp`` (bilinear in the table's own axes)
    LINEAR = "linear"

    @property
    def other(self) -> ValveInterpolation:
        """The other interpolant (what the identification's table check refits with)."""
        return ValveInterpolation.LINEAR if self is ValveInterpolation.SPLINE else ValveInterpolation.SPLINE


def signed_sqrt(dp: ca.SX | ca.MX | float, d: float) -> ca.SX | ca.MX | float:
    """``sign(dp) * sqrt(|dp|)``, with the odd cubic blend inside ``|dp| < d``.

    The blend ``sqrt(d) * (1.25 x - 0.25 x^3)`` with ``x = dp / d`` is C1 at ``|dp| = d`` and
    has the finite slope ``1.25 / sqrt(d)`` at zero; for ``|dp| >= d`` the result is exact.

    Examples
    --------
    >>> float(signed_sqrt(ca.DM(-4.0), 0.1))
    -2.0
    >>> float(signed_sqrt(ca.DM(0.0), 0.1))
    0.0
    """
    x = dp / d
    inner = math.sqrt(d) * (1.25 * x - 0.25 * x**3)
    outer = ca.sign(dp) * ca.sqrt(ca.fabs(dp))
    return ca.if_else(ca.fabs(dp) < d, inner, outer)


@dataclasses.dataclass(frozen=True)
class ValveCharacteristic:
    """Flow across one metering edge, Q(u, dp), and the resulting chamber flows.

    Use :meth:`from_csv`, :meth:`from_table` or :meth:`orifice` to build one.

    Attributes
    ----------
    law
        :class:`ValveLaw` of this characteristic.
    u_pct, dp_bar, Q_lpm
        Table grid (opening in %, pressure drop in bar) and flow in L/min, ``Q_lpm[i][j]``
        at ``u_pct[i]``, ``dp_bar[j]``. Empty for the orifice law.
    Q_nom, dp_nom
        Orifice law: flow (m^3/s) across one edge at 100 % opening and pressure drop ``dp_nom``
        (Pa). Zero for tables.
    dp_smooth
        Width (Pa) of the band around ``dp = 0`` where the square root is smoothed.
    interpolation
        :class:`ValveInterpolation` of a table between its grid points (ignored by the orifice law).
    source
        Where the characteristic came from (file path or description).
    """

    law: ValveLaw
    u_pct: tuple[float, ...] = ()
    dp_bar: tuple[float, ...] = ()
    Q_lpm: tuple[tuple[float, ...], ...] = ()
    Q_nom: float = 0.0
    dp_nom: float = 0.0
    dp_smooth: float = 1.0 * BAR
    source: str = ""
    interpolation: ValveInterpolation = ValveInterpolation.SPLINE

    def __post_init__(self) -> None:
        if not isinstance(self.interpolation, ValveInterpolation):
            raise ParameterError(
                f"valve {self.source or self.law.value}: interpolation = {self.interpolation!r} is not one of "
                + ", ".join(repr(m.value) for m in ValveInterpolation)
            )
        if not (isinstance(self.dp_smooth, (int, float)) and math.isfinite(self.dp_smooth) and self.dp_smooth > 0):
            raise ParameterError(
                f"valve {self.source or self.law.value}: dp_smooth = {self.dp_smooth!r} Pa must be a "
                f'positive pressure (the width of the laminar band around dp = 0; default "1 bar")'
            )

    # ------------------------------------------------------------------ constructors
    @classmethod
    def orifice(
        cls, *, Q_nom: float, dp_nom: float, dp_smooth: float = 1.0 * BAR, source: str = "orifice"
    ) -> ValveCharacteristic:
        """Square-root orifice law per edge: ``Q = Q_nom * u/100 * sqrt(dp/dp_nom)`` (SI).

        Examples
        --------
        >>> ValveCharacteristic.orifice(Q_nom=1e-3, dp_nom=5e5).law
        <ValveLaw.ORIFICE: 'orifice'>
        """
        if not (Q_nom > 0 and math.isfinite(Q_nom)):
            raise ValveTableError(f"valve orifice law: Q_nom must be positive, got {Q_nom!r} m^3/s")
        if not (dp_nom > 0 and math.isfinite(dp_nom)):
            raise ValveTableError(f"valve orifice law: dp_nom must be positive, got {dp_nom!r} Pa")
        return cls(law=ValveLaw.ORIFICE, Q_nom=float(Q_nom), dp_nom=float(dp_nom), dp_smooth=dp_smooth, source=source)

    @classmethod
    def from_table(
        cls,
        u_pct: Sequence[float],
        dp_bar: Sequence[float],
        Q_lpm: Sequence[Sequence[float]] | np.ndarray,
        *,
        source: str = "table",
        dp_smooth: float = 1.0 * BAR,
    ) -> ValveCharacteristic:
        """Build a table characteristic from a grid, validating it.

        Raises
        ------
        ValveTableError
            If the grid is not strictly increasing, too small, has negative values, or the flow
            at zero pressure drop is not zero.
        """
        u = np.asarray(u_pct, dtype=float)
        dp = np.asarray(dp_bar, dtype=float)
        Q = np.asarray(Q_lpm, dtype=float)
        where = f"valve table {source}"
        if u.size == 0 or dp.size == 0:
            raise ValveTableError(
                f"{where}: no data rows; give one row u_pct,dp_bar,Q_lpm per grid "
                f"point (at least 3 openings x 3 pressure drops)"
            )
        if u.ndim != 1 or dp.ndim != 1 or Q.shape != (u.size, dp.size):
            raise ValveTableError(
                f"{where}: flow grid has shape {Q.shape}, expected ({u.size}, {dp.size}) for "
                f"{u.size} openings x {dp.size} pressure drops"
            )
        for label, g in (("u_pct", u), ("dp_bar", dp)):
            if g.size < 3:
                raise ValveTableError(f"{where}: column {label} has {g.size} distinct values; give at least 3")
            if not np.all(np.isfinite(g)) or np.any(np.diff(g) <= 0):
                raise ValveTableError(f"{where}: column {label} values must be finite and distinct")
            if g[0] < 0:
                raise ValveTableError(
                    f"{where}: column {label} starts at {g[0]}; the table covers u >= 0 and "
                    f"dp >= 0 only (edges are symmetric, the sign follows the pressure drop)"
                )
        if not np.all(np.isfinite(Q)):
            raise ValveTableError(f"{where}: Q_lpm contains NaN or infinite values")
        if np.any(Q < 0):
            i, j = np.argwhere(Q < 0)[0]
            raise ValveTableError(
                f"{where}: negative flow Q_lpm={Q[i, j]} at u_pct={u[i]}, dp_bar={dp[j]}; "
                f"give flow magnitudes (the sign follows the pressure drop)"
            )
        if u[0] != 0.0:
            raise ValveTableError(
                f"{where}: the u_pct grid must start at 0 (the closed valve); it starts at {u[0]}. "
                f"Add the rows u_pct = 0 with Q_lpm = 0 (or the leakage flow of your valve)"
            )
        if dp[0] != 0.0:
            raise ValveTableError(
                f"{where}: the dp_bar grid must start at 0 (zero flow at zero pressure drop); it starts at {dp[0]}"
            )
        if np.any(np.abs(Q[:, 0]) > 1e-12):
            raise ValveTableError(f"{where}: flow at dp_bar = 0 must be 0 for every opening")
        # a metering edge passes more flow when it opens further or sees a larger pressure drop;
        # a point that breaks that (a typo, a factor off its neighbours) would silently bend the fit
        tol = 0.02 * float(Q.max()) if Q.size else 0.0
        for axis, label in ((0, "u_pct"), (1, "dp_bar")):
            dq = np.diff(Q, axis=axis)
            if np.any(dq < -tol):
                i, j = np.argwhere(dq < -tol)[0]
                i2, j2 = (i + 1, j) if axis == 0 else (i, j + 1)
                raise ValveTableError(
                    f"{where}: flow is not monotone in {label}: Q_lpm = {Q[i, j]:g} at u_pct = {u[i]:g}, "
                    f"dp_bar = {dp[j]:g} but {Q[i2, j2]:g} at u_pct = {u[i2]:g}, dp_bar = {dp[j2]:g}; a valve "
                    f"edge passes more flow when it opens further or sees a larger pressure drop: check "
                    f"these rows for a typo"
                )
        return cls(
            law=ValveLaw.TABLE,
            u_pct=tuple(float(a) for a in u),
            dp_bar=tuple(float(a) for a in dp),
            Q_lpm=tuple(tuple(float(b) for b in row) for row in Q),
            dp_smooth=dp_smooth,
            source=source,
        )

    @classmethod
    def from_csv(cls, path: str | os.PathLike[str]) -> ValveCharacteristic:
        """Read a long-format CSV ``u_pct,dp_bar,Q_lpm`` (``#`` comment lines allowed).

        Raises
        ------
        ValveTableError
            Naming the file and line, if the file is missing, a column is absent, a value is
            not a number, or the grid is not rectangular.
        """
        path = Path(path)
        if not path.is_file():
            raise ValveTableError(f"valve table {path}: file not found")
        text = read_user_text(path, "valve table", ValveTableError)
        return cls._from_csv_text(text, source=str(path))

    @classmethod
    def _from_csv_text(cls, text: str, *, source: str) -> ValveCharacteristic:
        lines = [
            (n + 1, ln) for n, ln in enumerate(text.splitlines()) if ln.strip() and not ln.lstrip().startswith("#")
        ]
        if not lines:
            raise ValveTableError(
                f"valve table {source}: file is empty; expected a header u_pct,dp_bar,Q_lpm and one row per grid point"
            )
        header_no, header = lines[0]
        cols = [c.strip() for c in next(csv.reader([header]))]
        needed = ("u_pct", "dp_bar", "Q_lpm")
        missing = [c for c in needed if c not in cols]
        if missing:
            raise ValveTableError(
                f"valve table {source}, line {header_no}: missing column(s) {', '.join(missing)}; "
                f"the header must name u_pct,dp_bar,Q_lpm (found {', '.join(cols)}){delimiter_hint(header)}"
            )
        idx = [cols.index(c) for c in needed]
        triples: dict[tuple[float, float], float] = {}
        for n, ln in lines[1:]:
            row = next(csv.reader([ln]))
            try:
                vals = [float(row[i]) for i in idx]
            except (ValueError, IndexError):
                raise ValveTableError(
                    f"valve table {source}, line {n}: expected three numbers u_pct,dp_bar,Q_lpm, got {ln.strip()!r}"
                ) from None
            if not all(math.isfinite(v) for v in vals):
                raise ValveTableError(f"valve table {source}, line {n}: NaN or infinite value")
            key = (vals[0], vals[1])
            if key in triples:
                raise ValveTableError(
                    f"valve table {source}, line {n}: duplicate grid point u_pct={vals[0]}, dp_bar={vals[1]}"
                )
            triples[key] = vals[2]
        us = sorted({k[0] for k in triples})
        dps = sorted({k[1] for k in triples})
        if len(triples) != len(us) * len(dps):
            absent = [(a, b) for a in us for b in dps if (a, b) not in triples][:3]
            raise ValveTableError(
                f"valve table {source}: the grid is not rectangular: {len(us)} openings x "
                f"{len(dps)} pressure drops need {len(us) * len(dps)} rows, found "
                f"{len(triples)}; missing e.g. " + ", ".join(f"(u_pct={a}, dp_bar={b})" for a, b in absent)
            )
        Q = np.array([[triples[(a, b)] for b in dps] for a in us])
        return cls.from_table(us, dps, Q, source=source)

    # ------------------------------------------------------------------ output
    def to_csv_text(self) -> str:
        """The table in the long CSV format (orifice laws are sampled on a default grid)."""
        if self.law is ValveLaw.ORIFICE:
            raise ValveTableError('an orifice law has no table; use law = "orifice" in TOML')
        buf = io.StringIO()
        buf.write("u_pct,dp_bar,Q_lpm\n")
        for i, u in enumerate(self.u_pct):
            for j, dp in enumerate(self.dp_bar):
                buf.write(f"{u!r},{dp!r},{self.Q_lpm[i][j]!r}\n")
        return buf.getvalue()

    # ------------------------------------------------------------------ CasADi
    @functools.cached_property
    def _spline_terms(self) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
        """Separable form of the tensor-product cubic spline of the table.

        The table ``Q[i, j]`` on the grid ``(u_i, s_j = sqrt(dp_j))`` is split by SVD into
        ``sum_k a_k(u_i) b_k(s_j)`` (as many terms as reproduce every entry to 1 ppm of the largest
        flow); each factor is interpolated by a not-a-knot cubic spline, or by one cubic
        polynomial when that passes through all its points to 1 ppm (e.g. flow exactly
        proportional to sqrt(dp)), which is much cheaper to evaluate.
        Because 1-D spline interpolation is linear, the sum over all numerically non-zero terms
        *is* the tensor-product cubic spline of the table (to rounding), but it evaluates as cheap
        SX arithmetic (no lookup call) and the ``u`` factors are computed once per sample.
        Returns ``((a_coefficients, b_coefficients), ...)`` in scipy ``PPoly`` layout (cubic; for
        :attr:`ValveInterpolation.LINEAR` linear pieces, the ``b`` factors in ``dp`` in bar).
        """
        Q = np.asarray(self.Q_lpm, dtype=float) * LPM
        U, S, Vt = np.linalg.svd(Q, full_matrices=False)
        # smallest rank that reproduces every table entry to 1 ppm of full scale (far below the
        # resolution of any datasheet curve); rounding noise in the table would otherwise add terms
        scale = max(float(np.abs(Q).max()), 1e-300)
        rank = len(S)
        for r in range(1, len(S) + 1):
            if np.abs(Q - (U[:, :r] * S[:r]) @ Vt[:r]).max() <= 1e-6 * scale:
                rank = r
                break
        u_grid = np.asarray(self.u_pct)
        if self.interpolation is ValveInterpolation.LINEAR:
            # bilinear in (u, dp) is the tensor product of 1-D linear interpolants: the same
            # separable sum, with piecewise-linear factors (the second one in dp, not sqrt(dp))
            dp_grid = np.asarray(self.dp_bar)
            return tuple((_linear(u_grid, U[:, k] * S[k]), _linear(dp_grid, Vt[k, :])) for k in range(rank))
        s_grid = np.sqrt(np.asarray(self.dp_bar))
        terms = []
        for k in range(rank):
            terms.append((_factor(u_grid, U[:, k] * S[k]), _factor(s_grid, Vt[k, :])))
        return tuple(terms)

    @staticmethod
    def _piecewise(x: ca.SX, knots: tuple[float, ...], c: np.ndarray) -> ca.SX:
        """Evaluate a ``PPoly`` (coefficients ``c``, breakpoints ``knots``) at ``x``.

        ``x`` must lie in ``[knots[0], knots[-1]]`` (callers clamp). A single column of ``c`` is
        a global polynomial in ``x - knots[0]``. Cubic (4 rows) or linear (2 rows) pieces.
        """

        def seg(i: int) -> ca.SX:
            d = x - knots[i]
            out = c[0, i]
            for row in range(1, c.shape[0]):
                out = out * d + c[row, i]
            return out

        out = seg(0)
        for i in range(1, c.shape[1]):
            out = ca.if_else(x >= knots[i], seg(i), out)
        return out

    @functools.cached_property
    def rings_negative(self) -> bool:
        """Whether the table's spline passes below zero flow between its grid points.

        A cubic spline through a table with a kink (a spool overlap: no flow up to 0.8 %, then a
        rise) overshoots to *negative* flows inside the overlap, an edge flowing against its
        pressure drop; :meth:`edge_flow` then clips it at zero. Tables whose spline stays
        non-negative (the paper's) keep their exact spline.
        """
        if self.law is ValveLaw.ORIFICE or self.interpolation is ValveInterpolation.LINEAR:
            return False

        def ev(grid: np.ndarray, c: np.ndarray, x: np.ndarray) -> np.ndarray:
            i = np.clip(np.searchsorted(grid, x, side="right") - 1, 0, c.shape[1] - 1)
            d = x - grid[i]
            return ((c[0, i] * d + c[1, i]) * d + c[2, i]) * d + c[3, i]

        u_grid = np.asarray(self.u_pct, dtype=float)
        s_grid = np.sqrt(np.asarray(self.dp_bar, dtype=float))
        uu = np.unique(np.concatenate([np.linspace(a, b, 17) for a, b in itertools.pairwise(u_grid)]))
        ss = np.unique(np.concatenate([np.linspace(a, b, 9) for a, b in itertools.pairwise(s_grid)]))
        total = sum(np.outer(ev(u_grid, a, uu), ev(s_grid, b, ss)) for a, b in self._spline_terms)
        scale = max(float(np.abs(np.asarray(self.Q_lpm)).max()) * LPM, 1e-300)
        return bool(np.min(total) < -1e-9 * scale)

    def _table_flow(self, u_pct: ca.SX, s: ca.SX) -> ca.SX:
        """Tensor spline ``T(u, s)`` (m^3/s) for ``s >= 0``; linear in ``s`` beyond the grid
        (clipped at zero where the spline rings below it, see :attr:`rings_negative`)."""
        u_c = ca.fmin(ca.fmax(u_pct, self.u_pct[0]), self.u_pct[-1])
        s_max = math.sqrt(self.dp_bar[-1])
        s_c = ca.fmin(s, s_max)
        if self.interpolation is ValveInterpolation.LINEAR:
            x_c, x_knots = s_c * s_c, self.dp_bar  # the second axis is dp itself
        else:
            x_c, x_knots = s_c, tuple(math.sqrt(d) for d in self.dp_bar)
        total = 0
        for a, b in self._spline_terms:
            total = total + self._piecewise(u_c, self.u_pct, a) * self._piecewise(x_c, x_knots, b)
        if self.rings_negative:
            total = ca.fmax(total, 0.0)
        # beyond the last pressure drop, extrapolate with the orifice law of the last column
        return total * ca.fmax(s / s_max, 1.0)

    def edge_flow(self, u_pct: ca.SX, dp: ca.SX) -> ca.SX:
        """Symbolic flow (m^3/s) across one edge at opening ``u_pct >= 0`` and signed drop ``dp`` (Pa).

        Openings beyond the table are clamped to its range (a valve cannot open further).
        """
        if self.law is ValveLaw.ORIFICE:
            r = signed_sqrt(dp, self.dp_smooth)
            return self.Q_nom * (u_pct / 100.0) * r / math.sqrt(self.dp_nom)
        r_bar = signed_sqrt(dp / BAR, self.dp_smooth / BAR)  # sign(dp) sqrt(|dp| in bar)
        return ca.sign(r_bar) * self._table_flow(u_pct, ca.fabs(r_bar))

    def edge_flow_function(self) -> ca.Function:
        """Named CasADi Function ``valve_edge(u_pct, dp) -> Q`` (SI)."""
        u = ca.SX.sym("u_pct")
        dp = ca.SX.sym("dp")
        return ca.Function("valve_edge", [u, dp], [self.edge_flow(u, dp)], ["u_pct", "dp"], ["Q"])

    def chamber_flows(
        self, u_pct: ca.SX, p_A: ca.SX, p_B: ca.SX, p_S: ca.SX | float, p_T: ca.SX | float
    ) -> tuple[ca.SX, ca.SX]:
        """Flows ``(Q_A, Q_B)``: into chamber A and out of chamber B (Eqs. 4-5 signs).

        For ``u >= 0``: ``Q_A = Q(u, p_S - p_A)``, ``Q_B = Q(u, p_B - p_T)``;
        for ``u < 0``: ``Q_A = -Q(|u|, p_A - p_T)``, ``Q_B = -Q(|u|, p_S - p_B)``.
        """
        if self.closed_at_zero:
            # each edge pair is either P->A/B->T or P->B/A->T: two edge evaluations suffice
            a = ca.fabs(u_pct)
            fwd = u_pct >= 0
            sgn = ca.if_else(fwd, 1.0, -1.0)
            Q_A = sgn * self.edge_flow(a, ca.if_else(fwd, p_S - p_A, p_A - p_T))
            Q_B = sgn * self.edge_flow(a, ca.if_else(fwd, p_B - p_T, p_S - p_B))
            return Q_A, Q_B
        up = ca.fmax(u_pct, 0.0)
        un = ca.fmax(-u_pct, 0.0)
        Q_A = self.edge_flow(up, p_S - p_A) - self.edge_flow(un, p_A - p_T)
        Q_B = self.edge_flow(up, p_B - p_T) - self.edge_flow(un, p_S - p_B)
        return Q_A, Q_B

    @property
    def closed_at_zero(self) -> bool:
        """True when no edge passes flow at 0 % opening (zero-lap or overlapped spool)."""
        if self.law is ValveLaw.ORIFICE:
            return True
        return self.u_pct[0] == 0.0 and not any(q != 0.0 for q in self.Q_lpm[0])

    def load_flow(self, u_pct: ca.SX, p_L: ca.SX, p_S: ca.SX | float, p_T: ca.SX | float) -> ca.SX:
        """Load flow ``Q_L = (Q_A + Q_B) / 2`` at the chamber pressures of Eq. 16.

        ``p_A = (p_S + p_L) / 2`` and ``p_B = (p_S - p_L) / 2`` (Eq. 16); the return edge drains to
        the tank pressure ``p_T`` of the parameter set.
        """
        p_A = 0.5 * (p_S + p_L)
        p_B = 0.5 * (p_S - p_L)
        Q_A, Q_B = self.chamber_flows(u_pct, p_A, p_B, p_S, p_T)
        return 0.5 * (Q_A + Q_B)

    def scaled(self, gain: float) -> ValveCharacteristic:
        """The same valve with every flow multiplied by ``gain`` (e.g. a valve-gain perturbation)."""
        if self.law is ValveLaw.ORIFICE:
            return dataclasses.replace(self, Q_nom=self.Q_nom * gain, source=f"{self.source} x{gain:g}")
        return dataclasses.replace(
            self,
            Q_lpm=tuple(tuple(q * gain for q in row) for row in self.Q_lpm),
            source=f"{self.source} x{gain:g}",
        )

    def describe(self) -> str:
        """One-line human description."""
        if self.law is ValveLaw.ORIFICE:
            return f"orifice law, {self.Q_nom / LPM:g} L/min per edge at 100 % and {self.dp_nom / BAR:g} bar"
        how = "" if self.interpolation is ValveInterpolation.SPLINE else ", interpolated linearly in (u, dp)"
        return (
            f"table {self.source} ({len(self.u_pct)} openings {self.u_pct[0]:g}..{self.u_pct[-1]:g} %"
            f" x {len(self.dp_bar)} pressure drops {self.dp_bar[0]:g}..{self.dp_bar[-1]:g} bar{how})"
        )


@functools.lru_cache(maxsize=1)
def paper_valve() -> ValveCharacteristic:
    """The datasheet-style table shipped with the ``paper`` set (``data/paper_valve.csv``)."""
    return ValveCharacteristic.from_csv(PAPER_VALVE_CSV)


def _synthesise_paper_table() -> str:  # pragma: no cover - used once to write the CSV
    """Write the shipped table: a progressive spool, square-root orifice per edge.

    ``Q = K (u + r u^2) sqrt(dp)`` with ``r`` and ``K`` chosen so that, at the nominal point of
    Table 3 (u = 14 %, p_L = 20 bar, p_S = 55 bar, p_T = 1 bar, Eq. 16 pressures), the load flow is
    3.37 L/min and its slope in u is 0.286634 L/min/%.
    """
    dpa, dpb = 17.5, 16.5
    S = 0.5 * (math.sqrt(dpa) + math.sqrt(dpb))
    ratio = 3.37 / 0.286634
    r = (14.0 - ratio) / (28.0 * ratio - 196.0)
    K = 0.286634 / (S * (1.0 + 28.0 * r))
    us = [0, 1, 2, 3, 4, 5, 6, 8, 10, 12, 14, 16, 18, 20, 25, 30, 40, 50, 60, 70, 80, 90, 100]
    dps = [0, 0.5, 1, 2, 3, 5, 7.5, 10, 15, 20, 25, 30, 40, 50, 60]
    out = io.StringIO()
    out.write("# Datasheet-style flow curves of one metering edge of the proportional valve.\n")
    out.write(
        "# Synthesised for pgnn-casadi: progressive spool Q = K (u + r u^2) sqrt(dp), "
        f"K = {K:.6g} L/min/%/sqrt(bar), r = {r:.6g} 1/%,\n"
    )
    out.write(
        "# calibrated so that the nominal point of the paper's Table 3 (u = 14 %, "
        "p_L = 20 bar) gives Q_L = 3.37 L/min and C_q = 0.286634 L/min/%.\n"
    )
    out.write("u_pct,dp_bar,Q_lpm\n")
    for u in us:
        for dp in dps:
            q = K * (u + r * u * u) * math.sqrt(dp)
            out.write(f"{u},{dp},{q:.6f}\n")
    return out.getvalue()


def _linear(grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear ``PPoly`` coefficients (slope, value) of the interpolant through ``(grid, values)``."""
    return np.vstack([np.diff(values) / np.diff(grid), values[:-1]])


def _factor(grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Cubic ``PPoly`` coefficients through ``(grid, values)``: one global cubic if it fits to 1 ppm,
    else the not-a-knot cubic spline."""
    from scipy.interpolate import CubicSpline

    if grid.size < 4:
        # three points: a cubic is underdetermined; the not-a-knot spline is their parabola
        return CubicSpline(grid, values, bc_type="not-a-knot").c
    scale = max(float(np.abs(values).max()), 1e-300)
    d = grid - grid[0]
    # cubic through the first point exactly (no flow at u = 0 or dp = 0 stays exactly none)
    A = np.column_stack([d**3, d**2, d])
    c3, c2, c1 = np.linalg.lstsq(A, values - values[0], rcond=None)[0]
    coef = np.array([c3, c2, c1, values[0]])
    if np.abs(np.polyval(coef, d) - values).max() <= 1e-6 * scale:
        return coef.reshape(4, 1)
    return CubicSpline(grid, values, bc_type="not-a-knot").c
