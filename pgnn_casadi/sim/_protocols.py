"""Experiment protocols on the virtual plant: input profiles and the paper's model experiments.

* Signal generators: :func:`step_profile`, :func:`ramp_profile`, :func:`random_ramps`,
  :func:`stroke_velocity_schedule` (reversing at the stroke ends), :func:`hold_input`.
* Fig. 2: :func:`free_step_responses` -- free-cylinder step responses from rest.
* Fig. 4: :func:`process_force_tracking` -- force PI pushing the material past ``F_yield``.

Examples
--------
>>> step_profile(5, fs=1000.0, u=14.0, t_step=0.002).tolist()
[0.0, 0.0, 14.0, 14.0, 14.0]
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import ConfigurationError
from ..plant import FreeCylinder, ParameterSet, Process, SpoolDynamics
from ._logs import Trajectory
from ._pi import FORCE_PI_GAINS, PIGains, force_pi_controller
from ._simulator import SimulationSettings, Simulator

__all__ = [
    "step_profile",
    "ramp_profile",
    "random_ramps",
    "stroke_velocity_schedule",
    "hold_input",
    "free_step_responses",
    "process_force_tracking",
    "FIG2_OPENINGS",
    "FIG4_SETPOINTS",
]

#: Valve openings (%) of the Fig. 2 analogue.
FIG2_OPENINGS: tuple[float, ...] = (5.0, 10.0, 14.0, 20.0, 30.0)
#: Force set-point corners (t [s], F [N]) of the Fig. 4 analogue (F_yield = 4000 N in the paper set).
FIG4_SETPOINTS: tuple[tuple[float, float], ...] = (
    (0.0, 0.0),
    (0.1, 0.0),
    (0.4, 3000.0),
    (0.8, 3000.0),
    (1.2, 5200.0),
    (1.8, 5200.0),
    (2.0, 4400.0),
    (2.6, 4400.0),
)


def step_profile(n: int, *, fs: float, u: float, t_step: float = 0.0, u0: float = 0.0) -> np.ndarray:
    """``u0`` before ``t_step``, ``u`` from then on (``n`` samples at ``fs``)."""
    t = np.arange(n) / fs
    return np.where(t >= t_step - 1e-12, float(u), float(u0))


def ramp_profile(
    n: int, *, fs: float, u_end: float, t_start: float = 0.0, t_end: float | None = None, u0: float = 0.0
) -> np.ndarray:
    """Linear ramp from ``u0`` at ``t_start`` to ``u_end`` at ``t_end`` (default: the last sample)."""
    t = np.arange(n) / fs
    t_end = t[-1] if t_end is None else t_end
    return np.interp(t, [t_start, max(t_end, t_start + 1e-9)], [u0, u_end])


def random_ramps(
    duration: float,
    *,
    fs: float,
    low: float,
    high: float,
    seed: int,
    ramp_time: tuple[float, float] = (0.5, 1.5),
    hold_time: tuple[float, float] = (0.2, 0.8),
    start: float | None = None,
) -> np.ndarray:
    """Randomised ramps between levels drawn uniformly in ``[low, high]``, each followed by a hold.

    Returns ``round(duration * fs)`` samples. Deterministic for a given ``seed``.

    Examples
    --------
    >>> r = random_ramps(2.0, fs=100.0, low=1000.0, high=5000.0, seed=1)
    >>> r.shape, bool(r.min() >= 1000.0 and r.max() <= 5000.0)
    ((200,), True)
    """
    if not high > low:
        raise ConfigurationError(f"random_ramps needs high > low, got {low}, {high}")
    rng = np.random.default_rng(seed)
    n = round(duration * fs)
    times, levels = [0.0], [float(rng.uniform(low, high)) if start is None else float(start)]
    while times[-1] < duration:
        times.append(times[-1] + rng.uniform(*ramp_time))
        levels.append(float(rng.uniform(low, high)))
        times.append(times[-1] + rng.uniform(*hold_time))
        levels.append(levels[-1])
    return np.interp(np.arange(n) / fs, times, levels)


def stroke_velocity_schedule(
    duration: float,
    *,
    fs: float,
    speed: float,
    x0: float,
    x_limit: float,
    return_speed: float | None = None,
    accel: float = 0.5,
    start_delay: float = 0.0,
) -> np.ndarray:
    """Velocity set-point that drives between ``-x_limit`` and ``+x_limit`` (m), reversing at the ends.

    Positive strokes at ``speed``, return strokes at ``-return_speed`` (default ``speed``); the
    set-point changes with acceleration ``accel`` (m/s^2). Planned on the integral of the set-point
    itself (the velocity loop tracks it closely), starting at position ``x0``.
    """
    n = round(duration * fs)
    dt = 1.0 / fs
    ret = speed if return_speed is None else return_speed
    v, x, target = 0.0, x0, speed
    out = np.empty(n)
    for k in range(n):
        if k * dt < start_delay:
            out[k] = 0.0
            continue
        # brake early enough to stop at the limit
        brake = v * v / (2 * accel)
        if target > 0 and x + brake >= x_limit:
            target = -ret
        elif target < 0 and x - brake <= -x_limit:
            target = speed
        step = accel * dt
        v = min(v + step, target) if v < target else max(v - step, target)
        x += v * dt
        out[k] = v
    return out


def hold_input(t_src: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Sample-and-hold: the value at ``t_src[i]`` holds until ``t_src[i+1]``."""
    idx = np.searchsorted(np.asarray(t_src), np.asarray(t) + 1e-12, side="right") - 1
    return np.asarray(values)[np.clip(idx, 0, len(values) - 1)]


@dataclasses.dataclass(frozen=True)
class _FreeStep:
    duration: float = 1.0
    t_step: float = 0.05
    x0: float = -0.15


def free_step_responses(
    params: ParameterSet,
    *,
    openings: tuple[float, ...] = FIG2_OPENINGS,
    duration: float = 1.0,
    t_step: float = 0.05,
    x0: float = -0.15,
    settings: SimulationSettings | None = None,
    spool: SpoolDynamics | None = None,
) -> dict[float, Trajectory]:
    """Fig. 2: free cylinder (``F_ext = 0``) from rest at ``x0``, valve steps to each opening.

    Negative openings start from ``-x0`` so the piston does not hit the opposite end stop.
    """
    settings = settings or SimulationSettings()
    sim = Simulator(FreeCylinder(params, spool=spool), settings)
    n = round(duration * settings.fs)
    out = {}
    for u in openings:
        start = x0 if u >= 0 else -x0
        W = np.column_stack([step_profile(n, fs=settings.fs, u=u, t_step=t_step), np.zeros(n)])
        out[u] = sim.run(W, x0=sim.config.state(x=start), metadata={"experiment": f"free step to {u:g} %"})
    return out


def process_force_tracking(
    params: ParameterSet,
    *,
    setpoints: tuple[tuple[float, float], ...] = FIG4_SETPOINTS,
    gains: PIGains = FORCE_PI_GAINS,
    settings: SimulationSettings | None = None,
) -> Trajectory:
    """Fig. 4: the force PI pushes the material; ``F_ext`` follows Eqs. 11-13.

    The set-point (piecewise linear through ``setpoints``) rises below ``F_yield`` (the material
    holds, the piston rests), then above it (the material yields and moves with a lag of
    ``tau_ext``), then settles. The controlled force is the actuator force from the pressures.
    """
    settings = settings or SimulationSettings()
    cfg = Process(params)
    sim = Simulator(cfg, settings)
    ctrl = force_pi_controller(gains, fs=settings.fs)
    duration = setpoints[-1][0]
    n_periods = round(duration * settings.fs / ctrl.period)
    t_ctrl = np.arange(n_periods) * ctrl.period / settings.fs
    ts, fs_ = zip(*setpoints, strict=True)
    F_ref = np.interp(t_ctrl, ts, fs_)
    return sim.run_closed_loop(
        ctrl,
        F_ref[:, None],
        x0=cfg.default_state(),
        reference_channels={"F_ref": np.repeat(F_ref, ctrl.period)},
        metadata={"experiment": "Fig. 4 pushing-force tracking", "controller": "PI"},
    )
