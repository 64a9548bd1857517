"""The PGNN's fixed physics layer θ* (Eqs. 49-51): where it comes from, and its artefact record.

One decision, used by ``pgnn-fit train`` and by the pipeline alike: :func:`physics_layer` turns a
:class:`PhysicsSource` and the plant into a :class:`PhysicsLayer` (θ*, and the entries that go into
the model's ``artefact.json`` ``plant`` record, whose strings are part of the artefact format).
"""

from __future__ import annotations

import dataclasses
import enum
from typing import Any

import numpy as np

from ..errors import ConfigurationError
from ..plant import ParameterSet
from ..reduce import DiscreteInverse, ImposedSpeedModel, InverseScheme, ReducedModel, VelocityRelation
from ._data import RegressionData

__all__ = ["PhysicsLayer", "PhysicsSource", "physics_layer"]


class PhysicsSource(enum.Enum):
    """Where the PGNN's fixed physics layer θ* comes from (values are the CLI and artefact names).

    ``"derived"``, the earlier name of :attr:`PAPER`, is still accepted.
    """

    #: the rig's own first-order reduction: the speed is imposed by cylinder 2 (:class:`ImposedSpeedModel`;
    #: the default: it describes data recorded on a rig whose second cylinder moves at a set speed)
    RIG = "rig"
    #: the discrete inverse of the paper's reduced model (Eqs. 35, 46-50): the cylinder pushing the
    #: material, with the parameter set's ``tau_ext`` (Fig. 4's 2 ms in the ``paper`` set)
    PAPER = "paper"
    #: the same with ``tau_ext`` chosen so that Table 3's operating point is an equilibrium of Eq. 35
    #: (:meth:`~pgnn_casadi.reduce.ReducedModel.consistent_tau_ext`, 0.443 ms for the ``paper`` set)
    PAPER_CONSISTENT_TAU = "paper_consistent_tau"
    #: the paper's layer with Eq. 25's integration constant kept (the material's yield offset)
    DERIVED_YIELD_OFFSET = "derived_yield_offset"
    #: linear least squares on the training rows (the LS physical model's θ)
    IDENTIFIED = "identified"

    @classmethod
    def _missing_(cls, value: object) -> PhysicsSource | None:
        return cls.PAPER if value == "derived" else None


@dataclasses.dataclass(frozen=True)
class PhysicsLayer:
    """θ* of a PGNN and where it came from.

    Attributes
    ----------
    source
        The :class:`PhysicsSource`.
    theta_phy
        θ* over the regressor ``[pL[k+1], pL[k], pL[k-1], pL[k-2], u[k-1], 1]`` (SI, u in %).
    Ts
        Sampling period (s) it was discretised for.
    scheme
        Discretisation of a derived layer (``None`` for an identified one).
    speed_m_s
        The imposed speed of a rig layer (``None`` otherwise).
    tau_ext_s
        The material time constant of a layer from the paper's reduction (``None`` otherwise).
    """

    source: PhysicsSource
    theta_phy: np.ndarray
    Ts: float
    scheme: InverseScheme | None = None
    speed_m_s: float | None = None
    tau_ext_s: float | None = None

    @property
    def steady_slope_pct_per_bar(self) -> float:
        """Steady-state sensitivity of the layer's opening to the load pressure (%/bar).

        At a constant ``pL`` the recursion settles at ``u = (sum(theta[:4]) pL + theta[5]) / (1 -
        theta[4])``; this is its slope (``inf`` for a layer with ``theta[4] = 1``).

        Examples
        --------
        >>> layer = PhysicsLayer(PhysicsSource.RIG, np.array([1e-6, 0, 0, 0, 0.5, 0.0]), 0.004)
        >>> round(layer.steady_slope_pct_per_bar, 6)
        0.2
        """
        th = np.asarray(self.theta_phy, dtype=float)
        den = 1.0 - float(th[4])
        return float(th[:4].sum()) * 1e5 / den if den != 0 else float("inf")

    def record(self, *, trainable: bool = False) -> dict[str, Any]:
        """The physics entries of the model's ``plant`` record (``trainable``: Eq. 44 frees θ).

        Examples
        --------
        >>> layer = PhysicsLayer(PhysicsSource.RIG, np.zeros(6), 0.004, InverseScheme.CONSISTENT, 0.04)
        >>> layer.record()
        {'physics': 'rig', 'scheme': 'consistent', 'speed_m_s': 0.04}
        """
        out: dict[str, Any] = {"physics": self.source.value + ("_eq44_trainable" if trainable else "")}
        if self.scheme is not None:
            out["scheme"] = self.scheme.value
        if self.speed_m_s is not None:
            out["speed_m_s"] = self.speed_m_s
        if self.tau_ext_s is not None:
            out["tau_ext_s"] = self.tau_ext_s
        return out


def physics_layer(
    source: PhysicsSource,
    params: ParameterSet,
    *,
    Ts: float,
    data: RegressionData | None = None,
    scheme: InverseScheme = InverseScheme.CONSISTENT,
    speed: float | None = None,
) -> PhysicsLayer:
    """θ* for a PGNN from ``source``.

    Parameters
    ----------
    source
        Where θ* comes from.
    params
        The plant's parameter set (derived and rig layers).
    Ts
        Sampling period (s).
    data
        The training rows (needed by :attr:`PhysicsSource.IDENTIFIED`).
    scheme
        Discretisation of a derived layer (``PAPER``: Eq. 47 as printed).
    speed
        The speed cylinder 2 imposes (m/s; needed by :attr:`PhysicsSource.RIG`).

    Raises
    ------
    ConfigurationError
        If the source needs ``data`` or ``speed`` and it is missing, or a first-order rig layer is
        asked for Eq. 47's second-order scheme.

    Examples
    --------
    >>> from pgnn_casadi.plant import paper_parameters
    >>> layer = physics_layer(PhysicsSource.PAPER, paper_parameters(), Ts=0.004)
    >>> layer.theta_phy.shape, layer.record()["physics"]
    ((6,), 'paper')
    """
    if source is PhysicsSource.IDENTIFIED:
        if data is None:
            raise ConfigurationError("an identified physics layer needs the training rows (data=...)")
        from ._train import ContractionGuard, fit_physical_model

        # the layer's weight on u[k-1] at most the guard's training target, so that the network on
        # top of it keeps a margin to the certificate's target (at 0.98 the certificate's fallback
        # has to remove the network's dependence on u[k-1] altogether)
        fit = fit_physical_model(data, Ts=Ts, max_u_weight=ContractionGuard().target)
        return PhysicsLayer(source, fit.spec.theta_phy, Ts)
    if source is PhysicsSource.RIG:
        if scheme is InverseScheme.PAPER:
            raise ConfigurationError(
                "--physics rig is first order; Eq. 47 as printed (--scheme paper) is for the second-order Eq. 35"
            )
        if speed is None:
            raise ConfigurationError("a rig physics layer needs the speed cylinder 2 imposes (--speed)")
        inv = DiscreteInverse.from_imposed_speed(ImposedSpeedModel.from_parameters(params, speed=speed), Ts=Ts)
        return PhysicsLayer(source, inv.theta_phy, Ts, scheme, float(speed))
    relation = VelocityRelation.YIELD_OFFSET if source is PhysicsSource.DERIVED_YIELD_OFFSET else None
    reduced = (
        ReducedModel.from_parameters(params)
        if relation is None
        else ReducedModel.from_parameters(params, velocity_relation=relation)
    )
    tau = None
    if source is PhysicsSource.PAPER_CONSISTENT_TAU:
        tau = reduced.consistent_tau_ext()
        reduced = ReducedModel.from_parameters(dataclasses.replace(params, tau_ext=tau))
    inv = DiscreteInverse.from_reduced(reduced, Ts=Ts, scheme=scheme)
    return PhysicsLayer(source, inv.theta_phy, Ts, scheme, tau_ext_s=tau if tau is not None else params.tau_ext)
