"""Reduced-order linearised actuator model with external force (paper Sec. 2.1.3, Eqs. 14-35).

Three frozen values, in the order they are built:

* :class:`OperatingPoint` -- the linearisation point ``(u_hat, pL_hat)`` of the load flow
  (Eq. 17) with ``QL_hat``, ``C_q = dQ_L/du`` and ``C_qp = -dQ_L/dp_L``. They are either *given*
  (the ``paper`` set carries Table 3's values) or computed from the valve characteristic with exact
  CasADi AD on :meth:`~pgnn_casadi.plant.ValveCharacteristic.load_flow` at the Eq. 16 chamber
  pressures; :attr:`OperatingPoint.source` records which.
* :class:`ReducedModel` -- the coefficients C1..C7 (Eq. 31) and A1, A0, B1, B0, C (Eq. 34) of

      pL'' + A1 pL' + A0 pL = B1 u' + B0 u + C                                   (Eq. 35)

  and :meth:`ReducedModel.to_control` -> :class:`ControlModel` (python-control objects).
* :class:`StepComparison` -- the Fig. 5 analogue: step responses of the full nonlinear
  :class:`~pgnn_casadi.plant.Process` model and of the reduced model, and the force errors
  (:func:`compare_step_responses`; the figure is drawn by :mod:`pgnn_casadi.plots.reduce`).

Units are SI throughout (Pa, m^3/s, N, s) with the valve opening ``u`` in %.

Sign convention: ``C_qp = -dQ_L/dp_L > 0``. Eq. 17 subtracts ``C_qp (p_L - p_L_hat)``, so C_qp must
be the *negative* slope; Eq. 19 prints it as ``dQ_L/dp_L`` with a minus sign in front of the
orifice expression, i.e. the same positive number.

Examples
--------
>>> from pgnn_casadi.plant import paper_parameters
>>> rm = ReducedModel.from_parameters(paper_parameters())
>>> rm.operating_point.source
<OperatingPointSource.GIVEN: 'given'>
>>> round(rm.C4, 9), round(rm.C5, 9)
(700.0, 0.46825)
>>> round(rm.dc_gain / 1e5, 4)  # B0 / A0 in bar per %
0.3718
"""

from __future__ import annotations

import dataclasses
import enum
import math
from collections.abc import Sequence
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ConfigurationError, OperatingPointError, ParameterError
from ..plant import BAR, LPM, MODEL_PARAMETERS, ParameterSet, Process, ValveCharacteristic
from ..sim import SimulationSettings, Simulator

__all__ = [
    "COEFFICIENT_NAMES",
    "COEFFICIENT_UNITS",
    "ControlModel",
    "ImposedSpeedModel",
    "OperatingPoint",
    "OperatingPointSource",
    "ReducedModel",
    "StepComparison",
    "VelocityRelation",
    "compare_step_responses",
    "valve_linearisation",
]

#: Coefficient names of Eqs. 31 and 34, in the order of :meth:`ReducedModel.coefficients`.
COEFFICIENT_NAMES: tuple[str, ...] = (
    "C1",
    "C2",
    "C3",
    "C4",
    "C5",
    "C6",
    "C7",
    "A1",
    "A0",
    "B1",
    "B0",
    "C",
)

#: SI unit of each coefficient (u in %).
COEFFICIENT_UNITS: dict[str, str] = {
    "C1": "1/s",
    "C2": "Pa/(s*%)",
    "C3": "Pa/(N*s)",
    "C4": "1/s",
    "C5": "m^2/s",
    "C6": "N/s",
    "C7": "Pa/s",
    "A1": "1/s",
    "A0": "1/s^2",
    "B1": "Pa/(s*%)",
    "B0": "Pa/(s^2*%)",
    "C": "Pa/s^2",
}


class OperatingPointSource(enum.Enum):
    """Where ``QL_hat``, ``C_q`` and ``C_qp`` of an :class:`OperatingPoint` came from."""

    GIVEN = "given"  #: all three from the parameter set (e.g. Table 3)
    VALVE = "valve"  #: at least one computed from the valve characteristic (exact AD)


class VelocityRelation(enum.Enum):
    """How the reduction relates the piston speed to the material force (Eq. 25).

    ``PAPER``: ``v = tau_ext/m F_ext`` exactly as printed. Integrating ``m v' = tau_ext F_ext'``
    (Eqs. 23-24) gives ``v = tau_ext/m F_ext + const``; the paper drops the constant, which is
    exact for a material that starts flowing from rest at zero force (``F_yield = 0``).
    ``YIELD_OFFSET``: keep the constant of a material that starts from rest at the threshold,
    ``v = tau_ext/m (F_ext - F_yield)`` (the full model's Eqs. 11-13 above yield). This changes only
    ``C6``, ``C7`` and ``C``; ``A1, A0, B1, B0`` are the same.
    """

    PAPER = "paper"
    YIELD_OFFSET = "yield_offset"


# ---------------------------------------------------------------------------------- operating point
def valve_linearisation(valve: ValveCharacteristic, *, p_S: float, p_T: float) -> ca.Function:
    """Named Function ``load_flow_linearisation(u_hat, pL_hat) -> (QL_hat, C_q, C_qp)``.

    ``Q_L = (Q_A + Q_B)/2`` at the Eq. 16 pressures (:meth:`ValveCharacteristic.load_flow`);
    ``C_q = dQ_L/du`` and ``C_qp = -dQ_L/dp_L`` are exact CasADi derivatives (of the orifice law,
    Eqs. 18-19, or of the table's C2 spline interpolant).

    Examples
    --------
    >>> from pgnn_casadi.plant import paper_valve
    >>> f = valve_linearisation(paper_valve(), p_S=55e5, p_T=1e5)
    >>> round(float(f(14.0, 20e5)[0]) / LPM, 6)
    3.37
    """
    u = ca.SX.sym("u_hat")
    pL = ca.SX.sym("pL_hat")
    Q = valve.load_flow(u, pL, p_S, p_T)
    return ca.Function(
        "load_flow_linearisation",
        [u, pL],
        [Q, ca.jacobian(Q, u), -ca.jacobian(Q, pL)],
        ["u_hat", "pL_hat"],
        ["QL_hat", "C_q", "C_qp"],
    )


@dataclasses.dataclass(frozen=True)
class OperatingPoint:
    """Linearisation point of the load flow, Eq. 17 (SI, ``u_hat`` in %).

    Attributes
    ----------
    u_hat
        Valve opening (%), > 0.
    pL_hat
        Load pressure ``p_A - p_B`` (Pa).
    QL_hat
        Load flow at the point (m^3/s).
    C_q
        ``dQ_L/du`` (m^3/s per %), > 0.
    C_qp
        ``-dQ_L/dp_L`` (m^3/(s Pa)), >= 0 (the physical sign convention of Eq. 17).
    source
        :class:`OperatingPointSource`.
    computed
        Names among ``QL_hat, C_q, C_qp`` that were computed from the valve (empty when given).
    valve
        Description of the valve characteristic used for the computed values.

    Raises
    ------
    OperatingPointError
        If ``u_hat <= 0``, ``C_q <= 0``, ``C_qp < 0`` or a value is not finite.
    """

    u_hat: float
    pL_hat: float
    QL_hat: float
    C_q: float
    C_qp: float
    source: OperatingPointSource
    computed: tuple[str, ...] = ()
    valve: str = ""

    def __post_init__(self) -> None:
        for n in ("u_hat", "pL_hat", "QL_hat", "C_q", "C_qp"):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not math.isfinite(float(v)):
                raise OperatingPointError(f"operating point {n} = {v!r} is not a finite number")
            object.__setattr__(self, n, float(v))
        if not self.u_hat > 0:
            raise OperatingPointError(
                f"operating point u_hat = {self.u_hat:g} %: the reduced model linearises about an "
                f"opening u_hat > 0 (positive piston speed, Eq. 26); the paper uses 14 %"
            )

        def where_of(key: str) -> str:
            return f" (from the valve {self.valve})" if key in self.computed else " (given)"

        where = where_of("C_q")
        if not self.C_q > 0:
            raise OperatingPointError(
                f"operating point u_hat = {self.u_hat:g} %, pL_hat = {self.pL_hat / BAR:g} bar: "
                f"C_q = dQ_L/du = {self.C_q / LPM + 0.0:.6g} L/min/%{where} is not positive; the valve "
                f"does not meter there (opening beyond the table, or pL_hat too close to p_S). "
                f"Choose u_hat inside the valve's range and pL_hat well below p_S"
            )
        where = where_of("C_qp")
        if self.C_qp < 0:
            raise OperatingPointError(
                f"operating point: C_qp = {self.C_qp / LPM * BAR:.6g} L/min/bar{where} is negative; "
                f"the convention is C_qp = -dQ_L/dp_L >= 0 (flow falls as the load pressure rises). "
                f"Give the positive value (Table 3: 0.019195 L/min/bar)"
            )

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_params(
        cls,
        params: ParameterSet,
        *,
        u_hat: float | None = None,
        pL_hat: float | None = None,
        from_valve: bool = False,
    ) -> OperatingPoint:
        """The operating point of a parameter set, optionally moved and/or computed from the valve.

        Parameters
        ----------
        params
            Parameter set; its ``operating_point`` gives the default ``u_hat``, ``pL_hat`` and any
            given ``QL_hat``, ``C_q``, ``C_qp``.
        u_hat, pL_hat
            Override the point (%, Pa).
        from_valve
            Compute all three values from ``params.valve`` even when the set gives them.

        Raises
        ------
        OperatingPointError
            On ``u_hat <= 0``, ``|pL_hat| >= p_S``, a valve slope ``C_q <= 0`` there, or when the
            point is moved away from the one the given values belong to without ``from_valve``.

        Examples
        --------
        >>> from pgnn_casadi.plant import paper_parameters
        >>> op = OperatingPoint.from_params(paper_parameters(), from_valve=True)
        >>> op.source, round(op.QL_hat / LPM, 4), round(op.C_qp / LPM * BAR, 4)
        (<OperatingPointSource.VALVE: 'valve'>, 3.37, 0.0496)
        """
        spec = params.operating_point
        where = f"parameter set {params.name or params.source or 'unnamed'}"
        u = spec.u_hat if u_hat is None else float(u_hat)
        pL = spec.pL_hat if pL_hat is None else float(pL_hat)
        if not (math.isfinite(u) and u > 0):
            raise OperatingPointError(
                f"u_hat = {u!r} %: the operating point needs an opening u_hat > 0 (the reduced "
                f"model assumes a positive piston speed); the paper uses 14 %"
            )
        if not (math.isfinite(pL) and abs(pL) < params.p_S):
            raise OperatingPointError(
                f"pL_hat = {pL / BAR:g} bar: the load pressure must satisfy |pL_hat| < p_S = "
                f"{params.p_S / BAR:g} bar ({where}); with Eq. 16 the supply edge has no pressure "
                f"drop left at pL_hat = p_S. The paper uses 20 bar"
            )
        given = {"QL_hat": spec.QL_hat, "C_q": spec.C_q, "C_qp": spec.C_qp}
        any_given = any(v is not None for v in given.values())
        moved = (u != spec.u_hat) or (pL != spec.pL_hat)
        if any_given and moved and not from_valve:
            raise OperatingPointError(
                f"{where} gives QL_hat/C_q/C_qp for u_hat = {spec.u_hat:g} %, pL_hat = "
                f"{spec.pL_hat / BAR:g} bar; they do not hold at u_hat = {u:g} %, pL_hat = "
                f"{pL / BAR:g} bar. Compute them from the valve (--from-valve / from_valve=True) or "
                f"put the new point with its values into the [operating_point] section"
            )
        use = {k: (None if from_valve else v) for k, v in given.items()}
        computed = tuple(k for k, v in use.items() if v is None)
        values: dict[str, float] = {}
        if computed:
            f = valve_linearisation(params.valve, p_S=params.p_S, p_T=params.p_T)
            Q, Cq, Cqp = (float(a) for a in f(u, pL))
            values = {"QL_hat": Q, "C_q": Cq, "C_qp": Cqp}
        final = {k: (values[k] if v is None else float(v)) for k, v in use.items()}
        return cls(
            u_hat=u,
            pL_hat=pL,
            QL_hat=final["QL_hat"],
            C_q=final["C_q"],
            C_qp=final["C_qp"],
            source=OperatingPointSource.VALVE if computed else OperatingPointSource.GIVEN,
            computed=computed,
            valve=params.valve.describe() if computed else "",
        )

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (SI; ``source`` as its string value)."""
        return {
            "u_hat": self.u_hat,
            "pL_hat": self.pL_hat,
            "QL_hat": self.QL_hat,
            "C_q": self.C_q,
            "C_qp": self.C_qp,
            "source": self.source.value,
        }


# ---------------------------------------------------------------------------------- reduced model
@dataclasses.dataclass(frozen=True, eq=False)
class ControlModel:
    """python-control views of the reduced model (from :meth:`ReducedModel.to_control`).

    The constant ``C`` of Eq. 35 is kept as an offset. With ``x_offset`` the equilibrium of the
    affine system at ``u = 0`` (``pL_offset = C / A0``), the exact relation is
    ``p_L(t) = pL_offset + (G u)(t)`` when the model starts at ``x_offset``; in steady state
    ``p_L = G(0) u + C / A0`` for any start.

    Attributes
    ----------
    tf
        ``G(s) = (B1 s + B0) / (s^2 + A1 s + A0)``, input ``u`` (%), output ``pL`` (Pa).
    ss
        Eqs. 29-30 in deviation from ``x_offset``: states ``pL, F_ext``, input ``u``, output
        ``pL``; its transfer function equals :attr:`tf`.
    ss_affine
        Eqs. 29-30 in absolute states, inputs ``u`` and ``one`` (feed the constant 1): the
        second column of B is ``(C7, -C6)``.
    x_offset
        Equilibrium state ``(pL, F_ext)`` of the affine system at ``u = 0``.
    pL_offset
        ``C / A0`` (Pa), the first entry of :attr:`x_offset`.
    """

    tf: Any
    ss: Any
    ss_affine: Any
    x_offset: np.ndarray
    pL_offset: float


@dataclasses.dataclass(frozen=True)
class ReducedModel:
    """Linearised reduced-order actuator model with external force, Eqs. 27-35.

    Built by :meth:`from_parameters`. Assumptions of the reduction (Sec. 2.1.3):

    * internal and external leakage neglected (``C_i = C_e = 0``);
    * ``|Q_A| = |Q_B|``, load pressure ``p_L = p_A - p_B`` (Eq. 14) and load flow linearised at the
      operating point (Eq. 17), chamber pressures ``p_A, p_B = (p_S +- p_L)/2`` (Eq. 16, zero
      tank pressure);
    * one chamber equation for ``p_L`` with the total volume ``V_t = V_A0 + V_B0`` and the mean
      area ``A_bar = (A_A + A_B)/2`` (Eq. 21), actuator force ``F_act = p_L A_bar`` (Eq. 22);
    * operating point well above ``F_yield``: the material is a first-order lag,
      ``F_ext' = (F_p - F_ext)/tau_ext`` (Eq. 23), and ``v = tau_ext/m F_ext`` (Eq. 25, see
      :class:`VelocityRelation`);
    * continuous forward motion ``v > 0``: ``F_int = sigma v + F_c0`` (Eq. 26, no Stribeck term),
      ``F_p = p_L A_bar - F_int``.

    The paper's ``Q̇_L`` in Eqs. 21, 27 and 31 is read as ``Q̂_L`` (the load flow at the operating
    point of Eq. 17); Eqs. 32-33 print ``-ṗ_L`` where the derivative of Eq. 29 gives ``-p̈_L``
    (the second derivative is missing; Eq. 35 is right). ``C = C6 C3 + C4 C7`` as printed in
    Eq. 34 (re-derived in the tests).

    Attributes
    ----------
    operating_point
        The :class:`OperatingPoint`.
    beta, V_t, A_bar, m, tau_ext, sigma, F_c0, F_yield
        Physical values used (SI).
    velocity_relation
        :class:`VelocityRelation` (Eq. 25 as printed by default).
    C1, C2, C3, C4, C5, C6, C7
        Eq. 31 (units in :data:`COEFFICIENT_UNITS`).
    A1, A0, B1, B0, C
        Eq. 34.
    """

    operating_point: OperatingPoint
    beta: float
    V_t: float
    A_bar: float
    m: float
    tau_ext: float
    sigma: float
    F_c0: float
    F_yield: float = 0.0
    velocity_relation: VelocityRelation = VelocityRelation.PAPER
    C1: float = dataclasses.field(init=False)
    C2: float = dataclasses.field(init=False)
    C3: float = dataclasses.field(init=False)
    C4: float = dataclasses.field(init=False)
    C5: float = dataclasses.field(init=False)
    C6: float = dataclasses.field(init=False)
    C7: float = dataclasses.field(init=False)
    A1: float = dataclasses.field(init=False)
    A0: float = dataclasses.field(init=False)
    B1: float = dataclasses.field(init=False)
    B0: float = dataclasses.field(init=False)
    C: float = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        for n in ("beta", "V_t", "A_bar", "m", "tau_ext"):
            if not getattr(self, n) > 0:
                raise ParameterError(f"reduced model: {n} = {getattr(self, n)!r} must be positive")
        op = self.operating_point
        k = 4.0 * self.beta / self.V_t  # hydraulic stiffness of Eq. 21 (Pa/m^3)
        C1 = k * op.C_qp
        C2 = k * op.C_q
        C3 = k * self.A_bar * self.tau_ext / self.m
        C4 = 1.0 / self.tau_ext + self.sigma / self.m
        C5 = self.A_bar / self.tau_ext
        C6 = self.F_c0 / self.tau_ext
        C7 = k * (op.QL_hat - op.C_q * op.u_hat + op.C_qp * op.pL_hat)
        if self.velocity_relation is VelocityRelation.YIELD_OFFSET:
            # v = tau/m (F_ext - F_yield): +A_bar tau/m F_yield in Eq. 27, +sigma tau/m F_yield in Eq. 28
            C7 += C3 * self.F_yield
            C6 -= self.sigma * self.F_yield / self.m
        values = {
            "C1": C1,
            "C2": C2,
            "C3": C3,
            "C4": C4,
            "C5": C5,
            "C6": C6,
            "C7": C7,
            "A1": C1 + C4,
            "A0": C5 * C3 + C4 * C1,
            "B1": C2,
            "B0": C4 * C2,
            "C": C6 * C3 + C4 * C7,
        }
        for n, v in values.items():
            object.__setattr__(self, n, float(v))

    @classmethod
    def from_parameters(
        cls,
        params: ParameterSet,
        operating_point: OperatingPoint | None = None,
        *,
        velocity_relation: VelocityRelation = VelocityRelation.PAPER,
    ) -> ReducedModel:
        """Reduce a parameter set at an operating point (default: the set's own).

        Examples
        --------
        >>> from pgnn_casadi.plant import paper_parameters
        >>> round(ReducedModel.from_parameters(paper_parameters()).A1, 6)
        759.504859
        """
        op = operating_point if operating_point is not None else OperatingPoint.from_params(params)
        if not abs(op.pL_hat) < params.p_S:
            raise OperatingPointError(
                f"pL_hat = {op.pL_hat / BAR:g} bar: must satisfy |pL_hat| < p_S = {params.p_S / BAR:g} bar"
            )
        return cls(
            operating_point=op,
            beta=params.beta,
            V_t=params.V_t,
            A_bar=params.A_bar,
            m=params.m,
            tau_ext=params.tau_ext,
            sigma=params.sigma,
            F_c0=params.F_c0,
            F_yield=params.F_yield,
            velocity_relation=velocity_relation,
        )

    # ------------------------------------------------------------------ derived values
    def coefficients(self) -> dict[str, float]:
        """``{"C1": ..., ..., "C": ...}`` in the order of :data:`COEFFICIENT_NAMES` (SI)."""
        return {n: getattr(self, n) for n in COEFFICIENT_NAMES}

    @property
    def dc_gain(self) -> float:
        """Steady-state gain ``B0 / A0`` of Eq. 35 (Pa per %)."""
        return self.B0 / self.A0

    @property
    def pL_offset(self) -> float:
        """Steady-state load pressure at ``u = 0``, ``C / A0`` (Pa)."""
        return self.C / self.A0

    @property
    def natural_frequency(self) -> float:
        """``sqrt(A0)`` (rad/s) of the characteristic polynomial ``s^2 + A1 s + A0``."""
        return math.sqrt(self.A0)

    @property
    def damping_ratio(self) -> float:
        """``A1 / (2 sqrt(A0))``."""
        return self.A1 / (2.0 * math.sqrt(self.A0))

    def steady_state(self, u: float) -> tuple[float, float]:
        """Equilibrium ``(p_L, F_ext)`` of Eqs. 29-30 at a constant opening ``u`` (%)."""
        A, b = self._affine(u)
        x = -np.linalg.solve(A, b)
        return float(x[0]), float(x[1])

    def consistent_tau_ext(self) -> float:
        """The ``tau_ext`` (s) that makes the operating point an equilibrium of Eq. 35.

        The paper gives ``tau_ext`` only for Fig. 4's material (2 ms); with it, ``u_hat`` of Table 3
        does not settle at ``pL_hat`` (14 % gives about 9 bar, not 20). With the equilibrium
        conditions of Eqs. 29-30, ``F_ext = (A_bar pL_hat - F_c0) / (1 + sigma tau / m)`` and
        ``k A_bar tau / m F_ext = C2 u_hat + C7 - C1 pL_hat =: R`` (``k = 4 beta / V_t``), so
        ``tau = R / (a - R sigma / m)`` with ``a = k A_bar (A_bar pL_hat - F_c0) / m``.

        Raises
        ------
        OperatingPointError
            If no positive ``tau_ext`` makes the point an equilibrium.

        Examples
        --------
        >>> from pgnn_casadi.plant import paper_parameters
        >>> round(ReducedModel.from_parameters(paper_parameters()).consistent_tau_ext() * 1e3, 3)
        0.443
        """
        op = self.operating_point
        k = 4.0 * self.beta / self.V_t
        R = self.C2 * op.u_hat + self.C7 - self.C1 * op.pL_hat
        if self.velocity_relation is VelocityRelation.YIELD_OFFSET:
            raise OperatingPointError("consistent_tau_ext: only for Eq. 25 as printed (VelocityRelation.PAPER)")
        a = k * self.A_bar * (self.A_bar * op.pL_hat - self.F_c0) / self.m
        den = a - R * self.sigma / self.m
        tau = R / den if den != 0 else math.inf
        if not (math.isfinite(tau) and tau > 0):
            raise OperatingPointError(
                f"no positive tau_ext makes u_hat = {op.u_hat:g} % an equilibrium at pL_hat = {op.pL_hat / BAR:g} bar "
                f"(R = {R:.4g}, a = {a:.4g}); check the operating point and F_c0"
            )
        return float(tau)

    def velocity(self, F_ext: np.ndarray | float) -> np.ndarray | float:
        """Piston speed of the reduction (Eq. 25, or with the yield offset), m/s."""
        off = self.F_yield if self.velocity_relation is VelocityRelation.YIELD_OFFSET else 0.0
        return self.tau_ext / self.m * (np.asarray(F_ext) - off)

    def pushing_force(self, pL: np.ndarray, F_ext: np.ndarray) -> np.ndarray:
        """``F_p,lin = p_L A_bar - sigma v - F_c0`` (Eqs. 22, 26) along a response."""
        return np.asarray(pL) * self.A_bar - self.sigma * self.velocity(F_ext) - self.F_c0

    def _affine(self, u: float) -> tuple[np.ndarray, np.ndarray]:
        A = np.array([[-self.C1, -self.C3], [self.C5, -self.C4]])
        b = np.array([self.C2 * u + self.C7, -self.C6])
        return A, b

    def step_response(self, u: float, t: np.ndarray, *, x0: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
        """Exact response ``(p_L(t), F_ext(t))`` of Eqs. 29-30 to a constant opening ``u`` from ``x0``.

        Uses the matrix exponential (no time-stepping error).
        """
        from scipy.linalg import expm

        A, b = self._affine(u)
        xe = -np.linalg.solve(A, b)
        d0 = np.asarray(x0, dtype=float) - xe
        X = np.array([xe + expm(A * ti) @ d0 for ti in np.asarray(t, dtype=float)])
        return X[:, 0], X[:, 1]

    def rhs_function(self) -> ca.Function:
        """Named Function ``reduced_rhs(x[pL, F_ext], u) -> xdot``: Eqs. 27-28 written out.

        The equations are built from the physical values (not from C1..C7), so the AD Jacobian of
        this Function is an independent check of Eq. 34 (see :meth:`ad_jacobians`).
        """
        op = self.operating_point
        x = ca.SX.sym("x", 2)
        u = ca.SX.sym("u")
        pL, F = x[0], x[1]
        v = float(self.velocity(0.0)) + self.tau_ext / self.m * F  # Eq. 25 (+ offset)
        Q = op.QL_hat + op.C_q * (u - op.u_hat) - op.C_qp * (pL - op.pL_hat)  # Eq. 17
        dpL = 4.0 * self.beta / self.V_t * (Q - self.A_bar * v)  # Eq. 27
        F_p = pL * self.A_bar - (self.sigma * v + self.F_c0)  # Eqs. 22, 26
        dF = (F_p - F) / self.tau_ext  # Eqs. 23, 28
        return ca.Function("reduced_rhs", [x, u], [ca.vertcat(dpL, dF)], ["x", "u"], ["xdot"])

    def ad_jacobians(
        self, *, x: Sequence[float] | None = None, u: float | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Exact Jacobians ``(df/dx, df/du)`` of :meth:`rhs_function` (CasADi AD) at ``(x, u)``.

        Default point: the operating point's ``pL_hat``, ``F_ext = 0`` and ``u_hat`` (the system is
        affine, so the point does not matter).
        """
        f = self.rhs_function()
        xs = ca.SX.sym("x", 2)
        us = ca.SX.sym("u")
        xdot = f(xs, us)
        jac = ca.Function(
            "reduced_jacobians", [xs, us], [ca.jacobian(xdot, xs), ca.jacobian(xdot, us)], ["x", "u"], ["A", "B"]
        )
        op = self.operating_point
        x0 = [op.pL_hat, 0.0] if x is None else list(x)
        u0 = op.u_hat if u is None else float(u)
        A, B = jac(x0, u0)
        return np.array(A), np.array(B)

    def to_control(self) -> ControlModel:
        """python-control transfer function and state-space forms; see :class:`ControlModel`.

        Examples
        --------
        >>> from pgnn_casadi.plant import paper_parameters
        >>> cm = ReducedModel.from_parameters(paper_parameters()).to_control()
        >>> cm.ss.nstates, cm.ss_affine.ninputs
        (2, 2)
        """
        import control

        A, _ = self._affine(0.0)
        B = np.array([[self.C2], [0.0]])
        Cm = np.array([[1.0, 0.0]])
        tf = control.tf([self.B1, self.B0], [1.0, self.A1, self.A0], inputs="u", outputs="pL", name="reduced_tf")
        ss = control.ss(
            A, B, Cm, np.zeros((1, 1)), states=["pL", "F_ext"], inputs=["u"], outputs=["pL"], name="reduced_ss"
        )
        Baff = np.array([[self.C2, self.C7], [0.0, -self.C6]])
        ss_aff = control.ss(
            A,
            Baff,
            Cm,
            np.zeros((1, 2)),
            states=["pL", "F_ext"],
            inputs=["u", "one"],
            outputs=["pL"],
            name="reduced_affine",
        )
        x_off = -np.linalg.solve(A, np.array([self.C7, -self.C6]))
        x_off.setflags(write=False)
        return ControlModel(tf=tf, ss=ss, ss_affine=ss_aff, x_offset=x_off, pL_offset=float(x_off[0]))


# ---------------------------------------------------------------------------------- imposed speed
@dataclasses.dataclass(frozen=True)
class ImposedSpeedModel:
    """First-order load-pressure model of an actuator whose speed is imposed by the load.

    The paper's reduction (:class:`ReducedModel`) lets the *material* set the speed
    (``v = tau_ext/m F_ext``, Eq. 25), so its inverse asks for an opening that grows with the force.
    On the two-cylinder rig of Sec. 3.1.2 / 3.2.2 the second cylinder holds the speed in velocity
    mode, whatever the force. With the same assumptions as Eqs. 14-22 (Eq. 16 pressures, Eq. 17
    linearised load flow, one chamber equation with ``V_t`` and ``A_bar``, no leakage) but the
    speed ``v`` given, Eq. 21 becomes first order::

        V_t/(4 beta) pL' = QL_hat + C_q (u - u_hat) - C_qp (pL - pL_hat) - A_bar v
        pL' + a pL = b u + c,   a = C1 = k C_qp,  b = C2 = k C_q,
                                c = k (QL_hat - C_q u_hat + C_qp pL_hat - A_bar v),  k = 4 beta / V_t

    The friction does not appear: the force on the piston is balanced by the velocity-mode
    cylinder, not by the piston's acceleration. This is the rig's physics layer of the PGNN
    (``pgnn-fit train pgnn --physics rig``); its discrete inverse is
    :meth:`pgnn_casadi.reduce.DiscreteInverse.from_imposed_speed`.

    Attributes
    ----------
    operating_point
        The :class:`OperatingPoint` of Eq. 17.
    beta, V_t, A_bar
        Bulk modulus (Pa), total volume ``V_A0 + V_B0`` (m^3), mean area (m^2).
    speed
        The imposed piston speed (m/s), e.g. the rig's 40 mm/s.
    a, b, c
        Coefficients (1/s, Pa/(s %), Pa/s) of ``pL' + a pL = b u + c``.

    Examples
    --------
    >>> from pgnn_casadi.plant import paper_parameters
    >>> m = ImposedSpeedModel.from_parameters(paper_parameters(), speed=0.040)
    >>> round(m.a, 3), round(m.b / 1e7, 4)
    (59.505, 8.8857)
    >>> round(float(m.steady_opening(3000 / paper_parameters().A_bar)), 3)  # % for 3 kN at 40 mm/s
    10.89
    """

    operating_point: OperatingPoint
    beta: float
    V_t: float
    A_bar: float
    speed: float
    a: float = dataclasses.field(init=False)
    b: float = dataclasses.field(init=False)
    c: float = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        for n in ("beta", "V_t", "A_bar"):
            if not getattr(self, n) > 0:
                raise ParameterError(f"imposed-speed model: {n} = {getattr(self, n)!r} must be positive")
        if not math.isfinite(self.speed):
            raise ParameterError(f"imposed-speed model: speed = {self.speed!r} m/s is not finite")
        op = self.operating_point
        k = 4.0 * self.beta / self.V_t
        object.__setattr__(self, "a", float(k * op.C_qp))
        object.__setattr__(self, "b", float(k * op.C_q))
        object.__setattr__(
            self, "c", float(k * (op.QL_hat - op.C_q * op.u_hat + op.C_qp * op.pL_hat - self.A_bar * self.speed))
        )

    @classmethod
    def from_parameters(
        cls, params: ParameterSet, *, speed: float, operating_point: OperatingPoint | None = None
    ) -> ImposedSpeedModel:
        """The model of a parameter set at its operating point (default) and an imposed ``speed`` (m/s)."""
        op = operating_point if operating_point is not None else OperatingPoint.from_params(params)
        return cls(operating_point=op, beta=params.beta, V_t=params.V_t, A_bar=params.A_bar, speed=float(speed))

    def steady_opening(self, pL: np.ndarray | float) -> np.ndarray | float:
        """Opening (%) that holds the load pressure ``pL`` (Pa) at the imposed speed: ``(a pL - c)/b``."""
        return (self.a * np.asarray(pL) - self.c) / self.b

    def rhs_function(self) -> ca.Function:
        """Named Function ``imposed_speed_rhs(pL, u) -> pL_dot``, written from the physical values."""
        op = self.operating_point
        pL = ca.SX.sym("pL")
        u = ca.SX.sym("u")
        Q = op.QL_hat + op.C_q * (u - op.u_hat) - op.C_qp * (pL - op.pL_hat)  # Eq. 17
        dpL = 4.0 * self.beta / self.V_t * (Q - self.A_bar * self.speed)  # Eq. 21, v given
        return ca.Function("imposed_speed_rhs", [pL, u], [dpL], ["pL", "u"], ["pL_dot"])


# ---------------------------------------------------------------------------------- Fig. 5 analogue
@dataclasses.dataclass(frozen=True, eq=False)
class StepComparison:
    """Step responses of the full :class:`~pgnn_casadi.plant.Process` model and of Eq. 35.

    Attributes
    ----------
    t
        Time (s), shape ``(n,)``.
    openings
        Valve openings of the steps (%), shape ``(k,)``.
    F_full, F_reduced
        Pushing force ``F_p = F_act - F_int`` of the full model and ``F_p,lin = p_L A_bar -
        sigma v - F_c0`` of the reduced one (N), shape ``(k, n)``.
    pL_full, pL_reduced
        Load pressure ``p_A - p_B`` (Pa), shape ``(k, n)``.
    F_act_full
        Actuator force ``p_A A_A - p_B A_B`` of the full model (N).
    force_error_pct
        Steady-state force error ``100 (F_p,lin - F_p) / F_p`` (signed, %), averaged over the last
        ``settle_window`` seconds, one per opening.
    rms_error_pct
        RMS of ``F_p,lin - F_p`` over the whole response, in % of the full model's final force.
    pL_error_pct
        Steady-state load-pressure error ``100 (pL_red - pL_full) / pL_full`` (%).
    F_yield
        Material threshold used in the full model (N).
    velocity_relation
        Eq. 25 variant used by the reduced model.
    model
        The :class:`ReducedModel` used.
    description
        One line saying what was simulated.
    """

    t: np.ndarray
    openings: np.ndarray
    F_full: np.ndarray
    F_reduced: np.ndarray
    pL_full: np.ndarray
    pL_reduced: np.ndarray
    F_act_full: np.ndarray
    force_error_pct: np.ndarray
    rms_error_pct: np.ndarray
    pL_error_pct: np.ndarray
    F_yield: float
    velocity_relation: VelocityRelation
    model: ReducedModel
    description: str

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                a = np.array(v, dtype=float, copy=True)
                a.setflags(write=False)
                object.__setattr__(self, f.name, a)


def compare_step_responses(
    params: ParameterSet,
    *,
    openings: Sequence[float] = (7.0, 14.0, 28.0),
    F_yield: float | None = 0.0,
    velocity_relation: VelocityRelation = VelocityRelation.PAPER,
    operating_point: OperatingPoint | None = None,
    duration: float = 0.1,
    fs: float = 1000.0,
    settle_window: float = 0.02,
) -> StepComparison:
    """Fig. 5 analogue: valve steps from rest on the full process model and on Eq. 35.

    The full model is :class:`~pgnn_casadi.plant.Process` (cylinder pushing the material,
    Eqs. 1-13, RK4 at ``max_step = 0.125 ms``) starting from its default state (at rest, valve
    closed, near the retracted end); the reduced model (Eqs. 29-30, solved exactly) starts from the
    same load pressure with ``v = 0``. Both get the same step ``u(t) = opening`` at ``t = 0``.

    Parameters
    ----------
    params
        Parameter set (the reduced model uses its operating point unless ``operating_point``).
    openings
        Step heights (%); default half, once and twice the paper's 14 %.
    F_yield
        Material threshold of the *full* model (N). ``0`` (default) makes Eqs. 23 and 25 of the
        reduction exact (the material flows at once, ``F_ext`` is a pure lag of ``F_p``), so the
        comparison isolates what the paper blames (Eqs. 14/16/22 with unequal areas, the flow
        linearisation, leakage, Stribeck). ``None`` uses the set's value (4000 N for ``paper``).
    velocity_relation
        Eq. 25 as printed, or with the yield offset (:class:`VelocityRelation`).
    operating_point
        Linearisation point (default: the set's own).
    duration, fs
        Simulated time (s) and output rate (Hz).
    settle_window
        Averaging window (s) at the end for the steady-state errors.

    Raises
    ------
    ConfigurationError
        On an empty list of openings, a non-positive opening, or a window longer than the run.
    """
    openings_a = np.asarray(list(openings), dtype=float)
    if openings_a.size == 0 or np.any(openings_a <= 0):
        raise ConfigurationError(f"openings must be a non-empty list of positive % values, got {list(openings)!r}")
    if not (duration > settle_window > 0):
        raise ConfigurationError(f"need duration > settle_window > 0, got {duration!r}, {settle_window!r} s")
    Fy = params.F_yield if F_yield is None else float(F_yield)
    ps = params.replace(F_yield=Fy)
    model = ReducedModel.from_parameters(ps, operating_point, velocity_relation=velocity_relation)
    cfg = Process(ps)
    sim = Simulator(cfg, SimulationSettings(fs=fs))
    n = int(round(duration * fs))
    x0 = cfg.default_state()
    pvec = cfg.p_nominal()
    pvec[MODEL_PARAMETERS.index("F_yield")] = Fy
    t = np.arange(n) / fs
    i_F, i_Fp = cfg.output_index("F"), cfg.output_index("F_p")
    i_pA, i_pB = cfg.output_index("pA"), cfg.output_index("pB")
    F_full, F_red, pL_full, pL_red, F_act = [], [], [], [], []
    for u in openings_a:
        _, Y = sim.run_arrays(np.full((n, 1), u), x0=x0, p=pvec)
        pL0 = x0[2] - x0[3]
        F0 = Fy if velocity_relation is VelocityRelation.YIELD_OFFSET else 0.0  # v(0) = 0
        pLr, Fr = model.step_response(float(u), t, x0=(pL0, F0))
        F_full.append(Y[:, i_Fp])
        F_act.append(Y[:, i_F])
        pL_full.append(Y[:, i_pA] - Y[:, i_pB])
        pL_red.append(pLr)
        F_red.append(model.pushing_force(pLr, Fr))
    F_full_a, F_red_a = np.array(F_full), np.array(F_red)
    pL_full_a, pL_red_a = np.array(pL_full), np.array(pL_red)
    tail = t >= t[-1] - settle_window
    Ff = F_full_a[:, tail].mean(axis=1)
    Fr_ss = F_red_a[:, tail].mean(axis=1)
    err = 100.0 * (Fr_ss - Ff) / Ff
    rms = 100.0 * np.sqrt(np.mean((F_red_a - F_full_a) ** 2, axis=1)) / np.abs(Ff)
    pLf = pL_full_a[:, tail].mean(axis=1)
    pLr_ss = pL_red_a[:, tail].mean(axis=1)
    perr = 100.0 * (pLr_ss - pLf) / np.abs(pLf)
    desc = (
        f"Process (cylinder + material, F_yield = {Fy:g} N, tau_ext = {ps.tau_ext * 1e3:g} ms) vs "
        f"Eq. 35 at u_hat = {model.operating_point.u_hat:g} %, pL_hat = "
        f"{model.operating_point.pL_hat / BAR:g} bar ({model.operating_point.source.value}), "
        f"Eq. 25 {velocity_relation.value}"
    )
    return StepComparison(
        t=t,
        openings=openings_a,
        F_full=F_full_a,
        F_reduced=F_red_a,
        pL_full=pL_full_a,
        pL_reduced=pL_red_a,
        F_act_full=np.array(F_act),
        force_error_pct=err,
        rms_error_pct=rms,
        pL_error_pct=perr,
        F_yield=Fy,
        velocity_relation=velocity_relation,
        model=model,
        description=desc,
    )
