"""The rig's instrumentation: sensors, the PLC's I/O between controllers and valves, its trace.

What a controller on a real rig sees and commands is not the plant's state and input:

* **sensors** (:class:`SensorNoise`, :class:`Instrumentation`): pressure transducers with a lag
  and band-limited noise, read through an ADC of finite resolution; the position from an encoder
  of finite resolution, the speed derived from it over one PLC cycle (there is no speed sensor);
  the forces computed from the measured pressures, as on the PLC;
* **actuator side** (:class:`Instrumentation`): the valve command through a DAC of finite
  resolution, one control period of transport delay (the PLC-NPU exchange of Sec. 2.3), and the
  valve's hysteresis (:class:`~pgnn_casadi.plant.ValveEffects`);
* **the PLC trace** (:class:`TraceClock`): a log sampled on its own clock, with an offset, drift
  and jitter against the control task, recording the PLC's variables as they were at each instant.

The sensor and actuator chains are CasADi Functions (:class:`InstrumentChain`), so the closed loop
stays one graph over time; the trace is applied to a finished simulation (it feeds nothing back).

Examples
--------
>>> from pgnn_casadi.plant import paper_parameters
>>> noise = SensorNoise(bandwidth_hz=100.0)
>>> n = noise.sample(20_000, seed=0, params=paper_parameters(), fs=1000.0)
>>> round(float(n["pA"].std() / noise.pressure), 1)  # coloured, same standard deviation
1.0
>>> TraceClock(offset=0.0013).timestamps(3, 0.004).round(4).tolist()
[0.0013, 0.0053, 0.0093]
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ..plant import Configuration, ParameterSet, ValveEffects

__all__ = ["InstrumentChain", "Instrumentation", "SensorNoise", "TraceClock"]

#: Output channels that are absolute pressures read by a transducer.
PRESSURES: tuple[str, ...] = ("pA", "pB", "pA2", "pB2")


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of sensor noise (SI): pressures (Pa), velocity (m/s), position (m).

    Attributes
    ----------
    pressure, velocity, position
        Standard deviation of the noise on each pressure, the velocity and the position channel.
    bandwidth_hz
        ``None``: white noise (one independent value per sample). A frequency: the noise is
        band-limited, a first-order low-pass of white noise at that corner frequency, scaled to the
        same standard deviation (a transducer's electronics and the ADC's anti-aliasing filter do not
        pass white noise).
    """

    pressure: float = 0.1e5
    velocity: float = 0.2e-3
    position: float = 0.01e-3
    bandwidth_hz: float | None = None

    def __post_init__(self) -> None:
        if min(self.pressure, self.velocity, self.position) < 0:
            raise ConfigurationError("sensor noise levels must not be negative")
        if self.bandwidth_hz is not None and not self.bandwidth_hz > 0:
            raise ConfigurationError(f"noise bandwidth must be positive (Hz), got {self.bandwidth_hz!r}")

    def sample(self, n: int, *, seed: int, params: ParameterSet, fs: float | None = None) -> dict[str, np.ndarray]:
        """Noise per output channel for ``n`` samples at ``fs`` Hz (the forces consistent with the pressures).

        White noise draws the channels in a fixed order (pA, pB, pA2, pB2, v, x) from one generator;
        band-limited noise filters those same draws (``fs`` is then required).
        """
        rng = np.random.default_rng(seed)
        out = {k: rng.normal(0.0, self.pressure, n) for k in ("pA", "pB", "pA2", "pB2")}
        out["v"] = rng.normal(0.0, self.velocity, n)
        out["x"] = rng.normal(0.0, self.position, n)
        if self.bandwidth_hz is not None:
            if fs is None:
                raise ConfigurationError("band-limited sensor noise needs the sampling rate fs")
            out = {k: _low_pass(v, self.bandwidth_hz, fs) for k, v in out.items()}
        out["F"] = out["pA"] * params.A_A - out["pB"] * params.A_B
        out["F2"] = out["pA2"] * params.A_A - out["pB2"] * params.A_B
        return out

    def describe(self) -> str:
        """One line for metadata."""
        colour = "white" if self.bandwidth_hz is None else f"{self.bandwidth_hz:g} Hz band-limited"
        return f"noise p {self.pressure / 1e5:g} bar, v {self.velocity * 1e3:g} mm/s ({colour})"


def _low_pass(white: np.ndarray, f_c: float, fs: float) -> np.ndarray:
    """First-order low-pass of white noise at ``f_c``, rescaled to the input's standard deviation.

    ``y[k] = a y[k-1] + (1 - a) w[k]`` with ``a = exp(-2 pi f_c / fs)`` has the stationary variance
    ``(1 - a) / (1 + a)`` times the input's; the output is scaled back by the square root of its
    inverse and started from the stationary distribution.
    """
    a = math.exp(-2.0 * math.pi * f_c / fs)
    if white.size == 0:
        return white
    y = np.empty_like(white)
    gain = math.sqrt((1.0 + a) / (1.0 - a))
    prev = white[0] * math.sqrt((1.0 - a) / (1.0 + a))  # a stationary start (same variance as the output)
    for k, w in enumerate(white):
        prev = a * prev + (1.0 - a) * w
        y[k] = prev
    return y * gain


@dataclasses.dataclass(frozen=True)
class Instrumentation:
    """The PLC's I/O between the controllers and the rig (every effect off by default).

    Attributes
    ----------
    dac_step_pct
        Resolution of the valve command's analog output (% per count); 0: exact.
    pressure_step
        Resolution of the pressure inputs (Pa per count); 0: exact.
    pressure_range
        Full scale of the pressure transducers (Pa): readings saturate at 0 and at this value.
    encoder_step
        Resolution of the position encoder (m per count); 0: exact.
    speed_window
        The speed is derived from the encoder over this window (s): ``(x[t] - x[t - window]) /
        window``; 0: the rig reports the (noisy) velocity directly, as a speed sensor would.
    transducer_lag
        First-order time constant (s) of the pressure transducers; 0: none.
    delay_periods
        Transport delay between the controller and the valve (control periods); the command
        computed at instant ``k`` reaches the valve at ``k + delay_periods``.
    """

    dac_step_pct: float = 0.0
    pressure_step: float = 0.0
    pressure_range: float = 100.0e5
    encoder_step: float = 0.0
    speed_window: float = 0.0
    transducer_lag: float = 0.0
    delay_periods: int = 0

    def __post_init__(self) -> None:
        if min(self.dac_step_pct, self.pressure_step, self.encoder_step, self.speed_window, self.transducer_lag) < 0:
            raise ConfigurationError("instrumentation resolutions, windows and lags must not be negative")
        if not self.pressure_range > 0:
            raise ConfigurationError(f"pressure_range must be positive (Pa), got {self.pressure_range!r}")
        if self.delay_periods not in range(0, 5):
            raise ConfigurationError(f"delay_periods must be 0..4, got {self.delay_periods!r}")

    @property
    def active(self) -> bool:
        """Whether anything differs from exact, immediate I/O."""
        return self != Instrumentation()


@dataclasses.dataclass(frozen=True)
class TraceClock:
    """A PLC trace sampled on its own clock, not in step with the control task.

    The trace's timestamps are its own nominal clock ``offset + k T`` (what a trace tool records);
    the instants at which it actually samples drift against the control task by ``drift_ppm`` and
    jitter by ``jitter`` (standard deviation, s). At each instant it records each channel's latest
    value (sample-and-hold: a PLC variable between its updates, a sensor between its conversions).

    Attributes
    ----------
    offset
        Start of the trace relative to the control task's first instant (s).
    drift_ppm
        Rate error of the trace clock against the control task (parts per million).
    jitter
        Standard deviation of the sampling instants (s).
    seed
        Seed of the jitter.
    """

    offset: float = 0.0013
    drift_ppm: float = 80.0
    jitter: float = 0.1e-3
    seed: int = 0

    def __post_init__(self) -> None:
        if self.offset < 0 or self.jitter < 0:
            raise ConfigurationError("the trace offset and jitter must not be negative")

    def timestamps(self, n: int, period: float) -> np.ndarray:
        """The logged times: ``offset + k period``."""
        return self.offset + np.arange(n) * period

    def instants(self, n: int, period: float) -> np.ndarray:
        """The actual sampling instants (monotone), in the control task's time."""
        rng = np.random.default_rng(self.seed)
        t = self.offset + np.arange(n) * period * (1.0 + self.drift_ppm * 1e-6)
        t = t + rng.normal(0.0, self.jitter, n)
        return np.maximum.accumulate(t)

    def sample(
        self, t_fine: np.ndarray, channels: Mapping[str, np.ndarray], period: float
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Resample ``channels`` (on the fine grid ``t_fine``) at the trace's instants.

        Returns the trace's timestamps and the held values; the trace ends before the simulation.
        """
        t_end = t_fine[-1] - 3.0 * self.jitter - self.offset
        n = int(np.floor(t_end / (period * (1.0 + self.drift_ppm * 1e-6)))) if t_end > 0 else 0
        inst = self.instants(n, period)
        idx = np.clip(np.searchsorted(t_fine, inst, side="right") - 1, 0, len(t_fine) - 1)
        return self.timestamps(n, period), {k: np.asarray(v)[idx] for k, v in channels.items()}


def _quantise(x: ca.SX, step: float) -> ca.SX:
    return x if step <= 0 else step * ca.floor(x / step + 0.5)


class InstrumentChain:
    """The sensor and actuator chains of one configuration as CasADi Functions.

    Parameters
    ----------
    config
        The plant configuration (its output and input names).
    instruments
        The I/O effects.
    fs
        Output (sensor) rate (Hz).
    commands
        The plant inputs driven by the controllers (``("u",)``, or ``("u", "u2")`` on the rig).
    valve
        The valves' effects (only ``hysteresis_pct`` is applied here).

    Notes
    -----
    ``sensor(y, n, s) -> (y_meas, s_next)`` runs once per output sample: transducer lag (exact
    discretisation of the first-order lag for a signal held over the sample), + noise, saturation
    to the transducer's range, ADC quantisation; the encoder quantises the position; the speed is
    the encoder's difference over ``speed_window`` (a ring buffer in ``s``); the forces are
    recomputed from the measured pressures.

    ``actuator(u, a) -> (u_valve, a_next)`` runs once per control period: DAC quantisation (with
    the valve range), ``delay_periods`` of delay, then the valve's hysteresis (play operator).
    """

    def __init__(
        self,
        config: Configuration,
        instruments: Instrumentation,
        *,
        fs: float,
        commands: Sequence[str],
        valve: ValveEffects | None = None,
    ) -> None:
        self.config = config
        self.instruments = instruments
        self.fs = fs
        self.commands = tuple(commands)
        self.hysteresis = 0.0 if valve is None else valve.hysteresis_pct
        names = config.output_names
        self._names = names
        self._pressures = [names.index(k) for k in PRESSURES if k in names]
        win = instruments.speed_window
        self.window = round(win * fs) if win > 0 else 0
        if win > 0 and (self.window < 1 or abs(self.window - win * fs) > 1e-6):
            raise ConfigurationError(
                f"the speed window {win} s must be a whole number of samples at {fs} Hz (the sensor rate)"
            )

    # ------------------------------------------------------------- sensors
    @property
    def ns(self) -> int:
        """Size of the sensor state: pressure-lag states, then the encoder's ring buffer."""
        return (len(self._pressures) if self.instruments.transducer_lag > 0 else 0) + self.window

    def s0(self, y0: np.ndarray) -> np.ndarray:
        """Sensor state of a rig at rest with true outputs ``y0``."""
        parts = []
        if self.instruments.transducer_lag > 0:
            parts.append([y0[i] for i in self._pressures])
        if self.window:
            x_q = _q_num(float(y0[self._names.index("x")]), self.instruments.encoder_step)
            parts.append([x_q] * self.window)
        return np.concatenate([np.asarray(p, dtype=float) for p in parts]) if parts else np.zeros(0)

    def sensor(self) -> ca.Function:
        """``sensor(y, n, s) -> (y_meas, s_next)`` (see the class notes)."""
        ins = self.instruments
        ny = len(self._names)
        y = ca.SX.sym("y", ny)
        n = ca.SX.sym("n", ny)
        s = ca.SX.sym("s", self.ns)
        rows = [y[i] for i in range(ny)]
        s_next = []
        k = 0
        if ins.transducer_lag > 0:
            a = math.exp(-1.0 / (self.fs * ins.transducer_lag))
            for i in self._pressures:
                lagged = a * s[k] + (1.0 - a) * y[i]
                s_next.append(lagged)
                rows[i] = lagged
                k += 1
        for i in range(ny):
            rows[i] = rows[i] + n[i]
        for i in self._pressures:
            rows[i] = _quantise(ca.fmin(ca.fmax(rows[i], 0.0), ins.pressure_range), ins.pressure_step)
        names = self._names
        if "x" in names:
            ix = names.index("x")
            rows[ix] = _quantise(rows[ix], ins.encoder_step)
            if self.window:
                buf = [s[k + j] for j in range(self.window)]
                if "v" in names:
                    rows[names.index("v")] = (rows[ix] - buf[0]) / (self.window / self.fs)
                s_next += buf[1:] + [rows[ix]]
        p = self.config.params
        for f, (a_, b_) in (("F", ("pA", "pB")), ("F2", ("pA2", "pB2"))):
            if f in names and a_ in names and b_ in names:
                rows[names.index(f)] = rows[names.index(a_)] * p.A_A - rows[names.index(b_)] * p.A_B
        return ca.Function(
            "sensor", [y, n, s], [ca.vertcat(*rows), ca.vertcat(*s_next)], ["y", "n", "s"], ["y_meas", "s_next"]
        )

    # ------------------------------------------------------------- actuator
    @property
    def na(self) -> int:
        """Size of the actuator state: the delay line, then the hysteresis (per command)."""
        nu = len(self.commands)
        return nu * self.instruments.delay_periods + (nu if self.hysteresis > 0 else 0)

    def a0(self, u0: Sequence[float]) -> np.ndarray:
        """Actuator state of a valve held at ``u0`` (one value per command)."""
        u0 = [_q_num(float(v), self.instruments.dac_step_pct) for v in u0]
        state = list(u0) * self.instruments.delay_periods + (list(u0) if self.hysteresis > 0 else [])
        return np.asarray(state, dtype=float)

    def actuator(self) -> ca.Function:
        """``actuator(u, a) -> (u_valve, a_next)`` (see the class notes)."""
        ins = self.instruments
        nu = len(self.commands)
        u = ca.SX.sym("u", nu)
        a = ca.SX.sym("a", self.na)
        q = ca.vertcat(*[_quantise(ca.fmin(ca.fmax(u[i], -100.0), 100.0), ins.dac_step_pct) for i in range(nu)])
        d = ins.delay_periods
        if d:
            line = [a[j * nu : (j + 1) * nu] for j in range(d)]
            applied = line[0]
            line_next = line[1:] + [q]
        else:
            applied, line_next = q, []
        parts = list(line_next)
        if self.hysteresis > 0:
            h = a[d * nu : (d + 1) * nu]
            half = 0.5 * self.hysteresis
            h_next = ca.fmin(ca.fmax(h, applied - half), applied + half)
            parts.append(h_next)
            out = h_next
        else:
            out = applied
        a_next = ca.vertcat(*parts) if parts else ca.SX(0, 1)
        return ca.Function("actuator", [u, a], [out, a_next], ["u", "a"], ["u_valve", "a_next"])

    def actuate_open_loop(self, u: np.ndarray, period: int) -> np.ndarray:
        """The valve's input for a command sequence ``u`` (``n x nu``, held over ``period`` samples)."""
        f = self.actuator()
        u = np.atleast_2d(np.asarray(u, dtype=float))
        a = self.a0(u[0])
        out = np.empty_like(u)
        for k in range(0, len(u), period):
            v, a = f(u[k], a)
            out[k : k + period] = np.array(v).ravel()
            a = np.array(a).ravel()
        return out

    def measure_open_loop(self, Y: np.ndarray, noise: Mapping[str, np.ndarray]) -> np.ndarray:
        """What the sensors report for true outputs ``Y`` (``n x ny``) with additive ``noise``."""
        n = Y.shape[0]
        N = np.zeros_like(Y)
        for k, v in noise.items():
            if k in self._names:
                N[:, self._names.index(k)] = v[:n]
        sensor = self.sensor()
        s = self.s0(Y[0])
        acc = sensor.mapaccum("measure", n, [2], [1]) if self.ns else None
        if acc is None:
            return np.array(sensor.map(n)(Y.T, N.T, np.zeros((0, n)))[0]).T
        Ym, _ = acc(Y.T, N.T, s)
        return np.array(Ym).T


def _q_num(x: float, step: float) -> float:
    return x if step <= 0 else step * math.floor(x / step + 0.5)
