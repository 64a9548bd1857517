"""The reduced model (Eqs. 14-35) and its discrete inverse θ_phy (Eqs. 46-50).

:class:`OperatingPoint` -> :class:`ReducedModel` (the paper's material-driven reduction) or
:class:`ImposedSpeedModel` (the rig's speed-imposed one) -> :class:`DiscreteInverse`.
"""

from ._inverse import (
    DEFAULT_TS,
    REGRESSOR,
    REGRESSOR_UNITS,
    THETA_UNITS,
    DiscreteInverse,
    InverseFit,
    InverseScheme,
    RegressorSet,
    identify_theta,
    identify_theta_from_trajectory,
    regressor_matrix,
)
from ._reduced import (
    COEFFICIENT_NAMES,
    COEFFICIENT_UNITS,
    ControlModel,
    ImposedSpeedModel,
    OperatingPoint,
    OperatingPointSource,
    ReducedModel,
    StepComparison,
    VelocityRelation,
    compare_step_responses,
    valve_linearisation,
)

__all__ = [
    "COEFFICIENT_NAMES",
    "COEFFICIENT_UNITS",
    "DEFAULT_TS",
    "REGRESSOR",
    "REGRESSOR_UNITS",
    "THETA_UNITS",
    "ControlModel",
    "DiscreteInverse",
    "ImposedSpeedModel",
    "InverseFit",
    "InverseScheme",
    "OperatingPoint",
    "OperatingPointSource",
    "ReducedModel",
    "RegressorSet",
    "StepComparison",
    "VelocityRelation",
    "compare_step_responses",
    "identify_theta",
    "identify_theta_from_trajectory",
    "regressor_matrix",
    "valve_linearisation",
]
