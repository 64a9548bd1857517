"""Exceptions raised by pgnn-casadi.

Every error names the offending file, column or parameter and says what to change.
All of them derive from :class:`PgnnError`, so callers can catch the whole family. The warnings are
here too, one class per concept, so that filtering one class filters it wherever it is raised.

Examples
--------
>>> from pgnn_casadi.errors import UnitError, PgnnError
>>> issubclass(UnitError, PgnnError)
True
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = [
    "ArtefactError",
    "CertificationFallbackWarning",
    "ConfigurationError",
    "ContractionWarning",
    "ExportError",
    "IdentificationError",
    "InputFileError",
    "LogFormatError",
    "MissingDependencyError",
    "OnnxAccuracyWarning",
    "OperatingPointError",
    "OutputBusyError",
    "OutputExistsError",
    "ParameterError",
    "PhysicsLayerWarning",
    "PgnnError",
    "StabilityError",
    "UnitError",
    "ValveTableError",
    "delimiter_hint",
    "optional_import",
]


class PgnnError(Exception):
    """Base class of every error raised on purpose by the toolkit."""


class InputFileError(PgnnError):
    """A user-supplied file is missing, unreadable or malformed."""


class UnitError(PgnnError):
    """A value has no unit, an unknown unit, or a unit of the wrong dimension."""


class ParameterError(PgnnError):
    """A parameter name is unknown or its value is physically impossible."""


class ValveTableError(InputFileError):
    """A valve characteristic table is malformed (not rectangular, negative flow, ...)."""


class LogFormatError(InputFileError):
    """An experiment log does not follow the documented CSV format."""


class ConfigurationError(PgnnError):
    """A simulation or job configuration is inconsistent."""


class OutputExistsError(PgnnError):
    """Refusing to overwrite an existing output without ``--force``."""


class OutputBusyError(PgnnError):
    """Another run is writing the same output directory right now."""


class IdentificationError(PgnnError):
    """A least-squares identification job cannot be set up."""


class OperatingPointError(PgnnError):
    """An operating point lies outside the physically meaningful range."""


class StabilityError(PgnnError):
    """A recursion (e.g. the discrete inverse in u) would be unstable."""


class ArtefactError(PgnnError):
    """A saved model artefact is missing, of the wrong kind, or of an incompatible version."""


class ExportError(PgnnError):
    """Code generation or export of a model failed."""


class MissingDependencyError(PgnnError):
    """An optional package is not installed; the message names the extra that installs it."""


def delimiter_hint(header: str) -> str:
    """The hint for a CSV header that is not comma-delimited, or ``""``.

    >>> delimiter_hint("u_pct;dp_bar;Q_lpm")[:37]
    '; the file looks semicolon-delimited:'
    >>> delimiter_hint("u_pct,dp_bar,Q_lpm")
    ''
    """
    if "," in header:
        return ""
    for sep, name in ((";", "semicolon"), ("\t", "tab"), ("|", "bar")):
        if sep in header:
            return (
                f"; the file looks {name}-delimited: the format separates columns by commas "
                f"(and uses a decimal point), e.g. save it as CSV with ',' as the delimiter"
            )
    return ""


def optional_import(module: str, *, extra: str, purpose: str) -> ModuleType:
    """Import ``module`` or raise :class:`MissingDependencyError` naming the extra that provides it.

    Examples
    --------
    >>> optional_import("json", extra="plc", purpose="reading").__name__
    'json'
    >>> try:
    ...     optional_import("no_such_module_pgnn", extra="plc", purpose="checking generated ST")
    ... except MissingDependencyError as exc:
    ...     print(exc)
    checking generated ST needs the optional package 'no_such_module_pgnn': pip install 'pgnn-casadi[plc]'
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        raise MissingDependencyError(
            f"{purpose} needs the optional package {module.split('.')[0]!r}: pip install 'pgnn-casadi[{extra}]'"
        ) from None


class ContractionWarning(UserWarning):
    """A recurrent feedforward is not certified contractive: its certified bound is >= 1.

    Raised by training (the trained model's bound) and by export (the exported model's bound).
    """


class CertificationFallbackWarning(UserWarning):
    """A trained recurrent model was certified only after its weights on ``u[k-1]`` were scaled down.

    The scaled model is a different function from the trained one and can predict much worse (compare
    its ``free_run_mse`` in ``metrics.json``); a stronger guard (``ContractionGuard(weight=...)``), a
    lower ``--contraction-target`` or a physics layer with less weight on ``u[k-1]`` avoids it.
    """


class PhysicsLayerWarning(UserWarning):
    """A PGNN's physics layer alone predicts the data worse than a constant opening does.

    The correction branch then has to undo the layer rather than refine it; choose a layer that
    describes the data (``--physics rig`` for a rig whose second cylinder imposes the speed).
    """


class OnnxAccuracyWarning(UserWarning):
    """onnxruntime and torch disagree by more than 1e-6 (relative) in float32."""
