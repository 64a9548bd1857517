"""The mill's entrance cycle simulated and scored, cycle after cycle (Sec. 2.3, Fig. 7).

:func:`run_mill_cycle` runs :class:`~pgnn_casadi.closed_loop.MillSequencer` (the sequencer and both
cylinders' loops, one feedforward variant) on :class:`~pgnn_casadi.plant.MillEntrance` with the
virtual rig's effects (spool, valve overlap and hysteresis, edge gains, DAC/ADC, encoder, transducer
lag, one period of transport delay, supply droop, pressure noise; :class:`~pgnn_casadi.sim.VirtualRig`
presets), the whole run as one CasADi graph over time (:meth:`~pgnn_casadi.sim.Simulator.closed_loop_io_horizon`,
``mapaccum``). :func:`mill_study` repeats it over sensor-noise seeds for several controllers.

Scores (:class:`MillCycleScores`, per cycle; a cycle is one push and the handover that ends it), on
the true signals:

* the resultant force on the billet ``F_res = g1 F + g2 F2`` (the actuator forces of the gripped
  cylinders, what the force loops control and Fig. 7 shows) against ``F_des``: ISE (kN^2 s) and
  max ``|F_des - F_res|`` (N) in the steady push (from ``t_post`` after the previous handover to the
  gripping of the next) and in the handover window (from gripping to ``t_post`` after the release);
* the ripple of ``F_res`` during the overlap (max - min, N);
* the billet speed's dip at handover: its mean over the last 0.5 s of the push less its minimum in
  the handover window (mm/s);
* the valve openings: largest ``|u|`` of both valves over the cycle, mean ``|u|`` of the leader in
  the steady push (%);
* the bumpless-transfer check: the largest valve-command jump at a mode switch, as commanded (after
  the rate limit) and as the loop asked for it (before the limit) (%).

Examples
--------
>>> MillScoring().t_post
0.3
>>> MILL_CYCLE_COLUMNS[:3]
('controller', 'seed', 'cycle')
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigurationError
from ..feedforward import FeedforwardSpec
from ..files import atomic_write_text
from ..plant import MillEntrance, MillParameters
from ..sim import Controller, Instrumentation, InstrumentChain, SimulationSettings, Simulator, VirtualRig, evaluate
from ._sequencer import MILL_LOG_NAMES, MillCycle, MillLoops, MillSequencer, Phase

__all__ = [
    "MILL_CYCLE_COLUMNS",
    "MILL_MAX_STEP",
    "MillCycleScores",
    "MillRun",
    "MillScoring",
    "MillStudy",
    "mill_study",
    "run_mill_cycle",
    "write_mill_table",
]

#: RK4 step (s) of the mill's runs unless settings are given: twice the rig's default. On ten cycles with
#: the PI alone every headline score is within 2 % of the 0.125 ms step (less than the spread over
#: noise seeds), at twice the speed (``docs/guides/mill-cycle.md``, "Timings").
MILL_MAX_STEP = 2.5e-4

#: Columns of the per-cycle table (``docs/formats/mill-cycle-table.md``).
MILL_CYCLE_COLUMNS: tuple[str, ...] = (
    "controller",
    "seed",
    "cycle",
    "lead",
    "t_grip_s",
    "t_swap_s",
    "ise_push_kN2s",
    "max_error_push_N",
    "ise_handover_kN2s",
    "max_error_handover_N",
    "ripple_overlap_N",
    "F_res_min_handover_N",
    "F_res_max_handover_N",
    "v_push_mm_s",
    "speed_dip_mm_s",
    "u_max_pct",
    "u_mean_push_pct",
    "switch_jump_pct",
    "switch_jump_unlimited_pct",
)


@dataclasses.dataclass(frozen=True, kw_only=True)
class MillScoring:
    """Windows of the scores.

    Attributes
    ----------
    t_settle
        Start-up excluded from every score (s): the valves open from rest on a moving billet.
    t_post
        The handover window runs until ``t_post`` after the release (s); the next steady push
        starts there.
    t_speed
        Length of the end of the push over which the billet's reference speed is averaged (s).
    band
        Band (N) the resultant must stay within through every handover for the acceptance check:
        10 % of the default 5 kN push.
    """

    t_settle: float = 1.5
    t_post: float = 0.3
    t_speed: float = 0.5
    band: float = 500.0


@dataclasses.dataclass(frozen=True)
class MillCycleScores:
    """The scores of one cycle (a push and the handover that ends it); names as in :data:`MILL_CYCLE_COLUMNS`."""

    cycle: int
    lead: int
    t_grip_s: float
    t_swap_s: float
    ise_push_kN2s: float
    max_error_push_N: float
    ise_handover_kN2s: float
    max_error_handover_N: float
    ripple_overlap_N: float
    F_res_min_handover_N: float
    F_res_max_handover_N: float
    v_push_mm_s: float
    speed_dip_mm_s: float
    u_max_pct: float
    u_mean_push_pct: float
    switch_jump_pct: float
    switch_jump_unlimited_pct: float

    def to_dict(self) -> dict[str, float]:
        """JSON-ready."""
        return dataclasses.asdict(self)


#: Scores averaged over the cycles of a run (the study's headline numbers).
_HEADLINE = (
    "ise_push_kN2s",
    "max_error_push_N",
    "ise_handover_kN2s",
    "max_error_handover_N",
    "ripple_overlap_N",
    "speed_dip_mm_s",
    "u_max_pct",
    "u_mean_push_pct",
)


@dataclasses.dataclass(frozen=True, eq=False)
class MillRun:
    """One controller over ``N`` cycles.

    Attributes
    ----------
    name
        Row name (``"PI"``, ``"PI + PGNN"``, ...).
    seed
        Seed of the sensor noise (``None``: none).
    cycles
        Scores per cycle.
    signals
        Per sample (true plant signals unless named ``_cmd``): ``t_s``, ``F1_N``, ``F2_N``,
        ``F_res_N``, ``F_des_N``, ``vb_mm_s``, ``u1_cmd_pct``, ``u2_cmd_pct``, ``g1``, ``g2``,
        ``phase``, ``x1_mm``, ``x2_mm``.
    sim_time, wall_time, build_time
        Simulated time (s), wall-clock time of the run (s) and of building the graph (s, 0 when cached).
    rate_limit
        The valve-command rate limit (% per period) of the check.
    band_ok
        Whether the resultant stayed within the band through every handover.
    """

    name: str
    seed: int | None
    cycles: tuple[MillCycleScores, ...]
    signals: Mapping[str, np.ndarray]
    sim_time: float
    wall_time: float
    build_time: float
    rate_limit: float
    band_ok: bool

    @property
    def real_time_factor(self) -> float:
        """Simulated over wall-clock time of the run (graph building excluded)."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else math.inf

    def mean(self) -> dict[str, float]:
        """The headline scores averaged over the cycles (``max_*`` and ripple: the largest)."""
        out = {}
        for k in _HEADLINE:
            v = np.array([getattr(c, k) for c in self.cycles])
            out[k] = float(np.max(v) if k.startswith(("max_", "ripple", "u_max")) else np.mean(v))
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no signals)."""
        return {
            "name": self.name,
            "seed": self.seed,
            "cycles": [c.to_dict() for c in self.cycles],
            "over_cycles": self.mean(),
            "sim_time_s": self.sim_time,
            "wall_time_s": self.wall_time,
            "build_time_s": self.build_time,
            "real_time_factor": self.real_time_factor,
            "rate_limit_pct_per_period": self.rate_limit,
            "band_ok": self.band_ok,
        }


@dataclasses.dataclass(frozen=True, eq=False)
class MillStudy:
    """Several controllers over several noise seeds, ``N`` cycles each.

    Attributes
    ----------
    runs
        ``controller name -> runs``, one per seed, in the seeds' order.
    seeds
        The sensor-noise seeds.
    n_cycles
        Cycles scored per run.
    settings
        The cycle, loops, scoring and mill as JSON-ready dicts.
    """

    runs: Mapping[str, tuple[MillRun, ...]]
    seeds: tuple[int | None, ...]
    n_cycles: int
    settings: Mapping[str, Any]

    def median(self) -> dict[str, dict[str, float]]:
        """``controller -> score -> median over seeds`` of each run's over-cycle value."""
        return {
            name: {k: float(np.median([r.mean()[k] for r in runs])) for k in _HEADLINE}
            for name, runs in self.runs.items()
        }

    def summary(self) -> dict[str, Any]:
        """The ``summary.json`` block ``mill_cycle``: scores per controller (medians over the seeds)."""
        med = self.median()
        return {
            "cycles": self.n_cycles,
            "seeds": list(self.seeds),
            "ise": {
                n: {"push": m["ise_push_kN2s"], "handover": m["ise_handover_kN2s"], "unit": "kN^2 s per cycle"}
                for n, m in med.items()
            },
            "max_force_error_N": {
                n: {"push": m["max_error_push_N"], "handover": m["max_error_handover_N"]} for n, m in med.items()
            },
            "handover_ripple_N": {n: m["ripple_overlap_N"] for n, m in med.items()},
            "speed_dip_mm_s": {n: m["speed_dip_mm_s"] for n, m in med.items()},
            "valve_max_pct": {n: m["u_max_pct"] for n, m in med.items()},
            "band_ok": {n: all(r.band_ok for r in runs) for n, runs in self.runs.items()},
            "real_time_factor": {
                n: float(np.median([r.real_time_factor for r in runs])) for n, runs in self.runs.items()
            },
            "settings": dict(self.settings),
        }

    def markdown(self) -> str:
        """The score table (medians over seeds) as Markdown."""
        head = (
            "| controller | ISE push [kN² s] | ISE handover [kN² s] | max err push [N] | max err handover [N] "
            "| overlap ripple [N] | speed dip [mm/s] | max \\|u\\| [%] |"
        )
        lines = [head, "|---|---|---|---|---|---|---|---|"]
        for n, m in self.median().items():
            lines.append(
                f"| {n} | {m['ise_push_kN2s']:.4g} | {m['ise_handover_kN2s']:.4g} | {m['max_error_push_N']:.0f} "
                f"| {m['max_error_handover_N']:.0f} | {m['ripple_overlap_N']:.0f} | {m['speed_dip_mm_s']:.2f} "
                f"| {m['u_max_pct']:.1f} |"
            )
        return "\n".join(lines)


# ----------------------------------------------------------------------------- running
class _MillLoop:
    """The graph of one controller on the mill (cached per feedforward; not part of the public API)."""

    def __init__(self, mill: MillParameters, rig: VirtualRig, seq: MillSequencer, settings: SimulationSettings):
        self.mill, self.rig, self.seq = mill, rig, seq
        self.config = MillEntrance(mill, spool=rig.spool, valve_effects=rig.valve, supply=rig.supply)
        self.fs = settings.fs
        self.period = round(seq.loops.Ts * self.fs)
        if self.period < 1 or abs(self.period - seq.loops.Ts * self.fs) > 1e-9:
            raise ConfigurationError(
                f"the control period {seq.loops.Ts} s must be a whole number of samples at {self.fs} Hz"
            )
        self.sim = Simulator(self.config, settings)
        self.chain = None
        ins = rig.instruments
        if (ins is not None and ins.active) or (rig.valve is not None and rig.valve.hysteresis_pct > 0):
            self.chain = InstrumentChain(
                self.config, ins or Instrumentation(), fs=self.fs, commands=seq.commands, valve=rig.valve
            )
        self.controller = Controller(
            function=seq.function(),
            measured=seq.measured,
            commands=seq.commands,
            period=self.period,
            c0=np.zeros(len(seq.state_names)),
            log_names=MILL_LOG_NAMES,
        )
        self._fns: dict[int, Any] = {}

    def horizon(self, n_periods: int) -> tuple[Any, float]:
        if n_periods in self._fns:
            return self._fns[n_periods], 0.0
        t0 = time.perf_counter()
        if self.chain is not None:
            fn = self.sim.closed_loop_io_horizon(self.controller, self.chain, n_periods)
        else:
            fn = self.sim.closed_loop_horizon(self.controller, n_periods)
        self._fns[n_periods] = fn
        return fn, time.perf_counter() - t0

    def initial(self, F_des: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Plant, controller and loop state: cylinder 1 pushing the billet at its steady speed."""
        cfg, mill, cyc = self.config, self.mill, self.seq.cycle
        c = mill.cylinder
        v0 = mill.push_speed(F_des)
        F_int = c.sigma * v0 + c.F_c0 + c.F_s0 * math.exp(-v0 / c.c_s) if v0 > 0 else 0.0
        pB = 3.0e5
        pA = min((F_des + pB * c.A_B) / c.A_A, c.p_S)
        x1 = cyc.x_start + 0.04
        pr = cfg.default_state()
        values = {"x": x1, "v": v0, "pA": pA, "pB": pB, "x2": cyc.x_start, "pA2": pr[6], "pB2": pr[7]}
        values.update({"vb": v0, "F_lag": max(F_des - F_int - c.F_yield, 0.0)})
        x0 = cfg.state(**values)
        c0 = self.seq.initial_state(F_des=F_des, x1=x1, x2=cyc.x_start)
        return x0, c0, self._z0(x0, c0)

    def _z0(self, x0: np.ndarray, c0: np.ndarray) -> np.ndarray:
        if self.chain is None:
            return np.concatenate([x0, c0])
        p = self.rig.p()
        y0 = np.array(self.config.output(x0, np.array([0.0, 0.0, 1.0, 0.0]), p)).ravel()
        return np.concatenate([x0, c0, self.chain.a0([0.0, 0.0, 1.0, 0.0]), self.chain.s0(y0)])

    def noise(self, n: int, seed: int | None) -> np.ndarray:
        return self.rig.noise_array(self.config, n, seed=seed, fs=self.fs)


def _cycle_estimate(mill: MillParameters, cycle: MillCycle, F_des: float) -> float:
    v0 = mill.push_speed(F_des)
    if not v0 > 0:
        raise ConfigurationError(
            f"a push of {F_des:g} N does not move the billet (F_yield {mill.cylinder.F_yield:g} N plus the friction); "
            f"raise F_des"
        )
    return (cycle.x_handover - cycle.x_start) / v0 + cycle.t_match + cycle.t_grip + cycle.t_overlap + cycle.t_release


def run_mill_cycle(
    mill: MillParameters,
    *,
    feedforward: FeedforwardSpec | None = None,
    name: str | None = None,
    cycles: int = 10,
    F_des: float = 5000.0,
    rig: VirtualRig | None = None,
    cycle: MillCycle | None = None,
    loops: MillLoops | None = None,
    scoring: MillScoring | None = None,
    noise_seed: int | None = 5,
    settings: SimulationSettings | None = None,
) -> MillRun:
    """Run the entrance cycle for ``cycles`` handovers and score every cycle.

    Parameters
    ----------
    mill
        The entrance device (:func:`~pgnn_casadi.plant.load_mill`).
    feedforward
        Force-mode feedforward of both cylinders, ``None`` for the PI alone.
    name
        Row name (default ``"PI"`` / ``"PI + <kind>"``).
    cycles
        Number of cycles (handovers) scored; the run lasts long enough for them.
    F_des
        Resultant push on the billet (N).
    rig
        The rig whose effects both cylinders get (default: the realistic preset of the mill's cylinder).
    cycle, loops, scoring
        Sequencer timings, loop gains, score windows (defaults: :class:`MillCycle`, :class:`MillLoops`,
        :class:`MillScoring`).
    noise_seed
        Seed of the sensor noise (``None``: none).
    settings
        Simulation settings (default: the rig's sensor rate, 1 kHz on the realistic rig, 250 Hz on the
        ideal, RK4 step :data:`MILL_MAX_STEP`; no JIT: give ``SimulationSettings(jit=True, max_step=MILL_MAX_STEP)``
        for long runs).

    Raises
    ------
    ConfigurationError
        If fewer than ``cycles`` handovers happen in the simulated time (the sequencer waited: the
        message says for what), or the settings do not fit the stroke.
    """
    cycle, loops, scoring = cycle or MillCycle(), loops or MillLoops(), scoring or MillScoring()
    rig = rig or VirtualRig(mill.cylinder)
    loop = _loop(mill, rig, feedforward, cycle, loops, settings, F_des)
    return _run(loop, name or loop.seq.name, cycles, F_des, scoring, noise_seed)


def _loop(
    mill: MillParameters,
    rig: VirtualRig,
    feedforward: FeedforwardSpec | None,
    cycle: MillCycle,
    loops: MillLoops,
    settings: SimulationSettings | None,
    F_des: float,
) -> _MillLoop:
    settings = rig.settings(settings or SimulationSettings(fs=1.0 / loops.Ts, max_step=MILL_MAX_STEP))
    cycle.check_stroke(mill.cylinder.stroke, mill.push_speed(F_des))
    seq = MillSequencer(A_bar=mill.cylinder.A_bar, feedforward=feedforward, cycle=cycle, loops=loops)
    return _MillLoop(mill, rig, seq, settings)


def _run(
    loop: _MillLoop, name: str, cycles: int, F_des: float, scoring: MillScoring, noise_seed: int | None
) -> MillRun:
    if cycles < 1:
        raise ConfigurationError(f"cycles = {cycles}: give at least one cycle")
    loops = loop.seq.loops
    T = scoring.t_settle + (cycles + 0.6) * _cycle_estimate(loop.mill, loop.seq.cycle, F_des) * 1.1
    n_periods = int(math.ceil(T / loops.Ts))
    m = loop.period
    n = n_periods * m
    fn, build = loop.horizon(n_periods)
    _, _, z0 = loop.initial(F_des)
    R = np.full((2, n_periods), float(F_des))
    W = np.zeros((loop.config.nw, n))
    N = loop.noise(n, noise_seed)
    t0 = time.perf_counter()
    out = evaluate(fn, z0, R, W, loop.rig.p(), N)
    wall = time.perf_counter() - t0
    if loop.chain is not None:
        _, Yt, L, U, _ = (np.array(v) for v in out)
    else:
        Y, L, U, _ = (np.array(v) for v in out)
        Yt = Y - N
    sig = _signals(loop, Yt, L, U, R, m)
    rows, band_ok = _score(sig, L, U, m, cycles, scoring, n_periods * loops.Ts)
    return MillRun(
        name=name,
        seed=noise_seed,
        cycles=rows,
        signals=sig,
        sim_time=n / loop.fs,
        wall_time=wall,
        build_time=build,
        rate_limit=loops.du_max,
        band_ok=band_ok,
    )


def _signals(loop: _MillLoop, Yt: np.ndarray, L: np.ndarray, U: np.ndarray, R: np.ndarray, m: int) -> dict:
    cfg = loop.config
    o = cfg.output_index
    n = Yt.shape[1]
    g1 = (Yt[o("g1")] > 0.5).astype(float)
    g2 = (Yt[o("g2")] > 0.5).astype(float)
    F1, F2 = Yt[o("F")], Yt[o("F2")]
    held = np.repeat(U, m, axis=1)
    li = MILL_LOG_NAMES.index
    return {
        "t_s": np.arange(n) / loop.fs,
        "F1_N": F1,
        "F2_N": F2,
        "F_res_N": g1 * F1 + g2 * F2,
        "F_des_N": np.repeat(R[0], m),
        "vb_mm_s": Yt[o("vb")] * 1e3,
        "u1_cmd_pct": held[0],
        "u2_cmd_pct": held[1],
        "g1": g1,
        "g2": g2,
        "phase": L[li("phase")],
        "lead": L[li("lead")],
        "x1_mm": Yt[o("x")] * 1e3,
        "x2_mm": Yt[o("x2")] * 1e3,
    }


def _score(
    sig: Mapping[str, np.ndarray],
    L: np.ndarray,
    U: np.ndarray,
    m: int,
    n_cycles: int,
    sc: MillScoring,
    T: float,
) -> tuple[tuple[MillCycleScores, ...], bool]:
    t = sig["t_s"]
    dt = float(t[1] - t[0])
    li = MILL_LOG_NAMES.index
    cyc = L[li("cycle")]
    phase = L[li("phase")]
    swaps = np.flatnonzero(np.diff(cyc) > 0.5) + 1
    grips = np.flatnonzero((phase[1:] == Phase.GRIP.value) & (phase[:-1] != Phase.GRIP.value)) + 1
    if swaps.size < n_cycles:
        last = Phase(int(round(phase[-1])))
        raise ConfigurationError(
            f"only {swaps.size} of {n_cycles} handovers in {T:.1f} s simulated; the sequencer was in phase "
            f"{last.name} at the end (PUSH: the returning cylinder did not reach x_start within x_tol/v_tol; "
            f"APPROACH: the speeds did not match within v_tol). Check MillCycle's thresholds and the loop gains"
        )
    e = sig["F_des_N"] - sig["F_res_N"]
    Fres = sig["F_res_N"]
    vb = sig["vb_mm_s"]
    # mode switches, per control period
    Lp = L[:, ::m]
    jumps = np.zeros(U.shape[1])
    jumps_unlim = np.zeros(U.shape[1])
    for j, (sw, us) in enumerate((("switch1", "u_sat1"), ("switch2", "u_sat2"))):
        k = np.flatnonzero(Lp[li(sw)][1:] > 0.5) + 1
        jumps[k] = np.maximum(jumps[k], np.abs(U[j, k] - U[j, k - 1]))
        jumps_unlim[k] = np.maximum(jumps_unlim[k], np.abs(Lp[li(us)][k] - U[j, k - 1]))
    rows = []
    band_ok = True
    n_settle = int(round(sc.t_settle / dt))
    n_post = int(round(sc.t_post / dt))
    for i in range(n_cycles):
        s_i = int(swaps[i])
        prev = int(swaps[i - 1]) if i else 0
        g_i = int(grips[(grips > prev) & (grips < s_i)][-1])
        a_push = max(prev + n_post, n_settle)
        push = slice(a_push, g_i)
        ho = slice(g_i, min(s_i + n_post, t.size))
        ov = np.flatnonzero(phase[g_i:s_i] == Phase.OVERLAP.value) + g_i
        n_sp = int(round(sc.t_speed / dt))
        v_ref = float(np.mean(vb[max(a_push, g_i - n_sp) : g_i]))
        lead = int(round(sig["lead"][g_i])) + 1
        u_lead = sig["u1_cmd_pct"] if lead == 1 else sig["u2_cmd_pct"]
        whole = slice(prev, s_i)
        kp = slice(prev // m, s_i // m)
        err_ho = float(np.max(np.abs(e[ho])))
        band_ok = band_ok and err_ho <= sc.band
        rows.append(
            MillCycleScores(
                cycle=i + 1,
                lead=lead,
                t_grip_s=float(t[g_i]),
                t_swap_s=float(t[s_i]),
                ise_push_kN2s=float(np.sum((e[push] * 1e-3) ** 2) * dt),
                max_error_push_N=float(np.max(np.abs(e[push]))) if g_i > a_push else math.nan,
                ise_handover_kN2s=float(np.sum((e[ho] * 1e-3) ** 2) * dt),
                max_error_handover_N=err_ho,
                ripple_overlap_N=float(np.ptp(Fres[ov])) if ov.size else math.nan,
                F_res_min_handover_N=float(np.min(Fres[ho])),
                F_res_max_handover_N=float(np.max(Fres[ho])),
                v_push_mm_s=v_ref,
                speed_dip_mm_s=v_ref - float(np.min(vb[ho])),
                u_max_pct=float(
                    max(np.max(np.abs(sig["u1_cmd_pct"][whole])), np.max(np.abs(sig["u2_cmd_pct"][whole])))
                ),
                u_mean_push_pct=float(np.mean(np.abs(u_lead[push]))),
                switch_jump_pct=float(np.max(jumps[kp], initial=0.0)),
                switch_jump_unlimited_pct=float(np.max(jumps_unlim[kp], initial=0.0)),
            )
        )
    return tuple(rows), band_ok


def mill_study(
    mill: MillParameters,
    feedforwards: Mapping[str, FeedforwardSpec | None],
    *,
    seeds: Sequence[int | None] = (5, 6, 7, 8, 9),
    cycles: int = 10,
    F_des: float = 5000.0,
    rig: VirtualRig | None = None,
    cycle: MillCycle | None = None,
    loops: MillLoops | None = None,
    scoring: MillScoring | None = None,
    settings: SimulationSettings | None = None,
) -> MillStudy:
    """Every controller (``name -> feedforward``, ``None`` = PI alone) over the sensor-noise ``seeds``.

    The graph of each controller is built once and run for every seed (same cycle, loops, rig).
    """
    if not feedforwards:
        raise ConfigurationError("give at least one controller (e.g. {'PI': None})")
    rig = rig or VirtualRig(mill.cylinder)
    cycle, loops, scoring = cycle or MillCycle(), loops or MillLoops(), scoring or MillScoring()
    runs = {}
    for name, ff in feedforwards.items():
        loop = _loop(mill, rig, ff, cycle, loops, settings, F_des)  # one graph per controller, every seed
        runs[name] = tuple(_run(loop, name, cycles, F_des, scoring, s) for s in seeds)
    return MillStudy(
        runs=runs,
        seeds=tuple(seeds),
        n_cycles=cycles,
        settings={
            "F_des_N": F_des,
            "mill": mill.describe(),
            "rig": rig.describe(),
            "cycle": cycle.describe(),
            "loops": loops.describe(),
            "scoring": dataclasses.asdict(scoring),
        },
    )


def write_mill_table(study: MillStudy, out: str | os.PathLike[str], *, force: bool = True) -> tuple[Path, Path]:
    """Write the per-cycle table ``mill_cycles.csv`` and the summary ``mill_cycle.json`` into ``out``.

    ``out`` must exist (an :class:`~pgnn_casadi.files.OutputDir`'s staging directory, typically).
    """
    out = Path(out)
    if not out.is_dir():
        raise ConfigurationError(f"{out}: output directory does not exist")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(MILL_CYCLE_COLUMNS)
    for name, runs in study.runs.items():
        for r in runs:
            for c in r.cycles:
                d = c.to_dict()
                w.writerow([name, "" if r.seed is None else r.seed] + [_fmt(d[k]) for k in MILL_CYCLE_COLUMNS[2:]])
    p1 = atomic_write_text(out / "mill_cycles.csv", buf.getvalue(), force=force)
    p2 = atomic_write_text(out / "mill_cycle.json", json.dumps(study.summary(), indent=1) + "\n", force=force)
    return p1, p2


def _fmt(v: float | int) -> str:
    if isinstance(v, int):
        return str(v)
    return "" if math.isnan(v) else f"{v:.6g}"
