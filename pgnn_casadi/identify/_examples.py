"""Shipped example campaigns, copied out of the installed package (``pgnn-fit example NAME DIR``)."""

from __future__ import annotations

import enum
import os
import shutil
from importlib import resources
from pathlib import Path

from ..files import OutputDir

__all__ = ["Example", "copy_example"]

#: What an example directory hands over (the checkout's scripts beside the campaign are not shipped).
_SHIPPED_SUFFIXES = (".csv", ".toml", ".md")


class Example(enum.Enum):
    """The shipped examples (values are the CLI names)."""

    #: The virtual-rig identification campaign of ``identification/paper_rig``: ten valve steps from
    #: rest (+-5 .. 30 %) and a blocked-piston test, with ``job.toml`` and ``job_steps.toml``.
    PAPER_RIG = "paper-rig"

    @property
    def directory(self) -> str:
        return self.value.replace("-", "_")


def copy_example(example: Example, out: str | os.PathLike[str], *, force: bool = False) -> Path:
    """Copy a shipped example into ``out`` (published whole, like every output); return ``out``.

    The job files refer to their logs by relative paths, so the copy runs anywhere:
    ``pgnn-fit identify OUT/job.toml --out fit``.

    Examples
    --------
    >>> import tempfile
    >>> d = copy_example(Example.PAPER_RIG, Path(tempfile.mkdtemp()) / "campaign")
    >>> sorted(p.name for p in d.glob("*.toml"))
    ['job.toml', 'job_steps.toml']
    """
    source = resources.files("pgnn_casadi.examples") / example.directory
    with OutputDir(out, force=force) as od:
        for item in sorted(source.iterdir(), key=lambda p: p.name):
            if item.is_file() and item.name.endswith(_SHIPPED_SUFFIXES):
                with resources.as_file(item) as path:
                    shutil.copyfile(path, od.path / item.name)
    return od.target
