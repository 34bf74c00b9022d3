"""Training configuration: small kw-only dataclasses composed into ``TrainCfg``, and the named presets.

``paper_cfg()`` is SPEC.md's schedule, ``cpu_cfg()`` a run that finishes its three phases on 2 CPU cores in about
10 minutes, ``smoke_cfg()`` a few iterations of each phase for tests. ``TrainCfg.validate()`` checks every value before
anything is built and names the command-line flag in its error.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
import re
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

__all__ = [
    "DominicCfg",
    "PPOCfg",
    "NetworkCfg",
    "ScheduleCfg",
    "TrainCfg",
    "paper_cfg",
    "cpu_cfg",
    "smoke_cfg",
    "PRESETS",
    "cfg_to_dict",
    "cfg_from_dict",
]


@dataclass(kw_only=True)
class DominicCfg:
    """The DOMiNiC parts: skills, constraints, successor features, intrinsic reward."""

    num_skills: int = 8
    """Number of skills n (>= 2 for the diversity phase)."""
    alpha: tuple[float, float, float] = (0.9, 0.8, 0.7)
    """Optimality ratios alpha^j of the (task, regulariser, style) groups, each in (0, 1]: skill z must keep
    vbar^{j,z} >= alpha^j v*_j."""
    l0: float = 2.0
    """Van der Waals equilibrium distance l0 > 0 (feature units; 2.0 for the 3-d features, 10-40 in the 15-d study)."""
    intrinsic: Literal["repulsive", "vdw"] = "vdw"
    """Intrinsic reward: 'repulsive' <phi, psi^z - psi^z*> or 'vdw' (1 - (l_z/l0)^3) <phi, psi^z - psi^z*>."""
    features: Literal["velocity_direction", "velocity_joints"] = "velocity_direction"
    """Feature map phi(s): base velocity direction in the base frame (3) or base velocity plus joint angles (15)."""
    mask_keep_prob: float = 0.9
    """Probability that a hidden unit is kept in a skill's fixed mask, in (0, 1]."""
    mask_seed: int = 0
    """Seed of the skill masks (sampled once, saved in checkpoints)."""
    skill_assignment: Literal["fixed", "resample"] = "fixed"
    """How envs get skills: 'fixed' env i runs skill i % n for the whole run (every skill gets the same number of
    samples each iteration); 'resample' draws a uniform skill at every episode reset (z ~ p_z of Algorithm 1)."""
    lagrange_lr: float = 5e-3
    """Adam learning rate of the multipliers mu."""
    mu_clamp: float = 3.0
    """mu is clamped to [-mu_clamp, mu_clamp] after each step, so sigma(mu) stays in [0.047, 0.953] at 3."""
    mu_init: float = 0.0
    """Initial value of every mu^{j,z}."""
    value_avg_decay: float = 0.99
    """Decay alpha_avg of the moving averages vbar^{j,z} = alpha_avg vbar + (1 - alpha_avg) v^{j,z}, in [0, 1)."""
    gamma_sf: float = 0.95
    """Discount of the successor features."""
    sf_lr: float = 1e-3
    """Adam learning rate of the successor-feature network."""
    group_weights: tuple[float, float, float] = (3.0, 1.5, 1.0)
    """Fixed weights w_j of the extrinsic advantages in the aggregate,
    a = c (1 - max_j sigma_j) a_i + sum_j w_j sigma_j a_e^j. Default: the authors' implementation (SPEC.md);
    1 1 1 with --dominic.intrinsic-weight 1 is the paper's equation. They matter against the entropy bonus: every
    stream's advantage is normalised to unit scale."""
    intrinsic_weight: float = 10.0
    """Fixed weight c of the intrinsic advantage in the aggregate (default: the authors' 10; the paper's eq.: 1)."""
    initial_state_buffer: int = 8192
    """Capacity of the ring buffer of initial-state observations used for psi^z = E[psi^z(s_0)]."""


@dataclass(kw_only=True)
class PPOCfg:
    """PPO hyper-parameters (shared by all four value streams)."""

    num_epochs: int = 5
    """Passes over the rollout per iteration."""
    num_minibatches: int = 4
    """Minibatches per epoch."""
    clip_coef: float = 0.2
    """Ratio clip of the surrogate and clip of the value change."""
    entropy_coef: float = 0.03
    """Entropy bonus coefficient."""
    value_coef: float = 1.0
    """Weight of the (summed) value losses."""
    learning_rate: float = 1e-3
    """Adam learning rate of policy and critics."""
    gamma: float = 0.99
    """Discount of every reward stream."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    max_grad_norm: float = 1.0
    """Grad-norm clip, applied to the policy and to the critics separately (so the value losses' scale does not
    shrink the policy step)."""
    use_clipped_value_loss: bool = True
    """Clip the value change to clip_coef around the rollout value (PPO2 style)."""
    cuda_graph: bool = True
    """On CUDA, record the update's minibatch step once per phase as a CUDA graph and replay it (same arithmetic,
    without the per-kernel launch overhead that otherwise dominates the update); no effect on the CPU."""


@dataclass(kw_only=True)
class NetworkCfg:
    """Network sizes (all masked MLPs share them)."""

    hidden: tuple[int, ...] = (256, 128)
    """Hidden layer sizes, ELU activations."""
    init_log_std: float = 0.0
    """Initial log standard deviation of the Gaussian policy (state independent)."""


@dataclass(kw_only=True)
class ScheduleCfg:
    """Iterations of the three phases (one iteration = num_steps_per_env env steps in every env, then an update)."""

    num_steps_per_env: int = 48
    """Rollout length T per iteration."""
    expert_iterations: int = 1000
    """Phase 1: expert (sigma(mu) = 1, extrinsic advantages only); its per-group values become v*."""
    warm_start_iterations: int = 800
    """Phase 2: warm start (sigma(mu) forced to 1, mu frozen, intrinsic critic untrained; SFs and vbar train)."""
    diversity_iterations: int = 1200
    """Phase 3: diversity (full DOMiNiC). Warm start + diversity = the paper's 2000 iterations."""
    reinit_after_expert: bool = False
    """Start phase 2 from freshly initialised networks (a separate expert, as in the paper) instead of continuing
    from the expert's weights (cheaper; the warm start then mainly trains the SFs and the moving averages)."""
    save_interval: int = 100
    """Write a checkpoint every this many iterations (and at each phase end, at the end and on Ctrl-C)."""

    @property
    def total_iterations(self) -> int:
        return self.expert_iterations + self.warm_start_iterations + self.diversity_iterations


@dataclass(kw_only=True)
class TrainCfg:
    """Train DOMiNiC skills for Solo12 local navigation (expert, warm start, diversity) in one run."""

    preset: Literal["paper", "cpu", "smoke"] = "paper"
    """Base configuration that the other flags edit: 'paper' (SPEC.md: 4096 envs, 48 steps, 1000 expert + 800 warm
    start + 1200 diversity iterations), 'cpu' (about 10 min on 2 cores), 'smoke' (seconds, for tests). Default: 'paper'
    when CUDA is available, else 'cpu'."""
    device: str | None = None
    """Torch / Warp device: 'cpu', 'cuda' or 'cuda:N'. Default: 'cuda:0' when available, else 'cpu'."""
    num_envs: int = 4096
    """Number of parallel environments, in [1, 2^20]."""
    seed: int = 0
    """Seed of torch, numpy, python and the environment, in [0, 2^31 - 1]."""
    terrain: Literal["flat", "barrier", "boxes", "mixed", "eval_box"] = "mixed"
    """Training terrain of the environment."""
    run_dir: str | None = None
    """Run directory (config.yaml, metrics.jsonl, checkpoints/). Default: runs/<UTC date-time>, or the resumed run's."""
    resume: str | None = None
    """Resume from this checkpoint file (or a run directory: its checkpoints/latest.pt); the phase and iteration
    continue from the checkpoint, the configuration from its saved config unless --preset is given."""
    expert: str | None = None
    """Start from a saved expert checkpoint (e.g. <run>/checkpoints/expert.pt): skips phase 1, takes its networks,
    normaliser and v*."""
    viz: Literal["none", "save", "spawn", "web"] = "none"
    """Rerun view of training (dominic_newton.viz.training): 'save' <run-dir>/skills.rrd, also 'spawn' a viewer or
    serve a 'web' viewer, or 'none'."""
    torch_threads: int | None = None
    """Torch CPU threads (torch.set_num_threads); None keeps torch's default. The cpu and smoke presets use 1: Warp's
    CPU simulation and the learner take turns, the small matmuls gain little from a second thread, and an OpenMP
    region stalls whenever another process holds one of the two cores (measured 2-4x slower updates)."""
    log_interval: int = 1
    """Print progress every this many iterations (metrics.jsonl always gets every iteration)."""
    dominic: DominicCfg = field(default_factory=DominicCfg)
    """DOMiNiC settings."""
    ppo: PPOCfg = field(default_factory=PPOCfg)
    """PPO settings."""
    network: NetworkCfg = field(default_factory=NetworkCfg)
    """Network settings."""
    schedule: ScheduleCfg = field(default_factory=ScheduleCfg)
    """Phase schedule."""

    def validate(self) -> None:
        """Raise ValueError("--flag: got VALUE, allowed: ...") for the first invalid value (one line, the flag of the
        field). Builds nothing; reads the file system only to check --run-dir, --resume and --expert."""
        d, p, s, net = self.dominic, self.ppo, self.schedule, self.network
        _choice("preset", self.preset, _choices(TrainCfg, "preset"))
        if self.device is not None:
            if not isinstance(self.device, str):
                _bad("device", self.device, "'cpu', 'cuda' or 'cuda:N'")
            _check_device(self.device)
        _int("num-envs", self.num_envs, 1, MAX_ENVS)
        _int("seed", self.seed, 0, MAX_SEED)
        _choice("terrain", self.terrain, _choices(TrainCfg, "terrain"))
        _choice("viz", self.viz, _choices(TrainCfg, "viz"))
        if self.torch_threads is not None:
            _int("torch-threads", self.torch_threads, 1, 4096, extra=" (or None: torch's default)")
        _int("log-interval", self.log_interval, 1, None)

        # DOMiNiC
        _int("dominic.num-skills", d.num_skills, 1, MAX_SKILLS)
        if d.num_skills < 2 and _is_int(s.warm_start_iterations) and _is_int(s.diversity_iterations):
            if s.warm_start_iterations > 0 or s.diversity_iterations > 0:
                _bad(
                    "dominic.num-skills",
                    d.num_skills,
                    f"an integer in [2, {MAX_SKILLS}] (the warm-start and diversity phases need a nearest other skill)",
                )
        _triple("dominic.alpha", d.alpha, lambda a: 0.0 < a <= 1.0, "three values A_TASK A_REG A_STYLE, each in (0, 1]")
        _num("dominic.l0", d.l0, 0.0, None, lo_open=True)
        _choice("dominic.intrinsic", d.intrinsic, _choices(DominicCfg, "intrinsic"))
        _choice("dominic.features", d.features, _choices(DominicCfg, "features"))
        _num("dominic.mask-keep-prob", d.mask_keep_prob, 0.0, 1.0, lo_open=True)
        _int("dominic.mask-seed", d.mask_seed, 0, MAX_SEED)
        _choice("dominic.skill-assignment", d.skill_assignment, _choices(DominicCfg, "skill_assignment"))
        _num("dominic.lagrange-lr", d.lagrange_lr, 0.0, None, lo_open=True)
        _num("dominic.mu-clamp", d.mu_clamp, 0.0, None, lo_open=True)
        if not (_is_real(d.mu_init) and math.isfinite(d.mu_init) and -d.mu_clamp <= d.mu_init <= d.mu_clamp):
            _bad("dominic.mu-init", d.mu_init, f"a number in [-{d.mu_clamp}, {d.mu_clamp}] (--dominic.mu-clamp)")
        _num("dominic.value-avg-decay", d.value_avg_decay, 0.0, 1.0, hi_open=True)
        _num("dominic.gamma-sf", d.gamma_sf, 0.0, 1.0, hi_open=True)
        _num("dominic.sf-lr", d.sf_lr, 0.0, None, lo_open=True)
        _triple("dominic.group-weights", d.group_weights, lambda w: w >= 0.0, "three finite values >= 0")
        _num("dominic.intrinsic-weight", d.intrinsic_weight, 0.0, None)
        _int("dominic.initial-state-buffer", d.initial_state_buffer, 1, MAX_INITIAL_STATES)

        # PPO
        _int("ppo.num-epochs", p.num_epochs, 1, 1000)
        _int("schedule.num-steps-per-env", s.num_steps_per_env, 1, MAX_STEPS_PER_ENV)
        batch = self.num_envs * s.num_steps_per_env
        _int("ppo.num-minibatches", p.num_minibatches, 1, batch, extra=" (num_envs * num_steps_per_env)")
        _num("ppo.clip-coef", p.clip_coef, 0.0, 1.0, lo_open=True)
        _num("ppo.entropy-coef", p.entropy_coef, 0.0, None)
        _num("ppo.value-coef", p.value_coef, 0.0, None)
        _num("ppo.learning-rate", p.learning_rate, 0.0, 1.0, lo_open=True)
        _num("ppo.gamma", p.gamma, 0.0, 1.0, hi_open=True)
        _num("ppo.gae-lambda", p.gae_lambda, 0.0, 1.0)
        _num("ppo.max-grad-norm", p.max_grad_norm, 0.0, None, lo_open=True)
        _bool("ppo.use-clipped-value-loss", p.use_clipped_value_loss)
        _bool("ppo.cuda-graph", p.cuda_graph)

        # networks
        hidden = net.hidden
        ok = isinstance(hidden, (tuple, list)) and 1 <= len(hidden) <= MAX_LAYERS
        if not (ok and all(_is_int(h) and 1 <= h <= MAX_WIDTH for h in hidden)):
            _bad("network.hidden", _show(hidden), f"1 to {MAX_LAYERS} layer sizes, each an integer in [1, {MAX_WIDTH}]")
        _num("network.init-log-std", net.init_log_std, -20.0, 5.0)

        # schedule
        for name in ("expert_iterations", "warm_start_iterations", "diversity_iterations"):
            _int(f"schedule.{name.replace('_', '-')}", getattr(s, name), 0, MAX_ITERATIONS)
        _bool("schedule.reinit-after-expert", s.reinit_after_expert)
        _int("schedule.save-interval", s.save_interval, 1, None)

        # paths
        if self.run_dir is not None:
            _check_run_dir(self.run_dir)
        if self.resume is not None:
            _check_resume(self.resume)
        if self.expert is not None:
            if not isinstance(self.expert, (str, os.PathLike)) or not Path(self.expert).is_file():
                _bad("expert", self.expert, "an existing checkpoint file (e.g. <run>/checkpoints/expert.pt)")
        if self.resume is not None and self.expert is not None:
            _bad("expert", self.expert, "not together with --resume (a resumed run already has its expert)")
        if s.expert_iterations == 0 and self.expert is None and self.resume is None and s.total_iterations > 0:
            _bad("schedule.expert-iterations", 0, "an integer >= 1, or 0 with --expert PATH (v* comes from the expert)")


# Bounds of the counts (beyond them a run would not fit any machine, or a seed would overflow numpy / Warp).
MAX_ENVS = 1 << 20
MAX_SEED = 2**31 - 1
MAX_SKILLS = 1024
MAX_INITIAL_STATES = 1 << 22
MAX_STEPS_PER_ENV = 10_000
MAX_ITERATIONS = 10**8
MAX_LAYERS = 16
MAX_WIDTH = 1 << 16


def _bad(flag: str, value, allowed: str) -> None:
    raise ValueError(f"--{flag}: got {value!r}, allowed: {allowed}")


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _is_real(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


def _show(v):
    """A value as the user typed it (tuples as lists, as on the command line)."""
    return list(v) if isinstance(v, tuple) else v


def _int(flag: str, v, lo: int, hi: int | None, extra: str = "") -> None:
    if not (_is_int(v) and v >= lo and (hi is None or v <= hi)):
        _bad(flag, v, f"an integer >= {lo}{extra}" if hi is None else f"an integer in [{lo}, {hi}]{extra}")


def _num(flag: str, v, lo: float, hi: float | None, *, lo_open: bool = False, hi_open: bool = False) -> None:
    ok = _is_real(v) and math.isfinite(v)
    ok = ok and (v > lo if lo_open else v >= lo) and (hi is None or (v < hi if hi_open else v <= hi))
    if not ok:
        if hi is None:
            allowed = f"a finite number {'>' if lo_open else '>='} {lo}"
        else:
            allowed = f"a number in {'(' if lo_open else '['}{lo}, {hi}{')' if hi_open else ']'}"
        _bad(flag, v, allowed)


def _bool(flag: str, v) -> None:
    if not isinstance(v, bool):
        _bad(flag, v, "True or False")


def _choice(flag: str, v, choices: tuple) -> None:
    if not isinstance(v, str) or v not in choices:
        _bad(flag, v, "one of " + ", ".join(repr(c) for c in choices))


def _triple(flag: str, v, pred, allowed: str) -> None:
    ok = isinstance(v, (tuple, list)) and len(v) == 3
    if not (ok and all(_is_real(x) and math.isfinite(x) and pred(x) for x in v)):
        _bad(flag, _show(v), allowed)


def _choices(cls, name: str) -> tuple:
    """The values of a Literal-typed field (what tyro offers on the command line)."""
    hint = typing.get_type_hints(cls)[name]
    args = typing.get_args(hint)
    lit = [a for a in args if typing.get_origin(a) is Literal]  # Optional[Literal[...]]
    return typing.get_args(lit[0]) if lit else args


def _check_run_dir(run_dir) -> None:
    """A directory that exists or can be created: no file in the way, the nearest existing parent writable."""
    if not isinstance(run_dir, (str, os.PathLike)) or str(run_dir) == "":
        _bad("run-dir", run_dir, "a directory path")
    p = Path(run_dir)
    for q in (p, p / "checkpoints"):
        if q.exists() and not q.is_dir():
            _bad("run-dir", str(run_dir), f"a directory path ({q} exists and is not a directory)")
    anc = p
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
        _bad("run-dir", str(run_dir), f"a writable directory path ({anc} is not writable)")


def _check_resume(resume) -> None:
    ok = isinstance(resume, (str, os.PathLike))
    if ok:
        p = Path(resume)
        ok = p.is_file() or any((d / f).is_file() for d in (p / "checkpoints", p) for f in ("latest.pt", "compact.pt"))
    if not ok:
        _bad("resume", resume, "a checkpoint file or a run directory with checkpoints/latest.pt (or compact.pt)")


_DEVICE_RE = re.compile(r"^(cpu|cuda(:\d+)?)$")


def _check_device(device: str) -> None:
    """Validate a device string without initialising anything beyond torch's CUDA query."""
    if not _DEVICE_RE.match(device):
        raise ValueError(f"--device: got {device!r}, allowed: 'cpu', 'cuda' or 'cuda:N'")
    if device.startswith("cuda"):
        import torch

        count = torch.cuda.device_count()
        index = int(device.split(":")[1]) if ":" in device else 0
        if index >= count:
            allowed = "'cpu' (no CUDA device here)" if count == 0 else f"'cpu' or 'cuda:0' .. 'cuda:{count - 1}'"
            raise ValueError(f"--device: got {device!r}, allowed: {allowed}")


# ---------------------------------------------------------------------------------------------------------------------
# Presets: functions that edit the defaults (the defaults are the paper's values).


def paper_cfg() -> TrainCfg:
    """SPEC.md's run: 4096 envs, 48 steps per iteration, 2000 DOMiNiC iterations of which 800 warm start, after a
    1000-iteration expert (our default: the paper trains its expert separately and does not say for how long)."""
    return TrainCfg(preset="paper", num_envs=4096, terrain="mixed")


def cpu_cfg() -> TrainCfg:
    """A run that finishes all three phases on 2 CPU cores in about 10 minutes and still shows returns rising.

    64 envs on flat ground, 24 steps per iteration (about 1.2-1.5 s per iteration here: Warp's CPU simulation runs
    about 1300 env steps/s), 240 expert + 40 warm start + 120 diversity iterations, 4 skills. At this budget
    (about 600 k env steps) three of the paper's settings would stall learning, so the preset departs from them:
    initial log std -1 (std 0.37 instead of 1: with std 1 the regulariser's product of exponentials is ~1e-10 and
    gives no signal), entropy 0.005 instead of 0.03 (the bonus otherwise outweighs the few-sample surrogate and the std
    grows), and no value clipping (the critics must reach returns of ~20-30 within a few hundred updates, a clip of
    0.2 per iteration allows 0.2 per iteration). Measured: the regulariser's reward per step rises ~10x in the expert
    phase; the navigation task itself needs the GPU schedule."""
    cfg = TrainCfg(preset="cpu", num_envs=64, terrain="flat", torch_threads=1)
    cfg.schedule = ScheduleCfg(
        num_steps_per_env=24,
        expert_iterations=240,
        warm_start_iterations=40,
        diversity_iterations=120,
        save_interval=40,
    )
    cfg.dominic = DominicCfg(num_skills=4, initial_state_buffer=2048)
    cfg.network = NetworkCfg(init_log_std=-1.0)
    cfg.ppo = PPOCfg(entropy_coef=0.005, use_clipped_value_loss=False)
    return cfg


def smoke_cfg() -> TrainCfg:
    """A couple of iterations of each phase with a handful of envs: for tests (seconds after Warp's kernel cache)."""
    cfg = TrainCfg(preset="smoke", num_envs=4, terrain="flat", torch_threads=1)
    cfg.schedule = ScheduleCfg(
        num_steps_per_env=8, expert_iterations=2, warm_start_iterations=1, diversity_iterations=2, save_interval=2
    )
    cfg.dominic = DominicCfg(num_skills=2, initial_state_buffer=64)
    cfg.network = NetworkCfg(hidden=(32, 32))
    cfg.ppo = PPOCfg(num_epochs=2, num_minibatches=2)
    return cfg


PRESETS = {"paper": paper_cfg, "cpu": cpu_cfg, "smoke": smoke_cfg}


def cfg_to_dict(cfg: TrainCfg) -> dict:
    """A plain dict (YAML / checkpoint friendly: tuples become lists)."""

    def conv(x):
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [conv(v) for v in x]
        return x

    return conv(dataclasses.asdict(cfg))


def cfg_from_dict(data: dict) -> TrainCfg:
    """Inverse of ``cfg_to_dict``; unknown keys are an error (a config from another version)."""

    def build(cls, values: dict):
        fields = {f.name: f for f in dataclasses.fields(cls)}
        kwargs = {}
        for key, value in values.items():
            if key not in fields:
                raise ValueError(f"config: unknown field {cls.__name__}.{key}")
            sub = _SUBCFGS.get((cls, key))
            if sub is not None:
                kwargs[key] = build(sub, value)
            elif isinstance(value, list):
                kwargs[key] = tuple(value)
            else:
                kwargs[key] = value
        return cls(**kwargs)

    return build(TrainCfg, data)


_SUBCFGS = {
    (TrainCfg, "dominic"): DominicCfg,
    (TrainCfg, "ppo"): PPOCfg,
    (TrainCfg, "network"): NetworkCfg,
    (TrainCfg, "schedule"): ScheduleCfg,
}
