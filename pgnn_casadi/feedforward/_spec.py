"""A trained feedforward as a frozen, framework-free value, and its pure CasADi SX export.

This module is the hinge between learning and everything after it: the learning stage produces a
:class:`FeedforwardSpec` (it imports this module), closed-loop simulation and code generation
consume it. It depends on CasADi and numpy only.

:class:`FeedforwardSpec` holds everything needed to evaluate a feedforward model with plain
arithmetic: input scaling, the fixed physics layer ``theta_phy`` (PGNN and physical model), the
dense layers of the neural part, output scaling and limits. The learning stage converts its torch
models into this value; closed-loop simulation and PLC code generation only ever see this value
(and the CasADi Functions built from it), never torch.

Evaluation (all models)::

    z     = (x - input_offset) / input_scale                 # x: inputs in SI (Pa, %, m/s, N)
    u_phy = theta_phy . [x, 1]         (0 if theta_phy is None)   # Eq. 49 in physical units
    u_nn  = output_offset + output_scale * MLP(z)   (0 if there are no layers)
    u_ff  = u_phy + u_nn                                      # Eq. 53 mapped back

For the PGNN the physics layer in scaled space (Eq. 52) plus the inverse min-max map is exactly
``theta_phy . [x, 1]`` in physical units, so it is stored that way; ``output_scale`` is the
target's min-max range and ``output_offset`` is 0. For recurrent models (PGNN, standalone NN,
physical model) the inputs are ``pL_ref[k+1], pL_ref[k], pL_ref[k-1], pL_ref[k-2]`` (Pa) and
``u[k-1]`` (%), the model's own previous output.

Examples
--------
>>> import numpy as np
>>> spec = FeedforwardSpec.physical(np.array([1e-5, -1e-5, 0.0, 0.0, 0.5, 1.0]), Ts=0.004)
>>> float(spec.evaluate(np.array([2e6, 1e6, 0.0, 0.0, 10.0])))
16.0
>>> spec.step_function()
Function(ff_step:(pL_ref[4],u_prev)->(u_ff,u_phy,u_nn) SXFunction)
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import os
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .. import __version__
from ..errors import ArtefactError, ExportError

__all__ = [
    "BENCHMARK_INPUTS",
    "FINITE_MAX",
    "RECURRENT_INPUTS",
    "SPEC_FORMAT",
    "Activation",
    "DenseLayer",
    "FeedforwardKind",
    "FeedforwardSpec",
]

#: Format tag of serialised specs; loading refuses anything else.
SPEC_FORMAT = "pgnn-casadi/feedforward/1"

#: Input names of the recurrent feedforwards (regressor of Eq. 50 without the constant).
RECURRENT_INPUTS: tuple[str, ...] = ("pL_ref[k+1]", "pL_ref[k]", "pL_ref[k-1]", "pL_ref[k-2]", "u[k-1]")
#: Input names of the benchmark NN (Sec. 3.1.1): piston speed and desired force.
BENCHMARK_INPUTS: tuple[str, ...] = ("v", "F_ref")


class Activation(enum.Enum):
    """Activation function of a dense layer."""

    TANH = "tanh"
    RELU = "relu"
    LINEAR = "linear"


class FeedforwardKind(enum.Enum):
    """Which of the paper's feedforward models a spec represents."""

    PGNN = "pgnn"
    STANDALONE_NN = "nn"
    BENCHMARK_NN = "benchmark"
    PHYSICAL = "physical"


def _ro(a: np.ndarray | list[float], *, ndim: int) -> np.ndarray:
    arr = np.array(a, dtype=float, copy=True)
    if arr.ndim != ndim:
        raise ExportError(f"expected a {ndim}-d array, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclasses.dataclass(frozen=True, eq=False)
class DenseLayer:
    """``y = act(W z + b)`` with ``W`` of shape ``(n_out, n_in)``."""

    W: np.ndarray
    b: np.ndarray
    activation: Activation

    def __post_init__(self) -> None:
        object.__setattr__(self, "W", _ro(self.W, ndim=2))
        object.__setattr__(self, "b", _ro(self.b, ndim=1))
        if self.b.shape[0] != self.W.shape[0]:
            raise ExportError(f"layer bias has {self.b.size} entries, W has {self.W.shape[0]} rows")
        if not (np.all(np.isfinite(self.W)) and np.all(np.isfinite(self.b))):
            raise ExportError("a layer has non-finite weights (NaN or inf); re-train the model")


def _act_np(a: Activation, x: np.ndarray) -> np.ndarray:
    if a is Activation.TANH:
        return np.tanh(x)
    if a is Activation.RELU:
        return np.maximum(x, 0.0)
    return x


#: Inputs and states with ``|x| > FINITE_MAX`` (and NaN, Inf) are invalid for the guarded Functions.
FINITE_MAX = 1.0e30


def _finite_sx(x: ca.SX) -> ca.SX:
    """1 for ``|x| <= FINITE_MAX``, 0 for NaN, Inf and larger values (the comparison is false for NaN)."""
    return ca.fabs(x) <= FINITE_MAX


def _clamp_sx(x: ca.SX, lo: float, hi: float) -> ca.SX:
    return ca.fmin(ca.fmax(x, lo), hi)


def _act_sx(a: Activation, x: ca.SX) -> ca.SX:
    if a is Activation.TANH:
        return ca.tanh(x)
    if a is Activation.RELU:
        return ca.fmax(x, 0.0)
    return x


@dataclasses.dataclass(frozen=True, eq=False)
class FeedforwardSpec:
    """A feedforward model as plain numbers (see the module docstring for the evaluation).

    Attributes
    ----------
    kind
        :class:`FeedforwardKind`.
    input_names, input_units
        Names (:data:`RECURRENT_INPUTS` or :data:`BENCHMARK_INPUTS`) and SI units of the inputs.
    input_offset, input_scale
        Scaling ``z = (x - offset) / scale`` of the inputs seen by the neural part.
    theta_phy
        Physics layer ``u_phy = theta_phy . [x, 1]`` (length ``n_in + 1``) or ``None``.
    layers
        Dense layers of the neural part (last one linear with one output), empty for none.
    output_offset, output_scale
        ``u_nn = output_offset + output_scale * MLP(z)``.
    Ts
        Sampling period (s) the model was trained at.
    u_min, u_max
        Widest saturation of ``u_ff`` (%); the guarded Functions clamp to :attr:`output_range`.
    metadata
        Free-form strings (training settings, data hash, package version).
    u_range
        Range of ``u`` seen in training (%), when recorded (see :meth:`training_range` for what
        the code generators read from the scaling without it).
    """

    kind: FeedforwardKind
    input_names: tuple[str, ...]
    input_units: tuple[str, ...]
    input_offset: np.ndarray
    input_scale: np.ndarray
    theta_phy: np.ndarray | None
    layers: tuple[DenseLayer, ...]
    output_offset: float
    output_scale: float
    Ts: float
    u_min: float = -100.0
    u_max: float = 100.0
    metadata: dict[str, str] = dataclasses.field(default_factory=dict)
    u_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        n = len(self.input_names)
        object.__setattr__(self, "input_offset", _ro(self.input_offset, ndim=1))
        object.__setattr__(self, "input_scale", _ro(self.input_scale, ndim=1))
        if self.input_offset.size != n or self.input_scale.size != n:
            raise ExportError(f"scaling must have {n} entries (one per input)")
        if np.any(self.input_scale == 0) or not np.all(np.isfinite(self.input_scale)):
            raise ExportError("input_scale entries must be finite and non-zero")
        if len(self.input_units) != n:
            raise ExportError("input_units must name one unit per input")
        if self.theta_phy is not None:
            object.__setattr__(self, "theta_phy", _ro(self.theta_phy, ndim=1))
            if self.theta_phy.size != n + 1:
                raise ExportError(f"theta_phy must have {n + 1} entries (inputs and constant)")
        fan_in = n
        for i, layer in enumerate(self.layers):
            if layer.W.shape[1] != fan_in:
                raise ExportError(f"layer {i} expects {layer.W.shape[1]} inputs, gets {fan_in}")
            fan_in = layer.W.shape[0]
        if self.layers and fan_in != 1:
            raise ExportError(f"the last layer must have one output, has {fan_in}")
        if not self.u_min < self.u_max:
            raise ExportError("u_min must be below u_max")
        if not (math.isfinite(self.Ts) and self.Ts > 0):
            raise ExportError(f"Ts = {self.Ts!r}: the sampling period must be a positive number of seconds")
        finite = [
            np.all(np.isfinite(self.input_offset)),
            math.isfinite(self.output_offset),
            math.isfinite(self.output_scale),
            math.isfinite(self.u_min),
            math.isfinite(self.u_max),
            self.theta_phy is None or np.all(np.isfinite(self.theta_phy)),
        ]
        if not all(finite):
            raise ExportError("scaling, theta_phy or the output range holds NaN or inf; re-train the model")
        if self.u_range is not None:
            lo, hi = (float(v) for v in self.u_range)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ExportError(f"u_range = {self.u_range!r}: give the training range of u as LO < HI, finite")
            object.__setattr__(self, "u_range", (lo, hi))

    # ------------------------------------------------------------- constructors
    @classmethod
    def physical(
        cls, theta_phy: np.ndarray, *, Ts: float, u_min: float = -100.0, u_max: float = 100.0
    ) -> FeedforwardSpec:
        """The physics-only inverse ``u[k] = theta_phy . phi[k]`` (Eq. 49)."""
        return cls(
            kind=FeedforwardKind.PHYSICAL,
            input_names=RECURRENT_INPUTS,
            input_units=("Pa", "Pa", "Pa", "Pa", "%"),
            input_offset=np.zeros(5),
            input_scale=np.ones(5),
            theta_phy=np.asarray(theta_phy, dtype=float),
            layers=(),
            output_offset=0.0,
            output_scale=0.0,
            Ts=Ts,
            u_min=u_min,
            u_max=u_max,
        )

    # ------------------------------------------------------------- properties
    @property
    def n_inputs(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @property
    def recurrent(self) -> bool:
        """True when the last input is the model's own previous output ``u[k-1]``."""
        return self.input_names == RECURRENT_INPUTS

    @property
    def output_range(self) -> tuple[float, float]:
        """What the guarded Functions clamp ``u_ff`` to (%): :attr:`u_range`, the range of u seen
        in training, within ``[u_min, u_max]``; ``(u_min, u_max)`` when no range is recorded.

        Examples
        --------
        >>> spec = FeedforwardSpec.physical(np.zeros(6), Ts=0.004, u_min=0.0, u_max=30.0)
        >>> spec.output_range, dataclasses.replace(spec, u_range=(2.0, 40.0)).output_range
        ((0.0, 30.0), (2.0, 30.0))
        """
        if self.u_range is None:
            return float(self.u_min), float(self.u_max)
        lo, hi = max(self.u_range[0], self.u_min), min(self.u_range[1], self.u_max)
        if not lo < hi:  # a recorded range outside [u_min, u_max]: the saturation wins
            return float(self.u_min), float(self.u_max)
        return float(lo), float(hi)

    def training_range(self) -> tuple[tuple[float, float], str]:
        """The range of ``u`` seen in training (%) and where it comes from.

        :attr:`u_range` when the trainer recorded it; otherwise the model's own scaling, which the
        trainers fit on the training rows: the min-max scaling of ``u[k-1]`` of a recurrent network
        (``[input_offset[4], input_offset[4] + input_scale[4]]``), the mapminmax of the benchmark
        NN's target (``output_offset -+ output_scale``). A physics-only model without a record
        gives ``(u_min, u_max)``. The code generators clamp ``u_ff`` to this range (a spec with
        it as :attr:`u_range` is what they implement).
        """
        if self.u_range is not None:
            return self.u_range, "u_range recorded in the model"
        if self.layers and self.recurrent and self.input_scale[4] > 0:
            lo = float(self.input_offset[4])
            return (lo, lo + float(self.input_scale[4])), "min-max scaling of u[k-1] over the training rows"
        if self.layers and not self.recurrent and self.output_scale != 0:
            c, h = float(self.output_offset), abs(float(self.output_scale))
            return (c - h, c + h), "mapminmax of the target over the training points"
        return (float(self.u_min), float(self.u_max)), "u_min/u_max (no training range recorded)"

    # ------------------------------------------------------------- numpy
    def mlp(self, z: np.ndarray) -> np.ndarray:
        """The neural part on scaled inputs ``z`` (shape ``(n, n_in)`` or ``(n_in,)``)."""
        h = np.atleast_2d(np.asarray(z, dtype=float))
        for layer in self.layers:
            h = _act_np(layer.activation, h @ layer.W.T + layer.b)
        return h[:, 0] if self.layers else np.zeros(h.shape[0])

    def evaluate_parts(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(u_ff, u_phy, u_nn)`` for inputs ``x`` (shape ``(n, n_in)`` or ``(n_in,)``), float64."""
        X = np.atleast_2d(np.asarray(x, dtype=float))
        if X.shape[1] != self.n_inputs:
            raise ExportError(f"expected {self.n_inputs} inputs ({', '.join(self.input_names)})")
        if self.theta_phy is None:
            u_phy = np.zeros(X.shape[0])
        else:
            u_phy = X @ self.theta_phy[:-1] + self.theta_phy[-1]
        if self.layers:
            z = (X - self.input_offset) / self.input_scale
            u_nn = self.output_offset + self.output_scale * self.mlp(z)
        else:
            u_nn = np.zeros(X.shape[0])
        return u_phy + u_nn, u_phy, u_nn

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """``u_ff`` for inputs ``x`` (see :meth:`evaluate_parts`)."""
        u = self.evaluate_parts(x)[0]
        return u[0] if np.ndim(x) == 1 else u

    # ------------------------------------------------------------- CasADi
    def expressions(self, x: ca.SX) -> tuple[ca.SX, ca.SX, ca.SX]:
        """Symbolic ``(u_ff, u_phy, u_nn)`` of an SX input vector ``x``."""
        if self.theta_phy is None:
            u_phy = ca.SX(0.0)
        else:
            u_phy = ca.dot(ca.DM(self.theta_phy[:-1]), x) + float(self.theta_phy[-1])
        if self.layers:
            h = (x - ca.DM(self.input_offset)) / ca.DM(self.input_scale)
            for layer in self.layers:
                h = _act_sx(layer.activation, ca.mtimes(ca.DM(layer.W), h) + ca.DM(layer.b))
            u_nn = self.output_offset + self.output_scale * h[0]
        else:
            u_nn = ca.SX(0.0)
        return u_phy + u_nn, u_phy, u_nn

    def step_function(self) -> ca.Function:
        """The stateless step as a named SX Function: the model itself, unguarded.

        It is what the torch models are compared with (:func:`pgnn_casadi.learn.verify_export`)
        and the building block of the guarded Functions; a NaN input gives NaN outputs and ``u_ff``
        is not clamped. A controller deploys :meth:`guarded_step_function` (recurrent models:
        :meth:`recurrent_step_function`), which cannot pass a NaN on and clamps ``u_ff`` to the
        training range.

        Recurrent models: ``ff_step(pL_ref[4], u_prev) -> (u_ff, u_phy, u_nn)`` with ``pL_ref =
        [pL_ref[k+1], pL_ref[k], pL_ref[k-1], pL_ref[k-2]]`` in Pa and ``u_prev = u[k-1]`` in %.
        Benchmark NN: ``ff_step(v, F_ref) -> (u_ff, u_phy, u_nn)`` in m/s and N.
        """
        if self.recurrent:
            pL = ca.SX.sym("pL_ref", 4)
            u_prev = ca.SX.sym("u_prev")
            outs = self.expressions(ca.vertcat(pL, u_prev))
            return ca.Function("ff_step", [pL, u_prev], list(outs), ["pL_ref", "u_prev"], ["u_ff", "u_phy", "u_nn"])
        ins = [ca.SX.sym(n) for n in self.input_names]
        outs = self.expressions(ca.vertcat(*ins))
        return ca.Function("ff_step", ins, list(outs), list(self.input_names), ["u_ff", "u_phy", "u_nn"])

    def recurrent_step_function(self) -> ca.Function:
        """The guarded stateful step: ``ff_update(s, pL_next) -> (u_ff, s_next, u_phy, u_nn)``.

        The state ``s = [pL_ref[k], pL_ref[k-1], pL_ref[k-2], u[k-1]]`` holds the reference history
        (Pa) and the previous output (%); ``pL_next = pL_ref[k+1]`` is the one-sample look-ahead
        (the reference is known in advance). It is the block every generated target implements
        (without the PLC's input range, reset and status) and it cannot latch:

        * ``u_ff`` is clamped to :attr:`output_range` (:attr:`u_range`, the range of u seen in
          training, when recorded; else ``[u_min, u_max]``) and fed back;
        * a NaN, Inf or ``|x| > 1e30`` in ``pL_next`` holds the last output and the last reference
          (``u_ff = u[k-1]``, ``s_next = [pL_ref[k], pL_ref[k], pL_ref[k-1], u[k-1]]``), and so does
          a non-finite model output: the jump at the fallback is zero;
        * a non-finite state is replaced before use: the history by ``pL_next`` (0 if that is
          invalid too), ``u[k-1]`` by 0 clamped into :attr:`output_range`; a finite ``u[k-1]``
          outside it is clamped into it;
        * the first valid ``pL_next`` after invalid ones gives the model's own output again
          (recovery in one sample); the held reference leaves the history after three samples.

        ``u_phy`` and ``u_nn`` are the model's parts on the guarded regressor (0 if not finite).
        For finite states and inputs the values are those of the plain model clamped to
        :attr:`output_range`, bit for bit (without a recorded :attr:`u_range`: the unguarded
        Function of earlier versions, exactly).
        """
        if not self.recurrent:
            raise ExportError(f"a {self.kind.value} feedforward is not recurrent")
        lo, hi = self.output_range
        s = ca.SX.sym("s", 4)
        nxt = ca.SX.sym("pL_next")
        p_ok = _finite_sx(nxt)
        p_init = ca.if_else(p_ok, nxt, 0.0)
        hist_ok = _finite_sx(s[0]) * _finite_sx(s[1]) * _finite_sx(s[2])
        h = [ca.if_else(hist_ok, s[i], p_init) for i in range(3)]
        u_prev = ca.if_else(_finite_sx(s[3]), _clamp_sx(s[3], lo, hi), _clamp_sx(ca.SX(0.0), lo, hi))
        p = ca.if_else(p_ok, nxt, h[0])
        u_ff, u_phy, u_nn = self.expressions(ca.vertcat(p, h[0], h[1], h[2], u_prev))
        use = p_ok * _finite_sx(u_ff)
        u_out = ca.if_else(use, _clamp_sx(u_ff, lo, hi), u_prev)
        s_next = ca.vertcat(p, h[0], h[1], u_out)
        u_phy, u_nn = (ca.if_else(_finite_sx(v), v, 0.0) for v in (u_phy, u_nn))
        return ca.Function(
            "ff_update",
            [s, nxt],
            [u_out, s_next, u_phy, u_nn],
            ["s", "pL_next"],
            ["u_ff", "s_next", "u_phy", "u_nn"],
        )

    def guarded_step_function(self) -> ca.Function:
        """The deployable guarded step of any kind, ``(s, inputs...) -> (u_ff, s_next, u_phy, u_nn)``.

        Recurrent models: :meth:`recurrent_step_function`. The benchmark NN (no recurrence, so
        :meth:`step_function` alone cannot hold anything): ``ff_guarded(s, v, F_ref)`` with the state
        ``s = [u_prev]``, the previous output (%): ``u_ff`` is the model clamped to
        :attr:`output_range`, or ``u_prev`` (clamped into it; 0 clamped if not finite) when an input
        is NaN, Inf or beyond 1e30 or the model output is not finite; ``s_next = [u_ff]``.
        """
        if self.recurrent:
            return self.recurrent_step_function()
        lo, hi = self.output_range
        s = ca.SX.sym("s", 1)
        ins = [ca.SX.sym(n) for n in self.input_names]
        ok = _finite_sx(ins[0])
        for x in ins[1:]:
            ok = ok * _finite_sx(x)
        safe = [ca.if_else(ok, x, 0.0) for x in ins]
        u_ff, u_phy, u_nn = self.expressions(ca.vertcat(*safe))
        u_prev = ca.if_else(_finite_sx(s[0]), _clamp_sx(s[0], lo, hi), _clamp_sx(ca.SX(0.0), lo, hi))
        u_out = ca.if_else(ok * _finite_sx(u_ff), _clamp_sx(u_ff, lo, hi), u_prev)
        u_phy, u_nn = (ca.if_else(ok * _finite_sx(v), v, 0.0) for v in (u_phy, u_nn))
        return ca.Function(
            "ff_guarded",
            [s, *ins],
            [u_out, u_out, u_phy, u_nn],
            ["s", *self.input_names],
            ["u_ff", "s_next", "u_phy", "u_nn"],
        )

    def initial_state(self, pL0: float, u0: float) -> np.ndarray:
        """Wrapper state for a reference that has been at ``pL0`` with output ``u0``."""
        return np.array([pL0, pL0, pL0, u0], dtype=float)

    # ------------------------------------------------------------- stability of the recursion
    def contraction_bound(self) -> float:
        """Guaranteed bound on ``sup |du[k]/du[k-1]|`` over all inputs.

        ``|theta_phy[u]| + |output_scale| / |input_scale[u]| * ||W_1[:, u]||_2 * prod_l ||W_l||_2``:
        tanh and ReLU are 1-Lipschitz, so the product of the layers' spectral norms (first layer
        restricted to the ``u[k-1]`` column) bounds the network's slope in ``u[k-1]``. A value
        below 1 certifies that the recurrence in ``u`` is a contraction (its effect of an error in
        ``u[k-1]`` dies out geometrically).
        """
        if not self.recurrent:
            raise ExportError(f"a {self.kind.value} feedforward has no recurrence in u")
        phys = abs(float(self.theta_phy[4])) if self.theta_phy is not None else 0.0
        if not self.layers:
            return phys
        gain = float(np.linalg.norm(self.layers[0].W[:, 4]))
        for layer in self.layers[1:]:
            gain *= float(np.linalg.norm(layer.W, 2))
        return phys + abs(self.output_scale) / abs(float(self.input_scale[4])) * gain

    def contraction_sampled(self, X: np.ndarray) -> float:
        """``max |du[k]/du[k-1]|`` over the input rows ``X`` (exact AD derivative)."""
        if not self.recurrent:
            raise ExportError(f"a {self.kind.value} feedforward has no recurrence in u")
        x = ca.SX.sym("x", self.n_inputs)
        u_ff = self.expressions(x)[0]
        d = ca.Function("du_duprev", [x], [ca.jacobian(u_ff, x)[4]], ["x"], ["d"])
        X = np.atleast_2d(np.asarray(X, dtype=float))
        vals = np.array(d.map(X.shape[0])(X.T)).ravel()
        return float(np.max(np.abs(vals)))

    # ------------------------------------------------------------- persistence
    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (floats at full precision)."""
        return {
            "format": SPEC_FORMAT,
            "package_version": __version__,
            "kind": self.kind.value,
            "input_names": list(self.input_names),
            "input_units": list(self.input_units),
            "input_offset": self.input_offset.tolist(),
            "input_scale": self.input_scale.tolist(),
            "theta_phy": None if self.theta_phy is None else self.theta_phy.tolist(),
            "layers": [
                {"W": ly.W.tolist(), "b": ly.b.tolist(), "activation": ly.activation.value} for ly in self.layers
            ],
            "output_offset": self.output_offset,
            "output_scale": self.output_scale,
            "Ts": self.Ts,
            "u_min": self.u_min,
            "u_max": self.u_max,
            "metadata": dict(self.metadata),
            **({"u_range": list(self.u_range)} if self.u_range is not None else {}),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], *, source: str = "feedforward spec") -> FeedforwardSpec:
        """Inverse of :meth:`to_dict`; refuses other formats with a clear error."""
        if not isinstance(d, dict) or d.get("format") != SPEC_FORMAT:
            got = d.get("format") if isinstance(d, dict) else type(d).__name__
            raise ArtefactError(
                f"{source}: not a pgnn-casadi feedforward of format {SPEC_FORMAT!r} (found "
                f"{got!r}); re-train or re-export it with this version of pgnn-casadi"
            )
        try:
            return cls(
                kind=FeedforwardKind(d["kind"]),
                input_names=tuple(d["input_names"]),
                input_units=tuple(d["input_units"]),
                input_offset=np.asarray(d["input_offset"], dtype=float),
                input_scale=np.asarray(d["input_scale"], dtype=float),
                theta_phy=None if d["theta_phy"] is None else np.asarray(d["theta_phy"], dtype=float),
                layers=tuple(
                    DenseLayer(
                        np.asarray(ly["W"], dtype=float), np.asarray(ly["b"], dtype=float), Activation(ly["activation"])
                    )
                    for ly in d["layers"]
                ),
                output_offset=float(d["output_offset"]),
                output_scale=float(d["output_scale"]),
                Ts=float(d["Ts"]),
                u_min=float(d["u_min"]),
                u_max=float(d["u_max"]),
                metadata={str(k): str(v) for k, v in d.get("metadata", {}).items()},
                u_range=None if d.get("u_range") is None else tuple(float(v) for v in d["u_range"]),
            )
        except (KeyError, ValueError, TypeError) as exc:
            raise ArtefactError(f"{source}: malformed feedforward spec ({exc!r})") from None
        except ExportError as exc:
            raise ArtefactError(f"{source}: {exc}") from None

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the spec as JSON (atomic)."""
        from ..files import atomic_write_text

        return atomic_write_text(path, json.dumps(self.to_dict(), indent=1), force=True)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> FeedforwardSpec:
        """Read a spec written by :meth:`save`.

        Raises
        ------
        ArtefactError
            If the file is missing, not JSON, or not a feedforward spec of this format.
        """
        path = Path(path)
        if not path.is_file():
            raise ArtefactError(f"{path}: feedforward spec not found")
        try:
            d = json.loads(path.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ArtefactError(f"{path}: not a JSON file ({exc})") from None
        return cls.from_dict(d, source=str(path))
