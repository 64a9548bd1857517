"""Refusing output directories whose replacement would destroy inputs (shared by every command)."""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

from .errors import ConfigurationError

__all__ = ["check_output_dir"]


def check_output_dir(out: str | os.PathLike[str], *, inputs: Iterable[str | os.PathLike[str]] = (),
                     option: str = "--out") -> None:
    """Raise :class:`~pgnn_casadi.errors.ConfigurationError` if replacing ``out`` would lose data.

    Output directories are replaced as a whole (``--force``), so ``out`` must not be an existing
    file, the current directory or one of its parents, or a directory holding one of ``inputs``
    (the job, logs, data or model the command reads). Checked before any work is done.

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> check_output_dir(d / "fit", inputs=[d / "job.toml"])  # a new subdirectory: fine
    >>> try:
    ...     check_output_dir(d, inputs=[d / "job.toml"])
    ... except ConfigurationError as exc:
    ...     print(str(exc).split(": ", 1)[1][:45])
    holds the input job.toml; replacing it would
    """
    o = Path(out)
    if o.exists() and not o.is_dir():
        raise ConfigurationError(f"{option} {o}: is an existing file, not a directory; the output is a "
                                 f"directory that replaces what is there. Choose a new directory name")
    ro = o.resolve()
    cwd = Path.cwd().resolve()
    if ro == cwd or ro in cwd.parents:
        raise ConfigurationError(f"{option} {o}: is the current directory or one of its parents, which "
                                 f"would be replaced as a whole; choose a new subdirectory (e.g. "
                                 f"{option} results_new)")
    for p in inputs:
        rp = Path(p).resolve()
        if rp == ro or ro in rp.parents:
            rel = rp.relative_to(ro) if rp != ro else rp.name
            raise ConfigurationError(f"{option} {o}: holds the input {rel}; replacing it would delete "
                                     f"the input. Choose another {option}")
