"""REPORT.md of a reproduction run: the paper's reference numbers beside ours, then each stage's section.

The paper's numbers are quoted from the paper (``paper_reference_values.md``), ours come from the
stage results that own them.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

from ..plant import ParameterSet
from ._stages import (
    ClosedLoopStage,
    DataStage,
    IdentificationStage,
    ReductionStage,
    StageResult,
    TrainingStage,
)

__all__ = ["in_subdirectory", "paper_vs_ours", "reproduction_report", "side_by_side"]

_NAN = float("nan")


def _ratio(a: float, b: float) -> float:
    return a / b if b and math.isfinite(b) else _NAN


def paper_vs_ours(
    params: ParameterSet,
    identification: IdentificationStage,
    reduction: ReductionStage,
    data: DataStage,
    training: TrainingStage,
    closed_loop: ClosedLoopStage,
) -> list[str]:
    """The table of every number of the paper's reference values beside ours."""
    P = params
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
    fit = identification.fit

    def fmt(name: str, scale: float, unit: str) -> str:
        if fit is None or name not in fit.estimates:
            return "not fitted"
        lo, hi = fit.ci95[name]
        return f"{fit.estimates[name] * scale:.4g} [{lo * scale:.4g}, {hi * scale:.4g}] {unit}"

    add(
        "C_i, C_e",
        "0.006 L/(min bar) (printed L/bar), 0",
        f"identified C_i {fmt('C_i', 6e9, 'L/(min bar)')}; C_e fixed {P.C_e:g}",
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
    vop: dict[str, Any] = reduction.summary.get("reduced_model", {}).get("valve_operating_point", {})
    add(
        "u_hat, pL_hat, QL_hat, C_q, C_qp",
        "14 %, 20 bar, 3.37 L/min, 0.286634 L/min/%, 0.019195 L/min/bar",
        f"given as Table 3; from our valve table: QL_hat {vop.get('QL_hat_lpm', _NAN):.4g} L/min, "
        f"C_q {vop.get('C_q_lpm_per_pct', _NAN):.6g} L/min/%, "
        f"C_qp {vop.get('C_qp_lpm_per_bar', _NAN):.4g} L/min/bar",
        "Table 3",
    )
    fe = reduction.summary.get("reduced_model", {}).get("force_error_percent", {})
    add(
        "reduced-model force error (small / nominal / large opening)",
        "45 / 33 / 20 %",
        " / ".join(f"{fe.get(k, _NAN):.1f}" for k in ("small", "nominal", "large")) + " % (F_yield = 0 case; "
        "see the reduced-model section for the paper's material)",
        "Fig. 5 text",
    )
    proto, log = data.protocol, data.pgnn_log
    add(
        "PGNN data set",
        "250 Hz, stroke 340 mm, 40 mm/s, about 8 s per positive stroke, 70/30 split",
        f"{proto.fs:g} Hz, stroke {P.stroke * 1e3:g} mm, {proto.speed * 1e3:g} mm/s, {proto.strokes} strokes "
        f"of about {len(log) / proto.fs / proto.strokes:.0f} s, 70/30 chronological split",
        "Sec. 3.1.2",
    )
    add("PGNN", "2 x 16 tanh, Adam lr 1e-3, 70 epochs, batch 32, lambda_NN 1e-5", "the same", "Sec. 3.1.2")
    bm = training.summary.get("benchmark_nn", {})
    add(
        "benchmark NN",
        "v [mm/s], F [kN]; 2 x 32 ReLU; LM 500 epochs, mu 1e-3, x0.1 / x10, min grad 1e-7",
        f"the same, with trainlm's early stopping (stopped after {bm.get('epochs', '?')} epochs: "
        f"{bm.get('stop_reason', '')})",
        "Sec. 3.1.1, Table 5",
    )
    vm = training.summary.get("val_mse", {})
    fr = training.summary.get("free_run_mse", {})
    add(
        "training MSE (%): physical (ID) / standalone NN / PGNN",
        "2.49e-2 / 2.42e-2 / 2.33e-2",
        " / ".join(f"{vm.get(k, _NAN):.3g}" for k in ("physical_id", "standalone_nn", "pgnn"))
        + " %^2 one step (validation, u in %); free run "
        + " / ".join(f"{fr.get(k, _NAN):.3g}" for k in ("physical_id", "standalone_nn", "pgnn"))
        + " %^2",
        "Table 6",
    )
    cl = closed_loop.summary
    c1 = cl.get("constant_setpoint", {}).get("ise", {})
    q1 = cl.get("constant_setpoint", {}).get("ratio_to_pi_summary", {})
    add(
        "ISE 3.2.1: PI / benchmark NN",
        "150.44 / 134.75 (ratio 0.896)",
        f"{c1.get('pi', _NAN):.4g} / {c1.get('benchmark_nn', _NAN):.4g} kN^2 s (ratio "
        f"{_ratio(c1.get('benchmark_nn', _NAN), c1.get('pi', _NAN)):.3f}; median over the noise seeds "
        f"{q1.get('benchmark_nn', {}).get('median', _NAN):.3f})",
        "Sec. 3.2.1",
    )
    c2 = cl.get("varying_setpoint", {}).get("ise", {})
    q2 = cl.get("varying_setpoint", {}).get("ratio_to_pi_summary", {})
    pi2 = c2.get("pi", _NAN)

    def med(name: str) -> str:
        q = q2.get(name)
        return f"{q['median']:.3f} [{q['p05']:.3f}, {q['p95']:.3f}]" if q else "n/a"

    add(
        "ISE 3.2.2: PI / benchmark NN / PGNN",
        "20.3985 / 3.9848 / 3.6953 (ratios 0.195 / 0.181)",
        f"{pi2:.4g} / {c2.get('benchmark_nn', _NAN):.4g} / {c2.get('pgnn', _NAN):.4g} kN^2 s in one draw; "
        f"ratio to the PI over the ramp draws, median [5 %, 95 %]: benchmark NN {med('benchmark_nn')}, "
        f"PGNN {med('pgnn')}, standalone NN {med('standalone_nn')}, PGNN with the paper's physics "
        f"{med('pgnn_paper_physics')}",
        "Sec. 3.2.2",
    )
    add(
        "real time",
        "NN on the NPU about 650 us; PLC <-> NPU exchange every 4 ms",
        f"compiled C about 0.6 us per PGNN step (benchmarks/run.py codegen); feedforward period "
        f"{reduction.inverse.Ts * 1e3:g} ms",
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
    inv = reduction.summary.get("inverse", {})
    out += [
        "",
        "The paper's Eq. 47 note: applying the half-sample shift to the output side of Eq. 46 gives "
        "A'1 = -1 + A0 Ts^2, A'2 = -1 - A1 Ts, A'3 = 1; the printed A'1..A'3 make the inverse's steady-state "
        "gain half that of Eq. 35. This run uses the consistent scheme (steady-state gain "
        f"{inv.get('steady_state_gain_Pa_per_pct', _NAN):.6g} Pa/% = Eq. 35's "
        f"{inv.get('continuous_gain_Pa_per_pct', _NAN):.6g}; printed scheme "
        f"{inv.get('paper_scheme_steady_state_gain_Pa_per_pct', _NAN):.6g}).",
        "",
    ]
    return out


def reproduction_report(
    header: Sequence[str], table: Sequence[str], stages: Sequence[StageResult], *, appendix: Sequence[str] = ()
) -> str:
    """``REPORT.md``: header, the paper-vs-ours tables, every stage's section, the warnings, the appendix."""
    lines = [*header, *table]
    for stage in stages:
        lines += stage.report
    raised = [w for stage in stages for w in stage.warnings]
    if raised:
        lines += ["## Warnings raised during the run", ""] + [f"- {w}" for w in raised]
    lines += ["", *appendix] if appendix else []
    return "\n".join(lines) + "\n"


def in_subdirectory(lines: Sequence[str], directory: str) -> tuple[str, ...]:
    """Report lines whose relative links (figures, tables) point into ``directory``; headings one level down.

    Examples
    --------
    >>> in_subdirectory(["## Training", "![Fig. 16](fig16.png)"], "ideal")
    ('### Training', '![Fig. 16](ideal/fig16.png)')
    """
    out = []
    for line in lines:
        line = re.sub(r"\]\((?!https?:|/|#)([^)]+)\)", rf"]({directory}/\1)", line)
        if line.startswith("#"):
            line = "#" + line
        out.append(line)
    return tuple(out)


def _f(x: Any, fmt: str = ".3g") -> str:
    return "" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def side_by_side(
    rigs: Mapping[str, Any],
    identification: Mapping[str, IdentificationStage],
    training: Mapping[str, TrainingStage],
    closed_loop: Mapping[str, ClosedLoopStage],
) -> list[str]:
    """Every headline number on each rig preset, one column per preset."""
    cols = list(rigs)
    head = "| what | " + " | ".join(cols) + " |"
    sep = "|---|" + "---|" * len(cols)
    lines = [
        "## Realistic rig and ideal preset, side by side",
        "",
        "Every headline of the run on the realistic rig (the default) and on the ideal preset. The effects of "
        "the realistic rig:",
        "",
    ]
    lines += [f"- {k}: {v}" for k, v in rigs[cols[0]].effects().items()]
    lines += ["", "### Identification (relative error of the estimate; the truth in the 95 % interval?)", ""]
    lines += [head, sep]
    names = identification[cols[0]].summary.get("rel_error", {})
    for n in names:
        cells = []
        for c in cols:
            s = identification[c].summary
            e, inside = s["rel_error"].get(n), s["truth_inside_ci95"].get(n)
            cells.append("" if e is None else f"{100 * e:+.2f} % ({'yes' if inside else 'no'})")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    lines.append("| converged | " + " | ".join(str(identification[c].summary.get("converged")) for c in cols) + " |")
    lines += ["", "### Training (validation rows, u in %)", "", head, sep]
    naive = (("persistence_mse", "persistence u[k] = u[k-1], one step"), ("hold_mse", "opening held, free run"))
    for key, label in naive:
        lines.append(f"| {label} [%^2] | " + " | ".join(_f(training[c].summary.get(key), ".3e") for c in cols) + " |")
    for metric, what in (("val_mse", "one-step"), ("free_run_mse", "free-run")):
        for k, label in (("physical_id", "LS physical model"), ("standalone_nn", "standalone NN"), ("pgnn", "PGNN")):
            lines.append(
                f"| {what} MSE, {label} [%^2] | "
                + " | ".join(_f(training[c].summary.get(metric, {}).get(k), ".3e") for c in cols)
                + " |"
            )
    lines.append(
        "| certified bound, PGNN | "
        + " | ".join(_f(training[c].summary.get("certificate", {}).get("pgnn", {}).get("bound"), ".3f") for c in cols)
        + " |"
    )
    for key, title in (("constant_setpoint", "3.2.1"), ("varying_setpoint", "3.2.2")):
        lines += [
            "",
            f"### Experiment {title}: ISE ratio to the PI over the draws, median [5 %, 95 %] (PI's ISE of one draw "
            "in kN^2 s)",
            "",
            head,
            sep,
        ]
        first = closed_loop[cols[0]].summary[key]
        for name in first["ise"]:
            cells = []
            for c in cols:
                d = closed_loop[c].summary[key]
                q = d.get("ratio_to_pi_summary", {}).get(name)
                if name == "pi":
                    cells.append(_f(d["ise"][name]))
                elif q:
                    cells.append(f"{q['median']:.3g} [{q['p05']:.3g}, {q['p95']:.3g}]")
                else:
                    cells.append(_f(d["ise_ratio_to_pi"].get(name)) + " (one draw)")
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
        if "ise_from_6_mm_s" in first:
            for name in first["ise_from_6_mm_s"]:
                cells = []
                for c in cols:
                    d = closed_loop[c].summary[key]["ise_from_6_mm_s"]
                    cells.append(_f(d[name]) if name == "pi" else _f(d[name] / d["pi"] if d["pi"] else None))
                lines.append(f"| {name}, from 6 mm/s on (one draw) | " + " | ".join(cells) + " |")
    lines += ["", "### Out of distribution: median ISE ratio to the PI over the ramp draws", "", head, sep]
    gen = {c: closed_loop[c].summary.get("generalization", []) for c in cols}
    for i, cond in enumerate(gen[cols[0]]):
        for name in cond["ise"]:
            if name == "pi":
                continue
            cells = []
            for c in cols:
                q = gen[c][i].get("ratio_to_pi_summary", {}).get(name, {}) if i < len(gen[c]) else {}
                cells.append(_f(q.get("median")))
            lines.append(f"| {cond['label']}: {name} | " + " | ".join(cells) + " |")
    lines += ["", "### Monte Carlo over plant perturbations: ISE ratio to the PI, median [5 %, 95 %]", "", head, sep]
    rob = {c: closed_loop[c].summary.get("robustness", {}).get("ratio_to_pi_summary", {}) for c in cols}
    for name in rob[cols[0]]:
        cells = []
        for c in cols:
            q = rob[c].get(name, {})
            cells.append(f"{q['median']:.3g} [{q['p05']:.3g}, {q['p95']:.3g}]" if q else "")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines
