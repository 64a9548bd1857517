"""Saving a figure: one PNG, parent directories created, the figure closed."""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib.pyplot as plt

__all__ = ["save_figure"]


def save_figure(fig: plt.Figure, path: str | os.PathLike[str], *, dpi: int = 90, tight: bool = True) -> Path:
    """Write ``fig`` to ``path`` as PNG (mode from the umask) and close it; return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        if tight:
            fig.tight_layout()
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
    return path
