"""Compile CasADi Functions to shared libraries once and reuse them across runs and processes.

CasADi's own JIT (the ``jit`` option) compiles a Function again in every process and for every
new Function object, even one with the same graph: a closed loop of the realistic rig takes 13-15 s
to compile each time. Here a Function is generated as C (``CodeGenerator``), compiled with the
system C compiler and stored in a cache directory under a name that carries a hash of the C
source, the compiler flags and the CasADi version; a later request for the same source loads the
library with ``casadi.external`` in milliseconds. The simulator's ``jit=True`` and the
identification's compiled Functions both go through :func:`cached_library`.

The cache directory is ``$PGNN_CASADI_CACHE`` if set, else ``$XDG_CACHE_HOME/pgnn_casadi`` or
``~/.cache/pgnn_casadi``. Delete it at any time; it is rebuilt on demand.

Examples
--------
>>> import casadi as ca
>>> x = ca.SX.sym("x")
>>> f = ca.Function("sq", [x], [x * x])
>>> library_path(f, ("-O1", "-fPIC", "-shared")).name.startswith("sq_")
True
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from pathlib import Path

import casadi as ca

from ..errors import ConfigurationError
from ..files import private_temp_dir

__all__ = ["c_source", "cache_dir", "cached_library", "compiler", "find_library", "library_path"]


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


def c_source(f: ca.Function, prelude: str = "") -> str:
    """C source of ``f`` (CasADi's ``CodeGenerator``, no header) with ``prelude`` first."""
    cg = ca.CodeGenerator(f"{f.name()}.c", {"with_header": False})
    cg.add(f)
    return prelude + cg.dump()


def _key(source: str, flags: Sequence[str]) -> str:
    return hashlib.sha256("\n".join([source, " ".join(flags), ca.__version__]).encode()).hexdigest()[:20]


def library_path(f: ca.Function, flags: Sequence[str], *, prelude: str = "", source: str | None = None) -> Path:
    """Where the library of ``f`` (compiled with ``flags``, ``prelude`` first in its source) is cached.

    ``source``: the C source of ``f`` with its prelude, if the caller has it already."""
    src = c_source(f, prelude) if source is None else source
    return cache_dir() / f"{f.name()}_{_key(src, flags)}.so"


def find_library(f: ca.Function, flags: Sequence[str], *, prelude: str = "", source: str | None = None) -> Path | None:
    """The compiled library of ``f`` if there is one: in the cache (:func:`library_path`), or where
    :func:`cached_library` put it in this process when the cache could not be written; else ``None``."""
    lib = library_path(f, flags, prelude=prelude, source=source)
    fallback = _fallback(lib)
    return lib if lib.is_file() else fallback if fallback.is_file() else None


def _fallback(lib: Path) -> Path:
    """Where :func:`cached_library` puts ``lib`` when the cache cannot be written (this process's)."""
    return private_temp_dir() / "compiled" / lib.name


def cached_library(
    f: ca.Function,
    flags: Sequence[str],
    *,
    prelude: str = "",
    source: str | None = None,
    fix: str = "run without compiling (jit=False)",
) -> ca.Function:
    """``f`` as an external Function from the cache, compiled with ``flags`` (``-shared`` among them) first if
    it is not there yet.

    Concurrent processes and threads may ask for the same library at once: each compiles in a temporary
    directory of its own and renames the result into place, so none loads a half-written file. Where
    the cache cannot be written (a read-only home directory), the library goes into this process's
    temporary directory (:func:`pgnn_casadi.files.private_temp_dir`) instead and is loaded from
    there for the rest of the process: it works, compiled again in the next process.
    ``fix``: what the error messages tell the user to do instead.

    Raises
    ------
    ConfigurationError
        If no C compiler is found or compilation fails.
    """
    src = c_source(f, prelude) if source is None else source
    found = find_library(f, flags, source=src)
    if found is None:
        lib = library_path(f, flags, source=src)
        cc = compiler()
        if cc is None:
            raise ConfigurationError(
                f"compiling {f.name()} needs a C compiler (gcc, cc, clang or $CC), and none was found; "
                f"install one, or {fix}"
            )
        with tempfile.TemporaryDirectory(prefix="pgnn_jit_") as tmp:
            c_file = Path(tmp) / f"{f.name()}.c"
            c_file.write_text(src, encoding="utf-8")
            out = Path(tmp) / "lib.so"
            proc = subprocess.run([cc, *flags, str(c_file), "-o", str(out), "-lm"], capture_output=True, text=True)
            if proc.returncode != 0:
                raise ConfigurationError(
                    f"compiling {f.name()} with {cc} failed ({fix} to go on): {proc.stderr.strip()[:500]}"
                )
            try:
                _publish(out, lib)
            except OSError:  # a cache that cannot be written (read-only home, a file in its place)
                lib = _fallback(lib)  # this process's, removed after it
                _publish(out, lib)
        found = lib
    return ca.external(f.name(), str(found))


def _publish(built: Path, lib: Path) -> None:
    """Copy ``built`` to ``lib`` through a part file and an atomic rename: concurrent runs never
    load a half-written library."""
    lib.parent.mkdir(parents=True, exist_ok=True)
    fd, part = tempfile.mkstemp(prefix=f".{lib.name}.", dir=lib.parent)
    os.close(fd)
    try:
        shutil.copyfile(built, part)
        os.replace(part, lib)
    finally:
        if os.path.exists(part):
            os.unlink(part)
