"""A sweep: DOMiNiC runs that differ in their intrinsic reward, l0, alpha, multiplier update or seed, trained side by
side from one shared starting point as one population (``dominic_newton.population``: one simulation, one stacked
learner, the cost of about one run).

  python examples/sweep.py --from runs/base/checkpoints/compact.pt --out runs/sweep --member-worlds 1024 \\
      --diversity-iterations 1200 \\
      --member repulsive --dominic.intrinsic repulsive \\
      --member vdw_l0_1 --dominic.intrinsic vdw --dominic.l0 1 \\
      --member pid --dominic.intrinsic repulsive --dominic.lagrange-update pid

--from is any compact checkpoint: an expert (expert.pt: every member then runs its own warm start, the same for all
of them unless their seeds differ) or, to spend the sweep on the diversity phase alone, a run's compact.pt at the end
of its warm start (e.g. train_solo.py --schedule.diversity-iterations 0). Every member takes its configuration from
that checkpoint, with its own flags (``--dominic.*`` of ``algo.members.MEMBER_FIELDS`` and ``--seed``, which seeds the
member's action noise, minibatches and skills, while the members share the simulation's seed; anything else the
members must share) and the sweep's --member-worlds and schedule flags on top. A member's first flag list may be
empty: the checkpoint's own configuration, the baseline. Training flags given before the first --member edit what the
members share, for all of them (a sweep of seeds under another update precision, say):

  python examples/sweep.py --from runs/base/checkpoints/compact.pt --out runs/bf16 --member-worlds 2048 \
      --diversity-iterations 400 --ppo.update-precision bfloat16 --member seed0 --member seed1 --seed 1

OUT holds one run directory per member (config.yaml, metrics.jsonl, checkpoints/compact.pt) and sweep.json (the
shared flags, the members, their flags and a summary of each: success, diversity and how well the constraints held
over the last --settle-window iterations; the population's env-steps/s). Running the same command again resumes the
members (exactly from the first member's checkpoints/population.pt where it stands at their iteration), --until K
stops them after K completed iterations, and Ctrl-C, SIGTERM or SIGUSR1 saves them first.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from dominic_newton.algo.members import MEMBER_FIELDS
from dominic_newton.checkpoint import Checkpoint, atomic_write
from dominic_newton.cli import flags_cfg
from dominic_newton.metrics import read_records
from dominic_newton.preemption import exit_status, stop_on_signals
from dominic_newton.train_cfg import TrainCfg
from dominic_newton.viz.curves import SETTLE_WINDOW, training_summary

PROG = "sweep.py"
NAME_CHARS = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[tuple[str, list[str]]]]:
    """The sweep's own flags, and each ``--member NAME FLAGS...`` (the flags up to the next --member)."""
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--from", dest="start", required=True, help="the shared starting checkpoint (compact form)")
    p.add_argument("--out", required=True, help="the sweep directory")
    p.add_argument("--member-worlds", type=int, default=None, help="worlds per member (default: the checkpoint's / P)")
    p.add_argument("--warm-start-iterations", type=int, default=None, help="default: the checkpoint's schedule")
    p.add_argument("--diversity-iterations", type=int, default=None, help="default: the checkpoint's schedule")
    p.add_argument("--save-interval", type=int, default=None, help="default: the checkpoint's schedule")
    p.add_argument("--until", type=int, default=None, help="stop after this many completed iterations (resumable)")
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda:0 when available)")
    p.add_argument("--settle-window", type=int, default=SETTLE_WINDOW, help="iterations of the constraint summary")
    p.add_argument("--member", nargs=argparse.REMAINDER, default=None, help="NAME [FLAGS ...], repeated")
    first = argv.index("--member") if "--member" in argv else len(argv)
    args, args.shared = p.parse_known_args(argv[:first])
    if args.shared and not args.shared[0].startswith("--"):
        p.error(f"unrecognized arguments: {' '.join(args.shared)}")
    members, rest = [], argv[first:]
    while rest:
        nxt = rest.index("--member", 1) if "--member" in rest[1:] else len(rest)
        if len(rest) < 2 or rest[1].startswith("-"):
            p.error("--member: expected a NAME, then its flags")
        members.append((rest[1], rest[2:nxt]))
        rest = rest[nxt:]
    return args, members


def member_cfgs(args: argparse.Namespace, members: list[tuple[str, list[str]]], base: TrainCfg) -> list[TrainCfg]:
    """Each member's configuration: the checkpoint's, edited by the shared flags, the sweep's worlds and schedule,
    then the member's flags."""
    for flag in map(_flag_name, args.shared):
        if flag in SWEEP_FLAGS:
            raise ValueError(f"got {flag} before the first --member, allowed: the sweep's own {SWEEP_FLAGS[flag]}")
    try:
        base = flags_cfg(args.shared, default=dataclasses.replace(base, run_dir=None), prog=PROG)
    except ValueError as e:
        raise ValueError(f"the members' shared flags: {e}") from None
    s = base.schedule
    schedule = dataclasses.replace(
        s,
        warm_start_iterations=_given(args.warm_start_iterations, s.warm_start_iterations),
        diversity_iterations=_given(args.diversity_iterations, s.diversity_iterations),
        save_interval=_given(args.save_interval, s.save_interval),
    )
    worlds = args.member_worlds or base.env.num_envs // len(members)
    common = dataclasses.replace(
        base,
        device=args.device,
        resume=None,
        expert=None,
        viz="none",
        env=dataclasses.replace(base.env, num_envs=worlds),
        schedule=schedule,
    )
    out = []
    for name, flags in members:
        if not set(name) <= NAME_CHARS or name.startswith("."):
            raise ValueError(f"--member: got {name!r}, allowed: a name of letters, digits, '.', '_' and '-'")
        try:
            cfg = flags_cfg(flags, default=dataclasses.replace(common, run_dir=None), prog=f"{PROG} --member {name}")
        except ValueError as e:
            raise ValueError(f"--member {name}: {e}") from None
        shared = dataclasses.replace(
            cfg, seed=common.seed, dominic=dataclasses.replace(cfg.dominic, **_member_fields(common.dominic))
        )
        if shared != dataclasses.replace(common, run_dir=None):
            allowed = ", ".join(f"--dominic.{f.replace('_', '-')}" for f in MEMBER_FIELDS)
            flag = _changed_flags(shared, dataclasses.replace(common, run_dir=None))[0]
            own = SWEEP_FLAGS.get(flag)
            given = next((k for k, tok in enumerate(flags) if _flag_name(tok) == flag), None)
            if given is not None:  # the flag with its values, as given
                end = next((k for k in range(given + 1, len(flags)) if flags[k].startswith("--")), len(flags))
                flag = " ".join(flags[given:end])
            where = (
                f"the members share it: give the sweep's own {own} before the first --member"
                if own
                else "the members share it, from the --from checkpoint"
            )
            raise ValueError(f"--member {name}: got {flag}, allowed: --seed, {allowed} ({where})")
        cfg.run_dir = str(Path(args.out) / name)
        try:
            cfg.validate()
        except ValueError as e:
            raise ValueError(f"--member {name}: {e}") from None
        out.append(cfg)
    return out


SWEEP_FLAGS = {
    "--device": "--device",
    "--env.num-envs": "--member-worlds",
    "--schedule.warm-start-iterations": "--warm-start-iterations",
    "--schedule.diversity-iterations": "--diversity-iterations",
    "--schedule.save-interval": "--save-interval",
}
"""The member flags whose fields the sweep sets with a flag of its own (before the first --member): that flag."""


def _changed_flags(cfg, base, prefix: str = "") -> list[str]:
    """The flags (``--env.sigma-torque``) of the fields in which the configuration ``cfg`` differs from ``base``."""
    out = []
    for f in dataclasses.fields(cfg):
        a, b = getattr(cfg, f.name), getattr(base, f.name)
        if dataclasses.is_dataclass(a) and dataclasses.is_dataclass(b):
            out += _changed_flags(a, b, f"{prefix}{f.name}.")
        elif a != b:
            out.append(f"--{prefix}{f.name}".replace("_", "-"))
    return out


def _flag_name(token: str) -> str:
    """The flag a command-line token names, as ``_changed_flags`` spells it: ``--ppo.update_precision=x`` is
    ``--ppo.update-precision``."""
    return token.replace("_", "-").split("=")[0]


def _member_fields(dominic) -> dict:
    return {f: getattr(dominic, f) for f in MEMBER_FIELDS}


def _given(value, default):
    return default if value is None else value


def summary(run_dir: Path, cfg: TrainCfg, window: int) -> dict | None:
    """A member's training in brief (``viz.curves.training_summary`` of its records; None before its first)."""
    records = read_records(run_dir)
    return (
        training_summary(records, cfg.dominic.alpha, window, feasible_window=cfg.schedule.feasible_window)
        if records
        else None
    )


def main(argv: list[str] | None = None) -> int:
    args, members = parse_args(sys.argv[1:] if argv is None else list(argv))
    for flag, value in (
        ("--member-worlds", args.member_worlds),
        ("--until", args.until),
        ("--save-interval", args.save_interval),
        ("--settle-window", args.settle_window),
    ):
        if value is not None and value < 1:
            return _fail(f"{flag}: got {value}, allowed: an integer >= 1")
    phases = (
        ("--warm-start-iterations", args.warm_start_iterations),
        ("--diversity-iterations", args.diversity_iterations),
    )
    for flag, value in phases:
        if value is not None and value < 0:
            return _fail(f"{flag}: got {value}, allowed: an integer >= 0")
    if not members:
        return _fail("--member: got none, allowed: one or more --member NAME [FLAGS ...]")
    if len({name for name, _ in members}) != len(members):
        return _fail(f"--member: got the names {[n for n, _ in members]}, allowed: distinct names")
    try:
        start = Checkpoint.open(args.start)
        base = start.cfg
    except (FileNotFoundError, ValueError) as e:
        return _fail(f"--from: {e}")
    try:
        cfgs = member_cfgs(args, members, base)
        from dominic_newton.population import Population, population_env_cfg

        population_env_cfg(cfgs)  # the members may differ where one stacked learner allows, nowhere else
    except ValueError as e:
        return _fail(str(e))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    saved = [(Path(c.run_dir) / "checkpoints" / "compact.pt").is_file() for c in cfgs]
    if any(saved) and not all(saved):
        return _fail(f"--out: {out} holds checkpoints of some members only; add no member to a started sweep")
    pop = Population(cfgs, device=args.device)
    if all(saved):
        pop.load()
    else:
        try:
            pop.start_from(start)
        except ValueError as e:
            return _fail(f"--from: {e}")
    total = pop.members[0].total_iterations
    if not all(saved) and pop.iteration >= total:
        return _fail(
            f"--diversity-iterations: the schedule ends at iteration {total}, where --from stands; "
            "allowed: enough warm-start and diversity iterations to go on (e.g. --diversity-iterations 1200)"
        )
    stop = total if args.until is None else min(args.until, total)
    print(f"{PROG}: {len(cfgs)} members x {cfgs[0].env.num_envs} worlds from iteration {pop.iteration} / {total}")
    try:
        with stop_on_signals():
            pop.learn(until=stop)
    except KeyboardInterrupt as e:  # the population saved every member: the same command resumes
        return exit_status(e)
    record = dict(
        start=str(args.start),
        shared_flags=args.shared,
        member_worlds=cfgs[0].env.num_envs,
        env_steps_per_s=pop.env_steps_per_s,
        members=[
            dict(name=name, flags=flags, result=summary(Path(c.run_dir), c, args.settle_window))
            for (name, flags), c in zip(members, cfgs, strict=True)
        ],
    )
    atomic_write(out / "sweep.json", json.dumps(record, indent=1).encode())
    state = "done" if stop == total else f"stopped at iteration {stop} / {total} (--until)"
    print(f"{PROG}: {state}, {len(cfgs)} members in {out}", flush=True)
    return 0


def _fail(message: str) -> int:
    print(f"{PROG}: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
