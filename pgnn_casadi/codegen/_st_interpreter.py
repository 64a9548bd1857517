"""A small, vectorised interpreter for the IEC 61131-3 ST subset that pgnn-casadi generates.

It parses with `tree-sitter-iec61131-3-st <https://pypi.org/project/tree-sitter-iec61131-3-st/>`_
(refusing any source with error nodes), compiles the tree into Python closures and executes them
on numpy arrays: every variable carries a leading *lane* axis, so one call runs thousands of
independent block instances at once (``IF`` branches are executed under lane masks). REAL is
emulated with float32 arithmetic (every operation rounds to float32, as on the PLC), LREAL with
float64; INT/DINT/WORD with int64, BOOL with bool.

Supported: ``FUNCTION_BLOCK`` and ``PROGRAM`` with ``VAR_INPUT``, ``VAR_OUTPUT``, ``VAR``,
``VAR CONSTANT``, ``VAR_TEMP``; elementary types REAL, LREAL, INT, DINT, BOOL and WORD (a bit string:
``AND OR XOR NOT``, ``=``, ``<>``, typed literals ``WORD#16#0004`` only), arrays of them
(any number of dimensions, row-major initialisers with ``n(v)`` repetitions) and function-block
instances; assignments, ``IF/ELSIF/ELSE``, ``FOR .. BY``, function-block calls with named
arguments and member access; ``+ - * / ** MOD``, comparisons, ``AND OR XOR NOT``; ``EXP LN SQRT
ABS SIN COS TAN ASIN ACOS ATAN EXPT MIN MAX LIMIT SEL`` and ``X_TO_Y`` conversions. Types are
checked strictly (no implicit REAL/LREAL/INT mixing), array indices are bounds-checked.

Examples
--------
>>> src = '''FUNCTION_BLOCK FB_ACC
... VAR_INPUT x : REAL; END_VAR
... VAR_OUTPUT y : REAL; END_VAR
... VAR total : REAL; END_VAR
... total := total + x;
... y := total * 2.0;
... END_FUNCTION_BLOCK'''
>>> fb = STProgram([src]).instantiate("FB_ACC", lanes=3)
>>> fb.call(x=np.array([1.0, 2.0, 3.0]))
>>> fb.call(x=np.array([1.0, 2.0, 3.0]))
>>> fb["y"].tolist(), fb.ops
([4.0, 8.0, 12.0], 2)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import ExportError, optional_import

__all__ = ["STProgram", "STRuntimeError", "STSyntaxError", "error_nodes", "parse_st"]


class STSyntaxError(ExportError):
    """Generated ST does not parse (tree-sitter error or missing nodes) or uses an unsupported construct."""


class STRuntimeError(ExportError):
    """Executing generated ST failed (type error, index out of range, ...)."""


_PARSER = None


def _parser() -> Any:
    global _PARSER
    if _PARSER is None:
        purpose = "parsing and replaying generated ST"
        tree_sitter = optional_import("tree_sitter", extra="plc", purpose=purpose)
        tree_sitter_iec61131_3_st = optional_import("tree_sitter_iec61131_3_st", extra="plc", purpose=purpose)
        _PARSER = tree_sitter.Parser(tree_sitter.Language(tree_sitter_iec61131_3_st.language()))
    return _PARSER


def error_nodes(text: str) -> list[tuple[int, int, str]]:
    """``(line, column, snippet)`` of every ERROR or MISSING node of ``text`` (1-based lines).

    Examples
    --------
    >>> error_nodes("PROGRAM P VAR x : INT; END_VAR x := ; END_PROGRAM")[0][:2]
    (1, 35)
    """
    tree = _parser().parse(text.encode("utf-8"))
    found: list[tuple[int, int, str]] = []
    stack = [tree.root_node]
    while stack:
        n = stack.pop()
        if n.type == "ERROR" or n.is_missing:
            found.append((n.start_point[0] + 1, n.start_point[1], n.text.decode("utf-8", "replace")[:60]))
        if n.has_error:
            stack.extend(n.children)
    return sorted(found)


def parse_st(text: str, *, source: str = "ST source") -> Any:
    """Parse ``text`` and return the tree-sitter tree; raise :class:`STSyntaxError` on error nodes."""
    errs = error_nodes(text)
    if errs:
        where = "; ".join(f"line {ln} col {c}: {s!r}" for ln, c, s in errs[:5])
        raise STSyntaxError(f"{source}: {len(errs)} syntax error node(s): {where}")
    return _parser().parse(text.encode("utf-8"))


# ------------------------------------------------------------------------------ types
_DTYPES = {
    "REAL": np.float32,
    "LREAL": np.float64,
    "INT": np.int64,
    "DINT": np.int64,
    "BOOL": np.bool_,
    "WORD": np.int64,  # 16-bit bit string, kept in 0..16#FFFF
}
_REALS = ("REAL", "LREAL")
_INTS = ("INT", "DINT")


@dataclasses.dataclass(frozen=True)
class _Type:
    base: str  # elementary name, "ANY_REAL"/"ANY_INT" for literals, or an FB type name
    dims: tuple[tuple[int, int], ...] = ()
    fb: bool = False

    @property
    def dtype(self) -> Any:
        return _DTYPES[self.base]

    def __str__(self) -> str:
        if self.dims:
            return f"ARRAY[{', '.join(f'{a}..{b}' for a, b in self.dims)}] OF {self.base}"
        return self.base


_ANY_REAL = _Type("ANY_REAL")
_ANY_INT = _Type("ANY_INT")
_BOOL = _Type("BOOL")


def _text(node: Any) -> str:
    return node.text.decode("utf-8")


def _named(node: Any) -> list[Any]:
    return [c for c in node.named_children if c.type != "comment"]


@dataclasses.dataclass
class _Var:
    name: str
    type: _Type
    section: str  # input, output, static, constant, temp
    init: Any  # numpy array (without lane axis) or None for FB instances


class _Pou:
    def __init__(self, node: Any, program: STProgram, source: str) -> None:
        self.node = node
        self.program = program
        self.source = source
        self.kind = "PROGRAM" if node.type == "program_declaration" else "FUNCTION_BLOCK"
        self.name = _text(node.child_by_field_name("name"))
        self.vars: dict[str, _Var] = {}
        self.body_nodes: list[Any] = []
        self._decl_nodes: list[tuple[str, Any]] = []
        self._compiled: Callable[[Instance, np.ndarray | None], None] | None = None
        for i, c in enumerate(node.children):
            field = node.field_name_for_child(i)
            if field == "body":
                self.body_nodes.append(c)
            elif c.type in ("var_input", "var_output", "var_block", "var_temp"):
                section = {"var_input": "input", "var_output": "output", "var_temp": "temp"}.get(c.type, "static")
                if c.type == "var_block":
                    quals = [_text(q).upper() for q in c.named_children if q.type == "var_qualifier_list"]
                    if any("CONSTANT" in q for q in quals):
                        section = "constant"
                    elif quals:
                        raise STSyntaxError(f"{source}: unsupported VAR qualifier {quals}")
                self._decl_nodes.append((section, c))
            elif c.type in ("var_in_out", "var_external", "var_global"):
                raise STSyntaxError(f"{source}: {c.type} is not part of the generated subset")

    def resolve_declarations(self) -> None:
        for section, block in self._decl_nodes:
            for d in block.named_children:
                if d.type in ("comment", "var_qualifier_list"):
                    continue
                if d.type != "variable_declaration":
                    raise STSyntaxError(f"{self.source}: unsupported declaration {d.type}")
                names = [_text(n) for n in d.children_by_field_name("names") if n.type == "identifier"]
                t = self._type(d.child_by_field_name("type"))
                inits = d.children_by_field_name("initial_value")
                for nm in names:
                    if nm.upper() in {v.upper() for v in self.vars}:
                        raise STSyntaxError(f"{self.source}: {self.name}.{nm} declared twice")
                    self.vars[nm] = _Var(nm, t, section, None if t.fb else self._init(t, inits, nm))

    def _type(self, node: Any) -> _Type:
        if node.type == "elementary_type":
            base = _text(node).upper()
            if base not in _DTYPES:
                raise STSyntaxError(f"{self.source}: type {base} is not part of the generated subset")
            return _Type(base)
        if node.type == "array_type":
            dims = []
            for r in [r for r in node.children_by_field_name("range") if r.type == "subrange"]:
                lo = int(_text(r.child_by_field_name("lower")))
                hi = int(_text(r.child_by_field_name("upper")))
                if hi < lo:
                    raise STSyntaxError(f"{self.source}: empty array range {lo}..{hi}")
                dims.append((lo, hi))
            el = self._type(node.child_by_field_name("element_type"))
            if el.dims or el.fb:
                raise STSyntaxError(f"{self.source}: arrays of arrays / FBs are not supported")
            return _Type(el.base, tuple(dims))
        if node.type == "identifier":
            name = _text(node)
            if name not in self.program.pous:
                raise STSyntaxError(f"{self.source}: unknown type {name!r} (no such FUNCTION_BLOCK given)")
            return _Type(name, (), fb=True)
        raise STSyntaxError(f"{self.source}: unsupported type syntax {node.type}")

    def _literal(self, node: Any, t: _Type, name: str) -> Any:
        kind, value = _literal_value(node)
        if t.base == "BOOL":
            if kind != "bool":
                raise STRuntimeError(f"{self.source}: {name}: BOOL initialised with {_text(node)}")
            return value
        if t.base in _INTS:
            if kind != "int":
                raise STRuntimeError(f"{self.source}: {name}: {t.base} initialised with {_text(node)}")
            return value
        if t.base == "WORD":
            typed = node.type == "typed_literal" and _text(node.child_by_field_name("type")).upper() == "WORD"
            if kind != "int" or not typed or not 0 <= value <= 0xFFFF:
                raise STRuntimeError(
                    f"{self.source}: {name}: WORD initialised with {_text(node)} (write a typed literal: WORD#16#0004)"
                )
            return value
        if kind not in ("real", "int") or (kind == "int"):
            if kind != "real":
                raise STRuntimeError(
                    f"{self.source}: {name}: {t.base} initialised with {_text(node)} (write a real literal such as 0.0)"
                )
        return value

    def _init(self, t: _Type, inits: list[Any], name: str) -> np.ndarray:
        shape = tuple(hi - lo + 1 for lo, hi in t.dims)
        arr = np.zeros(shape, dtype=t.dtype)
        vals: list[Any] = []
        for n in inits:
            if n.type in ("[", "]", ","):
                continue
            if n.type == "array_repetition":
                count = int(_text(n.child_by_field_name("count")))
                inner = [c for c in n.named_children if c != n.child_by_field_name("count")]
                vals += [self._literal(inner[0], t, name)] * count
            else:
                vals.append(self._literal(n, t, name))
        if not t.dims:
            if len(vals) > 1:
                raise STRuntimeError(f"{self.source}: {name}: scalar with {len(vals)} initial values")
            if vals:
                arr = np.array(vals[0], dtype=t.dtype)
            return arr
        if len(vals) > arr.size:
            raise STRuntimeError(f"{self.source}: {name}: {len(vals)} initial values for {arr.size} elements")
        flat = arr.reshape(-1)
        flat[: len(vals)] = np.array(vals, dtype=t.dtype) if vals else flat[:0]
        return arr

    def compiled(self) -> Callable[[Instance, np.ndarray | None], None]:
        if self._compiled is None:
            comp = _Compiler(self)
            stmts = [comp.stmt(n) for n in self.body_nodes]
            stmts = [s for s in stmts if s is not None]

            def run(inst: Instance, mask: np.ndarray | None) -> None:
                for s in stmts:
                    s(inst, mask)

            self._compiled = run
        return self._compiled


def _literal_value(node: Any) -> tuple[str, Any]:
    t = node.type
    if t == "real_literal":
        return "real", float(_text(node).replace("_", ""))
    if t == "integer_literal":
        s = _text(node).replace("_", "")
        if "#" in s:
            base, digits = s.split("#", 1)
            return "int", int(digits, int(base))
        return "int", int(s)
    if t == "boolean_literal":
        return "bool", _text(node).upper() == "TRUE"
    if t == "typed_literal":
        tname = _text(node.child_by_field_name("type")).upper()
        kind, v = _literal_value(node.child_by_field_name("value"))
        if tname in _REALS:
            return "real", float(v)
        if tname in _INTS or tname == "WORD":
            return "int", int(v)
        return kind, v
    if t == "unary_expression" and _text(node.child_by_field_name("operator")) == "-":
        kind, v = _literal_value(node.child_by_field_name("operand"))
        return kind, -v
    raise STRuntimeError(f"not a literal: {_text(node)!r}")


# ------------------------------------------------------------------------------ instances
class Instance:
    """One function block / program instance over ``lanes`` independent lanes.

    Use :meth:`call` to execute it, ``inst["name"]`` to read a variable (returned with the lane
    axis expanded to ``lanes``), :meth:`set` to overwrite one (e.g. to start from a given
    state), and :attr:`ops` for the number of floating-point operations of the last call.
    """

    def __init__(self, pou: _Pou, lanes: int, counter: list[int]) -> None:
        self.pou = pou
        self.lanes = lanes
        self._counter = counter
        self.vars: dict[str, np.ndarray] = {}
        self.children: dict[str, Instance] = {}
        for v in pou.vars.values():
            if v.type.fb:
                self.children[v.name] = Instance(pou.program.pous[v.type.base], lanes, counter)
            else:
                self.vars[v.name] = np.array(v.init, copy=True)[None, ...]
        self.ops = 0

    def _reset_temps(self) -> None:
        for v in self.pou.vars.values():
            if v.section == "temp" and not v.type.fb:
                self.vars[v.name] = np.array(v.init, copy=True)[None, ...]

    def _lookup(self, name: str) -> str:
        if name in self.vars or name in self.children:
            return name
        for k in list(self.vars) + list(self.children):
            if k.upper() == name.upper():
                return k
        raise KeyError(f"{self.pou.name} has no variable {name!r}")

    def __getitem__(self, name: str) -> np.ndarray:
        val = self.vars[self._lookup(name)]
        return np.broadcast_to(val, (self.lanes,) + val.shape[1:]).copy()

    def child(self, name: str) -> Instance:
        """The function-block instance ``name`` declared inside this one."""
        return self.children[self._lookup(name)]

    def set(self, name: str, value: Any) -> None:
        """Overwrite variable ``name`` with ``value`` (broadcast over lanes, cast to its type)."""
        key = self._lookup(name)
        v = self.pou.vars[key]
        arr = np.asarray(value, dtype=v.type.dtype)
        shape = tuple(hi - lo + 1 for lo, hi in v.type.dims)
        if arr.shape == shape:
            arr = arr[None, ...]
        if arr.shape[1:] != shape or arr.shape[0] not in (1, self.lanes):
            raise STRuntimeError(
                f"{self.pou.name}.{key}: value of shape {np.shape(value)} does not fit {v.type} over {self.lanes} lanes"
            )
        self.vars[key] = np.array(arr, copy=True)

    def call(self, **inputs: Any) -> None:
        """Set the given inputs (by name) and execute the body once on every lane."""
        for name, value in inputs.items():
            key = self._lookup(name)
            if self.pou.vars[key].section != "input":
                raise STRuntimeError(f"{self.pou.name}.{key} is not a VAR_INPUT")
            self.set(key, value)
        start = self._counter[0]
        with np.errstate(all="ignore"):
            self._run(None)
        self.ops = self._counter[0] - start

    def _run(self, mask: np.ndarray | None) -> None:
        self._reset_temps()
        self.pou.compiled()(self, mask)


class STProgram:
    """Parsed ST sources (one or more files) whose POUs can be instantiated.

    Parameters
    ----------
    sources
        Source texts; every one must parse without error nodes.
    names
        Optional names of the sources for error messages.
    """

    def __init__(self, sources: Sequence[str], *, names: Sequence[str] | None = None) -> None:
        self.pous: dict[str, _Pou] = {}
        self._trees = []
        for k, text in enumerate(sources):
            label = names[k] if names else f"source {k + 1}"
            tree = parse_st(text, source=label)
            self._trees.append(tree)
            for node in tree.root_node.named_children:
                if node.type in ("function_block_declaration", "program_declaration"):
                    pou = _Pou(node, self, label)
                    self.pous[pou.name] = pou
                elif node.type != "comment":
                    raise STSyntaxError(f"{label}: {node.type} is not part of the generated subset")
        for pou in self.pous.values():
            pou.resolve_declarations()

    def instantiate(self, name: str, *, lanes: int = 1) -> Instance:
        """A fresh instance of the POU ``name`` over ``lanes`` lanes."""
        if name not in self.pous:
            raise STRuntimeError(f"no POU named {name!r}; have {', '.join(self.pous)}")
        return Instance(self.pous[name], lanes, [0])


# ------------------------------------------------------------------------------ compiler
Expr = Callable[[Instance], Any]
Stmt = Callable[[Instance, "np.ndarray | None"], None]


def _cast_literal(value: Any, t: _Type) -> Any:
    return np.array(value, dtype=t.dtype)[None]


def _const_fn(c: Any) -> Expr:
    return lambda inst: c


def _merge(old: np.ndarray, new: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    if mask is None:
        return new
    m = mask.reshape((-1,) + (1,) * (old.ndim - 1))
    return np.where(m, new, old)


class _Compiler:
    def __init__(self, pou: _Pou) -> None:
        self.pou = pou
        self.src = pou.source

    def err(self, node: Any, msg: str) -> STRuntimeError:
        return STRuntimeError(
            f"{self.src} line {node.start_point[0] + 1} ({self.pou.name}): {msg}: {_text(node)[:80]!r}"
        )

    def var(self, node: Any) -> _Var:
        name = _text(node)
        v = self.pou.vars.get(name)
        if v is None:
            for k, vv in self.pou.vars.items():
                if k.upper() == name.upper():
                    return vv
            raise self.err(node, "undeclared variable")
        return v

    # ---------------------------------------------------------------- expressions
    def expr(self, node: Any) -> tuple[Expr, _Type]:
        t = node.type
        if t in ("real_literal", "integer_literal", "boolean_literal", "typed_literal"):
            kind, value = _literal_value(node)
            lt = {"real": _ANY_REAL, "int": _ANY_INT, "bool": _BOOL}[kind]
            if t == "typed_literal":
                tname = _text(node.child_by_field_name("type")).upper()
                if tname in _DTYPES:
                    lt = _Type(tname)
                    const = _cast_literal(value, lt)
                    return (lambda inst: const), lt
            if kind == "bool":
                const = np.array([value])
                return (lambda inst: const), lt
            return (lambda inst: value), lt
        if t == "parenthesized_expression":
            return self.expr(_named(node)[0])
        if t == "identifier":
            v = self.var(node)
            if v.type.fb:
                raise self.err(node, "a function-block instance is not a value")
            name = v.name
            return (lambda inst: inst.vars[name]), v.type
        if t == "index_expression":
            return self.index(node)
        if t == "member_access_expression":
            obj = node.child_by_field_name("object")
            mem = _text(node.child_by_field_name("member"))
            v = self.var(obj)
            if not v.type.fb:
                raise self.err(node, "member access on a non-FB variable")
            target = self.pou.program.pous[v.type.base]
            mv = next((x for k, x in target.vars.items() if k.upper() == mem.upper()), None)
            if mv is None or mv.section not in ("output", "input"):
                raise self.err(node, f"{v.type.base} has no input/output {mem}")
            cname, mname = v.name, mv.name
            return (lambda inst: inst.children[cname].vars[mname]), mv.type
        if t == "unary_expression":
            return self.unary(node)
        if t == "binary_expression":
            return self.binary(node)
        if t == "call_expression":
            return self.call(node)
        raise self.err(node, f"unsupported expression {t}")

    def index_values(self, node: Any) -> tuple[str, _Var, list[Expr]]:
        obj = node.child_by_field_name("object")
        if obj.type != "identifier":
            raise self.err(node, "only indexing of named arrays is supported")
        v = self.var(obj)
        idx_nodes = [n for n in node.children_by_field_name("index") if n.is_named]
        if len(idx_nodes) != len(v.type.dims):
            raise self.err(node, f"{v.name} has {len(v.type.dims)} dimension(s)")
        fns = []
        for n in idx_nodes:
            f, it = self.expr(n)
            if it.base not in _INTS + ("ANY_INT",) or it.dims:
                raise self.err(n, "array index must be an integer")
            fns.append(f)
        return v.name, v, fns

    def _indices(self, inst: Instance, v: _Var, fns: list[Expr], node: Any) -> tuple[Any, ...]:
        out = []
        for f, (lo, hi) in zip(fns, v.type.dims, strict=True):
            val = f(inst)
            arr = np.asarray(val)
            if arr.ndim == 0 or arr.shape[0] == 1 or np.all(arr == arr.flat[0]):
                i = int(arr.flat[0])
                if not lo <= i <= hi:
                    raise self.err(node, f"index {i} outside {lo}..{hi}")
                out.append(i - lo)
            else:
                if np.any(arr < lo) or np.any(arr > hi):
                    raise self.err(node, f"index outside {lo}..{hi}")
                out.append(arr - lo)
        return tuple(out)

    def index(self, node: Any) -> tuple[Expr, _Type]:
        name, v, fns = self.index_values(node)

        def get(inst: Instance) -> np.ndarray:
            idx = self._indices(inst, v, fns, node)
            arr = inst.vars[name]
            if all(isinstance(i, int) for i in idx):
                return arr[(slice(None),) + idx].copy()  # a view would change with later writes
            lanes = np.arange(inst.lanes)
            full = np.broadcast_to(arr, (inst.lanes,) + arr.shape[1:])
            return full[(lanes,) + tuple(np.broadcast_to(i, (inst.lanes,)) for i in idx)]

        return get, _Type(v.type.base)

    def unary(self, node: Any) -> tuple[Expr, _Type]:
        op = _text(node.child_by_field_name("operator")).upper()
        f, t = self.expr(node.child_by_field_name("operand"))
        if op == "NOT":
            if t.base == "WORD":
                return (lambda inst: np.bitwise_and(np.bitwise_not(f(inst)), 0xFFFF)), t
            if t.base != "BOOL":
                raise self.err(node, "NOT needs a BOOL or WORD")
            return (lambda inst: ~f(inst)), _BOOL
        if op == "-":
            if t.base == "BOOL":
                raise self.err(node, "cannot negate a BOOL")
            if t.base in ("ANY_REAL", "ANY_INT"):
                return (lambda inst: -f(inst)), t
            counter = t.base in _REALS

            def neg(inst: Instance) -> Any:
                if counter:
                    inst._counter[0] += 1
                return -f(inst)

            return neg, t
        if op == "+":
            return f, t
        raise self.err(node, f"unsupported unary operator {op}")

    def unify(self, node: Any, a: tuple[Expr, _Type], b: tuple[Expr, _Type]) -> tuple[Expr, Expr, _Type]:
        (fa, ta), (fb, tb) = a, b
        if ta.dims or tb.dims:
            raise self.err(node, "whole-array arithmetic is not supported")
        if ta.base == tb.base:
            return fa, fb, ta
        lit = {"ANY_REAL": _REALS, "ANY_INT": _INTS}
        if ta.base in lit and tb.base in lit[ta.base]:
            c = _cast_literal(fa(None), tb)
            return (lambda inst: c), fb, tb
        if tb.base in lit and ta.base in lit[tb.base]:
            c = _cast_literal(fb(None), ta)
            return fa, (lambda inst: c), ta
        raise self.err(node, f"type mismatch {ta} vs {tb} (convert explicitly, e.g. REAL_TO_LREAL)")

    def binary(self, node: Any) -> tuple[Expr, _Type]:
        op = _text(node.child_by_field_name("operator")).upper()
        a = self.expr(node.child_by_field_name("left"))
        b = self.expr(node.child_by_field_name("right"))
        if op in ("AND", "&", "OR", "XOR") and a[1].base == "WORD" and b[1].base == "WORD":
            fa, fb = a[0], b[0]
            fn = {"AND": np.bitwise_and, "&": np.bitwise_and, "OR": np.bitwise_or, "XOR": np.bitwise_xor}[op]
            return (lambda inst: fn(fa(inst), fb(inst))), a[1]
        if op in ("AND", "&", "OR", "XOR"):
            if a[1].base != "BOOL" or b[1].base != "BOOL":
                raise self.err(node, f"{op} needs two BOOL or two WORD operands")
            fa, fb = a[0], b[0]
            fn = {"AND": np.logical_and, "&": np.logical_and, "OR": np.logical_or, "XOR": np.logical_xor}[op]
            return (lambda inst: fn(fa(inst), fb(inst))), _BOOL
        fa, fb, t = self.unify(node, a, b)
        if t.base in ("BOOL", "WORD") and op not in ("=", "<>"):
            raise self.err(node, f"{op} on {t.base}")
        real = t.base in _REALS
        if t.base in ("ANY_REAL", "ANY_INT"):
            raise self.err(node, "operations on two untyped literals are not generated (fold them)")
        cmp = {
            "=": np.equal,
            "<>": np.not_equal,
            "<": np.less,
            "<=": np.less_equal,
            ">": np.greater,
            ">=": np.greater_equal,
        }
        if op in cmp:
            fn = cmp[op]
            return (lambda inst: fn(fa(inst), fb(inst))), _BOOL
        if op in ("+", "-", "*"):
            fn = {"+": np.add, "-": np.subtract, "*": np.multiply}[op]
        elif op == "/":
            if real:
                fn = np.divide
            else:

                def fn(x: Any, y: Any) -> Any:
                    if np.any(np.asarray(y) == 0):
                        raise self.err(node, "integer division by zero")
                    return np.trunc(np.divide(x, y)).astype(np.int64)
        elif op == "MOD":
            if real:
                raise self.err(node, "MOD needs integers")

            def fn(x: Any, y: Any) -> Any:
                return np.fmod(x, y)
        elif op == "**":
            if not real:
                raise self.err(node, "** needs REAL/LREAL")
            fn = np.power
        else:
            raise self.err(node, f"unsupported operator {op}")
        if real:

            def ev(inst: Instance) -> Any:
                inst._counter[0] += 1
                return fn(fa(inst), fb(inst))

            return ev, t
        return (lambda inst: fn(fa(inst), fb(inst))), t

    def call(self, node: Any) -> tuple[Expr, _Type]:
        fname = _text(node.child_by_field_name("function")).upper()
        args_node = node.child_by_field_name("arguments")
        args = [c for c in _named(args_node)] if args_node is not None else []
        if any(a.type == "named_argument" for a in args):
            raise self.err(node, "named arguments are only supported in function-block calls")
        comp = [self.expr(a) for a in args]
        one = {
            "EXP": np.exp,
            "LN": np.log,
            "SQRT": np.sqrt,
            "SIN": np.sin,
            "COS": np.cos,
            "TAN": np.tan,
            "ASIN": np.arcsin,
            "ACOS": np.arccos,
            "ATAN": np.arctan,
            "ABS": np.abs,
        }
        if fname in one:
            if len(comp) != 1:
                raise self.err(node, f"{fname} takes one argument")
            f, t = comp[0]
            if t.base not in _REALS and not (fname == "ABS" and t.base in _INTS):
                raise self.err(node, f"{fname} needs a REAL/LREAL argument, got {t}")
            fn = one[fname]
            real = t.base in _REALS

            def ev1(inst: Instance) -> Any:
                if real:
                    inst._counter[0] += 1
                return fn(f(inst))

            return ev1, t
        if fname == "EXPT":
            fa, fb, t = self.unify(node, comp[0], comp[1])
            if t.base not in _REALS:
                raise self.err(node, "EXPT needs REAL/LREAL")

            def ev2(inst: Instance) -> Any:
                inst._counter[0] += 1
                return np.power(fa(inst), fb(inst))

            return ev2, t
        if fname in ("MIN", "MAX", "LIMIT"):
            if fname == "LIMIT" and len(comp) != 3:
                raise self.err(node, "LIMIT(MN, IN, MX) takes three arguments")
            if len(comp) < 2:
                raise self.err(node, f"{fname} needs two or more arguments")
            t = comp[0][1]
            fns = []
            for c in comp[1:]:
                fa, fb, t = self.unify(node, (comp[0][0], t), c)
                fns.append(fb)
            fns.insert(0, fa)
            if fname == "LIMIT":
                return (lambda inst: np.minimum(np.maximum(fns[1](inst), fns[0](inst)), fns[2](inst))), t
            red = np.minimum if fname == "MIN" else np.maximum

            def evm(inst: Instance) -> Any:
                v = fns[0](inst)
                for g in fns[1:]:
                    v = red(v, g(inst))
                return v

            return evm, t
        if fname == "SEL":
            g, tg = comp[0]
            if tg.base != "BOOL":
                raise self.err(node, "SEL(G, IN0, IN1): G must be BOOL")
            f0, f1, t = self.unify(node, comp[1], comp[2])
            return (lambda inst: np.where(g(inst), f1(inst), f0(inst))), t
        if "_TO_" in fname:
            src, dst = fname.split("_TO_", 1)
            if src not in _DTYPES or dst not in _DTYPES or len(comp) != 1:
                raise self.err(node, f"unsupported conversion {fname}")
            f, t = comp[0]
            if (
                t.base != src
                and not (t.base == "ANY_REAL" and src in _REALS)
                and not (t.base == "ANY_INT" and src in _INTS)
            ):
                raise self.err(node, f"{fname} applied to {t}")
            dt = _DTYPES[dst]
            if src in _REALS and dst in _INTS:
                return (lambda inst: np.rint(np.asarray(f(inst), dtype=np.float64)).astype(dt)), _Type(dst)
            return (lambda inst: np.asarray(f(inst), dtype=_DTYPES[src]).astype(dt)), _Type(dst)
        raise self.err(node, f"unknown function {fname}")

    # ---------------------------------------------------------------- statements
    def stmt(self, node: Any) -> Stmt | None:
        t = node.type
        if t in ("empty_statement", "comment"):
            return None
        if t == "assignment_statement":
            return self.assign(node)
        if t == "if_statement":
            return self.if_(node)
        if t == "for_statement":
            return self.for_(node)
        if t == "invocation_statement":
            return self.invoke(node)
        raise self.err(node, f"statement {t} is not part of the generated subset")

    def block(self, nodes: list[Any]) -> Stmt:
        stmts = [s for s in (self.stmt(n) for n in nodes if n.is_named) if s is not None]

        def run(inst: Instance, mask: np.ndarray | None) -> None:
            for s in stmts:
                s(inst, mask)

        return run

    def setter(self, node: Any, vt: _Type) -> Callable[[Instance, Any, np.ndarray | None], None]:
        if node.type == "identifier":
            v = self.var(node)
            if v.section == "constant":
                raise self.err(node, "assignment to a constant")
            name = v.name

            def set_var(inst: Instance, val: Any, mask: np.ndarray | None) -> None:
                val = np.asarray(val)
                if val.ndim == 0:
                    val = val[None]
                inst.vars[name] = _merge(inst.vars[name], val, mask)

            return set_var
        if node.type == "index_expression":
            name, v, fns = self.index_values(node)
            if v.section == "constant":
                raise self.err(node, "assignment to a constant")

            def set_el(inst: Instance, val: Any, mask: np.ndarray | None) -> None:
                idx = self._indices(inst, v, fns, node)
                if not all(isinstance(i, int) for i in idx):
                    raise self.err(node, "lane-dependent index in an assignment")
                arr = inst.vars[name]
                val = np.asarray(val)
                if val.ndim == 0:
                    val = val[None]
                if (val.shape[0] > arr.shape[0]) or (mask is not None and arr.shape[0] == 1):
                    arr = np.repeat(arr, inst.lanes, axis=0)
                    inst.vars[name] = arr
                sl = (slice(None),) + idx
                arr[sl] = _merge(arr[sl], val, mask)

            return set_el
        raise self.err(node, "unsupported assignment target")

    def assign(self, node: Any) -> Stmt:
        left = node.child_by_field_name("left")
        f, t = self.expr(node.child_by_field_name("right"))
        if left.type == "identifier":
            lt = self.var(left).type
        elif left.type == "index_expression":
            lt = _Type(self.index_values(left)[1].type.base)
        else:
            raise self.err(node, "unsupported assignment target")
        if lt.fb or lt.dims:
            raise self.err(node, "whole-array / FB assignment is not supported")
        if t.base != lt.base:
            ok = (t.base == "ANY_REAL" and lt.base in _REALS) or (t.base == "ANY_INT" and lt.base in _INTS)
            if not ok:
                raise self.err(node, f"cannot assign {t} to {lt}")
            c = _cast_literal(f(None), lt)
            f = lambda inst: c  # noqa: E731
        dtype = lt.dtype
        set_ = self.setter(left, lt)

        def run(inst: Instance, mask: np.ndarray | None) -> None:
            set_(inst, np.asarray(f(inst), dtype=dtype), mask)

        return run

    def cond(self, node: Any) -> Expr:
        f, t = self.expr(node)
        if t.base != "BOOL" or t.dims:
            raise self.err(node, "condition must be BOOL")
        return f

    def if_(self, node: Any) -> Stmt:
        branches: list[tuple[Expr | None, Stmt]] = [
            (self.cond(node.child_by_field_name("condition")), self.block(node.children_by_field_name("consequence")))
        ]
        for c in node.named_children:
            if c.type == "elsif_clause":
                branches.append(
                    (self.cond(c.child_by_field_name("condition")), self.block(c.children_by_field_name("body")))
                )
            elif c.type == "else_clause":
                branches.append((None, self.block(c.children_by_field_name("body"))))

        def run(inst: Instance, mask: np.ndarray | None) -> None:
            remaining = mask
            for cond, body in branches:
                if cond is None:
                    take = remaining
                else:
                    c = np.broadcast_to(cond(inst), (inst.lanes,))
                    take = c if remaining is None else (remaining & c)
                if take is None:
                    body(inst, None)
                    return
                if take.all():
                    body(inst, None if (remaining is None or remaining.all()) else take)
                    return
                if take.any():
                    body(inst, take)
                rest = ~take
                remaining = rest if remaining is None else (remaining & rest)
                if not remaining.any():
                    return

        return run

    def for_(self, node: Any) -> Stmt:
        ctl = node.child_by_field_name("control")
        v = self.var(ctl)
        if v.type.base not in _INTS or v.type.dims:
            raise self.err(node, "FOR control variable must be INT/DINT")
        fs, _ = self.expr(node.child_by_field_name("start"))
        fe, _ = self.expr(node.child_by_field_name("end"))
        step = node.child_by_field_name("step")
        fst = self.expr(step)[0] if step is not None else (lambda inst: 1)
        body = self.block(node.children_by_field_name("body"))
        name = v.name

        def uniform(x: Any) -> int:
            a = np.asarray(x)
            if a.ndim and not np.all(a == a.flat[0]):
                raise self.err(node, "FOR bounds must be the same on every lane")
            return int(a.flat[0])

        def run(inst: Instance, mask: np.ndarray | None) -> None:
            s, e, d = uniform(fs(inst)), uniform(fe(inst)), uniform(fst(inst))
            if d == 0:
                raise self.err(node, "FOR step 0")
            i = s
            while (i <= e) if d > 0 else (i >= e):
                inst.vars[name] = _merge(inst.vars[name], np.array([i], dtype=np.int64), mask)
                body(inst, mask)
                i += d
            inst.vars[name] = _merge(inst.vars[name], np.array([i], dtype=np.int64), mask)

        return run

    def invoke(self, node: Any) -> Stmt:
        call = _named(node)[0]
        if call.type != "call_expression":
            raise self.err(node, "unsupported invocation")
        fnode = call.child_by_field_name("function")
        v = self.var(fnode)
        if not v.type.fb:
            raise self.err(node, "only function-block instances can be called as statements")
        target = self.pou.program.pous[v.type.base]
        sets = []
        args_node = call.child_by_field_name("arguments")
        for a in _named(args_node) if args_node is not None else []:
            if a.type != "named_argument":
                raise self.err(a, "function-block calls need named arguments (x := value)")
            pname = _text(a.child_by_field_name("name"))
            tv = next((x for k, x in target.vars.items() if k.upper() == pname.upper()), None)
            if tv is None or tv.section != "input":
                raise self.err(a, f"{target.name} has no VAR_INPUT {pname}")
            f, t = self.expr(a.child_by_field_name("value"))
            if t.base != tv.type.base:
                ok = (t.base == "ANY_REAL" and tv.type.base in _REALS) or (
                    t.base == "ANY_INT" and tv.type.base in _INTS
                )
                if not ok:
                    raise self.err(a, f"cannot pass {t} to {pname} : {tv.type}")
                c = _cast_literal(f(None), tv.type)
                f = _const_fn(c)
            sets.append((tv.name, f, tv.type.dtype))
        cname = v.name

        def run(inst: Instance, mask: np.ndarray | None) -> None:
            child = inst.children[cname]
            vals = [(n, np.asarray(f(inst), dtype=dt)) for n, f, dt in sets]
            for n, val in vals:
                child.vars[n] = _merge(child.vars[n], val if val.ndim else val[None], mask)
            child._run(mask)

        return run


def run_block(
    program: STProgram,
    name: str,
    inputs: Mapping[str, np.ndarray],
    *,
    state: Mapping[str, np.ndarray] | None = None,
    outputs: Sequence[str] = (),
) -> dict[str, np.ndarray]:
    """Run ``inputs`` (name -> ``(lanes, steps)``) through a fresh instance of ``name``.

    ``state`` overwrites variables before the first call; returns ``outputs`` as ``(lanes,
    steps)`` arrays plus ``ops`` (floating-point operations of the last call).
    """
    first = np.asarray(next(iter(inputs.values())))
    lanes, steps = first.shape
    inst = program.instantiate(name, lanes=lanes)
    for k, v in (state or {}).items():
        inst.set(k, v)
    res = {o: [] for o in outputs}
    for s in range(steps):
        inst.call(**{k: np.asarray(v)[:, s] for k, v in inputs.items()})
        for o in outputs:
            res[o].append(inst[o])
    out = {o: np.stack(v, axis=1) for o, v in res.items()}
    out["ops"] = np.array(inst.ops)
    return out


__all__ += ["Instance", "run_block"]
