"""Learning the feedforward (Sec. 3.1): data sets, scaling, the torch trainers and model artefacts.

The rig protocols that record the training data (:func:`pgnn_dataset`, :func:`benchmark_dataset`), the
regression rows built from them, the PGNN, the standalone NN, the benchmark NN and the LS physical model,
and the model directory (:func:`save_model`, :func:`load_model`). Public names are re-exported here; the
implementation lives in private modules. The torch-backed names are imported on first use, so that
``import pgnn_casadi.learn`` (and ``pgnn-fit --help``) does not pay for torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from ._certificate import CONTRACTION_TARGET, Certificate, InputBox, admissible_pL, certify, derivative_interval
from ._data import BenchmarkData, RegressionData, SplitMode, benchmark_data, recurrent_data, regression_rows
from ._datasets import (
    BenchmarkProtocol,
    BenchmarkTable,
    PgnnProtocol,
    PressureSignal,
    benchmark_dataset,
    data_hash,
    load_pressure,
    paper_table4,
    pgnn_dataset,
    read_benchmark_table,
    steady_opening,
)
from ._freerun import free_run, prediction_scores, runs
from ._physics import PhysicsLayer, PhysicsSource, physics_layer
from ._scaling import RegressorScaling, physics_layer_scaled

if TYPE_CHECKING:
    from ._artefact import ARTEFACT_FORMAT, load_model, plant_record, save_model
    from ._train import (
        PAPER_TABLE6_MSE,
        STANDALONE_SETTINGS,
        ContractionGuard,
        Eq44Regularizer,
        LMSettings,
        Objective,
        Selection,
        TrainedModel,
        TrainingSettings,
        build_mlp,
        contraction_metrics,
        fit_physical_model,
        physics_layer_check,
        train_benchmark_nn,
        train_pgnn,
        train_standalone_nn,
        warn_if_not_contracting,
    )
    from ._verify import ExportCheck, TorchFeedforward, random_inputs, verify_export

#: Torch-backed names and their private module, imported on first attribute access.
_LAZY: dict[str, str] = {
    "ContractionGuard": "_train",
    "Selection": "_train",
    "Objective": "_train",
    "Eq44Regularizer": "_train",
    "LMSettings": "_train",
    "STANDALONE_SETTINGS": "_train",
    "PAPER_TABLE6_MSE": "_train",
    "TrainedModel": "_train",
    "TrainingSettings": "_train",
    "build_mlp": "_train",
    "ExportCheck": "_verify",
    "TorchFeedforward": "_verify",
    "random_inputs": "_verify",
    "verify_export": "_verify",
    "contraction_metrics": "_train",
    "fit_physical_model": "_train",
    "train_benchmark_nn": "_train",
    "train_pgnn": "_train",
    "physics_layer_check": "_train",
    "train_standalone_nn": "_train",
    "warn_if_not_contracting": "_train",
    "ARTEFACT_FORMAT": "_artefact",
    "load_model": "_artefact",
    "plant_record": "_artefact",
    "save_model": "_artefact",
}

__all__ = [
    "Selection",
    "Objective",
    "runs",
    "prediction_scores",
    "free_run",
    "derivative_interval",
    "certify",
    "admissible_pL",
    "InputBox",
    "Certificate",
    "CONTRACTION_TARGET",
    "PAPER_TABLE6_MSE",
    "PhysicsLayer",
    "PhysicsSource",
    "physics_layer",
    "ExportCheck",
    "TorchFeedforward",
    "random_inputs",
    "verify_export",
    "ARTEFACT_FORMAT",
    "STANDALONE_SETTINGS",
    "BenchmarkData",
    "BenchmarkProtocol",
    "BenchmarkTable",
    "ContractionGuard",
    "Eq44Regularizer",
    "LMSettings",
    "PgnnProtocol",
    "PressureSignal",
    "RegressionData",
    "RegressorScaling",
    "SplitMode",
    "TrainedModel",
    "TrainingSettings",
    "benchmark_data",
    "benchmark_dataset",
    "build_mlp",
    "contraction_metrics",
    "data_hash",
    "fit_physical_model",
    "load_model",
    "load_pressure",
    "paper_table4",
    "pgnn_dataset",
    "physics_layer_scaled",
    "plant_record",
    "read_benchmark_table",
    "recurrent_data",
    "regression_rows",
    "save_model",
    "steady_opening",
    "train_benchmark_nn",
    "train_pgnn",
    "physics_layer_check",
    "train_standalone_nn",
    "warn_if_not_contracting",
]


def __getattr__(name: str) -> Any:
    try:
        module = _LAZY[name]
    except KeyError:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
