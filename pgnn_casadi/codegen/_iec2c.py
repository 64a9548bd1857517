"""A real IEC 61131-3 compiler for the generated ST: MATIEC's ``iec2c`` (the compiler of Beremiz and OpenPLC).

``iec2c`` translates Structured Text into C; the C compiler then builds it together with a small
generated harness that feeds the manifest's test vectors through the compiled function block and
runs the export's own test ``PROGRAM`` once. Nothing of MATIEC is part of this package: it is an
external tool, found by :func:`find_iec2c` (``--iec2c PATH`` / ``iec2c=``, else the environment
variable ``PGNN_IEC2C``, else ``iec2c`` on ``PATH``; ``PGNN_IEC2C`` may list several compilers
separated by ``os.pathsep``). Each may be given as the executable or the directory holding it; the
IEC standard library ``lib/`` (``ieclib.txt`` for ``iec2c -I``, ``lib/C`` for the C compiler) is
looked for next to the executable and one level up, as Beremiz, OpenPLC and
``../shared/tools/plc/build-matiec.sh`` install it.

Examples
--------
>>> find_iec2c(["/nonexistent/iec2c"], required=False)
[]
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import shutil
import subprocess
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..errors import ExportError

__all__ = ["IEC2C_ENV", "Iec2c", "CompiledRun", "find_iec2c", "run_compiled"]

#: Environment variable naming the iec2c executable(s) (``os.pathsep``-separated).
IEC2C_ENV = "PGNN_IEC2C"


@dataclasses.dataclass(frozen=True)
class Iec2c:
    """One MATIEC installation: the ``iec2c`` executable and its standard library directory."""

    path: Path
    lib: Path
    version: str

    @property
    def label(self) -> str:
        """Short name for reports: the installation directory's name (``matiec-openplc-bb35f69``)."""
        return self.path.parent.name or str(self.path)

    def translate(self, sources: Sequence[str], work: Path) -> Path:
        """Run ``iec2c`` on the concatenated ``sources``; return the directory with ``POUS.c``.

        Raises
        ------
        ExportError
            With the compiler's messages when it refuses the code.
        """
        work.mkdir(parents=True, exist_ok=True)
        src = work / "export.st"
        src.write_text("\n".join(sources), encoding="utf-8")
        out = work / "iec2c_out"
        out.mkdir(exist_ok=True)
        proc = _run([str(self.path), "-f", "-I", str(self.lib), "-T", str(out), str(src)], cwd=work)
        if proc.returncode != 0 or not (out / "POUS.c").is_file():
            raise ExportError(f"{self.path} refused the generated ST:\n{_tail(proc)}")
        return out


def _run(cmd: list[str], *, cwd: Path | None = None, stdin: str | None = None) -> subprocess.CompletedProcess:
    try:
        return subprocess.run(cmd, cwd=cwd, input=stdin, capture_output=True, text=True, check=False, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ExportError(f"running {cmd[0]} failed: {exc}") from None


def _tail(proc: subprocess.CompletedProcess, n: int = 2000) -> str:
    return ((proc.stdout or "") + (proc.stderr or ""))[-n:].strip()


def _lib_dir(exe: Path) -> Path | None:
    for cand in (exe.parent / "lib", exe.parent.parent / "lib"):
        if (cand / "C" / "iec_std_lib.h").is_file():
            return cand
    return None


def _describe(exe: Path) -> Iec2c | None:
    if exe.is_dir():
        exe = exe / "iec2c"
    if not (exe.is_file() and os.access(exe, os.X_OK)):
        return None
    lib = _lib_dir(exe)
    if lib is None:
        return None
    proc = _run([str(exe), "-v"])
    first = ((proc.stdout or "") + (proc.stderr or "")).strip().splitlines()
    digest = hashlib.sha256(exe.read_bytes()).hexdigest()[:12]
    version = f"{first[0].strip() if first else 'iec2c'} (binary sha256 {digest}, {exe.parent.name})"
    return Iec2c(exe.resolve(), lib.resolve(), version)


def find_iec2c(given: Sequence[str | os.PathLike[str]] | None = None, *, required: bool = True) -> list[Iec2c]:
    """The MATIEC compilers to verify with (see the module docstring for where they are looked for).

    Parameters
    ----------
    given
        Explicit executables or directories (``--iec2c``); when given, the environment and ``PATH``
        are not consulted.
    required
        Raise when an explicitly given (or ``PGNN_IEC2C``-named) compiler is unusable; with
        ``False`` such entries are skipped.

    Returns
    -------
    list of Iec2c
        Empty when none is found (then the verification records that iec2c was not run).

    Raises
    ------
    ExportError
        If a named compiler does not exist, is not executable or has no ``lib/C`` beside it.
    """
    if given:
        names, origin = [str(g) for g in given], "--iec2c"
    elif os.environ.get(IEC2C_ENV):
        names, origin = [n for n in os.environ[IEC2C_ENV].split(os.pathsep) if n], IEC2C_ENV
    else:
        found = shutil.which("iec2c")
        names, origin = ([found] if found else []), "PATH"
    out: list[Iec2c] = []
    for n in names:
        d = _describe(Path(n).expanduser())
        if d is None:
            if required and origin != "PATH":
                raise ExportError(
                    f"{origin}: {n} is not a usable iec2c: give the iec2c executable (or its directory) of a "
                    "MATIEC installation with its lib/ (lib/C/iec_std_lib.h) beside it or one level up"
                )
            continue
        if d.path not in [o.path for o in out]:
            out.append(d)
    return out


@dataclasses.dataclass(frozen=True)
class CompiledRun:
    """Outputs of the compiled block over the vectors and the compiled test program's result."""

    outputs: dict[str, np.ndarray]
    program_done: bool
    program_checked: int
    program_mismatches: int
    program_first_mismatch: int
    program_max_err: float


_C_TYPE = {"LREAL": "LREAL", "REAL": "REAL", "BOOL": "BOOL"}


def _harness(fb: str, program: str, inputs: Sequence[Mapping[str, str]], outputs: Sequence[str]) -> str:
    decl = [f"  char a{i}[80];" for i in range(len(inputs))]
    fmt = " ".join("%79s" for _ in inputs)
    sets = []
    for i, p in enumerate(inputs):
        t = _C_TYPE[p["type"]]
        val = f"(BOOL)(atoi(a{i}) != 0)" if t == "BOOL" else f"({t})strtod(a{i}, NULL)"
        sets.append(f"    __SET_VAR(dut., {p['name'].upper()}, , {val});")
    reals = [o for o in outputs if o != "status"]
    pr = " ".join(["%a"] * len(reals) + ["%u"])
    args = ", ".join([f"(double)__GET_VAR(dut.{o.upper()})" for o in reals] + ["(unsigned)__GET_VAR(dut.STATUS)"])
    return f"""/* test harness generated by pgnn-casadi: vectors through {fb}, then {program} once */
#include <stdio.h>
#include <stdlib.h>
#include "POUS.h"
#include "POUS.c"
TIME __CURRENT_TIME;
BOOL __DEBUG;
static {fb} dut;
static {program} prg;
int main(void) {{
{chr(10).join(decl)}
  {fb}_init__(&dut, 0);
  while (scanf("{fmt}", {", ".join(f"a{i}" for i in range(len(inputs)))}) == {len(inputs)}) {{
{chr(10).join(sets)}
    {fb}_body__(&dut);
    printf("{pr}\\n", {args});
  }}
  {program}_init__(&prg, 0);
  {program}_body__(&prg);
  printf("PROGRAM %d %ld %ld %ld %a\\n", (int)__GET_VAR(prg.DONE), (long)__GET_VAR(prg.CHECKED),
         (long)__GET_VAR(prg.MISMATCHES), (long)__GET_VAR(prg.FIRST_MISMATCH), (double)__GET_VAR(prg.MAX_ERR));
  return 0;
}}
"""


def _token(v: object, typ: str) -> str:
    if typ == "BOOL":
        return "1" if bool(v) else "0"
    x = float(v)  # type: ignore[arg-type]
    if np.isnan(x):
        return "nan"
    if np.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x.hex()


def run_compiled(
    tool: Iec2c,
    sources: Sequence[str],
    *,
    block: str,
    program: str,
    inputs: Sequence[Mapping[str, str]],
    outputs: Sequence[str],
    vectors: Mapping[str, np.ndarray],
    work: Path,
    cc: str = "gcc",
) -> CompiledRun:
    """Translate ``sources`` with ``tool``, build the harness with ``cc`` and run ``vectors`` through it.

    Parameters
    ----------
    sources
        The ST files (function block and test program).
    block, program
        POU names of the function block and the test program.
    inputs
        The block's inputs as in the manifest (``name``, ``type``), in call order.
    outputs
        The block's outputs to read (real ones and ``status``).
    vectors
        Input name -> values (one call per row).

    Raises
    ------
    ExportError
        If iec2c refuses the code, the emitted C does not compile, or the harness fails.
    """
    c_dir = tool.translate(sources, work)
    exe_cc = shutil.which(cc)
    if exe_cc is None:
        raise ExportError(f"no C compiler {cc!r} to build the C that iec2c emitted")
    harness = work / "harness.c"
    harness.write_text(_harness(block, program, inputs, outputs), encoding="utf-8")
    exe = work / "harness"
    proc = _run([exe_cc, "-O1", "-I", str(tool.lib / "C"), "-I", str(c_dir), "-o", str(exe), str(harness), "-lm"])
    if proc.returncode != 0:
        raise ExportError(f"the C that {tool.path} emitted does not compile with {cc}:\n{_tail(proc)}")
    n = len(next(iter(vectors.values())))
    lines = [" ".join(_token(vectors[p["name"]][k], p["type"]) for p in inputs) for k in range(n)]
    run = _run([str(exe)], stdin="\n".join(lines) + "\n")
    if run.returncode != 0:
        raise ExportError(f"the program compiled from iec2c's C failed (exit {run.returncode}):\n{_tail(run)}")
    rows = run.stdout.strip().splitlines()
    if len(rows) != n + 1 or not rows[-1].startswith("PROGRAM "):
        raise ExportError(f"unexpected output of the iec2c harness ({len(rows)} lines for {n} vectors)")
    reals = [o for o in outputs if o != "status"]
    vals = [r.split() for r in rows[:-1]]
    got: dict[str, np.ndarray] = {o: np.array([float.fromhex(v[i]) for v in vals]) for i, o in enumerate(reals)}
    got["status"] = np.array([int(v[len(reals)]) for v in vals])
    _, done, checked, mism, first, max_err = rows[-1].split()
    return CompiledRun(got, done != "0", int(checked), int(mism), int(first), float.fromhex(max_err))
