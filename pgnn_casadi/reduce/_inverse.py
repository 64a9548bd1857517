"""The discrete inverse of the reduced model, ``u[k] = theta_phy . phi[k]`` (paper Eqs. 46-50).

Derivation, done here by polynomial algebra in the backward-shift ``q = z^-1`` (coefficient
vectors in ascending powers of ``q``, :mod:`numpy.polynomial`):

1. Backward differences (Eq. 46), ``s -> (1 - q) / T_s``, multiplied by ``T_s^2``::

       P(q) pL[k] = Q(q) u[k] + C T_s^2,
       P(q) = (1 - q)^2 + A1 T_s (1 - q) + A0 T_s^2,     Q(q) = B1 T_s (1 - q) + B0 T_s^2.

2. Half-sample shift of the output side only (the ZOH delays ``u`` by ``T_s/2``): apply
   ``Delta = (z + 1)/2`` to ``pL`` and multiply by 2. Since ``(z + 1) pL[k] = (1 + q) pL[k+1]``,

       A'(q) pL[k+1] = B'(q) u[k] + D',   A' = (1 + q) P,   B' = 2 Q,   D' = 2 C T_s^2   (Eq. 48)

   so ``A'0..A'3`` multiply ``pL[k+1], pL[k], pL[k-1], pL[k-2]`` and ``B'0, B'1`` multiply
   ``u[k], u[k-1]``.

3. Solve for ``u[k]`` (Eq. 49): ``theta_phy = [A'0, A'1, A'2, A'3, -B'1, -D'] / B'0`` on the
   regressor ``phi[k] = [pL[k+1], pL[k], pL[k-1], pL[k-2], u[k-1], 1]`` (Eq. 50).

Schemes (:class:`InverseScheme`): ``CONSISTENT`` (default) is the derivation above, giving
``A'1 = -1 + A0 T_s^2``, ``A'2 = -1 - A1 T_s``, ``A'3 = 1``; ``PAPER`` uses Eq. 47 exactly as
printed (its ``A'1..A'3`` carry extra terms, so ``sum A' = 4 A0 T_s^2`` and the steady-state gain is
half that of Eq. 35); ``UNSHIFTED`` is Eq. 46 solved for ``u[k]`` without the shift (for
comparison; its ``pL[k+1]`` weight is 0); ``IDENTIFIED`` is a least-squares fit to logged data
(:func:`identify_theta`, the "Physical Model (ID)" of the paper's Table 6).

The recursion in ``u`` has the pole ``u_pole = -B'1/B'0`` (``1 / (1 + T_s C4)`` for the derived
schemes); a :class:`DiscreteInverse` with ``|u_pole| >= 1`` is refused (:class:`StabilityError`).

Examples
--------
>>> from pgnn_casadi.plant import paper_parameters
>>> from pgnn_casadi.reduce import ReducedModel
>>> inv = DiscreteInverse.from_reduced(ReducedModel.from_parameters(paper_parameters()))
>>> inv.Ts, inv.scheme, inv.regressor[0]
(0.004, <InverseScheme.CONSISTENT: 'consistent'>, 'pL[k+1]')
>>> round(inv.u_pole, 6)  # 1 / (1 + Ts C4)
0.263158
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import casadi as ca
import numpy as np
from numpy.polynomial import polynomial as npoly

from ..errors import ConfigurationError, IdentificationError, StabilityError
from ..sim import Trajectory
from ._reduced import ImposedSpeedModel, ReducedModel

__all__ = [
    "DEFAULT_TS",
    "REGRESSOR",
    "REGRESSOR_UNITS",
    "THETA_UNITS",
    "DiscreteInverse",
    "InverseFit",
    "InverseScheme",
    "RegressorSet",
    "identify_theta",
    "identify_theta_from_trajectory",
    "regressor_matrix",
]

#: Default sampling period (s): the paper's 250 Hz PGNN data rate and PLC <-> NPU exchange.
DEFAULT_TS = 0.004

#: Names of the regressor entries of Eq. 50, in order.
REGRESSOR: tuple[str, ...] = ("pL[k+1]", "pL[k]", "pL[k-1]", "pL[k-2]", "u[k-1]", "1")

#: SI units of the regressor entries and of theta_phy (u in %).
REGRESSOR_UNITS: tuple[str, ...] = ("Pa", "Pa", "Pa", "Pa", "%", "1")
THETA_UNITS: tuple[str, ...] = ("%/Pa", "%/Pa", "%/Pa", "%/Pa", "1", "%")


class InverseScheme(enum.Enum):
    """How the coefficients of the discrete inverse were obtained."""

    CONSISTENT = "consistent"  #: backward differences + half-sample shift, derived (default)
    PAPER = "paper"  #: Eq. 47 exactly as printed (steady-state gain half of Eq. 35's)
    UNSHIFTED = "unshifted"  #: backward differences only (Eq. 46), no half-sample shift
    IDENTIFIED = "identified"  #: least squares on logged (pL, u), normalised to B'0 = 1


def _ro(a: Any, *, size: int, name: str) -> np.ndarray:
    arr = np.array(a, dtype=float, copy=True).ravel()
    if arr.size != size:
        raise ConfigurationError(f"{name} must have {size} entries, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ConfigurationError(f"{name} contains NaN or infinite values: {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def _check_Ts(Ts: float) -> float:
    if isinstance(Ts, bool) or not isinstance(Ts, (int, float, np.floating)) or not (math.isfinite(Ts) and Ts > 0):
        raise ConfigurationError(
            f"sampling period Ts = {Ts!r} s: must be a positive number of seconds (the paper uses 0.004 s, 250 Hz)"
        )
    return float(Ts)


def _pad(c: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros(n)
    out[: c.size] = c
    return out


def _derive(
    A1: float, A0: float, B1: float, B0: float, C: float, Ts: float, scheme: InverseScheme
) -> tuple[np.ndarray, np.ndarray, float]:
    """``(A'[4], B'[2], D')`` of a derived scheme by polynomial algebra in ``q = z^-1``."""
    d = np.array([1.0, -1.0])  # 1 - q = Ts * backward difference
    P = npoly.polyadd(npoly.polyadd(npoly.polymul(d, d), A1 * Ts * d), [A0 * Ts**2])
    Q = npoly.polyadd(B1 * Ts * d, [B0 * Ts**2])
    return _discretise(P, Q, C * Ts**2, Ts, scheme, (A1, A0))


def _discretise(
    P: np.ndarray,
    Q: np.ndarray,
    const: float,
    Ts: float,
    scheme: InverseScheme,
    second_order: tuple[float, float] | None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """``(A'[4], B'[2], D')`` of ``P(q) pL[k] = Q(q) u[k] + const`` under a derived scheme.

    ``second_order = (A1, A0)`` of Eq. 35 for the ``PAPER`` scheme (Eq. 47 as printed exists only
    for the second-order model; ``None`` refuses it).
    """
    if scheme is InverseScheme.UNSHIFTED:
        # Eq. 46 as is: P(q) pL[k] = Q(q) u[k] + C Ts^2; pL[k+1] does not appear
        return np.concatenate([[0.0], _pad(P, 3)]), _pad(Q, 2), const
    shift = np.array([1.0, 1.0])  # 2 Delta = z + 1 = z (1 + q): output side only
    B_prime = 2.0 * _pad(Q, 2)
    D_prime = 2.0 * const
    if scheme is InverseScheme.CONSISTENT:
        return _pad(npoly.polymul(shift, P), 4), B_prime, D_prime
    if scheme is InverseScheme.PAPER and second_order is not None:
        # Eq. 47 as printed (a misprint, reproduced on purpose; see the reference-values note)
        A1, A0 = second_order
        a1, a0 = A1 * Ts, A0 * Ts**2
        A_prime = np.array([1 + a1 + a0, -1 + a1 + a0, -1 - a1 + a0, 1 - a1 + a0])
        return A_prime, B_prime, D_prime
    if scheme is InverseScheme.PAPER:
        raise ConfigurationError(
            f"scheme {scheme!r}: this model is discretised CONSISTENT or UNSHIFTED (Eq. 47 as printed "
            f"belongs to the second-order Eq. 35)"
        )
    raise ConfigurationError(f"scheme {scheme!r} is not derived from a model; use from_theta")


@dataclasses.dataclass(frozen=True, eq=False)
class DiscreteInverse:
    """The linear inverse ``u[k] = theta_phy . phi[k]`` of Eqs. 48-50 (frozen).

    Build it with :meth:`from_reduced`, :meth:`from_coefficients` or :meth:`from_theta`.

    Attributes
    ----------
    Ts
        Sampling period (s).
    scheme
        :class:`InverseScheme`.
    A_prime
        ``A'0..A'3`` (dimensionless), weights of ``pL[k+1], pL[k], pL[k-1], pL[k-2]`` (Eq. 48).
    B_prime
        ``B'0, B'1`` (Pa/%), weights of ``u[k], u[k-1]``.
    D_prime
        ``D'`` (Pa).
    theta_phy
        ``[A'0, A'1, A'2, A'3, -B'1, -D'] / B'0`` (units :data:`THETA_UNITS`), read-only.
    regressor
        Names of the regressor entries, :data:`REGRESSOR`.
    model
        The :class:`~pgnn_casadi.reduce.ReducedModel` or
        :class:`~pgnn_casadi.reduce.ImposedSpeedModel` it was derived from (``None`` if identified).

    Raises
    ------
    StabilityError
        If the recursion in ``u`` is not stable, ``|u_pole| = |B'1 / B'0| >= 1``.
    """

    Ts: float
    scheme: InverseScheme
    A_prime: np.ndarray
    B_prime: np.ndarray
    D_prime: float
    model: ReducedModel | ImposedSpeedModel | None = None
    theta_phy: np.ndarray = dataclasses.field(init=False)
    regressor: tuple[str, ...] = dataclasses.field(init=False, default=REGRESSOR)

    def __post_init__(self) -> None:
        object.__setattr__(self, "Ts", _check_Ts(self.Ts))
        if not isinstance(self.scheme, InverseScheme):
            raise ConfigurationError(f"scheme must be an InverseScheme, got {self.scheme!r}")
        object.__setattr__(self, "A_prime", _ro(self.A_prime, size=4, name="A_prime"))
        object.__setattr__(self, "B_prime", _ro(self.B_prime, size=2, name="B_prime"))
        D = float(self.D_prime)
        if not math.isfinite(D):
            raise ConfigurationError(f"D_prime = {D!r} is not finite")
        object.__setattr__(self, "D_prime", D)
        b0, b1 = self.B_prime
        if b0 == 0.0:
            raise StabilityError(
                "B'0 = 0: the discrete model does not depend on u[k], so it cannot "
                "be solved for u[k]; check B1, B0 of the reduced model"
            )
        pole = -b1 / b0
        if not abs(pole) < 1.0:
            raise StabilityError(
                f"the recursion of the discrete inverse ({self.scheme.value}) in u is unstable: "
                f"u_pole = -B'1/B'0 = {pole:.6g} (|u_pole| >= 1), so u[k] = ... + {pole:.4g} u[k-1] "
                f"would grow without bound. Check the signs of B1, B0 (need B0 Ts / B1 > 0), use a "
                f"different Ts, or (for identified coefficients) more exciting data"
            )
        theta = np.concatenate([self.A_prime, [-b1, -D]]) / b0
        theta.setflags(write=False)
        object.__setattr__(self, "theta_phy", theta)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_coefficients(
        cls,
        *,
        A1: float,
        A0: float,
        B1: float,
        B0: float,
        C: float,
        Ts: float = DEFAULT_TS,
        scheme: InverseScheme = InverseScheme.CONSISTENT,
        model: ReducedModel | None = None,
    ) -> DiscreteInverse:
        """Discretise Eq. 35 with coefficients ``A1, A0, B1, B0, C`` (SI, u in %).

        Examples
        --------
        >>> inv = DiscreteInverse.from_coefficients(A1=1.0, A0=2.0, B1=3.0, B0=4.0, C=5.0, Ts=0.5)
        >>> inv.A_prime.tolist(), inv.B_prime.tolist(), inv.D_prime
        ([2.0, -0.5, -1.5, 1.0], [5.0, -3.0], 2.5)
        """
        Ts = _check_Ts(Ts)
        if not isinstance(scheme, InverseScheme) or scheme is InverseScheme.IDENTIFIED:
            raise ConfigurationError(f"scheme must be CONSISTENT, PAPER or UNSHIFTED, got {scheme!r}")
        vals = {"A1": A1, "A0": A0, "B1": B1, "B0": B0, "C": C}
        for n, v in vals.items():
            if not math.isfinite(float(v)):
                raise ConfigurationError(f"coefficient {n} = {v!r} is not finite")
        A_p, B_p, D_p = _derive(float(A1), float(A0), float(B1), float(B0), float(C), Ts, scheme)
        return cls(Ts=Ts, scheme=scheme, A_prime=A_p, B_prime=B_p, D_prime=D_p, model=model)

    @classmethod
    def from_reduced(
        cls,
        model: ReducedModel,
        *,
        Ts: float = DEFAULT_TS,
        scheme: InverseScheme = InverseScheme.CONSISTENT,
    ) -> DiscreteInverse:
        """Discretise a :class:`~pgnn_casadi.reduce.ReducedModel` (default 4 ms, consistent)."""
        return cls.from_coefficients(
            A1=model.A1, A0=model.A0, B1=model.B1, B0=model.B0, C=model.C, Ts=Ts, scheme=scheme, model=model
        )

    @classmethod
    def from_imposed_speed(
        cls,
        model: ImposedSpeedModel,
        *,
        Ts: float = DEFAULT_TS,
        scheme: InverseScheme = InverseScheme.CONSISTENT,
    ) -> DiscreteInverse:
        """Discretise the first-order rig model ``pL' + a pL = b u + c`` the same way as Eq. 35.

        Backward difference ``s -> (1 - q)/T_s`` times ``T_s``: ``P(q) = (1 - q) + a T_s``,
        ``Q = b T_s``, constant ``c T_s``; ``CONSISTENT`` applies the half-sample shift to the output
        side (``A' = (1 + q) P = [1 + a T_s, a T_s, -1, 0]``, ``B' = [2 b T_s, 0]``, ``D' = 2 c T_s``),
        ``UNSHIFTED`` does not. There is no ``u[k-1]`` term (``u_pole = 0``): the physics layer
        alone is not recurrent. Eq. 47 as printed is for the second-order model only, so ``PAPER``
        is refused.

        Examples
        --------
        >>> from pgnn_casadi.plant import paper_parameters
        >>> from pgnn_casadi.reduce import ImposedSpeedModel
        >>> inv = DiscreteInverse.from_imposed_speed(
        ...     ImposedSpeedModel.from_parameters(paper_parameters(), speed=0.040))
        >>> abs(inv.u_pole), round(float(inv.theta_phy[5]), 4)
        (0.0, 8.7449)
        """
        Ts = _check_Ts(Ts)
        if not isinstance(model, ImposedSpeedModel):
            raise ConfigurationError(f"model must be an ImposedSpeedModel, got {type(model).__name__}")
        if not isinstance(scheme, InverseScheme) or scheme is InverseScheme.IDENTIFIED:
            raise ConfigurationError(f"scheme must be CONSISTENT or UNSHIFTED, got {scheme!r}")
        P = np.array([1.0 + model.a * Ts, -1.0])  # (1 - q) + a Ts
        A_p, B_p, D_p = _discretise(P, np.array([model.b * Ts]), model.c * Ts, Ts, scheme, None)
        return cls(Ts=Ts, scheme=scheme, A_prime=A_p, B_prime=B_p, D_prime=D_p, model=model)

    @classmethod
    def from_theta(
        cls, theta_phy: Any, *, Ts: float, scheme: InverseScheme = InverseScheme.IDENTIFIED
    ) -> DiscreteInverse:
        """An inverse from a parameter vector (normalised to ``B'0 = 1``).

        Examples
        --------
        >>> inv = DiscreteInverse.from_theta([1e-5, -1e-5, 0, 0, 0.5, 1.0], Ts=0.004)
        >>> inv.B_prime.tolist(), inv.D_prime, inv.u_pole
        ([1.0, -0.5], -1.0, 0.5)
        """
        th = _ro(theta_phy, size=6, name="theta_phy")
        return cls(Ts=Ts, scheme=scheme, A_prime=th[:4], B_prime=[1.0, -th[4]], D_prime=-th[5])

    # ------------------------------------------------------------------ properties
    @property
    def u_pole(self) -> float:
        """Pole of the recursion in ``u``: ``-B'1 / B'0`` (``|u_pole| < 1`` by construction)."""
        return float(-self.B_prime[1] / self.B_prime[0])

    @property
    def steady_state_gain(self) -> float:
        """Plant gain implied by the inverse in steady state, ``(B'0 + B'1) / sum(A')`` (Pa per %).

        For the ``consistent`` and ``unshifted`` schemes this equals ``B0 / A0`` of Eq. 35; for
        ``paper`` it is half of it.
        """
        return float(self.B_prime.sum() / self.A_prime.sum())

    @property
    def steady_state_offset(self) -> float:
        """``D' / sum(A')`` (Pa): steady state ``p_L = gain u + offset`` (``C / A0`` if consistent)."""
        return float(self.D_prime / self.A_prime.sum())

    # ------------------------------------------------------------------ evaluation
    def evaluate(self, phi: Any) -> np.ndarray | float:
        """``u[k] = theta_phy . phi[k]`` for one regressor ``(6,)`` or a matrix ``(N, 6)``.

        Examples
        --------
        >>> inv = DiscreteInverse.from_theta([1e-5, -1e-5, 0, 0, 0.5, 1.0], Ts=0.004)
        >>> inv.evaluate([2e6, 1e6, 0.0, 0.0, 10.0, 1.0])
        16.0
        """
        X = np.asarray(phi, dtype=float)
        if X.shape[-1] != 6:
            raise ConfigurationError(f"regressor must have 6 entries {REGRESSOR}, got shape {X.shape}")
        out = X @ self.theta_phy
        return float(out) if out.ndim == 0 else out

    def run(self, pL: Any, *, u_init: float) -> np.ndarray:
        """Run the inverse as a feedforward: ``u[k]`` from ``pL`` with its *own* ``u[k-1]``.

        Parameters
        ----------
        pL
            Load-pressure series (Pa), ``pL[0..N-1]`` (e.g. the reference ``F_ref / A_bar``).
        u_init
            ``u[1]``, the opening before the first computed sample (%).

        Returns
        -------
        ndarray
            ``u`` aligned with ``pL``: ``u[0]`` and ``u[N-1]`` are NaN (their regressors would need
            ``pL[-2]``, ``pL[N]``), ``u[1] = u_init``, ``u[2..N-2]`` computed.
        """
        p = np.asarray(pL, dtype=float).ravel()
        if p.size < 4:
            raise ConfigurationError(f"need at least 4 load-pressure samples, got {p.size}")
        th = self.theta_phy
        u = np.full(p.size, np.nan)
        u[1] = float(u_init)
        for k in range(2, p.size - 1):
            u[k] = th[0] * p[k + 1] + th[1] * p[k] + th[2] * p[k - 1] + th[3] * p[k - 2] + th[4] * u[k - 1] + th[5]
        return u

    def function(self) -> ca.Function:
        """Named Function ``inverse_step(pL[4], u_prev) -> u`` (``pL = [pL[k+1], .., pL[k-2]]``).

        Examples
        --------
        >>> DiscreteInverse.from_theta([1e-5, -1e-5, 0, 0, 0.5, 1.0], Ts=0.004).function()
        Function(inverse_step:(pL[4],u_prev)->(u) SXFunction)
        """
        pl = ca.SX.sym("pL", 4)
        up = ca.SX.sym("u_prev")
        th = self.theta_phy
        u = ca.dot(ca.DM(th[:4]), pl) + float(th[4]) * up + float(th[5])
        return ca.Function("inverse_step", [pl, up], [u], ["pL", "u_prev"], ["u"])

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready dict (SI) with the keys of ``pgnn-fit linearize --json`` ``"discrete"``."""
        return {
            "Ts": self.Ts,
            "scheme": self.scheme.value,
            "A_prime": self.A_prime.tolist(),
            "B_prime": self.B_prime.tolist(),
            "D_prime": self.D_prime,
            "theta_phy": self.theta_phy.tolist(),
            "regressor": list(self.regressor),
            "u_pole": self.u_pole,
            "steady_state_gain": self.steady_state_gain,
            "steady_state_offset": self.steady_state_offset,
        }


# ---------------------------------------------------------------------------------- regressors
@dataclasses.dataclass(frozen=True, eq=False)
class RegressorSet:
    """Regressors ``phi[k]`` (Eq. 50) and targets ``u[k]`` built from sampled series.

    Attributes
    ----------
    phi
        ``(N, 6)``: rows ``[pL[k+1], pL[k], pL[k-1], pL[k-2], u[k-1], 1]`` (Pa, %, 1).
    target
        ``(N,)``: ``u[k]`` (%).
    k
        ``(N,)`` sample index ``k`` of each row in the original series.
    names
        :data:`REGRESSOR`.
    """

    phi: np.ndarray
    target: np.ndarray
    k: np.ndarray
    names: tuple[str, ...] = REGRESSOR

    def __post_init__(self) -> None:
        for n in ("phi", "target"):
            a = np.array(getattr(self, n), dtype=float, copy=True)
            a.setflags(write=False)
            object.__setattr__(self, n, a)
        k = np.array(self.k, dtype=int, copy=True)
        k.setflags(write=False)
        object.__setattr__(self, "k", k)

    def __len__(self) -> int:
        return int(self.target.size)


def regressor_matrix(pL: Any, u: Any, *, valid: Any = None) -> RegressorSet:
    """Build ``phi[k] = [pL[k+1], pL[k], pL[k-1], pL[k-2], u[k-1], 1]`` and targets ``u[k]``.

    Parameters
    ----------
    pL
        Load pressure ``p_A - p_B`` per sample (Pa), ``(N,)``.
    u
        Valve opening per sample (%), ``(N,)``; ``u[k]`` is held over ``[k T_s, (k+1) T_s)``.
    valid
        Optional boolean mask per sample (e.g. positive piston speed): a row ``k`` is kept only
        when samples ``k-2 .. k+1`` are all valid, so no regressor straddles a gap.

    Returns
    -------
    RegressorSet
        Rows for ``k = 2 .. N-2`` (where all entries exist) that pass ``valid``.

    Raises
    ------
    ConfigurationError
        If the series differ in length, are shorter than 4 samples, or contain NaN.

    Examples
    --------
    >>> r = regressor_matrix([10.0, 11.0, 12.0, 13.0, 14.0], [0.0, 1.0, 2.0, 3.0, 4.0])
    >>> r.k.tolist(), r.phi[0].tolist(), r.target.tolist()
    ([2, 3], [13.0, 12.0, 11.0, 10.0, 1.0, 1.0], [2.0, 3.0])
    """
    p = np.asarray(pL, dtype=float).ravel()
    uu = np.asarray(u, dtype=float).ravel()
    if p.size != uu.size:
        raise ConfigurationError(f"pL and u must have the same length, got {p.size} and {uu.size}")
    if p.size < 4:
        raise ConfigurationError(f"need at least 4 samples to build a regressor, got {p.size}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(uu))):
        raise ConfigurationError(
            "pL or u contains NaN or infinite values; drop or mask them (valid=...) before building regressors"
        )
    k = np.arange(2, p.size - 1)
    if valid is not None:
        m = np.asarray(valid, dtype=bool).ravel()
        if m.size != p.size:
            raise ConfigurationError(f"valid mask has {m.size} entries, the series {p.size}")
        keep = m[k - 2] & m[k - 1] & m[k] & m[k + 1]
        k = k[keep]
    phi = np.column_stack([p[k + 1], p[k], p[k - 1], p[k - 2], uu[k - 1], np.ones(k.size)])
    return RegressorSet(phi=phi.reshape(-1, 6), target=uu[k], k=k)


# ---------------------------------------------------------------------------------- identification
@dataclasses.dataclass(frozen=True, eq=False)
class InverseFit:
    """Least-squares identification of ``theta_phy`` (the "Physical Model (ID)" of Table 6).

    Attributes
    ----------
    inverse
        :class:`DiscreteInverse` with ``scheme = IDENTIFIED`` (``B'0 = 1``).
    n_rows
        Number of regressor rows used.
    rms
        RMS one-step residual ``u[k] - theta . phi[k]`` (%).
    mse
        Mean squared residual (%^2).
    theta_std
        Standard errors of ``theta_phy`` (same units), from ``s^2 (Phi^T Phi)^-1``.
    condition_number
        Condition number of the column-scaled regressor matrix.
    """

    inverse: DiscreteInverse
    n_rows: int
    rms: float
    mse: float
    theta_std: np.ndarray
    condition_number: float

    @property
    def theta_phy(self) -> np.ndarray:
        """Shortcut for ``inverse.theta_phy``."""
        return self.inverse.theta_phy


def identify_theta(pL: Any, u: Any, *, Ts: float = DEFAULT_TS, valid: Any = None) -> InverseFit:
    """Ordinary linear least squares ``min ||Phi theta - u||^2`` on the regressors of Eq. 50.

    Columns are scaled to unit RMS before solving (pressures are ~1e6 Pa, openings ~10 %).

    Raises
    ------
    IdentificationError
        If there are fewer than 12 rows, or the regressors are rank-deficient (no excitation).
    StabilityError
        If the identified recursion in ``u`` is unstable.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> pL = rng.normal(2e6, 1e5, 200)
    >>> theta = np.array([2e-5, -1e-5, -5e-6, 1e-6, 0.3, 1.0])
    >>> u = np.zeros(200); u[1] = 5.0
    >>> for k in range(2, 199):
    ...     u[k] = theta @ [pL[k + 1], pL[k], pL[k - 1], pL[k - 2], u[k - 1], 1.0]
    >>> fit = identify_theta(pL, u, Ts=0.004)
    >>> bool(np.allclose(fit.theta_phy, theta, rtol=1e-6)), fit.n_rows
    (True, 197)
    """
    Ts = _check_Ts(Ts)
    reg = regressor_matrix(pL, u, valid=valid)
    n = len(reg)
    if n < 12:
        raise IdentificationError(
            f"only {n} regressor rows (need >= 12): give a longer series or a less restrictive valid mask"
        )
    Phi, y = reg.phi, reg.target
    scale = np.sqrt(np.mean(Phi**2, axis=0))
    scale[scale == 0] = 1.0
    Z = Phi / scale
    sol, _, rank, sv = np.linalg.lstsq(Z, y, rcond=None)
    if rank < 6:
        raise IdentificationError(
            f"the regressor matrix has rank {rank} < 6: the data do not excite all of "
            f"{', '.join(REGRESSOR)} (e.g. constant u or pL); use a varying excitation"
        )
    theta = sol / scale
    resid = y - Phi @ theta
    mse = float(np.mean(resid**2))
    dof = max(n - 6, 1)
    s2 = float(resid @ resid) / dof
    cov_z = s2 * np.linalg.inv(Z.T @ Z)
    std = np.sqrt(np.clip(np.diag(cov_z), 0.0, None)) / scale
    std.setflags(write=False)
    inv = DiscreteInverse.from_theta(theta, Ts=Ts)
    return InverseFit(
        inverse=inv, n_rows=n, rms=math.sqrt(mse), mse=mse, theta_std=std, condition_number=float(sv[0] / sv[-1])
    )


def identify_theta_from_trajectory(tr: Trajectory, *, positive_speed: bool = True) -> InverseFit:
    """:func:`identify_theta` on a logged :class:`~pgnn_casadi.sim.Trajectory`.

    Uses ``p_L = p_A - p_B`` (columns ``pA_bar``, ``pB_bar``) and ``u_pct``, ``T_s`` from the time
    column; with ``positive_speed`` only rows whose four samples have ``v > 0`` (column
    ``v_mm_s``) are used, as in the paper's Sec. 3.1.2.

    Raises
    ------
    IdentificationError
        If a needed column is missing.
    """
    need = ["pA_bar", "pB_bar", "u_pct"] + (["v_mm_s"] if positive_speed else [])
    missing = [c for c in need if c not in tr]
    if missing:
        raise IdentificationError(
            f"log lacks column(s) {', '.join(missing)} needed to identify theta_phy"
            + ("; pass positive_speed=False to use every sample" if missing == ["v_mm_s"] else "")
        )
    pL = tr.si("pA") - tr.si("pB")
    valid = tr.si("v") > 0 if positive_speed else None
    return identify_theta(pL, tr.si("u"), Ts=1.0 / tr.fs, valid=valid)
