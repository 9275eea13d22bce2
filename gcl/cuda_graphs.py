"""A pure function of tensors replayed as one CUDA graph, for the small per-step work of collection.

:class:`GraphedFunction` is for the tensor bookkeeping that runs between two env steps (tens of
small kernels, each costing more host time to launch than device time to run): captured once,
each later call is one copy of its inputs and one replay. Unlike tensordict's ``CudaGraphModule``
(which the policy network and the PPO step use), a call does not wait for the device, so the
host can queue the next step while the device runs this one.
"""

from __future__ import annotations

from typing import Callable, Sequence

import torch


class GraphedFunction:
    """``fn(*inputs) -> tuple[Tensor, ...]`` on CUDA tensors, replayed as one captured CUDA graph.

    The first ``warmup`` calls run ``fn`` eagerly on a side stream (as capture needs), the next
    one captures it, and every later call copies its inputs into the captured inputs and replays.
    ``fn`` must be a pure function of its inputs and of tensors that stay where they are (constants
    it closes over, read by the replays as they are then): no host reads, no random draws, inputs
    of fixed shapes and dtypes. The outputs of a replay are the graph's own buffers, overwritten by
    the next call: clone what must outlive it. On a CPU tensor (or with ``enabled=False``) a call
    is ``fn`` itself.

    Args:
        fn: the function.
        warmup: eager calls before the capture.
        enabled: replay as a CUDA graph on CUDA inputs.
        constants: the tensors ``fn`` reads besides its inputs (kept alive here, since the graph reads
            their memory; ``None`` entries allowed).
    """

    def __init__(self, fn: Callable[..., Sequence[torch.Tensor]], warmup: int = 2, enabled: bool = True,
                 constants: Sequence[torch.Tensor | None] = ()):
        self.fn, self.warmup, self.enabled = fn, warmup, enabled
        self.constants = tuple(constants)
        self.calls = 0
        self.graph: torch.cuda.CUDAGraph | None = None
        self._inputs: list[torch.Tensor] = []
        self._outputs: tuple[torch.Tensor, ...] = ()

    @property
    def captured(self) -> bool:
        return self.graph is not None

    def __call__(self, *inputs: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if not self.enabled or inputs[0].device.type != "cuda":
            return tuple(self.fn(*inputs))
        if self.graph is not None:
            torch._foreach_copy_(self._inputs, list(inputs))
            self.graph.replay()
            return self._outputs
        side = torch.cuda.Stream(inputs[0].device)
        side.wait_stream(torch.cuda.current_stream())
        if self.calls < self.warmup:
            self.calls += 1
            with torch.cuda.stream(side):
                out = tuple(self.fn(*inputs))
            torch.cuda.current_stream().wait_stream(side)
            return out
        with torch.cuda.stream(side):
            self._inputs = [x.clone() for x in inputs]
        torch.cuda.current_stream().wait_stream(side)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph, capture_error_mode="thread_local"):  # other threads (JAX's runtime) may call CUDA
            self._outputs = tuple(self.fn(*self._inputs))
        self.graph = graph
        graph.replay()
        return self._outputs
