"""Simulation: the fixed-step simulator, the experiment-log format, the rig's PLC controllers,
the experiment protocols and the virtual two-cylinder rig.

:class:`Simulator` integrates a configuration of :mod:`pgnn_casadi.plant` with RK4 under a CasADi
``mapaccum`` and returns a :class:`Trajectory`, the in-memory form of the CSV log format
(:func:`read_log`, :func:`write_log`).
"""

from ._logs import CHANNELS, Channel, Trajectory, channel_for, read_log, write_log
from ._pi import FORCE_PI_GAINS, DiscretePI, PIGains, force_pi_controller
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
from ._rig import DEFAULT_SPOOL, SensorNoise, VirtualRig
from ._simulator import Controller, SimulationSettings, Simulator, jit_options, rk4_step

__all__ = [
    "CHANNELS",
    "DEFAULT_SPOOL",
    "FIG2_OPENINGS",
    "FIG4_SETPOINTS",
    "FORCE_PI_GAINS",
    "Channel",
    "Controller",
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
    "hold_input",
    "jit_options",
    "process_force_tracking",
    "ramp_profile",
    "random_ramps",
    "read_log",
    "rk4_step",
    "step_profile",
    "stroke_velocity_schedule",
    "write_log",
]
