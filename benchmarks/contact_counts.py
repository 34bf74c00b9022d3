"""What the collision settings do to the contacts: the same worlds, seed and random actions for each setting.

A setting is a contact gap (SimCfg.contact_gap) with a terrain representation (SimCfg.terrain_collision: the
trimesh, height fields at each of --resolutions, or the terrain's boxes). For each it builds LocalNavEnv, steps it
with the same random actions and prints: the mean and the largest number of contacts per world that the collision
pipeline hands the solver (averaged over the worlds at each step) and the mean on obstacles (box tops and sides: the
terrain's contact point above the ground); the most contacts and the most MuJoCo Warp constraint rows of any one
world at any step (against njmax, the solver's capacity per world); the summed reward of each group; how many
foot-steps had a foot sunk into the terrain (its sphere's centre under the surface) and how deep [cm] the deepest foot
centre went under it (negative: no foot centre ever reached the surface); the wall time and whether any
world blew up. Then each setting's difference from the first, in percent, over all worlds and, where some setting
sank a foot, over the worlds where none did. Reading the contacts back every step makes this a diagnostic, not a
throughput benchmark (use bench_throughput.py --contact-gap / --terrain-collision for speed).

Every world starts on the terrain's row 0, which is flat ground on the boxes and barrier terrains; --terrain-rows 1
makes one row of the hardest tiles, so that the obstacles take part. With --checkpoint the actions are a trained
policy's instead (its deterministic actions, skill = world index mod the skill count, in the run's own env config with
only the collision settings, the terrain and the world count replaced): how a learnt gait meets the ground.

    python benchmarks/contact_counts.py                         # 32 CPU worlds, 100 steps, gaps 0.1 and 0.02
    python benchmarks/contact_counts.py --gaps 0.02 --terrain-collision mesh heightfield --resolutions 0.05 0.02
    python benchmarks/contact_counts.py --gaps 0.02 --terrain-collision mesh boxes --terrain-rows 1 --worlds 256
    python benchmarks/contact_counts.py --device cuda:0 --worlds 4096 --gaps 0.1 0.05 0.02
    python benchmarks/contact_counts.py --checkpoint runs/<run>/checkpoints/expert.pt --terrain flat --worlds 64 \
        --steps 300 --gaps 0.02 --terrain-collision mesh boxes
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from dominic_newton.checkpoint import load_learner
from dominic_newton.config import resolve_device
from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg
from dominic_newton.evaluation import rotate_by_quat_xyzw
from dominic_newton.sim_cfg import TERRAIN_COLLISIONS, SimCfg


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--worlds", type=int, default=32)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--terrain", default="boxes")
    p.add_argument(
        "--terrain-rows",
        type=int,
        default=None,
        help="LocalNavEnvCfg.terrain_rows (default: the kind's preset); 1 is one row of the hardest tiles",
    )
    p.add_argument("--gaps", type=float, nargs="+", default=[0.1, 0.02], help="SimCfg.contact_gap values [m]")
    p.add_argument("--terrain-collision", nargs="+", default=["mesh"], choices=TERRAIN_COLLISIONS)
    p.add_argument("--resolutions", type=float, nargs="+", default=[0.02], help="heightfield_resolution values [m]")
    p.add_argument(
        "--checkpoint",
        default=None,
        help="a run directory or checkpoint whose policy acts (default: random actions)",
    )
    a = p.parse_args()
    device = resolve_device(a.device)
    run = load_learner(a.checkpoint, device=device) if a.checkpoint else None  # (checkpoint, learner)
    base = run[0].cfg.env if run else LocalNavEnvCfg()  # the env every setting changes only the collision of
    settings = [
        dataclasses.replace(base.sim, contact_gap=gap, terrain_collision=kind, heightfield_resolution=res)
        for gap in a.gaps
        for kind in a.terrain_collision
        for res in (a.resolutions if kind == "heightfield" else [base.sim.heightfield_resolution])
    ]
    head = [("gap m", 6), ("terrain", 16), ("contacts/world", 15), ("max", 6), ("obstacles", 10), ("1 world", 8)]
    head += [("rows/njmax", 11), ("task", 10), ("regulariser", 12), ("style", 10), ("sunk", 6), ("deepest", 8)]
    head += [("s", 6)]
    print(" ".join(f"{h:>{w}}" for h, w in head), "blow-ups")
    rows, sunk_worlds = [], np.zeros(a.worlds, dtype=bool)
    for sim in settings:
        world = dict(num_envs=a.worlds, terrain=a.terrain, terrain_rows=a.terrain_rows, seed=1)
        env = LocalNavEnv(dataclasses.replace(base, sim=sim, **world), device=device)
        if run is not None:
            algo = run[1]
            skills = torch.arange(a.worlds, device=device) % algo.num_skills
        obs = env.reset()
        gen = torch.Generator(device=device).manual_seed(0)
        counts, obstacle, blown, sunk, deepest = [], [], 0, 0, -np.inf
        world_contacts, world_reward = np.zeros(a.worlds), np.zeros((a.worlds, 3))
        world_max = rows_max = 0
        shape_world, shape_body = env.sim.model.shape_world.numpy(), env.sim.model.shape_body.numpy()
        contacts, mjw_data = env.sim.contacts, env.sim.solver.mjw_data
        t0 = time.perf_counter()
        for _ in range(a.steps):
            if run is None:
                actions = torch.randn(a.worlds, 12, device=device, generator=gen)
            else:
                with torch.no_grad():
                    actions = algo.act_inference(obs, skills)
            obs, rewards, _, info = env.step(actions)
            n = int(contacts.rigid_contact_count.numpy()[0])
            counts.append(n)
            # a contact's world: that of its robot shape (the terrain's shapes are global, world -1)
            pair = np.stack([contacts.rigid_contact_shape0.numpy()[:n], contacts.rigid_contact_shape1.numpy()[:n]])
            per_world = np.bincount(shape_world[pair].max(axis=0), minlength=a.worlds)
            # on an obstacle: the terrain's contact point (world frame: its body is -1) is above the ground, z = 0
            points = np.stack([contacts.rigid_contact_point0.numpy()[:n], contacts.rigid_contact_point1.numpy()[:n]])
            obstacle.append(int((points[:, :, 2] > OBSTACLE_Z)[shape_body[pair] < 0].sum()))
            world_contacts += per_world
            world_max = max(world_max, int(per_world.max(initial=0)))
            rows_max = max(rows_max, int(mjw_data.nefc.numpy().max()))
            world_reward += rewards.cpu().numpy()
            blown += int(info["nonfinite"].sum())
            feet = foot_centres(env.sim)  # [worlds, 4, 3]
            depth = env.terrain.height_at(feet[..., :2]) - feet[..., 2]  # of the centre under the surface
            under = depth > SUNK_DEPTH
            deepest = max(deepest, float(depth.max()))
            sunk += int(under.sum())
            sunk_worlds |= under.any(axis=1)
        seconds = time.perf_counter() - t0
        c = np.asarray(counts) / a.worlds
        r = world_reward.sum(axis=0)
        rows.append((label(sim), world_contacts / a.steps, world_reward))
        kind = rows[-1][0].split(" ", 2)[2]
        rows_cap = f"{rows_max}/{mjw_data.njmax}"
        on_obstacles = np.mean(obstacle) / a.worlds
        row = f"{sim.contact_gap:6.3f} {kind:>16} {c.mean():15.2f} {c.max():6.2f} {on_obstacles:10.2f} {world_max:8d}"
        row += f" {rows_cap:>11}"
        row += f" {r[0]:10.3f} {r[1]:12.5f} {r[2]:10.3f} {sunk:6d} {100 * deepest:8.1f}"
        print(row, f"{seconds:6.1f}", blown, flush=True)
        del env
    print_differences(rows, np.ones(a.worlds, dtype=bool), "")
    if sunk_worlds.any() and not sunk_worlds.all():
        kept = ~sunk_worlds
        print_differences(rows, kept, f" over the {kept.sum()} worlds where no setting sank a foot")


def print_differences(rows: list, worlds: np.ndarray, where: str) -> None:
    """Each setting's contacts per world and reward sums over ``worlds`` (bool [W]), as percent of the first's."""
    print(f"\ndifference from the first setting ({rows[0][0]}){where}, percent:")
    print(f"{'':>30} contacts   task     reg.    style")

    def totals(row):
        return np.array([row[1][worlds].mean(), *row[2][worlds].sum(axis=0)])

    base = totals(rows[0])
    for row in rows[1:]:
        d = 100.0 * (totals(row) - base) / np.abs(base)
        print(f"{row[0]:>30} " + " ".join(f"{x:+8.2f}" for x in d))


OBSTACLE_Z = 2e-3
"""A contact is on an obstacle (a box top or side) when its point on the terrain is this high [m] or more."""

SUNK_DEPTH = 1e-3
"""A foot is sunk when its sphere's centre is this far [m] or more under the terrain's surface: the whole sphere is
inside the ground. The trimesh loses a sphere's contact once its centre crosses the top triangle (Newton 1.8, a
foot driven down at about 2 m/s by random actions), and the foot stays in the slab; a box or the ground plane, being
solids, push it back out."""


def foot_centres(sim) -> np.ndarray:
    """World position [m] of every foot sphere's centre, [world_count, 4, 3] (body pose times the shape's offset)."""
    slot = sim.shape_slot.numpy()  # w * robot_shape_count + k for world w's collider k, -1 for the terrain
    shapes = np.flatnonzero(slot >= 0)
    shapes = shapes[np.asarray(sim.robot_shape_is_foot)[slot[shapes] % len(sim.robot_shape_is_foot)]]
    body_q = sim.state_0.body_q.numpy()[sim.model.shape_body.numpy()[shapes]]
    offset = sim.model.shape_transform.numpy()[shapes, :3]
    p = body_q[:, :3] + rotate_by_quat_xyzw(body_q[:, 3:], offset)  # q = (x, y, z, w)
    return p.reshape(sim.world_count, -1, 3)


def label(sim: SimCfg) -> str:
    """'gap 0.02 mesh' or 'gap 0.02 heightfield 0.05'."""
    kind = sim.terrain_collision
    return f"gap {sim.contact_gap:g} {kind}" + (f" {sim.heightfield_resolution:g}" if kind == "heightfield" else "")


if __name__ == "__main__":
    main()
