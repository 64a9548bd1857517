"""Issue 15, learning side: certified contraction, free-run training and selection, the physics layer.

Independent checks: the certificate against brute-force derivatives of a network written out in numpy,
the free run against a plain Python loop, the free-run loss against a numpy unroll, tau_ext against the
reduced model's own equilibrium, and the CLI's artefact against the files it writes.
"""

from __future__ import annotations

import dataclasses
import json
import warnings

import numpy as np
import pytest
import torch

from pgnn_casadi.cli import main
from pgnn_casadi.errors import PhysicsLayerWarning
from pgnn_casadi.feedforward import RECURRENT_INPUTS, Activation, DenseLayer, FeedforwardKind, FeedforwardSpec
from pgnn_casadi.learn import (
    CONTRACTION_TARGET,
    Certificate,
    InputBox,
    Objective,
    PgnnProtocol,
    PhysicsSource,
    Selection,
    TrainingSettings,
    admissible_pL,
    certify,
    free_run,
    pgnn_dataset,
    physics_layer,
    physics_layer_check,
    prediction_scores,
    recurrent_data,
    runs,
    train_pgnn,
    train_standalone_nn,
)
from pgnn_casadi.plant import paper_parameters
from pgnn_casadi.reduce import ReducedModel
from pgnn_casadi.sim import SimulationSettings, VirtualRig, write_log

PARAMS = paper_parameters()
TS = 0.004
BOX = InputBox(pL=admissible_pL(PARAMS), u=(0.0, 25.0))


def _net(seed: int, gain: float, hidden: int = 8) -> FeedforwardSpec:
    rng = np.random.default_rng(seed)
    W1, b1 = rng.normal(0, 1, (hidden, 5)), rng.normal(0, 0.5, hidden)
    W2, b2 = rng.normal(0, gain, (1, hidden)), np.zeros(1)
    return FeedforwardSpec(
        kind=FeedforwardKind.STANDALONE_NN,
        input_names=RECURRENT_INPUTS,
        input_units=("Pa",) * 4 + ("%",),
        input_offset=np.array([2e6] * 4 + [10.0]),
        input_scale=np.array([1.5e6] * 4 + [12.0]),
        theta_phy=None,
        layers=(DenseLayer(W1, b1, Activation.TANH), DenseLayer(W2, b2, Activation.LINEAR)),
        output_offset=0.0,
        output_scale=12.0,
        Ts=TS,
        u_min=BOX.u[0],
        u_max=BOX.u[1],
    )


def _numpy_slope(spec: FeedforwardSpec, X: np.ndarray) -> np.ndarray:
    """du/du[k-1] of a one-hidden-layer tanh net, by hand: k * W2 diag(1 - tanh^2(a)) W1[:, 4]."""
    (l1, l2) = spec.layers
    z = (X - spec.input_offset) / spec.input_scale
    a = z @ l1.W.T + l1.b
    g = (1.0 - np.tanh(a) ** 2) * l1.W[:, 4]
    return spec.output_scale / spec.input_scale[4] * (g @ l2.W[0])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_certificate_bounds_every_sampled_slope_and_is_tight(seed):
    spec = _net(seed, gain=0.15)
    rng = np.random.default_rng(100 + seed)
    X = BOX.lower + (BOX.upper - BOX.lower) * rng.random((200_000, 5))
    true_max = float(np.max(np.abs(_numpy_slope(spec, X))))
    # asked for a bound 10 % above the true supremum, branch and bound gets there
    cert = certify(spec, BOX, target=1.1 * true_max)
    assert true_max <= cert.bound < 1.1 * true_max
    assert cert.sampled_max <= cert.bound
    # pieces never bound looser than the whole box
    whole = certify(spec, BOX, target=np.inf, tighten=None)
    assert whole.method == "ibp-bisection (1 boxes)"
    assert whole.bound >= cert.bound


def test_certificate_of_an_affine_model_is_its_weight_and_round_trips():
    spec = FeedforwardSpec.physical(np.array([1e-6, 0, 0, 0, -0.7, 1.0]), Ts=TS)
    cert = certify(spec, BOX)
    assert (cert.bound, cert.method, cert.certified) == (0.7, "affine", True)
    back = Certificate.from_dict(json.loads(json.dumps(cert.to_dict())))
    assert back == cert
    assert set(cert.to_dict()) == {"bound", "sampled_max", "box", "method"}


def test_certificate_refuses_what_sampling_already_disproves():
    spec = _net(4, gain=3.0)
    cert = certify(spec, BOX, target=CONTRACTION_TARGET)
    assert cert.sampled_max > 1.0 and not cert.certified


def test_admissible_pressure_range_is_the_blocks_clamp():
    lo, hi = admissible_pL(PARAMS)
    assert lo == pytest.approx(-PARAMS.p_S * max(1.0, PARAMS.A_B / PARAMS.A_bar))
    assert hi == pytest.approx(PARAMS.p_S * max(1.0, PARAMS.A_A / PARAMS.A_bar))


# ----------------------------------------------------------------------------- data and models
@pytest.fixture(scope="module")
def log():
    proto = PgnnProtocol(strokes=1, seed=5)
    return pgnn_dataset(VirtualRig(PARAMS), proto, settings=SimulationSettings(jit=False))


@pytest.fixture(scope="module")
def data(log):
    return recurrent_data(log, PARAMS, Ts=TS)


@pytest.fixture(scope="module")
def rig_layer():
    return physics_layer(PhysicsSource.RIG, PARAMS, Ts=TS, speed=0.04)


@pytest.fixture(scope="module")
def model(data, rig_layer):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return train_pgnn(data, rig_layer.theta_phy, Ts=TS, settings=TrainingSettings(epochs=12, seed=1))


def _free_run_by_hand(spec: FeedforwardSpec, data, idx: np.ndarray) -> np.ndarray:
    out = []
    for c in runs(data, idx):
        u = data.phi[c[0], 4]
        for r in c:
            x = data.phi[r, :5].copy()
            x[4] = u
            u = float(np.clip(spec.evaluate(x), spec.u_min, spec.u_max))
            out.append(u)
    return np.array(out)


def test_free_run_feeds_back_the_models_own_output(model, data):
    idx = np.concatenate([data.val[:40], data.val[100:160]])  # two runs
    assert len(runs(data, idx)) == 2
    np.testing.assert_allclose(free_run(model.spec, data, idx), _free_run_by_hand(model.spec, data, idx), rtol=1e-13)


def test_scores_are_what_they_say(model, data):
    s = prediction_scores(model.spec, data)
    y = data.target[data.val]
    assert s["persistence_mse"] == pytest.approx(np.mean((data.phi[data.val, 4] - y) ** 2))
    assert s["free_run_mse"] == pytest.approx(np.mean((_free_run_by_hand(model.spec, data, data.val) - y) ** 2))
    assert s["skill_free_run"] == pytest.approx(1 - s["free_run_mse"] / s["hold_mse"])
    assert model.metrics["free_run_mse"] == s["free_run_mse"]


def test_default_pgnn_is_certified_and_clipped_to_its_box(model, data):
    cert = model.metrics["certificate"]
    assert cert["bound"] < CONTRACTION_TARGET < 1.0
    box = InputBox.from_dict(cert["box"])
    assert box.pL == admissible_pL(PARAMS)
    assert (model.spec.u_min, model.spec.u_max) == box.u
    lo, hi = data.target[data.train].min(), data.target[data.train].max()
    assert box.u[0] < lo and box.u[1] > hi  # the training range widened by a margin
    # an independent sample of the box: autograd-free AD of the spec, never above the bound
    rng = np.random.default_rng(9)
    X = box.lower + (box.upper - box.lower) * rng.random((50_000, 5))
    assert model.spec.contraction_sampled(X) <= cert["bound"]


def test_free_run_selection_keeps_the_best_validation_epoch(model):
    h = model.history["free_run_val_mse"]
    best = int(np.argmin(h))
    assert model.history["selected_epoch"] == [best + 1]
    assert model.settings["selection"] == "free_run" and model.settings["objective"] == "free_run"


def test_free_run_loss_is_the_unrolled_error(data, rig_layer):
    """The training loss of one window equals a numpy unroll of the same torch weights."""
    from pgnn_casadi.learn._scaling import RegressorScaling, physics_layer_scaled
    from pgnn_casadi.learn._train import _PGNN, _Unroll

    settings = TrainingSettings(horizon=7, windows=3)
    sc = RegressorScaling.fit(data.phi[data.train], data.target[data.train])
    adj, b = physics_layer_scaled(rig_layer.theta_phy, sc)
    torch.manual_seed(0)
    net = _PGNN(adj, b, settings)
    un = _Unroll.of(data, sc, settings)
    Z = torch.tensor(sc.x(data.phi), dtype=torch.float32)
    Y = torch.tensor(sc.y(data.target), dtype=torch.float32)
    starts = un.starts[:3]
    got = float(un.loss(net, Z, Y, starts).detach())
    # by hand, in physical units, then scaled
    W = [m for m in net.net if isinstance(m, torch.nn.Linear)]
    total = 0.0
    for s0 in starts.tolist():
        u = data.phi[s0, 4]
        for k in range(7):
            x = data.phi[s0 + k].copy()
            x[4] = u
            z = (x - sc.m) / sc.S
            h = np.tanh(W[0].weight.detach().double().numpy() @ z[:5] + W[0].bias.detach().double().numpy())
            h = np.tanh(W[1].weight.detach().double().numpy() @ h + W[1].bias.detach().double().numpy())
            y = float((W[2].weight.detach().double().numpy() @ h + W[2].bias.detach().double().numpy())[0])
            y += float(z @ adj + b)
            u = sc.u(y)
            total += (y - sc.y(data.target[s0 + k])) ** 2 / 3
    assert got == pytest.approx(total / 7, rel=1e-4)


def test_one_step_objective_and_last_epoch_are_the_papers(data, rig_layer):
    st = TrainingSettings(epochs=3, seed=2, objective=Objective.ONE_STEP, selection=Selection.LAST)
    m = train_pgnn(data, rig_layer.theta_phy, Ts=TS, settings=st)
    assert "selected_epoch" not in m.history
    assert len(m.history["free_run_val_mse"]) == 3


def test_physics_layer_that_does_not_describe_the_data_warns(data, rig_layer):
    paper = physics_layer(PhysicsSource.PAPER, PARAMS, Ts=TS)
    with pytest.warns(PhysicsLayerWarning, match="worse than a constant opening"):
        chk = physics_layer_check(paper.theta_phy, data, Ts=TS)
    assert chk["free_run_mse"] > chk["constant_mse"]
    with warnings.catch_warnings():
        warnings.simplefilter("error", PhysicsLayerWarning)
        ok = physics_layer_check(rig_layer.theta_phy, data, Ts=TS)
    assert ok["free_run_mse"] < ok["constant_mse"]


def test_consistent_tau_ext_makes_table3_an_equilibrium():
    reduced = ReducedModel.from_parameters(PARAMS)
    pL_2ms = reduced.steady_state(reduced.operating_point.u_hat)[0]
    assert pL_2ms / 1e5 == pytest.approx(9.03, abs=0.01)  # the 9.0 bar with 2 ms
    tau = reduced.consistent_tau_ext()
    import dataclasses

    again = ReducedModel.from_parameters(dataclasses.replace(PARAMS, tau_ext=tau))
    assert again.steady_state(again.operating_point.u_hat)[0] == pytest.approx(again.operating_point.pL_hat)
    layer = physics_layer(PhysicsSource.PAPER_CONSISTENT_TAU, PARAMS, Ts=TS)
    assert layer.record()["tau_ext_s"] == pytest.approx(tau)
    assert physics_layer(PhysicsSource.PAPER, PARAMS, Ts=TS).steady_slope_pct_per_bar == pytest.approx(2.69, abs=0.01)
    assert layer.steady_slope_pct_per_bar == pytest.approx(0.81, abs=0.01)
    assert PhysicsSource("derived") is PhysicsSource.PAPER  # the old name


def test_standalone_nn_is_certified_too(data):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = train_standalone_nn(data, Ts=TS, settings=TrainingSettings(epochs=6, seed=4, hidden=(32, 32)))
    assert m.metrics["certificate"]["bound"] < 1.0


# ----------------------------------------------------------------------------- CLI
def test_cli_default_pgnn_is_certified_and_says_so(log, tmp_path, capsys):
    csv = tmp_path / "d.csv"
    write_log(log, csv)
    out = tmp_path / "m"
    rc = main(["train", "pgnn", "--data", str(csv), "--out", str(out), "--epochs", "8", "--no-progress"])
    assert rc == 0
    printed = json.loads(capsys.readouterr().out)
    art = json.loads((out / "artefact.json").read_text())
    assert set(art["certificate"]) == {"bound", "sampled_max", "box", "method"}
    assert art["certificate"]["bound"] < 1.0
    assert printed["certificate"] == art["certificate"]
    assert printed["free_run_mse"] == art["metrics"]["free_run_mse"]
    assert art["plant"]["physics"] == "rig"
    # the speed was taken from the log's moving rows: about the protocol's 40 mm/s (the soft velocity loop of
    # the realistic rig lets it sag under load)
    assert art["plant"]["speed_m_s"] == pytest.approx(0.040, rel=0.05)


def test_cli_old_physics_name_is_the_papers_layer(log, tmp_path, capsys):
    csv = tmp_path / "d.csv"
    write_log(log, csv)
    rc = main(
        ["train", "pgnn", "--data", str(csv), "--out", str(tmp_path / "m"), "--epochs", "2", "--no-progress"]
        + ["--physics", "derived"]
    )
    assert rc == 0
    err = capsys.readouterr().err
    assert "worse than a constant opening" in err
    art = json.loads((tmp_path / "m" / "artefact.json").read_text())
    assert art["plant"]["physics"] == "paper" and art["plant"]["tau_ext_s"] == PARAMS.tau_ext


@pytest.mark.slow
def test_ten_training_seeds_are_all_certified(data, rig_layer):
    """Acceptance 1 in small: the default PGNN, ten seeds of the weights and batches, every one certified."""
    bounds = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed in range(10):
            m = train_pgnn(data, rig_layer.theta_phy, Ts=TS, settings=TrainingSettings(epochs=20, seed=seed))
            bounds.append(m.metrics["certificate"]["bound"])
            # and better than the training rows' mean opening (one stroke of data is too little to beat
            # holding the validation run's first opening every time)
            assert m.metrics["free_run_mse"] < m.metrics["physics_layer"]["constant_mse"]
    assert max(bounds) < 1.0, bounds


def test_identified_layer_leaves_the_network_a_margin(data):
    """The identified layer's weight on u[k-1] is capped at the guard's 0.9, below the certificate's 0.98."""
    from pgnn_casadi.learn import ContractionGuard, fit_physical_model

    free = fit_physical_model(data, Ts=TS, contracting=False).spec.theta_phy[4]
    layer = physics_layer(PhysicsSource.IDENTIFIED, PARAMS, Ts=TS, data=data)
    assert abs(layer.theta_phy[4]) <= ContractionGuard().target + 1e-12
    if abs(free) <= ContractionGuard().target:  # the cap is inactive: the plain least-squares fit
        np.testing.assert_allclose(layer.theta_phy, fit_physical_model(data, Ts=TS, contracting=False).spec.theta_phy)


def test_the_certificates_fallback_warns_that_it_changed_the_model():
    """A network whose slope in u[k-1] is certified only after scaling its weights says so."""
    from pgnn_casadi.errors import CertificationFallbackWarning
    from pgnn_casadi.learn import ContractionGuard
    from pgnn_casadi.learn._train import _certified

    base = _net(5, gain=3.0)
    assert certify(base, BOX).bound >= CONTRACTION_TARGET  # the premise: not certifiable as trained

    def build(s: float) -> FeedforwardSpec:
        l1, l2 = base.layers
        W = l1.W.copy()
        W[:, 4] *= s
        return dataclasses.replace(base, layers=(DenseLayer(W, l1.b, l1.activation), l2))

    with pytest.warns(CertificationFallbackWarning, match="scaled by"):
        _spec, cert, s = _certified(build, BOX, ContractionGuard())
    assert 0.0 <= s < 1.0 and cert.bound < CONTRACTION_TARGET
    with warnings.catch_warnings():  # and no warning when the model is certified as trained
        warnings.simplefilter("error", CertificationFallbackWarning)
        _certified(lambda s: build(0.0), BOX, ContractionGuard())
