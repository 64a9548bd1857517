"""Torch -> CasADi export: the exported SX Functions against torch models rebuilt from their state.

Small models are trained once per module on synthetic data (a random-ramp load-pressure series and
a synthetic inverse for the recurrent models, a smooth speed x force table for the benchmark NN):
the export's correctness does not depend on the data, and this keeps the module to a few seconds.
"""

from __future__ import annotations

import warnings

import casadi as ca
import numpy as np
import pytest
import torch

from pgnn_casadi.errors import ArtefactError, OutputExistsError
from pgnn_casadi.feedforward import (
    CASADI_FILES,
    FeedforwardKind,
    load_casadi_functions,
    write_casadi_functions,
)
from pgnn_casadi.learn import (
    BenchmarkTable,
    LMSettings,
    RegressionData,
    RegressorScaling,
    TorchFeedforward,
    TrainedModel,
    TrainingSettings,
    benchmark_data,
    fit_physical_model,
    load_model,
    random_inputs,
    save_model,
    train_benchmark_nn,
    train_pgnn,
    train_standalone_nn,
    verify_export,
)
from pgnn_casadi.plant import paper_parameters
from pgnn_casadi.reduce import DiscreteInverse, ReducedModel
from pgnn_casadi.sim import random_ramps

EPS32 = float(np.finfo(np.float32).eps)


def _synthetic_rows():
    """pL: random ramps 10..50 bar at 250 Hz; u: a stable linear inverse plus a mild nonlinearity."""
    pL = random_ramps(8.0, fs=250.0, low=10e5, high=50e5, seed=4)
    u = np.empty_like(pL)
    u[:3] = 10.0
    for k in range(2, pL.size - 1):
        u[k] = (
            0.6 * u[k - 1]
            + 2e-6 * (pL[k + 1] - pL[k]) * 50
            + 1.0e-6 * pL[k]
            + 0.3 * np.tanh((pL[k] - 30e5) / 10e5)
            + 1.5
        )
    k = np.arange(2, pL.size - 1)
    phi = np.column_stack([pL[k + 1], pL[k], pL[k - 1], pL[k - 2], u[k - 1], np.ones(k.size)])
    return RegressionData(phi, u[k], np.zeros(k.size), k / 250.0, np.arange(k.size), np.arange(0))


@pytest.fixture(scope="module")
def models() -> dict[FeedforwardKind, TrainedModel]:
    data = _synthetic_rows()
    theta = DiscreteInverse.from_reduced(ReducedModel.from_parameters(paper_parameters())).theta_phy
    s = TrainingSettings(epochs=2)
    v = np.repeat(np.array([5.0, 15.0, 25.0, 35.0, 45.0]) * 1e-3, 5)
    F = np.tile(np.array([1000.0, 2000.0, 3000.0, 4000.0, 5000.0]), 5)
    u = 0.29 * v * 1e3 + 1e-4 * F + 0.05 * (F * 1e-3) ** 2
    table = BenchmarkTable(v, F, u, np.full(v.size, np.nan))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # contraction warnings of the tiny models are irrelevant here
        return {
            FeedforwardKind.PGNN: train_pgnn(data, theta, Ts=0.004, settings=s),
            FeedforwardKind.STANDALONE_NN: train_standalone_nn(
                data, Ts=0.004, settings=TrainingSettings(epochs=2, hidden=(32, 32))
            ),
            FeedforwardKind.PHYSICAL: fit_physical_model(data, Ts=0.004),
            FeedforwardKind.BENCHMARK_NN: train_benchmark_nn(benchmark_data(table), settings=LMSettings(epochs=15)),
        }


@pytest.mark.parametrize("kind", list(FeedforwardKind))
def test_export_equals_float64_torch_to_1e12(models, kind) -> None:
    """Acceptance check 1 (float64 part): 10^4 random inputs, |CasADi - torch float64 copy| <= 1e-12."""
    check = verify_export(models[kind], n=10_000, seed=1)
    assert check.n == 10_000
    assert check.max_abs_float64 <= 1e-12, check
    # the sample reaches well outside the training domain (spread 3 in scaled units)
    assert check.u_range[1] - check.u_range[0] > 1.0


@pytest.mark.parametrize("kind", [FeedforwardKind.PGNN, FeedforwardKind.STANDALONE_NN])
def test_export_against_float32_torch(models, kind) -> None:
    """Float32 part: the difference to the float32 torch model is float32 rounding of torch itself.

    The CasADi export (float64 arithmetic on the float32 weights) differs from torch's float32
    evaluation exactly by torch's own rounding (torch float32 vs the same weights in float64),
    and that rounding is within a few float32 epsilons of the magnitudes involved.
    """
    m = models[kind]
    assert TorchFeedforward(m).dtype is torch.float32
    X = random_inputs(m.spec, 10_000, seed=2)
    u_cas, u_phy, u_nn = (
        np.array(o).ravel() for o in m.spec.step_function().map(X.shape[0])(X[:, :4].T, X[:, 4][None, :])
    )
    u32 = TorchFeedforward(m)(X)
    u64 = TorchFeedforward(m, dtype="float64")(X)
    np.testing.assert_allclose(u_cas - u32, u64 - u32, rtol=0, atol=1e-12)
    # forward-error estimate of float32 arithmetic: a few epsilons of the magnitudes summed (the
    # physics part, the correction and the target range the network's output is scaled by)
    bound = 16 * EPS32 * (1.0 + np.abs(u_phy) + np.abs(u_nn) + m.spec.output_scale)
    assert np.all(np.abs(u_cas - u32) <= bound)
    check = verify_export(m, n=10_000, seed=2)
    assert check.torch_dtype == "float32"
    assert check.max_abs_trained == pytest.approx(float(np.max(np.abs(u_cas - u32))), rel=1e-9)


def test_torch_reference_is_built_from_the_state_dict(models) -> None:
    """The torch side uses the state dict (float32 weights), not the spec's float64 layers, and the
    target scaling it recovers is the one of the training rows."""
    m = models[FeedforwardKind.PGNN]
    data = _synthetic_rows()
    sc = RegressorScaling.fit(data.phi[data.train], data.target[data.train])
    ref = TorchFeedforward(m)
    assert ref._u_min == pytest.approx(sc.u_min, abs=1e-12)
    np.testing.assert_array_equal(m.spec.input_offset, sc.m[:5])
    W0 = ref.net[0].weight.detach().numpy()
    np.testing.assert_array_equal(W0, m.state["net.0.weight"])
    # a corrupted state dict is visible in the comparison (the check is not vacuous)
    broken = TrainedModel(
        m.kind, m.spec, {**m.state, "net.0.bias": m.state["net.0.bias"] + 0.01}, m.history, m.metrics, m.settings
    )
    assert verify_export(broken, n=200).max_abs_float64 > 1e-6


def test_physical_export_equals_the_inverse_function(models) -> None:
    """The physical model's ff_step equals DiscreteInverse.function() of the same theta (independent code)."""
    m = models[FeedforwardKind.PHYSICAL]
    inv = DiscreteInverse.from_theta(m.spec.theta_phy, Ts=0.004)
    X = random_inputs(m.spec, 500, seed=3)
    a = np.array(m.spec.step_function().map(500)(X[:, :4].T, X[:, 4][None, :])[0]).ravel()
    b = np.array(inv.function().map(500)(X[:, :4].T, X[:, 4][None, :])).ravel()
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


def test_benchmark_export_matches_mapminmax_by_hand(models) -> None:
    """The benchmark NN in SI equals the paper's workflow: inputs in mm/s and kN, mapminmax to [-1, 1]."""
    m = models[FeedforwardKind.BENCHMARK_NN]
    net = m.state
    X = np.array([[0.02, 2500.0], [0.045, 4800.0], [0.005, 1000.0]])
    Xe = np.column_stack([X[:, 0] * 1e3, X[:, 1] * 1e-3])
    data_X = np.column_stack([np.repeat([5.0, 15, 25, 35, 45], 5), np.tile([1.0, 2, 3, 4, 5], 5)])
    d = benchmark_data(BenchmarkTable(data_X[:, 0] * 1e-3, data_X[:, 1] * 1e3, np.ones(25), np.full(25, np.nan)))
    lo, hi = data_X[d.train].min(axis=0), data_X[d.train].max(axis=0)
    h = (Xe - 0.5 * (lo + hi)) / (0.5 * (hi - lo))
    for i in (0, 2):
        h = np.maximum(h @ net[f"{i}.weight"].T + net[f"{i}.bias"], 0.0)
    y = (h @ net["4.weight"].T + net["4.bias"])[:, 0]
    u = m.spec.output_offset + m.spec.output_scale * y
    f = m.spec.step_function()
    got = np.array([float(f(v, F)[0]) for v, F in X])
    np.testing.assert_allclose(got, u, rtol=1e-12, atol=1e-12)


def test_ff_update_shifts_history_and_feeds_back_the_saturated_output(models) -> None:
    m = models[FeedforwardKind.PGNN]
    spec = m.spec
    upd = spec.recurrent_step_function()
    s = np.array([30e5, 29e5, 28e5, 12.0])
    nxt = 31e5
    u, s_next, u_phy, u_nn = (np.array(o).ravel() for o in upd(s, nxt))
    x = np.array([nxt, *s])
    expect = float(np.clip(spec.evaluate(x), spec.u_min, spec.u_max))
    assert float(u[0]) == pytest.approx(expect, abs=1e-12)
    np.testing.assert_allclose(s_next, [nxt, s[0], s[1], expect], rtol=0, atol=1e-9)
    assert float(u_phy[0] + u_nn[0]) == pytest.approx(float(spec.evaluate(x)), abs=1e-12)


def test_casadi_files_round_trip(models, tmp_path) -> None:
    m = models[FeedforwardKind.PGNN]
    mdir = save_model(m, tmp_path / "pgnn")
    assert all((mdir / f).is_file() for f in CASADI_FILES.values())  # save_model writes them before publishing
    paths = write_casadi_functions(load_model(mdir).spec, mdir, force=True)
    assert sorted(p.name for p in paths) == sorted(CASADI_FILES.values())
    fns = load_casadi_functions(mdir)
    f0 = m.spec.step_function()
    f1 = fns["ff_step"]
    assert f1.name_in() == ["pL_ref", "u_prev"] and f1.name_out() == ["u_ff", "u_phy", "u_nn"]
    X = random_inputs(m.spec, 50, seed=5)
    for x in X:
        assert float(f1(x[:4], x[4])[0]) == float(f0(x[:4], x[4])[0])
    assert fns["ff_update"].name_in() == ["s", "pL_next"]
    # a file loaded by plain CasADi (no pgnn-casadi needed to use it)
    g = ca.Function.load(str(mdir / "ff_update.casadi"))
    assert g.name() == "ff_update"
    with pytest.raises(OutputExistsError):
        write_casadi_functions(m.spec, mdir)
    write_casadi_functions(m.spec, mdir, force=True)


def test_benchmark_has_no_ff_update_and_errors_name_the_fix(models, tmp_path) -> None:
    m = models[FeedforwardKind.BENCHMARK_NN]
    paths = write_casadi_functions(m.spec, tmp_path)
    assert [p.name for p in paths] == ["ff_step.casadi"]
    assert load_casadi_functions(tmp_path)["ff_step"].name_in() == ["v", "F_ref"]
    with pytest.raises(ArtefactError, match="not a directory"):
        write_casadi_functions(m.spec, tmp_path / "missing")
    with pytest.raises(ArtefactError, match="export the model first"):
        load_casadi_functions(tmp_path / "empty_dir_that_does_not_exist")


def test_guarded_functions_are_bitwise_the_model_for_finite_inputs(models) -> None:
    """The closed loop's Functions: for finite inputs without a recorded u_range they are the plain
    model clipped to [u_min, u_max], bit for bit (the NaN guard only adds exact zeros)."""
    for kind in (FeedforwardKind.PGNN, FeedforwardKind.STANDALONE_NN, FeedforwardKind.PHYSICAL):
        spec = models[kind].spec
        assert spec.u_range is None and spec.output_range == (spec.u_min, spec.u_max)
        X = random_inputs(spec, 300, seed=7)
        X[:, 4] = np.clip(X[:, 4], spec.u_min, spec.u_max)  # a state u[k-1] the block can hold (it clamps others)
        # the unguarded Function of earlier versions, written out here
        s_sym, nxt = ca.SX.sym("s", 4), ca.SX.sym("pL_next")
        u_raw = spec.expressions(ca.vertcat(nxt, s_sym))[0]
        old = ca.Function("old", [s_sym, nxt], [ca.fmin(ca.fmax(u_raw, spec.u_min), spec.u_max)])
        args = (np.column_stack([X[:, 1:4], X[:, 4]]).T, X[:, 0][None, :])
        res = spec.recurrent_step_function().map(300)(*args)
        expect = np.array(old.map(300)(*args)).ravel()
        np.testing.assert_array_equal(np.array(res[0]).ravel(), expect)
        np.testing.assert_array_equal(np.array(res[1])[3], expect)
        np.testing.assert_allclose(expect, np.clip(spec.evaluate(X), spec.u_min, spec.u_max), rtol=1e-13, atol=1e-12)


def test_guarded_functions_hold_on_nan_and_clamp_to_the_training_range(models, tmp_path) -> None:
    import dataclasses

    m = models[FeedforwardKind.PGNN]
    (lo, hi), source = m.spec.training_range()
    assert "u[k-1]" in source and lo < hi
    spec = dataclasses.replace(m.spec, u_range=(lo, hi))
    upd = spec.recurrent_step_function()
    s = np.array([30e5, 29e5, 28e5, 0.5 * (lo + hi)])
    for bad in (np.nan, np.inf, -np.inf, 1e35):
        u, s_next, u_phy, u_nn = (np.array(o).ravel() for o in upd(s, bad))
        assert u[0] == s[3] and np.array_equal(s_next, [s[0], s[0], s[1], s[3]])  # held, jump 0
        assert np.isfinite(u_phy[0]) and np.isfinite(u_nn[0])
    u = np.array(upd.map(50)(np.tile(s, (50, 1)).T, np.linspace(-90e5, 90e5, 50)[None])[0]).ravel()
    assert np.all((u >= lo) & (u <= hi))
    for bad_state in ([np.nan, 29e5, 28e5, 10.0], [30e5, 29e5, 28e5, np.nan], [30e5, np.inf, 28e5, 1e9]):
        u, s_next, *_ = (np.array(o).ravel() for o in upd(np.array(bad_state), 31e5))
        assert np.isfinite(u[0]) and np.all(np.isfinite(s_next)) and lo <= u[0] <= hi
    # u_range is part of the spec's file (and only when set: older files keep their hash)
    spec.save(tmp_path / "ff.json")
    assert type(spec).load(tmp_path / "ff.json").u_range == (lo, hi)
    assert "u_range" not in m.spec.to_dict()
    # the benchmark's guarded step holds its previous output
    b = models[FeedforwardKind.BENCHMARK_NN].spec
    g = b.guarded_step_function()
    assert g.name_in() == ["s", "v", "F_ref"]
    u, s_next, *_ = (float(o) for o in g(12.0, np.nan, 3000.0))
    assert u == s_next == min(max(12.0, b.output_range[0]), b.output_range[1])
    assert float(g(12.0, 0.02, 3000.0)[0]) == pytest.approx(
        float(np.clip(b.evaluate(np.array([0.02, 3000.0])), *b.output_range)), abs=1e-12
    )
