"""The whole paper on the virtual rig: ``pgnn-fit reproduce``.

:func:`reproduce` runs the stages in order (model, identification, reduction, data sets, training,
closed loop, export) and writes figures, tables, ``REPORT.md`` and ``summary.json``.
"""

from ._reproduce import SPEED_FILTER_SWEEP, STAGES, ReproduceSettings, Stage, reproduce

__all__ = [
    "SPEED_FILTER_SWEEP",
    "STAGES",
    "ReproduceSettings",
    "Stage",
    "reproduce",
]
