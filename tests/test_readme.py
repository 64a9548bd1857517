"""The README is the short entry page: at most 200 lines, its two commands are the ones CI runs (issues 8, 12).

The manual, and the CLI reference generated from the parser, live in ``docs/`` (``tests/test_docs.py``).
"""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_readme_is_at_most_200_lines():
    n = len(README.splitlines())
    assert n <= 200, f"README.md has {n} lines; keep it to the pitch, the two commands, the tour, the table, links"


def test_readme_links_into_the_docs_resolve():
    links = re.findall(r"\]\(((?:docs/)[^)#\s]+)(?:#[^)]*)?\)", README)
    assert links, "README links to no docs page"
    missing = sorted({link for link in links if not (ROOT / link).is_file()})
    assert not missing, f"README links to missing files: {missing}"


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


def test_docs_show_the_same_two_commands():
    page = (ROOT / "docs" / "getting-started.md").read_text(encoding="utf-8")
    assert re.findall(r"```bash\n(python3 -m venv .*?)\n```", page) == _commands()
