"""Torch -> CasADi export of the trained feedforwards: round-trip checks and ``.casadi`` files.

A :class:`~pgnn_casadi.feedforward.FeedforwardSpec` (for a trained model: a float64 copy of the
float32 torch weights) builds pure CasADi SX Functions from its numbers (no libtorch, no l4casadi):

* ``ff_step(pL_ref[4], u_prev) -> (u_ff, u_phy, u_nn)`` for the recurrent models (PGNN,
  standalone NN, physical model), ``ff_step(v, F_ref) -> (u_ff, u_phy, u_nn)`` for the benchmark NN;
* ``ff_update(s, pL_next) -> (u_ff, s_next, u_phy, u_nn)``, the stateful wrapper of the recurrent
  models (reference history and the model's own previous, saturated output in ``s``).

:func:`write_casadi_functions` writes them next to the model artefact (``ff_step.casadi`` and, for
recurrent models, ``ff_update.casadi``: CasADi's own serialisation, loadable with
``casadi.Function.load`` without pgnn-casadi). That they compute what the torch model computes is
checked by :func:`pgnn_casadi.learn.verify_export`.

Examples
--------
>>> import numpy as np
>>> from pgnn_casadi.feedforward import FeedforwardSpec
>>> spec = FeedforwardSpec.physical(np.array([1e-5, -1e-5, 0.0, 0.0, 0.5, 1.0]), Ts=0.004)
>>> fns = exported_functions(spec)
>>> sorted(fns)
['ff_step', 'ff_update']
>>> float(fns["ff_step"]([2e6, 1e6, 0.0, 0.0], 10.0)[0])
16.0
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import casadi as ca

from ..errors import ArtefactError, OutputExistsError
from ..files import file_mode
from ._spec import FeedforwardSpec

__all__ = [
    "CASADI_FILES",
    "exported_functions",
    "load_casadi_functions",
    "write_casadi_functions",
]

#: File names of the serialised Functions (``ff_update`` only for recurrent models).
CASADI_FILES: dict[str, str] = {"ff_step": "ff_step.casadi", "ff_update": "ff_update.casadi"}


# ----------------------------------------------------------------------------- CasADi side
def exported_functions(spec: FeedforwardSpec) -> dict[str, ca.Function]:
    """The named SX Functions of a spec: ``ff_step`` and (recurrent models) ``ff_update``."""
    out = {"ff_step": spec.step_function()}
    if spec.recurrent:
        out["ff_update"] = spec.recurrent_step_function()
    return out


def write_casadi_functions(
    spec: FeedforwardSpec,
    directory: str | os.PathLike[str],
    *,
    force: bool = False,
) -> tuple[Path, ...]:
    """Serialise the step Functions into ``directory`` (normally the model artefact's directory).

    Each file is written to a temporary sibling and renamed, so a failed export never leaves a
    half-written file.

    Raises
    ------
    OutputExistsError
        If a target file exists, unless ``force``.
    ArtefactError
        If ``directory`` does not exist.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise ArtefactError(
            f"{directory}: not a directory; give the model directory written by 'pgnn-fit train' (or create it first)"
        )
    fns = exported_functions(spec)
    targets = {name: directory / CASADI_FILES[name] for name in fns}
    existing = [str(p) for p in targets.values() if p.exists()]
    if existing and not force:
        raise OutputExistsError(f"{', '.join(existing)} exist(s); pass force=True (--force) to replace")
    written = []
    for name, fn in fns.items():
        fd, tmp = tempfile.mkstemp(prefix=f".{name}.", suffix=".casadi", dir=directory)
        os.close(fd)
        try:
            fn.save(tmp)
            os.chmod(tmp, file_mode())  # mkstemp makes it private; a model file is an ordinary file
            os.replace(tmp, targets[name])
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        written.append(targets[name])
    return tuple(written)


def load_casadi_functions(directory: str | os.PathLike[str]) -> dict[str, ca.Function]:
    """Load the Functions written by :func:`write_casadi_functions`.

    Raises
    ------
    ArtefactError
        If ``ff_step.casadi`` is missing.
    """
    directory = Path(directory)
    out = {}
    for name, fname in CASADI_FILES.items():
        path = directory / fname
        if path.is_file():
            out[name] = ca.Function.load(str(path))
    if "ff_step" not in out:
        raise ArtefactError(
            f"{directory}: no {CASADI_FILES['ff_step']}; export the model first "
            f"(pgnn_casadi.feedforward.write_casadi_functions)"
        )
    return out
