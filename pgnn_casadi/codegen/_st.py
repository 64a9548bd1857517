"""IEC 61131-3 Structured Text emitters: the feedforward block, its replay program, any SX Function.

All emitters build a :class:`PouSource` (declarations + statements), which is rendered as plain
ST (CODESYS, TwinCAT, any IEC 61131-3 system), as Siemens SCL external source
(:mod:`._scl`) or as PLCopen XML (:mod:`._plcopen`). Statements refer to local variables with an
``@`` sigil that the renderer drops (ST) or turns into ``#`` (SCL).

* :func:`feedforward_pou` -- the ``FUNCTION_BLOCK`` of a :class:`~._block.Block`: history,
  input and output saturation, NaN/range guard and the ``status`` WORD, tanh from ``EXP`` with a
  clamp, weights as named constant arrays walked by ``FOR`` loops over layers of two or more
  units; REAL or LREAL.
* :func:`test_program_pou` -- a ``PROGRAM`` that replays the manifest's test vectors through the
  block in one scan and counts mismatches.

Everything generated stays inside a portable subset of IEC 61131-3 that MATIEC (the compiler of
Beremiz and OpenPLC), CODESYS, TwinCAT and TIA Portal share (:func:`check_portable` enforces the
parts a generator could get wrong): arrays only in ``VAR`` / ``VAR CONSTANT`` (MATIEC cannot
translate an array in ``VAR_TEMP``), no ``FOR`` loop that runs fewer than two times (one MATIEC
runs ``FOR i := 1 TO 1`` zero times), no unused variable, bit sets as ``WORD`` combined with ``OR``
and typed literals (``WORD#16#0004``), NaN made by ``SQRT`` of a negative number rather than by
``0.0 / 0.0``.
* :func:`sx_function_pou` -- a ``FUNCTION_BLOCK`` transcribing the instruction list of any CasADi
  SX Function (``n_instructions``, ``instruction_id/input/output/constant``), e.g. the PI step of
  :class:`pgnn_casadi.sim.DiscretePI`.

Examples
--------
>>> import casadi as ca
>>> x = ca.SX.sym("x")
>>> f = ca.Function("twice_plus_one", [x], [2 * x + 1], ["x"], ["y"])
>>> print(render_st(sx_function_pou(f, precision=Precision.LREAL)).splitlines()[0])
FUNCTION_BLOCK FB_TWICE_PLUS_ONE
"""

from __future__ import annotations

import dataclasses
import enum
import re
from collections.abc import Callable

import casadi as ca
import numpy as np

from ..errors import ExportError
from ._block import FINITE_MAX, STATUS_CODES, TANH_CLAMP, Block, Precision, real_literal

__all__ = [
    "ELEMENTARY_TYPES",
    "SCL_CONSTANT_ARRAY_ATTRIBUTES",
    "Dialect",
    "PouSource",
    "VarDecl",
    "check_portable",
    "feedforward_pou",
    "render",
    "render_body",
    "render_st",
    "sx_function_pou",
    "test_program_pou",
    "word_literal",
]

#: Words that cannot be used as identifiers in generated code.
_KEYWORDS = frozenset(
    """
ABS AND ARRAY AT BY CASE CONSTANT DO ELSE ELSIF END_CASE END_FOR END_FUNCTION END_FUNCTION_BLOCK
END_IF END_PROGRAM END_REPEAT END_VAR END_WHILE EXIT EXP FALSE FOR FUNCTION FUNCTION_BLOCK IF MOD
NOT OF OR PROGRAM REPEAT RETURN THEN TO TRUE UNTIL VAR VAR_INPUT VAR_OUTPUT VAR_TEMP WHILE XOR
REAL LREAL INT DINT BOOL WORD DWORD BYTE TIME STRING REGION END_REGION BEGIN VERSION
""".split()
)


class Dialect(enum.Enum):
    """Target syntax of :func:`render`."""

    ST = "st"
    SCL = "scl"


@dataclasses.dataclass(frozen=True)
class VarDecl:
    """One variable: ``name : ARRAY[dims] OF type := init; (* comment *)``.

    ``init`` is ``None``, a scalar, or a flat row-major sequence for arrays (last index fastest).
    """

    name: str
    type: str
    dims: tuple[tuple[int, int], ...] = ()
    init: object = None
    comment: str = ""


@dataclasses.dataclass(frozen=True)
class PouSource:
    """A program organisation unit before rendering.

    ``sections`` maps ``input``, ``output``, ``static`` (state), ``work`` (work arrays, also ``VAR``),
    ``constant``, ``temp`` (scalars only) to declarations;
    ``body`` holds statement lines (``@`` marks local variables, ``("REGION", title)`` and
    ``("END_REGION",)`` tuples mark regions); ``kind`` is ``FUNCTION_BLOCK`` or ``PROGRAM``;
    ``scl_name`` is the block's name in SCL when it differs (the replay program).
    """

    name: str
    kind: str
    precision: Precision
    header: tuple[str, ...]
    sections: tuple[tuple[str, tuple[VarDecl, ...]], ...]
    body: tuple[object, ...]
    scl_name: str | None = None

    def declarations(self, section: str) -> tuple[VarDecl, ...]:
        """Declarations of one section (empty if absent)."""
        for name, decls in self.sections:
            if name == section:
                return decls
        return ()


# ------------------------------------------------------------------------------ rendering
_SECTION_KEYWORD = {
    "input": "VAR_INPUT",
    "output": "VAR_OUTPUT",
    "static": "VAR",
    "work": "VAR",
    "constant": "VAR CONSTANT",
    "temp": "VAR_TEMP",
}

#: Elementary types of the generated code (anything else is a function-block type).
ELEMENTARY_TYPES = ("REAL", "LREAL", "INT", "DINT", "BOOL", "WORD")

#: TIA Portal attributes of the model's constant arrays in SCL (TIA has no ARRAY constants): hidden
#: from and not writable by HMI, OPC UA and web server, no set-point.
SCL_CONSTANT_ARRAY_ATTRIBUTES = (
    "{ ExternalAccessible := 'False'; ExternalVisible := 'False'; ExternalWritable := 'False'; S7_SetPoint := 'False' }"
)


def word_literal(value: int) -> str:
    """A typed IEC 61131-3 ``WORD`` literal (``WORD#16#000C``), accepted by ST compilers and SCL alike.

    Examples
    --------
    >>> word_literal(12)
    'WORD#16#000C'
    """
    v = int(value)
    if not 0 <= v <= 0xFFFF:
        raise ExportError(f"status value {v} does not fit a WORD")
    return f"WORD#16#{v:04X}"


def _fmt_value(v: object, base: str, precision: Precision) -> str:
    if base == "BOOL":
        return "TRUE" if bool(v) else "FALSE"
    if base in ("INT", "DINT"):
        return str(int(v))
    if base == "WORD":
        return word_literal(int(v))
    p = Precision.REAL if base == "REAL" else Precision.LREAL if base == "LREAL" else precision
    return real_literal(float(v), p)


def _type_text(d: VarDecl, dialect: Dialect) -> str:
    base = d.type
    if dialect is Dialect.SCL and base not in ELEMENTARY_TYPES:
        base = f'"{base}"'
    if not d.dims:
        return base
    rng = ", ".join(f"{lo}..{hi}" for lo, hi in d.dims)
    return f"ARRAY[{rng}] OF {base}"


def _decl_lines(d: VarDecl, dialect: Dialect, precision: Precision, indent: str, attributes: str = "") -> list[str]:
    head = f"{indent}{d.name}{' ' + attributes if attributes else ''} : {_type_text(d, dialect)}"
    comment = f" (* {d.comment} *)" if d.comment else ""
    if d.init is None:
        return [head + ";" + comment]
    if not d.dims:
        return [f"{head} := {_fmt_value(d.init, d.type, precision)};{comment}"]
    vals = [_fmt_value(v, d.type, precision) for v in np.asarray(d.init, dtype=object).ravel()]
    lines = [head + " := [" + comment]
    row: list[str] = []
    width = len(indent) + 4
    for i, v in enumerate(vals):
        sep = "," if i < len(vals) - 1 else ""
        if row and width + len(v) + 2 > 100:
            lines.append(indent + "    " + " ".join(row))
            row, width = [], len(indent) + 4
        row.append(v + sep)
        width += len(v) + 2
    lines.append(indent + "    " + " ".join(row))
    lines.append(indent + "];")
    return lines


_IDENT = re.compile(r"(?<![.#\w])([A-Za-z_]\w*)")


def _scl_prefix(line: str, names: set[str]) -> str:
    """Prefix the POU's own variables with ``#`` outside comments (SCL's rule for local tags)."""
    parts = re.split(r"(\(\*.*?\*\))", line)
    for i in range(0, len(parts), 2):
        parts[i] = _IDENT.sub(lambda m: "#" + m.group(1) if m.group(1) in names else m.group(1), parts[i])
    return "".join(parts)


def render_body(pou: PouSource, dialect: Dialect, *, indent: str = "") -> str:
    """The statement part of ``pou`` in ``dialect`` (also the ``<ST>`` body of PLCopen XML)."""
    out: list[str] = []
    level = 0
    names = {d.name for _, decls in pou.sections for d in decls}
    for item in pou.body:
        if isinstance(item, tuple):
            if item[0] == "REGION":
                if dialect is Dialect.SCL:
                    out.append(indent + "    " * level + f"REGION {item[1]}")
                    level += 1
                else:
                    out.append(indent + "    " * level + f"(* ---- {item[1]} ---- *)")
            else:
                if dialect is Dialect.SCL:
                    level -= 1
                    out.append(indent + "    " * level + "END_REGION")
            continue
        line = str(item).replace("@", "")
        if dialect is Dialect.SCL:
            line = _scl_prefix(line, names)
        out.append((indent + "    " * level + line) if line else "")
    return "\n".join(out) + "\n"


def render(pou: PouSource, dialect: Dialect) -> str:
    """Complete source text of ``pou`` (plain ST or SCL external source).

    SCL differences: the block name is quoted (``pou.scl_name`` if set: TIA has no ``PROGRAM``, the
    replay program becomes a ``FUNCTION_BLOCK`` called from an OB), the optimized-access pragma and
    ``VERSION``, ``BEGIN``, ``REGION`` blocks, ``#`` before local tags, scalar constants in ``VAR
    CONSTANT`` and constant arrays (which TIA does not accept as constants) as static tags with
    :data:`SCL_CONSTANT_ARRAY_ATTRIBUTES`, never written by the code.
    """
    lines: list[str] = []
    kind = pou.kind
    if dialect is Dialect.SCL:
        kind = "FUNCTION_BLOCK"
        lines.append(f'FUNCTION_BLOCK "{pou.scl_name or pou.name}"')
        lines.append("{ S7_Optimized_Access := 'TRUE' }")
        lines.append("VERSION : 0.1")
    else:
        lines.append(f"{kind} {pou.name}")
    lines.extend(f"(* {h} *)" if h else "" for h in pou.header)
    for section, decls in pou.sections:
        if not decls:
            continue
        if dialect is Dialect.SCL and section == "constant":
            scalars = [d for d in decls if not d.dims]
            arrays = [d for d in decls if d.dims]
            if scalars:
                lines.append("VAR CONSTANT")
                for d in scalars:
                    lines.extend(_decl_lines(d, dialect, pou.precision, "    "))
                lines.append("END_VAR")
            if arrays:
                lines.append("VAR (* constant arrays of the model: never written, hidden from HMI / OPC UA *)")
                for d in arrays:
                    lines.extend(_decl_lines(d, dialect, pou.precision, "    ", SCL_CONSTANT_ARRAY_ATTRIBUTES))
                lines.append("END_VAR")
            continue
        lines.append(_SECTION_KEYWORD[section])
        for d in decls:
            lines.extend(_decl_lines(d, dialect, pou.precision, "    "))
        lines.append("END_VAR")
    if dialect is Dialect.SCL:
        lines.append("")
        lines.append("BEGIN")
    lines.append("")
    lines.append(render_body(pou, dialect, indent="    " if dialect is Dialect.SCL else ""))
    lines.append(f"END_{kind}")
    return "\n".join(lines) + "\n"


def render_st(pou: PouSource) -> str:
    """Plain IEC 61131-3 ST text of ``pou``."""
    return render(pou, Dialect.ST)


def check_portable(pou: PouSource) -> None:
    """Refuse a POU outside the portable subset (see the PLC code guide): every declared variable
    is used, no array in ``VAR_TEMP``, no ``FOR`` loop that runs fewer than two times.

    Raises
    ------
    ExportError
        Naming the variable or loop (a generator bug, never the user's input).
    """
    text = "\n".join(str(x) for x in pou.body if not isinstance(x, tuple))
    text = re.sub(r"\(\*.*?\*\)", "", text)
    used = {m.upper() for m in re.findall(r"[A-Za-z_]\w*", text)}
    for section, decls in pou.sections:
        for d in decls:
            if section == "temp" and d.dims:
                raise ExportError(f"{pou.name}.{d.name}: an ARRAY in VAR_TEMP (MATIEC cannot translate it)")
            if section not in ("input", "output") and d.name.upper() not in used:
                raise ExportError(f"{pou.name}.{d.name} is declared but never used")
    for lo, hi in re.findall(r"\bFOR\s+@?\w+\s*:=\s*(-?\d+)\s+TO\s+(-?\d+)\s+DO", text):
        if int(hi) - int(lo) < 1:
            raise ExportError(f"{pou.name}: FOR loop {lo} TO {hi} runs fewer than two times (write it out)")
    for m in re.finditer(r"\bFOR\s+@?\w+\s*:=\s*[^;]*?\bTO\s+([A-Za-z_]\w*)\s+DO", text):
        decl = next((d for _, ds in pou.sections for d in ds if d.name == m.group(1)), None)
        if decl is None or not isinstance(decl.init, int) or decl.init < 2:
            raise ExportError(f"{pou.name}: FOR loop bound {m.group(1)} is not a constant of at least 2")


# ------------------------------------------------------------------------------ feedforward block
def _clamp_lines(var: str, lo: str, hi: str, *, flag: str | None = None) -> list[str]:
    add = f" {flag}" if flag else ""
    return [
        f"IF {var} > {hi} THEN",
        f"    {var} := {hi};{add}",
        f"ELSIF {var} < {lo} THEN",
        f"    {var} := {lo};{add}",
        "END_IF;",
    ]


def _indent(lines: list[object], n: int = 1) -> list[object]:
    return [("    " * n + s) if isinstance(s, str) else s for s in lines]


def _repeat(var: str, count: int, body: Callable[[str], list[object]]) -> list[object]:
    """``FOR var := 1 TO count`` around ``body(var)``, or the body written out for each index when the
    loop would run fewer than two times (a ``FOR`` with equal bounds runs zero times on one MATIEC)."""
    if count >= 2:
        return [f"FOR {var} := 1 TO {count} DO", *_indent(body(var)), "END_FOR;"]
    return [line for k in range(1, count + 1) for line in body(str(k))]


def _set_bits(value: int, comment: str) -> str:
    return f"@status := @status OR {word_literal(value)}; (* {comment} *)"


def _layer_lines(block: Block) -> list[object]:
    """The network on ``@z0``: hidden layers into the work arrays ``@h1..``, the one-unit output layer
    into ``@acc`` (straight-line code where a loop would run once)."""
    lines: list[object] = []
    src = "@z0"
    layers = block.spec.layers
    for li, layer in enumerate(layers, start=1):
        n_out, n_in = layer.W.shape
        act = layer.activation.value
        last = li == len(layers)
        lines.append(("REGION", f"Layer {li}: {n_in} -> {n_out}, {act}"))

        def unit(i: str, li: int = li, n_in: int = n_in, src: str = src, act: str = act, last: bool = last) -> list:
            out: list[object] = [f"@acc := B{li}[{i}];"]
            out += _repeat("@j", n_in, lambda j: [f"@acc := @acc + W{li}[{i}, {j}] * {src}[{j}];"])
            if act == "tanh":
                out += ["(* tanh(acc) = 1 - 2 / (EXP(2 acc) + 1); the clamp keeps EXP finite in REAL *)"]
                out += _clamp_lines("@acc", "-TANH_CLAMP", "TANH_CLAMP")
                out += ["@acc := 1.0 - 2.0 / (EXP(2.0 * @acc) + 1.0);"]
            elif act == "relu":
                out += ["IF @acc < 0.0 THEN", "    @acc := 0.0;", "END_IF;"]
            if not last:
                out += [f"@h{li}[{i}] := @acc;"]
            return out

        lines += _repeat("@i", n_out, unit)
        lines.append(("END_REGION",))
        src = f"@h{li}"
    return lines


def _const(name: str, value: object, t: str, comment: str = "", dims: tuple = ()) -> VarDecl:
    return VarDecl(name, t, dims, value, comment)


def feedforward_pou(block: Block, *, precision: Precision) -> PouSource:
    """The guarded, stateful ``FUNCTION_BLOCK`` of ``block`` (see :mod:`._block` for semantics).

    Written in the portable subset (:func:`check_portable`; the PLC code guide lists it): work
    arrays in ``VAR`` (MATIEC cannot translate arrays in ``VAR_TEMP``), ``FOR`` loops only over
    layers of two or more units, ``status`` a ``WORD`` of OR-ed bits.
    """
    T = precision.st_type
    spec = block.spec
    n = block.n_regressor
    header = (
        f"{block.fb_name}: {spec.kind.value} feedforward generated by pgnn-casadi",
        f"Sampling period Ts = {spec.Ts:g} s: call once per period. Precision {T}.",
        "Units at the interface: "
        + ", ".join(f"{p.name} [{p.unit}]" for p in block.inputs + block.outputs if p.kind == "real"),
        "status (WORD) bits: " + "; ".join(f"16#{k:04X} = {v}" for k, v in STATUS_CODES.items() if 0 < k < 32),
        f"Output range U_MIN_PCT..U_MAX_PCT = {block.u_min:.6g}..{block.u_max:.6g} %: the range of u seen in "
        f"training ({block.u_range_source}).",
        "Fallback: a NaN, Inf or |x| > FINITE_MAX input holds the last output (no jump); the first valid input "
        "gives the model's output again (recovery in 1 call; the held reference leaves the history after 3).",
        (
            "State reset: reset := TRUE for one call (or the first call) restarts the history at pL_next_bar "
            "and u[k-1] at u0_pct (U_START_PCT if invalid), clamped; a state holding NaN/Inf or out of range is "
            "repaired the same way at the next call (status 16#0010)."
        )
        if block.recurrent
        else (
            "State reset: u_prev_pct starts at U_START_PCT; a u_prev_pct holding NaN/Inf or out of range is "
            "reset to it at the next call (status 16#0010). The block keeps no history."
        ),
        "Weights are the trained values; arrays are row-major: W[i, j] = weight from input j to unit i.",
    )
    inputs = tuple(
        VarDecl(
            p.name,
            block.iec_type(p, precision),
            (),
            None,
            f"{p.description} [{p.unit}]" if p.kind == "real" else p.description,
        )
        for p in block.inputs
    )
    outputs = tuple(
        VarDecl(
            p.name,
            block.iec_type(p, precision),
            (),
            None,
            f"{p.description} [{p.unit}]" if p.kind == "real" else p.description,
        )
        for p in block.outputs
    )
    units = ", ".join(f"{p.name} [{p.unit}]" for p in block.regressor)
    consts: list[VarDecl] = [
        _const("U_MIN_PCT", block.u_min, T, "output range, low: the lowest u seen in training [%]"),
        _const("U_MAX_PCT", block.u_max, T, "output range, high: the highest u seen in training [%]"),
        _const("FINITE_MAX", FINITE_MAX, T, "inputs beyond this (and NaN, Inf) are invalid"),
    ]
    if block.has_nn:
        consts.append(_const("NN_LIMIT_PCT", block.nn_limit, T, "largest accepted |u_nn| [%]"))
    if block.recurrent:
        consts += [
            _const("PL_MIN_BAR", float(block.in_min[0]), T, "admissible pL_next_bar, low [bar]"),
            _const("PL_MAX_BAR", float(block.in_max[0]), T, "admissible pL_next_bar, high [bar]"),
        ]
    else:
        consts += [
            _const("IN_MIN", block.in_min.tolist(), T, "admissible inputs, low", ((1, n),)),
            _const("IN_MAX", block.in_max.tolist(), T, "admissible inputs, high", ((1, n),)),
        ]
    if block.has_physics:
        if block.recurrent:
            th = ", ".join(f"{v:.6g}" for v in spec.theta_phy)
            consts += [
                _const(
                    "PHY_GAIN",
                    block.phy_gain.tolist(),
                    T,
                    "physics layer per bar, Abel-summed: u_phy = G1 p0 + G2 (p1 - p0) + G3 (p2 - p1) "
                    f"+ G4 (p3 - p2) + PHY_U u[k-1] + PHY_C; theta_phy (SI) = [{th}]",
                    ((1, 4),),
                ),
                _const("PHY_U", block.phy_u, T, "physics-layer coefficient of u[k-1]"),
                _const("PHY_C", block.phy_c, T, "physics-layer constant [%]"),
            ]
        else:
            consts += [
                _const("PHY_W", block.phy_gain.tolist(), T, f"physics layer on {units}", ((1, n),)),
                _const("PHY_C", block.phy_c, T, "physics-layer constant [%]"),
            ]
    if block.has_nn:
        consts += [
            _const("IN_OFFSET", block.in_offset.tolist(), T, f"network input offset of {units}", ((1, n),)),
            _const(
                "IN_SCALE", block.in_scale.tolist(), T, "network input scale (z = (phi - OFFSET) / SCALE)", ((1, n),)
            ),
        ]
        if any(ly.activation.value == "tanh" for ly in spec.layers):
            consts.append(_const("TANH_CLAMP", TANH_CLAMP, T, "tanh(+-20) = +-1 to 1e-17"))
        for li, layer in enumerate(spec.layers, start=1):
            n_out, n_in = layer.W.shape
            consts.append(_const(f"W{li}", layer.W.ravel().tolist(), T, f"layer {li} weights", ((1, n_out), (1, n_in))))
            consts.append(_const(f"B{li}", layer.b.tolist(), T, f"layer {li} biases", ((1, n_out),)))
        consts += [
            _const("OUT_OFFSET", spec.output_offset, T, "u_nn = OUT_OFFSET + OUT_SCALE * y [%]"),
            _const("OUT_SCALE", spec.output_scale, T, "output scale [%]"),
        ]
    consts.append(_const("U_START_PCT", block.u_start, T, "output before the first call without a valid u0 [%]"))
    static: list[VarDecl] = []
    if block.recurrent:
        static += [
            VarDecl("initialised", "BOOL", (), False, "FALSE until the first call"),
            VarDecl("pL_hist_bar", T, ((1, 3),), None, "pL_ref[k], pL_ref[k-1], pL_ref[k-2] [bar]"),
        ]
    static.append(VarDecl("u_prev_pct", T, (), block.u_start, "u[k-1], the previous output (held on a fallback) [%]"))
    work: list[VarDecl] = [VarDecl("phi", T, ((1, n),), None, f"regressor: {units}")]
    if block.has_nn:
        work.append(VarDecl("z0", T, ((1, n),), None, "scaled network inputs"))
        work += [
            VarDecl(f"h{li}", T, ((1, ly.W.shape[0]),), None, f"layer {li} outputs")
            for li, ly in enumerate(spec.layers[:-1], start=1)
        ]
    temp: list[VarDecl] = [
        VarDecl("valid", "BOOL", (), None, "every input finite and within +-FINITE_MAX"),
        VarDecl("clamped", "BOOL", (), None, "an input was clamped to its range"),
    ]
    if block.recurrent:
        temp += [
            VarDecl("p", T, (), None, "guarded pL_ref[k+1] [bar]"),
            VarDecl("u_start", T, (), None, "u[k-1] after a reset [%]"),
        ]
    if block.has_nn:
        temp.append(VarDecl("acc", T, (), None, "neuron accumulator"))
        if any(ly.W.shape[0] >= 2 for ly in spec.layers):
            temp.append(VarDecl("i", "INT", (), None, "unit index"))
        if any(ly.W.shape[1] >= 2 for ly in spec.layers):
            temp.append(VarDecl("j", "INT", (), None, "input index"))

    body: list[object] = [f"@status := {word_literal(0)};", "@clamped := FALSE;"]
    if block.recurrent:
        hist_ok = " AND ".join(
            f"@pL_hist_bar[{i}] >= PL_MIN_BAR AND @pL_hist_bar[{i}] <= PL_MAX_BAR" for i in (1, 2, 3)
        )
        body += [
            ("REGION", "Input guard"),
            "@valid := ABS(@pL_next_bar) <= FINITE_MAX; (* FALSE for NaN and Inf too *)",
            "IF @valid THEN",
            "    @p := @pL_next_bar;",
            "ELSE",
            "    @p := 0.0;",
            "END_IF;",
        ]
        body += _clamp_lines("@p", "PL_MIN_BAR", "PL_MAX_BAR", flag="@clamped := TRUE;")
        body += [
            "IF @valid AND @clamped THEN",
            "    " + _set_bits(1, "input clamped"),
            "END_IF;",
            "IF ABS(@u0_pct) <= FINITE_MAX THEN",
            "    @u_start := @u0_pct;",
            "ELSE",
            "    @u_start := U_START_PCT;",
            "END_IF;",
        ]
        body += _clamp_lines("@u_start", "U_MIN_PCT", "U_MAX_PCT")
        body += [
            ("END_REGION",),
            ("REGION", "State reset (first call, reset) and repair (NaN, Inf or out of range)"),
            "IF @reset OR NOT @initialised THEN",
            "    @pL_hist_bar[1] := @p;",
            "    @pL_hist_bar[2] := @p;",
            "    @pL_hist_bar[3] := @p;",
            "    @u_prev_pct := @u_start;",
            "    @initialised := TRUE;",
            "ELSE",
            f"    IF NOT ({hist_ok}) THEN",
            "        @pL_hist_bar[1] := @p;",
            "        @pL_hist_bar[2] := @p;",
            "        @pL_hist_bar[3] := @p;",
            "        " + _set_bits(16, "state repaired"),
            "    END_IF;",
            "    IF NOT (@u_prev_pct >= U_MIN_PCT AND @u_prev_pct <= U_MAX_PCT) THEN",
            "        @u_prev_pct := @u_start;",
            "        " + _set_bits(16, "state repaired"),
            "    END_IF;",
            "END_IF;",
            "IF NOT @valid THEN",
            "    @p := @pL_hist_bar[1]; (* hold the last reference *)",
            "END_IF;",
            "@phi[1] := @p;",
            "@phi[2] := @pL_hist_bar[1];",
            "@phi[3] := @pL_hist_bar[2];",
            "@phi[4] := @pL_hist_bar[3];",
            "@phi[5] := @u_prev_pct;",
            ("END_REGION",),
        ]
    else:
        body += [
            ("REGION", "State repair and input guard"),
            "IF NOT (@u_prev_pct >= U_MIN_PCT AND @u_prev_pct <= U_MAX_PCT) THEN",
            "    @u_prev_pct := U_START_PCT;",
            "    " + _set_bits(16, "state repaired"),
            "END_IF;",
            "@valid := TRUE;",
        ]
        for i, p in enumerate(block.inputs, start=1):
            body += [f"IF ABS(@{p.name}) <= FINITE_MAX THEN", f"    @phi[{i}] := @{p.name};"]
            body += _indent(_clamp_lines(f"@phi[{i}]", f"IN_MIN[{i}]", f"IN_MAX[{i}]", flag="@clamped := TRUE;"))
            body += [
                "ELSE",
                f"    @phi[{i}] := 0.0; (* placeholder: the output is held *)",
            ]
            body += _indent(_clamp_lines(f"@phi[{i}]", f"IN_MIN[{i}]", f"IN_MAX[{i}]"))
            body += ["    @valid := FALSE;", "END_IF;"]
        body += [
            "IF @clamped THEN",
            "    " + _set_bits(1, "input clamped"),
            "END_IF;",
            ("END_REGION",),
        ]
    body.append(("REGION", "Physics layer"))
    if block.has_physics and block.recurrent:
        body += [
            "@u_phy_pct := PHY_GAIN[1] * @phi[1] + PHY_U * @phi[5] + PHY_C",
            "    + PHY_GAIN[2] * (@phi[2] - @phi[1]) + PHY_GAIN[3] * (@phi[3] - @phi[2])",
            "    + PHY_GAIN[4] * (@phi[4] - @phi[3]);",
        ]
    elif block.has_physics:
        terms = " + ".join(f"PHY_W[{i}] * @phi[{i}]" for i in range(1, n + 1))
        body += [f"@u_phy_pct := PHY_C + {terms};"]
    else:
        body += ["@u_phy_pct := 0.0; (* this model has no physics layer *)"]
    body.append(("END_REGION",))
    if block.has_nn:
        body += [("REGION", "Network input scaling")]
        body += [f"@z0[{i}] := (@phi[{i}] - IN_OFFSET[{i}]) / IN_SCALE[{i}];" for i in range(1, n + 1)]
        body += [("END_REGION",)]
        body += _layer_lines(block)
        body += ["@u_nn_pct := OUT_OFFSET + OUT_SCALE * @acc;"]
    else:
        body += ["@u_nn_pct := 0.0; (* this model has no network *)"]
    accept = (
        "ABS(@u_nn_pct) <= NN_LIMIT_PCT AND ABS(@u_ff_pct) <= FINITE_MAX"
        if block.has_nn
        else ("ABS(@u_ff_pct) <= FINITE_MAX")
    )
    body += [
        ("REGION", "Output: the model within the training range, or the last output held"),
        "@u_ff_pct := @u_phy_pct + @u_nn_pct;",
        "IF NOT @valid THEN",
        "    @u_ff_pct := @u_prev_pct; (* bumpless: hold the last output *)",
        "    @u_phy_pct := 0.0;",
        "    @u_nn_pct := 0.0;",
        "    " + _set_bits(8, "invalid input: output held"),
        f"ELSIF NOT ({accept}) THEN",
        "    @u_ff_pct := @u_prev_pct; (* model output rejected: hold the last output *)",
        "    IF NOT (ABS(@u_phy_pct) <= FINITE_MAX) THEN",
        "        @u_phy_pct := 0.0;",
        "    END_IF;",
        "    IF NOT (ABS(@u_nn_pct) <= FINITE_MAX) THEN",
        "        @u_nn_pct := 0.0;",
        "    END_IF;",
        "    " + _set_bits(4, "model output rejected: output held"),
        "ELSE",
    ]
    body += _indent(_clamp_lines("@u_ff_pct", "U_MIN_PCT", "U_MAX_PCT", flag=_set_bits(2, "output clamped")))
    body += ["END_IF;", "@u_prev_pct := @u_ff_pct;", ("END_REGION",)]
    if block.recurrent:
        body += [
            ("REGION", "History"),
            "@pL_hist_bar[3] := @pL_hist_bar[2];",
            "@pL_hist_bar[2] := @pL_hist_bar[1];",
            "@pL_hist_bar[1] := @p;",
            ("END_REGION",),
        ]
    pou = PouSource(
        name=block.fb_name,
        kind="FUNCTION_BLOCK",
        precision=precision,
        header=header,
        sections=(
            ("input", inputs),
            ("output", outputs),
            ("static", tuple(static)),
            ("work", tuple(work)),
            ("constant", tuple(consts)),
            ("temp", tuple(temp)),
        ),
        body=tuple(body),
    )
    check_portable(pou)
    return pou


# ------------------------------------------------------------------------------ replay program
def test_program_pou(block: Block, vectors: object, *, precision: Precision) -> PouSource:
    """A ``PROGRAM`` that replays ``vectors`` (:class:`~._vectors.TestVectors`) through the block.

    All vectors run in the first scan (``done`` then stays TRUE); ``mismatches`` counts rows
    whose ``u_ff_pct`` or ``u_phy_pct`` differ by more than ``TOL_ABS + TOL_REL * |expected|``
    or whose ``status`` differs. Rows with a NaN input get ``SQRT(-1.0)`` at run time (no division
    by zero, which some runtimes trap), rows with an infinite one ``EXP(1000.0)`` (or its negative);
    with ``include_nan`` FALSE both get the invalid surrogate ``1.0E35`` instead (same expected
    result). In SCL the program is the function block ``FB_TEST_<NAME>`` (:attr:`PouSource.scl_name`).
    """
    T = precision.st_type
    N = vectors.n
    tol_abs, tol_rel = vectors.tolerance
    consts: list[VarDecl] = [
        VarDecl("N_VECTORS", "DINT", (), N),
        VarDecl("TOL_ABS", T, (), tol_abs, "absolute tolerance [%]"),
        VarDecl("TOL_REL", T, (), tol_rel, "relative tolerance"),
    ]
    body: list[object] = ["IF NOT @done THEN"]
    prep: list[object] = []
    loop: list[object] = []
    call_args = []
    kinds_needed: set[str] = set()
    for p in block.inputs:
        arr = f"IN_{p.name.upper()}"
        if p.kind == "bool":
            consts.append(VarDecl(arr, "BOOL", ((1, N),), vectors.inputs[p.name].astype(bool).tolist()))
            call_args.append(f"{p.name} := {arr}[@k]")
            continue
        vals = np.asarray(vectors.inputs[p.name], dtype=float)
        code = np.where(np.isnan(vals), 1, np.where(np.isposinf(vals), 2, np.where(np.isneginf(vals), 3, 0)))
        consts.append(VarDecl(arr, T, ((1, N),), np.where(code > 0, 0.0, vals).tolist(), f"{p.name} [{p.unit}]"))
        var = f"@x_{p.name}"
        if code.any():
            sel = f"SPECIAL_{p.name.upper()}"
            consts.append(
                VarDecl(sel, "DINT", ((1, N),), code.tolist(), f"rows where {p.name} is 1: NaN, 2: +Inf, 3: -Inf")
            )
            branches = [
                ("NaN", 1, "@nan_value"),
                ("+Inf", 2, "@inf_value"),
                ("-Inf", 3, "-@inf_value"),
            ]
            used = [(lbl, c, v) for lbl, c, v in branches if (code == c).any()]
            kinds_needed |= {"nan" if c == 1 else "inf" for _, c, _ in used}
            first = True
            for _lbl, c, v in used:
                loop.append(f"    {'IF' if first else 'ELSIF'} {sel}[@k] = {c} THEN")
                loop.append(f"        {var} := {v};")
                first = False
            loop += ["    ELSE", f"        {var} := {arr}[@k];", "    END_IF;"]
        else:
            loop.append(f"    {var} := {arr}[@k];")
        call_args.append(f"{p.name} := {var}")
    if kinds_needed:
        consts.append(VarDecl("INVALID_SURROGATE", T, (), 1.0e35, "> FINITE_MAX: handled like NaN and Inf"))
        prep += ["    IF @include_nan THEN"]
        if "nan" in kinds_needed:
            prep += [
                "        @minus_one := -1.0;",
                "        @nan_value := SQRT(@minus_one); (* NaN without 0.0 / 0.0 *)",
            ]
        if "inf" in kinds_needed:
            prep += ["        @thousand := 1000.0;", "        @inf_value := EXP(@thousand); (* +Inf *)"]
        prep += ["    ELSE"]
        if "nan" in kinds_needed:
            prep += ["        @nan_value := INVALID_SURROGATE;"]
        if "inf" in kinds_needed:
            prep += ["        @inf_value := INVALID_SURROGATE;"]
        prep += ["    END_IF;"]
    body += prep
    body += [
        "    @mismatches := 0;",
        "    @first_mismatch := 0;",
        "    @max_err := 0.0;",
        "    FOR @k := 1 TO N_VECTORS DO",
    ]
    body += _indent(loop)
    body.append(f"        @dut({', '.join(call_args)});")
    body.append("        @bad := FALSE;")
    for out in ("u_ff_pct", "u_phy_pct"):
        arr = f"EXP_{out.upper()}"
        consts.append(VarDecl(arr, T, ((1, N),), np.asarray(vectors.expected[out]).tolist(), f"expected {out} [%]"))
        body += [
            f"        @err := ABS(@dut.{out} - {arr}[@k]);",
            f"        IF NOT (@err <= TOL_ABS + TOL_REL * ABS({arr}[@k])) THEN",
            "            @bad := TRUE;",
            "        END_IF;",
        ]
        if out == "u_ff_pct":
            body += ["        IF @err > @max_err THEN", "            @max_err := @err;", "        END_IF;"]
    consts.append(VarDecl("EXP_STATUS", "WORD", ((1, N),), np.asarray(vectors.expected["status"]).tolist()))
    body += [
        "        IF @dut.status <> EXP_STATUS[@k] THEN",
        "            @bad := TRUE;",
        "        END_IF;",
        "        IF @bad THEN",
        "            @mismatches := @mismatches + 1;",
        "            IF @first_mismatch = 0 THEN",
        "                @first_mismatch := @k;",
        "            END_IF;",
        "        END_IF;",
        "    END_FOR;",
        "    @checked := N_VECTORS;",
        "    @done := TRUE;",
        "END_IF;",
    ]
    static = [
        VarDecl("dut", block.fb_name, (), None, "device under test"),
        VarDecl("done", "BOOL", (), False, "TRUE after the replay (set FALSE to run it again)"),
        VarDecl("checked", "DINT", (), 0, "number of vectors replayed"),
        VarDecl("mismatches", "DINT", (), 0, "vectors outside the tolerance (0 = pass)"),
        VarDecl("first_mismatch", "DINT", (), 0, "index of the first failing vector (0 = none)"),
        VarDecl("max_err", T, (), 0.0, "largest |u_ff_pct - expected| [%]"),
    ]
    if kinds_needed:
        static.insert(1, VarDecl("include_nan", "BOOL", (), True, "FALSE if the runtime traps on NaN / Inf"))
    temp = [VarDecl("k", "DINT"), VarDecl("bad", "BOOL"), VarDecl("err", T)]
    if "nan" in kinds_needed:
        temp += [VarDecl("minus_one", T), VarDecl("nan_value", T)]
    if "inf" in kinds_needed:
        temp += [VarDecl("thousand", T), VarDecl("inf_value", T)]
    temp += [VarDecl(f"x_{p.name}", T) for p in block.inputs if p.kind == "real"]
    header = (
        f"Replays {N} test vectors of manifest.json through {block.fb_name} ({T}).",
        "Pass: done = TRUE and mismatches = 0 after the first scan.",
    )
    pou = PouSource(
        name=f"PRG_TEST_{block.base_name.upper()}",
        kind="PROGRAM",
        precision=precision,
        header=header,
        sections=(("static", tuple(static)), ("constant", tuple(consts)), ("temp", tuple(temp))),
        body=tuple(body),
        scl_name=f"FB_TEST_{block.base_name.upper()}",
    )
    check_portable(pou)
    return pou


# ------------------------------------------------------------------------------ generic SX emitter
def _ident(name: str, used: set[str]) -> str:
    s = re.sub(r"[^A-Za-z0-9_]", "_", name) or "v"
    s = re.sub(r"__+", "_", s)
    if s[0].isdigit() or s.startswith("_"):
        s = "v" + s
    s = s.rstrip("_") or "v"
    if s.upper() in _KEYWORDS or s.lower() in ("w", "t", "k") or s.upper() in used:
        s = s + "_io"
    used.add(s.upper())
    return s


_BINARY = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/"}
_UNARY_FN = {
    ca.OP_EXP: "EXP",
    ca.OP_LOG: "LN",
    ca.OP_SQRT: "SQRT",
    ca.OP_SIN: "SIN",
    ca.OP_COS: "COS",
    ca.OP_TAN: "TAN",
    ca.OP_ASIN: "ASIN",
    ca.OP_ACOS: "ACOS",
    ca.OP_ATAN: "ATAN",
    ca.OP_FABS: "ABS",
}
_COMPARE = {ca.OP_LT: "<", ca.OP_LE: "<=", ca.OP_EQ: "=", ca.OP_NE: "<>"}


def sx_function_pou(
    f: ca.Function, *, precision: Precision, name: str | None = None, dialect: Dialect = Dialect.ST
) -> PouSource:
    """Transcribe the instruction list of an SX Function into a ``FUNCTION_BLOCK``.

    Scalar inputs/outputs become scalars, others ``ARRAY[1..nnz]`` (CasADi's column-major
    nonzeros). Comparisons and logic produce 1.0 / 0.0 as in CasADi; ``fmin``/``fmax`` and
    ``if_else`` use ``IF`` statements (NaN semantics of C's ``fmin`` are not reproduced: feed
    finite values). ``tanh`` uses the clamped ``EXP`` form of the feedforward block.

    Raises
    ------
    ExportError
        If ``f`` is not an SX Function, has free variables, or uses an unsupported operation.
    """
    if not f.is_a("SXFunction"):
        raise ExportError(
            f"Function {f.name()} is not an SX Function; build it from ca.SX (or "
            f"call .expand() on an MX Function) before emitting ST"
        )
    if f.has_free():
        raise ExportError(f"Function {f.name()} has free variables {f.free_sx()}; make them inputs")
    T = precision.st_type
    used: set[str] = set()
    in_names = [_ident(f.name_in(i), used) for i in range(f.n_in())]
    out_names = [_ident(f.name_out(i), used) for i in range(f.n_out())]

    def ref_in(i: int, nz: int) -> str:
        return f"@{in_names[i]}" if f.nnz_in(i) == 1 else f"@{in_names[i]}[{nz + 1}]"

    def ref_out(i: int, nz: int) -> str:
        return f"@{out_names[i]}" if f.nnz_out(i) == 1 else f"@{out_names[i]}[{nz + 1}]"

    def decl(nm: str, nnz: int, comment: str) -> VarDecl:
        return VarDecl(nm, T, () if nnz == 1 else ((1, nnz),), None, comment)

    opname = {getattr(ca, a): a[3:].lower() for a in dir(ca) if a.startswith("OP_")}
    body: list[object] = []
    consts: dict[int, float] = {}
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i_ = list(f.instruction_input(k))
        o_ = list(f.instruction_output(k))
        w = [f"@w[{a}]" for a in i_]
        dst = f"@w[{o_[0]}]" if op != ca.OP_OUTPUT else ""
        if op != ca.OP_OUTPUT:
            consts.pop(o_[0], None)
        if op == ca.OP_CONST:
            c = float(f.instruction_constant(k))
            body.append(f"{dst} := {real_literal(c, precision)};")
            consts[o_[0]] = c
        elif op == ca.OP_INPUT:
            body.append(f"{dst} := {ref_in(i_[0], i_[1])};")
        elif op == ca.OP_OUTPUT:
            body.append(f"{ref_out(o_[0], o_[1])} := {w[0]};")
        elif op == ca.OP_ASSIGN:
            body.append(f"{dst} := {w[0]};")
        elif op in _BINARY:
            body.append(f"{dst} := {w[0]} {_BINARY[op]} {w[1]};")
        elif op == ca.OP_NEG:
            body.append(f"{dst} := -{w[0]};")
        elif op == ca.OP_TWICE:
            body.append(f"{dst} := 2.0 * {w[0]};")
        elif op == ca.OP_SQ:
            body.append(f"{dst} := {w[0]} * {w[0]};")
        elif op == ca.OP_INV:
            body.append(f"{dst} := 1.0 / {w[0]};")
        elif op in _UNARY_FN:
            body.append(f"{dst} := {_UNARY_FN[op]}({w[0]});")
        elif op == ca.OP_TANH:
            body += [f"@t := {w[0]};"] + _clamp_lines("@t", "-TANH_CLAMP", "TANH_CLAMP")
            body.append(f"{dst} := 1.0 - 2.0 / (EXP(2.0 * @t) + 1.0);")
        elif op in (ca.OP_POW, ca.OP_CONSTPOW):
            e = consts.get(i_[1])
            if e is not None and float(e).is_integer() and 1 <= e <= 4:
                body.append(f"{dst} := {' * '.join([w[0]] * int(e))};")
            elif dialect is Dialect.SCL:
                body.append(f"{dst} := {w[0]} ** {w[1]};")
            else:
                body.append(f"{dst} := EXPT({w[0]}, {w[1]});")
        elif op in (ca.OP_FMIN, ca.OP_FMAX):
            cmp = "<" if op == ca.OP_FMIN else ">"
            body += [
                f"IF {w[0]} {cmp} {w[1]} THEN",
                f"    @t := {w[0]};",
                "ELSE",
                f"    @t := {w[1]};",
                "END_IF;",
                f"{dst} := @t;",
            ]
        elif op in _COMPARE:
            body += [
                f"IF {w[0]} {_COMPARE[op]} {w[1]} THEN",
                f"    {dst} := 1.0;",
                "ELSE",
                f"    {dst} := 0.0;",
                "END_IF;",
            ]
        elif op == ca.OP_NOT:
            body += [f"IF {w[0]} = 0.0 THEN", f"    {dst} := 1.0;", "ELSE", f"    {dst} := 0.0;", "END_IF;"]
        elif op in (ca.OP_AND, ca.OP_OR):
            lg = "AND" if op == ca.OP_AND else "OR"
            body += [
                f"IF ({w[0]} <> 0.0) {lg} ({w[1]} <> 0.0) THEN",
                f"    {dst} := 1.0;",
                "ELSE",
                f"    {dst} := 0.0;",
                "END_IF;",
            ]
        elif op == ca.OP_IF_ELSE_ZERO:
            body += [
                f"IF {w[0]} <> 0.0 THEN",
                f"    @t := {w[1]};",
                "ELSE",
                "    @t := 0.0;",
                "END_IF;",
                f"{dst} := @t;",
            ]
        elif op == ca.OP_SIGN:
            body += [
                f"IF {w[0]} > 0.0 THEN",
                "    @t := 1.0;",
                f"ELSIF {w[0]} < 0.0 THEN",
                "    @t := -1.0;",
                "ELSE",
                "    @t := 0.0;",
                "END_IF;",
                f"{dst} := @t;",
            ]
        else:
            raise ExportError(
                f"Function {f.name()}: CasADi operation {opname.get(op, op)!r} has no "
                f"ST transcription; rewrite it with +, -, *, /, exp, log, sqrt, fabs, "
                f"fmin, fmax, tanh, pow, comparisons or if_else"
            )
    fb = name or f"FB_{f.name().upper()}"
    inputs = tuple(decl(nm, f.nnz_in(i), f"input {f.name_in(i)} of {f.name()}") for i, nm in enumerate(in_names))
    outputs = tuple(decl(nm, f.nnz_out(i), f"output {f.name_out(i)} of {f.name()}") for i, nm in enumerate(out_names))
    text = "\n".join(s for s in body if isinstance(s, str))
    work = (
        VarDecl("w", T, ((0, max(f.sz_w(), 1) - 1),), None, "CasADi work vector (VAR: MATIEC has no VAR_TEMP arrays)"),
    )
    work = work if "@w[" in text else ()
    temp = (VarDecl("t", T, (), None, "scratch"),) if "@t " in text or "@t;" in text else ()
    constant = (VarDecl("TANH_CLAMP", T, (), TANH_CLAMP),) if "TANH_CLAMP" in text else ()
    header = (
        f"{fb}: transcription of the CasADi SX Function {f} by pgnn-casadi",
        f"{f.n_instructions()} instructions; one call evaluates the Function once. Precision {T}.",
    )
    return PouSource(
        name=fb,
        kind="FUNCTION_BLOCK",
        precision=precision,
        header=header,
        sections=(("input", inputs), ("output", outputs), ("work", work), ("constant", constant), ("temp", temp)),
        body=tuple(body),
    )
