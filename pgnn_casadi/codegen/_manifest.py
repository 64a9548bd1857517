"""``manifest.json`` of an export directory: writer, reader, and test-vector replay from the files alone.

:func:`replay` needs nothing but the directory: it checks every file's SHA-256, then runs the
manifest's vectors through each artefact present -- the ST and SCL function blocks and their
replay programs in the interpreter (float32 emulation for REAL), the PLCopen XML rebuilt into ST,
the C variants compiled with gcc (``ctypes``; ``casadi.external`` for the double stateless
function) and the ONNX step and block in onnxruntime -- and reports the largest error and the
mismatches. :func:`~._verify.verify` adds the external tools (iec2c, clang, cppcheck, the schema).
"""

from __future__ import annotations

import ctypes
import dataclasses
import hashlib
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ArtefactError
from ._block import Precision
from ._vectors import TestVectors

__all__ = ["MANIFEST_FORMAT", "ReplayResult", "read_manifest", "replay", "sha256_file"]

MANIFEST_FORMAT = "pgnn-casadi/codegen-manifest/1"


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def read_manifest(out_dir: str | Path, *, verify: bool = True) -> dict[str, Any]:
    """Load ``out_dir/manifest.json``; with ``verify`` check format and every file's SHA-256.

    Raises
    ------
    ArtefactError
        If the manifest is missing, of another format, or a file is missing or changed.
    """
    path = Path(out_dir) / "manifest.json"
    if not path.is_file():
        raise ArtefactError(f"{path}: no manifest; export the model with 'pgnn-fit export'")
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise ArtefactError(f"{path}: not JSON ({exc})") from None
    if m.get("format") != MANIFEST_FORMAT:
        raise ArtefactError(f"{path}: format {m.get('format')!r}, expected {MANIFEST_FORMAT!r}; re-export")
    if verify:
        for f in m["files"]:
            p = Path(out_dir) / f["path"]
            if not p.is_file():
                raise ArtefactError(f"{p}: listed in the manifest but missing")
            if sha256_file(p) != f["sha256"]:
                raise ArtefactError(f"{p}: SHA-256 differs from the manifest (file was changed); re-export")
    return m


@dataclasses.dataclass(frozen=True)
class ReplayResult:
    """Replay of the vectors through one artefact: largest error (% and relative) and mismatches."""

    artefact: str
    n: int
    max_abs_err: float
    max_rel_err: float
    mismatches: int
    program_mismatches: int | None = None


def _compare(
    name: str, tv: TestVectors, got: dict[str, np.ndarray], tol: tuple[float, float], program: int | None = None
) -> ReplayResult:
    bad = np.zeros(tv.n, dtype=bool)
    abs_err = rel_err = 0.0
    for o in ("u_ff_pct", "u_phy_pct"):
        e = np.abs(np.asarray(got[o], dtype=float) - tv.expected[o])
        ok = e <= tol[0] + tol[1] * np.abs(tv.expected[o])
        bad |= ~ok
        abs_err = max(abs_err, float(np.max(e)))
        rel_err = max(rel_err, float(np.max(e / np.maximum(1.0, np.abs(tv.expected[o])))))
    bad |= np.asarray(got["status"]) != tv.expected["status"]
    return ReplayResult(name, tv.n, abs_err, rel_err, int(bad.sum()), program)


def _st_replay(m: dict, tv: TestVectors, texts: list[str], name: str, program: str | None = None) -> ReplayResult:
    from ._st_interpreter import STProgram, run_block

    prog = STProgram(texts, names=[f"{name} {i}" for i in range(len(texts))])
    block = m["interface"]["block"]
    ins = {k: v[None, :] for k, v in tv.inputs.items()}
    out = run_block(prog, block, ins, outputs=["u_ff_pct", "u_phy_pct", "status"])
    got = {k: v[0] for k, v in out.items() if k != "ops"}
    test = prog.instantiate(program or m["interface"]["test_program"])
    test.call()
    return _compare(name, tv, got, tv.tolerance, int(test["mismatches"][0]))


def _c_replay(m: dict, tv: TestVectors, d: Path, entry: dict) -> list[ReplayResult]:
    from ._c import compile_shared

    results = []
    recurrent = m["model"]["recurrent"]
    with tempfile.TemporaryDirectory() as tmp:
        so = compile_shared(d / entry["source"], Path(tmp) / f"lib{entry['function']}.so")
        lib = ctypes.CDLL(str(so))
        T = ctypes.c_double if entry["real"] == "double" else ctypes.c_float
        fn = entry["function"]
        state = ctypes.create_string_buffer(lib[f"{fn}_state_size"]())
        outs = [T(), T(), T()]
        got = {"u_ff_pct": [], "u_phy_pct": [], "status": []}
        names = [p["name"] for p in m["interface"]["inputs"]]
        for k in range(tv.n):
            if recurrent:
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
        tol = Precision.LREAL.tolerance if entry["real"] == "double" else Precision.REAL.tolerance
        results.append(_compare(f"c:{fn}", tv, got, tol))
        if entry["real"] == "double":
            import casadi as ca

            f = ca.external(fn, str(so))
            X = tv.step_inputs
            if recurrent:
                res = f.map(X.shape[0])(X[:, :4].T, X[:, 4:5].T)
            else:
                res = f.map(X.shape[0])(*[X[:, i : i + 1].T for i in range(X.shape[1])])
            val = np.array(res[0]).ravel()
            e = np.abs(val - tv.step_expected[:, 0])
            rel = e / np.maximum(1.0, np.abs(tv.step_expected[:, 0]))
            results.append(
                ReplayResult(
                    f"casadi.external:{fn}", X.shape[0], float(e.max()), float(rel.max()), int(np.sum(rel > 1e-12))
                )
            )
    return results


def replay(out_dir: str | Path) -> list[ReplayResult]:
    """Replay the manifest's vectors through every artefact in ``out_dir`` (see the module docstring)."""
    from ._plcopen import plcopen_to_st
    from ._scl import scl_to_st

    d = Path(out_dir)
    m = read_manifest(d)
    tv = TestVectors.from_json(m["test_vectors"], n_regressor=len(m["interface"]["regressor"]))
    files = {f["role"]: f for f in m["files"]}
    results: list[ReplayResult] = []
    if "st_block" in files:
        results.append(
            _st_replay(
                m, tv, [(d / files[r]["path"]).read_text(encoding="utf-8") for r in ("st_block", "st_test")], "st"
            )
        )
    if "scl_block" in files:
        results.append(
            _st_replay(
                m,
                tv,
                [scl_to_st((d / files[r]["path"]).read_text(encoding="utf-8")) for r in ("scl_block", "scl_test")],
                "scl",
                m["interface"]["scl_test_block"],
            )
        )
    if "plcopen" in files:
        results.append(
            _st_replay(m, tv, [plcopen_to_st((d / files["plcopen"]["path"]).read_text(encoding="utf-8"))], "plcopen")
        )
    for entry in m.get("c", []):
        results += _c_replay(m, tv, d, entry)
    if "onnx" in files:
        from ._onnx import run_onnx

        out = run_onnx(d / files["onnx"]["path"], tv.step_inputs)
        e = np.abs(out - tv.step_expected)
        rel = e / np.maximum(1.0, np.abs(tv.step_expected))
        tol = m["onnx"]["tolerance_rel"]
        results.append(
            ReplayResult(
                "onnx", tv.step_inputs.shape[0], float(e.max()), float(rel.max()), int(np.sum(rel.max(axis=1) > tol))
            )
        )
    if "onnx_block" in files:
        from ._onnx import run_onnx_block

        info = m["onnx"]["block"]
        got = run_onnx_block(
            d / files["onnx_block"]["path"],
            tv.inputs,
            recurrent=m["model"]["recurrent"],
            initial_state=info["initial_state"],
        )
        results.append(_compare("onnx_block", tv, got, (info["tolerance"]["abs"], info["tolerance"]["rel"])))
    return results
