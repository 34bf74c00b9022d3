"""What the collision settings do to the contacts: the same worlds, seed and random actions for each setting.

A setting is a contact gap (Solo12Cfg.contact_gap) with a terrain representation (Solo12Cfg.terrain_collision: the
trimesh, or height fields at each of --resolutions). For each it builds LocalNavEnv, steps it with the same random
actions and prints the mean and the largest number of contacts per world that the collision pipeline hands the
solver, the summed reward of each group, the wall time and whether any world blew up; then each setting's difference
from the first, in percent. Reading the contact count back every step makes this a diagnostic, not a throughput
benchmark (use bench_throughput.py --contact-gap / --terrain-collision for speed).

    python benchmarks/contact_counts.py                         # 32 CPU worlds, 100 steps, gaps 0.1 and 0.02
    python benchmarks/contact_counts.py --gaps 0.02 --terrain-collision mesh heightfield --resolutions 0.05 0.02
    python benchmarks/contact_counts.py --device cuda:0 --worlds 4096 --gaps 0.1 0.05 0.02
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from dominic_newton.config import resolve_device
from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg
from dominic_newton.robot import TERRAIN_COLLISIONS, Solo12Cfg


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--worlds", type=int, default=32)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--terrain", default="boxes")
    p.add_argument("--gaps", type=float, nargs="+", default=[0.1, 0.02], help="Solo12Cfg.contact_gap values [m]")
    p.add_argument("--terrain-collision", nargs="+", default=["mesh"], choices=TERRAIN_COLLISIONS)
    p.add_argument("--resolutions", type=float, nargs="+", default=[0.02], help="heightfield_resolution values [m]")
    a = p.parse_args()
    device = resolve_device(a.device)
    settings = [
        Solo12Cfg(contact_gap=gap, terrain_collision=kind, heightfield_resolution=res)
        for gap in a.gaps
        for kind in a.terrain_collision
        for res in (a.resolutions if kind == "heightfield" else [Solo12Cfg.heightfield_resolution])
    ]
    head = ("gap m", 6), ("terrain", 16), ("contacts/world", 15), ("max", 6), ("task", 10), ("regulariser", 12)
    print(" ".join(f"{h:>{w}}" for h, w in (*head, ("style", 10), ("s", 6))), "blow-ups")
    rows = []
    for robot in settings:
        cfg = LocalNavEnvCfg(num_envs=a.worlds, terrain=a.terrain, robot=robot, seed=1)
        env = LocalNavEnv(cfg, device=device)
        env.reset()
        gen = torch.Generator(device=device).manual_seed(0)
        counts, reward, blown = [], torch.zeros(3, device=device), 0
        t0 = time.perf_counter()
        for _ in range(a.steps):
            _, rewards, _, info = env.step(torch.randn(a.worlds, 12, device=device, generator=gen))
            counts.append(int(env.sim.contacts.rigid_contact_count.numpy()[0]))
            reward += rewards.sum(dim=0)
            blown += int(info["nonfinite"].sum())
        seconds = time.perf_counter() - t0
        c = np.asarray(counts) / a.worlds
        r = reward.cpu().numpy()
        rows.append((label(robot), np.array([c.mean(), *r])))
        kind = rows[-1][0].split(" ", 2)[2]
        row = f"{robot.contact_gap:6.3f} {kind:>16} {c.mean():15.2f} {c.max():6.2f} {r[0]:10.3f} {r[1]:12.5f}"
        print(row, f"{r[2]:10.3f} {seconds:6.1f}", blown, flush=True)
        del env
    print(f"\ndifference from the first setting ({rows[0][0]}), percent: contacts/world, task, regulariser, style")
    for name, v in rows[1:]:
        d = 100.0 * (v - rows[0][1]) / np.abs(rows[0][1])
        print(f"{name:>30} " + " ".join(f"{x:+8.2f}" for x in d))


def label(robot: Solo12Cfg) -> str:
    """'gap 0.02 mesh' or 'gap 0.02 heightfield 0.05'."""
    kind = robot.terrain_collision
    return f"gap {robot.contact_gap:g} {kind}" + (f" {robot.heightfield_resolution:g}" if kind == "heightfield" else "")


if __name__ == "__main__":
    main()
