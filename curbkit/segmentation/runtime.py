"""The segmenter's network on ONNX Runtime: the CPU engine of :class:`curbkit.segmentation.infer.Segmenter`.

Measured on this 2-core CPU (``python benchmarks/bench_segmenter.py``, the shipped b0 network at
640x1024, batch 2, both engines in the same run): PyTorch's oneDNN convolutions on channels-last
input were already 2.1x faster than on NCHW; ONNX Runtime's CPU execution provider runs the same
graph (exported once per ``Segmenter``, in memory) faster again: 3.25 against 1.66 images/s end to
end at 640x1024 input, 13.9 against 10.8 at 320x512, the same class on 99.9995 % of the pixels
(logits agree to 2e-4); with the arg-max compiled too, 4.66 against 1.76 for ``predict`` as it was
before (2026-12-22, docs/measurements.md).  bfloat16 autocast on this CPU (AVX512-BF16, no AMX)
was no faster than float32, ``torch.compile`` needs minutes of compilation per process and a C++
toolchain; so the CPU engine is ONNX Runtime and CUDA stays with PyTorch (bfloat16 autocast).

The export uses PyTorch's TorchScript-based exporter at a fixed input size (the batch dimension
left free): the network has no data-dependent control flow, and that exporter needs no
``onnxscript``.  It takes 2-3 s on this CPU, paid by every process that segments; a checkpoint's
graph is therefore kept in :func:`curbkit.paths.cache_dir` (:func:`onnx_cache_path`) and read
from there by the processes after the first.
"""

from __future__ import annotations

import hashlib
import io
import logging
import warnings
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

from curbkit.io.files import OutputError, atomic_write_bytes
from curbkit.paths import cache_dir
from curbkit.segmentation import model as network

__all__ = ["OnnxForward", "export_onnx", "onnx_cache_path"]

log = logging.getLogger(__name__)
OPSET = 17


class OnnxForward:
    """``forward(x)`` of a network as an ONNX Runtime session: NCHW float32 in, logits out (torch).

    ``cache``: a file the exported graph is kept in and read from (exporting takes seconds, and
    every process that segments exports again: each worker of the main job, the recording); its
    name must say what it was exported from (:func:`onnx_cache_path`).  A cache file that ONNX
    Runtime cannot read is exported and written again."""

    def __init__(
        self, model: torch.nn.Module, input_size: tuple[int, int], threads: int | None = None, cache: Path | None = None
    ) -> None:
        options = ort.SessionOptions()
        options.intra_op_num_threads = threads or torch.get_num_threads()
        options.inter_op_num_threads = 1
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL

        def session(graph: bytes) -> ort.InferenceSession:
            return ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])

        if cache is not None and cache.is_file():
            try:
                self.session = session(cache.read_bytes())
                return
            except Exception:  # noqa: BLE001 - a damaged cache file is replaced
                pass
        graph = export_onnx(model, input_size)
        if cache is not None:
            try:
                atomic_write_bytes(cache, graph)
            except OutputError as e:  # a read-only place: every process exports again, as without a cache
                log.warning("the segmenter's ONNX graph is not cached: %s", e)
        self.session = session(graph)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        inp = np.ascontiguousarray(x.detach().float().cpu().numpy())
        return torch.from_numpy(self.session.run(None, {"x": inp})[0])


def export_onnx(model: torch.nn.Module, input_size: tuple[int, int]) -> bytes:
    """The network as an ONNX graph (opset :data:`OPSET`, the batch dimension free)."""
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
            opset_version=OPSET,
        )
    return buf.getvalue()


def onnx_cache_path(checkpoint: str | Path, input_size: tuple[int, int]) -> Path:
    """Where the ONNX graph of ``checkpoint`` at ``input_size`` is kept: below
    :func:`curbkit.paths.cache_dir`, named by the checkpoint's content and the network's code
    (:mod:`curbkit.segmentation.model`), the input size, the torch version and the opset (a
    retrained checkpoint, a changed network or another exporter is another file)."""
    h = hashlib.sha256(Path(checkpoint).read_bytes())
    h.update(Path(network.__file__).read_bytes())  # the network's code: the same weights in another graph
    digest = h.hexdigest()[:16]
    h, w = input_size
    return cache_dir() / "onnx" / f"segmenter-{digest}-{h}x{w}-torch{torch.__version__}-opset{OPSET}.onnx"
