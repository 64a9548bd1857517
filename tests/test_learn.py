"""Learning stage (issue 5): data, scaling (Eq. 52), PGNN / NN / LM / LS training, artefacts, CLI."""

from __future__ import annotations

import json
import re
import warnings

import numpy as np
import pytest
import torch

from pgnn_casadi.cli import main
from pgnn_casadi.errors import ArtefactError
from pgnn_casadi.feedforward import FeedforwardKind
from pgnn_casadi.learn import (
    BenchmarkProtocol,
    ContractionGuard,
    LMSettings,
    PgnnProtocol,
    RegressorScaling,
    SplitMode,
    TrainingSettings,
    benchmark_data,
    benchmark_dataset,
    fit_physical_model,
    load_model,
    pgnn_dataset,
    physics_layer_scaled,
    recurrent_data,
    save_model,
    train_benchmark_nn,
    train_pgnn,
    train_standalone_nn,
)
from pgnn_casadi.learn._train import _PGNN
from pgnn_casadi.plant import paper_parameters
from pgnn_casadi.reduce import DiscreteInverse, ReducedModel
from pgnn_casadi.sim import SimulationSettings, VirtualRig

PARAMS = paper_parameters()
TS = 0.004
QUICK = TrainingSettings(epochs=4, seed=3)


@pytest.fixture(scope="module")
def pgnn_log():
    proto = PgnnProtocol(strokes=1, speed=0.08, return_speed=0.08, seed=5)
    return pgnn_dataset(VirtualRig.ideal(PARAMS), proto, settings=SimulationSettings(max_step=2.5e-4))


@pytest.fixture(scope="module")
def data(pgnn_log):
    return recurrent_data(pgnn_log, PARAMS)


@pytest.fixture(scope="module")
def theta():
    return DiscreteInverse.from_reduced(ReducedModel.from_parameters(PARAMS), Ts=TS).theta_phy


@pytest.fixture(scope="module")
def pgnn_model(data, theta):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return train_pgnn(data, theta, Ts=TS, settings=QUICK)


def test_dataset_keeps_positive_strokes_only(pgnn_log):
    assert np.all(pgnn_log["v_mm_s"] > 0)
    assert set(np.unique(pgnn_log["segment"])) == {0.0}
    assert np.all(pgnn_log["v2_mm_s"] >= 80.0 - 1e-9)
    dt = np.diff(pgnn_log.t)
    assert np.allclose(dt, 1 / 250.0)


def test_split_is_chronological_and_rows_align(data, pgnn_log):
    assert data.train.max() < data.val.min()
    assert abs(data.train.size / data.n - 0.7) < 1e-3
    # row j: phi = [pL[k+1], pL[k], pL[k-1], pL[k-2], u[k-1], 1] with target u[k]
    pL = pgnn_log["F_N"] / PARAMS.A_bar
    u = pgnn_log["u_pct"]
    k = int(np.searchsorted(pgnn_log.t, data.time[10]))
    assert np.allclose(data.phi[10], [pL[k + 1], pL[k], pL[k - 1], pL[k - 2], u[k - 1], 1.0])
    assert data.target[10] == u[k]


def test_shuffled_split_differs(pgnn_log):
    d = recurrent_data(pgnn_log, PARAMS, split=SplitMode.SHUFFLED, seed=1)
    assert d.val.min() < d.train.max()


def test_scaling_statistics_come_from_training_rows_only(data):
    sc = RegressorScaling.fit(data.phi[data.train], data.target[data.train])
    assert np.allclose(sc.m[:4], data.phi[data.train, :4].mean(axis=0))
    assert np.allclose(sc.S[:4], data.phi[data.train, :4].std(axis=0))
    assert sc.m[4] == data.phi[data.train, 4].min()
    assert sc.u_range == pytest.approx(np.ptp(data.target[data.train]))
    assert (sc.S[5], sc.m[5]) == (1.0, 0.0)


def test_eq52_scaled_physics_layer_equals_physical(data, theta):
    sc = RegressorScaling.fit(data.phi[data.train], data.target[data.train])
    adj, b = physics_layer_scaled(theta, sc)
    scaled = sc.x(data.phi) @ adj + b
    physical = (data.phi @ theta - sc.u_min) / sc.u_range
    assert np.max(np.abs(scaled - physical)) <= 1e-12 * max(1.0, np.max(np.abs(physical)))
    # and mapped back to %: u_min + u_range * (theta_adj . z + b) = theta . phi
    back = sc.u(scaled)
    assert np.max(np.abs(back - data.phi @ theta)) <= 1e-12 * np.max(np.abs(data.phi @ theta))


def test_pgnn_physics_layer_is_fixed_and_exported(pgnn_model, theta):
    # never trained: the exported physics layer is theta* itself
    assert np.allclose(pgnn_model.spec.theta_phy, theta, rtol=1e-6, atol=1e-12)
    assert np.array_equal(pgnn_model.state["theta"], pgnn_model.state["theta_star"])


def _numpy_pgnn(state: dict, sc: RegressorScaling, phi: np.ndarray) -> np.ndarray:
    """Independent forward pass from the torch state dict (not the package's spec)."""
    z = (phi - sc.m) / sc.S
    y = z @ state["theta"].astype(np.float64) + float(state["b_phy"])
    h = z[:, :5]
    ws = sorted(k for k in state if k.startswith("net.") and k.endswith(".weight"))
    for i, k in enumerate(ws):
        h = h @ state[k].T.astype(np.float64) + state[k.replace("weight", "bias")].astype(np.float64)
        if i < len(ws) - 1:
            h = np.tanh(h)
    return sc.u_min + sc.u_range * (y + h[:, 0])


def test_numpy_forward_matches_torch(pgnn_model, data):
    sc = RegressorScaling.fit(data.phi[data.train], data.target[data.train])
    adj, b = physics_layer_scaled(np.zeros(6), sc)
    model = _PGNN(adj, b, QUICK)
    model.load_state_dict({k: torch.tensor(v) for k, v in pgnn_model.state.items()})
    with torch.no_grad():
        y = model(torch.tensor(sc.x(data.phi), dtype=torch.float32)).double().numpy()
    u_torch = sc.u(y)
    u_numpy = _numpy_pgnn(pgnn_model.state, sc, data.phi)
    assert np.max(np.abs(u_torch - u_numpy)) <= 1e-6 * max(1.0, np.max(np.abs(u_numpy)))
    # the exported spec (float64 copy of the weights) agrees too
    u_spec = pgnn_model.spec.evaluate(data.phi[:, :5])
    assert np.max(np.abs(u_spec - u_numpy)) < 1e-9


def test_same_seed_gives_identical_weights(data, theta):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        a = train_pgnn(data, theta, Ts=TS, settings=TrainingSettings(epochs=2, seed=11))
        b = train_pgnn(data, theta, Ts=TS, settings=TrainingSettings(epochs=2, seed=11))
        c = train_pgnn(data, theta, Ts=TS, settings=TrainingSettings(epochs=2, seed=12))
    assert all(np.array_equal(a.state[k], b.state[k]) for k in a.state)
    assert not all(np.array_equal(a.state[k], c.state[k]) for k in a.state)


def test_metrics_report_mse_in_percent_and_contraction(pgnn_model, data):
    m = pgnn_model.metrics
    u_hat = pgnn_model.spec.evaluate(data.phi[data.val, :5])
    assert m["val_mse"] == pytest.approx(np.mean((u_hat - data.target[data.val]) ** 2))
    assert "%" in m["mse_unit"]
    c = m["contraction"]
    assert set(c) == {"sampled", "bound", "physics_layer", "certified_bound"}
    assert c["sampled"] <= c["bound"] + 1e-12
    assert c["sampled"] <= c["certified_bound"] + 1e-12
    assert c["certified_bound"] == m["certificate"]["bound"]
    assert c["physics_layer"] == pytest.approx(pgnn_model.spec.theta_phy[4])


def test_contraction_bound_is_an_upper_bound(pgnn_model, data):
    rng = np.random.default_rng(0)
    X = data.phi[:, :5] + rng.normal(0, 1, (data.n, 5)) * data.phi[:, :5].std(axis=0)
    assert pgnn_model.spec.contraction_sampled(X) <= pgnn_model.spec.contraction_bound() + 1e-12


def test_contraction_guard_keeps_the_bound_below_target(data):
    guarded = train_standalone_nn(
        data,
        Ts=TS,
        settings=TrainingSettings(
            hidden=(32, 32), epochs=6, seed=2, contraction=ContractionGuard(target=0.8, weight=100.0)
        ),
    )
    assert guarded.metrics["contraction"]["bound"] < 1.0


def test_unstable_bound_warns(pgnn_model):
    from pgnn_casadi.errors import ContractionWarning
    from pgnn_casadi.feedforward import DenseLayer, FeedforwardSpec
    from pgnn_casadi.learn import warn_if_not_contracting

    big = FeedforwardSpec(
        **{
            **pgnn_model.spec.__dict__,
            "layers": tuple(DenseLayer(ly.W * 10.0, ly.b, ly.activation) for ly in pgnn_model.spec.layers),
        }
    )
    with pytest.warns(ContractionWarning, match="contraction bound .* >= 1"):
        assert warn_if_not_contracting(big) >= 1.0
    small = FeedforwardSpec(
        **{
            **pgnn_model.spec.__dict__,
            "layers": tuple(DenseLayer(ly.W * 1e-3, ly.b, ly.activation) for ly in pgnn_model.spec.layers),
        }
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert warn_if_not_contracting(small) < 1.0


def test_physical_model_is_least_squares(data):
    m = fit_physical_model(data, Ts=TS, contracting=False)
    A, y = data.phi[data.train], data.target[data.train]
    ref = np.linalg.lstsq(A / np.abs(A).max(axis=0), y, rcond=None)[0] / np.abs(A).max(axis=0)
    assert np.allclose(m.spec.theta_phy, ref, rtol=1e-8)
    # normal equations hold: the residual is orthogonal to every regressor column
    r = y - A @ m.spec.theta_phy
    assert np.all(np.abs(A.T @ r) <= 1e-6 * np.abs(A).sum(axis=0) * np.abs(r).max())


def test_contracting_physical_model_is_the_constrained_least_squares(data):
    """The default keeps |theta[u[k-1]]| <= 0.98: with the bound active, the other coefficients are the
    least-squares solution given it (KKT: residual orthogonal to the free columns, and the bound's
    multiplier pushes towards the unconstrained optimum)."""
    from pgnn_casadi.learn import CONTRACTION_TARGET

    free = fit_physical_model(data, Ts=TS, contracting=False).spec.theta_phy
    m = fit_physical_model(data, Ts=TS)
    th = m.spec.theta_phy
    assert abs(th[4]) <= CONTRACTION_TARGET + 1e-15
    A, y = data.phi[data.train], data.target[data.train]
    r = y - A @ th
    keep = [0, 1, 2, 3, 5]
    assert np.all(np.abs(A[:, keep].T @ r) <= 1e-6 * np.abs(A[:, keep]).sum(axis=0) * np.abs(r).max())
    if abs(free[4]) > CONTRACTION_TARGET:
        assert th[4] == pytest.approx(np.sign(free[4]) * CONTRACTION_TARGET)
        # the gradient of the squared error in theta[4] points back towards the unconstrained side
        assert np.sign(A[:, 4] @ r) == np.sign(free[4])
    else:
        assert np.allclose(th, free)
    assert m.metrics["certificate"]["method"] == "affine"
    assert m.metrics["certificate"]["bound"] == pytest.approx(abs(th[4]))


def test_eq44_option_trains_theta(data, theta):
    from pgnn_casadi.learn import Eq44Regularizer

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = train_pgnn(
            data, theta, Ts=TS, settings=TrainingSettings(epochs=2, regularizer=Eq44Regularizer(lambda_phy=1e-3))
        )
    assert not np.array_equal(m.state["theta"], m.state["theta_star"])


@pytest.fixture(scope="module")
def bench_table():
    proto = BenchmarkProtocol(
        speeds=(0.01, 0.02, 0.03, 0.04, 0.05), forces=(1000.0, 2000.0, 3000.0, 4000.0), settle=1.2, average=0.3
    )
    return benchmark_dataset(VirtualRig.ideal(PARAMS).nominal(), proto, settings=SimulationSettings(max_step=2.5e-4))


def test_benchmark_rig_agrees_with_rootfinder(bench_table):
    ok = np.isfinite(bench_table.u) & np.isfinite(bench_table.u_solve)
    assert ok.sum() >= 15
    assert np.max(np.abs(bench_table.u[ok] - bench_table.u_solve[ok])) < 0.05


def test_lm_converges_in_fewer_epochs_than_adam(bench_table):
    d = benchmark_data(bench_table, seed=1)
    m = train_benchmark_nn(d, settings=LMSettings(epochs=60, seed=1), adam_epochs=300)
    lm_best = min(m.history["val_loss"])
    assert m.metrics["adam"]["lm_best_val_loss_scaled"] == lm_best
    reached = m.metrics["adam"]["epochs_to_reach_lm_val_loss"]
    assert reached is None or reached > m.metrics["best_epoch"]
    # the spec evaluates the trained network on SI inputs
    assert np.isfinite(m.metrics["test_mse"])


def test_artefact_round_trip_and_version_check(pgnn_model, tmp_path, data):
    out = save_model(pgnn_model, tmp_path / "m", data_hash="abc")
    back = load_model(out, kind=FeedforwardKind.PGNN)
    assert np.array_equal(back.spec.evaluate(data.phi[:50, :5]), pgnn_model.spec.evaluate(data.phi[:50, :5]))
    assert back.metrics["val_mse"] == pgnn_model.metrics["val_mse"]
    with pytest.raises(ArtefactError, match="holds a pgnn model"):
        load_model(out, kind=FeedforwardKind.BENCHMARK_NN)
    meta = json.loads((out / "artefact.json").read_text())
    meta["format"] = "pgnn-casadi/model/0"
    (out / "artefact.json").write_text(json.dumps(meta))
    with pytest.raises(ArtefactError, match="retrain"):
        load_model(out)
    with pytest.raises(ArtefactError, match="not a model directory"):
        load_model(tmp_path)


def test_cli_train_physical_and_refuse_existing(pgnn_log, tmp_path, capsys):
    data_file = tmp_path / "d.csv"
    pgnn_log.write(data_file)
    out = tmp_path / "phys"
    assert main(["train", "physical", "--data", str(data_file), "--out", str(out), "--no-progress"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["kind"] == "physical" and metrics["val_mse"] > 0
    before = (out / "feedforward.json").read_bytes()
    assert main(["train", "physical", "--data", str(data_file), "--out", str(out), "--no-progress"]) == 2
    assert (out / "feedforward.json").read_bytes() == before
    assert "exists" in capsys.readouterr().err


def test_cli_train_pgnn_with_rig_physics(pgnn_log, tmp_path, capsys):
    """--physics rig: the physics layer is the discrete inverse of the imposed-speed model."""
    from pgnn_casadi.reduce import ImposedSpeedModel

    data_file = tmp_path / "d.csv"
    pgnn_log.write(data_file)
    out = tmp_path / "rig"
    args = [
        "train",
        "pgnn",
        "--data",
        str(data_file),
        "--out",
        str(out),
        "--no-progress",
        "--epochs",
        "2",
        "--physics",
        "rig",
        "--speed",
        "36 mm/s",
    ]
    assert main(args) == 0
    tm = load_model(out)
    theta = tm.spec.theta_phy
    assert tm.plant["physics"] == "rig" and tm.plant["speed_m_s"] == pytest.approx(0.036)
    assert tm.plant["A_bar_m2"] == PARAMS.A_bar and tm.plant["p_S_Pa"] == PARAMS.p_S
    want = DiscreteInverse.from_imposed_speed(ImposedSpeedModel.from_parameters(PARAMS, speed=0.036)).theta_phy
    np.testing.assert_allclose(theta, want, rtol=2e-7)  # stored as the model's float32 weights
    # a bare number is refused (units travel with data), as is the printed Eq. 47; nothing is written
    for bad, msg in ((["--speed", "36"], "unit"), (["--speed", "40 mm/s", "--scheme", "paper"], "Eq. 47")):
        o2 = tmp_path / f"bad{len(bad)}"
        argv = [
            "train",
            "pgnn",
            "--data",
            str(data_file),
            "--out",
            str(o2),
            "--no-progress",
            "--epochs",
            "1",
            "--physics",
            "rig",
            *bad,
        ]
        assert main(argv) == 2
        assert msg in capsys.readouterr().err
        assert not o2.exists() or not any(o2.iterdir())


def test_data_sampled_at_another_rate_than_ts_is_refused(pgnn_log, tmp_path, capsys):
    """A 500 Hz log must not train a model labelled Ts = 4 ms (its regressor rows are 2 ms apart)."""
    import dataclasses

    from pgnn_casadi.errors import LogFormatError

    fast = dataclasses.replace(pgnn_log, t=pgnn_log.t / 2)  # the same samples, 2 ms apart
    with pytest.raises(LogFormatError, match=r"sampled every 2 ms but the models run at Ts = 4 ms"):
        recurrent_data(fast, PARAMS, Ts=0.004)
    assert recurrent_data(fast, PARAMS, Ts=0.002).target.size == recurrent_data(pgnn_log, PARAMS, Ts=0.004).target.size
    f = tmp_path / "fast.csv"
    fast.write(f)
    assert main(["train", "physical", "--data", str(f), "--out", str(tmp_path / "m"), "--no-progress"]) == 2
    assert "--Ts 0.002" in capsys.readouterr().err and not (tmp_path / "m").exists()
    assert (
        main(["train", "physical", "--data", str(f), "--Ts", "2 ms", "--out", str(tmp_path / "m2"), "--no-progress"])
        == 0
    )  # --Ts with a unit
    assert load_model(tmp_path / "m2").spec.Ts == 0.002


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["physical", "--Ts", "0"], "--Ts 0.0: the sampling period must be a positive"),
        (["nn", "--Ts", "nan"], "--Ts = 'nan': the value is not finite"),
        (["nn", "--Ts", "4 bar"], "expected a time"),
        (["pgnn", "--epochs", "0"], "--epochs 0: give at least 1"),
        (["benchmark", "--epochs", "-3"], "--epochs -3"),
        (["pgnn", "--eq44", "nan"], "--eq44 nan"),
        (["pgnn", "--eq44", "-1"], "--eq44 -1.0"),
        (["benchmark", "--seed", "-1"], "--seed -1: give a non-negative integer"),
        (["nn", "--physics", "paper"], "--physics does not apply to 'train nn'"),
        (
            ["pgnn", "--physics", "paper", "--speed", "30 mm/s"],
            "--speed does not apply to 'train pgnn' without --physics rig",
        ),
        (["physical", "--objective", "one_step"], "--objective does not apply to 'train physical'"),
        (["pgnn", "--horizon", "0"], "--horizon 0: give at least 1 sample"),
        (["pgnn", "--speed", "-3 mm/s"], "--speed '-3 mm/s': give a positive speed"),
    ],
)
def test_cli_train_refuses_options_that_would_mislabel_the_model(pgnn_log, tmp_path, capsys, argv, message):
    f = tmp_path / "d.csv"
    pgnn_log.write(f)
    out = tmp_path / "m"
    assert main(["train", argv[0], "--data", str(f), "--out", str(out), "--no-progress", *argv[1:]]) == 2
    assert message in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("v_mm_s,F_N,u_pct\n10,1000,2.5\n10,2000\n", "line 3: 2 values, the header has 3 columns"),
        ("v_mm_s,F_N,F_N,u_pct\n10,1000,1000,2.5\n", "duplicate column(s) F_N"),
        ("v_mm_s,F_N,u_pct\nnan,1000,2.5\n", "v_mm_s must be a finite number in every row"),
        ("v_mm_s,F_N,u_pct\n10,1000,inf\n", "u_pct holds an infinite value"),
    ],
)
def test_benchmark_table_errors_name_file_and_line(tmp_path, text, message):
    from pgnn_casadi.errors import LogFormatError
    from pgnn_casadi.learn import read_benchmark_table

    p = tmp_path / "bench.csv"
    p.write_text(text, encoding="utf-8")
    with pytest.raises(LogFormatError, match=re.escape(message)) as exc:
        read_benchmark_table(p)
    assert "bench.csv" in str(exc.value)


def test_a_spec_with_non_finite_numbers_is_refused(pgnn_model, tmp_path):
    """A corrupted feedforward.json (NaN weight, NaN Ts) must not run in a closed loop."""
    d = save_model(pgnn_model, tmp_path / "m")
    spec = json.loads((d / "feedforward.json").read_text())
    for key, value in (("W", None), ("Ts", float("nan"))):
        broken = json.loads(json.dumps(spec))
        if key == "W":
            broken["layers"][0]["W"][0][0] = float("nan")
        else:
            broken["Ts"] = value
        (d / "feedforward.json").write_text(json.dumps(broken))
        with pytest.raises(ArtefactError, match=r"feedforward\.json: .*(non-finite weights|Ts = nan)"):
            load_model(d)


def test_benchmark_data_needs_two_speeds_and_two_forces():
    from pgnn_casadi.errors import LogFormatError
    from pgnn_casadi.learn import BenchmarkTable

    v = np.full(8, 0.02)
    F = np.linspace(1000.0, 4000.0, 8)
    with pytest.raises(LogFormatError, match="every valid row has the same v_mm_s"):
        benchmark_data(BenchmarkTable(v, F, 0.25 * v * 1e3 + 3e-4 * F, np.full(8, np.nan)))
