"""``--verify``: every tool that can check an export directory, each with its figures (``verification``).

:func:`verify` runs, on an export directory (normally the staging directory before publication),
whichever of these tools are present and records one :class:`Verification` per tool and target:

========================  ==============================================================================
tool                      what is checked
========================  ==============================================================================
``python``                the manifest's expected outputs (the Python block model) against the spec's own
                          CasADi Functions in SI units: the step vectors against ``step_function``, the
                          sequence against the guarded ``guarded_step_function`` (needs ``spec=``)
``st-interpreter``        the ST and SCL blocks with their test programs and the PLCopen XML rebuilt into
                          ST, run by the package's interpreter (float32 arithmetic for REAL)
``iec2c``                 each MATIEC compiler found (:func:`~._iec2c.find_iec2c`): the ``.st`` files
                          translated to C, compiled, the vectors through the compiled block and the
                          export's test ``PROGRAM`` run once; without one the record says *not run*
``gcc``, ``clang``        each C variant compiled with :data:`~._c.STRICT_CFLAGS` (source and header
                          alone), then the vectors through ``<name>_step`` (``ctypes``); gcc also loads
                          the double stateless function with ``casadi.external``
``cppcheck``              static analysis of each C variant (:data:`CPPCHECK_FLAGS`: nothing reported)
``onnxruntime``           the ONNX step on the step vectors, the ONNX block on the sequence
``xsd``                   the PLCopen XML against TC6 0201: the ``plcopen`` package's schema classes, and
                          the schema file ``tc6_xml_v201.xsd`` itself (lxml, else ``xmllint``) when one is
                          given (``tc6_xsd=``, ``--tc6-xsd`` or ``PGNN_TC6_XSD``)
========================  ==============================================================================

A tool that is not installed gives a record with ``passed: null`` and the reason; ``gcc`` is
required (its absence is a failed record) and so is the ``plc`` extra (the interpreter and the
``plcopen`` schema classes: without it :class:`~pgnn_casadi.errors.MissingDependencyError` names
it). :func:`passed` is true when every record that ran passed.
"""

from __future__ import annotations

import ctypes
import dataclasses
import enum
import json
import os
import platform
import shutil
import subprocess
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import ExportError, MissingDependencyError
from ._block import FINITE_MAX
from ._c import STRICT_CFLAGS
from ._iec2c import Iec2c, find_iec2c, run_compiled
from ._manifest import _compare, read_manifest
from ._vectors import TestVectors

__all__ = ["CPPCHECK_FLAGS", "TC6_XSD_ENV", "Tool", "Verification", "passed", "verify", "write_verification"]

#: cppcheck options of the C check. ``unusedFunction`` is off (the API functions are called by the user's
#: code, not by the file), ``missingIncludeSystem`` too (the system headers are not given to cppcheck).
CPPCHECK_FLAGS: tuple[str, ...] = (
    "--enable=all",
    "--inconclusive",
    "--std=c99",
    "--quiet",
    "--suppress=unusedFunction",
    "--suppress=missingIncludeSystem",
)
#: Environment variable naming the PLCopen TC6 XML schema file (``tc6_xml_v201.xsd``).
TC6_XSD_ENV = "PGNN_TC6_XSD"


class Tool(enum.Enum):
    """The tools of :func:`verify` (the value is the ``tool`` of a record)."""

    PYTHON = "python"
    ST_INTERPRETER = "st-interpreter"
    IEC2C = "iec2c"
    GCC = "gcc"
    CLANG = "clang"
    CPPCHECK = "cppcheck"
    ONNXRUNTIME = "onnxruntime"
    XSD = "xsd"


@dataclasses.dataclass(frozen=True)
class Verification:
    """One tool's check of one target of an export.

    Attributes
    ----------
    tool
        ``python``, ``st-interpreter``, ``iec2c``, ``gcc``, ``clang``, ``cppcheck``, ``onnxruntime``, ``xsd``.
    version
        The tool's version (``None`` when it was not found).
    target
        What was checked (file names of the export, e.g. ``FB_PGNN_FF.st``).
    vectors
        Number of test vectors run (0 for compile-only and schema checks).
    max_abs_error
        Largest ``|actual - expected|`` of ``u_ff_pct`` and ``u_phy_pct`` (%), ``None`` without vectors.
    passed
        ``True``/``False``; ``None`` when the check was not run.
    mismatches
        Vectors outside the tolerance (``None`` without vectors).
    detail
        How it was checked, the failure, or why it was not run.
    """

    tool: str
    version: str | None
    target: str
    vectors: int
    max_abs_error: float | None
    passed: bool | None
    mismatches: int | None = None
    detail: str = ""

    def to_json(self) -> dict[str, Any]:
        """The manifest entry (keys ``tool``, ``version``, ``target``, ``vectors``, ``max_abs_error``,
        ``passed``, ``mismatches``, ``detail``)."""
        return dataclasses.asdict(self)

    def line(self) -> str:
        """One line for the terminal."""
        state = "not run" if self.passed is None else "passed" if self.passed else "FAILED"
        err = "" if self.max_abs_error is None else f" max|err|={self.max_abs_error:.3g} %"
        mis = "" if self.mismatches is None else f" mismatches={self.mismatches}"
        vec = f" n={self.vectors}" if self.vectors else ""
        return f"{self.tool:15s} {self.target:34s} {state:7s}{vec}{err}{mis}  ({self.version or '-'}) {self.detail}"


def passed(records: Sequence[Verification]) -> bool:
    """True when no record failed and at least one ran."""
    return any(r.passed for r in records) and not any(r.passed is False for r in records)


def _version(cmd: list[str]) -> str | None:
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    text = (proc.stdout or proc.stderr).strip().splitlines()
    return text[0].strip() if text else None


def _cc_version(cc: str) -> str | None:
    v = _version([cc, "-dumpfullversion"]) if cc == "gcc" else _version([cc, "--version"])
    return f"{cc} {v}" if cc == "gcc" and v else v


# ------------------------------------------------------------------------------ individual checks
def _python_check(m: dict, tv: TestVectors, spec: Any) -> list[Verification]:
    import casadi as ca

    version = f"pgnn-casadi {__version__}, casadi {ca.__version__}"
    factor = np.array([p["si_factor"] for p in m["interface"]["regressor"]])
    X = tv.step_inputs * factor
    f = spec.step_function()
    n = X.shape[0]
    if spec.recurrent:
        res = f.map(n)(X[:, :4].T, X[:, 4:5].T)
    else:
        res = f.map(n)(*[X[:, i : i + 1].T for i in range(X.shape[1])])
    got = np.column_stack([np.array(r).ravel() for r in res])
    err = np.abs(got - tv.step_expected)
    bad = int(np.sum(np.any(err > 1e-9 * np.maximum(1.0, np.abs(tv.step_expected)), axis=1)))
    records = [
        Verification(
            "python",
            version,
            "manifest step vectors",
            n,
            float(err[:, :2].max()),
            bad == 0,
            bad,
            "expected outputs (Block, numpy) against FeedforwardSpec.step_function (CasADi, SI) to 1e-9 relative",
        )
    ]
    lim = m["interface"]["limits"]
    guarded = dataclasses.replace(spec, u_range=(lim["u_min_pct"], lim["u_max_pct"])).guarded_step_function()
    u, compared = _casadi_sequence(guarded, m, tv, spec.recurrent)
    e = np.abs(u - tv.expected["u_ff_pct"])[compared]
    bad = int(np.sum(e > 1e-9 * np.maximum(1.0, np.abs(tv.expected["u_ff_pct"][compared]))))
    records.append(
        Verification(
            "python",
            version,
            "manifest sequence vectors",
            int(compared.sum()),
            float(e.max()) if e.size else 0.0,
            bad == 0,
            bad,
            f"the block's u_ff_pct against the spec's guarded CasADi step ({guarded.name()}, SI, the same "
            "training range) over the sequence, to 1e-9 relative (rows whose network correction the block "
            "rejected, a limit the CasADi step does not have, are skipped; the held output is carried on)",
        )
    )
    return records


def _casadi_sequence(f: Any, m: dict, tv: TestVectors, recurrent: bool) -> tuple[np.ndarray, np.ndarray]:
    """Run the spec's guarded CasADi step over the sequence vectors (the PLC's input range and reset applied
    outside it, as the block does); return its u_ff and the rows it is comparable on."""
    lim = m["interface"]["limits"]
    lo, hi = np.array(lim["input_min"]), np.array(lim["input_max"])
    u_lo, u_hi = lim["u_min_pct"], lim["u_max_pct"]
    u_start = min(max(0.0, u_lo), u_hi)
    status = tv.expected["status"]
    u = np.zeros(tv.n)
    compared = np.zeros(tv.n, dtype=bool)
    with np.errstate(invalid="ignore"):
        if recurrent:
            pn, u0, reset = tv.inputs["pL_next_bar"], tv.inputs["u0_pct"], tv.inputs["reset"]
            s = np.zeros(4)
            for k in range(tv.n):
                valid = abs(pn[k]) <= FINITE_MAX
                if reset[k] or k == 0:
                    p0 = float(np.clip(pn[k] if valid else 0.0, lo[0], hi[0]))
                    uc = float(np.clip(u0[k] if abs(u0[k]) <= FINITE_MAX else u_start, u_lo, u_hi))
                    s = np.array([p0 * 1e5, p0 * 1e5, p0 * 1e5, uc])
                x = float(np.clip(pn[k], lo[0], hi[0])) * 1e5 if valid else float(pn[k])
                out = f(s, x)
                u[k], s = float(out[0]), np.array(out[1]).ravel()
                compared[k] = not status[k] & 4
                if status[k] & 4:  # the block held its output: continue from it
                    s[3] = tv.expected["u_ff_pct"][k]
        else:
            names = [p["name"] for p in m["interface"]["inputs"]]
            si = [p["si_factor"] for p in m["interface"]["inputs"]]
            s = np.array([u_start])
            for k in range(tv.n):
                xs = []
                for i, nm in enumerate(names):
                    v = tv.inputs[nm][k]
                    xs.append(float(np.clip(v, lo[i], hi[i])) * si[i] if abs(v) <= FINITE_MAX else float(v))
                out = f(s, *xs)
                u[k], s = float(out[0]), np.array(out[1]).ravel()
                compared[k] = not status[k] & 4
                if status[k] & 4:  # the block held its output: continue from it
                    s[0] = tv.expected["u_ff_pct"][k]
    return u, compared


def _st_checks(m: dict, tv: TestVectors, d: Path, files: dict[str, dict]) -> list[Verification]:
    from ._manifest import _st_replay
    from ._plcopen import plcopen_to_st
    from ._scl import scl_to_st
    from ._st_interpreter import _parser

    _parser()  # without the plc extra: MissingDependencyError naming it (the interpreter is required)
    version = f"pgnn-casadi {__version__} ST interpreter, tree-sitter-iec61131-3-st"
    out = []
    jobs = []
    if "st_block" in files:
        jobs.append(("st", [(d / files[r]["path"]).read_text(encoding="utf-8") for r in ("st_block", "st_test")]))
    if "scl_block" in files:
        jobs.append(
            ("scl", [scl_to_st((d / files[r]["path"]).read_text(encoding="utf-8")) for r in ("scl_block", "scl_test")])
        )
    if "plcopen" in files:
        jobs.append(("plcopen", [plcopen_to_st((d / files["plcopen"]["path"]).read_text(encoding="utf-8"))]))
    targets = {
        "st": f"{files.get('st_block', {}).get('path')} + {files.get('st_test', {}).get('path')}",
        "scl": f"{files.get('scl_block', {}).get('path')} + {files.get('scl_test', {}).get('path')}",
        "plcopen": files.get("plcopen", {}).get("path"),
    }
    programs = {"scl": m["interface"]["scl_test_block"]}
    for name, texts in jobs:
        try:
            r = _st_replay(m, tv, texts, name, programs.get(name))
        except ExportError as exc:
            out.append(Verification("st-interpreter", version, targets[name], tv.n, None, False, None, str(exc)[:500]))
            continue
        ok = r.mismatches == 0 and r.program_mismatches == 0
        out.append(
            Verification(
                "st-interpreter",
                version,
                targets[name],
                tv.n,
                r.max_abs_err,
                ok,
                r.mismatches,
                f"block and test program (program mismatches {r.program_mismatches})",
            )
        )
    return out


def _iec2c_checks(m: dict, tv: TestVectors, d: Path, files: dict[str, dict], tools: list[Iec2c]) -> list[Verification]:
    if "st_block" not in files:
        return []
    target = f"{files['st_block']['path']} + {files['st_test']['path']}"
    if not tools:
        return [
            Verification(
                "iec2c",
                None,
                target,
                0,
                None,
                None,
                None,
                "not run: no iec2c found (give --iec2c PATH, set PGNN_IEC2C, or put iec2c on PATH)",
            )
        ]
    sources = [(d / files[r]["path"]).read_text(encoding="utf-8") for r in ("st_block", "st_test")]
    iface = m["interface"]
    out = []
    for tool in tools:
        with tempfile.TemporaryDirectory(prefix="pgnn-iec2c-") as work:
            try:
                run = run_compiled(
                    tool,
                    sources,
                    block=iface["block"],
                    program=iface["test_program"],
                    inputs=iface["inputs"],
                    outputs=[p["name"] for p in iface["outputs"]],
                    vectors=tv.inputs,
                    work=Path(work),
                )
            except ExportError as exc:
                out.append(Verification("iec2c", tool.version, target, 0, None, False, None, str(exc)[:800]))
                continue
        r = _compare("iec2c", tv, run.outputs, tv.tolerance)
        out.append(
            Verification(
                "iec2c",
                tool.version,
                files["st_block"]["path"],
                tv.n,
                r.max_abs_err,
                r.mismatches == 0,
                r.mismatches,
                f"{tool.path}: translated, C compiled with gcc, vectors through the compiled block",
            )
        )
        prog_ok = run.program_done and run.program_checked == tv.n and run.program_mismatches == 0
        out.append(
            Verification(
                "iec2c",
                tool.version,
                files["st_test"]["path"],
                run.program_checked,
                run.program_max_err,
                prog_ok,
                run.program_mismatches,
                f"{tool.path}: the compiled test PROGRAM (done={run.program_done}, first mismatch "
                f"{run.program_first_mismatch}; its max error is of u_ff_pct)",
            )
        )
    return out


def _c_vectors(m: dict, tv: TestVectors, so: Path, entry: dict) -> tuple[dict[str, list], int]:
    lib = ctypes.CDLL(str(so))
    T = ctypes.c_double if entry["real"] == "double" else ctypes.c_float
    fn = entry["function"]
    state = ctypes.create_string_buffer(lib[f"{fn}_state_size"]())
    outs = [T(), T(), T()]
    got: dict[str, list] = {"u_ff_pct": [], "u_phy_pct": [], "status": []}
    names = [p["name"] for p in m["interface"]["inputs"]]
    for k in range(tv.n):
        if m["model"]["recurrent"]:
            if tv.inputs["reset"][k]:
                lib[f"{fn}_init"](state, T(tv.inputs["pL_next_bar"][k]), T(tv.inputs["u0_pct"][k]))
            s = lib[f"{fn}_step"](state, T(tv.inputs["pL_next_bar"][k]), *map(ctypes.byref, outs))
        else:
            if k == 0:
                lib[f"{fn}_init"](state)
            s = lib[f"{fn}_step"](state, *[T(tv.inputs[nm][k]) for nm in names], *map(ctypes.byref, outs))
        got["u_ff_pct"].append(outs[0].value)
        got["u_phy_pct"].append(outs[1].value)
        got["status"].append(s)
    return got, tv.n


def _c_checks(m: dict, tv: TestVectors, d: Path, compilers: Sequence[str]) -> list[Verification]:
    out: list[Verification] = []
    for cc in compilers:
        exe = shutil.which(cc)
        version = _cc_version(cc) if exe else None
        for entry in m.get("c", []):
            src = d / entry["source"]
            if exe is None:
                required = cc == "gcc"
                out.append(
                    Verification(
                        cc,
                        None,
                        entry["source"],
                        0,
                        None,
                        False if required else None,
                        None,
                        f"{'FAILED' if required else 'not run'}: {cc} not found",
                    )
                )
                continue
            with tempfile.TemporaryDirectory(prefix="pgnn-cc-") as tmp:
                hdr = Path(tmp) / "header_only.c"
                hdr.write_text(f'#include "{entry["header"]}"\n', encoding="utf-8")
                problems = []
                for unit, extra in ((src, []), (hdr, ["-I", str(d)])):
                    proc = subprocess.run(
                        [exe, *STRICT_CFLAGS, *extra, "-c", str(unit), "-o", os.devnull],
                        capture_output=True,
                        text=True,
                        check=False,
                    )
                    if proc.returncode != 0 or proc.stderr.strip():
                        problems.append(f"{unit.name}: {proc.stderr.strip()[:600]}")
                if problems:
                    out.append(Verification(cc, version, entry["source"], 0, None, False, None, "; ".join(problems)))
                    continue
                so = Path(tmp) / f"lib{entry['function']}.so"
                from ._c import compile_shared

                compile_shared(src, so, cc=exe)
                got, n = _c_vectors(m, tv, so, entry)
                tol = tuple(entry["tolerance"][k] for k in ("abs", "rel")) if "tolerance" in entry else tv.tolerance
                r = _compare(cc, tv, got, tol)  # type: ignore[arg-type]
                flags = " ".join(STRICT_CFLAGS)
                out.append(
                    Verification(
                        cc,
                        version,
                        entry["source"],
                        n,
                        r.max_abs_err,
                        r.mismatches == 0,
                        r.mismatches,
                        f"{flags} (source and header alone) warning-free; vectors through {entry['function']}_step",
                    )
                )
                if cc == "gcc" and entry["real"] == "double":
                    out.append(_casadi_external(tv, so, entry, m["model"]["recurrent"], version))
    return out


def _casadi_external(tv: TestVectors, so: Path, entry: dict, recurrent: bool, version: str | None) -> Verification:
    import casadi as ca

    fn = entry["function"]
    f = ca.external(fn, str(so))
    X = tv.step_inputs
    if recurrent:
        res = f.map(X.shape[0])(X[:, :4].T, X[:, 4:5].T)
    else:
        res = f.map(X.shape[0])(*[X[:, i : i + 1].T for i in range(X.shape[1])])
    val = np.column_stack([np.array(r).ravel() for r in res])
    e = np.abs(val - tv.step_expected)
    bad = int(np.sum(np.any(e > 1e-12 * np.maximum(1.0, np.abs(tv.step_expected)), axis=1)))
    return Verification(
        "gcc",
        version,
        f"{entry['source']} (casadi.external)",
        X.shape[0],
        float(e[:, :2].max()),
        bad == 0,
        bad,
        f"the stateless {fn} loaded with casadi.external, step vectors to 1e-12 relative",
    )


def _cppcheck(m: dict, d: Path) -> list[Verification]:
    exe = shutil.which("cppcheck")
    version = _version([exe, "--version"]) if exe else None
    out = []
    for entry in m.get("c", []):
        if exe is None:
            out.append(
                Verification("cppcheck", None, entry["source"], 0, None, None, None, "not run: cppcheck not found")
            )
            continue
        proc = subprocess.run(
            [exe, *CPPCHECK_FLAGS, str(d / entry["source"])], capture_output=True, text=True, check=False
        )
        report = (proc.stdout + proc.stderr).strip()
        out.append(
            Verification(
                "cppcheck",
                version,
                entry["source"],
                0,
                None,
                proc.returncode == 0 and not report,
                None,
                " ".join(CPPCHECK_FLAGS) + (f": {report[:600]}" if report else ": nothing reported"),
            )
        )
    return out


def _onnx_check(m: dict, tv: TestVectors, d: Path, files: dict[str, dict]) -> list[Verification]:
    if "onnx" not in files:
        return []
    import onnxruntime as ort

    from ._onnx import run_onnx, run_onnx_block

    version = f"onnxruntime {ort.__version__}"
    out = run_onnx(d / files["onnx"]["path"], tv.step_inputs)
    e = np.abs(out - tv.step_expected)
    rel = e / np.maximum(1.0, np.abs(tv.step_expected))
    tol = m["onnx"]["tolerance_rel"]
    bad = int(np.sum(rel.max(axis=1) > tol))
    records = [
        Verification(
            "onnxruntime",
            version,
            files["onnx"]["path"],
            tv.step_inputs.shape[0],
            float(e[:, :2].max()),
            bad == 0,
            bad,
            f"float32 step on the step vectors, {tol:g} relative to max(1, |u|)",
        )
    ]
    if "onnx_block" in files:
        info = m["onnx"]["block"]
        got = run_onnx_block(
            d / files["onnx_block"]["path"],
            tv.inputs,
            recurrent=m["model"]["recurrent"],
            initial_state=info["initial_state"],
        )
        r = _compare("onnx_block", tv, got, (info["tolerance"]["abs"], info["tolerance"]["rel"]))
        records.append(
            Verification(
                "onnxruntime",
                version,
                files["onnx_block"]["path"],
                tv.n,
                r.max_abs_err,
                r.mismatches == 0,
                r.mismatches,
                "the guarded block, one call per vector with its state fed back (float32 bound)",
            )
        )
    return records


def _xsd_checks(d: Path, files: dict[str, dict], tc6_xsd: str | os.PathLike[str] | None) -> list[Verification]:
    if "plcopen" not in files:
        return []
    from ._plcopen import validate_plcopen

    path = d / files["plcopen"]["path"]
    text = path.read_text(encoding="utf-8")
    out = []
    try:
        from importlib.metadata import version as pkg_version

        validate_plcopen(text)  # without the plc extra: MissingDependencyError naming it
        out.append(
            Verification(
                "xsd",
                f"plcopen {pkg_version('plcopen')} (xsdata)",
                files["plcopen"]["path"],
                0,
                None,
                True,
                None,
                "TC6 0201 as encoded by the plcopen package: strict parse, required items present",
            )
        )
    except MissingDependencyError:
        raise
    except ExportError as exc:
        out.append(Verification("xsd", "plcopen (xsdata)", files["plcopen"]["path"], 0, None, False, None, str(exc)))
    xsd = tc6_xsd or os.environ.get(TC6_XSD_ENV)
    if not xsd:
        out.append(
            Verification(
                "xsd",
                None,
                files["plcopen"]["path"],
                0,
                None,
                None,
                None,
                "not run against tc6_xml_v201.xsd: give --tc6-xsd FILE or set PGNN_TC6_XSD",
            )
        )
        return out
    xsd = Path(xsd)
    if not xsd.is_file():
        raise ExportError(f"TC6 schema {xsd}: not found (--tc6-xsd / {TC6_XSD_ENV}: the file tc6_xml_v201.xsd)")
    try:
        from lxml import etree

        schema = etree.XMLSchema(etree.parse(str(xsd)))
        ok = schema.validate(etree.parse(str(path)))
        errors = "; ".join(str(e).replace("\n", " ") for e in list(schema.error_log)[:5])
        version = f"lxml {etree.__version__} (libxml2 {'.'.join(map(str, etree.LIBXML_VERSION))})"
    except ImportError:
        exe = shutil.which("xmllint")
        if exe is None:
            out.append(
                Verification("xsd", None, str(xsd.name), 0, None, None, None, "not run: neither lxml nor xmllint found")
            )
            return out
        proc = subprocess.run(
            [exe, "--noout", "--schema", str(xsd), str(path)], capture_output=True, text=True, check=False
        )
        ok, errors = proc.returncode == 0, proc.stderr.strip().replace("\n", " ")[:600]
        version = _version([exe, "--version"])
    out.append(
        Verification(
            "xsd",
            version,
            files["plcopen"]["path"],
            0,
            None,
            bool(ok),
            None,
            f"validated against {xsd.name}" + (f": {errors}" if not ok else ""),
        )
    )
    return out


# ------------------------------------------------------------------------------ the whole verification
def verify(
    out_dir: str | os.PathLike[str],
    *,
    spec: Any = None,
    iec2c: Sequence[str | os.PathLike[str]] | None = None,
    tc6_xsd: str | os.PathLike[str] | None = None,
    tools: Iterable[Tool] | None = None,
) -> list[Verification]:
    """Run every available tool on the export in ``out_dir`` (see the module docstring).

    Parameters
    ----------
    out_dir
        The export directory (its files are checked against the manifest's SHA-256 first).
    spec
        The exported :class:`~pgnn_casadi.feedforward.FeedforwardSpec`, for the ``python`` check
        (without it that record says it was not run).
    iec2c
        MATIEC compilers (executables or directories); default from ``PGNN_IEC2C`` or ``PATH``.
    tc6_xsd
        The PLCopen schema file ``tc6_xml_v201.xsd`` (default ``PGNN_TC6_XSD``).
    tools
        The tools to run (default: all of :class:`Tool`); ``gcc`` and the interpreter must be
        present when chosen, the others are used when found.

    Returns
    -------
    list of Verification
        In the order python, st-interpreter, iec2c, gcc/clang, cppcheck, onnxruntime, xsd.

    Raises
    ------
    ArtefactError
        If the manifest is missing or a file differs from its SHA-256.
    ExportError
        If an explicitly named iec2c or schema file is unusable.
    """
    d = Path(out_dir)
    m = read_manifest(d)
    tv = TestVectors.from_json(m["test_vectors"], n_regressor=len(m["interface"]["regressor"]))
    files = {f["role"]: f for f in m["files"]}
    chosen = set(Tool) if tools is None else set(tools)
    records: list[Verification] = []
    if Tool.PYTHON in chosen:
        if spec is not None:
            records += _python_check(m, tv, spec)
        else:
            records.append(
                Verification("python", None, "manifest test vectors", 0, None, None, None, "not run: needs the model")
            )
    if Tool.ST_INTERPRETER in chosen:
        records += _st_checks(m, tv, d, files)
    if Tool.IEC2C in chosen:
        records += _iec2c_checks(m, tv, d, files, find_iec2c(iec2c))
    records += _c_checks(m, tv, d, [t.value for t in (Tool.GCC, Tool.CLANG) if t in chosen])
    if Tool.CPPCHECK in chosen:
        records += _cppcheck(m, d)
    if Tool.ONNXRUNTIME in chosen:
        records += _onnx_check(m, tv, d, files)
    if Tool.XSD in chosen:
        records += _xsd_checks(d, files, tc6_xsd)
    return records


def write_verification(out_dir: str | os.PathLike[str], records: Sequence[Verification]) -> dict[str, Any]:
    """Write ``verification`` and ``verified`` into ``out_dir/manifest.json`` (before publication) and return it.

    ``verified`` is :func:`passed` of the records plus the platform the checks ran on.
    """
    path = Path(out_dir) / "manifest.json"
    m = json.loads(path.read_text(encoding="utf-8"))
    m["verification"] = [r.to_json() for r in records]
    m["verified"] = passed(records)
    m["verified_on"] = f"{platform.system()} {platform.machine()}, Python {platform.python_version()}"
    path.write_text(json.dumps(m, indent=1), encoding="utf-8")
    return m
