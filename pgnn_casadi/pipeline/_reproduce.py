"""The main job: reproduce the paper end to end on the virtual rig (``pgnn-fit reproduce``).

Stages run in the order of the data flow (:data:`STAGES`); each is a function of the results of the
earlier ones (:mod:`pgnn_casadi.pipeline` stage results: typed, frozen) and adds its own figures,
tables, a block of ``summary.json`` and a section of ``REPORT.md``. The output directory is built
aside and published whole (:class:`~pgnn_casadi.files.OutputDir`), so a failed or killed run never
leaves a half-written ``results/`` behind (and an existing one is only replaced with ``--force``).

Examples
--------
>>> [s.name for s in STAGES][:1]
['model']
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from .. import __version__
from ..files import OutputDir
from ..plant import paper_parameters
from ._report import paper_vs_ours, reproduction_report
from ._stages import (
    SPEED_FILTER_SWEEP,
    Run,
    StageResult,
    closed_loop_stage,
    data_stage,
    export_stage,
    identification_stage,
    model_stage,
    reduction_stage,
    training_stage,
)

__all__ = ["ReproduceSettings", "Stage", "STAGES", "SPEED_FILTER_SWEEP", "reproduce"]

#: Sampling period of the feedforward (the paper's PLC <-> NPU exchange, Sec. 2.3).
FEEDFORWARD_TS = 0.004

R = TypeVar("R", bound=StageResult)


@dataclasses.dataclass(frozen=True)
class ReproduceSettings:
    """Settings of a reproduction run.

    Attributes
    ----------
    quick
        Same stages with smaller settings (for tests and CI): shorter experiments, fewer epochs.
    seed
        Seed of every random choice (noise, ramps, weight initialisation).
    """

    quick: bool = False
    seed: int = 2025


@dataclasses.dataclass(frozen=True)
class Stage:
    """One step of the pipeline: its name (the ``summary.json`` key of its timing) and what it does."""

    name: str
    title: str


STAGES: tuple[Stage, ...] = (
    Stage("model", "plant model: Fig. 2 and Fig. 4 analogues"),
    Stage("identification", "identification of friction and leakage on the virtual-rig campaign"),
    Stage("reduce", "reduced model (Fig. 5) and discrete inverse theta_phy"),
    Stage("datasets", "training data on the virtual rig (Figs. 12-15, Table 4)"),
    Stage("training", "PGNN, standalone NN, benchmark NN, LS physical model (Figs. 11, 16-18, Table 6)"),
    Stage("closed_loop", "closed-loop experiments 3.2.1 / 3.2.2, OOD study, Monte Carlo (Figs. 19-23)"),
    Stage("export", "PLC code for the PGNN: C, ST, SCL, PLCopen XML, ONNX, verified"),
)


def reproduce(
    out: str | Path,
    *,
    settings: ReproduceSettings | None = None,
    force: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run every stage and write figures, ``REPORT.md`` and ``summary.json`` into ``out``; return the summary.

    Raises
    ------
    OutputExistsError
        If ``out`` exists and is not empty, unless ``force``.
    OutputBusyError
        If another run is writing ``out``.
    """
    settings = settings or ReproduceSettings()
    say = progress or (lambda msg: print(msg, file=sys.stderr))
    seconds: dict[str, float] = {}
    titles = {s.name: s.title for s in STAGES}

    def timed(name: str, fn: Callable[[], R]) -> R:
        i = [s.name for s in STAGES].index(name) + 1
        say(f"[{i}/{len(STAGES)}] {titles[name]} ...")
        t0 = time.perf_counter()
        result = fn()
        seconds[name] = round(time.perf_counter() - t0, 3)
        say(f"[{i}/{len(STAGES)}] {name} done in {seconds[name]:.1f} s")
        return result

    with OutputDir(out, force=force) as od:  # locked from the start; published whole at the end
        run = Run(out=od.path, quick=settings.quick, seed=settings.seed, params=paper_parameters())
        model = timed("model", lambda: model_stage(run))
        ident = timed("identification", lambda: identification_stage(run))
        red = timed("reduce", lambda: reduction_stage(run, Ts=FEEDFORWARD_TS))
        data = timed("datasets", lambda: data_stage(run))
        train = timed("training", lambda: training_stage(run, red, data))
        loop = timed("closed_loop", lambda: closed_loop_stage(run, data, train))
        code = timed("export", lambda: export_stage(run, train))
        summary: dict[str, Any] = {
            "model": model.summary,
            "identification": ident.summary,
            **red.summary,
            "datasets": data.summary,
            "training": train.summary,
            "closed_loop": loop.summary,
            "export": code.summary,
            "seconds": seconds,
            "versions": _versions(),
            "settings": dataclasses.asdict(settings),
        }
        (run.out / "summary.json").write_text(json.dumps(summary, indent=1), encoding="utf-8")
        header = [
            "# pgnn-casadi: reproduction of the paper on the virtual rig",
            "",
            f"pgnn-casadi {__version__}; {'quick' if settings.quick else 'full'} run, seed "
            f"{settings.seed}. Every number below comes from the virtual rig of this package, "
            "not from the paper's hardware.",
            "",
        ]
        table = paper_vs_ours(run.params, ident, red, data, train, loop)
        report = reproduction_report(header, table, (model, ident, red, data, train, loop, code))
        (run.out / "REPORT.md").write_text(report, encoding="utf-8")
    return summary


def _versions() -> dict[str, str]:
    import casadi
    import numpy
    import scipy

    v = {
        "pgnn_casadi": __version__,
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
    }
    try:
        import torch

        v["torch"] = torch.__version__
    except ImportError:  # pragma: no cover
        pass
    return v
