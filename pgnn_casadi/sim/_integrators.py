"""Fixed-step one-step methods as CasADi ``SX`` graphs: classical RK4, exponential RK4 with the
pressures' own decay integrated exactly, and linearly implicit Rosenbrock methods.

Every step is a fixed, branch-free expression of ``(x, w, p)``, so it composes with ``mapaccum`` and
with the forward sensitivities of the identification exactly like the RK4 step; where a method
needs a Jacobian it is the exact one from CasADi's algorithmic differentiation.

* :attr:`Integrator.ETDRK4` (Cox & Matthews, J. Comput. Phys. 176, 2002) splits
  ``xdot = L x + N(x)`` with ``L = diag(df_i/dx_i)`` over the chamber and supply pressures (0 on
  every other state) and integrates the linear part exactly with ``exp(h L)`` and the functions
  ``phi_k``. On the mechanical states it *is* classical RK4 (the same stages and weights); on a
  pressure in a small chamber behind an open valve edge, whose own time constant is microseconds,
  it is stable for any ``h`` and settles at the right quasi-steady pressure.
* The Rosenbrock methods replace the Newton iterations of an implicit Runge-Kutta method by one
  linear solve per stage with the same matrix ``M = I - gamma h J``, written in the increment form
  (Hairer & Wanner, *Solving ODEs II*, Sec. IV.7, Eq. 7.25, scaled by ``gamma``)::

      (I - gamma h J) k_i = h f(x + sum_j A_ij k_j) + sum_j C_ij k_j,    x_next = x + sum_i m_i k_i

  ``M`` is factorised once per step (symbolic LU, structural zeros skipped) and reused by every
  stage. They are stable on every stiff decaying mode, but a linearly implicit step is not accurate
  on a fast *unstable* mode: the Stribeck break-away of the cylinder (``df_v/dv`` up to
  +2.4e4 1/s, ``h lambda ~ 3`` at 0.125 ms, past the pole ``1/gamma`` of ``R(z)``) costs them
  15-40 % of range on a valve step from rest (``docs/guides/simulation.md``). Use them on
  configurations without friction (prescribed motion) or with very fine steps.

The right-hand sides here are autonomous over a step (inputs held), so no time derivative enters.

Examples
--------
>>> import casadi as ca
>>> x = ca.SX.sym("x")
>>> f = ca.Function("f", [x, ca.SX.sym("w", 0), ca.SX.sym("p", 0)], [-1e4 * (x - 1.0)])
>>> none = ca.SX(0, 1)
>>> x1 = one_step(Integrator.ETDRK4, f, x, none, none, 1e-3, exponential=[0])
>>> float(ca.Function("step", [x], [x1])(0.0))  # h lambda = -10, exact: 1 - exp(-10); RK4 gives -290
0.99995460007...
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
from collections.abc import Sequence

import casadi as ca
import numpy as np

__all__ = [
    "EmbeddedPair",
    "Integrator",
    "RosenbrockTableau",
    "embedded_step",
    "etdrk4_step",
    "one_step",
    "rk4_step",
    "rosenbrock_step",
]


def rk4_step(f: ca.Function, x: ca.SX, w: ca.SX, p: ca.SX, h: float) -> ca.SX:
    """One classical Runge-Kutta step of ``xdot = f(x, w, p)`` with ``w`` held."""
    k1 = f(x, w, p)
    k2 = f(x + 0.5 * h * k1, w, p)
    k3 = f(x + 0.5 * h * k2, w, p)
    k4 = f(x + h * k3, w, p)
    return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@dataclasses.dataclass(frozen=True)
class RosenbrockTableau:
    """Coefficients of an ``s``-stage Rosenbrock method in increment form (see the module docstring).

    Attributes
    ----------
    gamma
        Diagonal coefficient: every stage solves with ``I - gamma h J``.
    A
        ``s x s`` strictly lower triangular: stage arguments ``x + sum_j A_ij k_j``.
    C
        ``s x s`` strictly lower triangular: the Jacobian corrections ``sum_j C_ij k_j``.
    m
        ``s`` weights of the increments in the new state.
    """

    gamma: float
    A: tuple[tuple[float, ...], ...]
    C: tuple[tuple[float, ...], ...]
    m: tuple[float, ...]

    @classmethod
    def from_standard(
        cls, gamma: float, alpha: np.ndarray, gamma_lower: np.ndarray, b: np.ndarray
    ) -> RosenbrockTableau:
        """From the standard form ``(I - gamma h J) k_i = h f(x + sum alpha_ij k_j) + h J sum gamma_ij k_j``.

        With ``G = gamma_lower + gamma I`` (Hairer & Wanner IV.7.25): ``A = gamma alpha G^-1``,
        ``C = gamma (I / gamma - G^-1)`` and ``m = gamma b G^-1``.
        """
        alpha = np.asarray(alpha, dtype=float)
        s = alpha.shape[0]
        G = np.asarray(gamma_lower, dtype=float) + gamma * np.eye(s)
        Gi = np.linalg.inv(G)
        A = gamma * alpha @ Gi
        C = gamma * (np.eye(s) / gamma - Gi)
        m = gamma * np.asarray(b, dtype=float) @ Gi
        return cls(gamma, _rows(np.tril(A, -1)), _rows(np.tril(C, -1)), tuple(float(v) for v in m))

    @property
    def stages(self) -> int:
        """Number of stages (right-hand-side evaluations and back-substitutions per step)."""
        return len(self.m)

    def stability_function(self, z: complex | np.ndarray) -> complex | np.ndarray:
        """``R(z)``: the step's amplification of ``y' = lambda y`` at ``z = lambda h``.

        Examples
        --------
        >>> t = Integrator.ROS2.tableau
        >>> bool(abs(t.stability_function(-1e12)) < 1e-9)  # L-stable: stiff modes are damped out
        True
        """
        z = np.asarray(z, dtype=complex)
        A, C = np.array(self.A), np.array(self.C)
        ks: list[np.ndarray] = []
        for i in range(self.stages):
            arg = 1.0 + sum(A[i, j] * ks[j] for j in range(i))
            ks.append((z * arg + sum(C[i, j] * ks[j] for j in range(i))) / (1.0 - self.gamma * z))
        r = 1.0 + sum(mi * k for mi, k in zip(self.m, ks, strict=True))
        return r[()] if r.ndim == 0 else r


def _rows(a: np.ndarray) -> tuple[tuple[float, ...], ...]:
    # entries at round-off of an exact zero are zero (so equal stage arguments are recognised)
    return tuple(tuple(0.0 if abs(v) < 1e-14 else float(v) for v in row) for row in a)


@functools.cache
def _tableaus() -> dict[str, RosenbrockTableau]:
    # ROS2 (Verwer, Spee, Blom & Hundsdorfer, SIAM J. Sci. Comput. 20, 1999): order 2, L-stable,
    # order 2 for any Jacobian approximation (a W-method)
    g2 = 1.0 + 1.0 / math.sqrt(2.0)
    ros2 = RosenbrockTableau(g2, ((0.0, 0.0), (1.0, 0.0)), ((0.0, 0.0), (-2.0, 0.0)), (1.5, 0.5))
    # ROS34PW2 (Rang & Angermann, BIT 45, 2005): order 3, L-stable, stiffly accurate, W-method of
    # order 2, 4 stages
    g4 = 4.3586652150845900e-1
    ros34pw2 = RosenbrockTableau.from_standard(
        g4,
        np.array(
            [
                [0.0, 0.0, 0.0, 0.0],
                [8.7173304301691801e-1, 0.0, 0.0, 0.0],
                [8.4457060015369423e-1, -1.1299064236484185e-1, 0.0, 0.0],
                [0.0, 0.0, 1.0, 0.0],
            ]
        ),
        np.array(
            [
                [0.0, 0.0, 0.0, 0.0],
                [-8.7173304301691801e-1, 0.0, 0.0, 0.0],
                [-9.0338057013044082e-1, 5.4180672388095326e-2, 0.0, 0.0],
                [2.4212380706095346e-1, -1.2232505839045147, 5.4526025533510214e-1, 0.0],
            ]
        ),
        np.array([2.4212380706095346e-1, -1.2232505839045147, 1.5452602553351020, 4.3586652150845900e-1]),
    )
    return {"ros2": ros2, "ros34pw2": ros34pw2}


class Integrator(enum.Enum):
    """The fixed-step method of :class:`~pgnn_casadi.sim.SimulationSettings`.

    ========  =====  ===================================================  ==========================
    member    order  stability (``z = h lambda``)                         work per step
    ========  =====  ===================================================  ==========================
    RK4       4      explicit: ``|R(z)| <= 1`` for ``-2.79 <= z <= 0``,      4 f
                     imaginary axis to ``|z| = 2.83``
    ETDRK4    4      exact on the pressures' own decay (any ``z <= 0``),    4 f, diag of ``df_p/dx_p``,
                     RK4's region for every other mode                    ``exp`` and ``phi_1..3``
    ROS2      2      L-stable (``R(-inf) = 0``), W-method                   J, LU, 2 f, 2 solves
    ROS34PW2  3      L-stable, stiffly accurate, W-method of order 2        J, LU, 4 f, 4 solves
    ========  =====  ===================================================  ==========================

    ``J`` is the exact Jacobian ``df/dx`` (CasADi AD) at the start of each step.

    Examples
    --------
    >>> Integrator.ETDRK4.order, Integrator.ROS34PW2.tableau.stages
    (4, 4)
    """

    RK4 = "rk4"
    ETDRK4 = "etdrk4"
    ROS2 = "ros2"
    ROS34PW2 = "ros34pw2"

    @property
    def order(self) -> int:
        """Classical order of convergence (checked by ``tests/test_simulate.py``)."""
        return {"rk4": 4, "etdrk4": 4, "ros2": 2, "ros34pw2": 3}[self.value]

    @property
    def tableau(self) -> RosenbrockTableau | None:
        """The Rosenbrock coefficients (``None`` for RK4 and ETDRK4)."""
        return _tableaus().get(self.value)

    @property
    def stiff(self) -> bool:
        """Whether the method is stable on stiff decaying modes (all but RK4)."""
        return self is not Integrator.RK4


def _jacobian(f: ca.Function, cols: Sequence[int]) -> ca.Function:
    """``(x, w, p) -> df/dx[:, cols]`` by AD on fresh symbols (the step's ``x`` may be an expression:
    the ``k``-th sub-step of an unrolled sample)."""
    x = ca.SX.sym("x", f.size1_in(0))
    w = ca.SX.sym("w", f.size1_in(1))
    p = ca.SX.sym("p", f.size1_in(2))
    cols = list(cols)
    J = ca.jacobian(f(x, w, p), ca.vertcat(*[x[j] for j in cols]))
    return ca.Function("jac_f", [x, w, p], [J], ["x", "w", "p"], ["J"])


def rosenbrock_step(tableau: RosenbrockTableau, f: ca.Function, x: ca.SX, w: ca.SX, p: ca.SX, h: float) -> ca.SX:
    """One step of the Rosenbrock method ``tableau`` for ``xdot = f(x, w, p)`` with ``w`` held.

    The Jacobian is exact (``ca.jacobian`` of ``f`` at ``x``); ``I - gamma h J`` is factorised once
    (LU) and every stage back-substitutes.
    """
    n = x.numel()
    f0 = f(x, w, p)
    J = _jacobian(f, range(n))(x, w, p)
    lu = _LU(ca.SX.eye(n) - (tableau.gamma * h) * J)
    ks: list[ca.SX] = []
    evaluated: dict[tuple[float, ...], ca.SX] = {(): f0}  # stages with the same argument share f
    for i in range(tableau.stages):
        key = tuple((j, a) for j, a in enumerate(tableau.A[i][:i]) if a != 0.0)
        if key not in evaluated:
            arg = x
            for j, a in key:
                arg = arg + a * ks[j]
            evaluated[key] = f(arg, w, p)
        rhs = h * evaluated[key]
        for j in range(i):
            if tableau.C[i][j] != 0.0:
                rhs = rhs + tableau.C[i][j] * ks[j]
        ks.append(lu.solve(rhs))
    out = x
    for mi, k in zip(tableau.m, ks, strict=True):
        if mi != 0.0:
            out = out + mi * k
    return out


class _LU:
    """Symbolic LU factorisation of a small matrix without pivoting, structural zeros skipped.

    Gaussian elimination is invariant to the diagonal scalings of the states (SI units span 1e-4 m
    to 1e7 Pa, so ``M`` is badly conditioned as a matrix but not as a linear system); orthogonal
    factorisations are not. ``M = I - gamma h J`` needs no pivoting wherever the step is stable:
    its eigenvalues ``1 - gamma h lambda`` have real part >= 1 for every mode with Re(lambda) <= 0.
    """

    def __init__(self, M: ca.SX) -> None:
        n = M.size1()
        a = [[M[i, j] for j in range(n)] for i in range(n)]
        nz = [[not M[i, j].is_zero() for j in range(n)] for i in range(n)]
        for k in range(n):
            for i in range(k + 1, n):
                if not nz[i][k]:
                    continue
                a[i][k] = a[i][k] / a[k][k]  # L below the diagonal
                for j in range(k + 1, n):
                    if nz[k][j]:
                        a[i][j] = a[i][j] - a[i][k] * a[k][j]
                        nz[i][j] = True
        self._a, self._nz, self._n = a, nz, n

    def solve(self, b: ca.SX) -> ca.SX:
        """``M^-1 b`` by forward and back substitution."""
        a, nz, n = self._a, self._nz, self._n
        y = [b[i] for i in range(n)]
        for i in range(n):
            for j in range(i):
                if nz[i][j]:
                    y[i] = y[i] - a[i][j] * y[j]
        for i in reversed(range(n)):
            for j in range(i + 1, n):
                if nz[i][j]:
                    y[i] = y[i] - a[i][j] * y[j]
            y[i] = y[i] / a[i][i]
        return ca.vertcat(*y)


def _phi(z: ca.SX, e: ca.SX, orders: tuple[int, ...]) -> list[ca.SX]:
    """``phi_k(z) = sum_j z^j / (j + k)!`` for ``k`` in ``orders``, given ``e = exp(z)``; branch-free.

    Closed forms (``phi_1 = (e - 1) / z``, ...) for ``|z| >= 0.1``, where cancellation costs at most
    ~1e-12 relative; the Taylor series to ``z^7`` below (truncation < 1e-12). Neither branch meets
    0/0, so values and AD derivatives are finite everywhere.
    """
    small = ca.fabs(z) < 0.1
    zs = ca.if_else(small, 0.1, z)
    es = ca.if_else(small, math.exp(0.1), e)
    out = []
    for k in orders:
        closed = es - sum(zs**j / math.factorial(j) for j in range(k))
        closed = closed / zs**k
        series = 1.0 / math.factorial(k + 7)
        for j in reversed(range(7)):
            series = series * z + 1.0 / math.factorial(k + j)
        out.append(ca.if_else(small, series, closed))
    return out


def etdrk4_step(f: ca.Function, x: ca.SX, w: ca.SX, p: ca.SX, h: float, *, exponential: Sequence[int]) -> ca.SX:
    """One exponential RK4 step (Cox & Matthews 2002), the own decay of the ``exponential`` states exact.

    ``xdot = L x + N(x)`` with ``L = diag(df_i/dx_i)`` for ``i`` in ``exponential`` (exact AD, at the
    start of the step) and 0 elsewhere; ``N = f - L x`` is integrated with the ETDRK4 weights. On
    the other states ``L = 0`` and the step is classical RK4 exactly; on a state whose own decay is
    fast (a chamber pressure in a small volume) the linear part is integrated exactly, so the step
    is stable for any ``h lambda <= 0`` and settles at the right quasi-steady value.
    """
    n = x.numel()
    idx = sorted(set(exponential))
    f0 = f(x, w, p)
    if idx:
        lam = ca.diag(_jacobian(f, idx)(x, w, p)[idx, :])
    half: list[tuple[ca.SX | float, ...]] = [(1.0, 1.0)] * n  # (exp, phi1) at h L / 2; L = 0: RK4
    full: list[tuple[ca.SX | float, ...]] = [(1.0, 1.0, 0.5, 1.0 / 6.0)] * n  # (exp, phi1..3) at h L
    Lv = [ca.SX(0)] * n
    for c, i in enumerate(idx):
        Lv[i] = lam[c]
        z = h * lam[c]
        e_half = ca.exp(0.5 * z)
        e = e_half * e_half
        half[i] = (e_half, *_phi(0.5 * z, e_half, (1,)))
        full[i] = (e, *_phi(z, e, (1, 2, 3)))
    Lx = ca.vertcat(*Lv)
    E_h = ca.vertcat(*[c[0] for c in half])
    P_h = ca.vertcat(*[c[1] for c in half])
    E = ca.vertcat(*[c[0] for c in full])
    p1 = ca.vertcat(*[c[1] for c in full])
    p2 = ca.vertcat(*[c[2] for c in full])
    p3 = ca.vertcat(*[c[3] for c in full])

    def N(y: ca.SX, fy: ca.SX | None = None) -> ca.SX:
        return (f(y, w, p) if fy is None else fy) - Lx * y

    Nx = N(x, f0)
    a = E_h * x + (0.5 * h) * P_h * Nx
    Na = N(a)
    b = E_h * x + (0.5 * h) * P_h * Na
    Nb = N(b)
    c = E_h * a + (0.5 * h) * P_h * (2.0 * Nb - Nx)
    Nc = N(c)
    f1 = p1 - 3.0 * p2 + 4.0 * p3
    f2 = p2 - 2.0 * p3
    f3 = 4.0 * p3 - p2
    return E * x + h * (f1 * Nx + 2.0 * f2 * (Na + Nb) + f3 * Nc)


def one_step(
    method: Integrator,
    f: ca.Function,
    x: ca.SX,
    w: ca.SX,
    p: ca.SX,
    h: float,
    *,
    exponential: Sequence[int] = (),
) -> ca.SX:
    """One step of ``method`` for ``xdot = f(x, w, p)`` with ``w`` held.

    ``exponential``: the states whose own decay :attr:`Integrator.ETDRK4` integrates exactly
    (ignored by the other methods).
    """
    if method is Integrator.RK4:
        return rk4_step(f, x, w, p, h)
    if method is Integrator.ETDRK4:
        return etdrk4_step(f, x, w, p, h, exponential=exponential)
    tab = method.tableau
    assert tab is not None  # every member but RK4 has one
    return rosenbrock_step(tab, f, x, w, p, h)


# ----------------------------------------------------------------------------- embedded pairs
@dataclasses.dataclass(frozen=True)
class _ButcherPair:
    """An explicit Runge-Kutta pair: stages ``A`` (strictly lower), weights ``b`` of the propagated
    solution and ``e = b - b_hat``, the weights of its local error estimate."""

    A: tuple[tuple[float, ...], ...]
    b: tuple[float, ...]
    e: tuple[float, ...]


class EmbeddedPair(enum.Enum):
    """An explicit Runge-Kutta pair with an error estimate, for :class:`~pgnn_casadi.sim.ErrorControl`.

    ==========  =====================  ======  =================================================
    member      orders (propagated,    stages  reference
                estimate)
    ==========  =====================  ======  =================================================
    DP54        5, 4                   7       Dormand & Prince, J. Comput. Appl. Math. 6 (1980)
    MERSON43    4, 3 (5 on linear      5       Kutta-Merson (Hairer, Norsett & Wanner, *Solving
                problems)                      ODEs I*, Sec. II.4)
    ==========  =====================  ======  =================================================

    The propagated solution is the higher-order one (local extrapolation); every stage is one
    evaluation of the right-hand side, with the inputs held over the step.

    Examples
    --------
    >>> EmbeddedPair.DP54.stages, EmbeddedPair.MERSON43.order
    (7, 4)
    """

    DP54 = "dp54"
    MERSON43 = "merson43"

    @property
    def order(self) -> int:
        """Order of the propagated solution."""
        return {"dp54": 5, "merson43": 4}[self.value]

    @property
    def stages(self) -> int:
        """Right-hand-side evaluations per step."""
        return len(self._pair.b)

    @property
    def _pair(self) -> _ButcherPair:
        return _PAIRS[self.value]


def _dp54() -> _ButcherPair:
    A = (
        (),
        (1 / 5,),
        (3 / 40, 9 / 40),
        (44 / 45, -56 / 15, 32 / 9),
        (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
        (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
        (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
    )
    b = (35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0.0)
    b_hat = (5179 / 57600, 0.0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40)
    return _ButcherPair(A, b, tuple(x - y for x, y in zip(b, b_hat, strict=True)))


def _merson43() -> _ButcherPair:
    A = ((), (1 / 3,), (1 / 6, 1 / 6), (1 / 8, 0.0, 3 / 8), (1 / 2, 0.0, -3 / 2, 2.0))
    b = (1 / 6, 0.0, 0.0, 2 / 3, 1 / 6)
    # the classical estimate of the local error, h (2 k1 - 9 k3 + 8 k4 - k5) / 30
    e = (2 / 30, 0.0, -9 / 30, 8 / 30, -1 / 30)
    return _ButcherPair(A, b, e)


_PAIRS = {"dp54": _dp54(), "merson43": _merson43()}


def embedded_step(pair: EmbeddedPair, f: ca.Function, x: ca.SX, w: ca.SX, p: ca.SX, h: float) -> tuple[ca.SX, ca.SX]:
    """One step of an embedded pair for ``xdot = f(x, w, p)`` with ``w`` held.

    Returns ``(x_next, error)``: the higher-order solution and the estimate of its local error
    (the difference of the two embedded solutions, per state).

    Examples
    --------
    >>> import casadi as ca
    >>> x = ca.SX.sym("x")
    >>> f = ca.Function("f", [x, ca.SX.sym("w", 0), ca.SX.sym("p", 0)], [-x])
    >>> none = ca.SX(0, 1)
    >>> x1, err = embedded_step(EmbeddedPair.DP54, f, x, none, none, 0.1)
    >>> out = ca.Function("s", [x], [x1, err])(1.0)
    >>> abs(float(out[0]) - math.exp(-0.1)) < 1e-9, abs(float(out[1])) < 1e-7
    (True, True)
    """
    tab = pair._pair
    k: list[ca.SX] = []
    for row in tab.A:
        xi = x
        for a, kj in zip(row, k, strict=False):
            if a:
                xi = xi + (h * a) * kj
        k.append(f(xi, w, p))
    x_next, err = x, 0.0
    for b, e, kj in zip(tab.b, tab.e, k, strict=True):
        if b:
            x_next = x_next + (h * b) * kj
        if e:
            err = err + (h * e) * kj
    return x_next, err
