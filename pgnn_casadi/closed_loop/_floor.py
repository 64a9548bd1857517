"""How good can any feedforward be on one draw? A time-indexed opening learned by iterative learning control.

A learned feedforward maps the reference to an opening; whatever it is, it adds an opening signal
``u_ff(t)`` to the same PI. The best such signal for one draw of an experiment bounds what any
feedforward can reach there. :func:`feedforward_floor` finds a good one by iterative learning control
(ILC) on the rig itself: each iteration runs the PI with the current ``u_ff``, and adds the PI's
output (shifted ``lead`` periods ahead, the loop's delay, and smoothed) to it:

``u_ff[j+1](k) = u_ff[j](k) + gain * smooth(u_fb[j](k + lead))``.

The learning iterations see one realisation of the sensor noise (``learn_noise_seed``) and every
iterate is scored on another (``noise_seed``, the experiments' noise): the floor does not learn the
noise it is judged on. The floor is the lowest scored ISE over the iterations, as a ratio to the PI
alone on the same draw and noise. ILC knows the whole future reference and the rig's exact response
to it, so no causal feedforward does better in practice; it is an estimate from above of the true
floor (more iterations or a better learning law can only lower it).

Examples
--------
>>> from pgnn_casadi.closed_loop import RandomForceRamps
>>> from pgnn_casadi.plant import paper_parameters
>>> from pgnn_casadi.sim import VirtualRig
>>> rig = VirtualRig.ideal(paper_parameters()).nominal()
>>> f = feedforward_floor(RandomForceRamps(duration=0.6, settle=0.2), rig, iterations=3, noise_seed=None)
>>> f.ratio_to_pi < 1.0, len(f.ise_per_iteration)
(True, 4)
"""

from __future__ import annotations

import dataclasses

import casadi as ca
import numpy as np

from ..errors import ConfigurationError
from ..sim import FORCE_PI_GAINS, Controller, DiscretePI, PIGains, SimulationSettings, VirtualRig
from ._controller import LOG_NAMES
from ._experiments import ConstantForceSpeedSteps, RandomForceRamps, Runner, default_settings, ise

__all__ = ["FeedforwardFloor", "feedforward_floor"]


@dataclasses.dataclass(frozen=True, eq=False)
class FeedforwardFloor:
    """The result of :func:`feedforward_floor` for one draw.

    Attributes
    ----------
    pi_ise
        ISE of the PI alone (kN^2 s), on the scoring noise.
    ise_per_iteration
        Scored ISE of each iterate (the first is the PI alone).
    u_ff
        The best iterate's opening per control period (%).
    """

    pi_ise: float
    ise_per_iteration: tuple[float, ...]
    u_ff: np.ndarray

    @property
    def ise(self) -> float:
        """The lowest scored ISE (kN^2 s)."""
        return float(min(self.ise_per_iteration))

    @property
    def ratio_to_pi(self) -> float:
        """:attr:`ise` over the PI's."""
        return self.ise / self.pi_ise


def _external_controller(gains: PIGains, A_bar: float, period: int) -> Controller:
    """The PI with an external feedforward: ``r = [F_ref[k], F_ref[k+1], u_ff[k]]``."""
    y, r, c = ca.SX.sym("y", 1), ca.SX.sym("r", 3), ca.SX.sym("c", 1)
    u, I_next, u_fb = DiscretePI(gains).expressions(r[0] - y[0], r[2], c[0])
    log = ca.vertcat(r[2], u_fb, r[0] / A_bar, 0.0, 0.0)
    fn = ca.Function("pi_external_ff", [y, r, c], [u, I_next, log], ["y", "r", "c"], ["u", "c_next", "log"])
    return Controller(function=fn, measured=("F",), commands=("u",), period=period, c0=np.zeros(1), log_names=LOG_NAMES)


def feedforward_floor(
    experiment: RandomForceRamps | ConstantForceSpeedSteps,
    rig: VirtualRig,
    *,
    iterations: int = 25,
    gain: float = 0.7,
    lead: int = 2,
    smooth: int = 5,
    noise_seed: int | None = 5,
    learn_noise_seed: int | None = 7,
    gains: PIGains = FORCE_PI_GAINS,
    settings: SimulationSettings | None = None,
) -> FeedforwardFloor:
    """The ISE the PI reaches with the best time-indexed feedforward ILC finds (see the module docstring).

    Parameters
    ----------
    experiment
        One draw of an experiment (its seed fixes the reference).
    rig
        The rig.
    iterations, gain, lead, smooth
        ILC iterations, learning gain, lead of the PI output (control periods) and length of the
        moving-average smoothing (control periods).
    noise_seed, learn_noise_seed
        Sensor noise of the scored runs (the experiments') and of the learning runs; ``None``: no
        noise (give both ``None`` on a rig without noise).
    """
    if iterations < 1 or not 0 < gain <= 1 or lead < 0 or smooth < 1:
        raise ConfigurationError("feedforward_floor: iterations >= 1, 0 < gain <= 1, lead >= 0, smooth >= 1")
    runner = Runner(rig, default_settings(settings, gains, rig), gains)
    prof = experiment.profile(rig.params.stroke, fs=runner.fs, period=runner.period)
    loop = rig.loop(_external_controller(gains, rig.params.A_bar, runner.period), runner.settings)
    R0, W = runner.arrays(prof)
    x0, _ = runner.start(None, prof)
    a, b = prof.window
    F_ref = prof.F_ref_samples()
    iF = loop.config.output_index("F")
    n = R0.shape[1]

    def run(u_ff: np.ndarray, noise: int | None) -> tuple[float, np.ndarray]:
        res = loop.run(np.vstack([R0, u_ff[None, :]]), W, x0=x0, c0=np.zeros(1), noise_seed=noise)
        u_fb = res.L[1, :: runner.period][:n]
        return ise(F_ref[a:b], res.Y_true[iF, a:b], dt=1.0 / prof.fs), u_fb

    u_ff = np.zeros(n)
    kernel = np.ones(smooth) / smooth
    scores, best, best_u = [], np.inf, u_ff
    for it in range(iterations + 1):
        score, _ = run(u_ff, noise_seed)
        scores.append(score)
        if score < best:
            best, best_u = score, u_ff.copy()
        if it == iterations:
            break
        _, u_fb = run(u_ff, learn_noise_seed)
        ahead = np.concatenate([u_fb[lead:], np.repeat(u_fb[-1], lead)])
        u_ff = u_ff + gain * np.convolve(ahead, kernel, mode="same")
    return FeedforwardFloor(float(scores[0]), tuple(float(s) for s in scores), best_u)
