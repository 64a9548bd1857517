"""Closed-loop studies beyond the paper: seeds, out of distribution, Monte Carlo over plant perturbations.

* :func:`seed_study` -- one experiment over several seeds of the ramps or of the sensor noise (one
  draw of ramps is a small sample; the low-speed stick-slip of Sec. 3.2.1 is chaotic);
* :func:`ood_study` -- out of distribution: closed-loop ISE at other speeds and force ranges than
  the recurrent models were trained on;
* :func:`monte_carlo` -- robustness: ISE distributions over random plant perturbations (beta,
  friction, leakage, valve gain), all members in one CasADi ``map`` over the parameter vector.

Each runs the experiments of :mod:`pgnn_casadi.closed_loop` with the same engine (``Runner``). Each
takes ``executor=``, any :class:`concurrent.futures.Executor` (threads, processes, a Dask
``client.get_executor()``): every independent run becomes one task, a module-level function of
picklable values (the rig, the settings, the feedforward specs are plain numbers; a worker rebuilds
the CasADi graphs from them once and keeps them for its next tasks). The results are gathered in
submission order into the same table as the serial run, bit for bit; the default (``None``) runs
serially in this process.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import enum
import hashlib
import math
import pickle
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import ConfigurationError
from ..feedforward import FeedforwardSpec
from ..plant import MODEL_PARAMETERS
from ..sim import FORCE_PI_GAINS, PIGains, SimulationSettings, VirtualRig, evaluate
from ._controller import DEFAULT_SPEED_FILTER
from ._experiments import ISE_UNIT, Experiment, ExperimentProfile, RandomForceRamps, Runner, default_settings, ise

__all__ = [
    "OOD_FORCE_RANGES",
    "OOD_SPEEDS",
    "MapParallelization",
    "MonteCarloResult",
    "OodCondition",
    "OodResult",
    "Perturbation",
    "SeedStudy",
    "SeedVariation",
    "monte_carlo",
    "ood_study",
    "ratio_summary",
    "seed_study",
]


def ratio_summary(ise: np.ndarray, controllers: tuple[str, ...], reference: str = "PI") -> dict[str, dict[str, float]]:
    """Median, 5 %, 95 % and max of each controller's ISE ratio to ``reference`` over the rows of ``ise``.

    ``ise`` is ``(n_draws, n_controllers)``; each draw's ratio uses the reference's ISE of the same
    draw (common random numbers). Draws where either value is not finite are left out.

    Examples
    --------
    >>> s = ratio_summary(np.array([[1.0, 0.5], [2.0, 0.2], [4.0, 4.0]]), ("PI", "ff"))
    >>> s["ff"]["median"], s["ff"]["max"]
    (0.5, 1.0)
    """
    j = controllers.index(reference)
    out: dict[str, dict[str, float]] = {}
    for i, c in enumerate(controllers):
        r = ise[:, i] / ise[:, j]
        r = r[np.isfinite(r)]
        if not r.size:
            out[c] = {"median": math.nan, "p05": math.nan, "p95": math.nan, "max": math.nan}
            continue
        q05, q50, q95 = np.quantile(r, [0.05, 0.5, 0.95])
        out[c] = {"median": float(q50), "p05": float(q05), "p95": float(q95), "max": float(r.max())}
    return out


# ----------------------------------------------------------------------------- tasks
class MapParallelization(enum.Enum):
    """How CasADi's ``Function.map`` evaluates the members of :func:`monte_carlo` (its ``parallelization``)."""

    SERIAL = "serial"  #: one member after the other
    THREAD = "thread"  #: ``workers`` threads of CasADi
    OPENMP = "openmp"  #: OpenMP threads (CasADi falls back to serial where it was built without OpenMP)


@dataclasses.dataclass(frozen=True, eq=False)
class _Engine:
    """What a task needs to rebuild a study's :class:`Runner`: plain, picklable values."""

    rig: VirtualRig
    settings: SimulationSettings
    gains: PIGains
    speed_filter: float

    def runner(self) -> Runner:
        return Runner(self.rig, self.settings, self.gains, self.speed_filter)


#: Per worker thread: the Runners of the engines seen last (the CasADi graphs are built once per
#: engine and feedforward, not once per task) and one object per feedforward spec (Runner caches by id).
_WORKER = threading.local()
_WORKER_CACHE_SIZE = 4
#: CasADi graph construction (and the integrators' module-level cache) is not meant to run in two
#: threads at once; the evaluation of built Functions is.
_BUILD_LOCK = threading.Lock()


def _digest(obj: object) -> bytes:
    return hashlib.sha256(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)).digest()


def _worker_runner(engine: _Engine, ff: FeedforwardSpec | None) -> tuple[Runner, FeedforwardSpec | None]:
    """This thread's Runner of ``engine`` and its copy of ``ff`` (the one its loop cache knows)."""
    cache: dict[bytes, tuple[Runner, dict[bytes, FeedforwardSpec | None]]] = getattr(_WORKER, "cache", None) or {}
    _WORKER.cache = cache
    key = _digest(engine)
    if key not in cache:
        while len(cache) >= _WORKER_CACHE_SIZE:
            cache.pop(next(iter(cache)))
        cache[key] = (engine.runner(), {})
    runner, specs = cache[key]
    return runner, specs.setdefault(_digest(ff), ff)


def _profile(runner: Runner, experiment: Experiment) -> ExperimentProfile:
    return experiment.profile(runner.rig.params.stroke, fs=runner.fs, period=runner.period)


def _run_ise(
    runner: Runner, name: str, ff: FeedforwardSpec | None, experiment: Experiment, noise_seed: int | None
) -> float:
    """ISE of one controller on one experiment (the unit of work of :func:`seed_study` and :func:`ood_study`)."""
    return runner.run(name, ff, _profile(runner, experiment), noise_seed).ise


def _ise_task(
    engine: _Engine, name: str, ff: FeedforwardSpec | None, experiment: Experiment, noise_seed: int | None
) -> float:
    """:func:`_run_ise` as a task of an executor: rebuilds (once per worker thread) what it runs."""
    runner, ff = _worker_runner(engine, ff)
    with _BUILD_LOCK:
        _, loop = runner.controller(ff)
        loop.horizon(_profile(runner, experiment).n_periods)
    return _run_ise(runner, name, ff, experiment, noise_seed)


def _mc_ise(
    runner: Runner,
    ff: FeedforwardSpec | None,
    experiment: RandomForceRamps,
    noise_seed: int | None,
    P: np.ndarray | None,
    parallelization: MapParallelization,
    workers: int,
    *,
    build_lock: contextlib.AbstractContextManager[Any] | None = None,
) -> np.ndarray:
    """ISE on the plants of the columns of ``P`` (one mapped call; NaN where a member's force is not
    finite), or, for ``P=None``, the ISE on the nominal plant (one call, shape ``(1,)``); the graphs
    are built under ``build_lock``."""
    prof = _profile(runner, experiment)
    with build_lock or contextlib.nullcontext():
        _, loop = runner.controller(ff)
        fn = loop.horizon(prof.n_periods)
        mapped = None if P is None else fn.map(P.shape[1], parallelization.value, workers)
    R, W = runner.arrays(prof)
    x0, c0 = runner.start(ff, prof)
    p0 = runner.rig.p()
    z0 = loop.z0(x0, c0, p0)
    N = loop.noise(prof.n, noise_seed)
    iF = runner.cfg.output_index("F")
    a, b = prof.window
    F_ref = prof.F_ref_samples()
    if mapped is None:
        Yt0 = evaluate(fn, z0, R, W, p0, N)[1]
        return np.array([ise(F_ref[a:b], Yt0[iF, a:b], dt=1.0 / prof.fs)])
    m = P.shape[1]
    Yt = evaluate(mapped, z0, R, W, P, N)[1]  # ny x (m * samples), true outputs
    out = np.full(m, np.nan)
    for i in range(m):
        F_true = Yt[iF, i * prof.n : (i + 1) * prof.n]
        if np.all(np.isfinite(F_true)):
            out[i] = ise(F_ref[a:b], F_true[a:b], dt=1.0 / prof.fs)
    return out


def _mc_task(
    engine: _Engine,
    ff: FeedforwardSpec | None,
    experiment: RandomForceRamps,
    noise_seed: int | None,
    P: np.ndarray | None,
    parallelization: MapParallelization,
    workers: int,
) -> np.ndarray:
    """:func:`_mc_ise` as a task of an executor: rebuilds (once per worker thread) what it runs."""
    runner, ff = _worker_runner(engine, ff)
    return _mc_ise(runner, ff, experiment, noise_seed, P, parallelization, workers, build_lock=_BUILD_LOCK)


def _gather(
    executor: concurrent.futures.Executor | None,
    engine: _Engine,
    local: Callable[..., Any],
    task: Callable[..., Any],
    jobs: Sequence[tuple[Any, ...]],
) -> list[Any]:
    """``local(runner, *job)`` for every job, serially here (``executor=None``), or ``task(engine, *job)``
    submitted to ``executor``; the results in the order of ``jobs`` either way."""
    if executor is None:
        runner = engine.runner()
        return [local(runner, *job) for job in jobs]
    if not isinstance(executor, concurrent.futures.Executor):
        raise ConfigurationError(
            f"executor={executor!r}: give a concurrent.futures.Executor (ThreadPoolExecutor, ProcessPoolExecutor, "
            "a Dask client.get_executor()) or None to run here, serially"
        )
    futures = [executor.submit(task, engine, *job) for job in jobs]
    try:
        return [f.result() for f in futures]
    finally:
        for f in futures:
            f.cancel()


# ----------------------------------------------------------------------------- seed study
class SeedVariation(enum.Enum):
    """What a :func:`seed_study` varies."""

    RAMPS = "ramps"  #: the random force ramps (RandomForceRamps.seed)
    NOISE = "noise"  #: the sensor-noise realisation


@dataclasses.dataclass(frozen=True, eq=False)
class SeedStudy:
    """ISE of every controller for several seeds of one experiment.

    Attributes
    ----------
    variation
        What was varied (:class:`SeedVariation`).
    seeds
        The seeds, in order.
    controllers
        Controller names.
    ise
        ``(n_seeds, n_controllers)`` ISE (kN^2 s).
    experiment
        The base experiment settings.
    """

    variation: SeedVariation
    seeds: tuple[int, ...]
    controllers: tuple[str, ...]
    ise: np.ndarray
    experiment: dict[str, Any]

    def __post_init__(self) -> None:
        a = np.array(self.ise, dtype=float, copy=True)
        a.setflags(write=False)
        object.__setattr__(self, "ise", a)

    def pooled_ratio_to(self, reference: str = "PI") -> dict[str, float]:
        """Summed ISE over the seeds divided by the reference's summed ISE (the whole-set ratio)."""
        tot = self.ise.sum(axis=0)
        j = self.controllers.index(reference)
        return {c: float(tot[i] / tot[j]) for i, c in enumerate(self.controllers)}

    def ratio_summary(self, reference: str = "PI") -> dict[str, dict[str, float]]:
        """Per controller, the distribution of its per-seed ISE ratio to ``reference``.

        ``{controller: {"median", "p05", "p95", "max"}}`` (linear-interpolated quantiles over the seeds).
        """
        return ratio_summary(self.ise, self.controllers, reference)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: per-seed ISE, ratios per seed, pooled ratios, means."""
        d: dict[str, Any] = {
            "ise_unit": ISE_UNIT,
            "variation": self.variation.value,
            "seeds": list(self.seeds),
            "experiment": self.experiment,
            "controllers": list(self.controllers),
            "ise": {c: self.ise[:, i].tolist() for i, c in enumerate(self.controllers)},
            "mean_ise": {c: float(self.ise[:, i].mean()) for i, c in enumerate(self.controllers)},
        }
        if "PI" in self.controllers:
            j = self.controllers.index("PI")
            d["ratio_to_pi"] = {c: (self.ise[:, i] / self.ise[:, j]).tolist() for i, c in enumerate(self.controllers)}
            d["pooled_ratio_to_pi"] = self.pooled_ratio_to("PI")
            d["ratio_to_pi_summary"] = self.ratio_summary("PI")
        return d


def seed_study(
    experiment: Experiment,
    feedforwards: Mapping[str, FeedforwardSpec | None],
    rig: VirtualRig,
    *,
    seeds: tuple[int, ...] = (11, 12, 13, 14, 15),
    variation: SeedVariation = SeedVariation.RAMPS,
    gains: PIGains = FORCE_PI_GAINS,
    settings: SimulationSettings | None = None,
    noise_seed: int = 5,
    speed_filter: float = DEFAULT_SPEED_FILTER,
    executor: concurrent.futures.Executor | None = None,
) -> SeedStudy:
    """Repeat one experiment for several seeds (of the ramps, or of the sensor noise).

    One realisation of random ramps is a small sample (about four ramps per stroke), and at low
    speed the rig's stick-slip makes the ISE of Sec. 3.2.1 sensitive to the noise realisation; the
    per-seed values and the pooled ratio show how much of a difference is the draw.

    Parameters
    ----------
    experiment
        The base experiment; :attr:`SeedVariation.RAMPS` needs a :class:`RandomForceRamps`.
    feedforwards
        ``controller name -> feedforward spec`` (``None``: the PI alone).
    rig
        The virtual rig.
    seeds
        The seeds, one row of the table each.
    variation
        Whether the seeds are those of the ramps or of the sensor noise.
    gains, settings, speed_filter
        The PI gains, the simulation settings (default: one sample per control period) and the
        speed filter of the benchmark NN, as in :func:`run_experiment`.
    noise_seed
        The sensor-noise seed of every run when the ramps vary.
    executor
        Where the ``len(seeds) * len(feedforwards)`` runs go, one task per (seed, controller):
        any :class:`concurrent.futures.Executor`; ``None`` runs them here, one after the other.
        The table is the same bit for bit either way.

    Returns
    -------
    SeedStudy
        ``(n_seeds, n_controllers)`` ISE.
    """
    if variation is SeedVariation.RAMPS and not isinstance(experiment, RandomForceRamps):
        raise ConfigurationError("varying the ramp seed needs a RandomForceRamps experiment")
    engine = _Engine(rig, default_settings(settings, gains, rig), gains, speed_filter)
    names = tuple(feedforwards)
    jobs = []
    for sd in seeds:
        exp, ns = (
            (dataclasses.replace(experiment, seed=sd), noise_seed)
            if variation is SeedVariation.RAMPS
            else (experiment, sd)
        )
        jobs += [(name, ff, exp, ns) for name, ff in feedforwards.items()]
    values = _gather(executor, engine, _run_ise, _ise_task, jobs)
    table = np.array(values, dtype=float).reshape(len(seeds), len(names))
    return SeedStudy(variation, tuple(seeds), names, table, experiment.describe())


# ----------------------------------------------------------------------------- OOD study
@dataclasses.dataclass(frozen=True)
class OodCondition:
    """One condition of the out-of-distribution study."""

    label: str
    speed: float
    force_range: tuple[float, float]
    in_distribution: bool


@dataclasses.dataclass(frozen=True, eq=False)
class OodResult:
    """Closed-loop ISE per condition and controller (kN^2 s), over several ramp draws.

    Attributes
    ----------
    conditions
        The conditions, in order.
    controllers
        Controller names, in order.
    samples
        ``(n_conditions, n_seeds, n_controllers)`` ISE of every draw.
    training
        Description of the training data of the recurrent models.
    base
        The :class:`RandomForceRamps` settings every condition starts from.
    seeds
        The ramp seeds (one draw each; every controller sees the same draws).
    """

    conditions: tuple[OodCondition, ...]
    controllers: tuple[str, ...]
    samples: np.ndarray
    training: str
    base: dict[str, Any]
    seeds: tuple[int, ...] = (11,)

    def __post_init__(self) -> None:
        a = np.array(self.samples, dtype=float, copy=True)
        if a.ndim == 2:  # one draw
            a = a[:, None, :]
        a.setflags(write=False)
        object.__setattr__(self, "samples", a)

    @property
    def ise(self) -> np.ndarray:
        """``(n_conditions, n_controllers)`` median ISE over the draws."""
        return np.median(self.samples, axis=1)

    @property
    def ise_p95(self) -> np.ndarray:
        """``(n_conditions, n_controllers)`` 95 % quantile of the ISE over the draws."""
        return np.quantile(self.samples, 0.95, axis=1)

    def ratio_to(self, reference: str = "PI") -> np.ndarray:
        """Median over the draws of each draw's ISE divided by the reference's ISE of the same draw."""
        j = self.controllers.index(reference)
        return np.median(self.samples / self.samples[:, :, j : j + 1], axis=1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: per condition the median ISE (``ise``), its 95 % quantile (``ise_p95``),
        every draw (``ise_per_seed``) and the ratio summary to the PI."""
        rows = []
        ratio = self.ratio_to("PI") if "PI" in self.controllers else None
        med, p95 = self.ise, self.ise_p95
        for i, c in enumerate(self.conditions):
            row = {
                "label": c.label,
                "speed_mm_s": c.speed * 1e3,
                "force_range_N": list(c.force_range),
                "in_distribution": c.in_distribution,
                "ise": dict(zip(self.controllers, map(float, med[i]), strict=True)),
                "ise_p95": dict(zip(self.controllers, map(float, p95[i]), strict=True)),
                "ise_per_seed": {c: self.samples[i, :, j].tolist() for j, c in enumerate(self.controllers)},
            }
            if ratio is not None:
                row["ise_ratio_to_pi"] = dict(zip(self.controllers, map(float, ratio[i]), strict=True))
                row["ratio_to_pi_summary"] = ratio_summary(self.samples[i], self.controllers, "PI")
            rows.append(row)
        return {
            "ise_unit": ISE_UNIT,
            "training": self.training,
            "base_experiment": self.base,
            "seeds": list(self.seeds),
            "controllers": list(self.controllers),
            "conditions": rows,
        }

    def markdown(self) -> str:
        """The table as Markdown (median ISE in kN^2 s over the draws, median ratio to the PI in brackets)."""
        head = "| condition | speed [mm/s] | forces [N] | " + " | ".join(self.controllers) + " |"
        lines = [head, "|" + "---|" * (3 + len(self.controllers))]
        ratio = self.ratio_to("PI") if "PI" in self.controllers else None
        for i, c in enumerate(self.conditions):
            cells = []
            for j in range(len(self.controllers)):
                v = self.ise[i, j]
                cells.append(f"{v:.3g}" + (f" ({ratio[i, j]:.2f})" if ratio is not None else ""))
            mark = "" if not c.in_distribution else " (training)"
            lines.append(
                f"| {c.label}{mark} | {c.speed * 1e3:g} | {c.force_range[0]:g}-{c.force_range[1]:g}"
                f" | " + " | ".join(cells) + " |"
            )
        return "\n".join(lines)


#: Default OOD conditions: speeds at the training force range, force ranges at 40 mm/s.
OOD_SPEEDS: tuple[float, ...] = (0.010, 0.020, 0.030, 0.040, 0.050)
OOD_FORCE_RANGES: tuple[tuple[str, tuple[float, float]], ...] = (
    ("forces below", (300.0, 1000.0)),
    ("forces above", (5000.0, 6500.0)),
)


def ood_study(
    feedforwards: Mapping[str, FeedforwardSpec | None],
    rig: VirtualRig,
    *,
    speeds: tuple[float, ...] = OOD_SPEEDS,
    force_ranges: tuple[tuple[str, tuple[float, float]], ...] = OOD_FORCE_RANGES,
    training_speed: float = 0.040,
    training_forces: tuple[float, float] = (1000.0, 5000.0),
    base: RandomForceRamps | None = None,
    gains: PIGains = FORCE_PI_GAINS,
    settings: SimulationSettings | None = None,
    noise_seed: int | None = 5,
    speed_filter: float = DEFAULT_SPEED_FILTER,
    seeds: tuple[int, ...] = (11,),
    executor: concurrent.futures.Executor | None = None,
) -> OodResult:
    """Closed-loop ISE of every controller at other speeds and force ranges than the training data.

    Conditions: each speed of ``speeds`` with ramps over ``training_forces``, then each force range
    of ``force_ranges`` at ``training_speed``; each condition is run for every ramp seed of
    ``seeds`` (one draw of the ramps each, the sensor noise of ``noise_seed``). The recurrent
    models are meant to be trained only on the paper's limited data (``training_speed``,
    ``training_forces``), the benchmark NN on its full grid; the function only runs what it is given.

    Parameters
    ----------
    feedforwards
        ``controller name -> feedforward spec`` (``None``: the PI alone).
    rig
        The virtual rig.
    speeds, force_ranges
        The conditions: speeds (m/s) at ``training_forces``, then ``(label, (F_lo, F_hi))`` at
        ``training_speed``.
    training_speed, training_forces
        The training data of the recurrent models (marks the in-distribution condition).
    base
        The :class:`RandomForceRamps` every condition starts from (default: 5 s).
    gains, settings, speed_filter
        As in :func:`run_experiment`.
    noise_seed
        The sensor-noise seed of every run.
    seeds
        The ramp seeds, one draw of every condition each.
    executor
        Where the ``n_conditions * len(seeds) * len(feedforwards)`` runs go, one task per
        (condition, seed, controller): any :class:`concurrent.futures.Executor`; ``None`` runs them
        here, one after the other. The table is the same bit for bit either way.

    Returns
    -------
    OodResult
        ``(n_conditions, n_seeds, n_controllers)`` ISE samples.
    """
    base = base or RandomForceRamps(duration=5.0)
    if not seeds:
        raise ConfigurationError("ood_study: give at least one ramp seed")
    engine = _Engine(rig, default_settings(settings, gains, rig), gains, speed_filter)
    conds = [OodCondition(f"{s * 1e3:g} mm/s", s, training_forces, abs(s - training_speed) < 1e-12) for s in speeds]
    conds += [OodCondition(label, training_speed, fr, False) for label, fr in force_ranges]
    names = tuple(feedforwards)
    jobs = [
        (name, ff, dataclasses.replace(base, speed=c.speed, force_range=c.force_range, seed=sd), noise_seed)
        for c in conds
        for sd in seeds
        for name, ff in feedforwards.items()
    ]
    values = _gather(executor, engine, _run_ise, _ise_task, jobs)
    table = np.array(values, dtype=float).reshape(len(conds), len(seeds), len(names))
    training = (
        f"recurrent models: {training_speed * 1e3:g} mm/s, forces {training_forces[0]:g}.."
        f"{training_forces[1]:g} N; benchmark NN: its full speed x force grid"
    )
    return OodResult(tuple(conds), names, table, training, base.describe(), tuple(seeds))


# ----------------------------------------------------------------------------- Monte Carlo
@dataclasses.dataclass(frozen=True)
class Perturbation:
    """Random multiplicative plant perturbations (each factor drawn independently per member).

    ``beta``, ``friction`` (each of sigma, F_c0, F_s0) and ``valve_gain`` are uniform in
    ``[1 - w, 1 + w]``; ``leakage`` (C_i) is log-uniform in ``[1/f, f]``.
    """

    beta: float = 0.3
    friction: float = 0.3
    leakage: float = 2.0
    valve_gain: float = 0.1

    def __post_init__(self) -> None:
        for name in ("beta", "friction", "valve_gain"):
            w = getattr(self, name)
            if not 0 <= w < 1:
                raise ConfigurationError(f"Perturbation.{name} = {w}: must be in [0, 1)")
        if not self.leakage >= 1:
            raise ConfigurationError(f"Perturbation.leakage = {self.leakage}: must be >= 1")

    def factors(self, n: int, *, seed: int) -> dict[str, np.ndarray]:
        """``parameter name -> n factors``."""
        rng = np.random.default_rng(seed)
        out = {"beta": rng.uniform(1 - self.beta, 1 + self.beta, n)}
        for k in ("sigma", "F_c0", "F_s0"):
            out[k] = rng.uniform(1 - self.friction, 1 + self.friction, n)
        out["C_i"] = np.exp(rng.uniform(-math.log(self.leakage), math.log(self.leakage), n))
        out["valve_gain"] = rng.uniform(1 - self.valve_gain, 1 + self.valve_gain, n)
        return out


@dataclasses.dataclass(frozen=True, eq=False)
class MonteCarloResult:
    """ISE distribution per controller over perturbed plants.

    Attributes
    ----------
    controllers
        Controller names.
    ise
        ``(n_members, n_controllers)`` ISE (kN^2 s); NaN where a member's simulation failed.
    factors
        ``parameter -> (n_members,)`` multiplicative factors applied to the rig's parameters.
    nominal_ise
        ISE of each controller on the unperturbed rig.
    perturbation, experiment
        The settings.
    """

    controllers: tuple[str, ...]
    ise: np.ndarray
    factors: dict[str, np.ndarray]
    nominal_ise: dict[str, float]
    perturbation: Perturbation
    experiment: dict[str, Any]

    def __post_init__(self) -> None:
        a = np.array(self.ise, dtype=float, copy=True)
        a.setflags(write=False)
        object.__setattr__(self, "ise", a)

    def stats(self) -> dict[str, dict[str, float]]:
        """Median, mean, 5/25/75/95 % quantiles and max of the ISE per controller."""
        out = {}
        for j, c in enumerate(self.controllers):
            v = self.ise[:, j]
            v = v[np.isfinite(v)]
            q = np.quantile(v, [0.05, 0.25, 0.5, 0.75, 0.95]) if v.size else [math.nan] * 5
            out[c] = {
                "median": float(q[2]),
                "mean": float(v.mean()) if v.size else math.nan,
                "q05": float(q[0]),
                "q25": float(q[1]),
                "q75": float(q[3]),
                "q95": float(q[4]),
                "max": float(v.max()) if v.size else math.nan,
                "n_failed": int(self.ise.shape[0] - v.size),
            }
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (statistics, per-member values and factors)."""
        return {
            "ise_unit": ISE_UNIT,
            "experiment": self.experiment,
            "perturbation": dataclasses.asdict(self.perturbation),
            "n_members": int(self.ise.shape[0]),
            "controllers": list(self.controllers),
            "nominal_ise": self.nominal_ise,
            "stats": self.stats(),
            "ise": {c: self.ise[:, j].tolist() for j, c in enumerate(self.controllers)},
            "factors": {k: v.tolist() for k, v in self.factors.items()},
        }


def monte_carlo(
    feedforwards: Mapping[str, FeedforwardSpec | None],
    rig: VirtualRig,
    *,
    n: int = 32,
    experiment: RandomForceRamps | None = None,
    perturbation: Perturbation | None = None,
    seed: int = 0,
    gains: PIGains = FORCE_PI_GAINS,
    settings: SimulationSettings | None = None,
    noise_seed: int | None = 5,
    parallelization: MapParallelization = MapParallelization.THREAD,
    workers: int = 2,
    speed_filter: float = DEFAULT_SPEED_FILTER,
    executor: concurrent.futures.Executor | None = None,
    members_per_task: int | None = None,
) -> MonteCarloResult:
    """ISE of every controller on ``n`` randomly perturbed rigs (the controllers stay nominal).

    All members of one controller are evaluated in one call of the closed-loop Function mapped over
    the parameter vector ``p`` (``closed_loop.map(n, parallelization.value, workers)``, the other
    inputs broadcast). Member ``i`` sees the same plant for every controller (common random numbers)
    and the same sensor-noise realisation.

    Parameters
    ----------
    feedforwards
        ``controller name -> feedforward spec`` (``None``: the PI alone).
    rig
        The nominal virtual rig; member ``i`` multiplies its parameters by the ``i``-th factors.
    n
        Number of perturbed plants.
    experiment
        The :class:`RandomForceRamps` run on every plant (default: the paper's 3.2.2).
    perturbation
        The distribution of the factors (default: :class:`Perturbation`).
    seed
        Seed of the factors.
    gains, settings, speed_filter
        As in :func:`run_experiment`.
    noise_seed
        The sensor-noise seed, the same realisation for every member.
    parallelization, workers
        How CasADi's ``map`` evaluates the members of one call (:class:`MapParallelization`) and
        with how many threads.
    executor
        Where the calls go: per controller one task for the nominal plant and one per chunk of
        ``members_per_task`` members; any :class:`concurrent.futures.Executor`, ``None`` runs them
        here, one after the other. The table is the same bit for bit either way.
    members_per_task
        Members per mapped call (default: all ``n`` in one call per controller); smaller chunks
        spread one controller over several workers of ``executor``.

    Returns
    -------
    MonteCarloResult
        ``(n, n_controllers)`` ISE, the factors and the nominal ISE.
    """
    experiment = experiment or RandomForceRamps()
    perturbation = perturbation or Perturbation()
    if n < 1:
        raise ConfigurationError(f"n must be >= 1, got {n}")
    if not isinstance(parallelization, MapParallelization):
        raise ConfigurationError(
            f"parallelization={parallelization!r}: give a MapParallelization "
            f"({', '.join(f'MapParallelization.{m.name}' for m in MapParallelization)})"
        )
    if workers < 1:
        raise ConfigurationError(f"workers must be >= 1, got {workers}")
    chunk = n if members_per_task is None else members_per_task
    if chunk < 1:
        raise ConfigurationError(f"members_per_task must be >= 1 (or None: all {n} in one call), got {chunk}")
    engine = _Engine(rig, default_settings(settings, gains, rig), gains, speed_filter)
    factors = perturbation.factors(n, seed=seed)
    p0 = rig.p()
    P = np.tile(p0[:, None], (1, n))
    for k, f in factors.items():
        P[MODEL_PARAMETERS.index(k)] *= f
    names = tuple(feedforwards)
    starts = range(0, n, chunk)
    jobs = []
    for ff in feedforwards.values():
        jobs.append((ff, experiment, noise_seed, None, parallelization, workers))
        jobs += [(ff, experiment, noise_seed, P[:, s : s + chunk], parallelization, workers) for s in starts]
    values = iter(_gather(executor, engine, _mc_ise, _mc_task, jobs))
    table = np.full((n, len(names)), np.nan)
    nominal = {}
    for j, name in enumerate(names):
        nominal[name] = float(next(values)[0])
        table[:, j] = np.concatenate([next(values) for _ in starts])
    return MonteCarloResult(names, table, factors, nominal, perturbation, experiment.describe())


# ----------------------------------------------------------------------------- writing
