"""Package version (single source: also read by pyproject through importlib.metadata)."""

__version__ = "0.1.0"
