"""A run's metrics: one iteration's statistics on the device, their one read to the host, the metrics.jsonl record
made of them, the file that keeps the records and the progress display.

Each iteration appends one record to the run directory's ``metrics.jsonl`` (``metrics_record``; per-group values are
dicts keyed by ``env.reward_group_names``; ``None`` where undefined, e.g. no episode ended or no v* yet):
``iteration`` (0-based), ``phase``, ``env_steps``, ``env_steps_per_s`` (whole iteration), ``collection_s``,
``learn_s``, ``elapsed_s``, ``episodes`` (ended this iteration), ``mean_return`` (undiscounted, per ended episode),
``mean_reward`` (per env step), ``reward_terms`` (mean of each reward term per env step, keyed by
``env.reward_term_names``), ``terrain_level`` (mean curriculum row of the worlds), ``terrain_finished`` (share of the
worlds the curriculum has finished with), ``success_rate`` (final distance below the env's reach radius) and
``final_distance`` [m] of ended episodes, ``nonfinite_resets`` (worlds reset after a physics blow-up this iteration,
``info["nonfinite"]``; such a reset ends no episode in these statistics), ``nonfinite_inputs`` (worlds whose
observation, rewards or features were still non-finite after ``env.step``: zeroed before the learner and treated as
a termination; 0 unless the env misses a blow-up), ``contact_overflows`` (world-steps that dropped a contact or a
constraint row, ``info["contact_overflow"]``: 0 unless ``--env.sim.contacts-per-world`` or
``--env.sim.constraints-per-world`` is too small), ``solver_limits`` (world-steps whose solver or line search stopped
at its iteration limit, ``info["solver_limit"]``), ``constraint`` = mean over skills of vbar / (alpha v*) (>= 1:
met; ``None`` for a group whose alpha v* <= 0), ``constraint_min`` (worst skill), ``sigma_mu`` (mean over skills),
``vbar``, ``sigma_mu_per_skill`` and ``vbar_per_skill`` ({group: [n]}), ``v_star``, ``diversity`` (mean
nearest-other distance of psi), ``intrinsic_reward`` (mean r_i per step), ``psi`` [n][d], ``action_std`` and
``losses`` (surrogate, entropy, value_<group>, value_intrinsic, sf, lagrange; means over the minibatches).

A resumed run drops the records from the checkpoint's iteration on and appends from there (``MetricsLog``). Data
parallel: the records are the run's (every rank's episodes, the ranks' mean losses), written by rank 0. A population's
members each have their own records, read from the stacked learner in the same single host read.
"""

from __future__ import annotations

import gzip
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, NamedTuple

import torch

from .algo.dominic import constraint_ratio
from .checkpoint import atomic_write

if TYPE_CHECKING:
    from .distributed import Ranks

__all__ = [
    "EpisodeStats",
    "FeasibleIterate",
    "IterationTimes",
    "MetricsLog",
    "ProgressDisplay",
    "RecordLayout",
    "best_feasible_iterate",
    "constraint_summary",
    "iteration_values",
    "mean_present",
    "metrics_record",
    "phase_end_line",
    "progress_line",
    "run_summary",
]


class EpisodeStats:
    """One iteration's statistics, accumulated on the device and read once (``iteration_values``) at its end.

    Returns of the episodes that ended (termination or time-out), their final distance to the target and success
    (final distance < ``reach_radius``), the mean reward per env step of each group and of each reward term, and the
    counts of worlds reset after a physics blow-up (``info["nonfinite"]``: such a reset ends no episode here), of
    non-finite values the env let through (``leak``) and of world-steps that dropped contacts
    (``info["contact_overflow"]``) or stopped a solve at its iteration limit (``info["solver_limit"]``). With
    ``members`` (a population, ``DominicPPO.members``) every input has the leading member axis ([P, N, ...]) and every
    statistic is per member.
    """

    def __init__(
        self,
        num_groups: int,
        num_terms: int,
        *,
        reach_radius: float,
        device: torch.device,
        members: tuple[int, ...] = (),
    ):
        z = lambda *shape: torch.zeros((*members, *shape), device=device)  # noqa: E731
        self.reach_radius = reach_radius
        self.ep_sum, self.ep_count, self.final_dist, self.successes = z(num_groups), z(), z(), z()
        self.reward_sum, self.term_sum, self.nonfinite, self.leaked = z(num_groups), z(num_terms), z(), z()
        self.overflows, self.solver_limits = z(), z()

    def add(
        self, ep_return: torch.Tensor, rewards: torch.Tensor, dones: torch.Tensor, leak: torch.Tensor, info: dict
    ) -> None:
        """One env step: ``ep_return [..., N, m]`` (the running return of each world's episode) is advanced in place
        and cleared where the episode ended."""
        ep_return += rewards
        blown = leak
        if info.get("nonfinite") is not None:
            self.nonfinite += info["nonfinite"].sum(dim=-1)
            blown = info["nonfinite"] | leak
        self.leaked += leak.sum(dim=-1)
        if info.get("contact_overflow") is not None:
            self.overflows += info["contact_overflow"].sum(dim=-1)
            self.solver_limits += info["solver_limit"].sum(dim=-1)
        done_f = (dones & ~blown).float()
        self.ep_sum += (ep_return * done_f[..., None]).sum(dim=-2)
        self.ep_count += done_f.sum(dim=-1)
        dist = info["target_distance"]
        self.final_dist += (dist * done_f).sum(dim=-1)
        self.successes += ((dist < self.reach_radius).float() * done_f).sum(dim=-1)
        self.reward_sum += rewards.mean(dim=-2)
        terms = info.get("reward_terms")
        if terms:
            self.term_sum += torch.stack(list(terms.values()), dim=-1).mean(dim=-2)
        ep_return *= 1.0 - dones.float()[..., None]

    _FIELDS = (
        "ep_sum",
        "ep_count",
        "final_dist",
        "successes",
        "reward_sum",
        "term_sum",
        "nonfinite",
        "leaked",
        "overflows",
        "solver_limits",
    )

    def reduce(self, ranks: Ranks) -> None:
        """The run's statistics from every data-parallel rank's, in place: counts and sums over worlds add up, the
        means over worlds per step (same number of worlds on each rank) average."""
        ranks.sum_(*self.tensors().values())
        self.reward_sum /= ranks.size
        self.term_sum /= ranks.size

    def tensors(self) -> dict[str, torch.Tensor]:
        return {name: getattr(self, name) for name in self._FIELDS}


def iteration_values(
    env, alg, stats: dict[str, torch.Tensor], episodes: EpisodeStats, ranks: Ranks | None = None
) -> list[dict[str, list[float]]]:
    """The iteration's statistics on the host, in one read (the iteration's only host sync): the episodes', the
    curriculum's (mean row and finished share of the worlds), the learner's (psi, v*, vbar and sigma(mu) per skill)
    and ``stats`` (``DominicPPO.update``'s). One dict of flat value lists per member of ``alg`` (one for a single
    run); data parallel (``ranks``), the run's: every rank's episodes, the mean over all worlds."""
    members = alg.members
    terrain_level = env.terrain_row.view(*members, -1).float().mean(dim=-1)
    terrain_finished = env.terrain_finished.view(*members, -1).float().mean(dim=-1)
    if ranks is not None:
        episodes.reduce(ranks)
        ranks.mean_(terrain_level, terrain_finished)
    tensors = {
        **episodes.tensors(),
        "terrain_level": terrain_level,
        "terrain_finished": terrain_finished,
        "psi": alg.psi,
        "v_star": alg.v_star,
        "vbar_zs": alg.vbar,  # [m, n]
        "sigma_mu_zs": alg.sigma_mu(),  # [m, n]
        **stats,
    }
    count = math.prod(members)
    flat = [v.detach().float().reshape(count, -1) for v in tensors.values()]
    rows = torch.cat(flat, dim=1).tolist()  # the one host sync of the iteration
    out = []
    for row in rows:
        values, i = {}, 0
        for name, v in zip(tensors, flat, strict=True):
            values[name] = row[i : i + v.shape[1]]
            i += v.shape[1]
        out.append(values)
    return out


@dataclass(frozen=True)
class RecordLayout:
    """What names and sizes the values of a run's records."""

    group_names: tuple[str, ...]
    term_names: tuple[str, ...]
    num_skills: int
    feature_dim: int
    alpha: tuple[float, ...]
    steps_per_env: int
    """Env steps per world and iteration."""
    worlds: int
    """The run's worlds (every rank's)."""


class IterationTimes(NamedTuple):
    """``time.perf_counter()`` at the run's start (of this process's loop) and at the iteration's start, the end of
    its rollout and the end of its update and host read."""

    run_start: float
    start: float
    collected: float
    read: float


def metrics_record(
    layout: RecordLayout, iteration: int, phase: str, values: dict, *, v_star_set: bool, times: IterationTimes
) -> dict:
    """The metrics.jsonl record (see the module docstring) of iteration ``iteration`` from its host ``values``
    (``iteration_values``); ``v_star_set``: the learner has v* (the expert phase has ended)."""
    g, n, steps = layout.group_names, layout.num_skills, layout.steps_per_env
    count = values["ep_count"][0]

    def per_group(xs):
        return {name: _finite(x) for name, x in zip(g, xs, strict=True)}

    def per_skill(xs):  # [m * n] group-major -> {group: [n]}
        return {name: [_finite(x) for x in xs[j * n : (j + 1) * n]] for j, name in enumerate(g)}

    value_losses = values["value"]
    constraint, constraint_min = None, None  # before v* exists
    if v_star_set:
        constraint, constraint_min = constraint_summary(
            values["vbar_zs"], values["v_star"], alpha=layout.alpha, group_names=g
        )
    d = layout.feature_dim
    return {
        "iteration": iteration,
        "phase": phase,
        "env_steps": (iteration + 1) * steps * layout.worlds,
        "env_steps_per_s": steps * layout.worlds / max(times.read - times.start, 1e-9),
        "collection_s": times.collected - times.start,
        "learn_s": times.read - times.collected,
        "elapsed_s": times.read - times.run_start,
        "episodes": int(count),
        "mean_return": per_group([s / count for s in values["ep_sum"]]) if count > 0 else None,
        "mean_reward": per_group([s / steps for s in values["reward_sum"]]),
        "reward_terms": {name: values["term_sum"][k] / steps for k, name in enumerate(layout.term_names)},
        "terrain_level": values["terrain_level"][0],
        "terrain_finished": values["terrain_finished"][0],
        "success_rate": values["successes"][0] / count if count > 0 else None,
        "final_distance": values["final_dist"][0] / count if count > 0 else None,
        "nonfinite_resets": int(values["nonfinite"][0]),
        "nonfinite_inputs": int(values["leaked"][0]),
        "contact_overflows": int(values["overflows"][0]),
        "solver_limits": int(values["solver_limits"][0]),
        "constraint": constraint,
        "constraint_min": constraint_min,
        "sigma_mu": per_group(values["sigma_mu"]),
        "sigma_mu_per_skill": per_skill(values["sigma_mu_zs"]),
        "vbar_per_skill": per_skill(values["vbar_zs"]),
        "vbar": per_group(values["vbar"]),
        "v_star": per_group(values["v_star"]) if v_star_set else None,
        "diversity": values["diversity"][0] if phase != "expert" else None,
        "intrinsic_reward": values["intrinsic_reward"][0],
        "psi": [values["psi"][z * d : (z + 1) * d] for z in range(n)],
        "action_std": values["action_std"][0],
        "losses": {
            "surrogate": values["surrogate"][0],
            "entropy": values["entropy"][0],
            **{f"value_{name}": value_losses[j] for j, name in enumerate(g)},
            "value_intrinsic": value_losses[len(g)],
            "sf": values["sf"][0],
            "lagrange": values["lagrange"][0],
        },
    }


def constraint_summary(
    vbar: list[float], v_star: list[float], *, alpha: tuple[float, ...], group_names: tuple[str, ...]
) -> tuple[dict, dict]:
    """Constraint satisfaction per group, mean and worst over skills of ``constraint_ratio`` (>= 1: met), of the
    moving averages ``vbar`` ([m * n], group-major) against ``v_star`` [m]; None for a group whose ratio is
    undefined or not finite for some skill."""
    n = len(vbar) // len(group_names)
    mean, worst = {}, {}
    for j, name in enumerate(group_names):
        ratios = [constraint_ratio(v, v_star[j], alpha[j]) for v in vbar[j * n : (j + 1) * n]]
        ok = all(r is not None and math.isfinite(r) for r in ratios)
        mean[name] = sum(ratios) / n if ok else None
        worst[name] = min(ratios) if ok else None
    return mean, worst


def meets_every_bound(record: dict, alpha: tuple[float, ...]) -> bool:
    """Whether every skill of a record meets every group's bound, vbar^{j,z} >= alpha^j v*_j (a record without v*
    or with a missing vbar meets none)."""
    if not record.get("v_star") or not record.get("vbar_per_skill"):
        return False
    for j, (g, vbar) in enumerate(record["vbar_per_skill"].items()):
        if record["v_star"].get(g) is None:  # a non-finite v* (written as None)
            return False
        target = alpha[j] * record["v_star"][g]
        if any(v is None or not v >= target for v in vbar):
            return False
    return True


class FeasibleIterate:
    """The run's best feasible iterate, followed record by record (``update``): an iterate of the diversity phase is
    feasible when every skill met every group's bound (``meets_every_bound``) in each of the last ``window``
    iterations (``ScheduleCfg.feasible_window``), and the best is the feasible one of the largest diversity.

    ``state()`` / ``FeasibleIterate(window, **state)`` carry it through a checkpoint, so a resumed run goes on with
    the same streak and best; ``best_feasible_iterate`` runs the same rule over a run's records."""

    def __init__(
        self, window: int, *, streak: int = 0, best_iteration: int | None = None, best_diversity: float | None = None
    ):
        self.window = window
        self.streak = streak
        self.best_iteration = best_iteration
        self.best_diversity = best_diversity

    def update(self, record: dict, alpha: tuple[float, ...]) -> bool:
        """Take the next record; True when its iterate is feasible and more diverse than the best so far (it is the
        new best: the caller saves it)."""
        if record["phase"] != "diversity":
            self.streak = 0
            return False
        self.streak = self.streak + 1 if meets_every_bound(record, alpha) else 0
        diversity = record.get("diversity")
        if self.streak < self.window or diversity is None or not math.isfinite(diversity):
            return False
        if self.best_diversity is not None and not diversity > self.best_diversity:
            return False
        self.best_iteration, self.best_diversity = record["iteration"], diversity
        return True

    def state(self) -> dict:
        return dict(streak=self.streak, best_iteration=self.best_iteration, best_diversity=self.best_diversity)


def best_feasible_iterate(records: list[dict], alpha: tuple[float, ...], window: int) -> dict | None:
    """The best feasible iterate of a run's records (``FeasibleIterate``): ``iteration`` (0-based, the record's;
    its checkpoint holds ``iteration + 1`` completed iterations), ``diversity``, ``feasible`` (how many iterates
    were), ``largest_diversity`` (the diversity phase's largest, feasible or not); None where no iterate was
    feasible."""
    rule = FeasibleIterate(window)
    feasible = 0
    for r in records:
        rule.update(r, alpha)
        feasible += rule.streak >= window
    if rule.best_iteration is None:
        return None
    diversities = [r["diversity"] for r in records if r["phase"] == "diversity" and r["diversity"] is not None]
    largest = max(d for d in diversities if math.isfinite(d))
    return dict(
        iteration=rule.best_iteration, diversity=rule.best_diversity, feasible=feasible, largest_diversity=largest
    )


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def read_records(run_dir: str | Path) -> list[dict]:
    """A run directory's records: its ``metrics.jsonl``, or an archived run's ``metrics.jsonl.gz`` (as the committed
    runs of docs/runs keep them); none where it has neither."""
    run_dir = Path(run_dir)
    metrics, archived = run_dir / "metrics.jsonl", run_dir / "metrics.jsonl.gz"
    if metrics.is_file():
        text = metrics.read_text()
    elif archived.is_file():
        text = gzip.decompress(archived.read_bytes()).decode()
    else:
        return []
    return _parse_records(text)


def _parse_records(text: str) -> list[dict]:
    """The records of a metrics.jsonl text, one a line (blank lines skipped)."""
    return [json.loads(line) for line in text.splitlines() if line.strip()]


class MetricsLog:
    """A run's metrics.jsonl: one record a line, appended as each iteration ends."""

    def __init__(self, path: Path):
        self.path = path

    def append(self, record: dict) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps(record) + "\n")

    def repair(self) -> None:
        """Drop a partial last line (a run killed mid-write), so that appended records stay one per line."""
        if not self.path.is_file():
            return
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            keep = data.rfind(b"\n") + 1
            with open(self.path, "r+b") as f:
                f.truncate(keep)
            print(f"{self.path}: dropped a partial last record ({len(data) - keep} bytes)", file=sys.stderr)

    def records(self) -> list[dict]:
        """Every record written so far (none while the file does not exist)."""
        if not self.path.is_file():
            return []
        return _parse_records(self.path.read_text())

    def truncate(self, iteration: int) -> None:
        """Keep the records of the iterations before ``iteration``: a run resumed from a checkpoint of that iteration
        writes the later ones again (a compact checkpoint is saved every save_interval iterations, the records every
        iteration)."""
        if not self.path.is_file():
            return
        lines = self.path.read_text().splitlines(keepends=True)
        keep = [line for line in lines if line.strip() and json.loads(line)["iteration"] < iteration]
        if len(keep) != len(lines):
            atomic_write(self.path, "".join(keep).encode())
            print(
                f"{self.path}: dropped {len(lines) - len(keep)} records from iteration {iteration} on", file=sys.stderr
            )


def _labelled(d: dict | None, digits: int = 2) -> str:
    """``{group: value}`` as ``task 0.93 regularizer 1.01 style 1.30`` ("-" for a missing value or dict)."""
    if d is None:
        return "-"
    return " ".join(f"{k} {'-' if v is None else f'{v:.{digits}f}'}" for k, v in d.items())


def _clock(seconds: float) -> str:
    """Seconds as ``h:mm:ss``."""
    s = max(int(round(seconds)), 0)
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}"


def progress_line(m: dict, *, total: int, eta_s: float | None) -> str:
    """One plain progress line of a metrics.jsonl record ``m``: the phase, the iteration of ``total``, the time left,
    the training success and final distance of the episodes that ended, the labelled constraint ratios v / (alpha v*)
    and sigma(mu) (before v* exists: the returns per group, or the rewards per step while no episode ends), the
    diversity and the speed."""
    success = "-" if m["success_rate"] is None else f"{m['success_rate']:.2f}"
    dist = "-" if m["final_distance"] is None else f"{m['final_distance']:.2f} m"
    groups = (
        f"v/(a v*) {_labelled(m['constraint'])} | sigma(mu) {_labelled(m['sigma_mu'])}"
        if m["constraint"] is not None
        else f"return {_labelled(m['mean_return'])}"
        if m["mean_return"] is not None
        else f"reward/step {_labelled(m['mean_reward'], 3)}"
    )
    div = "-" if m["diversity"] is None else f"{m['diversity']:.3f}"
    eta = "-" if eta_s is None else _clock(eta_s)
    return (
        f"{m['phase']:<10} it {m['iteration'] + 1}/{total} eta {eta} | success {success} dist {dist} "
        f"({m['episodes']} episodes) | {groups} | diversity {div} | {m['env_steps_per_s']:.0f} steps/s"
        + (f" | blow-ups {m['nonfinite_resets']}" if m.get("nonfinite_resets") else "")
        + (f" | contacts dropped in {m['contact_overflows']} world-steps" if m.get("contact_overflows") else "")
    )


def phase_end_line(phase: str, last: dict, run, *, v_star: dict | None) -> str:
    """The line that marks the end of ``phase`` at the record ``last`` (its last iteration shown): the expert's rule
    (its plateau's windows or its fixed length) and v*; a later phase's success, diversity and constraint ratios."""
    it = last["iteration"] + 1
    if phase == "expert":
        s = run.cfg.schedule
        w, windows = s.expert_plateau_window, run.expert_plateau_windows()
        if s.expert_stop == "plateau" and windows is not None and it < s.expert_iterations:
            before, after = windows
            rule = (
                f"plateau: over the last two {w}-iteration windows success {before[0]:.2f} -> {after[0]:.2f}, "
                f"curriculum finished {before[1]:.2f} -> {after[1]:.2f}, each gain < {s.expert_plateau_gain:g}"
            )
        else:
            rule = f"after its {it} iterations" + (
                ", no plateau before --schedule.expert-iterations" if s.expert_stop == "plateau" else ""
            )
        return f"expert ends at iteration {it} ({rule}) | v* {_labelled(v_star, 3)}"
    success = "-" if last["success_rate"] is None else f"{last['success_rate']:.2f}"
    div = "-" if last["diversity"] is None else f"{last['diversity']:.3f}"
    return (
        f"{phase} ends at iteration {it} | success {success} | diversity {div} | "
        f"v/(a v*) {_labelled(last['constraint'])} (worst skill {_labelled(last['constraint_min'])})"
    )


class ProgressDisplay:
    """Progress of a ``runner.Run``: in a terminal a live bar over all iterations and a table of the latest metrics
    record; otherwise (a log: nohup, CI, SLURM) one plain line per update (``progress_line``). Either way, one line
    at each phase's end (``phase_end_line``), printed with the first record of the next phase."""

    def __init__(self, run=None):
        from rich.console import Console

        self.console = Console(stderr=False)
        self.live = None
        self.run = run
        self.first = 0  # the iteration this process started at: the time left is from this process's pace
        self.first_end: float | None = None  # elapsed_s at the end of its first iteration (kernel compiles, warm-up)
        self.last: dict | None = None

    def start(self, total: int, completed: int) -> None:
        """Show the bar of ``total`` iterations, ``completed`` of them done."""
        self.first = completed
        if not self.console.is_terminal:
            return
        from rich.live import Live
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
        )
        self.task = self.progress.add_task("training", total=total, completed=completed)
        self.live = Live(self.progress, console=self.console, refresh_per_second=4)
        self.live.start()

    def stop(self) -> None:
        if self.live is not None:
            self.live.stop()
            self.live = None

    def _total(self, m: dict) -> int:
        return self.run.total_iterations if self.run is not None else m["iteration"] + 1

    def update(self, m: dict) -> None:
        total = self._total(m)
        if self.last is not None and self.last["phase"] != m["phase"]:  # the previous phase has ended
            self.console.print(
                phase_end_line(self.last["phase"], self.last, self.run, v_star=m["v_star"]),
                highlight=False,
                soft_wrap=True,
            )
        self.last = m
        # the pace of the iterations after this process's first, which also pays the compiles and the warm-up
        since_first = m["iteration"] - self.first
        if self.first_end is None or since_first <= 0:
            self.first_end, eta = m["elapsed_s"], None
        else:
            eta = (m["elapsed_s"] - self.first_end) / since_first * (total - m["iteration"] - 1)
        if self.live is None:
            self.console.print(progress_line(m, total=total, eta_s=eta), highlight=False, soft_wrap=True)
            return
        from rich.console import Group
        from rich.table import Table

        table = Table(show_header=True, header_style="bold", box=None)
        for col in ("iteration", "phase", "steps/s", "group", "return", "reward/step", "v/(a v*)", "sigma(mu)"):
            table.add_column(col, justify="right")
        groups = list(m["sigma_mu"].keys())
        for j, g in enumerate(groups):
            row0 = (str(m["iteration"]), m["phase"], f"{m['env_steps_per_s']:.0f}") if j == 0 else ("", "", "")

            def get(key, g=g):
                d = m[key]
                return "-" if d is None or d[g] is None else f"{d[g]:.3f}"

            table.add_row(*row0, g, get("mean_return"), get("mean_reward"), get("constraint"), get("sigma_mu"))
        success = "-" if m["success_rate"] is None else f"{m['success_rate']:.2f}"
        dist = "-" if m["final_distance"] is None else f"{m['final_distance']:.2f} m"
        div = "-" if m["diversity"] is None else f"{m['diversity']:.3f}"
        extra = (
            f"diversity {div}   episodes {m['episodes']}   success {success}   final distance {dist}   "
            f"entropy {m['losses']['entropy']:.2f}   sf loss {m['losses']['sf']:.4f}"
            + (f"   blow-ups {m['nonfinite_resets']}" if m.get("nonfinite_resets") else "")
        )
        self.progress.update(self.task, total=total, completed=m["iteration"] + 1)
        self.live.update(Group(self.progress, table, extra))


def mean_present(values: list[float | None]) -> float | None:
    """The mean of the values that are not None (a record's None: nothing measured that iteration); None if none is."""
    present = [v for v in values if v is not None]
    return sum(present) / len(present) if present else None


def run_summary(records: list[dict], *, alpha: tuple[float, ...], feasible_window: int, window: int = 50) -> list[str]:
    """How a run's skills are doing, from its metrics.jsonl ``records`` (host values, read after training): over the
    last ``window`` iterations of its last phase, the training success and final distance (means over the
    iterations in which episodes ended) and the diversity of psi (beside the warm start's last); at the last
    iteration, per group, how many skills meet their constraint vbar >= alpha v*; after a diversity phase, its best
    feasible iterate (``best_feasible_iterate`` over ``feasible_window`` iterations), the run's output, or that it
    had none; over the whole run, the world-steps that dropped contacts or stopped the solver at its iteration
    limit, and the blow-ups. Lines without a leading label."""
    if not records:
        return ["no iteration recorded"]
    last = records[-1]
    tail = [r for r in records if r["phase"] == last["phase"]][-window:]

    def mean(key: str) -> float | None:
        return mean_present([r[key] for r in tail])

    success, dist, div = mean("success_rate"), mean("final_distance"), mean("diversity")
    lines = [
        f"training success {'-' if success is None else f'{100 * success:.0f} %'}, final distance "
        f"{'-' if dist is None else f'{dist:.2f} m'}: means over iterations {tail[0]['iteration'] + 1}-"
        f"{last['iteration'] + 1} ({last['phase']}, {sum(r['episodes'] for r in tail)} episodes)"
    ]
    if div is not None:
        warm = [r for r in records if r["phase"] == "warm_start" and r["diversity"] is not None]
        since = (
            f" (the warm start's last iteration: {warm[-1]['diversity']:.2f})"
            if warm and last["phase"] != "warm_start"
            else ""
        )
        lines.append(f"diversity of psi {div:.2f}{since}")
    if last["v_star"] is None:
        lines.append("constraints: none yet (the expert's v* comes at the expert's end)")
    else:
        n = len(next(iter(last["vbar_per_skill"].values())))
        met = {}
        for j, (g, vbar) in enumerate(last["vbar_per_skill"].items()):
            ratios = [constraint_ratio(v, last["v_star"][g], alpha[j]) if v is not None else None for v in vbar]
            met[g] = sum(r is not None and r >= 1.0 for r in ratios)
        lines.append(
            f"skills meeting vbar >= alpha v* at iteration {last['iteration'] + 1}, of {n}: "
            + ", ".join(f"{g} {k}" for g, k in met.items())
        )
    if last["phase"] == "diversity":
        lines.append(_best_feasible_line(records, alpha, feasible_window))
    if "solver_limits" in last:
        steps = max(sum(r["env_steps"] / (r["iteration"] + 1) for r in records), 1)  # this file's iterations
        dropped = sum(r.get("contact_overflows", 0) for r in records)
        limited = sum(r.get("solver_limits", 0) for r in records)
        lines.append(
            f"physics: contacts dropped in {dropped} world-steps, the solver at its iteration limit in "
            f"{100 * limited / steps:.2g} % of {steps:.3g} world-steps, "
            f"{sum(r['nonfinite_resets'] for r in records)} blow-ups"
        )
    return lines


def _best_feasible_line(records: list[dict], alpha: tuple[float, ...], window: int) -> str:
    """The summary's line of the run's output, its best feasible iterate (``best_feasible_iterate``)."""
    best = best_feasible_iterate(records, alpha, window)
    if best is None:
        return (
            f"no feasible iterate (every skill meeting every bound in {window} iteration{'s' * (window > 1)} in a "
            "row): the tools take the last iterate"
        )
    at = next(r for r in records if r["iteration"] == best["iteration"])
    success = "-" if at["success_rate"] is None else f"{100 * at['success_rate']:.0f} %"
    return (
        f"best feasible iterate (the tools' default; checkpoints/best_feasible.pt): iteration {best['iteration'] + 1},"
        f" diversity {best['diversity']:.2f} (the phase's largest {best['largest_diversity']:.2f}), training success"
        f" {success}; {best['feasible']} of the diversity iterations feasible"
    )
