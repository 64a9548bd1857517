"""Versioned model artefacts: a directory that loads back without retraining.

Layout of ``DIR``::

    artefact.json     format tag, kind, package version, training settings, data hash, metrics, the
                      training record ("plant") and, for recurrent models, the "certificate"
    feedforward.json  the FeedforwardSpec (what simulation and code generation use)
    weights.npz       the torch state (float32 as trained), to rebuild the torch model
    metrics.json      the metrics alone (validation MSE with u in %, contraction figures, ...)
    history.json      loss curves per epoch
    ff_step.casadi    the feedforward as a CasADi Function (ff_update.casadi: its stateful form)
    loss.png          the loss curves (when written by ``pgnn-fit train``)

Loading checks the format tag, the kind (also against ``feedforward.json``), the ``plant`` record
(empty, or complete and consistent: a partial one would silently narrow the PLC block's input
range) and the ``certificate`` (``bound``, ``sampled_max``, ``box``, ``method``) when there is one,
and fails with :class:`~pgnn_casadi.errors.ArtefactError` naming the file and the fix.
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

__all__ = [
    "ARTEFACT_FORMAT",
    "PLANT_KEYS",
    "check_certificate",
    "check_plant_record",
    "plant_record",
    "save_model",
    "load_model",
]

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


#: Keys of a ``plant`` record that every consumer relies on (SI), see :func:`plant_record`.
PLANT_KEYS: tuple[str, ...] = ("A_A_m2", "A_B_m2", "A_bar_m2", "p_S_Pa", "p_T_Pa")


def _number(v: object) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def check_plant_record(plant: object, source: str) -> dict[str, Any]:
    """The ``plant`` record of ``artefact.json``, checked: empty, or every :data:`PLANT_KEYS` a finite
    number with positive areas, ``A_bar = (A_A + A_B) / 2`` and ``0 <= p_T < p_S``.

    Raises
    ------
    ArtefactError
        Naming the missing or wrong entries and the fix.

    Examples
    --------
    >>> check_plant_record({}, "artefact.json")
    {}
    >>> try:
    ...     check_plant_record({"p_S_Pa": 5.5e6}, "m/artefact.json")
    ... except ArtefactError as exc:
    ...     print(str(exc)[:90])
    m/artefact.json: the plant record is incomplete (missing A_A_m2, A_B_m2, A_bar_m2, p_T_Pa)
    """
    if plant is None or plant == {}:
        return {}
    if not isinstance(plant, dict):
        raise ArtefactError(f"{source}: 'plant' must be an object (the record of plant_record), got {plant!r}")
    fix = (
        "; it would change the exported input ranges. Retrain the model, or write the complete record of "
        "pgnn_casadi.learn.plant_record(params) (or remove 'plant' to export with the documented defaults)"
    )
    missing = [k for k in PLANT_KEYS if k not in plant]
    if missing:
        raise ArtefactError(f"{source}: the plant record is incomplete (missing {', '.join(missing)}){fix}")
    vals = {k: _number(plant[k]) for k in PLANT_KEYS}
    bad = [k for k, v in vals.items() if v is None or (k != "p_T_Pa" and v <= 0) or (k == "p_T_Pa" and v < 0)]
    if bad:
        raise ArtefactError(
            f"{source}: plant record entries {', '.join(f'{k}={plant[k]!r}' for k in bad)} are not "
            f"positive finite numbers (p_T_Pa may be 0){fix}"
        )
    a_bar = 0.5 * (vals["A_A_m2"] + vals["A_B_m2"])
    if abs(vals["A_bar_m2"] - a_bar) > 1e-9 * a_bar:
        raise ArtefactError(
            f"{source}: plant record A_bar_m2 = {vals['A_bar_m2']!r} is not (A_A_m2 + A_B_m2) / 2 = {a_bar!r}{fix}"
        )
    if not vals["p_T_Pa"] < vals["p_S_Pa"]:
        raise ArtefactError(f"{source}: plant record p_T_Pa = {vals['p_T_Pa']!r} is not below p_S_Pa{fix}")
    return dict(plant)


def check_certificate(cert: object, source: str) -> dict[str, Any] | None:
    """The ``certificate`` of ``artefact.json``, checked: ``None``, or ``bound`` (a finite number >= 0:
    the certified contraction bound over ``box``), ``sampled_max`` (a number <= ``bound``, or null),
    ``box`` (the input box it holds over) and ``method`` (text).

    Raises
    ------
    ArtefactError
        Naming the wrong entry.
    """
    if cert is None:
        return None
    if not isinstance(cert, dict):
        raise ArtefactError(f"{source}: 'certificate' must be an object with bound, sampled_max, box, method")
    missing = [k for k in ("bound", "sampled_max", "box", "method") if k not in cert]
    if missing:
        raise ArtefactError(f"{source}: the certificate lacks {', '.join(missing)}; retrain the model")
    bound = _number(cert["bound"])
    if bound is None or bound < 0:
        raise ArtefactError(f"{source}: certificate bound {cert['bound']!r} is not a finite number >= 0; retrain")
    sampled = cert["sampled_max"]
    if sampled is not None and (_number(sampled) is None or _number(sampled) > bound * (1 + 1e-9) + 1e-12):
        raise ArtefactError(
            f"{source}: certificate sampled_max {sampled!r} is not a number at most the bound {bound!r} (a sampled "
            "maximum above a certified bound means the bound is wrong); retrain"
        )
    if not isinstance(cert["method"], str) or not cert["method"]:
        raise ArtefactError(f"{source}: certificate method {cert['method']!r} must name the method")
    return dict(cert)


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
        if "certificate" in model.metrics:  # recurrent models: the certified contraction bound over their box
            meta["certificate"] = model.metrics["certificate"]
        (tmp / "artefact.json").write_text(_json(meta), encoding="utf-8")
    return out.target if isinstance(out, OutputDir) else Path(out)


def load_model(path: str | os.PathLike[str], *, kind: FeedforwardKind | None = None) -> TrainedModel:
    """Load a model directory written by :func:`save_model`.

    Raises
    ------
    ArtefactError
        If the directory or a file is missing, the format tag is not :data:`ARTEFACT_FORMAT`, the kind
        is missing, unknown, differs from ``kind`` or from ``feedforward.json``'s, the ``plant`` record
        is partial or inconsistent (:func:`check_plant_record`), or the ``certificate`` is malformed
        (:func:`check_certificate`).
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
    if not isinstance(meta, dict):
        raise ArtefactError(f"{meta_path}: not an artefact record (a JSON object); retrain the model")
    if meta.get("format") != ARTEFACT_FORMAT:
        found = "no format tag" if "format" not in meta else f"model format {meta.get('format')!r}"
        raise ArtefactError(
            f"{meta_path}: {found}, this pgnn-casadi ({__version__}) reads {ARTEFACT_FORMAT!r}; retrain the model "
            "with this version"
        )
    if "kind" not in meta:
        raise ArtefactError(
            f"{meta_path}: no model kind (one of {', '.join(k.value for k in FeedforwardKind)}); retrain the model"
        )
    try:
        k = FeedforwardKind(meta["kind"])
    except (TypeError, ValueError):
        raise ArtefactError(
            f"{meta_path}: unknown model kind {meta.get('kind')!r} (one of "
            f"{', '.join(k.value for k in FeedforwardKind)}); retrain the model"
        ) from None
    if kind is not None and k is not kind:
        raise ArtefactError(f"{path}: holds a {k.value} model, expected {kind.value}")
    spec = FeedforwardSpec.load(path / "feedforward.json")
    if spec.kind is not k:
        raise ArtefactError(
            f"{path}: artefact.json says kind {k.value!r}, feedforward.json holds a {spec.kind.value!r} model; the "
            "directory mixes two models: retrain it (or restore the matching artefact.json)"
        )
    plant = check_plant_record(meta.get("plant"), str(meta_path))
    check_certificate(meta.get("certificate"), str(meta_path))
    state = {}
    wpath = path / "weights.npz"
    if wpath.is_file():
        with np.load(wpath) as z:
            state = {n: z[n] for n in z.files}
    hist_path = path / "history.json"
    history = json.loads(hist_path.read_text(encoding="utf-8")) if hist_path.is_file() else {}
    return TrainedModel(k, spec, state, history, meta.get("metrics", {}), meta.get("settings", {}), plant)
