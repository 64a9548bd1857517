"""The force controller of Fig. 8: a discrete PI plus a (learned) feedforward, as one CasADi Function.

``u[k] = sat(kp e[k] + ki I[k] + u_ff[k])``, ``e[k] = F_ref[k] - F[k]``, with clamping anti-windup
(:class:`~pgnn_casadi.sim.DiscretePI`) and saturation to the valve range. The PI gains are the same
for every feedforward variant (default :data:`~pgnn_casadi.sim.FORCE_PI_GAINS`: kp 1.5e-3 %/N, ki
0.05 %/(N s), Ts 4 ms, "not thoroughly tuned" in the paper's spirit). The feedforward ``u_ff[k]``
comes from a :class:`~pgnn_casadi.feedforward.FeedforwardSpec` (or is 0 for the PI alone):

* recurrent models (PGNN, standalone NN, physical model) get the load-pressure reference
  ``pL_ref = F_ref / A_bar`` with a one-sample look-ahead (the reference is known in advance) and
  their *own* previous output ``u_ff[k-1]`` (the recurrence of Fig. 6, internal to the feedforward);
  the controller state holds the PI integrator and the feedforward's history
  ``[pL_ref[k], pL_ref[k-1], pL_ref[k-2], u_ff[k-1]]`` (the ``s`` of ``ff_update``);
* the benchmark NN gets the measured piston speed and the desired force ``F_ref[k]``. The speed
  passes a first-order low-pass ``v_f[k] = v_f[k-1] + Ts/(tau + Ts) (v[k] - v_f[k-1])`` with
  ``tau = speed_filter`` (default :data:`DEFAULT_SPEED_FILTER`, 20 ms = 5 control periods), as a
  PLC derives a speed signal from an encoder; ``speed_filter = 0`` feeds the raw sample. On the
  virtual rig the raw speed, fed straight into the valve, excites the low-speed stick-slip; the
  closed-loop report shows both (see ``docs/guides/closed-loop.md``).

The reference vector per control period is always ``r[k] = [F_ref[k], F_ref[k+1]]`` (N), so every
variant runs on the same reference array. The controller is the Function
``force_controller(y, r, c) -> (u, c_next, log)`` expected by
:class:`~pgnn_casadi.sim.Controller`; ``log = [u_ff, u_fb, pL_ref, u_phy, u_nn]``.

Examples
--------
>>> ctl = ForceController(A_bar=1e-3)
>>> ctl.function()
Function(force_controller:(y,r[2],c)->(u,c_next,log[5]) SXFunction)
>>> u, c1, log = ctl.function()(1000.0, [2000.0, 2000.0], 0.0)
>>> float(u), float(c1)  # kp e = 1.5e-3 %/N * 1000 N; I += Ts e
(1.5, 4.0)
"""

from __future__ import annotations

import dataclasses
import enum
import math

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ..feedforward import FeedforwardKind, FeedforwardSpec
from ..sim import FORCE_PI_GAINS, Controller, DiscretePI, PIGains

__all__ = ["DEFAULT_SPEED_FILTER", "FeedforwardFeed", "ForceController", "LOG_NAMES", "REFERENCE_NAMES"]

#: Time constant (s) of the low-pass on the measured speed fed to the benchmark NN.
DEFAULT_SPEED_FILTER: float = 0.020

#: Rows of the controller's ``log`` output (SI names; u in %, pL_ref in Pa).
LOG_NAMES: tuple[str, ...] = ("u_ff", "u_fb", "pL_ref", "u_phy", "u_nn")
#: Entries of the reference vector per control period (N).
REFERENCE_NAMES: tuple[str, ...] = ("F_ref[k]", "F_ref[k+1]")


class FeedforwardFeed(enum.Enum):
    """What the feedforward is fed with."""

    NONE = "none"  #: PI alone
    RECURRENT = "recurrent"  #: pL_ref = F_ref / A_bar with look-ahead, own u_ff[k-1]
    SPEED_FORCE = "speed_force"  #: measured v and desired F_ref (benchmark NN)


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class ForceController:
    """PI + feedforward force controller of Fig. 8.

    Attributes
    ----------
    A_bar
        Average piston area (m^2) of ``pL_ref = F_ref / A_bar`` (``ParameterSet.A_bar``).
    feedforward
        The feedforward model, or ``None`` for the PI alone.
    gains
        PI gains and valve range (the same for every variant).
    measured_force, measured_speed
        Output channels of the plant configuration fed to the controller.
    speed_filter
        Time constant (s) of the first-order low-pass on the measured speed fed to a speed-fed
        feedforward (the benchmark NN); 0 feeds the raw sample.
    """

    A_bar: float
    feedforward: FeedforwardSpec | None = None
    gains: PIGains = FORCE_PI_GAINS
    measured_force: str = "F"
    measured_speed: str = "v"
    speed_filter: float = DEFAULT_SPEED_FILTER

    def __post_init__(self) -> None:
        if not self.A_bar > 0:
            raise ConfigurationError(f"A_bar must be a positive area in m^2, got {self.A_bar!r}")
        if not (math.isfinite(self.speed_filter) and self.speed_filter >= 0):
            raise ConfigurationError(
                f"speed_filter = {self.speed_filter!r} s: give a time constant >= 0 "
                f"(0 = raw speed; default {DEFAULT_SPEED_FILTER} s)"
            )
        ff = self.feedforward
        if ff is not None and abs(ff.Ts - self.gains.Ts) > 1e-12:
            raise ConfigurationError(
                f"the {ff.kind.value} feedforward was trained at Ts = {ff.Ts} s but the PI runs at "
                f"Ts = {self.gains.Ts} s; use PIGains(Ts={ff.Ts}) or retrain at the PI's rate"
            )

    # ------------------------------------------------------------- structure
    @property
    def feed(self) -> FeedforwardFeed:
        """How the feedforward is fed (:class:`FeedforwardFeed`)."""
        if self.feedforward is None:
            return FeedforwardFeed.NONE
        if self.feedforward.recurrent:
            return FeedforwardFeed.RECURRENT
        if self.feedforward.kind is FeedforwardKind.BENCHMARK_NN:
            return FeedforwardFeed.SPEED_FORCE
        raise ConfigurationError(f"unsupported feedforward inputs {self.feedforward.input_names}")

    @property
    def measured(self) -> tuple[str, ...]:
        """Measured channels ``y`` (force, and the speed for the benchmark NN)."""
        if self.feed is FeedforwardFeed.SPEED_FORCE:
            return (self.measured_force, self.measured_speed)
        return (self.measured_force,)

    @property
    def state_names(self) -> tuple[str, ...]:
        """Controller state ``c``: the PI integrator (N s) and the feedforward history."""
        if self.feed is FeedforwardFeed.RECURRENT:
            return ("I", "pL_ref[k]", "pL_ref[k-1]", "pL_ref[k-2]", "u_ff[k-1]")
        if self.feed is FeedforwardFeed.SPEED_FORCE and self.speed_filter > 0:
            return ("I", "v_filtered")
        return ("I",)

    @property
    def name(self) -> str:
        """``"PI"`` or ``"PI + <kind>"``."""
        return "PI" if self.feedforward is None else f"PI + {self.feedforward.kind.value}"

    # ------------------------------------------------------------- CasADi
    def function(self) -> ca.Function:
        """``force_controller(y, r, c) -> (u, c_next, log)`` (SX; see the module docstring)."""
        y = ca.SX.sym("y", len(self.measured))
        r = ca.SX.sym("r", 2)
        c = ca.SX.sym("c", len(self.state_names))
        e = r[0] - y[0]
        pL_ref = r[0] / self.A_bar
        feed = self.feed
        zero = ca.SX(0.0)
        if feed is FeedforwardFeed.NONE:
            u_ff, u_phy, u_nn, s_next = zero, zero, zero, ca.SX(0, 1)
        elif feed is FeedforwardFeed.RECURRENT:
            upd = self.feedforward.recurrent_step_function()
            u_ff, s_next, u_phy, u_nn = upd(c[1:], r[1] / self.A_bar)
        else:
            if self.speed_filter > 0:
                a = self.gains.Ts / (self.speed_filter + self.gains.Ts)
                v_in = c[1] + a * (y[1] - c[1])
                s_next = v_in
            else:
                v_in, s_next = y[1], ca.SX(0, 1)
            u_ff, u_phy, u_nn = self.feedforward.step_function()(v_in, r[0])
            lo, hi = self.feedforward.u_min, self.feedforward.u_max
            u_ff = ca.fmin(ca.fmax(u_ff, lo), hi)
        u, I_next, u_fb = DiscretePI(self.gains).expressions(e, u_ff, c[0])
        log = ca.vertcat(u_ff, u_fb, pL_ref, u_phy, u_nn)
        return ca.Function(
            "force_controller", [y, r, c], [u, ca.vertcat(I_next, s_next), log], ["y", "r", "c"], ["u", "c_next", "log"]
        )

    # ------------------------------------------------------------- initial state
    def feedforward_fixed_point(self, F_ref: float, *, iterations: int = 500) -> float:
        """Steady output of a recurrent feedforward under a constant reference ``F_ref`` (N).

        Iterates ``u = f(pL, pL, pL, pL, u)`` (clipped to the feedforward's range) from the
        midpoint of its training range of ``u[k-1]``; the result is the opening the feedforward
        settles to when the recursion contracts there. Where it does not, the iteration does not
        converge and the last iterate is returned (the closed loop then shows what the recursion
        does).
        """
        spec = self.feedforward
        if spec is None or not spec.recurrent:
            raise ConfigurationError("only a recurrent feedforward has a fixed point in u[k-1]")
        pL = F_ref / self.A_bar
        u = float(spec.input_offset[4] + 0.5 * spec.input_scale[4]) if spec.layers else 0.0
        for _ in range(iterations):
            u_new = float(np.clip(spec.evaluate(np.array([pL, pL, pL, pL, u])), spec.u_min, spec.u_max))
            if abs(u_new - u) < 1e-12:
                return u_new
            u = u_new
        return u

    def initial_state(self, F_ref0: float) -> np.ndarray:
        """Controller state for a reference that has been at ``F_ref0`` (integrator 0)."""
        if self.feed is FeedforwardFeed.RECURRENT:
            pL = F_ref0 / self.A_bar
            return np.concatenate([[0.0], self.feedforward.initial_state(pL, self.feedforward_fixed_point(F_ref0))])
        return np.zeros(len(self.state_names))

    def controller(self, *, fs: float, F_ref0: float = 0.0) -> Controller:
        """The :class:`~pgnn_casadi.sim.Controller` for a simulator logging at ``fs`` Hz.

        Raises
        ------
        ConfigurationError
            If the PI period is not a whole number of samples at ``fs``.
        """
        period = round(self.gains.Ts * fs)
        if period < 1 or abs(period - self.gains.Ts * fs) > 1e-9:
            raise ConfigurationError(
                f"the PI period Ts = {self.gains.Ts} s must be a whole number of samples at fs = {fs} Hz"
            )
        return Controller(
            function=self.function(),
            measured=self.measured,
            commands=("u",),
            period=period,
            c0=self.initial_state(F_ref0),
            log_names=LOG_NAMES,
        )
