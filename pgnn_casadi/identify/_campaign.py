"""The virtual-rig identification campaign: the paper's protocol (Sec. 2.1.1, Fig. 2) on a
simulated rig, written as logs plus a job file for ``pgnn-fit identify``.

The "true rig" is one cylinder of the virtual rig (:class:`pgnn_casadi.sim.VirtualRig`, by default
the realistic preset) with the Table 2 values; it has effects the fitted model does not know
exactly, so the fit is not an inverse crime:

* valve spool dynamics of second order, declared in the job as a known effect of the fitted model
  (measured beforehand, e.g. on a valve test bench); not fitted. ``campaign_job_text(...,
  declared_spool=...)`` writes other declarations, e.g. the first-order approximation
  ``tau = 2 zeta / (2 pi f_n)``, to study the effect of a mis-declared spool;
* a finer integration (RK4 step 1/32 ms) than the fitted model's (1/8 ms), with fixed steps
  (``error_control=None``; the fitted model's predictions take fixed steps too);
* the rig's sensors (seeded noise; on the realistic rig also the transducer lag, the ADC, the
  encoder and the speed derived from it, the valve's overlap, hysteresis and edge gains, the command's
  DAC and delay, the supply's droop and a trace clock). The job states the sensors' effective noise.

The committed campaign of ``identification/paper_rig`` was made on :data:`PAPER_RIG_CAMPAIGN`: the
ideal preset with a 60 Hz spool (``zeta = 0.8``) and white noise of 0.05 bar on both pressures,
0.2 mm/s on the velocity and 0.01 mm on the position.

Experiments: valve steps from rest of +-5, 10, 14, 20, 30 % (``F_ext = 0``, 1 s each at 1 kHz,
starting 150 mm from the end stop they move away from), and a blocked-piston pressure test (piston
clamped at mid-stroke; a 2 % opening pressurises one chamber, the valve closes and the pressures
relax through the internal leakage C_i; then the same the other way).

Examples
--------
>>> PAPER_RIG_CAMPAIGN.spool.f_n, PAPER_RIG_CAMPAIGN.noise.pressure
(60.0, 5000.0)
>>> [round(a) for a in STEP_AMPLITUDES]
[5, 10, 14, 20, 30, -5, -10, -14, -20, -30]
"""

from __future__ import annotations

import enum
import math
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..files import OutputDir, atomic_write_text
from ..plant import ConfigKind, FreeCylinder, PrescribedMotion, SpoolDynamics, paper_parameters
from ..sim import SensorNoise, SimulationSettings, Simulator, Trajectory, VirtualRig

__all__ = [
    "BLOCKED_POSITION",
    "CAMPAIGN_NOISE",
    "QUICK_AMPLITUDES",
    "STEP_AMPLITUDES",
    "START_POSITION",
    "CAMPAIGN_FS",
    "CAMPAIGN_MAX_STEP",
    "CONTROL_PERIOD",
    "PAPER_RIG_CAMPAIGN",
    "SpoolChoice",
    "effective_noise",
    "spool_tau",
    "blocked_piston_log",
    "campaign_job_text",
    "make_identification_campaign",
    "step_log",
]

#: Valve step amplitudes (%) of the campaign: positive steps start at -150 mm, negative at +150 mm.
STEP_AMPLITUDES: tuple[float, ...] = (5.0, 10.0, 14.0, 20.0, 30.0, -5.0, -10.0, -14.0, -20.0, -30.0)
#: The reduced set of ``quick=True``.
QUICK_AMPLITUDES: tuple[float, ...] = (10.0, 20.0, -10.0, -20.0)
#: Start position (m) of a positive step; negative steps start at the mirror position.
START_POSITION = -0.15
#: Clamp position (m) of the blocked-piston test.
BLOCKED_POSITION = 0.0

#: Start values of the fit written into the job (far enough from the truth to be a real test).
JOB_INITIAL: dict[str, str] = {
    "sigma": "1200 N*s/m",
    "F_c0": "250 N",
    "F_s0": "150 N",
    "c_s": "0.003 m/s",
    "C_i": "0.003 L/min/bar",
}
JOB_BOUNDS: dict[str, tuple[str, str]] = {"c_s": ("1e-4 m/s", "0.05 m/s"), "F_s0": ("0 N", "3000 N")}


class SpoolChoice(enum.Enum):
    """Which spool model a campaign job declares when none is given explicitly."""

    SAME_AS_RIG = "same_as_rig"


#: Sensor noise of the committed campaign's rig (standard deviations): 0.05 bar, 0.2 mm/s, 0.01 mm.
CAMPAIGN_NOISE = SensorNoise(pressure=5.0e3, velocity=2.0e-4, position=1.0e-5)

#: The rig of the committed campaign (``identification/paper_rig``): the ideal preset with a 60 Hz spool
#: (damping 0.8) and the white noise of :data:`CAMPAIGN_NOISE`.
PAPER_RIG_CAMPAIGN = VirtualRig.ideal(
    paper_parameters(), spool=SpoolDynamics.second_order(60.0, 0.8), noise=CAMPAIGN_NOISE
)

#: The PLC cycle of the step experiments (s): commands change, and pass the rig's I/O, at this period.
CONTROL_PERIOD = 0.004

#: Default logging rate (Hz) and RK4 step (s) of the true rig's simulation (finer than the fitted model's).
CAMPAIGN_FS = 1000.0
CAMPAIGN_MAX_STEP = 1.0 / 32000.0


#: Smallest noise level a campaign job states per channel (an exact simulated channel would otherwise
#: state 0, which a job refuses): 0.001 bar, 0.001 mm/s, 0.0001 mm.
_FLOOR = {"pressure": 100.0, "velocity": 1e-6, "position": 1e-7}


def spool_tau(spool: SpoolDynamics) -> float:
    """First-order approximation of a spool (s): ``2 zeta / omega`` for second order."""
    if spool.n_states == 1:
        return spool.tau
    return 2.0 * spool.zeta / (2.0 * math.pi * spool.f_n)


def _exact_io(rig: VirtualRig) -> bool:
    """The rig measures by additive noise alone (the ideal preset): the campaign's original path."""
    return (
        rig.valve is None
        and rig.supply is None
        and rig.trace is None
        and (rig.instruments is None or not rig.instruments.active)
    )


def effective_noise(rig: VirtualRig) -> SensorNoise:
    """The standard deviations a job should state for the rig's sensors, from its noise and resolutions.

    Quantisation with step ``q`` adds ``q / sqrt(12)``; a speed derived from the encoder over a window
    ``T`` has ``q sqrt(2/12) / T`` (two independent readings).

    Examples
    --------
    >>> round(effective_noise(VirtualRig.realistic(paper_parameters())).velocity * 1e3, 3)
    0.51
    """
    nz = rig.noise or SensorNoise(pressure=0.0, velocity=0.0, position=0.0)
    ins = rig.instruments
    if ins is None or not ins.active:
        return nz
    p = math.hypot(nz.pressure, ins.pressure_step / math.sqrt(12.0))
    x = math.hypot(nz.position, ins.encoder_step / math.sqrt(12.0))
    v = (
        math.hypot(nz.velocity, ins.encoder_step * math.sqrt(2.0 / 12.0) / ins.speed_window)
        if ins.speed_window > 0
        else nz.velocity
    )
    return SensorNoise(pressure=p, velocity=v, position=x)


def _measure(
    rng: np.random.Generator,
    t: np.ndarray,
    Y: np.ndarray,
    names: Sequence[str],
    noise: SensorNoise,
    channels: Sequence[str],
    metadata: dict[str, str],
) -> Trajectory:
    """Additive white noise per channel drawn from ``rng`` (the campaign's original measurement)."""
    sd = {"x": noise.position, "v": noise.velocity, "pA": noise.pressure, "pB": noise.pressure}
    data: dict[str, np.ndarray] = {}
    for c in channels:
        y = Y[:, names.index(c)]
        data[c] = y + rng.normal(0.0, sd[c], y.size) if c in sd else y
    return Trajectory.from_si(t, data, metadata)


def _instrumented(
    rig: VirtualRig,
    kind: ConfigKind,
    u: np.ndarray,
    other: Sequence[np.ndarray],
    x0: dict[str, float],
    *,
    rng: np.random.Generator,
    fs: float,
    max_step: float,
    metadata: dict[str, str],
) -> Trajectory:
    """An open-loop experiment through the rig's I/O: command ``u`` at ``fs`` (with the other inputs),
    simulated four times finer when the rig has a trace clock, measured by its sensors, logged at ``fs``."""
    cfg = rig.configuration(kind)
    over = 4 if rig.trace is not None else 1
    fs_sim = fs * over
    sim = Simulator(cfg, SimulationSettings(fs=fs_sim, max_step=max_step, error_control=None))
    U = np.repeat(u, over)
    n = U.size
    W = np.column_stack([U] + [np.repeat(w, over) for w in other])
    chain = rig.instrument_chain(cfg, fs=fs_sim, commands=("u",))
    period = max(1, round(CONTROL_PERIOD * fs_sim))
    if chain is not None:
        W[:, 0] = chain.actuate_open_loop(U[:, None], period)[:, 0]
    _, Y = sim.run_arrays(W, x0=cfg.state(**x0), p=rig.p())
    noise = rig.measurement_noise(n, seed=int(rng.integers(2**31)), fs=fs_sim)
    if chain is not None:
        Ym = chain.measure_open_loop(Y, noise)
    else:
        Ym = Y.copy()
        for k, v in noise.items():
            if k in cfg.output_names:
                Ym[:, cfg.output_index(k)] += v
    names = cfg.output_names
    chans = {c: Ym[:, names.index(c)] for c in ("x", "v", "pA", "pB")}
    chans["u"] = U
    t_fine = np.arange(n) / fs_sim
    if rig.trace is not None:
        t, chans = rig.trace.sample(t_fine, chans, 1.0 / fs)
    else:
        t = t_fine
    return Trajectory.from_si(t, chans, {**metadata, "rig": rig.describe()})


def step_log(
    rig: VirtualRig,
    amplitude: float,
    *,
    rng: np.random.Generator,
    duration: float = 1.0,
    rest: float = 0.05,
    fs: float = CAMPAIGN_FS,
    max_step: float = CAMPAIGN_MAX_STEP,
) -> Trajectory:
    """A valve step from rest on one cylinder of the rig, as its sensors report it (``F_ext = 0``).

    Parameters
    ----------
    rig
        The virtual rig.
    amplitude
        Valve opening after the step (%); the piston starts at ``START_POSITION`` (mirrored for
        negative steps) so it moves away from the near end stop.
    rng
        Random generator of the sensor noise.
    duration
        Log length after the step (s).
    rest
        Time at rest before the step (s).
    fs, max_step
        Logging rate (Hz) and RK4 step (s) of the rig's simulation.
    """
    n_rest = int(round(rest * fs))
    n = n_rest + int(round(duration * fs))
    u = np.zeros(n)
    u[n_rest:] = amplitude
    x_start = START_POSITION if amplitude > 0 else -START_POSITION
    md = {"config": "free", "fs_hz": f"{fs:g}", "experiment": f"valve step to {amplitude:g} %"}
    if not _exact_io(rig):
        return _instrumented(
            rig, ConfigKind.FREE, u, [np.zeros(n)], {"x": x_start}, rng=rng, fs=fs, max_step=max_step, metadata=md
        )
    cfg = FreeCylinder(rig.params, spool=rig.spool)
    sim = Simulator(cfg, SimulationSettings(fs=fs, max_step=max_step, error_control=None))
    _, Y = sim.run_arrays(np.column_stack([u, np.zeros(n)]), x0=cfg.state(x=x_start), p=rig.p())
    t = np.arange(n) / fs
    md["rig"] = "virtual rig: paper set, second-order spool, sensor noise"
    log = _measure(rng, t, Y, cfg.output_names, rig.noise or SensorNoise(0.0, 0.0, 0.0), ("x", "v", "pA", "pB"), md)
    return log.with_columns(u_pct=u)


def blocked_piston_log(
    rig: VirtualRig,
    *,
    rng: np.random.Generator,
    opening: float = 2.0,
    phase: float = 0.35,
    fs: float = CAMPAIGN_FS,
    max_step: float = CAMPAIGN_MAX_STEP,
) -> Trajectory:
    """A blocked-piston pressure test on one cylinder of the rig (piston clamped, ``v = 0``).

    The valve command is 0, ``+opening``, 0, ``-opening``, 0 (each ``phase`` long, the first
    0.05 s): the open phases pressurise one chamber against the leakage, the closed phases let the
    pressures relax through ``C_i``. The log holds the position, velocity and pressures as measured.
    """
    seg = int(round(phase * fs))
    u = np.concatenate(
        [
            np.zeros(int(round(0.05 * fs))),
            np.full(seg, opening),
            np.zeros(seg),
            np.full(seg, -opening),
            np.zeros(seg),
        ]
    )
    n = u.size
    md = {
        "config": "prescribed",
        "fs_hz": f"{fs:g}",
        "experiment": f"blocked piston at x = {BLOCKED_POSITION * 1e3:g} mm, +-{opening:g} % "
        f"pressurisation and relaxation",
    }
    if not _exact_io(rig):
        return _instrumented(
            rig,
            ConfigKind.PRESCRIBED,
            u,
            [np.full(n, BLOCKED_POSITION), np.zeros(n)],
            {"pA": 5e5, "pB": 5e5},
            rng=rng,
            fs=fs,
            max_step=max_step,
            metadata=md,
        )
    cfg = PrescribedMotion(rig.params, spool=rig.spool)
    sim = Simulator(cfg, SimulationSettings(fs=fs, max_step=max_step, error_control=None))
    W = np.column_stack([u, np.full(n, BLOCKED_POSITION), np.zeros(n)])
    _, Y = sim.run_arrays(W, x0=cfg.state(pA=5e5, pB=5e5), p=rig.p())
    t = np.arange(n) / fs
    md["rig"] = "virtual rig: paper set, second-order spool, sensor noise"
    log = _measure(rng, t, Y, cfg.output_names, rig.noise or SensorNoise(0.0, 0.0, 0.0), ("x", "v", "pA", "pB"), md)
    return log.with_columns(u_pct=u)


def campaign_job_text(
    step_files: Sequence[str],
    blocked_file: str | None,
    *,
    rig: VirtualRig,
    free: Sequence[str] = ("sigma", "F_c0", "F_s0", "c_s", "C_i"),
    title: str = "",
    declared_spool: SpoolDynamics | SpoolChoice | None = SpoolChoice.SAME_AS_RIG,
    stated_noise: SensorNoise | None = None,
) -> str:
    """The job TOML of the campaign (see ``identification/paper_rig/README.md``).

    ``declared_spool`` is the spool model written into the job: ``SpoolChoice.SAME_AS_RIG``
    (default) the rig's own, ``None`` none, or any :class:`SpoolDynamics`. ``stated_noise`` is
    the sensor noise written into ``[noise]`` (default: the rig's effective noise,
    :func:`effective_noise`; give it for noiseless rigs).
    """
    spool = rig.spool if isinstance(declared_spool, SpoolChoice) else declared_spool
    noise = stated_noise if stated_noise is not None else effective_noise(rig)
    # a job states positive levels: an exact channel gets the resolution of the log's number format
    noise = SensorNoise(
        pressure=max(noise.pressure, _FLOOR["pressure"]),
        velocity=max(noise.velocity, _FLOOR["velocity"]),
        position=max(noise.position, _FLOOR["position"]),
    )
    mm = 1e3
    lines = [
        f"# {title}" if title else "# Identification job of the virtual-rig campaign",
        "# written by pgnn_casadi.identify.make_identification_campaign",
        'params = "paper"',
        "free = [" + ", ".join(f'"{f}"' for f in free) + "]",
        "",
        "[initial]  # deliberately off the rig's true values (Table 2)",
    ]
    lines += [f'{k} = "{v}"' for k, v in JOB_INITIAL.items() if k in free]
    lines += ["", "[bounds]"]
    lines += [f'{k} = ["{a}", "{b}"]' for k, (a, b) in JOB_BOUNDS.items() if k in free]
    lines += [
        "",
        "[noise]  # sensor datasheet noise (standard deviations)",
        f'pA_bar = "{noise.pressure / 1e5:g} bar"',
        f'pB_bar = "{noise.pressure / 1e5:g} bar"',
        f'v_mm_s = "{noise.velocity * mm:g} mm/s"',
        f'x_mm = "{noise.position * mm:g} mm"',
        "",
    ]
    if spool is not None and spool.n_states == 1:
        lines += ["[spool]  # known valve dynamics, first order (not fitted)", f'tau = "{spool.tau * 1e3:.6g} ms"', ""]
    elif spool is not None:
        lines += [
            "[spool]  # known valve dynamics, measured on a valve test bench (not fitted)",
            f'f_n = "{spool.f_n:g} Hz"',
            f"zeta = {spool.zeta:g}",
            "",
        ]
    lines += ["[solver]", "max_iter = 400", "", "[simulation]", 'max_step = "0.125 ms"']
    for f in step_files:
        lines += [
            "",
            "[[experiment]]",
            f'file = "{f}"',
            'kind = "free"',
            'fit = ["v_mm_s", "pA_bar", "pB_bar"]',
            'x0 = ["pA", "pB"]                  # rest pressures estimated',
            'initial_state = { v = "0 m/s" }   # the piston starts from rest',
        ]
    if blocked_file is not None:
        lines += [
            "",
            "[[experiment]]",
            f'file = "{blocked_file}"',
            'kind = "prescribed_motion"',
            'fit = ["pA_bar", "pB_bar"]',
            f'inputs = {{ x = "{BLOCKED_POSITION * mm:g} mm", v = "0 m/s" }}  # clamped piston',
            'x0 = "estimate"',
        ]
    return "\n".join(lines) + "\n"


def _step_name(a: float) -> str:
    return f"step_{'p' if a > 0 else 'm'}{abs(a):02.0f}.csv"


def make_identification_campaign(
    out_dir: str | os.PathLike[str],
    *,
    seed: int = 1,
    quick: bool = False,
    force: bool = False,
    rig: VirtualRig | None = None,
    declared_spool: SpoolDynamics | SpoolChoice | None = SpoolChoice.SAME_AS_RIG,
    stated_noise: SensorNoise | None = None,
    fs: float = CAMPAIGN_FS,
    max_step: float = CAMPAIGN_MAX_STEP,
) -> Path:
    """Simulate the campaign on the virtual rig and write logs, ``job.toml`` and ``job_steps.toml``.

    Parameters
    ----------
    out_dir
        Directory to create (refused if it exists, unless ``force``).
    seed
        Seed of the sensor noise.
    quick
        Four step amplitudes of 0.6 s instead of ten of 1 s (for smoke runs).
    force
        Replace the campaign in an existing directory; its other files (a README, scripts) are
        kept. The directory is published whole (:class:`~pgnn_casadi.files.OutputDir`).
    rig
        The virtual rig (default: the realistic preset with the paper's parameters;
        :data:`PAPER_RIG_CAMPAIGN` made the committed campaign). The realistic preset's valve
        overlap, hysteresis and edge tolerances are not in the fitted model: fitted with the job
        written here, its campaign ends far from the truth (``quick=True``, 40 noise seeds: sigma
        +131 to +142 %, C_i +177 to +179 %, F_c0 -23 to -27 %, variance factor about 81; identification
        guide, limits); the fit's balance checks flag it, and the pre-fit, which needs no valve
        model, is within a few percent (``identification/rig_effects/``). ``VirtualRig.ideal(...)``
        or :data:`PAPER_RIG_CAMPAIGN` give campaigns the model can fit.
    declared_spool, stated_noise
        Spool model and sensor noise written into the jobs (see :func:`campaign_job_text`).
    fs, max_step
        Logging rate (Hz) and RK4 step (s) of the rig's simulation.

    Returns
    -------
    Path
        Path of ``job.toml`` (steps and blocked-piston test); ``job_steps.toml`` beside it uses
        the steps only.
    """
    rig = rig if rig is not None else VirtualRig.realistic(paper_parameters())
    rng = np.random.default_rng(seed)
    amps = QUICK_AMPLITUDES if quick else STEP_AMPLITUDES
    duration = 0.6 if quick else 1.0
    with OutputDir(out_dir, force=force) as od:
        tmp = od.path
        files = []
        for a in amps:
            name = _step_name(a)
            step_log(rig, a, rng=rng, duration=duration, fs=fs, max_step=max_step).write(tmp / name)
            files.append(name)
        blocked = blocked_piston_log(rig, rng=rng, phase=0.25 if quick else 0.35, fs=fs, max_step=max_step)
        blocked.write(tmp / "blocked.csv")
        atomic_write_text(
            tmp / "job.toml",
            campaign_job_text(
                files,
                "blocked.csv",
                rig=rig,
                declared_spool=declared_spool,
                stated_noise=stated_noise,
                title="Virtual-rig campaign: valve steps from rest and a blocked-piston test",
            ),
        )
        atomic_write_text(
            tmp / "job_steps.toml",
            campaign_job_text(
                files,
                None,
                rig=rig,
                declared_spool=declared_spool,
                stated_noise=stated_noise,
                title="Virtual-rig campaign, step responses only (no blocked-piston test)",
            ),
        )
        if od.target.is_dir():  # keep what is not the campaign's own (a README, scripts, ...)
            for f in od.target.iterdir():
                if not (tmp / f.name).exists():
                    (shutil.copytree if f.is_dir() else shutil.copy2)(f, tmp / f.name)
    out = od.target
    return out / "job.toml"
