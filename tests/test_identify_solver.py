"""The solver's stopping rules (identification guide, "Convergence"): at a kink of the cost the
damped steps shrink towards it without end, so the solver stops on steps that are negligible in
standard errors, after probing the parameters; never on a fit that is still far from its optimum."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pgnn_casadi.identify._solver import NEGLIGIBLE_STEP, Point, Separable, solve

N_NOISE = 2000  # residuals of unit noise: the variance factor is about 1
NOISE = np.random.default_rng(7).standard_normal(N_NOISE)
A, K, B = 20.0, 3.0, 5.0


def _kinked(z: np.ndarray, jacobian: bool) -> Point:
    """V-shaped cost in z0 at 1 (residual a (z0 - 2) left of it, -a (2 z0 - 1) right of it: each side's
    Gauss-Newton step crosses the kink), a smooth residual b (z1 - 5), and unit noise."""
    z0, z1 = float(z[0]), float(z[1])
    if z0 < 1.0:
        rk, dk = A * (z0 - 2.0), A
    else:
        rk, dk = A * (z0 - 2.0) - K * A * (z0 - 1.0), A * (1.0 - K)
    r = np.concatenate([NOISE, [rk, B * (z1 - 5.0)]])
    if not jacobian:
        return Point(0.5 * float(r @ r), np.zeros(0))
    J = np.zeros((r.size, 2))
    J[-2, 0], J[-1, 1] = dk, B
    return Point(0.5 * float(r @ r), np.zeros(0), J.T @ r, J.T @ J)


def _solve(z0, **kw):
    kw.setdefault("max_iter", 50)
    inf = np.full(2, np.inf)
    return solve(_kinked, np.asarray(z0, float), -inf, inf, probe=2, n_residuals=N_NOISE + 2, **kw)


def test_a_kink_minimum_is_converged_there_not_at_the_iteration_limit():
    """Started 20 standard errors off, the damped steps shrink towards the kink without end (the
    rules on the cost change and the Gauss-Newton prediction ran into max_iter); the fit ends at
    the kink, within the probes' 0.1 standard error, with the smooth parameter at its optimum. (The
    old rules got there only after the damping had grown to 1e20: 86 iterations.)"""
    out = _solve([0.0, 5.0])
    se = np.sqrt(1.0 / np.array([A**2, B**2]))  # variance factor ~1
    assert out.converged, out.message
    assert "standard error" in out.message and "kink" in out.message
    assert 1 < out.iterations < 50
    assert abs(out.z[0] - 1.0) < NEGLIGIBLE_STEP * se[0]
    assert abs(out.z[1] - 5.0) < 1e-3 * se[1]


def test_a_start_far_from_the_optimum_does_not_stop_early():
    """Far off (z1 100 standard errors away) every step moves many standard errors: no stop at
    iteration 1 or 2, and the end is the same optimum as from close by."""
    out = _solve([0.9, -15.0])
    assert out.iterations > 2
    assert out.converged, out.message
    assert abs(out.z[1] - 5.0) < 1e-3 / B
    assert abs(out.z[0] - 1.0) < NEGLIGIBLE_STEP / A


def test_no_stop_while_the_steps_still_gain_more_than_noise():
    """From (0, 0) the kink in z0 holds the damped steps short, and z1 creeps towards its optimum
    with steps that each lower the cost by far more than the variance factor: that is progress,
    never a negligible step. Whatever the outcome, converged only at the optimum."""
    out = _solve([0.0, 0.0])
    assert out.iterations > 2
    if out.converged:
        assert abs(out.z[1] - 5.0) < NEGLIGIBLE_STEP / B, out.message
    else:
        assert "iteration limit" in out.message


def _misleading(z: np.ndarray, jacobian: bool) -> Point:
    """A smooth cost a (z0 - 2)^2 / 2 + b (z1 - 5)^2 / 2 whose Jacobian has z0's sensitivity with the
    wrong sign (as a one-sided derivative across a kink of the stick band may): the Gauss-Newton
    steps in z0 all go uphill, only the probes can move it."""
    r = np.concatenate([NOISE, [A * (float(z[0]) - 2.0), B * (float(z[1]) - 5.0)]])
    if not jacobian:
        return Point(0.5 * float(r @ r), np.zeros(0))
    J = np.zeros((r.size, 2))
    J[-2, 0], J[-1, 1] = -A, B
    return Point(0.5 * float(r @ r), np.zeros(0), J.T @ r, J.T @ J)


def test_a_probe_that_finds_a_downhill_coordinate_follows_it():
    """Every probe moves z0 by 0.1 standard error (0.005); the solver then tries 2, 4, 8, 16 times
    that move at once, again from the largest while it is the lowest, so z0 reaches its optimum
    (2 away, 400 probe lengths) within a few probes. Before, each probe (after a dozen rejected
    Gauss-Newton steps) moved it by one probe length, and the fit ran into the iteration limit.
    Each batch of probes goes through ``costs`` when given (the same result)."""
    inf = np.full(2, np.inf)
    calls = []

    def costs(points):
        calls.append(len(points))
        return [_misleading(p, False).cost for p in points]

    outs = []
    for kw in ({}, {"costs": costs}):
        out = solve(_misleading, np.array([0.0, 4.0]), -inf, inf, probe=2, n_residuals=N_NOISE + 2, max_iter=80, **kw)
        assert out.converged, out.message
        # at the optimum within the probes' resolution, 0.1 standard error
        assert abs(out.z[0] - 2.0) < NEGLIGIBLE_STEP / A and abs(out.z[1] - 5.0) < NEGLIGIBLE_STEP / B
        outs.append(out)
    assert np.array_equal(outs[0].z, outs[1].z)
    assert calls and set(calls) <= {4}


def test_a_singular_kkt_system_falls_back_without_a_library_warning():
    """Multiple shooting with a singular KKT matrix (a parameter without effect): the sparse solve's
    MatrixRankWarning is not shown to the user; the least-squares fallback gives a finite step."""
    import warnings

    import scipy.sparse as sp

    from pgnn_casadi.identify._solver import _kkt_solve

    H = np.diag([1.0, 0.0, 1.0])  # the middle unknown has no effect on the cost
    C = sp.csr_matrix(np.array([[1.0, 0.0, -1.0]]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        d, y = _kkt_solve(H, np.array([1.0, 0.0, -1.0]), C, np.array([0.5]), np.ones(3, dtype=bool))
    assert np.all(np.isfinite(d)) and np.all(np.isfinite(y))
    assert d[0] - d[2] == pytest.approx(-0.5)  # the linearised constraint holds


@dataclasses.dataclass(frozen=True)
class _Shared(Point):
    shares: tuple[float, ...] = ()


def _two_blocks(z: np.ndarray, jacobian: bool) -> _Shared:
    """A parameter z0 (smooth, at its optimum 2) and two blocks of its own unknowns (as two
    experiments' initial states): z1 smooth with optimum 5, z2 the V-shaped kink of ``_kinked`` at
    1. Block 1 holds z0's and z1's residuals, block 2 the kink and the noise."""
    k = _kinked(np.array([z[2], 5.0]), jacobian)
    r1 = np.array([A * (float(z[0]) - 2.0), B * (float(z[1]) - 5.0)])
    c1 = 0.5 * float(r1 @ r1)
    if not jacobian:
        return _Shared(c1 + k.cost, np.zeros(0), shares=(c1, k.cost))
    g = np.array([A * r1[0], B * r1[1], k.g[0]])
    H = np.diag([A**2, B**2, k.H[0, 0]])
    return _Shared(c1 + k.cost, np.zeros(0), g, H, shares=(c1, k.cost))


def test_block_steps_free_a_smooth_block_from_a_kinked_one():
    """The kink in z2 rejects the Gauss-Newton steps and drives the one damping up, so z1 creeps
    with it; the steps shrink until the stall test calls a point 1.4 standard errors short of z1's
    optimum converged (only the parameter z0 is probed). With the blocks given (``Separable``),
    z1 takes its own step after a rejection and the fit converges at the optimum of both blocks;
    each round evaluates its damping factors at once."""
    inf = np.full(3, np.inf)
    z0 = np.array([2.0, 4.0, 0.5])
    rounds = []

    def points(zs):
        rounds.append(len(zs))
        return [_two_blocks(p, False) for p in zs]

    sep = Separable((np.array([1]), np.array([2])), points, lambda p: np.array(p.shares))
    kw = dict(probe=1, n_residuals=N_NOISE + 3, max_iter=60)
    plain = solve(_two_blocks, z0, -inf, inf, **kw)
    blocks = solve(_two_blocks, z0, -inf, inf, separable=sep, **kw)
    se1 = 1.0 / B  # z1's standard error (variance factor about 1)
    assert abs(plain.z[1] - 5.0) > se1, plain.z  # the false stop, measured
    assert blocks.converged, blocks.message
    assert abs(blocks.z[1] - 5.0) < 1e-3 * se1
    assert abs(blocks.z[2] - 1.0) < NEGLIGIBLE_STEP / A
    assert rounds and set(rounds) == {4}
    # the rounds are reported, and not counted in max_iter (the Gauss-Newton steps, as the probes)
    assert any(h.blocks for h in blocks.history)
    assert blocks.iterations == sum(not h.blocks for h in blocks.history)
