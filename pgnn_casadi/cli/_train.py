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

#: ``--physics`` choices: the sources a user picks (the yield-offset variant is the pipeline's);
#: ``derived`` is the old name of ``paper`` and still accepted.
_PHYSICS_CHOICES = (
    PhysicsSource.RIG,
    PhysicsSource.PAPER,
    PhysicsSource.PAPER_CONSISTENT_TAU,
    PhysicsSource.IDENTIFIED,
)
_PHYSICS_ALIASES = ("derived",)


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
            "the first-order reduction of the rig of --params whose second cylinder imposes the speed "
            "(--physics rig, the default). pgnn and nn are trained on free runs (each step fed the "
            "model's own previous output, as on the PLC), keep the epoch with the best free run on "
            "the validation rows (the last 30 % of the rows, chronological split) and are certified "
            "contracting over their admissible input box; errors are reported with u in % (%^2)."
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
        choices=[ps.value for ps in _PHYSICS_CHOICES] + list(_PHYSICS_ALIASES),
        default=PhysicsSource.RIG.value,
        help="pgnn: the fixed physics layer. rig (default): the first-order model of the rig whose "
        "second cylinder imposes the speed (see --speed); paper: the discrete inverse of the paper's "
        "reduced model of --params (Eq. 48, the cylinder pushing the material, tau_ext of the set; "
        "'derived' is its old name); paper_consistent_tau: the same with tau_ext chosen so that "
        "Table 3's operating point is an equilibrium; identified: theta by linear least squares on "
        "the training rows",
    )
    p.add_argument(
        "--speed",
        default=None,
        metavar="SPEED",
        help="pgnn --physics rig: the speed cylinder 2 imposes, with unit ('40 mm/s'); default: the "
        "mean |v_mm_s| of the data set's rows moving at more than half the top speed, else "
        "40 mm/s with a warning",
    )
    p.add_argument(
        "--objective",
        choices=["free_run", "one_step"],
        default="free_run",
        help="pgnn/nn: train on free-run windows (default) or on the paper's one-step (teacher-forced) error",
    )
    p.add_argument(
        "--selection",
        choices=["free_run", "one_step", "last"],
        default="free_run",
        help="pgnn/nn: keep the epoch with the best free run (default) or one-step error on the "
        "validation rows, or the last epoch (the paper)",
    )
    p.add_argument(
        "--horizon",
        type=int,
        default=50,
        metavar="N",
        help="pgnn/nn --objective free_run: samples per free-run window (default 50, 0.2 s at 4 ms)",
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
        default=0.9,
        metavar="X",
        help="pgnn/nn: the training penalty pushes |du[k]/du[k-1]| below X (default 0.9); the "
        "model is then certified below 0.98 over its box",
    )
    p.add_argument(
        "--no-contraction-guard",
        action="store_true",
        help="pgnn/nn: train without the contraction guard (the model may be uncertified; "
        "export refuses it without --allow-uncertified)",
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
                    source = PhysicsSource(args.physics)
                    speed = _speed(args, tr) if source is PhysicsSource.RIG else None
                    layer = physics_layer(
                        source, params, Ts=args.Ts, data=data, scheme=InverseScheme(args.scheme), speed=speed
                    )
                    settings = _settings(
                        args, TrainingSettings, Eq44Regularizer(lambda_phy=args.eq44) if args.eq44 is not None else None
                    )
                    model = train_pgnn(data, layer.theta_phy, Ts=args.Ts, settings=settings, progress=progress)
                    plant = plant_record(params, Ts_s=args.Ts, signal=args.signal, **layer.record())
                else:
                    settings = _settings(args, TrainingSettings, None, hidden=STANDALONE_SETTINGS.hidden)
                    model = train_standalone_nn(data, Ts=args.Ts, settings=settings, progress=progress)
        for w in caught:
            print(f"pgnn-fit: WARNING: {w.message}", file=sys.stderr)
        save_model(model, od, data_hash=data_hash(args.data), data_file=str(args.data), plant=plant, figures=_loss_plot)
    keys = (
        "val_mse",
        "free_run_mse",
        "persistence_mse",
        "hold_mse",
        "skill_one_step",
        "skill_free_run",
        "mse_unit",
        "certificate",
        "physics_layer",
        "contraction",
    )
    print(json.dumps({"kind": kind.value, **{k: model.metrics[k] for k in keys if k in model.metrics}}, indent=1))
    return 0


def _settings(args: argparse.Namespace, cls: type, regularizer: object, **extra: object) -> object:
    """The :class:`~pgnn_casadi.learn.TrainingSettings` of the command line (pgnn and nn)."""
    from ..learn import Objective, Selection

    return cls(
        epochs=args.epochs or 70,
        seed=args.seed,
        regularizer=regularizer,
        contraction=None if args.no_contraction_guard else _guard(args.contraction_target),
        objective=Objective(args.objective),
        selection=Selection(args.selection),
        horizon=args.horizon,
        **extra,
    )


def _speed(args: argparse.Namespace, tr: object) -> float:
    """The imposed speed of ``--physics rig`` (m/s): ``--speed``, else from the log's ``v_mm_s``."""
    if args.speed_m_s is not None:
        return args.speed_m_s
    import numpy as np

    if "v_mm_s" in tr:
        v = np.abs(np.asarray(tr["v_mm_s"], dtype=float))
        v = v[np.isfinite(v)]
        if v.size and v.max() > 0:
            moving = v[v > 0.5 * v.max()]
            speed = float(np.mean(moving)) * 1e-3
            print(
                f"pgnn-fit: --physics rig at {speed * 1e3:.4g} mm/s "
                "(mean |v_mm_s| of the rows above half the top speed)",
                file=sys.stderr,
            )
            return speed
    warnings.warn(
        "--physics rig: the data set has no v_mm_s column; using 40 mm/s (the paper's stroke speed). "
        "Give --speed with the speed cylinder 2 imposed",
        UserWarning,
        stacklevel=2,
    )
    return 0.040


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

    args.speed_m_s = None if args.speed is None else parse_quantity(args.speed, "velocity", name="--speed")
    if args.speed_m_s is not None and not (math.isfinite(args.speed_m_s) and args.speed_m_s > 0):
        raise ConfigurationError(f"--speed {args.speed!r}: give a positive speed with its unit ('40 mm/s')")
    if args.horizon < 1:
        raise ConfigurationError(f"--horizon {args.horizon}: give at least 1 sample")
    if not args.no_contraction_guard and not 0 < args.contraction_target < 1:
        raise ConfigurationError(f"--contraction-target {args.contraction_target}: give a number in (0, 1), e.g. 0.9")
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
        if args.physics != PhysicsSource.RIG.value:
            ignored.append("--physics")
        if args.eq44 is not None:
            ignored.append("--eq44")
    rig_layer = kind is FeedforwardKind.PGNN and PhysicsSource(args.physics) is PhysicsSource.RIG
    if args.speed is not None and not rig_layer:
        ignored.append("--speed")
    if kind in (FeedforwardKind.PHYSICAL, FeedforwardKind.BENCHMARK_NN):
        for flag, changed in (
            ("--objective", args.objective != "free_run"),
            ("--selection", args.selection != "free_run"),
            ("--horizon", args.horizon != 50),
            ("--no-contraction-guard", args.no_contraction_guard),
            ("--contraction-target", args.contraction_target != 0.9),
        ):
            if changed:
                ignored.append(flag)
    if ignored:
        raise ConfigurationError(
            f"{', '.join(ignored)} {'does' if len(ignored) == 1 else 'do'} not apply to "
            f"'train {kind.value}'"
            + ("" if kind is not FeedforwardKind.PGNN or "--speed" not in ignored else " without --physics rig")
        )
