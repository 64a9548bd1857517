"""The virtual test rig: the paper's plant plus the effects a real rig adds (the "true" plant).

Training data (Sec. 3.1) and the closed-loop experiments (Sec. 3.2) run on the same
:class:`VirtualRig`, so the learned feedforwards meet the plant they were trained on; the models
the toolkit derives (reduced model, theta_phy) only know the nominal parameter set. What the rig
adds by default, and why:

* valve spool dynamics, second order, 40 Hz, damping 0.7 (a typical NG6 proportional valve at small
  amplitudes; the model-based inverse does not know it);
* sensor noise: 0.1 bar (std) on each pressure transducer, 0.2 mm/s on the velocity, 0.01 mm on the
  position; the force is computed from the noisy pressures, as on the PLC.

Examples
--------
>>> from pgnn_casadi.plant import paper_parameters
>>> rig = VirtualRig(paper_parameters())
>>> sorted(rig.noise.sample(3, seed=0, params=rig.params))[:3]
['F', 'F2', 'pA']
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..plant import ParameterSet, Rig, RigLayout, SpoolDynamics, VelocityLoop, parameter_vector

__all__ = ["SensorNoise", "VirtualRig", "DEFAULT_SPOOL"]

#: Spool dynamics of the virtual rig's valves.
DEFAULT_SPOOL = SpoolDynamics.second_order(40.0, 0.7)


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """Standard deviations of white sensor noise (SI): pressures (Pa), velocity (m/s), position (m)."""

    pressure: float = 0.1e5
    velocity: float = 0.2e-3
    position: float = 0.01e-3

    def sample(self, n: int, *, seed: int, params: ParameterSet) -> dict[str, np.ndarray]:
        """Noise per output channel for ``n`` samples (the forces consistent with the pressures)."""
        rng = np.random.default_rng(seed)
        out = {k: rng.normal(0.0, self.pressure, n) for k in ("pA", "pB", "pA2", "pB2")}
        out["v"] = rng.normal(0.0, self.velocity, n)
        out["x"] = rng.normal(0.0, self.position, n)
        out["F"] = out["pA"] * params.A_A - out["pB"] * params.A_B
        out["F2"] = out["pA2"] * params.A_A - out["pB2"] * params.A_B
        return out


@dataclasses.dataclass(frozen=True)
class VirtualRig:
    """The true plant of the experiments: parameters plus spool lag, sensor noise, valve gain.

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
        Gains of cylinder 2's velocity PI.
    """

    params: ParameterSet
    spool: SpoolDynamics | None = DEFAULT_SPOOL
    noise: SensorNoise | None = SensorNoise()
    valve_gain: float = 1.0
    velocity_loop: VelocityLoop = VelocityLoop()
    layout: RigLayout = RigLayout.OPPOSED

    def configuration(self) -> Rig:
        """The rig configuration with this rig's spool dynamics."""
        return Rig(self.params, spool=self.spool, velocity_loop=self.velocity_loop, layout=self.layout)

    def p(self) -> np.ndarray:
        """Model parameter vector of the true plant."""
        return parameter_vector(self.params, valve_gain=self.valve_gain)

    def measurement_noise(self, n: int, *, seed: int) -> dict[str, np.ndarray]:
        """Noise per output channel (empty without sensor noise)."""
        return {} if self.noise is None else self.noise.sample(n, seed=seed, params=self.params)

    def describe(self) -> str:
        """One-line description of the rig for metadata."""
        sp = self.spool
        spool = (
            "ideal valve"
            if sp is None
            else f"spool {sp.order.name.lower()} order "
            + (f"tau {sp.tau:g} s" if sp.tau else f"{sp.f_n:g} Hz zeta {sp.zeta:g}")
        )
        noise = (
            "no noise"
            if self.noise is None
            else f"noise p {self.noise.pressure / 1e5:g} bar, v {self.noise.velocity * 1e3:g} mm/s"
        )
        return f"params {self.params.name or self.params.source}, {spool}, {noise}, valve gain {self.valve_gain:g}"

    def ideal(self) -> VirtualRig:
        """The same rig without spool lag and sensor noise (the nominal model)."""
        return dataclasses.replace(self, spool=None, noise=None, valve_gain=1.0)
