"""A step of fixed-shape tensors replayed through a CUDA graph: the learner's rollout step and its update's minibatch
step."""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from typing import Any

import torch


class RecordedStep:
    """``fn(*inputs)`` through a CUDA graph: ``eager_calls`` ordinary calls first, on a side stream (lazy
    initialisation and autograd's stream bookkeeping happen outside the capture, as CUDA graph capture requires), then
    one capture on the inputs' copies (``before_capture()`` just before it), then replays with each call's inputs
    copied into them.

    ``fn`` must be a device-only function of its tensor inputs and of state it changes in place (no host reads, no
    tensor rebinding): a replay reruns its kernels on the same buffers and none of its Python. Its random draws come
    from ``generators`` (registered with the graph, so each replay draws anew). Every call, capture included, performs
    exactly one real step and returns the outputs of that step (a replay returns the same output tensors, overwritten).
    If the capture fails (an op a graph cannot hold, a torch without generator registration), ``fn`` runs eagerly
    from then on, ``failed`` says why, and the warning names ``flag``, the setting that skips the attempt."""

    def __init__(
        self,
        fn: Callable[..., Any],
        *,
        what: str,
        flag: str,
        generators: Sequence[torch.Generator] = (),
        eager_calls: int = 1,
        before_capture: Callable[[], None] | None = None,
    ):
        self.fn, self.what, self.flag = fn, what, flag
        self.generators, self.eager_calls, self.before_capture = list(generators), eager_calls, before_capture
        self.failed: str | None = None
        self.drop()

    def drop(self) -> None:
        """Forget the recording (the state ``fn`` reads was rebound, or its inputs change shape): the next calls
        record it afresh."""
        self.graph: torch.cuda.CUDAGraph | None = None
        self.inputs: list[torch.Tensor] = []
        self.outputs: Any = None
        self.calls = 0

    def __call__(self, *inputs: torch.Tensor) -> Any:
        if self.graph is not None:
            for static, x in zip(self.inputs, inputs, strict=True):
                static.copy_(x)
            self.graph.replay()
            return self.outputs
        if self.failed is not None:
            return self.fn(*inputs)
        if self.calls < self.eager_calls:
            self.calls += 1
            main = torch.cuda.current_stream(inputs[0].device)
            side = torch.cuda.Stream(inputs[0].device)
            side.wait_stream(main)
            with torch.cuda.stream(side):
                out = self.fn(*inputs)
            main.wait_stream(side)
            return out
        self.inputs = [x.clone() for x in inputs]
        if self.before_capture is not None:
            self.before_capture()
        graph = torch.cuda.CUDAGraph()
        try:
            for g in self.generators:
                graph.register_generator_state(g)
            with torch.cuda.graph(graph):
                self.outputs = self.fn(*self.inputs)
        except (RuntimeError, AttributeError) as e:
            self.failed = str(e)
            warnings.warn(
                f"recording {self.what} as a CUDA graph failed ({e}); it runs eagerly from now on "
                f"(set {self.flag}=False to skip the attempt)",
                RuntimeWarning,
                stacklevel=3,
            )
            self.drop()
            return self.fn(*inputs)  # a failed capture ran nothing: this is the step
        self.graph = graph
        graph.replay()  # capture only records: this replay is the step itself
        return self.outputs
