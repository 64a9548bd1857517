"""The closed loop (Sec. 3.2): PI + feedforward force controller on the virtual rig, the
experiments 3.2.1 and 3.2.2, and the studies over seeds, out-of-distribution conditions and perturbed
plants.
"""

from ._controller import DEFAULT_SPEED_FILTER, LOG_NAMES, REFERENCE_NAMES, FeedforwardFeed, ForceController
from ._experiments import (
    ISE_UNIT,
    PAPER_ISE,
    ConstantForceSpeedSteps,
    ControllerRun,
    ExperimentKind,
    ExperimentProfile,
    ExperimentResult,
    RandomForceRamps,
    default_experiment,
    ise,
    ise_by_level,
    run_experiment,
    run_slugs,
    write_experiment,
)
from ._floor import FeedforwardFloor, feedforward_floor
from ._studies import (
    OOD_FORCE_RANGES,
    OOD_SPEEDS,
    MonteCarloResult,
    OodCondition,
    OodResult,
    Perturbation,
    SeedStudy,
    SeedVariation,
    monte_carlo,
    ood_study,
    ratio_summary,
    seed_study,
)

__all__ = [
    "FeedforwardFloor",
    "feedforward_floor",
    "DEFAULT_SPEED_FILTER",
    "ISE_UNIT",
    "OOD_FORCE_RANGES",
    "OOD_SPEEDS",
    "LOG_NAMES",
    "PAPER_ISE",
    "REFERENCE_NAMES",
    "ConstantForceSpeedSteps",
    "ControllerRun",
    "ExperimentKind",
    "ExperimentProfile",
    "ExperimentResult",
    "FeedforwardFeed",
    "ForceController",
    "MonteCarloResult",
    "OodCondition",
    "OodResult",
    "Perturbation",
    "RandomForceRamps",
    "SeedStudy",
    "SeedVariation",
    "default_experiment",
    "ise",
    "ise_by_level",
    "monte_carlo",
    "ood_study",
    "run_experiment",
    "run_slugs",
    "ratio_summary",
    "seed_study",
    "write_experiment",
]
