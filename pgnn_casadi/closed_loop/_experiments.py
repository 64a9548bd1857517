"""The closed-loop experiments of Sec. 3.2 on the virtual rig, the ISE, and two studies beyond the paper.

Every experiment runs the force controller of Fig. 8 (:class:`~pgnn_casadi.closed_loop.ForceController`,
the same PI gains for every feedforward) on cylinder 1 of the two-cylinder rig while cylinder 2
holds a velocity profile; the whole loop (rig RK4 sub-steps, controller, feedforward recurrence)
is one CasADi graph over time (:meth:`Simulator.closed_loop_horizon`, ``mapaccum``).

Experiments (named, frozen, configurable):

* :class:`ConstantForceSpeedSteps` (Sec. 3.2.1, Figs. 19-21): constant 1000 N while cylinder 2
  steps its speed from 0 to 20 mm/s in short stairs that resemble a linear change;
* :class:`RandomForceRamps` (Sec. 3.2.2, Figs. 22-23): randomised force ramps over the operating
  range while cylinder 2 holds 40 mm/s.

Each starts with a settling phase (reference held at its first value, cylinder 2 accelerating to its
first speed) that is excluded from the ISE window; the window is the same for every controller.

ISE (integral of the squared error) over the window::

    ISE = integral (F_ref - F)^2 dt   in kN^2 s

with ``F_ref`` the set-point held over each control period and ``F`` the true actuator force of
cylinder 1 (the simulated force without the sensor noise the controller sees). The paper does not
state its unit; its figures are in kN.

The studies beyond the paper (seeds, out of distribution, Monte Carlo) are in
:mod:`pgnn_casadi.closed_loop` too (private module ``_studies``).

Results are frozen values with ``.to_dict()``; the figures are in :mod:`pgnn_casadi.plots`.

Examples
--------
>>> exp = RandomForceRamps(duration=2.0)
>>> exp.kind, exp.speed
(<ExperimentKind.FORCE_RAMPS: 'force-ramps'>, 0.04)
>>> ise(np.array([1000.0, 1000.0]), np.array([0.0, 2000.0]), dt=0.5)  # (1^2 + 1^2) kN^2 * 0.5 s
1.0
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigurationError
from ..feedforward import FeedforwardSpec
from ..files import atomic_write_text
from ..sim import (
    FORCE_PI_GAINS,
    LoopRun,
    PIGains,
    RigLoop,
    SimulationSettings,
    Trajectory,
    VirtualRig,
    random_ramps,
)
from ._controller import DEFAULT_SPEED_FILTER, LOG_NAMES, ForceController

__all__ = [
    "ISE_UNIT",
    "PAPER_ISE",
    "ConstantForceSpeedSteps",
    "ControllerRun",
    "ExperimentKind",
    "ExperimentProfile",
    "ExperimentResult",
    "RandomForceRamps",
    "default_experiment",
    "ise",
    "ise_by_level",
    "run_experiment",
    "run_slugs",
    "write_experiment",
]

#: Unit of every ISE value of this module.
ISE_UNIT = "kN^2 s"

#: The paper's ISE values (Sec. 3.2; unit not stated).
PAPER_ISE: dict[str, dict[str, float]] = {
    "3.2.1": {"PI": 150.44, "PI + benchmark NN": 134.75},
    "3.2.2": {"PI": 20.3985, "PI + benchmark NN": 3.9848, "PI + PGNN": 3.6953},
}

#: Cylinder 2's acceleration (m/s^2) when its speed set-point ramps.
_ACCEL = 0.5


def ise(F_ref: np.ndarray, F: np.ndarray, *, dt: float) -> float:
    """``sum (F_ref - F)^2 dt`` over the samples, in kN^2 s (forces in N, ``dt`` in s)."""
    e = (np.asarray(F_ref, dtype=float) - np.asarray(F, dtype=float)) * 1e-3
    return float(np.sum(e * e) * dt)


class ExperimentKind(enum.Enum):
    """The two experiments of Sec. 3.2 (values are the CLI names)."""

    CONSTANT_FORCE = "constant-force"  #: Sec. 3.2.1
    FORCE_RAMPS = "force-ramps"  #: Sec. 3.2.2

    @classmethod
    def parse(cls, text: str) -> ExperimentKind:
        """From a CLI name (``constant-force``, ``force-ramps``) or a section (``3.2.1``, ``3.2.2``)."""
        aliases = {"3.2.1": cls.CONSTANT_FORCE, "3.2.2": cls.FORCE_RAMPS}
        if text in aliases:
            return aliases[text]
        try:
            return cls(text)
        except ValueError:
            raise ConfigurationError(
                f"unknown experiment {text!r}; choose one of constant-force (3.2.1), force-ramps (3.2.2)"
            ) from None


@dataclasses.dataclass(frozen=True, eq=False)
class ExperimentProfile:
    """The signals of one experiment on a sample grid (what the simulation consumes).

    Attributes
    ----------
    fs, period
        Sampling rate (Hz) and control period (samples).
    F_ref
        Force set-point per control period (N), ``n_periods + 1`` values (the last one is the
        look-ahead of the last period).
    v_ref
        Cylinder 2's velocity set-point per sample (m/s).
    x0
        Cylinder 1's initial position (m from mid-stroke).
    window
        ``(first, end)`` sample indices of the ISE window.
    """

    fs: float
    period: int
    F_ref: np.ndarray
    v_ref: np.ndarray
    x0: float
    window: tuple[int, int]

    @property
    def n_periods(self) -> int:
        """Number of control periods."""
        return self.F_ref.size - 1

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.n_periods * self.period

    def reference(self) -> np.ndarray:
        """``(n_periods, 2)`` reference rows ``[F_ref[k], F_ref[k+1]]``."""
        return np.column_stack([self.F_ref[:-1], self.F_ref[1:]])

    def F_ref_samples(self) -> np.ndarray:
        """The set-point per sample (held over each control period)."""
        return np.repeat(self.F_ref[:-1], self.period)


def _check_travel(params_stroke: float, margin: float, v_ref: np.ndarray, fs: float, what: str) -> float:
    x_limit = 0.5 * params_stroke - margin
    travel = float(np.sum(v_ref) / fs)
    if travel > 2 * x_limit:
        raise ConfigurationError(
            f"{what}: cylinder 2 would travel {travel * 1e3:.0f} mm, more than the {2 * x_limit * 1e3:.0f} "
            f"mm available between the stroke margins; shorten the duration or lower the speed"
        )
    return -x_limit


def _periods(duration: float, fs: float, period: int) -> int:
    return int(round(duration * fs / period))


@dataclasses.dataclass(frozen=True, kw_only=True)
class ConstantForceSpeedSteps:
    """Sec. 3.2.1: constant force while cylinder 2 steps its speed from 0 up to ``speed_max``.

    Attributes
    ----------
    force
        Force set-point (N); the paper's 1000 N.
    speed_max, n_steps
        Final speed (m/s) and number of equal speed steps (the paper: 0 to 20 mm/s, a stair that
        "resembles a linear change").
    step_time
        Duration of each speed level (s).
    hold_end
        Extra time at ``speed_max`` (s), inside the ISE window.
    settle
        Time at rest before the first step (s), outside the ISE window.
    stroke_margin
        Distance (m) from the retracted end stop where cylinder 1 starts.
    """

    force: float = 1000.0
    speed_max: float = 0.020
    n_steps: int = 10
    step_time: float = 0.6
    hold_end: float = 1.0
    settle: float = 1.5
    stroke_margin: float = 0.008

    kind = ExperimentKind.CONSTANT_FORCE
    section = "3.2.1"

    def __post_init__(self) -> None:
        if self.n_steps < 1 or not (self.step_time > 0 and self.settle >= 0 and self.hold_end >= 0):
            raise ConfigurationError("n_steps >= 1, step_time > 0, settle >= 0 and hold_end >= 0 needed")
        if not self.speed_max >= 0:
            raise ConfigurationError(f"speed_max must not be negative, got {self.speed_max}")

    @property
    def duration(self) -> float:
        """Length of the ISE window (s)."""
        return self.n_steps * self.step_time + self.hold_end

    def profile(self, stroke: float, *, fs: float, period: int) -> ExperimentProfile:
        """Signals on the sample grid (``stroke`` of the cylinder in m)."""
        n_settle = _periods(self.settle, fs, period) * period
        n_win = _periods(self.duration, fs, period) * period
        t = np.arange(n_win) / fs
        level = np.minimum(np.floor(t / self.step_time) + 1, self.n_steps)
        v_ref = np.concatenate([np.zeros(n_settle), level * self.speed_max / self.n_steps])
        x0 = _check_travel(stroke, self.stroke_margin, v_ref, fs, "constant-force experiment")
        n_periods = (n_settle + n_win) // period
        F_ref = np.full(n_periods + 1, float(self.force))
        return ExperimentProfile(fs, period, F_ref, v_ref, x0, (n_settle, n_settle + n_win))

    def title(self) -> str:
        """One line for reports, from the experiment's own settings."""
        return f"constant {self.force:g} N, speed 0 -> {self.speed_max * 1e3:g} mm/s"

    def levels(self) -> tuple[tuple[float, float, float], ...]:
        """``(speed, t_start, t_end)`` of each speed level (m/s; s from the start of the ISE window).

        The last level holds on for ``hold_end``.

        Examples
        --------
        >>> ConstantForceSpeedSteps(n_steps=2, step_time=0.5, hold_end=1.0).levels()
        ((0.01, 0.0, 0.5), (0.02, 0.5, 2.0))
        """
        v = self.speed_max / self.n_steps
        out = [((j + 1) * v, j * self.step_time, (j + 1) * self.step_time) for j in range(self.n_steps)]
        last = out[-1]
        out[-1] = (last[0], last[1], last[2] + self.hold_end)
        return tuple((round(s, 12), a, b) for s, a, b in out)

    def describe(self) -> dict[str, Any]:
        """Parameters as a JSON-ready dict."""
        return {"experiment": self.kind.value, "section": self.section, **dataclasses.asdict(self)}


@dataclasses.dataclass(frozen=True, kw_only=True)
class RandomForceRamps:
    """Sec. 3.2.2: randomised force ramps while cylinder 2 holds a constant speed.

    Attributes
    ----------
    speed
        Cylinder 2's speed (m/s); the paper's 40 mm/s.
    force_range
        Range (N) of the ramp levels (the operating range; the PGNN data set's 1000..5000 N).
    duration
        Length of the ISE window (s).
    settle
        Time before the window (s): cylinder 2 accelerates, the reference holds its first level.
    seed
        Seed of the ramps (different from the training data's seed).
    ramp_time, hold_time
        Ranges (s) of the ramp and hold durations (as in the training protocol).
    stroke_margin
        Distance (m) from the retracted end stop where cylinder 1 starts.
    """

    speed: float = 0.040
    force_range: tuple[float, float] = (1000.0, 5000.0)
    duration: float = 6.0
    settle: float = 1.0
    seed: int = 11
    ramp_time: tuple[float, float] = (0.5, 1.5)
    hold_time: tuple[float, float] = (0.2, 0.8)
    stroke_margin: float = 0.008

    kind = ExperimentKind.FORCE_RAMPS
    section = "3.2.2"

    def __post_init__(self) -> None:
        lo, hi = self.force_range
        if not 0 <= lo < hi:
            raise ConfigurationError(f"force_range must satisfy 0 <= lo < hi, got {self.force_range}")
        if not (self.duration > 0 and self.settle >= 0 and self.speed > 0):
            raise ConfigurationError("duration and speed must be positive and settle >= 0")

    def profile(self, stroke: float, *, fs: float, period: int) -> ExperimentProfile:
        """Signals on the sample grid (``stroke`` of the cylinder in m)."""
        fc = fs / period
        n_settle = _periods(self.settle, fs, period)
        n_win = _periods(self.duration, fs, period)
        lo, hi = self.force_range
        ramps = random_ramps(
            (n_win + 1) / fc,
            fs=fc,
            low=lo,
            high=hi,
            seed=self.seed,
            start=0.5 * (lo + hi),
            ramp_time=self.ramp_time,
            hold_time=self.hold_time,
        )
        F_ref = np.concatenate([np.full(n_settle, ramps[0]), ramps])
        n = (n_settle + n_win) * period
        v_ref = np.minimum(np.arange(n) / fs * _ACCEL, self.speed)
        x0 = _check_travel(stroke, self.stroke_margin, v_ref, fs, "force-ramps experiment")
        return ExperimentProfile(fs, period, F_ref[: n_settle + n_win + 1], v_ref, x0, (n_settle * period, n))

    def title(self) -> str:
        """One line for reports, from the experiment's own settings."""
        return f"random force ramps at {self.speed * 1e3:g} mm/s"

    def describe(self) -> dict[str, Any]:
        """Parameters as a JSON-ready dict."""
        d = dataclasses.asdict(self)
        d["force_range"] = list(self.force_range)
        d["ramp_time"], d["hold_time"] = list(self.ramp_time), list(self.hold_time)
        return {"experiment": self.kind.value, "section": self.section, **d}


Experiment = ConstantForceSpeedSteps | RandomForceRamps


def ise_by_level(result: ExperimentResult, experiment: ConstantForceSpeedSteps) -> dict[str, dict[str, float]]:
    """ISE (kN^2 s) of every controller per speed level of experiment 3.2.1, keyed by the speed in mm/s.

    Each level's integral uses the same samples and set-point as the headline ISE; the levels add up
    to it.
    """
    out: dict[str, dict[str, float]] = {}
    for speed, t0, t1 in experiment.levels():
        key = f"{speed * 1e3:g}"
        out[key] = {}
        for run in result.runs:
            tr = run.trajectory
            fs = 1.0 / float(np.median(np.diff(tr.t)))
            a = int(round((run.window[0] + t0) * fs))
            b = min(int(round((run.window[0] + t1) * fs)), int(round(run.window[1] * fs)))
            out[key][run.name] = ise(tr["F_ref_N"][a:b], tr["F_true_N"][a:b], dt=1.0 / fs)
    return out


def default_experiment(kind: ExperimentKind) -> Experiment:
    """The experiment of a kind with the default (paper) settings."""
    return ConstantForceSpeedSteps() if kind is ExperimentKind.CONSTANT_FORCE else RandomForceRamps()


# ----------------------------------------------------------------------------- running
@dataclasses.dataclass(frozen=True, eq=False)
class ControllerRun:
    """One controller on one experiment.

    Attributes
    ----------
    name
        Row name (``"PI"``, ``"PI + PGNN"``, ...).
    feedforward
        The feedforward's kind value, or ``"none"``.
    trajectory
        The log (sensor channels as the controller saw them, ``F_ref_N``, ``u_ff_pct``,
        ``u_fb_pct``, ``pL_ref_bar``, ``u_phy_pct``, ``u_nn_pct`` and ``F_true_N``, the force without
        sensor noise).
    ise
        ISE over the window (kN^2 s).
    window
        ``(t_start, t_end)`` of the ISE window (s).
    max_abs_error, rms_error
        Largest and RMS ``|F_ref - F_true|`` over the window (N).
    u_ff_max
        Largest ``|u_ff|`` over the window (%), 0 for the PI alone.
    recursion_slope
        Recurrent feedforwards: largest ``|du_ff[k]/du_ff[k-1]|`` (exact AD derivative) along the
        run's own regressor rows in the window (below 1: the recursion contracts where the loop
        actually ran); NaN otherwise.
    """

    name: str
    feedforward: str
    trajectory: Trajectory
    ise: float
    window: tuple[float, float]
    max_abs_error: float
    rms_error: float
    u_ff_max: float
    recursion_slope: float = math.nan

    def to_dict(self) -> dict[str, Any]:
        """Scalars as a JSON-ready dict (no trajectory)."""
        return {
            "name": self.name,
            "feedforward": self.feedforward,
            "ise": self.ise,
            "ise_unit": ISE_UNIT,
            "window_s": list(self.window),
            "max_abs_error_N": self.max_abs_error,
            "rms_error_N": self.rms_error,
            "u_ff_max_pct": self.u_ff_max,
            "recursion_slope": None if math.isnan(self.recursion_slope) else self.recursion_slope,
        }


@dataclasses.dataclass(frozen=True, eq=False)
class ExperimentResult:
    """All controllers of one experiment.

    Attributes
    ----------
    experiment
        The experiment settings (``describe()`` dict).
    rig
        One-line description of the virtual rig.
    runs
        One :class:`ControllerRun` per controller, in the order given.
    gains
        The PI gains (the same for every run).
    speed_filter
        Time constant (s) of the low-pass on the speed fed to the benchmark NN.
    """

    experiment: dict[str, Any]
    rig: str
    runs: tuple[ControllerRun, ...]
    gains: PIGains
    speed_filter: float = DEFAULT_SPEED_FILTER

    @property
    def ise(self) -> dict[str, float]:
        """``name -> ISE`` (kN^2 s)."""
        return {r.name: r.ise for r in self.runs}

    def run(self, name: str) -> ControllerRun:
        """The run of a controller by name."""
        for r in self.runs:
            if r.name == name:
                return r
        raise KeyError(f"no controller {name!r}; controllers: {', '.join(r.name for r in self.runs)}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (ISE per controller, ratios to the PI, the paper's values)."""
        d: dict[str, Any] = {
            "experiment": self.experiment,
            "rig": self.rig,
            "ise_unit": ISE_UNIT,
            "ise_definition": "integral over the window of (F_ref - F)^2 dt, F = true actuator force",
            "pi_gains": dataclasses.asdict(self.gains),
            "benchmark_speed_filter_s": self.speed_filter,
            "ise": self.ise,
            "runs": [r.to_dict() for r in self.runs],
        }
        if "PI" in self.ise and self.ise["PI"] > 0:
            d["ise_ratio_to_pi"] = {k: v / self.ise["PI"] for k, v in self.ise.items()}
        paper = PAPER_ISE.get(str(self.experiment.get("section")))
        if paper:
            d["paper_ise"] = paper
            d["paper_ise_ratio_to_pi"] = {k: v / paper["PI"] for k, v in paper.items()}
        return d


def _initial_state(rig: VirtualRig, x0: float, F0: float) -> np.ndarray:
    """Rig at rest at ``x0`` with chamber pressures that produce ``F0`` on both cylinders."""
    ps = rig.params
    pB = 10e5
    pA = min(max((F0 + pB * ps.A_B) / ps.A_A, ps.p_T), ps.p_S)
    return rig.configuration().state(x=x0, pA=pA, pB=pB, pA2=pA, pB2=pB)


class Runner:
    """Builds the rig's loop once per controller and runs it on profiles (the engine of experiments and
    studies; not part of the public API)."""

    def __init__(
        self, rig: VirtualRig, settings: SimulationSettings, gains: PIGains, speed_filter: float = DEFAULT_SPEED_FILTER
    ) -> None:
        self.rig = rig
        self.speed_filter = speed_filter
        self.cfg = rig.configuration()
        self.settings = settings
        self.gains = gains
        self.fs = settings.fs
        self.period = round(gains.Ts * settings.fs)
        self._loops: dict[int, tuple[FeedforwardSpec | None, ForceController, RigLoop]] = {}

    def controller(self, ff: FeedforwardSpec | None) -> tuple[ForceController, RigLoop]:
        """The controller of a feedforward and its loop on the rig (cached per spec: one graph each)."""
        key = id(ff)
        if key not in self._loops:
            fc = ForceController(
                A_bar=self.rig.params.A_bar, feedforward=ff, gains=self.gains, speed_filter=self.speed_filter
            )
            self._loops[key] = (ff, fc, self.rig.loop(fc.controller(fs=self.fs), self.settings))
        _, fc, loop = self._loops[key]
        return fc, loop

    def start(self, ff: FeedforwardSpec | None, prof: ExperimentProfile) -> tuple[np.ndarray, np.ndarray]:
        """Plant and controller state at the start of a profile."""
        fc, _ = self.controller(ff)
        return _initial_state(self.rig, prof.x0, float(prof.F_ref[0])), fc.initial_state(float(prof.F_ref[0]))

    def arrays(self, prof: ExperimentProfile) -> tuple[np.ndarray, np.ndarray]:
        """Reference per control period and exogenous inputs per sample."""
        W = np.zeros((self.cfg.nw, prof.n))
        W[self.cfg.input_index("v_ref")] = prof.v_ref[: prof.n]
        return prof.reference().T, W

    def run(
        self,
        name: str,
        ff: FeedforwardSpec | None,
        prof: ExperimentProfile,
        noise_seed: int | None,
        p: np.ndarray | None = None,
        metadata: Mapping[str, str] | None = None,
    ) -> ControllerRun:
        _, loop = self.controller(ff)
        R, W = self.arrays(prof)
        x0, c0 = self.start(ff, prof)
        res = loop.run(R, W, x0=x0, c0=c0, p=p, noise_seed=noise_seed)
        return _make_run(name, ff, loop, prof, res, metadata or {})


def _make_run(
    name: str,
    ff: FeedforwardSpec | None,
    loop: RigLoop,
    prof: ExperimentProfile,
    res: LoopRun,
    metadata: Mapping[str, str],
) -> ControllerRun:
    cfg = loop.config
    L = res.L
    t = np.arange(prof.n) / prof.fs
    chans = loop.trajectory_channels(res)
    F_true = res.Y_true[cfg.output_index("F")]
    F_ref = prof.F_ref_samples()
    for i, nm in enumerate(LOG_NAMES[:3]):
        chans[nm] = L[i]
    chans["F_ref"] = F_ref
    tr = Trajectory.from_si(t, chans, {"controller": name, **metadata})
    tr = tr.with_columns(u_phy_pct=L[3], u_nn_pct=L[4], F_true_N=F_true)
    a, b = prof.window
    err = F_ref[a:b] - F_true[a:b]
    slope = math.nan
    if ff is not None and ff.recurrent:
        m = prof.period
        pL = prof.F_ref / cfg.params.A_bar
        u_ff = L[0, ::m]
        k = np.arange(max(2, a // m), b // m)
        k = k[k + 1 < pL.size]
        if k.size:
            X = np.column_stack([pL[k + 1], pL[k], pL[k - 1], pL[k - 2], u_ff[k - 1]])
            slope = ff.contraction_sampled(X)
    return ControllerRun(
        name=name,
        feedforward="none" if ff is None else ff.kind.value,
        trajectory=tr,
        ise=ise(F_ref[a:b], F_true[a:b], dt=1.0 / prof.fs),
        window=(a / prof.fs, b / prof.fs),
        max_abs_error=float(np.max(np.abs(err))),
        rms_error=float(np.sqrt(np.mean(err**2))),
        u_ff_max=float(np.max(np.abs(L[0, a:b]))),
        recursion_slope=slope,
    )


def default_settings(settings: SimulationSettings | None, gains: PIGains, rig: VirtualRig) -> SimulationSettings:
    """Default: one sample per control period (250 Hz for Ts = 4 ms), or the rig's sensor rate (the
    realistic rig: 1 kHz), default RK4 step."""
    return rig.settings(settings or SimulationSettings(fs=1.0 / gains.Ts))


def run_experiment(
    experiment: Experiment,
    feedforwards: Mapping[str, FeedforwardSpec | None],
    rig: VirtualRig,
    *,
    gains: PIGains = FORCE_PI_GAINS,
    settings: SimulationSettings | None = None,
    noise_seed: int | None = 5,
    speed_filter: float = DEFAULT_SPEED_FILTER,
) -> ExperimentResult:
    """Run every controller (``name -> feedforward spec``, ``None`` = PI alone) on one experiment.

    Parameters
    ----------
    experiment
        :class:`ConstantForceSpeedSteps` or :class:`RandomForceRamps`.
    feedforwards
        Row name -> feedforward (``None`` for the PI alone), e.g. ``{"PI": None, "PI + PGNN": spec}``.
    rig
        The true plant (use the same :class:`~pgnn_casadi.sim.VirtualRig` as for training).
    gains
        PI gains, the same for every row.
    settings
        Simulation settings (default: 250 Hz logging, i.e. one sample per 4 ms control period,
        the default RK4 step, no JIT).
    noise_seed
        Seed of the sensor noise (the same realisation for every controller); ``None`` for none.
    speed_filter
        Time constant (s) of the low-pass on the speed fed to the benchmark NN
        (:class:`~pgnn_casadi.closed_loop.ForceController`); 0 for the raw sample.
    """
    if not feedforwards:
        raise ConfigurationError("give at least one controller (e.g. {'PI': None})")
    runner = Runner(rig, default_settings(settings, gains, rig), gains, speed_filter)
    prof = experiment.profile(rig.params.stroke, fs=runner.fs, period=runner.period)
    md = {"experiment": experiment.kind.value, "rig": rig.describe()}
    runs = tuple(runner.run(name, ff, prof, noise_seed, metadata=md) for name, ff in feedforwards.items())
    return ExperimentResult(experiment.describe(), rig.describe(), runs, gains, speed_filter)


def slug(name: str) -> str:
    """``"PI + benchmark NN"`` -> ``"pi_benchmark_nn"``."""
    return "_".join("".join(ch if ch.isalnum() else " " for ch in name.lower()).split())


def run_slugs(result: ExperimentResult) -> dict[str, str]:
    """File-name stem per controller row, unique within the result (``_2``, ``_3`` on a clash).

    Examples
    --------
    >>> [slug(n) for n in ("PI + PGNN (a b)", "PI + PGNN (a-b)")]
    ['pi_pgnn_a_b', 'pi_pgnn_a_b']
    """
    out: dict[str, str] = {}
    used: set[str] = set()
    for run in result.runs:
        base = stem = slug(run.name)
        i = 2
        while stem in used:
            stem, i = f"{base}_{i}", i + 1
        used.add(stem)
        out[run.name] = stem
    return out


def write_experiment(result: ExperimentResult, out: str | os.PathLike[str], *, prefix: str = "") -> tuple[Path, ...]:
    """Write one log per controller (``<prefix><controller>.csv``) and ``<prefix>ise.json`` into ``out``.

    ``out`` must exist; files are written atomically and replace earlier ones of the same name
    (callers building a fresh results directory write into a temporary one and rename it).
    """
    out = Path(out)
    if not out.is_dir():
        raise ConfigurationError(f"{out}: output directory does not exist")
    slugs = run_slugs(result)
    paths = [run.trajectory.write(out / f"{prefix}{slugs[run.name]}.csv", force=True) for run in result.runs]
    paths.append(atomic_write_text(out / f"{prefix}ise.json", json.dumps(result.to_dict(), indent=1), force=True))
    return tuple(paths)
