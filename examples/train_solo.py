"""Train DOMiNiC skills for Solo12 local navigation: expert, warm start and diversity phases in one run.

Examples:
  python examples/train_solo.py                                  # paper preset on cuda:0, else the cpu preset
  python examples/train_solo.py --preset smoke --run-dir /tmp/smoke
  python examples/train_solo.py --dominic.alpha 0.9 0.8 0.5 --dominic.intrinsic vdw --dominic.l0 2.0
  python examples/train_solo.py --env.sigma-torque 200 --env.push-interval-s 0   # any env / robot field: --env.*
  python examples/train_solo.py --resume runs/<stamp>            # continue a run from its latest checkpoint
  python examples/train_solo.py --expert runs/<stamp>/checkpoints/expert.pt   # skip phase 1
  torchrun --nproc-per-node 4 examples/train_solo.py --env.num-envs 16384     # one run on 4 GPUs, 4096 worlds each

The run directory holds config.yaml (the whole configuration, the environment's included), metrics.jsonl (one line
per iteration) and checkpoints/. Ctrl-C saves a checkpoint and exits with status 130; SIGTERM and SIGUSR1 (what
preemptible machines, Kubernetes and SLURM send before a kill) save one once the iteration in flight ends and exit
with 143 and 138 (dominic_newton.preemption); --resume continues. Under torchrun none of them saves (the ranks stop
at different points, where no collective can run): resume from the last periodic checkpoint.
Under torchrun every rank simulates its share of --env.num-envs on its own GPU (cuda:LOCAL_RANK; the CPU with gloo
for --device cpu) and they train one learner (dominic_newton.distributed); rank 0 writes the run directory.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import shlex
import sys
from pathlib import Path

import torch

from dominic_newton.checkpoint import Checkpoint
from dominic_newton.cli import flags_cfg
from dominic_newton.distributed import Ranks, check_data_parallel, launched_ranks, print_main
from dominic_newton.preemption import exit_status, stop_on_signals, stop_reason
from dominic_newton.presets import PRESETS
from dominic_newton.train_cfg import TrainCfg, resolve_checkpoint

PROG = "train_solo.py"


def _fail(message: str) -> int:
    print_main(f"{PROG}: error: {message}", file=sys.stderr)  # every rank fails alike: one line, not one per rank
    return 2


def parse_cfg(argv: list[str]) -> tuple[TrainCfg, Checkpoint | None]:
    """Resolve the configuration: a preset (or a resumed run's saved config) edited by the command-line flags. With
    --resume and no --preset, also the checkpoint whose config is the base, opened (else None)."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", default=None)
    pre.add_argument("--resume", default=None)
    pre.add_argument("--seed", default=None)
    pre.add_argument("--env.seed", dest="env_seed", default=None)
    known, _ = pre.parse_known_args(argv)
    resumed = None
    if known.resume is not None and known.preset is None:
        try:
            resumed = Checkpoint.open(known.resume)
            base = resumed.cfg
        except (FileNotFoundError, ValueError) as e:
            raise ValueError(f"--resume: {e}") from None
        base.expert = None  # how the run started (its --expert) is in the checkpoint already
        if resumed.run_dir is not None:  # the run's own directory, also when named through runs/latest
            run_dir = resumed.run_dir
            base.run_dir = str(run_dir.parent / os.readlink(run_dir) if run_dir.is_symlink() else run_dir)
    else:
        preset = known.preset if known.preset in PRESETS else ("paper" if torch.cuda.is_available() else "cpu")
        base = PRESETS[preset]()
    # --seed S seeds the env too, unless --env.seed says otherwise (a default edit, like a preset's); an invalid S is
    # left to the validation, which names --seed.
    if known.seed is not None and known.env_seed is None and re.fullmatch(r"\d{1,10}", known.seed):
        if int(known.seed) <= 2**31 - 1:
            base.env = dataclasses.replace(base.env, seed=int(known.seed))
    return flags_cfg(argv, default=base, prog=PROG, description=__doc__), resumed


def open_checkpoint(cfg: TrainCfg, resumed: Checkpoint | None) -> Checkpoint | None:
    """The checkpoint of --resume or --expert (the validation allows one of them), opened once (``resumed``, if
    ``parse_cfg`` has) and checked against ``cfg`` before anything is built: a missing, truncated or mismatched file
    is a one-line error naming the flag. None without either flag."""
    flag, path = ("resume", cfg.resume) if cfg.resume is not None else ("expert", cfg.expert)
    if path is None:
        return None
    try:
        ckpt = resumed if resumed is not None else Checkpoint.open(path)
        ckpt.check_cfg(cfg, resume=flag == "resume")
    except (FileNotFoundError, ValueError) as e:
        raise ValueError(f"--{flag}: {e}") from None
    return ckpt


def _check_new_run_dir(cfg: TrainCfg) -> None:
    """A new run (not --resume) would overwrite the checkpoints and metrics of a run already in --run-dir."""
    if cfg.resume is not None or cfg.run_dir is None or not Path(cfg.run_dir).is_dir():
        return
    try:
        resolve_checkpoint(cfg.run_dir)  # what --resume would continue
    except FileNotFoundError:
        if (Path(cfg.run_dir) / "metrics.jsonl").exists():
            raise ValueError(
                f"--run-dir: got {cfg.run_dir!r}, allowed: a directory that holds no run "
                "(this one has a run's metrics.jsonl: choose another --run-dir)"
            ) from None
        return
    raise ValueError(
        f"--run-dir: got {cfg.run_dir!r}, allowed: a directory that holds no run "
        f"(this one does: continue it with --resume {cfg.run_dir}, or choose another --run-dir)"
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        cfg, resumed = parse_cfg(argv)
        cfg.validate()
        check_data_parallel(cfg, launched_ranks())
        ckpt = open_checkpoint(cfg, resumed)
        _check_new_run_dir(cfg)
    except ValueError as e:
        return _fail(str(e))

    ranks = Ranks.start(cfg.device) if launched_ranks() > 1 else None
    code = _train(cfg, ckpt, ranks)
    if ranks is not None and code < 128:  # 128 + a signal: the ranks stand at different points, no barrier
        ranks.stop()
    return code


def _train(cfg: TrainCfg, ckpt: Checkpoint | None, ranks: Ranks | None) -> int:
    on_iteration = None
    if cfg.viz != "none":
        try:
            from dominic_newton.viz import training as viz_training
        except ImportError as e:
            return _fail(f"--viz {cfg.viz}: the training viewer (dominic_newton.viz.training) is not available ({e})")
        if ranks is None or ranks.is_main:  # the viewer shows rank 0's worlds
            from dominic_newton.evaluation import RunnerEvaluator

            on_iteration = viz_training.make_on_iteration(cfg.viz, cfg, RunnerEvaluator())

    from dominic_newton.runner import Runner

    runner = Runner(cfg, on_iteration=on_iteration, ranks=ranks)
    try:
        if cfg.resume is not None:
            runner.load(ckpt)
        elif ckpt is not None:
            runner.start_from(ckpt)
    except ValueError as e:  # sizes only the built env knows (observation size, network shapes)
        return _fail(f"--{'resume' if cfg.resume is not None else 'expert'}: {e}")
    shards = "" if ranks is None else f" on {ranks.size} ranks ({cfg.env.num_envs // ranks.size} each)"
    print_main(
        f"{PROG}: run dir {runner.run_dir} | device {runner.device} | preset {cfg.preset} | {cfg.env.num_envs} envs"
        f"{shards} | {_start_point(cfg, runner)}",
        flush=True,
    )
    # A single process stops between iterations; data parallel at once, as after Ctrl-C (the ranks could not agree
    # on an iteration without a collective).
    with stop_on_signals(between_iterations=ranks is None):
        try:
            runner.learn()
        except KeyboardInterrupt as e:  # the runner saved a checkpoint, unless data parallel
            if ranks is not None:
                msg = f"{PROG}: {stop_reason(e)}: nothing saved under torchrun, resume from the last checkpoint"
                print_main(msg, file=sys.stderr)
            return exit_status(e)
    if runner.is_main:
        print(_closing_summary(runner), flush=True)
    return 0


def _start_point(cfg: TrainCfg, runner) -> str:
    """Where the run starts in its schedule, and whose the iterations before are."""
    it, total = runner.iteration, runner.total_iterations
    if it == 0:
        return f"iterations 1-{total} to run"
    if cfg.resume is not None:
        return f"iterations {it + 1}-{total} to run, resumed from {cfg.resume}"
    return f"iterations {it + 1}-{total} to run; the first {it} were trained by the run of --expert {cfg.expert}"


def _closing_summary(runner) -> str:
    """The run's end: how the skills are doing (``metrics.run_summary``), where the run is, what to run next."""
    from dominic_newton.metrics import run_summary
    from dominic_newton.runner import LATEST_RUN

    records = runner.metrics_log.records()
    run_dir = runner.run_dir
    latest = run_dir.parent / LATEST_RUN.name
    link = f" (also {latest})" if latest.is_symlink() and os.readlink(latest) == run_dir.name else ""
    q = shlex.quote(str(run_dir))
    out = [f"{PROG}: done, {runner.iteration} iterations, run dir {run_dir}{link}"]
    out += [
        f"  {line}"
        for line in run_summary(
            records, alpha=tuple(runner.cfg.dominic.alpha), feasible_window=runner.cfg.schedule.feasible_window
        )
    ]
    out += [
        "next:",
        f"  look at the skills  python examples/play_skills.py {q}",
        f"  plot the run        python examples/plot_run.py {q}",
        f"  export (ONNX)       python examples/export_skills.py {q}",
    ]
    return "\n".join(out)


if __name__ == "__main__":
    sys.exit(main())
