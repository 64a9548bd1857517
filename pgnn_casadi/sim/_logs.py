"""The experiment-log CSV format and the :class:`Trajectory` value that carries it in memory.

Format (one experiment per file)::

    # config: free                 <- optional "# key: value" metadata lines first
    # fs_hz: 1000
    t_s,u_pct,x_mm,v_mm_s,pA_bar,pB_bar
    0.000,14,0.0,0.0,5.0,5.0
    ...

* ``t_s`` is required and strictly increasing; ``u_pct`` (valve opening, %) is required.
* Optional known columns: ``x_mm`` (from the stroke midpoint), ``v_mm_s``, ``pA_bar``,
  ``pB_bar`` (absolute), ``F_ext_N``, ``F_ref_N``, ``F_N``, ``v2_mm_s``, and the rig's ``pA2_bar``,
  ``pB2_bar``, ``u2_pct``, ``F2_N``. Unknown columns are kept and ignored.
* Every value is a finite number; column names carry the unit.

Examples
--------
>>> import numpy as np
>>> tr = Trajectory.from_si(np.arange(3) * 1e-3, {"u": np.full(3, 14.0), "x": np.zeros(3)})
>>> tr.columns
('u_pct', 'x_mm')
>>> tr.si("x").tolist()
[0.0, 0.0, 0.0]
"""

from __future__ import annotations

import dataclasses
import io
import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from ..errors import LogFormatError, delimiter_hint
from ..files import atomic_write_text, read_user_text

__all__ = [
    "CHANNELS",
    "Channel",
    "Trajectory",
    "channel_for",
    "read_log",
    "write_log",
]


@dataclasses.dataclass(frozen=True)
class Channel:
    """A known log column: ``column = si_value * num / den`` (exact integer factors).

    Conversions multiply or divide by the integer factor, never by an inexact decimal such as
    1e-5, so ``5 bar`` is exactly ``500000.0 Pa`` and back.
    """

    column: str
    si_name: str
    unit: str
    num: int
    den: int
    description: str

    @property
    def scale(self) -> float:
        """``column / si_value``."""
        return self.num / self.den

    def to_log(self, si: np.ndarray | float) -> np.ndarray | float:
        """SI value(s) in the column's unit."""
        return si * self.num / self.den if self.num != 1 else si / self.den

    def to_si(self, value: np.ndarray | float) -> np.ndarray | float:
        """Column value(s) in SI."""
        return value * self.den / self.num if self.den != 1 else value / self.num


def _ch(column: str, si_name: str, unit: str, factor: str, description: str) -> Channel:
    num, den = (int(v) for v in factor.split("/"))
    return Channel(column, si_name, unit, num, den, description)


CHANNELS: tuple[Channel, ...] = (
    _ch("t_s", "t", "s", "1/1", "time"),
    _ch("u_pct", "u", "%", "1/1", "valve opening command of the (force-controlled) cylinder"),
    _ch("x_mm", "x", "mm", "1000/1", "piston position from the stroke midpoint"),
    _ch("v_mm_s", "v", "mm/s", "1000/1", "piston velocity"),
    _ch("pA_bar", "pA", "bar", "1/100000", "piston-side chamber pressure, absolute"),
    _ch("pB_bar", "pB", "bar", "1/100000", "rod-side chamber pressure, absolute"),
    _ch("F_ext_N", "F_ext", "N", "1/1", "external (material / load) force"),
    _ch("F_ref_N", "F_ref", "N", "1/1", "force set-point"),
    _ch("F_N", "F", "N", "1/1", "actuator force p_A A_A - p_B A_B"),
    _ch(
        "v2_mm_s",
        "v2_ref",
        "mm/s",
        "1000/1",
        "velocity set-point of the rig's velocity-mode cylinder 2 (cylinder 1's direction)",
    ),
    _ch("pA2_bar", "pA2", "bar", "1/100000", "rig cylinder 2 piston-side pressure"),
    _ch("pB2_bar", "pB2", "bar", "1/100000", "rig cylinder 2 rod-side pressure"),
    _ch("u2_pct", "u2", "%", "1/1", "rig cylinder 2 valve opening"),
    _ch("F2_N", "F2", "N", "1/1", "rig cylinder 2 actuator force"),
    _ch("F_p_N", "F_p", "N", "1/1", "pushing force F_act - F_int (process)"),
    _ch("u_spool_pct", "u_spool", "%", "1/1", "effective spool opening (with spool dynamics)"),
    _ch("u_spool2_pct", "u_spool2", "%", "1/1", "effective spool opening of rig cylinder 2"),
    _ch("u_ff_pct", "u_ff", "%", "1/1", "feed-forward part of the valve command"),
    _ch("u_fb_pct", "u_fb", "%", "1/1", "feedback (PI) part of the valve command"),
    _ch("u_phy_pct", "u_phy", "%", "1/1", "physics-layer part of a PGNN feed-forward"),
    _ch("u_nn_pct", "u_nn", "%", "1/1", "network part of a feed-forward"),
    _ch("F_true_N", "F_true", "N", "1/1", "actuator force without sensor noise (simulation only)"),
    _ch("pL_bar", "pL", "bar", "1/100000", "load pressure p_A - p_B"),
    _ch("pL_ref_bar", "pL_ref", "bar", "1/100000", "load-pressure reference F_ref / A_bar"),
    _ch("pS_bar", "p_S", "bar", "1/100000", "supply pressure at the valves, absolute (rig with a supply model)"),
    _ch("u_valve_pct", "u_valve", "%", "1/1", "valve command after the rig's I/O (DAC, delay, hysteresis)"),
)

_BY_COLUMN = {c.column: c for c in CHANNELS}
_BY_SI = {c.si_name: c for c in CHANNELS}
_PRESSURE_COLUMNS = ("pA_bar", "pB_bar", "pA2_bar", "pB2_bar")


def channel_for(name: str) -> Channel:
    """The channel of a log column (``"x_mm"``) or an SI name (``"x"``).

    Examples
    --------
    >>> channel_for("x").column
    'x_mm'
    """
    if name in _BY_COLUMN:
        return _BY_COLUMN[name]
    if name in _BY_SI:
        return _BY_SI[name]
    raise KeyError(f"unknown channel {name!r}; known columns: {', '.join(_BY_COLUMN)}")


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float, copy=True)
    a.setflags(write=False)
    return a


@dataclasses.dataclass(frozen=True, eq=False)
class Trajectory:
    """Time series of named channels in log units (column names carry the unit).

    Attributes
    ----------
    t
        Sample times (s), strictly increasing.
    data
        Column name -> values (read-only arrays), in insertion order.
    metadata
        ``key -> value`` strings written as ``# key: value`` lines.
    """

    t: np.ndarray
    data: Mapping[str, np.ndarray]
    metadata: Mapping[str, str] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "t", _frozen(self.t))
        object.__setattr__(self, "data", {k: _frozen(v) for k, v in self.data.items()})
        object.__setattr__(self, "metadata", {str(k): str(v) for k, v in self.metadata.items()})
        for k, v in self.data.items():
            if v.shape != self.t.shape:
                raise LogFormatError(f"column {k} has {v.size} samples, t_s has {self.t.size}")

    @classmethod
    def from_si(
        cls,
        t: np.ndarray,
        channels: Mapping[str, np.ndarray],
        metadata: Mapping[str, str] | None = None,
    ) -> Trajectory:
        """Build from SI arrays keyed by SI channel names (``"x"``, ``"pA"``, ...)."""
        data = {}
        for name, values in channels.items():
            ch = channel_for(name)
            data[ch.column] = ch.to_log(np.asarray(values, dtype=float))
        return cls(np.asarray(t, dtype=float), data, dict(metadata or {}))

    # ------------------------------------------------------------- access
    @property
    def columns(self) -> tuple[str, ...]:
        """Column names other than ``t_s``."""
        return tuple(self.data)

    def __len__(self) -> int:
        return int(self.t.size)

    def __getitem__(self, column: str) -> np.ndarray:
        if column == "t_s":
            return self.t
        try:
            return self.data[column]
        except KeyError:
            raise KeyError(f"log has no column {column!r}; columns: t_s, {', '.join(self.data)}") from None

    def __contains__(self, column: object) -> bool:
        return column == "t_s" or column in self.data

    def si(self, name: str) -> np.ndarray:
        """Values of a known channel in SI (``"x"`` -> metres, from ``x_mm``)."""
        ch = channel_for(name)
        return ch.to_si(self[ch.column])

    @property
    def fs(self) -> float:
        """Mean sampling rate (Hz)."""
        return float((self.t.size - 1) / (self.t[-1] - self.t[0])) if self.t.size > 1 else math.nan

    def with_columns(self, **columns: np.ndarray) -> Trajectory:
        """A copy with columns added or replaced (log units)."""
        data = dict(self.data)
        data.update({k: np.asarray(v, dtype=float) for k, v in columns.items()})
        return Trajectory(self.t, data, self.metadata)

    def with_metadata(self, **items: str) -> Trajectory:
        """A copy with metadata entries added or replaced."""
        md = dict(self.metadata)
        md.update({k: str(v) for k, v in items.items()})
        return Trajectory(self.t, self.data, md)

    def select(self, mask: np.ndarray) -> Trajectory:
        """Samples where ``mask`` is true."""
        mask = np.asarray(mask, dtype=bool)
        return Trajectory(self.t[mask], {k: v[mask] for k, v in self.data.items()}, self.metadata)

    def equals(self, other: Trajectory) -> bool:
        """Exact equality of times, columns (names, order, values) and metadata."""
        return (
            np.array_equal(self.t, other.t)
            and tuple(self.data) == tuple(other.data)
            and all(np.array_equal(self.data[k], other.data[k], equal_nan=True) for k in self.data)
            and dict(self.metadata) == dict(other.metadata)
        )

    # ------------------------------------------------------------- csv
    def to_csv_text(self) -> str:
        """The log as CSV text (values with full float precision: exact round trip)."""
        buf = io.StringIO()
        for k, v in self.metadata.items():
            buf.write(f"# {k}: {v}\n")
        cols = ["t_s", *self.data]
        buf.write(",".join(cols) + "\n")
        arrays = [self.t, *self.data.values()]
        for i in range(self.t.size):
            buf.write(",".join(repr(float(a[i])) for a in arrays) + "\n")
        return buf.getvalue()

    def write(self, path: str | os.PathLike[str], *, force: bool = False) -> Path:
        """Write the log; refuse an existing file unless ``force`` (see :func:`write_log`)."""
        return write_log(self, path, force=force)


def write_log(trajectory: Trajectory, path: str | os.PathLike[str], *, force: bool = False) -> Path:
    """Write a trajectory in the log format (atomic; existing files need ``force``).

    Examples
    --------
    >>> import tempfile, pathlib, numpy as np
    >>> d = pathlib.Path(tempfile.mkdtemp())
    >>> tr = Trajectory(np.array([0.0, 0.1]), {"u_pct": np.array([0.0, 14.0])}, {"config": "free"})
    >>> _ = write_log(tr, d / "a.csv")
    >>> read_log(d / "a.csv").equals(tr)
    True
    """
    return atomic_write_text(path, trajectory.to_csv_text(), force=force)


def read_log(path: str | os.PathLike[str], *, require: tuple[str, ...] = ("u_pct",)) -> Trajectory:
    """Read and validate an experiment log.

    Parameters
    ----------
    path
        CSV file in the log format.
    require
        Columns that must be present besides ``t_s`` (default ``("u_pct",)``).

    Raises
    ------
    LogFormatError
        Naming the file, line and column and saying how to fix it: missing file, empty file,
        missing ``t_s`` or a required column, duplicate column, wrong number of fields, a value
        that is not a finite number, time not strictly increasing, a negative absolute pressure.
    """
    path = Path(path)
    if not path.is_file():
        raise LogFormatError(f"log {path}: file not found")
    text = read_user_text(path, "log", LogFormatError)
    return _parse(text, str(path), require)


def _parse(text: str, src: str, require: tuple[str, ...]) -> Trajectory:
    lines = text.splitlines()
    metadata: dict[str, str] = {}
    i = 0
    while i < len(lines) and (not lines[i].strip() or lines[i].lstrip().startswith("#")):
        s = lines[i].strip()
        if s.startswith("#"):
            body = s[1:].strip()
            if ":" in body:
                k, v = body.split(":", 1)
                metadata[k.strip()] = v.strip()
        i += 1
    if i >= len(lines):
        raise LogFormatError(
            f"log {src}: file is empty (no header line); expected a header such "
            f"as t_s,u_pct,x_mm,v_mm_s,pA_bar,pB_bar followed by data rows"
        )
    header_line = i + 1
    cols = [c.strip() for c in lines[i].split(",")]
    if "t_s" not in cols:
        hint = delimiter_hint(lines[i])
        if not hint and "t_ms" in cols:
            hint = "; t_ms is a time in milliseconds: rename the column t_s and divide its values by 1000"
        raise LogFormatError(
            f"log {src}, line {header_line}: no t_s column; the first non-comment line must be the "
            f"header and name the time column t_s (seconds), found {', '.join(cols)}{hint}"
        )
    seen = set()
    for c in cols:
        if not c:
            raise LogFormatError(f"log {src}, line {header_line}: empty column name in the header")
        if c in seen:
            raise LogFormatError(f"log {src}, line {header_line}: duplicate column {c!r}")
        seen.add(c)
    missing = [c for c in require if c not in cols]
    if missing:
        raise LogFormatError(
            f"log {src}, line {header_line}: missing required column(s) {', '.join(missing)}; "
            f"add them (units in the name, e.g. u_pct for the valve opening in %)"
        )
    rows = []
    line_numbers = []
    for n in range(i + 1, len(lines)):
        s = lines[n].strip()
        if not s or s.startswith("#"):
            continue
        fields = s.split(",")
        if len(fields) != len(cols):
            raise LogFormatError(f"log {src}, line {n + 1}: {len(fields)} fields, the header has {len(cols)}")
        vals = []
        for c, f in zip(cols, fields, strict=True):
            try:
                val = float(f)
            except ValueError:
                raise LogFormatError(f"log {src}, line {n + 1}, column {c}: {f.strip()!r} is not a number") from None
            if not math.isfinite(val):
                raise LogFormatError(
                    f"log {src}, line {n + 1}, column {c}: value {f.strip()!r} is not finite; "
                    f"remove or interpolate the bad sample"
                )
            vals.append(val)
        rows.append(vals)
        line_numbers.append(n + 1)
    if len(rows) < 2:
        raise LogFormatError(f"log {src}: {len(rows)} data row(s); a log needs at least 2 samples")
    arr = np.array(rows, dtype=float)
    t = arr[:, cols.index("t_s")]
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        k = int(bad[0])
        raise LogFormatError(
            f"log {src}, line {line_numbers[k + 1]}, column t_s: time {float(t[k + 1])!r} does not "
            f"increase (previous sample {float(t[k])!r} at line {line_numbers[k]}); t_s must be strictly "
            f"increasing: sort the rows and drop duplicates"
        )
    for c in _PRESSURE_COLUMNS:
        if c in cols:
            col = arr[:, cols.index(c)]
            neg = np.nonzero(col < 0)[0]
            if neg.size:
                k = int(neg[0])
                raise LogFormatError(
                    f"log {src}, line {line_numbers[k]}, column {c}: {float(col[k])!r} bar is negative; "
                    f"pressures are absolute (add the ambient ~1.013 bar to gauge readings)"
                )
    data = {c: arr[:, j] for j, c in enumerate(cols) if c != "t_s"}
    return Trajectory(t, data, metadata)
