"""The stages of ``pgnn-fit reproduce``, each a function from typed inputs to a frozen, typed result.

Every stage takes the :class:`Run` (settings, parameter set, output directories) and the results of
the stages it needs, and returns a frozen value: what later stages use (the fit, the models, the
rig, ...), its block of ``summary.json`` and its section of ``REPORT.md``. Text takes its numbers from
the objects that own them (the PI gains from :data:`~pgnn_casadi.sim.FORCE_PI_GAINS`, the rig from
:meth:`~pgnn_casadi.sim.VirtualRig.describe`, the paper's numbers from the modules that hold them).
"""

from __future__ import annotations

import dataclasses
import math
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
    "PI + PGNN (paper physics)": "pgnn_paper_physics",
    "PI + PGNN (paper physics, consistent tau_ext)": "pgnn_paper_consistent_tau",
    "PI + PGNN (identified physics)": "pgnn_identified_physics",
    "PI + PGNN (one-step training)": "pgnn_one_step",
}

#: Seeds of the closed-loop studies (at least 10 draws each in a full run; 3 in a quick one).
NOISE_SEEDS, RAMP_SEEDS = tuple(range(5, 15)), tuple(range(11, 21))
QUICK_NOISE_SEEDS, QUICK_RAMP_SEEDS = (5, 6, 7), (11, 12, 13)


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
    # a quick run (tests, CI) caps the iterations (a fit that has not converged by then says so) and
    # skips the valve table check (its intervals are the noise part alone)
    quick = dataclasses.replace(job.options, max_iter=25, table_check=False)
    result = identify(job, options=quick if run.quick else None)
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
        "prefit": dict(result.prefit.values) if result.prefit is not None else {},
        "balance_checks": {c.balance.value: c.to_json() for c in result.balance_checks},
    }
    pre = summary["prefit"]
    lines = [
        "## Identification (Sec. 2.1.1): friction and leakage from the virtual-rig campaign",
        "",
        f"Campaign: valve steps from rest of several amplitudes (F_ext = 0) and a blocked-piston test on one "
        f"cylinder of the {rig.describe()}; fit of {', '.join(result.names)} by Gauss-Newton / "
        f"Levenberg-Marquardt with exact CasADi Jacobians ({result.iterations} iterations, "
        f"{'converged' if result.converged else 'NOT converged'}, {result.seconds:.1f} s).",
        "",
        "| parameter | rig (Table 2) | estimate | 95 % CI | rel. error | truth in CI | pre-fit (rel. error) |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in result.names:
        lo, hi = result.ci95[n]
        t = true.get(n, float("nan"))
        p = f"{pre[n]:.4g} ({100 * (pre[n] - t) / t:+.2f} %)" if n in pre else "-"
        lines.append(
            f"| {n} | {t:.4g} | {result.estimates[n]:.4g} | [{lo:.4g}, {hi:.4g}] | "
            f"{100 * (result.estimates[n] - t) / t:+.2f} % | "
            f"{'yes' if lo <= t <= hi else 'NO'} | {p} |"
        )
    checks = [
        f"{c.balance.value} {c.ratio:.3g}x" + (" (contradicts)" if c.contradicts else "") for c in result.balance_checks
    ]
    if checks:
        lines += [
            "",
            "Balance checks (the fitted values' RMS residual on the pre-fit's force balance and closed-valve "
            f"drift, relative to the pre-fit's; above 2 the fit contradicts the logs): {', '.join(checks)}.",
        ]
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


#: Table 6's models and the variants beside them: key -> label in the report.
_MODEL_LABELS = {
    "physical_id": "Physical model (ID)",
    "standalone_nn": "Standalone NN",
    "pgnn": "PGNN (rig physics, the default)",
}
_VARIANT_LABELS = {
    "pgnn_paper_physics": "PGNN, the paper's physics layer (Eq. 35, tau_ext 2 ms)",
    "pgnn_paper_consistent_tau": "PGNN, the paper's physics layer with the Table-3-consistent tau_ext",
    "pgnn_identified_physics": "PGNN, identified (LS) physics layer",
    "pgnn_one_step": "PGNN, rig physics, the paper's training (one-step loss, last epoch)",
    "pgnn_yield_offset_physics": "PGNN, the paper's layer with Eq. 25's yield offset",
    "pgnn_eq44": "PGNN, rig physics trainable (Eq. 44)",
}


def _model_row(m: TrainedModel) -> dict[str, Any]:
    """The Table 6 figures of one recurrent model."""
    mt = m.metrics
    cert = mt.get("certificate", {})
    return {
        "val_mse": float(mt["val_mse"]),
        "free_run_mse": float(mt["free_run_mse"]),
        "skill_one_step": float(mt["skill_one_step"]),
        "skill_free_run": float(mt["skill_free_run"]),
        "certified_bound": float(cert.get("bound", math.nan)),
        "sampled_max": float(cert.get("sampled_max", math.nan)),
        "certified": bool(cert.get("bound", math.inf) < 1.0),
    }


def training_stage(run: Run, reduction: ReductionStage, data: DataStage) -> TrainingStage:
    """Train the LS physical model, the standalone NN, the PGNN, the benchmark NN and the PGNN variants.

    The recurrent models are trained on free runs, selected by the free run on the validation rows
    and certified contracting (the defaults of :class:`~pgnn_casadi.learn.TrainingSettings`); the
    PGNN's physics layer is the rig's imposed-speed reduction. The variants show the paper's physics
    layer (both readings of tau_ext), the identified one and the paper's one-step training.
    """
    from ..learn import (
        PAPER_TABLE6_MSE,
        STANDALONE_SETTINGS,
        Eq44Regularizer,
        LMSettings,
        Objective,
        PhysicsSource,
        Selection,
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
    epochs = 15 if run.quick else 70  # the paper's 70; a quick run (tests, CI) checks the chain, not the figures
    base = TrainingSettings(epochs=epochs, seed=run.seed)
    speed = data.protocol.speed
    layers = {
        "pgnn": physics_layer(PhysicsSource.RIG, run.params, Ts=Ts, scheme=inv.scheme, speed=speed),
        "pgnn_paper_physics": physics_layer(PhysicsSource.PAPER, run.params, Ts=Ts, scheme=inv.scheme),
        "pgnn_paper_consistent_tau": physics_layer(
            PhysicsSource.PAPER_CONSISTENT_TAU, run.params, Ts=Ts, scheme=inv.scheme
        ),
    }
    if not run.quick:  # a quick run (tests, CI) keeps the variants its checks and the report's tables need
        layers["pgnn_identified_physics"] = physics_layer(PhysicsSource.IDENTIFIED, run.params, Ts=Ts, data=rows)
        layers["pgnn_yield_offset_physics"] = physics_layer(
            PhysicsSource.DERIVED_YIELD_OFFSET, run.params, Ts=Ts, scheme=inv.scheme
        )
    models: dict[str, TrainedModel] = {}
    variants: dict[str, TrainedModel] = {}
    records = {name: layer.record() for name, layer in layers.items()}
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
        for name in layers:
            if name != "pgnn":
                variants[name] = train_pgnn(rows, layers[name].theta_phy, Ts=Ts, settings=base)
        paper_training = dataclasses.replace(base, objective=Objective.ONE_STEP, selection=Selection.LAST)
        variants["pgnn_one_step"] = train_pgnn(rows, layers["pgnn"].theta_phy, Ts=Ts, settings=paper_training)
        records["pgnn_one_step"] = layers["pgnn"].record()
        if not run.quick:
            variants["pgnn_eq44"] = train_pgnn(
                rows,
                layers["pgnn"].theta_phy,
                Ts=Ts,
                settings=dataclasses.replace(base, regularizer=Eq44Regularizer(lambda_phy=1e-2)),
            )
            records["pgnn_eq44"] = layers["pgnn"].record(trainable=True)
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
    from ..learn import free_run

    preds = {k: free_run(models[k].spec, rows, val) for k in ("physical_id", "standalone_nn", "pgnn")}
    plot_model_comparison(rows.time[val], rows.target[val], preds, run.out / "fig18_model_comparison.png")
    table = {k: _model_row(models[k]) for k in _MODEL_LABELS}
    vtable = {k: _model_row(v) for k, v in variants.items()}
    persistence = float(models["pgnn"].metrics["persistence_mse"])
    hold = float(models["pgnn"].metrics["hold_mse"])
    contraction = {k: models[k].metrics["contraction"] for k in _MODEL_LABELS}
    bm = models["benchmark_nn"].metrics
    val_mse = {k: table[k]["val_mse"] for k in _MODEL_LABELS}
    free = {k: table[k]["free_run_mse"] for k in _MODEL_LABELS}
    ordering = bool(val_mse["pgnn"] <= val_mse["standalone_nn"] and val_mse["pgnn"] <= val_mse["physical_id"])
    free_ordering = bool(free["pgnn"] <= free["standalone_nn"] and free["pgnn"] <= free["physical_id"])
    tau_readings = {}
    for key in ("pgnn_paper_physics", "pgnn_paper_consistent_tau"):
        layer = layers[key]
        m = variants[key]
        tau_readings[key] = {
            "tau_ext_s": layer.tau_ext_s,
            "layer_slope_pct_per_bar": layer.steady_slope_pct_per_bar,
            "layer_free_run_mse": float(m.metrics["physics_layer"]["free_run_mse"]),
            "pgnn_free_run_mse": float(m.metrics["free_run_mse"]),
        }
    trained = {**models, **variants}
    physics = {k: {**records[k], **m.metrics["physics_layer"]} for k, m in trained.items() if k in records}
    physics["pgnn"]["layer_slope_pct_per_bar"] = layers["pgnn"].steady_slope_pct_per_bar
    summary = {
        "val_mse": val_mse,
        "free_run_mse": free,
        "skill_one_step": {k: table[k]["skill_one_step"] for k in _MODEL_LABELS},
        "skill_free_run": {k: table[k]["skill_free_run"] for k in _MODEL_LABELS},
        "persistence_mse": persistence,
        "hold_mse": hold,
        "mse_unit": "%^2 (u in %) on the validation rows (the last 30 %): one-step (val_mse, the logged u[k-1] "
        "fed in) and free run (free_run_mse, each model fed its own u[k-1] from the first row's logged value)",
        "certificate": {k: models[k].metrics["certificate"] for k in _MODEL_LABELS},
        "contraction": contraction,
        "physics_layers": physics,
        "tau_ext_readings": tau_readings,
        "benchmark_nn": {
            k: bm[k]
            for k in ("train_mse", "val_mse", "test_mse", "epochs", "best_epoch", "stop_reason", "adam")
            if k in bm
        },
        "variants": {
            k: {**vtable[k], "contraction": v.metrics["contraction"], "physics_layer": v.metrics["physics_layer"]}
            for k, v in variants.items()
        },
        "ordering_holds": ordering,
        "free_run_ordering_holds": free_ordering,
    }
    lines = [
        "## Training (Table 6)",
        "",
        "Every recurrent model on the same validation rows (the last 30 % of the data set). One step: each row "
        "gets the logged u[k-1] (Table 6's metric; persistence u[k] = u[k-1] already scores well on it). Free "
        "run: each model is fed its own u[k-1], as the feedforward runs in the loop; skill = 1 - MSE / MSE of "
        "the naive forecast (persistence for one step, the first opening held for the free run). The bound is "
        "the certified sup |du[k]/du[k-1]| over the model's admissible input box (below 1: the recursion is a "
        "contraction).",
        "",
        "| model | one-step MSE [%^2] | paper [%^2] | free-run MSE [%^2] | skill one step | skill free run "
        "| certified bound | sampled max |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def row(label: str, r: dict[str, Any], paper: str = "") -> str:
        return (
            f"| {label} | {r['val_mse']:.3e} | {paper} | {r['free_run_mse']:.3e} | {r['skill_one_step']:.3g} | "
            f"{r['skill_free_run']:.3g} | {r['certified_bound']:.3f} | {r['sampled_max']:.3f} |"
        )

    for k, label in _MODEL_LABELS.items():
        lines.append(row(label, table[k], f"{PAPER_TABLE6_MSE[k]:.2e}"))
    for k in variants:
        lines.append(row(_VARIANT_LABELS.get(k, k) + " (variant)", vtable[k]))
    lines.append(
        f"| persistence u[k] = u[k-1] / first opening held (references) | {persistence:.3e} | | {hold:.3e} "
        "| 0 | 0 | | |"
    )
    pp, pc = tau_readings["pgnn_paper_physics"], tau_readings["pgnn_paper_consistent_tau"]
    lines += [
        "",
        "Table 6's ordering by one-step MSE (PGNN best) "
        + ("holds" if ordering else "does NOT hold")
        + "; by free-run MSE, the metric of the feedforward, it "
        + ("holds." if free_ordering else "does NOT hold."),
        "",
        "The physics layer. The default PGNN uses the rig's own first-order reduction (cylinder 2 imposes the "
        f"speed, {speed * 1e3:g} mm/s; steady sensitivity {layers['pgnn'].steady_slope_pct_per_bar:.3g} %/bar). "
        "The paper's Eq. 35 layer describes the cylinder pushing the material; the paper gives tau_ext only for "
        "Fig. 4's material, and the two readings differ:",
        "",
        "| reading | tau_ext | layer's steady slope [%/bar] | layer alone, free-run MSE [%^2] | PGNN free-run "
        "MSE [%^2] |",
        "|---|---|---|---|---|",
        f"| Fig. 4's material (the parameter set) | {pp['tau_ext_s'] * 1e3:.3g} ms | "
        f"{pp['layer_slope_pct_per_bar']:.3g} | {pp['layer_free_run_mse']:.3g} | {pp['pgnn_free_run_mse']:.3g} |",
        f"| Table 3's operating point an equilibrium of Eq. 35 | {pc['tau_ext_s'] * 1e3:.3g} ms | "
        f"{pc['layer_slope_pct_per_bar']:.3g} | {pc['layer_free_run_mse']:.3g} | {pc['pgnn_free_run_mse']:.3g} |",
        f"| (the rig's layer, for comparison) | | {layers['pgnn'].steady_slope_pct_per_bar:.3g} | "
        f"{physics['pgnn']['free_run_mse']:.3g} | {free['pgnn']:.3g} |",
        "",
        f"A constant opening (the training mean) scores {physics['pgnn']['constant_mse']:.3g} %^2 on these rows; "
        "a layer worse than that is flagged when it is trained on (PhysicsLayerWarning).",
        "",
        f"Benchmark NN (LM, Table 5 schedule with trainlm early stopping): train {bm['train_mse']:.3e}, "
        f"validation {bm['val_mse']:.3e}, test {bm['test_mse']:.3e} %^2 after {bm['epochs']} epochs "
        f"(best {bm['best_epoch']}; {bm['stop_reason']}). Adam on the same net: "
        f"{bm.get('adam', {}).get('epochs_to_reach_lm_val_loss')} epochs to reach LM's best validation loss.",
        "",
        "![Fig. 11](fig11_benchmark_training.png)",
        "![Fig. 16](fig16_loss_curves.png)",
        "![Fig. 17](fig17_pgnn_decomposition.png)",
        "![Fig. 18 (free run)](fig18_model_comparison.png)",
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

    Each experiment runs once for its figures (Figs. 19-23), then over many draws: 3.2.1 over ten
    sensor-noise seeds, 3.2.2 over ten ramp seeds (``NOISE_SEEDS``, ``RAMP_SEEDS``; three each in a
    quick run), the OOD conditions over the same ramp seeds (one in a quick run), the Monte Carlo
    over 32 perturbed plants (4); the report gives the median and the 5-95 % range of each
    controller's ratio to the PI.
    ``studies``: also the benchmark NN's speed-filter sweep (full runs only).
    """
    from ..closed_loop import (
        DEFAULT_SPEED_FILTER,
        OOD_SPEEDS,
        ConstantForceSpeedSteps,
        RandomForceRamps,
        SeedVariation,
        feedforward_floor,
        ise_by_level,
        monte_carlo,
        ood_study,
        ratio_summary,
        run_experiment,
        seed_study,
        write_experiment,
    )
    from ..plots import plot_experiment, plot_monte_carlo, plot_ood, plot_ratio_summary
    from ..sim import FORCE_PI_GAINS

    rig = data.rig
    models, variants = training.models, training.variants
    ffs = {
        "PI": None,
        "PI + benchmark NN": models["benchmark_nn"].spec,
        "PI + PGNN": models["pgnn"].spec,
        "PI + standalone NN": models["standalone_nn"].spec,
        "PI + physical model": models["physical_id"].spec,
        "PI + PGNN (paper physics)": variants["pgnn_paper_physics"].spec,
        "PI + PGNN (paper physics, consistent tau_ext)": variants["pgnn_paper_consistent_tau"].spec,
        "PI + PGNN (identified physics)": (
            variants["pgnn_identified_physics"].spec if "pgnn_identified_physics" in variants else None
        ),
        "PI + PGNN (one-step training)": variants["pgnn_one_step"].spec,
    }
    ffs = {k: v for k, v in ffs.items() if k == "PI" or v is not None}  # a quick run trains fewer variants
    # the studies of a quick run keep the headline controllers only (tests and CI)
    core = ("PI", "PI + benchmark NN", "PI + PGNN", "PI + standalone NN", "PI + physical model")
    study_ffs = {k: v for k, v in ffs.items() if k in core} if run.quick else ffs
    noise_seeds, ramp_seeds = (QUICK_NOISE_SEEDS, QUICK_RAMP_SEEDS) if run.quick else (NOISE_SEEDS, RAMP_SEEDS)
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
        f"low-pass of {DEFAULT_SPEED_FILTER * 1e3:g} ms (the sweep below shows the raw speed too). Each "
        f"experiment is shown for one draw (the figures) and then over {len(noise_seeds)} sensor-noise seeds "
        f"(3.2.1) and {len(ramp_seeds)} ramp draws (3.2.2): the median and the 5-95 % range of each "
        "controller's ratio to the PI of the same draw.",
        "",
    ]
    summaries: dict[str, dict[str, dict[str, float]]] = {}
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
            st = seed_study(exp, study_ffs, rig, seeds=noise_seeds, variation=SeedVariation.NOISE)
            what = "noise"
        else:
            st = seed_study(exp, study_ffs, rig, seeds=ramp_seeds)
            what = "ramp"
        sd = st.to_dict()
        summary = {_CL_NAMES[k]: v for k, v in st.ratio_summary().items()}
        summaries[f"{exp.section} ({len(st.seeds)} {what} seeds)"] = st.ratio_summary()
        out[key]["ratio_to_pi_summary"] = summary
        out[key]["seeds"] = {"variation": what, "seeds": list(st.seeds)}
        out[key][f"pooled_ratio_over_{what}_seeds"] = {_CL_NAMES[k]: v for k, v in st.pooled_ratio_to().items()}
        out[key][f"ratio_to_pi_per_{what}_seed"] = {_CL_NAMES[k]: v for k, v in sd["ratio_to_pi"].items()}
        nominal = run_experiment(exp, study_ffs, rig.nominal(), noise_seed=None)
        out[key]["ideal_rig_ise_ratio_to_pi"] = {
            _CL_NAMES[k]: v / nominal.ise["PI"] for k, v in nominal.ise.items()
        }  # the nominal plant: no spool lag, no noise, no other effect (the key's earlier name)
        paper = d.get("paper_ise") or {}
        lines += [
            f"### Experiment {exp.section} ({exp.title()})",
            "",
            f"| controller | ISE, one draw [kN^2 s] | ratio to PI, one draw | ratio to PI over {len(st.seeds)} {what} "
            "seeds: median [5 %, 95 %], max | nominal plant ratio | paper ISE | paper ratio |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, v in r.ise.items():
            pv = paper.get(name)
            pr = f"{pv / paper['PI']:.3f}" if pv is not None and "PI" in paper else ""
            q = summary.get(_CL_NAMES[name])
            qs = f"{q['median']:.3f} [{q['p05']:.3f}, {q['p95']:.3f}], {q['max']:.3f}" if q else "(full run only)"
            lines.append(
                f"| {name} | {v:.4g} | {v / r.ise['PI']:.3f} | {qs} | "
                f"{out[key]['ideal_rig_ise_ratio_to_pi'].get(_CL_NAMES[name], float('nan')):.3f} | "
                f"{'' if pv is None else f'{pv:g}'} | {pr} |"
            )
        lines += ["", f"![force]({pre}{exp.kind.value}_force.png) ![speed]({pre}{exp.kind.value}_speed.png)", ""]
    plot_ratio_summary(
        summaries,
        run.out / "fig_closed_loop_ratio_over_seeds.png",
        title="ISE ratio to the PI over the draws: median, whiskers 5-95 %",
    )
    lines += [
        "Over the draws (bars: median ratio to the PI, whiskers: 5-95 %):",
        "",
        "![ratio over seeds](fig_closed_loop_ratio_over_seeds.png)",
        "",
        "Every recurrent model here is certified contracting over its input box (see the training section). "
        "The PGNN with the paper's physics layer is stable but predicts openings the rig does not need (its "
        "layer alone is worse than a constant opening): its correction cannot undo the layer along references "
        "it was not trained on.",
        "",
    ]
    if studies and not run.quick:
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
            "Benchmark NN: median ISE ratio to the PI [5 %, 95 %] against the time constant of its speed "
            "low-pass (0 = raw measured speed; the same seeds as above):",
            "",
            "| speed filter [ms] | 3.2.1 over noise seeds | 3.2.2 over ramp seeds |",
            "|---|---|---|",
        ]

        def q(v: list[float]) -> str:
            a = np.asarray(v, dtype=float)
            return f"{np.median(a):.3g} [{np.quantile(a, 0.05):.3g}, {np.quantile(a, 0.95):.3g}]"

        for k, v in sweep.items():
            lines.append(
                f"| {k}{' (default)' if float(k) == DEFAULT_SPEED_FILTER * 1e3 else ''} | "
                f"{q(v['constant_setpoint'])} | {q(v['varying_setpoint'])} |"
            )
        lines += [
            "",
            "Fed the raw speed, the benchmark NN's opening follows every sample of the speed "
            "measurement into the valve; on the rig's stick-slip at a few mm/s this excites the limit "
            "cycle.",
            "",
        ]
    if not run.quick:  # what any feedforward could reach on these draws (iterative learning control)
        floors = [feedforward_floor(RandomForceRamps(seed=sd), rig) for sd in ramp_seeds]
        ratios = np.array([f.ratio_to_pi for f in floors])
        q05, q50, q95 = np.quantile(ratios, [0.05, 0.5, 0.95])
        floor = {"median": float(q50), "p05": float(q05), "p95": float(q95), "max": float(ratios.max())}
        out["varying_setpoint"]["feedforward_floor"] = {
            "method": "iterative learning control of a time-indexed u_ff per draw (closed_loop.feedforward_floor): "
            "25 iterations learned on sensor-noise seed 7, scored on the experiments' noise",
            "ratio_to_pi_per_ramp_seed": ratios.tolist(),
            "ratio_to_pi_summary": floor,
        }
        pg = out["varying_setpoint"]["ratio_to_pi_summary"]["pgnn"]
        lines += [
            "How much room is left: the best time-indexed feedforward that iterative learning control finds for "
            "each of the same ramp draws (learned on another noise realisation, knowing the whole future reference) "
            f"gives a ratio to the PI of {floor['median']:.3f} [{floor['p05']:.3f}, {floor['p95']:.3f}] (median "
            f"[5 %, 95 %]), max {floor['max']:.3f}; the default PGNN gives {pg['median']:.3f} [{pg['p05']:.3f}, "
            f"{pg['p95']:.3f}], max {pg['max']:.3f}.",
            "",
        ]
    ood = ood_study(
        study_ffs,
        rig,
        speeds=(0.010, 0.040) if run.quick else OOD_SPEEDS,
        seeds=ramp_seeds[:1] if run.quick else ramp_seeds,
    )
    plot_ood(ood, run.out / "fig_ood_ise.png")
    od = ood.to_dict()
    out["generalization"] = [
        {
            "label": c["label"],
            "speed_mm_s": c["speed_mm_s"],
            "force_range_N": c["force_range_N"],
            "in_distribution": c["in_distribution"],
            "ise": {_CL_NAMES[k]: v for k, v in c["ise"].items()},
            "ise_p95": {_CL_NAMES[k]: v for k, v in c["ise_p95"].items()},
            "ratio_to_pi_summary": {_CL_NAMES[k]: v for k, v in c["ratio_to_pi_summary"].items()},
        }
        for c in od["conditions"]
    ]
    (run.out / "table_ood.md").write_text(ood.markdown() + "\n", encoding="utf-8")
    pg, nn = "PI + PGNN", "PI + standalone NN"
    fails = [c["label"] for c in od["conditions"] if not c["in_distribution"] and c["ise"][pg] > c["ise"][nn]]
    lines += [
        "### Out of distribution (beyond the paper)",
        "",
        od["training"] + f". Median ISE [kN^2 s] over {len(ood.seeds)} ramp draws (median ratio to the PI):",
        "",
        ood.markdown(),
        "",
        "The PGNN's median ISE is "
        + (
            "at most the standalone NN's in every condition."
            if not fails
            else f"above the standalone NN's in: {', '.join(fails)}."
        ),
        "",
        "![OOD](fig_ood_ise.png)",
        "",
    ]
    n_mc = 4 if run.quick else 32
    mc = monte_carlo(study_ffs, rig, n=n_mc)
    plot_monte_carlo(mc, run.out / "fig_monte_carlo_ise.png")
    stats = mc.stats()
    mc_ratio = ratio_summary(mc.ise, mc.controllers, "PI")
    out["robustness"] = {
        "n": n_mc,
        "perturbation": dataclasses.asdict(mc.perturbation)
        if dataclasses.is_dataclass(mc.perturbation)
        else str(mc.perturbation),
        "ise": {_CL_NAMES[k]: v for k, v in stats.items()},
        "ratio_to_pi_summary": {_CL_NAMES[k]: v for k, v in mc_ratio.items()},
    }
    lines += [
        "### Robustness: Monte Carlo over plant perturbations (beta, friction, leakage, valve gain)",
        "",
        f"{n_mc} perturbed plants, the same for every controller:",
        "",
        "| controller | median ISE | 5 % | 95 % | failed | ratio to PI: median [5 %, 95 %] |",
        "|---|---|---|---|---|---|",
    ]
    for k, v in stats.items():
        rq = mc_ratio[k]
        lines.append(
            f"| {k} | {v['median']:.3g} | {v['q05']:.3g} | {v['q95']:.3g} | {v['n_failed']} | "
            f"{rq['median']:.3g} [{rq['p05']:.3g}, {rq['p95']:.3g}] |"
        )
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
    import json

    manifest = json.loads((root / f"pgnn_{Precision.LREAL.value}" / "manifest.json").read_text(encoding="utf-8"))
    cert = manifest.get("certificate")
    summary["certificate"] = cert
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
    if cert:
        lines += [
            "",
            f"The exported PGNN is certified contracting: bound {cert.get('bound', float('nan')):.3f} over its box "
            f"(sampled maximum {cert.get('sampled_max', float('nan')):.3f}; {cert.get('method', '')}), recorded "
            "in the manifest; export refuses a model whose bound is 1 or more without --allow-uncertified.",
        ]
    lines += [
        "",
        "Files: `artefacts/export/pgnn_lreal/`, `artefacts/export/pgnn_real/` (see each `manifest.json`; "
        "`artefacts/` is regenerated by the run and not committed).",
        "",
    ]
    return ExportStage(summary=summary, report=tuple(lines), warnings=tuple(notes))
