"""ONNX export of the stateless feedforward step (for NPUs), with scaling and physics layer folded in.

The torch module :class:`FeedforwardModule` replicates the block's stateless step in
engineering units: input ``phi`` of shape ``(batch, n)`` (recurrent models: ``pL_ref[k+1..k-2]``
in bar and ``u[k-1]`` in %; benchmark NN: ``v`` in mm/s and ``F_ref`` in kN), outputs
``u_ff_pct``, ``u_phy_pct``, ``u_nn_pct`` of shape ``(batch, 1)``. The physics layer uses the
same Abel-summed form as the ST and C code. No guard, saturation or history: those stay in the
PLC (the NPU evaluates the network only). :func:`export_onnx` writes float32 ONNX with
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
from ._block import Block

__all__ = ["FeedforwardModule", "OnnxReport", "export_onnx", "float16_error", "run_onnx"]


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
