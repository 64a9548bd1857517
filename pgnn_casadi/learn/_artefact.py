"""Versioned model artefacts: a directory that loads back without retraining.

Layout of ``DIR``::

    artefact.json     format tag, kind, package version, training settings, data hash, metrics
    feedforward.json  the FeedforwardSpec (what simulation and code generation use)
    weights.npz       the torch state (float32 as trained), to rebuild the torch model
    metrics.json      the metrics alone (validation MSE with u in %, contraction figures, ...)
    history.json      loss curves per epoch
    ff_step.casadi    the feedforward as a CasADi Function (ff_update.casadi: its stateful form)
    loss.png          the loss curves (when written by ``pgnn-fit train``)

Loading checks the format tag and the kind and fails with :class:`~pgnn_casadi.errors.ArtefactError`
naming the file and the fix.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import ArtefactError
from ..feedforward import FeedforwardKind, FeedforwardSpec, write_casadi_functions
from ..files import OutputDir, output_dir
from ..plant import ParameterSet
from ._train import TrainedModel

__all__ = ["ARTEFACT_FORMAT", "plant_record", "save_model", "load_model"]

#: Format tag of model directories.
ARTEFACT_FORMAT = "pgnn-casadi/model/1"


def _json(obj: object) -> str:
    def default(o: object) -> object:
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.floating | np.integer):
            return o.item()
        if hasattr(o, "value"):
            return o.value
        raise TypeError(f"not JSON serialisable: {type(o).__name__}")

    return json.dumps(obj, indent=1, default=default)


def plant_record(params: ParameterSet, **physics: Any) -> dict[str, Any]:
    """What a model is trained for, as stored under ``"plant"`` in ``artefact.json`` (SI).

    ``params`` is the parameter set of the training data (its ``A_bar`` turns forces into the
    load pressure the recurrent models see; ``p_S`` bounds the load pressure the PLC block
    accepts); keyword arguments describe the physics layer (e.g. ``physics="rig"``,
    ``speed_m_s=0.04``).

    Examples
    --------
    >>> from pgnn_casadi.plant import paper_parameters
    >>> r = plant_record(paper_parameters(), physics="derived")
    >>> r["params"], round(r["A_bar_m2"] * 1e6, 1), r["p_S_Pa"], r["physics"]
    ('paper', 936.5, 5500000.0, 'derived')
    """
    return {
        "params": params.name or params.source,
        "A_A_m2": params.A_A,
        "A_B_m2": params.A_B,
        "A_bar_m2": params.A_bar,
        "p_S_Pa": params.p_S,
        "p_T_Pa": params.p_T,
        **physics,
    }


def save_model(
    model: TrainedModel,
    out: str | os.PathLike[str] | OutputDir,
    *,
    data_hash: str = "",
    data_file: str = "",
    force: bool = False,
    plant: dict[str, Any] | None = None,
    figures: Callable[[TrainedModel, Path], object] | None = None,
) -> Path:
    """Write a model directory, complete or not at all.

    The directory holds ``feedforward.json``, ``weights.npz``, ``metrics.json``, ``history.json``,
    the CasADi Functions ``ff_step.casadi`` (and ``ff_update.casadi`` for recurrent models), the
    figures of ``figures(model, directory)`` (e.g. ``loss.png``) and ``artefact.json``. It is built
    aside and published whole (:func:`pgnn_casadi.files.output_dir`): a run killed at any moment
    leaves the old model or the new one.

    ``plant`` (default ``model.plant``) is written to ``artefact.json`` as ``"plant"``; the closed
    loop checks its ``A_bar_m2`` against the rig, and the PLC export takes its load-pressure range
    from ``p_S_Pa``.

    Raises
    ------
    OutputExistsError
        If ``out`` exists and is not empty, unless ``force``.
    """
    with output_dir(out, force=force) as tmp:
        model.spec.save(tmp / "feedforward.json")
        np.savez(tmp / "weights.npz", **model.state)
        (tmp / "metrics.json").write_text(_json(model.metrics), encoding="utf-8")
        (tmp / "history.json").write_text(_json(model.history), encoding="utf-8")
        write_casadi_functions(model.spec, tmp)
        if figures is not None:
            figures(model, tmp)
        meta = {
            "format": ARTEFACT_FORMAT,
            "kind": model.kind.value,
            "package_version": __version__,
            "settings": model.settings,
            "data_hash": data_hash,
            "data_file": data_file,
            "metrics": model.metrics,
            "plant": plant if plant is not None else model.plant,
        }
        (tmp / "artefact.json").write_text(_json(meta), encoding="utf-8")
    return out.target if isinstance(out, OutputDir) else Path(out)


def load_model(path: str | os.PathLike[str], *, kind: FeedforwardKind | None = None) -> TrainedModel:
    """Load a model directory written by :func:`save_model`.

    Raises
    ------
    ArtefactError
        If the directory or a file is missing, the format tag is not :data:`ARTEFACT_FORMAT`, or the
        kind differs from ``kind``.
    """
    path = Path(path)
    meta_path = path / "artefact.json"
    if not meta_path.is_file():
        raise ArtefactError(
            f"{path}: not a model directory (no artefact.json); train one with "
            f"'pgnn-fit train KIND --data FILE --out DIR'"
        )
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ArtefactError(f"{meta_path}: not valid JSON ({exc})") from None
    if meta.get("format") != ARTEFACT_FORMAT:
        raise ArtefactError(
            f"{meta_path}: model format {meta.get('format')!r}, this pgnn-casadi ({__version__}) reads "
            f"{ARTEFACT_FORMAT!r}; retrain the model with this version"
        )
    try:
        k = FeedforwardKind(meta["kind"])
    except (KeyError, ValueError):
        raise ArtefactError(f"{meta_path}: unknown model kind {meta.get('kind')!r}") from None
    if kind is not None and k is not kind:
        raise ArtefactError(f"{path}: holds a {k.value} model, expected {kind.value}")
    spec = FeedforwardSpec.load(path / "feedforward.json")
    if spec.kind is not k:
        raise ArtefactError(f"{path}: artefact.json says {k.value}, feedforward.json {spec.kind.value}")
    state = {}
    wpath = path / "weights.npz"
    if wpath.is_file():
        with np.load(wpath) as z:
            state = {n: z[n] for n in z.files}
    hist_path = path / "history.json"
    history = json.loads(hist_path.read_text(encoding="utf-8")) if hist_path.is_file() else {}
    return TrainedModel(
        k, spec, state, history, meta.get("metrics", {}), meta.get("settings", {}), dict(meta.get("plant") or {})
    )
