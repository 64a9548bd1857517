"""The mill's entrance cycle as a sequencer with force, velocity and position loops (Sec. 2.3, Fig. 7).

One CasADi Function ``mill_controller(y, r, c) -> (u, c_next, log)`` runs, every control period
``Ts``, the sequencer of the two cylinders and each cylinder's loop (the PLC's task). It reads the
force from each cylinder's pressure sensors and the encoder positions, ``y = [F, x, F2, x2]``; the
reference is the resultant push ``r = [F_des[k], F_des[k+1]]`` (N); it commands the two valves and
the two grippers, ``u = [u, u2, g1, g2]``.

The cycle (:class:`Phase`), with ``L`` the leading cylinder (pushing) and ``O`` the other:

1. ``PUSH``: ``L`` in force mode at ``F_des``, gripper closed; ``O`` in position mode, returning to
   (or holding) ``x_start``, gripper open. When ``L`` passes ``x_handover`` and ``O`` stands at
   ``x_start`` (within ``x_tol`` and ``v_tol``) ->
2. ``APPROACH``: ``O`` in velocity mode, its demand rising at ``accel`` to ``L``'s measured speed
   (the billet's). Once the two speeds agree within ``v_tol`` for ``t_match`` ->
3. ``GRIP``: ``O``'s gripper closes (``t_grip``), ``O`` still in velocity mode; the force ``O``
   now puts on the billet (its measured force, what it needs to overcome its own friction) is taken
   off ``L``'s set-point, ``F_L,ref = F_des - F_O``; then ->
4. ``OVERLAP``: both in force mode; ``O``'s set-point ramps linearly from its force at the start of
   the overlap, ``F_start``, to ``F_des`` over ``t_overlap`` and ``L``'s is ``F_des`` minus it: the
   set-points sum to ``F_des`` at every period (constant resultant). Once the ramp is over and
   ``L``'s measured force is below ``F_release`` (the force has "fully transitioned"), or at the
   latest ``t_wait`` after the ramp ->
5. ``RELEASE``: ``L``'s gripper opens with ``L`` in force mode at 0 N (``t_release``); then the
   roles swap (``O`` leads), the cycle counter counts one, and the old leader returns to ``x_start``
   in position mode (phase ``PUSH`` again).

The speeds the sequencer compares, and the one the approach follows, are the encoder speeds through
a low-pass of ``speed_filter`` (20 ms); the loops feed back the raw encoder speed.

Loops (:class:`MillLoops`), one set per cylinder, all with saturation to the valve range, clamping
anti-windup and a rate limit ``du_max`` on the valve command:

* force: the PI of Fig. 8 (:data:`~pgnn_casadi.sim.FORCE_PI_GAINS`) plus the feedforward, which acts
  in force mode only;
* velocity: a PI on the encoder's speed (difference of the quantised position over one period)
  towards a demand limited in acceleration (``accel``), plus a static velocity feedforward
  ``kv v_dem`` (the opening per speed of a free cylinder), so the integrator only corrects;
* position: a P loop giving the velocity demand ``kp_x (x_start - x)``, limited to ``v_return`` and
  to the braking curve ``sqrt(2 accel |x_start - x|)`` (so that the acceleration-limited demand can
  stop at the target), cascaded onto the velocity loop.

Bumpless transfer: when a cylinder enters force mode, or velocity/position mode from force mode,
the new loop's integrator is preloaded so that its output equals the command of the period before
(back-calculation, the ``I`` of ``kp e + ki I + u_ff = u[k-1]``), and the velocity demand starts at
the measured speed; position and velocity mode share the velocity PI, so switching between them
keeps its integrator and the demand (whose acceleration limit smooths the change of target). The
rate limit is the last guard.

The feedforward's state (documented choice): a recurrent feedforward (PGNN, standalone NN,
physical model) is reset when its cylinder enters force mode, to the reference history
``[pL_ref, pL_ref, pL_ref]`` of the present set-point and ``u_ff[k-1]`` = the valve command of
the period before (the opening that holds the present motion), and it carries its state through the
force-mode phases (push, overlap, release); outside force mode its state is frozen and its output
is not used. The benchmark NN's speed low-pass runs in every mode (it filters a measurement).

Examples
--------
>>> seq = MillSequencer(A_bar=936.5e-6)
>>> seq.function()
Function(mill_controller:(y[4],r[2],c[20])->(u[4],c_next[20],log[15]) SXFunction)
>>> [m.name for m in seq.cylinder_modes(Phase.OVERLAP)]
['FORCE', 'FORCE']
>>> MillCycle().ramp(0.3)  # share of the ramp done 0.3 s into a 0.6 s overlap
0.5
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ..feedforward import FeedforwardKind, FeedforwardSpec
from ..sim import FORCE_PI_GAINS, PIGains
from ._controller import DEFAULT_SPEED_FILTER, FeedforwardFeed

__all__ = [
    "CylinderMode",
    "MILL_LOG_NAMES",
    "MillCycle",
    "MillLoops",
    "MillSequencer",
    "Phase",
]


class Phase(enum.Enum):
    """The phases of the cycle (values are the logged numbers)."""

    PUSH = 0  #: the leader pushes alone; the other returns to / holds its start position
    APPROACH = 1  #: the other accelerates to the billet's speed
    GRIP = 2  #: the other's gripper closes
    OVERLAP = 3  #: both push, set-points ramp with a constant sum
    RELEASE = 4  #: the leader's gripper opens; then the roles swap


class CylinderMode(enum.Enum):
    """The loop a cylinder is in (values are the logged numbers)."""

    FORCE = 0
    VELOCITY = 1
    POSITION = 2


#: Mode of (the leader, the other) in each phase.
_MODES: dict[Phase, tuple[CylinderMode, CylinderMode]] = {
    Phase.PUSH: (CylinderMode.FORCE, CylinderMode.POSITION),
    Phase.APPROACH: (CylinderMode.FORCE, CylinderMode.VELOCITY),
    Phase.GRIP: (CylinderMode.FORCE, CylinderMode.VELOCITY),
    Phase.OVERLAP: (CylinderMode.FORCE, CylinderMode.FORCE),
    Phase.RELEASE: (CylinderMode.FORCE, CylinderMode.FORCE),
}

#: Rows of the controller's log (per control period; SI, u in %).
MILL_LOG_NAMES: tuple[str, ...] = (
    "phase",
    "lead",
    "cycle",
    "mode1",
    "mode2",
    "F_ref1",
    "F_ref2",
    "u_ff1",
    "u_ff2",
    "u_sat1",
    "u_sat2",
    "v1_meas",
    "v2_meas",
    "switch1",
    "switch2",
)


@dataclasses.dataclass(frozen=True, kw_only=True)
class MillCycle:
    """Timings and thresholds of the sequencer (SI; positions from mid-stroke, both cylinders alike).

    Attributes
    ----------
    x_start
        Start position where a returned cylinder waits (m).
    x_handover
        Position of the leader at which the other starts its approach (m).
    x_tol, v_tol
        A cylinder stands at ``x_start`` within ``x_tol`` (m) and ``v_tol`` (m/s); the speeds
        match within ``v_tol``.
    t_match
        Time the speeds must agree before the gripper closes (s).
    t_grip
        Closing time of a gripper (s), the other cylinder still in velocity mode.
    t_overlap
        Duration of the force ramps with constant resultant (s).
    F_release
        The leader's gripper opens once its measured force is below this (N) after the ramp ...
    t_wait
        ... or at the latest this long after the ramp (s).
    t_release
        Opening time of the leader's gripper, at 0 N (s).
    accel
        Acceleration limit of the velocity demand (m/s^2).
    speed_filter
        Time constant (s) of the first-order low-pass on the encoder speeds the sequencer compares
        (standing at ``x_start``, the speed match) and the approach follows; the loops feed back
        the raw speed.
    v_return
        Speed limit of the return in position mode (m/s).
    """

    x_start: float = -0.13
    x_handover: float = 0.09
    x_tol: float = 0.002
    v_tol: float = 0.003
    t_match: float = 0.1
    t_grip: float = 0.1
    t_overlap: float = 0.6
    F_release: float = 250.0
    t_wait: float = 0.5
    t_release: float = 0.1
    accel: float = 0.5
    speed_filter: float = 0.02
    v_return: float = 0.12

    def __post_init__(self) -> None:
        for n in ("x_tol", "v_tol", "t_grip", "t_overlap", "F_release", "t_release", "accel", "v_return"):
            if not getattr(self, n) > 0:
                raise ConfigurationError(f"MillCycle.{n} = {getattr(self, n)!r}: give a positive value")
        for n in ("t_match", "t_wait", "speed_filter"):
            if getattr(self, n) < 0:
                raise ConfigurationError(f"MillCycle.{n} = {getattr(self, n)!r} s: give a value >= 0")
        if not self.x_start < self.x_handover:
            raise ConfigurationError(
                f"MillCycle: x_start = {self.x_start} m must lie behind x_handover = {self.x_handover} m"
            )

    def ramp(self, t: float) -> float:
        """Share of the ramp done ``t`` s into the overlap (linear, 0 to 1)."""
        return min(max(t / self.t_overlap, 0.0), 1.0)

    def check_stroke(self, stroke: float, speed: float) -> None:
        """Refuse timings that drive the leader into its end stop at billet speed ``speed`` (m/s)."""
        half = 0.5 * stroke
        handover_time = speed / self.accel + self.t_match + self.t_grip + self.t_overlap + self.t_wait + self.t_release
        x_end = self.x_handover + speed * (handover_time + 0.3)
        if x_end > half - 0.005 or self.x_start < -half + 0.005:
            raise ConfigurationError(
                f"MillCycle: at {speed * 1e3:.0f} mm/s the leader would reach x = {x_end * 1e3:.0f} mm before it "
                f"lets go (x_start {self.x_start * 1e3:g} mm), beyond the {half * 1e3:g} mm half stroke less 5 mm; "
                f"lower x_handover, shorten the handover times or push more slowly"
            )

    def describe(self) -> dict[str, float]:
        """Settings as a JSON-ready dict (SI)."""
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True, kw_only=True)
class MillLoops:
    """Gains and limits of every cylinder's loops (the same for both; tuned plainly, not optimised).

    Attributes
    ----------
    force
        Force PI (%/N, %/(N s), Ts), :data:`~pgnn_casadi.sim.FORCE_PI_GAINS`: the same for every
        feedforward.
    velocity
        Velocity PI on the encoder's speed (% per m/s, % per m): ``kp`` 100 gives 4 % for a 40 mm/s
        error, integral time 0.1 s; about 2.5 times the rig's soft cylinder-2 loop, on half its mass.
    kv
        Velocity feedforward (% per m/s): about the opening per speed of the free cylinder on the
        shipped valve (9 % for 45 mm/s).
    kp_x
        Position loop gain (1/s): the velocity demand per metre of position error.
    du_max
        Rate limit of every valve command (% per control period).
    encoder_step
        Resolution of the position encoders (m), as the controller quantises them (the rig's 5 µm).
    """

    force: PIGains = FORCE_PI_GAINS
    velocity: PIGains = PIGains(kp=100.0, ki=1000.0, Ts=FORCE_PI_GAINS.Ts)
    kv: float = 200.0
    kp_x: float = 5.0
    du_max: float = 2.5
    encoder_step: float = 5.0e-6

    def __post_init__(self) -> None:
        if abs(self.force.Ts - self.velocity.Ts) > 1e-12:
            raise ConfigurationError("MillLoops: the force and velocity loops must run at one period Ts")
        if not (self.force.ki > 0 and self.velocity.ki > 0):
            raise ConfigurationError(
                "MillLoops: bumpless transfer preloads the integrators, so both ki must be positive"
            )
        if not (self.kp_x > 0 and self.du_max > 0 and self.encoder_step >= 0 and self.kv >= 0):
            raise ConfigurationError("MillLoops: kp_x and du_max must be positive, kv and encoder_step >= 0")

    @property
    def Ts(self) -> float:
        """Control period (s)."""
        return self.force.Ts

    def describe(self) -> dict[str, Any]:
        """Settings as a JSON-ready dict."""
        return dataclasses.asdict(self)


def _sel(lead: ca.SX, a: ca.SX, b: ca.SX) -> ca.SX:
    """``a`` when cylinder 1 leads (``lead = 0``), else ``b``."""
    return ca.if_else(lead < 0.5, a, b)


def _clip(v: ca.SX, lo: float | ca.SX, hi: float | ca.SX) -> ca.SX:
    return ca.fmin(ca.fmax(v, lo), hi)


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class MillSequencer:
    """The sequencer and both cylinders' loops as one CasADi Function (module docstring).

    Attributes
    ----------
    A_bar
        Average piston area (m^2) of the feedforward's ``pL_ref = F_ref / A_bar``.
    feedforward
        The force-mode feedforward of both cylinders (one copy each), or ``None`` for the PI alone.
    cycle
        Timings and thresholds.
    loops
        Gains and limits.
    speed_filter
        Time constant (s) of the low-pass on the speed fed to the benchmark NN.
    """

    A_bar: float
    feedforward: FeedforwardSpec | None = None
    cycle: MillCycle = MillCycle()
    loops: MillLoops = MillLoops()
    speed_filter: float = DEFAULT_SPEED_FILTER

    def __post_init__(self) -> None:
        if not self.A_bar > 0:
            raise ConfigurationError(f"A_bar must be a positive area in m^2, got {self.A_bar!r}")
        ff = self.feedforward
        if ff is not None and abs(ff.Ts - self.loops.Ts) > 1e-12:
            raise ConfigurationError(
                f"the {ff.kind.value} feedforward was trained at Ts = {ff.Ts} s but the loops run at "
                f"Ts = {self.loops.Ts} s; give MillLoops with that period or retrain"
            )
        if ff is not None and not ff.recurrent and ff.kind is not FeedforwardKind.BENCHMARK_NN:
            raise ConfigurationError(f"unsupported feedforward inputs {ff.input_names}")
        if not (math.isfinite(self.speed_filter) and self.speed_filter >= 0):
            raise ConfigurationError(f"speed_filter = {self.speed_filter!r} s: give a time constant >= 0")

    # ------------------------------------------------------------- structure
    @property
    def feed(self) -> FeedforwardFeed:
        """How the feedforward is fed."""
        if self.feedforward is None:
            return FeedforwardFeed.NONE
        return FeedforwardFeed.RECURRENT if self.feedforward.recurrent else FeedforwardFeed.SPEED_FORCE

    @property
    def name(self) -> str:
        """``"PI"`` or ``"PI + <kind>"``."""
        return "PI" if self.feedforward is None else f"PI + {self.feedforward.kind.value}"

    @property
    def measured(self) -> tuple[str, ...]:
        """Plant outputs read by the controller."""
        return ("F", "x", "F2", "x2")

    @property
    def commands(self) -> tuple[str, ...]:
        """Plant inputs driven by the controller."""
        return ("u", "u2", "g1", "g2")

    def _ff_names(self) -> tuple[str, ...]:
        if self.feed is FeedforwardFeed.RECURRENT:
            return ("pL_ref[k]", "pL_ref[k-1]", "pL_ref[k-2]", "u_ff[k-1]")
        if self.feed is FeedforwardFeed.SPEED_FORCE:
            return ("v_filtered",)
        return ()

    @property
    def state_names(self) -> tuple[str, ...]:
        """Controller state: the sequencer, then per cylinder its loops and its feedforward copy."""
        cyl = ("mode", "u_prev", "I_F", "I_v", "v_dem", "x_prev")
        names = ["phase", "lead", "t_phase", "t_match", "cycle", "F_start", "v_seq1", "v_seq2"]
        for j in ("1", "2"):
            names += [n + j for n in cyl] + [n + j for n in self._ff_names()]
        return tuple(names)

    @staticmethod
    def cylinder_modes(phase: Phase) -> tuple[CylinderMode, CylinderMode]:
        """Modes of (the leader, the other) in a phase."""
        return _MODES[phase]

    @staticmethod
    def grippers(phase: Phase) -> tuple[bool, bool]:
        """Whether the grippers of (the leader, the other) are closed in a phase."""
        return (phase is not Phase.RELEASE, phase in (Phase.GRIP, Phase.OVERLAP, Phase.RELEASE))

    def set_points(
        self, phase: Phase, t_phase: float, F_des: float, *, F_start: float = 0.0, F_other: float = 0.0
    ) -> tuple[float, float]:
        """Force set-points (N) of (the leader, the other) ``t_phase`` s into a phase.

        ``F_start``: the other's force at the start of the overlap; ``F_other``: its measured force
        (used while it grips in velocity mode). The other's value outside force mode is 0 (unused).

        Examples
        --------
        >>> seq = MillSequencer(A_bar=1e-3)
        >>> seq.set_points(Phase.OVERLAP, 0.15, 5000.0, F_start=400.0)  # a quarter into the 0.6 s ramp
        (3450.0, 1550.0)
        >>> seq.set_points(Phase.GRIP, 0.05, 5000.0, F_other=450.0)
        (4550.0, 0.0)
        """
        if phase is Phase.OVERLAP:
            F_o = F_start + (F_des - F_start) * self.cycle.ramp(t_phase)
            return F_des - F_o, F_o
        if phase is Phase.RELEASE:
            return 0.0, F_des
        if phase is Phase.GRIP:
            return F_des - min(max(F_other, 0.0), F_des), 0.0
        return F_des, 0.0

    # ------------------------------------------------------------- CasADi
    def function(self) -> ca.Function:
        """``mill_controller(y, r, c) -> (u, c_next, log)`` (SX; module docstring)."""
        cy, lp = self.cycle, self.loops
        Ts = lp.Ts
        nf = len(self._ff_names())
        nc = len(self.state_names)
        y = ca.SX.sym("y", 4)
        r = ca.SX.sym("r", 2)
        c = ca.SX.sym("c", nc)
        phase, lead, t_phase, t_match, count, F_start = (c[i] for i in range(6))
        off = [8, 8 + 6 + nf]
        step = lp.encoder_step

        def quant(v: ca.SX) -> ca.SX:
            return v if step <= 0 else step * ca.floor(v / step + 0.5)

        F = [y[0], y[2]]
        xq = [quant(y[1]), quant(y[3])]
        vm = [(xq[j] - c[off[j] + 5]) / Ts for j in range(2)]
        a_f = Ts / (cy.speed_filter + Ts)
        vs = [c[6 + j] + a_f * (vm[j] - c[6 + j]) for j in range(2)]  # the speeds the sequencer compares
        # ---------------------------------------------------------------- sequencer transitions
        x_L, x_O = _sel(lead, xq[0], xq[1]), _sel(lead, xq[1], xq[0])
        F_L, F_O = _sel(lead, F[0], F[1]), _sel(lead, F[1], F[0])
        v_L, v_O = _sel(lead, vs[0], vs[1]), _sel(lead, vs[1], vs[0])
        t = t_phase + Ts
        at_start = ca.logic_and(ca.fabs(x_O - cy.x_start) <= cy.x_tol, ca.fabs(v_O) <= cy.v_tol)
        go_approach = ca.logic_and(x_L >= cy.x_handover, at_start)
        match = ca.fabs(v_O - v_L) <= cy.v_tol
        t_match_next = ca.if_else(ca.logic_and(phase == Phase.APPROACH.value, match), t_match + Ts, 0.0)
        go = ca.if_else(
            phase == Phase.PUSH.value,
            go_approach,
            ca.if_else(
                phase == Phase.APPROACH.value,
                t_match_next >= cy.t_match - 1e-9,
                ca.if_else(
                    phase == Phase.GRIP.value,
                    t >= cy.t_grip - 1e-9,
                    ca.if_else(
                        phase == Phase.OVERLAP.value,
                        ca.logic_and(
                            t >= cy.t_overlap - 1e-9,
                            ca.logic_or(ca.fabs(F_L) <= cy.F_release, t >= cy.t_overlap + cy.t_wait - 1e-9),
                        ),
                        t >= cy.t_release - 1e-9,
                    ),
                ),
            ),
        )
        swap = ca.logic_and(go, phase == Phase.RELEASE.value)
        ph = ca.if_else(go, ca.if_else(swap, Phase.PUSH.value, phase + 1), phase)
        lead_n = ca.if_else(swap, 1 - lead, lead)
        count_n = count + ca.if_else(swap, 1, 0)
        tp = ca.if_else(go, 0.0, t)
        # ---------------------------------------------------------------- per-phase references
        F_des, F_des_next = r[0], r[1]
        F_O_clip = _clip(F_O, 0.0, F_des)
        F_start_n = ca.if_else(ca.logic_and(go, phase == Phase.GRIP.value), F_O_clip, F_start)
        s_now = _clip(tp / cy.t_overlap, 0.0, 1.0)
        s_next = _clip((tp + Ts) / cy.t_overlap, 0.0, 1.0)
        is_ph = {p: ph == p.value for p in Phase}
        ramp_now = F_start_n + (F_des - F_start_n) * s_now
        ramp_next = F_start_n + (F_des_next - F_start_n) * s_next
        F_oth = ca.if_else(is_ph[Phase.OVERLAP], ramp_now, ca.if_else(is_ph[Phase.RELEASE], F_des, 0.0))
        F_oth_n = ca.if_else(is_ph[Phase.OVERLAP], ramp_next, ca.if_else(is_ph[Phase.RELEASE], F_des_next, 0.0))
        F_lead = ca.if_else(
            is_ph[Phase.OVERLAP],
            F_des - ramp_now,
            ca.if_else(is_ph[Phase.RELEASE], 0.0, ca.if_else(is_ph[Phase.GRIP], F_des - F_O_clip, F_des)),
        )
        F_lead_n = ca.if_else(
            is_ph[Phase.OVERLAP],
            F_des_next - ramp_next,
            ca.if_else(is_ph[Phase.RELEASE], 0.0, ca.if_else(is_ph[Phase.GRIP], F_des_next - F_O_clip, F_des_next)),
        )
        mode_oth = ca.if_else(
            is_ph[Phase.PUSH],
            CylinderMode.POSITION.value,
            ca.if_else(
                ca.logic_or(is_ph[Phase.APPROACH], is_ph[Phase.GRIP]),
                CylinderMode.VELOCITY.value,
                CylinderMode.FORCE.value,
            ),
        )
        g_lead = ca.if_else(is_ph[Phase.RELEASE], 0.0, 1.0)
        g_oth = ca.if_else(ca.logic_or(is_ph[Phase.PUSH], is_ph[Phase.APPROACH]), 0.0, 1.0)
        v_L_now = _sel(lead_n, vs[0], vs[1])  # the (new) leader's speed: the billet's
        # ---------------------------------------------------------------- the two cylinders
        u_out, g_out, c_next, logs = [], [], [], {}
        for j in range(2):
            is_lead = (lead_n < 0.5) if j == 0 else (lead_n > 0.5)
            mode = ca.if_else(is_lead, CylinderMode.FORCE.value, mode_oth)
            F_ref = ca.if_else(is_lead, F_lead, F_oth)
            F_ref_n = ca.if_else(is_lead, F_lead_n, F_oth_n)
            g = ca.if_else(is_lead, g_lead, g_oth)
            o = off[j]
            mode_prev, u_prev, I_F, I_v, v_dem, _ = (c[o + i] for i in range(6))
            s_ff = c[o + 6 : o + 6 + nf]
            force = mode == CylinderMode.FORCE.value
            enter_F = ca.logic_and(force, mode_prev != CylinderMode.FORCE.value)
            enter_V = ca.logic_and(ca.logic_not(force), mode_prev == CylinderMode.FORCE.value)
            # feedforward (force mode only)
            if self.feed is FeedforwardFeed.RECURRENT:
                pL = F_ref / self.A_bar
                lo, hi = self.feedforward.output_range
                s_reset = ca.vertcat(pL, pL, pL, _clip(u_prev, lo, hi))
                s_use = ca.if_else(enter_F, s_reset, s_ff)
                u_ff_raw, s_ff_new = self.feedforward.recurrent_step_function()(s_use, F_ref_n / self.A_bar)[:2]
                u_ff = ca.if_else(force, u_ff_raw, 0.0)
                s_ff_next = ca.if_else(force, s_ff_new, s_ff)
            elif self.feed is FeedforwardFeed.SPEED_FORCE:
                if self.speed_filter > 0:
                    a = Ts / (self.speed_filter + Ts)
                    v_in = s_ff[0] + a * (vm[j] - s_ff[0])
                    s_ff_next = v_in
                else:
                    v_in, s_ff_next = vm[j], s_ff
                spec = self.feedforward
                u_raw = _clip(spec.step_function()(v_in, F_ref)[0], spec.u_min, spec.u_max)
                u_ff = ca.if_else(force, u_raw, 0.0)
            else:
                u_ff, s_ff_next = ca.SX(0.0), ca.SX(0, 1)
            # force PI, integrator preloaded on entry
            gF = lp.force
            e_F = F_ref - F[j]
            I_F_use = ca.if_else(enter_F, (u_prev - gF.kp * e_F - u_ff) / gF.ki, I_F)
            lin_F = gF.kp * e_F + gF.ki * I_F_use + u_ff
            # velocity PI (velocity and position mode), demand limited in acceleration
            gV = lp.velocity
            x_target_err = cy.x_start - xq[j]
            v_brake = ca.fmin(cy.v_return, ca.sqrt(2.0 * cy.accel * ca.fabs(x_target_err)))
            v_target = ca.if_else(
                mode == CylinderMode.POSITION.value, _clip(lp.kp_x * x_target_err, -v_brake, v_brake), v_L_now
            )
            v_dem_use = ca.if_else(enter_V, vm[j], v_dem)
            v_dem_new = v_dem_use + _clip(v_target - v_dem_use, -cy.accel * Ts, cy.accel * Ts)
            e_v = v_dem_new - vm[j]
            I_v_use = ca.if_else(enter_V, (u_prev - gV.kp * e_v - lp.kv * v_dem_new) / gV.ki, I_v)
            lin_V = gV.kp * e_v + gV.ki * I_v_use + lp.kv * v_dem_new
            lin = ca.if_else(force, lin_F, lin_V)
            e = ca.if_else(force, e_F, e_v)
            u_sat = _clip(lin, gF.u_min, gF.u_max)
            du = u_sat - u_prev
            u = u_prev + _clip(du, -lp.du_max, lp.du_max)
            wind = ca.logic_or(
                ca.logic_or(ca.logic_and(lin >= gF.u_max, e > 0), ca.logic_and(lin <= gF.u_min, e < 0)),
                ca.logic_or(ca.logic_and(du > lp.du_max, e > 0), ca.logic_and(du < -lp.du_max, e < 0)),
            )
            I_F_next = ca.if_else(ca.logic_and(force, ca.logic_not(wind)), I_F_use + Ts * e_F, I_F_use)
            I_v_next = ca.if_else(ca.logic_or(force, wind), I_v_use, I_v_use + Ts * e_v)
            v_dem_next = ca.if_else(force, vm[j], v_dem_new)
            c_next += [mode, u, I_F_next, I_v_next, v_dem_next, xq[j], s_ff_next]
            u_out.append(u)
            g_out.append(g)
            k = str(j + 1)
            logs.update(
                {
                    "mode" + k: mode,
                    "F_ref" + k: F_ref,
                    "u_ff" + k: u_ff,
                    "u_sat" + k: u_sat,
                    f"v{k}_meas": vm[j],
                    "switch" + k: ca.if_else(mode != mode_prev, 1.0, 0.0),
                }
            )
        logs.update({"phase": ph, "lead": lead_n, "cycle": count_n})
        c_out = ca.vertcat(ph, lead_n, tp, t_match_next, count_n, F_start_n, vs[0], vs[1], *c_next)
        log = ca.vertcat(*[logs[n] for n in MILL_LOG_NAMES])
        return ca.Function(
            "mill_controller",
            [y, r, c],
            [ca.vertcat(*u_out, *g_out), c_out, log],
            ["y", "r", "c"],
            ["u", "c_next", "log"],
        )

    # ------------------------------------------------------------- initial state
    def initial_state(self, *, F_des: float, x1: float, x2: float, u1: float = 0.0) -> np.ndarray:
        """Controller state at the start: cylinder 1 pushing at ``F_des`` (phase ``PUSH``), cylinder 2
        holding its position; encoders at ``x1``, ``x2`` (m); cylinder 1's valve at ``u1`` (%), its
        integrator holding that opening.

        A recurrent feedforward starts at its fixed point under ``F_des`` (cylinder 1) and, for
        cylinder 2, at rest (it is reset when cylinder 2 enters force mode anyway).
        """
        from ._controller import ForceController

        lp = self.loops
        c = np.zeros(len(self.state_names))
        names = self.state_names
        ix = names.index
        c[ix("phase")], c[ix("lead")] = Phase.PUSH.value, 0.0
        c[ix("mode1")], c[ix("mode2")] = CylinderMode.FORCE.value, CylinderMode.POSITION.value
        c[ix("x_prev1")], c[ix("x_prev2")] = x1, x2
        c[ix("u_prev1")] = u1
        u_ff0 = 0.0
        if self.feed is FeedforwardFeed.RECURRENT:
            fc = ForceController(A_bar=self.A_bar, feedforward=self.feedforward, gains=lp.force)
            u_ff0 = fc.feedforward_fixed_point(F_des)
            pL = F_des / self.A_bar
            for j, (p, u) in enumerate(((pL, u_ff0), (0.0, 0.0))):
                k = str(j + 1)
                for n, v in zip(self._ff_names(), (p, p, p, u), strict=True):
                    c[ix(n + k)] = v
        c[ix("I_F1")] = (u1 - u_ff0) / lp.force.ki
        return c
