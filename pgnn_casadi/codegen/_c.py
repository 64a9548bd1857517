"""C code of a feedforward block: CasADi ``CodeGenerator`` output plus a generated stateful wrapper.

For a block named ``pgnn_ff`` two self-contained variants are written (each needs only
``<math.h>``):

* ``pgnn_ff.c`` / ``pgnn_ff.h`` in ``double``: the stateless CasADi function ``pgnn_ff`` with
  CasADi's standard C API (``casadi.external("pgnn_ff", "libpgnn_ff.so")`` loads it) and the
  wrapper ``pgnn_ff_state`` / ``pgnn_ff_init`` / ``pgnn_ff_step``;
* ``pgnn_ff_f32.c`` / ``pgnn_ff_f32.h`` in ``float`` (function ``pgnn_ff_f32``, wrapper
  ``pgnn_ff_f32_state`` / ``_init`` / ``_step``).

The stateless function works in the interface's engineering units: ``pgnn_ff(pL_ref_bar[4],
u_prev_pct) -> (u_ff_pct, u_phy_pct, u_nn_pct)`` (benchmark NN: ``(v_mm_s, F_ref_kN)``), with
the physics layer in the same Abel-summed form as the ST block (accurate in float). The wrapper
implements the guard of :mod:`._block` exactly like the ST function block and returns the status.

Examples
--------
>>> from pgnn_casadi.codegen._examples import ExampleKind, example_spec
>>> from pgnn_casadi.codegen._block import Block
>>> f = step_function_eng(Block.from_spec(example_spec(ExampleKind.PHYSICAL)))
>>> f
Function(physical_ff:(pL_ref_bar[4],u_prev_pct)->(u_ff_pct,u_phy_pct,u_nn_pct) SXFunction)
>>> round(float(f([20, 20, 20, 20], 14.0)[0]), 9)
14.0
"""

from __future__ import annotations

import dataclasses
import enum
import os
import re
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ExportError
from ..feedforward import Activation
from ._block import FINITE_MAX, STATUS_CODES, Block

__all__ = [
    "STRICT_CFLAGS",
    "CReal",
    "CSources",
    "compile_shared",
    "generate_c",
    "silence_unused_parameters",
    "step_function_eng",
]


class CReal(enum.Enum):
    """Floating-point type of a C variant."""

    DOUBLE = "double"
    FLOAT = "float"

    def name_for(self, base: str) -> str:
        """Function / file name of the variant (``pgnn_ff`` or ``pgnn_ff_f32``)."""
        return base if self is CReal.DOUBLE else f"{base}_f32"


@dataclasses.dataclass(frozen=True)
class CSources:
    """Generated C files of one variant: ``{file name: text}`` and the function name."""

    name: str
    real: CReal
    files: dict[str, str]


def _act(a: Activation, x: ca.SX) -> ca.SX:
    if a is Activation.TANH:
        return ca.tanh(x)
    if a is Activation.RELU:
        return ca.fmax(x, 0.0)
    return x


def step_function_eng(block: Block, *, name: str | None = None) -> ca.Function:
    """The stateless step of ``block`` in engineering units as a named SX Function."""
    name = name or block.base_name
    out_names = ["u_ff_pct", "u_phy_pct", "u_nn_pct"]
    if block.recurrent:
        pL = ca.SX.sym("pL_ref_bar", 4)
        u = ca.SX.sym("u_prev_pct")
        phi = [pL[0], pL[1], pL[2], pL[3], u]
        ins, in_names = [pL, u], ["pL_ref_bar", "u_prev_pct"]
    else:
        ins = [ca.SX.sym(p.name) for p in block.regressor]
        phi = list(ins)
        in_names = [p.name for p in block.regressor]
    if block.has_physics:
        g = block.phy_gain
        if block.recurrent:
            u_phy = float(g[0]) * phi[0] + block.phy_u * phi[4] + block.phy_c
            for i in range(1, 4):
                u_phy = u_phy + float(g[i]) * (phi[i] - phi[i - 1])
        else:
            u_phy = ca.SX(block.phy_c)
            for i in range(block.n_regressor):
                u_phy = u_phy + float(g[i]) * phi[i]
    else:
        u_phy = ca.SX(0.0)
    if block.has_nn:
        h = ca.vertcat(
            *[(phi[i] - float(block.in_offset[i])) / float(block.in_scale[i]) for i in range(block.n_regressor)]
        )
        for layer in block.spec.layers:
            h = _act(layer.activation, ca.mtimes(ca.DM(layer.W), h) + ca.DM(layer.b))
        u_nn = block.spec.output_offset + block.spec.output_scale * h[0]
    else:
        u_nn = ca.SX(0.0)
    return ca.Function(name, ins, [u_phy + u_nn, u_phy, u_nn], in_names, out_names)


def _lit(v: float) -> str:
    return repr(float(v))


_FUNC_HEAD = re.compile(r"^(?:CASADI_SYMBOL_EXPORT\s+)?(?:static\s+)?[A-Za-z_][\w\s\*]*?\b\w+\(([^()]*)\)\s*\{", re.M)


def silence_unused_parameters(c_text: str) -> str:
    r"""Insert ``(void)name;`` for every parameter a function definition of ``c_text`` never uses.

    CasADi's generated C passes ``iw``, ``w`` and ``mem`` to functions that do not need them, which
    ``-Wextra -Werror`` (unused parameter) refuses. Function bodies are found by brace matching from
    the definition's opening brace (CasADi's code has no braces in strings or comments).

    Examples
    --------
    >>> print(silence_unused_parameters("int f(int a, int* b) {\n  return a;\n}\n"))
    int f(int a, int* b) {
      (void)b;
      return a;
    }
    <BLANKLINE>
    """
    out: list[str] = []
    pos = 0
    for m in _FUNC_HEAD.finditer(c_text):
        if m.start() < pos:
            continue
        params = [q.strip() for q in m.group(1).split(",") if q.strip() and q.strip() != "void"]
        names = [re.findall(r"\w+", q)[-1] for q in params]
        depth, i = 0, m.end() - 1
        while True:
            ch = c_text[i]
            depth += ch == "{"
            depth -= ch == "}"
            if depth == 0:
                break
            i += 1
        body = c_text[m.end() : i]
        unused = [nm for nm in names if not re.search(rf"\b{nm}\b", body)]
        out.append(c_text[pos : m.end()])
        if unused:
            out.append("\n  " + " ".join(f"(void){nm};" for nm in unused))
        pos = m.end()
    out.append(c_text[pos:])
    return "".join(out)


def _wrapper(block: Block, f: ca.Function, name: str, T: str) -> tuple[str, str]:
    """(declarations for the header, definitions for the .c file) of the stateful wrapper."""

    def c(v: float) -> str:
        return f"({T}){_lit(v)}"

    u_lo, u_hi, lim = c(block.u_min), c(block.u_max), c(block.nn_limit)
    accept = f"fabs(out[2]) <= {lim} && fabs(u) <= {c(FINITE_MAX)}" if block.has_nn else f"fabs(u) <= {c(FINITE_MAX)}"
    guard = (
        f"/* Guard (every target implements it): a NaN, Inf or |x| > 1e30 input holds the last output\n"
        f"   (no jump) and, for the recurrent block, the last reference; the first valid input gives the model's\n"
        f"   output again (recovery in one call; the held reference leaves the history after three).\n"
        f"   u_ff_pct stays within [{block.u_min:.6g}, {block.u_max:.6g}] %, the range of u seen in training\n"
        f"   ({block.u_range_source}). Status bits: "
        + "; ".join(f"{k} {v}" for k, v in STATUS_CODES.items() if k)
        + ". */"
    )
    out_tail = f"""
  if ({name}(arg, res, iw, w, 0) != 0) {{ u = s->u_prev_pct; out[1] = out[2] = ({T})0; status |= 32; }}
  else if (!valid) {{ u = s->u_prev_pct; out[1] = out[2] = ({T})0; status |= 8; }} /* held */
  else {{
    u = out[1] + out[2];
    if (!({accept})) {{ /* model output rejected: hold the last output */
      u = s->u_prev_pct; status |= 4;
      if (!{name}_finite(out[1])) out[1] = ({T})0;
      if (!{name}_finite(out[2])) out[2] = ({T})0;
    }}
    else if (u > {u_hi}) {{ u = {u_hi}; status |= 2; }}
    else if (u < {u_lo}) {{ u = {u_lo}; status |= 2; }}
  }}"""
    work = f"""  const {T}* arg[{f.sz_arg() + 1}];
  {T}* res[{f.sz_res() + 1}];
  casadi_int iw[{f.sz_iw() + 1}];
  {T} w[{f.sz_w() + 1}];"""
    finite = f"""static int {name}_finite({T} x) {{ return fabs(x) <= {c(FINITE_MAX)}; }} /* false for NaN */"""
    if block.recurrent:
        pl_lo, pl_hi = c(block.in_min[0]), c(block.in_max[0])
        decl = f"""
/* ---- stateful wrapper generated by pgnn-casadi (units: bar, %) ---- */
{guard}
typedef struct {{
  {T} pL_hist_bar[3]; /* pL_ref[k], pL_ref[k-1], pL_ref[k-2] [bar] */
  {T} u_prev_pct;     /* u[k-1], the previous output [%] */
  int initialised;
}} {name}_state;

/* State reset: start (or restart) the history, as if the reference had been at pL0_bar with the output
   at u0_pct (each clamped to its range; an invalid pL0_bar counts as 0, an invalid u0_pct as
   {block.u_start:.6g} %). {name}_step calls it with (pL_next_bar, {block.u_start:.6g}) on a state that was never
   initialised, and repairs a state holding NaN/Inf or values out of range the same way (status 16). */
void {name}_init({name}_state* s, {T} pL0_bar, {T} u0_pct);
/* One sampling period: pL_next_bar = pL_ref[k+1] [bar]; writes u_ff_pct (the valve feedforward),
   u_phy_pct, u_nn_pct [%]; returns the guard status bits (0 = normal). */
int {name}_step({name}_state* s, {T} pL_next_bar, {T}* u_ff_pct, {T}* u_phy_pct, {T}* u_nn_pct);
/* sizeof({name}_state), for foreign-function callers. */
int {name}_state_size(void);
"""
        body = f"""
/* ---- stateful wrapper generated by pgnn-casadi ---- */
{finite}

static {T} {name}_clamp_pl({T} p) {{ return p > {pl_hi} ? {pl_hi} : (p < {pl_lo} ? {pl_lo} : p); }}
static {T} {name}_start_u({T} u0) {{
  {T} u = {name}_finite(u0) ? u0 : {c(block.u_start)};
  return u > {u_hi} ? {u_hi} : (u < {u_lo} ? {u_lo} : u);
}}

void {name}_init({name}_state* s, {T} pL0_bar, {T} u0_pct) {{
  {T} p = {name}_clamp_pl({name}_finite(pL0_bar) ? pL0_bar : ({T})0);
  s->pL_hist_bar[0] = p; s->pL_hist_bar[1] = p; s->pL_hist_bar[2] = p;
  s->u_prev_pct = {name}_start_u(u0_pct);
  s->initialised = 1;
}}

int {name}_step({name}_state* s, {T} pL_next_bar, {T}* u_ff_pct, {T}* u_phy_pct, {T}* u_nn_pct) {{
  int status = 0, i, hist_ok = 1;
  const int valid = {name}_finite(pL_next_bar);
  {T} p = {name}_clamp_pl(valid ? pL_next_bar : ({T})0), u, pl[4], up, out[3] = {{0, 0, 0}};
{work}
  if (valid && p != pL_next_bar) status |= 1;
  if (!s->initialised) {name}_init(s, p, {c(block.u_start)});
  for (i = 0; i < 3; ++i)
    if (!(s->pL_hist_bar[i] >= {pl_lo} && s->pL_hist_bar[i] <= {pl_hi})) hist_ok = 0; /* NaN too */
  if (!hist_ok) {{ s->pL_hist_bar[0] = s->pL_hist_bar[1] = s->pL_hist_bar[2] = p; status |= 16; }}
  if (!(s->u_prev_pct >= {u_lo} && s->u_prev_pct <= {u_hi})) {{ s->u_prev_pct = {c(block.u_start)}; status |= 16; }}
  if (!valid) p = s->pL_hist_bar[0]; /* hold the last reference */
  pl[0] = p; pl[1] = s->pL_hist_bar[0]; pl[2] = s->pL_hist_bar[1]; pl[3] = s->pL_hist_bar[2];
  up = s->u_prev_pct;
  arg[0] = pl; arg[1] = &up;
  res[0] = out; res[1] = out + 1; res[2] = out + 2;{out_tail}
  s->pL_hist_bar[2] = s->pL_hist_bar[1];
  s->pL_hist_bar[1] = s->pL_hist_bar[0];
  s->pL_hist_bar[0] = p;
  s->u_prev_pct = u;
  *u_ff_pct = u; *u_phy_pct = out[1]; *u_nn_pct = out[2];
  return status;
}}

int {name}_state_size(void) {{ return (int) sizeof({name}_state); }}
"""
        return decl, body
    n = block.n_regressor
    names = [p.name for p in block.regressor]
    args_decl = ", ".join(f"{T} {nm}" for nm in names)
    decl = f"""
/* ---- stateful wrapper generated by pgnn-casadi (units: {", ".join(p.unit for p in block.regressor)}) ---- */
{guard}
typedef struct {{
  {T} u_prev_pct; /* the previous output, held when an input is invalid [%] */
  int initialised;
}} {name}_state;

/* State reset: the held output starts at {block.u_start:.6g} %. {name}_step calls it on a state that was never
   initialised, and repairs a u_prev_pct holding NaN/Inf or out of range the same way (status 16). */
void {name}_init({name}_state* s);
/* One call: writes u_ff_pct, u_phy_pct, u_nn_pct [%]; returns the guard status bits (0 = normal). */
int {name}_step({name}_state* s, {args_decl}, {T}* u_ff_pct, {T}* u_phy_pct, {T}* u_nn_pct);
int {name}_state_size(void);
"""
    lo = ", ".join(c(v) for v in block.in_min)
    hi = ", ".join(c(v) for v in block.in_max)
    body = f"""
/* ---- stateful wrapper generated by pgnn-casadi ---- */
{finite}
static const {T} {name}_in_min[{n}] = {{{lo}}};
static const {T} {name}_in_max[{n}] = {{{hi}}};

void {name}_init({name}_state* s) {{
  s->u_prev_pct = {c(block.u_start)};
  s->initialised = 1;
}}

int {name}_step({name}_state* s, {args_decl}, {T}* u_ff_pct, {T}* u_phy_pct, {T}* u_nn_pct) {{
  int status = 0, clamped = 0, valid = 1, i;
  {T} phi[{n}];
  {T} u, out[3] = {{0, 0, 0}};
{work}
  if (!s->initialised) {name}_init(s);
  if (!(s->u_prev_pct >= {u_lo} && s->u_prev_pct <= {u_hi})) {{ s->u_prev_pct = {c(block.u_start)}; status |= 16; }}
{chr(10).join(f"  phi[{i}] = {nm};" for i, nm in enumerate(names))}
  for (i = 0; i < {n}; ++i) {{
    int ok = {name}_finite(phi[i]);
    if (!ok) {{ phi[i] = ({T})0; valid = 0; }} /* placeholder: the output is held */
    if (phi[i] > {name}_in_max[i]) {{ phi[i] = {name}_in_max[i]; clamped |= ok; }}
    else if (phi[i] < {name}_in_min[i]) {{ phi[i] = {name}_in_min[i]; clamped |= ok; }}
  }}
  if (clamped) status |= 1;
  for (i = 0; i < {n}; ++i) arg[i] = phi + i;
  res[0] = out; res[1] = out + 1; res[2] = out + 2;{out_tail}
  s->u_prev_pct = u;
  *u_ff_pct = u; *u_phy_pct = out[1]; *u_nn_pct = out[2];
  return status;
}}

int {name}_state_size(void) {{ return (int) sizeof({name}_state); }}
"""
    return decl, body


def generate_c(block: Block, *, real: CReal) -> CSources:
    """The ``.c`` and ``.h`` files of one variant (see the module docstring)."""
    name = real.name_for(block.base_name)
    f = step_function_eng(block, name=name)
    with tempfile.TemporaryDirectory() as tmp:
        cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": real.value})
        cg.add(f)
        cg.generate(tmp + os.sep)
        c_text = Path(tmp, f"{name}.c").read_text(encoding="utf-8")
        h_text = Path(tmp, f"{name}.h").read_text(encoding="utf-8")
    decl, body = _wrapper(block, f, name, real.value)
    guard = f"{name.upper()}_H"
    closing = '#ifdef __cplusplus\n} /* extern "C" */\n#endif'
    if closing not in h_text:
        raise ExportError("unexpected CasADi header layout; cannot append the wrapper declarations")
    h_text = h_text.replace(closing, decl + "\n" + closing)
    h_text = f"#ifndef {guard}\n#define {guard}\n{h_text}\n#endif /* {guard} */\n"
    prefix = (
        f"/* {name}: {block.spec.kind.value} feedforward generated by pgnn-casadi "
        f"(CasADi {ca.__version__}), {real.value} */\n"
        f"#define CASADI_CODEGEN_PREFIX\n#define CODEGEN_PREFIX {name}_\n"
    )
    c_text = silence_unused_parameters(prefix + c_text + decl + body)
    return CSources(name=name, real=real, files={f"{name}.c": c_text, f"{name}.h": h_text})


#: Flags every generated C file compiles warning-free with (gcc and clang).
STRICT_CFLAGS: tuple[str, ...] = ("-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror")


def compile_shared(
    c_file: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    extra: tuple[str, ...] = (),
    cc: str | None = None,
) -> Path:
    """Compile one generated ``.c`` file into a shared library (``-O2`` and :data:`STRICT_CFLAGS`).

    ``cc`` is the compiler (default ``$CC`` or ``gcc``).

    Raises
    ------
    ExportError
        If no C compiler is found or compilation fails (the compiler's message is included).
    """
    exe = shutil.which(cc or os.environ.get("CC", "gcc")) or (None if cc else shutil.which("cc"))
    if exe is None:
        raise ExportError(f"no C compiler {cc or 'gcc'} found (set CC or install gcc) to compile the generated C")
    cmd = [exe, "-O2", *STRICT_CFLAGS, "-fPIC", "-shared", "-o", str(out), str(c_file), "-lm", *extra]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise ExportError(f"compiling {c_file} failed:\n{proc.stderr[-2000:]}")
    return Path(out)


def _np_real(real: CReal) -> type:
    return np.float64 if real is CReal.DOUBLE else np.float32
