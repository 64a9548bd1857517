"""MkDocs hooks of the pgnn-casadi manual (loaded by ``mkdocs.yml``, ``hooks:``).

Two directories at the top of the repository are shown in the site without copying or symlinking
them into ``docs/``; :func:`on_files` adds their files:

* ``notebooks/*.ipynb`` as ``notebooks/...``: mkdocs-jupyter renders them with ``execute: false``
  (they are committed without outputs; ``tests/test_notebooks.py`` executes them);
* ``results/REPORT.md`` and the figures beside and below it (``ideal/``) as ``results/...``: the report of the committed
  ``pgnn-fit reproduce`` run, which the guides quote.
"""

from __future__ import annotations

from pathlib import Path

from mkdocs.config.defaults import MkDocsConfig
from mkdocs.plugins import event_priority
from mkdocs.structure.files import File, Files

ROOT = Path(__file__).resolve().parents[2]


def _outside_files() -> list[Path]:
    return [
        *sorted((ROOT / "notebooks").glob("*.ipynb")),
        ROOT / "results" / "REPORT.md",
        *sorted(p for p in (ROOT / "results").rglob("*.png") if "artefacts" not in p.parts),
    ]


@event_priority(100)  # before mkdocs-jupyter, which turns .ipynb files into pages
def on_files(files: Files, config: MkDocsConfig) -> Files:
    for path in _outside_files():
        if path.is_file():
            files.append(
                File(
                    path.relative_to(ROOT).as_posix(),
                    src_dir=str(ROOT),
                    dest_dir=config.site_dir,
                    use_directory_urls=config.use_directory_urls,
                )
            )
    return files
