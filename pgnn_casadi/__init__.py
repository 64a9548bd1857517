"""pgnn-casadi: physics-guided neural-network feedforward for hydraulic force control.

The stages, in the one direction data flows (each returns a frozen value for the next):
parameters and valve (:mod:`params`, :mod:`valve`) -> symbolic model (:mod:`model`,
:mod:`configs`) -> simulation (:mod:`simulate`, logs in :mod:`logs`) -> identification ->
reduced model and inverse -> learning -> export -> closed loop and code generation.
"""

from __future__ import annotations

from ._version import __version__
from .configs import (
    ConfigKind,
    FreeCylinder,
    PrescribedMotion,
    Process,
    Rig,
    RigLayout,
    SpoolDynamics,
    VelocityLoop,
    make_configuration,
)
from .errors import PgnnError
from .logs import Trajectory, read_log, write_log
from .model import MODEL_PARAMETERS, ModelOptions, parameter_vector
from .params import (
    PARAMETER_NAMES,
    OperatingPointSpec,
    ParameterSet,
    load_parameters,
    paper_parameters,
)
from .simulate import Controller, SimulationSettings, Simulator
from .valve import ValveCharacteristic, ValveLaw

__all__ = [
    "MODEL_PARAMETERS",
    "PARAMETER_NAMES",
    "ConfigKind",
    "Controller",
    "FreeCylinder",
    "ModelOptions",
    "OperatingPointSpec",
    "ParameterSet",
    "PgnnError",
    "PrescribedMotion",
    "Process",
    "Rig",
    "RigLayout",
    "SimulationSettings",
    "Simulator",
    "SpoolDynamics",
    "Trajectory",
    "ValveCharacteristic",
    "ValveLaw",
    "VelocityLoop",
    "__version__",
    "load_parameters",
    "make_configuration",
    "paper_parameters",
    "parameter_vector",
    "read_log",
    "write_log",
]
