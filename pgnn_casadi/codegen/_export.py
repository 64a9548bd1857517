"""``export``: a feedforward spec (or a model directory) -> verified PLC artefacts and ``manifest.json``.

Everything is built in a temporary sibling of the output directory and renamed into place at the
end, so a failed export (unknown format, unwritable directory, a model artefact of the wrong
format) leaves an existing output directory untouched.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import json
import math
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import casadi as ca

from .. import __version__
from ..errors import ConfigurationError, ContractionWarning, ExportError, MissingDependencyError, StabilityError
from ..feedforward import FeedforwardSpec
from ..files import OutputDir, output_dir
from ._block import STATUS_CODES, Block, ExportOptions, Format, Precision
from ._c import STRICT_CFLAGS, CReal, generate_c
from ._manifest import MANIFEST_FORMAT, sha256_file
from ._model import ModelRecord, box_ranges, certificate_of, load_model_dir
from ._plcopen import plcopen_xml, validate_plcopen
from ._scl import render_scl
from ._st import feedforward_pou, render_st, test_program_pou
from ._vectors import make_vectors
from ._verify import Verification, write_verification
from ._verify import verify as run_verification

__all__ = ["ExportResult", "export"]


class ExportResult(dict):
    """Summary of an export: ``out_dir``, ``manifest`` (the dict written), ``files``, ``warnings``,
    ``verification`` and ``verified`` (see :func:`export`), ``spec`` (the exported model)."""


def _ranges_from_plant(options: ExportOptions, plant: dict[str, Any]) -> tuple[ExportOptions, str]:
    """Fill unset input ranges from the checked ``plant`` record (the training parameter set; complete
    or empty, see :func:`pgnn_casadi.learn.load_model`)."""
    if not plant:
        return options, ""
    p_S, A_A, A_B, A_bar = (float(plant[k]) for k in ("p_S_Pa", "A_A_m2", "A_B_m2", "A_bar_m2"))
    changes: dict[str, tuple[float, float]] = {}
    if options.pL_range_bar is None:
        # pL_ref = F_ref / A_bar reaches p_S A_A / A_bar (> p_S on a differential cylinder) at the
        # largest push; a measured p_A - p_B stays within +-p_S
        changes["pL_range_bar"] = (-p_S * max(1.0, A_B / A_bar) / 1e5, p_S * max(1.0, A_A / A_bar) / 1e5)
    if options.F_range_kN is None:
        changes["F_range_kN"] = (-p_S * A_B / 1e3, p_S * A_A / 1e3)
    if not changes:
        return options, ""
    note = (
        f"input ranges from the training parameter set {plant.get('params', '')!r} (p_S = "
        f"{p_S / 1e5:g} bar): " + ", ".join(f"{k} = [{lo:.6g}, {hi:.6g}]" for k, (lo, hi) in changes.items())
    )
    return dataclasses.replace(options, **changes), note


def _parse_formats(formats: Format | str | Sequence[Format | str]) -> tuple[Format, ...]:
    if isinstance(formats, Format):
        return (formats,)
    if isinstance(formats, str):
        return Format.parse(formats)
    chosen: set[Format] = set()
    for f in formats:
        chosen |= set(_parse_formats(f))
    if not chosen:
        raise ExportError("no export format given; choose from c, st, scl, plcopen, onnx or all")
    return tuple(f for f in Format if f in chosen)


def _c_convention(block: Block, name: str, T: str) -> dict[str, str]:
    if block.recurrent:
        return {
            "state": f"{name}_state",
            "init": f"void {name}_init({name}_state* s, {T} pL0_bar, {T} u0_pct)",
            "step": f"int {name}_step({name}_state* s, {T} pL_next_bar, {T}* u_ff_pct, "
            f"{T}* u_phy_pct, {T}* u_nn_pct)  /* returns status */",
            "stateless": f"int {name}(const {T}** arg, {T}** res, casadi_int* iw, {T}* w, int mem) "
            "/* CasADi C API: arg = {pL_ref_bar[4], &u_prev_pct}, res = {&u_ff, &u_phy, &u_nn} */",
        }
    args = ", ".join(f"{T} {p.name}" for p in block.regressor)
    return {
        "state": f"{name}_state",
        "init": f"void {name}_init({name}_state* s)",
        "step": f"int {name}_step({name}_state* s, {args}, {T}* u_ff_pct, {T}* u_phy_pct, "
        f"{T}* u_nn_pct)  /* returns status */",
        "stateless": f"int {name}(const {T}** arg, {T}** res, casadi_int* iw, {T}* w, int mem) /* CasADi C API */",
    }


def export(
    model: FeedforwardSpec | str | os.PathLike[str],
    *,
    formats: Format | str | Sequence[Format | str],
    out_dir: str | os.PathLike[str] | OutputDir,
    precision: Precision | str = Precision.LREAL,
    options: ExportOptions | None = None,
    force: bool = False,
    allow_uncertified: bool = False,
    verify: bool = False,
    iec2c: Sequence[str | os.PathLike[str]] | None = None,
    tc6_xsd: str | os.PathLike[str] | None = None,
) -> ExportResult:
    """Generate PLC code for a feedforward model and write ``out_dir/manifest.json``.

    Parameters
    ----------
    model
        A :class:`~pgnn_casadi.feedforward.FeedforwardSpec` or a model directory holding
        ``feedforward.json`` (and optionally ``metrics.json``).
    formats
        :class:`Format` value(s) or a string (``"c"``, ``"st,scl"``, ``"all"``).
    out_dir
        Output directory, built aside and published whole (or, with ``force``, replacing an
        existing one); or an open :class:`~pgnn_casadi.files.OutputDir` of the caller, who then
        publishes it (``pgnn-fit export --verify`` replays the vectors before publishing).
    precision
        REAL or LREAL for the ST/SCL/PLCopen code (C always gets double and float).
    options
        :class:`ExportOptions` (names, limits, number of test vectors).
    force
        Replace a non-empty ``out_dir``.
    allow_uncertified
        Export a recurrent model whose certificate (``artefact.json``'s, else the spec's global
        ``contraction_bound()``) is 1 or more; without it such a model is refused. The manifest's
        ``certificate`` says ``certified: false`` and a :class:`ContractionWarning` is raised.
    verify
        Run every available tool on the written files before publication (:func:`~._verify.verify`)
        and record them in ``manifest.json`` (``verification``, ``verified``). With a path as
        ``out_dir`` a failed verification raises :class:`ExportError` and nothing is published;
        with an open :class:`~pgnn_casadi.files.OutputDir` the caller decides (``result["verified"]``).
    iec2c
        MATIEC compilers for the verification (default: ``PGNN_IEC2C``, else ``iec2c`` on ``PATH``).
    tc6_xsd
        The PLCopen schema ``tc6_xml_v201.xsd`` for the verification (default ``PGNN_TC6_XSD``).

    Returns
    -------
    ExportResult
        ``out_dir``, ``files``, ``manifest``, ``warnings``, ``verification`` (list of
        :class:`~._verify.Verification`, empty without ``verify``) and ``verified``.

    Raises
    ------
    ExportError
        Unknown format, unwritable or invalid output directory, or a failed self-check.
    StabilityError
        For an uncertified recurrent model (bound >= 1) without ``allow_uncertified``.
    ArtefactError
        If the model directory is missing or malformed: ``feedforward.json`` or ``artefact.json`` of
        another format, no or another kind, a partial ``plant`` record, a malformed certificate.
    OutputExistsError
        If ``out_dir`` is not empty and ``force`` is false.

    Warns
    -----
    ContractionWarning
        For an uncertified model exported with ``allow_uncertified``, and when the certificate's box
        does not cover the block's input and output ranges.
    """
    fmts = _parse_formats(formats)
    prec = Precision.parse(precision)
    if isinstance(model, FeedforwardSpec):
        record = ModelRecord(model, None, {}, None, False)
        source = "in-memory FeedforwardSpec"
    else:
        record = load_model_dir(model)
        source = str(Path(model).resolve())
    spec, metrics = record.spec, record.metrics
    options = options or ExportOptions()
    limits_source = "options or the defaults without a training record (paper: p_S = 55 bar)"
    options, note = _ranges_from_plant(options, record.plant)
    limits_source = note or limits_source
    notes: list[str] = []
    if not record.artefact and not isinstance(model, FeedforwardSpec):
        notes.append("no artefact.json: exported from feedforward.json alone (no training record, no certificate)")
    cert = certificate_of(spec, record.certificate)
    box = box_ranges(cert["box"], spec) if cert is not None else None
    if box is not None and options.u_range_pct is None:
        # the certificate holds over its box: its u interval (the range of u seen in training with the
        # trainer's margin) is the clip of the output, so the recursion never leaves the certified box
        lo, hi = max(box[-1][0], spec.u_min), min(box[-1][1], spec.u_max)
        if lo < hi:
            options = dataclasses.replace(options, u_range_pct=(lo, hi))
            notes.append(f"output range [{lo:.6g}, {hi:.6g}] %: the u interval of the certificate's box")
    block = Block.from_spec(spec, options)
    bound = spec.contraction_bound() if spec.recurrent else None
    if cert is not None and not cert["certified"]:
        msg = (
            f"the {spec.kind.value} model is not certified: its contraction bound is {cert['bound']:.4g} >= 1 "
            f"({cert['source']}), so an error in u[k-1] may not die out on the PLC"
        )
        if not allow_uncertified:
            raise StabilityError(
                f"{msg}. Retrain it certified (pgnn-fit train certifies recurrent models), or export it anyway "
                "with --allow-uncertified (allow_uncertified=True): the manifest then says certified: false"
            )
        warnings.warn(msg + " (exported with --allow-uncertified)", ContractionWarning, stacklevel=2)
        notes.append(msg + " (exported with --allow-uncertified)")
    if cert is not None:
        cert["covers_block"] = _covers(box, block) if box is not None else None
        if cert["covers_block"] is False:
            msg = (
                f"the certificate's box {cert['box']} does not cover the block's ranges (pL_ref "
                f"[{block.in_min[0]:.6g}, {block.in_max[0]:.6g}] bar, u [{block.u_min:.6g}, {block.u_max:.6g}] %): "
                "outside it the bound is not certified; give --pL-range within the box"
            )
            warnings.warn(msg, ContractionWarning, stacklevel=2)
            notes.append(msg)
    vectors = make_vectors(block, precision=prec, n=options.n_vectors, seed=options.seed)

    inputs = [] if isinstance(model, FeedforwardSpec) else [model]
    with contextlib.ExitStack() as stack:
        try:
            tmp = stack.enter_context(output_dir(out_dir, force=force, inputs=inputs))
        except ConfigurationError as exc:  # export's documented error for an unusable out_dir
            raise ExportError(str(exc)) from None
        files: list[dict[str, str]] = []
        c_entries: list[dict[str, str]] = []
        onnx_info: dict[str, Any] | None = None

        def put(role: str, fmt: Format, name: str, text: str | bytes) -> None:
            p = tmp / name
            if isinstance(text, bytes):
                p.write_bytes(text)
            else:
                p.write_text(text, encoding="utf-8")
            files.append({"role": role, "format": fmt.value, "path": name})

        fb = feedforward_pou(block, precision=prec)
        tp = test_program_pou(block, vectors, precision=prec)
        if Format.C in fmts:
            for real in CReal:
                src = generate_c(block, real=real)
                for fname, text in src.files.items():
                    put(f"c_{real.value}_{'source' if fname.endswith('.c') else 'header'}", Format.C, fname, text)
                tol = (Precision.LREAL if real is CReal.DOUBLE else Precision.REAL).tolerance
                c_entries.append(
                    {
                        "real": real.value,
                        "function": src.name,
                        "source": f"{src.name}.c",
                        "header": f"{src.name}.h",
                        **_c_convention(block, src.name, real.value),
                        "tolerance": {"abs": tol[0], "rel": tol[1]},
                        "cflags": " ".join(STRICT_CFLAGS),
                    }
                )
        if Format.ST in fmts:
            put("st_block", Format.ST, f"{block.fb_name}.st", render_st(fb))
            put("st_test", Format.ST, f"{tp.name}.st", render_st(tp))
        if Format.SCL in fmts:
            put("scl_block", Format.SCL, f"{block.fb_name}.scl", render_scl(fb))
            put("scl_test", Format.SCL, f"{tp.scl_name}.scl", render_scl(tp))
        if Format.PLCOPEN in fmts:
            xml = plcopen_xml([fb, tp], project_name=block.fb_name)
            try:
                validate_plcopen(xml)
            except MissingDependencyError as exc:  # verification only: export without it, and say so
                notes.append(f"PLCopen XML not validated against TC6 0201 ({exc})")
            put("plcopen", Format.PLCOPEN, f"{block.base_name}_plcopen.xml", xml)
        if Format.ONNX in fmts:
            from ._onnx import BLOCK_INPUTS, BLOCK_OUTPUTS, block_initial_state, export_onnx, export_onnx_block

            rep = export_onnx(block, tmp / f"{block.base_name}.onnx", check_inputs=vectors.step_inputs)
            files.append({"role": "onnx", "format": Format.ONNX.value, "path": f"{block.base_name}.onnx"})
            export_onnx_block(block, tmp / f"{block.base_name}_block.onnx")
            files.append({"role": "onnx_block", "format": Format.ONNX.value, "path": f"{block.base_name}_block.onnx"})
            onnx_info = {
                "opset": rep.opset,
                "input": "phi",
                "input_shape": ["batch", block.n_regressor],
                "outputs": ["u_ff_pct", "u_phy_pct", "u_nn_pct"],
                "dtype": "float32",
                "checked_inputs": rep.n_checked,
                "ort_vs_torch_rel": rep.ort_vs_torch,
                "ort_vs_torch_within_1e-6": bool(rep.ort_vs_torch <= 1e-6),
                "float32_vs_model_abs_pct": rep.float32_vs_model,
                "float16_vs_model_abs_pct": rep.float16_vs_model,
                "tolerance_rel": 1e-4,
                "note": "stateless step only (no history, guard or saturation); float16 error is a "
                "hint of NPU accuracy",
                "block": {
                    "file": f"{block.base_name}_block.onnx",
                    "inputs": list(BLOCK_INPUTS[block.recurrent]),
                    "outputs": list(BLOCK_OUTPUTS),
                    "state": (
                        ["pL_ref[k]_bar", "pL_ref[k-1]_bar", "pL_ref[k-2]_bar", "u[k-1]_pct", "initialised"]
                        if block.recurrent
                        else ["u_prev_pct"]
                    ),
                    "initial_state": block_initial_state(block),
                    "dtype": "float32",
                    "tolerance": {"abs": Precision.REAL.tolerance[0], "rel": Precision.REAL.tolerance[1]},
                    "note": "the whole guarded block (history, clamps, NaN hold, status): shapes (batch, 1) and "
                    "(batch, len(state)); feed state_next back as the next call's state; reset = 1.0 for TRUE",
                },
            }
        for f in files:
            f["sha256"] = sha256_file(tmp / f["path"])
        manifest = {
            "format": MANIFEST_FORMAT,
            "package_version": __version__,
            "casadi_version": ca.__version__,
            "created": datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat(),
            "source": source,
            "formats": [f.value for f in fmts],
            "precision": prec.value,
            "model": {
                "kind": spec.kind.value,
                "recurrent": spec.recurrent,
                "Ts_s": spec.Ts,
                "spec_sha256": _spec_hash(spec),
                "contraction_bound": bound,
                "contraction_warning": bool(cert is not None and not cert["certified"]),
                "metadata": dict(spec.metadata),
                "training_metrics": metrics,
            },
            "interface": {
                "block": block.fb_name,
                "test_program": tp.name,
                "scl_test_block": tp.scl_name,
                "calling_convention": (
                    "call the block once per sampling period Ts; recurrent models: pass the "
                    "reference one sample ahead (pL_next_bar = F_ref[k+1] / A_bar in bar), "
                    "use u_ff_pct as the valve feedforward; the history and u[k-1] live "
                    "inside the block"
                ),
                "inputs": [_port(p, Block.iec_type(p, prec)) for p in block.inputs],
                "outputs": [_port(p, Block.iec_type(p, prec)) for p in block.outputs],
                "regressor": [_port(p, prec.st_type) for p in block.regressor],
                "units_note": "SI value = value * si_factor (the generated code converts to the spec's SI "
                "scaling internally)",
                "limits": {
                    "input_min": block.in_min.tolist(),
                    "input_max": block.in_max.tolist(),
                    "u_min_pct": block.u_min,
                    "u_max_pct": block.u_max,
                    "u_range_source": block.u_range_source,
                    "spec_u_min_pct": spec.u_min,
                    "spec_u_max_pct": spec.u_max,
                    "nn_limit_pct": block.nn_limit,
                    "finite_max": 1e30,
                    "input_range_source": limits_source,
                },
                "status_codes": {str(k): v for k, v in STATUS_CODES.items()},
            },
            "certificate": cert,
            "guard": _guard_record(block, cert),
            "c": c_entries,
            "onnx": onnx_info,
            "files": files,
            "warnings": notes,
            "verification": [],
            "verified": False,
            "test_vectors": vectors.to_json(),
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1), encoding="utf-8")
        records: list[Verification] = []
        if verify:
            records = run_verification(tmp, spec=spec, iec2c=iec2c, tc6_xsd=tc6_xsd)
            manifest = write_verification(tmp, records)
            if not manifest["verified"] and not isinstance(out_dir, OutputDir):
                failed = "; ".join(f"{r.tool} {r.target}: {r.detail[:200]}" for r in records if r.passed is False)
                raise ExportError(f"verification failed, nothing was published: {failed}")
    out = out_dir.target if isinstance(out_dir, OutputDir) else Path(out_dir)
    res = ExportResult(
        out_dir=out,
        files=[f["path"] for f in files] + ["manifest.json"],
        manifest=manifest,
        warnings=notes,
        verification=records,
        verified=manifest["verified"],
        spec=spec,
    )
    return res


def _guard_record(block: Block, cert: dict[str, Any] | None) -> dict[str, Any]:
    """The fallback and its recovery, in figures (manifest ``guard``)."""
    rho = float(cert["bound"]) if cert is not None else 0.0
    span = block.u_max - block.u_min
    within = None
    if block.recurrent and rho < 1:
        within = 3 + (0 if rho == 0 or span <= 0.1 else math.ceil(math.log(0.1 / span) / math.log(rho)))
    return {
        "fallback": "an invalid input (NaN, Inf, |x| > 1e30) or a rejected model output holds the last output"
        + (" and the last reference" if block.recurrent else ""),
        "jump_at_fallback_pct": 0.0,
        "output_range_pct": [block.u_min, block.u_max],
        "recovery": {
            "status_normal_after_samples": 1,
            "history_clean_after_samples": 3 if block.recurrent else 0,
            "contraction_per_sample": rho if block.recurrent else None,
            "samples_to_within_0.1_pct": within if block.recurrent else 1,
            "note": (
                "from the first valid input the output is the model's; after 3 more samples the history holds "
                "only true references and the deviation from an uninterrupted run shrinks at least by "
                "contraction_per_sample each sample (the certified bound), from at most the output range"
            )
            if block.recurrent
            else "the benchmark block has no recursion: the first valid input gives the uninterrupted output",
        },
    }


def _covers(box: list[tuple[float, float]], block: Block) -> bool:
    """Whether the certificate's box (SI) holds every regressor the block can form."""
    if not block.recurrent:
        return True
    pl = (float(block.in_min[0]) * 1e5, float(block.in_max[0]) * 1e5)

    def slack(v: float) -> float:  # the block's bar limits are the box's Pa ones, rounded through the unit
        return 1e-9 * max(1.0, abs(v))

    ok = all(lo <= pl[0] + slack(pl[0]) and hi >= pl[1] - slack(pl[1]) for lo, hi in box[:4])
    return ok and box[4][0] <= block.u_min + slack(block.u_min) and box[4][1] >= block.u_max - slack(block.u_max)


def _port(p: Any, iec_type: str) -> dict[str, Any]:
    return {"name": p.name, "unit": p.unit, "si_factor": p.si_factor, "type": iec_type, "description": p.description}


def _spec_hash(spec: FeedforwardSpec) -> str:
    import hashlib

    d = spec.to_dict()
    d.pop("package_version", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()
