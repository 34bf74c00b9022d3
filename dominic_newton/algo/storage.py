"""Rollout storage: [..., T, N, ...] buffers of one iteration, plus a ring buffer of initial-state observations.

``...`` is the member axis (``dominic_newton.algo.members``): empty for one run, [P] for a population, whose members
each store, sample and read back only their own worlds' transitions.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

import torch

from .members import gather_rows, per_member

__all__ = ["RolloutStorage", "InitialStateBuffer"]


class RolloutStorage:
    """Owns the [..., T, N, ...] tensors of one rollout (T steps per env, N envs per member) on ``device``.

    Per step t (filled by ``reserve`` and ``write``): ``obs`` the *normalised* observation s_t the policy saw
    [T, N, D], ``initial`` whether s_t is an episode's first state [T, N], ``skills`` z [T, N], ``actions``
    [T, N, A], ``log_probs`` [T, N], ``rewards`` extrinsic r_e [T, N, m], ``features`` phi(s_{t+1}) [T, N, d],
    ``dones`` [T, N], ``values`` V(s_t) [T, N, m+1] (m extrinsic groups, then the intrinsic value).
    Filled by the algorithm after the rollout: ``next_obs`` s_{t+1} [T, N, D] (pre-reset successors are not needed:
    done cuts every bootstrap), ``intrinsic`` r_i [T, N], ``advantages`` and ``returns`` [T, N, m+1], ``sf_targets``
    the SF bootstrap psi^z(s_{t+1}) [T, N, d]. Every buffer has the leading member shape ``members`` before T.
    """

    def __init__(
        self,
        *,
        num_steps: int,
        num_envs: int,
        num_obs: int,
        num_actions: int,
        num_groups: int,
        feature_dim: int,
        device: torch.device,
        members: tuple[int, ...] = (),
    ):
        t, n = num_steps, num_envs
        self.num_steps, self.num_envs, self.device = num_steps, num_envs, device
        self.members = members
        self.time_dim = len(members)  # the T axis of every buffer

        def z(*shape, dtype=torch.float32):
            return torch.zeros(*members, *shape, dtype=dtype, device=device)

        self.obs = z(t, n, num_obs)
        self.next_obs = z(t, n, num_obs)
        self.initial = z(t, n, dtype=torch.bool)
        self.skills = z(t, n, dtype=torch.long)
        self.actions = z(t, n, num_actions)
        self.log_probs = z(t, n)
        self.rewards = z(t, n, num_groups)
        self.features = z(t, n, feature_dim)
        self.dones = z(t, n, dtype=torch.bool)
        self.values = z(t, n, num_groups + 1)
        self.intrinsic = z(t, n)
        self.advantages = z(t, n, num_groups + 1)
        self.returns = z(t, n, num_groups + 1)
        self.sf_targets = z(t, n, feature_dim)
        self.step = 0  # the steps stored, counted on the host
        self.cursor = torch.zeros((), dtype=torch.long, device=device)  # the same count on the device

    def reserve(self) -> None:
        """Count one more step on the host (RuntimeError when the buffer is full)."""
        if self.step >= self.num_steps:
            raise RuntimeError("RolloutStorage.reserve: the buffer is full; call clear() after the update")
        self.step += 1

    def write(
        self,
        *,
        obs: torch.Tensor,
        initial: torch.Tensor,
        skills: torch.Tensor,
        actions: torch.Tensor,
        log_probs: torch.Tensor,
        values: torch.Tensor,
        rewards: torch.Tensor,
        features: torch.Tensor,
        dones: torch.Tensor,
    ) -> None:
        """Write one step (all arguments [..., N, ...]) at the device's ``cursor`` and advance it: device work alone,
        so a recorded rollout step (``dominic_newton.algo.graphs``) can replay it."""
        t, d = self.cursor.view(1), self.time_dim
        step = dict(obs=obs, initial=initial, skills=skills, actions=actions, log_probs=log_probs, values=values)
        step.update(rewards=rewards, features=features, dones=dones)
        for name, value in step.items():
            buffer = getattr(self, name)
            buffer.index_copy_(d, t, value.to(buffer.dtype).unsqueeze(d))
        self.cursor.add_(1)

    def clear(self) -> None:
        self.step = 0
        self.cursor.zero_()

    def at(self, name: str, t: int) -> torch.Tensor:
        """Step t of a buffer: [..., N, ...] (a view)."""
        return getattr(self, name).select(self.time_dim, t)

    def flat(self, name: str) -> torch.Tensor:
        """A buffer with T and N merged: [..., T * N, ...] (a view; sample j = t N + i)."""
        x = getattr(self, name)
        d = self.time_dim
        return x.reshape(*x.shape[:d], self.num_steps * self.num_envs, *x.shape[d + 2 :])

    def time_major(self, x: torch.Tensor) -> torch.Tensor:
        """A tensor shaped as the buffers, [..., T, N, ...], with T first: [T, ..., N, ...] (a view)."""
        return x.movedim(self.time_dim, 0)

    def set_next_obs(self, last_obs: torch.Tensor) -> None:
        """``next_obs``: s_{t+1} = obs[t + 1], and for the last step the (normalised) observation after the rollout
        ``last_obs`` [..., N, D]."""
        t, d = self.num_steps, self.time_dim
        self.next_obs.narrow(d, 0, t - 1).copy_(self.obs.narrow(d, 1, t - 1))
        self.at("next_obs", t - 1).copy_(last_obs)

    def gather(self, name: str, idx: torch.Tensor) -> torch.Tensor:
        """The samples ``idx [..., B]`` (each member's own) of a buffer: [..., B, ...]."""
        return gather_rows(self.flat(name), idx)

    def minibatch_indices(self, num_minibatches: int, generators: Sequence[torch.Generator]) -> Iterator[torch.Tensor]:
        """A random permutation of the T * N samples (per member, from its own generator on the storage's device)
        cut into ``num_minibatches`` index tensors [..., T N / num_minibatches]."""
        total = self.num_steps * self.num_envs
        perm = per_member(self.members, generators, lambda g: torch.randperm(total, generator=g, device=self.device))
        size = total // num_minibatches
        for i in range(num_minibatches):
            yield perm[..., i * size : (i + 1) * size]


class InitialStateBuffer:
    """Ring buffer of the most recent initial-state observations s_0 and their skills, to estimate
    psi^z = E_{rho(s_0)}[psi^z(s_0)] (eq. FE_SFs) with the *current* SF network every iteration.

    Writing a variable number of rows never syncs: slots come from a cumulative sum of the mask, rows not written go to
    a spare slot ``capacity`` that is never read. With a member axis (``members``) every member has its own ring.

    Args:
        capacity: number of stored states (per member).
        num_obs: observation size D.
        device: torch device.
        members: the leading member shape: () for one run, (P,) for a population.
    """

    def __init__(self, capacity: int, num_obs: int, device: torch.device, members: tuple[int, ...] = ()):
        self.capacity = capacity
        self.obs = torch.zeros(*members, capacity + 1, num_obs, device=device)
        self.skills = torch.zeros(*members, capacity + 1, dtype=torch.long, device=device)
        self.valid = torch.zeros(*members, capacity + 1, dtype=torch.bool, device=device)
        self.ptr = torch.zeros(members, dtype=torch.long, device=device)

    def add(self, obs: torch.Tensor, skills: torch.Tensor, mask: torch.Tensor) -> None:
        """Append the rows of obs [..., B, D] / skills [..., B] where mask [..., B] is true (the oldest are
        overwritten)."""
        m = mask.long()
        slot = (self.ptr.unsqueeze(-1) + torch.cumsum(m, -1) - 1) % self.capacity
        slot = torch.where(mask, slot, torch.full_like(slot, self.capacity))
        # If more than `capacity` rows come at once, several map to one slot; the scatter keeps one of them.
        self.obs.scatter_(-2, slot.unsqueeze(-1).expand_as(obs), obs)
        self.skills.scatter_(-1, slot, skills)
        self.valid.scatter_(-1, slot, True)
        self.valid[..., self.capacity :].fill_(False)  # fill_, not item assignment: that would copy a host scalar
        self.ptr.copy_((self.ptr + m.sum(-1)) % self.capacity)

    def state_dict(self, member: int | None = None) -> dict[str, torch.Tensor]:
        """The ring (``member``: that member's, in a single run's form)."""
        state = {"obs": self.obs, "skills": self.skills, "valid": self.valid, "ptr": self.ptr}
        return state if member is None else {k: v[member].clone() for k, v in state.items()}

    def load_state_dict(self, state: dict[str, torch.Tensor], member: int | None = None) -> None:
        """Restore ``state_dict(member)``."""
        mine = {"obs": self.obs, "skills": self.skills, "valid": self.valid, "ptr": self.ptr}
        if member is not None:
            mine = {k: v[member] for k, v in mine.items()}
        if state["obs"].shape != mine["obs"].shape:
            # A different capacity or observation size: start empty rather than mis-shape.
            return
        for k, v in state.items():
            mine[k].copy_(v)
