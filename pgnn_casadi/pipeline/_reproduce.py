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
from ..sim import RigPreset, VirtualRig
from ._mill_stage import mill_stage
from ._report import in_subdirectory, paper_vs_ours, reproduction_report, side_by_side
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
    Stage("identification", "identification of friction and leakage on the campaign (realistic and ideal rig)"),
    Stage("reduce", "reduced model (Fig. 5) and discrete inverse theta_phy"),
    Stage("datasets", "training data on both rigs (Figs. 12-15, Table 4)"),
    Stage("training", "PGNN, standalone NN, benchmark NN, LS physical model on both rigs (Figs. 11, 16-18, Table 6)"),
    Stage("closed_loop", "closed-loop 3.2.1 / 3.2.2, OOD, Monte Carlo on both rigs (Figs. 19-23)"),
    Stage("mill_cycle", "the mill's entrance cycle: two cylinders handing the push over (Fig. 7), per cycle"),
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
        params = paper_parameters()
        runs = {
            RigPreset.REALISTIC: Run(out=od.path, quick=settings.quick, seed=settings.seed, params=params),
            RigPreset.IDEAL: Run(out=od.path / "ideal", quick=settings.quick, seed=settings.seed, params=params),
        }
        runs[RigPreset.IDEAL].out.mkdir()
        rigs = {preset: VirtualRig.from_preset(preset, params) for preset in runs}
        run = runs[RigPreset.REALISTIC]
        model = timed("model", lambda: model_stage(run))
        ident = timed("identification", lambda: {k: identification_stage(runs[k], rigs[k]) for k in runs})
        red = timed("reduce", lambda: reduction_stage(run, Ts=FEEDFORWARD_TS))
        data = timed("datasets", lambda: {k: data_stage(runs[k], rigs[k]) for k in runs})
        train = timed("training", lambda: {k: training_stage(runs[k], red, data[k]) for k in runs})
        loop = timed(
            "closed_loop",
            lambda: {k: closed_loop_stage(runs[k], data[k], train[k], studies=k is RigPreset.REALISTIC) for k in runs},
        )
        mill = timed("mill_cycle", lambda: mill_stage(run, train[RigPreset.REALISTIC]))
        code = timed("export", lambda: export_stage(run, train[RigPreset.REALISTIC]))
        real, ideal = RigPreset.REALISTIC, RigPreset.IDEAL
        summary: dict[str, Any] = {
            "rig": {"preset": real.value, "effects": rigs[real].effects()},
            "model": model.summary,
            "identification": ident[real].summary,
            **red.summary,
            "datasets": data[real].summary,
            "training": train[real].summary,
            "closed_loop": loop[real].summary,
            "mill_cycle": mill.summary,
            "export": code.summary,
            "ideal_preset": {
                "rig": {"preset": ideal.value, "effects": rigs[ideal].effects()},
                "identification": ident[ideal].summary,
                "datasets": data[ideal].summary,
                "training": train[ideal].summary,
                "closed_loop": loop[ideal].summary,
            },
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
            "not from the paper's hardware: the realistic preset (the default; valve, I/O, timing, "
            "velocity-loop and supply effects) and, beside it, the ideal preset (the rig before those "
            "effects). The detailed sections are the realistic rig's; the ideal preset's follow at the end "
            "(figures in `ideal/`).",
            "",
        ]
        table = paper_vs_ours(run.params, ident[real], red, data[real], train[real], loop[real])
        side = side_by_side(
            {k.value: rigs[k] for k in runs},
            {k.value: ident[k] for k in runs},
            {k.value: train[k] for k in runs},
            {k.value: loop[k] for k in runs},
        )
        ideal_detail = [
            dataclasses.replace(s, report=in_subdirectory(s.report, "ideal"), warnings=())
            for s in (ident[ideal], data[ideal], train[ideal], loop[ideal])
        ]
        report = reproduction_report(
            header,
            [*table, *side],
            (model, ident[real], red, data[real], train[real], loop[real], mill, code),
            appendix=("# The ideal preset, in detail", "", *[line for s in ideal_detail for line in s.report]),
        )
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
