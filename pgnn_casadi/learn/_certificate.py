"""A certified contraction bound of a recurrent feedforward over its whole admissible input box.

A recurrent feedforward (PGNN, standalone NN, LS physical model) computes ``u[k] = f(pL[k+1], pL[k],
pL[k-1], pL[k-2], u[k-1])`` and feeds its own (clipped) output back. If ``|df/du[k-1]| <= L < 1``
everywhere the block can be driven to, an error in ``u[k-1]`` (a NaN recovery, a wrong initial
state) dies out as ``L^k``: the recursion is a contraction. The *admissible box*
(:class:`InputBox`) is what the block can see in operation: each ``pL`` within the plant's range
(``-p_S max(1, A_B/A_bar) .. p_S max(1, A_A/A_bar)``, as the PLC block clamps it) and ``u[k-1]``
within the clip of the model's output (the range seen in training, widened by a margin).

:func:`certify` bounds ``sup |df/du[k-1]|`` over the box by interval bound propagation (IBP)
through the network's derivative, ``df/du = theta_phy[4] + (output_scale / input_scale[4])
W_L D_{L-1} ... D_1 W_1[:, 4]`` with each ``D_l = diag(act'(a_l))`` enclosed by the interval of
its pre-activation ``a_l`` over the box, and splits the box (branch and bound, widest scaled
dimension first) until every piece is below the target or a budget of pieces is spent. The result
is a guaranteed bound (up to floating-point rounding, covered by a relative margin of 1e-9), not a
sample; :attr:`Certificate.sampled_max` beside it is the largest derivative at sampled points (a
lower bound of the true supremum), so the two bracket it.

Examples
--------
>>> import numpy as np
>>> from pgnn_casadi.feedforward import FeedforwardSpec
>>> spec = FeedforwardSpec.physical(np.array([1e-6, 0, 0, 0, 0.8, 1.0]), Ts=0.004)
>>> cert = certify(spec, InputBox(pL=(-55e5, 73.8e5), u=(0.0, 20.0)))
>>> round(cert.bound, 12), cert.certified
(0.8, True)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..errors import ConfigurationError
from ..feedforward import Activation, FeedforwardSpec
from ..plant import ParameterSet

__all__ = ["CONTRACTION_TARGET", "Certificate", "InputBox", "admissible_pL", "certify", "derivative_interval"]

#: The bound every recurrent model is trained and certified to stay below (a margin under 1).
CONTRACTION_TARGET = 0.98
#: Share of the training range of ``u`` added on each side for the clip of the output (and the box).
U_MARGIN = 0.25


@dataclasses.dataclass(frozen=True)
class InputBox:
    """The admissible inputs of a recurrent feedforward: every ``pL`` in ``pL``, ``u[k-1]`` in ``u``.

    Attributes
    ----------
    pL
        ``(lo, hi)`` of each of the four load-pressure references (Pa).
    u
        ``(lo, hi)`` of ``u[k-1]`` (%): the clip of the model's output.
    """

    pL: tuple[float, float]
    u: tuple[float, float]

    def __post_init__(self) -> None:
        for name, (lo, hi) in (("pL", self.pL), ("u", self.u)):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ConfigurationError(f"input box {name}: need finite lo < hi, got ({lo!r}, {hi!r})")

    @property
    def lower(self) -> np.ndarray:
        """Lower corner over the five inputs."""
        return np.array([self.pL[0]] * 4 + [self.u[0]], dtype=float)

    @property
    def upper(self) -> np.ndarray:
        """Upper corner over the five inputs."""
        return np.array([self.pL[1]] * 4 + [self.u[1]], dtype=float)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``{"pL_Pa": [lo, hi], "u_pct": [lo, hi]}``."""
        return {"pL_Pa": [float(v) for v in self.pL], "u_pct": [float(v) for v in self.u]}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> InputBox:
        """Inverse of :meth:`to_dict`."""
        return cls(pL=tuple(float(v) for v in d["pL_Pa"]), u=tuple(float(v) for v in d["u_pct"]))

    @classmethod
    def for_training(cls, pL: tuple[float, float], u_train: np.ndarray) -> InputBox:
        """The box of a model trained on openings ``u_train``: ``u`` widened by :data:`U_MARGIN` of its range."""
        lo, hi = float(np.min(u_train)), float(np.max(u_train))
        pad = U_MARGIN * max(hi - lo, 1.0)
        return cls(pL=pL, u=(max(lo - pad, -100.0), min(hi + pad, 100.0)))


def admissible_pL(params: ParameterSet) -> tuple[float, float]:
    """The load-pressure range the PLC block admits (Pa): ``F_ref / A_bar`` up to ``p_S A_A`` and down to ``-p_S A_B``.

    Examples
    --------
    >>> from pgnn_casadi.plant import paper_parameters
    >>> [round(v / 1e5, 1) for v in admissible_pL(paper_parameters())]
    [-55.0, 73.8]
    """
    A_bar = params.A_bar
    return (-params.p_S * max(1.0, params.A_B / A_bar), params.p_S * max(1.0, params.A_A / A_bar))


@dataclasses.dataclass(frozen=True)
class Certificate:
    """A certified contraction bound (see the module docstring); ``artefact.json`` ``certificate``.

    Attributes
    ----------
    bound
        Guaranteed upper bound of ``|du[k]/du[k-1]|`` over :attr:`box`.
    sampled_max
        Largest ``|du[k]/du[k-1]|`` at sampled points of the box (a lower bound of the supremum).
    box
        The admissible input box it holds over.
    method
        How it was computed (``"ibp-bisection (N boxes)"``; ``"affine"`` for the LS physical model).
    """

    bound: float
    sampled_max: float
    box: InputBox
    method: str

    @property
    def certified(self) -> bool:
        """``bound < 1``: the recursion is a contraction over the box."""
        return self.bound < 1.0

    def to_dict(self) -> dict[str, Any]:
        """``{"bound", "sampled_max", "box", "method"}``."""
        return {
            "bound": float(self.bound),
            "sampled_max": float(self.sampled_max),
            "box": self.box.to_dict(),
            "method": self.method,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Certificate:
        """Inverse of :meth:`to_dict`."""
        return cls(float(d["bound"]), float(d["sampled_max"]), InputBox.from_dict(d["box"]), str(d["method"]))


# ----------------------------------------------------------------------------- interval arithmetic
def _affine(W: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact interval of ``W x + b`` for ``x`` in ``[lo, hi]`` (rows: batch)."""
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    mid = c @ W.T + b
    rad = r @ np.abs(W).T
    return mid - rad, mid + rad


def _act_interval(a: Activation, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if a is Activation.TANH:
        return np.tanh(lo), np.tanh(hi)
    if a is Activation.RELU:
        return np.maximum(lo, 0.0), np.maximum(hi, 0.0)
    return lo, hi


def _slope_interval(a: Activation, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval of ``act'(x)`` for ``x`` in ``[lo, hi]``."""
    if a is Activation.TANH:
        s_lo, s_hi = 1.0 - np.tanh(lo) ** 2, 1.0 - np.tanh(hi) ** 2
        top = np.where((lo <= 0) & (hi >= 0), 1.0, np.maximum(s_lo, s_hi))
        return np.minimum(s_lo, s_hi), top
    if a is Activation.RELU:
        return np.where(lo > 0, 1.0, 0.0), np.where(hi > 0, 1.0, 0.0)
    return np.ones_like(lo), np.ones_like(hi)


def _mul(a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p = np.stack([a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi])
    return p.min(axis=0), p.max(axis=0)


def _matvec(W: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Interval of ``W g`` for ``g`` in ``[lo, hi]`` (exact for a fixed ``W``)."""
    Wp, Wn = np.maximum(W, 0.0), np.minimum(W, 0.0)
    return lo @ Wp.T + hi @ Wn.T, hi @ Wp.T + lo @ Wn.T


def derivative_interval(spec: FeedforwardSpec, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Enclosure ``[d_lo, d_hi]`` of ``du/du[k-1]`` over the boxes ``[lo, hi]`` (``(n, 5)`` physical inputs)."""
    lo, hi = np.atleast_2d(lo).astype(float), np.atleast_2d(hi).astype(float)
    phys = float(spec.theta_phy[4]) if spec.theta_phy is not None else 0.0
    if not spec.layers:
        return np.full(lo.shape[0], phys), np.full(lo.shape[0], phys)
    zl = (lo - spec.input_offset) / spec.input_scale
    zh = (hi - spec.input_offset) / spec.input_scale
    zl, zh = np.minimum(zl, zh), np.maximum(zl, zh)
    # forward pass of value intervals (pre-activations), then the chain rule in intervals
    g_lo = np.tile(spec.layers[0].W[:, 4], (lo.shape[0], 1))
    g_hi = g_lo.copy()
    a_lo, a_hi = _affine(spec.layers[0].W, spec.layers[0].b, zl, zh)
    for layer, nxt in zip(spec.layers[:-1], spec.layers[1:], strict=True):
        s_lo, s_hi = _slope_interval(layer.activation, a_lo, a_hi)
        g_lo, g_hi = _mul(g_lo, g_hi, s_lo, s_hi)
        g_lo, g_hi = _matvec(nxt.W, g_lo, g_hi)
        h_lo, h_hi = _act_interval(layer.activation, a_lo, a_hi)
        a_lo, a_hi = _affine(nxt.W, nxt.b, h_lo, h_hi)
    last = spec.layers[-1].activation
    if last is not Activation.LINEAR:
        s_lo, s_hi = _slope_interval(last, a_lo, a_hi)
        g_lo, g_hi = _mul(g_lo, g_hi, s_lo, s_hi)
    k = spec.output_scale / float(spec.input_scale[4])
    d_lo, d_hi = k * g_lo[:, 0], k * g_hi[:, 0]
    d_lo, d_hi = np.minimum(d_lo, d_hi), np.maximum(d_lo, d_hi)
    return phys + d_lo, phys + d_hi


def _sampled(spec: FeedforwardSpec, box: InputBox, n: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    lo, hi = box.lower, box.upper
    X = lo + (hi - lo) * rng.random((n, 5))
    corners = np.array([[lo[i] if (c >> i) & 1 == 0 else hi[i] for i in range(5)] for c in range(32)])
    return spec.contraction_sampled(np.vstack([X, corners]))


def certify(
    spec: FeedforwardSpec,
    box: InputBox,
    *,
    target: float = 1.0,
    tighten: float | None = 1.25,
    max_boxes: int = 100_000,
    samples: int = 20_000,
    seed: int = 0,
) -> Certificate:
    """Certified ``sup |du/du[k-1]|`` over ``box`` (branch and bound on IBP; see the module docstring).

    Every piece whose bound is not below the current threshold is split at once (each along its
    widest scaled dimension) and the halves bounded in one vectorised pass. The threshold is first
    ``target``; once every piece is below it, splitting goes on (``tighten``) down to ``tighten``
    times the sampled maximum, so that the reported bound says how far from 1 the model is, not only
    that it is below ``target``. Splitting stops when no piece is above the threshold or the next
    round would pass ``max_boxes`` pieces evaluated; the bound returned is the largest over all
    pieces (guaranteed; only less tight when the budget ran out; a split never loosens it). When the
    sampled maximum already reaches 1, no split can certify the model and the bound is refined only
    to a 64th of the budget.
    """
    if not spec.recurrent:
        raise ConfigurationError(f"a {spec.kind.value} feedforward has no recurrence to certify")
    sampled = _sampled(spec, box, samples, seed)
    if not spec.layers:
        return Certificate(abs(float(spec.theta_phy[4])), sampled, box, "affine")
    budget = max_boxes if sampled < 1.0 else max(max_boxes // 64, 64)
    scale = np.abs(np.asarray(spec.input_scale, dtype=float))
    lo, hi = box.lower[None, :], box.upper[None, :]

    def bounds(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        d_lo, d_hi = derivative_interval(spec, lo, hi)
        return np.maximum(np.abs(d_lo), np.abs(d_hi))

    b = bounds(lo, hi)
    count = 1
    thresholds = [target] + ([tighten * sampled] if tighten is not None and tighten * sampled < target else [])
    for thr in thresholds:
        while True:
            split = b >= thr
            n = int(split.sum())
            if not n or count + 2 * n > budget:
                break
            lo_s, hi_s = lo[split], hi[split]
            dim = np.argmax((hi_s - lo_s) / scale, axis=1)
            rows = np.arange(n)
            mid = 0.5 * (lo_s[rows, dim] + hi_s[rows, dim])
            hi_left, lo_right = hi_s.copy(), lo_s.copy()
            hi_left[rows, dim] = mid
            lo_right[rows, dim] = mid
            lo_c, hi_c = np.vstack([lo_s, lo_right]), np.vstack([hi_left, hi_s])
            b_c = bounds(lo_c, hi_c)
            keep = ~split
            lo, hi, b = np.vstack([lo[keep], lo_c]), np.vstack([hi[keep], hi_c]), np.concatenate([b[keep], b_c])
            count += 2 * n
        if b.max() >= target:  # not certified: no point tightening
            break
    return Certificate(float(b.max()) * (1.0 + 1e-9), sampled, box, f"ibp-bisection ({count} boxes)")
