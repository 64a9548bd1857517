"""Training data from the virtual rig, following the protocols of Sec. 3.1.

* :func:`pgnn_dataset` (Sec. 3.1.2): cylinder 1 in force mode follows randomised force ramps with a
  plain, untuned PI (no feedforward); cylinder 2 holds 40 mm/s and reverses at the stroke ends;
  sampled at 250 Hz; only the positive-velocity strokes are kept (column ``segment`` numbers them).
* :func:`benchmark_dataset` (Sec. 3.1.1): the steady valve opening of the force-controlled cylinder
  for a grid of piston speeds and forces, produced on the rig (PI to steady state, averaged) and
  cross-checked against a direct steady-state solve of the model with CasADi ``rootfinder``.

The PGNN's pressure signal. The paper trains on the load pressure ``p_L = p_A - p_B`` but feeds
``F_des / A_bar`` in closed loop. On a differential cylinder (area ratio 0.49) those differ by
~30 % (the paper's Fig. 13), so a model trained on ``p_A - p_B`` and driven by ``F_des / A_bar``
would aim at the wrong force. The toolkit therefore trains on the *force-equivalent* load pressure
``p_L,eq = F / A_bar`` (``F`` = actuator force from the pressure sensors), the same quantity it is
given in closed loop; :class:`PressureSignal` selects the paper-literal variant for comparison.

Examples
--------
>>> PressureSignal("force_equivalent")
<PressureSignal.FORCE_EQUIVALENT: 'force_equivalent'>
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import io
import math
import os
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ConfigurationError, LogFormatError
from ..files import atomic_write_text, read_user_text
from ..plant import FreeCylinder, ParameterSet, chamber_pressure_rates, parameter_vector, unpack
from ..sim import (
    FORCE_PI_GAINS,
    PIGains,
    SimulationSettings,
    Trajectory,
    VirtualRig,
    force_pi_controller,
    random_ramps,
    read_log,
    stroke_velocity_schedule,
)

__all__ = [
    "PressureSignal",
    "PgnnProtocol",
    "BenchmarkProtocol",
    "BenchmarkTable",
    "pgnn_dataset",
    "benchmark_dataset",
    "steady_opening",
    "load_pressure",
    "read_benchmark_table",
    "paper_table4",
    "data_hash",
]


class PressureSignal(enum.Enum):
    """Which load pressure the recurrent feedforwards see (see the module docstring)."""

    FORCE_EQUIVALENT = "force_equivalent"  #: F / A_bar (default; consistent with F_des / A_bar)
    MEASURED = "measured"  #: p_A - p_B, as the paper's training data


def load_pressure(tr: Trajectory, params: ParameterSet, signal: PressureSignal) -> np.ndarray:
    """The load-pressure series (Pa) of a log for the chosen :class:`PressureSignal`."""
    if signal is PressureSignal.FORCE_EQUIVALENT:
        if "F_N" in tr:
            return tr["F_N"] / params.A_bar
        return (tr.si("pA") * params.A_A - tr.si("pB") * params.A_B) / params.A_bar
    return tr.si("pA") - tr.si("pB")


@dataclasses.dataclass(frozen=True)
class PgnnProtocol:
    """Settings of the PGNN data protocol (Sec. 3.1.2); defaults follow the paper.

    Attributes
    ----------
    speed
        Velocity of the positive strokes (m/s); the paper's 40 mm/s.
    return_speed
        Velocity of the return strokes (m/s).
    strokes
        Number of positive strokes kept (about 8 s each at 40 mm/s).
    force_range
        Range (N) of the randomised force ramps of cylinder 1.
    fs
        Sampling rate (Hz) of the data set; also the PI rate.
    stroke_margin
        Distance (m) from each end stop at which the stroke reverses.
    gains
        PI gains of the force loop (untuned, no feedforward).
    seed
        Seed of the force ramps.
    """

    speed: float = 0.040
    return_speed: float = 0.040
    strokes: int = 3
    force_range: tuple[float, float] = (1000.0, 5000.0)
    fs: float = 250.0
    stroke_margin: float = 0.008
    gains: PIGains = FORCE_PI_GAINS
    seed: int = 1

    def __post_init__(self) -> None:
        if self.speed <= 0 or self.return_speed <= 0:
            raise ConfigurationError("stroke speeds must be positive")
        if self.strokes < 1:
            raise ConfigurationError("at least one positive stroke is needed")
        lo, hi = self.force_range
        if not 0 <= lo < hi:
            raise ConfigurationError(f"force_range must satisfy 0 <= lo < hi, got {self.force_range}")


def pgnn_dataset(
    rig: VirtualRig,
    protocol: PgnnProtocol | None = None,
    *,
    settings: SimulationSettings | None = None,
    keep_all: bool = False,
) -> Trajectory:
    """Run the PGNN protocol on the virtual rig; return the positive-velocity strokes.

    The returned log (250 Hz by default) has the rig's channels (as the sensors report them, with
    the rig's noise), ``F_ref_N`` and a ``segment`` column numbering the positive strokes (0, 1,
    ...). With ``keep_all`` every sample is returned and ``segment`` is -1 outside the kept strokes.
    """
    proto = protocol or PgnnProtocol()
    params = rig.params
    ctrl = force_pi_controller(proto.gains, fs=proto.fs if rig.fs is None else rig.fs)
    loop = rig.loop(ctrl, rig.settings(settings, fs=proto.fs))
    fs = loop.fs
    cfg = loop.config
    x_limit = 0.5 * params.stroke - proto.stroke_margin
    stroke_time = 2 * x_limit / proto.speed
    return_time = 2 * x_limit / proto.return_speed
    delay = 0.5
    duration = delay + proto.strokes * stroke_time + (proto.strokes - 1) * return_time + 1.5
    n = round(duration * fs)
    n_periods = n // ctrl.period
    n = n_periods * ctrl.period
    v_ref = stroke_velocity_schedule(
        n / fs,
        fs=fs,
        speed=proto.speed,
        x0=-x_limit,
        x_limit=x_limit,
        return_speed=proto.return_speed,
        start_delay=delay,
    )
    lo, hi = proto.force_range
    F_ref = random_ramps(n_periods * ctrl.period / fs, fs=fs / ctrl.period, low=lo, high=hi, seed=proto.seed, start=lo)
    tr = loop.run_log(
        F_ref[None, :],
        {"v_ref": v_ref},
        x0=cfg.state(x=-x_limit),
        noise_seed=proto.seed + 1000,
        reference_channels={"F_ref": np.repeat(F_ref, ctrl.period)},
        metadata={
            "kind": "pgnn",
            "protocol": _describe(proto),
            "rig": rig.describe(),
            "pressure_signal_default": PressureSignal.FORCE_EQUIVALENT.value,
        },
        log_period=1.0 / proto.fs,
    )
    seg = _positive_segments(tr["v2_mm_s"] * 1e-3, tr.si("v"), proto.speed, proto.strokes)
    tr = tr.with_columns(segment=seg)
    return tr if keep_all else tr.select(seg >= 0)


def _positive_segments(v_ref: np.ndarray, v: np.ndarray, speed: float, strokes: int) -> np.ndarray:
    """Number the runs where the set-point is the full positive speed and the piston moves forward."""
    keep = (v_ref >= speed * (1 - 1e-9)) & (v > 0)
    seg = np.full(v.shape, -1.0)
    k, i, n = 0, 0, len(v)
    while i < n and k < strokes:
        if keep[i]:
            j = i
            while j < n and keep[j]:
                j += 1
            if j - i > 10:
                seg[i:j] = k
                k += 1
            i = j
        else:
            i += 1
    return seg


def _describe(proto: PgnnProtocol) -> str:
    return (
        f"speed {proto.speed * 1e3:g} mm/s, return {proto.return_speed * 1e3:g} mm/s, "
        f"{proto.strokes} strokes, forces {proto.force_range[0]:g}..{proto.force_range[1]:g} N, "
        f"{proto.fs:g} Hz, PI kp {proto.gains.kp:g} %/N ki {proto.gains.ki:g} %/(N s), seed "
        f"{proto.seed}"
    )


# ----------------------------------------------------------------------------- benchmark data
@dataclasses.dataclass(frozen=True)
class BenchmarkProtocol:
    """Grid and settling of the benchmark data protocol (Sec. 3.1.1).

    Attributes
    ----------
    speeds
        Piston speeds (m/s) held by the velocity-mode cylinder.
    forces
        Force set-points (N) of the force-mode cylinder.
    settle, average
        Time (s) simulated per grid point and the final window averaged for the steady opening.
    fs
        Sampling rate (Hz) of the rig runs (the PI runs every sample at 250 Hz).
    """

    speeds: tuple[float, ...] = tuple(np.round(np.arange(5, 55, 5) * 1e-3, 6))
    forces: tuple[float, ...] = tuple(np.arange(500.0, 6001.0, 500.0))
    settle: float = 2.0
    average: float = 0.5
    fs: float = 250.0
    gains: PIGains = FORCE_PI_GAINS


@dataclasses.dataclass(frozen=True, eq=False)
class BenchmarkTable:
    """Steady valve openings on a speed x force grid (the benchmark NN's training data).

    Attributes
    ----------
    v, F
        Piston speed (m/s) and force (N) per row.
    u
        Steady valve opening (%) measured on the rig (NaN where the rig could not hold the point).
    u_solve
        Steady opening (%) from the direct steady-state solve (NaN where infeasible).
    """

    v: np.ndarray
    F: np.ndarray
    u: np.ndarray
    u_solve: np.ndarray
    metadata: dict[str, str] = dataclasses.field(default_factory=dict)

    def to_csv_text(self) -> str:
        """The documented table format: ``v_mm_s,F_N,u_pct,u_solve_pct`` with ``#`` metadata."""
        buf = io.StringIO()
        for k, val in self.metadata.items():
            buf.write(f"# {k}: {val}\n")
        buf.write("v_mm_s,F_N,u_pct,u_solve_pct\n")
        for row in zip(self.v * 1e3, self.F, self.u, self.u_solve, strict=True):
            buf.write(",".join(repr(float(x)) for x in row) + "\n")
        return buf.getvalue()

    def write(self, path: str | os.PathLike[str], *, force: bool = False) -> Path:
        """Write the table (atomic; refuses to overwrite without ``force``)."""
        return atomic_write_text(path, self.to_csv_text(), force=force)

    def valid(self) -> np.ndarray:
        """Rows with a finite rig opening."""
        return np.isfinite(self.u)


def read_benchmark_table(path: str | os.PathLike[str]) -> BenchmarkTable:
    """Read a table written by :meth:`BenchmarkTable.write`."""
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"benchmark table {path}: file not found")
    lines = read_user_text(path, "benchmark table", LogFormatError).splitlines()
    md = {}
    rows = []
    header = None
    for n, ln in enumerate(lines, 1):
        s = ln.strip()
        if not s:
            continue
        if s.startswith("#"):
            if ":" in s:
                k, v = s[1:].split(":", 1)
                md[k.strip()] = v.strip()
            continue
        if header is None:
            header = [c.strip() for c in s.split(",")]
            need = ["v_mm_s", "F_N", "u_pct"]
            missing = [c for c in need if c not in header]
            if missing:
                raise LogFormatError(
                    f"benchmark table {path}, line {n}: missing column(s) "
                    f"{', '.join(missing)} (expected v_mm_s,F_N,u_pct[,u_solve_pct])"
                )
            dup = sorted({c for c in header if header.count(c) > 1})
            if dup:
                raise LogFormatError(f"benchmark table {path}, line {n}: duplicate column(s) {', '.join(dup)}")
            continue
        try:
            row = [float(x) if x.strip() else math.nan for x in s.split(",")]
        except ValueError:
            raise LogFormatError(f"benchmark table {path}, line {n}: not a row of numbers") from None
        if len(row) != len(header):
            raise LogFormatError(
                f"benchmark table {path}, line {n}: {len(row)} values, the header has "
                f"{len(header)} columns ({','.join(header)}); give one value per column"
            )
        rows.append(row)
    if header is None or not rows:
        raise LogFormatError(f"benchmark table {path}: no data rows")
    arr = np.array(rows)
    col = {c: arr[:, i] for i, c in enumerate(header)}
    for c in ("v_mm_s", "F_N"):
        bad = np.nonzero(~np.isfinite(col[c]))[0]
        if bad.size:
            raise LogFormatError(
                f"benchmark table {path}: {c} must be a finite number in every row "
                f"(row {int(bad[0]) + 1} of the data has {col[c][bad[0]]}); only u_pct "
                f"may be NaN (a grid point out of reach)"
            )
    if np.any(np.isinf(col["u_pct"])):
        raise LogFormatError(
            f"benchmark table {path}: u_pct holds an infinite value; give the opening "
            f"in %, or NaN (empty) for a grid point out of reach"
        )
    return BenchmarkTable(
        col["v_mm_s"] * 1e-3, col["F_N"], col["u_pct"], col.get("u_solve_pct", np.full(len(arr), np.nan)), md
    )


def steady_opening(params: ParameterSet, v: float, F: float, *, u_guess: float = 12.0) -> float:
    """Valve opening (%) at which the cylinder moving at ``v`` holds actuator force ``F`` in steady state.

    Solves ``dp_A/dt = dp_B/dt = 0`` and ``p_A A_A - p_B A_B = F`` for ``(u, p_A, p_B)`` with CasADi
    ``rootfinder`` (Newton, exact Jacobian). Returns NaN when no solution with pressures between 0 and
    ``p_S`` exists (the force is out of reach at that speed).
    """
    cfg = FreeCylinder(params)
    q = unpack(ca.DM(parameter_vector(params)))
    z = ca.SX.sym("z", 3)  # u [%], pA [bar], pB [bar]
    u, pA, pB = z[0], z[1] * 1e5, z[2] * 1e5
    dpA, dpB, _, _ = chamber_pressure_rates(ca.SX(0.0), ca.SX(v), pA, pB, u, q, params.valve, cfg.options)
    res = ca.vertcat(dpA / params.beta * 1e5, dpB / params.beta * 1e5, (pA * params.A_A - pB * params.A_B - F) / 1e3)
    g = ca.Function("steady_residual", [z], [res], ["z"], ["residual"])
    solver = ca.rootfinder("steady_opening", "newton", g, {"max_iter": 100, "error_on_fail": False})
    pB0 = params.p_T / 1e5 + 3.0
    pA0 = (F + pB0 * 1e5 * params.A_B) / params.A_A / 1e5
    sol = np.array(solver([u_guess, pA0, pB0])).ravel()
    if not solver.stats()["success"] or not np.all(np.isfinite(sol)):
        return float("nan")
    r = np.array(g(sol)).ravel()
    if np.abs(r).max() > 1e-6 or not (0 < sol[1] * 1e5 <= params.p_S and 0 < sol[2] * 1e5 <= params.p_S):
        return float("nan")
    return float(sol[0])


def benchmark_dataset(
    rig: VirtualRig,
    protocol: BenchmarkProtocol | None = None,
    *,
    settings: SimulationSettings | None = None,
    seed: int = 7,
) -> BenchmarkTable:
    """The benchmark grid on the rig (PI to steady state) with the ``rootfinder`` cross-check.

    Rig points whose force did not settle within 2 % of the set-point (out of the valve's reach at
    that speed) are NaN. The cross-check solves the nominal model (no spool lag, no noise), which
    in steady state is the same plant.
    """
    proto = protocol or BenchmarkProtocol()
    params = rig.params
    ctrl = force_pi_controller(proto.gains, fs=proto.fs if rig.fs is None else rig.fs)
    loop = rig.loop(ctrl, rig.settings(settings or SimulationSettings(jit=True), fs=proto.fs))
    fs = loop.fs
    cfg = loop.config
    n_periods = round(proto.settle * fs / ctrl.period)
    n = n_periods * ctrl.period
    n_avg = max(1, round(proto.average * fs))
    vs, Fs, us, uss = [], [], [], []
    for v in proto.speeds:
        ramp = np.minimum(np.arange(n) / fs / 0.3, 1.0) * v
        u_guess = 12.0
        for F in proto.forces:
            F_ref = np.minimum(np.arange(n_periods) * ctrl.period / fs / 0.3, 1.0) * (F - 500.0) + 500.0
            x0 = cfg.state(x=-0.5 * params.stroke + 0.01)
            tr = loop.run_log(F_ref[None, :], {"v_ref": ramp}, x0=x0, noise_seed=seed)
            F_end = tr["F_N"][-n_avg:]
            settled = abs(float(F_end.mean()) - F) <= 0.02 * F and abs(float(tr["u_pct"][-1])) < 99.0
            u_rig = float(tr["u_pct"][-n_avg:].mean()) if settled else float("nan")
            u_sol = steady_opening(params, v, F, u_guess=u_guess)
            if np.isfinite(u_sol):
                u_guess = u_sol
            vs.append(v)
            Fs.append(F)
            us.append(u_rig)
            uss.append(u_sol)
    md = {
        "kind": "benchmark",
        "params": params.name or params.source,
        "rig": rig.describe(),
        "protocol": f"{len(proto.speeds)} speeds x {len(proto.forces)} forces, settle {proto.settle} s, "
        f"average last {proto.average} s, {proto.fs:g} Hz",
    }
    return BenchmarkTable(np.array(vs), np.array(Fs), np.array(us), np.array(uss), md)


def paper_table4() -> BenchmarkTable:
    """The paper's Table 4 (only part of its benchmark set is printed), as a table."""
    path = Path(__file__).with_name("data") / "paper_table4_valve_opening.csv"
    rows = [ln for ln in path.read_text(encoding="utf-8").splitlines() if ln and not ln.startswith("#")]
    header = rows[0].split(",")
    speeds = [float(h[1:].split("_")[0]) * 1e-3 for h in header[1:]]
    v, F, u = [], [], []
    for ln in rows[1:]:
        vals = [float(x) for x in ln.split(",")]
        for sp, uu in zip(speeds, vals[1:], strict=True):
            v.append(sp)
            F.append(vals[0] * 1e3)
            u.append(uu)
    return BenchmarkTable(np.array(v), np.array(F), np.array(u), np.full(len(u), np.nan), {"kind": "paper Table 4"})


def data_hash(path_or_text: str | os.PathLike[str]) -> str:
    """SHA-256 of a data file (or of text), recorded in model artefacts."""
    p = Path(path_or_text)
    data = p.read_bytes() if p.is_file() else str(path_or_text).encode()
    return hashlib.sha256(data).hexdigest()


_ = read_log
