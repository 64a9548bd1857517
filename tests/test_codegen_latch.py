"""Issue 15, check 5: a block that cannot latch, in every target.

NaN, +-Inf and 1e35 inputs (single samples and a 20-sample outage) and corrupted states (NaN, Inf,
out of range) are run through the Python block model, the spec's guarded CasADi Function, the C
wrapper (double and float), the ST, SCL and PLCopen blocks (interpreter, LREAL and REAL), the ONNX
block (onnxruntime) and, when a MATIEC compiler is found, the ST compiled by iec2c. In each:

* nothing non-finite reaches an output or the state;
* the fallback holds the last output: the jump at an invalid sample is exactly zero (the rate limit
  of the hand-over is 0 %/sample);
* recovery: the first valid sample gives the model's output again (status without bit 8), the held
  reference leaves the history after 3 samples, and from then on the deviation from the fault-free
  run contracts at least with the certified bound rho per sample (|du[k+n]| <= rho^n |du[k]|);
* the benchmark block (no recursion) is back on the fault-free output at the first valid sample.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math

import numpy as np
import pytest

from pgnn_casadi.codegen import (
    Block,
    CReal,
    Dialect,
    ExampleKind,
    Precision,
    STProgram,
    example_spec,
    feedforward_pou,
    find_iec2c,
    generate_c,
    plcopen_to_st,
    plcopen_xml,
    render,
    render_scl,
    render_st,
    scl_to_st,
)
from pgnn_casadi.codegen._c import compile_shared
from pgnn_casadi.codegen._iec2c import run_compiled
from pgnn_casadi.codegen._onnx import block_initial_state, export_onnx_block, run_onnx_block

SPEC = example_spec(ExampleKind.PGNN, seed=1)
BLOCK = Block.from_spec(SPEC)
RHO = SPEC.contraction_bound()
N = 140
_k = np.arange(N)
P_TRUE = 20.0 + 0.125 * _k + 0.8 * np.sin(_k / 9.0)
P_FAULT = P_TRUE.copy()
P_FAULT[20] = np.nan
P_FAULT[35], P_FAULT[36] = np.inf, -np.inf
P_FAULT[50] = 1e35
P_FAULT[60:80] = np.nan  # an outage of 20 samples
INVALID = ~np.isfinite(P_FAULT) | (np.abs(P_FAULT) > 1e30)
U0 = 14.0


def _reference(p: np.ndarray) -> dict[str, np.ndarray]:
    ins = {"pL_next_bar": p[None], "u0_pct": np.full((1, N), U0), "reset": (_k == 0)[None]}
    out = BLOCK.reference_run(ins)
    return {k: out[k][0] for k in ("u_ff_pct", "u_phy_pct", "u_nn_pct", "status")}


REF_TRUE, REF_FAULT = _reference(P_TRUE), _reference(P_FAULT)


def _check_no_latch(u: np.ndarray, status: np.ndarray | None, u_true: np.ndarray, *, tol: float) -> None:
    assert np.all(np.isfinite(u))
    prev = np.concatenate([[np.nan], u[:-1]])
    jumps = np.abs(u - prev)[INVALID]
    assert np.all(jumps == 0.0), jumps  # held: a jump of zero at every invalid sample
    if status is not None:
        assert np.all((status[INVALID] & 8) != 0) and np.all((status[~INVALID] & 8) == 0)
    # recovery after the outage (last invalid sample 79): history clean after 3, then contraction
    start = 80 + 3
    d = np.abs(u - u_true)
    for n in range(1, N - start):
        assert d[start + n] <= RHO**n * d[start] + tol, (n, d[start + n], d[start])
    assert d[-1] <= max(tol, 1e-3 * d[start])


def test_python_block_model_cannot_latch():
    _check_no_latch(REF_FAULT["u_ff_pct"], REF_FAULT["status"], REF_TRUE["u_ff_pct"], tol=1e-12)
    assert REF_FAULT["u_ff_pct"][21] != REF_FAULT["u_ff_pct"][20]  # the model takes over at once
    assert np.all(REF_FAULT["u_phy_pct"][INVALID] == 0) and np.all(REF_FAULT["u_nn_pct"][INVALID] == 0)
    # the case: with u_prev = NaN (an uninitialised state) the output is the model's, not NaN forever
    st = BLOCK.initial_state(1)
    st.update(initialised=np.array([True]), hist=np.full((1, 3), 20.0), u_prev=np.array([np.nan]))
    out = BLOCK.reference_run({"pL_next_bar": P_TRUE[None, :10], "u0_pct": np.full((1, 10), U0),
                               "reset": np.zeros((1, 10), bool)}, state=st)  # fmt: skip
    assert np.all(np.isfinite(out["u_ff_pct"])) and out["status"][0, 0] & 16 and not np.any(out["status"][0, 1:] & 16)


def test_casadi_guarded_function_cannot_latch():
    spec = dataclasses.replace(SPEC, u_range=(BLOCK.u_min, BLOCK.u_max))
    f = spec.recurrent_step_function()

    def run(p, s0):
        s, us = np.array(s0, dtype=float), []
        for x in p:
            out = f(s, x * 1e5)
            us.append(float(out[0]))
            s = np.array(out[1]).ravel()
            assert np.all(np.isfinite(s)) and all(np.isfinite(float(o)) for o in (out[2], out[3]))
        return np.array(us)

    s0 = [20e5, 20e5, 20e5, U0]
    u_true, u_fault = run(P_TRUE, s0), run(P_FAULT, s0)
    np.testing.assert_allclose(u_true, REF_TRUE["u_ff_pct"], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(u_fault, REF_FAULT["u_ff_pct"], rtol=1e-12, atol=1e-12)
    _check_no_latch(u_fault, None, u_true, tol=1e-12)
    for bad in ([np.nan, 20e5, 20e5, U0], [20e5, np.inf, 20e5, U0], [20e5] * 3 + [np.nan], [20e5] * 3 + [1e9]):
        u = run(P_TRUE[:40], bad)
        assert np.all(np.isfinite(u)) and np.all((u >= BLOCK.u_min) & (u <= BLOCK.u_max))
        assert abs(u[-1] - REF_TRUE["u_ff_pct"][39]) < 1e-3  # and converges to the fault-free run


def test_benchmark_recovers_in_one_sample_in_every_in_process_target(tmp_path):
    spec = example_spec(ExampleKind.BENCHMARK_NN, seed=1)
    block = Block.from_spec(spec)
    n = 40
    v = np.linspace(5.0, 45.0, n)
    F = np.linspace(1.0, 5.0, n)
    vf, Ff = v.copy(), F.copy()
    vf[10], Ff[11], vf[20:25] = np.nan, np.inf, np.nan
    bad = ~np.isfinite(vf) | ~np.isfinite(Ff)
    ref = block.reference_run({"v_mm_s": v[None], "F_ref_kN": F[None]})["u_ff_pct"][0]
    got = {"python": block.reference_run({"v_mm_s": vf[None], "F_ref_kN": Ff[None]})["u_ff_pct"][0]}
    lim = dataclasses.replace(spec, u_range=(block.u_min, block.u_max))
    g = lim.guarded_step_function()
    s, us = np.array([block.u_start]), []
    for a, b in zip(vf, Ff, strict=True):
        out = g(s, a * 1e-3, b * 1e3)
        us.append(float(out[0]))
        s = np.array(out[1]).ravel()
    got["casadi"] = np.array(us)
    inst = STProgram([render_st(feedforward_pou(block, precision=Precision.LREAL))]).instantiate(block.fb_name)
    got["st"] = []
    for a, b in zip(vf, Ff, strict=True):
        inst.call(v_mm_s=a, F_ref_kN=b)
        got["st"].append(inst["u_ff_pct"][0])
    export_onnx_block(block, tmp_path / "b.onnx")
    got["onnx"] = run_onnx_block(
        tmp_path / "b.onnx", {"v_mm_s": vf, "F_ref_kN": Ff}, recurrent=False, initial_state=block_initial_state(block)
    )["u_ff_pct"]
    for name, u in got.items():
        u = np.asarray(u, dtype=float)
        tol = 1e-4 if name == "onnx" else 1e-12
        prev = np.concatenate([[block.u_start], u[:-1]])
        assert np.all(np.isfinite(u)) and np.all(u[bad] == prev[bad]), name  # held, jump 0
        np.testing.assert_allclose(u[~bad], ref[~bad], rtol=tol, atol=tol, err_msg=name)  # back at once


# ------------------------------------------------------------------------------ C
@pytest.fixture(scope="module")
def c_libs(tmp_path_factory):
    d = tmp_path_factory.mktemp("c")
    libs = {}
    for real in CReal:
        src = generate_c(BLOCK, real=real)
        for fname, text in src.files.items():
            (d / fname).write_text(text)
        libs[real] = (ctypes.CDLL(str(compile_shared(d / f"{src.name}.c", d / f"lib{src.name}.so"))), src.name)
    return libs


@pytest.mark.parametrize("real", list(CReal), ids=[r.value for r in CReal])
def test_c_wrapper_cannot_latch(c_libs, real):
    lib, fn = c_libs[real]
    T = ctypes.c_double if real is CReal.DOUBLE else ctypes.c_float
    tol = 1e-12 if real is CReal.DOUBLE else 2e-4

    def run(p, corrupt=None):
        st = ctypes.create_string_buffer(lib[f"{fn}_state_size"]())
        raw = (T * 4).from_buffer(st)
        lib[f"{fn}_init"](st, T(p[0] if np.isfinite(p[0]) else 0.0), T(U0))
        outs = [T(), T(), T()]
        us, ss = [], []
        for k, x in enumerate(p):
            if corrupt is not None and k == 10:
                raw[corrupt[0]] = corrupt[1]
            ss.append(lib[f"{fn}_step"](st, T(x), *map(ctypes.byref, outs)))
            us.append(outs[0].value)
            assert all(math.isfinite(o.value) for o in outs) and all(math.isfinite(raw[i]) for i in range(4))
        return np.array(us), np.array(ss)

    u_true, _ = run(P_TRUE)
    u_fault, status = run(P_FAULT)
    np.testing.assert_allclose(u_fault, REF_FAULT["u_ff_pct"], rtol=tol, atol=tol)
    np.testing.assert_array_equal(status, REF_FAULT["status"])
    _check_no_latch(u_fault, status, u_true, tol=tol)
    for corrupt in ((3, float("nan")), (1, float("inf")), (3, 1e6), (0, float("-inf"))):
        u, s = run(P_TRUE[:40], corrupt)
        assert s[10] & 16 and not np.any(s[11:] & 16) and np.all(np.isfinite(u))
        assert abs(u[-1] - REF_TRUE["u_ff_pct"][39]) < 1e-3


# ------------------------------------------------------------------------------ ST, SCL, PLCopen
def _st_texts(precision: Precision) -> dict[str, tuple[str, str]]:
    fb = feedforward_pou(BLOCK, precision=precision)
    return {
        "st": (render_st(fb), BLOCK.fb_name),
        "scl": (scl_to_st(render_scl(fb)), BLOCK.fb_name),
        "plcopen": (plcopen_to_st(plcopen_xml([fb], project_name="t")), BLOCK.fb_name),
    }


_SLOW = pytest.mark.slow  # the same generated statements as another case, rendered otherwise


@pytest.mark.parametrize(
    ("target", "precision"),
    [
        ("st", Precision.LREAL),
        ("st", Precision.REAL),
        ("scl", Precision.REAL),
        ("plcopen", Precision.LREAL),
        pytest.param("scl", Precision.LREAL, marks=_SLOW),
        pytest.param("plcopen", Precision.REAL, marks=_SLOW),
    ],
    ids=["st-lreal", "st-real", "scl-real", "plcopen-lreal", "scl-lreal", "plcopen-real"],
)
def test_st_scl_plcopen_blocks_cannot_latch(target, precision):
    text, name = _st_texts(precision)[target]
    tol = 1e-9 if precision is Precision.LREAL else 2e-4
    prog = STProgram([text])
    lanes = 6
    p = np.tile(P_FAULT, (lanes, 1))
    p[0] = P_TRUE
    inst = prog.instantiate(name, lanes=lanes)
    us, ss = [], []
    corrupt = {
        2: ("u_prev_pct", np.nan),
        3: ("pL_hist_bar", np.inf),
        4: ("u_prev_pct", 1e6),
        5: ("u_prev_pct", -np.inf),
    }
    for k in range(N):
        if k == 100:  # corrupt the state of lanes 2-5 (their inputs are valid from 80 on)
            for lane, (var, val) in corrupt.items():
                cur = inst[var]
                cur[lane] = val
                inst.set(var, cur)
        inst.call(pL_next_bar=p[:, k], u0_pct=np.full(lanes, U0), reset=np.full(lanes, k == 0))
        us.append(inst["u_ff_pct"])
        ss.append(inst["status"])
        for var in ("u_ff_pct", "u_phy_pct", "u_nn_pct", "u_prev_pct", "pL_hist_bar"):
            assert np.all(np.isfinite(inst[var])), (k, var)
    u, status = np.array(us).T, np.array(ss).T
    np.testing.assert_allclose(u[0], REF_TRUE["u_ff_pct"], rtol=tol, atol=tol)
    np.testing.assert_allclose(u[1, :100], REF_FAULT["u_ff_pct"][:100], rtol=tol, atol=tol)
    np.testing.assert_array_equal(status[1], REF_FAULT["status"])
    _check_no_latch(u[1], status[1], u[0], tol=tol)
    for lane in corrupt:
        assert status[lane, 100] & 16 and not np.any(status[lane, 101:] & 16)
        assert abs(u[lane, -1] - u[0, -1]) < 1e-3


# ------------------------------------------------------------------------------ ONNX
def test_onnx_block_cannot_latch(tmp_path):
    path = tmp_path / "pgnn_block.onnx"
    export_onnx_block(BLOCK, path)
    init = block_initial_state(BLOCK)
    ins = {"u0_pct": np.full(N, U0), "reset": (_k == 0).astype(float)}
    true = run_onnx_block(path, {"pL_next_bar": P_TRUE, **ins}, recurrent=True, initial_state=init)
    fault = run_onnx_block(path, {"pL_next_bar": P_FAULT, **ins}, recurrent=True, initial_state=init)
    np.testing.assert_allclose(fault["u_ff_pct"], REF_FAULT["u_ff_pct"], rtol=2e-4, atol=2e-4)
    np.testing.assert_array_equal(fault["status"], REF_FAULT["status"])
    _check_no_latch(fault["u_ff_pct"], fault["status"], true["u_ff_pct"], tol=2e-4)
    assert np.all(np.isfinite(fault["state"]))
    for bad in ([np.nan, 20, 20, U0, 1], [20, 20, 20, np.inf, 1], [20, 20, 20, 1e6, 1]):
        out = run_onnx_block(
            path, {"pL_next_bar": P_TRUE[:40], **{k: v[:40] * 0 + v[1] for k, v in ins.items()}},
            recurrent=True, initial_state=init, state=np.array(bad, dtype=float),
        )  # fmt: skip
        assert out["status"][0] & 16 and np.all(np.isfinite(out["u_ff_pct"])) and np.all(np.isfinite(out["state"]))
        assert abs(out["u_ff_pct"][-1] - REF_TRUE["u_ff_pct"][39]) < 1e-3


# ------------------------------------------------------------------------------ iec2c
@pytest.mark.slow
@pytest.mark.parametrize("precision", list(Precision), ids=[p.value for p in Precision])
def test_iec2c_compiled_block_cannot_latch(tmp_path, precision):
    tools = find_iec2c(required=False)
    if not tools:
        pytest.skip("no MATIEC iec2c: set PGNN_IEC2C or put iec2c on PATH")
    text = render(feedforward_pou(BLOCK, precision=precision), Dialect.ST)
    prog = (
        "PROGRAM P\nVAR done : BOOL; checked : DINT; mismatches : DINT; first_mismatch : DINT; max_err : LREAL; "
        "END_VAR\ndone := TRUE;\nEND_PROGRAM\n"
    )
    ins = [{"name": "pL_next_bar", "type": precision.st_type}, {"name": "u0_pct", "type": precision.st_type}]
    ins.append({"name": "reset", "type": "BOOL"})
    tol = 1e-9 if precision is Precision.LREAL else 2e-4
    for tool in tools:
        runs = {}
        for name, p in (("true", P_TRUE), ("fault", P_FAULT)):
            vec = {"pL_next_bar": p, "u0_pct": np.full(N, U0), "reset": _k == 0}
            runs[name] = run_compiled(
                tool,
                [text, prog],
                block=BLOCK.fb_name,
                program="P",
                inputs=ins,
                outputs=["u_ff_pct", "u_phy_pct", "u_nn_pct", "status"],
                vectors=vec,
                work=tmp_path / f"{tool.label}_{name}",
            ).outputs
        np.testing.assert_allclose(runs["fault"]["u_ff_pct"], REF_FAULT["u_ff_pct"], rtol=tol, atol=tol)
        np.testing.assert_array_equal(runs["fault"]["status"], REF_FAULT["status"])
        _check_no_latch(runs["fault"]["u_ff_pct"], runs["fault"]["status"], runs["true"]["u_ff_pct"], tol=tol)
