"""Figures. matplotlib is imported only in this package (one private module per stage).

Every function takes finished values (trajectories, fit results, ...) and a target path, writes one
small PNG and returns the path; none of them computes anything the stages do not already hand over.
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")  # headless: figures go to files
