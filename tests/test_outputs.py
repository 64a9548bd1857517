"""Output directories are replaced as a whole: no command may replace its own inputs or the cwd."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from pgnn_casadi.cli import main
from pgnn_casadi.plant import PAPER_VALVE_CSV

CAMPAIGN = Path(__file__).resolve().parents[1] / "identification" / "paper_rig"


@pytest.fixture()
def campaign(tmp_path, monkeypatch) -> Path:
    d = tmp_path / "camp"
    shutil.copytree(CAMPAIGN, d)
    monkeypatch.chdir(d)
    return d


def _snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(
    ("out", "message"),
    [
        (".", "is the current directory"),
        ("..", "is the current directory or one of its parents"),
        ("step_p05.csv", "is an existing file, not a directory"),
    ],
)
def test_identify_refuses_outputs_that_would_delete_inputs(campaign, capsys, out, message) -> None:
    before = _snapshot(campaign.parent)
    assert main(["identify", "job.toml", "--out", out, "--force"]) == 2
    assert message in capsys.readouterr().err
    assert _snapshot(campaign.parent) == before  # nothing deleted, nothing written


def test_outputs_holding_an_input_are_refused(campaign, capsys, monkeypatch) -> None:
    before = _snapshot(campaign.parent)
    monkeypatch.chdir(campaign.parent)
    assert main(["identify", str(campaign / "job.toml"), "--out", str(campaign), "--force"]) == 2
    assert "holds the input job.toml" in capsys.readouterr().err
    assert main(["train", "physical", "--data", "camp/step_p05.csv", "--out", "camp", "--force"]) == 2
    assert "holds the input step_p05.csv" in capsys.readouterr().err
    assert main(["train", "physical", "--data", "camp/step_p05.csv", "--out", ".", "--force"]) == 2
    assert "is the current directory or one of its parents" in capsys.readouterr().err
    assert main(["reproduce", "--quick", "--out", ".", "--force"]) == 2
    assert _snapshot(campaign.parent) == before


def test_identify_keeps_its_parameter_file_and_valve_table(campaign, capsys, monkeypatch) -> None:
    """A job whose params (and that file's valve table) sit in --out: refused, both files kept."""
    pdir = campaign / "pdir"
    pdir.mkdir()
    shutil.copy(PAPER_VALVE_CSV, pdir / "v.csv")
    (pdir / "p.toml").write_text('base = "paper"\n[valve]\ntable = "v.csv"\n', encoding="utf-8")
    job = (campaign / "job.toml").read_text(encoding="utf-8").replace('params = "paper"', 'params = "pdir/p.toml"')
    (campaign / "jp.toml").write_text(job, encoding="utf-8")
    before = _snapshot(pdir)
    assert main(["identify", "jp.toml", "--out", "pdir", "--force", "--quiet", "--no-plots"]) == 2
    assert "holds the input p.toml" in capsys.readouterr().err
    assert _snapshot(pdir) == before


def test_simulate_refuses_to_overwrite_its_input(tmp_path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "--config", "free", "--duration", "0.05", "--out", "in.csv"]) == 0
    before = (tmp_path / "in.csv").read_bytes()
    assert main(["simulate", "--config", "free", "--input", "in.csv", "--out", "in.csv", "--force"]) == 2
    assert "is the --input file" in capsys.readouterr().err
    assert (tmp_path / "in.csv").read_bytes() == before
