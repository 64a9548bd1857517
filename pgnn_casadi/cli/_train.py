"""``pgnn-fit train pgnn|nn|benchmark|physical``: train a feedforward and save its artefact."""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import ConfigurationError
from ..feedforward import FeedforwardKind
from ..learn import PhysicsSource, PressureSignal
from ..reduce import InverseScheme

if TYPE_CHECKING:
    from ..learn import ContractionGuard, TrainedModel

__all__ = ["register"]

#: ``--physics`` choices: the sources a user picks (the yield-offset variant is the pipeline's).
_PHYSICS_CHOICES = (PhysicsSource.DERIVED, PhysicsSource.IDENTIFIED, PhysicsSource.RIG)


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``train`` subcommand."""
    p = sub.add_parser(
        "train",
        help="train a feedforward model (PGNN, standalone NN, benchmark NN, LS physical model)",
        description=(
            "Train one of the paper's feedforward models and save a versioned model directory "
            "(artefact.json, feedforward.json, weights.npz, metrics.json, history.json, loss.png). "
            "pgnn / nn / physical read a PGNN data set (pgnn-fit dataset pgnn); benchmark reads a "
            "benchmark table (pgnn-fit dataset benchmark). The PGNN's physics layer is theta_phy of "
            "the discrete inverse of the reduced model of --params. Validation MSE is reported with "
            "u in % (unit %%^2) on the last 30 %% of the rows (chronological split)."
        ),
    )
    p.add_argument("kind", choices=[k.value for k in FeedforwardKind], help="which model")
    p.add_argument("--data", required=True, metavar="FILE", help="data set CSV")
    p.add_argument("--out", required=True, metavar="DIR", help="model directory to write")
    p.add_argument(
        "--params",
        default="paper",
        metavar="FILE",
        help="parameter set for A_bar and the physics layer (default: paper)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of weights and batch order (default 0)")
    p.add_argument(
        "--epochs", type=int, default=None, help="epochs (default: 70 Adam epochs; benchmark: 500 LM epochs)"
    )
    p.add_argument(
        "--Ts",
        default="0.004",
        metavar="TS",
        help="sampling period of the data and the physics layer: a number in s, or with a unit ('4 ms'); default 0.004",
    )
    p.add_argument(
        "--scheme",
        choices=[InverseScheme.CONSISTENT.value, InverseScheme.PAPER.value],
        default=InverseScheme.CONSISTENT.value,
        help="discretisation of the physics layer (default consistent; paper = Eq. 47 as printed)",
    )
    p.add_argument(
        "--signal",
        choices=[s.value for s in PressureSignal],
        default=PressureSignal.FORCE_EQUIVALENT.value,
        help="load pressure seen by the recurrent models: F/A_bar (default) or p_A - p_B",
    )
    p.add_argument(
        "--physics",
        choices=[ps.value for ps in _PHYSICS_CHOICES],
        default=PhysicsSource.DERIVED.value,
        help="pgnn: physics layer from the reduced model of --params (derived: the paper's "
        "Eq. 48, the cylinder pushing the material), from the first-order model of the "
        "rig whose speed cylinder 2 imposes (rig: see --speed), or theta identified by "
        "linear least squares on the training rows (identified)",
    )
    p.add_argument(
        "--speed",
        default="40 mm/s",
        metavar="SPEED",
        help="pgnn --physics rig: the speed cylinder 2 imposes, with unit (default '40 mm/s', "
        "the data set's stroke speed)",
    )
    p.add_argument(
        "--eq44",
        type=float,
        default=None,
        metavar="LAMBDA_PHY",
        help="pgnn: full Eq. 44 regulariser, theta_phy trainable with this weight",
    )
    p.add_argument(
        "--contraction-target",
        type=float,
        default=None,
        metavar="X",
        help="pgnn/nn: penalise the certified contraction bound above X (e.g. 0.9)",
    )
    p.add_argument(
        "--adam-epochs",
        type=int,
        default=0,
        help="benchmark: also train the same net with Adam for this many epochs (comparison)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true", help="replace an existing model directory")
    p.set_defaults(handler=_run)


def _run(args: argparse.Namespace) -> int:
    from ..files import OutputDir
    from ..learn import (
        STANDALONE_SETTINGS,
        Eq44Regularizer,
        LMSettings,
        TrainingSettings,
        benchmark_data,
        data_hash,
        fit_physical_model,
        physics_layer,
        plant_record,
        read_benchmark_table,
        recurrent_data,
        save_model,
        train_benchmark_nn,
        train_pgnn,
        train_standalone_nn,
    )
    from ..plant import load_parameters
    from ..sim import read_log

    kind = FeedforwardKind(args.kind)
    _check_options(args, kind)
    inputs = [args.data, *([args.params] if Path(args.params).is_file() else [])]
    with OutputDir(args.out, force=args.force, inputs=inputs) as od:  # the lock is held from here to publication
        params = load_parameters(args.params)
        progress = None
        if not args.no_progress:
            from tqdm.auto import tqdm

            def progress(it):
                return tqdm(it, desc=f"train {kind.value}", unit="epoch", file=sys.stderr)

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if kind is FeedforwardKind.BENCHMARK_NN:
                table = read_benchmark_table(args.data)
                lm = LMSettings(seed=args.seed, epochs=args.epochs or 500)
                model = train_benchmark_nn(
                    benchmark_data(table, seed=args.seed), settings=lm, adam_epochs=args.adam_epochs, progress=progress
                )
                plant = plant_record(params)
            else:
                tr = read_log(args.data)
                data = recurrent_data(tr, params, signal=PressureSignal(args.signal), Ts=args.Ts)
                plant = plant_record(params, Ts_s=args.Ts, signal=args.signal)
                if kind is FeedforwardKind.PHYSICAL:
                    model = fit_physical_model(data, Ts=args.Ts)
                elif kind is FeedforwardKind.PGNN:
                    layer = physics_layer(
                        PhysicsSource(args.physics),
                        params,
                        Ts=args.Ts,
                        data=data,
                        scheme=InverseScheme(args.scheme),
                        speed=args.speed_m_s,
                    )
                    settings = TrainingSettings(
                        epochs=args.epochs or 70,
                        seed=args.seed,
                        regularizer=Eq44Regularizer(lambda_phy=args.eq44) if args.eq44 is not None else None,
                        contraction=_guard(args.contraction_target),
                    )
                    model = train_pgnn(data, layer.theta_phy, Ts=args.Ts, settings=settings, progress=progress)
                    plant = plant_record(params, Ts_s=args.Ts, signal=args.signal, **layer.record())
                else:
                    settings = TrainingSettings(
                        hidden=STANDALONE_SETTINGS.hidden,
                        epochs=args.epochs or 70,
                        seed=args.seed,
                        contraction=_guard(args.contraction_target),
                    )
                    model = train_standalone_nn(data, Ts=args.Ts, settings=settings, progress=progress)
        for w in caught:
            print(f"pgnn-fit: WARNING: {w.message}", file=sys.stderr)
        save_model(model, od, data_hash=data_hash(args.data), data_file=str(args.data), plant=plant, figures=_loss_plot)
    print(
        json.dumps(
            {
                "kind": kind.value,
                "val_mse": model.metrics.get("val_mse"),
                "mse_unit": model.metrics.get("mse_unit"),
                "contraction": model.metrics.get("contraction"),
            },
            indent=1,
        )
    )
    return 0


def _loss_plot(model: TrainedModel, directory: Path) -> None:
    """``loss.png`` of a model directory (LM against Adam for the benchmark NN)."""
    if not model.history.get("train_loss"):
        return
    from ..plots import plot_lm_vs_adam, plot_loss_curves

    if model.kind is FeedforwardKind.BENCHMARK_NN:
        plot_lm_vs_adam(model.history, directory / "loss.png")
    else:
        plot_loss_curves({model.kind.value: model.history}, directory / "loss.png")


def _guard(target: float | None) -> ContractionGuard | None:
    from ..learn import ContractionGuard

    if target is None:
        return None
    if not 0 < target < 1:
        raise ConfigurationError(f"--contraction-target must be in (0, 1), got {target}")
    return ContractionGuard(target=target)


def _check_options(args: argparse.Namespace, kind: FeedforwardKind) -> None:
    """Refuse option values that would train a broken or mislabelled model (converts ``--Ts`` to s)."""
    from ._options import quantity_option

    args.Ts = quantity_option(str(args.Ts), "time", "s", name="--Ts")  # a number in s, or "4 ms"
    from ..plant import parse_quantity

    args.speed_m_s = parse_quantity(args.speed, "velocity", name="--speed")
    if not (math.isfinite(args.Ts) and args.Ts > 0):
        raise ConfigurationError(f"--Ts {args.Ts!r}: the sampling period must be a positive number of seconds")
    if args.epochs is not None and args.epochs < 1:
        raise ConfigurationError(f"--epochs {args.epochs}: give at least 1 (or leave it out for the default)")
    if args.seed < 0:
        raise ConfigurationError(f"--seed {args.seed}: give a non-negative integer")
    if args.eq44 is not None and not (math.isfinite(args.eq44) and args.eq44 > 0):
        raise ConfigurationError(f"--eq44 {args.eq44!r}: the weight lambda_phy must be a positive number")
    if args.adam_epochs < 0:
        raise ConfigurationError(f"--adam-epochs {args.adam_epochs}: give 0 or more")
    ignored = []
    if kind is not FeedforwardKind.PGNN:
        if args.physics != PhysicsSource.DERIVED.value:
            ignored.append("--physics")
        if args.eq44 is not None:
            ignored.append("--eq44")
    if args.speed != "40 mm/s" and not (kind is FeedforwardKind.PGNN and args.physics == PhysicsSource.RIG.value):
        ignored.append("--speed")
    if ignored:
        raise ConfigurationError(
            f"{', '.join(ignored)} {'does' if len(ignored) == 1 else 'do'} not apply to "
            f"'train {kind.value}'" + ("" if kind is not FeedforwardKind.PGNN else " without --physics rig")
        )
