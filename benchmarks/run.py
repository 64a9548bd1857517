"""Benchmark entry point: ``python benchmarks/run.py NAME [--quick]``.

Each benchmark lives in ``benchmarks/bench_<NAME>.py`` and exposes ``run(quick: bool) -> dict``.
The result is printed as one JSON object on the last line of stdout; anything else a benchmark
prints (progress, side-by-side tables) comes before it. Timing goals are reported, never asserted.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def available() -> list[str]:
    """Names of the benchmarks in this directory."""
    return sorted(p.stem[len("bench_") :] for p in HERE.glob("bench_*.py"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="benchmarks/run.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("name", help=f"benchmark to run: {', '.join(available())}")
    parser.add_argument("--quick", action="store_true", help="smaller problem (for CI smoke runs)")
    args = parser.parse_args(argv)
    path = HERE / f"bench_{args.name}.py"
    if not path.is_file():
        parser.error(f"unknown benchmark {args.name!r}; available: {', '.join(available())}")
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))  # shared helpers: benchmarks/_common.py
    spec = importlib.util.spec_from_file_location(f"bench_{args.name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses in a benchmark module look themselves up here
    spec.loader.exec_module(module)
    result = module.run(quick=args.quick)
    sys.stdout.flush()
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
