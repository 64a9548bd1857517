"""The plant: units, parameter sets, valve characteristic and the symbolic model (Eqs. 1-13).

Everything inside is SI (m, kg, s, Pa, m³/s, N); the valve opening ``u`` is in %. Datasheet units live
at the edges: parameter files give strings with units (``"55 bar"``), parsed by :func:`parse_quantity`.
The model is a set of named CasADi Functions; :func:`make_configuration` arranges it as the free
cylinder, the process (cylinder and material), the two-cylinder rig or a prescribed motion.
"""


from ._configs import (
    ConfigKind,
    Configuration,
    FreeCylinder,
    PrescribedMotion,
    Process,
    Rig,
    RigLayout,
    SpoolDynamics,
    SpoolOrder,
    VelocityLoop,
    make_configuration,
)
from ._model import (
    MODEL_PARAMETERS,
    ModelOptions,
    P,
    actuator_force,
    chamber_pressure_rates,
    chamber_volumes,
    end_stop_force,
    friction,
    material_force,
    parameter_vector,
    stribeck,
    unpack,
)
from ._params import (
    DISPLAY_UNITS,
    END_STOP_TOLERANCE,
    OPERATING_POINT_NAMES,
    PARAMETER_DESCRIPTIONS,
    PARAMETER_KINDS,
    PARAMETER_NAMES,
    OperatingPointSpec,
    ParameterSet,
    load_parameters,
    paper_parameters,
    parameter_units,
    write_parameter_file,
)
from ._units import DIMENSIONS, format_quantity, parse_quantity, registry, to_unit
from ._valve import BAR, LPM, PAPER_VALVE_CSV, ValveCharacteristic, ValveLaw, paper_valve, signed_sqrt

__all__ = [
    "BAR",
    "DIMENSIONS",
    "DISPLAY_UNITS",
    "END_STOP_TOLERANCE",
    "LPM",
    "MODEL_PARAMETERS",
    "OPERATING_POINT_NAMES",
    "P",
    "PAPER_VALVE_CSV",
    "PARAMETER_DESCRIPTIONS",
    "PARAMETER_KINDS",
    "PARAMETER_NAMES",
    "ConfigKind",
    "Configuration",
    "FreeCylinder",
    "ModelOptions",
    "OperatingPointSpec",
    "ParameterSet",
    "PrescribedMotion",
    "Process",
    "Rig",
    "RigLayout",
    "SpoolDynamics",
    "SpoolOrder",
    "ValveCharacteristic",
    "ValveLaw",
    "VelocityLoop",
    "actuator_force",
    "chamber_pressure_rates",
    "chamber_volumes",
    "end_stop_force",
    "format_quantity",
    "friction",
    "load_parameters",
    "make_configuration",
    "material_force",
    "paper_parameters",
    "paper_valve",
    "parameter_units",
    "parameter_vector",
    "parse_quantity",
    "registry",
    "signed_sqrt",
    "stribeck",
    "to_unit",
    "unpack",
    "write_parameter_file",
]
