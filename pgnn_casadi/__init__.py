"""pgnn-casadi: physics-guided neural-network feedforward for hydraulic force control.

One subpackage per stage, in the one direction data flows; each stage hands the next a frozen value
and imports only from the stages above it:

=================  ==========================================================================
``plant``          units, parameter sets, valve, symbolic model (Eqs. 1-13), configurations
``sim``            simulator, experiment logs, the rig's PI controllers, protocols, virtual rig
``identify``       least-squares identification of friction and leakage (Sec. 2.1.1), campaign
``reduce``         operating point, reduced models (Eqs. 14-35), discrete inverse (Eqs. 46-50)
``feedforward``    the framework-free feedforward value and its pure CasADi Functions
``learn``          data sets (Sec. 3.1), scaling, torch trainers, model artefacts
``closed_loop``    PI + feedforward controller, experiments 3.2.1/3.2.2, OOD, Monte Carlo
``codegen``        PLC code (C, ST, SCL, PLCopen XML, ONNX), manifest, verification
``plots``          every figure (matplotlib only here)
``pipeline``       ``pgnn-fit reproduce`` and its report
``cli``            ``pgnn-fit``: parse, call one library function, print
=================  ==========================================================================

Beside them, :mod:`pgnn_casadi.errors` (errors and warnings) and :mod:`pgnn_casadi.files` (reading the
user's files, writing outputs safely). The names below are the most used ones, re-exported for
convenience; they are imported on first use, so ``import pgnn_casadi`` is cheap.

Examples
--------
>>> import pgnn_casadi
>>> pgnn_casadi.paper_parameters().A_A
0.001257
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

if TYPE_CHECKING:
    from .errors import PgnnError
    from .plant import (
        MODEL_PARAMETERS,
        PARAMETER_NAMES,
        ConfigKind,
        FreeCylinder,
        ModelOptions,
        OperatingPointSpec,
        ParameterSet,
        PrescribedMotion,
        Process,
        Rig,
        RigLayout,
        SpoolDynamics,
        ValveCharacteristic,
        ValveLaw,
        VelocityLoop,
        load_parameters,
        make_configuration,
        paper_parameters,
        parameter_vector,
    )
    from .sim import Controller, SimulationSettings, Simulator, Trajectory, read_log, write_log

#: Convenience names and the subpackage that owns each, imported on first attribute access.
_LAZY: dict[str, str] = {
    "PgnnError": "errors",
    **{
        name: "plant"
        for name in (
            "MODEL_PARAMETERS",
            "PARAMETER_NAMES",
            "ConfigKind",
            "FreeCylinder",
            "ModelOptions",
            "OperatingPointSpec",
            "ParameterSet",
            "PrescribedMotion",
            "Process",
            "Rig",
            "RigLayout",
            "SpoolDynamics",
            "ValveCharacteristic",
            "ValveLaw",
            "VelocityLoop",
            "load_parameters",
            "make_configuration",
            "paper_parameters",
            "parameter_vector",
        )
    },
    **{
        name: "sim" for name in ("Controller", "SimulationSettings", "Simulator", "Trajectory", "read_log", "write_log")
    },
}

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
    "load_parameters",
    "make_configuration",
    "paper_parameters",
    "parameter_vector",
    "read_log",
    "write_log",
    "__version__",
]


def __getattr__(name: str) -> Any:
    try:
        owner = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"{__name__}.{owner}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
