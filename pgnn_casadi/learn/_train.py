"""Training of the four feedforward models of Sec. 3.1 in torch.

* :func:`train_pgnn` -- Eqs. 51-54: fixed physics layer (Eq. 52) + correction branch 2 x 16 tanh,
  Adam (lr 1e-3), 70 epochs, batch 32, L2 on the correction weights (lambda_NN = 1e-5). Options: the
  full regulariser of Eq. 44 (:class:`Eq44Regularizer`, theta_phy trainable and pulled to theta*),
  and a contraction guard (:class:`ContractionGuard`) that keeps the certified bound on
  ``|du[k]/du[k-1]|`` below a target.
* :func:`train_standalone_nn` -- same regressor and training, 2 x 32 tanh, no physics layer.
* :func:`train_benchmark_nn` -- inputs v [mm/s], F [kN], 2 x 32 ReLU, Levenberg-Marquardt with the
  schedule of Table 5 (mu 1e-3, x0.1 / x10, minimum gradient 1e-7, 500 epochs), inputs and output
  mapped to [-1, 1] (MATLAB's mapminmax, as the paper's trainlm workflow does); optionally Adam on the
  same net for comparison.
* :func:`fit_physical_model` -- theta_phy by ordinary linear least squares on phi[k] (the "Physical
  Model (ID)" of Table 6).

Every result is a :class:`TrainedModel` holding a framework-free
:class:`~pgnn_casadi.feedforward.FeedforwardSpec` (float64 copy of the float32 torch weights), the
torch state, loss curves and metrics. MSEs are reported with u in % (unit %^2), on the chronological
validation part.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
import warnings
from collections.abc import Callable, Iterator

import numpy as np
import torch

from ..errors import ConfigurationError, ContractionWarning
from ..feedforward import (
    BENCHMARK_INPUTS,
    RECURRENT_INPUTS,
    Activation,
    DenseLayer,
    FeedforwardKind,
    FeedforwardSpec,
)
from ._data import BenchmarkData, RegressionData
from ._scaling import RegressorScaling, physics_layer_scaled

__all__ = [
    "PAPER_TABLE6_MSE",
    "Eq44Regularizer",
    "ContractionGuard",
    "TrainingSettings",
    "LMSettings",
    "TrainedModel",
    "train_pgnn",
    "train_standalone_nn",
    "train_benchmark_nn",
    "fit_physical_model",
    "contraction_metrics",
    "build_mlp",
    "STANDALONE_SETTINGS",
    "warn_if_not_contracting",
]


#: Table 6 of the paper: MSE (u in %, read as %^2) of the identified physical model, the standalone NN
#: and the PGNN, keyed as the models are named in ``summary.json``.
PAPER_TABLE6_MSE: dict[str, float] = {"physical_id": 2.49e-2, "standalone_nn": 2.42e-2, "pgnn": 2.33e-2}


@dataclasses.dataclass(frozen=True)
class Eq44Regularizer:
    """Full Eq. 44: theta_phy trainable (in scaled space), ``lambda_phy ||theta - theta*||^2`` plus
    ``lambda_nn ||W_NN||^2``."""

    lambda_phy: float = 1e-2
    lambda_nn: float = 1e-5


@dataclasses.dataclass(frozen=True)
class ContractionGuard:
    """Penalty ``weight * max(0, bound - target)^2`` on the certified bound during training."""

    target: float = 0.9
    weight: float = 10.0


@dataclasses.dataclass(frozen=True)
class TrainingSettings:
    """Adam training of the recurrent models (defaults: the paper's PGNN settings).

    Attributes
    ----------
    epochs, batch_size, lr
        Adam settings (70, 32, 1e-3).
    lambda_nn
        L2 weight on the network's weight matrices (Eq. 54).
    hidden, activation
        Hidden layer sizes and activation of the network part.
    seed
        Seed of the initial weights and the batch order.
    regularizer
        ``None`` for Eq. 54 (physics fixed) or an :class:`Eq44Regularizer`.
    contraction
        ``None`` or a :class:`ContractionGuard`.
    """

    epochs: int = 70
    batch_size: int = 32
    lr: float = 1e-3
    lambda_nn: float = 1e-5
    hidden: tuple[int, ...] = (16, 16)
    activation: Activation = Activation.TANH
    seed: int = 0
    regularizer: Eq44Regularizer | None = None
    contraction: ContractionGuard | None = None

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0:
            raise ConfigurationError("epochs and batch_size must be >= 1 and lr > 0")


#: The paper's standalone NN: 2 x 32 tanh, otherwise the PGNN's settings.
STANDALONE_SETTINGS = TrainingSettings(hidden=(32, 32))


@dataclasses.dataclass(frozen=True)
class LMSettings:
    """Levenberg-Marquardt of Table 5 (and ``trainlm``'s early stopping: ``max_fail`` validation
    increases in a row stop the run and restore the best-validation weights; 0 disables it)."""

    epochs: int = 500
    mu: float = 1e-3
    mu_dec: float = 0.1
    mu_inc: float = 10.0
    mu_max: float = 1e10
    min_grad: float = 1e-7
    max_fail: int = 6
    hidden: tuple[int, ...] = (32, 32)
    seed: int = 0


@dataclasses.dataclass(frozen=True, eq=False)
class TrainedModel:
    """A trained feedforward: the spec, the torch state, loss curves and metrics.

    ``plant`` records what the model was trained for (:func:`~pgnn_casadi.learn.plant_record`:
    parameter set, A_bar, p_S, physics layer); empty when not given.
    """

    kind: FeedforwardKind
    spec: FeedforwardSpec
    state: dict[str, np.ndarray]
    history: dict[str, list[float]]
    metrics: dict[str, object]
    settings: dict[str, object]
    plant: dict[str, object] = dataclasses.field(default_factory=dict)


@contextlib.contextmanager
def _deterministic(seed: int) -> Iterator[None]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    try:
        yield
    finally:
        torch.set_num_threads(threads)


def _act(a: Activation) -> torch.nn.Module:
    return {Activation.TANH: torch.nn.Tanh(), Activation.RELU: torch.nn.ReLU(), Activation.LINEAR: torch.nn.Identity()}[
        a
    ]


def build_mlp(
    n_in: int, hidden: tuple[int, ...], activation: Activation, dtype: torch.dtype = torch.float32
) -> torch.nn.Sequential:
    """Dense network ``n_in -> hidden... -> 1`` (linear output), torch default initialisation."""
    layers: list[torch.nn.Module] = []
    fan = n_in
    for h in hidden:
        layers += [torch.nn.Linear(fan, h, dtype=dtype), _act(activation)]
        fan = h
    layers.append(torch.nn.Linear(fan, 1, dtype=dtype))
    return torch.nn.Sequential(*layers)


def _dense_layers(net: torch.nn.Sequential, activation: Activation) -> tuple[DenseLayer, ...]:
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    out = []
    for i, m in enumerate(lin):
        act = activation if i < len(lin) - 1 else Activation.LINEAR
        out.append(DenseLayer(m.weight.detach().double().numpy(), m.bias.detach().double().numpy(), act))
    return tuple(out)


def _weight_l2(net: torch.nn.Module) -> torch.Tensor:
    return sum((m.weight**2).sum() for m in net.modules() if isinstance(m, torch.nn.Linear))


def _torch_bound(net: torch.nn.Sequential, gain: float, phys: torch.Tensor) -> torch.Tensor:
    lin = [m for m in net if isinstance(m, torch.nn.Linear)]
    b = torch.linalg.vector_norm(lin[0].weight[:, 4])
    for m in lin[1:]:
        b = b * torch.linalg.matrix_norm(m.weight, ord=2)
    return phys.abs() + gain * b


class _PGNN(torch.nn.Module):
    """Physics layer in scaled space (Eq. 52) + correction branch on the 5 scaled inputs."""

    def __init__(self, theta_adj: np.ndarray, b_phy: float, settings: TrainingSettings) -> None:
        super().__init__()
        trainable = settings.regularizer is not None
        t = torch.tensor(theta_adj, dtype=torch.float32)
        self.theta_star = torch.nn.Parameter(t.clone(), requires_grad=False)
        self.theta = torch.nn.Parameter(t.clone(), requires_grad=trainable)
        self.b_phy = torch.nn.Parameter(torch.tensor(float(b_phy)), requires_grad=False)
        self.net = build_mlp(5, settings.hidden, settings.activation)

    def parts(self, z6: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        y_phy = z6 @ self.theta + self.b_phy
        y_nn = self.net(z6[:, :5])[:, 0]
        return y_phy, y_nn

    def forward(self, z6: torch.Tensor) -> torch.Tensor:
        y_phy, y_nn = self.parts(z6)
        return y_phy + y_nn


class _NN(torch.nn.Module):
    def __init__(self, settings: TrainingSettings) -> None:
        super().__init__()
        self.net = build_mlp(5, settings.hidden, settings.activation)

    def forward(self, z6: torch.Tensor) -> torch.Tensor:
        return self.net(z6[:, :5])[:, 0]


def _adam(
    model: torch.nn.Module,
    Z: np.ndarray,
    Y: np.ndarray,
    train: np.ndarray,
    val: np.ndarray,
    settings: TrainingSettings,
    penalty: Callable[[], torch.Tensor],
    progress: Callable | None,
) -> dict[str, list[float]]:
    Zt = torch.tensor(Z, dtype=torch.float32)
    Yt = torch.tensor(Y, dtype=torch.float32)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=settings.lr)
    gen = torch.Generator().manual_seed(settings.seed)
    tr_idx = torch.tensor(train)
    hist: dict[str, list[float]] = {"train_loss": [], "val_loss": []}
    epochs = range(settings.epochs)
    bar = progress(epochs) if progress else epochs
    for _ in bar:
        model.train()
        perm = tr_idx[torch.randperm(tr_idx.numel(), generator=gen)]
        for i in range(0, perm.numel(), settings.batch_size):
            b = perm[i : i + settings.batch_size]
            opt.zero_grad()
            loss = torch.mean((model(Zt[b]) - Yt[b]) ** 2) + penalty()
            loss.backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            tl = float(torch.mean((model(Zt[tr_idx]) - Yt[tr_idx]) ** 2))
            vl = float(torch.mean((model(Zt[val]) - Yt[val]) ** 2)) if len(val) else math.nan
        hist["train_loss"].append(tl)
        hist["val_loss"].append(vl)
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(train=f"{tl:.3e}", val=f"{vl:.3e}")
    return hist


def _dense_sample(phi: np.ndarray, n: int = 20000, seed: int = 0) -> np.ndarray:
    """Training rows plus uniform points in their bounding box (the training domain)."""
    rng = np.random.default_rng(seed)
    lo, hi = phi[:, :5].min(axis=0), phi[:, :5].max(axis=0)
    return np.vstack([phi[:, :5], lo + (hi - lo) * rng.random((n, 5))])


def contraction_metrics(spec: FeedforwardSpec, phi_train: np.ndarray) -> dict[str, float]:
    """Sampled ``sup |du[k]/du[k-1]|`` (exact AD, dense sample of the training domain), the
    certified bound, and the physics layer's own value ``theta_phy[u[k-1]] = -B'1/B'0``."""
    out = {"sampled": spec.contraction_sampled(_dense_sample(phi_train)), "bound": spec.contraction_bound()}
    out["physics_layer"] = float(spec.theta_phy[4]) if spec.theta_phy is not None else 0.0
    return out


def _mse_pct(spec: FeedforwardSpec, phi: np.ndarray, u: np.ndarray) -> float:
    return float(np.mean((spec.evaluate(phi[:, :5]) - u) ** 2)) if u.size else math.nan


def _finish(
    kind: FeedforwardKind,
    spec: FeedforwardSpec,
    data: RegressionData,
    state: dict,
    hist: dict,
    settings: dict,
    seconds: float,
) -> TrainedModel:
    metrics: dict[str, object] = {
        "kind": kind.value,
        "mse_unit": "%^2 (valve opening u in %)",
        "train_mse": _mse_pct(spec, data.phi[data.train], data.target[data.train]),
        "val_mse": _mse_pct(spec, data.phi[data.val], data.target[data.val]),
        "n_train": int(data.train.size),
        "n_val": int(data.val.size),
        "seconds": round(seconds, 3),
        "contraction": contraction_metrics(spec, data.phi[data.train]),
    }
    warn_if_not_contracting(spec, stacklevel=4)
    return TrainedModel(kind, spec, state, hist, metrics, settings)


def warn_if_not_contracting(spec: FeedforwardSpec, *, stacklevel: int = 2) -> float:
    """Warn (:class:`ContractionWarning`) when a recurrent spec's certified bound is >= 1; return it."""
    bound = spec.contraction_bound()
    if bound >= 1.0:
        warnings.warn(
            f"{spec.kind.value}: certified contraction bound {bound:.3g} >= 1: the recursion in "
            "u[k-1] is not certified stable; retrain with a ContractionGuard "
            "(pgnn-fit train --contraction-target 0.9)",
            ContractionWarning,
            stacklevel=stacklevel,
        )
    return bound


def _state(model: torch.nn.Module) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().copy() for k, v in model.state_dict().items()}


def train_pgnn(
    data: RegressionData,
    theta_phy: np.ndarray,
    *,
    Ts: float,
    settings: TrainingSettings | None = None,
    progress: Callable | None = None,
) -> TrainedModel:
    """Train the PGNN on ``data`` with the fixed physics layer ``theta_phy`` (physical units, Eq. 49)."""
    settings = settings or TrainingSettings()
    t0 = time.perf_counter()
    sc = RegressorScaling.fit(data.phi[data.train], data.target[data.train])
    theta_adj, b_phy = physics_layer_scaled(theta_phy, sc)
    Z = sc.x(data.phi)
    Y = sc.y(data.target)
    with _deterministic(settings.seed):
        model = _PGNN(theta_adj, b_phy, settings)
        gain = sc.u_range / sc.S[4]

        def penalty() -> torch.Tensor:
            reg = settings.regularizer
            lam = reg.lambda_nn if reg else settings.lambda_nn
            p = lam * _weight_l2(model.net)
            if reg is not None:
                p = p + reg.lambda_phy * torch.sum((model.theta - model.theta_star) ** 2)
            if settings.contraction is not None:
                g = settings.contraction
                bound = _torch_bound(model.net, gain, model.theta[4] * gain)
                p = p + g.weight * torch.relu(bound - g.target) ** 2
            return p

        hist = _adam(model, Z, Y, data.train, data.val, settings, penalty, progress)
    # the float32 parameters as trained (theta_adj and b_phy), exactly, in float64
    theta_sc = model.theta.detach().double().numpy()
    theta_out = _theta_physical(theta_sc, float(model.b_phy.detach().double()), sc)
    spec = FeedforwardSpec(
        kind=FeedforwardKind.PGNN,
        input_names=RECURRENT_INPUTS,
        input_units=("Pa",) * 4 + ("%",),
        input_offset=sc.m[:5],
        input_scale=sc.S[:5],
        theta_phy=theta_out,
        layers=_dense_layers(model.net, settings.activation),
        output_offset=0.0,
        output_scale=sc.u_range,
        Ts=Ts,
        metadata={
            "theta_star": ",".join(repr(float(v)) for v in theta_phy),
            "regularizer": "Eq. 44" if settings.regularizer else "Eq. 54",
        },
    )
    return _finish(
        FeedforwardKind.PGNN, spec, data, _state(model), hist, _settings_dict(settings), time.perf_counter() - t0
    )


def _theta_physical(theta_adj: np.ndarray, b_phy: float, sc: RegressorScaling) -> np.ndarray:
    """Invert Eq. 52: ``u_min + u_range (theta_adj . z + b_phy)`` written as ``theta . [phi]``.

    ``theta_i = theta_adj_i u_range / S_i``; the constant collects ``u_min + u_range b_phy -
    sum_{i<5} theta_i m_i`` on top of its own coefficient (``S = 1``, ``m = 0`` for the constant).
    """
    theta = theta_adj * sc.u_range / sc.S
    theta[5] = theta[5] + sc.u_min + sc.u_range * b_phy - float(theta[:5] @ sc.m[:5])
    return theta


def train_standalone_nn(
    data: RegressionData,
    *,
    Ts: float,
    settings: TrainingSettings | None = None,
    progress: Callable | None = None,
) -> TrainedModel:
    """The standalone NN: same regressor and training, no physics layer (2 x 32 tanh by default)."""
    settings = settings or STANDALONE_SETTINGS
    t0 = time.perf_counter()
    sc = RegressorScaling.fit(data.phi[data.train], data.target[data.train])
    Z, Y = sc.x(data.phi), sc.y(data.target)
    with _deterministic(settings.seed):
        model = _NN(settings)
        gain = sc.u_range / sc.S[4]

        def penalty() -> torch.Tensor:
            p = settings.lambda_nn * _weight_l2(model.net)
            if settings.contraction is not None:
                g = settings.contraction
                p = p + g.weight * torch.relu(_torch_bound(model.net, gain, torch.zeros(())) - g.target) ** 2
            return p

        hist = _adam(model, Z, Y, data.train, data.val, settings, penalty, progress)
    spec = FeedforwardSpec(
        kind=FeedforwardKind.STANDALONE_NN,
        input_names=RECURRENT_INPUTS,
        input_units=("Pa",) * 4 + ("%",),
        input_offset=sc.m[:5],
        input_scale=sc.S[:5],
        theta_phy=None,
        layers=_dense_layers(model.net, settings.activation),
        output_offset=sc.u_min,
        output_scale=sc.u_range,
        Ts=Ts,
    )
    return _finish(
        FeedforwardKind.STANDALONE_NN,
        spec,
        data,
        _state(model),
        hist,
        _settings_dict(settings),
        time.perf_counter() - t0,
    )


def fit_physical_model(data: RegressionData, *, Ts: float) -> TrainedModel:
    """theta_phy by linear least squares on the training rows (Table 6's "Physical Model (ID)")."""
    t0 = time.perf_counter()
    A = data.phi[data.train]
    # column scaling for conditioning (pressures ~1e6 Pa next to u ~10 % and 1)
    col = np.abs(A).max(axis=0)
    col[col == 0] = 1.0
    theta, *_ = np.linalg.lstsq(A / col, data.target[data.train], rcond=None)
    theta = theta / col
    spec = FeedforwardSpec.physical(theta, Ts=Ts)
    res = TrainedModel(FeedforwardKind.PHYSICAL, spec, {}, {}, {}, {"method": "linear least squares"})
    m = _finish(FeedforwardKind.PHYSICAL, spec, data, {}, {}, res.settings, time.perf_counter() - t0)
    return m


# ----------------------------------------------------------------------------- benchmark NN
def _mapminmax(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = x.min(axis=0), x.max(axis=0)
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def train_benchmark_nn(
    data: BenchmarkData,
    *,
    Ts: float = 0.004,
    settings: LMSettings | None = None,
    adam_epochs: int = 0,
    progress: Callable | None = None,
) -> TrainedModel:
    """The benchmark NN (Sec. 3.1.1) trained with Levenberg-Marquardt (Table 5).

    Inputs are the speed in mm/s and the force in kN (the paper's units), mapped to [-1, 1] from the
    training points; the output (u in %) likewise. With ``adam_epochs > 0`` the same network (same
    initial weights) is also trained with Adam (lr 1e-3, full batch) for comparison; its loss curve
    is stored in ``history["adam_val_loss"]``.
    """
    s = settings or LMSettings()
    t0 = time.perf_counter()
    Xe = np.column_stack([data.X[:, 0] * 1e3, data.X[:, 1] * 1e-3])  # mm/s, kN
    xc, xs = _mapminmax(Xe[data.train])
    yc, ys = _mapminmax(data.y[data.train][:, None])
    Z = (Xe - xc) / xs
    Y = (data.y - yc[0]) / ys[0]
    with _deterministic(s.seed):
        net = build_mlp(2, s.hidden, Activation.RELU, dtype=torch.float64)
        init = {k: v.clone() for k, v in net.state_dict().items()}
        hist = _levenberg_marquardt(net, Z, Y, data.train, data.val, s, progress)
        if adam_epochs:
            net_a = build_mlp(2, s.hidden, Activation.RELU, dtype=torch.float64)
            net_a.load_state_dict(init)
            opt = torch.optim.Adam(net_a.parameters(), lr=1e-3)
            Zt, Yt = torch.tensor(Z), torch.tensor(Y)
            tr, va = torch.tensor(data.train), torch.tensor(data.val)
            hist["adam_val_loss"], hist["adam_train_loss"] = [], []
            for _ in range(adam_epochs):
                opt.zero_grad()
                loss = torch.mean((net_a(Zt[tr])[:, 0] - Yt[tr]) ** 2)
                loss.backward()
                opt.step()
                with torch.no_grad():
                    hist["adam_train_loss"].append(float(loss))
                    hist["adam_val_loss"].append(float(torch.mean((net_a(Zt[va])[:, 0] - Yt[va]) ** 2)))
    # fold mm/s and kN into the input scaling of the SI inputs (v in m/s, F in N)
    spec = FeedforwardSpec(
        kind=FeedforwardKind.BENCHMARK_NN,
        input_names=BENCHMARK_INPUTS,
        input_units=("m/s", "N"),
        input_offset=np.array([xc[0] * 1e-3, xc[1] * 1e3]),
        input_scale=np.array([xs[0] * 1e-3, xs[1] * 1e3]),
        theta_phy=None,
        layers=_dense_layers(net, Activation.RELU),
        output_offset=float(yc[0]),
        output_scale=float(ys[0]),
        Ts=Ts,
        u_min=-100.0,
        u_max=100.0,
    )
    pred = spec.evaluate(data.X)

    def mse(idx: np.ndarray) -> float:
        return float(np.mean((pred[idx] - data.y[idx]) ** 2)) if idx.size else math.nan

    metrics: dict[str, object] = {
        "kind": FeedforwardKind.BENCHMARK_NN.value,
        "mse_unit": "%^2 (valve opening u in %)",
        "train_mse": mse(data.train),
        "val_mse": mse(data.val),
        "test_mse": mse(data.test),
        "epochs": len(hist["train_loss"]),
        "best_epoch": hist.pop("best_epoch", None),
        "n_train": int(data.train.size),
        "n_val": int(data.val.size),
        "n_test": int(data.test.size),
        "seconds": round(time.perf_counter() - t0, 3),
        "stop_reason": hist.pop("stop_reason", ""),
    }
    if adam_epochs:
        target = min(hist["val_loss"]) if hist["val_loss"] else math.nan
        reached = [i + 1 for i, v in enumerate(hist["adam_val_loss"]) if v <= target]
        metrics["adam"] = {
            "epochs": adam_epochs,
            "final_val_loss_scaled": hist["adam_val_loss"][-1],
            "best_val_loss_scaled": min(hist["adam_val_loss"]),
            "lm_best_val_loss_scaled": target,
            "epochs_to_reach_lm_val_loss": reached[0] if reached else None,
        }
    return TrainedModel(FeedforwardKind.BENCHMARK_NN, spec, _state(net), hist, metrics, dataclasses.asdict(s))


def _levenberg_marquardt(
    net: torch.nn.Sequential,
    Z: np.ndarray,
    Y: np.ndarray,
    train: np.ndarray,
    val: np.ndarray,
    s: LMSettings,
    progress: Callable | None,
) -> dict:
    """LM as MATLAB's trainlm: solve (J'J + mu I) d = -J'e, mu x0.1 on success, x10 on failure."""
    from torch.func import functional_call, jacrev

    names = [n for n, _ in net.named_parameters()]
    shapes = [p.shape for _, p in net.named_parameters()]
    sizes = [p.numel() for _, p in net.named_parameters()]
    w = torch.cat([p.detach().reshape(-1) for p in net.parameters()])
    Zt, Yt = torch.tensor(Z), torch.tensor(Y)
    tr, va = torch.tensor(train), torch.tensor(val)

    def unflat(v: torch.Tensor) -> dict[str, torch.Tensor]:
        out, i = {}, 0
        for n, sh, k in zip(names, shapes, sizes, strict=True):
            out[n] = v[i : i + k].reshape(sh)
            i += k
        return out

    def resid(v: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
        return functional_call(net, unflat(v), (Zt[idx],))[:, 0] - Yt[idx]

    mu = s.mu
    hist: dict = {"train_loss": [], "val_loss": [], "mu": []}
    epochs = range(s.epochs)
    bar = progress(epochs) if progress else epochs
    e = resid(w, tr)
    sse = float(e @ e)
    stop = "max epochs"
    best_w, best_val, fails, best_epoch = w.clone(), math.inf, 0, 0
    for epoch in bar:
        J = jacrev(resid)(w, tr)  # (N, P)
        g = J.T @ e
        if float(torch.linalg.vector_norm(g)) < s.min_grad:
            stop = "minimum gradient"
            break
        JJt = J @ J.T
        accepted = False
        while mu <= s.mu_max:
            # (J'J + mu I)^-1 J'e = J' (JJ' + mu I)^-1 e: an N x N solve, N = training points
            d = -J.T @ torch.linalg.solve(JJt + mu * torch.eye(JJt.shape[0], dtype=J.dtype), e)
            e_new = resid(w + d, tr)
            sse_new = float(e_new @ e_new)
            if sse_new < sse:
                w, e, sse = w + d, e_new, sse_new
                mu *= s.mu_dec
                accepted = True
                break
            mu *= s.mu_inc
        if not accepted:
            stop = "mu above maximum"
            break
        with torch.no_grad():
            hist["train_loss"].append(sse / max(len(train), 1))
            ev = resid(w, va) if len(val) else torch.zeros(0, dtype=w.dtype)
            v_loss = float(ev @ ev) / len(val) if len(val) else math.nan
            hist["val_loss"].append(v_loss)
            hist["mu"].append(mu)
        if len(val) and s.max_fail:
            if v_loss < best_val:
                best_w, best_val, fails, best_epoch = w.clone(), v_loss, 0, epoch + 1
            else:
                fails += 1
                if fails >= s.max_fail:
                    stop = f"validation failed {s.max_fail} times in a row"
                    break
        else:
            best_w, best_epoch = w, epoch + 1
    with torch.no_grad():
        for p, v in zip(net.parameters(), unflat(best_w).values(), strict=True):
            p.copy_(v)
    hist["stop_reason"] = stop
    hist["best_epoch"] = best_epoch
    return hist


def _settings_dict(s: TrainingSettings) -> dict[str, object]:
    d = dataclasses.asdict(s)
    d["activation"] = s.activation.value
    return d
