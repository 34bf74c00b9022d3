"""The paper's evaluation of trained skills: every skill in front of the 1.4 m box, the target behind it.

    python examples/play_skills.py runs/<run>                 # its best feasible iterate, or a checkpoint file
    python examples/play_skills.py runs/<run> --last          # its last iterate
    python examples/play_skills.py runs/<run> --seeds 8 --spawn
    python examples/play_skills.py runs/<run> --terrain boxes  # random tiles of the box terrain instead

The environment is the run's own, from the configuration saved in the checkpoint (rewards, noise, robot, ...), moved
to the evaluation scene: the terrain, the number of worlds, no curriculum, no pushes unless ``--pushes``
(``dominic_newton.evaluation.evaluation_env_cfg``). A run is evaluated in the env it trained in, whatever today's
defaults are.

Writes ``eval.rrd`` (Rerun: top-down paths with yaw arrows, the robots in 3D, time series), ``eval.png`` (the
paper's top-down figure) and ``eval.json`` into ``--out-dir`` (default: ``<run-dir>/eval/<scene>``, ``scene_name``)
and prints, per skill:
success rate (final distance within the run's reach radius), final distance, the value per reward group as a
percentage of the expert's v*, the side it passed the box on (over / left / right / none) and its psi's distance to
the nearest other skill, then how the episodes ended (reached the target and when; fell, over a box or elsewhere;
short at the time-out, by how much; every episode's in eval.json), the diversity of psi and, from training, each
group's constraint ratio vbar / (alpha v*) (``dominic_newton.algo.dominic.constraint_ratio``). The output is plain
text of at most 80 columns, broken between phrases; an expert checkpoint is named as the expert (its skill masks
trained alike). ``--min-base-height 0`` evaluates without the fall termination, ``--terrain-collision boxes`` on
the terrain's box primitives instead of the trimesh it trained on.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import tyro


@dataclass(kw_only=True)
class PlayArgs:
    """Evaluate the skills of a DOMiNiC checkpoint."""

    checkpoint: tyro.conf.Positional[str]
    """A run directory (its best feasible iterate, checkpoints/best_feasible.pt, or its last where it saved none) or
    a checkpoint file."""
    last: bool = False
    """Play a run directory's last iterate (checkpoints/latest.pt), not its best feasible one."""
    seeds: int = 4
    """Episodes per skill (>= 1): seed 0 starts on the axis, the others with small lateral / yaw offsets. Episode e
    starts, and draws its noise and domain randomisation, the same whatever --seeds: --seeds 8 adds 4 episodes to
    --seeds 4's (their paths agree to the simulator's rounding, which depends on the number of worlds)."""
    terrain: Literal["eval_box", "boxes"] = "eval_box"
    """'eval_box': the 1.4 m x 1.4 m evaluation box (0.2 m high) between spawn and target; 'boxes': random tiles of the
    box terrain."""
    distance: float = 3.5
    """Spawn-to-target distance (m)."""
    box_height: float | None = None
    """Height of the evaluation box [m], in (0, 1] (default: the run's, 0.2; the paper's hardware box was 0.18)."""
    steps: int | None = None
    """Policy steps per episode (default: the whole 6 s episode)."""
    seed: int = 0
    """Seed of the start offsets, the observation noise and the domain randomisation."""
    pushes: bool = False
    """Keep the training pushes during the evaluation."""
    terrain_collision: str | None = None
    """How the terrain collides in the evaluation: 'mesh', 'heightfield' or 'boxes' (``SimCfg.terrain_collision``;
    default: the run's), to play a policy on other contact geometry than it trained on."""
    min_base_height: float | None = None
    """Termination: base lower than the terrain under it + this [m], in [0, 1] (default: the run's; 0 never ends an
    episode for a low base, to see where a fall would have gone)."""
    device: str = "cpu"
    """Torch / Warp device ('cpu', 'cuda' or 'cuda:N'); a few dozen worlds run well on the CPU."""
    out_dir: str | None = None
    """Where eval.rrd, eval.png and eval.json go (default: <run-dir>/eval/<scene>, named after the scene and the
    settings that differ from the defaults, e.g. eval_box_seeds16 or eval_box_seeds4_box_height0.18_last, so that
    one evaluation does not overwrite another)."""
    robot: bool = True
    """Record the Solo12 links for the 3D view."""
    spawn: bool = False
    """Open the native Rerun viewer on the result."""
    web: bool = False
    """Serve the Rerun web viewer on localhost (keeps running until Ctrl-C)."""


def main(args: PlayArgs) -> dict:
    from rich.console import Console

    from dominic_newton import evaluation as ev
    from dominic_newton.algo.dominic import constraint_ratio
    from dominic_newton.checkpoint import load_learner, run_output
    from dominic_newton.config import bad, resolve_device
    from dominic_newton.sim_cfg import TERRAIN_COLLISIONS
    from dominic_newton.terrains.geometry import box_footprints, boxes_near
    from dominic_newton.viz import plot, recording

    if not (isinstance(args.seeds, int) and args.seeds >= 1):
        bad("seeds", args.seeds, "an integer >= 1")
    if not args.distance > 0:
        bad("distance", args.distance, "a number > 0 [m]")
    if args.spawn and args.web:
        raise ValueError("--spawn and --web: pick one viewer")
    device = resolve_device(args.device)
    console = Console(highlight=False)
    try:
        path, which = run_output(args.checkpoint, last=args.last)
        ckpt, algo = load_learner(path, device=device)
    except (FileNotFoundError, ValueError) as err:
        raise ValueError(f"checkpoint: {err}") from None
    ckpt_path, cfg = ckpt.path, ckpt.cfg
    num_skills = cfg.dominic.num_skills
    num_worlds = num_skills * args.seeds
    scene = {}  # the LocalNavEnvCfg fields the flags set
    if args.terrain_collision is not None:
        if args.terrain_collision not in TERRAIN_COLLISIONS:
            bad("terrain-collision", args.terrain_collision, f"one of {', '.join(TERRAIN_COLLISIONS)}")
        scene["sim"] = dataclasses.replace(cfg.env.sim, terrain_collision=args.terrain_collision)
    if args.min_base_height is not None:
        if not 0.0 <= args.min_base_height <= 1.0:
            bad("min-base-height", args.min_base_height, "a number in [0, 1] [m]")
        scene["min_base_height"] = args.min_base_height
    if args.box_height is not None:
        if args.terrain != "eval_box":
            raise ValueError(f"--box-height: only with --terrain eval_box (got --terrain {args.terrain})")
        if not 0.0 < args.box_height <= 1.0:
            bad("box-height", args.box_height, "a number in (0, 1] [m]")
        scene["terrain_eval_box_height"] = args.box_height
    if args.steps is not None and not 1 <= args.steps <= cfg.env.max_episode_length:
        bad("steps", args.steps, f"an integer in [1, {cfg.env.max_episode_length}] (the episode) or None")
    evaluator = ev.SkillEvaluator(
        cfg.env,
        num_skills=num_skills,
        num_seeds=args.seeds,
        terrain=args.terrain,
        distance=args.distance,
        seed=args.seed,
        pushes=args.pushes,
        device=device,
        **scene,
    )
    env, env_cfg, scenario = evaluator.env, evaluator.cfg, evaluator.scenario
    out = lambda text: console.print(ev.fit_lines(text), soft_wrap=True, markup=False)  # noqa: E731  (phrases kept)
    if algo.phase == "expert":  # phase 1's policy: every skill mask trained alike, on the extrinsic rewards alone
        what = f"the expert (iteration {ckpt.iteration}) under each of its {num_skills} skill masks"
    else:
        what = f"{num_skills} skills at iteration {ckpt.iteration} ({algo.phase})"
    if Path(args.checkpoint).is_dir():  # which of the run's iterates (checkpoint.run_output)
        what = f"{which}; {what}"
    title = f"{what}, {args.seeds} seeds each, on '{args.terrain}', device {device}"
    out(f"{ckpt_path}: {title}" if len(f"{ckpt_path}: {what},") <= 80 else f"{ckpt_path}:\n  {title}")
    evaluation = evaluator.evaluate(algo.act_inference, num_steps=args.steps, record_bodies=args.robot)
    r, sides, outcomes = evaluation.rollouts, evaluation.sides, evaluation.outcomes

    # psi: the learner's (training initial states), the SF network's at the evaluation starts, and measured here.
    psi_train = algo.psi.cpu().numpy() if algo.phase != "expert" else None
    obs0 = torch.as_tensor(r.initial_obs.reshape(num_worlds, -1), device=algo.device)
    skills = torch.as_tensor(scenario.skills, device=algo.device)
    psi_sf = algo.psi_inference(obs0, skills).cpu().numpy().reshape(num_skills, args.seeds, -1).mean(axis=1)
    psi_mc = ev.monte_carlo_psi(r, cfg.dominic.gamma_sf)
    v_star = algo.v_star.cpu().numpy() if algo.v_star_set else None
    rows = ev.summarize_skills(
        final_distance=r.final_distance,
        rewards=r.rewards,
        gamma=cfg.ppo.gamma,
        sides=sides,
        v_star=v_star,
        psi=psi_train if psi_train is not None and num_skills >= 2 else None,
        success_radius=env_cfg.reach_radius,
    )
    group_names = tuple(env.reward_group_names)

    out_dir = Path(args.out_dir) if args.out_dir else _run_dir(ckpt_path) / "eval" / scene_name(args)
    out_dir.mkdir(parents=True, exist_ok=True)
    if scenario.boxes is not None:
        boxes = scenario.boxes[:1]
    else:  # random tiles: the boxes near any path
        boxes = boxes_near(evaluation.terrain.boxes, r.xy, clearance=0.5)
    written = []
    if _has("matplotlib"):
        plot.plot_skill_trajectories(
            r.xy,
            r.yaw,
            targets=r.target_xy,
            boxes=boxes,
            title=f"{num_skills} skills x {args.seeds} seeds ({args.terrain})",
            path=out_dir / "eval.png",
        )
        written.append(out_dir / "eval.png")
    else:
        console.print("[yellow]matplotlib is not installed: no eval.png[/]")
    rec = None
    if _has("rerun"):
        written.append(out_dir / "eval.rrd")
        mode = "spawn" if args.spawn else "web" if args.web else "save"
        pts = np.concatenate([r.xy.reshape(-1, 2), r.target_xy.reshape(-1, 2)])
        if boxes is not None and len(boxes):
            pts = np.concatenate([pts, box_footprints(boxes).reshape(-1, 2)])
        lo, hi = pts.min(axis=0) - 0.5, pts.max(axis=0) + 0.5
        blueprint = recording.make_blueprint(group_names=group_names, topdown_bounds=tuple(zip(lo, hi, strict=True)))
        rec = recording.open_recording(out_dir / "eval.rrd", mode=mode, open_browser=args.web, blueprint=blueprint)
        terrain = evaluation.terrain
        recording.log_terrain(rec, terrain.vertices, terrain.faces, terrain.boxes)
        visuals = recording.load_robot_visuals(evaluation.urdf_path, evaluation.body_names) if args.robot else None
        recording.log_skill_rollouts(rec, r, group_names=group_names, visuals=visuals)
    elif args.spawn or args.web:
        raise ValueError("--spawn / --web need rerun-sdk (pip install rerun-sdk)")
    else:
        console.print("[yellow]rerun-sdk is not installed: no eval.rrd[/]")

    values = "in % of the expert's v*" if v_star is not None else "as values (no expert v* in this checkpoint)"
    print()
    out(
        f"success: final distance < {env_cfg.reach_radius:g} m; dist: mean final distance [m]; "
        f"{' / '.join(group_names)}: discounted return-to-go over the visited states, {values}; "
        "over / left / right / none: episodes per side of the box; psi nn: distance to the nearest other psi"
    )
    print()
    print(ev.format_summary(rows, group_names), flush=True)
    out(ev.format_outcomes(outcomes, radius=env_cfg.reach_radius))
    if r.xy.shape[2] < env.max_episode_length:
        out(
            f"--steps {r.xy.shape[2]} < the episode's {env.max_episode_length}: returns are truncated, "
            f"and the task reward only comes in the last {env.cfg.task_window_s:g} s, so the % of v* reads low"
        )
    report = {
        "checkpoint": str(ckpt_path),
        "phase": algo.phase,
        "terrain": args.terrain,
        "seeds": args.seeds,
        "v_star": None if v_star is None else v_star.tolist(),
        "group_names": list(group_names),
        "skills": [
            {
                "skill": row.skill,
                "success_rate": row.success_rate,
                "final_distance": row.final_distance_mean,
                "value": row.value.tolist(),
                "value_pct": None if row.value_pct is None else _finite_or_none(row.value_pct),
                "sides": row.sides,
                "terminated": int(r.terminated[row.skill].sum()),
                "episodes": [
                    {
                        "final_distance": float(outcomes.final_distance[row.skill, e]),
                        "outcome": _outcome(outcomes, row.skill, e),
                        "fell_on_box": bool(outcomes.fell_on_box[row.skill, e]),
                        "arrival_s": _finite_or_none(outcomes.arrival_s[row.skill, e])[0],
                        "end_s": float(outcomes.end_s[row.skill, e]),
                    }
                    for e in range(args.seeds)
                ],
            }
            for row in rows
        ],
    }
    if num_skills >= 2:
        for name, psi in (("psi_train", psi_train), ("psi_sf_eval", psi_sf), ("psi_mc_eval", psi_mc)):
            if psi is not None:
                report[f"diversity_{name}"] = ev.psi_diversity(psi)[0]
        out(
            "diversity of psi (mean nearest-other distance): "
            + ", ".join(
                f"{label} {report[key]:.3f}"
                for key, label in (
                    ("diversity_psi_train", "learner (training s0)"),
                    ("diversity_psi_sf_eval", "SF net at eval starts"),
                    ("diversity_psi_mc_eval", "measured sum gamma_sf^t phi"),
                )
                if key in report
            )
        )
    if v_star is not None:
        ratio = constraint_ratio(algo.vbar, algo.v_star, cfg.dominic.alpha).cpu().numpy()  # [m, n]
        report["train_constraint_ratio"] = [_finite_or_none(row) for row in ratio]

        def pct(x: float) -> str:
            return f"{100 * x:.0f}%" if np.isfinite(x) else "-"

        out(
            "training: vbar / (alpha v*) per group, mean over skills (>= 100 %: met): "
            + ", ".join(f"{g} {pct(ratio[j].mean())}" for j, g in enumerate(group_names))
        )
    (out_dir / "eval.json").write_text(json.dumps(report, indent=2))
    written.append(out_dir / "eval.json")
    out(f"wrote {', '.join(w.name for w in written)} in\n  {out_dir}")  # the folder on a line of its own
    if args.web:
        console.print("the web viewer keeps serving the recording (Ctrl-C to stop)")
        try:
            import time

            while True:
                time.sleep(1.0)
        except KeyboardInterrupt:
            pass
    if rec is not None:
        recording.close_recording(rec)
    return report


SCENE_SETTINGS = ("distance", "box_height", "steps", "seed", "pushes", "terrain_collision", "min_base_height")
"""The flags that change what an evaluation plays, beside --terrain, --seeds and --last: each one given another value
than its default is part of the default output folder's name (``scene_name``)."""


def scene_name(args: PlayArgs) -> str:
    """The default output folder of an evaluation: its terrain, its seeds, each of ``SCENE_SETTINGS`` that differs
    from its default (``box_height0.18``, ``pushes``) and ``last`` for a run's last iterate."""
    defaults = PlayArgs(checkpoint="")
    parts = [args.terrain, f"seeds{args.seeds}"]
    for name in SCENE_SETTINGS:
        value = getattr(args, name)
        if value != getattr(defaults, name):
            parts.append(name if value is True else f"{name}{value}")
    return "_".join([*parts, *(["last"] if args.last else [])])


def _has(module: str) -> bool:
    """Whether an optional module is importable (the GPU host has neither rerun-sdk nor matplotlib)."""
    import importlib.util

    return importlib.util.find_spec(module) is not None


def _outcome(outcomes, skill: int, seed: int) -> str:
    """'reached', 'fell' or 'short' (timed out away from the target): ``evaluation.EpisodeOutcomes``."""
    return next(name for name in ("reached", "fell", "short") if getattr(outcomes, name)[skill, seed])


def _finite_or_none(values) -> list:
    """JSON-safe list: NaN / inf become None."""
    return [float(v) if np.isfinite(v) else None for v in np.asarray(values, dtype=np.float64).reshape(-1)]


def _run_dir(ckpt_path: Path) -> Path:
    return ckpt_path.parent.parent if ckpt_path.parent.name == "checkpoints" else ckpt_path.parent


if __name__ == "__main__":
    try:
        main(tyro.cli(PlayArgs))
    except ValueError as err:
        print(f"play_skills.py: error: {err}", file=sys.stderr)
        sys.exit(2)
