"""Issue 15 at the export: certificates (check 4) and model directories checked on load (check 6).

The certificate is computed at training time and stored in ``artefact.json``; here it is written
into a saved model directory the way the trainer stores it, so that the export's handling is
tested independently of the training.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

from pgnn_casadi.cli import main
from pgnn_casadi.codegen import ExampleKind, example_spec, export, load_model_dir, read_manifest
from pgnn_casadi.errors import ArtefactError, ContractionWarning, StabilityError
from pgnn_casadi.feedforward import FeedforwardKind
from pgnn_casadi.learn import TrainedModel, load_model, plant_record, save_model
from pgnn_casadi.plant import paper_parameters

KIND = {ExampleKind.PGNN: FeedforwardKind.PGNN, ExampleKind.BENCHMARK_NN: FeedforwardKind.BENCHMARK_NN}


def _saved(tmp_path: Path, name: str = "m", *, example=ExampleKind.PGNN, **kw) -> Path:
    spec = example_spec(example, seed=1, **kw)
    tm = TrainedModel(KIND[example], spec, {}, {}, {"val_mse": 0.01}, {})
    return save_model(tm, tmp_path / name, plant=plant_record(paper_parameters()))


def _edit(d: Path, **changes) -> None:
    p = d / "artefact.json"
    meta = json.loads(p.read_text())
    for k, v in changes.items():
        if v is ...:
            meta.pop(k, None)
        else:
            meta[k] = v
    p.write_text(json.dumps(meta))


PA = paper_parameters()
BOX = {"pL_ref": [-PA.p_S - 1.0, PA.p_S * PA.A_A / PA.A_bar + 1.0], "u_prev": [0.0, 30.0]}  # the block's ranges (Pa, %)


def test_the_artefact_certificate_decides_and_lands_in_the_manifest(tmp_path, capsys):
    d = _saved(tmp_path)
    cert = {"bound": 0.62, "sampled_max": 0.41, "box": BOX, "method": "guard + interval bound"}
    _edit(d, certificate=cert)
    res = export(d, formats="st", out_dir=tmp_path / "ok")
    c = read_manifest(tmp_path / "ok")["certificate"]
    assert c["bound"] == 0.62 and c["sampled_max"] == 0.41 and c["method"] == "guard + interval bound"
    assert c["source"] == "artefact.json" and c["certified"] is True and c["covers_block"] is True
    assert c["box"] == BOX and res["manifest"]["model"]["contraction_warning"] is False
    # a certificate above 1 refuses the export although the spec's global bound is below 1
    assert example_spec(ExampleKind.PGNN, seed=1).contraction_bound() < 1
    _edit(d, certificate={**cert, "bound": 1.3, "sampled_max": 0.9})
    assert main(["export", str(d), "--format", "st", "--out", str(tmp_path / "no")]) == 2
    err = capsys.readouterr().err
    assert "not certified" in err and "1.3" in err and "artefact.json" in err and "--allow-uncertified" in err
    assert not (tmp_path / "no").exists()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert main(["export", str(d), "--format", "st", "--out", str(tmp_path / "no"), "--allow-uncertified"]) == 0
    m = read_manifest(tmp_path / "no")
    assert m["certificate"]["certified"] is False and m["model"]["contraction_warning"] is True
    # a box narrower than the block's input range is reported (not certified there)
    _edit(d, certificate={**cert, "box": {"pL_ref": [-20e5, 20e5], "u_prev": [0.0, 30.0]}})
    with pytest.warns(ContractionWarning, match="does not cover"):
        res = export(d, formats="st", out_dir=tmp_path / "narrow")
    assert res["manifest"]["certificate"]["covers_block"] is False


def test_the_output_range_is_the_u_interval_of_the_certified_box(tmp_path):
    """The trainer's format (learn.InputBox.to_dict: pL_Pa, u_pct): the clip of the output is the box's
    u interval (within the spec's u_min/u_max), so the block stays where the bound holds."""
    d = _saved(tmp_path)
    box = {"pL_Pa": BOX["pL_ref"], "u_pct": [2.0, 25.0]}
    _edit(d, certificate={"bound": 0.6, "sampled_max": 0.3, "box": box, "method": "ibp-bisection (12 boxes)"})
    res = export(d, formats="st", out_dir=tmp_path / "o")
    lim = res["manifest"]["interface"]["limits"]
    assert (lim["u_min_pct"], lim["u_max_pct"]) == (2.0, 25.0) and "certificate" in lim["u_range_source"]
    assert res["manifest"]["certificate"]["covers_block"] is True
    _edit(d, certificate={"bound": 0.6, "sampled_max": 0.3, "box": {**box, "u_pct": [-5.0, 40.0]}, "method": "m"})
    lim = export(d, formats="st", out_dir=tmp_path / "o2")["manifest"]["interface"]["limits"]
    assert (lim["u_min_pct"], lim["u_max_pct"]) == (0.0, 30.0)  # the example's u_min/u_max


def test_benchmark_and_certified_models_need_no_flag(tmp_path):
    d = _saved(tmp_path, "b", example=ExampleKind.BENCHMARK_NN)
    assert read_manifest(export(d, formats="st", out_dir=tmp_path / "o")["out_dir"])["certificate"] is None
    res = export(example_spec(ExampleKind.PGNN, seed=1), formats="st", out_dir=tmp_path / "p")
    assert res["manifest"]["certificate"]["certified"] is True
    assert "contraction_bound" in res["manifest"]["certificate"]["source"]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"format": "pgnn-casadi/model/2"}, "model format 'pgnn-casadi/model/2'.*reads 'pgnn-casadi/model/1'"),
        ({"format": ...}, "no format tag"),
        ({"kind": ...}, "no model kind"),
        ({"kind": "nn"}, "says kind 'nn', feedforward.json holds a 'pgnn' model"),
        ({"kind": "transformer"}, "unknown model kind 'transformer'"),
        ({"plant": {"params": "paper", "p_S_Pa": 5.5e6}}, "plant record is incomplete.*A_A_m2"),
        ({"plant": {**plant_record(PA), "A_bar_m2": 1e-3}}, "A_bar_m2 = 0.001 is not"),
        ({"plant": {**plant_record(PA), "p_S_Pa": -1.0}}, "p_S_Pa=-1.0"),
        ({"certificate": {"bound": 0.5}}, "certificate lacks sampled_max, box, method"),
        ({"certificate": {"bound": "small", "sampled_max": None, "box": {}, "method": "m"}}, "bound 'small'"),
        ({"certificate": {"bound": 0.5, "sampled_max": 0.9, "box": {}, "method": "m"}}, "sampled_max 0.9"),
    ],
)
def test_malformed_model_directories_give_clear_errors(tmp_path, capsys, change, message):
    """Issue 15, check 6: each of these exported with exit 0 before (a partial plant narrowed the
    clamp from 73.8 to 55 bar); now load_model refuses them, naming the file and the fix."""
    d = _saved(tmp_path)
    _edit(d, **change)
    with pytest.raises(ArtefactError, match=message):
        load_model(d)
    with pytest.raises(ArtefactError, match=message):
        load_model_dir(d)
    assert main(["export", str(d), "--format", "st", "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "artefact.json" in err and "Traceback" not in err and not (tmp_path / "out").exists()


def test_a_complete_plant_record_gives_the_full_pressure_range(tmp_path):
    d = _saved(tmp_path)
    lim = export(d, formats="st", out_dir=tmp_path / "o")["manifest"]["interface"]["limits"]
    assert lim["input_max"][0] == pytest.approx(55.0 * PA.A_A / PA.A_bar) and lim["input_max"][0] > 73
    # an empty record is the documented "no training record": the paper's range, said so
    _edit(d, plant={})
    lim = export(d, formats="st", out_dir=tmp_path / "o2")["manifest"]["interface"]["limits"]
    assert lim["input_max"] == [55.0] and "defaults" in lim["input_range_source"]
    assert np.isfinite(lim["u_max_pct"])


def test_refusal_needs_no_model_file_other_than_the_spec(tmp_path):
    bad = example_spec(ExampleKind.PGNN, seed=1, nn_gain=3.0)
    with pytest.raises(StabilityError):
        export(bad, formats="c", out_dir=tmp_path / "c")


def test_the_trainers_exact_box_covers_the_block(tmp_path):
    """The trainer's box is exactly the block's clamp (learn.admissible_pL, in Pa); the block's limits
    are in bar: the comparison must not fail on the unit's rounding (a negative lower end included)."""
    from pgnn_casadi.learn import admissible_pL

    d = _saved(tmp_path)
    box = {"pL_Pa": list(admissible_pL(PA)), "u_pct": [2.0, 25.0]}
    _edit(d, certificate={"bound": 0.6, "sampled_max": 0.3, "box": box, "method": "ibp-bisection (1 boxes)"})
    with warnings.catch_warnings():
        warnings.simplefilter("error", ContractionWarning)
        res = export(d, formats="st", out_dir=tmp_path / "o")
    assert res["manifest"]["certificate"]["covers_block"] is True
