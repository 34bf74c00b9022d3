"""DOMiNiC on PPO: the learner of Algorithm 1 (rsl_rl-style ``act / process_env_step / compute_returns / update``).

Streams: m = 3 extrinsic reward groups (task, regulariser, style) and one intrinsic reward, each with its own critic
head, GAE and advantage normalisation; the policy step uses the aggregate advantage (``dominic.aggregate_advantage``).

Phases (``PHASES``):
  - ``expert``: sigma(mu) = 1, extrinsic only; SFs, intrinsic critic and mu untouched. At its end the moving averages
    give the expert's values v*_j = mean_z vbar^{j,z}.
  - ``warm_start``: sigma(mu) forced to 1, mu not updated, intrinsic critic not trained; SFs, psi^z and vbar train.
  - ``diversity``: everything, mu ascends the Lagrange loss.

Extrinsic value of a skill, v_e^{j,z} (the quantity in the constraint and in v*, one definition for both): the mean
over the skill's samples in a minibatch of the GAE value target R_t^j (the lambda-return of group j, discounted by
gamma), i.e. an estimate of E_{s ~ d^z}[V_j^z(s)] over the rollout's state distribution. In scale it matches the
authors' v* of about [28, 36, 52] (discounted sums of per-step rewards over states along the episode); the value of the
*initial* states would be far smaller for the task group, whose reward comes only in the last second.
vbar^{j,z} follows eq. (moving_avg) once per minibatch, as in Algorithm 1 (the first estimate initialises it), and so
does the multiplier step; psi^z is recomputed once after the epochs (only its final value reaches the next rollout).

Skills: each env runs one skill, ``skills [N]``; ``dominic.skill_assignment`` is 'fixed' (env i -> i % n) or
'resample' (uniform at each episode reset). Gradient norms are clipped separately for the policy, the critics and
the SF network.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import TYPE_CHECKING, Literal

import torch

from ..train_cfg import DominicCfg, NetworkCfg, PPOCfg
from .dominic import (
    aggregate_advantage,
    bounded_multipliers,
    compute_gae,
    diversity,
    lagrange_loss,
    repulsive_reward,
    sf_td_loss,
    skill_mean,
    vdw_reward,
)
from .networks import DominicNetworks
from .normalizer import EmpiricalNormalizer, MomentsFn
from .storage import InitialStateBuffer, RolloutStorage

if TYPE_CHECKING:
    from ..distributed import Ranks

__all__ = ["DominicPPO", "PHASES", "Phase", "clipped_surrogate_loss", "clipped_value_loss", "normalize_advantages"]

Phase = Literal["expert", "warm_start", "diversity"]
PHASES: tuple[Phase, ...] = ("expert", "warm_start", "diversity")


def clipped_surrogate_loss(
    log_prob: torch.Tensor, old_log_prob: torch.Tensor, advantages: torch.Tensor, clip_coef: float
) -> torch.Tensor:
    """PPO's clipped surrogate, to minimise: -mean_b min(rho A, clip(rho, 1 - eps, 1 + eps) A), rho = pi/pi_old.

    Args: log_prob, old_log_prob, advantages: [B]; clip_coef: eps. Returns a scalar.
    """
    ratio = torch.exp(log_prob - old_log_prob)
    unclipped = ratio * advantages
    clipped = ratio.clamp(1.0 - clip_coef, 1.0 + clip_coef) * advantages
    return -torch.minimum(unclipped, clipped).mean()


def clipped_value_loss(
    values: torch.Tensor, old_values: torch.Tensor, returns: torch.Tensor, clip_coef: float | None
) -> torch.Tensor:
    """Value loss per stream: mean_b max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2).

    Args: values, old_values, returns: [B, K]; clip_coef: eps, or None for the plain squared error.
    Returns: [K], one loss per stream.
    """
    err = (values - returns).square()
    if clip_coef is None:
        return err.mean(dim=0)
    clipped = old_values + (values - old_values).clamp(-clip_coef, clip_coef)
    return torch.maximum(err, (clipped - returns).square()).mean(dim=0)


def normalize_advantages(
    adv: torch.Tensor, eps: float = 1e-8, *, combine_moments: MomentsFn | None = None
) -> torch.Tensor:
    """Each stream normalised on its own over the batch: (A - mean) / (std + eps). adv [B, K] -> [B, K].

    ``combine_moments`` (data parallel: ``Ranks.combine_moments``): mean and std over the union of this batch and
    the other processes' batches; std unbiased in both cases."""
    if combine_moments is None:
        return (adv - adv.mean(dim=0)) / (adv.std(dim=0) + eps)
    count, mean, var = combine_moments(float(adv.shape[0]), adv.mean(dim=0), adv.var(dim=0, unbiased=False))
    std = (var * (count / (count - 1.0))).sqrt()  # Bessel's correction, as Tensor.std
    return (adv - mean) / (std + eps)


class DominicPPO:
    """The DOMiNiC learner.

    Args:
        num_obs, num_actions, num_groups (m), feature_dim (d): the env's sizes.
        num_envs: N.
        num_steps: rollout length T.
        dominic, ppo, network: configuration.
        device: torch device.
        seed: seeds the initial weights and the algorithm's own device generator (action noise, skill resampling,
            minibatches).
        ranks: data parallel (``dominic_newton.distributed``): this learner is one rank's, its ``num_envs`` worlds
            that rank's share of the run's ``ranks.size * num_envs``; gradients, the normaliser's and the advantages'
            moments and the sums behind vbar and psi are combined over the ranks, action noise and skill draws are
            the rank's rows of draws for the whole run, and the initial-state buffer holds the rank's share
            (ceil(capacity / G)) of ``dominic.initial_state_buffer``. Every rank then holds the same learner.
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
        dominic: DominicCfg,
        ppo: PPOCfg,
        network: NetworkCfg,
        device: torch.device | str,
        seed: int = 0,
        ranks: Ranks | None = None,
    ):
        self.device = torch.device(device)
        self.dcfg, self.pcfg, self.ncfg = dominic, ppo, network
        self.num_envs, self.num_steps = num_envs, num_steps
        self.ranks = ranks
        size = 1 if ranks is None else ranks.size
        self.run_envs = size * num_envs  # the run's worlds; this learner's are rows self._rows of them
        self._rows = slice(0, num_envs) if ranks is None else ranks.shard(num_envs)
        self._combine_moments = None if ranks is None else ranks.combine_moments
        self._sum_over_ranks = None if ranks is None else ranks.sum_
        self.num_skills, self.num_groups, self.feature_dim = dominic.num_skills, num_groups, feature_dim
        self.num_obs, self.num_actions = num_obs, num_actions
        self.seed = seed
        self.phase: Phase = "expert"
        n, m = self.num_skills, num_groups

        self.nets = self._build_networks(weight_seed=seed)
        self.normalizer = EmpiricalNormalizer(num_obs, combine_moments=self._combine_moments).to(self.device)
        self._build_optimizers()

        # Lagrange multipliers mu [m, n]; sigma(mu) weighs the extrinsic advantage of group j for skill z.
        self.mu = torch.full((m, n), float(dominic.mu_init), device=self.device, requires_grad=True)
        # maximize=True: see dominic.lagrange_loss for the sign.
        self.mu_optimizer = torch.optim.Adam(
            [self.mu], lr=dominic.lagrange_lr, maximize=True, capturable=self.device.type == "cuda"
        )
        self.vbar = torch.zeros(m, n, device=self.device)  # moving averages vbar^{j,z}
        self.vbar_seen = torch.zeros(n, dtype=torch.bool, device=self.device)
        self.v_star = torch.zeros(m, device=self.device)  # expert values v*_j (set by finish_expert)
        self.v_star_set = False
        self.reinit_done = False
        self.psi = torch.zeros(n, feature_dim, device=self.device)  # feature expectations psi^z
        self.alpha = torch.tensor(dominic.alpha, dtype=torch.float32, device=self.device)
        self.group_weights = torch.tensor(dominic.group_weights, dtype=torch.float32, device=self.device)

        self.storage = RolloutStorage(
            num_steps=num_steps,
            num_envs=num_envs,
            num_obs=num_obs,
            num_actions=num_actions,
            num_groups=m,
            feature_dim=feature_dim,
            device=self.device,
        )
        self.initial_states = InitialStateBuffer(-(-dominic.initial_state_buffer // size), num_obs, self.device)
        self.generator = torch.Generator(device=self.device).manual_seed(seed + 1)
        self.reset_skills()
        # Buffers the update's minibatch step reads and writes in place (so a recorded CUDA graph can replay it).
        self._adv = torch.zeros(num_steps * num_envs, m + 1, device=self.device)
        self._stream_weight = torch.ones(m + 1, device=self.device)
        self._stats = dict(
            surrogate=torch.zeros((), device=self.device),
            entropy=torch.zeros((), device=self.device),
            value=torch.zeros(m + 1, device=self.device),
            sf=torch.zeros((), device=self.device),
            lagrange=torch.zeros((), device=self.device),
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
    def _build_networks(self, weight_seed: int) -> DominicNetworks:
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
            weight_seed=weight_seed,
        ).to(self.device)

    def _build_optimizers(self) -> None:
        params = list(self.nets.policy.parameters()) + list(self.nets.critics.parameters())
        # On CUDA: the fused Adam (one kernel per step for all parameters), capturable so that the update's
        # minibatch step can be recorded in a CUDA graph.
        cuda = self.device.type == "cuda"
        kw = dict(fused=True, capturable=True) if cuda else {}
        self.optimizer = torch.optim.Adam(params, lr=self.pcfg.learning_rate, **kw)
        self.sf_optimizer = torch.optim.Adam(self.nets.sf.parameters(), lr=self.dcfg.sf_lr, **kw)
        self._drop_update_graph()

    def reinitialize_networks(self) -> None:
        """Fresh weights (same masks) and optimisers: phase 2 from scratch after a separate expert."""
        self.nets = self._build_networks(weight_seed=self.seed + 1000)
        self._build_optimizers()
        self.reinit_done = True

    def reset_skills(self) -> None:
        """Assign every env a skill (the run's env i -> i % n, or uniform draws) and mark its next observation
        initial."""
        if self.dcfg.skill_assignment == "fixed":
            self.skills = torch.arange(self.run_envs, device=self.device)[self._rows] % self.num_skills
        else:
            self.skills = self._draw_skills()
        self.initial = torch.ones(self.num_envs, dtype=torch.bool, device=self.device)

    # -- the interface the runner drives --------------------------------------------------------------------------
    def sigma_mu(self) -> torch.Tensor:
        """sigma(mu) [m, n] as used by the policy step: forced to 1 outside the diversity phase."""
        if self.phase != "diversity":
            return torch.ones_like(self.mu)
        return bounded_multipliers(self.mu.detach())

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Sample actions [N, A] for raw observations obs [N, D] (updates the normaliser)."""
        self.normalizer.update(obs)
        self.initial_states.add(obs, self.skills, self.initial)
        x = self.normalizer(obs)
        dist = self.nets.policy.distribution(x, self.skills)
        # a = mean + std * eps: torch.normal(mean, std) checks std >= 0 on the host (a sync per call on CUDA). eps from
        # the learner's own generator, so learners in one process (a population) draw what each would draw alone;
        # drawn for the whole run, of which this learner's worlds are rows (data parallel: the generator stays the
        # same on every rank, and each world gets the noise it gets in a single run).
        eps = torch.randn((self.run_envs, self.num_actions), generator=self.generator, device=self.device)[self._rows]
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
        """Store the transition started by the last ``act``: rewards [N, m], dones [N], info["features"] [N, d]."""
        self.storage.add(**self._step, rewards=rewards, features=info["features"], dones=dones)
        # The observation after a done is the next episode's first: an initial state s_0, possibly of a new skill.
        self.initial = dones.clone()
        if self.dcfg.skill_assignment == "resample":
            self.skills = torch.where(dones, self._draw_skills(), self.skills)

    def _draw_skills(self) -> torch.Tensor:
        """A uniform skill for each of this learner's worlds [N] (its rows of a draw for the run's worlds)."""
        draw = torch.randint(self.num_skills, (self.run_envs,), generator=self.generator, device=self.device)
        return draw[self._rows]

    def intrinsic_reward(self, features: torch.Tensor, skills: torch.Tensor) -> torch.Tensor:
        """r_i [B] of features phi(s') [B, d] under the current psi^z (repulsive or VdW, ``dominic.intrinsic``)."""
        if self.dcfg.intrinsic == "vdw":
            return vdw_reward(features, self.psi, skills, self.dcfg.l0)
        return repulsive_reward(features, self.psi, skills)

    @torch.no_grad()
    def compute_returns(self, last_obs: torch.Tensor) -> None:
        """Intrinsic rewards, GAE of the four streams and SF targets for the stored rollout; last_obs [N, D] raw."""
        s = self.storage
        t, n = self.num_steps, self.num_envs
        x_last = self.normalizer(last_obs)
        last_values = self.nets.values(x_last, self.skills)
        if self.phase == "expert" or self.num_skills < 2:
            s.intrinsic.zero_()
        else:
            s.intrinsic.copy_(self.intrinsic_reward(s.flat("features"), s.flat("skills")).reshape(t, n))
        rewards = torch.cat([s.rewards, s.intrinsic[..., None]], dim=-1)  # [T, N, m + 1]
        adv, ret = compute_gae(
            rewards, s.values, s.dones, last_values, gamma=self.pcfg.gamma, gae_lambda=self.pcfg.gae_lambda
        )
        s.advantages.copy_(adv)
        s.returns.copy_(ret)
        # SF bootstrap psi^z(s_{t+1}) with the skill of transition t (done cuts it where the skill may change).
        s.next_obs[:-1].copy_(s.obs[1:])
        s.next_obs[-1].copy_(x_last)
        if self.phase != "expert":
            psi_next = self.nets.successor_features(s.flat("next_obs"), s.flat("skills"))
            s.sf_targets.copy_(psi_next.reshape(t, n, -1))

    def update(self) -> dict[str, torch.Tensor]:
        """PPO epochs over the rollout, SF TD steps, moving averages, multipliers (per Algorithm 1); then psi^z.

        On CUDA (``ppo.cuda_graph``) the minibatch step is recorded once per phase as a CUDA graph and replayed for the
        other minibatches: the same kernels on the same buffers, without Python's and the launches' overhead.

        Returns device scalars / vectors for logging (read them once per iteration)."""
        p = self.pcfg
        m = self.num_groups
        s = self.storage
        self._stream_weight.fill_(1.0)
        self._stream_weight[m:].fill_(1.0 if self.phase == "diversity" else 0.0)  # intrinsic critic: diversity only
        self._adv.copy_(normalize_advantages(s.flat("advantages"), combine_moments=self._combine_moments))
        for v in self._stats.values():
            v.zero_()
        use_graph = p.cuda_graph and self.device.type == "cuda"
        num_updates = 0
        for _ in range(p.num_epochs):
            for idx in s.minibatch_indices(p.num_minibatches, self.generator):
                if use_graph:
                    self._graphed_minibatch_step(idx)
                else:
                    self._minibatch_step(idx)
                num_updates += 1

        if self.phase != "expert":
            self.update_feature_expectations()
        s.clear()
        out = {k: v / num_updates for k, v in self._stats.items()}
        out.update(self.statistics())
        if self.ranks is not None:  # the run's losses and r_i: means over the ranks (the rest is the same on each)
            self.ranks.mean_(*(out[k] for k in (*self._stats, "intrinsic_reward")))
        return out

    def _minibatch_step(self, idx: torch.Tensor) -> None:
        """One minibatch of Algorithm 1: the PPO step (policy + critics), the SF TD step, the moving averages and the
        multiplier step; the losses are added to ``self._stats``. Reads the storage and ``self._adv`` at ``idx``."""
        p, d, m, s = self.pcfg, self.dcfg, self.num_groups, self.storage
        x, z = s.flat("obs")[idx], s.flat("skills")[idx]
        adv = self._adv[idx]
        sigma = self.sigma_mu()[:, z].T  # [B, m]: sigma(mu^{j, z(b)})
        agg = aggregate_advantage(
            adv[:, m], adv[:, :m], sigma, group_weights=self.group_weights, intrinsic_weight=d.intrinsic_weight
        )
        dist = self.nets.policy.distribution(x, z)
        log_prob = dist.log_prob(s.flat("actions")[idx]).sum(dim=-1)
        entropy = dist.entropy().sum(dim=-1).mean()
        surrogate = clipped_surrogate_loss(log_prob, s.flat("log_probs")[idx], agg, p.clip_coef)
        returns = s.flat("returns")[idx]
        values = self.nets.values(x, z)
        value_losses = clipped_value_loss(
            values, s.flat("values")[idx], returns, p.clip_coef if p.use_clipped_value_loss else None
        )
        loss = surrogate + p.value_coef * (value_losses * self._stream_weight).sum() - p.entropy_coef * entropy
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.ranks is not None:  # the run's gradient, before the clipping measures it
            self.ranks.average_gradients(self.optimizer)
        torch.nn.utils.clip_grad_norm_(self.nets.policy.parameters(), p.max_grad_norm)
        torch.nn.utils.clip_grad_norm_(self.nets.critics.parameters(), p.max_grad_norm)
        self.optimizer.step()

        if self.phase != "expert":  # SFs train in the warm start and the diversity phase
            psi_s = self.nets.successor_features(x, z)
            sf_loss = sf_td_loss(
                psi_s, s.flat("features")[idx], s.flat("sf_targets")[idx], s.flat("dones")[idx], gamma=d.gamma_sf
            )
            self.sf_optimizer.zero_grad(set_to_none=True)
            sf_loss.backward()
            if self.ranks is not None:
                self.ranks.average_gradients(self.sf_optimizer)
            torch.nn.utils.clip_grad_norm_(self.nets.sf.parameters(), p.max_grad_norm)
            self.sf_optimizer.step()
            self._stats["sf"].add_(sf_loss.detach())

        self._update_value_averages(returns[:, :m], z)
        if self.phase == "diversity":
            self._stats["lagrange"].add_(self._update_multipliers())
        self._stats["surrogate"].add_(surrogate.detach())
        self._stats["entropy"].add_(entropy.detach())
        self._stats["value"].add_(value_losses.detach())

    _GRAPH_WARMUP = 3  # eager minibatch steps (on a side stream) before a capture, as CUDA graph capture requires

    def _drop_update_graph(self) -> None:
        """Forget the recorded minibatch graph (new parameters or optimiser state: it would update stale tensors)."""
        self._graph = None
        self._graph_key = None
        self._graph_warmup = 0
        self._graph_idx = None

    def _graphed_minibatch_step(self, idx: torch.Tensor) -> None:
        """``_minibatch_step`` through a CUDA graph: a few eager steps on a side stream, then one capture (per phase
        and minibatch size), then replays with the minibatch's indices copied into the graph's index buffer. Every
        call, warm-up and capture included, performs exactly one real minibatch step."""
        key = (self.phase, idx.numel())
        if self._graph_key != key:
            self._drop_update_graph()
            self._graph_key = key
        if self._graph is not None:
            self._graph_idx.copy_(idx)
            self._graph.replay()
            return
        if self._graph_warmup < self._GRAPH_WARMUP:
            side = torch.cuda.Stream(self.device)
            side.wait_stream(torch.cuda.current_stream(self.device))
            with torch.cuda.stream(side):
                self._minibatch_step(idx)
            torch.cuda.current_stream(self.device).wait_stream(side)
            self._graph_warmup += 1
            return
        self._graph_idx = idx.clone()
        for opt in (self.optimizer, self.sf_optimizer, self.mu_optimizer):
            opt.zero_grad(set_to_none=True)  # gradients are then allocated (and kept) in the graph's memory pool
        graph = torch.cuda.CUDAGraph()
        try:
            with torch.cuda.graph(graph):
                self._minibatch_step(self._graph_idx)
        except RuntimeError as e:  # e.g. a driver without graph support for some op: keep training, eagerly
            warnings.warn(
                f"DominicPPO: recording the update's minibatch step as a CUDA graph failed ({e}); "
                "the update runs eagerly from now on (set ppo.cuda_graph=False to skip the attempt)",
                RuntimeWarning,
                stacklevel=3,
            )
            self.pcfg = dataclasses.replace(self.pcfg, cuda_graph=False)
            self._drop_update_graph()
            self._minibatch_step(idx)  # a failed capture ran nothing: this is the step
            return
        self._graph = graph
        graph.replay()  # capture only records: this replay is the step itself

    # -- DOMiNiC state -----------------------------------------------------------------------------------------
    @torch.no_grad()
    def _update_value_averages(self, returns_ext: torch.Tensor, skills: torch.Tensor) -> None:
        """vbar^{j,z} <- a vbar^{j,z} + (1 - a) v^{j,z}, v^{j,z} the mean value target of skill z's samples [B, m]."""
        v, count = skill_mean(returns_ext, skills, self.num_skills, reduce=self._sum_over_ranks)  # [n, m], [n]
        v = v.T
        has = count > 0
        a = self.dcfg.value_avg_decay
        blended = torch.where(self.vbar_seen, a * self.vbar + (1.0 - a) * v, v)
        self.vbar.copy_(torch.where(has, blended, self.vbar))
        self.vbar_seen |= has

    def _update_multipliers(self) -> torch.Tensor:
        """One Adam step ascending L_mu = sum mu (alpha v* - vbar), then clamp mu to [-c, c]."""
        loss = lagrange_loss(self.mu, self.vbar, self.v_star, self.alpha)
        self.mu_optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.mu_optimizer.step()
        with torch.no_grad():
            self.mu.clamp_(-self.dcfg.mu_clamp, self.dcfg.mu_clamp)
        return loss.detach()

    @torch.no_grad()
    def update_feature_expectations(self) -> None:
        """psi^z = mean over the stored initial states of skill z of psi^z(s_0) (eq. FE_SFs), current SF network."""
        buf = self.initial_states
        psi_s0 = self.nets.successor_features(self.normalizer(buf.obs), buf.skills)
        mean, count = skill_mean(psi_s0, buf.skills, self.num_skills, weights=buf.valid, reduce=self._sum_over_ranks)
        self.psi.copy_(torch.where((count > 0)[:, None], mean, self.psi))

    @torch.no_grad()
    def finish_expert(self) -> None:
        """End of the expert phase: v*_j = mean over skills of the moving averages vbar^{j,z}."""
        self.v_star.copy_(self.vbar.mean(dim=1))
        self.v_star_set = True

    @torch.no_grad()
    def statistics(self) -> dict[str, torch.Tensor]:
        """Device tensors for logging: sigma(mu) mean per group [m], vbar mean per group [m], diversity, mean r_i.
        (Constraint satisfaction vbar / (alpha v*) is the runner's: it needs the host to leave out alpha v* <= 0.)"""
        div = diversity(self.psi) if self.num_skills >= 2 else torch.zeros((), device=self.device)
        return dict(
            sigma_mu=self.sigma_mu().mean(dim=1),
            vbar=self.vbar.mean(dim=1),
            diversity=div,
            intrinsic_reward=self.storage.intrinsic.mean(),
            action_std=self.nets.policy.log_std.exp().mean(),
        )

    # -- checkpoints ------------------------------------------------------------------------------------------------
    def state_dict(self, *, initial_states: bool = True) -> dict:
        """Everything the learner keeps; without ``initial_states`` the ring buffer of s_0 (the largest entry, which
        refills within a few iterations) is left out."""
        state = dict(
            nets=self.nets.state_dict(),
            normalizer=self.normalizer.state_dict(),
            optimizer=self.optimizer.state_dict(),
            sf_optimizer=self.sf_optimizer.state_dict(),
            mu=self.mu.detach().clone(),
            mu_optimizer=self.mu_optimizer.state_dict(),
            vbar=self.vbar.clone(),
            vbar_seen=self.vbar_seen.clone(),
            v_star=self.v_star.clone(),
            v_star_set=self.v_star_set,
            reinit_done=self.reinit_done,
            psi=self.psi.clone(),
            generator=self.generator.get_state(),
            phase=self.phase,
        )
        if initial_states:
            state["initial_states"] = self.initial_states.state_dict()
        return state

    def load_state_dict(self, state: dict, *, optimizers: bool = True) -> None:
        """Restore a ``state_dict``; ``optimizers=False`` takes the networks and DOMiNiC state but fresh optimisers.
        Without an ``initial_states`` entry the buffer starts empty (psi^z is kept until it refills)."""
        self.nets.load_state_dict(state["nets"])
        self.normalizer.load_state_dict(state["normalizer"])
        if optimizers:
            self.optimizer.load_state_dict(state["optimizer"])
            self.sf_optimizer.load_state_dict(state["sf_optimizer"])
            self.mu_optimizer.load_state_dict(state["mu_optimizer"])
        self._drop_update_graph()
        with torch.no_grad():
            self.mu.copy_(state["mu"])
        self.vbar.copy_(state["vbar"])
        self.vbar_seen.copy_(state["vbar_seen"])
        self.v_star.copy_(state["v_star"])
        self.v_star_set = bool(state["v_star_set"])
        self.reinit_done = bool(state["reinit_done"])
        self.psi.copy_(state["psi"])
        if "initial_states" in state:
            self.initial_states.load_state_dict(state["initial_states"])
        if optimizers:
            self.generator.set_state(state["generator"])
        self.phase = state["phase"]
