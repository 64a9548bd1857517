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
    """Where the PGNN's fixed physics layer θ* comes from (values are the CLI and artefact names)."""

    #: the discrete inverse of the paper's reduced model (Eqs. 35, 46-50): the cylinder pushing the material
    DERIVED = "derived"
    #: the same with Eq. 25's integration constant kept (the material's yield offset)
    DERIVED_YIELD_OFFSET = "derived_yield_offset"
    #: linear least squares on the training rows (the LS physical model's θ)
    IDENTIFIED = "identified"
    #: the rig's own first-order reduction: the speed is imposed by cylinder 2 (:class:`ImposedSpeedModel`)
    RIG = "rig"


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
    """

    source: PhysicsSource
    theta_phy: np.ndarray
    Ts: float
    scheme: InverseScheme | None = None
    speed_m_s: float | None = None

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
    >>> layer = physics_layer(PhysicsSource.DERIVED, paper_parameters(), Ts=0.004)
    >>> layer.theta_phy.shape, layer.record()["physics"]
    ((6,), 'derived')
    """
    if source is PhysicsSource.IDENTIFIED:
        if data is None:
            raise ConfigurationError("an identified physics layer needs the training rows (data=...)")
        from ._train import fit_physical_model

        return PhysicsLayer(source, fit_physical_model(data, Ts=Ts).spec.theta_phy, Ts)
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
    inv = DiscreteInverse.from_reduced(reduced, Ts=Ts, scheme=scheme)
    return PhysicsLayer(source, inv.theta_phy, Ts, scheme)
