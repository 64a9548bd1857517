"""Round-trip check of the exported CasADi feedforward against the torch model it came from.

:func:`verify_export` compares the exported ``ff_step`` with the torch model rebuilt from its state
dict, once in the dtype it was trained in and once as a float64 copy. :class:`TorchFeedforward` is an
independent torch re-implementation of each model's forward pass in physical units, built from the
torch state dict (not from the spec's layers): only the input and output scaling are taken from the
spec (they are statistics of the training data, not weights).
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from ..errors import ArtefactError, ExportError
from ..feedforward import Activation, FeedforwardKind, FeedforwardSpec
from ._artefact import load_model
from ._train import TrainedModel

__all__ = ["ExportCheck", "TorchFeedforward", "random_inputs", "verify_export"]


# ----------------------------------------------------------------------------- torch side
def _pgnn_u_min(spec: FeedforwardSpec, theta_adj: np.ndarray, b_phy: float) -> float:
    """The target's ``u_min`` of a PGNN, recovered from the spec's physical constant.

    The learning stage folds ``u_min`` into ``theta_phy[5] = theta_adj[5] u_range + u_min + u_range
    b_phy - sum_i theta_i m_i`` with ``theta_i = theta_adj_i u_range / S_i`` (inverse of Eq. 52).
    """
    u_range = spec.output_scale
    theta = theta_adj[:5] * u_range / spec.input_scale
    return float(spec.theta_phy[5] - theta_adj[5] * u_range - u_range * b_phy + theta @ spec.input_offset)


class TorchFeedforward:
    """The torch forward pass of a trained model in physical units, rebuilt from its state dict.

    Parameters
    ----------
    model
        A trained model (from the learning stage or :func:`~pgnn_casadi.learn.load_model`).
    dtype
        ``"trained"`` (default: the dtype of the stored weights, float32 for the recurrent models,
        float64 for the benchmark NN) or ``"float64"`` (a float64 copy of the same weights).

    Notes
    -----
    Per kind (``z`` = scaled inputs, computed in float64 and then cast to ``dtype`` as in training):

    * PGNN: ``u = u_min + u_range (theta . [z, 1] + b_phy + net(z))`` (Eqs. 51-53),
    * standalone NN: ``u = u_min + u_range net(z)``,
    * benchmark NN: ``u = y_c + y_s net(z)`` (MATLAB's mapminmax on v [mm/s] and F [kN], which the
      spec folds into the SI scaling),
    * physical model: ``u = theta_phy . [x, 1]``.
    """

    def __init__(self, model: TrainedModel, *, dtype: str = "trained") -> None:
        import torch

        self._torch = torch
        spec = model.spec
        self.spec = spec
        self.kind = model.kind
        if dtype not in ("trained", "float64"):
            raise ExportError(f"dtype must be 'trained' or 'float64', got {dtype!r}")
        state = dict(model.state)
        if self.kind is FeedforwardKind.PHYSICAL:
            self.dtype = torch.float64
            self._theta = torch.tensor(np.asarray(spec.theta_phy), dtype=torch.float64)
            return
        prefix = "net." if self.kind in (FeedforwardKind.PGNN, FeedforwardKind.STANDALONE_NN) else ""
        weights = sorted(
            (k for k in state if k.startswith(prefix) and k.endswith(".weight")),
            key=lambda k: int(k[len(prefix) :].split(".")[0]),
        )
        if not weights:
            raise ArtefactError(
                f"{self.kind.value} model: the torch state has no weights "
                f"(keys {sorted(state)}); re-train or re-save the model"
            )
        trained = np.asarray(state[weights[0]]).dtype
        self.dtype = torch.float64 if dtype == "float64" or trained == np.float64 else torch.float32
        act = spec.layers[0].activation if spec.layers else Activation.TANH
        layers: list[torch.nn.Module] = []
        for i, wk in enumerate(weights):
            W = torch.tensor(np.asarray(state[wk]), dtype=self.dtype)
            b = torch.tensor(np.asarray(state[wk[: -len("weight")] + "bias"]), dtype=self.dtype)
            lin = torch.nn.Linear(W.shape[1], W.shape[0], dtype=self.dtype)
            with torch.no_grad():
                lin.weight.copy_(W)
                lin.bias.copy_(b)
            layers.append(lin)
            if i < len(weights) - 1:
                layers.append(
                    {
                        Activation.TANH: torch.nn.Tanh(),
                        Activation.RELU: torch.nn.ReLU(),
                        Activation.LINEAR: torch.nn.Identity(),
                    }[act]
                )
        self.net = torch.nn.Sequential(*layers).eval()
        if self.kind is FeedforwardKind.PGNN:
            self._theta = torch.tensor(np.asarray(state["theta"]), dtype=self.dtype)
            self._b_phy = torch.tensor(float(np.asarray(state["b_phy"])), dtype=self.dtype)
            self._u_min = _pgnn_u_min(
                spec, np.asarray(state["theta"], dtype=float), float(np.asarray(state["b_phy"], dtype=float))
            )
        elif self.kind is FeedforwardKind.STANDALONE_NN:
            self._u_min = spec.output_offset

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """``u_ff`` (float64 numpy) for inputs ``x`` of shape ``(n, n_in)`` in SI (u in %)."""
        torch = self._torch
        X = np.atleast_2d(np.asarray(x, dtype=float))
        if X.shape[1] != self.spec.n_inputs:
            raise ExportError(f"expected {self.spec.n_inputs} inputs ({', '.join(self.spec.input_names)})")
        with torch.no_grad():
            if self.kind is FeedforwardKind.PHYSICAL:
                xt = torch.tensor(X, dtype=torch.float64)
                return (xt @ self._theta[:5] + self._theta[5]).numpy()
            z = (X - self.spec.input_offset) / self.spec.input_scale
            if self.kind is FeedforwardKind.BENCHMARK_NN:
                y = self.net(torch.tensor(z, dtype=self.dtype))[:, 0].double().numpy()
                return self.spec.output_offset + self.spec.output_scale * y
            z6 = torch.tensor(np.column_stack([z, np.ones(len(z))]), dtype=self.dtype)
            y = self.net(z6[:, :5])[:, 0]
            if self.kind is FeedforwardKind.PGNN:
                y = z6 @ self._theta + self._b_phy + y
            return self._u_min + self.spec.output_scale * y.double().numpy()


# ----------------------------------------------------------------------------- round-trip check
def random_inputs(spec: FeedforwardSpec, n: int, *, seed: int = 0, spread: float = 3.0) -> np.ndarray:
    """``n`` random inputs ``x = offset + scale z`` with ``z`` uniform in ``[-spread, spread]``.

    This covers the training domain (the scaled inputs of the training rows lie within about
    ``[-2, 2]`` for z-scored and ``[0, 1]`` for min-max scaled columns) and beyond it.
    """
    rng = np.random.default_rng(seed)
    z = rng.uniform(-spread, spread, (int(n), spec.n_inputs))
    return spec.input_offset + spec.input_scale * z


@dataclasses.dataclass(frozen=True)
class ExportCheck:
    """Agreement of the exported CasADi ``ff_step`` with the torch model (u in %).

    Attributes
    ----------
    kind
        The model kind.
    n
        Number of random inputs.
    torch_dtype
        dtype of the weights as trained (``"float32"`` or ``"float64"``).
    max_abs_trained, max_rel_trained
        Largest absolute (%) and relative (``|du| / max(1, |u|)``) difference to the torch model
        evaluated in its trained dtype.
    max_abs_float64
        Largest absolute difference (%) to a float64 copy of the torch model.
    tol_trained, tol_float64
        Tolerances (absolute, %): 1e-6 and 1e-12 by default.
    u_range
        ``(min, max)`` of the exported outputs over the sample (%), for scale.
    """

    kind: str
    n: int
    torch_dtype: str
    max_abs_trained: float
    max_rel_trained: float
    max_abs_float64: float
    tol_trained: float
    tol_float64: float
    u_range: tuple[float, float]

    @property
    def passed(self) -> bool:
        """Both tolerances met."""
        return self.max_abs_trained <= self.tol_trained and self.max_abs_float64 <= self.tol_float64

    def to_dict(self) -> dict[str, object]:
        """JSON-ready dict."""
        d = dataclasses.asdict(self)
        d["u_range"] = list(self.u_range)
        d["passed"] = self.passed
        return d


def verify_export(
    model: TrainedModel | str | os.PathLike[str],
    *,
    n: int = 10_000,
    seed: int = 0,
    tol_trained: float = 1e-6,
    tol_float64: float = 1e-12,
) -> ExportCheck:
    """Compare the exported ``ff_step`` with the torch model on ``n`` random inputs.

    ``model`` is a :class:`~pgnn_casadi.learn.TrainedModel` or a model directory. The CasADi side
    is evaluated with ``ff_step.map(n)`` (one call); the torch side by :class:`TorchFeedforward`.
    Returns the measured differences; check :attr:`ExportCheck.passed`.
    """
    tm = load_model(model) if not isinstance(model, TrainedModel) else model
    spec = tm.spec
    X = random_inputs(spec, n, seed=seed)
    f = spec.step_function()
    if spec.recurrent:
        u_cas = np.array(f.map(n)(X[:, :4].T, X[:, 4][None, :])[0]).ravel()
    else:
        u_cas = np.array(f.map(n)(X[:, 0][None, :], X[:, 1][None, :])[0]).ravel()
    t_trained = TorchFeedforward(tm)
    t64 = TorchFeedforward(tm, dtype="float64")
    u_tr = t_trained(X)
    u_64 = t64(X)
    d_tr = np.abs(u_cas - u_tr)
    return ExportCheck(
        kind=tm.kind.value,
        n=int(n),
        torch_dtype=str(t_trained.dtype).replace("torch.", ""),
        max_abs_trained=float(d_tr.max()),
        max_rel_trained=float(np.max(d_tr / np.maximum(1.0, np.abs(u_tr)))),
        max_abs_float64=float(np.abs(u_cas - u_64).max()),
        tol_trained=tol_trained,
        tol_float64=tol_float64,
        u_range=(float(u_cas.min()), float(u_cas.max())),
    )
