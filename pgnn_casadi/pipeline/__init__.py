"""The whole paper on the virtual rig: ``pgnn-fit reproduce``.

:func:`reproduce` runs the stages in order (model, identification, reduction, data sets, training,
closed loop, the mill's entrance cycle, export) and writes figures, tables, ``REPORT.md`` and
``summary.json``. Each stage is a function of the earlier stages' results and returns a frozen, typed
value (:class:`StageResult` and its subclasses), so a stage can be rerun on its own in a notebook.
"""

from ._report import in_subdirectory, paper_vs_ours, reproduction_report, side_by_side
from ._reproduce import FEEDFORWARD_TS, STAGES, ReproduceSettings, Stage, reproduce
from ._stages import (
    SPEED_FILTER_SWEEP,
    ClosedLoopStage,
    DataStage,
    ExportStage,
    IdentificationStage,
    ModelStage,
    ReductionStage,
    Run,
    StageResult,
    TrainingStage,
    closed_loop_stage,
    data_stage,
    export_stage,
    identification_stage,
    model_stage,
    reduction_stage,
    training_stage,
)

__all__ = [
    "FEEDFORWARD_TS",
    "SPEED_FILTER_SWEEP",
    "STAGES",
    "ClosedLoopStage",
    "DataStage",
    "ExportStage",
    "IdentificationStage",
    "ModelStage",
    "ReductionStage",
    "ReproduceSettings",
    "Run",
    "Stage",
    "StageResult",
    "TrainingStage",
    "closed_loop_stage",
    "data_stage",
    "export_stage",
    "identification_stage",
    "model_stage",
    "in_subdirectory",
    "paper_vs_ours",
    "reduction_stage",
    "reproduction_report",
    "side_by_side",
    "reproduce",
    "training_stage",
]
