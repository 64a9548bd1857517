"""Discrete PI controller with saturation and clamping anti-windup (the force loop of Fig. 8).

``u[k] = sat(kp e[k] + ki I[k] + u_ff[k])`` with ``I[k+1] = I[k] + Ts e[k]``, except that the
integrator holds while the output is saturated and the error would drive it further (clamping
anti-windup). The same building block serves the PGNN data protocol (PI alone) and the closed
loop of Sec. 3.2 (PI plus feedforward).

Default force-loop gains (:data:`FORCE_PI_GAINS`) were chosen, in the paper's spirit, "not
thoroughly tuned": ``kp = 1.5e-3 %/N`` and ``ki = 0.05 %/(N s)`` (integral time 30 ms) at
``Ts = 4 ms``; with them the rig tracks slow force ramps but lags on fast ones, which is what a
feedforward is for. The same gains are used for every feedforward variant.

Examples
--------
>>> pi = DiscretePI(PIGains(kp=1e-3, ki=0.05, Ts=0.004))
>>> u, I1, u_fb = pi.function()(1000.0, 10.0, 0.0)
>>> float(u), float(I1)
(11.0, 4.0)
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ._simulator import Controller

__all__ = [
    "FORCE_PI_GAINS",
    "DiscretePI",
    "DiscreteVelocityLoop",
    "PIGains",
    "force_pi_controller",
    "with_velocity_loop",
]


@dataclasses.dataclass(frozen=True)
class PIGains:
    """Gains and limits of a discrete PI (units: % of valve opening per unit of error).

    Attributes
    ----------
    kp
        Proportional gain (% per N for the force loop).
    ki
        Integral gain (% per N s).
    Ts
        Sampling period (s).
    u_min, u_max
        Output saturation (the valve range, %).
    """

    kp: float
    ki: float
    Ts: float
    u_min: float = -100.0
    u_max: float = 100.0

    def __post_init__(self) -> None:
        if not self.Ts > 0:
            raise ConfigurationError(f"PI sampling period Ts must be positive, got {self.Ts!r} s")
        if self.kp < 0 or self.ki < 0:
            raise ConfigurationError(f"PI gains must not be negative (kp={self.kp}, ki={self.ki})")
        if not self.u_min < self.u_max:
            raise ConfigurationError(f"PI limits need u_min < u_max, got {self.u_min}, {self.u_max}")


#: The force-loop gains used throughout (see module docstring).
FORCE_PI_GAINS = PIGains(kp=1.5e-3, ki=0.05, Ts=0.004)


@dataclasses.dataclass(frozen=True)
class DiscretePI:
    """A discrete PI with feedforward input, saturation and clamping anti-windup."""

    gains: PIGains

    def expressions(self, e: ca.SX, u_ff: ca.SX, integ: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Symbolic ``(u, I_next, u_fb)`` for error ``e``, feedforward ``u_ff`` and integrator ``I``."""
        g = self.gains
        u_fb = g.kp * e + g.ki * integ
        v = u_fb + u_ff
        u = ca.fmin(ca.fmax(v, g.u_min), g.u_max)
        hold = ca.logic_or(ca.logic_and(v >= g.u_max, e > 0), ca.logic_and(v <= g.u_min, e < 0))
        I_next = ca.if_else(hold, integ, integ + g.Ts * e)
        return u, I_next, u - u_ff

    def function(self) -> ca.Function:
        """Named Function ``pi_step(e, u_ff, I) -> (u, I_next, u_fb)``."""
        e, u_ff, integ = ca.SX.sym("e"), ca.SX.sym("u_ff"), ca.SX.sym("I")
        u, I_next, u_fb = self.expressions(e, u_ff, integ)
        return ca.Function("pi_step", [e, u_ff, integ], [u, I_next, u_fb], ["e", "u_ff", "I"], ["u", "I_next", "u_fb"])


def force_pi_controller(gains: PIGains = FORCE_PI_GAINS, *, fs: float = 1000.0, measured: str = "F") -> Controller:
    """A force PI without feedforward, ready for :meth:`Simulator.run_closed_loop`.

    The reference per control period is ``[F_ref]`` (N); the measured channel is ``F`` (the
    actuator force from the pressure sensors). Logs ``u_fb`` per sample.
    """
    period = round(gains.Ts * fs)
    if period < 1 or abs(period - gains.Ts * fs) > 1e-9:
        raise ConfigurationError(f"the PI period Ts = {gains.Ts} s must be a whole number of samples at fs = {fs} Hz")
    pi = DiscretePI(gains)
    y, r, c = ca.SX.sym("y", 1), ca.SX.sym("r", 1), ca.SX.sym("c", 1)
    u, I_next, u_fb = pi.expressions(r[0] - y[0], ca.SX(0.0), c[0])
    fn = ca.Function("force_pi", [y, r, c], [u, I_next, u_fb], ["y", "r", "c"], ["u", "c_next", "log"])
    return Controller(
        function=fn, measured=(measured,), commands=("u",), period=period, c0=np.zeros(1), log_names=("u_fb",)
    )


@dataclasses.dataclass(frozen=True)
class DiscreteVelocityLoop:
    """Cylinder 2's velocity PI as a PLC runs it: discrete, at the control rate, on the encoder's speed.

    ``u_2[k] = sign sat(kp e[k] + ki I[k])``, ``e[k] = v_ref[k] - v_meas[k]``, clamping anti-windup,
    where ``v_meas`` is the speed the rig's instrumentation derives from the encoder (quantised, one
    PLC cycle of difference) and ``sign`` is -1 for the opposed layout (cylinder 2's own direction).

    The default gains are soft, "not thoroughly tuned" as the paper's Sec. 3.2.2 says of its velocity
    loop (kp 40 %/(m/s), integral time 0.1 s, about a quarter of the ideal preset's continuous loop):
    cylinder 2 then follows 40 mm/s with errors of a few mm/s while cylinder 1's force changes push
    the coupled mass, the "somewhat lower quality" of the paper's Fig. 23. Stiffer gains track better;
    from about ten times these the delayed, quantised loop turns into a limit cycle.

    Attributes
    ----------
    kp, ki
        Gains (% per m/s, % per m).
    u_max
        Valve range (%).
    """

    kp: float = 40.0
    ki: float = 400.0
    u_max: float = 100.0

    def __post_init__(self) -> None:
        if self.kp < 0 or self.ki < 0 or not self.u_max > 0:
            raise ConfigurationError("velocity-loop gains must not be negative and u_max must be positive")


def with_velocity_loop(controller: Controller, loop: DiscreteVelocityLoop, *, Ts: float, sign: float) -> Controller:
    """``controller`` (of cylinder 1) and cylinder 2's discrete velocity loop as one controller.

    The result measures ``controller.measured`` plus ``v`` and ``v2_ref`` (the set-point, passed
    through the plant's outputs), commands ``u`` and ``u2``, and keeps cylinder 2's integrator after
    the force controller's state. Its log appends ``u2``.
    """
    fn = controller.function
    measured = tuple(controller.measured) + tuple(k for k in ("v", "v2_ref") if k not in controller.measured)
    iv, ir = measured.index("v"), measured.index("v2_ref")
    nc = fn.size1_in(2)
    y = ca.SX.sym("y", len(measured))
    r = ca.SX.sym("r", fn.size1_in(1))
    c = ca.SX.sym("c", nc + 1)
    outs = fn(y[: len(controller.measured)], r, c[:nc])
    e = y[ir] - y[iv]
    integ = c[nc]
    lin = loop.kp * e + loop.ki * integ
    u2 = ca.fmin(ca.fmax(lin, -loop.u_max), loop.u_max)
    hold = ca.logic_or(ca.logic_and(lin >= loop.u_max, e > 0), ca.logic_and(lin <= -loop.u_max, e < 0))
    I_next = ca.if_else(hold, integ, integ + Ts * e)
    log = outs[2] if fn.n_out() > 2 else ca.SX(0, 1)
    f = ca.Function(
        f"{fn.name()}_with_velocity_loop",
        [y, r, c],
        [ca.vertcat(outs[0], sign * u2), ca.vertcat(outs[1], I_next), ca.vertcat(log, sign * u2)],
        ["y", "r", "c"],
        ["u", "c_next", "log"],
    )
    return Controller(
        function=f,
        measured=measured,
        commands=("u", "u2"),
        period=controller.period,
        c0=np.concatenate([np.asarray(controller.c0, dtype=float).ravel(), [0.0]]),
        log_names=tuple(controller.log_names) + ("u2",),
    )
