"""The virtual test rig: the paper's plant plus what a real electro-hydraulic rig adds (the "true" plant).

One rig, one class, used by the identification campaign (single-cylinder experiments on one of its
valves), the training data sets (Sec. 3.1) and the closed-loop experiments (Sec. 3.2), so every
learned feedforward meets the plant it was trained on; the models the toolkit derives (reduced
model, θ_phy) only know the nominal parameter set. Two presets (:class:`RigPreset`):

``realistic`` (the default of every command and of ``VirtualRig(params)``)
    Every effect below on, each at a datasheet-typical value (the sources are in
    ``docs/plant-model.md``):

    * valve: spool dynamics (second order, 40 Hz, damping 0.7), a residual overlap (dead band) of
      1 % after the amplifier's compensation, 0.3 % hysteresis, flow gains of the four metering
      edges within a ±5 % tolerance (1.05, 0.97, 0.96, 1.03 for P->A, B->T, P->B, A->T);
    * I/O: the valve command through a 13-bit analog output (0.029 % per count), the pressures from
      0-100 bar transducers with a 0.5 ms lag through a 13-bit input (0.029 bar per count), the
      position from a 5 µm encoder, the speed derived from it over one PLC cycle (4 ms);
    * timing: one control period of transport delay between the controllers and the valves (the
      PLC's isochronous output, and the PLC-NPU exchange of Sec. 2.3); data sets are PLC traces on
      their own clock (1.3 ms offset, 80 ppm drift, 0.1 ms jitter), not in step with the control task;
    * cylinder 2: a discrete velocity PI at the PLC rate on the encoder's speed
      (:class:`~pgnn_casadi.sim.DiscreteVelocityLoop`);
    * supply: a pressure-compensated pump (15 L/min, 3 bar droop) and a 1 L accumulator
      (:class:`~pgnn_casadi.plant.Supply`): the supply pressure droops under flow;
    * noise: 0.3 bar rms on every pressure signal, band-limited at 500 Hz: the pressure ripple at
      the cylinder ports (pump pulsation, valve flow noise) and the transducer's own noise; no noise
      on the encoder, which is quantised instead. This is the effect that puts the PGNN data set's
      persistence MSE at the paper's scale (``docs/plant-model.md``, "Calibration").

``ideal``
    The rig before these effects: the same spool dynamics, white sensor noise (0.1 bar, 0.2 mm/s,
    0.01 mm), exact I/O, no delay, cylinder 2 held by a continuous PI on the true velocity, constant
    supply. It reproduces the toolkit's earlier results.

Examples
--------
>>> from pgnn_casadi.plant import paper_parameters
>>> rig = VirtualRig(paper_parameters())
>>> rig.preset, rig.configuration().input_names
(<RigPreset.REALISTIC: 'realistic'>, ('u', 'u2', 'v_ref'))
>>> VirtualRig.ideal(paper_parameters()).configuration().input_names
('u', 'v_ref')
"""

from __future__ import annotations

import dataclasses
import enum
import functools
from collections.abc import Mapping
from typing import Any

import casadi as ca
import numpy as np

from ..plant import (
    ConfigKind,
    Configuration,
    FreeCylinder,
    ParameterSet,
    PrescribedMotion,
    Rig,
    RigLayout,
    SpoolDynamics,
    Supply,
    ValveEffects,
    VelocityLoop,
    parameter_vector,
)
from ._instruments import Instrumentation, InstrumentChain, SensorNoise, TraceClock
from ._logs import Trajectory
from ._pi import DiscreteVelocityLoop, with_velocity_loop
from ._simulator import Controller, SimulationSettings, Simulator, evaluate

__all__ = ["DEFAULT_SPOOL", "LoopRun", "RigLoop", "RigPreset", "VirtualRig"]

#: Spool dynamics of the virtual rig's valves.
DEFAULT_SPOOL = SpoolDynamics.second_order(40.0, 0.7)

#: The realistic preset's values (see the module docstring).
REALISTIC_VALVE = ValveEffects(overlap_pct=1.0, edge_gains=(1.05, 0.97, 0.96, 1.03), hysteresis_pct=0.3)
REALISTIC_INSTRUMENTS = Instrumentation(
    dac_step_pct=100.0 / 3456.0,
    pressure_step=100.0e5 / 3456.0,
    pressure_range=100.0e5,
    encoder_step=5.0e-6,
    speed_window=0.004,
    transducer_lag=0.5e-3,
    delay_periods=1,
)
#: Pressure signals carry 0.3 bar rms, band-limited at 500 Hz: the pressure ripple at the cylinder ports (pump
#: pulsation, valve flow noise) and the transducer's own noise (repeatability ~0.1 % of 100 bar). With the
#: transducer's noise alone (0.05 bar) the PGNN data set's persistence MSE is ~2.5e-4 %^2, 100 times below the
#: paper's scale; this is the effect that brings it there (docs/plant-model.md, "Calibration").
REALISTIC_NOISE = SensorNoise(pressure=0.3e5, velocity=0.0, position=0.0, bandwidth_hz=500.0)
#: Output rate of the realistic rig's simulations: four sensor samples per 4 ms control period, so
#: the trace and the encoder's speed have the resolution of a PLC's I/O.
REALISTIC_FS = 1000.0


class RigPreset(enum.Enum):
    """The rig presets (values are the CLI names)."""

    REALISTIC = "realistic"  #: every effect on, datasheet-typical (the default)
    IDEAL = "ideal"  #: the rig before the effects (reproduces the earlier results)


@dataclasses.dataclass(frozen=True)
class VirtualRig:
    """The true plant of the experiments; ``VirtualRig(params)`` is the realistic preset.

    Attributes
    ----------
    params
        Physical parameters of both (identical) cylinders.
    spool
        Valve spool dynamics (``None``: ideal valve).
    noise
        Sensor noise (``None``: exact measurements).
    valve_gain
        Multiplier on every valve flow (1: the nominal valve).
    velocity_loop
        Cylinder 2's velocity loop: a :class:`~pgnn_casadi.plant.VelocityLoop` (continuous, on the
        true velocity, inside the plant) or a :class:`~pgnn_casadi.sim.DiscreteVelocityLoop`
        (the PLC's, on the encoder's speed, through the I/O).
    layout
        How the two cylinders are coupled.
    valve
        The valves' overlap, hysteresis and edge gains (``None``: none).
    instruments
        The I/O between controllers and rig (``None``: exact and immediate).
    supply
        Pump and accumulator (``None``: constant ``p_S``).
    trace
        The clock of the PLC trace that records data sets (``None``: logged in step with the control).
    fs
        Output (sensor) rate of simulations on this rig, Hz (``None``: the caller's).
    preset
        The preset this rig was made from (for reports; ``None`` when changed by hand).
    """

    params: ParameterSet
    spool: SpoolDynamics | None = DEFAULT_SPOOL
    noise: SensorNoise | None = REALISTIC_NOISE
    valve_gain: float = 1.0
    velocity_loop: VelocityLoop | DiscreteVelocityLoop = DiscreteVelocityLoop()
    layout: RigLayout = RigLayout.OPPOSED
    valve: ValveEffects | None = REALISTIC_VALVE
    instruments: Instrumentation | None = REALISTIC_INSTRUMENTS
    supply: Supply | None = Supply()
    trace: TraceClock | None = TraceClock()
    fs: float | None = REALISTIC_FS
    preset: RigPreset | None = RigPreset.REALISTIC

    # ------------------------------------------------------------- presets
    @classmethod
    def from_preset(cls, preset: RigPreset, params: ParameterSet, **changes: Any) -> VirtualRig:
        """The rig of a preset, with optional field changes (``preset`` is then cleared)."""
        if preset is RigPreset.REALISTIC:
            rig = cls(params)
        else:
            rig = cls(
                params,
                noise=SensorNoise(),
                velocity_loop=VelocityLoop(),
                valve=None,
                instruments=None,
                supply=None,
                trace=None,
                fs=None,
                preset=RigPreset.IDEAL,
            )
        return dataclasses.replace(rig, preset=None, **changes) if changes else rig

    @classmethod
    def realistic(cls, params: ParameterSet, **changes: Any) -> VirtualRig:
        """The realistic preset (every effect on)."""
        return cls.from_preset(RigPreset.REALISTIC, params, **changes)

    @classmethod
    def ideal(cls, params: ParameterSet, **changes: Any) -> VirtualRig:
        """The ideal preset (the rig before the effects; reproduces the earlier results)."""
        return cls.from_preset(RigPreset.IDEAL, params, **changes)

    def nominal(self) -> VirtualRig:
        """The nominal model on this rig's layout: no spool lag, no noise, no other effect."""
        return dataclasses.replace(
            VirtualRig.ideal(self.params, layout=self.layout), spool=None, noise=None, valve_gain=1.0
        )

    # ------------------------------------------------------------- plant
    @property
    def discrete_velocity_loop(self) -> bool:
        """Whether cylinder 2 is held by the PLC's discrete loop (outside the plant equations)."""
        return isinstance(self.velocity_loop, DiscreteVelocityLoop)

    def configuration(self, kind: ConfigKind = ConfigKind.RIG) -> Configuration:
        """The plant with this rig's valves and supply: the two-cylinder rig, or one of its cylinders
        (``FREE``, ``PRESCRIBED``) for the identification campaign."""
        common = {"spool": self.spool, "valve_effects": self.valve, "supply": self.supply}
        if kind is ConfigKind.RIG:
            if self.discrete_velocity_loop:
                return Rig(self.params, layout=self.layout, external_velocity_loop=True, **common)
            return Rig(self.params, velocity_loop=self.velocity_loop, layout=self.layout, **common)
        if kind is ConfigKind.FREE:
            return FreeCylinder(self.params, **common)
        if kind is ConfigKind.PRESCRIBED:
            return PrescribedMotion(self.params, **common)
        raise ValueError(f"the rig has no {kind.value} configuration")

    def p(self) -> np.ndarray:
        """Model parameter vector of the true plant."""
        return parameter_vector(self.params, valve_gain=self.valve_gain)

    def settings(self, base: SimulationSettings | None = None, *, fs: float | None = None) -> SimulationSettings:
        """Simulation settings on this rig: ``base`` with the rig's sensor rate (or ``fs`` when the rig has none)."""
        base = base or SimulationSettings()
        rate = self.fs if self.fs is not None else (fs if fs is not None else base.fs)
        return dataclasses.replace(base, fs=rate)

    def measurement_noise(self, n: int, *, seed: int, fs: float | None = None) -> dict[str, np.ndarray]:
        """Noise per output channel (empty without sensor noise); ``fs`` for band-limited noise."""
        if self.noise is None:
            return {}
        return self.noise.sample(n, seed=seed, params=self.params, fs=fs)

    def noise_array(self, config: Configuration, n: int, *, seed: int | None, fs: float) -> np.ndarray:
        """The sensor noise as the ``ny x n`` array of ``config``'s outputs (zeros for ``seed=None``)."""
        N = np.zeros((config.output.size1_out(0), n))
        if seed is not None:
            for k, v in self.measurement_noise(n, seed=seed, fs=fs).items():
                if k in config.output_names:
                    N[config.output_index(k)] = v
        return N

    def instrument_chain(
        self, config: Configuration, *, fs: float, commands: tuple[str, ...]
    ) -> InstrumentChain | None:
        """The sensor and actuator chains of this rig for ``config`` (``None`` when the I/O is exact)."""
        ins = self.instruments
        hysteresis = self.valve is not None and self.valve.hysteresis_pct > 0
        if (ins is None or not ins.active) and not hysteresis:
            return None
        return InstrumentChain(config, ins or Instrumentation(), fs=fs, commands=commands, valve=self.valve)

    def describe(self) -> str:
        """One-line description of the rig for metadata."""
        sp = self.spool
        spool = (
            "ideal valve"
            if sp is None
            else f"spool {sp.order.name.lower()} order "
            + (f"tau {sp.tau:g} s" if sp.tau else f"{sp.f_n:g} Hz zeta {sp.zeta:g}")
        )
        noise = "no noise" if self.noise is None else self.noise.describe()
        if self.preset is RigPreset.IDEAL or (self.preset is None and self.instruments is None and self.valve is None):
            noise = (
                "no noise"
                if self.noise is None
                else f"noise p {self.noise.pressure / 1e5:g} bar, v {self.noise.velocity * 1e3:g} mm/s"
            )
            return f"params {self.params.name or self.params.source}, {spool}, {noise}, valve gain {self.valve_gain:g}"
        parts = [f"params {self.params.name or self.params.source}", spool, noise, f"valve gain {self.valve_gain:g}"]
        if self.valve is not None:
            parts.append(
                f"overlap {self.valve.overlap_pct:g} %, hysteresis {self.valve.hysteresis_pct:g} %, edge gains "
                + "/".join(f"{g:g}" for g in self.valve.edge_gains)
            )
        ins = self.instruments
        if ins is not None and ins.active:
            parts.append(
                f"DAC {ins.dac_step_pct:.3g} %, ADC {ins.pressure_step / 1e5:.3g} bar, encoder "
                f"{ins.encoder_step * 1e6:g} um, transducer lag {ins.transducer_lag * 1e3:g} ms, "
                f"delay {ins.delay_periods} period(s)"
            )
        if self.supply is not None:
            parts.append(f"supply {self.supply.Q_max * 60000:g} L/min, droop {self.supply.dp_droop / 1e5:g} bar")
        if self.discrete_velocity_loop:
            parts.append("cylinder 2: discrete velocity PI on the encoder")
        if self.trace is not None:
            parts.append(f"trace offset {self.trace.offset * 1e3:g} ms, drift {self.trace.drift_ppm:g} ppm")
        label = self.preset.value if self.preset is not None else "custom"
        return f"{label} rig: " + ", ".join(parts)

    def effects(self) -> dict[str, str]:
        """Every effect and its value with unit (``summary.json`` ``rig.effects``)."""
        sp, v, s, nz, tr = self.spool, self.valve, self.supply, self.noise, self.trace
        ins = self.instruments or Instrumentation()
        spool = "off" if sp is None else (f"{sp.tau * 1e3:g} ms" if sp.tau else f"{sp.f_n:g} Hz, zeta {sp.zeta:g}")
        supply = (
            "constant p_S"
            if s is None
            else f"pump {s.Q_max * 60000:g} L/min, droop {s.dp_droop / 1e5:g} bar, "
            f"accumulator {s.V_0 * 1e3:g} L at {s.p_0 / 1e5:g} bar"
        )
        trace = (
            "in step with the control"
            if tr is None
            else f"offset {tr.offset * 1e3:g} ms, drift {tr.drift_ppm:g} ppm, jitter {tr.jitter * 1e3:g} ms"
        )
        band = "" if nz is None or nz.bandwidth_hz is None else f", {nz.bandwidth_hz:g} Hz band"
        return {
            "spool": spool,
            "valve_overlap": f"{0.0 if v is None else v.overlap_pct:g} %",
            "valve_hysteresis": f"{0.0 if v is None else v.hysteresis_pct:g} %",
            "valve_edge_gains": "1/1/1/1" if v is None else "/".join(f"{g:g}" for g in v.edge_gains),
            "valve_gain": f"{self.valve_gain:g}",
            "dac_resolution": f"{ins.dac_step_pct:.4g} %",
            "pressure_adc_resolution": f"{ins.pressure_step / 1e5:.4g} bar",
            "encoder_resolution": f"{ins.encoder_step * 1e6:g} um",
            "speed_from_encoder_window": f"{ins.speed_window * 1e3:g} ms",
            "pressure_transducer_lag": f"{ins.transducer_lag * 1e3:g} ms",
            "transport_delay": f"{ins.delay_periods} control period(s)",
            "trace_clock": trace,
            "cylinder2_velocity_loop": "discrete, encoder speed" if self.discrete_velocity_loop else "continuous",
            "supply": supply,
            "pressure_noise": "off" if nz is None else f"{nz.pressure / 1e5:g} bar{band}",
            "velocity_noise": "off" if nz is None else f"{nz.velocity * 1e3:g} mm/s",
            "position_noise": "off" if nz is None else f"{nz.position * 1e3:g} mm",
        }

    # ------------------------------------------------------------- closed loop
    def loop(self, controller: Controller, settings: SimulationSettings) -> RigLoop:
        """Cylinder 1's ``controller`` on this rig, with cylinder 2's loop and the rig's I/O."""
        return RigLoop(self, controller, settings)


@dataclasses.dataclass(frozen=True, eq=False)
class LoopRun:
    """One closed-loop run on the rig (arrays per output sample, commands per control period).

    Attributes
    ----------
    Y
        What the sensors report (``ny x n``): what the PLC sees and a trace records.
    Y_true
        The plant's true outputs (``ny x n``).
    L
        The controller's log signals per sample.
    U
        The commands as computed, per control period (``nu x n_periods``).
    """

    Y: np.ndarray
    Y_true: np.ndarray
    L: np.ndarray
    U: np.ndarray


class RigLoop:
    """A controller of cylinder 1 on the rig, as one CasADi graph over time.

    With the ideal preset (no instrumentation, continuous velocity loop) the graph is
    :meth:`Simulator.closed_loop_horizon` and the true outputs are the reported ones minus the
    additive noise; otherwise it is :meth:`Simulator.closed_loop_io_horizon` with the rig's
    :class:`InstrumentChain` and, on the realistic rig, cylinder 2's discrete velocity loop added to
    the controller (:func:`~pgnn_casadi.sim.with_velocity_loop`).
    """

    def __init__(self, rig: VirtualRig, controller: Controller, settings: SimulationSettings) -> None:
        self.rig = rig
        self.config = rig.configuration()
        self.sim = Simulator(self.config, settings)
        self.fs = settings.fs
        self.base = controller
        ctrl = controller
        if rig.discrete_velocity_loop:
            Ts = controller.period / settings.fs
            sign = -1.0 if rig.layout is RigLayout.OPPOSED else 1.0
            ctrl = with_velocity_loop(controller, rig.velocity_loop, Ts=Ts, sign=sign)
        self.controller = ctrl
        self.chain = rig.instrument_chain(self.config, fs=settings.fs, commands=ctrl.commands)

    @property
    def period(self) -> int:
        """Control period in output samples."""
        return int(self.controller.period)

    def z0(self, x0: np.ndarray, c0: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The loop's initial state from the plant's ``x0`` and cylinder 1's controller state ``c0``."""
        c = np.asarray(c0, dtype=float).ravel()
        if self.rig.discrete_velocity_loop:
            c = np.concatenate([c, [0.0]])
        if self.chain is None:
            return np.concatenate([x0, c])
        W0 = np.zeros(self.config.nw)
        y0 = np.array(self.config.output(x0, W0, p)).ravel()
        return np.concatenate([x0, c, self.chain.a0([0.0] * len(self.controller.commands)), self.chain.s0(y0)])

    @functools.lru_cache(maxsize=8)  # noqa: B019 - loops are few and long-lived
    def horizon(self, n_periods: int) -> ca.Function:
        """``loop(z0, R, W, p, N) -> (Y, Y_true, L, U, z_end)`` over ``n_periods`` control periods."""
        if self.chain is not None:
            return self.sim.closed_loop_io_horizon(self.controller, self.chain, n_periods)
        fn = self.sim.closed_loop_horizon(self.controller, n_periods)
        z0 = ca.MX.sym("z0", fn.size1_in(0))
        R = ca.MX.sym("R", *fn.size_in(1))
        W = ca.MX.sym("W", *fn.size_in(2))
        p = ca.MX.sym("p", *fn.size_in(3))
        N = ca.MX.sym("N", *fn.size_in(4))
        Y, L, U, z_end = fn(z0, R, W, p, N)
        return ca.Function(
            "closed_loop_rig",
            [z0, R, W, p, N],
            [Y, Y - N, L, U, z_end],
            ["z0", "R", "W", "p", "N"],
            ["Y", "Y_true", "L", "U", "z_end"],
        )

    def noise(self, n: int, seed: int | None) -> np.ndarray:
        """The rig's sensor noise as the ``ny x n`` array of the graph (zeros for ``seed=None``)."""
        return self.rig.noise_array(self.config, n, seed=seed, fs=self.fs)

    def run(
        self,
        R: np.ndarray,
        W: np.ndarray,
        *,
        x0: np.ndarray,
        c0: np.ndarray,
        p: np.ndarray | None = None,
        noise_seed: int | None = None,
        N: np.ndarray | None = None,
    ) -> LoopRun:
        """Run ``R`` (``nr x n_periods``) with exogenous inputs ``W`` (``nw x n``)."""
        p = self.rig.p() if p is None else p
        n_periods = R.shape[1]
        N = self.noise(n_periods * self.period, noise_seed) if N is None else N
        Y, Yt, L, U, _ = evaluate(self.horizon(n_periods), self.z0(x0, c0, p), R, W, p, N)
        return LoopRun(Y, Yt, L, U)

    def trajectory_channels(self, run: LoopRun) -> dict[str, np.ndarray]:
        """The reported channels by SI name, the commands as the PLC computed them (held per period)."""
        cfg = self.config
        chans = {name: run.Y[i] for i, name in enumerate(cfg.output_names)}
        held = np.repeat(run.U, self.period, axis=1)
        for j, name in enumerate(self.controller.commands):
            chans[name] = held[j]
        if self.chain is not None and "u" in cfg.output_names:
            chans["u_valve"] = run.Y_true[cfg.output_index("u")]
        return chans

    def trace(self, t: np.ndarray, channels: Mapping[str, np.ndarray], period: float) -> tuple[np.ndarray, dict]:
        """Channels as the rig's PLC trace records them every ``period`` s.

        Without a trace clock the channels are taken at every ``period`` from the first sample (in
        step with the control task: the earlier behaviour); with one, at the trace's instants.
        """
        if self.rig.trace is None:
            step = max(1, round(period * self.fs))
            return t[::step], {k: np.asarray(v)[::step] for k, v in channels.items()}
        return self.rig.trace.sample(t, channels, period)

    def run_log(
        self,
        R: np.ndarray,
        exogenous: Mapping[str, np.ndarray],
        *,
        x0: np.ndarray | None = None,
        c0: np.ndarray | None = None,
        p: np.ndarray | None = None,
        noise_seed: int | None = None,
        reference_channels: Mapping[str, np.ndarray] | None = None,
        metadata: Mapping[str, str] | None = None,
        log_period: float | None = None,
    ) -> Trajectory:
        """A closed-loop run as the PLC logs it: a :class:`~pgnn_casadi.sim.Trajectory`.

        ``R`` is the reference per control period (``nr x n_periods``), ``exogenous`` the other plant
        inputs per sample (e.g. ``{"v_ref": ...}``), ``reference_channels`` extra SI channels per
        sample (e.g. ``{"F_ref": ...}``). The log holds what the sensors report, the commands as the
        controllers computed them and the controllers' log signals; with ``log_period`` it is the
        rig's trace at that period (:meth:`trace`), else every sample.
        """
        cfg = self.config
        p = self.rig.p() if p is None else p
        n = R.shape[1] * self.period
        W = np.zeros((cfg.nw, n))
        for k, v in exogenous.items():
            W[cfg.input_index(k)] = np.broadcast_to(np.asarray(v, dtype=float), (n,))
        x0 = cfg.default_state() if x0 is None else np.asarray(x0, dtype=float)
        c0 = (
            self.controller.c0[: len(self.controller.c0) - (1 if self.rig.discrete_velocity_loop else 0)]
            if c0 is None
            else c0
        )
        res = self.run(R, W, x0=x0, c0=c0, p=p, noise_seed=noise_seed)
        chans = self.trajectory_channels(res)
        for i, name in enumerate(self.controller.log_names):
            if name not in self.controller.commands:
                chans[name] = res.L[i]
        chans.update({k: np.asarray(v, dtype=float) for k, v in (reference_channels or {}).items()})
        t = np.arange(n) / self.fs
        if log_period is not None:
            t, chans = self.trace(t, chans, log_period)
        md = {
            "config": cfg.kind.value,
            "fs_hz": f"{self.fs if log_period is None else 1.0 / log_period:g}",
            "params": cfg.params.name or cfg.params.source,
        }
        md.update(metadata or {})
        return Trajectory.from_si(t, chans, md)
