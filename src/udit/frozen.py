"""Frozen acting: a function of tensors whose weights no longer change, run by ONNX Runtime.

Where a policy's weights are fixed (``udit eval``, ``udit serve``, the grid's scoring of kept
checkpoints, an exported policy), one action chunk is a fixed graph: observations and the initial
noise in, the normalised chunk out, every sampling step unrolled. Traced once per input shape and
handed to ONNX Runtime, that graph runs with none of eager PyTorch's per-operator dispatch, which is
most of a batch-1 call on a CPU (docs/speed.md: ONNX Runtime against inductor with freezing and
AOTInductor, measured on the 2-core CPU, is why this one was kept).

The graph is traced from the policy in this process and lives in memory only: nothing is read
from a file, so an exported folder still holds weights and JSON alone. If the weights change after
all (a policy fine-tuned after loading), the change is seen at the next call and the graph is traced
again.
"""

from __future__ import annotations

import io
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch
from torch import Tensor

# Opset 17 has LayerNorm and every operator udit's networks and samplers export to.
OPSET = 17


def unavailable() -> str | None:
    """Why frozen acting cannot run in this process (a package missing), or None."""
    try:
        import onnx  # noqa: F401 - torch's exporter serialises through it
        import onnxruntime  # noqa: F401
    except ImportError as e:
        return f"{e.name} is not installed (pip install onnx onnxruntime)"
    return None


def weights_version(module: torch.nn.Module) -> int:
    """A number that changes whenever a parameter or buffer of ``module`` is written in place
    (an optimiser step, ``load_state_dict``): the sum of their version counters."""
    return sum(t._version for t in (*module.parameters(), *module.buffers()))


class FrozenFunction:
    """``function(*inputs) -> Tensor`` of ``module``'s fixed weights, run by ONNX Runtime.

    ``function`` must be deterministic given its inputs (no random draw inside: the caller draws the
    noise with its own generators and passes it in) and its control flow may depend on input shapes
    only, since tracing records one path. One session is built per input shapes, on first use, with
    as many threads as torch uses then (one in udit's evaluation workers)."""

    def __init__(self, module: torch.nn.Module, function: Callable[..., Tensor]) -> None:
        self.module, self.function = module, function
        self.sessions: dict[tuple, Any] = {}
        self.version = weights_version(module)

    def __call__(self, *inputs: Tensor) -> Tensor:
        session = self.prepare(*inputs)
        names = {i.name for i in session.get_inputs()}  # the exporter drops an input the graph never reads
        feed = {f"in{i}": t.detach().cpu().numpy() for i, t in enumerate(inputs) if f"in{i}" in names}
        return torch.from_numpy(session.run(None, feed)[0])

    def prepare(self, *inputs: Tensor) -> Any:
        """The session for inputs of these shapes and dtypes, built now if it was not (a server builds
        its batch-1 graph before it answers, so that no request waits for the trace)."""
        version = weights_version(self.module)
        if version != self.version:  # the weights moved: a traced graph holds the old ones
            self.sessions.clear()
            self.version = version
        key = tuple((tuple(t.shape), t.dtype) for t in inputs)
        if key not in self.sessions:
            self.sessions[key] = self._session(inputs)
        return self.sessions[key]

    def _session(self, inputs: Sequence[Tensor]) -> Any:
        import onnxruntime

        # Traced outside inference mode (the exporter records autograd-free ops on ordinary tensors),
        # on fresh tensors of the same shapes: an inference tensor cannot be used outside inference mode.
        with torch.inference_mode(False), torch.no_grad():
            examples = tuple(torch.zeros(t.shape, dtype=t.dtype) for t in inputs)
            buffer = io.BytesIO()
            with warnings.catch_warnings():
                # The tracer's notes on Python values (a step's index, a batch size) it records as
                # constants: exactly what a graph for these shapes and this step count wants.
                warnings.simplefilter("ignore")
                torch.onnx.export(_Traced(self.module, self.function), examples, buffer, dynamo=False,
                                  opset_version=OPSET, input_names=[f"in{i}" for i in range(len(examples))],
                                  output_names=["out"])
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = torch.get_num_threads()
        options.inter_op_num_threads = 1
        options.log_severity_level = 3  # errors only: its warnings about unused initialisers are noise here
        return onnxruntime.InferenceSession(buffer.getvalue(), options, providers=["CPUExecutionProvider"])


class _Traced(torch.nn.Module):
    """``function`` as a module the exporter can trace, with ``module``'s weights as its own."""

    def __init__(self, module: torch.nn.Module, function: Callable[..., Tensor]) -> None:
        super().__init__()
        self.inner, self.function = module, function

    def forward(self, *inputs: Tensor) -> Tensor:
        return self.function(*inputs)
