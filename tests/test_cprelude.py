"""The C prelude's inline fmax/fmin give the C library's numbers bit for bit (pgnn_casadi.files.MINMAX_PRELUDE).

Both compiled paths (the simulator's CasADi JIT with the force-included header and the
identification's cached libraries with the prelude in their source) are compared on every pair of
special values (signed zeros, infinities, NaN, subnormals) and on random pairs against the same
Function compiled without the prelude (the C library's ``fmax``/``fmin``: bit for bit, the sign of
a zero included) and against CasADi's own evaluation (its virtual machine, C++ ``std::fmax``: equal
values and NaN pattern; it orders the two zeros the other way round than glibc).
"""

from __future__ import annotations

import itertools
import shutil

import casadi as ca
import numpy as np
import pytest

from pgnn_casadi.files import MINMAX_PRELUDE, prelude_header
from pgnn_casadi.identify._jit import compiled
from pgnn_casadi.sim import jit_options

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="no C compiler")

_SPECIAL = [0.0, -0.0, 1.0, -1.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324, 1e308, -2.5]


def _pairs() -> tuple[np.ndarray, np.ndarray]:
    a, b = (np.array(v) for v in zip(*itertools.product(_SPECIAL, _SPECIAL), strict=True))
    rng = np.random.default_rng(7)
    r = rng.normal(size=(2, 500)) * 10.0 ** rng.integers(-5, 5, size=(2, 500))
    r[1, :100] = r[0, :100]  # equal arguments too
    return np.r_[a, r[0]], np.r_[b, r[1]]


def _function() -> ca.Function:
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    return ca.Function("minmax", [x, y], [ca.fmax(x, y), ca.fmin(x, y)])


def _bits(v: np.ndarray) -> np.ndarray:
    return np.asarray(v, dtype=np.float64).view(np.uint64)


def _compiled(path: str, f: ca.Function) -> ca.Function:
    if path == "simulator_jit":
        return ca.Function("minmax_jit", f.sx_in(), f.call(f.sx_in()), jit_options())
    return compiled(f, jit=True)


def _without_prelude(f: ca.Function) -> ca.Function:
    """``f`` JIT-compiled with the simulator's flags minus the force-included prelude."""
    opts = jit_options()
    flags = opts["jit_options"]["flags"]
    i = flags.index("-include")
    opts["jit_options"]["flags"] = flags[:i] + flags[i + 2 :]
    return ca.Function("minmax_libm", f.sx_in(), f.call(f.sx_in()), opts)


@pytest.mark.parametrize("path", ["simulator_jit", "identification_library"])
def test_compiled_minmax_equals_the_c_library_bit_for_bit(path: str) -> None:
    f = _function()
    fast, libm = _compiled(path, f), _without_prelude(f)
    a, b = _pairs()
    vm = [np.array(o).ravel() for o in f.map(a.size)(a, b)]
    ref = [np.array(o).ravel() for o in libm.map(a.size)(a, b)]
    got = [np.array(o).ravel() for o in fast.map(a.size)(a, b)]
    for r, g, v in zip(ref, got, vm, strict=True):
        nan = np.isnan(r)
        assert np.array_equal(nan, np.isnan(g)) and np.array_equal(nan, np.isnan(v))
        assert np.array_equal(_bits(r[~nan]), _bits(g[~nan]))  # signed zeros included
        assert np.array_equal(v[~nan], g[~nan])  # as numbers: -0.0 == 0.0
    # C99: a NaN argument gives the other one
    assert np.array_equal(got[0][np.isnan(a) & ~np.isnan(b)], b[np.isnan(a) & ~np.isnan(b)])


def test_the_header_is_the_prelude_and_is_force_included() -> None:
    assert prelude_header().read_text(encoding="utf-8") == MINMAX_PRELUDE
    flags = jit_options()["jit_options"]["flags"]
    assert flags[flags.index("-include") + 1] == str(prelude_header())


def test_the_jit_flags_leave_a_simulation_bit_for_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """The README's valve step from rest (break-away, the stick band, the valve clamps) and the force
    PI on the process through cavitation, JIT-compiled with the toolkit's flags (prelude,
    -fno-semantic-interposition) and with plain ``-O2 -fno-math-errno``: the same numbers bit for
    bit (the flags change how the code calls its helpers, not one operation)."""
    import pgnn_casadi.sim._simulator as simulator
    from pgnn_casadi.plant import FreeCylinder, Process, paper_parameters
    from pgnn_casadi.sim import SimulationSettings, Simulator, force_pi_controller

    ps = paper_parameters()
    free, process = FreeCylinder(ps), Process(ps)
    u = np.r_[np.zeros(5), np.full(995, 14.0)]
    F_ref = np.concatenate([np.full(15, 1e5), np.full(45, 3000.0)])[:, None]

    def run() -> list[np.ndarray]:
        st = SimulationSettings(jit=True)
        a = Simulator(free, st).run_arrays(np.column_stack([u, np.zeros_like(u)]), x0=free.state(x=-0.15))
        b = Simulator(process, st).run_closed_loop(force_pi_controller(), F_ref, x0=process.default_state())
        return [*a, *(b[c] for c in b.columns)]

    toolkit = run()
    plain = jit_options()
    plain["jit_options"]["flags"] = ["-O2", "-fno-math-errno"]
    monkeypatch.setattr(simulator, "jit_options", lambda: plain)
    reference = run()
    assert all(np.array_equal(t, r, equal_nan=True) for t, r in zip(toolkit, reference, strict=True))
    assert np.ptp(toolkit[0][:, 1]) > 0.05  # the piston really broke away and slid


def test_jit_loads_one_cached_library_with_casadis_own_jit_numbers(
    tmp_path: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``SimulationSettings(jit=True)`` compiles a horizon once into the on-disk cache
    (``$PGNN_CASADI_CACHE``) and a new Simulator, a new graph of the same source, loads that library
    without compiling; its numbers are those of CasADi's own JIT with :func:`jit_options` (the
    force-included prelude) bit for bit, on the README's valve step from rest (break-away, the stick
    band, the valve clamps)."""
    from pathlib import Path

    from pgnn_casadi.plant import FreeCylinder, paper_parameters
    from pgnn_casadi.sim import SimulationSettings, Simulator

    cache = Path(str(tmp_path))
    monkeypatch.setenv("PGNN_CASADI_CACHE", str(cache))
    free = FreeCylinder(paper_parameters())
    n = 1000
    u = np.r_[np.zeros(5), np.full(n - 5, 14.0)]
    W = np.vstack([u, np.zeros(n)])
    x0, p = free.state(x=-0.15), free.p_nominal()
    fast = Simulator(free, SimulationSettings(jit=True)).horizon(n)
    libs = sorted(cache.glob("*.so"))
    assert len(libs) == 1
    stamp = libs[0].stat().st_mtime_ns
    vm = Simulator(free, SimulationSettings()).horizon(n)
    own = ca.Function("simulate_jit", vm.mx_in(), vm.call(vm.mx_in()), jit_options())
    got, ref = fast(x0, W, p), own(x0, W, p)
    for g, r in zip(got, ref, strict=True):
        assert np.array_equal(_bits(np.array(g)), _bits(np.array(r)))
    assert np.ptp(np.array(got[0])[1]) > 0.05  # the piston really broke away and slid
    again = Simulator(free, SimulationSettings(jit=True)).horizon(n)
    assert sorted(cache.glob("*.so")) == libs and libs[0].stat().st_mtime_ns == stamp
    assert all(np.array_equal(np.array(a), np.array(g)) for a, g in zip(again(x0, W, p), got, strict=True))


def test_jit_without_a_writable_cache_compiles_into_the_process_temp_dir(
    tmp_path: object, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A cache path that cannot be created (a file where its directory would be; root ignores
    permission bits) does not stop ``jit=True``: the library goes to the process's temp directory, a
    second Simulator loads it from there without compiling, and the numbers are those of the run
    without compiling."""
    from pathlib import Path

    from pgnn_casadi.files import private_temp_dir
    from pgnn_casadi.plant import FreeCylinder, paper_parameters
    from pgnn_casadi.sim import SimulationSettings, Simulator

    blocker = Path(str(tmp_path)) / "not_a_dir"
    blocker.write_text("a file\n")
    monkeypatch.setenv("PGNN_CASADI_CACHE", str(blocker / "cache"))
    free = FreeCylinder(paper_parameters())
    u = np.r_[np.zeros(5), np.full(395, 14.0)]
    W = np.column_stack([u, np.zeros_like(u)])
    fast = Simulator(free, SimulationSettings(jit=True)).run_arrays(W, x0=free.state(x=-0.15))
    vm = Simulator(free, SimulationSettings()).run_arrays(W, x0=free.state(x=-0.15))
    assert all(np.array_equal(a, b) for a, b in zip(fast, vm, strict=True))
    assert blocker.read_text() == "a file\n"
    libs = sorted((private_temp_dir() / "compiled").glob("simulate_*.so"))
    assert libs
    stamps = [p.stat().st_mtime_ns for p in libs]
    again = Simulator(free, SimulationSettings(jit=True)).run_arrays(W, x0=free.state(x=-0.15))  # loaded, not rebuilt
    assert sorted((private_temp_dir() / "compiled").glob("simulate_*.so")) == libs
    assert [p.stat().st_mtime_ns for p in libs] == stamps
    assert all(np.array_equal(a, b) for a, b in zip(again, vm, strict=True))
