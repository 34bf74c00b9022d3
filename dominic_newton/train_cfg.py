"""Training configuration: small kw-only dataclasses composed into ``TrainCfg``, and its dict form.

One tree: ``TrainCfg`` holds the environment's configuration (``env``, with the robot's and the simulation's inside
it) beside the learner's, so every field of the run is a flag (``--env.sigma-torque``, ``--env.robot.kp``,
``--env.sim.contact-gap``, ``--ppo.gamma``), is saved in ``config.yaml`` and in every checkpoint, and comes back on
``--resume`` and in ``play_skills.py``.

The named presets that edit it are ``dominic_newton.presets``. Each field declares its bounds once, on its type
(``dominic_newton.config``); ``TrainCfg.validate()`` checks the whole tree before anything is built and names the
command-line flag in its error.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

from .config import Check, bad, check_fields, from_dict, resolve_device, to_dict
from .env_cfg import LocalNavEnvCfg

__all__ = [
    "DominicCfg",
    "PPOCfg",
    "NetworkCfg",
    "ScheduleCfg",
    "TrainCfg",
    "cfg_to_dict",
    "cfg_from_dict",
    "resolve_checkpoint",
]

POSITIVE = Check(gt=0.0)
NONNEGATIVE = Check(ge=0.0)
UNIT_OPEN = Check(ge=0.0, lt=1.0)  # discounts and decays: [0, 1)
SEED = Check(ge=0, le=2**31 - 1)
ITERATIONS = Check(ge=0, le=10**8)


@dataclass(kw_only=True)
class DominicCfg:
    """The DOMiNiC parts: skills, constraints, successor features, intrinsic reward."""

    num_skills: Annotated[int, Check(ge=1, le=1024)] = 8
    """Number of skills n (>= 2 for the diversity phase)."""
    alpha: Annotated[tuple[float, float, float], Check(gt=0.0, le=1.0)] = (0.9, 0.8, 0.7)
    """Optimality ratios alpha^j of the (task, regulariser, style) groups, each in (0, 1]: skill z must keep
    vbar^{j,z} >= alpha^j v*_j."""
    l0: Annotated[float, POSITIVE] = 2.0
    """Van der Waals equilibrium distance l0 > 0 (feature units; the authors searched 1-4 for the 3-d features, the
    paper's study 10-40 for the 15-d ones). Only with intrinsic 'vdw'."""
    intrinsic: Literal["repulsive", "vdw"] = "repulsive"
    """Intrinsic reward: 'repulsive' <phi, psi^z - psi^z*> (the authors' released configuration for the 3-d features,
    and their hardware skills') or 'vdw' (1 - (l_z/l0)^3) <phi, psi^z - psi^z*> (the paper's study)."""
    mask_keep_prob: Annotated[float, Check(gt=0.0, le=1.0)] = 0.9
    """Probability that a hidden unit is kept in a skill's fixed mask, in (0, 1]."""
    mask_seed: Annotated[int, SEED] = 0
    """Seed of the skill masks (sampled once, saved in checkpoints)."""
    skill_assignment: Literal["fixed", "resample"] = "fixed"
    """How envs get skills: 'fixed' env i runs skill i % n for the whole run (every skill gets the same number of
    samples each iteration); 'resample' draws a uniform skill at every episode reset (z ~ p_z of Algorithm 1)."""
    lagrange_update: Literal["adam", "pid"] = "adam"
    """How the multipliers mu follow their constraints, one step per minibatch (``algo.dominic.multiplier_step``):
    'adam', the paper's gradient step on its loss L_mu (Adam, lagrange_lr), or 'pid', the PID Lagrangian of Stooke
    et al. 2020 on the relative violation e = (alpha v* - vbar) / (alpha v*): mu = pid_kp e + I + pid_kd (e -
    e_prev), I accumulating pid_ki e."""
    lagrange_lr: Annotated[float, POSITIVE] = 5e-3
    """Adam learning rate of the multipliers mu (lagrange_update 'adam')."""
    pid_kp: Annotated[float, NONNEGATIVE] = 10.0
    """lagrange_update 'pid': proportional gain (mu per unit relative violation: 10 puts mu at 1, sigma(mu) at 0.73,
    for a skill 10 % under its bound)."""
    pid_ki: Annotated[float, NONNEGATIVE] = 0.005
    """lagrange_update 'pid': integral gain, per multiplier step (20 a PPO iteration)."""
    pid_kd: Annotated[float, NONNEGATIVE] = 0.0
    """lagrange_update 'pid': derivative gain, on the change of e over one multiplier step."""
    constraint_margin: Annotated[float, Check(ge=0.0, le=0.5)] = 0.0
    """Where the multipliers aim, above each bound, as a fraction of it, in [0, 0.5]: either update acts on the
    violation of (1 + margin) alpha^j v*_j (the PID on e + margin) while a constraint still counts as met at
    alpha^j v*_j. 0 is the paper's (the multipliers aim at the bound itself). A multiplier that settles at the bound
    leaves its constraint met in about half the iterations: docs/results.md measures that and a margin."""
    diversity_entropy_coef: Annotated[float | None, NONNEGATIVE] = None
    """Entropy bonus coefficient of the diversity phase, >= 0, or None for ``ppo.entropy_coef`` in every phase (the
    paper's 0.03). In the sweep of docs/results.md the action std rose from 0.61 to 0.85-0.93 once the multipliers let
    go of the extrinsic groups at the diversity phase's start; this flag measures the entropy bonus's part in it."""
    mu_clamp: Annotated[float, POSITIVE] = 3.0
    """mu is clamped to [-mu_clamp, mu_clamp] after each step, so sigma(mu) stays in [0.047, 0.953] at 3."""
    mu_init: float = 0.0
    """Initial value of every mu^{j,z}, in [-mu_clamp, mu_clamp]."""
    value_avg_decay: Annotated[float, UNIT_OPEN] = 0.99
    """Decay alpha_avg of the moving averages vbar^{j,z} = alpha_avg vbar + (1 - alpha_avg) v^{j,z}, in [0, 1)."""
    gamma_sf: Annotated[float, UNIT_OPEN] = 0.95
    """Discount of the successor features."""
    sf_lr: Annotated[float, POSITIVE] = 1e-3
    """Adam learning rate of the successor-feature network."""
    group_weights: Annotated[tuple[float, float, float], NONNEGATIVE] = (3.0, 1.5, 1.0)
    """Fixed weights w_j of the extrinsic advantages in the aggregate,
    a = c (1 - max_j sigma_j) a_i + sum_j w_j sigma_j a_e^j. Default: the authors' implementation (docs/method.md);
    1 1 1 with --dominic.intrinsic-weight 1 is the paper's equation. They matter against the entropy bonus: every
    stream's advantage is normalised to unit scale."""
    intrinsic_weight: Annotated[float, NONNEGATIVE] = 10.0
    """Fixed weight c of the intrinsic advantage in the aggregate (default: the authors' 10; the paper's eq.: 1)."""
    initial_state_buffer: Annotated[int, Check(ge=1, le=2**22)] = 8192
    """Capacity of the ring buffer of initial-state observations used for psi^z = E[psi^z(s_0)] (under torchrun the
    run's: each of the G ranks keeps ceil(capacity / G) of its own worlds')."""

    def _check_relations(self, prefix: str) -> None:
        if not -self.mu_clamp <= self.mu_init <= self.mu_clamp:
            bad(
                f"{prefix}mu-init",
                self.mu_init,
                f"a number in [-{self.mu_clamp}, {self.mu_clamp}] (--{prefix}mu-clamp)",
            )


@dataclass(kw_only=True)
class PPOCfg:
    """PPO hyper-parameters (shared by all four value streams)."""

    num_epochs: Annotated[int, Check(ge=1, le=1000)] = 5
    """Passes over the rollout per iteration."""
    num_minibatches: Annotated[int, Check(ge=1)] = 4
    """Minibatches per epoch, at most num_envs * num_steps_per_env."""
    clip_coef: Annotated[float, Check(gt=0.0, le=1.0)] = 0.2
    """Ratio clip of the surrogate and clip of the value change."""
    entropy_coef: Annotated[float, NONNEGATIVE] = 0.03
    """Entropy bonus coefficient."""
    value_coef: Annotated[float, NONNEGATIVE] = 1.0
    """Weight of the (summed) value losses."""
    learning_rate: Annotated[float, Check(gt=0.0, le=1.0)] = 1e-3
    """Adam learning rate of policy and critics."""
    gamma: Annotated[float, UNIT_OPEN] = 0.99
    """Discount of every reward stream."""
    gae_lambda: Annotated[float, Check(ge=0.0, le=1.0)] = 0.95
    """GAE lambda."""
    max_grad_norm: Annotated[float, POSITIVE] = 1.0
    """Grad-norm clip, applied to the policy and to the critics separately (so the value losses' scale does not
    shrink the policy step)."""
    use_clipped_value_loss: bool = True
    """Clip the value change to clip_coef around the rollout value (PPO2 style)."""
    cuda_graph: bool = True
    """On CUDA, record the update's minibatch step once per phase as a CUDA graph and replay it (same arithmetic,
    without the per-kernel launch overhead that otherwise dominates the update); no effect on the CPU."""
    rollout_cuda_graph: bool = True
    """On CUDA, record the learner's part of each rollout step (the normaliser, the initial-state buffer, the policy
    and critics' forward, the action draw, the storage writes, the skill draws at episode ends) as two CUDA graphs
    and replay them: the same arithmetic and random streams, one launch each instead of about a hundred kernels; no
    effect on the CPU or in a data-parallel run."""
    update_precision: Literal["float32", "tfloat32", "bfloat16"] = "float32"
    """The arithmetic of the update's network passes: float32 (the paper's); tfloat32, the float32 matrix products on
    a GPU's TF32 tensor cores (10-bit mantissa; no effect on the CPU), or bfloat16 autocast (the matrix products in
    bf16; weights, gradients and Adam in float32 in both), each about a third off the update's time on an H200
    (docs/performance.md). The rollout's forward passes stay float32."""
    weight_grad_splits: Annotated[int | None, Check(ge=1, le=1024)] = None
    """How the update sums each weight gradient over a minibatch's samples: as this many partial sums, then their
    sum (split-K). The same gradient in another order of summation; on a GPU more output tiles for its matrix
    products than one reduction over the whole minibatch. None: 32 on CUDA (the paper preset's update 11 % shorter on
    an H200), 1 on the CPU (where the partial sums are slower); docs/performance.md, The weight gradients' split."""

    def weight_grad_splits_on(self, device_type: str) -> int:
        """``weight_grad_splits`` on a device of this type ("cuda", "cpu"), its default resolved."""
        return self.weight_grad_splits or (32 if device_type == "cuda" else 1)


@dataclass(kw_only=True)
class NetworkCfg:
    """Network sizes (all masked MLPs share them)."""

    hidden: Annotated[tuple[int, ...], Check(ge=1, le=2**16, length=(1, 16))] = (256, 128)
    """Hidden layer sizes, ELU activations."""
    init_log_std: Annotated[float, Check(ge=-20.0, le=5.0)] = 0.0
    """Initial log standard deviation of the Gaussian policy (state independent)."""


@dataclass(kw_only=True)
class ScheduleCfg:
    """Iterations of the three phases (one iteration = num_steps_per_env env steps in every env, then an update)."""

    num_steps_per_env: Annotated[int, Check(ge=1, le=10_000)] = 48
    """Rollout length T per iteration."""
    expert_iterations: Annotated[int, ITERATIONS] = 3000
    """Phase 1: expert (sigma(mu) = 1, extrinsic advantages only), at most this many iterations (exactly this many
    with ``expert_stop="fixed"``); its per-group values become v*."""
    expert_stop: Literal["plateau", "fixed"] = "plateau"
    """When the expert phase ends: 'plateau', once the training success rate and the share of robots the curriculum
    has finished each gained less than ``expert_plateau_gain`` from one window of ``expert_plateau_window``
    iterations to the next (after at least ``expert_min_iterations``, at most ``expert_iterations``), or 'fixed', after
    ``expert_iterations``. The paper does not say how long its expert trained."""
    expert_min_iterations: Annotated[int, ITERATIONS] = 500
    """``expert_stop="plateau"``: the expert trains at least this many iterations."""
    expert_plateau_window: Annotated[int, Check(ge=1, le=10**6)] = 100
    """``expert_stop="plateau"``: the window [iterations] over which the success rate and finished share are
    averaged; the last window is compared with the one before it."""
    expert_plateau_gain: Annotated[float, Check(ge=0.0, le=1.0)] = 0.01
    """``expert_stop="plateau"``: the gain (a fraction: 0.01 is 1 point) under which the expert has plateaued."""
    warm_start_iterations: Annotated[int, ITERATIONS] = 800
    """Phase 2: warm start (sigma(mu) forced to 1, mu frozen, intrinsic critic untrained; SFs and vbar train)."""
    diversity_iterations: Annotated[int, ITERATIONS] = 1200
    """Phase 3: diversity (full DOMiNiC). Warm start + diversity = the paper's 2000 iterations."""
    reinit_after_expert: bool = False
    """Start phase 2 from freshly initialised networks (a separate expert, as in the paper) instead of continuing
    from the expert's weights (cheaper; the warm start then mainly trains the SFs and the moving averages)."""
    save_interval: Annotated[int, Check(ge=1)] = 100
    """Write a checkpoint every this many iterations (and at each phase end, at the end and on Ctrl-C)."""
    keep_checkpoints: Annotated[int, Check(ge=0, le=10**6)] = 3
    """How many of the periodic ``checkpoints/model_<iteration>.pt`` to keep, the newest; each phase end's (the
    expert's, the warm start's, the last) is kept besides them, and ``latest.pt``, ``compact.pt`` and ``expert.pt``
    always. 0 keeps the phase ends' alone."""
    feasible_window: Annotated[int, Check(ge=1, le=10**6)] = 10
    """The run's output: an iterate of the diversity phase is feasible when every skill met every group's bound
    vbar >= alpha v* in each of the last this many iterations, and ``checkpoints/best_feasible.pt`` keeps the feasible
    iterate of the largest diversity, what play_skills, export_skills and sim2sim take from a run directory. 10 is
    about five correlation times of vbar's noise (docs/method.md, "The run's output")."""

    @property
    def total_iterations(self) -> int:
        """All three phases' iterations with the expert's most (``expert_iterations``)."""
        return self.expert_iterations + self.warm_start_iterations + self.diversity_iterations


@dataclass(kw_only=True)
class TrainCfg:
    """Train DOMiNiC skills for Solo12 local navigation (expert, warm start, diversity) in one run."""

    preset: Literal["paper", "cpu", "smoke"] = "paper"
    """Base configuration the other flags edit: 'paper' (docs/method.md: 4096 envs, 48 steps, an expert to its
    plateau, then 800 warm start + 1200 diversity iterations), 'cpu' (the shipped expert's skills, about 15 min on 2
    cores), 'smoke' (seconds, for tests). Default: 'paper' when CUDA is available, else 'cpu'."""
    device: str | None = None
    """Torch / Warp device: 'cpu', 'cuda' or 'cuda:N'. Default: 'cuda:0' when available, else 'cpu'. Under torchrun
    'cpu' (gloo) or 'cuda' (NCCL; the default where available): rank r takes cuda:LOCAL_RANK."""
    seed: Annotated[int, Check(ge=0, le=2**31 - 1)] = 0
    """Seed of torch, numpy, python and the learner (initial weights, skill draws, minibatches). On the command line it
    also sets --env.seed (resets, noise, pushes, domain randomisation) unless that flag is given."""
    run_dir: str | None = None
    """Run directory (config.yaml, metrics.jsonl, checkpoints/). Default: runs/<UTC date-time>, or the resumed run's."""
    resume: str | None = None
    """Resume from this checkpoint file (or a run directory: its checkpoints/latest.pt); the phase and iteration
    continue from the checkpoint, the configuration (the environment's too) from its saved config unless --preset is
    given."""
    expert: str | None = None
    """Start from a saved expert checkpoint (e.g. <run>/checkpoints/expert.pt): skips phase 1, takes its networks,
    normaliser and v*."""
    viz: Literal["none", "save", "spawn", "web"] = "none"
    """Rerun view of training (dominic_newton.viz.training): 'save' <run-dir>/skills.rrd, also 'spawn' a viewer or
    serve a 'web' viewer, or 'none'."""
    torch_threads: Annotated[int | None, Check(ge=1, le=4096)] = None
    """Torch CPU threads (torch.set_num_threads); None keeps torch's default. The cpu and smoke presets use 1: Warp's
    CPU simulation and the learner take turns, the small matmuls gain little from a second thread, and an OpenMP
    region stalls whenever another process holds one of the two cores (measured 2-4x slower updates)."""
    log_interval: Annotated[int, Check(ge=1)] = 1
    """Print progress every this many iterations (metrics.jsonl always gets every iteration)."""
    env: LocalNavEnvCfg = field(default_factory=lambda: LocalNavEnvCfg(terrain="dominic"))
    """The environment: worlds, terrain, rewards, noise, domain randomisation, resets, the robot and the contacts.
    Under torchrun num_envs is the run's, split evenly over the ranks."""
    dominic: DominicCfg = field(default_factory=DominicCfg)
    """DOMiNiC settings."""
    ppo: PPOCfg = field(default_factory=PPOCfg)
    """PPO settings."""
    network: NetworkCfg = field(default_factory=NetworkCfg)
    """Network settings."""
    schedule: ScheduleCfg = field(default_factory=ScheduleCfg)
    """Phase schedule."""

    def validate(self) -> None:
        """Raise ValueError("--flag: got VALUE, allowed: ...") for the first invalid value of the whole tree (one line,
        the flag of the field). Builds nothing; reads the file system only to check --run-dir, --resume and
        --expert."""
        check_fields(self)

    def _check_relations(self, prefix: str) -> None:
        s = self.schedule
        resolve_device(self.device)
        if self.dominic.num_skills < 2 and (s.warm_start_iterations > 0 or s.diversity_iterations > 0):
            bad(
                "dominic.num-skills",
                self.dominic.num_skills,
                "an integer in [2, 1024] (the warm-start and diversity phases need a nearest other skill)",
            )
        batch = self.env.num_envs * s.num_steps_per_env
        if self.ppo.num_minibatches > batch:
            bad("ppo.num-minibatches", self.ppo.num_minibatches, f"an integer in [1, {batch}] (num_envs * num_steps)")
        if self.run_dir is not None:
            _check_run_dir(self.run_dir)
        if self.resume is not None:
            _check_resume(self.resume)
        if self.expert is not None and not Path(self.expert).is_file():
            bad("expert", self.expert, "an existing checkpoint file (e.g. <run>/checkpoints/expert.pt)")
        if self.resume is not None and self.expert is not None:
            bad("expert", self.expert, "not together with --resume (a resumed run already has its expert)")
        if s.expert_iterations == 0 and self.expert is None and self.resume is None and s.total_iterations > 0:
            bad("schedule.expert-iterations", 0, "an integer >= 1, or 0 with --expert PATH (v* comes from the expert)")


def _check_run_dir(run_dir: str) -> None:
    """A directory that exists or can be created: no file in the way, the nearest existing parent writable."""
    if run_dir == "":
        bad("run-dir", run_dir, "a directory path")
    p = Path(run_dir)
    for q in (p, p / "checkpoints"):
        if q.exists() and not q.is_dir():
            bad("run-dir", run_dir, f"a directory path ({q} exists and is not a directory)")
    anc = p
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
        bad("run-dir", run_dir, f"a writable directory path ({anc} is not writable)")


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """Where a run's checkpoint lives (what ``--resume`` takes): a checkpoint file, or a run directory's
    checkpoints/latest.pt, else its checkpoints/compact.pt (a run carried as its compact form only, e.g. the
    pretrained skills). FileNotFoundError when there is none."""
    p = Path(path)
    if p.is_dir():
        folder = p / "checkpoints" if (p / "checkpoints").is_dir() else p
        p = next((folder / name for name in ("latest.pt", "compact.pt") if (folder / name).is_file()), folder)
    if not p.is_file():
        raise FileNotFoundError(f"no checkpoint at {p}")
    return p


def _check_resume(resume: str) -> None:
    try:
        resolve_checkpoint(resume)
    except FileNotFoundError:
        bad("resume", resume, "a checkpoint file or a run directory with checkpoints/latest.pt (or compact.pt)")


def cfg_to_dict(cfg: TrainCfg) -> dict:
    """A plain dict of the whole tree (YAML / checkpoint friendly: tuples become lists)."""
    return to_dict(cfg)


LAYOUT_FIELDS = (
    "env.sim",
    "env.action_rate_of",
    "env.base_vel_noise",
    "env.target_sampling",
    "env.terrain_probe",
    "env.curriculum_finish",
    "schedule.expert_stop",
)
"""Entries every config of this layout holds: a saved config without one of them (the runs of 2026-12-15 and older)
trained before it existed, with rules this version no longer replays."""

LAST_READER_NO_ENV = "commit a098c57"
"""The last commit of this repository that reads configs of the layout before ``TrainCfg.env`` (checkpoint version
2)."""
LAST_READER_NO_LAYOUT_FIELDS = "commit 7d4d6bb"
"""The last commit of this repository that reads configs without ``LAYOUT_FIELDS`` (it fills them with the values
such a run trained with)."""


def cfg_from_dict(data: dict) -> TrainCfg:
    """Inverse of ``cfg_to_dict``; unknown keys are an error (a config from another version) and a missing key takes
    the field's default. A config of an older layout (no ``env`` entry, or one of ``LAYOUT_FIELDS`` missing) is
    refused: ValueError (one line) saying which layout it is and which commit still reads it."""
    if not isinstance(data, dict):
        raise ValueError(f"config: expected a mapping, got {type(data).__name__}")
    if "env" not in data:
        raise ValueError(
            "config: of the layout before the environment joined the tree (top-level num_envs and terrain; "
            f"checkpoint version 2 and older), which this version does not read: play or resume it with a checkout "
            f"of {LAST_READER_NO_ENV}"
        )
    missing = [path for path in LAYOUT_FIELDS if not _holds(data, path)]
    if missing:
        raise ValueError(
            f"config: of a layout without {', '.join(missing)} (saved on 2026-12-15 or before), which this version "
            f"does not read: play or resume it with a checkout of {LAST_READER_NO_LAYOUT_FIELDS}"
        )
    return from_dict(TrainCfg, data)


def _holds(data: dict, path: str) -> bool:
    """Whether the nested mapping ``data`` has an entry at the dotted ``path``."""
    for key in path.split("."):
        if not isinstance(data, dict) or key not in data:
            return False
        data = data[key]
    return True
