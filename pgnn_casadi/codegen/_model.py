"""What an export reads from a model directory, checked: the spec, the training record and the certificate.

:func:`load_model_dir` loads a model directory with :func:`pgnn_casadi.learn.load_model`, which
checks ``artefact.json``'s format tag, the kind (also against ``feedforward.json``), the ``plant``
record (empty, or complete and consistent) and the certificate's structure; a mismatch is an
:class:`~pgnn_casadi.errors.ArtefactError` naming the file and the fix. A directory with only
``feedforward.json`` (the documented minimum) exports without a training record.

:func:`certificate_of` decides whether a recurrent model is certified: the ``certificate`` of
``artefact.json`` (``bound``, ``sampled_max``, ``box``, ``method``; computed at training time over the
model's admissible input box) when there is one, else the spec's global bound
:meth:`~pgnn_casadi.feedforward.FeedforwardSpec.contraction_bound`, which holds for every input.
Certified means the bound is below 1. :func:`box_ranges` reads the box.

Examples
--------
>>> from pgnn_casadi.codegen._examples import ExampleKind, example_spec
>>> cert = certificate_of(example_spec(ExampleKind.PGNN, seed=1), None)
>>> cert["certified"], cert["source"]
(True, 'FeedforwardSpec.contraction_bound (no certificate in artefact.json)')
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ArtefactError
from ..feedforward import RECURRENT_INPUTS, FeedforwardSpec

__all__ = ["ModelRecord", "box_ranges", "certificate_of", "load_model_dir"]


@dataclasses.dataclass(frozen=True)
class ModelRecord:
    """A loaded model directory: ``spec``, ``metrics`` (``metrics.json``), ``plant`` (the checked training
    record, ``{}`` without one), ``certificate`` (``artefact.json``'s, checked, or ``None``) and ``artefact``
    (whether there was an ``artefact.json``)."""

    spec: FeedforwardSpec
    metrics: dict[str, Any] | None
    plant: dict[str, Any]
    certificate: dict[str, Any] | None
    artefact: bool


def load_model_dir(model: str | os.PathLike[str]) -> ModelRecord:
    """Load ``MODEL_DIR`` (see the module docstring).

    Raises
    ------
    ArtefactError
        If the directory or ``feedforward.json`` is missing, ``artefact.json`` or ``metrics.json`` is
        malformed, or they do not describe one consistent model.
    """
    d = Path(model)
    if not d.is_dir():
        raise ArtefactError(f"{d}: model directory not found (expected a folder with feedforward.json)")
    metrics = None
    mp = d / "metrics.json"
    if mp.is_file():
        try:
            metrics = json.loads(mp.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise ArtefactError(f"{mp}: not JSON ({exc}); fix or remove it") from None
    if not (d / "artefact.json").is_file():
        return ModelRecord(FeedforwardSpec.load(d / "feedforward.json"), metrics, {}, None, False)
    from ..learn import load_model

    tm = load_model(d)  # format tag, kind, plant record and certificate checked
    cert = getattr(tm, "certificate", None)
    if cert is None:  # the artefact's certificate, checked by load_model
        cert = json.loads((d / "artefact.json").read_text(encoding="utf-8")).get("certificate")
    return ModelRecord(tm.spec, metrics, dict(tm.plant), cert, True)


def _pair(v: object) -> tuple[float, float] | None:
    if isinstance(v, dict):
        v = [v.get("lo", v.get("min")), v.get("hi", v.get("max"))]
    if isinstance(v, list | tuple) and len(v) == 2:
        try:
            lo, hi = float(v[0]), float(v[1])  # type: ignore[arg-type]
        except (TypeError, ValueError):
            return None
        if np.isfinite(lo) and np.isfinite(hi) and lo <= hi:
            return lo, hi
    return None


def box_ranges(box: object, spec: FeedforwardSpec) -> list[tuple[float, float]] | None:
    """The certificate's box as one ``(lo, hi)`` per input of ``spec`` (SI: Pa and %), or ``None``.

    Accepted: a list of ``[lo, hi]`` per input; an object keyed by the input names
    (``pL_ref[k+1]``, ..., ``u[k-1]``) with ``[lo, hi]`` or ``{"lo", "hi"}``; ``{"lo": [...], "hi":
    [...]}``; or an object keyed ``pL_ref``/``pL`` (one range for the four pressures) and ``u_prev``/``u``.
    """
    n = spec.n_inputs
    if isinstance(box, list | tuple) and len(box) == n:
        pairs = [_pair(b) for b in box]
        return None if any(p is None for p in pairs) else pairs  # type: ignore[return-value]
    if not isinstance(box, dict):
        return None
    if all(nm in box for nm in spec.input_names):
        pairs = [_pair(box[nm]) for nm in spec.input_names]
        return None if any(p is None for p in pairs) else pairs  # type: ignore[return-value]
    for lo_key, hi_key in (("lo", "hi"), ("min", "max"), ("lower", "upper")):
        lo, hi = box.get(lo_key), box.get(hi_key)
        if isinstance(lo, list | tuple) and isinstance(hi, list | tuple) and len(lo) == len(hi) == n:
            pairs = [_pair([a, b]) for a, b in zip(lo, hi, strict=True)]
            return None if any(p is None for p in pairs) else pairs  # type: ignore[return-value]
    if spec.input_names == RECURRENT_INPUTS:
        pl = next((_pair(box[k]) for k in ("pL_ref", "pL", "pL_Pa", "pL_ref_Pa") if k in box), None)
        u = next((_pair(box[k]) for k in ("u_prev", "u", "u_pct", "u_prev_pct", "u[k-1]") if k in box), None)
        if pl is not None and u is not None:
            return [pl, pl, pl, pl, u]
    return None


def certificate_of(spec: FeedforwardSpec, artefact_certificate: dict[str, Any] | None) -> dict[str, Any] | None:
    """The certificate an export records and acts on (``None`` for the benchmark NN, which has no recursion).

    Keys: ``bound``, ``sampled_max``, ``box``, ``method`` (as in ``artefact.json``), ``source``
    (``artefact.json`` or the global bound of the spec) and ``certified`` (``bound < 1``).
    """
    if not spec.recurrent:
        return None
    if artefact_certificate is not None:
        cert = {k: artefact_certificate.get(k) for k in ("bound", "sampled_max", "box", "method")}
        cert["source"] = "artefact.json"
    else:
        cert = {
            "bound": float(spec.contraction_bound()),
            "sampled_max": None,
            "box": "all inputs",
            "method": "global Lipschitz bound |theta_u| + |output_scale| / |input_scale_u| ||W1[:, u]||_2 "
            "prod ||W_l||_2 (tanh and ReLU are 1-Lipschitz)",
            "source": "FeedforwardSpec.contraction_bound (no certificate in artefact.json)",
        }
    cert["certified"] = bool(float(cert["bound"]) < 1.0)
    return cert
