"""Learning the feedforward in torch: PGNN, standalone NN, benchmark NN, LS physical model.

Public names are re-exported here; the implementation lives in private modules.
"""

from ._artefact import ARTEFACT_FORMAT, load_model, plant_record, save_model
from ._data import BenchmarkData, RegressionData, SplitMode, benchmark_data, recurrent_data, regression_rows
from ._scaling import RegressorScaling, physics_layer_scaled
from ._train import (
    STANDALONE_SETTINGS,
    ContractionGuard,
    ContractionWarning,
    Eq44Regularizer,
    LMSettings,
    TrainedModel,
    TrainingSettings,
    build_mlp,
    contraction_metrics,
    fit_physical_model,
    train_benchmark_nn,
    train_pgnn,
    train_standalone_nn,
    warn_if_not_contracting,
)

__all__ = [
    "ARTEFACT_FORMAT",
    "STANDALONE_SETTINGS",
    "BenchmarkData",
    "ContractionGuard",
    "ContractionWarning",
    "Eq44Regularizer",
    "LMSettings",
    "RegressionData",
    "RegressorScaling",
    "SplitMode",
    "TrainedModel",
    "TrainingSettings",
    "plant_record",
    "benchmark_data",
    "build_mlp",
    "contraction_metrics",
    "fit_physical_model",
    "load_model",
    "physics_layer_scaled",
    "recurrent_data",
    "regression_rows",
    "save_model",
    "train_benchmark_nn",
    "train_pgnn",
    "train_standalone_nn",
    "warn_if_not_contracting",
]
