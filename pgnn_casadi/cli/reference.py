"""The CLI reference of the manual (``docs/reference/cli.md``), generated from the real parser.

``python -m pgnn_casadi.cli.reference [PAGE]`` rewrites the block between the markers
``<!-- BEGIN CLI REFERENCE -->`` and ``<!-- END CLI REFERENCE -->`` of ``PAGE`` (default
``docs/reference/cli.md``, relative to the current directory: run it from the repository's top);
the test suite checks that the page's block equals :func:`cli_reference` (so the docs always match
the options).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..cli import build_parser

__all__ = ["BEGIN", "DEFAULT_PAGE", "END", "cli_reference", "update_page"]

BEGIN = "<!-- BEGIN CLI REFERENCE -->"
END = "<!-- END CLI REFERENCE -->"
#: The page that holds the reference, relative to the repository's top.
DEFAULT_PAGE = "docs/reference/cli.md"
_WIDTH = "100"


def cli_reference() -> str:
    """Markdown with the ``--help`` text of ``pgnn-fit`` and of every subcommand (100 columns)."""
    old = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = _WIDTH
    try:
        parser = build_parser()
        parts = ["### `pgnn-fit --help`", "", "```text", parser.format_help().rstrip(), "```", ""]
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        for name, p in sub.choices.items():
            parts += [f"### `pgnn-fit {name} --help`", "", "```text", p.format_help().rstrip(), "```", ""]
    finally:
        if old is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = old
    return "\n".join(parts)


def update_page(path: str | os.PathLike[str] = DEFAULT_PAGE) -> bool:
    """Rewrite the CLI block of a Markdown page; return True if it changed."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    if BEGIN not in text or END not in text:
        raise SystemExit(f"{path}: markers {BEGIN} / {END} not found")
    head, rest = text.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    new = f"{head}{BEGIN}\n{cli_reference()}\n{END}{tail}"
    if new != text:
        path.write_text(new, encoding="utf-8")
        return True
    return False


if __name__ == "__main__":  # pragma: no cover
    changed = update_page(sys.argv[1] if len(sys.argv) > 1 else DEFAULT_PAGE)
    print("updated" if changed else "unchanged")
