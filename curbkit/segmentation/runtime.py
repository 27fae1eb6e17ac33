"""The segmenter's network on ONNX Runtime: the CPU engine of :class:`curbkit.segmentation.infer.Segmenter`.

Measured on this 2-core CPU (``python benchmarks/bench_segmenter.py``, the shipped b0 network at
640x1024, batch 2, both engines in the same run): PyTorch's oneDNN convolutions on channels-last
input were already 2.1x faster than on NCHW; ONNX Runtime's CPU execution provider runs the same
graph (exported once per ``Segmenter``, in memory) faster again: 3.25 against 1.66 images/s end to
end at 640x1024 input, 13.9 against 10.8 at 320x512, the same class on 99.9995 % of the pixels
(logits agree to 2e-4).  bfloat16 autocast on this CPU (AVX512-BF16, no AMX)
was no faster than float32, ``torch.compile`` needs minutes of compilation per process and a C++
toolchain; so the CPU engine is ONNX Runtime and CUDA stays with PyTorch (bfloat16 autocast).

The export uses PyTorch's TorchScript-based exporter at a fixed input size (the batch dimension
left free): the network has no data-dependent control flow, and that exporter needs no
``onnxscript``.
"""

from __future__ import annotations

import io
import warnings

import numpy as np
import onnxruntime as ort
import torch

__all__ = ["OnnxForward"]


class OnnxForward:
    """``forward(x)`` of a network as an ONNX Runtime session: NCHW float32 in, logits out (torch)."""

    def __init__(self, model: torch.nn.Module, input_size: tuple[int, int], threads: int | None = None) -> None:
        buf = io.BytesIO()
        x = torch.zeros(1, 3, *input_size)
        with warnings.catch_warnings(), torch.inference_mode():
            warnings.simplefilter("ignore")  # the exporter's deprecation and tracer notes
            torch.onnx.export(
                model.eval(),
                (x,),
                buf,
                dynamo=False,
                input_names=["x"],
                output_names=["logits"],
                dynamic_axes={"x": {0: "batch"}, "logits": {0: "batch"}},
                opset_version=17,
            )
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        self.session = ort.InferenceSession(buf.getvalue(), options, providers=["CPUExecutionProvider"])

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        inp = np.ascontiguousarray(x.detach().float().cpu().numpy())
        return torch.from_numpy(self.session.run(None, {"x": inp})[0])
