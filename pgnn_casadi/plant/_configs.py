"""Configurations of the plant, each a small object over the same equations of :mod:`._model`.

* :class:`FreeCylinder` -- (a) the free cylinder, ``F_ext = 0`` or a logged ``F_ext(t)``: the
  paper's identification experiment (Fig. 2).
* :class:`Process` -- (b) the cylinder pushing the cast material, Eqs. 11-13 (Fig. 4).
* :class:`Rig` -- (c) the test rig of Secs. 2.3/3.2: two identical cylinders rigidly coupled;
  cylinder 2 is held in velocity mode by its own PI loop, cylinder 1 is force controlled.
* :class:`PrescribedMotion` -- (d) ``x(t), v(t)`` from a log, only the pressure dynamics simulated
  (e.g. a blocked piston, where internal leakage shows clearly).

Every configuration exposes two named CasADi Functions over the same argument list::

    rhs(x, w, p) -> xdot          output(x, w, p) -> y

with ``x`` the state (names :attr:`Configuration.state_names`, SI), ``w`` the inputs held over a
sample (names :attr:`Configuration.input_names`; the valve opening ``u`` in %), ``p`` the model
parameter vector (:data:`pgnn_casadi.plant.MODEL_PARAMETERS`) and ``y`` the output channels
(:attr:`Configuration.output_names`, SI).

Examples
--------
>>> from pgnn_casadi.plant import paper_parameters
>>> cfg = FreeCylinder(paper_parameters())
>>> cfg.state_names, cfg.input_names
(('x', 'v', 'pA', 'pB'), ('u', 'F_ext'))
>>> cfg.rhs
Function(rhs:(x[4],w[2],p[17])->(xdot[4]) SXFunction)
"""

from __future__ import annotations

import abc
import dataclasses
import enum
import functools

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ._model import (
    MODEL_PARAMETERS,
    ModelOptions,
    P,
    Supply,
    ValveEffects,
    actuator_force,
    chamber_pressure_rates,
    end_stop_force,
    friction,
    material_force,
    parameter_vector,
    stribeck,
    unpack,
)
from ._params import ParameterSet

__all__ = [
    "ConfigKind",
    "Configuration",
    "FreeCylinder",
    "PrescribedMotion",
    "Process",
    "Rig",
    "RigLayout",
    "SpoolDynamics",
    "SpoolOrder",
    "VelocityLoop",
    "make_configuration",
]


class ConfigKind(enum.Enum):
    """The plant configurations (``MILL``: :class:`~pgnn_casadi.plant.MillEntrance`; from
    :func:`make_configuration` with the default billet and grippers of
    :class:`~pgnn_casadi.plant.MillParameters`)."""

    FREE = "free"
    PROCESS = "process"
    RIG = "rig"
    PRESCRIBED = "prescribed"
    MILL = "mill"  #: the mill's entrance device (two cylinders, grippers, billet): ``MillEntrance``


class SpoolOrder(enum.Enum):
    """Order of the optional valve spool dynamics."""

    FIRST = 1
    SECOND = 2


@dataclasses.dataclass(frozen=True)
class SpoolDynamics:
    """Valve spool lag between the commanded and the effective opening.

    ``FIRST``: ``tau du_s/dt = u - u_s``. ``SECOND``: ``u_s'' + 2 zeta omega u_s' + omega^2 u_s =
    omega^2 u``, with ``omega = 2 pi f_n``.

    Examples
    --------
    >>> SpoolDynamics.first_order(0.005).n_states
    1
    """

    order: SpoolOrder
    tau: float = 0.0
    f_n: float = 0.0
    zeta: float = 0.7

    @classmethod
    def first_order(cls, tau: float) -> SpoolDynamics:
        """First-order lag with time constant ``tau`` (s)."""
        if not tau > 0:
            raise ConfigurationError(f"spool time constant must be positive, got {tau!r} s")
        return cls(SpoolOrder.FIRST, tau=float(tau))

    @classmethod
    def second_order(cls, f_n: float, zeta: float = 0.7) -> SpoolDynamics:
        """Second-order spool with natural frequency ``f_n`` (Hz) and damping ``zeta``."""
        if not (f_n > 0 and zeta > 0):
            raise ConfigurationError(f"spool f_n and zeta must be positive, got {f_n!r}, {zeta!r}")
        return cls(SpoolOrder.SECOND, f_n=float(f_n), zeta=float(zeta))

    @property
    def n_states(self) -> int:
        """Number of spool states."""
        return self.order.value

    def rhs(self, s: ca.SX, u_cmd: ca.SX) -> tuple[ca.SX, ca.SX]:
        """``(ds/dt, u_effective)`` for spool state ``s``."""
        if self.order is SpoolOrder.FIRST:
            return (u_cmd - s[0]) / self.tau, s[0]
        w = 2.0 * np.pi * self.f_n
        return ca.vertcat(s[1], w * w * (u_cmd - s[0]) - 2.0 * self.zeta * w * s[1]), s[0]


@dataclasses.dataclass(frozen=True)
class VelocityLoop:
    """Continuous PI velocity loop of the rig's cylinder 2 (gains in % per m/s, % per m).

    ``u_2 = sat(kp e + ki I)``, ``e = v_ref - v``; the integrator stops while the output saturates
    in the direction of the error (clamping anti-windup).
    """

    kp: float = 150.0
    ki: float = 6000.0
    u_max: float = 100.0


class RigLayout(enum.Enum):
    """How the rig's two cylinders are coupled.

    ``OPPOSED`` (default): face to face, cylinder 2 resists cylinder 1 with its piston side, as the
    material would. ``PARALLEL``: side by side, both extending together; with identical valve edges
    the velocity-mode cylinder can then brake only about 0.9 kN at 40 mm/s before its piston
    chamber cavitates, so the paper's force range needs ``OPPOSED``.
    """

    OPPOSED = "opposed"
    PARALLEL = "parallel"


class Configuration(abc.ABC):
    """Common interface; see the module docstring."""

    kind: ConfigKind
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]

    def __init__(
        self,
        params: ParameterSet,
        *,
        options: ModelOptions | None = None,
        spool: SpoolDynamics | None = None,
        valve_effects: ValveEffects | None = None,
        supply: Supply | None = None,
    ) -> None:
        self.params = params
        self.options = options if options is not None else ModelOptions()
        self.spool = spool
        self.valve_effects = valve_effects if valve_effects is not None and valve_effects.active else None
        self.supply = supply
        self.valve = params.valve
        self.half_stroke = 0.5 * params.stroke

    # ------------------------------------------------------------- subclasses
    @abc.abstractmethod
    def _equations(self, x: ca.SX, w: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Return ``(xdot, y)``."""

    @abc.abstractmethod
    def default_state(self) -> np.ndarray:
        """A physically consistent initial state (at rest, mid-stroke)."""

    # ------------------------------------------------------------- functions
    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def nw(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @functools.cached_property
    def _symbolic(self) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX, ca.SX]:
        x = ca.SX.sym("x", self.nx)
        w = ca.SX.sym("w", self.nw)
        p = ca.SX.sym("p", len(MODEL_PARAMETERS))
        xdot, y = self._equations(x, w, p)
        return x, w, p, xdot, y

    @functools.cached_property
    def rhs(self) -> ca.Function:
        """Named Function ``rhs(x, w, p) -> xdot``."""
        x, w, p, xdot, _ = self._symbolic
        return ca.Function("rhs", [x, w, p], [xdot], ["x", "w", "p"], ["xdot"])

    @functools.cached_property
    def output(self) -> ca.Function:
        """Named Function ``output(x, w, p) -> y``."""
        x, w, p, _, y = self._symbolic
        return ca.Function("output", [x, w, p], [y], ["x", "w", "p"], ["y"])

    def p_nominal(self, *, valve_gain: float = 1.0) -> np.ndarray:
        """Numeric model parameter vector of this configuration's parameter set."""
        return parameter_vector(self.params, valve_gain=valve_gain)

    def state(self, **values: float) -> np.ndarray:
        """The default state with some entries replaced by name (SI).

        Examples
        --------
        >>> from pgnn_casadi.plant import paper_parameters
        >>> float(FreeCylinder(paper_parameters()).state(pA=20e5)[2])
        2000000.0
        """
        x0 = self.default_state().copy()
        for k, val in values.items():
            if k not in self.state_names:
                raise ConfigurationError(
                    f"unknown state {k!r} for the {self.kind.value} configuration; states: "
                    f"{', '.join(self.state_names)}"
                )
            x0[self.state_names.index(k)] = float(val)
        return x0

    def input_index(self, name: str) -> int:
        """Position of a named input in ``w``."""
        if name not in self.input_names:
            raise ConfigurationError(
                f"the {self.kind.value} configuration has no input {name!r}; inputs: {', '.join(self.input_names)}"
            )
        return self.input_names.index(name)

    def output_index(self, name: str) -> int:
        """Position of a named output in ``y``."""
        if name not in self.output_names:
            raise ConfigurationError(
                f"the {self.kind.value} configuration has no output {name!r}; outputs: {', '.join(self.output_names)}"
            )
        return self.output_names.index(name)

    # ------------------------------------------------------------- helpers
    def _spool_names(self, suffix: str = "") -> tuple[str, ...]:
        if self.spool is None:
            return ()
        return ("u_spool" + suffix,) if self.spool.n_states == 1 else ("u_spool" + suffix, "du_spool" + suffix)

    def _valve_opening(self, s: ca.SX, u_cmd: ca.SX) -> tuple[ca.SX, ca.SX]:
        """``(ds/dt, u_effective)``; without spool dynamics the opening is the command."""
        if self.spool is None:
            return ca.SX(0, 1), u_cmd
        return self.spool.rhs(s, u_cmd)

    def _supply_names(self) -> tuple[str, ...]:
        return ("p_S",) if self.supply is not None else ()

    def _with_supply(self, q: P, x_supply: ca.SX) -> P:
        """The parameter view the valves see: ``p_S`` replaced by the supply state, if there is one."""
        if self.supply is None:
            return q
        return dataclasses.replace(q, p_S=x_supply[0])

    def _supply_rate(self, q: P, x_supply: ca.SX, valves: list[tuple[ca.SX, ca.SX, ca.SX]]) -> ca.SX:
        """``dp_S/dt`` from the pump and the flows the valves draw from P (``(u, Q_A, Q_B)`` per valve)."""
        if self.supply is None:
            return ca.SX(0, 1)
        p_S = x_supply[0]
        drawn = 0.0
        for u, Q_A, Q_B in valves:
            u_flow = u if self.valve_effects is None else self.valve_effects.opening(u)
            drawn = drawn + ca.if_else(u_flow >= 0, ca.fmax(Q_A, 0.0), ca.fmax(-Q_B, 0.0))
        return (self.supply.pump_flow(p_S, q.p_S) - drawn) / self.supply.capacitance(p_S)

    def _rest_pressures(self) -> tuple[float, float]:
        """Chamber pressures of a piston at rest with the valve closed: both at 5 bar.

        Equal pressures push with ``p (A_A - A_B)``, about 320 N for the paper's cylinder, which
        the static friction (700 N) holds.
        """
        pr = self.params
        level = min(5.0e5, 0.5 * (pr.p_S + pr.p_T))
        return level, level


class FreeCylinder(Configuration):
    """(a) Free cylinder: Eqs. 1-9 with ``F_ext`` an input (0 for the paper's experiment)."""

    kind = ConfigKind.FREE
    input_names = ("u", "F_ext")

    def __init__(
        self,
        params: ParameterSet,
        *,
        options: ModelOptions | None = None,
        spool: SpoolDynamics | None = None,
        valve_effects: ValveEffects | None = None,
        supply: Supply | None = None,
    ) -> None:
        super().__init__(params, options=options, spool=spool, valve_effects=valve_effects, supply=supply)
        self.state_names = ("x", "v", "pA", "pB") + self._spool_names() + self._supply_names()
        self.output_names = (
            ("x", "v", "pA", "pB", "u", "F", "F_ext") + (("u_spool",) if spool else ()) + self._supply_names()
        )

    def _equations(self, x: ca.SX, w: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX]:
        q0 = unpack(p)
        pos, vel, pA, pB = x[0], x[1], x[2], x[3]
        ns = 0 if self.spool is None else self.spool.n_states
        xs = x[4 + ns :]
        q = self._with_supply(q0, xs)
        ds, u_eff = self._valve_opening(x[4 : 4 + ns], w[0])
        dpA, dpB, Q_A, Q_B = chamber_pressure_rates(
            pos, vel, pA, pB, u_eff, q, self.valve, self.options, self.valve_effects
        )
        F_act = actuator_force(pA, pB, q)
        F_stop = end_stop_force(pos, vel, self.half_stroke, self.options)
        F_applied = F_act - w[1] + F_stop
        F_int = friction(vel, F_applied, q.m, q, self.options)
        dv = (F_applied - F_int) / q.m  # Eq. 1
        dpS = self._supply_rate(q0, xs, [(u_eff, Q_A, Q_B)])
        xdot = ca.vertcat(vel, dv, dpA, dpB, ds, dpS)  # Eq. 2
        y = ca.vertcat(pos, vel, pA, pB, w[0], F_act, w[1])
        if self.spool is not None:
            y = ca.vertcat(y, u_eff)
        return xdot, ca.vertcat(y, xs)

    def default_state(self) -> np.ndarray:
        pA, pB = self._rest_pressures()
        x0 = np.array([0.0, 0.0, pA, pB] + [0.0] * (self.nx - 4))
        if self.supply is not None:
            x0[-1] = self.params.p_S
        return x0


class Process(Configuration):
    """(b) The cylinder pushing the cast material (Eqs. 1-13).

    ``m dv/dt = F_act - F_int - F_ext`` with ``F_ext`` from
    :func:`pgnn_casadi.plant.material_force` and the material's lag state ``F_lag``. The material
    only moves forward (``v >= 0``), so the friction is Eq. 9 with ``sgn(v) = +1`` while moving; at
    rest, static friction carries the load up to ``F_c0 + F_s0`` before the material sees any of it
    (the split is statically indeterminate; this is the choice made). The piston breaks away once
    ``F_act`` exceeds ``F_yield + F_c0 + F_s0``. ``F_p = F_act - F_int`` is the pushing force.
    """

    kind = ConfigKind.PROCESS
    input_names = ("u",)

    def __init__(
        self,
        params: ParameterSet,
        *,
        options: ModelOptions | None = None,
        spool: SpoolDynamics | None = None,
        valve_effects: ValveEffects | None = None,
        supply: Supply | None = None,
    ) -> None:
        if supply is not None:
            raise ConfigurationError("the process configuration has no supply model; give supply=None")
        super().__init__(params, options=options, spool=spool, valve_effects=valve_effects)
        self.state_names = ("x", "v", "pA", "pB", "F_lag") + self._spool_names()
        self.output_names = ("x", "v", "pA", "pB", "u", "F", "F_ext", "F_p") + (("u_spool",) if spool else ())

    def _equations(self, x: ca.SX, w: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX]:
        q = unpack(p)
        pos, vel, pA, pB, lag = x[0], x[1], x[2], x[3], x[4]
        ds, u_eff = self._valve_opening(x[5:], w[0])
        dpA, dpB, _, _ = chamber_pressure_rates(
            pos, vel, pA, pB, u_eff, q, self.valve, self.options, self.valve_effects
        )
        F_act = actuator_force(pA, pB, q)
        F_break = q.F_c0 + q.F_s0
        # moving forward: Eq. 9 with sgn(v) = +1; at rest: static friction takes the load first
        F_int = ca.if_else(
            vel > 0, q.sigma * vel + q.F_c0 + q.F_s0 * ca.exp(-vel / q.c_s), ca.fmin(ca.fmax(F_act, -F_break), F_break)
        )
        F_p = F_act - F_int
        F_ext, dlag = material_force(F_p, lag, q)
        F_stop = end_stop_force(pos, vel, self.half_stroke, self.options)
        dv = (F_p - F_ext + F_stop) / q.m
        xdot = ca.vertcat(vel, dv, dpA, dpB, dlag, ds)
        y = ca.vertcat(pos, vel, pA, pB, w[0], F_act, F_ext, F_p)
        if self.spool is not None:
            y = ca.vertcat(y, u_eff)
        return xdot, y

    def default_state(self) -> np.ndarray:
        pr = self.params
        # at rest against the material with both chambers near tank pressure
        return np.array([-0.10, 0.0, 2.0 * pr.p_T, pr.p_T, 0.0] + [0.0] * (self.nx - 5))


class Rig(Configuration):
    """(c) The two-cylinder test rig of Secs. 2.3 and 3.2.

    Two identical cylinders (parameters of the set) are rigidly coupled (:class:`RigLayout`), so
    the moving mass is ``2 m`` and both frictions act. Cylinder 1 gets the valve command ``u``
    (force mode, the controlled one). Cylinder 2 holds the velocity set-point ``v_ref`` (expressed
    in cylinder 1's direction):

    * by default with the continuous PI :class:`VelocityLoop` on the true velocity, inside the
      equations (inputs ``u, v_ref``);
    * with ``external_velocity_loop=True``, by a controller outside the plant (a PLC's discrete
      loop on the encoder, :class:`pgnn_casadi.sim.VirtualRig`): cylinder 2's valve command ``u2``
      is an input (inputs ``u, u2, v_ref``; ``v_ref`` only passes through to the output ``v2_ref``).

    ``x``, ``v`` are cylinder 1's position and velocity; ``F`` is cylinder 1's actuator force
    ``p_A A_A - p_B A_B`` (from its pressure sensors) and ``F2`` cylinder 2's. Both valves have the
    same spool dynamics and :class:`~pgnn_casadi.plant.ValveEffects` and draw from one
    :class:`~pgnn_casadi.plant.Supply` if given.
    """

    kind = ConfigKind.RIG

    def __init__(
        self,
        params: ParameterSet,
        *,
        options: ModelOptions | None = None,
        spool: SpoolDynamics | None = None,
        velocity_loop: VelocityLoop | None = None,
        layout: RigLayout = RigLayout.OPPOSED,
        valve_effects: ValveEffects | None = None,
        supply: Supply | None = None,
        external_velocity_loop: bool = False,
    ) -> None:
        super().__init__(params, options=options, spool=spool, valve_effects=valve_effects, supply=supply)
        if external_velocity_loop and velocity_loop is not None:
            raise ConfigurationError("give either a continuous velocity_loop or external_velocity_loop=True, not both")
        self.velocity_loop = None if external_velocity_loop else (velocity_loop or VelocityLoop())
        self.layout = layout
        loop_state = ("I_v",) if self.velocity_loop is not None else ()
        self.input_names = ("u", "v_ref") if self.velocity_loop is not None else ("u", "u2", "v_ref")
        self.state_names = (
            ("x", "v", "pA", "pB", "pA2", "pB2")
            + loop_state
            + self._spool_names()
            + self._spool_names("2")
            + self._supply_names()
        )
        self.output_names = (
            ("x", "v", "pA", "pB", "u", "F", "pA2", "pB2", "u2", "F2", "v2_ref")
            + (("u_spool", "u_spool2") if spool else ())
            + self._supply_names()
        )

    def _equations(self, x: ca.SX, w: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX]:
        q0 = unpack(p)
        pos, vel, pA, pB, pA2, pB2 = (x[i] for i in range(6))
        nl = 1 if self.velocity_loop is not None else 0
        ns = 0 if self.spool is None else self.spool.n_states
        s1, s2 = x[6 + nl : 6 + nl + ns], x[6 + nl + ns : 6 + nl + 2 * ns]
        xs = x[6 + nl + 2 * ns :]
        q = self._with_supply(q0, xs)
        sign = -1.0 if self.layout is RigLayout.OPPOSED else 1.0
        v_ref = w[-1]
        if self.velocity_loop is not None:
            loop = self.velocity_loop
            I_v = x[6]
            e = v_ref - vel
            u2_lin = sign * (loop.kp * e + loop.ki * I_v)  # cylinder 2's own direction
            u2_cmd = ca.fmin(ca.fmax(u2_lin, -loop.u_max), loop.u_max)
            saturated = ca.logic_or(
                ca.logic_and(u2_lin >= loop.u_max, sign * e > 0), ca.logic_and(u2_lin <= -loop.u_max, sign * e < 0)
            )
            dI = ca.vertcat(ca.if_else(saturated, 0.0, e))
        else:
            u2_cmd = w[1]
            dI = ca.SX(0, 1)
        ds1, u1 = self._valve_opening(s1, w[0])
        ds2, u2 = self._valve_opening(s2, u2_cmd)
        x2, v2 = sign * pos, sign * vel
        fx = self.valve_effects
        dpA, dpB, QA1, QB1 = chamber_pressure_rates(pos, vel, pA, pB, u1, q, self.valve, self.options, fx)
        dpA2, dpB2, QA2, QB2 = chamber_pressure_rates(x2, v2, pA2, pB2, u2, q, self.valve, self.options, fx)
        F1 = actuator_force(pA, pB, q)
        F2 = actuator_force(pA2, pB2, q)
        F_stop = end_stop_force(pos, vel, self.half_stroke, self.options)
        F_applied = F1 + sign * F2 + F_stop
        mass = 2.0 * q.m
        F_int = friction(vel, F_applied, mass, q, self.options, n=2)
        dv = (F_applied - F_int) / mass
        dpS = self._supply_rate(q0, xs, [(u1, QA1, QB1), (u2, QA2, QB2)])
        xdot = ca.vertcat(vel, dv, dpA, dpB, dpA2, dpB2, dI, ds1, ds2, dpS)
        y = ca.vertcat(pos, vel, pA, pB, w[0], F1, pA2, pB2, u2_cmd, F2, v_ref)
        if self.spool is not None:
            y = ca.vertcat(y, u1, u2)
        return xdot, ca.vertcat(y, xs)

    def default_state(self) -> np.ndarray:
        pA, pB = self._rest_pressures()
        x0 = np.array([0.0, 0.0, pA, pB, pA, pB] + [0.0] * (self.nx - 6))
        if self.supply is not None:
            x0[-1] = self.params.p_S
        return x0


class PrescribedMotion(Configuration):
    """(d) Prescribed motion: ``x`` and ``v`` are inputs, only Eqs. 4-7 are integrated.

    A blocked piston is ``x = const, v = 0``; then ``dp/dt`` shows the valve flow and the internal
    leakage ``C_i (p_A - p_B)`` directly.
    """

    kind = ConfigKind.PRESCRIBED
    input_names = ("u", "x", "v")

    def __init__(
        self,
        params: ParameterSet,
        *,
        options: ModelOptions | None = None,
        spool: SpoolDynamics | None = None,
        valve_effects: ValveEffects | None = None,
        supply: Supply | None = None,
    ) -> None:
        super().__init__(params, options=options, spool=spool, valve_effects=valve_effects, supply=supply)
        self.state_names = ("pA", "pB") + self._spool_names() + self._supply_names()
        self.output_names = ("x", "v", "pA", "pB", "u", "F") + (("u_spool",) if spool else ()) + self._supply_names()

    def _equations(self, x: ca.SX, w: ca.SX, p: ca.SX) -> tuple[ca.SX, ca.SX]:
        q0 = unpack(p)
        pA, pB = x[0], x[1]
        ns = 0 if self.spool is None else self.spool.n_states
        xs = x[2 + ns :]
        q = self._with_supply(q0, xs)
        ds, u_eff = self._valve_opening(x[2 : 2 + ns], w[0])
        dpA, dpB, Q_A, Q_B = chamber_pressure_rates(
            w[1], w[2], pA, pB, u_eff, q, self.valve, self.options, self.valve_effects
        )
        F_act = actuator_force(pA, pB, q)
        y = ca.vertcat(w[1], w[2], pA, pB, w[0], F_act)
        if self.spool is not None:
            y = ca.vertcat(y, u_eff)
        dpS = self._supply_rate(q0, xs, [(u_eff, Q_A, Q_B)])
        return ca.vertcat(dpA, dpB, ds, dpS), ca.vertcat(y, xs)

    def default_state(self) -> np.ndarray:
        pA, pB = self._rest_pressures()
        x0 = np.array([pA, pB] + [0.0] * (self.nx - 2))
        if self.supply is not None:
            x0[-1] = self.params.p_S
        return x0


def make_configuration(
    kind: ConfigKind | str,
    params: ParameterSet,
    *,
    options: ModelOptions | None = None,
    spool: SpoolDynamics | None = None,
) -> Configuration:
    """Build a configuration by kind (``"free"``, ``"process"``, ``"rig"``, ``"prescribed"``, ``"mill"``).

    Examples
    --------
    >>> from pgnn_casadi.plant import paper_parameters
    >>> make_configuration("rig", paper_parameters()).kind
    <ConfigKind.RIG: 'rig'>
    """
    try:
        k = ConfigKind(kind) if not isinstance(kind, ConfigKind) else kind
    except ValueError:
        raise ConfigurationError(
            f"unknown configuration {kind!r}; choose one of {', '.join(c.value for c in ConfigKind)}"
        ) from None
    if k is ConfigKind.MILL:  # both cylinders of ``params``, the default billet and grippers
        from ._mill import MillEntrance, MillParameters

        return MillEntrance(MillParameters(params), options=options, spool=spool)
    cls = {
        ConfigKind.FREE: FreeCylinder,
        ConfigKind.PROCESS: Process,
        ConfigKind.RIG: Rig,
        ConfigKind.PRESCRIBED: PrescribedMotion,
    }[k]
    return cls(params, options=options, spool=spool)


_ = stribeck  # documented building block re-exported through model
