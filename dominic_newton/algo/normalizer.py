"""Empirical observation normaliser: running mean and variance on the device (Chan et al.'s parallel update)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

__all__ = ["EmpiricalNormalizer", "MomentsFn"]

MomentsFn = Callable[[float, torch.Tensor, torch.Tensor], tuple[float | torch.Tensor, torch.Tensor, torch.Tensor]]
"""``(count, mean [..., D], var [..., D]) -> (count, mean, var)``: the moments of a batch combined with others'."""


class EmpiricalNormalizer(nn.Module):
    """y = clip((x - mean) / (std + eps), -clip, clip) with running statistics over every sample seen in training.

    State (buffers, saved in checkpoints): ``mean [..., D]``, ``var [..., D]``, ``count [...]`` (float64 to stay
    exact); ``...`` is the member axis ``members`` (``dominic_newton.algo.members``), each member with its own
    statistics of its own samples.

    Args:
        dim: feature size D.
        eps: added to the std (units of x).
        clip: symmetric clip of the normalised value.
        members: the leading member shape: () for one run, (P,) for a population.
        combine_moments: optional ``combine_moments(count, mean [..., D], var [..., D]) -> (count, mean, var)`` that
            turns a batch's moments into those of the union with other processes' batches (data parallel:
            ``Ranks.combine_moments``), so that every process folds in the same statistics.
    """

    def __init__(
        self,
        dim: int,
        *,
        eps: float = 1e-2,
        clip: float = 10.0,
        members: tuple[int, ...] = (),
        combine_moments: MomentsFn | None = None,
    ):
        super().__init__()
        self.eps = eps
        self.clip = clip
        self.combine_moments = combine_moments
        self.register_buffer("mean", torch.zeros(*members, dim))
        self.register_buffer("var", torch.ones(*members, dim))
        self.register_buffer("count", torch.zeros(members, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        """Fold a batch x [..., B, D] into the running statistics (no host sync)."""
        batch_count = float(x.shape[-2])
        batch_mean = x.mean(dim=-2)
        batch_var = x.var(dim=-2, unbiased=False)
        if self.combine_moments is not None:
            batch_count, batch_mean, batch_var = self.combine_moments(batch_count, batch_mean, batch_var)
        total = self.count + batch_count
        # Parallel combination of two (mean, M2) pairs: delta = mb - ma, mean = ma + delta nb / n,
        # M2 = M2a + M2b + delta^2 na nb / n.
        frac_b = (batch_count / total).to(x.dtype).unsqueeze(-1)
        frac_a = 1.0 - frac_b
        delta = batch_mean - self.mean
        self.mean.add_(delta * frac_b)
        self.var.copy_(self.var * frac_a + batch_var * frac_b + delta.square() * frac_a * frac_b)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Normalise x [..., B, D] with the current statistics (the statistics are constants for autograd)."""
        y = (x - self.mean.unsqueeze(-2)) / (self.var.sqrt().unsqueeze(-2) + self.eps)
        return y.clamp(-self.clip, self.clip)
