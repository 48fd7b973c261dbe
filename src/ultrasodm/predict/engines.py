"""Parts of a trained network run by a graph engine, for the small per-frame work of streaming on CPU.

Why: the streaming predictor's per-frame work is a few hundred tiny operators (a 64 x 80 pair
through the encoder, a 7-frame window through the Mamba blocks); in eager PyTorch each costs
its Python and dispatcher overhead, far more than its arithmetic. ONNX Runtime runs the same graph
from C++ with fused operators (convolution + batch norm + activation), which removes most of that
cost (docs/streaming_options.md has the measurements).

:class:`OnnxPart` (ONNX Runtime) and :class:`TracedPart` (TorchScript: ``torch.jit.trace`` +
``freeze``, which folds batch norms into the convolutions; measured as an alternative) export a
module the first time they are called with a given set of input shapes (one graph per shape: the
growing window of the first frames, a chunk of MC passes) and keep the graph. The export runs
with every module in eval mode and the Mamba blocks in their sequential scan
(``ultrasodm.models.mamba.sequential_scan``: the parallel scan's in-place updates do not survive
tracing). Outputs equal the eager module's to float rounding (the streaming tests compare them).
"""

from __future__ import annotations

import contextlib
import io
import warnings
from typing import Iterator

import numpy as np
import torch
from torch import nn

from ultrasodm.models.mamba import sequential_scan

ENGINES = ("torch", "torchscript", "onnxruntime")


@contextlib.contextmanager
def _eval_mode(module: nn.Module) -> Iterator[None]:
    previous = {m: m.training for m in module.modules()}
    module.eval()
    try:
        yield
    finally:
        for m, mode in previous.items():
            m.training = mode


@contextlib.contextmanager
def _exportable(module: nn.Module) -> Iterator[None]:
    """No autograd, every module in eval mode, the Mamba blocks' sequential scan, and
    nn.TransformerEncoderLayer's composite path (its fused inference kernel has no ONNX form)."""
    fastpath = torch.backends.mha.get_fastpath_enabled()
    torch.backends.mha.set_fastpath_enabled(False)
    try:
        with torch.no_grad(), _eval_mode(module), sequential_scan(module), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # tracer warnings: the shapes are fixed per graph by design
            yield
    finally:
        torch.backends.mha.set_fastpath_enabled(fastpath)


def _shape_key(inputs) -> tuple:
    return tuple((tuple(x.shape), x.dtype) for x in inputs)


class TracedPart:
    """``part(*tensors) -> tensor`` by a frozen TorchScript trace of ``module`` (one per input shape)."""

    def __init__(self, module: nn.Module):
        self.module = module
        self._graphs: dict[tuple, torch.jit.ScriptModule] = {}

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        key = _shape_key(inputs)
        if key not in self._graphs:
            with _exportable(self.module):
                traced = torch.jit.trace(self.module, tuple(inputs), check_trace=False)
                self._graphs[key] = torch.jit.freeze(traced.eval())
        with torch.no_grad():
            return self._graphs[key](*inputs)


class OnnxPart:
    """``part(*tensors) -> tensor``: ``module(*tensors)`` (one output) run by ONNX Runtime on CPU.

    ``threads``: ONNX Runtime's intra-op threads. 1 by default: these graphs are too small to
    split, and on a loaded machine a second spinning thread costs more than it gives.
    """

    def __init__(self, module: nn.Module, threads: int = 1):
        # here, not at the top: onnxruntime loads only for the callers that need it
        import onnxruntime as ort

        self.module = module
        self._options = ort.SessionOptions()
        self._options.intra_op_num_threads = int(threads)
        self._options.inter_op_num_threads = 1
        self._options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        self._options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self._sessions: dict[tuple, tuple] = {}

    def _export(self, inputs: tuple[torch.Tensor, ...]):
        # here, not at the top: onnxruntime loads only for the callers that need it
        import onnxruntime as ort

        names = [f"input{i}" for i in range(len(inputs))]
        buffer = io.BytesIO()
        with _exportable(self.module):
            # The TorchScript-based exporter: the graphs have fixed shapes (one per input shape),
            # which it traces in about a second; the dynamo exporter took 10-50 s per graph here.
            torch.onnx.export(self.module, inputs, buffer, input_names=names, output_names=["output"], dynamo=False)
        session = ort.InferenceSession(buffer.getvalue(), self._options, providers=["CPUExecutionProvider"])
        return session, names

    def __call__(self, *inputs: torch.Tensor) -> torch.Tensor:
        key = _shape_key(inputs)
        if key not in self._sessions:
            self._sessions[key] = self._export(tuple(x.detach().cpu() for x in inputs))
        session, names = self._sessions[key]
        out = session.run(None, {n: np.ascontiguousarray(x.detach().cpu().numpy()) for n, x in zip(names, inputs)})
        return torch.from_numpy(out[0])


def engine_part(engine: str, module: nn.Module, threads: int = 1):
    """``module`` run by ``engine``: ``torch`` (the module itself), ``torchscript`` or ``onnxruntime``."""
    if engine == "torch":
        return module
    if engine == "torchscript":
        return TracedPart(module)
    if engine == "onnxruntime":
        return OnnxPart(module, threads)
    raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
