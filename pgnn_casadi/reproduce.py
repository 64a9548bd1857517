"""The main job: reproduce the paper end to end on the virtual rig (``pgnn-fit reproduce``).

Stages run in the order of the data flow; each takes the results of the earlier ones and adds its
own figures, tables and a block of ``summary.json``. The output directory is built in a temporary
sibling and renamed into place at the end, so a failed run never leaves a half-written
``results/`` behind (and an existing one is only replaced with ``--force``).

Examples
--------
>>> [s.name for s in STAGES][:1]
['model']
"""

from __future__ import annotations

import dataclasses
import json
import platform
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ._version import __version__
from .errors import OutputExistsError
from .params import ParameterSet, paper_parameters

__all__ = ["ReproduceSettings", "Stage", "STAGES", "reproduce"]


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


@dataclasses.dataclass
class Context:
    """What the stages share while the run is in progress (internal, not a result value)."""

    out: Path
    settings: ReproduceSettings
    params: ParameterSet
    summary: dict[str, Any]
    values: dict[str, Any]
    report: list[str]


@dataclasses.dataclass(frozen=True)
class Stage:
    """One step of the pipeline."""

    name: str
    title: str
    run: Callable[[Context], None]


def _stage_model(ctx: Context) -> None:
    from .plots._model import plot_force_tracking, plot_step_responses
    from .protocols import free_step_responses, process_force_tracking

    steps = free_step_responses(ctx.params, duration=0.5 if ctx.settings.quick else 1.0)
    plot_step_responses(steps, ctx.out / "fig02_free_step_responses.png")
    fig4 = process_force_tracking(ctx.params)
    plot_force_tracking(fig4, ctx.out / "fig04_force_tracking_material.png")
    ctx.values["free_steps"] = steps
    ctx.summary["model"] = {
        "free_step_steady_velocity_mm_s": {f"{u:g}": float(tr["v_mm_s"][-1])
                                           for u, tr in steps.items()},
    }
    lines = ["## Plant model", "", "| u [%] | steady free velocity [mm/s] |", "|---|---|"]
    lines += [f"| {u:g} | {tr['v_mm_s'][-1]:.1f} |" for u, tr in steps.items()]
    lines += ["", "![Fig. 2 analogue](fig02_free_step_responses.png)",
              "![Fig. 4 analogue](fig04_force_tracking_material.png)", ""]
    ctx.report.extend(lines)


STAGES: tuple[Stage, ...] = (
    Stage("model", "plant model: Fig. 2 and Fig. 4 analogues", _stage_model),
)


def reproduce(
    out: str | Path, *, settings: ReproduceSettings | None = None, force: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run every stage and write figures, ``REPORT.md`` and ``summary.json`` into ``out``.

    Raises
    ------
    OutputExistsError
        If ``out`` exists and is not empty, unless ``force``.
    """
    settings = settings or ReproduceSettings()
    out = Path(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise OutputExistsError(f"{out} exists and is not empty; use --force to replace it")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    say = progress or (lambda msg: print(msg, file=sys.stderr))
    ctx = Context(out=tmp, settings=settings, params=paper_parameters(), summary={}, values={},
                  report=[])
    seconds: dict[str, float] = {}
    try:
        for i, stage in enumerate(STAGES, 1):
            say(f"[{i}/{len(STAGES)}] {stage.title} ...")
            t0 = time.perf_counter()
            stage.run(ctx)
            seconds[stage.name] = round(time.perf_counter() - t0, 3)
            say(f"[{i}/{len(STAGES)}] {stage.name} done in {seconds[stage.name]:.1f} s")
        ctx.summary["seconds"] = seconds
        ctx.summary["versions"] = _versions()
        ctx.summary["settings"] = dataclasses.asdict(settings)
        (tmp / "summary.json").write_text(json.dumps(ctx.summary, indent=1), encoding="utf-8")
        header = ["# pgnn-casadi: reproduction of the paper on the virtual rig", "",
                  f"pgnn-casadi {__version__}; {'quick' if settings.quick else 'full'} run, seed "
                  f"{settings.seed}. Every number below comes from the virtual rig of this package, "
                  "not from the paper's hardware.", ""]
        (tmp / "REPORT.md").write_text("\n".join(header + ctx.report) + "\n", encoding="utf-8")
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return ctx.summary


def _versions() -> dict[str, str]:
    import casadi
    import numpy
    import scipy

    v = {"pgnn_casadi": __version__, "python": platform.python_version(),
         "casadi": casadi.__version__, "numpy": numpy.__version__, "scipy": scipy.__version__}
    try:
        import torch

        v["torch"] = torch.__version__
    except ImportError:  # pragma: no cover
        pass
    return v
