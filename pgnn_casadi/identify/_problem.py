"""The least-squares problem of an identification job, built from CasADi Functions.

For every experiment the fitted model is the job's configuration (free cylinder, prescribed motion
or process) simulated exactly as :class:`pgnn_casadi.sim.Simulator` does: the sample step
``Simulator.step`` (fixed-step RK4 sub-steps), repeated with ``mapaccum``. Its exact forward
sensitivities are propagated along with the state by CasADi AD::

    sens_step(x, S, w, p, D) -> (x_next, S_next, y, dy)
    S_next = d x_next/d(x, p) [S; D],     dy = d y/d(x, p) [S; D]

with ``D`` mapping the scaled free parameters into the 17-entry model parameter vector and ``S``
the sensitivity of the state to the unknowns (scaled parameters and scaled initial or node
states). One call gives the residual and its exact Jacobian; nothing is differenced.

Unknowns ``z`` (all scaled to order one): the free parameters divided by their scales, then for
each experiment the estimated initial states and, with multiple shooting, the states at the start
of every further interval (divided by :data:`STATE_SCALES`).

Examples
--------
>>> parameter_scale("C_i", 0.0)
1e-12
>>> estimate_noise(np.zeros(10))
0.0
"""

from __future__ import annotations

import concurrent.futures
import copy
import dataclasses
import functools
import math
import os
from collections.abc import Callable

import casadi as ca
import numpy as np

from ..errors import IdentificationError
from ..plant import (
    MODEL_PARAMETERS,
    Configuration,
    FreeCylinder,
    ModelOptions,
    ParameterSet,
    PrescribedMotion,
    Process,
    SpoolDynamics,
    ValveCharacteristic,
    unpack,
)
from ..sim import SimulationSettings, Simulator, channel_for, evaluate
from ._jit import compiled
from ._job import (
    FITTABLE,
    IdentificationJob,
    LoggedExperiment,
    LogKind,
    Shooting,
    Windows,
    check_sampling,
    model_parameter_kind,
)
from ._windows import Window, moving_mean, slides

__all__ = [
    "STATE_SCALES",
    "ExperimentData",
    "Linearization",
    "Problem",
    "build_problem",
    "estimate_noise",
    "parameter_scale",
]

#: Scale of each state in the unknowns (SI): 1 cm, 1 cm/s, 1 bar, 100 N, 1 %, 1000 %/s.
STATE_SCALES: dict[str, float] = {
    "x": 1e-2,
    "v": 1e-2,
    "pA": 1e5,
    "pB": 1e5,
    "pA2": 1e5,
    "pB2": 1e5,
    "F_lag": 1e2,
    "u_spool": 1.0,
    "du_spool": 1e3,
}

#: Typical magnitude per physical kind, used to scale a parameter whose start value is zero.
_KIND_SCALES: dict[str, float] = {
    "mass": 1.0,
    "area": 1e-3,
    "pressure": 1e5,
    "volume": 1e-4,
    "leakage": 1e-12,
    "damping": 1e3,
    "force": 1e2,
    "velocity": 1e-3,
    "time": 1e-3,
    "length": 1e-1,
    "dimensionless": 1.0,
}


def parameter_scale(name: str, initial: float) -> float:
    """Scale of a free parameter: ``|initial|``, or a typical magnitude of its kind if zero."""
    if initial != 0.0 and math.isfinite(initial):
        return abs(float(initial))
    return _KIND_SCALES[model_parameter_kind(name)]


def estimate_noise(y: np.ndarray) -> float:
    """Robust noise level (standard deviation) of a sampled signal from its second differences.

    For white noise of standard deviation ``s`` on a smooth signal, the second difference has
    standard deviation ``sqrt(6) s``; the median absolute deviation makes the estimate
    insensitive to the (rare) samples where the signal itself bends sharply, e.g. at a step.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> t = np.linspace(0.0, 1.0, 20000)
    >>> round(estimate_noise(np.sin(3 * t) + rng.normal(0.0, 0.5, t.size)), 2)
    0.5
    """
    y = np.asarray(y, dtype=float)
    if y.size < 5:
        return 0.0
    d2 = np.diff(y, 2)
    mad = float(np.median(np.abs(d2 - np.median(d2))))
    return 1.482602218505602 * mad / math.sqrt(6.0)


# ---------------------------------------------------------------------- CasADi functions
def _configuration(kind: LogKind, params: ParameterSet, spool: SpoolDynamics | None) -> Configuration:
    cls = {LogKind.FREE: FreeCylinder, LogKind.PRESCRIBED_MOTION: PrescribedMotion, LogKind.PROCESS: Process}[kind]
    return cls(params, options=ModelOptions(), spool=spool)


def _sample_functions(
    kind: LogKind,
    valve: ValveCharacteristic,
    stroke: float,
    spool: SpoolDynamics | None,
    fs: float,
    max_step: float,
    out_idx: tuple[int, ...],
    nd: int,
    jit: bool,
    params: ParameterSet,
) -> tuple[ca.Function, ca.Function]:
    """``sample(x, w, p) -> (x_next, y)`` and ``sens_sample(x, S, w, p, D) -> (x_next, S_next, y, dy)``.

    ``params`` only supplies what the configuration bakes into its equations (valve table,
    stroke), which is also part of the cache key. With ``jit`` both are compiled.
    """
    plain, sens = _symbolic_functions(kind, valve, stroke, spool, fs, max_step, out_idx, nd, params)
    return _compiled_pair(plain, sens, jit)


#: ``out_idx`` entry of the hold penalty of a still window (see :func:`_hold_violation`).
HOLD = -1


def _hold_violation(cfg: Configuration, y_all: ca.SX, p: ca.SX) -> ca.SX:
    """How far the actuator force exceeds the largest force the model's friction holds (N, 0 if
    it holds): a still window prescribes the standing piston, and this output, fitted to 0, keeps
    its pressures and the friction consistent with it (the free model would slide instead)."""
    q = unpack(p)
    v_stick = ModelOptions().v_stick
    F_static = q.sigma * v_stick + q.F_c0 + q.F_s0 * ca.exp(-v_stick / q.c_s)
    return ca.fmax(ca.fabs(y_all[cfg.output_index("F")]) - F_static, 0.0)


@functools.lru_cache(maxsize=64)
def _compiled_pair(plain: ca.Function, sens: ca.Function, jit: bool) -> tuple[ca.Function, ca.Function]:
    return compiled(plain, jit=jit), compiled(sens, jit=jit)


@functools.lru_cache(maxsize=64)
def _symbolic_functions(
    kind: LogKind,
    valve: ValveCharacteristic,
    stroke: float,
    spool: SpoolDynamics | None,
    fs: float,
    max_step: float,
    out_idx: tuple[int, ...],
    nd: int,
    params: ParameterSet,
) -> tuple[ca.Function, ca.Function]:
    cfg = _configuration(kind, params, spool)
    sim = Simulator(cfg, SimulationSettings(fs=fs, max_step=max_step))
    nx, nw, npar = cfg.nx, cfg.nw, len(MODEL_PARAMETERS)
    x = ca.SX.sym("x", nx)
    w = ca.SX.sym("w", nw)
    p = ca.SX.sym("p", npar)
    S = ca.SX.sym("S", nx, nd)
    D = ca.SX.sym("D", npar, nd)
    x_next = sim.step(x, w, p)
    y_all = cfg.output(x, w, p)
    y = ca.vertcat(*[y_all[i] if i >= 0 else _hold_violation(cfg, y_all, p) for i in out_idx])
    tag = f"{kind.value}_{nd}" + ("_hold" if HOLD in out_idx else "")
    plain = ca.Function(f"id_sample_{tag}", [x, w, p], [x_next, y], ["x", "w", "p"], ["x_next", "y"])
    xp = ca.vertcat(x, p)
    seeds = ca.vertcat(S, D)
    S_next = ca.jtimes(x_next, xp, seeds)
    dy = ca.jtimes(y, xp, seeds)
    outs = ca.cse([x_next, S_next, y, dy])
    sens = ca.Function(
        f"id_sens_{tag}", [x, S, w, p, D], outs, ["x", "S", "w", "p", "D"], ["x_next", "S_next", "y", "dy"]
    )
    return plain, sens


#: Lengths of the chunks a horizon is simulated in: a long log is a sequence of calls of a few
#: fixed-length Functions, so memory per sample is constant and no Function depends on the log
#: length.
CHUNKS: tuple[int, ...] = (256, 32, 4, 1)


@functools.lru_cache(maxsize=256)
def _horizons(plain: ca.Function, sens: ca.Function, n: int) -> tuple[ca.Function, ca.Function]:
    """Simulation and sensitivity over ``n`` samples (``mapaccum`` of the sample Functions)."""
    nx = plain.size1_in(0)
    nw = plain.size1_in(1)
    npar = plain.size1_in(2)
    nd = sens.size2_in(1)
    x0 = ca.MX.sym("x0", nx)
    W = ca.MX.sym("W", nw, n)
    p = ca.MX.sym("p", npar)
    acc = plain.mapaccum("id_acc", n)
    X, Y = acc(x0, W, ca.repmat(p, 1, n))
    sim = ca.Function(f"id_simulate_{n}", [x0, W, p], [Y, X[:, n - 1]], ["x0", "W", "p"], ["Y", "x_end"])
    S0 = ca.MX.sym("S0", nx, nd)
    D = ca.MX.sym("D", npar, nd)
    acc_s = sens.mapaccum("id_acc_sens", n, 2)
    Xs, Ss, Ys, dYs = acc_s(x0, S0, W, ca.repmat(p, 1, n), ca.repmat(D, 1, n))
    sen = ca.Function(
        f"id_sensitivity_{n}",
        [x0, S0, W, p, D],
        [Ys, dYs, Xs[:, n - 1], Ss[:, -nd:]],
        ["x0", "S0", "W", "p", "D"],
        ["Y", "dY", "x_end", "S_end"],
    )
    return sim, sen


def _pieces(length: int) -> list[int]:
    """``length`` as a sum of :data:`CHUNKS` (greedy, largest first)."""
    out = []
    for c in CHUNKS:
        k, length = divmod(length, c)
        out += [c] * k
    return out


# ---------------------------------------------------------------------- data
@dataclasses.dataclass(frozen=True, eq=False)
class ExperimentData:
    """Numeric arrays of one window of an experiment prepared for the fit (SI).

    An experiment is one window unless it is cut at its rests (:class:`Windows`); then every
    window is an :class:`ExperimentData` of its own, with its own estimated start pressures.

    Attributes
    ----------
    experiment
        The experiment.
    config
        The configuration that simulates it.
    W
        Inputs, ``nw x n``.
    Y
        Measured fitted channels, ``nc x n``.
    out_idx
        Rows of the configuration's outputs that are fitted.
    sigma
        Noise level of each fitted channel (SI).
    sigma_given
        Whether each noise level came from the job (else estimated from the data).
    x0
        Initial state from the log / job (start of the estimation for estimated states).
    est_idx
        Indices of estimated initial states.
    x_scale
        Scale of every state.
    intervals
        ``(start, length)`` of the shooting intervals (one for single shooting), relative to
        the window.
    sigma_at_floor
        Whether each estimated noise level hit its floor (a quantised or noiseless channel).
    window
        ``(start, stop)`` sample range of this window in the experiment's log.
    window_index
        0 for the first window of an experiment, 1, 2, ... for the later ones.
    fit_rows
        Which of the experiment's fitted channels this window fits (a rest window fits the
        pressures only: its motion is the logged one).
    at_rest
        A slow window (simulated as a prescribed motion).
    chained
        A slide from rest that continues the simulated state of the slow window before it (its
        pressures and spool are not estimated again; single shooting).
    weight
        Per-sample weights of ``Y`` (:func:`timing_weights`), or ``None`` (all 1).
    """

    experiment: LoggedExperiment
    config: Configuration
    W: np.ndarray
    Y: np.ndarray
    out_idx: tuple[int, ...]
    sigma: np.ndarray
    sigma_given: tuple[bool, ...]
    x0: np.ndarray
    est_idx: tuple[int, ...]
    x_scale: np.ndarray
    intervals: tuple[tuple[int, int], ...]
    sigma_at_floor: tuple[bool, ...] = ()
    window: tuple[int, int] = (0, 0)
    window_index: int = 0
    fit_rows: tuple[int, ...] = ()
    at_rest: bool = False
    chained: bool = False
    weight: np.ndarray | None = None

    @property
    def multiple(self) -> bool:
        """True for multiple shooting (more than one interval)."""
        return len(self.intervals) > 1

    @property
    def state_dirs(self) -> tuple[int, ...]:
        """States with a sensitivity direction: estimated ones, or all with multiple shooting."""
        return tuple(range(self.config.nx)) if self.multiple else self.est_idx

    @property
    def label(self) -> str:
        """The experiment name, with the window's time range when the log is cut."""
        e = self.experiment
        if self.window == (0, e.n):
            return e.name
        t = e.log.t
        return f"{e.name} [{t[self.window[0]]:.3f} s, {t[self.window[1] - 1]:.3f} s]"


def _inputs(exp: LoggedExperiment, cfg: Configuration) -> np.ndarray:
    log = exp.log
    n = len(log)
    W = np.zeros((cfg.nw, n))
    for i, name in enumerate(cfg.input_names):
        if name in exp.inputs:
            W[i] = exp.inputs[name]
        elif channel_for(name).column in log:
            W[i] = log.si(name)
        elif name == "F_ext":
            W[i] = 0.0
        else:  # load_job checks this; jobs built in code may not
            raise IdentificationError(
                f"experiment {exp.name}: input {name} ({channel_for(name).column}) is missing from the log"
            )
    return W


#: Samples averaged for the start value of an estimated state (the first sample alone is noisy).
_START_SAMPLES = 5


def _initial_state(exp: LoggedExperiment, cfg: Configuration, W: np.ndarray) -> np.ndarray:
    x0 = np.zeros(cfg.nx)
    log = exp.log
    for i, s in enumerate(cfg.state_names):
        if s in exp.initial_state:
            x0[i] = exp.initial_state[s]
        elif s == "u_spool":
            x0[i] = W[cfg.input_index("u"), 0]
        elif s in ("du_spool", "F_lag"):
            x0[i] = 0.0
        elif channel_for(s).column in log:
            y = log.si(s)
            # an estimated state starts from the mean of the first samples; a state taken from
            # the log uses its first sample, as documented
            x0[i] = float(np.mean(y[:_START_SAMPLES])) if s in exp.estimate_x0 else float(y[0])
        else:
            raise IdentificationError(
                f"experiment {exp.name}: initial state {s} has no logged channel; give it as initial_state.{s}"
            )
    return x0


def _intervals(n: int, exp: LoggedExperiment) -> tuple[tuple[int, int], ...]:
    if exp.shooting is Shooting.SINGLE:
        return ((0, n),)
    m = max(2, int(round(exp.interval * exp.fs)))
    k = max(1, n // m)
    starts = [i * m for i in range(k)]
    lengths = [m] * k
    lengths[-1] = n - starts[-1]  # the last interval takes the remainder
    return tuple(zip(starts, lengths, strict=True))


def _segments(exp: LoggedExperiment, noise_v: float, noise_x: float) -> list[Window]:
    """The windows of a free experiment (:func:`slides`); one if it is not cut."""
    log = exp.log
    n = len(log)
    if exp.windows is Windows.NONE or exp.kind is not LogKind.FREE:
        return [Window(0, n, False, True)]
    if not all(channel_for(s).column in log for s in ("x", "v", "pA", "pB")):
        return [Window(0, n, False, True)]  # a window needs the logged position and pressures to start from
    return slides(log.si("v"), exp.fs, noise_v, log.si("x"), noise_x)


def spool_states(u: np.ndarray, spool: SpoolDynamics | None, fs: float, max_step: float) -> np.ndarray:
    """States of the known spool (``n_states x n``, at the start of every sample) for the command ``u``.

    The spool is linear and does not depend on the fitted parameters, so its trajectory is computed
    once, with the fitted model's own discretisation (the RK4 map of ``s' = A s + B u``, ``substeps``
    per sample), starting settled at ``u[0]``. A window that starts while the spool moves starts
    from these states.

    Examples
    --------
    >>> from pgnn_casadi.plant import SpoolDynamics
    >>> S = spool_states(np.r_[0.0, np.full(99, 10.0)], SpoolDynamics.first_order(0.005), 1000.0, 1.25e-4)
    >>> round(float(S[0, 6]), 3), round(10 * (1 - math.exp(-5 / 5)), 3)  # 5 ms after the step: 1 - e^-1
    (6.321, 6.321)
    """
    u = np.asarray(u, dtype=float)
    if spool is None:
        return np.zeros((0, u.size))
    if spool.n_states == 1:
        A = np.array([[-1.0 / spool.tau]])
        B = np.array([1.0 / spool.tau])
        s = np.array([u[0]])
    else:
        w = 2.0 * np.pi * spool.f_n
        A = np.array([[0.0, 1.0], [-w * w, -2.0 * spool.zeta * w]])
        B = np.array([0.0, w * w])
        s = np.array([u[0], 0.0])
    m = SimulationSettings(fs=fs, max_step=max_step).substeps
    h = 1.0 / (fs * m)
    hA = h * A
    eye = np.eye(A.shape[0])
    M1 = eye + hA + hA @ hA / 2 + hA @ hA @ hA / 6 + hA @ hA @ hA @ hA / 24  # one RK4 step, exactly
    N1 = h * (eye + hA / 2 + hA @ hA / 6 + hA @ hA @ hA / 24) @ B
    M, N = eye, np.zeros_like(B)
    for _ in range(m):
        M, N = M1 @ M, M1 @ N + N1
    out = np.empty((s.size, u.size))
    for k in range(u.size):
        out[:, k] = s
        s = M @ s + N * u[k]
    return out


def quantisation_step(x: np.ndarray) -> float:
    """Resolution of a quantised sensor: the smallest step between its distinct values (0 if none).

    Examples
    --------
    >>> quantisation_step(np.round(np.linspace(0, 1e-4, 500) / 1e-6) * 1e-6)
    1e-06
    """
    d = np.abs(np.diff(np.asarray(x, dtype=float)))
    d = d[d > 1e-15 * max(float(np.max(np.abs(x), initial=0.0)), 1e-300)]
    if d.size == 0:
        return 0.0
    q = float(np.min(d))
    # a quantised channel moves in whole multiples of its step; a continuous one does not
    k = d / q
    return float(np.round(q, 15)) if np.all(np.abs(k - np.round(k)) < 0.05) else 0.0


def _prescribed_motion(log: object, fs: float) -> tuple[np.ndarray, np.ndarray, float]:
    """``(x, v, sigma_x)``: the logged motion that drives a slow window, and its error (m).

    A clean encoder (its noise, estimated from second differences, at or below its quantisation
    step) is used as logged; a noisy one is smoothed over 20 ms. ``v`` is the forward difference of
    ``x`` (held over each sample), so the volume change the simulated pressures see is the logged
    one; ``sigma_x`` is the remaining position error (``q / sqrt(12)`` for a quantised encoder).
    """
    x = log.si("x")
    q = quantisation_step(x)
    s = estimate_noise(x)
    if s <= max(q, 1e-12):
        xm, sx = x.copy(), q / math.sqrt(12.0)
    else:
        m = max(1, int(round(0.02 * fs)))
        xm, sx = moving_mean(x, m), s / math.sqrt(m)
    v = np.empty_like(xm)
    v[:-1] = np.diff(xm) * fs
    v[-1] = v[-2] if v.size > 1 else 0.0
    return xm, v, sx


def position_noise(x: np.ndarray) -> float:
    """Noise of a logged position: its white noise (second differences) or, for a clean
    quantised encoder, its resolution (m)."""
    return max(estimate_noise(x), quantisation_step(x))


def timing_weights(Y: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Per-sample weights ``sigma / sqrt(sigma^2 + dy^2 / 12)`` of the fitted channels ``Y`` (rows).

    A log sample stands for an instant that the events of the rig (a valve switching, a break-away,
    the peak of a pressure oscillation) do not keep: within one sample period they happen at an
    instant the log does not resolve, and the model's own events fall elsewhere within it. Where a
    channel changes by ``dy`` per sample, that timing error adds a residual of variance
    ``dy^2 / 12`` (uniform within the sample) to the sensor noise ``sigma^2``. ``dy`` is the
    central difference of the log, less its noise part ``sigma^2 / 2``. In steady phases the
    weight is 1; a fast transient counts by its shape, not by its sub-sample timing.

    Examples
    --------
    >>> Y = np.array([[0.0, 0.0, 0.0, 6.0, 12.0, 12.0, 12.0]])  # a ramp of 6 noise levels per sample
    >>> np.round(timing_weights(Y, np.array([1.0])), 3).tolist()
    [[1.0, 1.0, 0.765, 0.503, 0.765, 1.0, 1.0]]
    """
    d = np.gradient(np.asarray(Y, dtype=float), axis=1)
    s2 = np.asarray(sigma, dtype=float)[:, None] ** 2
    var_t = np.maximum(d * d - 0.5 * s2, 0.0) / 12.0
    return np.sqrt(s2 / np.maximum(s2 + var_t, 1e-300))


def prepare(
    exp: LoggedExperiment,
    params: ParameterSet,
    spool: SpoolDynamics | None,
    max_step: float = 1.25e-4,
    *,
    timing_noise: bool = True,
) -> tuple[ExperimentData, ...]:
    """Arrays of an experiment's windows (inputs, measurements, noise levels, initial states).

    A free experiment is cut at its slow phases (:func:`pgnn_casadi.identify._windows.slides`): a
    slow window is simulated as a prescribed motion with the logged position (see
    :func:`_prescribed_motion`) -- friction plays no part, the pressures follow the valve, the
    leakage and the logged volume changes -- and a slide as the free cylinder from the logged
    position at rest (``v = 0``) with its start pressures estimated; the known spool starts from
    its state at that sample (:func:`spool_states`). With ``timing_noise`` every sample is
    weighted by :func:`timing_weights`.
    """
    cfg = _configuration(exp.kind, params, spool)
    W = _inputs(exp, cfg)
    log = exp.log
    Y = np.vstack([log.si(channel_for(c).si_name) for c in exp.fit])
    sigma = np.zeros(len(exp.fit))
    given = []
    at_floor = []
    for i, c in enumerate(exp.fit):
        if c in exp.noise:
            sigma[i] = exp.noise[c]
            given.append(True)
            at_floor.append(False)
        else:
            s = estimate_noise(Y[i])
            floor = 1e-9 * max(float(np.ptp(Y[i])), float(np.abs(Y[i]).max()), 1e-30)
            sigma[i] = max(s, floor)
            given.append(False)
            at_floor.append(bool(s <= floor))
    x0 = _initial_state(exp, cfg, W)
    est_idx = tuple(cfg.state_names.index(s) for s in exp.estimate_x0)
    n = len(log)
    weight = timing_weights(Y, sigma) if timing_noise else None
    if "v_mm_s" in exp.noise:
        noise_v = exp.noise["v_mm_s"]
    elif "v_mm_s" in log:
        noise_v = estimate_noise(log.si("v"))
    else:
        noise_v = 0.0
    segs = _segments(exp, noise_v, position_noise(log.si("x")) if "x_mm" in log else 0.0)
    if exp.shooting is Shooting.MULTIPLE:
        # with multiple shooting a still phase and the slide from it stay one window (its nodes
        # keep the intervals short); the model holds the piston there as the log does
        merged: list[Window] = []
        for w in segs:
            if merged and merged[-1].still and not w.slow and w.from_rest:
                merged[-1] = Window(merged[-1].start, w.stop, False, True)
            else:
                merged.append(w)
        segs = merged
    if len(segs) == 1:
        return (
            ExperimentData(
                exp,
                cfg,
                W,
                Y,
                tuple(cfg.output_index(channel_for(c).si_name) for c in exp.fit),
                sigma,
                tuple(given),
                x0,
                est_idx,
                np.array([STATE_SCALES.get(s, 1.0) for s in cfg.state_names]),
                _intervals(n, exp),
                tuple(at_floor),
                (0, n),
                0,
                tuple(range(len(exp.fit))),
                weight=weight,
            ),
        )
    rest_cfg = _configuration(LogKind.PRESCRIBED_MOTION, params, spool)
    u = W[cfg.input_index("u")]
    # noise of the actuator force from the pressure sensors (the hold penalty's scale)
    s_p = [
        sigma[exp.fit.index(c)] if c in exp.fit else estimate_noise(log.si(channel_for(c).si_name))
        for c in ("pA_bar", "pB_bar")
    ]
    sigma_F = math.hypot(params.A_A * s_p[0], params.A_B * s_p[1])
    x_in, v_in, _ = _prescribed_motion(log, exp.fs)
    S_spool = spool_states(u, spool, exp.fs, max_step)
    out = []
    for k, (a, b, rest, from_rest, still) in enumerate(segs):
        c_k = rest_cfg if rest else cfg
        # a slide from rest continues the slow window before it (single shooting)
        chained = not rest and from_rest and k > 0 and segs[k - 1].slow and exp.shooting is Shooting.SINGLE
        # a slow window fits the pressures (its motion is the logged one); a still one also the
        # standing piston's position and speed, which it reproduces as the free model would
        rows = tuple(
            j
            for j, c in enumerate(exp.fit)
            if not rest
            or channel_for(c).si_name in FITTABLE[LogKind.PRESCRIBED_MOTION]
            or (still and channel_for(c).si_name in ("x", "v"))
        )
        names = c_k.state_names
        xw = np.zeros(c_k.nx)
        for i, s in enumerate(names):
            if k == 0 and s in cfg.state_names:
                xw[i] = x0[cfg.state_names.index(s)]
            elif s == "x" and chained and segs[k - 1].still:  # where the still window held it
                pa, pb = segs[k - 1].start, segs[k - 1].stop
                xw[i] = float(np.mean(log.si("x")[pa:pb]))
            elif s == "x":
                xw[i] = float(x_in[a])
            elif s in ("pA", "pB"):
                lo = max(0, min(a - 2, n - _START_SAMPLES))
                xw[i] = float(np.mean(log.si(s)[lo : lo + _START_SAMPLES]))
            elif s == "v" and not from_rest:
                xw[i] = float(log.si("v")[a])
            elif s in ("u_spool", "du_spool"):
                xw[i] = float(S_spool[("u_spool", "du_spool").index(s), a])
        if chained:
            est_w: tuple[int, ...] = ()
        elif k == 0:
            est_w = tuple(i for i, s in enumerate(names) if s in exp.estimate_x0)
        else:
            est_w = tuple(i for i, s in enumerate(names) if s in ("pA", "pB") or (s == "v" and not from_rest))
        if rest:
            if still:  # the piston stands: prescribed as standing (no encoder noise in the volumes)
                Wk = np.vstack([u[a:b], np.full(b - a, float(np.mean(log.si("x")[a:b]))), np.zeros(b - a)])
            else:
                Wk = np.vstack([u[a:b], x_in[a:b], v_in[a:b]])
            Wk = Wk[[("u", "x", "v").index(nm) for nm in rest_cfg.input_names]]
        else:
            Wk = W[:, a:b]
        Yk = Y[list(rows), a:b]
        out_k = tuple(c_k.output_index(channel_for(exp.fit[j]).si_name) for j in rows)
        sig_k = sigma[list(rows)]
        given_k = tuple(given[j] for j in rows)
        floor_k = tuple(at_floor[j] for j in rows)
        wk = None if weight is None else weight[list(rows), a:b]
        if rest and still and sigma_F > 0:
            # the standing piston: its friction must hold the simulated force (fitted to 0)
            Yk = np.vstack([Yk, np.zeros(b - a)])
            out_k += (HOLD,)
            sig_k = np.r_[sig_k, sigma_F]
            given_k += (True,)
            floor_k += (False,)
            wk = None if wk is None else np.vstack([wk, np.ones(b - a)])
        out.append(
            ExperimentData(
                exp,
                c_k,
                Wk,
                Yk,
                out_k,
                sig_k,
                given_k,
                xw,
                est_w,
                np.array([STATE_SCALES.get(s, 1.0) for s in names]),
                _intervals(b - a, exp),
                floor_k,
                (a, b),
                k,
                rows,
                rest,
                chained,
                wk,
            )
        )
    return tuple(out)


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity mask where the system has one).

    Examples
    --------
    >>> available_cpus() >= 1
    True
    """
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@functools.lru_cache(maxsize=4)
def _executor(workers: int) -> concurrent.futures.ThreadPoolExecutor:
    """A pool of ``workers`` threads kept for the process (each thread keeps the Functions' buffers
    bound, see :func:`pgnn_casadi.sim.evaluate`)."""
    return concurrent.futures.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="pgnn-fit")


# ---------------------------------------------------------------------- the problem
@dataclasses.dataclass(frozen=True, eq=False)
class _Share:
    """One window's share of an evaluation (:meth:`Problem._eval_chain`): its interval starts and
    ends (and sensitivities at the ends), residual sums per channel and, with the Jacobian, the
    Gauss-Newton blocks ``(indices, J^T J, J^T r)`` of its chunks and its score series."""

    window: int
    starts: np.ndarray
    ends: np.ndarray
    S_ends: tuple[np.ndarray | None, ...]
    gidx: np.ndarray
    ss: np.ndarray
    blocks: tuple[tuple[np.ndarray, np.ndarray, np.ndarray], ...]
    e_idx: np.ndarray | None
    e_scores: np.ndarray | None


@dataclasses.dataclass(frozen=True, eq=False)
class Linearization:
    """Cost and Gauss-Newton model of the problem at a point ``z``.

    ``cost = 0.5 |r|^2``; ``g = J^T r`` and ``H = J^T J`` (dense; ``None`` when not requested);
    ``c`` the continuity residuals and ``C`` their Jacobian (sparse; empty without multiple
    shooting). ``channel_ss`` holds the weighted sum of squares per window and fitted channel.
    ``scores`` (with the Jacobian) holds per window ``(global indices, s)`` with
    ``s[k] = sum_c J[c, k]^T r[c, k]`` the per-sample score series (``n x len(indices)``, in
    time order) used by the robust covariance.
    """

    cost: float
    c: np.ndarray
    g: np.ndarray | None = None
    H: object | None = None
    C: object | None = None
    channel_ss: tuple[np.ndarray, ...] = ()
    scores: tuple[tuple[np.ndarray, np.ndarray], ...] = ()


class Problem:
    """The scaled least-squares problem of a job (see the module docstring).

    Parameters
    ----------
    job
        The identification job.
    jit
        Compile the Functions (see :mod:`pgnn_casadi.identify`).
    max_step
        Largest RK4 step (s) of the simulation.
    timing_noise
        Weight every sample by :func:`timing_weights`.
    threads
        Threads that simulate independent windows at once (``None``: :func:`available_cpus`);
        the results do not depend on it.
    """

    def __init__(
        self,
        job: IdentificationJob,
        *,
        jit: bool,
        max_step: float,
        timing_noise: bool = True,
        threads: int | None = None,
    ) -> None:
        self.job = job
        self.threads = threads
        self.free = job.free
        self.p_base = np.concatenate([job.params.vector(), [1.0]])
        self.scales = np.array([parameter_scale(n, job.initial[n]) for n in job.free])
        self.free_idx = tuple(MODEL_PARAMETERS.index(n) for n in job.free)
        for e in job.experiments:
            _check_substeps(e, max_step)
        self.data = tuple(
            d for e in job.experiments for d in prepare(e, job.params, job.spool, max_step, timing_noise=timing_noise)
        )
        self.n_theta = len(job.free)
        self.jit = jit
        self.max_step = max_step
        # layout of the unknowns
        offsets = []
        k = self.n_theta
        for d in self.data:
            est0 = k
            k += len(d.est_idx)
            nodes = k
            k += d.config.nx * (len(d.intervals) - 1)
            offsets.append((est0, nodes))
        self.offsets = tuple(offsets)
        self.nz = k
        self.n_constraints = sum(d.config.nx * (len(d.intervals) - 1) for d in self.data)
        self.n_residuals = sum(d.Y.size for d in self.data)
        # global index of every sensitivity direction of each window's first interval (-1: a
        # state direction that is no unknown); a chained window carries its predecessor's
        dirs: list[np.ndarray] = []
        for d, (est0, _) in zip(self.data, offsets, strict=True):
            if d.chained:  # single shooting throughout: the predecessor has one interval
                dirs.append(dirs[-1])
                continue
            g = [est0 + d.est_idx.index(i) if i in d.est_idx else -1 for i in d.state_dirs]
            dirs.append(np.array(list(range(self.n_theta)) + g, dtype=int))
        self._dirs = tuple(dirs)
        self._functions = tuple(self._build(d) for d in self.data)

    # ------------------------------------------------------------- functions
    def _build(self, d: ExperimentData) -> tuple[ca.Function, ca.Function]:
        nd = len(self._dirs[self.data.index(d)])
        exp = d.experiment
        return _sample_functions(
            LogKind.PRESCRIBED_MOTION if d.at_rest else exp.kind,
            self.job.params.valve,
            self.job.params.stroke,
            self.job.spool,
            float(exp.fs),
            float(self.max_step),
            d.out_idx,
            nd,
            self.jit,
            self.job.params,
        )

    def compiled(self) -> Problem:
        """This problem with compiled Functions (:mod:`pgnn_casadi.identify._jit`), its prepared
        data shared."""
        new = copy.copy(self)
        new.jit = True
        new._functions = tuple(new._build(d) for d in new.data)
        return new

    def functions_ready(self) -> None:
        """Build (and compile) every Function now."""
        for plain, sens in set(self._functions):
            for n in CHUNKS:
                _horizons(plain, sens, n)

    # ------------------------------------------------------------- unknowns
    def z0(self, theta: np.ndarray | None = None) -> np.ndarray:
        """Start point: initial parameter values (or ``theta``, SI), states from the log / a
        simulation at those values."""
        z = np.zeros(self.nz)
        th = np.array([self.job.initial[n] for n in self.free]) if theta is None else np.asarray(theta, float)
        z[: self.n_theta] = th / self.scales
        for d, (est0, nodes) in zip(self.data, self.offsets, strict=True):
            for j, i in enumerate(d.est_idx):
                z[est0 + j] = d.x0[i] / d.x_scale[i]
            if d.multiple:
                X = self._node_guess(d, z)
                z[nodes : nodes + X.size] = (X / d.x_scale[:, None]).T.ravel()
        return z

    def _node_guess(self, d: ExperimentData, z: np.ndarray) -> np.ndarray:
        """Node states (nx x K-1): a simulation from x0, with logged states taken from the log."""
        plain, sens = self._functions[self.data.index(d)]
        p = self.parameters(z)
        x = self.initial_state(d, z)
        nodes = []
        for s0, length in d.intervals[:-1]:
            _, x = self._run(plain, sens, d.W[:, s0 : s0 + length], x, p)
            nodes.append(x)
        nodes = np.array(nodes).T.copy()
        starts = [s for s, _ in d.intervals[1:]]
        log = d.experiment.log
        a = d.window[0]
        for i, s in enumerate(d.config.state_names):
            try:
                col = channel_for(s).column
            except KeyError:
                continue
            if col in log:
                nodes[i] = log.si(s)[[a + k for k in starts]]
        return nodes

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Scaled lower and upper bounds of the unknowns (states unbounded)."""
        lo = np.full(self.nz, -np.inf)
        hi = np.full(self.nz, np.inf)
        for j, n in enumerate(self.free):
            lo[j], hi[j] = (b / self.scales[j] for b in self.job.bounds[n])
        return lo, hi

    def parameters(self, z: np.ndarray) -> np.ndarray:
        """Model parameter vector (17 entries, SI) at ``z``."""
        p = self.p_base.copy()
        p[list(self.free_idx)] = z[: self.n_theta] * self.scales
        return p

    def initial_state(self, d: ExperimentData, z: np.ndarray) -> np.ndarray:
        """Initial state (SI) of a window at ``z`` (a chained window's: the end of the window
        before it, simulated)."""
        k = self.data.index(d)
        if d.chained:
            prev = self.data[k - 1]
            plain, sens = self._functions[k - 1]
            _, x_end = self._run(plain, sens, prev.W, self.initial_state(prev, z), self.parameters(z))
            return self._carry(prev, d, x_end)
        est0, _ = self.offsets[k]
        x0 = d.x0.copy()
        for j, i in enumerate(d.est_idx):
            x0[i] = z[est0 + j] * d.x_scale[i]
        return x0

    @staticmethod
    def _carry(prev: ExperimentData, d: ExperimentData, x_end: np.ndarray, S_end: np.ndarray | None = None) -> tuple:
        """Start state (and sensitivity seed) of the chained window ``d`` from the end of ``prev``:
        the states they share carry over, the others (position, velocity) are ``d``'s own."""
        names = prev.config.state_names
        x0 = d.x0.copy()
        S0 = None if S_end is None else np.zeros((d.config.nx, S_end.shape[1]))
        for i, s in enumerate(d.config.state_names):
            if s in names:
                x0[i] = x_end[names.index(s)]
                if S0 is not None:
                    S0[i] = S_end[names.index(s)]
        return x0 if S_end is None else (x0, S0)

    def theta(self, z: np.ndarray) -> np.ndarray:
        """Free parameters (SI) at ``z``."""
        return z[: self.n_theta] * self.scales

    # ------------------------------------------------------------- simulation in chunks
    @staticmethod
    def _run(
        plain: ca.Function,
        sens: ca.Function,
        W: np.ndarray,
        x0: np.ndarray,
        p: np.ndarray,
        S0: np.ndarray | None = None,
        D: np.ndarray | None = None,
    ) -> tuple:
        """Simulate ``W`` from ``x0`` chunk by chunk; returns ``(Y, x_end)`` or, with ``S0``,
        ``(x_end, S_end, [(k0, Y, dY) per chunk])``."""
        x = x0
        S = S0
        k0 = 0
        Ys = []
        chunks = []
        for n in _pieces(W.shape[1]):
            sim_f, sen_f = _horizons(plain, sens, n)
            Wk = W[:, k0 : k0 + n]
            # through the Functions' buffers: a plain call converts every element of the inputs and
            # outputs through Python objects (same numbers, bit for bit)
            if S is None:
                Y, x = evaluate(sim_f, x, Wk, p)
                Ys.append(Y)
            else:
                Y, dY, x, S = evaluate(sen_f, x, S, Wk, p, D)
                chunks.append((k0, Y, dY))
            x = x.ravel()
            k0 += n
        if S is None:
            return (np.hstack(Ys) if Ys else np.zeros((plain.size1_out(1), 0))), x
        return x, S, chunks

    # ------------------------------------------------------------- evaluation
    @functools.cached_property
    def chains(self) -> tuple[tuple[int, ...], ...]:
        """The windows in groups that depend on one another: a chained window joins the one before."""
        out: list[list[int]] = []
        for w, d in enumerate(self.data):
            if d.chained and out:
                out[-1].append(w)
            else:
                out.append([w])
        return tuple(tuple(c) for c in out)

    @functools.cached_property
    def chain_unknowns(self) -> tuple[np.ndarray, ...]:
        """Indices of the unknowns that belong to each chain of :attr:`chains` alone (its windows'
        initial states and shooting nodes): with the parameters held, a chain's cost depends on
        these and on nothing else."""
        ends = [est0 for est0, _ in self.offsets[1:]] + [self.nz]
        return tuple(
            np.concatenate([np.arange(self.offsets[w][0], ends[w], dtype=int) for w in ch]) for ch in self.chains
        )

    def chain_costs(self, lin: Linearization) -> np.ndarray:
        """Each chain's share of ``lin.cost`` (``0.5 |r|^2`` of its windows' residuals)."""
        return np.array([0.5 * sum(float(np.sum(lin.channel_ss[w])) for w in ch) for ch in self.chains])

    def workers(self, n_tasks: int) -> int:
        """Threads used for ``n_tasks`` independent tasks (:attr:`threads`, at most one per task)."""
        return max(1, min(self.threads or available_cpus(), n_tasks))

    def _parallel(self, jobs: list[Callable[[], object]], weights: list[int]) -> list[object]:
        """Each job's result, or the error it raised where the model cannot be simulated (NaN,
        inf, a failed evaluation), in the order of ``jobs``; on
        :meth:`workers` threads of the kept pool, the heaviest first (so that the threads finish
        close together)."""

        def safe(job: Callable[[], object]) -> object:
            try:
                return job()
            except (_NonFinite, FloatingPointError) as exc:
                return exc

        workers = self.workers(len(jobs))
        if workers == 1:
            return [safe(j) for j in jobs]
        ex = _executor(workers)
        futures = {k: ex.submit(safe, jobs[k]) for k in sorted(range(len(jobs)), key=lambda k: -weights[k])}
        return [futures[k].result() for k in range(len(jobs))]

    @functools.cached_property
    def _chain_lengths(self) -> list[int]:
        return [sum(self.data[w].Y.shape[1] for w in ch) for ch in self.chains]

    def evaluate(self, z: np.ndarray, *, jacobian: bool) -> Linearization:
        """Cost (and with ``jacobian`` the Gauss-Newton model and the score series) at ``z``.

        Independent windows (experiments, and windows not chained to the one before) are simulated
        in parallel on :attr:`threads` threads (CasADi releases the GIL while a Function runs); their
        shares are summed in window order afterwards, so the numbers are the same bit for bit with
        any number of threads.
        """
        p = self.parameters(z)
        jobs = [functools.partial(self._eval_chain, ch, z, p, jacobian) for ch in self.chains]
        results = self._parallel(jobs, self._chain_lengths)
        for r in results:  # in window order: the first window that fails is the one reported
            if isinstance(r, Exception):
                raise r
        return self._assemble([s for r in results for s in r], jacobian)

    def evaluate_many(self, zs: list[np.ndarray]) -> list[Linearization | None]:
        """The cost at each of the points ``zs`` (``None`` where the model cannot be simulated);
        every point's independent windows on the thread pool at once (the numbers of
        :meth:`evaluate`, bit for bit)."""
        chains = self.chains
        nc = len(chains)
        jobs = [functools.partial(self._eval_chain, ch, z, self.parameters(z), False) for z in zs for ch in chains]
        results = self._parallel(jobs, self._chain_lengths * len(zs))
        out: list[Linearization | None] = []
        for i in range(len(zs)):
            parts = results[i * nc : (i + 1) * nc]
            try:
                if any(isinstance(r, Exception) for r in parts):
                    raise _NonFinite("")
                out.append(self._assemble([s for r in parts for s in r], False))
            except _NonFinite:
                out.append(None)
        return out

    def _eval_chain(self, ws: tuple[int, ...], z: np.ndarray, p: np.ndarray, jacobian: bool) -> list[_Share]:
        """Simulate the windows ``ws`` (a chain: each after the first starts where the one before
        ended) at ``z``; every window's residual sums and, with ``jacobian``, its Gauss-Newton
        blocks per chunk, in the order the serial sum takes them."""
        if not (np.all(np.isfinite(z)) and np.all(np.isfinite(p))):
            # a NaN parameter would pass the friction's min/max and give a finite cost
            raise _NonFinite("(the unknowns are not finite)")
        nt = self.n_theta
        out: list[_Share] = []
        carry_x = carry_S = None
        for w in ws:
            d = self.data[w]
            plain, sens = self._functions[w]
            _, nodes = self.offsets[w]
            nx = d.config.nx
            K = len(d.intervals)
            starts = np.empty((nx, K))
            dirs = self._dirs[w]
            nd = dirs.size
            D = np.zeros((len(MODEL_PARAMETERS), nd))
            for j, i in enumerate(self.free_idx):
                D[i, j] = self.scales[j]
            if d.chained:
                if jacobian:
                    starts[:, 0], S0 = self._carry(self.data[w - 1], d, carry_x, carry_S)
                else:
                    starts[:, 0], S0 = self._carry(self.data[w - 1], d, carry_x), None
            else:
                starts[:, 0] = self.initial_state(d, z)
                S0 = np.zeros((nx, nd))
                for j, i in enumerate(d.state_dirs):
                    S0[i, nt + j] = d.x_scale[i]
            if K > 1:
                starts[:, 1:] = (z[nodes : nodes + nx * (K - 1)].reshape(K - 1, nx) * d.x_scale).T
            # global index of every local direction, per interval
            gidx = np.empty((K, nd), dtype=int)
            gidx[0] = dirs
            for k in range(1, K):
                gidx[k, :nt] = np.arange(nt)
                gidx[k, nt:] = nodes + (k - 1) * nx + np.arange(nx)
            ends = np.empty((nx, K))
            S_ends: list[np.ndarray | None] = [None] * K
            ss = np.zeros(len(d.out_idx))
            nc = len(d.out_idx)
            blocks: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
            e_idx = e_scores = None
            if jacobian:
                e_idx = np.unique(gidx[gidx >= 0])
                e_scores = np.zeros((d.Y.shape[1], e_idx.size))
            for i, (s0, n) in enumerate(d.intervals):
                W = d.W[:, s0 : s0 + n]
                Ym = d.Y[:, s0 : s0 + n]
                if jacobian:
                    keep = gidx[i] >= 0
                    gi = gidx[i][keep]
                    cols = np.searchsorted(e_idx, gi)
                    S0k = S0 if i == 0 else _node_seed(S0, nt, d.x_scale)
                    x_end, S_end, chunks = self._run(plain, sens, W, starts[:, i], p, S0k, D)
                    S_ends[i] = S_end
                    for k0, Y, dY in chunks:
                        m = Y.shape[1]
                        r = (Y - Ym[:, k0 : k0 + m]) / d.sigma[:, None]
                        J = (dY.reshape(nc, m, nd) / d.sigma[:, None, None])[:, :, keep]
                        if d.weight is not None:
                            wk = d.weight[:, s0 + k0 : s0 + k0 + m]
                            r = r * wk
                            J = J * wk[:, :, None]
                        if not (np.all(np.isfinite(r)) and np.all(np.isfinite(J))):
                            raise _NonFinite(d.label)
                        with np.errstate(over="ignore"):  # an overflow is an infinite cost (checked)
                            ss += np.sum(r * r, axis=1)
                        Jk = J.reshape(nc * m, J.shape[2])  # a window may fit no row (nc = 0)
                        with np.errstate(over="ignore", invalid="ignore"):  # checked after the sum
                            blocks.append((gi, Jk.T @ Jk, Jk.T @ r.ravel()))
                        # per-sample scores for the robust covariance
                        e_scores[s0 + k0 : s0 + k0 + m][:, cols] += np.einsum("ckd,ck->kd", J, r)
                else:
                    Y, x_end = self._run(plain, sens, W, starts[:, i], p)
                    r = (Y - Ym) / d.sigma[:, None]
                    if d.weight is not None:
                        r = r * d.weight[:, s0 : s0 + n]
                    if not np.all(np.isfinite(r)):
                        raise _NonFinite(d.label)
                    with np.errstate(over="ignore"):  # an overflow is an infinite cost (checked)
                        ss += np.sum(r * r, axis=1)
                ends[:, i] = x_end
            carry_x, carry_S = ends[:, -1].copy(), S_ends[-1]
            out.append(_Share(w, starts, ends, tuple(S_ends), gidx, ss, tuple(blocks), e_idx, e_scores))
        return out

    def _assemble(self, shares: list[_Share], jacobian: bool) -> Linearization:
        """The windows' shares summed in window order, the continuity residuals and their Jacobian."""
        cost = 0.0
        cons: list[np.ndarray] = []
        H = np.zeros((self.nz, self.nz)) if jacobian else None
        g = np.zeros(self.nz) if jacobian else None
        C_rows: list[np.ndarray] = []
        C_cols: list[np.ndarray] = []
        C_vals: list[np.ndarray] = []
        row0 = 0
        channel_ss = []
        score_list = []
        for s in shares:
            d = self.data[s.window]
            _, nodes = self.offsets[s.window]
            nx = d.config.nx
            if jacobian:
                with np.errstate(over="ignore", invalid="ignore"):  # checked after the sum
                    for gi, A, b in s.blocks:
                        H[np.ix_(gi, gi)] += A
                        g[gi] += b
                score_list.append((s.e_idx, s.e_scores))
            cost += 0.5 * float(s.ss.sum())
            channel_ss.append(s.ss)
            # continuity: node_{k+1} - x_end_k = 0, scaled
            for k in range(len(d.intervals) - 1):
                ck = (s.starts[:, k + 1] - s.ends[:, k]) / d.x_scale
                if not np.all(np.isfinite(ck)):
                    raise _NonFinite(d.label)
                cons.append(ck)
                if jacobian:
                    rows = row0 + np.arange(nx)
                    # d c / d node_{k+1} = I
                    C_rows.append(rows)
                    C_cols.append(nodes + k * nx + np.arange(nx))
                    C_vals.append(np.ones(nx))
                    Sk = -s.S_ends[k] / d.x_scale[:, None]
                    keep = s.gidx[k] >= 0
                    rr, cc = np.meshgrid(rows, s.gidx[k][keep], indexing="ij")
                    C_rows.append(rr.ravel())
                    C_cols.append(cc.ravel())
                    C_vals.append(Sk[:, keep].ravel())
                row0 += nx
        c = np.concatenate(cons) if cons else np.zeros(0)
        if not math.isfinite(cost):
            raise _NonFinite("(sum of all experiments)")
        if not jacobian:
            return Linearization(cost, c, channel_ss=tuple(channel_ss))
        if not (np.all(np.isfinite(H)) and np.all(np.isfinite(g))):
            raise _NonFinite("(Gauss-Newton matrix overflows)")
        import scipy.sparse as sp

        C = (
            sp.csr_matrix(
                (np.concatenate(C_vals), (np.concatenate(C_rows), np.concatenate(C_cols))),
                shape=(self.n_constraints, self.nz),
            )
            if C_vals
            else None
        )
        return Linearization(cost, c, g, H, C, tuple(channel_ss), tuple(score_list))

    # ------------------------------------------------------------- final simulation
    def simulate(self, z: np.ndarray) -> tuple[np.ndarray, ...]:
        """Fitted channels (``nc x n``, SI) of every window, simulated from its initial state
        (single shooting within the window, as MATLAB's ``compare``); independent windows on
        :attr:`threads` threads."""
        p = self.parameters(z)

        def chain(ws: tuple[int, ...]) -> list[np.ndarray]:
            out = []
            x_end = None
            for k in ws:
                d = self.data[k]
                plain, sens = self._functions[k]
                x0 = self._carry(self.data[k - 1], d, x_end) if d.chained else self.initial_state(d, z)
                Y, x_end = self._run(plain, sens, d.W, x0, p)
                out.append(Y)
            return out

        results = self._parallel([functools.partial(chain, ch) for ch in self.chains], self._chain_lengths)
        for r in results:
            if isinstance(r, Exception):
                raise r
        return tuple(Y for r in results for Y in r)


def _check_substeps(e: LoggedExperiment, max_step: float) -> None:
    """Refuse a log whose sample spacing needs absurdly many RK4 sub-steps (t_s in ms?)."""
    check_sampling(e.log.t, f"experiment {e.name}" + (f" ({e.source})" if e.source else ""))
    if 1.0 / (e.fs * max_step) > 2000:
        raise IdentificationError(
            f"experiment {e.name}: one sample spans {1 / (e.fs * max_step):.0f} RK4 steps of {max_step:g} s; "
            f"log at a higher rate or raise [simulation] max_step"
        )


def _node_seed(S0: np.ndarray, nt: int, x_scale: np.ndarray) -> np.ndarray:
    """Seed of an interval starting at a free node: identity (scaled) on every state."""
    S = np.zeros_like(S0)
    nx = S0.shape[0]
    S[:, nt : nt + nx] = np.diag(x_scale)
    return S


class _NonFinite(Exception):
    """The simulation produced NaN or inf (caught by the solver as a rejected step)."""

    def __init__(self, experiment: str) -> None:
        super().__init__(experiment)
        self.experiment = experiment


def build_problem(
    job: IdentificationJob, *, jit: bool, max_step: float, timing_noise: bool = True, threads: int | None = None
) -> Problem:
    """The :class:`Problem` of ``job``."""
    return Problem(job, jit=jit, max_step=max_step, timing_noise=timing_noise, threads=threads)
