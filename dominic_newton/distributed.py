"""Several processes of one launch (``torchrun --nproc-per-node G``) through torch.distributed: the only module that
calls it.

Data-parallel training (``Runner(cfg, ranks=...)``): one run of ``env.num_envs`` worlds is split over the G ranks.
Rank r simulates the run's worlds ``[r n, (r + 1) n)``, ``n = num_envs / G``, on its own device (``cuda:LOCAL_RANK``
with NCCL, or the CPU with gloo), with the random streams those worlds have in a single run of all of them
(``LocalNavEnv(shard=...)``): the ranks' worlds are distinct and together they are the single run's. Every rank
holds the same learner, because every input of its state is the run's, not the rank's:

  - every minibatch: the gradients of the policy and critics, and of the successor features, averaged over the
    ranks in one flat buffer each, before the grad-norm clipping (which so sees the run's gradient);
  - every minibatch: the per-skill sums of the value targets behind vbar (``skill_mean(reduce=...)``); mu follows
    from vbar and v* from vbar at the expert's end, so they agree without an exchange of their own;
  - every update: the per-skill sums of psi^z(s_0) over the initial-state buffers behind psi;
  - every ``act``: the moments of the observation batch (the normaliser), and every update those of the advantages
    (their normalisation), gathered from the ranks and combined (``Ranks.combine_moments``);
  - the action noise and skill draws are drawn for all the run's worlds from the learners' one generator, each rank
    taking its rows, so the generator stays the same on every rank;
  - the initial weights come from the same seeds on every rank (CPU generators), so nothing is broadcast.

Each rank cuts its own samples into ``ppo.num_minibatches`` minibatches: the run's minibatch is the union of the
ranks', as large as a single run's. The initial-state buffer of a rank holds its share, ceil(capacity / G), of
``dominic.initial_state_buffer``. The losses and the episode statistics of the metrics are reduced over the ranks;
rank 0 alone writes files and shows the progress. All exchanges are collectives on device tensors: nothing is read
back to the host for them. On CUDA the minibatch step, all-reduces included, is recorded as one CUDA graph (NCCL
collectives can be captured); ``--ppo.cuda-graph False`` runs it eagerly.

The learner (``DominicPPO``) reaches the ranks through ``shard``, ``size`` and four reductions, each called in one
named place: ``average_gradients`` (every optimiser step), ``sum_`` (the per-skill sums), ``combine_moments`` (the
normaliser and the advantages) and ``mean_`` (the logged losses). A learner of one process holds
``algo.ppo.OneProcess`` instead, whose reductions leave everything as it is.

A study (``examples/study.py``) uses the ranks only to place its members (member k on rank k mod G) and to gather
their results.
"""

from __future__ import annotations

import os
from typing import Any

import torch
import torch.distributed as dist

from .config import bad, resolve_device

__all__ = ["Ranks", "check_data_parallel", "check_device", "launched_ranks", "print_main"]


def launched_ranks() -> int:
    """The number of processes torchrun started (``WORLD_SIZE``); 1 outside torchrun."""
    return int(os.environ.get("WORLD_SIZE", "1"))


def check_data_parallel(cfg, size: int) -> None:
    """The one-line errors of a training config that ``size`` ranks cannot split (``TrainCfg``'s flags)."""
    if size == 1:
        return
    n = cfg.env.num_envs
    if n % size:
        multiples = ", ".join(str(size * k) for k in range(1, 4))
        bad("env.num-envs", n, f"a multiple of the {size} ranks of torchrun --nproc-per-node ({multiples}, ...)")
    batch = n // size * cfg.schedule.num_steps_per_env
    if cfg.ppo.num_minibatches > batch:
        bad(
            "ppo.num-minibatches",
            cfg.ppo.num_minibatches,
            f"an integer in [1, {batch}] (a rank's num_envs * num_steps)",
        )
    check_device(cfg.device, size)


def check_device(device: str | None, size: int) -> None:
    """The one-line error of a ``--device`` that ``size`` ranks cannot share (each takes its own GPU)."""
    if size > 1 and device not in (None, "cpu", "cuda"):
        bad("device", device, "cpu or cuda under torchrun (rank r takes cuda:LOCAL_RANK)")


class Ranks:
    """This process among the ranks of the launch: ``rank``, ``size`` (G), its ``device``, and the
    collectives the learner and the runner use. Build it with ``Ranks.start``; ``stop`` ends the process group."""

    def __init__(self, *, rank: int, size: int, device: torch.device):
        self.rank, self.size, self.device = rank, size, device

    @classmethod
    def start(cls, device: str | None = None) -> Ranks:
        """Join torchrun's process group: NCCL on ``cuda:LOCAL_RANK`` (``device`` None or 'cuda' where CUDA is
        available), gloo on the CPU (``device`` 'cpu', or no CUDA)."""
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        if device == "cpu" or not torch.cuda.is_available():
            dev = torch.device("cpu")
            dist.init_process_group("gloo")
        else:
            dev = torch.device(resolve_device(f"cuda:{local_rank}"))
            torch.cuda.set_device(dev)
            dist.init_process_group("nccl", device_id=dev)
        return cls(rank=dist.get_rank(), size=dist.get_world_size(), device=dev)

    def stop(self) -> None:
        """End the process group once every rank is here (a rank that tore down its connections while another was
        still at its last save has aborted gloo). Call it on a normal exit only: after an error torchrun ends the
        ranks, and a rank that stops elsewhere would never reach the barrier."""
        dist.barrier()
        dist.destroy_process_group()

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def shard(self, n: int) -> slice:
        """This rank's rows of a tensor over the run's ``size * n`` worlds."""
        return slice(self.rank * n, (self.rank + 1) * n)

    # -- collectives (device tensors; every rank calls each of them in the same order) ----------------------------
    def sum_(self, *tensors: torch.Tensor) -> None:
        """Sum each tensor over the ranks, in place, in one all-reduce of a flat buffer (of one dtype)."""
        self._all_reduce(tensors, scale=None)

    def mean_(self, *tensors: torch.Tensor) -> None:
        """Average each tensor over the ranks, in place, in one all-reduce of a flat buffer (of one dtype)."""
        self._all_reduce(tensors, scale=1.0 / self.size)

    def average_gradients(self, optimizer: torch.optim.Optimizer) -> None:
        """The gradients of ``optimizer``'s parameters averaged over the ranks, in one flat all-reduce: with the
        same number of samples per rank this is the gradient of the loss over every rank's minibatch."""
        grads = [p.grad for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
        self.mean_(*grads)

    def combine_moments(
        self, count: float, mean: torch.Tensor, var: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The moments of the union of the ranks' batches from each batch's ``count``, ``mean [D]`` and population
        ``var [D]`` (Chan et al.): mean = sum_r c_r m_r / c, M2 = sum_r c_r (v_r + (m_r - mean)^2), var = M2 / c.
        Gathered and combined in rank order on every rank, so every rank gets the same bits.
        Returns (count c as a float64 scalar tensor, mean [D], var [D])."""
        local = torch.cat([torch.full((1,), count, dtype=mean.dtype, device=mean.device), mean, var])
        parts = [torch.empty_like(local) for _ in range(self.size)]
        dist.all_gather(parts, local)
        rows = torch.stack(parts)  # [G, 1 + 2 D]
        d = mean.shape[0]
        counts, means, vars_ = rows[:, :1], rows[:, 1 : 1 + d], rows[:, 1 + d :]
        total = counts.double().sum()
        w = counts / total.to(mean.dtype)
        combined = (w * means).sum(dim=0)
        return total, combined, (w * (vars_ + (means - combined).square())).sum(dim=0)

    def all_gather(self, tensor: torch.Tensor) -> torch.Tensor:
        """The ranks' tensors (same shape on each) concatenated along dim 0 in rank order."""
        parts = [torch.empty_like(tensor) for _ in range(self.size)]
        dist.all_gather(parts, tensor.contiguous())
        return torch.cat(parts)

    def gather_objects(self, obj: Any) -> list[Any] | None:
        """Every rank's ``obj`` (dicts, lists, tensors and plain values; tensors are copied to the host first) on
        rank 0, in rank order; None on the others."""
        out = [None] * self.size if self.is_main else None
        dist.gather_object(_to_host(obj), out, dst=0)
        return out

    @staticmethod
    def _all_reduce(tensors: tuple[torch.Tensor, ...], scale: float | None) -> None:
        flat = torch.cat([t.reshape(-1) for t in tensors])
        dist.all_reduce(flat)
        if scale is not None:
            flat.mul_(scale)
        i = 0
        for t in tensors:
            t.copy_(flat[i : i + t.numel()].view_as(t))
            i += t.numel()


def _to_host(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _to_host(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return type(obj)(_to_host(v) for v in obj)
    return obj


def print_main(*args, file=None, **kw) -> None:
    """``print`` on rank 0 of a launch only, or in a process started without torchrun (every rank runs the same
    command: one line, not G); usable before any process group exists. ``file`` is ``sys.stdout`` at the call, as
    for ``print`` (a redirected or captured stdout gets the line)."""
    if os.environ.get("RANK", "0") == "0":
        print(*args, file=file, **kw)
