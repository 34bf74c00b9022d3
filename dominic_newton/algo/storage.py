"""Rollout storage: [T, N, ...] buffers of one iteration, plus a ring buffer of initial-state observations."""

from __future__ import annotations

from collections.abc import Iterator

import torch

__all__ = ["RolloutStorage", "InitialStateBuffer"]


class RolloutStorage:
    """Owns the [T, N, ...] tensors of one rollout (T steps per env, N envs) on ``device``.

    Per step t (filled by ``add``): ``obs`` the *normalised* observation s_t the policy saw [T, N, D], ``initial``
    whether s_t is an episode's first state [T, N], ``skills`` z [T, N], ``actions`` [T, N, A], ``log_probs`` [T, N],
    ``rewards`` extrinsic r_e [T, N, m], ``features`` phi(s_{t+1}) [T, N, d],
    ``dones`` [T, N], ``values`` V(s_t) [T, N, m+1] (m extrinsic groups, then the intrinsic value).
    Filled by the algorithm after the rollout: ``next_obs`` s_{t+1} [T, N, D] (pre-reset successors are not needed:
    done cuts every bootstrap), ``intrinsic`` r_i [T, N], ``advantages`` and ``returns`` [T, N, m+1], ``sf_targets``
    the SF bootstrap psi^z(s_{t+1}) [T, N, d].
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
    ):
        t, n = num_steps, num_envs
        self.num_steps, self.num_envs, self.device = num_steps, num_envs, device

        def z(*shape, dtype=torch.float32):
            return torch.zeros(*shape, dtype=dtype, device=device)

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
        self.step = 0

    def add(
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
        """Write step ``self.step`` (all arguments [N, ...]) and advance."""
        if self.step >= self.num_steps:
            raise RuntimeError("RolloutStorage.add: the buffer is full; call clear() after the update")
        t = self.step
        self.obs[t].copy_(obs)
        self.initial[t].copy_(initial)
        self.skills[t].copy_(skills)
        self.actions[t].copy_(actions)
        self.log_probs[t].copy_(log_probs)
        self.values[t].copy_(values)
        self.rewards[t].copy_(rewards)
        self.features[t].copy_(features)
        self.dones[t].copy_(dones)
        self.step += 1

    def clear(self) -> None:
        self.step = 0

    def flat(self, name: str) -> torch.Tensor:
        """A buffer with T and N merged: [T * N, ...]."""
        x = getattr(self, name)
        return x.reshape(self.num_steps * self.num_envs, *x.shape[2:])

    def minibatch_indices(
        self, num_minibatches: int, generator: torch.Generator | None = None
    ) -> Iterator[torch.Tensor]:
        """A random permutation of the T * N samples cut into ``num_minibatches`` index tensors (``generator`` on the
        storage's device)."""
        total = self.num_steps * self.num_envs
        perm = torch.randperm(total, generator=generator, device=self.device)
        size = total // num_minibatches
        for i in range(num_minibatches):
            yield perm[i * size : (i + 1) * size]


class InitialStateBuffer:
    """Ring buffer of the most recent initial-state observations s_0 and their skills, to estimate
    psi^z = E_{rho(s_0)}[psi^z(s_0)] (eq. FE_SFs) with the *current* SF network every iteration.

    Writing a variable number of rows never syncs: slots come from a cumulative sum of the mask, rows not written go to
    a spare slot ``capacity`` that is never read.

    Args:
        capacity: number of stored states.
        num_obs: observation size D.
        device: torch device.
    """

    def __init__(self, capacity: int, num_obs: int, device: torch.device):
        self.capacity = capacity
        self.obs = torch.zeros(capacity + 1, num_obs, device=device)
        self.skills = torch.zeros(capacity + 1, dtype=torch.long, device=device)
        self.valid = torch.zeros(capacity + 1, dtype=torch.bool, device=device)
        self.ptr = torch.zeros((), dtype=torch.long, device=device)

    def add(self, obs: torch.Tensor, skills: torch.Tensor, mask: torch.Tensor) -> None:
        """Append the rows of obs [B, D] / skills [B] where mask [B] is true (the oldest are overwritten)."""
        m = mask.long()
        slot = (self.ptr + torch.cumsum(m, 0) - 1) % self.capacity
        slot = torch.where(mask, slot, torch.full_like(slot, self.capacity))
        # If more than `capacity` rows come at once, several map to one slot; index_copy_ keeps one of them.
        self.obs.index_copy_(0, slot, obs)
        self.skills.index_copy_(0, slot, skills)
        self.valid.index_fill_(0, slot, True)
        self.valid[self.capacity :].fill_(False)  # fill_, not item assignment: that would copy a host scalar
        self.ptr.copy_((self.ptr + m.sum()) % self.capacity)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"obs": self.obs, "skills": self.skills, "valid": self.valid, "ptr": self.ptr}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        if state["obs"].shape != self.obs.shape:
            # A different capacity or observation size: start empty rather than mis-shape.
            return
        for k, v in state.items():
            getattr(self, k).copy_(v)
