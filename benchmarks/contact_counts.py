"""What Solo12Cfg.contact_gap does to the contacts: the same worlds, seed and random actions at each gap.

For each gap it builds LocalNavEnv, steps it with the same random actions and prints the mean and the largest number
of contacts per world that the collision pipeline hands the solver, the summed reward of each group, the wall time
and whether any world blew up. Reading the contact count back every step makes this a diagnostic, not a throughput
benchmark (use bench_throughput.py --contact-gap for speed).

    python benchmarks/contact_counts.py                         # 32 CPU worlds, 100 steps, gaps 0.1 and 0.02
    python benchmarks/contact_counts.py --device cuda:0 --worlds 4096 --gaps 0.1 0.05 0.02
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from dominic_newton.config import resolve_device
from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg
from dominic_newton.robot import Solo12Cfg


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--worlds", type=int, default=32)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--terrain", default="boxes")
    p.add_argument("--gaps", type=float, nargs="+", default=[0.1, 0.02], help="Solo12Cfg.contact_gap values [m]")
    a = p.parse_args()
    device = resolve_device(a.device)
    head = ("gap m", 6), ("contacts/world", 15), ("max", 6), ("task", 10), ("regulariser", 12), ("style", 10), ("s", 6)
    print(" ".join(f"{h:>{w}}" for h, w in head), "blow-ups")
    for gap in a.gaps:
        cfg = LocalNavEnvCfg(num_envs=a.worlds, terrain=a.terrain, robot=Solo12Cfg(contact_gap=gap), seed=1)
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
        row = f"{gap:6.3f} {c.mean():15.2f} {c.max():6.2f} {r[0]:10.3f} {r[1]:12.5f} {r[2]:10.3f} {seconds:6.1f}"
        print(row, blown)


if __name__ == "__main__":
    main()
