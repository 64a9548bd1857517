"""The identification job: a TOML file naming the parameters to fit and the experiment logs.

This module only reads and validates; nothing here touches CasADi. Every problem with a job is
reported before any fitting starts (and before anything is written), with the file, the key and
the fix in the message. The layout is documented in :func:`load_job` (and in the manual,
``docs/formats/identification-job.md``).

Examples
--------
>>> LogKind("prescribed_motion")
<LogKind.PRESCRIBED_MOTION: 'prescribed_motion'>
>>> channel_kind("pA_bar")
'pressure'
"""

from __future__ import annotations

import dataclasses
import enum
import math
import os
import tomllib
import types
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigurationError, IdentificationError, InputFileError, PgnnError
from ..files import read_user_text
from ..plant import (
    MODEL_PARAMETERS,
    PARAMETER_KINDS,
    ParameterSet,
    SpoolDynamics,
    ValveCharacteristic,
    load_parameters,
    parameter_units,
    parse_quantity,
)
from ..sim import Trajectory, channel_for, read_log

__all__ = [
    "DEFAULT_FIT_OPTIONS",
    "LoggedExperiment",
    "LogKind",
    "FitOptions",
    "IdentificationJob",
    "Shooting",
    "Windows",
    "channel_kind",
    "load_job",
    "make_experiment",
    "model_parameter_kind",
    "model_parameter_units",
    "physical_bounds",
]


class LogKind(enum.Enum):
    """What an experiment log is: which configuration of the model reproduces it.

    ``FREE``: the free cylinder (inputs ``u`` and ``F_ext``, 0 unless logged), Sec. 2.1.1.
    ``PRESCRIBED_MOTION``: the logged (or given constant) ``x`` and ``v`` drive the chamber
    volumes and only the pressures are simulated, e.g. a blocked-piston pressure test.
    ``PROCESS``: the cylinder pushing the cast material (Eqs. 11-13), for ``F_yield`` and
    ``tau_ext``.
    """

    FREE = "free"
    PRESCRIBED_MOTION = "prescribed_motion"
    PROCESS = "process"


class Shooting(enum.Enum):
    """How the trajectory enters the least-squares problem.

    ``SINGLE``: simulate each experiment from its initial state (few unknowns; the default).
    ``MULTIPLE``: split it into intervals whose initial states are unknowns too, tied by
    continuity constraints (robust for long or poorly damped experiments).
    """

    SINGLE = "single"
    MULTIPLE = "multiple"


class Windows(enum.Enum):
    """Whether a free experiment is cut into windows at its rests (see the identification guide).

    ``AUTO``: a free experiment whose logged piston stops and starts again is cut at every rest
    after a motion; each later window starts from the logged position at rest (``v = 0``) with
    its chamber pressures estimated (no continuity constraints). Logs without such a rest (a
    single step from rest) stay one window. ``NONE``: never cut.
    """

    AUTO = "auto"
    NONE = "none"


#: Fewest samples an experiment log may have (a fit of a handful of samples means nothing).
MIN_SAMPLES = 20
#: Largest sample spacing (s) of a log: a hydraulic transient needs at least 50 Hz.
MAX_SAMPLE_SPACING = 0.02


def check_sampling(t: np.ndarray, where: str) -> None:
    """Refuse logs too short or too coarsely sampled to identify anything (e.g. ``t_s`` in ms).

    Examples
    --------
    >>> check_sampling(np.arange(100) * 1e-3, "log")
    >>> check_sampling(np.arange(100) * 1.0, "log")
    Traceback (most recent call last):
    ...
    pgnn_casadi.errors.IdentificationError: log: the sample spacing is 1 s (1 Hz); ...
    """
    t = np.asarray(t, dtype=float)
    if t.size < MIN_SAMPLES:
        raise IdentificationError(
            f"{where}: only {t.size} samples; an identification needs at least {MIN_SAMPLES} per "
            f"experiment (better: the whole transient, e.g. 1 s at 1 kHz for a valve step)"
        )
    dt = float(np.median(np.diff(t)))
    if dt > MAX_SAMPLE_SPACING:
        hint = (
            "; the t_s column looks like milliseconds: t_s must be in seconds (divide it by 1000)"
            if 0.5 <= dt <= 20 and float(t[-1] - t[0]) >= 10
            else "; log at 100 Hz or more (1 kHz for valve steps)"
        )
        raise IdentificationError(
            f"{where}: the sample spacing is {dt:g} s ({1 / dt:.3g} Hz); a hydraulic transient needs at least "
            f"{1 / MAX_SAMPLE_SPACING:g} Hz{hint}"
        )


#: Magnitudes no hydraulic log reaches (log units): a sample beyond is a recording error.
PLAUSIBLE_LOG: dict[str, float] = {
    "u_pct": 1e3,
    "x_mm": 1e5,
    "v_mm_s": 1e6,
    "pA_bar": 1e4,
    "pB_bar": 1e4,
    "F_ext_N": 1e9,
    "F_N": 1e9,
}


def check_magnitudes(log: Trajectory, where: str) -> None:
    """Refuse samples beyond any physical range, naming the sample and column.

    Examples
    --------
    >>> tr = Trajectory.from_si(np.arange(3) * 1e-3, {"u": np.array([0.0, 1e300, 0.0])})
    >>> check_magnitudes(tr, "log a.csv")
    Traceback (most recent call last):
    ...
    pgnn_casadi.errors.IdentificationError: log a.csv, sample 2 (t = 0.001 s), column u_pct: 1e+300 ...
    """
    for c, limit in PLAUSIBLE_LOG.items():
        if c in log:
            col = log[c]
            k = _first_beyond(col, limit)
            if k is not None:
                raise IdentificationError(
                    f"{_at_sample(log, where, k)}, column {c}: {float(col[k]):g} is beyond any "
                    f"physical range (|{c}| <= {limit:g}); remove or interpolate the bad sample, or check the unit"
                )


def _first_beyond(y: np.ndarray, limit: float) -> int | None:
    """Index of the first sample with ``|y| > limit`` (``None`` if there is none)."""
    big = np.nonzero(np.abs(np.asarray(y)) > limit)[0]
    return int(big[0]) if big.size else None


def _at_sample(log: Trajectory, where: str, k: int) -> str:
    """``where`` with sample ``k``'s number (from 1) and time, for an error that names the row."""
    return f"{where}, sample {k + 1} (t = {log.t[k]:g} s)"


#: Largest factor by which a logged velocity may differ from the slope of the logged position
#: (a velocity sensor's gain error, a filter's lag): beyond it a column is in the wrong unit.
VELOCITY_SLOPE_FACTOR = 3.0


def check_velocity_against_position(log: Trajectory, where: str) -> None:
    """Refuse a log whose velocity disagrees with the slope of its position (a unit or sign error).

    The least-squares factor ``k`` of ``d x_mm / dt ~ k v_mm_s`` over the whole log (both in their
    log units; the position smoothed over 5 ms against encoder steps) is 1 for a consistent log. A
    velocity in m/s gives ``k`` = 1000, a position in m gives 0.001, a sign convention that differs
    gives -1. Checked only where the piston moves by more than 1 mm by either column (the position's
    span, or that of the velocity's integral), so a clamped piston's log with a noisy velocity
    sensor is not checked.

    Examples
    --------
    >>> t = np.arange(2000) * 1e-3
    >>> x = 0.05 * np.sin(3.0 * t)  # m
    >>> check_velocity_against_position(Trajectory.from_si(t, {"x": x, "v": 0.15 * np.cos(3.0 * t)}), "log")
    >>> check_velocity_against_position(Trajectory.from_si(t, {"x": x, "v": 1.5e-4 * np.cos(3.0 * t)}), "log a.csv")
    Traceback (most recent call last):
    ...
    pgnn_casadi.errors.IdentificationError: log a.csv: the velocity column v_mm_s is 0.001 times the slope ...
    """
    if "x_mm" not in log or "v_mm_s" not in log or len(log) < MIN_SAMPLES:
        return
    x = np.asarray(log["x_mm"], dtype=float)
    v = np.asarray(log["v_mm_s"], dtype=float)
    t = np.asarray(log.t, dtype=float)
    dt = float(np.median(np.diff(t)))
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
        return
    # the span of the position the velocity column integrates to (mm): sensor noise on a clamped
    # piston's velocity integrates to a random walk of hundredths of a millimetre
    travel_v = float(np.ptp(np.cumsum(v))) * dt
    if max(float(np.ptp(x)), travel_v) <= 1.0:
        return
    n = max(1, int(round(0.005 / dt))) if dt > 0 else 1
    xs = np.convolve(x, np.ones(n) / n, mode="same") if n > 1 else x
    keep = slice(n, len(x) - n) if len(x) > 2 * n + 2 else slice(None)
    slope = np.gradient(xs, t)[keep]
    vv = v[keep]
    den = float(vv @ vv)
    if den <= 0.0:
        raise IdentificationError(
            f"{where}: the position x_mm moves by {float(np.ptp(x)):.4g} mm but the velocity column v_mm_s is "
            f"zero throughout; check the v_mm_s column (mm/s) or leave it out of the log"
        )
    k = float(slope @ vv) / den
    if 1.0 / VELOCITY_SLOPE_FACTOR <= k <= VELOCITY_SLOPE_FACTOR:
        return
    if k < 0:
        raise IdentificationError(
            f"{where}: the velocity column v_mm_s has the opposite sign of the slope of x_mm (factor {k:.3g}); "
            f"v must be the time derivative of x (positive when x grows): flip the sign of one of them"
        )
    if k == 0.0:
        raise IdentificationError(
            f"{where}: the velocity column v_mm_s integrates to a travel of {travel_v:.4g} mm, but the position "
            f"x_mm does not move; check the x_mm column (mm)"
        )
    ratio = 1.0 / k
    hint = (
        "; a velocity in m/s is 1000 times too small: multiply v by 1000"
        if 300.0 <= k <= 3000.0
        else "; a position in m is 1000 times too small: multiply x by 1000"
        if 1.0 / 3000.0 <= k <= 1.0 / 300.0
        else ""
    )
    raise IdentificationError(
        f"{where}: the velocity column v_mm_s is {ratio:.3g} times the slope of the position x_mm "
        f"(it should be 1): one of the two is in the wrong unit (x_mm in mm, v_mm_s in mm/s){hint}"
    )


def check_within_stroke(log: Trajectory, stroke: float, where: str) -> None:
    """Refuse a logged position beyond the stroke's ends (x is measured from the stroke midpoint).

    A margin of 1 % of the stroke (at least 1 mm) allows for the end stops' give and the sensor's
    noise; beyond it the position is measured from another origin, e.g. the retracted end.

    Examples
    --------
    >>> t = np.arange(100) * 1e-3
    >>> check_within_stroke(Trajectory.from_si(t, {"x": np.linspace(-0.16, 0.16, 100)}), 0.34, "log")
    >>> check_within_stroke(Trajectory.from_si(t, {"x": np.linspace(0.0, 0.3, 100)}), 0.34, "log a.csv")
    Traceback (most recent call last):
    ...
    pgnn_casadi.errors.IdentificationError: log a.csv, sample 59 (t = 0.058 s): x_mm = 175.8 mm lies beyond ...
    """
    if "x_mm" not in log or not stroke > 0:
        return
    x = np.asarray(log.si("x"), dtype=float)
    limit = 0.5 * stroke + max(0.01 * stroke, 1e-3)
    k = _first_beyond(x, limit)
    if k is not None:
        raise IdentificationError(
            f"{_at_sample(log, where, k)}: x_mm = {x[k] * 1e3:.4g} mm lies beyond the stroke's "
            f"end (|x| <= {0.5 * stroke * 1e3:g} mm for a stroke of {stroke * 1e3:g} mm): x_mm is measured from "
            f"the stroke midpoint; if the sensor reads from the retracted end, subtract {0.5 * stroke * 1e3:g} mm "
            f"(or set stroke in the parameter file if the cylinder's is another)"
        )


#: Physical kind of every channel that can be fitted or given as a noise level.
_CHANNEL_KINDS: dict[str, str] = {
    "x": "length",
    "v": "velocity",
    "pA": "pressure",
    "pB": "pressure",
    "F": "force",
    "F_ext": "force",
    "F_p": "force",
    "u": "percent",
}

#: Physical kind of the states that ``initial_state`` may set.
_STATE_KINDS: dict[str, str] = {
    "x": "length",
    "v": "velocity",
    "pA": "pressure",
    "pB": "pressure",
    "F_lag": "force",
    "u_spool": "percent",
}

#: Inputs a job may replace by a constant, per experiment kind (SI name -> kind).
_CONSTANT_INPUTS: dict[LogKind, dict[str, str]] = {
    LogKind.FREE: {"F_ext": "force"},
    LogKind.PRESCRIBED_MOTION: {"x": "length", "v": "velocity"},
    LogKind.PROCESS: {},
}

#: Output channels (SI names) that may be fitted, per kind (inputs cannot be fitted).
FITTABLE: dict[LogKind, tuple[str, ...]] = {
    LogKind.FREE: ("x", "v", "pA", "pB", "F"),
    LogKind.PRESCRIBED_MOTION: ("pA", "pB", "F"),
    LogKind.PROCESS: ("x", "v", "pA", "pB", "F", "F_ext", "F_p"),
}

#: State channels (SI names) fitted by default when present in the log.
_DEFAULT_FIT: dict[LogKind, tuple[str, ...]] = {
    LogKind.FREE: ("x", "v", "pA", "pB"),
    LogKind.PRESCRIBED_MOTION: ("pA", "pB"),
    LogKind.PROCESS: ("x", "v", "pA", "pB"),
}

_STATES: dict[LogKind, tuple[str, ...]] = {
    LogKind.FREE: ("x", "v", "pA", "pB"),
    LogKind.PRESCRIBED_MOTION: ("pA", "pB"),
    LogKind.PROCESS: ("x", "v", "pA", "pB", "F_lag"),
}

_TOP_KEYS = ("params", "valve", "free", "initial", "bounds", "noise", "spool", "solver", "simulation", "experiment")
_EXPERIMENT_KEYS = (
    "file",
    "name",
    "kind",
    "fit",
    "noise",
    "inputs",
    "initial_state",
    "x0",
    "shooting",
    "interval",
    "windows",
)
_SOLVER_KEYS = (
    "max_iter",
    "tolerance",
    "shooting",
    "interval",
    "jit",
    "windows",
    "prefit",
    "timing_noise",
    "threads",
    "table_check",
)
_SIMULATION_KEYS = ("max_step",)


def channel_kind(column: str) -> str:
    """Physical kind (see :data:`pgnn_casadi.plant.DIMENSIONS`) of a log column or SI channel.

    Examples
    --------
    >>> channel_kind("v_mm_s"), channel_kind("F_ext")
    ('velocity', 'force')
    """
    try:
        si = channel_for(column).si_name
    except KeyError:
        raise IdentificationError(f"unknown channel {column!r}") from None
    if si not in _CHANNEL_KINDS:
        raise IdentificationError(f"channel {column!r} cannot be fitted")
    return _CHANNEL_KINDS[si]


def model_parameter_kind(name: str) -> str:
    """Physical kind of an entry of the model parameter vector (``valve_gain`` is dimensionless)."""
    return "dimensionless" if name == "valve_gain" else PARAMETER_KINDS[name]


def model_parameter_units() -> dict[str, str]:
    """SI unit label of every entry of :data:`pgnn_casadi.plant.MODEL_PARAMETERS`.

    Examples
    --------
    >>> model_parameter_units()["valve_gain"], model_parameter_units()["sigma"]
    ('1', 'N*s/m')
    """
    units = parameter_units()
    return {n: ("1" if n == "valve_gain" else units[n]) for n in MODEL_PARAMETERS}


_POSITIVE = ("m", "A_A", "A_B", "beta", "p_S", "V_A0", "V_B0", "c_s", "tau_ext", "valve_gain")


def physical_bounds(name: str) -> tuple[float, float]:
    """The range a model parameter may take physically: ``(0, inf)`` for all of them.

    Positive parameters (masses, areas, volumes, ``c_s``, ``tau_ext``, ``valve_gain``, ...) must
    stay strictly above the lower limit; the others (leakage, friction, ``F_yield``, ``p_T``)
    may reach it.

    Examples
    --------
    >>> physical_bounds("C_i")
    (0.0, inf)
    """
    if name not in MODEL_PARAMETERS:
        raise IdentificationError(f"unknown parameter {name!r}")
    return 0.0, math.inf


@dataclasses.dataclass(frozen=True)
class FitOptions:
    """How the least-squares problem is solved.

    Attributes
    ----------
    max_iter
        Largest number of Levenberg-Marquardt iterations (accepted or rejected steps). The
        default, 400, is that of MATLAB's ``lsqnonlin``: fits of stop-and-go logs that creep along
        the edge of a stick event or the ``F_s0``-``c_s`` valley converge after 100-200.
    tolerance
        Relative tolerance of the stopping tests: cost decrease, step size and scaled gradient.
    shooting
        Default :class:`Shooting` of the experiments (each may override it).
    interval
        Length (s) of a multiple-shooting interval.
    jit
        Compile the simulation and sensitivity Functions to machine code (cached on disk, see
        :mod:`pgnn_casadi.identify`); ``None`` compiles when a C compiler is available.
    max_step
        Largest RK4 step (s) of the fitted model's simulation.
    windows
        Default :class:`Windows` of the free experiments (each may override it).
    prefit
        Run the linear pre-fit (friction from the force balance, leakage from the rests) and
        start from it when its cost is lower than that of the initial values (or when the job
        has no ``[initial]``).
    timing_noise
        Add the sub-sample timing error of fast transients to each sample's noise
        (:func:`pgnn_casadi.identify._problem.timing_weights`).
    threads
        Threads that simulate independent experiments (and windows) at once; ``None`` uses every
        CPU available to the process. The fitted numbers do not depend on it, bit for bit.
    table_check
        With a valve table: refit from the estimates with the table's other interpolant
        (:class:`~pgnn_casadi.plant.ValveInterpolation`) and widen each 95 % interval by how far
        that moves the estimate (``valve_table_shift`` in ``params.json``): the part of the
        uncertainty that comes from the table's resolution, which the noise does not show.
    """

    max_iter: int = 400
    tolerance: float = 1e-9
    shooting: Shooting = Shooting.SINGLE
    interval: float = 0.2
    jit: bool | None = None
    max_step: float = 1.25e-4
    windows: Windows = Windows.AUTO
    prefit: bool = True
    timing_noise: bool = True
    threads: int | None = None
    table_check: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ConfigurationError(f"max_iter must be a positive integer, got {self.max_iter!r}")
        if not (self.tolerance > 0 and self.tolerance < 1):
            raise ConfigurationError(f"tolerance must lie in (0, 1), got {self.tolerance!r}")
        if not self.interval > 0:
            raise ConfigurationError(f"shooting interval must be positive, got {self.interval!r} s")
        if not self.max_step > 0:
            raise ConfigurationError(f"max_step must be positive, got {self.max_step!r} s")
        if self.threads is not None and (
            isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1
        ):
            raise ConfigurationError(f"threads must be a positive integer (or None: every CPU), got {self.threads!r}")


DEFAULT_FIT_OPTIONS = FitOptions()


def _frozen_map(d: Mapping[str, Any]) -> Mapping[str, Any]:
    return types.MappingProxyType(dict(d))


@dataclasses.dataclass(frozen=True, eq=False)
class LoggedExperiment:
    """One experiment of a job: a validated log and how it enters the fit.

    Attributes
    ----------
    name
        Unique name (the file stem unless the job gives one), used in reports and params.json.
    kind
        :class:`LogKind`.
    log
        The experiment log.
    source
        Path of the log file.
    fit
        Fitted log columns (e.g. ``("v_mm_s", "pA_bar")``).
    noise
        Column -> noise standard deviation (SI) given in the job, for the fitted columns that
        have one; the others are estimated from the data.
    inputs
        Inputs replaced by constants (SI name -> SI value), e.g. ``v = 0`` for a blocked piston.
    initial_state
        States given in the job (SI name -> SI value); they are never estimated.
    estimate_x0
        Names of the initial states estimated together with the parameters.
    shooting
        :class:`Shooting` of this experiment.
    interval
        Multiple-shooting interval (s).
    windows
        :class:`Windows`: whether the log is cut at its rests.
    """

    name: str
    kind: LogKind
    log: Trajectory
    source: str
    fit: tuple[str, ...]
    noise: Mapping[str, float]
    inputs: Mapping[str, float]
    initial_state: Mapping[str, float]
    estimate_x0: tuple[str, ...]
    shooting: Shooting
    interval: float
    windows: Windows = Windows.AUTO

    @property
    def fs(self) -> float:
        """Sampling rate (Hz) of the log: ``1 / median(diff(t))`` to 9 significant digits.

        Rounding keeps the rate of logs written with decimal times exact (1000.0, not
        999.9999999999), so experiments at the same rate share one compiled model.
        """
        dt = float(np.median(np.diff(self.log.t)))
        return float(f"{1.0 / dt:.9g}")

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.log)


@dataclasses.dataclass(frozen=True, eq=False)
class IdentificationJob:
    """A validated identification job.

    Attributes
    ----------
    params
        Base values of every parameter (the job's ``valve`` already applied).
    free
        Fitted parameters (names of :data:`pgnn_casadi.plant.MODEL_PARAMETERS`).
    initial
        Start value (SI) of every free parameter.
    bounds
        ``(lower, upper)`` (SI) of every free parameter.
    experiments
        The experiments.
    spool
        Known valve spool dynamics of the fitted model (not fitted), or ``None``.
    options
        Solver options from the job's ``[solver]`` and ``[simulation]`` sections.
    source
        Path of the job file (empty for jobs built in code).
    initial_given
        Free parameters whose start value the job states (``[initial]``); the others start from
        the parameter set's value.
    """

    params: ParameterSet
    free: tuple[str, ...]
    initial: Mapping[str, float]
    bounds: Mapping[str, tuple[float, float]]
    experiments: tuple[LoggedExperiment, ...]
    spool: SpoolDynamics | None = None
    options: FitOptions = DEFAULT_FIT_OPTIONS
    source: str = ""
    initial_given: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "initial", _frozen_map(self.initial))
        object.__setattr__(self, "bounds", _frozen_map(self.bounds))
        _validate_free(
            self.free, self.initial, self.bounds, self.params, f"job {self.source}" if self.source else "job"
        )
        if not self.experiments:
            raise IdentificationError(
                f'{self.source or "job"}: no experiments; add at least one [[experiment]] with file = "log.csv"'
            )
        names = [e.name for e in self.experiments]
        if len(set(names)) != len(names):
            raise IdentificationError(
                f'{self.source or "job"}: experiment names must be unique, got {names}; give each a name = "..."'
            )
        files: dict[str, str] = {}
        for n in names:
            key = file_stem(n)
            if key in files:
                raise IdentificationError(
                    f"{self.source or 'job'}: experiment names {files[key]!r} and {n!r} differ only in characters "
                    f"that cannot appear in a file name (both become {key!r} in the figure names); give them "
                    f'names that differ in letters A-Z, digits, "_", "-" or ".", e.g. name = "run_1"'
                )
            files[key] = n

    @classmethod
    def build(
        cls,
        params: ParameterSet,
        free: Sequence[str],
        experiments: Sequence[LoggedExperiment],
        *,
        initial: Mapping[str, float] | None = None,
        bounds: Mapping[str, tuple[float, float]] | None = None,
        spool: SpoolDynamics | None = None,
        options: FitOptions = DEFAULT_FIT_OPTIONS,
    ) -> IdentificationJob:
        """A job built in code: missing initial values come from ``params``, bounds default to
        :func:`physical_bounds`."""
        free = tuple(free)
        _check_names(free, "job")
        base = dict(zip(MODEL_PARAMETERS, _base_vector(params), strict=True))
        init = {n: float((initial or {}).get(n, base[n])) for n in free}
        bnds = {n: tuple(float(b) for b in (bounds or {}).get(n, physical_bounds(n))) for n in free}
        given = tuple(n for n in free if n in (initial or {}))
        return cls(params, free, init, bnds, tuple(experiments), spool, options, initial_given=given)


def file_stem(name: str) -> str:
    """The part of an experiment name that survives in a file name (figures are named by it).

    Examples
    --------
    >>> file_stem("Lauf ä"), file_stem("step_p10")
    ('lauf_', 'step_p10')
    """
    import re

    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).casefold()


def _base_vector(params: ParameterSet) -> np.ndarray:
    return np.concatenate([params.vector(), [1.0]])


def _check_names(names: Sequence[str], src: str) -> None:
    for n in names:
        if n not in MODEL_PARAMETERS:
            raise IdentificationError(
                f"{src}: unknown parameter {n!r} in free; valid names: {', '.join(MODEL_PARAMETERS)}"
            )
    if len(set(names)) != len(names):
        raise IdentificationError(f"{src}: free lists a parameter twice: {list(names)}")
    if not names:
        raise IdentificationError(f'{src}: free is empty; list the parameters to fit, e.g. free = ["sigma", "F_c0"]')


def _validate_free(
    free: tuple[str, ...],
    initial: Mapping[str, float],
    bounds: Mapping[str, tuple[float, float]],
    params: ParameterSet,
    src: str,
) -> None:
    _check_names(free, src)
    units = model_parameter_units()
    for n in free:
        if n not in initial or n not in bounds:
            raise IdentificationError(f"{src}: free parameter {n} needs an initial value and bounds")
        lo, hi = bounds[n]
        plo, _ = physical_bounds(n)
        if not lo < hi:
            raise IdentificationError(
                f"{src}: bounds of {n} are inverted or empty: [{lo!r}, {hi!r}] {units[n]}; give "
                f"[lower, upper] with lower < upper (to fix a parameter, remove it from free)"
            )
        if lo < plo:
            raise IdentificationError(
                f"{src}: lower bound of {n} = {lo!r} {units[n]} is below its physical limit "
                f"{plo!r} {units[n]}; raise it"
            )
        x0 = initial[n]
        if not math.isfinite(x0) or not lo <= x0 <= hi:
            raise IdentificationError(
                f"{src}: initial value of {n} = {x0!r} {units[n]} lies outside its bounds "
                f"[{lo!r}, {hi!r}]; change [initial] or [bounds]"
            )
        if n in _POSITIVE and x0 <= 0:
            raise IdentificationError(f"{src}: initial value of {n} must be positive, got {x0!r} {units[n]}")


# ---------------------------------------------------------------------- loading
def _where(src: str, key: str) -> str:
    return f"job {src}, {key}"


def _expect_table(value: Any, src: str, key: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise IdentificationError(f"{_where(src, key)}: expected a table, got {value!r}")
    return value


def _parse_time(value: Any, src: str, key: str) -> float:
    t = parse_quantity(value, "time", name=key, source=f"job {src}")
    if not t > 0:
        raise IdentificationError(f"{_where(src, key)}: must be positive, got {value!r}")
    return t


def _parse_solver(data: Mapping[str, Any], src: str) -> FitOptions:
    kw: dict[str, Any] = {}
    solver = _expect_table(data.get("solver", {}), src, "[solver]")
    unknown = [k for k in solver if k not in _SOLVER_KEYS]
    if unknown:
        raise IdentificationError(
            f"{_where(src, '[solver]')}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(_SOLVER_KEYS)}"
        )
    if "max_iter" in solver:
        v = solver["max_iter"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise IdentificationError(f"{_where(src, 'solver.max_iter')}: expected a positive integer, got {v!r}")
        kw["max_iter"] = v
    if "tolerance" in solver:
        v = solver["tolerance"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < 1:
            raise IdentificationError(f"{_where(src, 'solver.tolerance')}: expected a number in (0, 1), got {v!r}")
        kw["tolerance"] = float(v)
    if "shooting" in solver:
        kw["shooting"] = _parse_shooting(solver["shooting"], src, "solver.shooting")
    if "interval" in solver:
        kw["interval"] = _parse_time(solver["interval"], src, "solver.interval")
    if "jit" in solver:
        if not isinstance(solver["jit"], bool):
            raise IdentificationError(f"{_where(src, 'solver.jit')}: expected true or false")
        kw["jit"] = solver["jit"]
    if "prefit" in solver:
        if not isinstance(solver["prefit"], bool):
            raise IdentificationError(f"{_where(src, 'solver.prefit')}: expected true or false")
        kw["prefit"] = solver["prefit"]
    if "windows" in solver:
        kw["windows"] = _parse_windows(solver["windows"], src, "solver.windows")
    if "timing_noise" in solver:
        if not isinstance(solver["timing_noise"], bool):
            raise IdentificationError(f"{_where(src, 'solver.timing_noise')}: expected true or false")
        kw["timing_noise"] = solver["timing_noise"]
    if "table_check" in solver:
        if not isinstance(solver["table_check"], bool):
            raise IdentificationError(f"{_where(src, 'solver.table_check')}: expected true or false")
        kw["table_check"] = solver["table_check"]
    if "threads" in solver:
        v = solver["threads"]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise IdentificationError(
                f"{_where(src, 'solver.threads')}: expected a positive integer (leave it out to use "
                f"every CPU), got {v!r}"
            )
        kw["threads"] = v
    sim = _expect_table(data.get("simulation", {}), src, "[simulation]")
    unknown = [k for k in sim if k not in _SIMULATION_KEYS]
    if unknown:
        raise IdentificationError(
            f"{_where(src, '[simulation]')}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(_SIMULATION_KEYS)}"
        )
    if "max_step" in sim:
        kw["max_step"] = _parse_time(sim["max_step"], src, "simulation.max_step")
    return FitOptions(**kw)


def _parse_shooting(value: Any, src: str, key: str) -> Shooting:
    try:
        return Shooting(value)
    except ValueError:
        raise IdentificationError(
            f"{_where(src, key)}: unknown shooting {value!r}; choose {' or '.join(repr(s.value) for s in Shooting)}"
        ) from None


def _parse_windows(value: Any, src: str, key: str) -> Windows:
    try:
        return Windows(value)
    except ValueError:
        raise IdentificationError(
            f"{_where(src, key)}: unknown windows {value!r}; choose {' or '.join(repr(s.value) for s in Windows)}"
        ) from None


def _parse_spool(value: Any, src: str) -> SpoolDynamics:
    tbl = _expect_table(value, src, "[spool]")
    unknown = [k for k in tbl if k not in ("tau", "f_n", "zeta")]
    if unknown:
        raise IdentificationError(
            f"{_where(src, '[spool]')}: unknown key(s) {', '.join(unknown)}; "
            f'give tau = "4 ms" (first order) or f_n = "60 Hz" and zeta'
        )
    try:
        if "tau" in tbl:
            if "f_n" in tbl or "zeta" in tbl:
                raise IdentificationError(
                    f"{_where(src, '[spool]')}: give either tau (first order) or f_n and zeta (second order), not both"
                )
            return SpoolDynamics.first_order(_parse_time(tbl["tau"], src, "spool.tau"))
        if "f_n" in tbl:
            f_n = parse_quantity(tbl["f_n"], "frequency", name="spool.f_n", source=f"job {src}")
            if "zeta" not in tbl:
                raise IdentificationError(
                    f"{_where(src, '[spool]')}: f_n needs its damping ratio, e.g. "
                    f"zeta = 0.7 (from the valve data sheet's phase at f_n); the "
                    f"spool model is declared, not fitted, so nothing is assumed"
                )
            zeta = parse_quantity(tbl["zeta"], "dimensionless", name="spool.zeta", source=f"job {src}")
            return SpoolDynamics.second_order(f_n, zeta)
    except ConfigurationError as exc:
        raise IdentificationError(f"{_where(src, '[spool]')}: {exc}") from None
    raise IdentificationError(
        f'{_where(src, "[spool]")}: give tau = "4 ms" (first order) or f_n = "60 Hz" with zeta = 0.7 (second order)'
    )


#: An example pair of bounds per parameter kind, for error messages.
_EXAMPLE_BOUNDS: dict[str, str] = {
    "damping": '"0 N*s/m", "5000 N*s/m"',
    "force": '"0 N", "2000 N"',
    "velocity": '"0.1 mm/s", "10 mm/s"',
    "leakage": '"0 L/(min*bar)", "0.1 L/(min*bar)"',
    "pressure": '"1e8 Pa", "2e9 Pa"',
    "mass": '"1 kg", "100 kg"',
    "dimensionless": '"0.5", "1.5"',
}


def _parse_param_value(name: str, value: Any, src: str, key: str) -> float:
    return parse_quantity(value, model_parameter_kind(name), name=f"{key}.{name}", source=f"job {src}")


def _parse_noise(tbl: Any, src: str, key: str) -> dict[str, float]:
    tbl = _expect_table(tbl, src, key)
    out: dict[str, float] = {}
    for col, val in tbl.items():
        try:
            ch = channel_for(col)
        except KeyError:
            raise IdentificationError(
                f"{_where(src, key)}: unknown channel {col!r}; use log column names such as pA_bar, v_mm_s"
            ) from None
        if ch.si_name not in _CHANNEL_KINDS:
            raise IdentificationError(f"{_where(src, key)}: channel {col!r} cannot be fitted")
        sigma = parse_quantity(val, _CHANNEL_KINDS[ch.si_name], name=f"{key}.{col}", source=f"job {src}")
        if not sigma > 0:
            raise IdentificationError(f"{_where(src, key)}: noise level of {col} must be positive, got {val!r}")
        out[ch.column] = sigma
    return out


def load_job(path: str | os.PathLike[str]) -> IdentificationJob:
    """Read and validate an identification job file.

    Layout (relative paths are relative to the job file)::

        params = "paper"                 # built-in set or a parameter TOML: base values
        valve  = "valve.csv"             # optional: valve table overriding the set's
        free   = ["sigma", "F_c0"]       # names of pgnn_casadi.plant.MODEL_PARAMETERS
        [initial]                        # optional start values, with units
        sigma = "1000 N*s/m"
        [bounds]                         # optional [lower, upper], with units
        F_c0 = ["0 N", "2000 N"]
        [noise]                          # optional noise levels (std) per log column
        pA_bar = "0.05 bar"
        [spool]                          # optional known spool lag: tau, or f_n and zeta
        tau = "4 ms"
        [solver]                         # optional: max_iter, tolerance, shooting, interval, jit, threads
        [simulation]                     # optional: max_step
        [[experiment]]
        file = "step_06.csv"
        kind = "free"                    # free | prescribed_motion | process
        fit  = ["v_mm_s", "pA_bar"]      # default: every state channel present
        x0   = "log"                     # "log" | "estimate" | list of state names to estimate
        initial_state = { v = "0 m/s" }  # states given here are never estimated
        inputs = { v = "0 m/s" }         # constant inputs instead of logged ones
        noise = { v_mm_s = "0.2 mm/s" }  # per-experiment noise levels

    Raises
    ------
    InputFileError
        The job file or a log is missing or unreadable.
    IdentificationError
        Unknown key or parameter, missing channel, inverted bounds, initial value outside bounds.
    UnitError
        A value without unit or with a unit of the wrong dimension.
    """
    path = Path(path)
    if not path.is_file():
        raise InputFileError(f"job file {path}: not found")
    try:
        data = tomllib.loads(read_user_text(path, "job file"))
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(f"job file {path}: not valid TOML ({exc})") from None
    src = str(path)
    base_dir = path.parent
    unknown = [k for k in data if k not in _TOP_KEYS]
    if unknown:
        raise IdentificationError(
            f"job {src}: unknown key(s) {', '.join(map(repr, unknown))}; valid: {', '.join(_TOP_KEYS)}"
        )
    if "params" not in data:
        raise IdentificationError(
            f'job {src}: missing params; add params = "paper" or the path of a parameter TOML file'
        )
    pval = data["params"]
    if not isinstance(pval, str):
        raise IdentificationError(f"{_where(src, 'params')}: expected a string, got {pval!r}")
    params = load_parameters(pval if pval == "paper" else _resolve(base_dir, pval))
    if "valve" in data:
        vv = data["valve"]
        if not isinstance(vv, str):
            raise IdentificationError(f"{_where(src, 'valve')}: expected a CSV file path string")
        valve = ValveCharacteristic.from_csv(_resolve(base_dir, vv))
        valve = dataclasses.replace(valve, dp_smooth=params.valve.dp_smooth, interpolation=params.valve.interpolation)
        op = params.operating_point
        params = params.replace(valve=valve, operating_point=dataclasses.replace(op, QL_hat=None, C_q=None, C_qp=None))

    free = data.get("free")
    if not isinstance(free, list) or not all(isinstance(f, str) for f in free):
        raise IdentificationError(
            f'{_where(src, "free")}: expected a list of parameter names, e.g. free = ["sigma", "F_c0"], got {free!r}'
        )
    free_t = tuple(free)
    _check_names(free_t, f"job {src}")

    base = dict(zip(MODEL_PARAMETERS, _base_vector(params), strict=True))
    initial: dict[str, float] = {n: base[n] for n in free_t}
    for n, v in _expect_table(data.get("initial", {}), src, "[initial]").items():
        if n not in MODEL_PARAMETERS:
            raise IdentificationError(
                f"{_where(src, '[initial]')}: unknown parameter {n!r}; valid names: {', '.join(MODEL_PARAMETERS)}"
            )
        if n not in free_t:
            raise IdentificationError(
                f"{_where(src, '[initial]')}: {n} is not in free; add it to "
                f"free, or set its fixed value in the parameter file"
            )
        initial[n] = _parse_param_value(n, v, src, "initial")
    initial_given = tuple(n for n in free_t if n in data.get("initial", {}))
    bounds: dict[str, tuple[float, float]] = {n: physical_bounds(n) for n in free_t}
    for n, v in _expect_table(data.get("bounds", {}), src, "[bounds]").items():
        if n not in MODEL_PARAMETERS:
            raise IdentificationError(
                f"{_where(src, '[bounds]')}: unknown parameter {n!r}; valid names: {', '.join(MODEL_PARAMETERS)}"
            )
        if n not in free_t:
            raise IdentificationError(
                f"{_where(src, '[bounds]')}: {n} is not in free; bounds apply to fitted parameters only"
            )
        ex = _EXAMPLE_BOUNDS.get(model_parameter_kind(n), '"0 N", "2000 N"')
        if not isinstance(v, list) or len(v) != 2:
            raise IdentificationError(
                f"{_where(src, f'bounds.{n}')}: expected [lower, upper] with "
                f'units, e.g. [{ex}] ("inf" for no upper bound), got {v!r}'
            )
        lo = _parse_param_value(n, v[0], src, "bounds")
        hi = (
            math.inf
            if isinstance(v[1], str) and v[1].strip().lower() in ("inf", "+inf")
            else _parse_param_value(n, v[1], src, "bounds")
        )
        bounds[n] = (lo, hi)

    options = _parse_solver(data, src)
    spool = _parse_spool(data["spool"], src) if "spool" in data else None
    noise = _parse_noise(data.get("noise", {}), src, "[noise]")

    exps = data.get("experiment")
    if exps is None:
        raise IdentificationError(
            f'job {src}: no experiments; add [[experiment]] tables with file = "log.csv" and kind = "free"'
        )
    if not isinstance(exps, list):
        raise IdentificationError(
            f"job {src}: experiment must be an array of tables ([[experiment]]), got {type(exps).__name__}"
        )
    experiments = []
    used: dict[str, int] = {}
    for i, e in enumerate(exps):
        experiments.append(_parse_experiment(e, i, src, base_dir, noise, options, used, float(params.stroke)))
    try:
        return IdentificationJob(
            params, free_t, initial, bounds, tuple(experiments), spool, options, src, initial_given
        )
    except PgnnError:
        raise
    except Exception as exc:  # pragma: no cover - defensive
        raise IdentificationError(f"job {src}: {exc}") from None


def _resolve(base: Path, p: str) -> Path:
    q = Path(p)
    return q if q.is_absolute() else base / q


def _parse_experiment(
    e: Any,
    i: int,
    src: str,
    base_dir: Path,
    noise: Mapping[str, float],
    options: FitOptions,
    used: dict[str, int],
    stroke: float,
) -> LoggedExperiment:
    key = f"experiment {i + 1}"
    tbl = _expect_table(e, src, key)
    unknown = [k for k in tbl if k not in _EXPERIMENT_KEYS]
    if unknown:
        raise IdentificationError(
            f"{_where(src, key)}: unknown key(s) {', '.join(unknown)}; valid: {', '.join(_EXPERIMENT_KEYS)}"
        )
    if "file" not in tbl or not isinstance(tbl["file"], str):
        raise IdentificationError(f'{_where(src, key)}: give the log as file = "name.csv"')
    file = _resolve(base_dir, tbl["file"])
    if not file.is_file():
        raise InputFileError(f"{_where(src, key)}: log file {file} not found (paths are relative to the job file)")
    kind_v = tbl.get("kind", "free")
    try:
        kind = LogKind(kind_v)
    except ValueError:
        raise IdentificationError(
            f"{_where(src, key)} ({file.name}): unknown kind {kind_v!r}; choose one of "
            f"{', '.join(k.value for k in LogKind)}"
        ) from None
    log = read_log(file)
    where = f"{_where(src, key)} ({file.name})"
    name = tbl.get("name", file.stem)
    if not isinstance(name, str) or not name:
        raise IdentificationError(f"{where}: name must be a non-empty string")
    if "name" not in tbl and name in used:
        used[name] += 1
        name = f"{name}_{used[name]}"
    used.setdefault(name, 1)

    t = log.t
    check_sampling(t, where)
    check_magnitudes(log, where)
    check_velocity_against_position(log, where)
    check_within_stroke(log, stroke, where)
    dt = np.diff(t)
    irregular = np.abs(dt - np.median(dt)) > 1e-3 * np.median(dt) + 1e-12 if dt.size else np.zeros(0, bool)
    if dt.size < 1 or irregular.any():
        first = ""
        if dt.size:
            k = int(np.argmax(irregular))
            first = (
                f"; the first irregular step is between samples {k + 1} and {k + 2} "
                f"(t_s = {t[k]:g} .. {t[k + 1]:g}, a step of {dt[k]:g} s against {np.median(dt):g} s)"
            )
        raise IdentificationError(
            f"{where}: the log is not sampled at a constant rate (sample spacing "
            f"{dt.min():g} .. {dt.max():g} s{first}); resample it to a fixed rate first"
        )

    # inputs replaced by constants
    inputs: dict[str, float] = {}
    allowed_inputs = _CONSTANT_INPUTS[kind]
    for n, v in _expect_table(tbl.get("inputs", {}), src, f"{key}.inputs").items():
        if n not in allowed_inputs:
            raise IdentificationError(
                f"{where}: inputs.{n} cannot be given for a {kind.value} experiment; "
                f"constant inputs allowed here: {', '.join(allowed_inputs) or 'none'}"
            )
        inputs[n] = parse_quantity(v, allowed_inputs[n], name=f"inputs.{n}", source=f"job {src}")
    if kind is LogKind.PRESCRIBED_MOTION:
        for n in ("x", "v"):
            col = channel_for(n).column
            if n not in inputs and col not in log:
                raise IdentificationError(
                    f"{where}: a prescribed_motion experiment needs the motion: column {col} is "
                    f"missing; log it or give it as a constant, e.g. inputs = {{ {n} = "
                    f'"0 {"mm" if n == "x" else "m/s"}" }}'
                )

    # fitted channels
    fittable = FITTABLE[kind]
    if "fit" in tbl:
        fit = tbl["fit"]
        if not isinstance(fit, list) or not fit or not all(isinstance(c, str) for c in fit):
            raise IdentificationError(
                f'{where}: fit must be a non-empty list of log columns, e.g. fit = ["v_mm_s", "pA_bar"]'
            )
        for c in fit:
            try:
                si = channel_for(c).si_name
            except KeyError:
                raise IdentificationError(
                    f"{where}: fit channel {c!r} is not a known log column; fittable here: {_cols(fittable)}"
                ) from None
            if si not in fittable:
                raise IdentificationError(
                    f"{where}: channel {c} cannot be fitted in a {kind.value} "
                    f"experiment (it is an input or not simulated); fittable: "
                    f"{_cols(fittable)}"
                )
            if c not in log:
                raise IdentificationError(
                    f"{where}: fit channel {c} is missing from the log (columns: "
                    f"{', '.join(log.columns)}); add it to the log or remove it from fit"
                )
        if len(set(fit)) != len(fit):
            raise IdentificationError(f"{where}: fit lists a channel twice: {fit}")
        fit_t = tuple(fit)
    else:
        fit_t = tuple(channel_for(s).column for s in _DEFAULT_FIT[kind] if channel_for(s).column in log)
        if not fit_t:
            raise IdentificationError(
                f"{where}: the log has none of the state channels "
                f"{_cols(_DEFAULT_FIT[kind])}; name the channels to fit with "
                f"fit = [...]"
            )

    # noise levels
    exp_noise = dict(noise)
    exp_noise.update(_parse_noise(tbl.get("noise", {}), src, f"{key}.noise"))
    exp_noise = {c: s for c, s in exp_noise.items() if c in fit_t}

    # initial state
    states = _STATES[kind]
    init: dict[str, float] = {}
    for n, v in _expect_table(tbl.get("initial_state", {}), src, f"{key}.initial_state").items():
        if n not in states:
            raise IdentificationError(
                f"{where}: initial_state.{n} is not a state of a {kind.value} experiment; states: {', '.join(states)}"
            )
        init[n] = parse_quantity(v, _STATE_KINDS[n], name=f"initial_state.{n}", source=f"job {src}")
    x0 = tbl.get("x0", "log")
    if x0 == "log":
        est: tuple[str, ...] = ()
    elif x0 == "estimate":
        est = tuple(s for s in states if s not in init)
    elif isinstance(x0, list) and all(isinstance(s, str) for s in x0):
        for s in x0:
            if s not in states:
                raise IdentificationError(
                    f"{where}: x0 names {s!r}, not a state of a {kind.value} experiment; states: {', '.join(states)}"
                )
            if s in init:
                raise IdentificationError(
                    f"{where}: state {s} is both given in initial_state and listed for estimation in x0; keep one"
                )
        est = tuple(x0)
    else:
        raise IdentificationError(f'{where}: x0 must be "log", "estimate" or a list of state names, got {x0!r}')
    for s in states:
        if s in init or s == "F_lag":
            continue
        col = channel_for(s).column
        if col not in log:
            raise IdentificationError(
                f"{where}: initial state {s} cannot be taken from the log (no "
                f"column {col}); give initial_state.{s} with units"
            )

    shooting = _parse_shooting(tbl["shooting"], src, f"{key}.shooting") if "shooting" in tbl else options.shooting
    interval = _parse_time(tbl["interval"], src, f"{key}.interval") if "interval" in tbl else options.interval
    windows = _parse_windows(tbl["windows"], src, f"{key}.windows") if "windows" in tbl else options.windows
    return LoggedExperiment(
        name,
        kind,
        log,
        str(file),
        fit_t,
        _frozen_map(exp_noise),
        _frozen_map(inputs),
        _frozen_map(init),
        est,
        shooting,
        interval,
        windows,
    )


def _cols(si_names: Sequence[str]) -> str:
    return ", ".join(channel_for(s).column for s in si_names)


def make_experiment(
    log: Trajectory,
    *,
    name: str,
    kind: LogKind = LogKind.FREE,
    fit: Sequence[str] | None = None,
    noise: Mapping[str, float] | None = None,
    inputs: Mapping[str, float] | None = None,
    initial_state: Mapping[str, float] | None = None,
    estimate_x0: Sequence[str] = (),
    shooting: Shooting = Shooting.SINGLE,
    interval: float = 0.2,
    windows: Windows = Windows.AUTO,
) -> LoggedExperiment:
    """A :class:`LoggedExperiment` from an in-memory log (SI values for noise, inputs and states).

    Examples
    --------
    >>> import numpy as np
    >>> tr = Trajectory.from_si(np.arange(5) * 1e-3, {"u": np.zeros(5), "x": np.zeros(5),
    ...                         "v": np.zeros(5), "pA": np.full(5, 5e5), "pB": np.full(5, 5e5)})
    >>> make_experiment(tr, name="rest").fit
    ('x_mm', 'v_mm_s', 'pA_bar', 'pB_bar')
    """
    fit_t = (
        tuple(fit)
        if fit is not None
        else tuple(channel_for(s).column for s in _DEFAULT_FIT[kind] if channel_for(s).column in log)
    )
    for c in fit_t:
        if c not in log:
            raise IdentificationError(f"experiment {name}: fit channel {c} is missing from the log")
        if channel_for(c).si_name not in FITTABLE[kind]:
            raise IdentificationError(f"experiment {name}: channel {c} cannot be fitted in a {kind.value} experiment")
    return LoggedExperiment(
        name,
        kind,
        log,
        "",
        fit_t,
        _frozen_map({k: float(v) for k, v in (noise or {}).items()}),
        _frozen_map(dict(inputs or {})),
        _frozen_map(dict(initial_state or {})),
        tuple(estimate_x0),
        shooting,
        float(interval),
        windows,
    )


__all__ += [
    "FITTABLE",
    "MAX_SAMPLE_SPACING",
    "MIN_SAMPLES",
    "PLAUSIBLE_LOG",
    "check_magnitudes",
    "check_sampling",
    "file_stem",
    "make_experiment",
]
