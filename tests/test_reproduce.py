"""``pgnn-fit reproduce --quick``: every stage runs and summary.json has the documented keys (issue 8)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pgnn_casadi.cli import main

pytestmark = pytest.mark.slow  # runs the whole pipeline (quick settings)

RESULTS = Path(__file__).resolve().parents[1] / "results"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("repro") / "results"
    before = sorted(p.name for p in RESULTS.iterdir()) if RESULTS.is_dir() else []
    assert main(["reproduce", "--quick", "--out", str(out)]) == 0
    after = sorted(p.name for p in RESULTS.iterdir()) if RESULTS.is_dir() else []
    assert before == after, "the test must not write into results/"
    return out


@pytest.fixture(scope="module")
def summary(run: Path) -> dict:
    return json.loads((run / "summary.json").read_text())


def test_summary_has_every_documented_key(summary: dict):
    ident = summary["identification"]
    for k in ("true", "estimate", "ci95", "rel_error"):
        assert set(ident[k]) == set(ident["true"]) and ident[k]
    assert set(summary["reduced_model"]["force_error_percent"]) == {"small", "nominal", "large"}
    inv = summary["inverse"]
    assert inv["scheme"] == "consistent" and len(inv["theta_phy"]) == 6 and abs(inv["u_pole"]) < 1
    assert set(summary["training"]["val_mse"]) >= {"physical_id", "standalone_nn", "pgnn"}
    assert set(summary["training"]["contraction"]["pgnn"]) >= {"sampled", "bound"}
    # issue 15: free-run errors beside the one-step ones, the certificates, ratio summaries over the draws
    tr = summary["training"]
    assert set(tr["free_run_mse"]) == {"physical_id", "standalone_nn", "pgnn"}
    for k in ("physical_id", "standalone_nn", "pgnn"):
        assert set(tr["certificate"][k]) == {"bound", "sampled_max", "box", "method"}
        assert tr["certificate"][k]["bound"] < 1.0
    assert set(tr["tau_ext_readings"]) == {"pgnn_paper_physics", "pgnn_paper_consistent_tau"}
    cl = summary["closed_loop"]
    for key in ("constant_setpoint", "varying_setpoint"):
        assert set(cl[key]["ise"]) >= {"pi", "benchmark_nn", "pgnn"}
        q = cl[key]["ratio_to_pi_summary"]
        assert set(q) >= {"pi", "benchmark_nn", "pgnn", "standalone_nn", "physical_id"}
        assert all(set(v) == {"median", "p05", "p95", "max"} for v in q.values())
        assert q["pi"]["median"] == 1.0
    assert cl["generalization"]
    for row in cl["generalization"]:
        assert set(row) >= {"speed_mm_s", "force_range_N", "ise", "ise_p95"}
        assert all(row["ise_p95"][k] >= row["ise"][k] for k in row["ise"])
        assert len(row["force_range_N"]) == 2
        assert set(row["ise"]) >= {"pi", "standalone_nn", "benchmark_nn", "pgnn"}
    # issue 14: the realistic rig (the default) is described, and the ideal preset beside it
    assert summary["rig"]["preset"] == "realistic" and summary["ideal_preset"]["rig"]["preset"] == "ideal"
    assert set(summary["rig"]["effects"]) == set(summary["ideal_preset"]["rig"]["effects"])
    for block in (summary, summary["ideal_preset"]):
        assert block["training"]["persistence_mse"] > 0
        levels = block["closed_loop"]["constant_setpoint"]["ise_by_level"]
        assert list(levels) == [f"{s:g}" for s in range(2, 21, 2)]  # mm/s
        total = sum(row["pi"] for row in levels.values())
        assert total == pytest.approx(block["closed_loop"]["constant_setpoint"]["ise"]["pi"], rel=1e-9)
    ex = summary["export"]
    assert ex["dir"] and set(ex["max_abs_error"]) == {"c_double", "c_float", "st_lreal", "st_real", "onnx"}
    assert set(summary["seconds"]) == {
        "model",
        "identification",
        "reduce",
        "datasets",
        "training",
        "closed_loop",
        "mill_cycle",
        "export",
    }
    # issue 18: the mill's entrance cycle, per controller
    mc = summary["mill_cycle"]
    assert mc["cycles"] >= 1
    for k in ("ise", "max_force_error_N", "handover_ripple_N", "speed_dip_mm_s"):
        assert set(mc[k]) == {"pi", "benchmark_nn", "pgnn"}
    assert {"pgnn_casadi", "casadi", "torch", "numpy"} <= set(summary["versions"])


def test_orderings_the_stages_establish(summary: dict):
    # these were established on the rig of issues 3-7, now the ideal preset (its block of summary.json)
    ideal = summary["ideal_preset"]
    # issue 3: the dominant friction terms and the leakage are recovered, their truths in the CI
    ident = ideal["identification"]
    for name in ("sigma", "F_c0"):
        assert abs(ident["rel_error"][name]) < 0.05
    # issue 4: the consistent inverse keeps Eq. 35's steady-state gain, the printed Eq. 47 halves it
    inv = summary["inverse"]
    assert inv["steady_state_gain_Pa_per_pct"] == pytest.approx(inv["continuous_gain_Pa_per_pct"], rel=1e-9)
    assert inv["paper_scheme_steady_state_gain_Pa_per_pct"] == pytest.approx(
        inv["continuous_gain_Pa_per_pct"] / 2, rel=1e-9
    )
    # issue 6, experiment 3.2.2: both feedforwards beat the PI
    ise = ideal["closed_loop"]["varying_setpoint"]["ise"]
    assert ise["pi"] > ise["benchmark_nn"]
    assert ise["pi"] > ise["pgnn"]
    # issue 7: the generated code reproduces the Python model
    err = summary["export"]["max_abs_error"]
    assert err["c_double"] < 1e-9 and err["st_lreal"] < 1e-9
    assert err["c_float"] < 1e-3 and err["st_real"] < 1e-3 and err["onnx"] < 1e-3


def test_report_sets_every_reference_number_beside_ours(run: Path):
    report = (run / "REPORT.md").read_text()
    for needle in (
        "Table 1",
        "Table 2",
        "Table 3",
        "Fig. 5",
        "Table 6",
        "Sec. 3.2.1",
        "Sec. 3.2.2",
        "Sec. 3.1.1",
        "Sec. 3.1.2",
        "Sec. 2.3",
        "150.44",
        "20.3985",
        "2.33e-2",
        "0.019195",
        "side by side",
        "The ideal preset, in detail",
    ):
        assert needle in report
    pngs = list(run.glob("*.png"))
    assert len(pngs) >= 20 and all(p.stat().st_size < 600_000 for p in pngs)
    for f in (
        "fig02_free_step_responses.png",
        "fig04_force_tracking_material.png",
        "fig5_reduced_vs_full.png",
        "fig12_pgnn_data_force.png",
        "fig16_loss_curves.png",
        "fig17_pgnn_decomposition.png",
        "fig18_model_comparison.png",
        "fig_ood_ise.png",
        "fig_monte_carlo_ise.png",
    ):
        assert (run / f).is_file()


def test_refuses_to_replace_results_without_force(run: Path, capsys: pytest.CaptureFixture):
    before = (run / "summary.json").read_bytes()
    assert main(["reproduce", "--quick", "--out", str(run)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (run / "summary.json").read_bytes() == before


def test_killed_rerun_leaves_the_old_or_the_new_result(run: Path, tmp_path: Path):
    """SIGKILL a ``reproduce --quick --force`` rerun at random moments (``PGNN_REPRODUCE_KILLS``, default 1).

    ``--out`` holds a small old result; after every kill it is that old result, byte for byte, or a
    complete new one (the file list of the fixture's full run). The acceptance run of issue 12 used
    ``PGNN_REPRODUCE_KILLS=20``; the default keeps the suite within its time budget.
    """
    import os
    import time

    from test_output_safety import kill_at_random_moments, leftovers, listing

    kills = int(os.environ.get("PGNN_REPRODUCE_KILLS", "1"))
    out = tmp_path / "results"
    out.mkdir()
    (out / "REPORT.md").write_text("the old result\n")
    old = listing(out)
    new = set(listing(run))
    summary_seconds = json.loads((run / "summary.json").read_text())["seconds"]
    duration = sum(summary_seconds.values()) + 5.0  # stages + start-up
    t0 = time.monotonic()
    seen = kill_at_random_moments(
        ["reproduce", "--quick", "--force", "--out", str(out)],
        tmp_path,
        out,
        duration=duration,
        is_old=lambda o: o.is_dir() and listing(o) == old and (o / "REPORT.md").read_text() == "the old result\n",
        is_new=lambda o: o.is_dir() and set(listing(o)) == new,
        kills=kills,
        seed=12,
    )
    assert seen["old"] + seen["new"] == kills, (seen, time.monotonic() - t0)
    # the next run into --out removes what the killed ones left, before it does anything else (here it
    # is interrupted right after taking the lock: --out stays as it was)
    from pgnn_casadi.files import OutputDir

    before = listing(out)
    with pytest.raises(KeyboardInterrupt), OutputDir(out, force=True):
        assert leftovers(out) == [".results.pgnn-lock", f".results.pgnn-new-{os.getpid()}"]  # only its own
        raise KeyboardInterrupt
    assert leftovers(out) == [] and listing(out) == before
