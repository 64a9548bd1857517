"""ONNX export of the stateless feedforward step (for NPUs), with scaling and physics layer folded in.

The torch module :class:`FeedforwardModule` replicates the block's stateless step in
engineering units: input ``phi`` of shape ``(batch, n)`` (recurrent models: ``pL_ref[k+1..k-2]``
in bar and ``u[k-1]`` in %; benchmark NN: ``v`` in mm/s and ``F_ref`` in kN), outputs
``u_ff_pct``, ``u_phy_pct``, ``u_nn_pct`` of shape ``(batch, 1)``. The physics layer uses the
same Abel-summed form as the ST and C code. No guard, saturation or history: those stay in the
PLC (the NPU evaluates the network only); :class:`BlockModule` is the whole guarded block
(history, clamps, NaN hold, status) with its state as an explicit input and output, written by
:func:`export_onnx_block` as ``<name>_block.onnx`` for runtimes that execute ONNX as the controller.
:func:`export_onnx` writes float32 ONNX with
``torch.onnx.export(..., dynamo=False, opset_version=17)``, checks it with ``onnx.checker`` and
compares onnxruntime with torch; :func:`float16_error` reports the error of the same network in
float16 (a hint of NPU accuracy).

Examples
--------
>>> from pgnn_casadi.codegen._examples import ExampleKind, example_spec
>>> from pgnn_casadi.codegen._block import Block
>>> m = FeedforwardModule(Block.from_spec(example_spec(ExampleKind.PHYSICAL)))
>>> import torch
>>> [round(float(t), 5) for t in m(torch.tensor([[20.0, 20.0, 20.0, 20.0, 14.0]], dtype=torch.float64))]
[14.0, 14.0, 0.0]
"""

from __future__ import annotations

import dataclasses
import io
import os
import warnings
from pathlib import Path

import numpy as np

from ..errors import ExportError, OnnxAccuracyWarning
from ..feedforward import Activation
from ._block import FINITE_MAX, Block

__all__ = [
    "BLOCK_INPUTS",
    "BLOCK_OUTPUTS",
    "BlockModule",
    "FeedforwardModule",
    "OnnxReport",
    "block_initial_state",
    "export_onnx",
    "export_onnx_block",
    "float16_error",
    "run_onnx",
    "run_onnx_block",
]


try:  # torch is a dependency, but keep import errors readable
    import torch
except ImportError as exc:  # pragma: no cover
    raise ExportError(f"ONNX export needs torch ({exc}); install the project's dependencies") from None


class FeedforwardModule(torch.nn.Module):
    """The stateless step of a :class:`~._block.Block` as a torch module (float64 buffers)."""

    def __init__(self, block: Block) -> None:
        super().__init__()
        self.recurrent = block.recurrent
        self.has_physics = block.has_physics
        f64 = torch.float64
        self.register_buffer("in_offset", torch.tensor(block.in_offset, dtype=f64))
        self.register_buffer("in_scale", torch.tensor(block.in_scale, dtype=f64))
        g = block.phy_gain if block.has_physics else np.zeros(4 if block.recurrent else block.n_regressor)
        self.register_buffer("phy_gain", torch.tensor(g, dtype=f64))
        self.register_buffer("phy_u", torch.tensor(block.phy_u, dtype=f64))
        self.register_buffer("phy_c", torch.tensor(block.phy_c, dtype=f64))
        self.register_buffer("out_offset", torch.tensor(block.spec.output_offset, dtype=f64))
        self.register_buffer("out_scale", torch.tensor(block.spec.output_scale, dtype=f64))
        self.linears = torch.nn.ModuleList()
        self.acts: list[str] = []
        for layer in block.spec.layers:
            lin = torch.nn.Linear(layer.W.shape[1], layer.W.shape[0]).to(f64)
            with torch.no_grad():
                lin.weight.copy_(torch.tensor(layer.W, dtype=f64))
                lin.bias.copy_(torch.tensor(layer.b, dtype=f64))
            self.linears.append(lin)
            self.acts.append(layer.activation.value)
        self.eval()

    def forward(self, phi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(u_ff, u_phy, u_nn)``, each ``(batch, 1)``, for ``phi`` of shape ``(batch, n)``."""
        if not self.has_physics:
            u_phy = phi[:, :1] * 0.0
        elif self.recurrent:
            d = phi[:, 1:4] - phi[:, 0:3]  # exact for nearby float32 values
            u_phy = (
                self.phy_gain[0] * phi[:, :1]
                + self.phy_u * phi[:, 4:5]
                + self.phy_c
                + (d * self.phy_gain[1:4]).sum(dim=1, keepdim=True)
            )
        else:
            u_phy = (phi * self.phy_gain).sum(dim=1, keepdim=True) + self.phy_c
        if len(self.linears):
            h = (phi - self.in_offset) / self.in_scale
            for lin, act in zip(self.linears, self.acts, strict=True):
                h = lin(h)
                if act == Activation.TANH.value:
                    h = torch.tanh(h)
                elif act == Activation.RELU.value:
                    h = torch.relu(h)
            u_nn = self.out_offset + self.out_scale * h[:, :1]
        else:
            u_nn = phi[:, :1] * 0.0
        return u_phy + u_nn, u_phy, u_nn


@dataclasses.dataclass(frozen=True)
class OnnxReport:
    """Checks of an exported ONNX model (errors in %, max over the test inputs)."""

    opset: int
    n_checked: int
    ort_vs_torch: float
    float32_vs_model: float
    float16_vs_model: float


def run_onnx(path: str | os.PathLike[str], phi: np.ndarray) -> np.ndarray:
    """onnxruntime outputs ``(n, 3)`` (u_ff, u_phy, u_nn) of the ONNX file for ``phi`` ``(n, n_in)``."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    x = np.ascontiguousarray(phi, dtype=np.float32)
    outs = sess.run(["u_ff_pct", "u_phy_pct", "u_nn_pct"], {"phi": x})
    return np.column_stack([o[:, 0] for o in outs]).astype(float)


def float16_error(block: Block, phi: np.ndarray) -> float:
    """Largest ``|u_ff|`` error (%) of the network evaluated in float16 vs the float64 model."""
    m = FeedforwardModule(block).to(torch.float16)
    with torch.no_grad():
        u16 = m(torch.tensor(phi, dtype=torch.float16))[0].double().numpy()[:, 0]
    ref = block.model_parts(phi)[0]
    return float(np.max(np.abs(u16 - ref)))


def export_onnx(block: Block, path: str | os.PathLike[str], *, check_inputs: np.ndarray) -> OnnxReport:
    """Write float32 ONNX of ``block`` to ``path`` and check it (see the module docstring).

    Raises
    ------
    ExportError
        If the exporter or ``onnx.checker`` fails. An onnxruntime-vs-torch difference above
        1e-6 * max(1, |u|) raises :class:`OnnxAccuracyWarning` and is recorded in the report.
    """
    import onnx

    m32 = FeedforwardModule(block).to(torch.float32)
    dummy = torch.zeros((1, block.n_regressor), dtype=torch.float32)
    buf = io.BytesIO()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                m32,
                (dummy,),
                buf,
                dynamo=False,
                opset_version=17,
                input_names=["phi"],
                output_names=["u_ff_pct", "u_phy_pct", "u_nn_pct"],
                dynamic_axes={
                    "phi": {0: "batch"},
                    "u_ff_pct": {0: "batch"},
                    "u_phy_pct": {0: "batch"},
                    "u_nn_pct": {0: "batch"},
                },
            )
    except Exception as exc:  # torch raises many types here
        raise ExportError(f"torch.onnx.export failed: {exc}") from None
    model = onnx.load_from_string(buf.getvalue())
    model.doc_string = (
        f"{block.base_name}: {block.spec.kind.value} feedforward step by pgnn-casadi; "
        f"input phi = [{', '.join(f'{p.name} [{p.unit}]' for p in block.regressor)}]; "
        "outputs in %; no guard or saturation"
    )
    try:
        onnx.checker.check_model(model, full_check=True)
    except onnx.checker.ValidationError as exc:
        raise ExportError(f"onnx.checker rejected the exported model: {exc}") from None
    Path(path).write_bytes(model.SerializeToString())
    phi = np.asarray(check_inputs, dtype=np.float32).astype(float)
    ort_out = run_onnx(path, phi)
    with torch.no_grad():
        t_out = np.column_stack([t.double().numpy()[:, 0] for t in m32(torch.tensor(phi, dtype=torch.float32))])
    scale = np.maximum(1.0, np.abs(t_out))
    ort_vs_torch = float(np.max(np.abs(ort_out - t_out) / scale))
    if ort_vs_torch > 1e-6:
        warnings.warn(
            f"onnxruntime and torch (both float32) differ by {ort_vs_torch:.3g} relative to max(1, |u|) on the "
            "test inputs, more than 1e-6: the model's terms cancel (e.g. a large physics part undone by the "
            "network), so float32 rounding shows; the C/ST code in double/LREAL is not affected",
            OnnxAccuracyWarning,
            stacklevel=2,
        )
    ref = np.column_stack(block.model_parts(phi))
    return OnnxReport(
        opset=17,
        n_checked=int(phi.shape[0]),
        ort_vs_torch=ort_vs_torch,
        float32_vs_model=float(np.max(np.abs(ort_out[:, 0] - ref[:, 0]))),
        float16_vs_model=float16_error(block, phi),
    )


# ------------------------------------------------------------------------------ the guarded block
#: Inputs of the block graph (``<name>_block.onnx``) for recurrent models and the benchmark NN.
BLOCK_INPUTS = {True: ("pL_next_bar", "u0_pct", "reset", "state"), False: ("v_mm_s", "F_ref_kN", "state")}
#: Outputs of the block graph.
BLOCK_OUTPUTS = ("u_ff_pct", "u_phy_pct", "u_nn_pct", "status", "state_next")


def block_initial_state(block: Block) -> list[float]:
    """The ``state`` of a fresh block instance: recurrent ``[hist0, hist1, hist2, u_prev, initialised]``
    (initialised 0: the first call resets), benchmark ``[u_prev]`` = the start value."""
    return [0.0, 0.0, 0.0, block.u_start, 0.0] if block.recurrent else [block.u_start]


class BlockModule(torch.nn.Module):
    """The whole guarded block of :mod:`._block` as a torch module with its state passed in and out.

    Recurrent: ``forward(pL_next_bar, u0_pct, reset, state)`` with ``(batch, 1)`` inputs (``reset``
    1.0 for TRUE) and ``state`` ``(batch, 5)`` = ``[pL_ref[k], pL_ref[k-1], pL_ref[k-2], u[k-1],
    initialised]``; benchmark: ``forward(v_mm_s, F_ref_kN, state)`` with ``state = [u_prev]``. Returns
    ``(u_ff_pct, u_phy_pct, u_nn_pct, status, state_next)``; ``status`` is int64 (the bits of
    ``STATUS_CODES``). The caller feeds ``state_next`` back as the next call's ``state``.
    """

    def __init__(self, block: Block) -> None:
        super().__init__()
        self.step = FeedforwardModule(block)
        self.recurrent = block.recurrent
        self.has_nn = block.has_nn
        self.fmax, self.nn_limit = FINITE_MAX, block.nn_limit
        self.u_lo, self.u_hi, self.u_start = block.u_min, block.u_max, block.u_start
        self.in_lo = [float(v) for v in block.in_min]
        self.in_hi = [float(v) for v in block.in_max]

    def _finite(self, x: torch.Tensor) -> torch.Tensor:
        return torch.abs(x) <= self.fmax  # False for NaN

    def _clamp(self, x: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
        return torch.where(x > hi, torch.full_like(x, hi), torch.where(x < lo, torch.full_like(x, lo), x))

    def _output(
        self, phi: torch.Tensor, valid: torch.Tensor, u_prev: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        raw, u_phy, u_nn = self.step(phi)
        model_ok = self._finite(raw)
        if self.has_nn:
            model_ok = model_ok & (torch.abs(u_nn) <= self.nn_limit)
        use = valid & model_ok
        u_sat = self._clamp(raw, self.u_lo, self.u_hi)
        sat = use & ((raw > self.u_hi) | (raw < self.u_lo))
        u = torch.where(use, u_sat, u_prev)
        zero = torch.zeros_like(u)
        u_phy = torch.where(valid & self._finite(u_phy), u_phy, zero)
        u_nn = torch.where(valid & self._finite(u_nn), u_nn, zero)
        bits = sat.long() * 2 + (valid & ~model_ok).long() * 4 + (~valid).long() * 8
        return u, u_phy, u_nn, bits

    def forward(self, *args: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """See the class docstring."""
        if self.recurrent:
            pn, u0, reset, state = args
            hist, u_prev, init = state[:, 0:3], state[:, 3:4], state[:, 4:5] > 0.5
            valid = self._finite(pn)
            p_in = self._clamp(torch.where(valid, pn, torch.zeros_like(pn)), self.in_lo[0], self.in_hi[0])
            clamped = valid & ((pn > self.in_hi[0]) | (pn < self.in_lo[0]))
            u_start = self._clamp(
                torch.where(self._finite(u0), u0, torch.full_like(u0, self.u_start)), self.u_lo, self.u_hi
            )
            do_init = (reset > 0.5) | ~init
            h_in = (hist >= self.in_lo[0]) & (hist <= self.in_hi[0])
            h_ok = h_in[:, 0:1] & h_in[:, 1:2] & h_in[:, 2:3]
            u_ok = (u_prev >= self.u_lo) & (u_prev <= self.u_hi)
            repaired = (~do_init & ~h_ok) | (~do_init & ~u_ok)
            hist = torch.where(do_init | ~h_ok, p_in.expand(-1, 3), hist)
            u_prev = torch.where(do_init | ~u_ok, u_start, u_prev)
            p = torch.where(valid, p_in, hist[:, 0:1])
            phi = torch.cat([p, hist, u_prev], dim=1)
            u, u_phy, u_nn, bits = self._output(phi, valid, u_prev)
            status = bits + clamped.long() + repaired.long() * 16
            state_next = torch.cat([p, hist[:, 0:2], u, torch.ones_like(u)], dim=1)
            return u, u_phy, u_nn, status, state_next
        *xs, state = args
        u_prev = state[:, 0:1]
        u_ok = (u_prev >= self.u_lo) & (u_prev <= self.u_hi)
        u_prev = torch.where(u_ok, u_prev, torch.full_like(u_prev, self.u_start))
        cols, valid, clamped = [], None, None
        for i, x in enumerate(xs):
            ok = self._finite(x)
            xc = self._clamp(torch.where(ok, x, torch.zeros_like(x)), self.in_lo[i], self.in_hi[i])
            c = ok & ((x > self.in_hi[i]) | (x < self.in_lo[i]))
            valid = ok if valid is None else valid & ok
            clamped = c if clamped is None else clamped | c
            cols.append(xc)
        u, u_phy, u_nn, bits = self._output(torch.cat(cols, dim=1), valid, u_prev)
        status = bits + clamped.long() + (~u_ok).long() * 16
        return u, u_phy, u_nn, status, u


def export_onnx_block(block: Block, path: str | os.PathLike[str]) -> int:
    """Write the guarded block (:class:`BlockModule`, float32) as ONNX to ``path``; return the opset.

    Raises
    ------
    ExportError
        If the exporter or ``onnx.checker`` fails.
    """
    import onnx

    m = BlockModule(block).to(torch.float32)
    names = BLOCK_INPUTS[block.recurrent]
    n_state = len(block_initial_state(block))
    dummy = tuple(torch.zeros((1, n_state if nm == "state" else 1), dtype=torch.float32) for nm in names)
    buf = io.BytesIO()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                m,
                dummy,
                buf,
                dynamo=False,
                opset_version=17,
                input_names=list(names),
                output_names=list(BLOCK_OUTPUTS),
                dynamic_axes={nm: {0: "batch"} for nm in (*names, *BLOCK_OUTPUTS)},
            )
    except Exception as exc:  # torch raises many types here
        raise ExportError(f"torch.onnx.export of the block failed: {exc}") from None
    model = onnx.load_from_string(buf.getvalue())
    model.doc_string = (
        f"{block.base_name}: the guarded {block.spec.kind.value} feedforward block by pgnn-casadi (float32): "
        f"inputs {', '.join(names)}; feed state_next back as state; initial state {block_initial_state(block)}; "
        "NaN/Inf inputs hold the last output"
    )
    try:
        onnx.checker.check_model(model, full_check=True)
    except onnx.checker.ValidationError as exc:
        raise ExportError(f"onnx.checker rejected the block model: {exc}") from None
    Path(path).write_bytes(model.SerializeToString())
    return 17


def run_onnx_block(
    path: str | os.PathLike[str],
    inputs: dict[str, np.ndarray],
    *,
    recurrent: bool,
    initial_state: list[float],
    state: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Run a sequence (name -> ``(n,)``) through the ONNX block, one call per row, feeding the state back.

    ``state`` overrides the initial state (e.g. a corrupted one); returns the outputs as ``(n,)``
    arrays and the final ``state``.
    """
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    names = BLOCK_INPUTS[recurrent]
    st = np.asarray(initial_state if state is None else state, dtype=np.float32).reshape(1, -1)
    n = len(next(iter(inputs.values())))
    out: dict[str, list] = {o: [] for o in BLOCK_OUTPUTS[:4]}
    for k in range(n):
        feed = {nm: np.array([[inputs[nm][k]]], dtype=np.float32) for nm in names if nm != "state"}
        feed["state"] = st
        res = sess.run(list(BLOCK_OUTPUTS), feed)
        for o, v in zip(BLOCK_OUTPUTS[:4], res[:4], strict=True):
            out[o].append(v[0, 0])
        st = res[4]
    got = {o: np.array(v, dtype=int if o == "status" else float) for o, v in out.items()}
    got["state"] = st[0].astype(float)
    return got
