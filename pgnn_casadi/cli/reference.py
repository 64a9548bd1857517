"""The CLI reference of the README, generated from the real parser.

``python -m pgnn_casadi.cli.reference README.md`` rewrites the block between the markers
``<!-- BEGIN CLI REFERENCE -->`` and ``<!-- END CLI REFERENCE -->``; the test suite checks that the
README's block equals :func:`cli_reference` (so the docs always match the options).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from ..cli import build_parser

__all__ = ["BEGIN", "END", "cli_reference", "update_readme"]

BEGIN = "<!-- BEGIN CLI REFERENCE -->"
END = "<!-- END CLI REFERENCE -->"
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


def update_readme(path: str | os.PathLike[str]) -> bool:
    """Rewrite the CLI block of a README; return True if it changed."""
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
    changed = update_readme(sys.argv[1] if len(sys.argv) > 1 else "README.md")
    print("updated" if changed else "unchanged")
