"""DOMiNiC on PPO: the learner of Algorithm 1 (rsl_rl-style ``act / process_env_step / compute_returns / update``).

One iteration, in docs/method.md's equations:

  - ``act``, ``process_env_step``: a ~ pi^z(.|s) for each world's skill z; the transition and phi(s') are stored, and
    the episodes' first states s_0 fill the initial-state buffer rho(s_0).
  - ``compute_returns``: the intrinsic reward r_i^z(s') = (1 - (l_z / l0)^3) <phi(s'), psi^z - psi^{z*}> [vdw_rew;
    rep_rew with l0 = inf]; GAE of each of the m + 1 streams (m = 3 extrinsic reward groups: task, regulariser,
    style; then r_i), each with its own critic head; the SF bootstrap psi^z(s').
  - ``update``, per minibatch of every epoch (Algorithm 1): PPO's clipped surrogate of the aggregate advantage
    a^z = c (1 - max_j sigma(mu^{j,z})) a_i^z + sum_j w_j sigma(mu^{j,z}) a_e^j [multi_advantage_combination] (each
    stream's advantage normalised on its own), with each stream's value loss and the entropy bonus; the SF TD step
    [sf_loss]; the moving averages vbar^{j,z} [moving_avg]; one step of mu ascending L_mu [lm_loss]. Then, once,
    psi^z = E_{rho(s_0)}[psi^z(s_0)] [FE_SFs] (only its final value reaches the next rollout).

Phases (``PHASES``):
  - ``expert``: sigma(mu) = 1, extrinsic only; SFs, intrinsic critic and mu untouched. At its end the moving averages
    give the expert's values v*_j = mean_z vbar^{j,z}.
  - ``warm_start``: sigma(mu) forced to 1, mu not updated, intrinsic critic not trained; SFs, psi^z and vbar train.
  - ``diversity``: everything, mu ascends the Lagrange loss.

Extrinsic value of a skill, v_e^{j,z} (the quantity in the constraint and in v*, one definition for both): the mean
over the skill's samples in a minibatch of the GAE value target R_t^j (the lambda-return of group j, discounted by
gamma), i.e. an estimate of E_{s ~ d^z}[V_j^z(s)] over the rollout's state distribution. In scale it matches the
authors' v* of about [28, 36, 52] (discounted sums of per-step rewards over states along the episode); the value of the
*initial* states would be far smaller for the task group, whose reward comes only in the last second. The first
estimate of a skill initialises vbar^{j,z}.

Skills: each env runs one skill, ``skills [N]``; ``dominic.skill_assignment`` is 'fixed' (env i -> i % n) or
'resample' (uniform at each episode reset). Gradient norms are clipped separately for the policy, the critics and
the SF network.

The same code is a single run, a population and one rank of a data-parallel run. A population's members are stacked
along a leading axis of every tensor (``...`` in the shapes, ``[P]``; built with one ``DominicCfg`` and seed per
member): what stays per member is in ``dominic_newton.algo.members``. The ranks are reached through the named
reductions of ``dominic_newton.distributed.Ranks`` (``OneProcess``, whose reductions do nothing, for a learner of one
process). Built with one config and seed, nothing has the member axis: a single run, whose checkpoints are also a
member's (``state_dict(member=k)``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Literal

import torch

from ..train_cfg import DominicCfg, NetworkCfg, PPOCfg
from .dominic import (
    MULTIPLIER_STATE,
    aggregate_advantage,
    bounded_multipliers,
    compute_gae,
    diversity,
    lagrange_loss,
    multiplier_step,
    repulsive_reward,
    sf_td_loss,
    skill_mean,
    vdw_reward,
)
from .graphs import RecordedStep
from .members import (
    MemberSettings,
    clip_grad_norm_,
    gather_rows,
    load_optimizer_state,
    member_configs,
    optimizer_state,
    per_member,
)
from .networks import DominicNetworks
from .normalizer import EmpiricalNormalizer, MomentsFn
from .storage import InitialStateBuffer, RolloutStorage

if TYPE_CHECKING:
    from ..distributed import Ranks

__all__ = [
    "DominicPPO",
    "OneProcess",
    "PHASES",
    "Phase",
    "clipped_surrogate_loss",
    "clipped_value_loss",
    "normalize_advantages",
]

Phase = Literal["expert", "warm_start", "diversity"]
PHASES: tuple[Phase, ...] = ("expert", "warm_start", "diversity")


def _mu_update_state(state: dict) -> dict[str, torch.Tensor]:
    """The multiplier update's state of a learner ``state_dict``; from a checkpoint written when mu had a torch Adam
    optimiser (``mu_optimizer``), its step count and moments, with no PID state yet."""
    if "mu_update" in state:
        return state["mu_update"]
    adam = state["mu_optimizer"]["state"].get(0)
    mu = state["mu"]
    if adam is None:  # never stepped
        return {"step": torch.zeros(()), **{k: torch.zeros_like(mu) for k in MULTIPLIER_STATE}}
    zero = torch.zeros_like(mu)
    step = torch.as_tensor(adam["step"], dtype=torch.float32).reshape(())
    return dict(step=step, exp_avg=adam["exp_avg"], exp_avg_sq=adam["exp_avg_sq"], integral=zero, prev_error=zero)


def clipped_surrogate_loss(
    log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantages: torch.Tensor, clip_coef: float
) -> torch.Tensor:
    """PPO's clipped surrogate, to minimise: -mean_b min(rho A, clip(rho, 1 - eps, 1 + eps) A), rho = pi/pi_old.

    Args: log_prob, old_log_prob, advantages: [..., B]; clip_coef: eps. Returns [...] (a scalar for one run).
    """
    ratio = torch.exp(log_prob - old_log_prob)
    unclipped = ratio * advantages
    clipped = ratio.clamp(1.0 - clip_coef, 1.0 + clip_coef) * advantages
    return -torch.minimum(unclipped, clipped).mean(dim=-1)


def clipped_value_loss(
    values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor, clip_coef: float | None
) -> torch.Tensor:
    """Value loss per stream: mean_b max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2).

    Args: values, old_values, returns: [..., B, K]; clip_coef: eps, or None for the plain squared error.
    Returns: [..., K], one loss per stream.
    """
    err = (values - returns).square()
    if clip_coef is None:
        return err.mean(dim=-2)
    clipped = old_values + (values - old_values).clamp(-clip_coef, clip_coef)
    return torch.maximum(err, (clipped - returns).square()).mean(dim=-2)


def normalize_advantages(
    adv: torch.Tensor, eps: float = 1e-8, *, combine_moments: MomentsFn | None = None
) -> torch.Tensor:
    """Each stream (of each member) normalised on its own over the batch: (A - mean) / (std + eps).
    adv [..., B, K] -> [..., B, K].

    ``combine_moments`` (data parallel: ``Ranks.combine_moments``): mean and std over the union of this batch and
    the other processes' batches; std unbiased in both cases."""
    if combine_moments is None:
        return (adv - adv.mean(dim=-2, keepdim=True)) / (adv.std(dim=-2, keepdim=True) + eps)
    count, mean, var = combine_moments(float(adv.shape[-2]), adv.mean(dim=-2), adv.var(dim=-2, unbiased=False))
    std = (var * (count / (count - 1.0))).sqrt()  # Bessel's correction, as Tensor.std
    return (adv - mean.unsqueeze(-2)) / (std.unsqueeze(-2) + eps)


class OneProcess:
    """The learner's ranks when it is not data parallel (``distributed.Ranks`` when it is): one process, whose
    reductions change nothing and compute nothing. ``combine_moments`` is None: the normaliser and the advantages take
    the moments of their batch alone."""

    rank, size = 0, 1
    combine_moments = None

    def shard(self, n: int) -> slice:
        return slice(0, n)

    def sum_(self, *tensors: torch.Tensor) -> None:
        pass

    def mean_(self, *tensors: torch.Tensor) -> None:
        pass

    def average_gradients(self, optimizer: torch.optim.Optimizer) -> None:
        pass


class DominicPPO:
    """The DOMiNiC learner.

    Args:
        num_obs, num_actions, num_groups (m), feature_dim (d): the env's sizes.
        num_envs: N (per member).
        num_steps: rollout length T.
        dominic: configuration; or one per member, a sequence of P: then every tensor of the learner, its inputs and
            its outputs get a leading member axis [P] (``dominic_newton.algo.members``).
        ppo, network: configuration (of every member).
        device: torch device.
        seed: seeds the initial weights and the algorithm's own device generator (action noise, skill resampling,
            minibatches); one per member (a sequence of P) with a sequence of configs.
        ranks: data parallel (``dominic_newton.distributed``, which says what is exchanged): this learner is one
            rank's, its ``num_envs`` worlds that rank's share of the run's ``ranks.size * num_envs``, and every rank
            holds the same learner. A single run only (ValueError with a member axis): a study over ranks gives each
            rank whole members.
    """

    def __init__(
        self,
        *,
        num_obs: int,
        num_actions: int,
        num_groups: int,
        feature_dim: int,
        num_envs: int,
        num_steps: int,
        dominic: DominicCfg | Sequence[DominicCfg],
        ppo: PPOCfg,
        network: NetworkCfg,
        device: torch.device | str,
        seed: int | Sequence[int] = 0,
        ranks: Ranks | None = None,
    ):
        members, cfgs, seeds = member_configs(dominic, seed)
        if ranks is not None and members:
            raise ValueError(f"DominicPPO: {len(cfgs)} members on {ranks.size} ranks (data parallel is for one run)")
        self.members: tuple[int, ...] = members  # the member axis, before every shape: () or (P,)
        self.lead = len(members)
        self.ranks: Ranks | OneProcess = OneProcess() if ranks is None else ranks
        self.device = torch.device(device)
        self.dcfg, self.pcfg, self.ncfg = cfgs[0], ppo, network  # dcfg: the fields the members share
        self.num_envs, self.num_steps = num_envs, num_steps
        self.run_envs = self.ranks.size * num_envs  # the run's worlds; this learner's are rows self._rows of them
        self._rows = self.ranks.shard(num_envs)
        self.num_skills, self.num_groups, self.feature_dim = self.dcfg.num_skills, num_groups, feature_dim
        self.num_obs, self.num_actions = num_obs, num_actions
        self.seeds = seeds
        self.phase: Phase = "expert"
        n, m, dev = self.num_skills, num_groups, self.device

        self.nets = self._build_networks(weight_offset=0)
        self.normalizer = EmpiricalNormalizer(num_obs, members=members, combine_moments=self.ranks.combine_moments)
        self.normalizer.to(dev)
        self.generators = [torch.Generator(device=dev).manual_seed(s + 1) for s in seeds]  # one per member
        # The learner's rollout step (act, then store) as CUDA graphs: one run on one process only (a data-parallel
        # run's normaliser update is a collective).
        record = ppo.rollout_cuda_graph and self.device.type == "cuda" and self.ranks.size == 1
        flag = "ppo.rollout_cuda_graph"
        self._act_step = (
            RecordedStep(self._act, what="the policy step", flag=flag, generators=self.generators) if record else None
        )
        self._store_step = (
            RecordedStep(self._store, what="the storage step", flag=flag, generators=self.generators)
            if record
            else None
        )
        # The update's minibatch step as a CUDA graph (``ppo.cuda_graph``, read at each update), recorded per phase and
        # minibatch size after a few eager steps; its gradients are then allocated (and kept) in the graph's pool.
        self._update_step = (
            RecordedStep(
                self._minibatch_step,
                what="the update's minibatch step",
                flag="ppo.cuda_graph",
                eager_calls=3,
                before_capture=self._zero_grads,
            )
            if self.device.type == "cuda"
            else None
        )
        self._update_key: tuple[str, int] | None = None
        self._build_optimizers()

        # Lagrange multipliers mu [..., m, n]; sigma(mu) weighs the extrinsic advantage of group j for skill z. Their
        # update's state (dominic.multiplier_step): Adam's moments, the PID's integral and last error, the step count.
        self.mu = torch.full((*members, m, n), float(self.dcfg.mu_init), device=dev)
        self.mu_state = {name: torch.zeros_like(self.mu) for name in MULTIPLIER_STATE}
        self.mu_state["step"] = torch.zeros((), device=dev)
        self.vbar = torch.zeros(*members, m, n, device=dev)  # moving averages vbar^{j,z}
        self.vbar_seen = torch.zeros(*members, n, dtype=torch.bool, device=dev)
        self.v_star = torch.zeros(*members, m, device=dev)  # expert values v*_j (set by finish_expert)
        self.v_star_set = False
        self.reinit_done = False
        self.psi = torch.zeros(*members, n, feature_dim, device=dev)  # feature expectations psi^z
        # alpha, l0, the multiplier update, its clamp, the aggregate's weights and the diversity phase's entropy
        # coefficient, per member
        self.settings = MemberSettings.of(cfgs, members, dev, entropy_coef=self.pcfg.entropy_coef)

        self.storage = RolloutStorage(
            num_steps=num_steps,
            num_envs=num_envs,
            num_obs=num_obs,
            num_actions=num_actions,
            num_groups=m,
            feature_dim=feature_dim,
            device=dev,
            members=members,
        )
        capacity = -(-self.dcfg.initial_state_buffer // self.ranks.size)  # this rank's share
        self.initial_states = InitialStateBuffer(capacity, num_obs, dev, members=members)
        # each world's skill z and whether its next observation is an episode's first (changed in place, so a
        # recorded rollout step reads and writes the same tensors)
        self.skills = torch.zeros(*members, num_envs, dtype=torch.long, device=dev)
        self.initial = torch.ones(*members, num_envs, dtype=torch.bool, device=dev)
        self.reset_skills()
        # Buffers the update's minibatch step reads and writes in place (so a recorded CUDA graph can replay it).
        self._adv = torch.zeros(*members, num_steps * num_envs, m + 1, device=dev)
        self._stream_weight = torch.ones(m + 1, device=dev)
        self._entropy_coef = torch.full(members, self.pcfg.entropy_coef, device=dev)  # [...], set per phase
        self._stats = dict(
            surrogate=torch.zeros(members, device=dev),
            entropy=torch.zeros(members, device=dev),
            value=torch.zeros(*members, m + 1, device=dev),
            sf=torch.zeros(members, device=dev),
            lagrange=torch.zeros(members, device=dev),
        )

    @classmethod
    def for_env(
        cls,
        env,
        *,
        dominic: DominicCfg,
        ppo: PPOCfg,
        network: NetworkCfg,
        num_steps: int,
        seed: int = 0,
        device: torch.device | str | None = None,
        ranks: Ranks | None = None,
    ) -> DominicPPO:
        """A learner sized for ``env`` (anything with the LocalNavEnv sizes: num_obs, num_actions,
        num_reward_groups, feature_dim, num_envs, device); ``device`` defaults to the env's; ``ranks``: ``env`` is
        a data-parallel rank's share of the run."""
        return cls(
            num_obs=env.num_obs,
            num_actions=env.num_actions,
            num_groups=env.num_reward_groups,
            feature_dim=env.feature_dim,
            num_envs=env.num_envs,
            num_steps=num_steps,
            dominic=dominic,
            ppo=ppo,
            network=network,
            device=env.device if device is None else device,
            seed=seed,
            ranks=ranks,
        )

    # -- construction --------------------------------------------------------------------------------------------
    def _build_networks(self, weight_offset: int) -> DominicNetworks:
        """Fresh networks, each member's initial weights from its seed + ``weight_offset``."""
        weight_seeds = [s + weight_offset for s in self.seeds]
        return DominicNetworks(
            num_obs=self.num_obs,
            num_actions=self.num_actions,
            num_groups=self.num_groups,
            feature_dim=self.feature_dim,
            num_skills=self.num_skills,
            hidden=tuple(self.ncfg.hidden),
            keep_prob=self.dcfg.mask_keep_prob,
            init_log_std=self.ncfg.init_log_std,
            mask_seed=self.dcfg.mask_seed,
            weight_seed=weight_seeds if self.members else weight_seeds[0],
        ).to(self.device)

    def _build_optimizers(self) -> None:
        params = list(self.nets.policy.parameters()) + list(self.nets.critics.parameters())
        # On CUDA: the fused Adam (one kernel per step for all parameters), capturable so that the update's
        # minibatch step can be recorded in a CUDA graph.
        cuda = self.device.type == "cuda"
        kw = dict(fused=True, capturable=True) if cuda else {}
        self.optimizer = torch.optim.Adam(params, lr=self.pcfg.learning_rate, **kw)
        self.sf_optimizer = torch.optim.Adam(self.nets.sf.parameters(), lr=self.dcfg.sf_lr, **kw)
        self._drop_graphs()

    def reinitialize_networks(self) -> None:
        """Fresh weights (same masks) and optimisers: phase 2 from scratch after a separate expert."""
        self.nets = self._build_networks(weight_offset=1000)
        self._build_optimizers()
        self.reinit_done = True

    def reset_skills(self) -> None:
        """Assign every env a skill (the run's env i -> i % n, or uniform draws) and mark its next observation
        initial."""
        if self.dcfg.skill_assignment == "fixed":
            envs = torch.arange(self.run_envs, device=self.device)[self._rows]
            self.skills.copy_((envs % self.num_skills).expand_as(self.skills))
        else:
            self.skills.copy_(self._draw_skills())
        self.initial.fill_(True)

    def _draw(self, sample: Callable[[torch.Generator], torch.Tensor]) -> torch.Tensor:
        """``sample(generator)`` [the run's worlds, ...] from each member's own generator, and this learner's rows of
        it: [..., N, ...]. Drawn for the whole run, so a member draws what its single run draws and each world of a
        rank what it gets in the single run (the generator stays the same on every rank)."""
        return per_member(self.members, self.generators, lambda g: sample(g)[self._rows])

    def _draw_skills(self) -> torch.Tensor:
        """A uniform skill for every env [..., N]."""
        n, shape, dev = self.num_skills, (self.run_envs,), self.device
        return self._draw(lambda g: torch.randint(n, shape, generator=g, device=dev))

    # -- the interface the runner drives --------------------------------------------------------------------------
    def sigma_mu(self) -> torch.Tensor:
        """sigma(mu) [..., m, n] as used by the policy step: forced to 1 outside the diversity phase."""
        if self.phase != "diversity":
            return torch.ones_like(self.mu)
        return bounded_multipliers(self.mu.detach())

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Sample actions [..., N, A] for raw observations obs [..., N, D] (updates the normaliser). On CUDA
        (``ppo.rollout_cuda_graph``) a replay of the recorded step: the returned tensor is overwritten by the next."""
        return self._act(obs) if self._act_step is None else self._act_step(obs)

    def _act(self, obs: torch.Tensor) -> torch.Tensor:
        self.normalizer.update(obs)
        self.initial_states.add(obs, self.skills, self.initial)
        x = self.normalizer(obs)
        dist = self.nets.policy.distribution(x, self.skills)
        # a = mean + std * eps: torch.normal(mean, std) checks std >= 0 on the host (a sync per call on CUDA)
        shape, dev = (self.run_envs, self.num_actions), self.device
        eps = self._draw(lambda g: torch.randn(shape, generator=g, device=dev))
        actions = dist.loc + dist.scale * eps
        self._step = dict(
            obs=x,
            initial=self.initial,
            skills=self.skills,
            actions=actions,
            log_probs=dist.log_prob(actions).sum(dim=-1),
            values=self.nets.values(x, self.skills),
        )
        return actions

    @torch.no_grad()
    def act_inference(self, obs: torch.Tensor, skills: torch.Tensor) -> torch.Tensor:
        """Deterministic actions [N, A] of skills [N] for raw observations obs [N, D]: the mean of pi(a | s, z) (the
        normaliser is applied, not updated; nothing of the rollout is touched). For evaluation."""
        return self.nets.policy.distribution(self.normalizer(obs), skills).mean

    @torch.no_grad()
    def psi_inference(self, obs: torch.Tensor, skills: torch.Tensor) -> torch.Tensor:
        """The successor features psi^z(s) [N, d] of skills [N] at raw observations obs [N, D]."""
        return self.nets.successor_features(self.normalizer(obs), skills)

    @torch.no_grad()
    def process_env_step(self, rewards: torch.Tensor, dones: torch.Tensor, info: dict) -> None:
        """Store the transition started by the last ``act``: rewards [..., N, m], dones [..., N], info["features"]
        [..., N, d]."""
        self.storage.reserve()
        args = (rewards, dones, info["features"])
        # recorded only behind a recorded policy step: the storage graph reads that graph's outputs
        if self._store_step is None or self._act_step.graph is None:
            self._store(*args)
        else:
            self._store_step(*args)

    def _store(self, rewards: torch.Tensor, dones: torch.Tensor, features: torch.Tensor) -> None:
        self.storage.write(**self._step, rewards=rewards, features=features, dones=dones)
        # The observation after a done is the next episode's first: an initial state s_0, possibly of a new skill.
        self.initial.copy_(dones)
        if self.dcfg.skill_assignment == "resample":
            self.skills.copy_(torch.where(dones, self._draw_skills(), self.skills))

    def intrinsic_reward(self, features: torch.Tensor, skills: torch.Tensor) -> torch.Tensor:
        """r_i [..., B] of features phi(s') [..., B, d] under the current psi^z (repulsive or VdW,
        ``dominic.intrinsic``; each member with its own reward and l0)."""
        if self.settings.vdw:
            return vdw_reward(features, self.psi, skills, self.settings.l0)
        return repulsive_reward(features, self.psi, skills)

    @torch.no_grad()
    def compute_returns(self, last_obs: torch.Tensor) -> None:
        """Intrinsic rewards, GAE of the four streams and SF targets for the stored rollout; last_obs [..., N, D]
        raw."""
        s = self.storage
        x_last = self.normalizer(last_obs)
        last_values = self.nets.values(x_last, self.skills)
        # r_i^z(s') = (1 - (l_z / l0)^3) <phi(s'), psi^z - psi^{z*}>   [vdw_rew; rep_rew: l0 = inf]
        if self.phase == "expert" or self.num_skills < 2:
            s.intrinsic.zero_()
        else:
            s.intrinsic.copy_(self.intrinsic_reward(s.flat("features"), s.flat("skills")).reshape(s.intrinsic.shape))
        # GAE of each stream, along time (T first): the m extrinsic groups, then r_i
        rewards = torch.cat([s.rewards, s.intrinsic[..., None]], dim=-1)  # [..., T, N, m + 1]
        time, p = s.time_major, self.pcfg
        adv, ret = compute_gae(
            time(rewards), time(s.values), time(s.dones), last_values, gamma=p.gamma, gae_lambda=p.gae_lambda
        )
        time(s.advantages).copy_(adv)
        time(s.returns).copy_(ret)
        # SF bootstrap psi^z(s') with the skill of the transition (done cuts it where the skill may change)
        s.set_next_obs(x_last)
        if self.phase != "expert":
            psi_next = self.nets.successor_features(s.flat("next_obs"), s.flat("skills"))
            s.sf_targets.copy_(psi_next.reshape(s.sf_targets.shape))

    def update(self) -> dict[str, torch.Tensor]:
        """PPO epochs over the rollout, SF TD steps, moving averages, multipliers (per Algorithm 1); then psi^z.

        On CUDA (``ppo.cuda_graph``) the minibatch step is recorded once per phase as a CUDA graph and replayed for the
        other minibatches: the same kernels on the same buffers, without Python's and the launches' overhead. A
        population's members step together: one minibatch step updates every member on its own minibatch.

        Returns device scalars / vectors for logging (with the member axis [P, ...]; read them once per iteration)."""
        p = self.pcfg
        m = self.num_groups
        s = self.storage
        self._stream_weight.fill_(1.0)
        self._stream_weight[m:].fill_(1.0 if self.phase == "diversity" else 0.0)  # intrinsic critic: diversity only
        if self.phase == "diversity":
            self._entropy_coef.copy_(self.settings.diversity_entropy_coef)
        else:
            self._entropy_coef.fill_(self.pcfg.entropy_coef)
        self._adv.copy_(normalize_advantages(s.flat("advantages"), combine_moments=self.ranks.combine_moments))
        for v in self._stats.values():
            v.zero_()
        use_graph = p.cuda_graph and self._update_step is not None
        num_updates = 0
        # bf16 autocast: its weight cache off, as a CUDA graph capture under it requires; TF32 (or IEEE float32)
        # cuBLAS products for the update only, the process's setting restored after it
        bf16 = p.update_precision == "bfloat16"
        matmul, precision = torch.backends.cuda.matmul, torch.backends.cuda.matmul.fp32_precision
        matmul.fp32_precision = "tf32" if p.update_precision == "tfloat32" else "ieee"
        try:
            with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=bf16, cache_enabled=False):
                for _ in range(p.num_epochs):
                    for idx in s.minibatch_indices(p.num_minibatches, self.generators):
                        if use_graph:
                            self._graphed_minibatch_step(idx)
                        else:
                            self._minibatch_step(idx)
                        num_updates += 1
        finally:
            matmul.fp32_precision = precision

        if self.phase != "expert":
            self.update_feature_expectations()
        s.clear()
        out = {k: v / num_updates for k, v in self._stats.items()}
        out.update(self.statistics())
        # the run's losses and r_i: means over the ranks (the rest is the same on every rank)
        self.ranks.mean_(*(out[k] for k in (*self._stats, "intrinsic_reward")))
        return out

    def _minibatch_step(self, idx: torch.Tensor) -> None:
        """One minibatch of Algorithm 1: the PPO step (policy + critics), the SF TD step, the moving averages and the
        multiplier step; the losses are added to ``self._stats``. Reads the storage and ``self._adv`` at ``idx``
        [..., B] (each member its own samples)."""
        p, d, m, s = self.pcfg, self.dcfg, self.num_groups, self.storage
        x, z = s.gather("obs", idx), s.gather("skills", idx)
        # a^z = c (1 - max_j sigma(mu^{j,z})) a_i^z + sum_j w_j sigma(mu^{j,z}) a_e^j   [multi_advantage_combination]
        adv = gather_rows(self._adv, idx)
        sigma = gather_rows(self.sigma_mu().transpose(-1, -2), z)  # [..., B, m]: sigma(mu^{j, z(b)})
        st = self.settings
        splits = p.weight_grad_splits_on(self.device.type)
        agg = aggregate_advantage(
            adv[..., m], adv[..., :m], sigma, group_weights=st.group_weights, intrinsic_weight=st.intrinsic_weight
        )
        # PPO: the clipped surrogate of a^z, each stream's value loss (the intrinsic one in the diversity phase only)
        # and the entropy bonus
        dist = self.nets.policy.distribution(x, z, splits)
        log_prob = dist.log_prob(s.gather("actions", idx)).sum(dim=-1)
        entropy = dist.entropy().sum(dim=-1).mean(dim=-1)
        surrogate = clipped_surrogate_loss(log_prob, s.gather("log_probs", idx), agg, p.clip_coef)
        returns = s.gather("returns", idx)
        values = self.nets.values(x, z, splits)
        value_losses = clipped_value_loss(
            values, s.gather("values", idx), returns, p.clip_coef if p.use_clipped_value_loss else None
        )
        value_loss = (value_losses * self._stream_weight).sum(dim=-1)
        loss = surrogate + p.value_coef * value_loss - self._entropy_coef * entropy
        self._descend(self.optimizer, loss, self.nets.policy, self.nets.critics)

        # L_psi = ||phi(s') + gamma_sf psi^z(s') - psi^z(s)||^2   [sf_loss]: in the warm start and the diversity phase
        if self.phase != "expert":
            psi_s = self.nets.successor_features(x, z, splits)
            sf_loss = sf_td_loss(
                psi_s, s.gather("features", idx), s.gather("sf_targets", idx), s.gather("dones", idx), gamma=d.gamma_sf
            )
            self._descend(self.sf_optimizer, sf_loss, self.nets.sf)
            self._stats["sf"].add_(sf_loss.detach())

        # vbar^{j,z} <- a vbar^{j,z} + (1 - a) v_e^{j,z} [moving_avg]; then mu ascends L_mu [lm_loss]
        self._update_value_averages(returns[..., :m], z)
        if self.phase == "diversity":
            self._stats["lagrange"].add_(self._update_multipliers())
        self._stats["surrogate"].add_(surrogate.detach())
        self._stats["entropy"].add_(entropy.detach())
        self._stats["value"].add_(value_losses.detach())

    def _descend(self, optimizer: torch.optim.Optimizer, loss: torch.Tensor, *nets: torch.nn.Module) -> None:
        """One step of ``optimizer`` down ``loss`` [...]: the gradient of the run's loss (the ranks' average, before
        the clip measures it), its norm clipped per network (and per member), then Adam. Members' losses are summed,
        so each member's parameters get the gradient of its own loss."""
        optimizer.zero_grad(set_to_none=True)
        loss.sum().backward()
        self.ranks.average_gradients(optimizer)
        for net in nets:
            clip_grad_norm_(net.parameters(), self.pcfg.max_grad_norm, self.lead)
        optimizer.step()

    def _zero_grads(self) -> None:
        for opt in (self.optimizer, self.sf_optimizer):
            opt.zero_grad(set_to_none=True)

    def _drop_graphs(self) -> None:
        """Forget every recording, the update's minibatch step and the rollout step (new parameters or optimiser
        state: they would read and update stale tensors)."""
        for step in (self._update_step, self._act_step, self._store_step):
            if step is not None:
                step.drop()

    def _graphed_minibatch_step(self, idx: torch.Tensor) -> None:
        """``_minibatch_step`` through its CUDA graph, recorded afresh for each phase and minibatch size."""
        key = (self.phase, idx.numel())
        if self._update_key != key:
            self._update_step.drop()
            self._update_key = key
        self._update_step(idx)

    # -- DOMiNiC state -----------------------------------------------------------------------------------------
    @torch.no_grad()
    def _update_value_averages(self, returns_ext: torch.Tensor, skills: torch.Tensor) -> None:
        """vbar^{j,z} <- a vbar^{j,z} + (1 - a) v_e^{j,z} [moving_avg], v_e^{j,z} the mean value target of skill z's
        samples returns_ext [..., B, m] (over every rank's)."""
        v, count = skill_mean(returns_ext, skills, self.num_skills, reduce=self.ranks.sum_)  # [..., n, m]
        v = v.transpose(-1, -2)
        has = count > 0
        a = self.dcfg.value_avg_decay
        blended = torch.where(self.vbar_seen.unsqueeze(-2), a * self.vbar + (1.0 - a) * v, v)
        self.vbar.copy_(torch.where(has.unsqueeze(-2), blended, self.vbar))
        self.vbar_seen |= has

    @torch.no_grad()
    def _update_multipliers(self) -> torch.Tensor:
        """One step of mu ascending L_mu = sum_z sum_j mu^{j,z} (alpha^j v*_j - vbar^{j,z}) [lm_loss] (per member, by
        its lagrange_update), clamped to [-c, c]; returns L_mu before the step [...]. A member's constraint_margin
        moves the bound the step acts on to (1 + margin) alpha^j v*_j; L_mu is the paper's."""
        st = self.settings
        loss = lagrange_loss(self.mu, self.vbar, self.v_star, st.alpha)
        target = st.alpha * self.v_star  # alpha^j v*_j [..., m]
        gap = target.unsqueeze(-1) - self.vbar  # d L_mu / d mu^{j,z}
        multiplier_step(
            self.mu, gap, target, self.mu_state, lr=st.lagrange_lr, pid=st.pid, kp=st.kp, ki=st.ki, kd=st.kd,
            clamp=st.mu_clamp, margin=st.constraint_margin,
        )  # fmt: skip
        return loss

    @torch.no_grad()
    def update_feature_expectations(self) -> None:
        """psi^z = mean over the stored initial states of skill z of psi^z(s_0) [FE_SFs] (over every rank's), with the
        current SF network."""
        buf = self.initial_states
        psi_s0 = self.nets.successor_features(self.normalizer(buf.obs), buf.skills)
        mean, count = skill_mean(psi_s0, buf.skills, self.num_skills, weights=buf.valid, reduce=self.ranks.sum_)
        self.psi.copy_(torch.where((count > 0).unsqueeze(-1), mean, self.psi))

    @torch.no_grad()
    def finish_expert(self) -> None:
        """End of the expert phase: v*_j = mean over skills of the moving averages vbar^{j,z} (every member)."""
        self.v_star.copy_(self.vbar.mean(dim=-1))
        self.v_star_set = True

    @torch.no_grad()
    def statistics(self) -> dict[str, torch.Tensor]:
        """Device tensors for logging: sigma(mu) mean per group [..., m], vbar mean per group [..., m], diversity
        [...], mean r_i [...]. (Constraint satisfaction vbar / (alpha v*) is the runner's: it needs the host to leave
        out alpha v* <= 0.)"""
        div = diversity(self.psi) if self.num_skills >= 2 else torch.zeros(self.members, device=self.device)
        return dict(
            sigma_mu=self.sigma_mu().mean(dim=-1),
            vbar=self.vbar.mean(dim=-1),
            diversity=div,
            intrinsic_reward=self.storage.intrinsic.flatten(self.lead).mean(dim=-1),
            action_std=self.nets.policy.log_std.exp().mean(dim=-1),
        )

    def network_shapes(self) -> dict[str, tuple[int, ...]]:
        """Each network entry's shape as a single run's checkpoint holds it (without the member axis)."""
        return {key: tuple(v.shape[self.lead :]) for key, v in self.nets.state_dict().items()}

    # -- checkpoints ------------------------------------------------------------------------------------------------
    def state_dict(self, *, member: int | None = None, initial_states: bool = True) -> dict:
        """Everything the learner keeps; without ``initial_states`` the ring buffer of s_0 (the largest entry, which
        refills within a few iterations) is left out. With ``member`` (a population): member k's state, in exactly
        the form of a single run's (its slice of every tensor; the phase and the flags are the population's)."""

        def own(x: torch.Tensor) -> torch.Tensor:
            return (x if member is None else x[member]).detach().clone()

        state = dict(
            nets={k: own(v) for k, v in self.nets.state_dict().items()},
            normalizer={k: own(v) for k, v in self.normalizer.state_dict().items()},
            optimizer=optimizer_state(self.optimizer, member),
            sf_optimizer=optimizer_state(self.sf_optimizer, member),
            mu=own(self.mu),
            mu_update={k: v.detach().clone() if k == "step" else own(v) for k, v in self.mu_state.items()},
            vbar=own(self.vbar),
            vbar_seen=own(self.vbar_seen),
            v_star=own(self.v_star),
            v_star_set=self.v_star_set,
            reinit_done=self.reinit_done,
            psi=own(self.psi),
            generator=self.generators[member or 0].get_state(),
            phase=self.phase,
        )
        if initial_states:
            state["initial_states"] = self.initial_states.state_dict(member)
        return state

    def load_state_dict(
        self, state: dict, *, member: int | None = None, optimizers: bool = True, generator: bool = True
    ) -> None:
        """Restore a ``state_dict``; ``optimizers=False`` takes the networks and DOMiNiC state but fresh optimisers,
        ``generator=False`` keeps this learner's own sampling generator (a new run from a saved learner: its draws
        come from its own seed).
        Without an ``initial_states`` entry the buffer starts empty (psi^z is kept until it refills). With ``member``
        (a population): a single run's state (``state_dict(member=k)``) into member k's slice; the phase and the
        flags (v* set, networks reinitialised) become the population's, so every member is loaded from the same
        point of one schedule. A state saved on another kind of device (a GPU run resumed on the CPU) loads whole but
        for its sampling generator's position. ValueError (one line) for networks of another structure; nothing is
        changed then."""
        own_nets = self.nets.state_dict()
        if set(own_nets) != set(state["nets"]):
            raise ValueError(f"learner state: network entries {sorted(set(own_nets) ^ set(state['nets']))[:3]} differ")
        for key, shape in self.network_shapes().items():
            if (saved := tuple(state["nets"][key].shape)) != shape:
                raise ValueError(f"learner state: network {key} has shape {saved}, this learner {shape}")

        def into(x: torch.Tensor, value: torch.Tensor) -> None:
            (x if member is None else x[member]).copy_(value)

        with torch.no_grad():
            for key, v in own_nets.items():
                into(v, state["nets"][key])
            for key, v in self.normalizer.state_dict().items():
                into(v, state["normalizer"][key])
            into(self.mu, state["mu"])
        if optimizers:
            load_optimizer_state(self.optimizer, state["optimizer"], member)
            load_optimizer_state(self.sf_optimizer, state["sf_optimizer"], member)
            for key, value in _mu_update_state(state).items():
                if key == "step":
                    self.mu_state[key].copy_(value)  # the members step together: one count
                else:
                    into(self.mu_state[key], value)
        self._drop_graphs()
        into(self.vbar, state["vbar"])
        into(self.vbar_seen, state["vbar_seen"])
        into(self.v_star, state["v_star"])
        self.v_star_set = bool(state["v_star_set"])
        self.reinit_done = bool(state["reinit_done"])
        into(self.psi, state["psi"])
        if "initial_states" in state:
            self.initial_states.load_state_dict(state["initial_states"], member)
        own, saved = self.generators[member or 0], state["generator"].cpu()  # set_state refuses a CUDA tensor
        if generator and optimizers and saved.numel() == own.get_state().numel():
            own.set_state(saved)
        # else a learner saved on another kind of device (a CUDA generator's state is 16 bytes, a CPU one's 5056):
        # that stream cannot continue here, and the minibatch and noise draws go on from this learner's own seed
        self.phase = state["phase"]
