"""The manual in ``docs/`` (issue 12, part 4): every section of the old README has a home, the CLI
reference matches the parser, and ``mkdocs build --strict`` passes.

The README was the whole manual until commit 6c2d4c5; its sections moved to the pages below. The
table is the contract: removing a section from its page, or renaming its heading, fails here.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from pgnn_casadi.cli import SUBCOMMANDS, build_parser
from pgnn_casadi.cli.reference import BEGIN, DEFAULT_PAGE, END, cli_reference

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
OLD_README = "6c2d4c5"

#: Every heading of the README of commit 6c2d4c5 (level, text) -> (page under docs/, heading there).
HOMES: dict[tuple[int, str], tuple[str, str]] = {
    (1, "pgnn-casadi"): ("index.md", "pgnn-casadi"),
    (2, "The two commands"): ("getting-started.md", "The two commands"),
    (2, "Five-minute tour"): ("getting-started.md", "Tour"),
    (2, "How the toolkit is organised"): ("architecture.md", "How the toolkit is organised"),
    (2, "File formats"): ("formats/index.md", "File formats"),
    (3, "Parameter file (TOML)"): ("formats/parameter-file.md", "Parameter file (TOML)"),
    (3, "Valve table (CSV)"): ("formats/valve-table.md", "Valve table (CSV)"),
    (3, "Experiment log (CSV)"): ("formats/experiment-log.md", "Experiment log (CSV)"),
    (3, "Bringing a rig's PLC trace into the log format"): (
        "formats/experiment-log.md",
        "Bringing a rig's PLC trace into the log format",
    ),
    (3, "PGNN data set and benchmark table"): (
        "formats/training-data.md",
        "Training data: PGNN data set and benchmark table",
    ),
    (3, "Model directory"): ("formats/model-directory.md", "Model directory"),
    (2, "The plant model"): ("plant-model.md", "The plant model"),
    (3, "Simulator"): ("guides/simulation.md", "Simulator"),
    (2, "Identification (Sec. 2.1.1): `pgnn-fit identify`"): (
        "guides/identification.md",
        "Identification (Sec. 2.1.1): `pgnn-fit identify`",
    ),
    (3, "Command line"): ("guides/identification.md", "Command line"),
    (3, "Job file (contract)"): ("formats/identification-job.md", "Job file (contract)"),
    (4, "Experiment kinds"): ("formats/identification-job.md", "Experiment kinds"),
    (4, "Initial states"): ("formats/identification-job.md", "Initial states"),
    (4, "Noise levels and weighting"): ("formats/identification-job.md", "Noise levels and weighting"),
    (3, "Method (and why)"): ("guides/identification.md", "Method (and why)"),
    (3, "Uncertainty, identifiability and what to do about it"): (
        "guides/identification.md",
        "Uncertainty, identifiability and what to do about it",
    ),
    (3, "Outputs"): ("formats/identification-results.md", "Outputs"),
    (3, "Errors (a bad job writes nothing)"): ("guides/identification.md", "Errors (a bad job writes nothing)"),
    (3, "Python API"): ("guides/identification.md", "Python API"),
    (3, "The example campaign (`identification/paper_rig/`)"): (
        "guides/identification.md",
        "The example campaign (`identification/paper_rig/`)",
    ),
    (3, "Speed"): ("guides/identification.md", "Speed"),
    (3, "Limits of the identification"): ("guides/identification.md", "Limits of the identification"),
    (2, "Reduced model and discrete inverse (Secs. 2.1.3, 2.2)"): (
        "guides/reduced-model.md",
        "Reduced model and discrete inverse (Secs. 2.1.3, 2.2)",
    ),
    (2, "Learning the feedforward (Sec. 3.1)"): ("guides/learning.md", "Learning the feedforward (Sec. 3.1)"),
    (2, "Closed loop (Sec. 3.2)"): ("guides/closed-loop.md", "Closed loop (Sec. 3.2)"),
    (2, "Benchmarks"): ("benchmarks.md", "Benchmarks"),
    (2, "Limits"): ("limits.md", "Limits"),
    (2, "CLI reference"): ("reference/cli.md", "CLI reference"),
    **{
        (3, f"`pgnn-fit {cmd}--help`"): ("reference/cli.md", f"`pgnn-fit {cmd}--help`")
        for cmd in (
            "",
            *(
                f"{c} "
                for c in ("simulate", "identify", "linearize", "dataset", "train", "closed-loop", "export", "reproduce")
            ),
        )
    },
}


def headings(text: str) -> list[tuple[int, str]]:
    """``(level, text)`` of the Markdown headings of ``text``, outside fenced code."""
    out, fence = [], False
    for line in text.splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and (m := re.match(r"(#{1,6}) (.+?)\s*$", line)):
            out.append((len(m[1]), m[2]))
    return out


def test_the_table_lists_every_heading_of_the_old_readme():
    """The table above is the old README's heading list (checked against git where it is available)."""
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    res = subprocess.run(
        ["git", "show", f"{OLD_README}:README.md"], cwd=ROOT, capture_output=True, text=True, check=False
    )
    if res.returncode != 0:
        pytest.skip(f"commit {OLD_README} is not in this clone ({res.stderr.strip()})")
    assert sorted(set(headings(res.stdout))) == sorted(HOMES)


@pytest.mark.parametrize("old", list(HOMES), ids=[h for _, h in HOMES])
def test_every_section_of_the_old_readme_has_a_home(old: tuple[int, str]):
    page, heading = HOMES[old]
    path = DOCS / page
    assert path.is_file(), f"{old[1]!r} should live in docs/{page}, which does not exist"
    found = [h for _, h in headings(path.read_text(encoding="utf-8"))]
    assert heading in found, f"{old[1]!r} should be the section {heading!r} of docs/{page}; it has {found}"


def test_cli_reference_matches_the_parser():
    page = (ROOT / DEFAULT_PAGE).read_text(encoding="utf-8")
    block = page.split(BEGIN, 1)[1].split(END, 1)[0].strip()
    assert block == cli_reference().strip(), (
        f"{DEFAULT_PAGE} is stale: run `python -m pgnn_casadi.cli.reference` from the repository's top"
    )


def test_help_texts_show_no_argparse_escapes():
    # argparse %-formats option help but not descriptions: a "%%" there reaches the user verbatim
    text = cli_reference()
    assert "%%" not in text, [line for line in text.splitlines() if "%%" in line]


def test_every_subcommand_and_option_is_in_the_cli_reference():
    page = (ROOT / DEFAULT_PAGE).read_text(encoding="utf-8")
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert {n.replace("_", "-") for n in SUBCOMMANDS} <= set(sub.choices) | {"closed-loop"}
    for name, p in sub.choices.items():
        assert f"pgnn-fit {name} --help" in page
        for action in p._actions:
            for opt in action.option_strings:
                assert opt in page, f"{name} {opt} missing from {DEFAULT_PAGE}"


def _nav_pages(config: str) -> list[str]:
    return re.findall(r"^\s*-\s(?:[^:\n]+:\s)?([\w./-]+\.(?:md|ipynb))\s*$", config, flags=re.M)


def test_every_page_is_in_the_nav_and_every_nav_entry_exists():
    pages = _nav_pages((ROOT / "mkdocs.yml").read_text(encoding="utf-8"))
    outside = {p for p in pages if p.startswith(("notebooks/", "results/"))}  # added by docs/_tools/hooks.py
    for p in outside:
        assert (ROOT / p).is_file(), f"mkdocs.yml lists {p}, which does not exist"
    for p in set(pages) - outside:
        assert (DOCS / p).is_file(), f"mkdocs.yml lists docs/{p}, which does not exist"
    on_disk = {p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md") if "_tools" not in p.parts}
    assert on_disk <= set(pages), f"pages missing from the nav of mkdocs.yml: {sorted(on_disk - set(pages))}"


@pytest.mark.slow
def test_mkdocs_build_strict(tmp_path: Path):
    """``mkdocs build --strict`` passes, and the API pages show every name each subpackage exports."""
    for module in ("mkdocs", "material", "mkdocstrings_handlers.python", "mkdocs_jupyter"):
        if importlib.util.find_spec(module) is None:
            pytest.skip(f"{module} is not installed: pip install -e '.[docs]' to build the docs")
    site = tmp_path / "site"
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    res = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        check=False,
    )
    assert res.returncode == 0, res.stderr[-4000:]
    # no Sphinx role left unconverted anywhere (docs/_tools/sphinx_roles.py)
    left = [
        str(p.relative_to(site))
        for p in site.rglob("*.html")
        if re.search(r":(?:class|func|meth|attr|mod|data):`", p.read_text(encoding="utf-8"))
    ]
    assert not left, f"Sphinx roles rendered verbatim in {left}"
    # every name of each subpackage's __all__ has an entry (griffe follows the lazy TYPE_CHECKING re-exports)
    api = site / "reference" / "api"
    for page in sorted(p.name for p in api.iterdir() if p.is_dir()):
        module = "pgnn_casadi" if page == "pgnn_casadi" else f"pgnn_casadi.{page}"
        ids = set(re.findall(r'id="([^"]+)"', (api / page / "index.html").read_text(encoding="utf-8")))
        names = getattr(importlib.import_module(module), "__all__", ())
        if page == "plots":  # rendered per public module: pgnn_casadi.plots.<stage>.<name>
            missing = [n for n in names if not any(i.endswith(f".{n}") for i in ids)]
        else:
            missing = [n for n in names if f"{module}.{n}" not in ids]
        assert not missing, f"docs/reference/api/{page}.md does not show {missing}"
