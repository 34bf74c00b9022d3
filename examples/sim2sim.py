"""Sim-to-sim: every skill of a run on the 1.4 m evaluation box in MuJoCo C and in Newton, side by side.

    python examples/sim2sim.py runs/<run>                  # its best feasible iterate, or a checkpoint file
    python examples/sim2sim.py runs/<run> --seeds 4 --steps 150

Both simulators start every skill from the same placement (the paper's evaluation: in front of the box, the target
behind it), without observation noise, pushes or domain randomisation, and run the same deterministic policy (the
mean of pi^z), through one ``dominic_newton.evaluation.SkillEvaluator``. Printed as a plain text table like
play_skills' (about 80 columns, ``dominic_newton.sim2sim.format_comparison``), a line per skill and simulator: success
rate (final distance < 0.25 m), mean final distance, falls, the episodes per side of the box, and the largest distance
between the two simulators' base paths.
``--out-dir`` (default ``<run-dir>/sim2sim``) receives ``sim2sim.json``, ``scene.xml`` (the MuJoCo scene as MJCF)
and ``sim2sim.rrd`` (Rerun: Newton's paths as in play_skills, MuJoCo's under ``topdown/mujoco`` / ``world/mujoco``).
CPU only: MuJoCo C runs one world per ``MjData`` on the host.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tyro


@dataclass(kw_only=True)
class Sim2SimArgs:
    """Play the skills of a DOMiNiC checkpoint in MuJoCo C and in Newton."""

    run: tyro.conf.Positional[str]
    """A run directory (its best feasible iterate, checkpoints/best_feasible.pt, or its last where it saved none) or
    a checkpoint file."""
    last: bool = False
    """Play a run directory's last iterate (checkpoints/latest.pt), not its best feasible one."""
    seeds: int = 1
    """Episodes per skill (>= 1): seed 0 starts on the axis, the others with small lateral / yaw offsets."""
    steps: int | None = None
    """Policy steps per episode, in [1, episode length] (default: the whole 6 s episode, 300 steps)."""
    distance: float = 3.5
    """Spawn-to-target distance [m], more than the box's 1.4 m."""
    seed: int = 0
    """Seed of the start offsets (and of Newton's random streams, which this scene without noise, pushes or
    randomisation leaves unused)."""
    out_dir: str | None = None
    """Where sim2sim.json, scene.xml and sim2sim.rrd go (default: <run-dir>/sim2sim)."""


def main(args: Sim2SimArgs) -> dict:
    from dominic_newton import evaluation as ev
    from dominic_newton.checkpoint import load_learner, run_output
    from dominic_newton.config import bad
    from dominic_newton.export import run_env_cfg
    from dominic_newton.sim2sim import SIM2SIM_SCENE, MujocoSolo12, format_comparison

    if args.seeds < 1:
        bad("seeds", args.seeds, "an integer >= 1")
    if not args.distance > 1.4:
        bad("distance", args.distance, "a number > 1.4 (m, the box's side)")
    try:
        path, which = run_output(args.run, last=args.last)
        ckpt, algo = load_learner(path)
    except (FileNotFoundError, ValueError) as err:
        raise ValueError(f"RUN: {err}") from None
    ckpt_path, cfg = ckpt.path, ckpt.cfg
    print(f"{ckpt_path}: {which}, iteration {ckpt.iteration}", flush=True)
    num_skills = algo.num_skills
    run_env = run_env_cfg(cfg)
    if args.steps is not None and not 1 <= args.steps <= run_env.max_episode_length:
        bad("steps", args.steps, f"an integer in [1, {run_env.max_episode_length}]")
    evaluator = ev.SkillEvaluator(
        run_env, num_skills=num_skills, num_seeds=args.seeds, distance=args.distance, seed=args.seed, **SIM2SIM_SCENE
    )
    newton = evaluator.env
    mujoco_env = MujocoSolo12(evaluator.cfg, newton.robot, newton.terrain, num_worlds=newton.num_envs)
    runs = {
        name: evaluator.evaluate(algo.act_inference, env=env, num_steps=args.steps, record_bodies=False)
        for name, env in (("mujoco", mujoco_env), ("newton", newton))
    }
    gap = np.linalg.norm(runs["mujoco"].rollouts.xy - runs["newton"].rollouts.xy, axis=-1).max(axis=-1)  # [S, E] [m]
    report = {
        "checkpoint": str(ckpt_path),
        "seeds": args.seeds,
        "steps": runs["newton"].rollouts.xy.shape[2],
        "skills": [
            {
                "skill": z,
                "max_path_gap": float(gap[z].max()),
                **{
                    name: dict(
                        success_rate=float(e.outcomes.reached[z].mean()),
                        final_distance=float(e.rollouts.final_distance[z].mean()),
                        falls=int(e.rollouts.terminated[z].sum()),
                        sides=e.sides[z],
                    )
                    for name, e in runs.items()
                },
            }
            for z in range(num_skills)
        ],
    }
    print(
        f"{ckpt_path}: {num_skills} skills x {args.seeds} seeds on the 1.4 m box in MuJoCo and in Newton\n\n"
        f"success = final distance < {evaluator.cfg.reach_radius:g} m, dist = mean final distance [m],\n"
        "falls = episodes that ended before the time-out,\n"
        "over / left / right / none = episodes per side of the box,\n"
        "gap = largest distance between MuJoCo's and Newton's base paths [m]\n"
    )
    print(format_comparison(report["skills"]), flush=True)

    run_dir = ckpt_path.parent.parent if ckpt_path.parent.name == "checkpoints" else ckpt_path.parent
    out = Path(args.out_dir) if args.out_dir else run_dir / "sim2sim"
    out.mkdir(parents=True, exist_ok=True)
    (out / "scene.xml").write_text(mujoco_env.mjcf())
    (out / "sim2sim.json").write_text(json.dumps(report, indent=2))
    _record(out / "sim2sim.rrd", runs, group_names=tuple(newton.reward_group_names))
    print(f"wrote {out / 'sim2sim.json'}, {out / 'scene.xml'}, {out / 'sim2sim.rrd'}")
    return report


def _record(path: Path, runs: dict, *, group_names: tuple[str, ...]) -> None:
    """Newton's rollouts as play_skills logs them, MuJoCo's base paths beside them (thin, same skill colours)."""
    import rerun as rr

    from dominic_newton.viz import recording
    from dominic_newton.viz.colors import skill_color_rgb

    rec = recording.open_recording(path, mode="save", blueprint=recording.make_blueprint(group_names=group_names))
    terrain = runs["newton"].terrain
    recording.log_terrain(rec, terrain.vertices, terrain.faces, terrain.boxes)
    recording.log_skill_rollouts(rec, runs["newton"].rollouts, group_names=group_names)
    r = runs["mujoco"].rollouts
    for z in range(r.xy.shape[0]):
        color = skill_color_rgb(z)
        screen = r.xy[z] * np.array([1.0, -1.0])  # the top-down view's (x, -y)
        rec.log(f"topdown/mujoco/skill_{z}", rr.LineStrips2D(list(screen), colors=[color], radii=0.006), static=True)
        path3 = np.concatenate([r.xy[z], r.z[z][..., None]], axis=-1)
        rec.log(f"world/mujoco/skill_{z}", rr.LineStrips3D(list(path3), colors=[color], radii=0.004), static=True)
    recording.close_recording(rec)


if __name__ == "__main__":
    try:
        main(tyro.cli(Sim2SimArgs))
    except ValueError as err:
        print(f"sim2sim.py: error: {err}", file=sys.stderr)
        sys.exit(2)
