"""Training time of the PGNN with the paper's settings (issue 5, check 6; goal <= 30 s).

Generates the PGNN data set on the virtual rig (3 positive strokes at 40 mm/s, 250 Hz), then trains
the PGNN (Adam lr 1e-3, 70 epochs, batch 32, 2 x 16 tanh) and, for comparison, the standalone NN
(2 x 32) with the same settings; --quick: 1 stroke and 10 epochs.
"""

from __future__ import annotations

import time
import warnings

from pgnn_casadi.learn import (
    STANDALONE_SETTINGS,
    PgnnProtocol,
    TrainingSettings,
    pgnn_dataset,
    recurrent_data,
    train_pgnn,
    train_standalone_nn,
)
from pgnn_casadi.plant import paper_parameters
from pgnn_casadi.reduce import DiscreteInverse, ReducedModel
from pgnn_casadi.sim import SimulationSettings, VirtualRig


def run(quick: bool) -> dict:
    params = paper_parameters()
    t0 = time.perf_counter()
    tr = pgnn_dataset(
        VirtualRig(params), PgnnProtocol(strokes=1 if quick else 3), settings=SimulationSettings(jit=True)
    )
    t_data = time.perf_counter() - t0
    data = recurrent_data(tr, params)
    theta = DiscreteInverse.from_reduced(ReducedModel.from_parameters(params), Ts=0.004).theta_phy
    epochs = 10 if quick else 70
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        pg = train_pgnn(data, theta, Ts=0.004, settings=TrainingSettings(epochs=epochs))
        t_pgnn = time.perf_counter() - t0
        t0 = time.perf_counter()
        nn = train_standalone_nn(
            data, Ts=0.004, settings=TrainingSettings(hidden=STANDALONE_SETTINGS.hidden, epochs=epochs)
        )
        t_nn = time.perf_counter() - t0
    print(f"data set: {len(tr)} samples ({data.train.size} training rows) in {t_data:.1f} s")
    print(f"PGNN  2x16 tanh, {epochs} epochs: {t_pgnn:6.1f} s   val MSE {pg.metrics['val_mse']:.3e} %^2")
    print(f"NN    2x32 tanh, {epochs} epochs: {t_nn:6.1f} s   val MSE {nn.metrics['val_mse']:.3e} %^2")
    return {
        "pgnn_seconds": round(t_pgnn, 2),
        "standalone_nn_seconds": round(t_nn, 2),
        "goal_seconds": 30.0,
        "epochs": epochs,
        "training_rows": int(data.train.size),
        "dataset_seconds": round(t_data, 2),
    }
