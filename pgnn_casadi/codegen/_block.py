"""The controller block every generator emits: interface, units, guard, and its numpy reference.

A :class:`Block` is the frozen description shared by the C, ST, SCL, PLCopen and ONNX
generators: the engineering-unit interface (pressures in bar, valve opening in %, speed in mm/s,
force in kN), the saturation limits, the guard and the constants of the model converted to those
units. :meth:`Block.reference_run` is the Python model of the generated stateful block (float64,
vectorised over independent instances); the test vectors of the manifest come from it.

Semantics of one call of the recurrent block (PGNN, standalone NN, physical model); every target
(C, ST, SCL, PLCopen, the ONNX block, and the spec's own ``recurrent_step_function``) implements it::

    status = 0
    if reset or not initialised:                              (the state reset)
        p0 = pL_next_bar if valid else 0, clamped to [PL_MIN, PL_MAX]
        hist = [p0, p0, p0]; u_prev = u0_pct if valid else 0, clamped to [U_MIN, U_MAX]
    elif hist is not finite within [PL_MIN, PL_MAX]:  hist = [p0, p0, p0]          (status |= 16)
    elif u_prev is not finite within [U_MIN, U_MAX]:  u_prev = as at reset         (status |= 16)
    if pL_next_bar is valid (finite, |x| <= 1e30):
        p = pL_next_bar clamped to [PL_MIN, PL_MAX]                               (status |= 1)
    else:
        p = hist[0]: the last reference is held                                   (status |= 8)
    phi = [p, hist[0], hist[1], hist[2], u_prev]              (bar, bar, bar, bar, %)
    u_phy, u_nn = the spec's physics layer and network on phi (converted to SI)
    if status & 8:                         u_ff = u_prev (held); u_phy = u_nn = 0
    elif not |u_nn| <= NN_LIMIT or u not finite:  u_ff = u_prev (held)            (status |= 4)
    else:                                  u_ff = u_phy + u_nn clamped to [U_MIN, U_MAX] (status |= 2)
    hist = [p, hist[0], hist[1]]; u_prev = u_ff

``[U_MIN, U_MAX]`` is the range of u seen in training (``FeedforwardSpec.training_range``, or the
certificate's box), so the recursion never leaves the data it was trained on; NaN or Inf can
neither reach an output nor the state; the fallback holds the last output (a jump of zero) and the
first valid input gives the model's output again (recovery in one sample; the held reference
leaves the history after three). The benchmark NN block is the same without the history: each
input is clamped to its range, an invalid one holds the last output (``u_prev``, start value 0
clamped into ``[U_MIN, U_MAX]``).

Examples
--------
>>> import numpy as np
>>> from pgnn_casadi.feedforward import FeedforwardSpec
>>> spec = FeedforwardSpec.physical(np.array([1e-5, -1e-5, 0, 0, 0.5, 1.0]), Ts=0.004)
>>> block = Block.from_spec(spec)
>>> block.fb_name, [p.name for p in block.inputs]
('FB_PHYSICAL_FF', ['pL_next_bar', 'u0_pct', 'reset'])
>>> out = block.reference_run({"pL_next_bar": np.array([[20.0, 21.0]]),
...                            "u0_pct": np.zeros((1, 2)), "reset": np.array([[True, False]])})
>>> np.round(out["u_ff_pct"][0], 12).tolist(), out["status"][0].tolist()
([1.0, 2.5], [0, 0])
>>> out = block.reference_run({"pL_next_bar": np.array([[20.0, np.nan, 21.0]]),
...                            "u0_pct": np.zeros((1, 3)), "reset": np.array([[True, False, False]])})
>>> np.round(out["u_ff_pct"][0], 12).tolist(), out["status"][0].tolist()  # NaN: 1.0 held
([1.0, 1.0, 2.5], [0, 8, 0])
"""

from __future__ import annotations

import dataclasses
import enum
from collections.abc import Mapping

import numpy as np

from ..errors import ExportError
from ..feedforward import Activation, FeedforwardKind, FeedforwardSpec

__all__ = [
    "DEFAULT_RANGES",
    "FINITE_MAX",
    "STATUS_CODES",
    "TANH_CLAMP",
    "Block",
    "ExportOptions",
    "Format",
    "Port",
    "Precision",
    "real_literal",
]

#: Inputs with ``|x| > FINITE_MAX`` (and NaN, Inf) are treated as invalid by the guard.
FINITE_MAX = 1.0e30
#: tanh is evaluated as ``1 - 2 / (EXP(2 x) + 1)`` with ``x`` clamped to ``[-20, 20]``.
TANH_CLAMP = 20.0

#: Status bits of the guard (OR-ed into the ``status`` WORD; C returns them as an ``int``).
STATUS_CODES: dict[int, str] = {
    0: "normal: physics layer + network, no limit active",
    1: "an input was outside its admissible range and was clamped",
    2: "the output was clamped to the range of u seen in training [U_MIN, U_MAX]",
    4: "model output rejected (|u_nn| > NN_LIMIT or not finite): the last output is held",
    8: "an input was NaN/Inf/|x|>1e30: the last output (and reference) is held, u_phy = u_nn = 0",
    16: "the state held NaN/Inf or left its range: replaced as at reset (history and/or u[k-1])",
    32: "C only: the CasADi function returned an error code (never for this generated code): output held",
}


class Precision(enum.Enum):
    """Floating-point type of the generated PLC code."""

    REAL = "real"
    LREAL = "lreal"

    @classmethod
    def parse(cls, text: str | Precision) -> Precision:
        """From its name, case-insensitive (``real``, ``LREAL``); a bad name is an :class:`ExportError`.

        Examples
        --------
        >>> Precision.parse("LREAL")
        <Precision.LREAL: 'lreal'>
        """
        if isinstance(text, Precision):
            return text
        try:
            return cls(str(text).lower())
        except ValueError:
            raise ExportError(f"unknown precision {text!r}; choose real or lreal") from None

    @property
    def st_type(self) -> str:
        """IEC 61131-3 type name (``REAL`` or ``LREAL``)."""
        return self.name

    @property
    def dtype(self) -> type:
        """numpy dtype emulating the type."""
        return np.float32 if self is Precision.REAL else np.float64

    @property
    def tolerance(self) -> tuple[float, float]:
        """``(abs, rel)`` tolerance of the test vectors for this precision."""
        return (2e-4, 2e-4) if self is Precision.REAL else (1e-9, 1e-9)


class Format(enum.Enum):
    """Output formats of :func:`~pgnn_casadi.codegen.export`."""

    C = "c"
    ST = "st"
    SCL = "scl"
    PLCOPEN = "plcopen"
    ONNX = "onnx"

    @classmethod
    def parse(cls, text: str) -> tuple[Format, ...]:
        """Parse ``"c"``, ``"st,scl"`` or ``"all"`` into formats (in canonical order).

        Examples
        --------
        >>> Format.parse("scl,c")
        (<Format.C: 'c'>, <Format.SCL: 'scl'>)
        >>> len(Format.parse("all"))
        5
        """
        names = [t.strip().lower() for t in str(text).split(",") if t.strip()]
        if "all" in names:  # "all" covers every format, also next to others
            return tuple(cls)
        known = {f.value: f for f in cls}
        bad = [n for n in names if n not in known]
        if bad or not names:
            raise ExportError(
                f"unknown export format {', '.join(bad) or repr(text)}; choose from "
                f"{', '.join(known)} or 'all' (comma-separated for several)"
            )
        chosen = {known[n] for n in names}
        return tuple(f for f in cls if f in chosen)


@dataclasses.dataclass(frozen=True)
class Port:
    """One signal at the generated interface: ``SI value = value * si_factor``."""

    name: str
    unit: str
    si_factor: float
    description: str
    kind: str = "real"  # "real" | "bool" | "word"


#: Input ranges of a block whose model carries no training record (the paper's rig: p_S = 55 bar).
DEFAULT_RANGES: dict[str, tuple[float, float]] = {
    "pL_range_bar": (-55.0, 55.0),
    "v_range_mm_s": (-500.0, 500.0),
    "F_range_kN": (-7.0, 7.0),
}


#: Names the generated functions must not take: C keywords, libm functions the code calls, and
#: IEC 61131-3 keywords (case-insensitive there).
_RESERVED_NAMES = frozenset(
    """
auto break case char const continue default do double else enum extern float for goto if inline int
long register restrict return short signed sizeof static struct switch typedef union unsigned void
volatile while main exp tanh fabs sqrt fmin fmax floor ceil pow log sin cos isnan isinf memcpy
printf sprintf snprintf puts putchar strlen strcpy strcmp memset memmove malloc calloc realloc free
time clock exit abort assert errno signal raise open close read write remove rename
and or xor not mod abs function function_block program var end_var real lreal bool dint true false
""".split()
)


@dataclasses.dataclass(frozen=True)
class ExportOptions:
    """Choices of the generated block (all keyword-only).

    Attributes
    ----------
    name
        Base name of the generated files and functions (default from the model kind, e.g.
        ``pgnn_ff``; the block is ``FB_`` + upper case).
    pL_range_bar
        Admissible load-pressure reference (bar). Default ``None``: from the parameter set the
        model was trained for (``artefact.json`` ``"plant"``), ``[-p_S, p_S A_A / A_bar]``: the
        reference ``F_ref / A_bar`` of the largest push ``p_S A_A`` exceeds ``p_S`` on a
        differential cylinder. The paper's ``[-55, 55]`` bar for a spec without that record.
    v_range_mm_s, F_range_kN
        Admissible inputs of the benchmark NN (mm/s, kN). Default ``None``: ``[-500, 500]`` mm/s
        and ``[-p_S A_B, p_S A_A]`` of the training parameter set (the paper's ``[-7, 7]`` kN
        without a record).
    nn_limit_pct
        Largest accepted network correction ``|u_nn|`` (%); default the spec's ``u_max - u_min``.
    u_range_pct
        Output range ``[U_MIN, U_MAX]`` (%). Default ``None``: the range of u seen in training
        (:meth:`~pgnn_casadi.feedforward.FeedforwardSpec.training_range`), within the spec's
        ``[u_min, u_max]``.
    n_vectors
        Number of test vectors written into the manifest (at least 200).
    seed
        Seed of the test-vector generator.
    """

    name: str | None = None
    pL_range_bar: tuple[float, float] | None = None
    v_range_mm_s: tuple[float, float] | None = None
    F_range_kN: tuple[float, float] | None = None
    nn_limit_pct: float | None = None
    u_range_pct: tuple[float, float] | None = None
    n_vectors: int = 256
    seed: int = 0

    def __post_init__(self) -> None:
        for nm in ("pL_range_bar", "v_range_mm_s", "F_range_kN", "u_range_pct"):
            if getattr(self, nm) is None:
                continue
            lo, hi = getattr(self, nm)
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi and max(abs(lo), abs(hi)) <= 1e30):
                raise ExportError(
                    f"input range {nm} = {(lo, hi)}: give LO < HI, both finite and within "
                    f"+-1e30 (e.g. --pL-range=-80,80 in bar)"
                )
        if self.n_vectors < 200:
            raise ExportError(f"ExportOptions.n_vectors must be at least 200, got {self.n_vectors}")
        if self.name is not None and not (self.name.isidentifier() and self.name.isascii()):
            raise ExportError(f"ExportOptions.name {self.name!r} must be an ASCII identifier")
        if self.name is not None and (self.name.startswith("_") or "__" in self.name):
            raise ExportError(
                f"ExportOptions.name {self.name!r}: no leading or double underscores (not valid "
                f"in IEC 61131-3 identifiers); e.g. {self.name.strip('_').replace('__', '_') or 'ff'}"
            )
        if self.name is not None and self.name.lower() in _RESERVED_NAMES:
            raise ExportError(
                f"ExportOptions.name {self.name!r} is a C/IEC 61131-3 keyword or a C library "
                f"function; choose another name (e.g. {self.name}_ff)"
            )
        if self.nn_limit_pct is not None and not self.nn_limit_pct > 0:
            raise ExportError("ExportOptions.nn_limit_pct must be positive")


def real_literal(value: float, precision: Precision) -> str:
    """An IEC 61131-3 real literal that reads back exactly as ``value`` in ``precision``.

    Examples
    --------
    >>> real_literal(1e-5, Precision.LREAL), real_literal(0.1, Precision.REAL), real_literal(2.0, Precision.REAL)
    ('1.0E-05', '1.0E-01', '2.0E+00')
    """
    v = float(value)
    if not np.isfinite(v):
        raise ExportError(f"cannot write the non-finite constant {v!r} into PLC code")
    if precision is Precision.REAL:
        s = np.format_float_scientific(np.float32(v), unique=True, exp_digits=2)
    else:
        s = np.format_float_scientific(v, unique=True, exp_digits=2)
    mant, exp = s.split("e")
    if "." not in mant:
        mant += ".0"
    elif mant.endswith("."):
        mant += "0"
    return f"{mant}E{exp}"


_BASE_NAMES = {
    FeedforwardKind.PGNN: "pgnn_ff",
    FeedforwardKind.STANDALONE_NN: "nn_ff",
    FeedforwardKind.BENCHMARK_NN: "benchmark_ff",
    FeedforwardKind.PHYSICAL: "physical_ff",
}


def _clamp(x: np.ndarray, lo: float, hi: float) -> tuple[np.ndarray, np.ndarray]:
    y = np.where(x > hi, hi, np.where(x < lo, lo, x))
    return y, (x > hi) | (x < lo)


def _finite(x: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.abs(x) <= FINITE_MAX


@dataclasses.dataclass(frozen=True, eq=False)
class Block:
    """A feedforward spec as a guarded, stateful block with an engineering-unit interface.

    Build it with :meth:`from_spec`. Attributes (all derived, read-only): ``spec``, ``options``,
    ``base_name`` (``pgnn_ff``), ``fb_name`` (``FB_PGNN_FF``), ``recurrent``, ``inputs`` /
    ``outputs`` (:class:`Port` of the block), ``regressor`` (:class:`Port` of the model inputs in
    engineering units), ``in_min`` / ``in_max`` (admissible range of each regressor entry that
    comes from an input), ``u_min`` / ``u_max`` (the output range: the range of u seen in
    training, ``u_range_source`` says where it comes from), ``nn_limit``, and the model constants in
    engineering units: ``in_offset`` / ``in_scale`` (network input scaling), ``phy_gain``
    (physics layer on ``phi`` in Abel-summed form for recurrent models, plain weights otherwise),
    ``phy_u`` and ``phy_c`` (``u[k-1]`` coefficient and constant; 0 without a physics layer).
    """

    spec: FeedforwardSpec
    options: ExportOptions
    base_name: str
    fb_name: str
    recurrent: bool
    inputs: tuple[Port, ...]
    outputs: tuple[Port, ...]
    regressor: tuple[Port, ...]
    in_min: np.ndarray
    in_max: np.ndarray
    u_min: float
    u_max: float
    nn_limit: float
    in_offset: np.ndarray
    in_scale: np.ndarray
    phy_gain: np.ndarray | None
    phy_u: float
    phy_c: float
    u_range_source: str = ""

    @classmethod
    def from_spec(cls, spec: FeedforwardSpec, options: ExportOptions | None = None) -> Block:
        """Derive the block of ``spec`` (see the module docstring for its semantics)."""
        options = options or ExportOptions()
        if not isinstance(spec, FeedforwardSpec):
            raise ExportError(f"expected a FeedforwardSpec, got {type(spec).__name__}")
        if not spec.recurrent and spec.input_names != ("v", "F_ref"):
            raise ExportError(
                f"cannot generate a block for inputs {spec.input_names}; "
                "supported are the recurrent regressor and the benchmark (v, F_ref)"
            )
        for layer in spec.layers:
            if not (np.all(np.isfinite(layer.W)) and np.all(np.isfinite(layer.b))):
                raise ExportError("the spec has non-finite weights; re-train or re-export the model")
            if layer.activation not in (Activation.TANH, Activation.RELU, Activation.LINEAR):
                raise ExportError(f"activation {layer.activation} is not supported by the generators")
        base = options.name or _BASE_NAMES[spec.kind]
        outputs = (
            Port("u_ff_pct", "%", 1.0, "feedforward valve opening u_ff (saturated, fed back)"),
            Port("u_phy_pct", "%", 1.0, "physics-layer part u_phy"),
            Port("u_nn_pct", "%", 1.0, "network correction u_nn"),
            Port("status", "1", 1.0, "guard status bits, OR-ed (see STATUS_CODES)", kind="word"),
        )
        if spec.recurrent:
            regressor = (
                Port("pL_ref[k+1]", "bar", 1e5, "load-pressure reference one sample ahead"),
                Port("pL_ref[k]", "bar", 1e5, "load-pressure reference now"),
                Port("pL_ref[k-1]", "bar", 1e5, "load-pressure reference one sample ago"),
                Port("pL_ref[k-2]", "bar", 1e5, "load-pressure reference two samples ago"),
                Port("u[k-1]", "%", 1.0, "previous (saturated) output"),
            )
            inputs = (
                Port(
                    "pL_next_bar",
                    "bar",
                    1e5,
                    "load-pressure reference pL_ref[k+1] = F_ref[k+1] / A_bar, one sample ahead",
                ),
                Port("u0_pct", "%", 1.0, "output assumed before the first call / at reset"),
                Port("reset", "1", 1.0, "TRUE: restart the history at pL_next_bar and u0_pct", kind="bool"),
            )
            lo, hi = options.pL_range_bar or DEFAULT_RANGES["pL_range_bar"]
            in_min, in_max = np.array([lo]), np.array([hi])
        else:
            regressor = (
                Port("v_mm_s", "mm/s", 1e-3, "piston velocity"),
                Port("F_ref_kN", "kN", 1e3, "force set-point"),
            )
            inputs = regressor
            v_rng = options.v_range_mm_s or DEFAULT_RANGES["v_range_mm_s"]
            F_rng = options.F_range_kN or DEFAULT_RANGES["F_range_kN"]
            in_min = np.array([v_rng[0], F_rng[0]])
            in_max = np.array([v_rng[1], F_rng[1]])
        factor = np.array([p.si_factor for p in regressor])
        in_offset = np.asarray(spec.input_offset, dtype=float) / factor
        in_scale = np.asarray(spec.input_scale, dtype=float) / factor
        phy_gain: np.ndarray | None = None
        phy_u = phy_c = 0.0
        if spec.theta_phy is not None:
            th = np.asarray(spec.theta_phy, dtype=float)
            w = th[:-1] * factor  # per engineering unit
            phy_c = float(th[-1])
            if spec.recurrent:
                # Abel summation: sum_i a_i p_i = S_0 p_0 + sum_{j>=1} S_j (p_j - p_{j-1}),
                # S_j = sum_{i>=j} a_i; differences of nearby REAL values are exact.
                a = w[:4]
                phy_gain = np.array([a[0:].sum(), a[1:].sum(), a[2:].sum(), a[3:].sum()])
                phy_u = float(w[4])
            else:
                phy_gain = w
        nn_limit = options.nn_limit_pct if options.nn_limit_pct is not None else spec.u_max - spec.u_min
        if options.u_range_pct is not None:
            (u_lo, u_hi), u_src = options.u_range_pct, "ExportOptions.u_range_pct or the certificate's box"
        else:
            (u_lo, u_hi), u_src = spec.training_range()
        u_lo, u_hi = max(float(u_lo), float(spec.u_min)), min(float(u_hi), float(spec.u_max))
        if not u_lo < u_hi:
            raise ExportError(
                f"the output range [{u_lo:g}, {u_hi:g}] % ({u_src}) is empty within the spec's saturation "
                f"[{spec.u_min:g}, {spec.u_max:g}] %; give ExportOptions(u_range_pct=(LO, HI))"
            )
        # the spec the block implements: its guarded CasADi Functions clamp to the same range
        spec = dataclasses.replace(spec, u_range=(u_lo, u_hi))
        arrays = {"in_min": in_min, "in_max": in_max, "in_offset": in_offset, "in_scale": in_scale}
        for a in arrays.values():
            a.setflags(write=False)
        if phy_gain is not None:
            phy_gain.setflags(write=False)
        return cls(
            spec=spec,
            options=options,
            base_name=base,
            fb_name=f"FB_{base.upper()}",
            recurrent=spec.recurrent,
            inputs=inputs,
            outputs=outputs,
            regressor=regressor,
            u_min=u_lo,
            u_max=u_hi,
            u_range_source=u_src,
            nn_limit=float(nn_limit),
            phy_gain=phy_gain,
            phy_u=phy_u,
            phy_c=phy_c,
            **arrays,
        )

    # ------------------------------------------------------------- properties
    @property
    def has_nn(self) -> bool:
        """True when the model has a network part."""
        return bool(self.spec.layers)

    @property
    def has_physics(self) -> bool:
        """True when the model has a physics layer."""
        return self.phy_gain is not None

    @property
    def n_regressor(self) -> int:
        """Number of model inputs."""
        return len(self.regressor)

    @property
    def n_external(self) -> int:
        """Number of guarded real inputs (1 for recurrent blocks, 2 for the benchmark NN)."""
        return int(self.in_min.size)

    @staticmethod
    def iec_type(port: Port, precision: Precision) -> str:
        """IEC 61131-3 type of ``port`` in the generated code (``LREAL``/``REAL``, ``BOOL``, ``WORD``)."""
        return {"real": precision.st_type, "bool": "BOOL", "word": "WORD"}[port.kind]

    def zero_state_value(self) -> np.ndarray:
        """Placeholder of an invalid input while the output is held: 0 clamped into its range."""
        return np.clip(np.zeros(self.n_external), self.in_min, self.in_max)

    @property
    def u_start(self) -> float:
        """Output assumed before the first call when no valid ``u0_pct`` is given: 0 clamped into
        ``[u_min, u_max]``."""
        return float(min(max(0.0, self.u_min), self.u_max))

    # ------------------------------------------------------------- the Python model
    def model_parts(self, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(u_ff, u_phy, u_nn)`` of the unguarded model on regressor rows in engineering units."""
        factor = np.array([p.si_factor for p in self.regressor])
        return self.spec.evaluate_parts(np.atleast_2d(phi) * factor)

    def reference_run(
        self, inputs: Mapping[str, np.ndarray], *, state: Mapping[str, np.ndarray] | None = None
    ) -> dict[str, np.ndarray]:
        """Run ``n_lanes`` independent instances of the block over ``n_steps`` calls (float64).

        Parameters
        ----------
        inputs
            Block input name -> array of shape ``(n_lanes, n_steps)``.
        state
            Optional start state (``hist`` (n_lanes, 3), ``u_prev``, ``initialised``), e.g. to
            evaluate arbitrary regressors in one step or to start from a corrupted state.

        Returns
        -------
        dict
            Output name -> ``(n_lanes, n_steps)``; also ``u_pre`` (output before saturation),
            ``phi`` (the regressor used, ``(n_lanes, n_steps, n_regressor)``) and the final state
            under ``state``.
        """
        first = np.asarray(next(iter(inputs.values())))
        L, N = first.shape
        st = self.initial_state(L) if state is None else {k: np.array(v, copy=True) for k, v in state.items()}
        out = {p.name: np.zeros((L, N), dtype=int if p.kind == "word" else float) for p in self.outputs}
        out["u_pre"] = np.zeros((L, N))
        out["phi"] = np.zeros((L, N, self.n_regressor))
        for k in range(N):
            res = self._step(st, {n: np.asarray(v)[:, k] for n, v in inputs.items()})
            for name, val in res.items():
                out[name][:, k] = val
        out["state"] = st
        return out

    def initial_state(self, n_lanes: int) -> dict[str, np.ndarray]:
        """State of ``n_lanes`` fresh (not yet initialised) instances."""
        return {
            "hist": np.zeros((n_lanes, 3)),
            "u_prev": np.full(n_lanes, self.u_start),
            "initialised": np.zeros(n_lanes, dtype=bool),
        }

    def _step(self, st: dict[str, np.ndarray], x: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        L = st["u_prev"].shape[0]
        status = np.zeros(L, dtype=int)
        u_lo, u_hi = self.u_min, self.u_max
        with np.errstate(invalid="ignore"):
            u_ok = (st["u_prev"] >= u_lo) & (st["u_prev"] <= u_hi)
        if self.recurrent:
            pn = np.asarray(x["pL_next_bar"], dtype=float)
            u0 = np.asarray(x["u0_pct"], dtype=float)
            init = np.asarray(x["reset"], dtype=bool) | ~st["initialised"]
            p0 = _clamp(np.where(_finite(pn), pn, 0.0), self.in_min[0], self.in_max[0])[0]
            u0c = _clamp(np.where(_finite(u0), u0, 0.0), u_lo, u_hi)[0]
            with np.errstate(invalid="ignore"):
                h_ok = np.all((st["hist"] >= self.in_min[0]) & (st["hist"] <= self.in_max[0]), axis=1)
            bad_h = ~init & ~h_ok
            bad_u = ~init & ~u_ok
            status |= np.where(bad_h | bad_u, 16, 0)
            st["hist"] = np.where((init | bad_h)[:, None], p0[:, None], st["hist"])
            st["u_prev"] = np.where(init | bad_u, u0c, st["u_prev"])
            st["initialised"] = st["initialised"] | init
            ok = _finite(pn)
            p, clamped = _clamp(np.where(ok, pn, st["hist"][:, 0]), self.in_min[0], self.in_max[0])
            status |= np.where(ok & clamped, 1, 0) | np.where(ok, 0, 8)
            phi = np.column_stack([p, st["hist"], st["u_prev"]])
        else:
            status |= np.where(u_ok, 0, 16)
            st["u_prev"] = np.where(u_ok, st["u_prev"], self.u_start)
            cols, ok = [], np.ones(L, dtype=bool)
            any_clamped = np.zeros(L, dtype=bool)
            for i, port in enumerate(self.inputs):
                xi = np.asarray(x[port.name], dtype=float)
                oki = _finite(xi)
                xc, clamped = _clamp(np.where(oki, xi, 0.0), self.in_min[i], self.in_max[i])
                any_clamped |= oki & clamped
                ok &= oki
                cols.append(xc)
            status |= np.where(any_clamped, 1, 0) | np.where(ok, 0, 8)
            phi = np.column_stack(cols)
        _, u_phy, u_nn = self.model_parts(phi)
        with np.errstate(invalid="ignore"):
            u_pre = u_phy + u_nn
            model_ok = _finite(u_pre) & (np.abs(u_nn) <= self.nn_limit) if self.has_nn else _finite(u_pre)
        rejected = ok & ~model_ok
        status |= np.where(rejected, 4, 0)
        u_sat, sat = _clamp(u_pre, u_lo, u_hi)
        use = ok & model_ok
        status |= np.where(use & sat, 2, 0)
        u_ff = np.where(use, u_sat, st["u_prev"])
        u_phy = np.where(ok & _finite(u_phy), u_phy, 0.0)
        u_nn = np.where(ok & _finite(u_nn), u_nn, 0.0)
        if self.recurrent:
            st["hist"] = np.column_stack([p, st["hist"][:, 0], st["hist"][:, 1]])
        st["u_prev"] = u_ff
        return {"u_ff_pct": u_ff, "u_phy_pct": u_phy, "u_nn_pct": u_nn, "status": status, "u_pre": u_pre, "phi": phi}
