"""Compile CasADi Functions to shared libraries once and reuse them across runs.

CasADi's own JIT recompiles on every run; the identification Functions (one RK4 sample step
with its forward sensitivities) take 10-30 s to compile, so they are generated as C
(``CodeGenerator``), compiled with the system C compiler and stored in a cache directory keyed
by a hash of the C source, the compiler flags and the CasADi version. Later runs load the library
with ``casadi.external`` in milliseconds.

The cache directory is ``$PGNN_CASADI_CACHE`` if set, else ``$XDG_CACHE_HOME/pgnn_casadi`` or
``~/.cache/pgnn_casadi``. Delete it at any time; it is rebuilt on demand.

Examples
--------
>>> import casadi as ca
>>> x = ca.SX.sym("x")
>>> f = compiled(ca.Function("sq", [x], [x * x]), jit=False)   # jit=False: returned unchanged
>>> float(f(3.0))
9.0
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

from ..errors import ConfigurationError
from ..files import MINMAX_PRELUDE, SAME_NUMBERS_CFLAGS

__all__ = ["FLAGS", "cache_dir", "compiled", "compiler", "is_cached"]

#: Compiler flags: -O1 compiles the long straight-line step functions about twice as fast as
#: -O2 and runs within 15 % of it; plus the toolkit's flags that change no number
#: (:data:`pgnn_casadi.files.SAME_NUMBERS_CFLAGS`).
FLAGS: tuple[str, ...] = ("-O1", "-fno-var-tracking", *SAME_NUMBERS_CFLAGS, "-fPIC", "-shared")


def cache_dir() -> Path:
    """Directory of the compiled libraries (created on demand)."""
    env = os.environ.get("PGNN_CASADI_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "pgnn_casadi"


def compiler() -> str | None:
    """The C compiler used (``$CC``, else ``gcc``, ``cc`` or ``clang``), or ``None``."""
    for c in (os.environ.get("CC"), "gcc", "cc", "clang"):
        if c and shutil.which(c):
            return c
    return None


def _source(f: ca.Function) -> str:
    """C source of ``f``, the toolkit's prelude first (inline ``fmax``/``fmin``: the same numbers)."""
    cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
    cg.add(f)
    return MINMAX_PRELUDE + cg.dump()


_SOURCES: dict[int, tuple[ca.Function, str, str]] = {}


def _library(f: ca.Function) -> tuple[str, Path]:
    hit = _SOURCES.get(id(f))
    if hit is None or hit[0] is not f:
        src = _source(f)
        key = hashlib.sha256("\n".join([src, " ".join(FLAGS), ca.__version__]).encode()).hexdigest()
        hit = (f, src, key[:20])  # keeps f alive, so its id is not reused
        _SOURCES[id(f)] = hit
    return hit[1], cache_dir() / f"{f.name()}_{hit[2]}.so"


def is_cached(f: ca.Function) -> bool:
    """True when the compiled library of ``f`` is already in the cache."""
    return _library(f)[1].is_file()


def compiled(f: ca.Function, *, jit: bool) -> ca.Function:
    """``f`` as a compiled external Function (from the cache, compiling if needed), or ``f``.

    Raises
    ------
    ConfigurationError
        If ``jit`` is requested but no C compiler is found or compilation fails.
    """
    if not jit:
        return f
    src, lib = _library(f)
    if not lib.is_file():
        cc = compiler()
        if cc is None:
            raise ConfigurationError(
                "jit requested but no C compiler (gcc, cc, clang or $CC) was "
                "found; install one or set jit = false in [solver]"
            )
        lib.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(prefix="pgnn_jit_") as tmp:
            c_file = Path(tmp) / f"{f.name()}.c"
            c_file.write_text(src, encoding="utf-8")
            out = Path(tmp) / "lib.so"
            proc = subprocess.run([cc, *FLAGS, str(c_file), "-o", str(out), "-lm"], capture_output=True, text=True)
            if proc.returncode != 0:
                raise ConfigurationError(
                    f"compiling {f.name()} with {cc} failed (set jit = false in [solver] to run "
                    f"without compiling): {proc.stderr.strip()[:500]}"
                )
            fd, part = tempfile.mkstemp(prefix=f".{lib.name}.", dir=lib.parent)
            os.close(fd)
            shutil.copyfile(out, part)
            os.replace(part, lib)  # atomic: concurrent runs never load a half-written library
    return ca.external(f.name(), str(lib))
