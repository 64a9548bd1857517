"""The main job: reproduce the paper end to end on the virtual rig (``pgnn-fit reproduce``).

Stages run in the order of the data flow; each takes the results of the earlier ones and adds its
own figures, tables and a block of ``summary.json``. The output directory is built aside and
published whole (:class:`~pgnn_casadi.files.OutputDir`), so a failed or killed run never leaves a
half-written ``results/`` behind (and an existing one is only replaced with ``--force``).

Examples
--------
>>> [s.name for s in STAGES][:1]
['model']
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..files import OutputDir
from ..plant import ParameterSet, paper_parameters

__all__ = ["ReproduceSettings", "Stage", "STAGES", "SPEED_FILTER_SWEEP", "reproduce"]

#: Time constants (s) of the benchmark NN's speed low-pass compared in the closed-loop report.
SPEED_FILTER_SWEEP: tuple[float, ...] = (0.0, 0.004, 0.010, 0.020, 0.050)


@dataclasses.dataclass(frozen=True)
class ReproduceSettings:
    """Settings of a reproduction run.

    Attributes
    ----------
    quick
        Same stages with smaller settings (for tests and CI): shorter experiments, fewer epochs.
    seed
        Seed of every random choice (noise, ramps, weight initialisation).
    """

    quick: bool = False
    seed: int = 2025


@dataclasses.dataclass
class Context:
    """What the stages share while the run is in progress (internal, not a result value)."""

    out: Path
    settings: ReproduceSettings
    params: ParameterSet
    summary: dict[str, Any]
    values: dict[str, Any]
    report: list[str]
    report_warnings: list[str] = dataclasses.field(default_factory=list)

    @property
    def art(self) -> Path:
        """Bulky outputs (data CSVs, model directories, generated code, closed-loop logs)."""
        path = self.out / "artefacts"
        path.mkdir(exist_ok=True)
        return path


@dataclasses.dataclass(frozen=True)
class Stage:
    """One step of the pipeline."""

    name: str
    title: str
    run: Callable[[Context], None]


def _stage_model(ctx: Context) -> None:
    from ..plots import plot_process_force_tracking, plot_step_responses
    from ..sim import free_step_responses, process_force_tracking

    steps = free_step_responses(ctx.params, duration=0.5 if ctx.settings.quick else 1.0)
    plot_step_responses(steps, ctx.out / "fig02_free_step_responses.png")
    fig4 = process_force_tracking(ctx.params)
    plot_process_force_tracking(fig4, ctx.out / "fig04_force_tracking_material.png")
    ctx.values["free_steps"] = steps
    ctx.summary["model"] = {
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
    ctx.report.extend(lines)


def _stage_identification(ctx: Context) -> None:
    import shutil as _sh

    from ..identify import identify, load_job, make_identification_campaign, write_outputs
    from ..plots.identify import plot_fit

    quick = ctx.settings.quick
    job_path = make_identification_campaign(ctx.art / "identification_campaign", seed=ctx.settings.seed, quick=quick)
    job = load_job(job_path)
    result = identify(job)
    fit_dir = write_outputs(result, ctx.art / "identification_fit", job=job, figures=plot_fit)
    figs = []
    for png in sorted(fit_dir.glob("*.png")):
        target = ctx.out / f"fig02_identification_{png.name}"
        _sh.copy(png, target)
        figs.append(target.name)
    true = {n: getattr(ctx.params, n) for n in result.names if hasattr(ctx.params, n)}
    rel = {n: (result.estimates[n] - true[n]) / true[n] if true.get(n) else None for n in true}
    ctx.values["identification"] = result
    ctx.summary["identification"] = {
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
        f"Campaign: valve steps from rest of several amplitudes (F_ext = 0) and a blocked-piston test on a "
        f"rig with spool lag and sensor noise; fit of {', '.join(result.names)} by Gauss-Newton / "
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
    ctx.report.extend(lines)


def _stage_reduce(ctx: Context) -> None:
    from ..plots.reduce import fig5_analogue
    from ..reduce import DiscreteInverse, InverseScheme, ReducedModel

    fig5 = fig5_analogue(ctx.params, ctx.out)
    rm = ReducedModel.from_parameters(ctx.params)
    inv = DiscreteInverse.from_reduced(rm, Ts=0.004, scheme=InverseScheme.CONSISTENT)
    inv_paper = DiscreteInverse.from_reduced(rm, Ts=0.004, scheme=InverseScheme.PAPER)
    ctx.values["reduced_model"] = rm
    ctx.values["inverse"] = inv
    e = fig5.force_error_pct
    from ..plant import BAR, LPM
    from ..reduce import OperatingPoint

    vop = OperatingPoint.from_params(ctx.params, from_valve=True)
    ctx.summary["reduced_model"] = {
        "force_error_percent": {"small": e[0], "nominal": e[1], "large": e[2]},
        "valve_operating_point": {
            "QL_hat_lpm": vop.QL_hat / LPM,
            "C_q_lpm_per_pct": vop.C_q / LPM,
            "C_qp_lpm_per_bar": vop.C_qp / LPM * BAR,
        },
        "openings_pct": list(fig5.openings),
        "force_error_percent_by_case": {k: list(v) for k, v in fig5.errors.items()},
        "coefficients": rm.coefficients(),
    }
    ctx.summary["inverse"] = {
        "scheme": inv.scheme.value,
        "Ts": inv.Ts,
        "theta_phy": inv.theta_phy.tolist(),
        "u_pole": inv.u_pole,
        "steady_state_gain_Pa_per_pct": inv.steady_state_gain,
        "paper_scheme_steady_state_gain_Pa_per_pct": inv_paper.steady_state_gain,
        "continuous_gain_Pa_per_pct": rm.B0 / rm.A0,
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
        "exact. With the paper's F_yield = 4000 N, Eq. 25 as printed drops an integration constant "
        "and the reduced model misses the force by "
        + ", ".join(f"{v:.0f} %" for v in fig5.errors["paper_material"])
        + "; keeping it gives "
        + ", ".join(f"{v:.1f} %" for v in fig5.errors["paper_material_yield_offset"])
        + ".",
        "",
        f"theta_phy (consistent scheme, Ts = 4 ms): {', '.join(f'{v:.6g}' for v in inv.theta_phy)}; "
        f"u_pole = -B'1/B'0 = {inv.u_pole:.4f}. Steady-state gain {inv.steady_state_gain:.6g} Pa/% "
        f"(Eq. 35: {rm.B0 / rm.A0:.6g}); the paper's printed Eq. 47 gives "
        f"{inv_paper.steady_state_gain:.6g} (half).",
        "",
        f"![Fig. 5 analogue]({fig5.path.name})",
        "",
    ]
    ctx.report.extend(lines)


def _stage_datasets(ctx: Context) -> None:
    from ..learn import BenchmarkProtocol, PgnnProtocol, benchmark_dataset, paper_table4, pgnn_dataset
    from ..plots.learn import plot_benchmark_vs_table4, plot_pgnn_dataset
    from ..sim import SimulationSettings, VirtualRig

    quick = ctx.settings.quick
    rig = VirtualRig(ctx.params)
    settings = SimulationSettings(jit=True)
    proto = PgnnProtocol(strokes=2 if quick else 3, seed=ctx.settings.seed)
    tr = pgnn_dataset(rig, proto, settings=settings)
    ctx.values["pgnn_protocol"] = proto
    tr.write(ctx.art / "data_pgnn.csv")
    plot_pgnn_dataset(tr, ctx.params.A_A, ctx.params.A_B, ctx.out)
    bproto = BenchmarkProtocol()
    if quick:
        bproto = BenchmarkProtocol(
            speeds=(0.01, 0.02, 0.03, 0.04, 0.05), forces=(1000.0, 2000.0, 3000.0, 4000.0, 5000.0, 6000.0), settle=1.2
        )
    table = benchmark_dataset(rig, bproto, settings=settings, seed=ctx.settings.seed)
    table.write(ctx.art / "data_benchmark.csv")
    t4 = paper_table4()
    plot_benchmark_vs_table4(table, t4, ctx.out / "fig_benchmark_vs_table4.png")
    ctx.values.update(pgnn_data=tr, benchmark_table=table, rig=rig)
    # compare with Table 4 where both exist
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
    force_err = np.mean(np.abs(pl * ctx.params.A_bar - tr["F_N"]) / np.abs(tr["F_N"])) * 100
    ctx.summary["datasets"] = {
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
    lines = [
        "## Training data (virtual rig: 40 Hz spool lag, 0.1 bar pressure noise)",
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
            "cannot push 7 kN at 55 bar (p_S A_A = 6.9 kN), and our valve's flow depends on the "
            "pressure drop as sqrt(dp) where Table 4's openings barely depend on force: the paper's "
            "rig is not ours.",
        ]
    lines += ["", "![benchmark vs Table 4](fig_benchmark_vs_table4.png)", ""]
    ctx.report.extend(lines)


def _stage_training(ctx: Context) -> None:
    import warnings

    from ..learn import (
        STANDALONE_SETTINGS,
        ContractionGuard,
        Eq44Regularizer,
        LMSettings,
        TrainingSettings,
        benchmark_data,
        fit_physical_model,
        plant_record,
        recurrent_data,
        save_model,
        train_benchmark_nn,
        train_pgnn,
        train_standalone_nn,
    )
    from ..plots.learn import plot_decomposition, plot_lm_vs_adam, plot_loss_curves, plot_model_comparison

    quick = ctx.settings.quick
    inv = ctx.values["inverse"]
    data = recurrent_data(ctx.values["pgnn_data"], ctx.params, Ts=inv.Ts)
    epochs = 70  # the paper's; with fewer the PGNN's correction cannot undo its physics layer yet
    seed = ctx.settings.seed
    base = TrainingSettings(epochs=epochs, seed=seed)
    models: dict[str, object] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        models["physical_id"] = fit_physical_model(data, Ts=inv.Ts)
        models["standalone_nn"] = train_standalone_nn(
            data, Ts=inv.Ts, settings=TrainingSettings(hidden=STANDALONE_SETTINGS.hidden, epochs=epochs, seed=seed)
        )
        models["pgnn"] = train_pgnn(data, inv.theta_phy, Ts=inv.Ts, settings=base)
        models["benchmark_nn"] = train_benchmark_nn(
            benchmark_data(ctx.values["benchmark_table"], seed=seed),
            settings=LMSettings(epochs=60 if quick else 500, seed=seed),
            adam_epochs=200 if quick else 2000,
        )
        from ..reduce import DiscreteInverse, ImposedSpeedModel

        th_rig = DiscreteInverse.from_imposed_speed(
            ImposedSpeedModel.from_parameters(ctx.params, speed=ctx.values["pgnn_protocol"].speed), Ts=inv.Ts
        ).theta_phy
        variants = {
            "pgnn_rig_physics": train_pgnn(data, th_rig, Ts=inv.Ts, settings=base),
            "pgnn_identified_physics": train_pgnn(data, models["physical_id"].spec.theta_phy, Ts=inv.Ts, settings=base),
        }
        if not quick:
            from ..reduce import ReducedModel, VelocityRelation

            th_yield = DiscreteInverse.from_reduced(
                ReducedModel.from_parameters(ctx.params, velocity_relation=VelocityRelation.YIELD_OFFSET), Ts=inv.Ts
            ).theta_phy
            variants["pgnn_yield_offset_physics"] = train_pgnn(data, th_yield, Ts=inv.Ts, settings=base)
            variants["pgnn_eq44"] = train_pgnn(
                data,
                inv.theta_phy,
                Ts=inv.Ts,
                settings=TrainingSettings(epochs=epochs, seed=seed, regularizer=Eq44Regularizer(lambda_phy=1e-2)),
            )
            variants["pgnn_contraction_guard"] = train_pgnn(
                data,
                inv.theta_phy,
                Ts=inv.Ts,
                settings=TrainingSettings(epochs=epochs, seed=seed, contraction=ContractionGuard(target=0.9)),
            )
    for w in caught:
        ctx.report_warnings.append(str(w.message))
    mdir = ctx.art / "models"
    physics = {
        "pgnn": {"physics": "derived", "scheme": inv.scheme.value},
        "pgnn_rig_physics": {
            "physics": "rig",
            "scheme": inv.scheme.value,
            "speed_m_s": ctx.values["pgnn_protocol"].speed,
        },
        "pgnn_identified_physics": {"physics": "identified"},
        "pgnn_yield_offset_physics": {"physics": "derived_yield_offset", "scheme": inv.scheme.value},
        "pgnn_eq44": {"physics": "derived_eq44_trainable", "scheme": inv.scheme.value},
        "pgnn_contraction_guard": {"physics": "derived", "scheme": inv.scheme.value},
    }
    for name, m in {**models, **variants}.items():
        extra = {} if name == "benchmark_nn" else {"Ts_s": inv.Ts, "signal": "force_equivalent"}
        save_model(
            m,
            mdir / name,
            data_file="data_pgnn.csv" if name != "benchmark_nn" else "data_benchmark.csv",
            plant=plant_record(ctx.params, **extra, **physics.get(name, {})),
        )
    ctx.values["models"] = models
    ctx.values["model_variants"] = variants
    plot_loss_curves(
        {"PGNN": models["pgnn"].history, "standalone NN": models["standalone_nn"].history},
        ctx.out / "fig16_loss_curves.png",
    )
    plot_lm_vs_adam(models["benchmark_nn"].history, ctx.out / "fig11_benchmark_training.png")
    val = data.val
    _, u_phy, u_nn = models["pgnn"].spec.evaluate_parts(data.phi[val, :5])
    plot_decomposition(data.time[val], data.target[val], u_phy, u_nn, ctx.out / "fig17_pgnn_decomposition.png")
    preds = {k: models[k].spec.evaluate(data.phi[val, :5]) for k in ("physical_id", "standalone_nn", "pgnn")}
    plot_model_comparison(data.time[val], data.target[val], preds, ctx.out / "fig18_model_comparison.png")
    val_mse = {k: float(models[k].metrics["val_mse"]) for k in ("physical_id", "standalone_nn", "pgnn")}
    contraction = {k: models[k].metrics["contraction"] for k in ("physical_id", "standalone_nn", "pgnn")}
    bm = models["benchmark_nn"].metrics
    ctx.summary["training"] = {
        "val_mse": val_mse,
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
        "ordering_holds": bool(
            val_mse["pgnn"] <= val_mse["standalone_nn"] and val_mse["pgnn"] <= val_mse["physical_id"]
        ),
    }
    lines = [
        "## Training (Table 6)",
        "",
        "| model | val MSE ours [%^2] | paper [%^2] | contraction sampled | bound |",
        "|---|---|---|---|---|",
    ]
    paper = {"physical_id": 2.49e-2, "standalone_nn": 2.42e-2, "pgnn": 2.33e-2}
    for k, label in (("physical_id", "Physical model (ID)"), ("standalone_nn", "Standalone NN"), ("pgnn", "PGNN")):
        c = contraction[k]
        lines.append(f"| {label} | {val_mse[k]:.3e} | {paper[k]:.2e} | {c['sampled']:.3f} | {c['bound']:.3f} |")
    for k, v in variants.items():
        c = v.metrics["contraction"]
        lines.append(f"| {k} (variant) | {v.metrics['val_mse']:.3e} | | {c['sampled']:.3f} | {c['bound']:.3f} |")
    lines += [
        "",
        "Table 6's ordering (PGNN best) "
        + ("holds" if ctx.summary["training"]["ordering_holds"] else "does NOT hold")
        + " with the physics layer derived from the paper's reduced model. "
        "That physics layer describes the cylinder pushing the material (tau_ext = 2 ms), not the rig's "
        "velocity-controlled second cylinder, and predicts openings far from the rig's (see Fig. 17), so "
        "the correction branch has to undo most of it. The variants show what was tried; "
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
    ctx.report.extend(lines)


def _stage_export(ctx: Context) -> None:
    import warnings

    from ..codegen import Format, Precision, export, replay

    model_dir = ctx.art / "models" / "pgnn"
    root = ctx.art / "export"
    root.mkdir(parents=True, exist_ok=True)
    errors: dict[str, float] = {}
    files: dict[str, list[str]] = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for prec, formats in ((Precision.LREAL, "all"), (Precision.REAL, (Format.ST, Format.SCL, Format.PLCOPEN))):
            out = root / f"pgnn_{prec.value}"
            res = export(model_dir, formats=formats, out_dir=out, precision=prec)
            files[prec.value] = sorted(
                str(Path(f).name) if not isinstance(f, dict) else f.get("path", "") for f in res["manifest"]["files"]
            )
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
                    ctx.report_warnings.append(
                        f"export {prec.value}: {r.artefact} has {r.mismatches} mismatching "
                        f"test vectors (max error {r.max_abs_err:.3g} %)"
                    )
    for w in caught:
        ctx.report_warnings.append(f"export: {w.message}")
    ctx.summary["export"] = {
        "dir": "artefacts/export",
        "model": "artefacts/models/pgnn",
        "max_abs_error": {k: errors.get(k) for k in ("c_double", "c_float", "st_lreal", "st_real", "onnx")},
        "max_abs_error_other": {
            k: v for k, v in errors.items() if k not in ("c_double", "c_float", "st_lreal", "st_real", "onnx")
        },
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
    ctx.report.extend(lines)


_CL_NAMES = {
    "PI": "pi",
    "PI + benchmark NN": "benchmark_nn",
    "PI + PGNN": "pgnn",
    "PI + standalone NN": "standalone_nn",
    "PI + physical model": "physical_id",
    "PI + PGNN (rig physics)": "pgnn_rig_physics",
    "PI + PGNN (identified physics)": "pgnn_identified_physics",
}


def _stage_closed_loop(ctx: Context) -> None:
    from ..closed_loop import (
        DEFAULT_SPEED_FILTER,
        ConstantForceSpeedSteps,
        RandomForceRamps,
        SeedVariation,
        monte_carlo,
        ood_study,
        run_experiment,
        seed_study,
        write_experiment,
    )
    from ..plots.closed_loop import plot_experiment, plot_monte_carlo, plot_ood

    quick = ctx.settings.quick
    rig = ctx.values["rig"]
    models, variants = ctx.values["models"], ctx.values["model_variants"]
    ffs = {
        "PI": None,
        "PI + benchmark NN": models["benchmark_nn"].spec,
        "PI + PGNN": models["pgnn"].spec,
        "PI + standalone NN": models["standalone_nn"].spec,
        "PI + physical model": models["physical_id"].spec,
        "PI + PGNN (rig physics)": variants["pgnn_rig_physics"].spec,
        "PI + PGNN (identified physics)": variants["pgnn_identified_physics"].spec,
    }
    cl_dir = ctx.art / "closed_loop"
    cl_dir.mkdir(exist_ok=True)
    out: dict[str, object] = {}
    lines = [
        "## Closed loop (Sec. 3.2): PI + feedforward on the virtual rig",
        "",
        "Same PI gains for every variant (kp 1.5e-3 %/N, ki 0.05 %/(N s), Ts 4 ms). ISE = integral of "
        "(F_ref - F)^2 dt over the same window for every controller, in kN^2 s (the paper gives no unit; "
        "compare the ratios to the PI). The benchmark NN gets the measured speed through a first-order "
        f"low-pass of {DEFAULT_SPEED_FILTER * 1e3:g} ms (the sweep below shows the raw speed too).",
        "",
    ]
    for key, exp, pre in (
        ("constant_setpoint", ConstantForceSpeedSteps(), "fig19-21_"),
        ("varying_setpoint", RandomForceRamps(), "fig22-23_"),
    ):
        r = run_experiment(exp, ffs, rig)
        write_experiment(r, cl_dir, prefix=pre)
        plot_experiment(r, ctx.out, prefix=pre + exp.kind.value)
        d = r.to_dict()
        out[key] = {
            "section": exp.section,
            "ise": {_CL_NAMES[k]: v for k, v in r.ise.items()},
            "ise_ratio_to_pi": {_CL_NAMES[k]: v for k, v in d.get("ise_ratio_to_pi", {}).items()},
            "paper_ise": d.get("paper_ise"),
            "ise_unit": d["ise_unit"],
        }
        ideal = run_experiment(exp, ffs, rig.ideal(), noise_seed=None)
        out[key]["ideal_rig_ise_ratio_to_pi"] = {_CL_NAMES[k]: v / ideal.ise["PI"] for k, v in ideal.ise.items()}
        paper = d.get("paper_ise") or {}
        what = "constant 1000 N, speed 0 -> 20 mm/s" if key == "constant_setpoint" else "random force ramps at 40 mm/s"
        lines += [
            f"### Experiment {exp.section} ({what})",
            "",
            "| controller | ISE ours [kN^2 s] | ratio to PI | ideal rig ratio | paper ISE | paper ratio |",
            "|---|---|---|---|---|---|",
        ]
        for name, v in r.ise.items():
            pv = paper.get(name)
            pr = f"{pv / paper['PI']:.3f}" if pv is not None and "PI" in paper else ""
            lines.append(
                f"| {name} | {v:.4g} | {v / r.ise['PI']:.3f} | "
                f"{out[key]['ideal_rig_ise_ratio_to_pi'][_CL_NAMES[name]]:.3f} | "
                f"{'' if pv is None else f'{pv:g}'} | {pr} |"
            )
        lines += ["", f"![force]({pre}{exp.kind.value}_force.png) ![speed]({pre}{exp.kind.value}_speed.png)", ""]
    if not quick:
        s1 = seed_study(ConstantForceSpeedSteps(), ffs, rig, seeds=(5, 6, 7, 8, 9), variation=SeedVariation.NOISE)
        s2 = seed_study(RandomForceRamps(), ffs, rig, seeds=(11, 12, 13, 14, 15))
        for key, st, what in (("constant_setpoint", s1, "noise"), ("varying_setpoint", s2, "ramp")):
            d = st.to_dict()
            out[key][f"pooled_ratio_over_{what}_seeds"] = {_CL_NAMES[k]: v for k, v in st.pooled_ratio_to().items()}
            out[key][f"ratio_to_pi_per_{what}_seed"] = {_CL_NAMES[k]: v for k, v in d["ratio_to_pi"].items()}
        lines += [
            "Repeated with other seeds (ratio to the PI per seed; 3.2.1 over sensor-noise seeds 5-9, 3.2.2 over "
            "ramp seeds 11-15):",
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
    if not quick:
        sweep = {}
        for tau in SPEED_FILTER_SWEEP:
            r1 = seed_study(
                ConstantForceSpeedSteps(),
                {"PI": None, "PI + benchmark NN": ffs["PI + benchmark NN"]},
                rig,
                seeds=(5, 6, 7, 8, 9),
                variation=SeedVariation.NOISE,
                speed_filter=tau,
            )
            r2 = seed_study(
                RandomForceRamps(),
                {"PI": None, "PI + benchmark NN": ffs["PI + benchmark NN"]},
                rig,
                seeds=(11, 12, 13, 14, 15),
                speed_filter=tau,
            )
            sweep[f"{tau * 1e3:g}"] = {
                "constant_setpoint": r1.to_dict()["ratio_to_pi"]["PI + benchmark NN"],
                "varying_setpoint": r2.to_dict()["ratio_to_pi"]["PI + benchmark NN"],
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
    ood = ood_study(ffs, rig, speeds=(0.010, 0.040) if quick else (0.010, 0.020, 0.030, 0.040, 0.050))
    plot_ood(ood, ctx.out / "fig_ood_ise.png")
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
    (ctx.out / "table_ood.md").write_text(ood.markdown() + "\n", encoding="utf-8")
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
    mc = monte_carlo(ffs, rig, n=4 if quick else 32)
    plot_monte_carlo(mc, ctx.out / "fig_monte_carlo_ise.png")
    stats = mc.stats()
    out["robustness"] = {
        "n": 4 if quick else 32,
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
    ctx.summary["closed_loop"] = out
    ctx.report.extend(lines)


STAGES: tuple[Stage, ...] = (
    Stage("model", "plant model: Fig. 2 and Fig. 4 analogues", _stage_model),
    Stage(
        "identification", "identification of friction and leakage on the virtual-rig campaign", _stage_identification
    ),
    Stage("reduce", "reduced model (Fig. 5) and discrete inverse theta_phy", _stage_reduce),
    Stage("datasets", "training data on the virtual rig (Figs. 12-15, Table 4)", _stage_datasets),
    Stage(
        "training", "PGNN, standalone NN, benchmark NN, LS physical model (Figs. 11, 16-18, Table 6)", _stage_training
    ),
    Stage(
        "closed_loop", "closed-loop experiments 3.2.1 / 3.2.2, OOD study, Monte Carlo (Figs. 19-23)", _stage_closed_loop
    ),
    Stage("export", "PLC code for the PGNN: C, ST, SCL, PLCopen XML, ONNX, verified", _stage_export),
)


def _paper_vs_ours(ctx: Context) -> list[str]:
    """The table of every number of the paper's reference values beside ours."""
    S = ctx.summary
    P = ctx.params
    rows: list[tuple[str, str, str, str]] = []

    def add(what: str, paper: str, ours: str, where: str) -> None:
        rows.append((what, paper, ours, where))

    add(
        "model parameters m, A_A, A_B, beta, p_S, p_T, V_A0, V_B0",
        "10 kg, 1257 mm^2, 616 mm^2, 1.5e9 Pa, 55 bar, 1 bar, 2.136283e-4 m^3, 1.089504e-4 m^3",
        f"{P.m:g} kg, {P.A_A * 1e6:g} mm^2, {P.A_B * 1e6:g} mm^2, {P.beta:g} Pa, {P.p_S / 1e5:g} bar, "
        f"{P.p_T / 1e5:g} bar, {P.V_A0:g} m^3, {P.V_B0:g} m^3 (the `paper` set)",
        "Table 1",
    )
    ident = S.get("identification", {})
    est = ident.get("estimate", {})

    def fmt(name: str, scale: float, unit: str) -> str:
        if name not in est:
            return "not fitted"
        ci = ident.get("ci95", {}).get(name)
        ci_s = f" [{ci[0] * scale:.4g}, {ci[1] * scale:.4g}]" if ci else ""
        return f"{est[name] * scale:.4g}{ci_s} {unit}"

    add(
        "C_i, C_e",
        "0.006 L/(min bar) (printed L/bar), 0",
        f"identified C_i {fmt('C_i', 6e9, 'L/(min bar)')}; C_e fixed 0",
        "Table 2",
    )
    add(
        "sigma, F_c0, F_s0, c_s",
        "2000 N s/m, 400 N, 300 N, 0.001 m/s",
        ", ".join(
            fmt(n, sc, u) for n, sc, u in (("sigma", 1, "N s/m"), ("F_c0", 1, "N"), ("F_s0", 1, "N"), ("c_s", 1, "m/s"))
        )
        + " (95 % CI)",
        "Table 2",
    )
    add("tau_ext, F_yield", "0.002 s, 4000 N", f"{P.tau_ext:g} s, {P.F_yield:g} N (Fig. 4 analogue)", "Fig. 4")
    valve_op = S.get("reduced_model", {}).get("valve_operating_point", {})
    add(
        "u_hat, pL_hat, QL_hat, C_q, C_qp",
        "14 %, 20 bar, 3.37 L/min, 0.286634 L/min/%, 0.019195 L/min/bar",
        f"given as Table 3; from our valve table: QL_hat {valve_op.get('QL_hat_lpm', float('nan')):.4g} L/min, "
        f"C_q {valve_op.get('C_q_lpm_per_pct', float('nan')):.6g} L/min/%, "
        f"C_qp {valve_op.get('C_qp_lpm_per_bar', float('nan')):.4g} L/min/bar",
        "Table 3",
    )
    fe = S.get("reduced_model", {}).get("force_error_percent", {})
    add(
        "reduced-model force error (small / nominal / large opening)",
        "45 / 33 / 20 %",
        " / ".join(f"{fe.get(k, float('nan')):.1f}" for k in ("small", "nominal", "large")) + " % (F_yield = 0 case; "
        "see the reduced-model section for the paper's material)",
        "Fig. 5 text",
    )
    ds = S.get("datasets", {}).get("pgnn", {})
    add(
        "PGNN data set",
        "250 Hz, stroke 340 mm, 40 mm/s, about 8 s per positive stroke, 70/30 split",
        f"{ds.get('fs_hz', float('nan')):g} Hz, stroke {P.stroke * 1e3:g} mm, {ds.get('speed_mm_s', float('nan')):g} "
        f"mm/s, {ds.get('strokes', 0)} strokes of about 8 s, 70/30 chronological split",
        "Sec. 3.1.2",
    )
    add("PGNN", "2 x 16 tanh, Adam lr 1e-3, 70 epochs, batch 32, lambda_NN 1e-5", "the same", "Sec. 3.1.2")
    bm = S.get("training", {}).get("benchmark_nn", {})
    add(
        "benchmark NN",
        "v [mm/s], F [kN]; 2 x 32 ReLU; LM 500 epochs, mu 1e-3, x0.1 / x10, min grad 1e-7",
        f"the same, with trainlm's early stopping (stopped after {bm.get('epochs', '?')} epochs: "
        f"{bm.get('stop_reason', '')})",
        "Sec. 3.1.1, Table 5",
    )
    vm = S.get("training", {}).get("val_mse", {})
    add(
        "training MSE (%): physical (ID) / standalone NN / PGNN",
        "2.49e-2 / 2.42e-2 / 2.33e-2",
        " / ".join(f"{vm.get(k, float('nan')):.3g}" for k in ("physical_id", "standalone_nn", "pgnn"))
        + " %^2 (validation, u in %)",
        "Table 6",
    )
    cl = S.get("closed_loop", {})
    c1 = cl.get("constant_setpoint", {}).get("ise", {})
    add(
        "ISE 3.2.1: PI / benchmark NN",
        "150.44 / 134.75 (ratio 0.896)",
        f"{c1.get('pi', float('nan')):.4g} / {c1.get('benchmark_nn', float('nan')):.4g} kN^2 s (ratio "
        f"{c1.get('benchmark_nn', float('nan')) / c1.get('pi', float('nan')):.3f})",
        "Sec. 3.2.1",
    )
    c2 = cl.get("varying_setpoint", {}).get("ise", {})
    pi2 = c2.get("pi", float("nan"))
    add(
        "ISE 3.2.2: PI / benchmark NN / PGNN",
        "20.3985 / 3.9848 / 3.6953 (ratios 0.195 / 0.181)",
        f"{pi2:.4g} / {c2.get('benchmark_nn', float('nan')):.4g} / {c2.get('pgnn', float('nan')):.4g} kN^2 s "
        f"(ratios {c2.get('benchmark_nn', float('nan')) / pi2:.3f} / {c2.get('pgnn', float('nan')) / pi2:.3f}; "
        f"PGNN with rig physics {c2.get('pgnn_rig_physics', float('nan')) / pi2:.3f}, "
        f"with identified physics {c2.get('pgnn_identified_physics', float('nan')) / pi2:.3f})",
        "Sec. 3.2.2",
    )
    add(
        "real time",
        "NN on the NPU about 650 us; PLC <-> NPU exchange every 4 ms",
        "compiled C about 0.6 us per PGNN step (benchmarks/run.py codegen); feedforward period 4 ms",
        "Sec. 2.3",
    )
    out = [
        "## The paper's numbers beside ours",
        "",
        "Every number of the paper's reference table (`paper_reference_values.md`), with ours from this run:",
        "",
        "| what | paper | ours | where |",
        "|---|---|---|---|",
    ]
    out += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in rows]
    out += [
        "",
        "The paper's Eq. 47 note: applying the half-sample shift to the output side of Eq. 46 gives "
        "A'1 = -1 + A0 Ts^2, A'2 = -1 - A1 Ts, A'3 = 1; the printed A'1..A'3 make the inverse's steady-state "
        "gain half that of Eq. 35. This run uses the consistent scheme (steady-state gain "
        f"{S.get('inverse', {}).get('steady_state_gain_Pa_per_pct', float('nan')):.6g} Pa/% = Eq. 35's "
        f"{S.get('inverse', {}).get('continuous_gain_Pa_per_pct', float('nan')):.6g}; printed scheme "
        f"{S.get('inverse', {}).get('paper_scheme_steady_state_gain_Pa_per_pct', float('nan')):.6g}).",
        "",
    ]
    return out


def reproduce(
    out: str | Path,
    *,
    settings: ReproduceSettings | None = None,
    force: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Run every stage and write figures, ``REPORT.md`` and ``summary.json`` into ``out``.

    Raises
    ------
    OutputExistsError
        If ``out`` exists and is not empty, unless ``force``.
    """
    settings = settings or ReproduceSettings()
    say = progress or (lambda msg: print(msg, file=sys.stderr))
    seconds: dict[str, float] = {}
    with OutputDir(out, force=force) as od:  # locked from the start; published whole at the end
        tmp = od.path
        ctx = Context(out=tmp, settings=settings, params=paper_parameters(), summary={}, values={}, report=[])
        for i, stage in enumerate(STAGES, 1):
            say(f"[{i}/{len(STAGES)}] {stage.title} ...")
            t0 = time.perf_counter()
            stage.run(ctx)
            seconds[stage.name] = round(time.perf_counter() - t0, 3)
            say(f"[{i}/{len(STAGES)}] {stage.name} done in {seconds[stage.name]:.1f} s")
        ctx.summary["seconds"] = seconds
        ctx.summary["versions"] = _versions()
        ctx.summary["settings"] = dataclasses.asdict(settings)
        (tmp / "summary.json").write_text(json.dumps(ctx.summary, indent=1), encoding="utf-8")
        ctx.report[:0] = _paper_vs_ours(ctx)
        header = [
            "# pgnn-casadi: reproduction of the paper on the virtual rig",
            "",
            f"pgnn-casadi {__version__}; {'quick' if settings.quick else 'full'} run, seed "
            f"{settings.seed}. Every number below comes from the virtual rig of this package, "
            "not from the paper's hardware.",
            "",
        ]
        if ctx.report_warnings:
            ctx.report += ["## Warnings raised during the run", ""] + [f"- {w}" for w in ctx.report_warnings]
        (tmp / "REPORT.md").write_text("\n".join(header + ctx.report) + "\n", encoding="utf-8")
    return ctx.summary


def _versions() -> dict[str, str]:
    import casadi
    import numpy
    import scipy

    v = {
        "pgnn_casadi": __version__,
        "python": platform.python_version(),
        "casadi": casadi.__version__,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
    }
    try:
        import torch

        v["torch"] = torch.__version__
    except ImportError:  # pragma: no cover
        pass
    return v
