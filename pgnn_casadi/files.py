"""Files of the user: reading their text files, writing outputs without ever losing earlier ones.

Three helpers every stage uses: :func:`read_user_text` (UTF-8 text with an optional byte-order mark),
:func:`atomic_write_text` (one file, complete or not at all) and :func:`check_output_dir` (refusing an
output directory whose replacement would destroy inputs).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from pathlib import Path

from .errors import ConfigurationError, InputFileError, OutputExistsError

__all__ = ["atomic_write_text", "check_output_dir", "read_user_text"]


def read_user_text(path: Path, what: str, error: type[InputFileError] = InputFileError) -> str:
    """The text of a UTF-8 file, with a leading byte-order mark removed.

    Spreadsheet programs write "CSV UTF-8" with a BOM, which would otherwise become part of the
    first column name. A file in another encoding raises ``error`` naming the file, the offending
    byte and the fix.

    Examples
    --------
    >>> import tempfile, os
    >>> p = Path(tempfile.mkdtemp()) / "t.csv"
    >>> _ = p.write_bytes(b"\\xef\\xbb\\xbfu_pct,dp_bar\\n")
    >>> read_user_text(p, "valve table")
    'u_pct,dp_bar\\n'
    >>> _ = p.write_bytes("# 50 \\u00b0C\\n".encode("latin-1"))
    >>> try:
    ...     read_user_text(p, "valve table")
    ... except InputFileError as exc:
    ...     print(str(exc).split(": ", 1)[1][:40])
    not UTF-8 text (byte 0xb0 at offset 5);
    """
    data = path.read_bytes()
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise error(
            f"{what} {path}: not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start}); save it "
            f'as UTF-8 (e.g. "CSV UTF-8" in a spreadsheet) or remove the non-ASCII characters'
        ) from None


def atomic_write_text(path: str | os.PathLike[str], text: str, *, force: bool = False) -> Path:
    """Write ``text`` to ``path`` atomically; refuse to replace an existing file unless ``force``.

    The text goes to a temporary file in the same directory that is renamed over the target only
    when complete, so a failed or refused write leaves an earlier file intact.

    Raises
    ------
    OutputExistsError
        If ``path`` exists and ``force`` is false.
    """
    path = Path(path)
    if path.exists() and not force:
        raise OutputExistsError(f"{path} exists; refusing to overwrite it (use --force / force=True)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            fh.write(text)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp creates 0600; give the file the usual permissions
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def check_output_dir(
    out: str | os.PathLike[str], *, inputs: Iterable[str | os.PathLike[str]] = (), option: str = "--out"
) -> None:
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
        raise ConfigurationError(
            f"{option} {o}: is an existing file, not a directory; the output is a "
            f"directory that replaces what is there. Choose a new directory name"
        )
    ro = o.resolve()
    cwd = Path.cwd().resolve()
    if ro == cwd or ro in cwd.parents:
        raise ConfigurationError(
            f"{option} {o}: is the current directory or one of its parents, which "
            f"would be replaced as a whole; choose a new subdirectory (e.g. "
            f"{option} results_new)"
        )
    for p in inputs:
        rp = Path(p).resolve()
        if rp == ro or ro in rp.parents:
            rel = rp.relative_to(ro) if rp != ro else rp.name
            raise ConfigurationError(
                f"{option} {o}: holds the input {rel}; replacing it would delete the input. Choose another {option}"
            )
