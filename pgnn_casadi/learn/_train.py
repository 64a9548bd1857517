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
import enum
import math
import time
import warnings
from collections.abc import Callable, Iterator

import numpy as np
import torch

from ..errors import CertificationFallbackWarning, ConfigurationError, ContractionWarning, PhysicsLayerWarning
from ..feedforward import (
    BENCHMARK_INPUTS,
    RECURRENT_INPUTS,
    Activation,
    DenseLayer,
    FeedforwardKind,
    FeedforwardSpec,
)
from ._certificate import CONTRACTION_TARGET, Certificate, InputBox, certify
from ._data import BenchmarkData, RegressionData
from ._freerun import free_run, prediction_scores, runs
from ._scaling import RegressorScaling, physics_layer_scaled

__all__ = [
    "PAPER_TABLE6_MSE",
    "Eq44Regularizer",
    "ContractionGuard",
    "Objective",
    "Selection",
    "TrainingSettings",
    "LMSettings",
    "TrainedModel",
    "train_pgnn",
    "physics_layer_check",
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
    """Keeps a recurrent model contracting: a training penalty and a certificate with a fallback.

    During training, ``weight * mean(max(0, |du[k]/du[k-1]| - target)^2)`` over a batch of points of
    the admissible input box (and training rows) is added to the loss (exact slopes by autograd).
    After training the model is certified over the whole box (:func:`~pgnn_casadi.learn.certify`);
    if the certified bound is not below :data:`~pgnn_casadi.learn.CONTRACTION_TARGET`, the network's
    weights on ``u[k-1]`` are scaled down (bisection) until it is. The penalty keeps that fallback
    rare and small; the fallback makes the guarantee unconditional.

    Attributes
    ----------
    target
        Slope the training penalty pushes below (a margin under the certificate's target).
    weight
        Weight of the penalty.
    """

    target: float = 0.9
    weight: float = 10.0


class Objective(enum.Enum):
    """What the recurrent models are trained to predict."""

    #: each row with the *logged* u[k-1] (teacher forcing, series-parallel; the paper's Eq. 54)
    ONE_STEP = "one_step"
    #: windows of consecutive rows run freely: each step fed the model's own previous output, as on
    #: the PLC (output error, parallel; the default)
    FREE_RUN = "free_run"


class Selection(enum.Enum):
    """Which epoch's weights a trained recurrent model keeps."""

    FREE_RUN = "free_run"  #: the lowest free-run MSE on the validation rows (the default)
    ONE_STEP = "one_step"  #: the lowest one-step (teacher-forced) MSE on the validation rows
    LAST = "last"  #: the last epoch's (the paper's)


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
        The :class:`ContractionGuard` (default on); ``None`` trains without it (the model may then be
        uncertified, and ``pgnn-fit export`` refuses it without ``--allow-uncertified``).
    selection
        Which epoch's weights are kept (:class:`Selection`; default the best free run on the
        validation rows).
    objective
        :attr:`Objective.FREE_RUN` (default): the loss is the error of free runs over windows of
        ``horizon`` consecutive training rows, each started from the logged ``u[k-1]``;
        :attr:`Objective.ONE_STEP`: the paper's teacher-forced one-step loss.
    horizon, windows
        Length (samples) of a free-run window and windows per batch (free-run objective); an epoch
        draws as many windows as cover the training rows once, and at least 10 batches.
    """

    epochs: int = 70
    batch_size: int = 32
    lr: float = 1e-3
    lambda_nn: float = 1e-5
    hidden: tuple[int, ...] = (16, 16)
    activation: Activation = Activation.TANH
    seed: int = 0
    regularizer: Eq44Regularizer | None = None
    contraction: ContractionGuard | None = ContractionGuard()
    selection: Selection = Selection.FREE_RUN
    objective: Objective = Objective.FREE_RUN
    horizon: int = 50
    windows: int = 8

    def __post_init__(self) -> None:
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0:
            raise ConfigurationError("epochs and batch_size must be >= 1 and lr > 0")
        if self.horizon < 1 or self.windows < 1:
            raise ConfigurationError("horizon and windows must be >= 1")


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


def _box_points(
    box: InputBox, sc: RegressorScaling, phi_train: np.ndarray, n: int = 4096, seed: int = 0
) -> torch.Tensor:
    """Scaled points where the slope penalty looks: uniform in the admissible box, and the training rows."""
    rng = np.random.default_rng(seed)
    X = box.lower + (box.upper - box.lower) * rng.random((n, 5))
    X = np.vstack([X, phi_train[:, :5]])
    Z = sc.x(np.column_stack([X, np.ones(len(X))]))
    return torch.tensor(Z, dtype=torch.float32)


def _slope_penalty(
    model: torch.nn.Module, pool: torch.Tensor, gen: torch.Generator, guard: ContractionGuard
) -> torch.Tensor:
    """``weight * mean(relu(|dy/dz_u| - target)^2)`` on 64 points of the pool (exact slopes, autograd).

    The targets are min-max scaled like ``u[k-1]`` (same offset and range), so ``dy/dz_u`` is
    ``du[k]/du[k-1]`` itself.
    """
    idx = torch.randint(0, pool.shape[0], (64,), generator=gen)
    z = pool[idx].clone().requires_grad_(True)
    y = model(z)
    (g,) = torch.autograd.grad(y.sum(), z, create_graph=True)
    return guard.weight * torch.mean(torch.relu(g[:, 4].abs() - guard.target) ** 2)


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


#: Fewest free-run batches per epoch (a small data set still gets this many updates an epoch).
MIN_BATCHES = 10


@dataclasses.dataclass(frozen=True, eq=False)
class _Unroll:
    """Free-run windows of the training rows for :attr:`Objective.FREE_RUN`.

    ``starts`` are the rows where a window of ``horizon`` consecutive training rows (one run of one
    segment) begins; along a window the scaled ``u[k-1]`` input is the model's previous output
    mapped from the target's scaling to the input's (``z_u = a y + b``), the first from the log.
    """

    starts: torch.Tensor
    horizon: int
    windows: int
    n_batches: int
    a: float
    b: float

    @classmethod
    def of(cls, data: RegressionData, sc: RegressorScaling, settings: TrainingSettings) -> _Unroll:
        h = settings.horizon
        starts = [c[: len(c) - h + 1] for c in runs(data, data.train) if len(c) >= h]
        if not starts:
            raise ConfigurationError(
                f"free-run training: no run of {h} consecutive training rows; lower the horizon "
                f"(--horizon) or use the one-step objective"
            )
        st = torch.tensor(np.concatenate(starts))
        n_batches = max(MIN_BATCHES, math.ceil(data.train.size / (h * settings.windows)))
        a = float(sc.u_range / sc.S[4])
        b = float((sc.u_min - sc.m[4]) / sc.S[4])
        return cls(st, h, settings.windows, n_batches, a, b)

    def batches(self, gen: torch.Generator) -> list[torch.Tensor]:
        pick = torch.randint(0, self.starts.numel(), (self.n_batches, self.windows), generator=gen)
        return list(self.starts[pick])

    def loss(self, model: torch.nn.Module, Zt: torch.Tensor, Yt: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        zu = Zt[s, 4]
        total = torch.zeros(())
        for k in range(self.horizon):
            z = Zt[s + k].clone()
            z[:, 4] = zu
            y = model(z)
            total = total + torch.mean((y - Yt[s + k]) ** 2)
            zu = self.a * y + self.b
        return total / self.horizon


def _adam(
    model: torch.nn.Module,
    Z: np.ndarray,
    Y: np.ndarray,
    train: np.ndarray,
    val: np.ndarray,
    settings: TrainingSettings,
    penalty: Callable[[], torch.Tensor],
    progress: Callable | None,
    free_run: Callable[[], float] | None = None,
    unroll: _Unroll | None = None,
) -> dict[str, list[float]]:
    """Adam over the epochs; keeps the weights of the epoch :attr:`TrainingSettings.selection` picks.

    With ``unroll`` the loss of a batch is the free-run error over its windows (see :class:`_Unroll`),
    else the one-step error of its rows.
    """
    Zt = torch.tensor(Z, dtype=torch.float32)
    Yt = torch.tensor(Y, dtype=torch.float32)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=settings.lr)
    gen = torch.Generator().manual_seed(settings.seed)
    tr_idx = torch.tensor(train)
    hist: dict[str, list[float]] = {"train_loss": [], "val_loss": []}
    if free_run is not None:
        hist["free_run_val_mse"] = []
    epochs = range(settings.epochs)
    bar = progress(epochs) if progress else epochs
    best, best_state = math.inf, None
    for epoch in bar:
        model.train()
        if unroll is None:
            perm = tr_idx[torch.randperm(tr_idx.numel(), generator=gen)]
            batches = [perm[i : i + settings.batch_size] for i in range(0, perm.numel(), settings.batch_size)]
        else:
            batches = unroll.batches(gen)
        for b in batches:
            opt.zero_grad()
            fit = torch.mean((model(Zt[b]) - Yt[b]) ** 2) if unroll is None else unroll.loss(model, Zt, Yt, b)
            loss = fit + penalty()
            loss.backward()
            opt.step()
        model.eval()
        with torch.no_grad():
            tl = float(torch.mean((model(Zt[tr_idx]) - Yt[tr_idx]) ** 2))
            vl = float(torch.mean((model(Zt[val]) - Yt[val]) ** 2)) if len(val) else math.nan
        hist["train_loss"].append(tl)
        hist["val_loss"].append(vl)
        score = vl
        if free_run is not None:
            fr = free_run()
            hist["free_run_val_mse"].append(fr)
            score = fr if settings.selection is Selection.FREE_RUN else vl
        if settings.selection is not Selection.LAST and math.isfinite(score) and score < best:
            best = score
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            hist["selected_epoch"] = [float(epoch + 1)]
        if progress and hasattr(bar, "set_postfix"):
            bar.set_postfix(train=f"{tl:.3e}", val=f"{vl:.3e}")
    if best_state is not None:
        model.load_state_dict(best_state)
    return hist


def _free_run_score(make_spec: Callable[[], FeedforwardSpec], data: RegressionData) -> Callable[[], float]:
    """Free-run MSE (%^2) on the validation rows of the spec the model has now (``make_spec()``)."""
    val = np.asarray(data.val)

    def score() -> float:
        if not val.size:
            return math.nan
        pred = free_run(make_spec(), data, val)
        err = pred - data.target[val]
        return float(np.mean(err**2)) if np.all(np.isfinite(err)) else math.inf

    return score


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
    certificate: Certificate | None = None,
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
    if spec.recurrent:
        scores = prediction_scores(spec, data)
        metrics.update(
            free_run_mse=scores["free_run_mse"],
            persistence_mse=scores["persistence_mse"],
            hold_mse=scores["hold_mse"],
            skill_one_step=scores["skill_one_step"],
            skill_free_run=scores["skill_free_run"],
        )
        cert = certificate or certify(spec, _box(data))
        metrics["certificate"] = cert.to_dict()
        metrics["contraction"]["certified_bound"] = cert.bound
        if not cert.certified:
            warnings.warn(
                f"{spec.kind.value}: certified contraction bound {cert.bound:.3g} >= 1 over the admissible box: the "
                "recursion in u[k-1] is not certified stable and pgnn-fit export refuses the model; train with "
                "the contraction guard (the default)",
                ContractionWarning,
                stacklevel=4,
            )
    return TrainedModel(kind, spec, state, hist, metrics, settings)


def _box(data: RegressionData) -> InputBox:
    """The admissible input box of a model trained on ``data``."""
    pL = data.pL_range or (float(data.phi[:, :4].min()), float(data.phi[:, :4].max()))
    return InputBox.for_training(pL, data.target[data.train])


def _certified(
    build: Callable[[float], FeedforwardSpec], box: InputBox, guard: ContractionGuard | None
) -> tuple[FeedforwardSpec, Certificate, float]:
    """The spec of ``build(1.0)``, certified; with a guard, its ``u[k-1]`` weights scaled by the largest
    factor ``s`` in (0, 1] (bisection, 12 steps) whose certificate is below the target.

    The bisection only asks "below the target?" (no tightening); the certificate returned is then
    recomputed tightly for the chosen spec.
    """
    spec = build(1.0)
    cert = certify(spec, box, target=CONTRACTION_TARGET)
    if guard is None or cert.bound < CONTRACTION_TARGET:
        return spec, cert, 1.0
    floor = certify(build(0.0), box, target=CONTRACTION_TARGET, tighten=None)
    if floor.bound >= CONTRACTION_TARGET:  # the physics layer alone is not contracting enough
        if floor.bound >= 1.0:
            return spec, cert, 1.0
        zero = build(0.0)
        _warn_scaled(cert.bound, 0.0)
        return zero, certify(zero, box, target=CONTRACTION_TARGET), 0.0
    cert_trained = cert.bound
    lo, hi, best = 0.0, 1.0, 0.0
    for _ in range(12):
        mid = 0.5 * (lo + hi)
        if certify(build(mid), box, target=CONTRACTION_TARGET, tighten=None).bound < CONTRACTION_TARGET:
            lo, best = mid, mid
        else:
            hi = mid
    spec = build(best)
    cert = certify(spec, box, target=CONTRACTION_TARGET)
    _warn_scaled(cert_trained, best)
    return (
        spec,
        dataclasses.replace(cert, method=cert.method + f"; u[k-1] weights scaled by {best:.4g} to certify"),
        best,
    )


def _warn_scaled(bound: float, scale: float) -> None:
    warnings.warn(
        f"the trained model's certified bound {bound:.3g} is not below {CONTRACTION_TARGET:g}: its weights on "
        f"u[k-1] were scaled by {scale:.3g} to certify it, which changes the model (compare its free_run_mse "
        "with the physics layer's in metrics.json); a lower --contraction-target or a physics layer with less "
        "weight on u[k-1] avoids this",
        CertificationFallbackWarning,
        stacklevel=4,
    )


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


def _scale_u_column(layers: tuple[DenseLayer, ...], s: float) -> tuple[DenseLayer, ...]:
    """The layers with the first layer's weights on ``u[k-1]`` (input 4) scaled by ``s``."""
    if not layers or s == 1.0:
        return layers
    W = layers[0].W.copy()
    W[:, 4] *= s
    return (dataclasses.replace(layers[0], W=W), *layers[1:])


def _scaled_state(state: dict[str, np.ndarray], key: str, s: float) -> dict[str, np.ndarray]:
    if s == 1.0:
        return state
    out = dict(state)
    W = out[key].copy()
    W[:, 4] *= s
    out[key] = W.astype(state[key].dtype)
    return out


def train_pgnn(
    data: RegressionData,
    theta_phy: np.ndarray,
    *,
    Ts: float,
    settings: TrainingSettings | None = None,
    progress: Callable | None = None,
) -> TrainedModel:
    """Train the PGNN on ``data`` with the fixed physics layer ``theta_phy`` (physical units, Eq. 49).

    With the default settings the result is certified contracting over its admissible box
    (:class:`ContractionGuard`) and keeps the epoch with the best free run on the validation rows
    (:class:`Selection`); its output is clipped to the box's ``u`` range (the training range of the
    openings, widened by a quarter of it on each side).
    """
    settings = settings or TrainingSettings()
    t0 = time.perf_counter()
    layer_check = physics_layer_check(theta_phy, data, Ts=Ts)
    sc = RegressorScaling.fit(data.phi[data.train], data.target[data.train])
    theta_adj, b_phy = physics_layer_scaled(theta_phy, sc)
    Z = sc.x(data.phi)
    Y = sc.y(data.target)
    box = _box(data)
    with _deterministic(settings.seed):
        model = _PGNN(theta_adj, b_phy, settings)
        guard = settings.contraction
        pool = _box_points(box, sc, data.phi[data.train]) if guard is not None else None
        gen = torch.Generator().manual_seed(settings.seed + 1)

        def penalty() -> torch.Tensor:
            reg = settings.regularizer
            lam = reg.lambda_nn if reg else settings.lambda_nn
            p = lam * _weight_l2(model.net)
            if reg is not None:
                p = p + reg.lambda_phy * torch.sum((model.theta - model.theta_star) ** 2)
            if guard is not None:
                p = p + _slope_penalty(model, pool, gen, guard)
            return p

        def build(s: float = 1.0) -> FeedforwardSpec:
            # the float32 parameters as trained (theta_adj and b_phy), exactly, in float64
            theta_sc = model.theta.detach().double().numpy()
            return FeedforwardSpec(
                kind=FeedforwardKind.PGNN,
                input_names=RECURRENT_INPUTS,
                input_units=("Pa",) * 4 + ("%",),
                input_offset=sc.m[:5],
                input_scale=sc.S[:5],
                theta_phy=_theta_physical(theta_sc, float(model.b_phy.detach().double()), sc),
                layers=_scale_u_column(_dense_layers(model.net, settings.activation), s),
                output_offset=0.0,
                output_scale=sc.u_range,
                Ts=Ts,
                u_min=box.u[0],
                u_max=box.u[1],
                metadata={
                    "theta_star": ",".join(repr(float(v)) for v in theta_phy),
                    "regularizer": "Eq. 44" if settings.regularizer else "Eq. 54",
                },
            )

        hist = _adam(
            model,
            Z,
            Y,
            data.train,
            data.val,
            settings,
            penalty,
            progress,
            free_run=_free_run_score(build, data),
            unroll=_Unroll.of(data, sc, settings) if settings.objective is Objective.FREE_RUN else None,
        )

    spec, cert, s = _certified(build, box, settings.contraction)
    state = _scaled_state(_state(model), "net.0.weight", s)
    out = _finish(
        FeedforwardKind.PGNN, spec, data, state, hist, _settings_dict(settings), time.perf_counter() - t0, cert
    )
    out.metrics["physics_layer"] = layer_check
    return out


def physics_layer_check(theta_phy: np.ndarray, data: RegressionData, *, Ts: float) -> dict[str, float]:
    """How well the physics layer alone predicts the validation rows, against a constant opening.

    Returns ``{"free_run_mse", "one_step_mse", "constant_mse"}`` (%^2): the layer run freely (its
    own ``u[k-1]`` fed back, output within +-100 %), teacher-forced, and the training rows' mean
    opening held. Warns (:class:`~pgnn_casadi.errors.PhysicsLayerWarning`) when the free run is
    worse than the constant: the network then has to undo the layer instead of refining it.
    """
    idx = data.val if data.val.size else data.train
    spec = FeedforwardSpec.physical(np.asarray(theta_phy, dtype=float), Ts=Ts)
    y = data.target[idx]
    free = float(np.mean((free_run(spec, data, idx) - y) ** 2))
    one = float(np.mean((spec.evaluate(data.phi[idx, :5]) - y) ** 2))
    const = float(np.mean((float(np.mean(data.target[data.train])) - y) ** 2))
    if not free <= const:
        warnings.warn(
            f"the physics layer alone predicts the data worse than a constant opening (free-run MSE "
            f"{free:.3g} against {const:.3g} %^2 for the mean opening held): the network has to undo it "
            "rather than refine it. Choose a layer that describes the data (--physics rig for a rig "
            "whose second cylinder imposes the speed; --physics identified)",
            PhysicsLayerWarning,
            stacklevel=3,
        )
    return {"free_run_mse": free, "one_step_mse": one, "constant_mse": const}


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
    """The standalone NN: same regressor and training, no physics layer (2 x 32 tanh by default).

    Certified, selected and clipped as :func:`train_pgnn`.
    """
    settings = settings or STANDALONE_SETTINGS
    t0 = time.perf_counter()
    sc = RegressorScaling.fit(data.phi[data.train], data.target[data.train])
    Z, Y = sc.x(data.phi), sc.y(data.target)
    box = _box(data)
    with _deterministic(settings.seed):
        model = _NN(settings)
        guard = settings.contraction
        pool = _box_points(box, sc, data.phi[data.train]) if guard is not None else None
        gen = torch.Generator().manual_seed(settings.seed + 1)

        def penalty() -> torch.Tensor:
            p = settings.lambda_nn * _weight_l2(model.net)
            if guard is not None:
                p = p + _slope_penalty(model, pool, gen, guard)
            return p

        def build(s: float = 1.0) -> FeedforwardSpec:
            return FeedforwardSpec(
                kind=FeedforwardKind.STANDALONE_NN,
                input_names=RECURRENT_INPUTS,
                input_units=("Pa",) * 4 + ("%",),
                input_offset=sc.m[:5],
                input_scale=sc.S[:5],
                theta_phy=None,
                layers=_scale_u_column(_dense_layers(model.net, settings.activation), s),
                output_offset=sc.u_min,
                output_scale=sc.u_range,
                Ts=Ts,
                u_min=box.u[0],
                u_max=box.u[1],
            )

        hist = _adam(
            model,
            Z,
            Y,
            data.train,
            data.val,
            settings,
            penalty,
            progress,
            free_run=_free_run_score(build, data),
            unroll=_Unroll.of(data, sc, settings) if settings.objective is Objective.FREE_RUN else None,
        )
    spec, cert, s = _certified(build, box, settings.contraction)
    state = _scaled_state(_state(model), "net.0.weight", s)
    return _finish(
        FeedforwardKind.STANDALONE_NN,
        spec,
        data,
        state,
        hist,
        _settings_dict(settings),
        time.perf_counter() - t0,
        cert,
    )


def fit_physical_model(
    data: RegressionData, *, Ts: float, contracting: bool = True, max_u_weight: float = CONTRACTION_TARGET
) -> TrainedModel:
    """theta_phy by linear least squares on the training rows (Table 6's "Physical Model (ID)").

    With ``contracting`` (the default) the weight on ``u[k-1]`` is constrained to
    ``|theta[u]| <= max_u_weight`` (default ``CONTRACTION_TARGET``): when the unconstrained solution
    exceeds it, the weight is fixed at the bound and the other coefficients refitted (the constrained
    optimum of a one-variable bound). The model's output is clipped to its box's ``u`` range. As the
    physics layer of a PGNN (``PhysicsSource.IDENTIFIED``) the bound is the guard's training target
    (0.9): a layer at the certificate's 0.98 leaves the network no slope of its own to certify.
    """
    t0 = time.perf_counter()
    A = data.phi[data.train]
    y = data.target[data.train]
    # column scaling for conditioning (pressures ~1e6 Pa next to u ~10 % and 1)
    col = np.abs(A).max(axis=0)
    col[col == 0] = 1.0
    theta, *_ = np.linalg.lstsq(A / col, y, rcond=None)
    theta = theta / col
    method = "linear least squares"
    if contracting and abs(theta[4]) > max_u_weight:
        fixed = math.copysign(max_u_weight, float(theta[4]))
        keep = [0, 1, 2, 3, 5]
        rest, *_ = np.linalg.lstsq(A[:, keep] / col[keep], y - fixed * A[:, 4], rcond=None)
        theta = np.zeros(6)
        theta[keep] = rest / col[keep]
        theta[4] = fixed
        method += f" with |theta[u]| <= {max_u_weight:g} (active)"
    box = _box(data)
    spec = FeedforwardSpec.physical(theta, Ts=Ts, u_min=box.u[0], u_max=box.u[1])
    cert = certify(spec, box, target=CONTRACTION_TARGET)
    return _finish(FeedforwardKind.PHYSICAL, spec, data, {}, {}, {"method": method}, time.perf_counter() - t0, cert)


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
    for k, v in d.items():
        if isinstance(v, enum.Enum):
            d[k] = v.value
    return d
