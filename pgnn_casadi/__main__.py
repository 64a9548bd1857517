"""``python -m pgnn_casadi`` is ``pgnn-fit``."""

import sys

from .cli import main

sys.exit(main())
