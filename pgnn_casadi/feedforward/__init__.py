"""The feedforward as a framework-free value and its pure CasADi Functions.

:class:`FeedforwardSpec` holds the weights, scaling and θ_phy of a trained feedforward in plain numpy;
it is what learning produces and what the closed loop and every code-generation target consume.
:func:`exported_functions` builds the named SX Functions ``ff_step`` and ``ff_update``;
:func:`write_casadi_functions` serialises them.
"""

from ._casadi import CASADI_FILES, exported_functions, load_casadi_functions, write_casadi_functions
from ._spec import (
    BENCHMARK_INPUTS,
    RECURRENT_INPUTS,
    SPEC_FORMAT,
    Activation,
    DenseLayer,
    FeedforwardKind,
    FeedforwardSpec,
)

__all__ = [
    "BENCHMARK_INPUTS",
    "CASADI_FILES",
    "RECURRENT_INPUTS",
    "SPEC_FORMAT",
    "Activation",
    "DenseLayer",
    "FeedforwardKind",
    "FeedforwardSpec",
    "exported_functions",
    "load_casadi_functions",
    "write_casadi_functions",
]
