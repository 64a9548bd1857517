"""The stages of ``pgnn-fit reproduce``, each a function from typed inputs to a frozen, typed result.

Every stage takes the :class:`Run` (settings, parameter set, output directories) and the results of
the stages it needs, and returns a frozen value: what later stages use (the fit, the models, the
rig, ...), its block of ``summary.json`` and its section of ``REPORT.md``. Text takes its numbers from
the objects that own them (the PI gains from :data:`~pgnn_casadi.sim.FORCE_PI_GAINS`, the rig from
:meth:`~pgnn_casadi.sim.VirtualRig.describe`, the paper's numbers from the modules that hold them).
"""

from __future__ import annotations

import dataclasses
import shutil
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..plant import BAR, LPM, ParameterSet
from ..sim import VirtualRig

if TYPE_CHECKING:
    from ..identify import FitResult
    from ..learn import BenchmarkTable, PgnnProtocol, RegressionData, TrainedModel
    from ..reduce import DiscreteInverse, ReducedModel
    from ..sim import Trajectory

__all__ = [
    "ClosedLoopStage",
    "DataStage",
    "ExportStage",
    "IdentificationStage",
    "ModelStage",
    "ReductionStage",
    "Run",
    "SPEED_FILTER_SWEEP",
    "StageResult",
    "TrainingStage",
    "closed_loop_stage",
    "data_stage",
    "export_stage",
    "identification_stage",
    "model_stage",
    "reduction_stage",
    "training_stage",
]

#: Time constants (s) of the benchmark NN's speed low-pass compared in the closed-loop report.
SPEED_FILTER_SWEEP: tuple[float, ...] = (0.0, 0.004, 0.010, 0.020, 0.050)

#: summary.json names of the closed-loop rows.
_CL_NAMES = {
    "PI": "pi",
    "PI + benchmark NN": "benchmark_nn",
    "PI + PGNN": "pgnn",
    "PI + standalone NN": "standalone_nn",
    "PI + physical model": "physical_id",
    "PI + PGNN (rig physics)": "pgnn_rig_physics",
    "PI + PGNN (identified physics)": "pgnn_identified_physics",
}


@dataclasses.dataclass(frozen=True)
class Run:
    """What every stage of one run shares: where it writes and with which settings.

    Attributes
    ----------
    out
        The (staging) output directory: figures, tables, ``REPORT.md``, ``summary.json``.
    quick
        Smaller settings (tests and CI).
    seed
        Seed of every random choice.
    params
        The parameter set of the rig (the paper's).
    """

    out: Path
    quick: bool
    seed: int
    params: ParameterSet

    @property
    def art(self) -> Path:
        """Bulky outputs (data CSVs, model directories, generated code, closed-loop logs)."""
        path = self.out / "artefacts"
        path.mkdir(exist_ok=True)
        return path


@dataclasses.dataclass(frozen=True)
class StageResult:
    """What every stage hands back besides its values: its ``summary.json`` block, its report section.

    Attributes
    ----------
    summary
        The stage's block of ``summary.json`` (JSON-ready).
    report
        The stage's lines of ``REPORT.md``.
    warnings
        Warnings raised while it ran (listed at the end of the report).
    """

    summary: Mapping[str, Any]
    report: tuple[str, ...]
    warnings: tuple[str, ...] = ()


# ----------------------------------------------------------------------------- model
@dataclasses.dataclass(frozen=True)
class ModelStage(StageResult):
    """Fig. 2 and Fig. 4 analogues: free step responses and the material's force tracking."""

    free_steps: Mapping[float, Trajectory] = dataclasses.field(default_factory=dict)


def model_stage(run: Run) -> ModelStage:
    """Free valve steps of the paper's cylinder (Fig. 2) and the process with its material (Fig. 4)."""
    from ..plots import plot_process_force_tracking, plot_step_responses
    from ..sim import free_step_responses, process_force_tracking

    steps = free_step_responses(run.params, duration=0.5 if run.quick else 1.0)
    plot_step_responses(steps, run.out / "fig02_free_step_responses.png")
    fig4 = process_force_tracking(run.params)
    plot_process_force_tracking(fig4, run.out / "fig04_force_tracking_material.png")
    summary = {
        "free_step_steady_velocity_mm_s": {f"{u:g}": float(tr["v_mm_s"][-1]) for u, tr in steps.items()},
    }
    lines = ["## Plant model", "", "| u [%] | steady free velocity [mm/s] |", "|---|---|"]
    lines += [f"| {u:g} | {tr['v_mm_s'][-1]:.1f} |" for u, tr in steps.items()]
    lines += [
        "",
        "![Fig. 2 analogue](fig02_free_step_responses.png)",
        "![Fig. 4 analogue](fig04_force_tracking_material.png)",
        "",
    ]
    return ModelStage(summary=summary, report=tuple(lines), free_steps=steps)


# ----------------------------------------------------------------------------- identification
@dataclasses.dataclass(frozen=True)
class IdentificationStage(StageResult):
    """The fit of friction and leakage on the virtual-rig campaign, and the rig's true values."""

    fit: FitResult | None = None
    truth: Mapping[str, float] = dataclasses.field(default_factory=dict)


def identification_stage(run: Run, rig: VirtualRig) -> IdentificationStage:
    """Simulate the campaign on one cylinder of ``rig``, fit it, and compare with the rig's parameters."""
    from ..identify import identify, load_job, make_identification_campaign, write_outputs
    from ..plots import plot_fit

    job_path = make_identification_campaign(
        run.art / "identification_campaign", seed=run.seed, quick=run.quick, rig=rig
    )
    job = load_job(job_path)
    # a quick run (tests, CI) caps the iterations: a fit that has not converged by then says so
    result = identify(job, options=dataclasses.replace(job.options, max_iter=25) if run.quick else None)
    fit_dir = write_outputs(result, run.art / "identification_fit", job=job, figures=plot_fit)
    figs = []
    for png in sorted(fit_dir.glob("*.png")):
        target = run.out / f"fig02_identification_{png.name}"
        shutil.copy(png, target)
        figs.append(target.name)
    true = {n: getattr(run.params, n) for n in result.names if hasattr(run.params, n)}
    rel = {n: (result.estimates[n] - true[n]) / true[n] if true.get(n) else None for n in true}
    summary = {
        "true": true,
        "estimate": dict(result.estimates),
        "ci95": {n: list(v) for n, v in result.ci95.items()},
        "rel_error": rel,
        "std_error": dict(result.std_error),
        "converged": result.converged,
        "iterations": result.iterations,
        "poorly_identifiable": list(result.poorly_identifiable),
        "warnings": list(result.warnings),
        "fit_percent": {e: dict(c) for e, c in result.fit_percent.items()},
        "truth_inside_ci95": {n: bool(result.ci95[n][0] <= true[n] <= result.ci95[n][1]) for n in true},
    }
    lines = [
        "## Identification (Sec. 2.1.1): friction and leakage from the virtual-rig campaign",
        "",
        f"Campaign: valve steps from rest of several amplitudes (F_ext = 0) and a blocked-piston test on one "
        f"cylinder of the {rig.describe()}; fit of {', '.join(result.names)} by Gauss-Newton / "
        f"Levenberg-Marquardt with exact CasADi Jacobians ({result.iterations} iterations, "
        f"{'converged' if result.converged else 'NOT converged'}, {result.seconds:.1f} s).",
        "",
        "| parameter | rig (Table 2) | estimate | 95 % CI | rel. error | truth in CI |",
        "|---|---|---|---|---|---|",
    ]
    for n in result.names:
        lo, hi = result.ci95[n]
        t = true.get(n, float("nan"))
        lines.append(
            f"| {n} | {t:.4g} | {result.estimates[n]:.4g} | [{lo:.4g}, {hi:.4g}] | "
            f"{100 * (result.estimates[n] - t) / t:+.2f} % | "
            f"{'yes' if lo <= t <= hi else 'NO'} |"
        )
    if result.warnings:
        lines += ["", "Warnings of the fit:", ""] + [f"- {w}" for w in result.warnings]
    lines += [""] + [f"![{f}]({f})" for f in figs] + [""]
    return IdentificationStage(summary=summary, report=tuple(lines), fit=result, truth=true)


# ----------------------------------------------------------------------------- reduction
@dataclasses.dataclass(frozen=True)
class ReductionStage(StageResult):
    """The reduced model (Fig. 5) and the discrete inverse θ_phy (both schemes)."""

    reduced: ReducedModel | None = None
    inverse: DiscreteInverse | None = None
    inverse_paper: DiscreteInverse | None = None


def reduction_stage(run: Run, *, Ts: float) -> ReductionStage:
    """Fig. 5 analogue, the reduced model's coefficients and θ_phy at ``Ts`` (consistent and Eq. 47)."""
    from ..plots import fig5_analogue
    from ..reduce import DiscreteInverse, InverseScheme, OperatingPoint, ReducedModel

    fig5 = fig5_analogue(run.params, run.out)
    rm = ReducedModel.from_parameters(run.params)
    inv = DiscreteInverse.from_reduced(rm, Ts=Ts, scheme=InverseScheme.CONSISTENT)
    inv_paper = DiscreteInverse.from_reduced(rm, Ts=Ts, scheme=InverseScheme.PAPER)
    e = fig5.force_error_pct
    vop = OperatingPoint.from_params(run.params, from_valve=True)
    summary = {
        "reduced_model": {
            "force_error_percent": {"small": e[0], "nominal": e[1], "large": e[2]},
            "valve_operating_point": {
                "QL_hat_lpm": vop.QL_hat / LPM,
                "C_q_lpm_per_pct": vop.C_q / LPM,
                "C_qp_lpm_per_bar": vop.C_qp / LPM * BAR,
            },
            "openings_pct": list(fig5.openings),
            "force_error_percent_by_case": {k: list(v) for k, v in fig5.errors.items()},
            "coefficients": rm.coefficients(),
        },
        "inverse": {
            "scheme": inv.scheme.value,
            "Ts": inv.Ts,
            "theta_phy": inv.theta_phy.tolist(),
            "u_pole": inv.u_pole,
            "steady_state_gain_Pa_per_pct": inv.steady_state_gain,
            "paper_scheme_steady_state_gain_Pa_per_pct": inv_paper.steady_state_gain,
            "continuous_gain_Pa_per_pct": rm.B0 / rm.A0,
        },
    }
    lines = [
        "## Reduced model and discrete inverse",
        "",
        "| opening | force error ours [%] | paper [%] |",
        "|---|---|---|",
    ]
    for name, u, err, paper in zip(("small", "nominal", "large"), fig5.openings, e, fig5.paper_error_pct, strict=True):
        lines.append(f"| {name} ({u:g} %) | {err:.1f} | {paper:g} |")
    lines += [
        "",
        "Headline case: the material with F_yield = 0, where the reduction's Eqs. 23 and 25 are "
        f"exact. With the paper's F_yield = {run.params.F_yield:g} N, Eq. 25 as printed drops an integration "
        "constant and the reduced model misses the force by "
        + ", ".join(f"{v:.0f} %" for v in fig5.errors["paper_material"])
        + "; keeping it gives "
        + ", ".join(f"{v:.1f} %" for v in fig5.errors["paper_material_yield_offset"])
        + ".",
        "",
        f"theta_phy (consistent scheme, Ts = {Ts * 1e3:g} ms): {', '.join(f'{v:.6g}' for v in inv.theta_phy)}; "
        f"u_pole = -B'1/B'0 = {inv.u_pole:.4f}. Steady-state gain {inv.steady_state_gain:.6g} Pa/% "
        f"(Eq. 35: {rm.B0 / rm.A0:.6g}); the paper's printed Eq. 47 gives "
        f"{inv_paper.steady_state_gain:.6g} (half).",
        "",
        f"![Fig. 5 analogue]({fig5.path.name})",
        "",
    ]
    return ReductionStage(summary=summary, report=tuple(lines), reduced=rm, inverse=inv, inverse_paper=inv_paper)


# ----------------------------------------------------------------------------- data sets
@dataclasses.dataclass(frozen=True)
class DataStage(StageResult):
    """The training data recorded on the virtual rig: the PGNN log and the benchmark table."""

    rig: VirtualRig | None = None
    protocol: PgnnProtocol | None = None
    pgnn_log: Trajectory | None = None
    benchmark_table: BenchmarkTable | None = None


def data_stage(run: Run, rig: VirtualRig) -> DataStage:
    """Sec. 3.1's protocols on ``rig`` (Figs. 12-15) and the benchmark grid beside Table 4."""
    from ..learn import BenchmarkProtocol, PgnnProtocol, benchmark_dataset, paper_table4, pgnn_dataset
    from ..plots import plot_benchmark_vs_table4, plot_pgnn_dataset
    from ..sim import SimulationSettings

    settings = SimulationSettings(jit=True)
    proto = PgnnProtocol(strokes=2 if run.quick else 3, seed=run.seed)
    tr = pgnn_dataset(rig, proto, settings=settings)
    tr.write(run.art / "data_pgnn.csv")
    plot_pgnn_dataset(tr, run.params.A_A, run.params.A_B, run.out)
    bproto = BenchmarkProtocol()
    if run.quick:
        bproto = BenchmarkProtocol(
            speeds=(0.01, 0.02, 0.03, 0.04, 0.05),
            forces=(1000.0, 2000.0, 3000.0, 4000.0, 5000.0, 6000.0),
            settle=1.2,
        )
    table = benchmark_dataset(rig, bproto, settings=settings, seed=run.seed)
    table.write(run.art / "data_benchmark.csv")
    t4 = paper_table4()
    plot_benchmark_vs_table4(table, t4, run.out / "fig_benchmark_vs_table4.png")
    diffs, rows = [], []
    for v, F, u in zip(t4.v, t4.F, t4.u, strict=True):
        m = np.isclose(table.v, v) & np.isclose(table.F, F)
        ours = float(table.u[m][0]) if m.any() else float("nan")
        solve = float(table.u_solve[m][0]) if m.any() else float("nan")
        rows.append((v, F, u, ours, solve))
        if np.isfinite(ours):
            diffs.append(ours - u)
    rig_vs_solve = np.abs(table.u - table.u_solve)[np.isfinite(table.u) & np.isfinite(table.u_solve)]
    pl = tr.si("pA") - tr.si("pB")
    force_err = np.mean(np.abs(pl * run.params.A_bar - tr["F_N"]) / np.abs(tr["F_N"])) * 100
    summary = {
        "pgnn": {
            "samples": len(tr),
            "strokes": proto.strokes,
            "fs_hz": proto.fs,
            "force_range_N": list(proto.force_range),
            "speed_mm_s": proto.speed * 1e3,
            "mean_abs_force_error_of_pL_Abar_percent": float(force_err),
        },
        "benchmark": {
            "grid_points": len(table.u),
            "reached": int(table.valid().sum()),
            "max_abs_rig_minus_rootfinder_pct": float(rig_vs_solve.max()) if rig_vs_solve.size else None,
            "vs_table4_mean_diff_pct": float(np.mean(diffs)) if diffs else None,
            "vs_table4_max_abs_diff_pct": float(np.max(np.abs(diffs))) if diffs else None,
            "table4_points_out_of_reach": int(sum(1 for r in rows if not np.isfinite(r[3]))),
        },
    }
    push_max = run.params.p_S * run.params.A_A
    lines = [
        f"## Training data ({rig.describe()})",
        "",
        f"PGNN data: {proto.strokes} positive strokes at {proto.speed * 1e3:g} mm/s, {proto.fs:g} Hz, "
        f"{len(tr)} samples, force ramps {proto.force_range[0]:g}..{proto.force_range[1]:g} N. "
        f"p_L A_bar misses the actuator force by {force_err:.0f} % on average (paper: about 30 %).",
        "",
        "![Fig. 12](fig12_pgnn_data_force.png)",
        "![Fig. 13](fig13_reduced_model_force_error.png)",
        "![Fig. 14](fig14_pgnn_data_valve.png)",
        "![Fig. 15](fig15_pgnn_data_velocity.png)",
        "",
        f"Benchmark grid: {int(table.valid().sum())} of {len(table.u)} points reached on the rig; rig vs "
        f"CasADi rootfinder steady-state solve: max |difference| "
        f"{rig_vs_solve.max() if rig_vs_solve.size else float('nan'):.3f} % opening.",
        "",
        "| F [kN] | v [mm/s] | Table 4 u [%] | our rig u [%] | rootfinder u [%] |",
        "|---|---|---|---|---|",
    ]
    for v, F, u, ours, solve in rows:
        lines.append(f"| {F / 1e3:g} | {v * 1e3:g} | {u:.3f} | {ours:.3f} | {solve:.3f} |")
    if diffs:
        lines += [
            "",
            f"Where our rig reaches the point, it needs {np.mean(diffs):+.2f} % opening on average "
            f"relative to Table 4 (max |difference| {np.max(np.abs(diffs)):.2f} %). Our cylinder "
            f"cannot push {max(t4.F) / 1e3:g} kN at {run.params.p_S / 1e5:g} bar (p_S A_A = {push_max / 1e3:.1f} kN), "
            "and our valve's flow depends on the pressure drop as sqrt(dp) where Table 4's openings barely "
            "depend on force: the paper's rig is not ours.",
        ]
    lines += ["", "![benchmark vs Table 4](fig_benchmark_vs_table4.png)", ""]
    return DataStage(summary=summary, report=tuple(lines), rig=rig, protocol=proto, pgnn_log=tr, benchmark_table=table)


# ----------------------------------------------------------------------------- training
@dataclasses.dataclass(frozen=True)
class TrainingStage(StageResult):
    """The trained feedforwards (Table 6's three, the benchmark NN) and the PGNN variants."""

    data: RegressionData | None = None
    models: Mapping[str, TrainedModel] = dataclasses.field(default_factory=dict)
    variants: Mapping[str, TrainedModel] = dataclasses.field(default_factory=dict)


def training_stage(run: Run, reduction: ReductionStage, data: DataStage) -> TrainingStage:
    """Train the LS physical model, the standalone NN, the PGNN, the benchmark NN and the PGNN variants."""
    from ..learn import (
        PAPER_TABLE6_MSE,
        STANDALONE_SETTINGS,
        ContractionGuard,
        Eq44Regularizer,
        LMSettings,
        PhysicsSource,
        TrainingSettings,
        benchmark_data,
        fit_physical_model,
        physics_layer,
        plant_record,
        recurrent_data,
        save_model,
        train_benchmark_nn,
        train_pgnn,
        train_standalone_nn,
    )
    from ..plots import plot_decomposition, plot_lm_vs_adam, plot_loss_curves, plot_model_comparison

    inv = reduction.inverse
    Ts = inv.Ts
    rows = recurrent_data(data.pgnn_log, run.params, Ts=Ts)
    epochs = 70  # the paper's; with fewer the PGNN's correction cannot undo its physics layer yet
    base = TrainingSettings(epochs=epochs, seed=run.seed)
    layers = {
        "pgnn": physics_layer(PhysicsSource.DERIVED, run.params, Ts=Ts, scheme=inv.scheme),
        "pgnn_rig_physics": physics_layer(
            PhysicsSource.RIG, run.params, Ts=Ts, scheme=inv.scheme, speed=data.protocol.speed
        ),
        "pgnn_identified_physics": physics_layer(PhysicsSource.IDENTIFIED, run.params, Ts=Ts, data=rows),
    }
    if not run.quick:
        layers["pgnn_yield_offset_physics"] = physics_layer(
            PhysicsSource.DERIVED_YIELD_OFFSET, run.params, Ts=Ts, scheme=inv.scheme
        )
    models: dict[str, TrainedModel] = {}
    variants: dict[str, TrainedModel] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        models["physical_id"] = fit_physical_model(rows, Ts=Ts)
        models["standalone_nn"] = train_standalone_nn(
            rows, Ts=Ts, settings=TrainingSettings(hidden=STANDALONE_SETTINGS.hidden, epochs=epochs, seed=run.seed)
        )
        models["pgnn"] = train_pgnn(rows, layers["pgnn"].theta_phy, Ts=Ts, settings=base)
        models["benchmark_nn"] = train_benchmark_nn(
            benchmark_data(data.benchmark_table, seed=run.seed),
            settings=LMSettings(epochs=60 if run.quick else 500, seed=run.seed),
            adam_epochs=200 if run.quick else 2000,
        )
        for name in ("pgnn_rig_physics", "pgnn_identified_physics", "pgnn_yield_offset_physics"):
            if name in layers:
                variants[name] = train_pgnn(rows, layers[name].theta_phy, Ts=Ts, settings=base)
        if not run.quick:
            variants["pgnn_eq44"] = train_pgnn(
                rows,
                layers["pgnn"].theta_phy,
                Ts=Ts,
                settings=TrainingSettings(epochs=epochs, seed=run.seed, regularizer=Eq44Regularizer(lambda_phy=1e-2)),
            )
            variants["pgnn_contraction_guard"] = train_pgnn(
                rows,
                layers["pgnn"].theta_phy,
                Ts=Ts,
                settings=TrainingSettings(epochs=epochs, seed=run.seed, contraction=ContractionGuard(target=0.9)),
            )
    records = {name: layer.record() for name, layer in layers.items()}
    records["pgnn_eq44"] = layers["pgnn"].record(trainable=True)
    records["pgnn_contraction_guard"] = layers["pgnn"].record()
    mdir = run.art / "models"
    for name, m in {**models, **variants}.items():
        extra = {} if name == "benchmark_nn" else {"Ts_s": Ts, "signal": "force_equivalent"}
        save_model(
            m,
            mdir / name,
            data_file="data_pgnn.csv" if name != "benchmark_nn" else "data_benchmark.csv",
            plant=plant_record(run.params, **extra, **records.get(name, {})),
        )
    plot_loss_curves(
        {"PGNN": models["pgnn"].history, "standalone NN": models["standalone_nn"].history},
        run.out / "fig16_loss_curves.png",
    )
    plot_lm_vs_adam(models["benchmark_nn"].history, run.out / "fig11_benchmark_training.png")
    val = rows.val
    _, u_phy, u_nn = models["pgnn"].spec.evaluate_parts(rows.phi[val, :5])
    plot_decomposition(rows.time[val], rows.target[val], u_phy, u_nn, run.out / "fig17_pgnn_decomposition.png")
    preds = {k: models[k].spec.evaluate(rows.phi[val, :5]) for k in ("physical_id", "standalone_nn", "pgnn")}
    plot_model_comparison(rows.time[val], rows.target[val], preds, run.out / "fig18_model_comparison.png")
    val_mse = {k: float(models[k].metrics["val_mse"]) for k in ("physical_id", "standalone_nn", "pgnn")}
    persistence = float(np.mean((rows.target[val] - rows.phi[val, 4]) ** 2))
    contraction = {k: models[k].metrics["contraction"] for k in ("physical_id", "standalone_nn", "pgnn")}
    bm = models["benchmark_nn"].metrics
    ordering = bool(val_mse["pgnn"] <= val_mse["standalone_nn"] and val_mse["pgnn"] <= val_mse["physical_id"])
    summary = {
        "val_mse": val_mse,
        "persistence_mse": persistence,
        "mse_unit": "%^2 (u in %), one-step prediction on the last 30 % of the rows",
        "contraction": contraction,
        "benchmark_nn": {
            k: bm[k]
            for k in ("train_mse", "val_mse", "test_mse", "epochs", "best_epoch", "stop_reason", "adam")
            if k in bm
        },
        "variants": {
            k: {"val_mse": float(v.metrics["val_mse"]), "contraction": v.metrics["contraction"]}
            for k, v in variants.items()
        },
        "ordering_holds": ordering,
    }
    lines = [
        "## Training (Table 6)",
        "",
        "| model | val MSE ours [%^2] | paper [%^2] | contraction sampled | bound |",
        "|---|---|---|---|---|",
    ]
    for k, label in (("physical_id", "Physical model (ID)"), ("standalone_nn", "Standalone NN"), ("pgnn", "PGNN")):
        c = contraction[k]
        lines.append(
            f"| {label} | {val_mse[k]:.3e} | {PAPER_TABLE6_MSE[k]:.2e} | {c['sampled']:.3f} | {c['bound']:.3f} |"
        )
    for k, v in variants.items():
        c = v.metrics["contraction"]
        lines.append(f"| {k} (variant) | {v.metrics['val_mse']:.3e} | | {c['sampled']:.3f} | {c['bound']:.3f} |")
    lines.append(f"| persistence u[k] = u[k-1] (reference) | {persistence:.3e} | | | |")
    lines += [
        "",
        "Table 6's ordering (PGNN best) "
        + ("holds" if ordering else "does NOT hold")
        + " with the physics layer derived from the paper's reduced model. "
        f"That physics layer describes the cylinder pushing the material (tau_ext = {run.params.tau_ext * 1e3:g} ms), "
        "not the rig's velocity-controlled second cylinder, and predicts openings far from the rig's (see Fig. 17), "
        "so the correction branch has to undo most of it. The variants show what was tried; "
        "`pgnn_rig_physics` derives its physics layer from the rig's own first-order reduction "
        "(speed imposed by cylinder 2, `ImposedSpeedModel`, no fitting), `pgnn_identified_physics` "
        "uses the least-squares theta.",
        "",
        f"Benchmark NN (LM, Table 5 schedule with trainlm early stopping): train {bm['train_mse']:.3e}, "
        f"validation {bm['val_mse']:.3e}, test {bm['test_mse']:.3e} %^2 after {bm['epochs']} epochs "
        f"(best {bm['best_epoch']}; {bm['stop_reason']}). Adam on the same net: "
        f"{bm.get('adam', {}).get('epochs_to_reach_lm_val_loss')} epochs to reach LM's best validation loss.",
        "",
        "![Fig. 11](fig11_benchmark_training.png)",
        "![Fig. 16](fig16_loss_curves.png)",
        "![Fig. 17](fig17_pgnn_decomposition.png)",
        "![Fig. 18](fig18_model_comparison.png)",
        "",
    ]
    return TrainingStage(
        summary=summary,
        report=tuple(lines),
        warnings=tuple(str(w.message) for w in caught),
        data=rows,
        models=models,
        variants=variants,
    )


# ----------------------------------------------------------------------------- closed loop
@dataclasses.dataclass(frozen=True)
class ClosedLoopStage(StageResult):
    """Experiments 3.2.1 and 3.2.2, the seed studies, the speed-filter sweep, OOD and Monte Carlo."""


def closed_loop_stage(run: Run, data: DataStage, training: TrainingStage, *, studies: bool = True) -> ClosedLoopStage:
    """Every controller on the data's rig, with the same PI gains; ISE over the same window.

    ``studies``: also the seed studies and the benchmark NN's speed-filter sweep (full runs only).
    """
    from ..closed_loop import (
        DEFAULT_SPEED_FILTER,
        OOD_SPEEDS,
        ConstantForceSpeedSteps,
        RandomForceRamps,
        SeedVariation,
        ise_by_level,
        monte_carlo,
        ood_study,
        run_experiment,
        seed_study,
        write_experiment,
    )
    from ..plots import plot_experiment, plot_monte_carlo, plot_ood
    from ..sim import FORCE_PI_GAINS

    rig = data.rig
    models, variants = training.models, training.variants
    ffs = {
        "PI": None,
        "PI + benchmark NN": models["benchmark_nn"].spec,
        "PI + PGNN": models["pgnn"].spec,
        "PI + standalone NN": models["standalone_nn"].spec,
        "PI + physical model": models["physical_id"].spec,
        "PI + PGNN (rig physics)": variants["pgnn_rig_physics"].spec,
        "PI + PGNN (identified physics)": variants["pgnn_identified_physics"].spec,
    }
    # the studies of a quick run keep the headline controllers only (tests and CI)
    core = ("PI", "PI + benchmark NN", "PI + PGNN", "PI + standalone NN")
    study_ffs = {k: v for k, v in ffs.items() if k in core} if run.quick else ffs
    cl_dir = run.art / "closed_loop"
    cl_dir.mkdir(exist_ok=True)
    g = FORCE_PI_GAINS
    out: dict[str, Any] = {}
    lines = [
        "## Closed loop (Sec. 3.2): PI + feedforward on the virtual rig",
        "",
        f"Same PI gains for every variant (kp {g.kp:g} %/N, ki {g.ki:g} %/(N s), Ts {g.Ts * 1e3:g} ms). ISE = "
        "integral of (F_ref - F)^2 dt over the same window for every controller, in kN^2 s (the paper gives no "
        "unit; compare the ratios to the PI). The benchmark NN gets the measured speed through a first-order "
        f"low-pass of {DEFAULT_SPEED_FILTER * 1e3:g} ms (the sweep below shows the raw speed too).",
        "",
    ]
    for key, exp, pre in (
        ("constant_setpoint", ConstantForceSpeedSteps(), "fig19-21_"),
        ("varying_setpoint", RandomForceRamps(), "fig22-23_"),
    ):
        r = run_experiment(exp, ffs, rig)
        write_experiment(r, cl_dir, prefix=pre)
        plot_experiment(r, run.out, prefix=pre + exp.kind.value)
        d = r.to_dict()
        out[key] = {
            "section": exp.section,
            "ise": {_CL_NAMES[k]: v for k, v in r.ise.items()},
            "ise_ratio_to_pi": {_CL_NAMES[k]: v for k, v in d.get("ise_ratio_to_pi", {}).items()},
            "paper_ise": d.get("paper_ise"),
            "ise_unit": d["ise_unit"],
        }
        if isinstance(exp, ConstantForceSpeedSteps):
            levels = ise_by_level(r, exp)
            out[key]["ise_by_level"] = {s: {_CL_NAMES[k]: v for k, v in row.items()} for s, row in levels.items()}
            out[key]["ise_from_6_mm_s"] = {
                _CL_NAMES[name]: sum(row[name] for s, row in levels.items() if float(s) >= 6.0) for name in r.ise
            }
        nominal = run_experiment(exp, study_ffs, rig.nominal(), noise_seed=None)
        out[key]["ideal_rig_ise_ratio_to_pi"] = {
            _CL_NAMES[k]: v / nominal.ise["PI"] for k, v in nominal.ise.items()
        }  # the nominal plant: no spool lag, no noise, no other effect (the key's earlier name)
        paper = d.get("paper_ise") or {}
        lines += [
            f"### Experiment {exp.section} ({exp.title()})",
            "",
            "| controller | ISE ours [kN^2 s] | ratio to PI | nominal plant ratio | paper ISE | paper ratio |",
            "|---|---|---|---|---|---|",
        ]
        for name, v in r.ise.items():
            pv = paper.get(name)
            pr = f"{pv / paper['PI']:.3f}" if pv is not None and "PI" in paper else ""
            lines.append(
                f"| {name} | {v:.4g} | {v / r.ise['PI']:.3f} | "
                f"{out[key]['ideal_rig_ise_ratio_to_pi'].get(_CL_NAMES[name], float('nan')):.3f} | "
                f"{'' if pv is None else f'{pv:g}'} | {pr} |"
            )
        lines += ["", f"![force]({pre}{exp.kind.value}_force.png) ![speed]({pre}{exp.kind.value}_speed.png)", ""]
    if studies and not run.quick:
        noise_seeds, ramp_seeds = (5, 6, 7, 8, 9), (11, 12, 13, 14, 15)
        s1 = seed_study(ConstantForceSpeedSteps(), ffs, rig, seeds=noise_seeds, variation=SeedVariation.NOISE)
        s2 = seed_study(RandomForceRamps(), ffs, rig, seeds=ramp_seeds)
        for key, st, what in (("constant_setpoint", s1, "noise"), ("varying_setpoint", s2, "ramp")):
            d = st.to_dict()
            out[key][f"pooled_ratio_over_{what}_seeds"] = {_CL_NAMES[k]: v for k, v in st.pooled_ratio_to().items()}
            out[key][f"ratio_to_pi_per_{what}_seed"] = {_CL_NAMES[k]: v for k, v in d["ratio_to_pi"].items()}
        lines += [
            f"Repeated with other seeds (ratio to the PI per seed; 3.2.1 over sensor-noise seeds "
            f"{noise_seeds[0]}-{noise_seeds[-1]}, 3.2.2 over ramp seeds {ramp_seeds[0]}-{ramp_seeds[-1]}):",
            "",
            "| controller | 3.2.1 per noise seed | 3.2.2 per ramp seed |",
            "|---|---|---|",
        ]
        r1, r2 = s1.to_dict()["ratio_to_pi"], s2.to_dict()["ratio_to_pi"]
        for name in r1:
            lines.append(
                f"| {name} | {', '.join(f'{v:.3g}' for v in r1[name])} | {', '.join(f'{v:.3g}' for v in r2[name])} |"
            )
        lines += [
            "",
            "The PGNN with the paper's physics layer is not certified contracting (see the training "
            "section); where its ratio is far above 1, its recursion runs away from the rig's opening and "
            "the PI has to fight it.",
            "",
        ]
        sweep = {}
        pair = {"PI": None, "PI + benchmark NN": ffs["PI + benchmark NN"]}
        for tau in SPEED_FILTER_SWEEP:
            q1 = seed_study(
                ConstantForceSpeedSteps(), pair, rig, seeds=noise_seeds, variation=SeedVariation.NOISE, speed_filter=tau
            )
            q2 = seed_study(RandomForceRamps(), pair, rig, seeds=ramp_seeds, speed_filter=tau)
            sweep[f"{tau * 1e3:g}"] = {
                "constant_setpoint": q1.to_dict()["ratio_to_pi"]["PI + benchmark NN"],
                "varying_setpoint": q2.to_dict()["ratio_to_pi"]["PI + benchmark NN"],
            }
        out["benchmark_speed_filter_sweep"] = {
            "unit": "ms time constant -> ISE ratio to the PI per seed",
            "default_ms": DEFAULT_SPEED_FILTER * 1e3,
            "ratios": sweep,
        }
        lines += [
            "Benchmark NN: ISE ratio to the PI against the time constant of its speed low-pass "
            "(0 = raw measured speed; the same seeds as above):",
            "",
            "| speed filter [ms] | 3.2.1 per noise seed | 3.2.2 per ramp seed |",
            "|---|---|---|",
        ]
        for k, v in sweep.items():
            lines.append(
                f"| {k}{' (default)' if float(k) == DEFAULT_SPEED_FILTER * 1e3 else ''} | "
                f"{', '.join(f'{x:.3g}' for x in v['constant_setpoint'])} | "
                f"{', '.join(f'{x:.3g}' for x in v['varying_setpoint'])} |"
            )
        lines += [
            "",
            "Fed the raw speed, the benchmark NN's opening follows every sample of the speed "
            "measurement into the valve; on the rig's stick-slip at a few mm/s this excites the limit "
            "cycle. Filtered, it is better than the PI above about 5 mm/s in 3.2.1, and worse in the "
            "stick-slip of the first two speed levels, which dominates that experiment's ISE.",
            "",
        ]
    ood = ood_study(study_ffs, rig, speeds=(0.010, 0.040) if run.quick else OOD_SPEEDS)
    plot_ood(ood, run.out / "fig_ood_ise.png")
    od = ood.to_dict()
    out["generalization"] = [
        {
            "label": c["label"],
            "speed_mm_s": c["speed_mm_s"],
            "force_range_N": c["force_range_N"],
            "in_distribution": c["in_distribution"],
            "ise": {_CL_NAMES[k]: v for k, v in c["ise"].items()},
        }
        for c in od["conditions"]
    ]
    (run.out / "table_ood.md").write_text(ood.markdown() + "\n", encoding="utf-8")
    lines += [
        "### Out of distribution (beyond the paper)",
        "",
        od["training"] + ". ISE [kN^2 s] (ratio to PI):",
        "",
        ood.markdown(),
        "",
        "![OOD](fig_ood_ise.png)",
        "",
    ]
    n_mc = 4 if run.quick else 32
    mc = monte_carlo(study_ffs, rig, n=n_mc)
    plot_monte_carlo(mc, run.out / "fig_monte_carlo_ise.png")
    stats = mc.stats()
    out["robustness"] = {
        "n": n_mc,
        "perturbation": dataclasses.asdict(mc.perturbation)
        if dataclasses.is_dataclass(mc.perturbation)
        else str(mc.perturbation),
        "ise": {_CL_NAMES[k]: v for k, v in stats.items()},
    }
    lines += [
        "### Robustness: Monte Carlo over plant perturbations (beta, friction, leakage, valve gain)",
        "",
        "| controller | median ISE | 5 % | 95 % | failed |",
        "|---|---|---|---|---|",
    ]
    for k, v in stats.items():
        lines.append(f"| {k} | {v['median']:.3g} | {v['q05']:.3g} | {v['q95']:.3g} | {v['n_failed']} |")
    lines += ["", "![Monte Carlo](fig_monte_carlo_ise.png)", ""]
    return ClosedLoopStage(summary=out, report=tuple(lines))


# ----------------------------------------------------------------------------- export
@dataclasses.dataclass(frozen=True)
class ExportStage(StageResult):
    """The PGNN's PLC code in every target, replayed against the manifest's vectors."""


def export_stage(run: Run, training: TrainingStage) -> ExportStage:
    """Export the PGNN's model directory to C, ST, SCL, PLCopen XML (LREAL and REAL) and ONNX; replay."""
    from ..codegen import Format, Precision, export, replay

    model_dir = run.art / "models" / "pgnn"
    root = run.art / "export"
    root.mkdir(parents=True, exist_ok=True)
    errors: dict[str, float] = {}
    notes: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for prec, formats in ((Precision.LREAL, "all"), (Precision.REAL, (Format.ST, Format.SCL, Format.PLCOPEN))):
            out = root / f"pgnn_{prec.value}"
            export(model_dir, formats=formats, out_dir=out, precision=prec)
            for r in replay(out):
                if r.artefact == "st":
                    errors[f"st_{prec.value}"] = r.max_abs_err
                elif r.artefact.startswith("c:"):
                    errors["c_float" if r.artefact.endswith("_f32") else "c_double"] = r.max_abs_err
                elif r.artefact == "onnx":
                    errors["onnx"] = r.max_abs_err
                elif r.artefact in ("scl", "plcopen"):
                    errors[f"{r.artefact}_{prec.value}"] = r.max_abs_err
                if r.mismatches:
                    notes.append(
                        f"export {prec.value}: {r.artefact} has {r.mismatches} mismatching "
                        f"test vectors (max error {r.max_abs_err:.3g} %)"
                    )
    notes += [f"export: {w.message}" for w in caught]
    headline = ("c_double", "c_float", "st_lreal", "st_real", "onnx")
    summary = {
        "dir": "artefacts/export",
        "model": "artefacts/models/pgnn",
        "max_abs_error": {k: errors.get(k) for k in headline},
        "max_abs_error_other": {k: v for k, v in errors.items() if k not in headline},
        "unit": "% valve opening, against the manifest's test vectors",
    }
    lines = [
        "## PLC code generation",
        "",
        "The PGNN exported to C (double and float), IEC 61131-3 ST, Siemens SCL, PLCopen XML (LREAL and "
        "REAL) and ONNX, each replayed against the Python model's test vectors in the manifest:",
        "",
        "| artefact | max abs error [% opening] |",
        "|---|---|",
    ]
    lines += [f"| {k} | {v:.3g} |" for k, v in sorted(errors.items()) if v is not None]
    lines += [
        "",
        "Files: `artefacts/export/pgnn_lreal/`, `artefacts/export/pgnn_real/` (see each `manifest.json`; "
        "`artefacts/` is regenerated by the run and not committed).",
        "",
    ]
    return ExportStage(summary=summary, report=tuple(lines), warnings=tuple(notes))
