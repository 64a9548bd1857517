"""Seeded example specs shaped like the paper's four feedforward models (for docs, tests, benchmarks).

The weights are random, not trained: they exercise the generators with the right shapes and
realistic scales (load pressure 5-50 bar, valve opening 0-30 %, a physics layer that is a
consistent discrete inverse with a stable pole in ``u``).

Examples
--------
>>> spec = example_spec(ExampleKind.PGNN, seed=1)
>>> [ly.W.shape for ly in spec.layers]
[(16, 5), (16, 16), (1, 16)]
>>> spec.contraction_bound() < 1
True
"""

from __future__ import annotations

import enum
import itertools

import numpy as np

from ..feedforward import (
    BENCHMARK_INPUTS,
    RECURRENT_INPUTS,
    Activation,
    DenseLayer,
    FeedforwardKind,
    FeedforwardSpec,
)

__all__ = ["EXAMPLE_THETA_PHY", "ExampleKind", "example_spec"]

#: A consistent discrete inverse ``theta = [a0, a1, a2, a3, -b1, -d] / b0`` (per Pa, per %, %):
#: pressure terms sum to 1e-6 /Pa, pole in u at 0.55, about 14 % at 20 bar in steady state.
EXAMPLE_THETA_PHY = np.array([4.0e-5, -8.5e-5, 5.6e-5, -1.0e-5, 0.55, 4.3])


class ExampleKind(enum.Enum):
    """Which paper model :func:`example_spec` imitates."""

    PGNN = "pgnn"
    STANDALONE_NN = "nn"
    BENCHMARK_NN = "benchmark"
    PHYSICAL = "physical"


def _layers(rng: np.random.Generator, sizes: list[int], act: Activation, gain: float) -> tuple[DenseLayer, ...]:
    layers = []
    for i, (n_in, n_out) in enumerate(itertools.pairwise(sizes)):
        last = i == len(sizes) - 2
        W = rng.normal(0.0, gain / np.sqrt(n_in), size=(n_out, n_in))
        b = rng.normal(0.0, 0.1 * gain, size=n_out)
        layers.append(DenseLayer(W, b, Activation.LINEAR if last else act))
    return tuple(layers)


def example_spec(
    kind: ExampleKind,
    *,
    seed: int = 0,
    nn_gain: float = 0.5,
    Ts: float = 0.004,
    u_min: float = 0.0,
    u_max: float = 30.0,
) -> FeedforwardSpec:
    """A seeded random spec shaped like one of the paper's models.

    Parameters
    ----------
    kind
        PGNN (physics layer + 2x16 tanh), standalone NN (2x32 tanh), benchmark NN (v [m/s],
        F_ref [N]; 2x32 ReLU) or physical model (physics layer only).
    seed
        Seed of the weights.
    nn_gain
        Scale of the random weights (1 is a Xavier-like initialisation); large values make the
        contraction bound exceed 1.
    Ts, u_min, u_max
        Sampling period (s) and output limits (%).
    """
    rng = np.random.default_rng(seed)
    p_scaling = dict(
        input_offset=np.array([2.5e6, 2.5e6, 2.5e6, 2.5e6, u_min]),
        input_scale=np.array([1.2e6, 1.2e6, 1.2e6, 1.2e6, u_max - u_min]),
    )
    common = dict(Ts=Ts, u_min=u_min, u_max=u_max, metadata={"origin": f"example_spec seed={seed}"})
    if kind is ExampleKind.PHYSICAL:
        return FeedforwardSpec.physical(EXAMPLE_THETA_PHY, Ts=Ts, u_min=u_min, u_max=u_max)
    if kind is ExampleKind.PGNN:
        return FeedforwardSpec(
            kind=FeedforwardKind.PGNN,
            input_names=RECURRENT_INPUTS,
            input_units=("Pa",) * 4 + ("%",),
            theta_phy=EXAMPLE_THETA_PHY,
            layers=_layers(rng, [5, 16, 16, 1], Activation.TANH, nn_gain),
            output_offset=0.0,
            output_scale=0.1 * (u_max - u_min),
            **p_scaling,
            **common,
        )
    if kind is ExampleKind.STANDALONE_NN:
        return FeedforwardSpec(
            kind=FeedforwardKind.STANDALONE_NN,
            input_names=RECURRENT_INPUTS,
            input_units=("Pa",) * 4 + ("%",),
            theta_phy=None,
            layers=_layers(rng, [5, 32, 32, 1], Activation.TANH, nn_gain),
            output_offset=u_min + 0.4 * (u_max - u_min),
            output_scale=0.3 * (u_max - u_min),
            **p_scaling,
            **common,
        )
    return FeedforwardSpec(
        kind=FeedforwardKind.BENCHMARK_NN,
        input_names=BENCHMARK_INPUTS,
        input_units=("m/s", "N"),
        input_offset=np.array([0.02, 3000.0]),
        input_scale=np.array([0.02, 2000.0]),
        theta_phy=None,
        layers=_layers(rng, [2, 32, 32, 1], Activation.RELU, 2.0 * nn_gain),
        output_offset=14.0,
        output_scale=8.0,
        **common,
    )
