"""The member axis: one learner for P independent DOMiNiC runs (a population), stacked along a leading axis.

Every tensor of the learner has an optional leading member axis, written ``...`` in the shapes of the docstrings:
empty for one run (``[n, d]``, today's shapes and checkpoints), ``[P]`` for a population of P members (``[P, n, d]``).
The learner's code is the same for both: reductions name their dimension from the end (``dim=-2``), per-sample lookups
go through ``gather_rows``. What must stay per member where one tensor holds them all is here: each member's config
and seed (``member_configs``) and the settings in which members may differ (``MEMBER_FIELDS``, as per-member tensors:
``MemberSettings``), random draws from each member's own generator (``per_member``), gradient-norm clipping by each
member's own norm, and a member's slice of an optimiser's state in a single run's form (so that a member's checkpoint
is a single run's checkpoint).

Nothing couples two members: their parameters are disjoint slices, their losses are summed (so each gets the gradient
of its own loss) and Adam is elementwise (one optimiser over the stacked parameters is P optimisers, stepping in
lockstep). One forward pass and one update step per minibatch serve all members, each on its own N worlds, with its
own advantage normalisation, minibatches, losses, gradient-norm clips, multipliers and their clamp, aggregate
weights, moving averages, psi, alpha, l0, normaliser and generator. The members share the phase, the PPO and network
settings and every ``DominicCfg`` field but ``MEMBER_FIELDS``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence

import torch

from ..train_cfg import DominicCfg

__all__ = [
    "MEMBER_FIELDS",
    "MemberSettings",
    "check_member_cfgs",
    "clip_grad_norm_",
    "gather_rows",
    "load_optimizer_state",
    "member_configs",
    "optimizer_state",
    "per_member",
]

MEMBER_FIELDS: tuple[str, ...] = (
    "alpha",
    "l0",
    "intrinsic",
    "lagrange_update",
    "lagrange_lr",
    "pid_kp",
    "pid_ki",
    "pid_kd",
    "constraint_margin",
    "diversity_entropy_coef",
    "mu_clamp",
    "group_weights",
    "intrinsic_weight",
)
"""The ``DominicCfg`` fields in which the members of one learner may differ (``MemberSettings``); every other field is
one value for the whole population (it shapes the stacked tensors, branches the update or sets an optimiser)."""


def check_member_cfgs(cfgs: Sequence[DominicCfg]) -> None:
    """ValueError (one line, naming the flag) unless the members' configs differ in ``MEMBER_FIELDS`` only."""
    for k, cfg in enumerate(cfgs[1:], start=1):
        for f in dataclasses.fields(DominicCfg):
            if f.name not in MEMBER_FIELDS and getattr(cfg, f.name) != getattr(cfgs[0], f.name):
                raise ValueError(
                    f"population: member {k} has another --dominic.{f.name.replace('_', '-')} than member 0 (members "
                    f"may differ in {', '.join(MEMBER_FIELDS)} only)"
                )


def member_configs(
    dominic: DominicCfg | Sequence[DominicCfg], seed: int | Sequence[int]
) -> tuple[tuple[int, ...], list[DominicCfg], list[int]]:
    """The member axis of a learner built with ``dominic`` and ``seed``: one config and an int seed give a single run
    (shape ``()``), sequences of P of each a population (shape ``(P,)``). Returns (shape, the configs, the seeds).
    ValueError (one line) for a count mismatch or configs that differ outside ``MEMBER_FIELDS``."""
    one = isinstance(dominic, DominicCfg)
    cfgs = [dominic] if one else list(dominic)
    seeds = [seed] if one else list(seed)
    if one != isinstance(seed, int) or len(seeds) != len(cfgs):
        raise ValueError(f"DominicPPO: {len(cfgs)} configs for {len(seeds)} seeds (one per member)")
    check_member_cfgs(cfgs)
    return (() if one else (len(cfgs),)), cfgs, seeds


@dataclasses.dataclass(frozen=True)
class MemberSettings:
    """The ``MEMBER_FIELDS`` of each member as device tensors of the member shape ``[...]`` (``alpha`` [..., m]).

    The repulsive reward is VdW with l0 = inf (1 - (l / inf)^3 = 1), so that members of either intrinsic reward share
    one computation; ``vdw`` says whether any member needs it."""

    alpha: torch.Tensor  # optimality ratios alpha^j [..., m]
    l0: torch.Tensor  # VdW equilibrium distance [...], inf for the repulsive reward
    vdw: bool
    lagrange_lr: torch.Tensor  # [...]
    pid: torch.Tensor  # bool [...]: the PID Lagrangian, else the gradient step
    kp: torch.Tensor  # [...]
    ki: torch.Tensor  # [...]
    kd: torch.Tensor  # [...]
    constraint_margin: torch.Tensor  # [...]: the multipliers' setpoint above each bound, relative to it
    diversity_entropy_coef: torch.Tensor  # [...]: the entropy bonus's coefficient in the diversity phase
    mu_clamp: torch.Tensor  # [...]: |mu| bound
    group_weights: torch.Tensor  # [..., m]: w_j of the aggregate advantage
    intrinsic_weight: torch.Tensor  # [...]: c of the aggregate advantage

    @classmethod
    def of(
        cls, cfgs: Sequence[DominicCfg], shape: tuple[int, ...], device: torch.device, *, entropy_coef: float
    ) -> MemberSettings:
        """``entropy_coef``: the PPO entropy coefficient, a member's diversity-phase one where it gives none."""

        def each(value) -> torch.Tensor:
            return torch.tensor([value(c) for c in cfgs], device=device).reshape(shape)

        def each_group(value) -> torch.Tensor:  # a per-group tuple of each member [..., m]
            return torch.tensor([value(c) for c in cfgs], dtype=torch.float32, device=device).reshape(*shape, -1)

        return cls(
            alpha=each_group(lambda c: c.alpha),
            l0=each(lambda c: c.l0 if c.intrinsic == "vdw" else float("inf")).float(),
            vdw=any(c.intrinsic == "vdw" for c in cfgs),
            lagrange_lr=each(lambda c: c.lagrange_lr).float(),
            pid=each(lambda c: c.lagrange_update == "pid"),
            kp=each(lambda c: c.pid_kp).float(),
            ki=each(lambda c: c.pid_ki).float(),
            kd=each(lambda c: c.pid_kd).float(),
            constraint_margin=each(lambda c: c.constraint_margin).float(),
            diversity_entropy_coef=each(
                lambda c: entropy_coef if c.diversity_entropy_coef is None else c.diversity_entropy_coef
            ).float(),
            mu_clamp=each(lambda c: c.mu_clamp).float(),
            group_weights=each_group(lambda c: c.group_weights),
            intrinsic_weight=each(lambda c: c.intrinsic_weight).float(),
        )


def per_member(
    members: tuple[int, ...], generators: Sequence[torch.Generator], draw: Callable[[torch.Generator], torch.Tensor]
) -> torch.Tensor:
    """``draw(generator)`` for each member's generator: [...] for one run (``members == ()``, one generator), stacked
    [P, ...] for a population (P generators, member k's values exactly what its single run draws)."""
    if not members:
        return draw(generators[0])
    return torch.stack([draw(g) for g in generators])


def gather_rows(table: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Each member's rows of its own table: table [..., n, *rest], index [..., B] (int64, in [0, n)) ->
    [..., B, *rest] with out[k, b] = table[k, index[k, b]] (for one run, ``table[index]``)."""
    if index.ndim == 1:
        return table[index]
    member = torch.arange(index.shape[0], device=index.device)[:, None]
    return table[member, index]


def clip_grad_norm_(params: Iterable[torch.Tensor], max_norm: float, lead: int) -> None:
    """``torch.nn.utils.clip_grad_norm_`` for each member on its own: with ||g_k|| the norm of member k's gradients
    (over every parameter's slice k), g_k <- g_k min(1, max_norm / (||g_k|| + 1e-6)). ``lead`` is the number of
    member axes (0 for one run: the plain clip). No host sync."""
    grads = [p.grad for p in params if p.grad is not None]
    if not grads:
        return
    # [..., params]: each member's norms in one contiguous row, reduced as torch reduces a single run's
    norms = torch.stack([torch.linalg.vector_norm(g, dim=tuple(range(lead, g.ndim))) for g in grads], dim=-1)
    coef = (max_norm / (torch.linalg.vector_norm(norms, dim=-1) + 1e-6)).clamp(max=1.0)  # [...]
    for g in grads:
        g.mul_(coef.reshape(coef.shape + (1,) * (g.ndim - lead)))


def _param_list(opt: torch.optim.Optimizer) -> list[torch.Tensor]:
    """The optimiser's parameters in its state_dict's numbering."""
    return [p for group in opt.param_groups for p in group["params"]]


def optimizer_state(opt: torch.optim.Optimizer, member: int | None) -> dict:
    """A copy of ``opt.state_dict()`` (its tensors cloned, not the optimiser's live ones, which its next step changes
    in place), or for ``member`` k of its slice in the form a single run's optimiser has: every parameter-shaped state
    tensor (Adam's moments) indexed at k, scalar ones (Adam's step, shared by the members) whole."""
    state = opt.state_dict()

    def own(v):
        return (v if member is None or v.ndim == 0 else v[member]).clone()

    per_param = {
        i: {key: own(v) if torch.is_tensor(v) else v for key, v in entry.items()} for i, entry in state["state"].items()
    }
    return {"state": per_param, "param_groups": state["param_groups"]}


def load_optimizer_state(opt: torch.optim.Optimizer, saved: dict, member: int | None) -> None:
    """Restore ``optimizer_state(opt, member)``: for ``member`` k, its slice of every parameter-shaped state tensor
    (the other members' slices are kept; a state never created yet starts at zero) and the scalar entries, which
    the members share (they step in lockstep: ValueError, one line, when the saved step count differs from the
    other members'). The hyper-parameters stay this optimiser's, and so do its device flags: a GPU optimiser's
    state (fused, capturable Adam) loads into a CPU one, and the other way round."""
    current = opt.state_dict()
    if member is None:
        opt.load_state_dict({"state": saved["state"], "param_groups": current["param_groups"]})
        return
    merged = dict(current["state"])
    for i, p in enumerate(_param_list(opt)):
        entry = saved["state"].get(i)
        if entry is None:
            continue
        mine, new = current["state"].get(i, {}), {}
        for key, v in entry.items():
            if torch.is_tensor(v) and v.ndim > 0:
                full = mine[key].clone() if key in mine else torch.zeros(p.shape, dtype=v.dtype, device=p.device)
                full[member].copy_(v)
                new[key] = full
            else:
                if key in mine and torch.is_tensor(v) and float(mine[key]) != float(v):
                    raise ValueError(
                        f"population: member {member}'s optimiser state has {key} {float(v):g}, the others "
                        f"{float(mine[key]):g} (members must start from one checkpoint and step together)"
                    )
                new[key] = v.clone() if torch.is_tensor(v) else v  # not the saved learner's live counter
        merged[i] = new
    opt.load_state_dict({"state": merged, "param_groups": current["param_groups"]})
