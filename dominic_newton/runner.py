"""The training loop (rsl_rl style): the iteration that a run (``Runner``) and a population of runs
(``dominic_newton.population``) repeat, a run's records: its directory, its place in the schedule and its
checkpoints (``Run``), and the outer loop both walk (``Trainer.learn``: the phases, the expert's end, the checkpoint
cadence and the stop's save).

One iteration (``train_iteration``): ``num_steps_per_env`` env steps in every world (``collect_rollout``: ``act`` /
``env.step`` / ``process_env_step``), then ``compute_returns`` and ``update``. Statistics stay on the device and are
read once per iteration (``dominic_newton.metrics``, which documents the metrics.jsonl record).

Run directory (default ``runs/<UTC date-time>``, then linked as ``runs/latest``):
  - ``config.yaml``: the resolved ``TrainCfg`` (its run directory and device included).
  - ``metrics.jsonl``: one JSON object per iteration (``dominic_newton.metrics``).
  - ``checkpoints/``: ``model_<iteration>.pt`` every ``save_interval`` iterations (the newest ``keep_checkpoints``
    of them are kept) and at each phase end (all kept),
    ``latest.pt`` always the newest (full form: learner and simulation), ``compact.pt`` the newest in compact form
    (no simulation: a few MB, resumable on any machine), ``expert.pt`` the expert in compact form and
    ``best_feasible.pt`` the run's output, its best feasible iterate of the diversity phase (compact form;
    ``metrics.FeasibleIterate``), written whenever it improves. Each is written
    to a temporary file and renamed (atomic); ``dominic_newton.checkpoint`` describes both forms. A checkpoint's
    ``iteration`` is the number of completed iterations, i.e. the next one to run.

Data parallel (``ranks``, under ``torchrun``; ``dominic_newton.distributed``): every rank runs this loop on its share
of the worlds with the same learner; the metrics are the run's (reduced over the ranks) and rank 0 alone writes the
run directory and shows the progress. Checkpoints are collectives (every rank calls ``save``): the full form holds
each rank's simulation, rollout in flight and initial-state buffer (``ranks``, one entry per rank: it resumes with
the same number of ranks), the compact form the curriculum rows of all the run's worlds in the run's order (it
resumes with any number of ranks, or in one process).
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import random
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import yaml

from .algo.ppo import DominicPPO, Phase
from .checkpoint import (
    BEST_FEASIBLE,
    CHECKPOINT_VERSION,
    Checkpoint,
    atomic_save,
    atomic_write,
    get_rng_state,
    remove_stale_tmp,
    set_rng_state,
)
from .config import resolve_device
from .metrics import (
    EpisodeStats,
    FeasibleIterate,
    IterationTimes,
    MetricsLog,
    ProgressDisplay,
    RecordLayout,
    iteration_values,
    metrics_record,
)
from .preemption import check_stop, interrupts_deferred, stop_reason
from .train_cfg import ScheduleCfg, TrainCfg, cfg_to_dict

if TYPE_CHECKING:
    from .distributed import Ranks

__all__ = ["Rollout", "Run", "Runner", "Trainer", "collect_rollout", "make_env", "train_iteration"]

OnIteration = Callable[["Runner", int, dict], None]


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def make_env(cfg: TrainCfg, device: str, ranks: Ranks | None = None):
    """Build the LocalNavEnv of a training config, ``cfg.env`` (imported here: the learner never needs Newton); with
    ``ranks``, this rank's share of its worlds (``cfg.env.num_envs / ranks.size`` of them)."""
    from .env import LocalNavEnv

    if ranks is None:
        return LocalNavEnv(cfg.env, device=device)
    share = dataclasses.replace(cfg.env, num_envs=cfg.env.num_envs // ranks.size)
    return LocalNavEnv(share, device=device, shard=(ranks.rank, ranks.size))


# -- one iteration --------------------------------------------------------------------------------------------------
def enter_phase(alg: DominicPPO, phase: Phase, *, reinit: bool) -> None:
    """Put the learner in ``phase``; past the expert, v* from the expert's moving averages and, with ``reinit``
    (``ScheduleCfg.reinit_after_expert``), freshly initialised networks, each once."""
    if phase != "expert":
        if not alg.v_star_set:
            alg.finish_expert()
        if reinit and not alg.reinit_done:
            alg.reinitialize_networks()
    alg.phase = phase


def by_member(x: torch.Tensor, members: tuple[int, ...]) -> torch.Tensor:
    """A tensor over the env's worlds as the learner takes it: a population's [P N, ...] as [P, N, ...] (``members``
    is ``DominicPPO.members``); a single run's as it is."""
    return x.view(*members, -1, *x.shape[1:]) if members else x


def _info_by_member(info: dict, members: tuple[int, ...]) -> dict:
    """``env.step``'s info as the learner takes it: every per-world tensor (in dicts too) ``by_member``."""
    if not members:
        return info
    out = {}
    for key, value in info.items():
        if isinstance(value, dict):
            out[key] = _info_by_member(value, members)
        elif isinstance(value, torch.Tensor) and value.ndim >= 1:
            out[key] = by_member(value, members)
        else:
            out[key] = value
    return out


class Rollout:
    """The rollout in flight: the observation the learner acts on next and the running undiscounted return of each
    world's episode ([N, m], a population's [P, N, m]), advanced in place by ``collect_rollout``."""

    def __init__(self, obs: torch.Tensor, ep_return: torch.Tensor):
        self.obs = obs
        self.ep_return = ep_return

    @classmethod
    def start(cls, env, alg: DominicPPO, saved: dict | None = None) -> Rollout:
        """A reset env, fresh skills and zero returns; or, from a full checkpoint's ``saved`` state, the simulation
        (``saved["env"]``) and the rollout (``saved["rollout"]``, ``state``) where it stood."""
        if saved is None:
            obs = env.reset()
            alg.reset_skills()
            ep_return = torch.zeros((*alg.members, alg.num_envs, alg.num_groups), device=alg.device)
            return cls(by_member(obs, alg.members), ep_return)
        obs = env.load_state_dict(saved["env"])
        rollout = saved["rollout"]
        alg.skills.copy_(rollout["skills"])
        alg.initial.copy_(rollout["initial"])
        return cls(by_member(obs, alg.members), rollout["ep_return"].to(alg.device).clone())

    def state(self, alg: DominicPPO) -> dict:
        """The rollout as a full checkpoint keeps it: each world's skill, initial-state flag and running return."""
        return dict(skills=alg.skills.clone(), initial=alg.initial.clone(), ep_return=self.ep_return.clone())


def guard_step(obs: torch.Tensor, rewards: torch.Tensor, dones: torch.Tensor, info: dict):
    """Last line of defence after ``env.step``: a non-finite value the env did not catch never reaches a learner (the
    normaliser would keep it for the rest of the run). Such worlds are zeroed, their transition cut (done) and
    flagged in ``leak [N]``. Returns ``(obs, rewards, dones, leak, info)``, ``info["features"]`` cleaned in place."""
    leak = ~(
        torch.isfinite(obs).all(dim=1)
        & torch.isfinite(rewards).all(dim=1)
        & torch.isfinite(info["features"]).all(dim=1)
    )
    clean = lambda x: torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)  # noqa: E731
    info["features"] = clean(info["features"])
    return clean(obs), clean(rewards), dones | leak, leak, info


def collect_rollout(env, alg: DominicPPO, rollout: Rollout, episodes: EpisodeStats, num_steps: int) -> None:
    """``num_steps`` env steps in every world: the learner acts (a population's members each on their own worlds),
    the env steps (``guard_step``), the learner stores the transition and ``episodes`` counts it; ``rollout``
    advances in place."""
    members = alg.members
    for _ in range(num_steps):
        actions = alg.act(rollout.obs).reshape(env.num_envs, -1)
        obs, rewards, dones, leak, info = guard_step(*env.step(actions))
        rollout.obs, rewards, dones, leak = (by_member(x, members) for x in (obs, rewards, dones, leak))
        info = _info_by_member(info, members)
        alg.process_env_step(rewards, dones, info)
        episodes.add(rollout.ep_return, rewards, dones, leak, info)


def train_iteration(
    env,
    alg: DominicPPO,
    rollout: Rollout,
    phase: Phase,
    schedule: ScheduleCfg,
    *,
    run_start: float,
    ranks: Ranks | None = None,
) -> tuple[list[dict], IterationTimes]:
    """One iteration in ``phase`` of the learner's run, or of every member of a population in lockstep: the rollout
    (``collect_rollout``), the returns and the update, then the iteration's one host read (``iteration_values``; data
    parallel, the run's over the ``ranks``). Returns each member's values (one entry for a single run) and the
    iteration's times (``run_start``: when this process's loop started)."""
    enter_phase(alg, phase, reinit=schedule.reinit_after_expert)
    start = time.perf_counter()
    episodes = EpisodeStats(
        alg.num_groups,
        len(env.reward_term_names),
        reach_radius=env.cfg.reach_radius,
        device=alg.device,
        members=alg.members,
    )
    collect_rollout(env, alg, rollout, episodes, schedule.num_steps_per_env)
    collected = time.perf_counter()
    alg.compute_returns(rollout.obs)
    stats = alg.update()
    values = iteration_values(env, alg, stats, episodes, ranks)
    return values, IterationTimes(run_start, start, collected, time.perf_counter())


# -- a run's records --------------------------------------------------------------------------------------------------
CURRICULUM_STATE = {
    "curriculum_rows": "terrain_row",
    "curriculum_cols": "terrain_col",
    "curriculum_finished": "terrain_finished",
}
"""What a compact checkpoint keeps of the simulation: each world's curriculum row, column and finished flag (checkpoint
key -> the env's tensor [N]), in the run's world order. An entry a checkpoint does not hold leaves that tensor as the
fresh simulation set it."""


LATEST_RUN = Path("runs") / "latest"
"""The link to the newest run of the default directory, ``runs/<UTC date-time>``: what the README's follow-up
commands name."""


def link_latest(run_dir: Path) -> None:
    """Point ``LATEST_RUN`` at ``run_dir`` (a sibling of it), replacing the link atomically; a file or directory of
    that name is left alone, with a note."""
    link = run_dir.parent / LATEST_RUN.name
    if link.exists() and not link.is_symlink():
        print(f"{link} is not a link: left as it is (this run is {run_dir})", file=sys.stderr)
        return
    tmp = link.with_name(f".{link.name}.{run_dir.name}.tmp")
    tmp.unlink(missing_ok=True)
    tmp.symlink_to(run_dir.name, target_is_directory=True)
    tmp.replace(link)


class Run:
    """One training run's records: its directory (``config.yaml``, ``metrics.jsonl``, ``checkpoints/``), where it
    stands in its schedule (the iteration, where the expert phase ended) and its compact checkpoints.

    The run trains ``alg`` (member ``member`` of a stacked learner, or a single run's learner) on its worlds of
    ``env``: member k's ``[k N, (k + 1) N)`` with N = ``cfg.env.num_envs``, or all of them (data parallel: the
    rank's share of the run's worlds). A ``Runner`` is a run that drives its own loop; each member of a population
    is one (``dominic_newton.population``). Only the main process (rank 0) writes the directory.
    """

    def __init__(
        self, cfg: TrainCfg, *, env: Any, alg: DominicPPO, member: int | None = None, ranks: Ranks | None = None
    ):
        self.env, self.alg, self.member, self.ranks = env, alg, member, ranks
        self.is_main = ranks is None or ranks.is_main  # the process that writes the run directory
        self.num_envs = env.num_envs if member is None else cfg.env.num_envs  # the run's worlds in this process
        self.worlds = slice(None) if member is None else slice(member * self.num_envs, (member + 1) * self.num_envs)
        self.run_envs = self.num_envs * (1 if ranks is None else ranks.size)  # the run's worlds, every rank's
        self.group_names = tuple(env.reward_group_names)
        self.layout = RecordLayout(
            group_names=self.group_names,
            term_names=tuple(env.reward_term_names),
            num_skills=alg.num_skills,
            feature_dim=alg.feature_dim,
            alpha=tuple(cfg.dominic.alpha),
            steps_per_env=cfg.schedule.num_steps_per_env,
            worlds=self.run_envs,
        )
        stamp = _dt.datetime.now(_dt.timezone.utc).strftime("%Y%m%d-%H%M%S")
        stamped = not cfg.run_dir
        self.run_dir = Path("runs") / stamp if stamped else Path(cfg.run_dir)
        # The tree as this run resolved it (config.yaml and every checkpoint): its directory and device. Data
        # parallel, 'cuda' or 'cpu': each rank takes cuda:LOCAL_RANK.
        device = alg.device.type if ranks is not None else str(alg.device)
        self.cfg = cfg = dataclasses.replace(cfg, run_dir=str(self.run_dir), device=device)
        self.checkpoint_dir = self.run_dir / "checkpoints"
        self.metrics_log = MetricsLog(self.run_dir / "metrics.jsonl")
        if self.is_main:
            self.checkpoint_dir.mkdir(parents=True, exist_ok=True)
            remove_stale_tmp(self.checkpoint_dir)
            if stamped:
                link_latest(self.run_dir)
            atomic_write(self.run_dir / "config.yaml", yaml.safe_dump(cfg_to_dict(cfg), sort_keys=False).encode())
            self.metrics_log.repair()
        self.iteration = 0
        self.last_metrics: dict | None = None
        # The iteration the expert phase ended at (None while it runs; ScheduleCfg.expert_stop) and, for the plateau
        # rule, the last two windows' (success rate, finished share) of the expert's iterations.
        self.expert_end: int | None = None
        self.expert_history: list[tuple[float, float]] = []
        # The run's output: its best feasible iterate so far (``checkpoints/best_feasible.pt``)
        self.feasible = FeasibleIterate(cfg.schedule.feasible_window)

    # -- schedule ------------------------------------------------------------------------------------------------
    @property
    def total_iterations(self) -> int:
        """The run's iterations: the expert's (its most until it has ended), the warm start's and the diversity's."""
        return self.phase_end("diversity")

    def phase_at(self, iteration: int) -> Phase:
        """The phase of iteration ``iteration`` (0-based): expert, then warm start, then diversity."""
        if iteration < self.phase_end("expert"):
            return "expert"
        if iteration < self.phase_end("warm_start"):
            return "warm_start"
        return "diversity"

    def phase_end(self, phase: Phase) -> int:
        """Number of completed iterations at the end of ``phase`` (the expert's most while it runs)."""
        s = self.cfg.schedule
        expert = s.expert_iterations if self.expert_end is None else self.expert_end
        ends = dict(
            expert=expert,
            warm_start=expert + s.warm_start_iterations,
            diversity=expert + s.warm_start_iterations + s.diversity_iterations,
        )
        return ends[phase]

    def expert_done(self, metrics: dict) -> bool:
        """Whether the expert phase ends with the iteration of ``metrics`` (its metrics.jsonl record), by
        ``ScheduleCfg.expert_stop``: at ``expert_iterations``, or once the success rate and the finished share have
        plateaued (the mean over the last ``expert_plateau_window`` iterations gained less than
        ``expert_plateau_gain`` over the window before it). Asked once per expert iteration, after ``record``: it
        keeps the window. A population's expert ends once every member's holds (``Trainer.learn``). Host values
        only: the record was read once already."""
        s = self.cfg.schedule
        done = self.iteration >= s.expert_iterations
        if s.expert_stop == "fixed":
            return done
        w = s.expert_plateau_window
        self.expert_history = [*self.expert_history, (metrics["success_rate"] or 0.0, metrics["terrain_finished"])]
        self.expert_history = self.expert_history[-2 * w :]
        windows = self.expert_plateau_windows()
        if done or self.iteration < s.expert_min_iterations or windows is None:
            return done
        before, last = windows
        return bool(np.all(last - before < s.expert_plateau_gain))

    def expert_plateau_windows(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The plateau rule's two windows: the mean (success rate, finished share) over the ``expert_plateau_window``
        iterations before the last window and over the last one; None until both are full."""
        w = self.cfg.schedule.expert_plateau_window
        if len(self.expert_history) < 2 * w:
            return None
        return np.mean(self.expert_history[:w], axis=0), np.mean(self.expert_history[w:], axis=0)

    def record(self, metrics: dict) -> None:
        """Append an iteration's metrics.jsonl record (the main process) and keep it as ``last_metrics``; where the
        record's iterate is the run's new best feasible one (``metrics.FeasibleIterate``), write it as
        ``checkpoints/best_feasible.pt`` (data parallel: every rank holds the same record, so all take part in the
        save's collective). Called once the run's ``iteration`` counts the record's iteration."""
        if self.is_main:
            self.metrics_log.append(metrics)
        self.last_metrics = metrics
        if self.feasible.update(metrics, tuple(self.cfg.dominic.alpha)):
            self.save_compact(BEST_FEASIBLE)

    # -- checkpoints ------------------------------------------------------------------------------------------------
    def _state(self, *, initial_states: bool) -> dict:
        """What both checkpoint forms hold: the learner (with its initial-state buffer or not), the run's place in
        the schedule, its configuration and the RNG states."""
        return dict(
            version=CHECKPOINT_VERSION,
            iteration=self.iteration,
            phase=self.phase_at(self.iteration) if self.iteration < self.total_iterations else "done",
            cfg=cfg_to_dict(self.cfg),
            alg=self.alg.state_dict(member=self.member, initial_states=initial_states),
            rng=get_rng_state(),
            group_names=list(self.group_names),
            expert_end=self.expert_end,
            expert_history=[list(h) for h in self.expert_history],
            feasible=self.feasible.state(),
        )

    def compact_state(self) -> dict:
        """The compact checkpoint: the learner without its initial-state buffer, and each of the run's worlds'
        curriculum state (``CURRICULUM_STATE``; see ``dominic_newton.checkpoint``). Data parallel: a collective, the
        rows of every rank's worlds."""
        state = self._state(initial_states=False)
        for key, name in CURRICULUM_STATE.items():
            x = getattr(self.env, name)[self.worlds]
            x = x if self.ranks is None else self.ranks.all_gather(x.to(torch.int32)).to(x.dtype)
            state[key] = x.detach().cpu().clone()
        return state

    def save_compact(self, name: str) -> Path:
        """Write ``checkpoints/<name>`` in compact form (atomically; data parallel: every rank calls it, rank 0
        writes)."""
        path = self.checkpoint_dir / name
        state = self.compact_state()
        if self.is_main:
            atomic_save(state, path)
        return path

    def load(self, ckpt: Checkpoint) -> dict:
        """Resume from ``ckpt``: networks, masks, optimisers, mu, vbar, psi, v*, normaliser, RNG states, iteration,
        phase and where the expert phase ended; the metrics records from its iteration on are dropped. A compact
        checkpoint also gives each world's curriculum state (the simulation starts afresh on it); a full one's
        simulation is the ``Runner``'s to take: returns the checkpoint's state as loaded (this rank's share, on the
        learner's device).

        ValueError (one line, naming the file) for a checkpoint of another run shape (observation size, skills,
        features, networks, num_envs, data-parallel ranks of a full checkpoint); nothing is changed then. Data
        parallel: every rank loads the same file and takes its share."""
        ckpt = ckpt.share(self.ranks)
        ckpt.check_sizes(self.alg, self.num_envs)
        state = ckpt.state_on(self.alg.device)
        curriculum = {name: state[key] for key, name in CURRICULUM_STATE.items() if key in state}
        rows = curriculum.get("terrain_row")
        if rows is not None and tuple(rows.shape) != (self.run_envs,):
            raise ValueError(
                f"{ckpt.path}: checkpoint does not match this run: --env.num-envs {rows.shape[0]}, this run "
                f"{self.run_envs} (the curriculum rows belong to that many worlds)"
            )
        if "env" not in state:  # compact: each world's curriculum row (and column and finished flag, where saved)
            self._take_curriculum(curriculum)
        self.alg.load_state_dict(state["alg"], member=self.member)
        self.iteration = ckpt.iteration
        self.expert_end, self.expert_history = ckpt.expert_end, [tuple(h) for h in state.get("expert_history", [])]
        self.feasible = FeasibleIterate(self.cfg.schedule.feasible_window, **state.get("feasible", {}))
        self._drop_future_best()
        set_rng_state(state["rng"])
        if self.iteration < self.total_iterations:
            self.alg.phase = self.phase_at(self.iteration)
        if self.is_main:
            self.metrics_log.truncate(self.iteration)
        return state

    def _drop_future_best(self) -> None:
        """A ``best_feasible.pt`` written past the iteration this run resumes at belongs to iterations the resumed run
        drops (a continuation that ended without saving, killed, say): it is removed, and the best restarts from
        the resumed iterations on, since the iterate that was best at the resumed iteration was overwritten."""
        path = self.checkpoint_dir / BEST_FEASIBLE
        saved = Checkpoint.open(path).iteration if self.is_main and path.is_file() else None
        stale = torch.tensor(float(saved is not None and saved > self.iteration), device=self.alg.device)
        if self.ranks is not None:  # the main process's finding, on every rank: they keep one rule
            self.ranks.sum_(stale)
        if not stale.item():
            return
        self.feasible = FeasibleIterate(self.cfg.schedule.feasible_window, streak=self.feasible.streak)
        if self.is_main:
            path.unlink()
            print(
                f"{path}: iteration {saved}, past this run's {self.iteration}: removed; the best feasible iterate "
                "restarts",
                file=sys.stderr,
            )

    def start_from(self, ckpt: Checkpoint) -> None:
        """Start from a saved learner: an expert (``expert.pt``, so that phase 1 is skipped) or any compact checkpoint
        (a warm start that a sweep's members share, say). It takes the learner (networks, optimisers, mu, vbar, psi,
        v*, normaliser; v* from its moving averages if its expert phase had not ended), its iteration and where its
        expert ended, and, where it trained on this run's terrain, each world's curriculum state (world w that of
        saved world w mod the saved count; on another terrain the curriculum starts afresh); the simulation starts
        afresh. The learner's sampling generator stays this run's own, so that its draws come from its seed: members
        of a sweep that differ in the seed alone differ in their action noise, minibatches and skills. An expert at
        its end may start a run of other features (``Checkpoint.for_features``). Any num_envs; ValueError as in
        ``load`` for other sizes."""
        ckpt = ckpt.for_features(self.cfg.env.features, self.alg, self.member)
        ckpt.check_sizes(self.alg, None)
        state = ckpt.state_on(self.alg.device)
        self.alg.load_state_dict(state["alg"], member=self.member, generator=False)
        if not self.alg.v_star_set:
            self.alg.finish_expert()
        self.iteration = ckpt.iteration
        self.expert_end = ckpt.expert_end or self.iteration
        if ckpt.cfg.env.terrain_cfg() == self.cfg.env.terrain_cfg():  # rows and columns of the same tiles
            self._take_curriculum({name: state[key] for key, name in CURRICULUM_STATE.items() if key in state})

    def _take_curriculum(self, curriculum: dict[str, torch.Tensor]) -> None:
        """Each world's curriculum state from a checkpoint's, ``{env tensor name: [saved worlds]}`` in the saved run's
        world order: the run's world w takes saved world w mod the saved count's (the same world where the counts
        agree; this rank's share of the run's worlds, data parallel)."""
        worlds = torch.arange(self.run_envs)
        if self.ranks is not None:
            worlds = worlds[self.ranks.shard(self.num_envs)]
        for name, x in curriculum.items():
            dst = getattr(self.env, name)[self.worlds]
            dst.copy_(x[worlds % x.shape[0]].to(dst.device))


# -- the loop ---------------------------------------------------------------------------------------------------------
class Trainer:
    """The outer loop of a single run (``Runner``) and of a population (``dominic_newton.population``): a population
    is a run with a member axis. A trainer holds ``env``, the learner ``alg`` (a population's members along its
    leading axis), the rollout in flight and the ``runs`` it trains, one per member of ``alg`` (a single run: itself),
    and ``learn`` walks them through their one schedule in lockstep. Each kind says what its ``runs`` are, how it
    saves (``save``; ``_save_on_stop`` says what a stop saved) and what progress it shows."""

    env: Any
    alg: DominicPPO
    ranks: Ranks | None = None
    rollout: Rollout | None = None
    env_steps_per_s: float | None = None
    """Env steps per second of all the trainer's worlds in its last iteration (rollout and update)."""

    @property
    def runs(self) -> list[Run]:
        raise NotImplementedError

    def save(self) -> Any:
        raise NotImplementedError

    def _save_on_stop(self) -> str:
        raise NotImplementedError

    def _progress_start(self) -> None:
        pass

    def _progress_stop(self) -> None:
        pass

    def _after_iteration(self, it: int, phase: Phase, records: list[dict], *, show: bool) -> None:
        """After iteration ``it``'s records and checkpoints: progress (``show``: at the log interval and the stop)
        and the caller's ``on_iteration``."""

    def learn(self, *, until: int | None = None) -> None:
        """Run the remaining iterations of the schedule, up to ``until`` completed ones if given, each appending
        every run's record to its metrics.jsonl (``dominic_newton.metrics``). One iteration: ``train_iteration``
        (one rollout of all worlds, one update of the learner), then its bookkeeping, whole or not at all
        (``preemption.interrupts_deferred``): every run's counter and record; the expert's end, once every run's
        ``Run.expert_done`` holds at the same iteration (v* from the moving averages, each run's ``expert.pt``); and
        ``save`` every ``save_interval`` iterations, at each phase end and at ``until``.

        Ctrl-C saves (``_save_on_stop``) and re-raises KeyboardInterrupt; so does SIGTERM / SIGUSR1 under
        ``preemption.stop_on_signals``, between two iterations (``StopRequested``). Such a checkpoint holds the
        completed iterations and the simulation as it stood; the interrupted iteration's samples are dropped. Data
        parallel, a stop saves nothing (the ranks stop at different points, where no collective can run): the last
        periodic checkpoint is the one to resume from."""
        runs = self.runs
        first, schedule = runs[0], runs[0].cfg.schedule

        def stop() -> int:  # the expert's plateau moves the schedule's end
            return first.total_iterations if until is None else min(until, first.total_iterations)

        if self.rollout is None:
            self.rollout = Rollout.start(self.env, self.alg)
        run_start = time.perf_counter()
        self._progress_start()
        try:
            while first.iteration < stop():
                check_stop()  # SIGTERM / SIGUSR1 under preemption.stop_on_signals: stop between iterations
                it = first.iteration
                phase = first.phase_at(it)
                values, times = train_iteration(
                    self.env, self.alg, self.rollout, phase, schedule, run_start=run_start, ranks=self.ranks
                )
                steps = schedule.num_steps_per_env * self.env.num_envs
                self.env_steps_per_s = steps / max(time.perf_counter() - times.start, 1e-9)
                with interrupts_deferred():  # every run's counter, record, expert end and checkpoints, or none
                    records = [
                        metrics_record(r.layout, it, phase, v, v_star_set=self.alg.v_star_set, times=times)
                        for r, v in zip(runs, values, strict=True)
                    ]
                    for r, record in zip(runs, records, strict=True):
                        r.iteration = it + 1
                        r.record(record)
                    # every run's rule is asked (a list, not a short circuit): each keeps its own window of records
                    if phase == "expert" and all([r.expert_done(m) for r, m in zip(runs, records, strict=True)]):
                        self.alg.finish_expert()  # v*_j from the expert's moving averages
                        for r in runs:
                            r.expert_end = r.iteration
                            r.save_compact("expert.pt")
                    done = first.iteration
                    if done % schedule.save_interval == 0 or done in (first.phase_end(phase), stop()):
                        self.save()
                self._after_iteration(it, phase, records, show=it % first.cfg.log_interval == 0 or done == stop())
        except KeyboardInterrupt as e:
            self._progress_stop()
            if self.ranks is None:  # data parallel: the ranks stop at different points, where no collective can run
                print(f"{stop_reason(e)}: saved {self._save_on_stop()} (iteration {first.iteration})", file=sys.stderr)
            raise
        finally:
            self._progress_stop()


class Runner(Run, Trainer):
    """Trains DOMiNiC through its three phases on one environment: a ``Run`` that is its own ``Trainer``
    (``learn``); ``save`` writes the full and the compact form, and a stop saves them, unless data parallel.

    Args:
        cfg: the resolved training configuration (``cfg.validate()`` is called).
        env: an already built environment with the LocalNavEnv interface; built from ``cfg`` if None.
        device: overrides ``cfg.device``; default cuda:0 when available, else cpu.
        on_iteration: optional callback ``on_iteration(runner, iteration, metrics)`` after each iteration (the viewer's
            hook); ``iteration`` is the index of the iteration just finished, ``metrics`` its metrics.jsonl record.
        display: show the rich progress display.
        ranks: train data parallel as this rank (see the module docstring; ``Ranks.start``): the env is built as the
            rank's share of ``cfg.env``'s worlds on ``ranks.device``; ``cfg.env.num_envs`` stays the run's.
    """

    def __init__(
        self,
        cfg: TrainCfg,
        *,
        env: Any = None,
        device: str | None = None,
        on_iteration: OnIteration | None = None,
        display: bool = True,
        ranks: Ranks | None = None,
    ):
        cfg.validate()
        device = str(ranks.device) if ranks is not None else resolve_device(device or cfg.device)
        self.device = torch.device(device)
        if cfg.torch_threads is not None:
            torch.set_num_threads(cfg.torch_threads)
        seed_everything(cfg.seed)
        env = env if env is not None else make_env(cfg, device, ranks)
        alg = DominicPPO.for_env(
            env,
            dominic=cfg.dominic,
            ppo=cfg.ppo,
            network=cfg.network,
            num_steps=cfg.schedule.num_steps_per_env,
            seed=cfg.seed,
            device=self.device,
            ranks=ranks,
        )
        super().__init__(cfg, env=env, alg=alg, ranks=ranks)
        self.on_iteration = on_iteration
        self.display = ProgressDisplay(self) if display and self.is_main else None
        self.rollout: Rollout | None = None  # None until the simulation starts (learn) or a full checkpoint's loads

    # -- checkpoints ------------------------------------------------------------------------------------------------
    def full_state(self) -> dict:
        """The full checkpoint: the learner, and the simulation with the rollout in flight once it has started (see
        ``dominic_newton.checkpoint``). Data parallel: a collective; each rank's simulation, rollout and
        initial-state buffer are in ``ranks`` (a list in rank order, on rank 0 only)."""
        ranks = self.ranks
        state = self._state(initial_states=ranks is None)
        if self.rollout is not None:
            # The simulation and the rollout in flight, so that a resumed run continues where this one stood.
            flight = dict(env=self.env.state_dict(), rollout=self.rollout.state(self.alg))
            if ranks is None:
                state.update(flight)
            else:
                flight["initial_states"] = self.alg.initial_states.state_dict()
                state["ranks"] = ranks.gather_objects(flight)
        return state

    def save(self, name: str | None = None) -> Path:
        """Write ``checkpoints/<name>`` (default ``model_<iteration>.pt``) and ``latest.pt`` in full form and
        ``compact.pt`` in compact form, each atomically; returns the path of ``<name>``. Data parallel: every rank
        calls it, rank 0 writes."""
        path = self.checkpoint_dir / (name or f"model_{self.iteration:06d}.pt")
        state = self.full_state()
        if self.is_main:
            atomic_save(state, path, self.checkpoint_dir / "latest.pt")
            self.prune_checkpoints(keep=path)
        self.save_compact("compact.pt")
        return path

    def prune_checkpoints(self, *, keep: Path) -> None:
        """Delete the periodic ``model_<iteration>.pt`` but the newest ``schedule.keep_checkpoints`` of them; the phase
        ends' and ``keep`` (the one just written) stay."""
        ends = {self.phase_end(phase) for phase in ("expert", "warm_start", "diversity")}
        periodic = []
        for p in self.checkpoint_dir.glob("model_*.pt"):
            digits = p.stem.removeprefix("model_")
            if digits.isdigit() and int(digits) not in ends:
                periodic.append((int(digits), p))
        periodic.sort()
        stale = periodic[: max(len(periodic) - self.cfg.schedule.keep_checkpoints, 0)]
        for _, p in stale:
            if p != keep:
                p.unlink(missing_ok=True)

    def load(self, ckpt: Checkpoint) -> dict:
        """Resume from ``ckpt`` (``Run.load``), and from a full checkpoint the simulation state and the rollout in
        flight: a run resumed from one written at an iteration's end repeats the uninterrupted run's iterations
        exactly on the CPU. From a compact checkpoint the simulation starts afresh on the saved curriculum state."""
        state = super().load(ckpt)
        self.rollout = Rollout.start(self.env, self.alg, state) if "env" in state else None
        return state

    # -- the loop's parts ---------------------------------------------------------------------------------------------
    @property
    def runs(self) -> list[Run]:
        return [self]

    def _save_on_stop(self) -> str:
        return str(self.save())

    def _progress_start(self) -> None:
        if self.display is not None:
            self.display.start(self.total_iterations, self.iteration)

    def _progress_stop(self) -> None:
        if self.display is not None:
            self.display.stop()

    def _after_iteration(self, it: int, phase: Phase, records: list[dict], *, show: bool) -> None:
        if self.display is not None and show:
            self.display.update(records[0])
        if self.on_iteration is not None:
            self.on_iteration(self, it, records[0])
