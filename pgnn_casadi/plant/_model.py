"""The symbolic CasADi equations of the hydraulic cylinder (Eqs. 1-9) and the material (Eqs. 11-13).

Everything here is pure symbolic algebra on CasADi ``SX``; the configurations in
:mod:`pgnn_casadi.plant` assemble these pieces into named ``Function`` objects.

The model parameter vector ``p`` holds the canonical parameters in the order of
:data:`pgnn_casadi.plant.PARAMETER_NAMES` followed by ``valve_gain`` (a multiplier on every valve
flow, 1 for the nominal valve; used for valve-gain perturbations and identification), see
:data:`MODEL_PARAMETERS`.

Smooth or guarded approximations, each exact outside a small band (:class:`ModelOptions`):

* **Friction sign** (Eq. 9): a Karnopp stick band ``|v| < v_stick`` (default 0.1 mm/s). Outside
  it, Eq. 9 holds exactly. Inside it, the friction balances the applied force up to the break-away
  force ``F_int(v_stick)`` and pulls the residual creep velocity to zero with time constant
  ``tau_stick``. This keeps the equations non-stiff, so fixed-step RK4 works (a smoothed
  ``tanh`` sign would need micro-second steps).
* **Square root near dp = 0**: see :func:`pgnn_casadi.plant.signed_sqrt` (band 1 bar).
* **No negative absolute pressure**: below ``p_cavitation`` (0.3 bar absolute) the outflow
  from a chamber is faded out (smoothstep), so its pressure cannot cross 0 Pa. The vapour volume
  is not tracked: results while a chamber cavitates are qualitative.
* **Stroke ends**: outside ``|x| <= stroke/2`` a stiff spring-damper end stop acts
  (``k_stop``, ``c_stop``), and chamber volumes are floored at ``V_min`` so the pressure equations
  stay defined.

Examples
--------
>>> import casadi as ca
>>> from pgnn_casadi.plant import paper_parameters
>>> p = parameter_vector(paper_parameters())
>>> p.shape
(17,)
>>> float(stribeck(ca.DM(0.05), ca.DM(p)))  # sigma v + F_c0 + F_s0 exp(-50)
500.0
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ._params import PARAMETER_NAMES, ParameterSet
from ._valve import ValveCharacteristic

__all__ = [
    "MODEL_PARAMETERS",
    "ModelOptions",
    "P",
    "Supply",
    "ValveEffects",
    "actuator_force",
    "chamber_pressure_rates",
    "chamber_volumes",
    "end_stop_force",
    "friction",
    "material_force",
    "parameter_vector",
    "stribeck",
    "unpack",
]

#: Entries of the symbolic model parameter vector ``p``.
MODEL_PARAMETERS: tuple[str, ...] = PARAMETER_NAMES + ("valve_gain",)


@dataclasses.dataclass(frozen=True)
class ModelOptions:
    """Numerical guards of the model; each leaves the paper's equations exact outside its band.

    Attributes
    ----------
    v_stick
        Half-width (m/s) of the Karnopp stick band of the friction model.
    tau_stick
        Time constant (s) with which a stuck piston's residual velocity decays.
    p_cavitation
        Absolute pressure (Pa) below which chamber outflow is faded to zero.
    V_min
        Floor (m^3) of each chamber volume (dead volume of ports and hoses at the end stops).
    k_stop, c_stop
        Stiffness (N/m) and damping (N s/m) of the end stops at ``|x| = stroke / 2``.
    """

    v_stick: float = 1.0e-4
    tau_stick: float = 2.0e-3
    p_cavitation: float = 0.3e5
    V_min: float = 2.0e-6
    k_stop: float = 5.0e7
    c_stop: float = 1.0e4


@dataclasses.dataclass(frozen=True)
class ValveEffects:
    """What a real proportional valve does besides its nominal flow curves (all off by default).

    Attributes
    ----------
    overlap_pct
        Spool overlap left after the amplifier's compensation, as a dead band of the command (%):
        no edge passes flow while ``|u_spool| <= overlap_pct``; beyond it the edge opens as the
        table's curve of ``(|u| - overlap_pct) * 100 / (100 - overlap_pct)``, so full opening is
        unchanged. Applied in the plant equations.
    edge_gains
        Flow-gain factors of the four metering edges ``(P->A, B->T, P->B, A->T)``: a datasheet's
        flow tolerance between the edges of one valve. Applied in the plant equations.
    hysteresis_pct
        Width (%) of the valve's hysteresis, a play (backlash) operator on the command: the
        effective command follows the command only after it has moved ``hysteresis_pct`` the
        other way. Applied by the rig's actuator chain at the control rate
        (:class:`pgnn_casadi.sim.Instrumentation`), since it needs memory.

    Examples
    --------
    >>> ValveEffects(overlap_pct=1.0).active
    True
    >>> ValveEffects().active
    False
    """

    overlap_pct: float = 0.0
    edge_gains: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)
    hysteresis_pct: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.overlap_pct < 50.0:
            raise ConfigurationError(f"valve overlap must be in [0, 50) %, got {self.overlap_pct!r}")
        if len(self.edge_gains) != 4 or not all(0.5 <= g <= 1.5 for g in self.edge_gains):
            raise ConfigurationError(f"edge_gains must be four factors in [0.5, 1.5], got {self.edge_gains!r}")
        if not 0.0 <= self.hysteresis_pct < 20.0:
            raise ConfigurationError(f"valve hysteresis must be in [0, 20) %, got {self.hysteresis_pct!r}")

    @property
    def active(self) -> bool:
        """Whether any effect is on."""
        return self.overlap_pct > 0 or self.edge_gains != (1.0, 1.0, 1.0, 1.0) or self.hysteresis_pct > 0

    def opening(self, u_pct: ca.SX) -> ca.SX:
        """The opening the flow curves see: the dead band of the overlap removed (exact 0 inside)."""
        if self.overlap_pct == 0.0:
            return u_pct
        d = self.overlap_pct
        return ca.sign(u_pct) * ca.fmax(ca.fabs(u_pct) - d, 0.0) * (100.0 / (100.0 - d))

    def scale_flows(self, u_pct: ca.SX, Q_A: ca.SX, Q_B: ca.SX) -> tuple[ca.SX, ca.SX]:
        """``(Q_A, Q_B)`` with the edge gains: P->A and B->T for ``u > 0``, A->T and P->B for ``u < 0``."""
        g_PA, g_BT, g_PB, g_AT = self.edge_gains
        if self.edge_gains == (1.0, 1.0, 1.0, 1.0):
            return Q_A, Q_B
        fwd = u_pct >= 0
        return Q_A * ca.if_else(fwd, g_PA, g_AT), Q_B * ca.if_else(fwd, g_BT, g_PB)


@dataclasses.dataclass(frozen=True)
class Supply:
    """A supply that droops under flow: a pressure-compensated pump and a bladder accumulator.

    Without it (``None`` in a configuration) the supply pressure is the parameter ``p_S``. With it,
    the supply pressure ``p_S`` is a state:

    ``C(p_S) dp_S/dt = Q_pump(p_S) - Q_valves``, with the pump's regulator droop
    ``Q_pump = Q_max clip((p_S,0 - p_S) / dp_droop + 1, 0, 1)`` (``Q_max`` up to ``p_S,0 - dp_droop``,
    none at ``p_S,0``) and the accumulator's gas capacitance ``C = V_gas / (n p_S)``,
    ``V_gas = V_0 (p_0 / p_S)^(1/n)``. ``p_S,0`` is the parameter set's ``p_S`` (the pressure at zero
    flow); in steady flow ``Q`` the supply sits ``dp_droop Q / Q_max`` below it.

    Attributes
    ----------
    Q_max
        Largest pump flow (m^3/s).
    dp_droop
        Regulator droop (Pa) from zero to ``Q_max``.
    V_0
        Accumulator size (gas volume at pre-charge, m^3).
    p_0
        Accumulator pre-charge pressure (Pa, absolute).
    n
        Polytropic exponent of the gas (1.4: adiabatic, fast transients).

    Examples
    --------
    >>> s = Supply()
    >>> round(s.steady_pressure(55e5, 0.5 * s.Q_max) / 1e5, 3)
    53.5
    """

    Q_max: float = 15.0 / 60000.0
    dp_droop: float = 3.0e5
    V_0: float = 1.0e-3
    p_0: float = 35.0e5
    n: float = 1.4

    def __post_init__(self) -> None:
        if not (self.Q_max > 0 and self.dp_droop > 0 and self.V_0 > 0 and self.p_0 > 0 and self.n >= 1):
            raise ConfigurationError("Supply: Q_max, dp_droop, V_0 and p_0 must be positive and n >= 1")

    def pump_flow(self, p_S: ca.SX, p_S0: ca.SX | float) -> ca.SX:
        """Pump flow (m^3/s) at supply pressure ``p_S`` for the zero-flow pressure ``p_S0``."""
        return self.Q_max * ca.fmin(ca.fmax((p_S0 - p_S) / self.dp_droop, 0.0), 1.0)

    def capacitance(self, p_S: ca.SX) -> ca.SX:
        """Hydraulic capacitance ``dV/dp`` of the accumulator's gas (m^3/Pa)."""
        p = ca.fmax(p_S, self.p_0)  # below pre-charge the bladder is empty: the gas volume is V_0
        return self.V_0 * (self.p_0 / p) ** (1.0 / self.n) / (self.n * p)

    def steady_pressure(self, p_S0: float, flow: float) -> float:
        """Supply pressure (Pa) in steady consumption ``flow`` (m^3/s), up to ``Q_max``."""
        return p_S0 - self.dp_droop * min(max(flow / self.Q_max, 0.0), 1.0)


def parameter_vector(params: ParameterSet, *, valve_gain: float = 1.0) -> np.ndarray:
    """Numeric model parameter vector (order :data:`MODEL_PARAMETERS`).

    Examples
    --------
    >>> from pgnn_casadi.plant import paper_parameters
    >>> float(parameter_vector(paper_parameters(), valve_gain=1.1)[-1])
    1.1
    """
    return np.concatenate([params.vector(), [float(valve_gain)]])


@dataclasses.dataclass(frozen=True)
class P:
    """Named view on a symbolic (or numeric) model parameter vector."""

    m: ca.SX
    A_A: ca.SX
    A_B: ca.SX
    beta: ca.SX
    p_S: ca.SX
    p_T: ca.SX
    V_A0: ca.SX
    V_B0: ca.SX
    C_i: ca.SX
    C_e: ca.SX
    sigma: ca.SX
    F_c0: ca.SX
    F_s0: ca.SX
    c_s: ca.SX
    tau_ext: ca.SX
    F_yield: ca.SX
    valve_gain: ca.SX


def unpack(p: ca.SX | ca.DM) -> P:
    """Split a model parameter vector into its named entries."""
    if p.shape[0] != len(MODEL_PARAMETERS):
        raise ValueError(
            f"model parameter vector must have {len(MODEL_PARAMETERS)} entries "
            f"({', '.join(MODEL_PARAMETERS)}), got {p.shape[0]}"
        )
    return P(*[p[i] for i in range(len(MODEL_PARAMETERS))])


def stribeck(v: ca.SX, p: ca.SX | P) -> ca.SX:
    """Eq. 9 with ``F_int0 = 0``: ``sigma v + sgn(v) (F_c0 + F_s0 exp(-|v|/c_s))`` (exact)."""
    q = p if isinstance(p, P) else unpack(p)
    return q.sigma * v + ca.sign(v) * (q.F_c0 + q.F_s0 * ca.exp(-ca.fabs(v) / q.c_s))


def friction(v: ca.SX, F_applied: ca.SX, mass: ca.SX, p: ca.SX | P, opts: ModelOptions, *, n: int = 1) -> ca.SX:
    """Friction of ``n`` identical cylinders on a common mass, Karnopp-regularised Eq. 9.

    Parameters
    ----------
    v
        Velocity of the moving mass (m/s).
    F_applied
        Sum of all other forces on the mass, in the direction of ``v`` (N).
    mass
        Total moving mass (kg), used for the creep decay inside the stick band.
    p
        Model parameter vector or its :class:`P` view.
    opts
        Band width and creep time constant.
    n
        Number of cylinders sharing the motion (the rig has 2).

    Returns
    -------
    SX
        Friction force opposing the motion (N), to be subtracted from ``F_applied``.
    """
    q = p if isinstance(p, P) else unpack(p)
    slide = n * stribeck(v, q)
    F_break = n * (q.sigma * opts.v_stick + q.F_c0 + q.F_s0 * ca.exp(-opts.v_stick / q.c_s))
    hold = F_applied + mass * v / opts.tau_stick
    stick = ca.fmin(ca.fmax(hold, -F_break), F_break)
    return ca.if_else(ca.fabs(v) >= opts.v_stick, slide, stick)


def chamber_volumes(x: ca.SX, p: ca.SX | P, opts: ModelOptions) -> tuple[ca.SX, ca.SX]:
    """Eqs. 6-7 with the floor ``V_min``: ``(V_A, V_B)``."""
    q = p if isinstance(p, P) else unpack(p)
    V_A = ca.fmax(q.V_A0 + q.A_A * x, opts.V_min)
    V_B = ca.fmax(q.V_B0 - q.A_B * x, opts.V_min)
    return V_A, V_B


def _fade(pressure: ca.SX, opts: ModelOptions) -> ca.SX:
    """Smoothstep from 0 at 0 Pa to 1 at ``p_cavitation`` (1 above)."""
    s = ca.fmin(ca.fmax(pressure / opts.p_cavitation, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def _guard(net_inflow: ca.SX, pressure: ca.SX, opts: ModelOptions) -> ca.SX:
    """Fade out net outflow of a chamber near 0 Pa (exact for pressure >= p_cavitation)."""
    return ca.fmax(net_inflow, 0.0) - _fade(pressure, opts) * ca.fmax(-net_inflow, 0.0)


def chamber_pressure_rates(
    x: ca.SX,
    v: ca.SX,
    p_A: ca.SX,
    p_B: ca.SX,
    u_pct: ca.SX,
    p: ca.SX | P,
    valve: ValveCharacteristic,
    opts: ModelOptions,
    effects: ValveEffects | None = None,
) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """Eqs. 4-7: ``(dp_A/dt, dp_B/dt, Q_A, Q_B)`` for one cylinder at valve opening ``u_pct``.

    ``V_A/beta dp_A/dt + A_A v = Q_A - C_i (p_A - p_B)`` and
    ``V_B/beta dp_B/dt - A_B v = -Q_B + C_i (p_A - p_B) - C_e p_B``. With ``effects`` the flows
    see the valve's overlap and edge gains (:class:`ValveEffects`).
    """
    q = p if isinstance(p, P) else unpack(p)
    if effects is not None and effects.active:
        u_flow = effects.opening(u_pct)
        Q_A, Q_B = effects.scale_flows(u_flow, *valve.chamber_flows(u_flow, p_A, p_B, q.p_S, q.p_T))
    else:
        Q_A, Q_B = valve.chamber_flows(u_pct, p_A, p_B, q.p_S, q.p_T)
    Q_A = q.valve_gain * Q_A
    Q_B = q.valve_gain * Q_B
    V_A, V_B = chamber_volumes(x, q, opts)
    Q_i = q.C_i * (p_A - p_B)
    net_A = Q_A - Q_i - q.A_A * v
    net_B = -Q_B + Q_i - q.C_e * p_B + q.A_B * v
    dp_A = q.beta / V_A * _guard(net_A, p_A, opts)
    dp_B = q.beta / V_B * _guard(net_B, p_B, opts)
    return dp_A, dp_B, Q_A, Q_B


def actuator_force(p_A: ca.SX, p_B: ca.SX, p: ca.SX | P) -> ca.SX:
    """Eq. 3: ``F_act = p_A A_A - p_B A_B``."""
    q = p if isinstance(p, P) else unpack(p)
    return p_A * q.A_A - p_B * q.A_B


def end_stop_force(x: ca.SX, v: ca.SX, half_stroke: float, opts: ModelOptions) -> ca.SX:
    """Force of the end stops on the piston (0 inside ``|x| <= half_stroke``)."""
    over = ca.fmax(x - half_stroke, 0.0)
    under = ca.fmax(-half_stroke - x, 0.0)
    push_back = ca.if_else(over > 0, ca.fmax(opts.k_stop * over + opts.c_stop * v, 0.0), 0.0)
    push_fwd = ca.if_else(under > 0, ca.fmax(opts.k_stop * under - opts.c_stop * v, 0.0), 0.0)
    return push_fwd - push_back


def material_force(F_p: ca.SX, lag: ca.SX, p: ca.SX | P) -> tuple[ca.SX, ca.SX]:
    """Eqs. 11-13 of the material: ``(F_ext, d lag/dt)``.

    ``F_ext = min(F_p, F_yield) + lag`` where ``lag`` is the first-order lag (Eq. 13, time
    constant ``tau_ext``) of ``max(F_p - F_yield, 0)``. Below yield with ``lag = 0`` this is
    Eq. 11's first branch (``F_ext = F_p``); above yield it is ``F_yield + F(dF)``. Once the push
    drops below yield the lag decays, so the material slows down and stops (continuous in time,
    where the literal Eq. 11 would jump).
    """
    q = p if isinstance(p, P) else unpack(p)
    dF = F_p - q.F_yield
    F_ext = ca.fmin(F_p, q.F_yield) + lag
    dlag = (ca.fmax(dF, 0.0) - lag) / q.tau_ext
    return F_ext, dlag
