"""Skill-masked networks: policy, the four critics (3 extrinsic + 1 intrinsic) and the successor features psi(s).

Skill conditioning follows the paper ("Method"): the observation carries no skill; every network has one fixed binary
mask per skill on each hidden layer (unit kept with probability ``keep_prob``, sampled once from a seed before
training, stored as buffers so checkpoints carry them). The skill of each sample picks its masks by a gather, so a batch
of mixed skills is one forward pass.

``MaskedMLP`` holds ``num_heads`` independent MLPs with weights stacked along a head axis ([K, in, out]) and evaluates
them with batched matrix products: the four critics are one module producing [B, 4] values, each with its own hidden
weights and its own masks (as four separate networks would have), at the cost of one pass. A population's members
stack the same way, along a leading member axis (``...`` in the shapes, ``dominic_newton.algo.members``): built from
one generator per member, every tensor gets a leading [P] and one pass evaluates all members on their own inputs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from .members import gather_rows, per_member

__all__ = ["MaskedMLP", "GaussianPolicy", "DominicNetworks", "aligned_rows"]


def aligned_rows(x: torch.Tensor) -> torch.Tensor:
    """``x`` [..., B, D] as a view whose rows start every 4 floats (16 bytes), padded (a copy) if they do not.

    cuBLAS's vectorised float32 kernels want an aligned leading dimension, which rows of the 171-float observation do
    not have. The values are unchanged: only where each row starts in memory. The update with this padding and split
    weight gradients is what docs/performance.md measures ("The weight gradients' split"); with one reduction the
    padding alone made it 1.4 % slower on an H200, not faster."""
    if x.stride(-1) == 1 and x.stride(-2) % 4 == 0 and x.data_ptr() % 16 == 0:
        return x
    return torch.nn.functional.pad(x, (0, -x.shape[-1] % 4))[..., : x.shape[-1]]


class MaskedMLP(nn.Module):
    """``num_heads`` MLPs with ELU hidden layers and per-skill binary masks on every hidden unit.

    h_1 = m^z_1 * elu(x W_1^k + b_1^k),  h_{l+1} = m^z_{l+1} * elu(h_l W_{l+1}^k + b_{l+1}^k),
    y^k = h_L W_out^k + b_out^k   (k the head, z the sample's skill)

    Args:
        in_dim: input size.
        out_dim: output size of each head.
        hidden: hidden layer sizes, e.g. (256, 128).
        num_heads: K independent MLPs evaluated together.
        num_skills: n, one mask per skill, head and hidden layer.
        keep_prob: probability that a hidden unit is kept in a skill's mask, in (0, 1].
        mask_generator: the torch.Generator that samples the masks (and nothing else); or one per member, a
            sequence of P: then every weight, bias and mask gets a leading member axis [P], member k's drawn from
            its own generators exactly as a single network's.
        weight_generator: the torch.Generator of the initial weights (one per member, as ``mask_generator``).
        out_gain: scale of the output layer's initial weights (small for the policy mean).
    """

    def __init__(
        self,
        in_dim: int,
        out_dim: int,
        *,
        hidden: tuple[int, ...],
        num_heads: int,
        num_skills: int,
        keep_prob: float,
        mask_generator: torch.Generator | Sequence[torch.Generator],
        weight_generator: torch.Generator | Sequence[torch.Generator],
        out_gain: float = 1.0,
    ):
        super().__init__()
        if not 0.0 < keep_prob <= 1.0:
            raise ValueError(f"MaskedMLP: keep_prob must be in (0, 1], got {keep_prob}")
        self.num_heads = num_heads
        self.num_skills = num_skills
        one = isinstance(weight_generator, torch.Generator)
        weight_gens = [weight_generator] if one else list(weight_generator)
        mask_gens = [mask_generator] if isinstance(mask_generator, torch.Generator) else list(mask_generator)
        if len(mask_gens) != len(weight_gens):
            raise ValueError(f"MaskedMLP: {len(mask_gens)} mask generators for {len(weight_gens)} weight generators")
        members = () if one else (len(weight_gens),)

        def uniform(gens, *shape):  # U[0, 1) of [..., *shape], member k's from gens[k]
            return per_member(members, gens, lambda g: torch.rand(shape, generator=g))

        sizes = (in_dim, *hidden, out_dim)
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            # nn.Linear's default init: U(-1/sqrt(fan_in), 1/sqrt(fan_in)); the output layer optionally scaled. Per
            # member the weights' draw, then the biases', layer by layer: the order of a single network's draws.
            bound = 1.0 / math.sqrt(fan_in)
            gain = out_gain if i == len(sizes) - 2 else 1.0
            w = (uniform(weight_gens, num_heads, fan_in, fan_out) * 2 - 1) * bound * gain
            b = (uniform(weight_gens, num_heads, fan_out) * 2 - 1) * bound * gain
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))
        # One fixed 0/1 mask per (skill, head, hidden unit) and hidden layer: buffers, saved in state_dict.
        for i, h in enumerate(hidden):
            mask = (uniform(mask_gens, num_skills, num_heads, h) < keep_prob).float()
            self.register_buffer(f"mask_{i}", mask)
        self.num_hidden = len(hidden)

    def masks(self) -> list[torch.Tensor]:
        """The masks of each hidden layer, [..., n, K, h_l] each."""
        return [getattr(self, f"mask_{i}") for i in range(self.num_hidden)]

    def forward(self, x: torch.Tensor, skill: torch.Tensor, grad_splits: int = 1) -> torch.Tensor:
        """Evaluate all heads (and members) for a batch of mixed skills.

        Args:
            x: input [..., B, in_dim] (each member's own batch).
            skill: skill of each sample [..., B] (int64).
            grad_splits: S, how the backward pass sums each weight gradient sum_b h_b^T g_b over the B samples: as
                S partial sums over B / S samples each, then their sum (split-K; S = gcd(S, B)). The same outputs
                and the same gradient in another order of summation; on a GPU S x the output tiles of one long
                reduction (docs/performance.md, "The weight gradients' split").

        Returns:
            [..., B, K, out_dim].
        """
        B = x.shape[-2]
        S = math.gcd(B, grad_splits)
        w = self.weights[0]
        K, hidden = w.shape[-3], w.shape[-1]
        w = w.movedim(-3, -2).flatten(-2)  # [..., in, K h]: the first layer shares the input across heads
        x = aligned_rows(x)  # rows that start at multiples of 16 bytes
        if S == 1:
            h = torch.matmul(x, w)  # [..., B, K h]
        else:  # [..., S, B/S, in] x [..., S, in, K h]: the weight's gradient, one per split, summed by the expand
            h = torch.matmul(x.unflatten(-2, (S, B // S)), w.unsqueeze(-3).expand(*w.shape[:-2], S, *w.shape[-2:]))
            h = h.flatten(-3, -2)
        h = h.unflatten(-1, (K, hidden)) + self.biases[0].unsqueeze(-3)
        for i, mask in enumerate(self.masks()):
            h = torch.nn.functional.elu(h) * gather_rows(mask, skill)  # masked units: zero activation, zero gradient
            w = self.weights[i + 1]
            if S == 1:
                h = torch.einsum("...bki,...kio->...bko", h, w)
            else:
                ws = w.unsqueeze(-4).expand(*w.shape[:-3], S, *w.shape[-3:])
                h = torch.einsum("...snki,...skio->...snko", h.unflatten(-3, (S, B // S)), ws).flatten(-4, -3)
            h = h + self.biases[i + 1].unsqueeze(-3)
        return h


class GaussianPolicy(nn.Module):
    """Gaussian policy with a masked MLP mean and a state-independent log std [..., A] (initially ``init_log_std``;
    the member axis is the mean network's)."""

    def __init__(self, masked_mlp: MaskedMLP, num_actions: int, init_log_std: float = 0.0):
        super().__init__()
        self.mean_net = masked_mlp
        members = masked_mlp.biases[0].shape[:-2]
        self.log_std = nn.Parameter(torch.full((*members, num_actions), float(init_log_std)))

    def distribution(self, obs: torch.Tensor, skill: torch.Tensor, grad_splits: int = 1) -> torch.distributions.Normal:
        """The action distribution pi^z(.|s) [..., B, A] for normalised observations [..., B, D] and skills
        [..., B] (``grad_splits``: ``MaskedMLP.forward``'s)."""
        mean = self.mean_net(obs, skill, grad_splits)[..., 0, :]
        # validate_args=False: argument validation would sync with the host on every call.
        return torch.distributions.Normal(mean, self.log_std.exp().unsqueeze(-2).expand_as(mean), validate_args=False)


class DominicNetworks(nn.Module):
    """All skill-conditioned networks of DOMiNiC.

    - ``policy``: Gaussian policy, masked MLP mean [B, num_actions], state-independent log std.
    - ``critics``: one 4-head masked MLP, values [B, 4] = (task, regulariser, style, intrinsic) (m = 3 extrinsic + 1).
    - ``sf``: successor features psi^z(s) [B, feature_dim].

    Masks are sampled from ``mask_seed`` alone and the initial weights from ``weight_seed`` alone, so networks rebuilt
    with another weight seed keep the same masks. A sequence of P weight seeds builds P members' networks stacked
    along a leading member axis (every input and output gets a leading [P]), member k's weights those of the single
    networks of ``weight_seed[k]`` and its masks those of ``mask_seed``.
    """

    def __init__(
        self,
        *,
        num_obs: int,
        num_actions: int,
        num_groups: int,
        feature_dim: int,
        num_skills: int,
        hidden: tuple[int, ...] = (256, 128),
        keep_prob: float = 0.9,
        init_log_std: float = 0.0,
        mask_seed: int = 0,
        weight_seed: int | Sequence[int] = 0,
    ):
        super().__init__()
        if isinstance(weight_seed, int):
            mask_gen, weight_gen = torch.Generator().manual_seed(mask_seed), torch.Generator().manual_seed(weight_seed)
        else:
            mask_gen = [torch.Generator().manual_seed(mask_seed) for _ in weight_seed]
            weight_gen = [torch.Generator().manual_seed(s) for s in weight_seed]
        # One generator (per member) for all three networks, in this order: policy, critics, SFs.
        common = dict(
            hidden=tuple(hidden),
            num_skills=num_skills,
            keep_prob=keep_prob,
            mask_generator=mask_gen,
            weight_generator=weight_gen,
        )
        self.num_skills = num_skills
        self.num_groups = num_groups
        self.policy = GaussianPolicy(
            MaskedMLP(num_obs, num_actions, num_heads=1, out_gain=0.01, **common), num_actions, init_log_std
        )
        self.critics = MaskedMLP(num_obs, 1, num_heads=num_groups + 1, **common)
        self.sf = MaskedMLP(num_obs, feature_dim, num_heads=1, **common)

    def values(self, obs: torch.Tensor, skill: torch.Tensor, grad_splits: int = 1) -> torch.Tensor:
        """Critic values [..., B, m + 1]: the m extrinsic groups, then the intrinsic value (``grad_splits``:
        ``MaskedMLP.forward``'s)."""
        return self.critics(obs, skill, grad_splits)[..., 0]

    def successor_features(self, obs: torch.Tensor, skill: torch.Tensor, grad_splits: int = 1) -> torch.Tensor:
        """psi^z(s) [..., B, feature_dim] (``grad_splits``: ``MaskedMLP.forward``'s)."""
        return self.sf(obs, skill, grad_splits)[..., 0, :]
