"""Test vectors of a generated block: input sequences with the Python model's outputs.

Two sets are produced from the float64 :meth:`~._block.Block.reference_run`:

* ``sequence`` vectors for the stateful block (C wrapper, ST/SCL/PLCopen function block, the
  ONNX block): rows of block inputs (episodes that start with ``reset``; ramps, jumps beyond the
  admissible range, NaN, +-Inf and ``1e35`` inputs, outages of several samples, saturating
  outputs) and the expected ``u_ff_pct``, ``u_phy_pct``, ``u_nn_pct``, ``status``;
* ``step`` vectors for the stateless step (CasADi C function, ONNX): regressor rows in
  engineering units and the unguarded ``(u_ff, u_phy, u_nn)``.

For REAL every input is rounded to float32 first (the values a REAL input can hold), and no row
lies within 1e-3 of a decision threshold (clamp limits, ``NN_LIMIT``), so that a correct REAL
implementation reproduces every ``status`` exactly.

Examples
--------
>>> from pgnn_casadi.codegen._examples import ExampleKind, example_spec
>>> from pgnn_casadi.codegen._block import Block, Precision
>>> tv = make_vectors(Block.from_spec(example_spec(ExampleKind.PGNN)), precision=Precision.LREAL, n=256)
>>> tv.n, sorted(set(tv.expected["status"].tolist())) == [0, 1, 2, 3, 8]
(256, True)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..errors import ArtefactError
from ._block import Block, Precision

__all__ = ["TestVectors", "decode_float", "encode_float", "make_vectors"]


def encode_float(x: float) -> float | str:
    """JSON-safe float: NaN and infinities become the strings ``"NaN"``, ``"Infinity"``, ``"-Infinity"``."""
    x = float(x)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "Infinity" if x > 0 else "-Infinity"
    return x


def decode_float(x: Any) -> float:
    """Inverse of :func:`encode_float`."""
    if isinstance(x, str):
        if x not in ("NaN", "Infinity", "-Infinity"):
            raise ArtefactError(f"manifest: {x!r} is not a number")
        return float(x.lower().replace("infinity", "inf"))
    return float(x)


@dataclasses.dataclass(frozen=True, eq=False)
class TestVectors:
    """Sequence and step test vectors of one block (see the module docstring)."""

    __test__ = False  # not a pytest class

    precision: Precision
    tolerance: tuple[float, float]
    inputs: dict[str, np.ndarray]
    expected: dict[str, np.ndarray]
    step_inputs: np.ndarray
    step_expected: np.ndarray

    @property
    def n(self) -> int:
        """Number of sequence rows."""
        return int(next(iter(self.expected.values())).size)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (rows of numbers; NaN as ``"NaN"``)."""
        in_names = list(self.inputs)
        out_names = list(self.expected)
        rows = []
        for k in range(self.n):
            row = []
            for nm in in_names:
                v = self.inputs[nm][k]
                row.append(bool(v) if self.inputs[nm].dtype == bool else encode_float(v))
            rows.append(
                row + [int(self.expected[o][k]) if o == "status" else float(self.expected[o][k]) for o in out_names]
            )
        return {
            "precision": self.precision.value,
            "tolerance": {
                "abs": self.tolerance[0],
                "rel": self.tolerance[1],
                "rule": "|actual - expected| <= abs + rel * |expected| for u_ff_pct and "
                "u_phy_pct (u_nn_pct too unless status has bit 4); status equal",
            },
            "sequence": {"inputs": in_names, "outputs": out_names, "rows": rows},
            "step": {
                "rows": [
                    [float(v) for v in r] + [float(v) for v in e]
                    for r, e in zip(self.step_inputs, self.step_expected, strict=True)
                ]
            },
        }

    @classmethod
    def from_json(cls, d: dict[str, Any], *, n_regressor: int) -> TestVectors:
        """Inverse of :meth:`to_json`."""
        try:
            seq = d["sequence"]
            in_names, out_names = seq["inputs"], seq["outputs"]
            rows = seq["rows"]
            inputs = {}
            for i, nm in enumerate(in_names):
                col = [r[i] for r in rows]
                inputs[nm] = (
                    np.array(col, dtype=bool)
                    if all(isinstance(v, bool) for v in col)
                    else np.array([decode_float(v) for v in col])
                )
            expected = {}
            for j, nm in enumerate(out_names):
                col = [r[len(in_names) + j] for r in rows]
                expected[nm] = np.array(col, dtype=int if nm == "status" else float)
            step = np.array(d["step"]["rows"], dtype=float).reshape(-1, n_regressor + 3)
            return cls(
                precision=Precision(d["precision"]),
                tolerance=(float(d["tolerance"]["abs"]), float(d["tolerance"]["rel"])),
                inputs=inputs,
                expected=expected,
                step_inputs=step[:, :n_regressor],
                step_expected=step[:, n_regressor:],
            )
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise ArtefactError(f"manifest: malformed test vectors ({exc!r}); re-export the model") from None


def _round(x: np.ndarray, precision: Precision) -> np.ndarray:
    with np.errstate(over="ignore"):
        return x.astype(precision.dtype).astype(float)


def _near(x: np.ndarray, level: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        d = np.abs(x - level)
        return (d > 0) & (d < 1e-3 * np.maximum(1.0, abs(level)))  # exactly on it is unambiguous


def _margins_ok(block: Block, ref: dict[str, np.ndarray], raw: np.ndarray) -> bool:
    bad = np.zeros(raw.shape, dtype=bool)
    for i in range(raw.shape[1]):
        for lvl in (block.in_min[min(i, block.n_external - 1)], block.in_max[min(i, block.n_external - 1)]):
            bad[:, i] |= _near(raw[:, i], lvl)
    bad = bad.any(axis=1)
    u_pre = ref["u_pre"][0]
    bad |= _near(u_pre, block.u_min) | _near(u_pre, block.u_max)
    with np.errstate(invalid="ignore"):
        bad |= _near(np.abs(ref["u_nn_pct"][0]), block.nn_limit)
    return not bad.any()


def _episode_recurrent(block: Block, rng: np.random.Generator, n: int, precision: Precision) -> dict:
    lo, hi = float(block.in_min[0]), float(block.in_max[0])
    p = np.empty(n)
    level = rng.uniform(5.0, 50.0)
    slope = 0.0
    for k in range(n):
        r = rng.random()
        if r < 0.06:
            level = rng.uniform(lo - 20.0, hi + 20.0)  # jump, sometimes beyond the admissible range
        elif r < 0.2:
            slope = rng.normal(0.0, 0.4)
        level += slope + rng.normal(0.0, 0.05)
        if level > hi + 30 or level < lo - 30:
            level = rng.uniform(5.0, 50.0)
        p[k] = level
    special = rng.random(n)
    p[special < 0.04] = np.nan
    p[(special >= 0.04) & (special < 0.055)] = 1.0e35
    p[(special >= 0.055) & (special < 0.065)] = np.inf
    p[(special >= 0.065) & (special < 0.07)] = -np.inf
    if rng.random() < 0.3:  # an outage of several samples: the output and the reference are held
        k0 = int(rng.integers(1, max(2, n - 6)))
        p[k0 : k0 + 5] = np.nan
    u0 = np.full(n, rng.uniform(block.u_min, block.u_max))
    if rng.random() < 0.15:
        u0[:] = np.nan
    reset = np.zeros(n, dtype=bool)
    reset[0] = True
    return {"pL_next_bar": _round(p, precision), "u0_pct": _round(u0, precision), "reset": reset}


def _episode_benchmark(block: Block, rng: np.random.Generator, n: int, precision: Precision) -> dict:
    cols = {}
    for i, port in enumerate(block.inputs):
        lo, hi = float(block.in_min[i]), float(block.in_max[i])
        if port.name == "v_mm_s":
            x = rng.uniform(-60.0, 60.0, n)
        else:
            x = rng.uniform(-1.0, 8.0, n)
        wild = rng.random(n)
        x[wild < 0.05] = rng.uniform(lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo), int((wild < 0.05).sum()))
        x[(wild >= 0.05) & (wild < 0.08)] = np.nan
        x[(wild >= 0.08) & (wild < 0.09)] = np.inf if port.name == "v_mm_s" else -np.inf
        cols[port.name] = _round(x, precision)
    return cols


def make_vectors(block: Block, *, precision: Precision, n: int = 256, seed: int = 0, episode: int = 32) -> TestVectors:
    """Generate ``n`` sequence rows (episodes of ``episode`` calls) and the matching step rows."""
    rng = np.random.default_rng(seed)
    parts: list[tuple[dict, dict]] = []
    total = 0
    state = None  # the block runs through all episodes (the recurrent ones start with a reset)
    while total < n:
        m = min(episode, n - total)
        for _attempt in range(200):
            ep = (_episode_recurrent if block.recurrent else _episode_benchmark)(block, rng, m, precision)
            ref = block.reference_run({k: v[None, :] for k, v in ep.items()}, state=state)
            raw = ep["pL_next_bar"][:, None] if block.recurrent else np.column_stack([ep[p.name] for p in block.inputs])
            if _margins_ok(block, ref, raw):
                break
        else:  # pragma: no cover - only with pathological limits
            raise ArtefactError("could not draw test vectors away from the decision thresholds")
        parts.append((ep, ref))
        state = ref["state"]
        total += m
    inputs = {k: np.concatenate([ep[k] for ep, _ in parts]) for k in parts[0][0]}
    expected = {
        o: np.concatenate([ref[o][0] for _, ref in parts]) for o in ("u_ff_pct", "u_phy_pct", "u_nn_pct", "status")
    }
    phi = np.concatenate([ref["phi"][0] for _, ref in parts])
    u_ff, u_phy, u_nn = block.model_parts(phi)
    return TestVectors(
        precision=precision,
        tolerance=precision.tolerance,
        inputs=inputs,
        expected=expected,
        step_inputs=phi,
        step_expected=np.column_stack([u_ff, u_phy, u_nn]),
    )
