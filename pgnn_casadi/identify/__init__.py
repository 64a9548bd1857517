"""Identification of friction and leakage from logged experiments (Sec. 2.1.1): ``pgnn-fit identify``.

:func:`load_job` validates a job file into an :class:`IdentificationJob`; :func:`identify` fits it
(Gauss-Newton with exact CasADi sensitivities, single or multiple shooting) and returns a
:class:`FitResult`; :func:`write_outputs` writes the fit's files. The job, problem, solver, result and
JIT compilation are private modules; the virtual-rig campaign (:func:`make_identification_campaign`)
is here too.
"""

from ._campaign import (
    BLOCKED_POSITION,
    CAMPAIGN_NOISE,
    QUICK_AMPLITUDES,
    START_POSITION,
    STEP_AMPLITUDES,
    CampaignRig,
    SpoolChoice,
    blocked_piston_log,
    campaign_job_text,
    make_identification_campaign,
    step_log,
)
from ._fit import identify, write_outputs
from ._jit import FLAGS, cache_dir, compiled, compiler, is_cached
from ._job import (
    DEFAULT_FIT_OPTIONS,
    FitOptions,
    IdentificationJob,
    LoggedExperiment,
    LogKind,
    Shooting,
    channel_kind,
    load_job,
    make_experiment,
    model_parameter_kind,
    model_parameter_units,
    physical_bounds,
)
from ._problem import (
    STATE_SCALES,
    ExperimentData,
    Linearization,
    Problem,
    build_problem,
    estimate_noise,
    parameter_scale,
)
from ._result import (
    EXPERIMENT_ADVICE,
    ExperimentFit,
    FitResult,
    bandwidth,
    cluster_covariance,
    covariance,
    identifiability_warnings,
    nrmse_fit,
    report_markdown,
    robust_covariance,
    updated_parameters,
)
from ._solver import Iteration, Point, SolverOutcome, solve

__all__ = [
    "BLOCKED_POSITION",
    "CAMPAIGN_NOISE",
    "DEFAULT_FIT_OPTIONS",
    "EXPERIMENT_ADVICE",
    "FLAGS",
    "QUICK_AMPLITUDES",
    "START_POSITION",
    "STATE_SCALES",
    "STEP_AMPLITUDES",
    "CampaignRig",
    "LoggedExperiment",
    "ExperimentData",
    "ExperimentFit",
    "LogKind",
    "FitOptions",
    "FitResult",
    "IdentificationJob",
    "Iteration",
    "Linearization",
    "Point",
    "Problem",
    "Shooting",
    "SolverOutcome",
    "SpoolChoice",
    "bandwidth",
    "blocked_piston_log",
    "build_problem",
    "cache_dir",
    "cluster_covariance",
    "campaign_job_text",
    "channel_kind",
    "compiled",
    "compiler",
    "covariance",
    "estimate_noise",
    "identifiability_warnings",
    "identify",
    "is_cached",
    "load_job",
    "make_experiment",
    "make_identification_campaign",
    "model_parameter_kind",
    "model_parameter_units",
    "nrmse_fit",
    "parameter_scale",
    "physical_bounds",
    "report_markdown",
    "robust_covariance",
    "solve",
    "step_log",
    "updated_parameters",
    "write_outputs",
]
