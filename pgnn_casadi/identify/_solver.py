"""A projected Levenberg-Marquardt / constrained Gauss-Newton solver on exact Jacobians.

Each iteration solves the damped Gauss-Newton subproblem on the free (not bound-active) unknowns::

    min_d  g^T d + 1/2 d^T (H + lam diag(H)) d      s.t.  c + C d = 0

(``g = J^T r``, ``H = J^T J`` from the exact AD Jacobian; the continuity constraints ``c`` of
multiple shooting, absent for single shooting), projects the step onto the bounds and accepts it
when the actual decrease of the merit ``1/2 |r|^2 + mu |c|_1`` is a fair fraction of the
predicted one (Nielsen's update of ``lam``). A variable sitting on a bound with the gradient
pushing outward is held there for the iteration (active set).

It stops (converged, with the constraints satisfied) when the undamped Gauss-Newton step
predicts a relative decrease below ``tolerance``, or when two accepted steps in a row change the
cost by less than ``tolerance`` (relative) while the Gauss-Newton step predicts less than 1e-3:
the model is only piecewise smooth (Karnopp stick band, valve blend), so near a kink the
Gauss-Newton prediction may never drop further. Steps that vanish while a larger decrease is
still predicted mean the point sits on a kink (e.g. a friction parameter started at 0): that
stop is reported as *not* converged. Otherwise it stops at ``max_iter`` iterations (not
converged).

The statistical stall test (with ``n_residuals`` given, parameters probed, no constraints): at a
kink the Gauss-Newton step keeps predicting a large decrease that no step achieves; the damped
steps that are accepted shrink towards the kink and each still lowers the cost by more than the
relative tolerance, so the two rules above never fire and the fit ran into ``max_iter``. Each
accepted step is therefore measured in standard errors: its length in the metric ``H / s^2``
(``s^2`` the variance factor ``2 cost / (N - n)``, at least 1), which bounds ``|step_j| / se_j``
of every unknown, and the cost decrease in units of ``s^2``. When two accepted steps in a row
move the unknowns by less than ``NEGLIGIBLE_STEP`` (0.1) standard error and lower the cost by
less than ``NEGLIGIBLE_STEP**2 / 2`` of ``s^2`` (what such a move changes a quadratic cost by),
while the undamped Gauss-Newton step still promises more than that, the parameters are probed by
+-0.1 standard error each: a lower point found continues the iteration from there (the point was
not a minimum, only the Jacobian's direction was useless); none found is a minimum at the kink
within the probes' resolution (converged). 0.1 standard error is that resolution and shifts a 95 %
interval by 5 % of its half-width; far from an optimum the steps move many standard errors or
gain many ``s^2``, so the test does not fire there. The lowest probe is followed along its
coordinate: 2, 4, 8 and 16 times its move are tried at once, and again from the largest while
that one is the lowest (where the Jacobian's direction is useless, a coordinate found downhill
often stays downhill for many probe lengths, and one probe per cycle of rejected Gauss-Newton
steps crawled).

Block steps (with ``separable``, no constraints): the unknowns other than the parameters often fall
apart into blocks that no other block's residuals depend on (in identification each chain of
windows has its own initial states). One damping for all of them couples the blocks: where one
block's model is kinked (a stick event that its initial pressures move), the rejected steps drive
the damping up and every other block, however smooth, crawls with it. So after a rejected step
(unless the last round found nothing and no step was accepted since) and before a stop at a kink,
each block takes a damped Gauss-Newton step of its own (its block of ``H`` and ``g``, the
parameters held), with its own damping, tried at four damping factors at once, and keeps the lowest
that lowers its own share of the cost. A round that gains less than a move of ``NEGLIGIBLE_STEP``
standard errors would (``NEGLIGIBLE_STEP**2 / 2`` of the variance factor) is no progress and is not
taken.

Examples
--------
A straight-line fit ``y = a t + b`` is solved in one Gauss-Newton step:

>>> import numpy as np
>>> t = np.array([0.0, 1.0, 2.0]); y = np.array([1.0, 3.0, 5.0])
>>> def lin(z, jacobian):
...     r = z[0] * t + z[1] - y
...     J = np.column_stack([t, np.ones(3)])
...     return Point(0.5 * r @ r, np.zeros(0), J.T @ r if jacobian else None,
...                  J.T @ J if jacobian else None)
>>> out = solve(lin, np.zeros(2), np.full(2, -np.inf), np.full(2, np.inf))
>>> out.converged, np.round(out.z, 12).tolist()
(True, [2.0, 1.0])
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Callable

import numpy as np

__all__ = ["Iteration", "Point", "Separable", "SolverOutcome", "solve"]

#: Largest relative decrease the undamped Gauss-Newton step may still predict when the solver
#: stops on stalled steps (a kink of the model); above it the stop is reported as not converged.
_STALL_PREDICTION = 1e-3

#: Size, in standard errors, below which an accepted step is negligible (the statistical stall
#: test, see the module docstring): the resolution of the kink probes (+-0.1 standard error), a
#: move that shifts a 95 % interval by 5 % of its half-width. The cost change of such a move in a
#: quadratic bowl is ``NEGLIGIBLE_STEP**2 / 2`` of the variance factor.
NEGLIGIBLE_STEP = 0.1


@dataclasses.dataclass(frozen=True)
class Point:
    """What the solver needs at a point: cost, constraints and (optionally) the GN model."""

    cost: float
    c: np.ndarray
    g: np.ndarray | None = None
    H: np.ndarray | None = None
    C: object | None = None  # scipy.sparse matrix of the constraint Jacobian


@dataclasses.dataclass(frozen=True, eq=False)
class Separable:
    """Unknowns that fall apart into independent blocks once the parameters are held.

    ``blocks`` holds the indices of each block (in identification: the initial states and
    shooting nodes of one chain of windows, which no other window's residuals depend on);
    ``points(zs)`` evaluates several points at once (``None`` where the model cannot be
    simulated) and ``split(point)`` gives each block's share of a point's cost (the shares sum
    to the cost). See :func:`solve`, "block steps".
    """

    blocks: tuple[np.ndarray, ...]
    points: Callable[[list[np.ndarray]], list[Point | None]]
    split: Callable[[Point], np.ndarray]


#: Damping factors (times a block's own damping) tried at once by a round of block steps.
_BLOCK_FACTORS = (0.1, 1.0, 10.0, 100.0)


@dataclasses.dataclass(frozen=True)
class Iteration:
    """One solver iteration, as reported to a progress callback."""

    iteration: int
    cost: float
    accepted: bool
    lam: float
    step: float
    constraint: float
    predicted: float
    blocks: bool = False  # a round of block steps (see ``solve``), after the rejected step ``iteration``


@dataclasses.dataclass(frozen=True, eq=False)
class SolverOutcome:
    """Solution, final point, iteration count, convergence flag and message."""

    z: np.ndarray
    point: Point
    iterations: int
    converged: bool
    message: str
    history: tuple[Iteration, ...]


def _kkt_solve(
    H: np.ndarray, g: np.ndarray, C: object | None, c: np.ndarray, free: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``[H C^T; C 0] [d; y] = [-g; -c]`` on the free variables; returns ``(d, y)``."""
    nz = g.size
    d = np.zeros(nz)
    fi = np.nonzero(free)[0]
    Hf = H[np.ix_(fi, fi)]
    if C is None or c.size == 0:
        try:
            d[fi] = np.linalg.solve(Hf, -g[fi])
        except np.linalg.LinAlgError:
            d[fi] = np.linalg.lstsq(Hf, -g[fi], rcond=None)[0]
        return d, np.zeros(0)
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    Cf = sp.csr_matrix(C)[:, fi]
    K = sp.bmat([[sp.csr_matrix(Hf), Cf.T], [Cf, None]], format="csc")
    rhs = np.concatenate([-g[fi], -c])
    try:
        with warnings.catch_warnings():  # a singular KKT matrix: the least-squares fallback below
            warnings.simplefilter("ignore", spl.MatrixRankWarning)
            sol = spl.spsolve(K, rhs)
        if not np.all(np.isfinite(sol)):
            raise RuntimeError
    except (RuntimeError, ValueError):
        sol = spl.lsqr(K, rhs, atol=1e-14, btol=1e-14)[0]
    d[fi] = sol[: fi.size]
    return d, sol[fi.size :]


def solve(
    evaluate: Callable[[np.ndarray, bool], Point],
    z0: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    max_iter: int = 100,
    tolerance: float = 1e-10,
    progress: Callable[[Iteration], None] | None = None,
    probe: int = 0,
    n_residuals: int = 0,
    costs: Callable[[list[np.ndarray]], list[float]] | None = None,
    separable: Separable | None = None,
) -> SolverOutcome:
    """Minimise ``cost`` subject to ``c = 0`` and the bounds (see the module docstring).

    Parameters
    ----------
    evaluate
        ``evaluate(z, jacobian) -> Point``; may raise ``FloatingPointError`` for points where the
        model cannot be evaluated (treated as a rejected step).
    z0, lower, upper
        Start point and bounds of the (scaled) unknowns.
    max_iter
        Iteration limit (accepted and rejected steps).
    tolerance
        Relative decrease predicted by the undamped Gauss-Newton step below which the solution
        is converged.
    progress
        Called after every iteration.
    probe
        Number of leading unknowns (the parameters) probed where no step lowers the cost although
        Gauss-Newton predicts a decrease (a kink): each is moved by +-0.1 of its standard error.
        A lower point found continues the iteration; none found is a minimum at the kink
        (converged). 0: no probes (that stop is then not converged). Not with constraints.
    n_residuals
        Number of residuals (for the variance factor that scales the probes' standard errors).
    costs
        ``costs(points) -> list`` of the cost at each point (``inf`` where it cannot be
        evaluated), used for the probes, which are independent of one another (e.g. evaluated in
        parallel); ``None``: one ``evaluate`` after the other.
    separable
        Blocks of unknowns that are independent of one another once the parameters are held
        (:class:`Separable`; not with constraints). After a rejected step (unless the last round
        found nothing and no step was accepted since) and before a stop at a kink, every block
        takes a damped Gauss-Newton step of its own, with its own damping, accepted on its own
        share of the cost (a round of block steps; like the probes not counted in ``max_iter``,
        which counts Gauss-Newton steps, and reported with ``Iteration.blocks``): one global
        damping couples the blocks, so that a single block where the model is kinked (a stick event
        that its initial pressures move) holds every other block to tiny steps.
    """
    z = np.clip(np.asarray(z0, dtype=float), lower, upper)
    z_start = z.copy()
    pt = evaluate(z, True)
    mu = 0.0
    diag = np.maximum(np.diag(pt.H), 1e-12 * max(float(np.max(np.diag(pt.H))), 1e-300))
    lam = 1e-3
    nu = 2.0
    history: list[Iteration] = []
    converged = False
    message = f"iteration limit ({max_iter}) reached before convergence"
    it = 0
    stalls = 0
    creeps = 0
    blocks_armed = True  # a round of block steps may follow the next rejected step
    trusted = False  # the last step was accepted with a good Gauss-Newton prediction
    span = np.maximum(upper - lower, 0.0)
    eps_b = 1e-12 * np.where(np.isfinite(span), span, 1.0)

    floor = 1e-14 * pt.cost  # a decrease this small is rounding (noiseless data reach it)

    def merit(p: Point) -> float:
        return p.cost + mu * float(np.abs(p.c).sum())

    def _costs(points: list[np.ndarray]) -> list[float]:
        if costs is not None:
            return list(costs(points))
        out = []
        for zz in points:
            try:
                out.append(evaluate(zz, False).cost)
            except FloatingPointError:
                out.append(math.inf)
        return out

    def _expand(c_best: float, z_best: np.ndarray) -> tuple[float, np.ndarray]:
        """Continue a successful probe along its coordinate: moves of 2, 4, 8 and 16 times it at
        once, again from the largest while that one is the lowest (at most 16^8 times the probe).

        Where the Gauss-Newton direction is useless (a kink), the coordinate that a probe found
        downhill often stays downhill for many probe lengths; one probe per cycle of rejected
        Gauss-Newton steps crawled there at 0.1 standard error per cycle (measured)."""
        move = z_best - z
        for _ in range(8):
            trial = [np.clip(z + f * move, lower, upper) for f in (2.0, 4.0, 8.0, 16.0)]
            values = _costs(trial)
            k = min(range(4), key=lambda i: values[i] if math.isfinite(values[i]) else math.inf)
            if not (math.isfinite(values[k]) and values[k] < c_best - floor):
                break
            c_best, z_best = values[k], trial[k]
            if k < 3 or np.array_equal(trial[3], trial[2]):  # the lowest inside, or a bound reached
                break
            move = trial[3] - z
        return c_best, z_best

    def kink_probe() -> tuple[np.ndarray, Point] | None:
        """The lowest of the coordinate probes of the parameters, if any is lower than ``pt``."""
        if probe <= 0 or pt.c.size:
            return None
        cov = np.linalg.pinv(pt.H, rcond=1e-12, hermitian=True)
        vf = max(1.0, 2.0 * pt.cost / max(n_residuals - z.size, 1)) if n_residuals else 1.0
        points = []
        for j in range(min(probe, z.size)):
            # the unknowns are scaled to order one (a parameter at 0 or on a bound included)
            scale = max(abs(float(z[j])), 1.0)
            step = min(max(0.1 * math.sqrt(max(float(cov[j, j]), 0.0) * vf), 1e-6 * scale), 1e-2 * scale)
            for sgn in (1.0, -1.0):
                zz = z.copy()
                zz[j] = min(max(z[j] + sgn * step, lower[j]), upper[j])
                if zz[j] != z[j]:
                    points.append(zz)
        best: tuple[float, np.ndarray] | None = None
        for zz, c in zip(points, _costs(points), strict=True):
            if math.isfinite(c) and c < (best[0] if best else pt.cost) - floor:
                best = (c, zz)
        if best is None:
            return block_round()  # no parameter moves it: the blocks on their own might
        best = _expand(*best)
        try:
            return best[1], evaluate(best[1], True)
        except FloatingPointError:
            return None

    n_blocks = len(separable.blocks) if separable is not None else 0
    lam_b = np.full(n_blocks, 1e-3)  # each block's own damping

    def block_round() -> tuple[np.ndarray, Point] | None:
        """One round of block steps (see ``separable``): every block's step at the damping
        factors ``_BLOCK_FACTORS`` at once, each block takes its lowest that lowers its share."""
        if separable is None or not n_blocks or pt.c.size or pt.H is None:
            return None
        base = separable.split(pt)
        trials = [z.copy() for _ in _BLOCK_FACTORS]
        for b, lb in zip(separable.blocks, lam_b, strict=True):
            if b.size == 0:
                continue
            Hb, Db, gb = pt.H[np.ix_(b, b)], np.diag(diag[b]), pt.g[b]
            for zz, f in zip(trials, _BLOCK_FACTORS, strict=True):
                try:
                    zz[b] = z[b] + np.linalg.solve(Hb + lb * f * Db, -gb)
                except np.linalg.LinAlgError:
                    pass
        trials = [np.clip(zz, lower, upper) for zz in trials]
        values = [None if q is None else separable.split(q) for q in separable.points(trials)]
        z_new = z.copy()
        gain = 0.0  # the blocks are independent: the new point's cost is the sum of their choices
        for k, b in enumerate(separable.blocks):
            shares = [v[k] if v is not None and math.isfinite(v[k]) else math.inf for v in values]
            best = min(range(len(trials)), key=lambda i: shares[i])
            if b.size and shares[best] < base[k] - 1e-14 * abs(base[k]):
                z_new[b] = trials[best][b]
                lam_b[k] = max(lam_b[k] * _BLOCK_FACTORS[best] / 3.0, 1e-12)
                gain += base[k] - shares[best]
            else:
                lam_b[k] = min(lam_b[k] * 1e3, 1e20)
        # a gain below what a move of NEGLIGIBLE_STEP standard errors gives is no progress: the
        # blocks sit at their own kinks, and the stopping rules decide
        s2 = max(1.0, 2.0 * pt.cost / max(n_residuals - z.size, 1)) if n_residuals > z.size else 1.0
        if not gain > 0.5 * NEGLIGIBLE_STEP**2 * s2:
            return None
        try:
            new = evaluate(z_new, True)
        except FloatingPointError:
            return None
        if not (math.isfinite(new.cost) and new.cost < pt.cost - floor):
            return None
        return z_new, new

    def at_kink(pred: float) -> str:
        return (
            f"converged at a kink of the model: no step along the Gauss-Newton direction, the gradient "
            f"or any parameter (+-0.1 standard error) lowers the cost, although Gauss-Newton still "
            f"predicts a relative decrease of {pred / max(pt.cost, 1e-300):.1e} (the cost is only "
            f"piecewise smooth there: stick band, valve)"
        )

    while it < max_iter:
        it += 1
        g, H = pt.g, pt.H
        at_lo = (z <= lower + eps_b) & (g > 0)
        at_hi = (z >= upper - eps_b) & (g < 0)
        free = ~(at_lo | at_hi)
        # undamped Gauss-Newton step: the convergence test
        d_gn, y = _kkt_solve(H, g, pt.C, pt.c, free)
        with np.errstate(over="ignore", invalid="ignore"):
            pred_gn = float(-(g @ d_gn + 0.5 * d_gn @ H @ d_gn))
        if not math.isfinite(pred_gn):
            pred_gn = math.inf  # sensitivities too large to measure the decrease: not converged
        cviol = float(np.abs(pt.c).max()) if pt.c.size else 0.0
        if y.size:
            mu = max(mu, 1.1 * float(np.abs(y).max()))
        tiny_step = float(np.abs(d_gn).max(initial=0.0)) <= 1e-12 * (1.0 + float(np.abs(z).max()))
        if tiny_step and pred_gn > max(_STALL_PREDICTION * pt.cost, floor):
            # a vanishing step that still predicts a large decrease: the sensitivities are huge
            # (the point sits on a kink of the model, e.g. a friction parameter at 0): probe it
            found = kink_probe()
            if found is not None:
                z, pt = found
                lam, nu = 1e-3, 2.0
                continue
            if probe > 0 and not pt.c.size:
                converged = True
                message = at_kink(pred_gn)
                it -= 1
                break
            message = (
                f"stopped: the Gauss-Newton step is below the resolution of the unknowns but "
                f"predicts a relative decrease of {pred_gn / max(pt.cost, 1e-300):.1e}: the model "
                f"is not smooth at this point (a start value on a bound or at 0?); start from "
                f"other [initial] values"
            )
            it -= 1
            break
        if (pred_gn <= tolerance * pt.cost or tiny_step) and cviol <= 1e-7:
            converged = True
            message = (
                "converged: the Gauss-Newton step predicts a relative decrease below the tolerance"
                if not tiny_step
                else "converged: the Gauss-Newton step is below the resolution of the unknowns"
            )
            it -= 1
            break
        diag = np.maximum(diag, np.diag(H))  # Moré's scaling: never decreases
        d, y = _kkt_solve(H + lam * np.diag(diag), g, pt.C, pt.c, free)
        if y.size:
            mu = max(mu, 1.1 * float(np.abs(y).max()))
        z_new = np.clip(z + d, lower, upper)
        step = z_new - z
        lin_c = pt.c + (pt.C @ step if pt.C is not None else 0.0)
        pred = -(g @ step + 0.5 * step @ H @ step) + mu * (float(np.abs(pt.c).sum()) - float(np.abs(lin_c).sum()))
        # the trial point's cost first (a plain simulation), its Jacobian only if it is accepted;
        # after a step the Gauss-Newton model predicted well (rho > 0.75) the next trial is likely
        # accepted too, so it is evaluated with the Jacobian at once (saves the plain simulation;
        # the outcome is the same: a trial whose sensitivities overflow is rejected either way)
        with_jacobian = trusted
        try:
            new = evaluate(z_new, with_jacobian)
            ok = math.isfinite(new.cost)
        except FloatingPointError:
            ok = False
        old_merit = merit(pt)
        rho = (old_merit - merit(new)) / pred if ok and pred > 0 else -1.0
        accepted = rho > 1e-4
        if accepted and not with_jacobian:
            try:
                new = evaluate(z_new, True)
            except FloatingPointError:
                accepted = False  # the sensitivities overflow here: treat as a rejected step
        trusted = accepted and rho > 0.75
        if accepted:
            z, pt = z_new, new
            lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
            nu = 2.0
        else:
            lam *= nu
            nu *= 2.0
        rec = Iteration(
            it,
            pt.cost,
            accepted,
            lam,
            float(np.linalg.norm(step)),
            float(np.abs(pt.c).max()) if pt.c.size else 0.0,
            float(pred_gn),
        )
        history.append(rec)
        if progress is not None:
            progress(rec)
        if accepted:
            blocks_armed = True
        elif blocks_armed and it < max_iter:
            # a rejected step: the blocks on their own (again only after a success)
            found = block_round()
            blocks_armed = found is not None
            if found is not None:  # not counted: max_iter counts Gauss-Newton steps (as with the probes)
                b_step = float(np.linalg.norm(found[0] - z))
                z, pt = found
                trusted = False
                rec = Iteration(it, pt.cost, True, lam, b_step, 0.0, float(pred_gn), blocks=True)
                history.append(rec)
                if progress is not None:
                    progress(rec)
                continue
        if accepted and (pt.c.size == 0 or float(np.abs(pt.c).max()) <= 1e-7):
            # the cost is only piecewise smooth (stick band, valve blend): near a kink the
            # Gauss-Newton prediction need not drop below the tolerance, so also stop when two
            # accepted steps in a row no longer change the cost (or the unknowns)
            tiny = old_merit - merit(pt) <= tolerance * old_merit or np.linalg.norm(step) <= tolerance * (
                tolerance + np.linalg.norm(z)
            )
            stalls = stalls + 1 if tiny and pred_gn <= max(_STALL_PREDICTION * old_merit, floor) else 0
            if stalls >= 2:
                converged = True
                message = (
                    f"converged: accepted steps change the cost by less than the tolerance "
                    f"(Gauss-Newton still predicts a relative decrease of "
                    f"{pred_gn / max(old_merit, 1e-300):.1e}: the cost is not smooth here)"
                )
                break
        if accepted and n_residuals > z.size and probe > 0 and not pt.c.size:
            # the statistical stall test: the step measured in standard errors of the unknowns
            # (Mahalanobis length in the metric H / s^2, which bounds |step_j| / se_j for every j)
            # and the cost gain in units of the variance factor s^2
            s2 = max(1.0, 2.0 * old_merit / (n_residuals - z.size))
            moved = float(step @ H @ step) / s2
            gained = (old_merit - merit(pt)) / s2
            promised = pred_gn / s2  # what the undamped Gauss-Newton step predicts, in s^2
            small = 0.5 * NEGLIGIBLE_STEP**2
            creeps = creeps + 1 if moved <= NEGLIGIBLE_STEP**2 and gained <= small < promised else 0
            if creeps >= 2:
                creeps = 0
                found = kink_probe()
                if found is not None:
                    z, pt = found
                    lam, nu = 1e-3, 2.0
                    continue
                converged = True
                message = (
                    f"converged: two accepted steps in a row moved the unknowns by less than "
                    f"{NEGLIGIBLE_STEP:g} standard error (cost change below {0.5 * NEGLIGIBLE_STEP**2:g} "
                    f"of the variance factor) and no parameter moved by +-0.1 standard error lowers the "
                    f"cost, although Gauss-Newton predicts a relative decrease of "
                    f"{pred_gn / max(pt.cost, 1e-300):.1e} (a kink of the model: stick band, valve)"
                )
                break
        if lam > 1e20:
            found = kink_probe()
            if found is not None:
                z, pt = found
                lam, nu = 1e-3, 2.0
                continue
            if probe > 0 and not pt.c.size:
                converged = True
                message = at_kink(pred_gn)
                break
            message = (
                "stopped: no step decreases the cost any further (the problem is "
                "numerically flat or the model is not smooth here)"
            )
            break
    if converged and not np.any(z != z_start) and pt.H is not None and np.any(np.diag(pt.H) <= 0.0):
        converged = False
        message = (
            "stopped at the start: the cost does not change with some unknowns there (zero sensitivity); "
            "the simulated outputs do not depend on them at these values (e.g. a piston that friction "
            "holds at rest throughout); start from other [initial] values"
        )
    return SolverOutcome(z, pt, it, converged, message, tuple(history))
