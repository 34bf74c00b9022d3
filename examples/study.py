"""The controllability study (paper, "Quality-Diversity Balance"): the alpha x l0 grid as populations of DOMiNiC runs.

Each panel fixes two optimality ratios and varies the third over {0.5, 0.7, 0.9}: alpha_t [*, 0.7, 0.9], alpha_r
[0.5, *, 0.7], alpha_s [0.5, 0.7, *]; every alpha runs at each l0 (VdW intrinsic reward). All members start from one
shared checkpoint (--from) and run on one shared simulation, N worlds each (``dominic_newton.population``);
``--population-size`` splits the grid into populations run back to back. The members' diversity features are the
paper's for the study, base velocity and joint angles (``--features velocity_joints``, 15-d).

--from is an expert (expert.pt: its networks, normaliser and v*; its successor features are still untrained, so they
start afresh for the members' feature map, ``Checkpoint.for_features``, and every member runs its own warm start) or a
run of the study's features at the end of its warm start, which depends on neither alpha nor l0 (nor the intrinsic
reward), so that the members spend the study on the diversity phase alone:

  python examples/study.py --from runs/paper/checkpoints/expert.pt --out runs/study
  python examples/train_solo.py --expert EXPERT.pt --env.features velocity_joints --env.num-envs 512 \
      --schedule.diversity-iterations 0 --run-dir runs/study_warm_start          # the warm start, once
  python examples/study.py --from runs/study_warm_start/checkpoints/compact.pt --out runs/study --panel alpha_t
  python examples/study.py --from EXPERT.pt --out runs/study --panel alpha_t --l0 10 40 --preset smoke --device cpu
  torchrun --nproc-per-node 4 examples/study.py --from EXPERT.pt --out runs/study   # the grid over 4 GPUs

STUDY_DIR holds one run directory per member (config.yaml, metrics.jsonl, checkpoints/compact.pt) and study.json;
running the same command again resumes every unfinished member: exactly where the population's first member holds
checkpoints/population.pt of the same iteration (written at every save, at --until and on Ctrl-C), else from the
compact checkpoints on a fresh simulation (e.g. on another machine). --until K stops every member after K completed
iterations (the expert's included), to run the study in pieces. Ctrl-C saves and exits with status 130; SIGTERM and
SIGUSR1 (what preemptible machines, Kubernetes and SLURM send before a kill) save once the iteration in flight ends
and exit with 143 and 138 (dominic_newton.preemption), under torchrun too. Under torchrun, rank r runs the members
k with k mod G = r on its own device (cuda:LOCAL_RANK, or the CPU for --device cpu), as populations of up to
--population-size on its own simulation, each with one stacked learner; rank 0 gathers the results and writes
study.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import torch

from dominic_newton.checkpoint import Checkpoint, atomic_write
from dominic_newton.distributed import Ranks, check_device, launched_ranks, print_main
from dominic_newton.env_cfg import FEATURE_KINDS
from dominic_newton.metrics import mean_present, read_records
from dominic_newton.preemption import exit_status, stop_on_signals
from dominic_newton.presets import PRESETS
from dominic_newton.train_cfg import TrainCfg

PROG = "study.py"
RATIOS = (0.5, 0.7, 0.9)
PANELS = {  # the varied group's index and the alphas of each panel
    "alpha_t": (0, [(a, 0.7, 0.9) for a in RATIOS]),
    "alpha_r": (1, [(0.5, a, 0.7) for a in RATIOS]),
    "alpha_s": (2, [(0.5, 0.7, a) for a in RATIOS]),
}
MEMBER_WORLDS = {"paper": 512, "cpu": 16, "smoke": 4}  # worlds per member


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--from", dest="start", required=True, help="the shared start: an expert.pt, or a warm start's compact.pt"
    )
    p.add_argument("--out", required=True, help="the study directory")
    p.add_argument("--panel", choices=(*PANELS, "all"), default="all", help="which ratio to vary (default: all)")
    p.add_argument("--l0", type=float, nargs="+", default=[10.0, 20.0, 30.0, 40.0], help="VdW distances l0 > 0")
    p.add_argument(
        "--features", choices=FEATURE_KINDS, default="velocity_joints", help="diversity features (default: the paper's)"
    )
    p.add_argument("--preset", choices=tuple(PRESETS), default=None, help="schedule (default: paper on CUDA, else cpu)")
    p.add_argument("--diversity-iterations", type=int, default=None, help="the diversity phase (default: the preset's)")
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda:0 when available)")
    p.add_argument("--population-size", type=int, default=None, help="members per population (default: all)")
    p.add_argument("--until", type=int, default=None, help="stop after this many completed iterations (resumable)")
    return p.parse_args(argv)


def grid(panel: str, l0s: list[float]) -> list[dict]:
    """The study's members: each distinct (alpha, l0) once, with the panels it belongs to."""
    members: dict[tuple, dict] = {}
    for name, (varied, alphas) in PANELS.items():
        if panel not in (name, "all"):
            continue
        for alpha in alphas:
            for l0 in l0s:
                entry = members.setdefault((alpha, l0), dict(alpha=list(alpha), l0=l0, panels={}))
                entry["panels"][name] = varied
    for m in members.values():
        a, l0 = m["alpha"], m["l0"]
        m["name"] = f"alpha_{a[0]:g}_{a[1]:g}_{a[2]:g}_l0_{l0:g}"
    return list(members.values())


def member_cfg(
    start: TrainCfg,
    preset: str,
    device: str | None,
    alpha: list[float],
    l0: float,
    run_dir: Path,
    features: str,
    diversity_iterations: int | None = None,
):
    """A member's configuration: the start's env with the study's features, the start's networks and PPO, the
    preset's schedule (its diversity phase ``diversity_iterations`` long where given), the member's alpha and l0."""
    base = PRESETS[preset]()
    schedule = base.schedule
    if diversity_iterations is not None:
        schedule = dataclasses.replace(schedule, diversity_iterations=diversity_iterations)
    cfg = dataclasses.replace(
        start,
        preset=preset,
        device=device,
        run_dir=str(run_dir),
        resume=None,
        expert=None,
        viz="none",
        torch_threads=base.torch_threads,
        env=dataclasses.replace(start.env, num_envs=MEMBER_WORLDS[preset], features=features),
        dominic=dataclasses.replace(start.dominic, alpha=tuple(alpha), l0=l0, intrinsic="vdw"),
        schedule=schedule,
    )
    cfg.validate()
    return cfg


RESULT_WINDOW = 100  # records a member's result averages: vbar, a moving average, still swings by ~10 % of v*


def summary(run_dir: Path, window: int = RESULT_WINDOW) -> dict | None:
    """A member's result: the means over its last ``window`` records (``metrics.read_records``; all, if it has fewer)
    of the diversity, each group's vbar as a percentage of v* and its ratio vbar / (alpha v*) (each a mean over
    skills); ``iteration`` is the last record's, ``records`` how many were averaged."""
    records = read_records(run_dir)[-window:]
    if not records:
        return None

    def percent(r: dict, g: str) -> float | None:
        v, v_star = r["vbar"].get(g), (r["v_star"] or {}).get(g)
        return 100.0 * v / v_star if v is not None and v_star else None

    groups = records[-1]["vbar"]
    return dict(
        iteration=records[-1]["iteration"],
        records=len(records),
        diversity=mean_present([r["diversity"] for r in records]),
        return_percent={g: mean_present([percent(r, g) for r in records]) for g in groups},
        constraint={g: mean_present([(r["constraint"] or {}).get(g) for r in records]) for g in groups},
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else list(argv))
    preset = args.preset or ("paper" if torch.cuda.is_available() else "cpu")
    if any(not 0 < l0 <= 1e9 for l0 in args.l0):
        return _fail(f"--l0: got {args.l0}, allowed: numbers in (0, 1e9]")
    counts = (
        ("--population-size", args.population_size),
        ("--until", args.until),
        ("--diversity-iterations", args.diversity_iterations),
    )
    for flag, value in counts:
        if value is not None and value < 1:
            return _fail(f"{flag}: got {value}, allowed: an integer >= 1")
    try:
        check_device(args.device, launched_ranks())
    except ValueError as e:
        return _fail(str(e))
    try:
        start = Checkpoint.open(args.start)
        start_cfg = start.cfg
        start.check_features(args.features)
        if start.expert_end is None:
            raise ValueError(f"{args.start}: its expert phase has not ended (no v* yet): start from its expert.pt")
    except (FileNotFoundError, ValueError) as e:
        return _fail(f"--from: {e}")
    ranks = Ranks.start(args.device) if launched_ranks() > 1 else None
    code = _run(args, preset, start, start_cfg, ranks)
    if ranks is not None and code < 128:  # 128 + a signal: the ranks stand at different points, no barrier
        ranks.stop()
    return code


def _run(args: argparse.Namespace, preset: str, start: Checkpoint, start_cfg: TrainCfg, ranks: Ranks | None) -> int:
    device = args.device if ranks is None else str(ranks.device)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    members = grid(args.panel, args.l0)
    diversity = args.diversity_iterations
    try:
        cfgs = [
            member_cfg(start_cfg, preset, device, m["alpha"], m["l0"], out / m["name"], args.features, diversity)
            for m in members
        ]
    except ValueError as e:
        return _fail(str(e))
    study = dict(start=str(args.start), preset=preset, panels=list(PANELS), members=members)

    from dominic_newton.population import Population

    # This process's members (rank r of G: k mod G = r), grouped by the iteration their compact checkpoint stands at
    # (None: from --from), so that the unfinished ones resume.
    mine = range(len(cfgs)) if ranks is None else range(ranks.rank, len(cfgs), ranks.size)
    tag = "" if ranks is None else f"rank {ranks.rank}: "
    groups: dict[int | None, list[int]] = {}
    s = cfgs[0].schedule  # every member's expert ended where the start's did
    warm_start_end = start.expert_end + s.warm_start_iterations
    if start.iteration > warm_start_end:
        return _fail(
            f"--from: {args.start} stands at iteration {start.iteration}, past the end of its warm start "
            f"({warm_start_end}); allowed: an expert.pt or a checkpoint up to its warm start's end"
        )
    total = warm_start_end + s.diversity_iterations
    stop = total if args.until is None else min(args.until, total)
    for k in mine:
        ckpt = Path(cfgs[k].run_dir) / "checkpoints" / "compact.pt"
        it = Checkpoint.open(ckpt).iteration if ckpt.is_file() else None
        if it is None or it < stop:
            groups.setdefault(it, []).append(k)
    size = args.population_size or len(cfgs)
    env_steps_per_s = None
    for it, ks in groups.items():
        for first in range(0, len(ks), size):
            batch = ks[first : first + size]
            pop = Population([cfgs[k] for k in batch], device=device)
            if it is None:
                pop.start_from(start)
            else:
                pop.load()
            print(f"{PROG}: {tag}{len(batch)} members from iteration {pop.iteration} / {total}", flush=True)
            try:
                with stop_on_signals():  # a rank's populations share nothing with the others': each stops on its own
                    pop.learn(until=stop)
            except KeyboardInterrupt as e:  # the population saved every member; the same command resumes
                return exit_status(e)
            env_steps_per_s = pop.env_steps_per_s
    results = {members[k]["name"]: summary(out / members[k]["name"]) for k in mine}
    if ranks is not None:  # every rank's results and last speed (its populations ran side by side) on rank 0
        gathered = ranks.gather_objects((results, env_steps_per_s))
        if not ranks.is_main:
            return 0
        results = {name: r for part, _ in gathered for name, r in part.items()}
        speeds = [s for _, s in gathered if s is not None]
        env_steps_per_s = sum(speeds) if speeds else None
    if env_steps_per_s is not None:
        study["env_steps_per_s"] = env_steps_per_s
    for m in members:
        m["result"] = results[m["name"]]
    atomic_write(out / "study.json", json.dumps(study, indent=1).encode())
    state = "done" if stop == total else f"stopped at iteration {stop} / {total} (--until)"
    print(f"{PROG}: {state}, {len(members)} members in {out}", flush=True)
    return 0


def _fail(message: str) -> int:
    print_main(f"{PROG}: error: {message}", file=sys.stderr)  # every rank fails alike: one line, not one per rank
    return 2


if __name__ == "__main__":
    sys.exit(main())
