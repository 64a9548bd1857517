"""Generated C: compiled with gcc, loaded with ctypes and casadi.external, compared with the spec."""

from __future__ import annotations

import ctypes
import re

import casadi as ca
import numpy as np
import pytest

from pgnn_casadi.codegen import Block, CReal, ExampleKind, compile_shared, example_spec, generate_c


@pytest.mark.parametrize("kind", [ExampleKind.PGNN, ExampleKind.BENCHMARK_NN])
def test_c_variants_match_spec(tmp_path, kind):
    spec = example_spec(kind, seed=4)
    block = Block.from_spec(spec)
    rng = np.random.default_rng(0)
    n = 2000
    if spec.recurrent:
        X = np.column_stack([rng.uniform(5, 50, n)[:, None] + rng.normal(0, 0.3, (n, 4)), rng.uniform(0, 30, n)])
        si = X * np.array([1e5, 1e5, 1e5, 1e5, 1.0])
    else:
        X = np.column_stack([rng.uniform(-60, 60, n), rng.uniform(-1, 7, n)])
        si = X * np.array([1e-3, 1e3])
    ref = np.array(
        spec.step_function().map(n)(*([si[:, :4].T, si[:, 4:].T] if spec.recurrent else [si[:, 0:1].T, si[:, 1:2].T]))[
            0
        ]
    ).ravel()
    for real in CReal:
        src = generate_c(block, real=real)
        for name, text in src.files.items():
            (tmp_path / name).write_text(text)
            assert re.findall(r"#include\s*(\S+)", text) in ([], ["<math.h>"])  # self-contained
        so = compile_shared(tmp_path / f"{src.name}.c", tmp_path / f"lib{src.name}.so")
        lib = ctypes.CDLL(str(so))
        T, dt = (ctypes.c_double, np.float64) if real is CReal.DOUBLE else (ctypes.c_float, np.float32)
        Xr = X.astype(dt)
        got = np.empty(n)
        out = (T * 3)()
        res = (ctypes.POINTER(T) * 4)(
            *[ctypes.cast(ctypes.byref(out, i * ctypes.sizeof(T)), ctypes.POINTER(T)) for i in range(3)], None
        )
        w = (T * 64)()
        iw = (ctypes.c_longlong * 8)()
        for k in range(n):
            if spec.recurrent:
                a0, a1 = (T * 4)(*Xr[k, :4]), (T * 1)(Xr[k, 4])
                arg = (ctypes.POINTER(T) * 3)(ctypes.cast(a0, ctypes.POINTER(T)), ctypes.cast(a1, ctypes.POINTER(T)))
            else:
                a0, a1 = (T * 1)(Xr[k, 0]), (T * 1)(Xr[k, 1])
                arg = (ctypes.POINTER(T) * 3)(ctypes.cast(a0, ctypes.POINTER(T)), ctypes.cast(a1, ctypes.POINTER(T)))
            assert lib[src.name](arg, res, iw, w, 0) == 0
            got[k] = out[0]
        rel = np.abs(got - ref) / np.maximum(1.0, np.abs(ref))
        if real is CReal.DOUBLE:
            assert rel.max() <= 1e-12
            f = ca.external(src.name, str(so))
            assert f.name_in() == (["pL_ref_bar", "u_prev_pct"] if spec.recurrent else ["v_mm_s", "F_ref_kN"])
            ext = np.array(f.map(n)(*([X[:, :4].T, X[:, 4:].T] if spec.recurrent else [X[:, :1].T, X[:, 1:].T]))[0])
            assert (np.abs(ext.ravel() - ref) / np.maximum(1, np.abs(ref))).max() <= 1e-12
        else:
            # float inputs: compare with the model on the same (rounded) inputs
            si32 = Xr.astype(float) * (si / np.where(X == 0, 1, X))[0]
            ref32 = spec.evaluate(si32)
            assert (np.abs(got - ref32) / np.maximum(1.0, np.abs(ref32))).max() <= 1e-5


def test_c_wrapper_guard_and_history(tmp_path):
    spec = example_spec(ExampleKind.PHYSICAL)
    src = generate_c(Block.from_spec(spec), real=CReal.DOUBLE)
    for name, text in src.files.items():
        (tmp_path / name).write_text(text)
    lib = ctypes.CDLL(str(compile_shared(tmp_path / "physical_ff.c", tmp_path / "libphysical_ff.so")))
    st = ctypes.create_string_buffer(lib.physical_ff_state_size())
    u, up, un = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
    D = ctypes.c_double
    lib.physical_ff_init(st, D(20.0), D(14.0))
    ps = [20.0, 20.2, float("nan"), float("inf"), 80.0, 20.0]
    hist, u_prev = [20.0, 20.0, 20.0], 14.0
    for p in ps:
        s = lib.physical_ff_step(st, D(p), ctypes.byref(u), ctypes.byref(up), ctypes.byref(un))
        valid = np.isfinite(p)
        pc = min(max(p, -55.0), 55.0) if valid else hist[0]  # an invalid input holds the reference ...
        exp = spec.evaluate(np.array([pc * 1e5, hist[0] * 1e5, hist[1] * 1e5, hist[2] * 1e5, u_prev]))
        exp_sat = min(max(exp, 0.0), 30.0) if valid else u_prev  # ... and the output
        assert u.value == pytest.approx(exp_sat, abs=1e-12)
        assert s == (8 if not valid else 0) + (1 if valid and pc != p else 0) + (2 if valid and exp_sat != exp else 0)
        hist, u_prev = [pc, hist[0], hist[1]], exp_sat
    # a corrupted state is repaired, never passed on: NaN in u[k-1] and in the history
    lib.physical_ff_init(st, D(20.0), D(14.0))
    raw = (ctypes.c_double * 5).from_buffer(st)
    raw[3] = float("nan")  # u_prev_pct
    s = lib.physical_ff_step(st, D(20.0), ctypes.byref(u), ctypes.byref(up), ctypes.byref(un))
    assert s & 16 and np.isfinite(u.value) and np.isfinite(raw[3])
    raw[1] = float("inf")
    s = lib.physical_ff_step(st, D(21.0), ctypes.byref(u), ctypes.byref(up), ctypes.byref(un))
    assert s & 16 and all(np.isfinite(raw[i]) for i in range(4)) and raw[0] == 21.0
