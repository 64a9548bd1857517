"""Parsing option values shared by the subcommands (numbers with or without units, number lists)."""

from __future__ import annotations

import argparse
import re

from ..errors import ConfigurationError
from ..plant import parse_quantity

__all__ = ["add_rig_options", "number_list", "quantity_option"]

_NUMBER = re.compile(r"^\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*$")


def quantity_option(text: str, kind: str, default_unit: str, *, name: str) -> float:
    """A bare number in the option's unit, or a string with units (``"20 bar"``, ``"4 ms"``), in SI.

    Examples
    --------
    >>> quantity_option("4", "time", "ms", name="--Ts"), quantity_option("0.004 s", "time", "ms", name="--Ts")
    (0.004, 0.004)
    """
    if _NUMBER.match(text):
        value = float(text)
        if kind == "percent":
            return value
        return parse_quantity(f"{value!r} {default_unit}", kind, name=name)
    return parse_quantity(text, kind, name=name)


def number_list(text: str, option: str, *, count: int | None = None) -> tuple[float, ...]:
    """Comma-separated numbers (``"1000,5000"``); exactly ``count`` of them when given.

    Examples
    --------
    >>> number_list("1000, 5000", "--force-range", count=2)
    (1000.0, 5000.0)
    """
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise ConfigurationError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if not vals:
        raise ConfigurationError(f"{option}: no values given")
    if count is not None and len(vals) != count:
        what = "two numbers LO,HI" if count == 2 else f"{count} numbers"
        raise ConfigurationError(f"{option}: expected {what}, got {text!r}")
    return vals


def add_rig_options(p: argparse.ArgumentParser) -> None:
    """``--rig realistic|ideal`` and ``--nominal`` (``args.rig``, ``args.ideal_rig``), as every rig command has them."""
    p.add_argument(
        "--rig",
        choices=("realistic", "ideal"),
        default="realistic",
        help="preset of the virtual rig (default realistic: valve, I/O, timing, velocity-loop and supply effects; "
        "ideal: the rig before them, 40 Hz spool and white sensor noise)",
    )
    p.add_argument(
        "--nominal",
        "--ideal-rig",
        dest="ideal_rig",
        action="store_true",
        help="the nominal plant instead: no spool dynamics, no sensor noise, no other effect (--ideal-rig is "
        "the earlier name of this option)",
    )
