"""Scaling of Sec. 3.1.2 and the physics layer in scaled space (Eq. 52).

z-score for the four load-pressure terms, min-max to [0, 1] for ``u[k-1]`` and for the target
``u[k]``, the constant unscaled; every statistic from the training rows only.

Examples
--------
>>> import numpy as np
>>> phi = np.array([[1.0, 2, 3, 4, 10, 1], [3.0, 4, 5, 6, 20, 1]])
>>> s = RegressorScaling.fit(phi, np.array([10.0, 30.0]))
>>> s.S.tolist(), s.m.tolist()
([1.0, 1.0, 1.0, 1.0, 10.0, 1.0], [2.0, 3.0, 4.0, 5.0, 10.0, 0.0])
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import ConfigurationError

__all__ = ["RegressorScaling", "physics_layer_scaled"]


@dataclasses.dataclass(frozen=True, eq=False)
class RegressorScaling:
    """``z = (phi - m) / S`` per column and ``y = (u - u_min) / u_range``.

    Attributes
    ----------
    S, m
        Scale and offset of the six regressor columns (std / mean for the pressures, range /
        minimum for ``u[k-1]``, 1 / 0 for the constant).
    u_min, u_range
        Min-max scaling of the target.
    """

    S: np.ndarray
    m: np.ndarray
    u_min: float
    u_range: float

    @classmethod
    def fit(cls, phi_train: np.ndarray, u_train: np.ndarray) -> RegressorScaling:
        """Statistics of the training rows (population std, like scikit-learn's StandardScaler)."""
        mean = phi_train[:, :4].mean(axis=0)
        std = phi_train[:, :4].std(axis=0)
        lo, hi = float(phi_train[:, 4].min()), float(phi_train[:, 4].max())
        ulo, uhi = float(u_train.min()), float(u_train.max())
        if np.any(std <= 0) or hi <= lo or uhi <= ulo:
            raise ConfigurationError("training rows do not vary: cannot scale (constant column)")
        S = np.concatenate([std, [hi - lo, 1.0]])
        m = np.concatenate([mean, [lo, 0.0]])
        return cls(S, m, ulo, uhi - ulo)

    def x(self, phi: np.ndarray) -> np.ndarray:
        """Scaled regressor rows (the constant column stays 1)."""
        return (phi - self.m) / self.S

    def y(self, u: np.ndarray) -> np.ndarray:
        """Scaled target."""
        return (u - self.u_min) / self.u_range

    def u(self, y: np.ndarray) -> np.ndarray:
        """Target back in %."""
        return self.u_min + self.u_range * y


def physics_layer_scaled(theta_phy: np.ndarray, scaling: RegressorScaling) -> tuple[np.ndarray, float]:
    """Eq. 52: ``theta_adj = theta* . S / u_range`` and ``b_phy = (theta* . m - u_min) / u_range``.

    Then ``theta_adj . z + b_phy = (theta* . phi - u_min) / u_range`` for ``z = (phi - m) / S``.
    """
    theta = np.asarray(theta_phy, dtype=float)
    adj = theta * scaling.S / scaling.u_range
    b = (float(theta @ scaling.m) - scaling.u_min) / scaling.u_range
    return adj, b
