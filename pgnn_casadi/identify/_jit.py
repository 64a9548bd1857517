"""The identification's compiled Functions: the simulator's on-disk library cache with its own flags.

The identification Functions (one RK4 sample step with its forward sensitivities) take 10-30 s to
compile; they are compiled once into the cache of :func:`pgnn_casadi.sim.cached_library` (where it
is, what its keys are and when to delete it: there), and later runs load the library in
milliseconds.

Examples
--------
>>> import casadi as ca
>>> x = ca.SX.sym("x")
>>> f = compiled(ca.Function("sq", [x], [x * x]), jit=False)   # jit=False: returned unchanged
>>> float(f(3.0))
9.0
"""

from __future__ import annotations

import casadi as ca

from ..files import MINMAX_PRELUDE, SAME_NUMBERS_CFLAGS
from ..sim import c_source, cache_dir, cached_library, compiler, find_library

__all__ = ["FLAGS", "cache_dir", "compiled", "compiler", "is_cached"]

#: Compiler flags: -O1 compiles the long straight-line step functions about twice as fast as
#: -O2 and runs within 15 % of it; plus the toolkit's flags that change no number
#: (:data:`pgnn_casadi.files.SAME_NUMBERS_CFLAGS`).
FLAGS: tuple[str, ...] = ("-O1", "-fno-var-tracking", *SAME_NUMBERS_CFLAGS, "-fPIC", "-shared")

_SOURCES: dict[int, tuple[ca.Function, str]] = {}


def _source(f: ca.Function) -> str:
    """C source of ``f``, the toolkit's prelude first (inline ``fmax``/``fmin``: the same numbers);
    generated once per Function object (the sensitivity steps take seconds)."""
    hit = _SOURCES.get(id(f))
    if hit is None or hit[0] is not f:
        hit = (f, c_source(f, MINMAX_PRELUDE))  # keeps f alive, so its id is not reused
        _SOURCES[id(f)] = hit
    return hit[1]


def is_cached(f: ca.Function) -> bool:
    """True when the compiled library of ``f`` is already there (:func:`pgnn_casadi.sim.find_library`)."""
    return find_library(f, FLAGS, source=_source(f)) is not None


def compiled(f: ca.Function, *, jit: bool) -> ca.Function:
    """``f`` as a compiled external Function (from the cache, compiling if needed), or ``f``.

    Raises
    ------
    ConfigurationError
        If ``jit`` is requested but no C compiler is found or compilation fails.
    """
    if not jit:
        return f
    return cached_library(f, FLAGS, source=_source(f), fix="set jit = false in [solver]")
