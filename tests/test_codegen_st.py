"""ST / SCL / SX emitters: parse with tree-sitter (zero error nodes) and execute in the interpreter.

The reference here is written independently of the package's ``Block.reference_run``: the guard
semantics of the docs on top of ``FeedforwardSpec.evaluate_parts`` (direct form, SI units).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from pgnn_casadi.codegen import (
    Block,
    ExampleKind,
    Precision,
    STProgram,
    STRuntimeError,
    error_nodes,
    example_spec,
    feedforward_pou,
    render_scl,
    render_st,
    scl_to_st,
    sx_function_pou,
)
from pgnn_casadi.feedforward import FeedforwardSpec
from pgnn_casadi.sim import FORCE_PI_GAINS, DiscretePI, PIGains

LIMIT = 1e30


def _ref_recurrent(spec: FeedforwardSpec, pn, hist, u_prev, pl_range=(-55.0, 55.0)):
    """Independent reference of one guarded step (bar/%, float64; a valid, initialised state).

    The docs' semantics: the input clamped, the model in SI, its output clamped to the range of u
    seen in training (the min-max scaling of u[k-1]; the saturation for the physics-only model);
    an invalid input or a rejected correction holds u[k-1]."""
    (lo, hi), _ = spec.training_range()
    nn_lim = spec.u_max - spec.u_min
    with np.errstate(invalid="ignore"):
        ok = np.abs(pn) <= LIMIT
    p = np.where(ok, np.clip(np.where(ok, pn, 0.0), *pl_range), hist[:, 0])
    status = np.where(ok, ((pn > pl_range[1]) | (pn < pl_range[0])).astype(int), 8)
    x = np.column_stack([p * 1e5, hist * 1e5, u_prev])
    _, u_phy, u_nn = spec.evaluate_parts(x)
    with np.errstate(invalid="ignore"):
        nn_ok = np.abs(u_nn) <= nn_lim
    use = nn_ok & ok
    status = status + np.where(~nn_ok & ok, 4, 0)
    raw = u_phy + u_nn
    status = status + (use & ((raw > hi) | (raw < lo))).astype(int) * 2
    u = np.where(use, np.clip(raw, lo, hi), u_prev)
    return u, np.where(ok, u_phy, 0.0), np.where(ok, u_nn, 0.0), status


def _draw(rng, n, precision):
    """Realistic histories (smooth references 5-50 bar) plus saturating jumps and invalid inputs."""
    base = rng.uniform(5.0, 50.0, n)
    hist = base[:, None] + np.cumsum(rng.normal(0, 0.3, (n, 3)), axis=1)
    pn = hist[:, 0] + rng.normal(0, 0.3, n)
    u_prev = rng.uniform(0.0, 30.0, n)
    k = rng.random(n)
    pn[k < 0.05] = rng.uniform(-90, 90, int((k < 0.05).sum()))  # beyond +-55 bar: input clamp
    pn[(k >= 0.05) & (k < 0.08)] = np.nan
    pn[(k >= 0.08) & (k < 0.09)] = np.inf
    pn[(k >= 0.09) & (k < 0.10)] = 1e35
    cast = (lambda a: a.astype(np.float32).astype(float)) if precision is Precision.REAL else (lambda a: a)
    with np.errstate(over="ignore"):
        return cast(pn), cast(hist), cast(u_prev)


@pytest.mark.parametrize("kind", [ExampleKind.PGNN, ExampleKind.STANDALONE_NN, ExampleKind.PHYSICAL])
@pytest.mark.parametrize("precision", [Precision.LREAL, Precision.REAL])
def test_recurrent_block_matches_python_on_1e4_inputs(kind, precision):
    spec = example_spec(kind, seed=3)
    block = Block.from_spec(spec)
    text = render_st(feedforward_pou(block, precision=precision))
    assert error_nodes(text) == []
    rng = np.random.default_rng(11)
    n = 10_000
    pn, hist, u_prev = _draw(rng, n, precision)
    inst = STProgram([text]).instantiate(block.fb_name, lanes=n)
    inst.set("pL_hist_bar", hist)
    inst.set("u_prev_pct", u_prev)
    inst.set("initialised", np.ones(n, dtype=bool))
    inst.call(pL_next_bar=pn, u0_pct=np.zeros(n), reset=np.zeros(n, dtype=bool))
    u, u_phy, u_nn, status = _ref_recurrent(spec, pn, hist, u_prev)
    tol = 1e-12 if precision is Precision.LREAL else 1e-5
    err = np.abs(inst["u_ff_pct"] - u) / np.maximum(1.0, np.abs(u))
    assert err.max() <= tol
    assert (np.abs(inst["u_phy_pct"] - u_phy) / np.maximum(1.0, np.abs(u_phy))).max() <= tol
    # status may differ only where a value sits within float error of a threshold
    near = (np.abs(u_phy + u_nn - spec.u_max) < 1e-3) | (np.abs(u_phy + u_nn - spec.u_min) < 1e-3)
    assert np.all((inst["status"] == status) | near)
    # every guard branch was exercised; NaN/Inf never reach an output
    assert {0, 8}.issubset(set(status.tolist())) and np.any(status & 1)
    for o in ("u_ff_pct", "u_phy_pct", "u_nn_pct", "u_prev_pct"):
        assert np.all(np.isfinite(inst[o]))
    assert np.any(status & 2) or spec.theta_phy is None  # no physics: the NN output stays in range
    # the state update: history shifted, u_prev = saturated output
    np.testing.assert_array_equal(inst["u_prev_pct"], inst["u_ff_pct"])
    np.testing.assert_array_equal(inst["pL_hist_bar"][:, 1:], hist[:, :2])


@pytest.mark.parametrize("precision", [Precision.LREAL, Precision.REAL])
def test_benchmark_block_matches_python(precision):
    spec = example_spec(ExampleKind.BENCHMARK_NN, seed=2)
    block = Block.from_spec(spec)
    text = render_st(feedforward_pou(block, precision=precision))
    rng = np.random.default_rng(5)
    n = 10_000
    v = rng.uniform(-60, 60, n)
    F = rng.uniform(-1, 9, n)  # > 7 kN is clamped
    F[:300] = np.nan
    if precision is Precision.REAL:
        v, F = v.astype(np.float32).astype(float), F.astype(np.float32).astype(float)
    inst = STProgram([text]).instantiate(block.fb_name, lanes=n)
    u_prev = rng.uniform(8.0, 20.0, n)  # the output held on a fallback
    inst.set("u_prev_pct", u_prev)
    inst.call(v_mm_s=v, F_ref_kN=F)
    ok = np.isfinite(F)
    Fc = np.where(ok, np.clip(np.nan_to_num(F), -7, 7), 0.0)
    _, u_phy, u_nn = spec.evaluate_parts(np.column_stack([v * 1e-3, Fc * 1e3]))
    use = ok & (np.abs(u_nn) <= 30.0)
    lo, hi = spec.output_offset - spec.output_scale, spec.output_offset + spec.output_scale  # mapminmax range
    u = np.where(use, np.clip(u_phy + u_nn, lo, hi), u_prev)
    tol = 1e-12 if precision is Precision.LREAL else 1e-5
    assert (np.abs(inst["u_ff_pct"] - u) / np.maximum(1, np.abs(u))).max() <= tol
    assert np.all(inst["status"][~ok] & 8)
    assert np.all(inst["u_ff_pct"][~ok] == u_prev[~ok].astype(inst["u_ff_pct"].dtype))  # held, bumpless


def test_reset_initialisation_and_sequence_by_hand():
    # u = 1e-5 /Pa (p0 - p1) + 0.5 u_prev + 1: by hand, 20 -> 21 bar gives 1.0 then 2.5
    spec = FeedforwardSpec.physical(np.array([1e-5, -1e-5, 0, 0, 0.5, 1.0]), Ts=0.004, u_min=0, u_max=30)
    block = Block.from_spec(spec)
    inst = STProgram([render_st(feedforward_pou(block, precision=Precision.LREAL))]).instantiate(block.fb_name)
    inst.call(pL_next_bar=20.0, u0_pct=0.0, reset=True)
    assert inst["u_ff_pct"][0] == pytest.approx(1.0, abs=1e-12) and inst["status"][0] == 0
    inst.call(pL_next_bar=21.0, u0_pct=0.0, reset=False)
    assert inst["u_ff_pct"][0] == pytest.approx(2.5, abs=1e-12)
    inst.call(pL_next_bar=float("nan"), u0_pct=0.0, reset=False)  # output and reference (21 bar) held
    assert inst["u_ff_pct"][0] == 2.5 and inst["status"][0] == 8 and inst["u_phy_pct"][0] == 0.0
    inst.call(pL_next_bar=21.0, u0_pct=0.0, reset=False)  # the model again: 0 + 1.25 + 1
    assert inst["u_ff_pct"][0] == pytest.approx(2.25, abs=1e-12) and inst["status"][0] == 0
    inst.call(pL_next_bar=100.0, u0_pct=0.0, reset=False)  # clamped to 55 bar: 34 + 1.125 + 1 -> 30
    assert inst["u_ff_pct"][0] == 30.0 and inst["status"][0] == 1 + 2


def test_network_fallback_sets_status_4_and_holds():
    spec = example_spec(ExampleKind.PGNN, seed=1)
    big = FeedforwardSpec(**{**spec.__dict__, "output_scale": 1e4})  # |u_nn| >> NN_LIMIT
    block = Block.from_spec(big)
    for precision in Precision:
        inst = STProgram([render_st(feedforward_pou(block, precision=precision))]).instantiate(block.fb_name)
        inst.call(pL_next_bar=20.0, u0_pct=14.0, reset=True)
        assert inst["status"][0] & 4
        assert inst["u_ff_pct"][0] == 14.0  # the output before (u0) is held: no jump


def test_tanh_clamp_keeps_real_finite():
    spec = example_spec(ExampleKind.STANDALONE_NN, seed=1)
    huge = spec.layers[0].__class__(spec.layers[0].W * 1e6, spec.layers[0].b, spec.layers[0].activation)
    big = FeedforwardSpec(**{**spec.__dict__, "layers": (huge,) + spec.layers[1:]})
    block = Block.from_spec(big)
    inst = STProgram([render_st(feedforward_pou(block, precision=Precision.REAL))]).instantiate(block.fb_name)
    inst.call(pL_next_bar=45.0, u0_pct=3.0, reset=True)
    assert np.isfinite(inst["u_nn_pct"][0])
    ref = big.evaluate_parts(np.array([[45e5, 45e5, 45e5, 45e5, 3.0]]))[2][0]
    assert inst["u_nn_pct"][0] == pytest.approx(ref, rel=1e-5, abs=1e-5)


def test_scl_parses_after_documented_conversion():
    block = Block.from_spec(example_spec(ExampleKind.PGNN, seed=1))
    scl = render_scl(feedforward_pou(block, precision=Precision.LREAL))
    head = scl.splitlines()[:3]
    assert head == ['FUNCTION_BLOCK "FB_PGNN_FF"', "{ S7_Optimized_Access := 'TRUE' }", "VERSION : 0.1"]
    assert "BEGIN" in scl and "REGION Physics layer" in scl and "#u_phy_pct := #PHY_GAIN[1]" in scl
    # scalar constants are constants; the arrays (TIA has no ARRAY constants) are hidden from HMI/OPC UA
    const = scl.split("VAR CONSTANT\n", 1)[1].split("END_VAR", 1)[0]
    assert "U_MAX_PCT : LREAL := 3.0E+01;" in const and "ARRAY" not in const
    assert "W1 { ExternalAccessible := 'False'; ExternalVisible := 'False'; ExternalWritable := 'False'" in scl
    assert "#status := #status OR WORD#16#0001;" in scl and "status : WORD;" in scl
    assert error_nodes(scl) != []  # raw SCL is not IEC ST ...
    assert error_nodes(scl_to_st(scl)) == []  # ... the converted text is
    assert "{" not in scl_to_st(scl).split("BEGIN")[0]


def _pi_reference(e, u_ff, integ, g: PIGains):
    """The PI law by hand (docstring of pgnn_casadi.sim)."""
    v = g.kp * e + g.ki * integ + u_ff
    u = np.clip(v, g.u_min, g.u_max)
    hold = ((v >= g.u_max) & (e > 0)) | ((v <= g.u_min) & (e < 0))
    return u, np.where(hold, integ, integ + g.Ts * e), u - u_ff


@pytest.mark.parametrize("precision", [Precision.LREAL, Precision.REAL])
def test_generic_sx_emitter_pi_step(precision):
    f = DiscretePI(FORCE_PI_GAINS).function()
    text = render_st(sx_function_pou(f, precision=precision))
    assert error_nodes(text) == []
    assert error_nodes(scl_to_st(render_scl(sx_function_pou(f, precision=precision)))) == []
    rng = np.random.default_rng(2)
    n = 10_000
    e = rng.normal(0, 5e4, n)  # large errors saturate the output (anti-windup branches)
    u_ff = rng.uniform(-20, 40, n)
    integ = rng.normal(0, 2000, n)
    if precision is Precision.REAL:
        e, u_ff, integ = (a.astype(np.float32).astype(float) for a in (e, u_ff, integ))
    inst = STProgram([text]).instantiate("FB_PI_STEP", lanes=n)
    inst.call(e=e, u_ff=u_ff, I=integ)
    u, I_next, _ = _pi_reference(e, u_ff, integ, FORCE_PI_GAINS)
    cas = np.array(f.map(n)(e[None], u_ff[None], integ[None])[0]).ravel()
    np.testing.assert_allclose(cas, u, rtol=0, atol=1e-12)
    tol = 1e-12 if precision is Precision.LREAL else 1e-5
    assert (np.abs(inst["u"] - u) / np.maximum(1, np.abs(u))).max() <= tol
    # I + Ts e may cancel: REAL rounding is relative to the operands, not to the small result
    scale = np.maximum.reduce([np.ones(n), np.abs(integ), np.abs(FORCE_PI_GAINS.Ts * e)])
    assert (np.abs(inst["I_next"] - I_next) / scale).max() <= tol
    assert np.mean(np.abs(u) == 100) > 0.1  # saturation really exercised


def test_generic_sx_emitter_physics_inverse_and_ops():
    spec = example_spec(ExampleKind.PHYSICAL)
    f = spec.step_function()  # SI, direct form: pL_ref[4] (array input), u_prev
    inst = STProgram([render_st(sx_function_pou(f, precision=Precision.LREAL))]).instantiate("FB_FF_STEP", lanes=3)
    pL = np.array([[2.0e6, 2.0e6, 2.0e6, 2.0e6], [2.1e6, 2.0e6, 1.9e6, 1.9e6], [1e6, 2e6, 3e6, 4e6]])
    inst.call(pL_ref=pL, u_prev=np.array([14.0, 10.0, 0.0]))
    np.testing.assert_allclose(
        inst["u_ff"], spec.evaluate(np.column_stack([pL, [14.0, 10.0, 0.0]])), rtol=1e-12, atol=1e-12
    )
    x = ca.SX.sym("x", 2)
    g = ca.Function(
        "g",
        [x],
        [
            ca.vertcat(
                ca.tanh(x[0]),
                x[1] ** 3,
                ca.sqrt(ca.fabs(x[0])) / x[1],
                ca.if_else(x[0] < x[1], ca.exp(x[0]), ca.log(x[1])),
            )
        ],
        ["x"],
        ["y"],
    )
    xs = np.array([[0.3, 2.0], [-1.5, 0.7], [25.0, 3.0]])
    ig = STProgram([render_st(sx_function_pou(g, precision=Precision.LREAL))]).instantiate("FB_G", lanes=3)
    ig.call(x=xs)
    np.testing.assert_allclose(ig["y"], np.array(g.map(3)(xs.T)).T, rtol=1e-12, atol=1e-15)
    with pytest.raises(Exception, match="no ST transcription"):
        sx_function_pou(ca.Function("h", [x], [ca.atan2(x[0], x[1])]), precision=Precision.LREAL)


def test_interpreter_is_strict():
    bad_type = "FUNCTION_BLOCK F\nVAR a : REAL; b : LREAL; END_VAR\na := a + b;\nEND_FUNCTION_BLOCK\n"
    with pytest.raises(STRuntimeError, match="type mismatch"):
        STProgram([bad_type]).instantiate("F").call()
    bad_index = (
        "FUNCTION_BLOCK F\nVAR a : ARRAY[1..3] OF LREAL; i : INT; END_VAR\ni := 4;\na[i] := 1.0;\nEND_FUNCTION_BLOCK\n"
    )
    with pytest.raises(STRuntimeError, match=r"outside 1\.\.3"):
        STProgram([bad_index]).instantiate("F").call()
    with pytest.raises(Exception, match="syntax error"):
        STProgram(["FUNCTION_BLOCK F\nx := ;\nEND_FUNCTION_BLOCK\n"])
    # REAL arithmetic really rounds to float32
    src = "FUNCTION_BLOCK F\nVAR_OUTPUT y : REAL; END_VAR\ny := 16777216.0;\ny := y + 1.0;\nEND_FUNCTION_BLOCK\n"
    inst = STProgram([src]).instantiate("F")
    inst.call()
    assert inst["y"][0] == 16777216.0
