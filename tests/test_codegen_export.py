"""export(): all formats, manifest, replay from the directory alone, CLI, and bad-input behaviour."""

from __future__ import annotations

import json
import shutil
import warnings

import numpy as np
import pytest

from pgnn_casadi.cli import main
from pgnn_casadi.codegen import (
    ExampleKind,
    Format,
    Precision,
    example_spec,
    export,
    read_manifest,
    replay,
    validate_plcopen,
)
from pgnn_casadi.errors import ArtefactError, ContractionWarning, ExportError, OutputExistsError, StabilityError


def _model_dir(tmp_path, spec, name="model"):
    d = tmp_path / name
    d.mkdir()
    spec.save(d / "feedforward.json")
    (d / "metrics.json").write_text(json.dumps({"val_mse_pct2": 0.0233}))
    return d


def _snapshot(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir())}


@pytest.mark.slow
def test_export_all_and_replay_from_directory_alone(tmp_path):
    model = _model_dir(tmp_path, example_spec(ExampleKind.PGNN, seed=1))
    res = export(model, formats="all", out_dir=tmp_path / "out", precision=Precision.REAL)
    # move the export elsewhere and delete the model: the replay must need only the directory
    moved = tmp_path / "elsewhere" / "plc"
    shutil.copytree(res["out_dir"], moved)
    shutil.rmtree(model)
    shutil.rmtree(res["out_dir"])
    m = read_manifest(moved)
    assert m["formats"] == [f.value for f in Format] and m["precision"] == "real"
    assert m["model"]["training_metrics"] == {"val_mse_pct2": 0.0233}
    assert m["model"]["contraction_warning"] is False and m["model"]["contraction_bound"] < 1
    assert [p["unit"] for p in m["interface"]["inputs"]] == ["bar", "%", "1"]
    assert len(m["test_vectors"]["sequence"]["rows"]) >= 200 and len(m["files"]) == 11
    assert all(len(f["sha256"]) == 64 for f in m["files"])
    validate_plcopen((moved / "pgnn_ff_plcopen.xml").read_text())
    results = {r.artefact: r for r in replay(moved)}
    assert set(results) == {
        "st",
        "scl",
        "plcopen",
        "c:pgnn_ff",
        "c:pgnn_ff_f32",
        "casadi.external:pgnn_ff",
        "onnx",
        "onnx_block",
    }
    for r in results.values():
        assert r.mismatches == 0, r
        assert r.program_mismatches in (None, 0), r
    assert results["st"].max_rel_err <= 1e-5 and results["c:pgnn_ff"].max_rel_err <= 1e-12
    assert m["onnx"]["ort_vs_torch_rel"] <= 1e-6 and m["onnx"]["float16_vs_model_abs_pct"] > 0
    # a changed file is detected
    f = moved / "FB_PGNN_FF.st"
    f.write_text(f.read_text().replace("1.0 - 2.0", "1.0 - 2.00001", 1))
    with pytest.raises(ArtefactError, match="SHA-256"):
        replay(moved)


@pytest.mark.slow
def test_lreal_st_export_replays_at_1e_12(tmp_path):
    res = export(
        example_spec(ExampleKind.PGNN, seed=2),
        formats=[Format.ST, Format.SCL],
        out_dir=tmp_path / "o",
        precision="lreal",
    )
    (r_st, r_scl) = replay(res["out_dir"])
    assert r_st.max_rel_err <= 1e-12 and r_scl.max_rel_err <= 1e-12
    assert r_st.program_mismatches == 0 and r_scl.program_mismatches == 0


def test_uncertified_model_is_refused_unless_allowed(tmp_path, capsys):
    """Issue 15, check 4 (in-memory spec and a directory without artefact.json: the spec's global bound)."""
    spec = example_spec(ExampleKind.PGNN, seed=1, nn_gain=3.0)
    assert spec.contraction_bound() >= 1
    with pytest.raises(StabilityError, match=r"not certified.*--allow-uncertified"):
        export(spec, formats="st", out_dir=tmp_path / "a")
    assert not (tmp_path / "a").exists()
    with pytest.warns(ContractionWarning, match="not certified"):
        res = export(spec, formats="st", out_dir=tmp_path / "a", allow_uncertified=True)
    m = res["manifest"]
    assert m["model"]["contraction_warning"] is True and m["warnings"]
    assert m["certificate"]["certified"] is False and m["certificate"]["bound"] == pytest.approx(
        spec.contraction_bound()
    )
    model = _model_dir(tmp_path, spec)
    assert main(["export", str(model), "--format", "st", "--out", str(tmp_path / "b")]) == 2
    assert "--allow-uncertified" in capsys.readouterr().err and not (tmp_path / "b").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        status = main(["export", str(model), "--format", "st", "--out", str(tmp_path / "b"), "--allow-uncertified"])
    assert status == 0
    assert "WARNING: the pgnn model is not certified" in capsys.readouterr().err


def test_bad_inputs_leave_directory_untouched(tmp_path, capsys, monkeypatch):
    spec = example_spec(ExampleKind.PHYSICAL)
    out = tmp_path / "out"
    export(spec, formats="st", out_dir=out)
    before = _snapshot(out)
    with pytest.raises(ExportError, match="unknown export format"):
        export(spec, formats="st,pdf", out_dir=out, force=True)
    assert main(["export", str(_model_dir(tmp_path, spec)), "--format", "vhdl", "--out", str(out)]) == 2
    assert "unknown export format" in capsys.readouterr().err
    # a model artefact of the wrong format/version
    wrong = tmp_path / "wrong"
    wrong.mkdir()
    d = spec.to_dict()
    d["format"] = "pgnn-casadi/feedforward/0"
    (wrong / "feedforward.json").write_text(json.dumps(d))
    with pytest.raises(ArtefactError, match="re-train or re-export"):
        export(wrong, formats="all", out_dir=out, force=True)
    assert main(["export", str(wrong), "--out", str(out), "--force"]) == 2
    # unwritable location (root can write almost anywhere, but not into /proc)
    with pytest.raises(ExportError, match=r"cannot create a working directory|not writable"):
        export(spec, formats="st", out_dir="/proc/pgnn_codegen_test_out")
    # existing results are never overwritten without force
    with pytest.raises(OutputExistsError, match="--force"):
        export(spec, formats="st", out_dir=out)
    # a failure in the middle of the build (with force) leaves the old export as it was
    import pgnn_casadi.codegen._export as ex

    def boom(*a, **k):
        raise ExportError("simulated failure")

    monkeypatch.setattr(ex, "render_scl", boom)
    with pytest.raises(ExportError, match="simulated"):
        export(spec, formats="st,scl", out_dir=out, force=True)
    assert _snapshot(out) == before
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []  # no temp dirs left


@pytest.mark.slow
def test_cli_verify_roundtrip(tmp_path, capsys):
    model = _model_dir(tmp_path, example_spec(ExampleKind.PHYSICAL))
    out = tmp_path / "plc" / "physical"  # missing parents are created (the README tour's plc/pgnn)
    assert (
        main(["export", str(model), "--format", "st,plcopen", "--precision", "real", "--out", str(out), "--verify"])
        == 0
    )
    text = capsys.readouterr().out
    assert "FB_PHYSICAL_FF.st" in text and "mismatches=0" in text
    m = read_manifest(out)
    assert [p["unit"] for p in m["interface"]["inputs"]] == ["bar", "%", "1"]
    rows = np.array([r[:1] for r in m["test_vectors"]["sequence"]["rows"]], dtype=object)
    assert any(v == "NaN" for v in rows.ravel())  # invalid inputs are part of the vectors


def test_input_ranges_come_from_the_training_parameter_set(tmp_path, capsys):
    """A model trained for p_S = 100 bar gets a +-100 bar block (not the paper's 55 bar); the benchmark
    block gets [-p_S A_B, p_S A_A]; --pL-range overrides; a bad pair is refused."""
    import dataclasses

    from pgnn_casadi.feedforward import FeedforwardKind
    from pgnn_casadi.learn import TrainedModel, plant_record, save_model
    from pgnn_casadi.plant import paper_parameters

    ps = dataclasses.replace(paper_parameters(), p_S=100e5, name="p100")
    for kind, example in (
        (FeedforwardKind.PGNN, ExampleKind.PGNN),
        (FeedforwardKind.BENCHMARK_NN, ExampleKind.BENCHMARK_NN),
    ):
        spec = example_spec(example)
        tm = TrainedModel(kind, spec, {}, {}, {}, {})
        d = save_model(tm, tmp_path / f"m_{kind.value}", plant=plant_record(ps))
        assert json.loads((d / "artefact.json").read_text())["plant"]["p_S_Pa"] == 100e5
        res = export(d, formats="st", out_dir=tmp_path / f"st_{kind.value}")
        lim = res["manifest"]["interface"]["limits"]
        assert "p100" in lim["input_range_source"] and "100 bar" in lim["input_range_source"]
        if kind is FeedforwardKind.PGNN:  # F_ref / A_bar of the largest push p_S A_A
            assert lim["input_min"] == [-100.0]
            assert lim["input_max"] == [pytest.approx(100.0 * ps.A_A / ps.A_bar, rel=1e-12)]
        else:
            assert lim["input_min"][1] == pytest.approx(-100e5 * ps.A_B / 1e3)
            assert lim["input_max"][1] == pytest.approx(100e5 * ps.A_A / 1e3)
    d = tmp_path / f"m_{FeedforwardKind.PGNN.value}"
    assert main(["export", str(d), "--format", "st", "--pL-range=-80,80", "--out", str(tmp_path / "o")]) == 0
    assert read_manifest(tmp_path / "o")["interface"]["limits"]["input_max"] == [80.0]
    assert main(["export", str(d), "--format", "st", "--pL-range", "80", "--out", str(tmp_path / "o2")]) == 2
    assert "LO,HI" in capsys.readouterr().err and not (tmp_path / "o2").exists()
    # a spec without a training record keeps the paper's range
    res = export(
        _model_dir(tmp_path, example_spec(ExampleKind.PGNN), name="bare"), formats="st", out_dir=tmp_path / "bare_st"
    )
    assert res["manifest"]["interface"]["limits"]["input_max"] == [55.0]


def test_reserved_block_names_and_all_among_formats(tmp_path):
    from pgnn_casadi.codegen import ExportOptions

    for bad in ("int", "tanh", "exp", "REAL", "program"):
        with pytest.raises(ExportError, match="keyword or a C library function"):
            ExportOptions(name=bad)
    assert Format.parse("all,c") == Format.parse("all")


def test_more_bad_names_and_ranges():
    from pgnn_casadi.codegen import ExportOptions

    for bad in ("printf", "strlen", "malloc"):
        with pytest.raises(ExportError, match="C library function"):
            ExportOptions(name=bad)
    for bad in ("_x", "x__y"):
        with pytest.raises(ExportError, match="underscores"):
            ExportOptions(name=bad)
    for rng in ((-1e40, 1e40), (80.0, -80.0)):
        with pytest.raises(ExportError, match="give LO < HI, both finite and within"):
            ExportOptions(pL_range_bar=rng)
