"""Reading the user's text files (parameter TOML, valve tables, logs, benchmark tables, jobs)."""

from __future__ import annotations

from pathlib import Path

from .errors import InputFileError

__all__ = ["read_user_text"]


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
            f"as UTF-8 (e.g. \"CSV UTF-8\" in a spreadsheet) or remove the non-ASCII characters"
        ) from None
