"""The DOMiNiC math as pure Torch functions (paper: "Preliminaries" and "Method").

Symbols follow the paper: ``n`` skills ``z``, ``m`` extrinsic reward groups ``j``, features ``phi(s)`` of dimension
``d``, feature expectations ``psi^z`` (``psi [n, d]``), Lagrange multipliers ``mu [m, n]`` bounded by a sigmoid.
Every function is batched, has its shapes in its docstring, never syncs with the host and never loops over skills.
A leading ``...`` in a shape is the member axis of a population (``dominic_newton.algo.members``; empty for one run):
each member's values are computed from that member's tensors only.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from .members import gather_rows

__all__ = [
    "aggregate_advantage",
    "bounded_multipliers",
    "compute_gae",
    "constraint_ratio",
    "diversity",
    "lagrange_loss",
    "multiplier_step",
    "nearest_skill",
    "repulsive_reward",
    "sf_td_loss",
    "skill_mean",
    "vdw_reward",
]


def bounded_multipliers(mu: torch.Tensor) -> torch.Tensor:
    """sigma(mu): the bounded Lagrange multipliers (Stooke et al.), in (0, 1), same shape as ``mu``."""
    return torch.sigmoid(mu)


def aggregate_advantage(
    adv_int: torch.Tensor,
    adv_ext: torch.Tensor,
    sigma_mu: torch.Tensor,
    *,
    group_weights: torch.Tensor | tuple[float, ...] | None = None,
    intrinsic_weight: torch.Tensor | float = 1.0,
) -> torch.Tensor:
    """The paper's aggregate advantage, eq. (multi_advantage_combination).

    a^z = (1 - max_j sigma(mu^{j,z})) a_i^z + sum_j sigma(mu^{j,z}) a_e^j

    With all constraints satisfied (sigma -> 0) the advantage is the intrinsic one; with sigma = 1 in every group
    (expert and warm start) it is the sum of the extrinsic advantages.

    Args:
        adv_int: intrinsic advantage a_i [..., B].
        adv_ext: extrinsic advantage of each reward group a_e^j [..., B, m].
        sigma_mu: bounded multipliers of each sample's skill, sigma(mu^{j,z(b)}) [..., B, m], in [0, 1].
        group_weights: optional fixed weights w_j of the extrinsic groups, a = ... + sum_j w_j sigma_j a_e^j: [m], or
            [..., m] per member. ``None`` is the paper's equation (all 1); the authors' implementation used
            [3.0, 1.5, 1.0] (docs/method.md).
        intrinsic_weight: optional fixed weight c of the intrinsic term, a = c (1 - max_j sigma_j) a_i + ...: one
            value or [...] per member. 1 is the paper's equation; the authors' implementation used 10.

    Returns:
        The aggregate advantage a [..., B].
    """
    if adv_ext.ndim < 2 or sigma_mu.shape != adv_ext.shape or adv_int.shape != adv_ext.shape[:-1]:
        raise ValueError(
            f"aggregate_advantage: expected adv_int [..., B], adv_ext [..., B, m], sigma_mu [..., B, m]; got "
            f"{tuple(adv_int.shape)}, {tuple(adv_ext.shape)}, {tuple(sigma_mu.shape)}"
        )
    weighted_ext = sigma_mu * adv_ext
    if group_weights is not None:
        w = torch.as_tensor(group_weights, dtype=adv_ext.dtype, device=adv_ext.device)
        weighted_ext = weighted_ext * (w if w.ndim == 1 else w.unsqueeze(-2))  # [m] or [..., 1, m]
    c = intrinsic_weight.unsqueeze(-1) if torch.is_tensor(intrinsic_weight) else intrinsic_weight  # [..., 1]
    # a = c (1 - max_j sigma_j) a_i + sum_j w_j sigma_j a_e^j
    return c * (1.0 - sigma_mu.amax(dim=-1)) * adv_int + weighted_ext.sum(dim=-1)


def lagrange_loss(mu: torch.Tensor, v_avg: torch.Tensor, v_star: torch.Tensor, alpha: torch.Tensor) -> torch.Tensor:
    """The paper's multiplier loss, eq. (lm_loss): L_mu = sum_z sum_j mu^{j,z} (alpha^j v*_j - vbar^{j,z}).

    Sign: d L_mu / d mu^{j,z} = alpha^j v*_j - vbar^{j,z}, which is positive when the constraint is violated
    (vbar < alpha v*). sigma(mu) weighs the *extrinsic* advantage, so a violated constraint must push mu *up*:
    the learner therefore ascends this loss (``torch.optim.Adam(maximize=True)``); plain gradient descent on the
    expression as printed would move mu the wrong way. ``v_avg`` and ``v_star`` are treated as constants.

    Args:
        mu: unbounded multipliers [..., m, n] (groups x skills).
        v_avg: moving averages of each skill's extrinsic values vbar [..., m, n].
        v_star: the expert's values v* [..., m].
        alpha: optimality ratios [..., m], in (0, 1].

    Returns:
        The loss [...] (a scalar for one run).
    """
    if mu.ndim < 2 or v_avg.shape != mu.shape or v_star.shape != mu.shape[:-1] or alpha.shape != mu.shape[:-1]:
        raise ValueError(
            f"lagrange_loss: expected mu [..., m, n], v_avg [..., m, n], v_star [..., m], alpha [..., m]; got "
            f"{tuple(mu.shape)}, {tuple(v_avg.shape)}, {tuple(v_star.shape)}, {tuple(alpha.shape)}"
        )
    gap = (alpha * v_star).unsqueeze(-1) - v_avg  # alpha^j v*_j - vbar^{j,z}
    return (mu * gap.detach()).sum(dim=(-2, -1))


ADAM_BETAS = (0.9, 0.999)
ADAM_EPS = 1e-8
MULTIPLIER_STATE = ("exp_avg", "exp_avg_sq", "integral", "prev_error")
"""The per-multiplier state of ``multiplier_step`` (each shaped like mu), beside its step count ``step``."""


def _per_member(x: torch.Tensor | float) -> torch.Tensor | float:
    """A per-member setting [...] as a factor of [..., m, n] tensors."""
    return x[..., None, None] if torch.is_tensor(x) else x


def multiplier_step(
    mu: torch.Tensor,
    gap: torch.Tensor,
    target: torch.Tensor,
    state: dict[str, torch.Tensor],
    *,
    lr: torch.Tensor | float,
    kp: torch.Tensor | float,
    ki: torch.Tensor | float,
    kd: torch.Tensor | float,
    pid: torch.Tensor | bool,
    clamp: torch.Tensor | float,
    margin: torch.Tensor | float = 0.0,
) -> None:
    """One step of the Lagrange multipliers, in place (``mu`` and ``state``), then mu clamped to [-clamp, clamp].

    ``gap`` = alpha^j v*_j - vbar^{j,z} [..., m, n] is d L_mu / d mu^{j,z} of the paper's loss (``lagrange_loss``),
    positive where the constraint is violated. Two updates, chosen per member by ``pid`` [...]:

    - the paper's gradient step, ascending L_mu with Adam (``lr``; betas 0.9, 0.999, eps 1e-8, as torch's Adam):
      m <- b1 m + (1 - b1) g, v <- b2 v + (1 - b2) g^2, mu <- mu + lr (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps).
      Adam's step is about lr whatever |g|: mu integrates the constraint's sign, an integral-only controller.
    - the PID Lagrangian of Stooke et al. 2020, on the violation relative to the bound, e = gap / |alpha v*|:
      I <- clip(I + ki e, -clamp, clamp), mu = kp e + I + kd (e - e_prev) (no derivative at the first step).

    ``margin`` m (``--dominic.constraint-margin``; 0, the paper's, by default) moves the bound both act on to
    (1 + m) alpha^j v*_j: Adam steps on gap + m |alpha v*|, the PID on e + m.

    Args:
        mu: unbounded multipliers [..., m, n]; gap: [..., m, n]; target: alpha^j v*_j [..., m].
        state: ``exp_avg``, ``exp_avg_sq``, ``integral``, ``prev_error`` [..., m, n] and ``step`` (0-d, the number of
            steps so far, shared by the members), all updated in place.
        lr, kp, ki, kd: per member [...] (tensors) or one value; pid: bool [...] or one value.
        clamp: |mu| bound, per member [...] or one value; margin: per member [...] or one value.
    No host sync (``step`` stays on the device), so the step can be recorded in a CUDA graph.
    """
    b1, b2 = ADAM_BETAS
    gap = gap + _per_member(margin) * target.abs().unsqueeze(-1)
    state["step"].add_(1.0)
    t = state["step"]
    m, v = state["exp_avg"], state["exp_avg_sq"]
    m.lerp_(gap, 1.0 - b1)
    v.mul_(b2).addcmul_(gap, gap, value=1.0 - b2)
    adam = mu + _per_member(lr) / (1.0 - b1**t) * m / ((v / (1.0 - b2**t)).sqrt() + ADAM_EPS)
    # PID on the relative violation e = (alpha v* - vbar) / |alpha v*|, plus the margin
    e = gap / target.abs().clamp_min(1e-8).unsqueeze(-1)
    c = _per_member(clamp)
    integral = state["integral"]
    integral.add_(_per_member(ki) * e).clamp_(-c, c)
    derivative = torch.where(t > 1.0, e - state["prev_error"], torch.zeros_like(e))
    state["prev_error"].copy_(e)
    pid_mu = _per_member(kp) * e + integral + _per_member(kd) * derivative
    use_pid = pid[..., None, None] if torch.is_tensor(pid) else torch.tensor(pid, device=mu.device)
    mu.copy_(torch.where(use_pid, pid_mu, adam).clamp(-c, c))


def _check_psi(psi: torch.Tensor, name: str) -> None:
    if psi.ndim < 2 or psi.shape[-2] < 2:
        raise ValueError(
            f"{name}: psi must be [..., n, d] with n >= 2 skills (a nearest *other* skill); got {tuple(psi.shape)}"
        )


def nearest_skill(psi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Each skill's nearest other skill z* = argmin_{k != z} ||psi^z - psi^k||_2 and its distance l_z.

    Ties go to the lowest index k. A skill is never its own nearest (its distance to itself is excluded).

    Args:
        psi: feature expectations [..., n, d], n >= 2.

    Returns:
        (index [..., n] int64, distance [..., n]).
    """
    _check_psi(psi, "nearest_skill")
    n = psi.shape[-2]
    diff = psi.unsqueeze(-2) - psi.unsqueeze(-3)  # [..., n, n, d]
    dist = diff.square().sum(dim=-1).sqrt()  # [..., n, n], exact zero on the diagonal
    eye = torch.eye(n, dtype=torch.bool, device=psi.device)
    dist = dist.masked_fill(eye, float("inf"))
    # torch.min returns the first minimal index, so ties go to the lowest index.
    distance, index = dist.min(dim=-1)
    return index, distance


def _nearest_direction(psi: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """psi^z - psi^{z*} [..., n, d] and l_z [..., n] of each skill z and its nearest other z*."""
    index, distance = nearest_skill(psi)
    return psi - gather_rows(psi, index), distance


def repulsive_reward(phi: torch.Tensor, psi: torch.Tensor, skill: torch.Tensor) -> torch.Tensor:
    """Repulsive intrinsic reward, eq. (rep_rew): r_i^z(s) = <phi(s), psi^z - psi^{z*}>.

    Args:
        phi: features of each sample phi(s) [..., B, d].
        psi: feature expectations [..., n, d].
        skill: each sample's skill z [..., B] (int64, in [0, n)).

    Returns:
        r_i [..., B].
    """
    direction, _ = _nearest_direction(psi)  # psi^z - psi^{z*}, [..., n, d]
    return (phi * gather_rows(direction, skill)).sum(dim=-1)


def vdw_reward(phi: torch.Tensor, psi: torch.Tensor, skill: torch.Tensor, l0: float | torch.Tensor) -> torch.Tensor:
    """Van der Waals intrinsic reward, eq. (vdw_rew): r_i^z(s) = (1 - (l_z / l0)^3) <phi(s), psi^z - psi^{z*}>.

    Repulsive while l_z < l0, attractive beyond: l0 sets the level of diversity.

    Args:
        phi: features phi(s) [..., B, d].
        psi: feature expectations [..., n, d].
        skill: each sample's skill z [..., B] (int64).
        l0: the equilibrium distance l0 > 0 (feature units): a number, or one per member [...] (a tensor, whose
            values are not checked here: that would read them on the host).

    Returns:
        r_i [..., B].
    """
    if not torch.is_tensor(l0) and not l0 > 0:
        raise ValueError(f"vdw_reward: l0 must be > 0, got {l0}")
    direction, distance = _nearest_direction(psi)
    l0 = l0.unsqueeze(-1) if torch.is_tensor(l0) else l0
    scale = 1.0 - (distance / l0) ** 3  # [..., n]
    return (phi * gather_rows(direction * scale.unsqueeze(-1), skill)).sum(dim=-1)


def diversity(psi: torch.Tensor) -> torch.Tensor:
    """Diversity metric of the figures: mean over skills of the distance from psi^z to its nearest other, mean_z l_z.

    Args:
        psi: feature expectations [..., n, d], n >= 2.

    Returns:
        [...] (a scalar tensor for one run).
    """
    _, distance = nearest_skill(psi)
    return distance.mean(dim=-1)


def constraint_ratio(vbar, v_star, alpha):
    """How far each skill meets its optimality constraint: vbar^{j,z} / (alpha^j v*_j), >= 1 where it is met.

    The ratio is undefined where the target alpha^j v*_j is not positive (or not a number): a negative target is met
    by any vbar above it, which a ratio cannot say. Tensors give NaN there, numbers give None.

    Args:
        vbar: moving averages of each skill's extrinsic values, a tensor [..., m, n] (groups x skills), or a number
            (one group and skill; then ``v_star`` and ``alpha`` are numbers too).
        v_star: the expert's values v* [..., m] (a tensor or a sequence of numbers), or a number.
        alpha: optimality ratios alpha^j [m] or [..., m] (a tensor or a sequence of numbers), or a number.

    Returns:
        A tensor [..., m, n] like ``vbar`` (NaN where undefined), or a float (None where undefined).
    """
    if not torch.is_tensor(vbar):
        target = alpha * v_star
        return vbar / target if target > 0 else None
    v_star = torch.as_tensor(v_star, dtype=vbar.dtype, device=vbar.device)
    alpha = torch.as_tensor(alpha, dtype=vbar.dtype, device=vbar.device)
    suffix = v_star.shape[max(v_star.ndim - alpha.ndim, 0) :]
    if vbar.ndim < 2 or v_star.shape != vbar.shape[:-1] or alpha.ndim > v_star.ndim or alpha.shape != suffix:
        raise ValueError(
            f"constraint_ratio: expected vbar [..., m, n], v_star [..., m], alpha [m] or [..., m]; got "
            f"{tuple(vbar.shape)}, {tuple(v_star.shape)}, {tuple(alpha.shape)}"
        )
    target = (alpha * v_star).unsqueeze(-1)  # alpha^j v*_j [..., m, 1]
    return torch.where(target > 0, vbar / target, torch.nan)


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    last_values: torch.Tensor,
    *,
    gamma: float,
    gae_lambda: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a [T, N] rollout (Schulman et al. 2015).

    delta_t = r_t + gamma (1 - done_t) V(s_{t+1}) - V(s_t)
    A_t = delta_t + gamma lambda (1 - done_t) A_{t+1},  returns R_t = A_t + V(s_t)

    ``done_t`` means the episode ended with transition t (termination or time-out: time-outs are not bootstrapped,
    docs/method.md, "PPO"), so s_{t+1} (the next stored state) belongs to a new episode and neither term crosses it.

    Args:
        rewards: r_t [T, N, ...] (any trailing stream dims, e.g. [T, N, 4]; N may be several dims, e.g. [P, N]).
        values: V(s_t) [T, N, ...].
        dones: done_t [T, N] bool or float.
        last_values: V(s_T) [N, ...] of the observation after the last step.
        gamma: discount.
        gae_lambda: GAE lambda.

    Returns:
        (advantages, returns), both shaped like ``rewards``.
    """
    n = dones.ndim
    if values.shape != rewards.shape or last_values.shape != rewards.shape[1:] or dones.shape != rewards.shape[:n]:
        raise ValueError(
            f"compute_gae: expected rewards/values [T, N, ...], dones [T, N], last_values [N, ...]; got "
            f"{tuple(rewards.shape)}, {tuple(values.shape)}, {tuple(dones.shape)}, {tuple(last_values.shape)}"
        )
    not_done = 1.0 - dones.to(rewards.dtype)
    not_done = not_done.reshape(not_done.shape + (1,) * (rewards.ndim - n))
    advantages = torch.zeros_like(rewards)
    next_adv = torch.zeros_like(last_values)
    next_values = last_values
    for t in range(rewards.shape[0] - 1, -1, -1):
        # TD error: r + gamma V(s') - V(s)
        delta = rewards[t] + gamma * not_done[t] * next_values - values[t]
        next_adv = delta + gamma * gae_lambda * not_done[t] * next_adv
        advantages[t] = next_adv
        next_values = values[t]
    return advantages, advantages + values


def sf_td_loss(
    psi_s: torch.Tensor, phi_next: torch.Tensor, psi_next: torch.Tensor, dones: torch.Tensor, *, gamma: float
) -> torch.Tensor:
    """TD loss of the successor features, eq. (sf_loss): mean_b ||phi(s') + gamma (1 - done) psi^z(s') - psi^z(s)||^2.

    Convention: the transition s -> s' "emits" phi(s'), the features of the state it ended in (the env's
    ``info["features"]``), so psi^z(s) = E[sum_{k >= 1} gamma^{k-1} phi(s_k) | s_0 = s]. ``done`` cuts the bootstrap
    (termination and time-out). The target is not differentiated (semi-gradient TD).

    Args:
        psi_s: psi^z(s) [..., B, d] (with gradient).
        phi_next: phi(s') [..., B, d].
        psi_next: psi^z(s') [..., B, d] (target; detached here).
        dones: [..., B] bool or float.
        gamma: SF discount gamma_sf.

    Returns:
        The loss [...] (a scalar for one run): the squared error summed over features, averaged over the batch.
    """
    not_done = 1.0 - dones.to(psi_s.dtype)
    target = phi_next + gamma * not_done.unsqueeze(-1) * psi_next.detach()
    return (target - psi_s).square().sum(dim=-1).mean(dim=-1)


def skill_mean(
    values: torch.Tensor,
    skill: torch.Tensor,
    num_skills: int,
    weights: torch.Tensor | None = None,
    *,
    reduce: Callable[[torch.Tensor, torch.Tensor], None] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-skill mean of per-sample values by scatter (no loop over skills, no host sync).

    Args:
        values: [..., B, k] per-sample values.
        skill: [..., B] int64 skill of each sample.
        num_skills: n.
        weights: optional [..., B] sample weights (e.g. a 0/1 mask of initial states).
        reduce: optional ``reduce(total [..., n, k], count [..., n])`` that sums both in place over other processes'
            samples before the division (data parallel: ``Ranks.sum_``), so the mean is over all of them.

    Returns:
        (mean [..., n, k], count [..., n]); a skill without samples has mean 0 and count 0.
    """
    w = torch.ones_like(values[..., 0]) if weights is None else weights.to(values.dtype)
    lead = values.shape[:-2]
    total = torch.zeros(*lead, num_skills, values.shape[-1], dtype=values.dtype, device=values.device)
    total.scatter_add_(-2, skill.unsqueeze(-1).expand_as(values), values * w.unsqueeze(-1))
    count = torch.zeros(*lead, num_skills, dtype=values.dtype, device=values.device)
    count.scatter_add_(-1, skill, w)
    if reduce is not None:
        reduce(total, count)
    return total / count.clamp_min(1e-12).unsqueeze(-1), count
