"""The README documents every CLI option exactly, and its two commands are the ones CI runs (issue 8)."""

from __future__ import annotations

import re
from pathlib import Path

from pgnn_casadi.cli import SUBCOMMANDS, build_parser
from pgnn_casadi.cli.reference import BEGIN, END, cli_reference

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_cli_reference_matches_the_parser():
    block = README.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert block == cli_reference().strip(), (
        "README's CLI reference is stale: run `python -m pgnn_casadi.cli.reference README.md`"
    )


def test_every_subcommand_and_option_is_in_the_readme():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert {n.replace("_", "-") for n in SUBCOMMANDS} <= set(sub.choices) | {"closed-loop"}
    for name, p in sub.choices.items():
        assert f"pgnn-fit {name} --help" in README
        for action in p._actions:
            for opt in action.option_strings:
                assert opt in README, f"{name} {opt} missing from the README"


def _commands() -> list[str]:
    return re.findall(r"```bash\n(python3 -m venv .*?)\n```", README)


def test_two_setup_commands_install_torch_first():
    cmds = _commands()
    assert len(cmds) == 2
    for c in cmds:
        assert c.index("pip install torch==2.13.0") < c.index('pip install -e ".[dev]"')
    assert "pgnn-fit reproduce" in cmds[0]
    assert "pytest" in cmds[1]


def test_ci_runs_the_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    assert _commands()[1] in ci
