"""An independent "foreign" rig for testing ``pgnn-fit identify`` on data it did not make.

Nothing here imports pgnn_casadi: the rig is written from the paper's equations (Eqs. 1-9) with
numpy and scipy only, and it differs from the toolkit's model where a real rig would:

* friction: Eq. 9 with a ``tanh(v / v_t)`` sign (``v_t`` = 0.02 mm/s; the piston creeps slowly
  under a force below break-away) instead of the model's Karnopp stick band, integrated by a stiff
  solver (``solve_ivp``, LSODA) instead of fixed-step RK4;
* valve: a datasheet flow table with 0.8 % spool overlap (no flow below 0.8 %), interpolated
  *bilinearly* in ``(u, dp)`` (the model fits a cubic spline in ``(u, sqrt(dp))`` through the same
  table, so it rings a little at the overlap kink and differs between the grid points);
* a second-order valve spool (60 Hz, zeta 0.8, declared in the job as known);
* rest phases before each motion with the valve closed: the chamber pressures, left at random
  values by "the previous test", drift through the internal leakage while friction holds the
  piston;
* sensor noise at datasheet levels: pressures 0.05 bar white noise quantised to 0.01 bar, velocity
  0.2 mm/s white noise, position from a clean encoder quantised to 1 um.

Experiments: :func:`step_campaign` (five valve steps from rest, each after a rest with leakage
drift, and a blocked-piston test) and :func:`stop_and_go` (pulses in both directions with rests
between them). :func:`write_case` writes the logs, the valve table and a job file the way a user
following the manual would (``fit = [v, pA, pB]``, ``x0 = ["pA", "pB"]``, ``v = 0`` at the start,
the clamped piston as ``inputs = { x = ..., v = "0 m/s" }``, sensor noise given).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

BAR = 1e5
LPM = 1.0 / 60000.0

#: Table 1 of the paper (SI).
TABLE1 = {
    "m": 10.0,
    "A_A": 1257e-6,
    "A_B": 616e-6,
    "beta": 1.5e9,
    "p_S": 55e5,
    "p_T": 1e5,
    "V_A0": 2.136283e-4,
    "V_B0": 1.089504e-4,
}
#: Table 2 of the paper (SI; C_i = 0.006 L/(min bar)).
TABLE2 = {"sigma": 2000.0, "F_c0": 400.0, "F_s0": 300.0, "c_s": 1e-3, "C_i": 0.006 * LPM / BAR}
FREE = ("sigma", "F_c0", "F_s0", "c_s", "C_i")
UNITS = {"sigma": "N*s/m", "F_c0": "N", "F_s0": "N", "c_s": "m/s", "C_i": "m^3/(s*Pa)"}

#: Valve table grid and law: progressive spool Q = K (w + r w^2) sqrt(dp) on the opening past the
#: overlap w = u - 0.8 %, K and r as the toolkit's paper valve.
U_GRID = (0, 0.8, 1, 1.5, 2, 3, 4, 5, 6, 8, 10, 12, 14, 16, 18, 20, 25, 30, 40, 50, 60, 70, 80, 90, 100)
DP_GRID = (0, 0.5, 1, 2, 3, 5, 7.5, 10, 15, 20, 25, 30, 40, 50, 60)
OVERLAP = 0.8
K_VALVE = 0.0472497  # L/min / % / sqrt(bar)
R_VALVE = 0.0168381  # 1/%


class Valve(enum.Enum):
    """How the foreign rig's valve computes its flow (the job is given the datasheet table either way)."""

    #: the datasheet table (``U_GRID x DP_GRID``) interpolated bilinearly in ``(u, dp)``: the
    #: study's default, a mismatch of the model like a real valve's
    TABLE = "table"
    #: the law the table samples, evaluated exactly (the job gets the same table: the model's
    #: spline in ``(u, sqrt(dp))`` follows this law between the grid points, except for a little
    #: ringing next to the overlap kink): the valve mismatch removed, a diagnostic of which
    #: mismatch moves the estimates
    LAW = "law"
    #: the datasheet table interpolated by monotone cubics (PCHIP, Fritsch-Carlson) in ``(u, dp)``:
    #: a third interpolant, neither the model's spline nor its linear one (the table is a product
    #: ``a(u) b(dp)``, and PCHIP is scale-invariant, so its tensor product is the product of the
    #: two 1-D interpolants)
    PCHIP = "pchip"


def _law_lpm(u: np.ndarray, dp_bar: np.ndarray) -> np.ndarray:
    w = np.maximum(np.asarray(u, float) - OVERLAP, 0.0)
    return K_VALVE * (w + R_VALVE * w * w) * np.sqrt(np.asarray(dp_bar, float))


def valve_table() -> np.ndarray:
    """``Q_lpm[i, j]`` of one metering edge on ``U_GRID x DP_GRID``."""
    return _law_lpm(np.asarray(U_GRID, float)[:, None], np.asarray(DP_GRID, float)[None, :])


def valve_csv_text() -> str:
    Q = valve_table()
    lines = [
        "# datasheet flow curves of one metering edge, 0.8 % spool overlap (foreign rig)",
        "u_pct,dp_bar,Q_lpm",
    ]
    for i, u in enumerate(U_GRID):
        for j, dp in enumerate(DP_GRID):
            lines.append(f"{u:g},{dp:g},{Q[i, j]:.6f}")
    return "\n".join(lines) + "\n"


@dataclasses.dataclass(frozen=True)
class Noise:
    """Sensor noise (SI standard deviations) and quantisation steps."""

    pressure: float = 0.05 * BAR
    pressure_q: float = 0.01 * BAR
    velocity: float = 0.2e-3
    position_q: float = 1e-6


class ForeignRig:
    """The foreign rig with true parameters ``truth`` (``FREE`` names, SI)."""

    def __init__(
        self,
        truth: dict[str, float],
        *,
        v_t: float = 2e-5,
        f_n: float = 60.0,
        zeta: float = 0.8,
        valve: Valve = Valve.TABLE,
    ):
        self.valve = valve
        self.p = dict(TABLE1)
        self.p.update(truth)
        self.v_t = v_t
        self.wn = 2 * math.pi * f_n
        self.zeta = zeta
        self.f_n = f_n
        self._u = np.asarray(U_GRID, float)
        self._dp = np.asarray(DP_GRID, float) * BAR
        self._Q = valve_table() * LPM
        if valve is Valve.PCHIP:
            from scipy.interpolate import PchipInterpolator

            i = int(np.argmax(self._Q[:, -1]))
            j = int(np.argmax(self._Q[i]))
            # rank one: Q[i, j] = a[i] b[j] with a = Q[:, j] and b = Q[i, :] / Q[i, j]
            self._pchip = (
                PchipInterpolator(self._u, self._Q[:, j]),
                PchipInterpolator(self._dp, self._Q[i, :] / self._Q[i, j]),
            )
            if np.abs(np.outer(self._Q[:, j], self._Q[i, :] / self._Q[i, j]) - self._Q).max() > 1e-9 * self._Q.max():
                raise ValueError("the PCHIP valve needs a table that is a product a(u) b(dp)")

    # ------------------------------------------------------------------ valve
    def edge_flow(self, u: float, dp: float) -> float:
        """Flow across one edge, bilinear in (u, dp) (or the law, :attr:`Valve.LAW`), odd in dp, zero for u <= 0."""
        if u <= 0.0:
            return 0.0
        s = 1.0 if dp >= 0 else -1.0
        if self.valve is Valve.LAW:
            return s * float(_law_lpm(u, abs(dp) / BAR)) * LPM
        if self.valve is Valve.PCHIP:
            a, b = self._pchip
            d = min(abs(dp), self._dp[-1])
            return s * float(a(min(u, self._u[-1]))) * float(b(d))  # clamped at the grid, as the bilinear table
        d = min(abs(dp), self._dp[-1])
        uu = min(u, self._u[-1])
        i = min(int(np.searchsorted(self._u, uu, side="right")) - 1, self._u.size - 2)
        j = min(int(np.searchsorted(self._dp, d, side="right")) - 1, self._dp.size - 2)
        a = (uu - self._u[i]) / (self._u[i + 1] - self._u[i])
        b = (d - self._dp[j]) / (self._dp[j + 1] - self._dp[j])
        Q = self._Q
        q = (
            (1 - a) * (1 - b) * Q[i, j]
            + a * (1 - b) * Q[i + 1, j]
            + (1 - a) * b * Q[i, j + 1]
            + a * b * Q[i + 1, j + 1]
        )
        return s * q

    def flows(self, u: float, pA: float, pB: float) -> tuple[float, float]:
        """``(Q_A into A, Q_B out of B)``."""
        pS, pT = self.p["p_S"], self.p["p_T"]
        if u >= 0:
            return self.edge_flow(u, pS - pA), self.edge_flow(u, pB - pT)
        return -self.edge_flow(-u, pA - pT), -self.edge_flow(-u, pS - pB)

    # ------------------------------------------------------------------ dynamics
    def friction(self, v: float) -> float:
        p = self.p
        return p["sigma"] * v + math.tanh(v / self.v_t) * (p["F_c0"] + p["F_s0"] * math.exp(-abs(v) / p["c_s"]))

    def rhs(self, t: float, s: np.ndarray, u_cmd: float, clamped: bool) -> np.ndarray:
        x, v, pA, pB, us, dus = s
        p = self.p
        QA, QB = self.flows(us, pA, pB)
        VA = p["V_A0"] + p["A_A"] * x
        VB = p["V_B0"] - p["A_B"] * x
        Qi = p["C_i"] * (pA - pB)
        if clamped:
            v_eff, a = 0.0, 0.0
        else:
            F = pA * p["A_A"] - pB * p["A_B"]
            a = (F - self.friction(v)) / p["m"]
            v_eff = v
        dpA = p["beta"] / VA * (QA - Qi - p["A_A"] * v_eff)
        dpB = p["beta"] / VB * (-QB + Qi + p["A_B"] * v_eff)
        ddus = self.wn**2 * (u_cmd - us) - 2 * self.zeta * self.wn * dus
        return np.array([v_eff, a, dpA, dpB, dus, ddus])

    def simulate(self, u: np.ndarray, fs: float, s0: np.ndarray, *, clamped: bool = False) -> np.ndarray:
        """States (n x 6) at the sample times for the sampled command ``u`` (zero-order hold)."""
        n = u.size
        out = np.empty((n, 6))
        out[0] = s0
        s = np.asarray(s0, float)
        dt = 1.0 / fs
        # integrate piecewise over runs of constant command
        k = 0
        scale = np.array([1e-7, 1e-7, 1.0, 1.0, 1e-6, 1e-4])
        while k < n - 1:
            j = k + 1
            while j < n - 1 and u[j] == u[k]:
                j += 1
            t_eval = np.arange(0, j - k + 1) * dt
            sol = solve_ivp(
                self.rhs,
                (0.0, t_eval[-1]),
                s,
                method="LSODA",
                t_eval=t_eval,
                args=(float(u[k]), clamped),
                rtol=1e-7,
                atol=scale,
                max_step=dt,
            )
            if not sol.success:
                raise RuntimeError(f"foreign rig: integration failed: {sol.message}")
            out[k + 1 : j + 1] = sol.y[:, 1:].T
            s = sol.y[:, -1]
            k = j
        if np.any(out[:, 2:4] < 0.2 * BAR):
            raise RuntimeError("foreign rig: a chamber cavitates (pressure below 0.2 bar); use a smaller opening")
        return out

    # ------------------------------------------------------------------ rest pressures
    def rest_pressures(self, rng: np.random.Generator) -> tuple[float, float]:
        """Random chamber pressures that friction holds at rest: |F_act| below 60 % of break-away."""
        p = self.p
        F_break = p["F_c0"] + p["F_s0"]
        while True:
            pA = rng.uniform(8.0, 40.0) * BAR
            F = rng.uniform(-0.6, 0.6) * F_break
            pB = (pA * p["A_A"] - F) / p["A_B"]
            if 3 * BAR < pB < 50 * BAR:
                return pA, pB


def measure(states: np.ndarray, u: np.ndarray, fs: float, rng: np.random.Generator, noise: Noise) -> dict:
    """Log columns (log units) of simulated states with sensor noise."""
    n = u.size
    x = np.round(states[:, 0] / noise.position_q) * noise.position_q
    v = states[:, 1] + rng.normal(0.0, noise.velocity, n)
    pA = np.round((states[:, 2] + rng.normal(0.0, noise.pressure, n)) / noise.pressure_q) * noise.pressure_q
    pB = np.round((states[:, 3] + rng.normal(0.0, noise.pressure, n)) / noise.pressure_q) * noise.pressure_q
    return {
        "t_s": np.arange(n) / fs,
        "u_pct": u,
        "x_mm": x * 1e3,
        "v_mm_s": v * 1e3,
        "pA_bar": pA / BAR,
        "pB_bar": pB / BAR,
    }


def csv_text(cols: dict, comment: str) -> str:
    names = list(cols)
    lines = [f"# {comment}", ",".join(names)]
    fmt = {
        "t_s": "{:.6f}",
        "u_pct": "{:.4g}",
        "x_mm": "{:.3f}",
        "v_mm_s": "{:.4f}",
        "pA_bar": "{:.2f}",
        "pB_bar": "{:.2f}",
    }
    arr = [cols[c] for c in names]
    for k in range(arr[0].size):
        lines.append(",".join(fmt[c].format(a[k]) for c, a in zip(names, arr, strict=True)))
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- experiments
STEP_AMPLITUDES = (6.0, 12.0, 20.0, -8.0, -16.0)


def step_campaign(
    rig: ForeignRig,
    rng: np.random.Generator,
    *,
    fs: float = 1000.0,
    rest: float = 0.3,
    duration: float = 0.8,
    noise: Noise = Noise(),
) -> dict[str, dict]:
    """Five valve steps from rest (each after ``rest`` s of leakage drift) and a blocked-piston test."""
    logs = {}
    nr, nd = int(round(rest * fs)), int(round(duration * fs))
    for a in STEP_AMPLITUDES:
        u = np.r_[np.zeros(nr), np.full(nd, a)]
        pA, pB = rig.rest_pressures(rng)
        x0 = -0.15 if a > 0 else 0.15
        S = rig.simulate(u, fs, np.array([x0, 0.0, pA, pB, 0.0, 0.0]))
        name = f"step_{'p' if a > 0 else 'm'}{abs(a):02.0f}"
        logs[name] = measure(S, u, fs, rng, noise)
    seg = int(round(0.3 * fs))
    u = np.r_[np.zeros(int(0.1 * fs)), np.full(seg, 2.5), np.zeros(2 * seg), np.full(seg, -2.5), np.zeros(2 * seg)]
    S = rig.simulate(u, fs, np.array([0.0, 0.0, 20 * BAR, 20 * BAR, 0.0, 0.0]), clamped=True)
    logs["blocked"] = measure(S, u, fs, rng, noise)
    return logs


def stop_and_go(
    rig: ForeignRig, rng: np.random.Generator, *, seconds: float = 4.0, fs: float = 1000.0, noise: Noise = Noise()
) -> dict[str, dict]:
    """Pulses of random amplitude (4-20 %) in both directions with rests (valve closed) between them.

    Each pulse heads back toward mid-stroke when the piston is more than 60 mm from it, so the
    piston never reaches an end stop. The log starts at rest with random chamber pressures.
    """
    n_total = int(round(seconds * fs))
    pA, pB = rig.rest_pressures(rng)
    s = np.array([rng.uniform(-0.05, 0.05), 0.0, pA, pB, 0.0, 0.0])
    states = [s[None, :]]
    u_all = [np.zeros(1)]
    n = 1
    direction = 1.0 if rng.random() < 0.5 else -1.0
    phase_rest = True
    while n < n_total:
        if phase_rest:
            m = int(rng.uniform(0.2, 0.5) * fs)
            uu = np.zeros(m)
        else:
            m = int(rng.uniform(0.15, 0.4) * fs)
            x = s[0]
            if abs(x) > 0.06:
                direction = -math.copysign(1.0, x)
            amp = rng.uniform(4.0, 20.0)
            uu = np.full(m, direction * amp)
            direction = -direction
        m = min(m, n_total - n)
        u_seg = np.r_[u_all[-1][-1:], uu]
        S = rig.simulate(u_seg[:], fs, s)
        # u_seg[0] is the previous sample's command; the new command starts at the next sample
        states.append(S[1:])
        u_all.append(uu)
        s = S[-1]
        n += m
        phase_rest = not phase_rest
    u = np.concatenate(u_all)
    S = np.vstack(states)
    return {"stop_and_go": measure(S, u, fs, rng, noise)}


def _q(v: float, unit: str) -> str:
    return f'"{v:.6g} {unit}"'


def job_text(
    logs: dict[str, dict], initial: dict[str, float] | None, noise: Noise = Noise(), *, free_valve_gain: bool = False
) -> str:
    """The job a user writes from the manual (``initial`` in SI, or ``None`` for no [initial]).

    ``free_valve_gain`` also fits ``valve_gain`` (a multiplier on every flow of the table), started
    at the datasheet's 1.
    """
    free = FREE + (("valve_gain",) if free_valve_gain else ())
    L = [
        "# foreign rig: a job written from the manual",
        'params = "paper"',
        'valve = "valve.csv"',
        "free = [" + ", ".join(f'"{n}"' for n in free) + "]",
        "",
    ]
    if initial is not None:
        L.append("[initial]")
        L += [f"{n} = {_q(initial[n], UNITS[n])}" for n in FREE]
        if free_valve_gain:
            L.append("valve_gain = 1.0")
        L.append("")
    L += [
        "[noise]",
        f'pA_bar = "{noise.pressure / BAR:g} bar"',
        f'pB_bar = "{noise.pressure / BAR:g} bar"',
        f'v_mm_s = "{noise.velocity * 1e3:g} mm/s"',
        "",
        "[spool]",
        'f_n = "60 Hz"',
        "zeta = 0.8",
        "",
    ]
    for name in logs:
        L += ["[[experiment]]", f'file = "{name}.csv"']
        if name == "blocked":
            L += [
                'kind = "prescribed_motion"',
                'fit = ["pA_bar", "pB_bar"]',
                'inputs = { x = "0 mm", v = "0 m/s" }',
                'x0 = "estimate"',
            ]
        else:
            L += [
                'kind = "free"',
                'fit = ["v_mm_s", "pA_bar", "pB_bar"]',
                'x0 = ["pA", "pB"]',
                'initial_state = { v = "0 m/s" }',
            ]
        L.append("")
    return "\n".join(L)


def random_truth(rng: np.random.Generator) -> dict[str, float]:
    """Table 2 values each scaled by a uniform factor in [0.5, 1.5]."""
    return {n: TABLE2[n] * rng.uniform(0.5, 1.5) for n in FREE}


def random_initial(truth: dict[str, float], rng: np.random.Generator) -> dict[str, float]:
    """Each truth scaled by a log-uniform factor in [1/2, 2]."""
    return {n: truth[n] * math.exp(rng.uniform(-math.log(2), math.log(2))) for n in FREE}


def write_case(
    out: Path,
    kind: str,
    seed: int,
    *,
    with_initial: bool = True,
    seconds: float = 4.0,
    valve: Valve = Valve.TABLE,
    free_valve_gain: bool = False,
) -> dict:
    """Simulate one case (``kind`` "steps" or "stop_and_go") into ``out``; returns its truth and initial values.

    ``valve`` is the rig's valve (:class:`Valve`); the random draws do not depend on it, so a seed
    gives the same truth, initial values, rest pressures and noise with either valve.
    """
    rng = np.random.default_rng(seed)
    truth = random_truth(rng)
    initial = random_initial(truth, rng)
    rig = ForeignRig(truth, valve=valve)
    logs = step_campaign(rig, rng) if kind == "steps" else stop_and_go(rig, rng, seconds=seconds)
    out.mkdir(parents=True, exist_ok=True)
    for name, cols in logs.items():
        (out / f"{name}.csv").write_text(csv_text(cols, f"foreign rig, case {kind} seed {seed}"), encoding="utf-8")
    (out / "valve.csv").write_text(valve_csv_text(), encoding="utf-8")
    job = job_text(logs, initial if with_initial else None, free_valve_gain=free_valve_gain)
    (out / "job.toml").write_text(job, encoding="utf-8")
    return {"truth": truth, "initial": initial}
