"""Fixed-step simulation composed with ``mapaccum`` (the idiom of CasADi's ``sysid.py``).

Each output sample (``1/fs``) holds the inputs constant and takes ``substeps`` steps of the chosen
:class:`Integrator` (classical RK4 by default; ETDRK4 for the stiff pressures at the stroke ends), or,
with the default :class:`ErrorControl`, one step of an embedded pair where its error estimate allows;
the sample step is repeated with ``mapaccum`` over the whole horizon. Closed-loop
simulation puts a controller (a CasADi Function) in the loop at a multiple of the sample period.
With ``jit=True`` the horizon Function is compiled to machine code with the system C compiler
(once per C source, into the on-disk cache of :func:`~pgnn_casadi.sim.cached_library`), which
pays for long or repeated runs.

Examples
--------
>>> import numpy as np
>>> from pgnn_casadi.plant import paper_parameters
>>> from pgnn_casadi.plant import FreeCylinder
>>> sim = Simulator(FreeCylinder(paper_parameters()))
>>> tr = sim.run(np.tile([14.0, 0.0], (200, 1)))
>>> round(float(tr["v_mm_s"][-1]), 1) > 0
True
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math
import numbers
import os
import threading
from collections.abc import Mapping, Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ..files import SAME_NUMBERS_CFLAGS, prelude_header, private_temp_dir
from ..plant import Configuration
from ._compile import cached_library
from ._instruments import InstrumentChain
from ._integrators import EmbeddedPair, Integrator, embedded_step, one_step, rk4_step
from ._logs import Trajectory

__all__ = [
    "STATE_SCALES",
    "Controller",
    "EmbeddedPair",
    "ErrorControl",
    "Integrator",
    "SimulationSettings",
    "Simulator",
    "evaluate",
    "jit_options",
    "rk4_step",
    "state_scale",
]


def jit_options() -> dict:
    """CasADi options that compile a Function with the system C compiler (``-O2 -fno-math-errno``).

    ``-fno-math-errno`` lets the compiler use the square-root instruction without the library call
    that would set ``errno`` for a negative argument (nothing reads ``errno``; on the development
    machine a 5 s closed loop of the rig gave the same force trace bit for bit, 4-6 % faster).
    ``-fno-semantic-interposition`` (:data:`pgnn_casadi.files.SAME_NUMBERS_CFLAGS`) lets gcc call
    (and inline) the generated helper functions (``casadi_copy``, ``casadi_sign``, ``casadi_fabs``,
    ...) directly instead of through the shared library's PLT, which ``-fPIC`` code otherwise must,
    for every operation: the same numbers bit for bit, 0.61 of the run time on the realistic rig's
    closed loop (0.56 on the ideal preset).
    The toolkit's C prelude (:data:`pgnn_casadi.files.MINMAX_PRELUDE`) is force-included:
    ``fmax``/``fmin`` inline with the library's semantics, the same numbers bit for bit, a
    further 12 % less run time. CasADi's
    temporaries (``jit_tmp*.c``, ``tmp_casadi_compiler_shell*``) go to a directory of this
    process under the system temp directory (:func:`pgnn_casadi.files.private_temp_dir`), never into
    the working directory.
    """
    return {
        "jit": True,
        "compiler": "shell",
        "jit_options": {
            "flags": ["-O2", "-fno-math-errno", *SAME_NUMBERS_CFLAGS, "-include", str(prelude_header())],
            "verbose": False,
            "directory": f"{private_temp_dir()}{os.sep}",
        },
        "jit_cleanup": True,
    }


def _compiled(fn: ca.Function) -> ca.Function:
    """``fn`` compiled with the flags of :func:`jit_options`, through the on-disk library cache.

    What ``jit=True`` does: the same C source and flags as CasADi's own JIT would compile (the
    force-included prelude at the top of the source), so the same numbers bit for bit
    (``tests/test_cprelude.py``), but compiled once per source into
    :func:`~pgnn_casadi.sim.cache_dir` (:func:`~pgnn_casadi.sim.cached_library`) instead of again
    for every Function and every process.

    Raises
    ------
    ConfigurationError
        If no C compiler is found or compilation fails.
    """
    flags = list(jit_options()["jit_options"]["flags"])
    prelude = ""
    if "-include" in flags:
        i = flags.index("-include")
        prelude = Path(flags[i + 1]).read_text(encoding="utf-8")
        del flags[i : i + 2]
    return cached_library(fn, [*flags, "-fPIC", "-shared"], prelude=prelude, fix="give SimulationSettings(jit=False)")


#: States whose own decay :attr:`Integrator.ETDRK4` integrates exactly (see :attr:`Simulator.substep`).
PRESSURE_STATES = ("pA", "pB", "pA2", "pB2", "p_S")


class _Bound:
    """A Function's buffer in this thread, bound once to input and output arrays of its shapes."""

    __slots__ = ("buffer", "fn", "inputs", "nbytes", "outputs", "shapes", "trigger")

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn  # held, so that its id is not reused while it is cached
        self.shapes = tuple(fn.size_in(i) for i in range(fn.n_in()))
        # column-major: an (r, c) matrix is the C-ordered (c, r) array of its transpose
        self.inputs = tuple(np.zeros((c, r)) for r, c in self.shapes)
        self.outputs = tuple(np.zeros(fn.size_out(i)[::-1]) for i in range(fn.n_out()))
        self.buffer, self.trigger = fn.buffer()
        # the buffer owns the Function's work vectors: a long closed loop's are tens of MiB
        self.nbytes = 8 * (fn.sz_w() + fn.sz_iw()) + sum(a.nbytes for a in (*self.inputs, *self.outputs))
        for i, a in enumerate(self.inputs):
            self.buffer.set_arg(i, memoryview(a))
        for i, o in enumerate(self.outputs):
            self.buffer.set_res(i, memoryview(o))


_LOCAL = threading.local()
#: Functions whose buffers a thread keeps bound (least recently used dropped first) ...
_BOUND_PER_THREAD = 64
#: ... and the memory they may hold together per thread (work vectors and bound arrays); a buffer
#: larger than this is used for its call only, as a new buffer every call.
_BOUND_BYTES_PER_THREAD = 256 * 2**20


class _Sparse:
    """Marks a Function with a sparse input or output (evaluated by the plain call)."""

    __slots__ = ("fn", "nbytes")

    def __init__(self, fn: ca.Function) -> None:
        self.fn = fn
        self.nbytes = 0


def _bound(fn: ca.Function) -> _Bound | None:
    """This thread's bound buffer of ``fn``, or ``None`` when an input or output is sparse."""
    cache = getattr(_LOCAL, "cache", None)
    if cache is None:
        cache = _LOCAL.cache = collections.OrderedDict()
        _LOCAL.nbytes = 0
    key = id(fn)
    hit = cache.get(key)
    if hit is not None:  # the cache holds its Functions, so an id in it is still that Function's
        cache.move_to_end(key)
        return hit if isinstance(hit, _Bound) else None
    dense = all(fn.sparsity_in(i).is_dense() for i in range(fn.n_in())) and all(
        fn.sparsity_out(i).is_dense() for i in range(fn.n_out())
    )
    hit = _Bound(fn) if dense else _Sparse(fn)
    if hit.nbytes > _BOUND_BYTES_PER_THREAD:
        return hit  # too large to keep: this call only
    cache[key] = hit
    _LOCAL.nbytes += hit.nbytes
    while len(cache) > _BOUND_PER_THREAD or _LOCAL.nbytes > _BOUND_BYTES_PER_THREAD:
        _LOCAL.nbytes -= cache.popitem(last=False)[1].nbytes
    return hit if dense else None


def evaluate(fn: ca.Function, *args: object) -> tuple[np.ndarray, ...]:
    """Call ``fn`` on NumPy arrays through its buffer; the outputs as 2-D float arrays.

    A plain call ``fn(*args)`` converts every input to a ``DM`` and every output back, element by
    element through Python objects; for a closed loop over a long horizon that costs as much as the
    simulation itself (measured: 66 ms against 36 ms for 20 s of the realistic rig). Here each dense
    input whose size matches the Function's is copied into memory bound to the Function's buffer
    (CasADi's column-major layout), and the outputs are copied out of it; the numbers are those of
    the plain call, bit for bit. Each thread binds its own buffer once per Function and keeps it
    (a new buffer and the checks of the shapes cost about 25 us per call, more than a short
    simulation, and hold the interpreter lock; and the buffer owns the Function's work vectors,
    which a new one allocates afresh: 67 MiB and 17 000 page faults, 20 % of the time, for 60 s of
    the realistic rig's closed loop), so threads may evaluate the same Function at once. A thread
    keeps at most 64 buffers and 256 MiB; a larger one serves its call only.
    An input with the rows of the Function's and a divisor of its columns is repeated horizontally
    (as a mapped Function repeats one instance's input); any other shape, or a sparse input or
    output, falls back to the plain call (which broadcasts or refuses it).

    Examples
    --------
    >>> import casadi as ca
    >>> x = ca.SX.sym("x", 2, 3)
    >>> f = ca.Function("f", [x], [2 * x, ca.sum1(x)])
    >>> y, s = evaluate(f, np.arange(6.0).reshape(2, 3))
    >>> y.tolist(), s.tolist()
    ([[0.0, 2.0, 4.0], [6.0, 8.0, 10.0]], [[3.0, 5.0, 7.0]])
    """
    if len(args) != fn.n_in():
        raise ConfigurationError(f"{fn.name()} takes {fn.n_in()} inputs ({', '.join(fn.name_in())}), got {len(args)}")
    bound = _bound(fn)
    if bound is None:
        return tuple(np.array(o, dtype=float) for o in fn(*args))
    staged = []
    for (r, c), a in zip(bound.shapes, args, strict=True):
        arr = np.asarray(a, dtype=float)
        if arr.ndim <= 1 and arr.size == r * c and min(r, c) == 1:
            arr = arr.reshape(r, c)
        elif arr.ndim <= 1 and arr.size == r:
            arr = arr.reshape(r, 1)
        if arr.ndim != 2 or arr.shape[0] != r or c % max(arr.shape[1], 1):
            return tuple(np.array(o, dtype=float) for o in fn(*args))
        staged.append(arr)
    for dst, arr in zip(bound.inputs, staged, strict=True):
        if arr.shape[1] == dst.shape[0]:
            np.copyto(dst, arr.T)
        else:  # one instance's columns, repeated as a map repeats them
            np.copyto(dst, np.tile(arr, (1, dst.shape[0] // arr.shape[1])).T)
    bound.trigger()
    if bound.buffer.ret() != 0:
        raise FloatingPointError(f"{fn.name()} failed to evaluate (return code {bound.buffer.ret()})")
    return tuple(o.T.copy(order="K") for o in bound.outputs)


#: How many steps a rejected step of :attr:`ErrorControl.refine` is split into.
REFINE_FACTOR = 8

#: Nominal magnitude of each kind of state (SI) that :class:`ErrorControl` measures a local error
#: in; a state is matched by its name without the trailing "2" of cylinder 2.
STATE_SCALES: Mapping[str, float] = {
    "x": 0.1,  # m
    "v": 0.1,  # m/s
    "xb": 0.1,
    "vb": 0.1,
    "pA": 1e6,  # Pa
    "pB": 1e6,
    "p_S": 1e6,
    "I_v": 1e-3,  # m (integral of a velocity error)
    "F_lag": 1e3,  # N
    "u_spool": 10.0,  # %
    "du_spool": 1e4,  # %/s
}


def state_scale(name: str) -> float:
    """The :data:`STATE_SCALES` entry of state ``name`` (cylinder 2's ``pA2`` is ``pA``'s).

    >>> state_scale("pA2"), state_scale("du_spool")
    (1000000.0, 10000.0)
    """
    key = name if name in STATE_SCALES else name.rstrip("2")
    if key not in STATE_SCALES:
        raise ConfigurationError(
            f"no error scale for state {name!r}: ErrorControl needs one (add it to sim.STATE_SCALES)"
        )
    return float(STATE_SCALES[key])


@dataclasses.dataclass(frozen=True)
class ErrorControl:
    """Take each output sample in one step of an embedded pair where its error estimate allows it.

    Every output sample first takes ``ceil(dt / max_step)`` equal steps of ``pair`` over the whole
    sample (one step of 1 ms at 1 kHz). They are accepted when the pair's estimate of the local
    error is within ``tolerance`` times the state's nominal magnitude (:data:`STATE_SCALES`) for
    every state and step; otherwise the sample is taken by the fixed sub-steps of the settings'
    integrator, each refined where its own estimate rejects it (``refine``; with ``refine=0``
    exactly the fixed sub-steps of a run without error control). The choice is made per sample inside the CasADi
    graph (a conditional: the fine sub-steps run only where the coarse step is rejected), so it is
    deterministic and the results do not depend on the machine. It is the default of
    :class:`SimulationSettings`.

    Attributes
    ----------
    pair
        The embedded Runge-Kutta pair (:class:`EmbeddedPair`).
    tolerance
        Largest accepted local error, relative to each state's nominal magnitude.
    max_step
        Largest coarse step (s).
    refine
        Levels of refinement below the fixed sub-steps (default 3). ``0``: a rejected sample takes
        the fixed sub-steps of ``integrator`` (every one unchecked). ``L > 0``: each of those
        sub-steps is itself first tried as one step of ``pair`` and kept where its estimate
        allows, else split into ``REFINE_FACTOR`` (8) steps, checked the same way down to ``L``
        levels; the last level takes ``integrator`` steps unchecked (``h / 8**L``: 0.24 us for the
        default 0.125 ms and 3 levels).

    Notes
    -----
    Where the model is smooth over a sample (sliding, steady pressures) one coarse step is as
    accurate as the fine ones; at a break-away, a stick-band crossing, a valve step or a stroke end
    the estimate is large and the fine sub-steps take over. A step that is accepted and yet wrong
    is possible where the estimate is small by chance; the measured accuracy is in the simulation
    guide. The identification does not use it: its predictions and sensitivities go through the
    fixed sub-steps (``Simulator.step``), which are smooth in the parameters.

    Why three levels by default: the fixed 0.125 ms sub-steps under-resolve a break-away from rest
    (the Stribeck branch is unstable, time constant ~33 us), a cavitating chamber and a stroke end
    with an open valve; without refinement (``refine=0``, the default before 2026-12-16) the
    closed_loop benchmark's loop is 13.7 % of v's range off Radau, with two levels 1.5 %, with
    three 0.28 %, at about 1.3-1.4x the run time of ``refine=0`` on the realistic rig and hardly
    more than two levels (simulation guide, "Refinement"). A smooth run costs the same at every
    level: the refinement runs only where the coarse step is rejected.

    Why Merson 4(3) and 1e-5: Merson is fourth order like RK4 with five stages (Dormand-Prince
    needs seven for the same accuracy here; measured 1.1-1.4x slower on the rig), and 1e-5 of
    each state's magnitude (1e-6 m/s, 10 Pa per sample) is far below the sensor noise and the
    0.5 %-of-range accuracy the tests demand (the effect on a closed-loop ISE is measured in the
    simulation guide).

    Examples
    --------
    >>> SimulationSettings(error_control=ErrorControl()).error_control.pair
    <EmbeddedPair.MERSON43: 'merson43'>
    """

    pair: EmbeddedPair = EmbeddedPair.MERSON43
    tolerance: float = 1e-5
    max_step: float = 1e-3
    refine: int = 3

    def __post_init__(self) -> None:
        if not isinstance(self.pair, EmbeddedPair):
            raise ConfigurationError(
                f"pair must be an EmbeddedPair ({', '.join(m.name for m in EmbeddedPair)}), got {self.pair!r}"
            )
        if not (self.tolerance > 0 and math.isfinite(self.tolerance)):
            raise ConfigurationError(f"tolerance must be a positive number, got {self.tolerance!r}")
        if not (self.max_step > 0 and math.isfinite(self.max_step)):
            raise ConfigurationError(f"max_step must be a positive number of seconds, got {self.max_step!r}")
        if isinstance(self.refine, bool) or not isinstance(self.refine, numbers.Integral) or not 0 <= self.refine <= 4:
            raise ConfigurationError(f"refine must be an integer number of levels from 0 to 4, got {self.refine!r}")
        object.__setattr__(self, "refine", int(self.refine))  # numpy integers too


@dataclasses.dataclass(frozen=True)
class SimulationSettings:
    """How finely and how fast to simulate.

    Attributes
    ----------
    fs
        Output (logging) rate in Hz; inputs are held constant over each output sample.
    max_step
        Largest integrator step (s); each output sample takes ``ceil(1 / (fs max_step))`` equal
        steps. The default 0.125 ms resolves the paper's cylinder (hydraulic natural frequency
        about 290 Hz at mid-stroke, Stribeck break-away) to 0.2 % of each channel's range on a
        valve step from rest, with RK4 and with ETDRK4 alike; 0.25 ms is about twice as fast with
        roughly 1 % error there.
    jit
        Compile the horizon Function to machine code (runs ~10x faster; the first compilation of a
        horizon takes seconds, later ones, in any process, load it from the cache of
        :func:`~pgnn_casadi.sim.cached_library`).
    integrator
        The one-step method (:class:`Integrator`): classical RK4 (the default); ``ETDRK4``,
        RK4 on the mechanics with the pressures' own decay integrated exactly, is as accurate and
        stays stable at the stroke ends, where a chamber of a few cm³ behind an open valve edge
        makes RK4 at 0.125 ms unstable (1.6x the SX operations of RK4 per step, measured 4-10 %
        more JIT run time). The Rosenbrock methods are for configurations without friction.
    error_control
        The default :class:`ErrorControl` first tries one step of an embedded pair (Merson 4(3))
        over each sample and keeps it where its error estimate is within the tolerance, else the
        sample takes the fixed sub-steps of ``integrator``: 2-4x faster where the motion is smooth,
        the fixed sub-steps' accuracy at break-away, valve steps and stroke ends. ``None``: every
        sample takes the fixed sub-steps.
    """

    fs: float = 1000.0
    max_step: float = 1.25e-4
    jit: bool = False
    integrator: Integrator = Integrator.RK4
    error_control: ErrorControl | None = ErrorControl()

    def __post_init__(self) -> None:
        if not isinstance(self.integrator, Integrator):
            raise ConfigurationError(
                f"integrator must be an Integrator ({', '.join(m.name for m in Integrator)}), got {self.integrator!r}"
            )
        if not self.fs > 0:
            raise ConfigurationError(f"sampling rate fs must be positive, got {self.fs!r} Hz")
        if not self.max_step > 0:
            raise ConfigurationError(f"max_step must be positive, got {self.max_step!r} s")
        if self.error_control is not None and not isinstance(self.error_control, ErrorControl):
            raise ConfigurationError(f"error_control must be an ErrorControl or None, got {self.error_control!r}")

    @property
    def substeps(self) -> int:
        """Integrator steps per output sample."""
        return max(1, math.ceil(1.0 / (self.fs * self.max_step) - 1e-9))

    @property
    def dt(self) -> float:
        """Output sample period (s)."""
        return 1.0 / self.fs


@dataclasses.dataclass(frozen=True, eq=False)
class Controller:
    """A discrete controller in the loop.

    Attributes
    ----------
    function
        CasADi Function ``(y, r, c) -> (u, c_next[, log])``: measured outputs, reference, controller
        state -> plant commands, next state and (optionally) extra signals to log.
    measured
        Output channel names (of the configuration) fed to ``y``, sampled at the control instant.
    commands
        Plant input names driven by ``u`` (the remaining inputs come from the exogenous signals).
    period
        Control period in output samples (4 for 4 ms at 1 kHz).
    c0
        Initial controller state.
    log_names
        SI channel names of the ``log`` output (e.g. ``("u_ff", "u_fb")``), logged per sample.
    """

    function: ca.Function
    measured: tuple[str, ...]
    commands: tuple[str, ...]
    period: int
    c0: np.ndarray
    log_names: tuple[str, ...] = ()


class Simulator:
    """Simulate a :class:`~pgnn_casadi.plant.Configuration` open- or closed-loop.

    Parameters
    ----------
    config
        The plant configuration.
    settings
        Rate, integrator, its sub-steps and JIT; see :class:`SimulationSettings`.
    """

    def __init__(self, config: Configuration, settings: SimulationSettings | None = None) -> None:
        self.config = config
        self.settings = settings if settings is not None else SimulationSettings()

    # ------------------------------------------------------------- functions
    @property
    def _exponential_states(self) -> tuple[int, ...]:
        """States whose own decay :attr:`Integrator.ETDRK4` integrates exactly: the pressures."""
        names = self.config.state_names
        return tuple(i for i, k in enumerate(names) if k in PRESSURE_STATES)

    @functools.cached_property
    def step(self) -> ca.Function:
        """``sample_step(x, w, p) -> x_next``: one output sample of ``substeps`` integrator steps (SX)."""
        cfg = self.config
        x = ca.SX.sym("x", cfg.nx)
        w = ca.SX.sym("w", cfg.nw)
        p = ca.SX.sym("p", cfg.rhs.size1_in(2))
        h = self.settings.dt / self.settings.substeps
        method = self.settings.integrator
        xk = x
        for _ in range(int(self.settings.substeps)):
            xk = one_step(method, cfg.rhs, xk, w, p, h, exponential=self._exponential_states)
        xk = ca.cse(xk)  # hoist what depends only on (w, p) out of the sub-steps
        return ca.Function("sample_step", [x, w, p], [xk], ["x", "w", "p"], ["x_next"])

    @functools.cached_property
    def rk4(self) -> ca.Function:
        """``rk4(x, w, p) -> x_next``: one RK4 sub-step (SX)."""
        cfg = self.config
        x = ca.SX.sym("x", cfg.nx)
        w = ca.SX.sym("w", cfg.nw)
        p = ca.SX.sym("p", cfg.rhs.size1_in(2))
        h = self.settings.dt / self.settings.substeps
        # common subexpressions of the four stages merged (the same operations in the same order:
        # bit-identical results, about 10 % fewer operations)
        step = ca.cse(ca.Function("rk4", [x, w, p], [rk4_step(cfg.rhs, x, w, p, h)]).expand()(x, w, p))
        return ca.Function("rk4", [x, w, p], [step], ["x", "w", "p"], ["x_next"])

    @functools.cached_property
    def substep(self) -> ca.Function:
        """``substep(x, w, p) -> x_next``: one step of the settings' integrator (SX).

        :attr:`rk4` for RK4; for the other methods their step (with the exact Jacobian where they
        use one), its common subexpressions merged.
        """
        if self.settings.integrator is Integrator.RK4:
            return self.rk4
        return self._fixed_step(self.settings.dt / self.settings.substeps)

    @functools.cached_property
    def _sample_loop(self) -> ca.Function:
        """Same map as :attr:`step`, as a loop over :attr:`substep` (MX): compact generated code, so
        JIT compilation takes about a second instead of tens of seconds for long sub-step counts."""
        cfg = self.config
        m = int(self.settings.substeps)
        x = ca.MX.sym("x", cfg.nx)
        w = ca.MX.sym("w", cfg.nw)
        p = ca.MX.sym("p", cfg.rhs.size1_in(2))
        ec = self.settings.error_control
        sub = self.substep
        if ec is not None and ec.refine > 0:
            sub = self._refined_substep(ec.refine)
        X = sub.mapaccum("substeps", m)(x, ca.repmat(w, 1, m), ca.repmat(p, 1, m))
        if ec is None:
            return ca.Function("sample_step", [x, w, p], [X[:, m - 1]], ["x", "w", "p"], ["x_next"])
        fine = ca.Function("fine_substeps", [x, w, p], [X[:, m - 1]], ["x", "w", "p"], ["x_next"])
        # the steps of the pair over the sample; the fine sub-steps only where they are rejected
        n = self._coarse_steps
        return self._checked("sample_step", self.settings.dt / n, n, fine)

    @property
    def _coarse_steps(self) -> int:
        """Steps of the error control's pair per output sample (``ceil(dt / max_step)``)."""
        return max(1, math.ceil(self.settings.dt / self.settings.error_control.max_step - 1e-9))

    @functools.lru_cache(maxsize=16)  # noqa: B019 - simulators are few and long-lived
    def _fixed_step(self, h: float) -> ca.Function:
        """``(x, w, p) -> x_next``: one step of the settings' integrator of length ``h`` (SX)."""
        cfg = self.config
        x = ca.SX.sym("x", cfg.nx)
        w = ca.SX.sym("w", cfg.nw)
        p = ca.SX.sym("p", cfg.rhs.size1_in(2))
        step = one_step(self.settings.integrator, cfg.rhs, x, w, p, h, exponential=self._exponential_states)
        inner = ca.Function("fixed", [x, w, p], [step]).expand()
        return ca.Function("fixed_step", [x, w, p], [ca.cse(inner(x, w, p))], ["x", "w", "p"], ["x_next"])

    @functools.lru_cache(maxsize=16)  # noqa: B019
    def _pair_step(self, h: float, n: int = 1) -> ca.Function:
        """``(x, w, p) -> (x_next, error)``: ``n`` steps of the error control's pair of length ``h``
        (SX); ``error`` is the largest local error estimate in units of the tolerance."""
        ec = self.settings.error_control
        cfg = self.config
        x = ca.SX.sym("x", cfg.nx)
        w = ca.SX.sym("w", cfg.nw)
        p = ca.SX.sym("p", cfg.rhs.size1_in(2))
        inv = ca.DM([1.0 / (ec.tolerance * state_scale(k)) for k in cfg.state_names])
        x_next, worst = x, ca.SX(0.0)
        for _ in range(n):
            x_next, err = embedded_step(ec.pair, cfg.rhs, x_next, w, p, h)
            worst = ca.fmax(worst, ca.mmax(ca.fabs(err) * inv))
        # one expression for both outputs: merged apart, they would share no operation
        both = ca.cse(ca.vertcat(x_next, worst))
        return ca.Function("pair_step", [x, w, p], [both[: cfg.nx], both[cfg.nx]], ["x", "w", "p"], ["x_next", "error"])

    def _checked(self, name: str, h: float, n: int, fallback: ca.Function) -> ca.Function:
        """``(x, w, p) -> x_next``: ``n`` pair steps of ``h`` where their estimate allows, else
        ``fallback`` (MX; a conditional, so ``fallback`` runs only where the pair is rejected; the
        branches take the pair's result as an input, so the pair is computed once)."""
        cfg = self.config
        x = ca.MX.sym("x", cfg.nx)
        w = ca.MX.sym("w", cfg.nw)
        p = ca.MX.sym("p", cfg.rhs.size1_in(2))
        x_c = ca.MX.sym("x_pair", cfg.nx)
        keep = ca.Function(f"keep_{name}", [x_c, x, w, p], [x_c])
        redo = ca.Function(f"refine_{name}", [x_c, x, w, p], [fallback(x, w, p)])
        choose = ca.Function.conditional(f"choose_{name}", [redo], keep)  # 0: refine, otherwise keep
        xc, err = self._pair_step(h, n)(x, w, p)
        return ca.Function(name, [x, w, p], [choose(err <= 1.0, xc, x, w, p)], ["x", "w", "p"], ["x_next"])

    def _refined_substep(self, levels: int) -> ca.Function:
        """One fixed sub-step of the sample, tried as a pair step and refined ``levels`` times
        by :data:`REFINE_FACTOR` where rejected (see :attr:`ErrorControl.refine`)."""
        cfg = self.config
        h = self.settings.dt / self.settings.substeps
        k = REFINE_FACTOR
        inner = self._fixed_step(h / k**levels)
        for level in range(levels, 0, -1):
            x = ca.MX.sym("x", cfg.nx)
            w = ca.MX.sym("w", cfg.nw)
            p = ca.MX.sym("p", cfg.rhs.size1_in(2))
            X = inner.mapaccum(f"split_{level}", k)(x, ca.repmat(w, 1, k), ca.repmat(p, 1, k))
            split = ca.Function(f"split_{level}", [x, w, p], [X[:, k - 1]], ["x", "w", "p"], ["x_next"])
            inner = self._checked(f"level_{level}", h / k ** (level - 1), 1, split)
        return inner

    @functools.cached_property
    def coarse_step(self) -> ca.Function:
        """``coarse_step(x, w, p) -> (x_next, error)``: one step of the error control's pair over a
        whole sample (SX); ``error`` is the largest local error estimate in units of the tolerance
        (accepted where ``<= 1``; NaN counts as rejected)."""
        ec = self.settings.error_control
        if ec is None:
            raise ConfigurationError("coarse_step needs SimulationSettings(error_control=ErrorControl(...))")
        n = self._coarse_steps
        step = self._pair_step(self.settings.dt / n, n)
        x, w, p = step.sx_in()
        return ca.Function("coarse_step", [x, w, p], step(x, w, p), ["x", "w", "p"], ["x_next", "error"])

    @functools.lru_cache(maxsize=8)  # noqa: B019 - simulators are few and long-lived
    def horizon(self, n: int) -> ca.Function:
        """``simulate(x0, W, p) -> (X, Y)`` over ``n`` samples (MX, ``mapaccum``).

        ``W`` is ``nw x n`` (inputs per sample); ``X[:, k]`` is the state at sample ``k`` (so
        ``X[:, 0] = x0``) and ``Y[:, k]`` the outputs there; ``x_end`` is the state after the last
        sample.
        """
        cfg = self.config
        x0 = ca.MX.sym("x0", cfg.nx)
        W = ca.MX.sym("W", cfg.nw, n)
        p = ca.MX.sym("p", cfg.rhs.size1_in(2))
        acc = self._sample_loop.mapaccum("steps", n)
        X_after = acc(x0, W, ca.repmat(p, 1, n))
        X = ca.horzcat(x0, X_after[:, : n - 1]) if n > 1 else x0
        Y = cfg.output.map(n)(X, W, ca.repmat(p, 1, n))
        fn = ca.Function("simulate", [x0, W, p], [X, Y, X_after[:, n - 1]], ["x0", "W", "p"], ["X", "Y", "x_end"])
        return _compiled(fn) if self.settings.jit else fn

    # ------------------------------------------------------------- running
    def _inputs(self, inputs: np.ndarray | Mapping[str, np.ndarray], n: int | None) -> np.ndarray:
        cfg = self.config
        if isinstance(inputs, Mapping):
            unknown = [k for k in inputs if k not in cfg.input_names]
            if unknown:
                raise ConfigurationError(
                    f"unknown input(s) {', '.join(unknown)} for the {cfg.kind.value} "
                    f"configuration; inputs: {', '.join(cfg.input_names)}"
                )
            lengths = {np.size(v) for v in inputs.values() if np.ndim(v) > 0}
            if n is None:
                if not lengths:
                    raise ConfigurationError("give the number of samples n for constant inputs")
                n = max(lengths)
            W = np.zeros((n, cfg.nw))
            for k, v in inputs.items():
                W[:, cfg.input_index(k)] = np.broadcast_to(np.asarray(v, dtype=float), (n,))
            return W
        W = np.atleast_2d(np.asarray(inputs, dtype=float))
        if W.shape[1] != cfg.nw:
            raise ConfigurationError(
                f"inputs must have {cfg.nw} columns ({', '.join(cfg.input_names)}), got {W.shape[1]}"
            )
        return W

    def run(
        self,
        inputs: np.ndarray | Mapping[str, np.ndarray],
        *,
        x0: np.ndarray | None = None,
        p: np.ndarray | None = None,
        n: int | None = None,
        t0: float = 0.0,
        metadata: Mapping[str, str] | None = None,
    ) -> Trajectory:
        """Open-loop simulation.

        Parameters
        ----------
        inputs
            ``(n, nw)`` array, or a dict ``input name -> array (n,) or scalar`` (missing inputs 0).
        x0
            Initial state (default: :meth:`Configuration.default_state`).
        p
            Model parameter vector (default: the configuration's parameter set).
        n
            Number of samples when every input in the dict is a scalar.
        t0
            Time of the first sample.
        metadata
            Extra metadata for the trajectory.
        """
        W = self._inputs(inputs, n)
        _, Y = self.run_arrays(W, x0=x0, p=p)
        return self._trajectory(t0 + np.arange(W.shape[0]) * self.settings.dt, Y, metadata)

    def run_arrays(
        self, W: np.ndarray, *, x0: np.ndarray | None = None, p: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Open loop on raw arrays: ``W`` is ``(n, nw)``; returns ``X (n, nx)``, ``Y (n, ny)``."""
        cfg = self.config
        x0 = cfg.default_state() if x0 is None else np.asarray(x0, dtype=float)
        p = cfg.p_nominal() if p is None else np.asarray(p, dtype=float)
        if x0.size != cfg.nx:
            raise ConfigurationError(
                f"initial state must have {cfg.nx} entries ({', '.join(cfg.state_names)}), got {x0.size}"
            )
        n = W.shape[0]
        X, Y, _ = evaluate(self.horizon(n), x0, W.T, p)
        return X.T, Y.T

    def _trajectory(
        self,
        t: np.ndarray,
        Y: np.ndarray,
        metadata: Mapping[str, str] | None,
        extra: Mapping[str, np.ndarray] | None = None,
    ) -> Trajectory:
        cfg = self.config
        channels = {name: Y[:, i] for i, name in enumerate(cfg.output_names)}
        if extra:
            channels.update(extra)
        md = {
            "config": cfg.kind.value,
            "fs_hz": f"{self.settings.fs:g}",
            "params": cfg.params.name or cfg.params.source,
        }
        md.update(metadata or {})
        return Trajectory.from_si(t, channels, md)

    # ------------------------------------------------------------- closed loop
    def _sensors(self, y: ca.MX, noise: ca.MX) -> ca.MX:
        """What the sensors report: ``y + noise``, absolute pressures saturated at 0.

        A pressure transducer cannot read below 0 bar absolute; white noise on a pressure near
        cavitation would otherwise log negative values (which :func:`~pgnn_casadi.sim.read_log`
        refuses). The force channels keep ``F_true + noise`` (their noise is that of the
        unsaturated readings), so ``F - noise`` stays the true force the ISE is computed from;
        the two differ only where a pressure is within a few noise levels of 0 bar.
        """
        names = self.config.output_names
        rows = [y[i] + noise[i] for i in range(len(names))]
        for k in ("pA", "pB", "pA2", "pB2"):
            if k in names:
                i = names.index(k)
                rows[i] = ca.fmax(rows[i], 0.0)
        return ca.vertcat(*rows)

    @functools.lru_cache(maxsize=8)  # noqa: B019
    def closed_loop_horizon(self, controller: Controller, n_periods: int) -> ca.Function:
        """``closed_loop(z0, R, W, p, N) -> (Y, L, U, z_end)`` over ``n_periods`` control periods.

        ``z = [x; c]`` (plant and controller state), ``R`` is ``nr x n_periods`` (reference per
        control period), ``W`` is ``nw x (period * n_periods)`` (exogenous inputs per sample; the
        command rows are ignored), ``N`` is ``ny x (period * n_periods)`` measurement noise added to
        the outputs (what the sensors report: the logged ``Y`` and the controller's measurements at
        the control instants), ``Y`` the outputs per sample, ``L`` the controller's log signals per
        sample and ``U`` the commands per control period.
        """
        cfg = self.config
        fn = controller.function
        m = int(controller.period)
        nr = fn.size1_in(1)
        nc = fn.size1_in(2)
        y_idx = [cfg.output_index(k) for k in controller.measured]
        u_idx = [cfg.input_index(k) for k in controller.commands]
        nl = fn.size1_out(2) if fn.n_out() > 2 else 0

        x = ca.MX.sym("x", cfg.nx)
        c = ca.MX.sym("c", nc)
        r = ca.MX.sym("r", nr)
        Wp = ca.MX.sym("W", cfg.nw, m)
        p = ca.MX.sym("p", cfg.rhs.size1_in(2))
        ny = cfg.output.size1_out(0)
        Np = ca.MX.sym("N", ny, m)
        y_now = self._sensors(cfg.output(x, Wp[:, 0], p), Np[:, 0])
        outs = fn(ca.vertcat(*[y_now[i] for i in y_idx]), r, c)
        u_cmd, c_next = outs[0], outs[1]
        log = outs[2] if nl else ca.MX(0, 1)
        xs, ys = x, []
        for j in range(m):
            wj = Wp[:, j]
            wj = ca.vertcat(*[u_cmd[u_idx.index(i)] if i in u_idx else wj[i] for i in range(cfg.nw)])
            ys.append(self._sensors(cfg.output(xs, wj, p), Np[:, j]))
            xs = self._sample_loop(xs, wj, p)
        period_fn = ca.Function(
            "control_period",
            [ca.vertcat(x, c), r, Wp, p, Np],
            [ca.vertcat(xs, c_next), ca.horzcat(*ys), ca.repmat(log, 1, m), u_cmd],
            ["z", "r", "W", "p", "N"],
            ["z_next", "Y", "L", "U"],
        )
        acc = period_fn.mapaccum("loop", n_periods)
        z0 = ca.MX.sym("z0", cfg.nx + nc)
        R = ca.MX.sym("R", nr, n_periods)
        W = ca.MX.sym("W", cfg.nw, m * n_periods)
        P_ = ca.MX.sym("p", cfg.rhs.size1_in(2))
        N = ca.MX.sym("N", ny, m * n_periods)
        Z, Y, L, U = acc(z0, R, W, ca.repmat(P_, 1, n_periods), N)
        fn = ca.Function(
            "closed_loop", [z0, R, W, P_, N], [Y, L, U, Z[:, -1]], ["z0", "R", "W", "p", "N"], ["Y", "L", "U", "z_end"]
        )
        return _compiled(fn) if self.settings.jit else fn

    @functools.lru_cache(maxsize=8)  # noqa: B019
    def closed_loop_io_horizon(self, controller: Controller, chain: InstrumentChain, n_periods: int) -> ca.Function:
        """The closed loop through the rig's instrumentation: ``(z0, R, W, p, N) -> (Y, Y_true, L, U, z_end)``.

        Like :meth:`closed_loop_horizon`, with ``z = [x; c; a; s]`` holding the actuator chain's state
        ``a`` and the sensor chain's ``s`` (:class:`~pgnn_casadi.sim.InstrumentChain`). Per control
        period: the controller reads the sensors at the control instant, its commands pass the
        actuator chain (DAC, delay, hysteresis) and drive the plant over the period; every sample is
        measured through the sensor chain (``Y``, what the PLC sees) and returned true (``Y_true``).
        ``U`` holds the commands as computed (the PLC's variables), not as applied.
        """
        cfg = self.config
        fn = controller.function
        m = int(controller.period)
        nr, nc = fn.size1_in(1), fn.size1_in(2)
        y_idx = [cfg.output_index(k) for k in controller.measured]
        u_idx = [cfg.input_index(k) for k in controller.commands]
        nl = fn.size1_out(2) if fn.n_out() > 2 else 0
        sensor, actuator = chain.sensor(), chain.actuator()
        na, ns = chain.na, chain.ns
        ny = cfg.output.size1_out(0)
        np_ = cfg.rhs.size1_in(2)

        x = ca.MX.sym("x", cfg.nx)
        c = ca.MX.sym("c", nc)
        a = ca.MX.sym("a", na)
        s = ca.MX.sym("s", ns)
        r = ca.MX.sym("r", nr)
        Wp = ca.MX.sym("W", cfg.nw, m)
        p = ca.MX.sym("p", np_)
        Np = ca.MX.sym("N", ny, m)
        y_ctrl = sensor(cfg.output(x, Wp[:, 0], p), Np[:, 0], s)[0]
        outs = fn(ca.vertcat(*[y_ctrl[i] for i in y_idx]), r, c)
        u_cmd, c_next = outs[0], outs[1]
        log = outs[2] if nl else ca.MX(0, 1)
        u_valve, a_next = actuator(u_cmd, a)
        xs, ss, ym, yt = x, s, [], []
        for j in range(m):
            wj = Wp[:, j]
            wj = ca.vertcat(*[u_valve[u_idx.index(i)] if i in u_idx else wj[i] for i in range(cfg.nw)])
            y_true = cfg.output(xs, wj, p)
            y_meas, ss = sensor(y_true, Np[:, j], ss)
            ym.append(y_meas)
            yt.append(y_true)
            xs = self._sample_loop(xs, wj, p)
        period_fn = ca.Function(
            "control_period_io",
            [ca.vertcat(x, c, a, s), r, Wp, p, Np],
            [ca.vertcat(xs, c_next, a_next, ss), ca.horzcat(*ym), ca.horzcat(*yt), ca.repmat(log, 1, m), u_cmd],
            ["z", "r", "W", "p", "N"],
            ["z_next", "Y", "Y_true", "L", "U"],
        )
        acc = period_fn.mapaccum("loop", n_periods)
        z0 = ca.MX.sym("z0", cfg.nx + nc + na + ns)
        R = ca.MX.sym("R", nr, n_periods)
        W = ca.MX.sym("W", cfg.nw, m * n_periods)
        P_ = ca.MX.sym("p", np_)
        N = ca.MX.sym("N", ny, m * n_periods)
        Z, Y, Yt, L, U = acc(z0, R, W, ca.repmat(P_, 1, n_periods), N)
        fn = ca.Function(
            "closed_loop_io",
            [z0, R, W, P_, N],
            [Y, Yt, L, U, Z[:, -1]],
            ["z0", "R", "W", "p", "N"],
            ["Y", "Y_true", "L", "U", "z_end"],
        )
        return _compiled(fn) if self.settings.jit else fn

    def run_closed_loop(
        self,
        controller: Controller,
        reference: np.ndarray,
        *,
        exogenous: Mapping[str, np.ndarray] | None = None,
        x0: np.ndarray | None = None,
        p: np.ndarray | None = None,
        t0: float = 0.0,
        metadata: Mapping[str, str] | None = None,
        reference_channels: Mapping[str, np.ndarray] | None = None,
        measurement_noise: Mapping[str, np.ndarray] | None = None,
    ) -> Trajectory:
        """Closed-loop simulation with ``controller`` acting every ``controller.period`` samples.

        Parameters
        ----------
        controller
            The controller (see :class:`Controller`).
        reference
            ``(n_periods, nr)`` reference vector per control period.
        exogenous
            Input name -> array per output sample (length ``period * n_periods``) or scalar.
        x0, p
            Initial plant state and model parameters (defaults as in :meth:`run`).
        reference_channels
            SI channels to add to the trajectory (e.g. ``{"F_ref": ...}`` per sample).
        measurement_noise
            Output channel -> noise per sample (SI), added to what the sensors report: the logged
            channel and, at the control instants, the controller's measurement. Give derived
            channels consistently (e.g. noise of ``F`` from the noise of ``pA`` and ``pB``).
        """
        cfg = self.config
        R = np.atleast_2d(np.asarray(reference, dtype=float))
        if R.shape[0] == 1 and controller.function.size1_in(1) != 1:
            R = R.reshape(1, -1)
        n_periods = R.shape[0]
        m = int(controller.period)
        n = n_periods * m
        W = self._inputs(dict(exogenous or {}), n) if exogenous else np.zeros((n, cfg.nw))
        x0 = cfg.default_state() if x0 is None else np.asarray(x0, dtype=float)
        p = cfg.p_nominal() if p is None else np.asarray(p, dtype=float)
        z0 = np.concatenate([x0, np.asarray(controller.c0, dtype=float).ravel()])
        Nz = np.zeros((n, cfg.output.size1_out(0)))
        for k, v in (measurement_noise or {}).items():
            Nz[:, cfg.output_index(k)] = np.broadcast_to(np.asarray(v, dtype=float), (n,))
        Y, L, _, _ = evaluate(self.closed_loop_horizon(controller, n_periods), z0, R.T, W.T, p, Nz.T)
        Y = Y.T
        extra: dict[str, np.ndarray] = {}
        L = L.T
        for i, name in enumerate(controller.log_names):
            extra[name] = L[:, i]
        for k, v in (reference_channels or {}).items():
            extra[k] = np.broadcast_to(np.asarray(v, dtype=float), (n,))
        return self._trajectory(t0 + np.arange(n) * self.settings.dt, Y, metadata, extra)


def _as_tuple(x: Sequence[str]) -> tuple[str, ...]:  # pragma: no cover - small helper
    return tuple(x)
