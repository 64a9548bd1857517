"""The virtual-rig identification campaign: the paper's protocol (Sec. 2.1.1, Fig. 2) on a
simulated rig, written as logs plus a job file for ``pgnn-fit identify``.

The "true rig" is the paper's cylinder with the Table 2 values, but it has effects the fitted
model does not know exactly, so the fit is not an inverse crime:

* valve spool dynamics of second order (``f_n = 60 Hz``, ``zeta = 0.8``). The job declares them
  as a known effect of the fitted model (measured beforehand, e.g. on a valve test bench); they are
  not fitted. ``campaign_job_text(..., declared_spool=...)`` writes other declarations, e.g. the
  first-order approximation ``tau = 2 zeta / (2 pi f_n)`` (4.2 ms), to study the effect of a
  mis-declared spool (see ``identification/paper_rig/README.md``);
* a finer integration (RK4 step 1/32 ms) than the fitted model's (1/8 ms);
* seeded white sensor noise: 0.05 bar on both pressures, 0.2 mm/s on the velocity, 0.01 mm on the
  position (the job states these levels as the sensors' datasheet noise).

Experiments: valve steps from rest of +-5, 10, 14, 20, 30 % (``F_ext = 0``, 1 s each at 1 kHz,
starting 150 mm from the end stop they move away from), and a blocked-piston pressure test (piston
clamped at mid-stroke; a 2 % opening pressurises one chamber, the valve closes and the pressures
relax through the internal leakage C_i; then the same the other way).

Examples
--------
>>> rig = CampaignRig()
>>> rig.spool.f_n, rig.noise.pressure
(60.0, 5000.0)
>>> [round(a) for a in STEP_AMPLITUDES]
[5, 10, 14, 20, 30, -5, -10, -14, -20, -30]
"""

from __future__ import annotations

import dataclasses
import enum
import math
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..files import OutputDir, atomic_write_text
from ..plant import FreeCylinder, ParameterSet, PrescribedMotion, SpoolDynamics, paper_parameters
from ..sim import SensorNoise, SimulationSettings, Simulator, Trajectory

__all__ = [
    "BLOCKED_POSITION",
    "CAMPAIGN_NOISE",
    "QUICK_AMPLITUDES",
    "STEP_AMPLITUDES",
    "START_POSITION",
    "SensorNoise",
    "SpoolChoice",
    "CampaignRig",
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


#: Sensor noise of the campaign's rig (standard deviations): 0.05 bar, 0.2 mm/s, 0.01 mm.
CAMPAIGN_NOISE = SensorNoise(pressure=5.0e3, velocity=2.0e-4, position=1.0e-5)


@dataclasses.dataclass(frozen=True)
class CampaignRig:
    """The simulated "true rig" of the identification campaign (free cylinder, one valve).

    It is a separate, simpler object than :class:`pgnn_casadi.sim.VirtualRig` (the
    two-cylinder rig of the training and closed-loop experiments) because identification needs
    single-cylinder experiments; its defaults follow the identification brief (60 Hz spool,
    0.05 bar pressure noise).

    Attributes
    ----------
    params
        True parameter values (default: the paper set, Tables 1-2).
    spool
        True spool dynamics.
    noise
        Sensor noise.
    fs
        Logging rate (Hz).
    max_step
        RK4 step (s) of the true rig's simulation (finer than the fitted model's).
    """

    params: ParameterSet = dataclasses.field(default_factory=paper_parameters)
    spool: SpoolDynamics = SpoolDynamics.second_order(60.0, 0.8)
    noise: SensorNoise = CAMPAIGN_NOISE
    fs: float = 1000.0
    max_step: float = 1.0 / 32000.0

    @property
    def spool_tau(self) -> float:
        """First-order approximation of the spool (s): ``2 zeta / omega`` for second order."""
        if self.spool.n_states == 1:
            return self.spool.tau
        return 2.0 * self.spool.zeta / (2.0 * math.pi * self.spool.f_n)

    def settings(self) -> SimulationSettings:
        """Simulation settings of the true rig."""
        return SimulationSettings(fs=self.fs, max_step=self.max_step)


def _measure(
    rng: np.random.Generator,
    t: np.ndarray,
    Y: np.ndarray,
    names: Sequence[str],
    rig: CampaignRig,
    channels: Sequence[str],
    metadata: dict[str, str],
) -> Trajectory:
    sd = {"x": rig.noise.position, "v": rig.noise.velocity, "pA": rig.noise.pressure, "pB": rig.noise.pressure}
    data: dict[str, np.ndarray] = {}
    for c in channels:
        y = Y[:, names.index(c)]
        data[c] = y + rng.normal(0.0, sd[c], y.size) if c in sd else y
    return Trajectory.from_si(t, data, metadata)


def step_log(
    rig: CampaignRig, amplitude: float, *, rng: np.random.Generator, duration: float = 1.0, rest: float = 0.05
) -> Trajectory:
    """A valve step from rest on the true rig, with sensor noise (``F_ext = 0``).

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
    """
    cfg = FreeCylinder(rig.params, spool=rig.spool)
    sim = Simulator(cfg, rig.settings())
    n_rest = int(round(rest * rig.fs))
    n = n_rest + int(round(duration * rig.fs))
    u = np.zeros(n)
    u[n_rest:] = amplitude
    x_start = START_POSITION if amplitude > 0 else -START_POSITION
    _, Y = sim.run_arrays(np.column_stack([u, np.zeros(n)]), x0=cfg.state(x=x_start))
    t = np.arange(n) / rig.fs
    md = {
        "config": "free",
        "fs_hz": f"{rig.fs:g}",
        "experiment": f"valve step to {amplitude:g} %",
        "rig": "virtual rig: paper set, second-order spool, sensor noise",
    }
    log = _measure(rng, t, Y, cfg.output_names, rig, ("x", "v", "pA", "pB"), md)
    return log.with_columns(u_pct=u)


def blocked_piston_log(
    rig: CampaignRig, *, rng: np.random.Generator, opening: float = 2.0, phase: float = 0.35
) -> Trajectory:
    """A blocked-piston pressure test on the true rig (piston clamped, ``v = 0``).

    The valve command is 0, ``+opening``, 0, ``-opening``, 0 (each ``phase`` long, the first
    0.05 s): the open phases pressurise one chamber against the leakage, the closed phases let the
    pressures relax through ``C_i``. The log holds the (noisy) position, velocity and pressures.
    """
    cfg = PrescribedMotion(rig.params, spool=rig.spool)
    sim = Simulator(cfg, rig.settings())
    seg = int(round(phase * rig.fs))
    u = np.concatenate(
        [
            np.zeros(int(round(0.05 * rig.fs))),
            np.full(seg, opening),
            np.zeros(seg),
            np.full(seg, -opening),
            np.zeros(seg),
        ]
    )
    n = u.size
    W = np.column_stack([u, np.full(n, BLOCKED_POSITION), np.zeros(n)])
    _, Y = sim.run_arrays(W, x0=cfg.state(pA=5e5, pB=5e5))
    t = np.arange(n) / rig.fs
    md = {
        "config": "prescribed",
        "fs_hz": f"{rig.fs:g}",
        "experiment": f"blocked piston at x = {BLOCKED_POSITION * 1e3:g} mm, +-{opening:g} % "
        f"pressurisation and relaxation",
        "rig": "virtual rig: paper set, second-order spool, sensor noise",
    }
    log = _measure(rng, t, Y, cfg.output_names, rig, ("x", "v", "pA", "pB"), md)
    return log.with_columns(u_pct=u)


def campaign_job_text(
    step_files: Sequence[str],
    blocked_file: str | None,
    *,
    rig: CampaignRig,
    free: Sequence[str] = ("sigma", "F_c0", "F_s0", "c_s", "C_i"),
    title: str = "",
    declared_spool: SpoolDynamics | SpoolChoice | None = SpoolChoice.SAME_AS_RIG,
    stated_noise: SensorNoise | None = None,
) -> str:
    """The job TOML of the campaign (see ``identification/paper_rig/README.md``).

    ``declared_spool`` is the spool model written into the job: ``SpoolChoice.SAME_AS_RIG``
    (default) the rig's own, ``None`` none, or any :class:`SpoolDynamics`. ``stated_noise`` is
    the sensor noise written into ``[noise]`` (default: the rig's; give it for noiseless rigs).
    """
    spool = rig.spool if isinstance(declared_spool, SpoolChoice) else declared_spool
    noise = stated_noise if stated_noise is not None else rig.noise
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
    lines += ["[solver]", "max_iter = 100", "", "[simulation]", 'max_step = "0.125 ms"']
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
    rig: CampaignRig | None = None,
    declared_spool: SpoolDynamics | SpoolChoice | None = SpoolChoice.SAME_AS_RIG,
    stated_noise: SensorNoise | None = None,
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
        The virtual rig (default :class:`CampaignRig`).
    declared_spool, stated_noise
        Spool model and sensor noise written into the jobs (see :func:`campaign_job_text`).

    Returns
    -------
    Path
        Path of ``job.toml`` (steps and blocked-piston test); ``job_steps.toml`` beside it uses
        the steps only.
    """
    rig = rig if rig is not None else CampaignRig()
    rng = np.random.default_rng(seed)
    amps = QUICK_AMPLITUDES if quick else STEP_AMPLITUDES
    duration = 0.6 if quick else 1.0
    with OutputDir(out_dir, force=force) as od:
        tmp = od.path
        files = []
        for a in amps:
            name = _step_name(a)
            step_log(rig, a, rng=rng, duration=duration).write(tmp / name)
            files.append(name)
        blocked_piston_log(rig, rng=rng, phase=0.25 if quick else 0.35).write(tmp / "blocked.csv")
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
