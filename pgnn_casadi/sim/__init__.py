"""Simulation: the fixed-step simulator, the experiment-log format, the rig's PLC controllers and
instrumentation, the experiment protocols and the virtual two-cylinder rig.

:class:`Simulator` integrates a configuration of :mod:`pgnn_casadi.plant` with a fixed-step
:class:`Integrator` (RK4 by default, or stiff-aware: ETDRK4, Rosenbrock) under a CasADi ``mapaccum``
and returns a :class:`Trajectory`, the in-memory form of the CSV log format (:func:`read_log`,
:func:`write_log`). :class:`VirtualRig` is the one true plant of every
experiment, with the presets ``realistic`` (default) and ``ideal`` (:class:`RigPreset`).
"""

from ._compile import c_source, cache_dir, cached_library, compiler, find_library, library_path
from ._instruments import Instrumentation, InstrumentChain, SensorNoise, TraceClock
from ._logs import CHANNELS, Channel, Trajectory, channel_for, read_log, write_log
from ._pi import FORCE_PI_GAINS, DiscretePI, DiscreteVelocityLoop, PIGains, force_pi_controller, with_velocity_loop
from ._protocols import (
    FIG2_OPENINGS,
    FIG4_SETPOINTS,
    free_step_responses,
    hold_input,
    process_force_tracking,
    ramp_profile,
    random_ramps,
    step_profile,
    stroke_velocity_schedule,
)
from ._rig import DEFAULT_SPOOL, LoopRun, RigLoop, RigPreset, VirtualRig
from ._simulator import (
    STATE_SCALES,
    Controller,
    EmbeddedPair,
    ErrorControl,
    Integrator,
    SimulationSettings,
    Simulator,
    evaluate,
    jit_options,
    rk4_step,
    state_scale,
)

__all__ = [
    "c_source",
    "cache_dir",
    "cached_library",
    "compiler",
    "find_library",
    "library_path",
    "with_velocity_loop",
    "RigPreset",
    "RigLoop",
    "LoopRun",
    "DiscreteVelocityLoop",
    "TraceClock",
    "Instrumentation",
    "InstrumentChain",
    "CHANNELS",
    "DEFAULT_SPOOL",
    "FIG2_OPENINGS",
    "FIG4_SETPOINTS",
    "FORCE_PI_GAINS",
    "Channel",
    "Controller",
    "EmbeddedPair",
    "ErrorControl",
    "Integrator",
    "STATE_SCALES",
    "DiscretePI",
    "PIGains",
    "SensorNoise",
    "SimulationSettings",
    "Simulator",
    "Trajectory",
    "VirtualRig",
    "channel_for",
    "force_pi_controller",
    "free_step_responses",
    "evaluate",
    "hold_input",
    "jit_options",
    "process_force_tracking",
    "ramp_profile",
    "random_ramps",
    "read_log",
    "rk4_step",
    "state_scale",
    "step_profile",
    "stroke_velocity_schedule",
    "write_log",
]
