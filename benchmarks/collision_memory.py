"""What the terrain's collision path allocates: the bytes of Newton's collision pipeline and its contacts for each
terrain and collision path, at a number of worlds (the sizes are the same on every device; on CUDA the GJK/MPR
buffers of the narrow phase and the memory pools come on top, which bench_throughput.py's memory column shows).

    python benchmarks/collision_memory.py --worlds 4096 --terrain dominic mixed --terrain-collision mesh boxes
"""

from __future__ import annotations

import argparse
import time

import warp as wp

from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg
from dominic_newton.sim_cfg import TERRAIN_COLLISIONS, SimCfg
from dominic_newton.terrains import build_terrain, make_terrain_cfg


def array_bytes(obj, seen: set[int] | None = None, depth: int = 0) -> int:
    """The bytes of every distinct Warp array reachable from ``obj`` through attributes, lists, tuples and dicts (up
    to 6 levels down), each allocation counted once."""
    seen = set() if seen is None else seen
    if id(obj) in seen or depth > 6:
        return 0
    seen.add(id(obj))
    if isinstance(obj, wp.array):
        return int(obj.capacity or 0)
    children = []
    if isinstance(obj, dict):
        children = list(obj.values())
    elif isinstance(obj, (list, tuple)):
        children = list(obj)
    elif hasattr(obj, "__dict__") and not isinstance(obj, type):
        children = list(vars(obj).values())
    return sum(array_bytes(child, seen, depth + 1) for child in children)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--worlds", type=int, nargs="+", default=[256])
    p.add_argument("--terrain", nargs="+", default=["dominic"], help="terrain kinds of LocalNavEnvCfg")
    p.add_argument("--terrain-collision", nargs="+", default=["mesh", "boxes"], choices=TERRAIN_COLLISIONS)
    args = p.parse_args(argv)
    print("terrain   boxes  collision  worlds  collision pipeline [GB]  contacts [GB]  build [s]")
    for kind in args.terrain:
        boxes = len(build_terrain(make_terrain_cfg(kind)).boxes)
        for collision in args.terrain_collision:
            for worlds in args.worlds:
                start = time.perf_counter()
                cfg = LocalNavEnvCfg(num_envs=worlds, terrain=kind, sim=SimCfg(terrain_collision=collision))
                sim = LocalNavEnv(cfg, device=args.device).sim
                pipeline, contacts = array_bytes(sim.collision) / 1e9, array_bytes(sim.contacts) / 1e9
                took = time.perf_counter() - start
                row = f"{kind:<9} {boxes:5d}  {collision:<9}  {worlds:6d}  {pipeline:23.3f}  {contacts:13.3f}"
                print(f"{row}  {took:9.1f}", flush=True)
                del sim


if __name__ == "__main__":
    main()
