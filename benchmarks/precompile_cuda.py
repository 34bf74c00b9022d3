"""Compile the CUDA kernels of a dominic_newton run ahead of time, on a machine without a GPU.

Warp compiles each kernel module with NVRTC the first time it is launched on a device; for MuJoCo Warp, Newton's
collision pipeline and our kernels that takes minutes on a GPU host. NVRTC ships inside warp-lang and needs no
driver, so this script runs the code paths of a benchmark on the CPU (which registers and hashes every module
they use), then compiles each of those modules to a CUBIN for one SM architecture and writes it in the layout
of Warp's kernel cache:

    python benchmarks/precompile_cuda.py --out /tmp/wcache --arch 90
    # on the GPU host (same warp-lang version):
    WARP_CACHE_PATH=/tmp/wcache python -c "import warp; warp.config.cuda_output = 'cubin'; ..."

Warp only uses a CUBIN when its module hash matches, so a stale or missing entry costs a compile, never a wrong
kernel. A tiled launch (MuJoCo Warp's solver, Newton's contact kernels) runs with one thread a tile on the CPU and
with the block_dim it asks for on CUDA, where each block_dim is a module variant of its own: the script records the
block_dims the exercised launches ask for and compiles those variants too. Modules that a run launches only on
CUDA are not covered and still compile on the GPU host. Extra scripts can be exercised in-process with
--run "path args ...".
"""

from __future__ import annotations

import argparse
import contextlib
import os
import runpy
import shlex
import sys
import time

import warp as wp

HERE = os.path.dirname(os.path.abspath(__file__))


def exercise(runs: list[str]):
    """Run the code paths whose kernels the GPU job needs, on the CPU."""
    import torch

    from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg
    from dominic_newton.sim_cfg import SimCfg

    sys.path.insert(0, HERE)
    import bench_throughput as bt

    for terrain in ("boxes", "flat"):
        env = LocalNavEnv(LocalNavEnvCfg(num_envs=4, terrain=terrain, terrain_rows=2, terrain_cols=2), device="cpu")
        bt.bench_env_step(env, 2, "cpu")
        bt.bench_ceiling(env, 1)
        if terrain == "boxes":
            bt.bench_training(env, 1, "cpu", 4)
            env.reset_to(
                torch.zeros(4, 3) + torch.tensor([0.0, 0.0, 0.4]),
                torch.zeros(4),
                torch.tensor([[2.0, 0.0, 0.25]]).repeat(4, 1),
                torch.zeros(4),
            )
            env.step(torch.zeros(4, 12))
    # the height-field and box-primitive terrains' collision kernels (bench_throughput.py --terrain-collision
    # heightfield boxes); mixed tiles, so that yawed walls and random boxes are both in the box path, and the authors'
    # terrain (rings and box fields) on either path
    for collision, terrain in (("heightfield", "mixed"), ("boxes", "mixed"), ("boxes", "dominic"), ("mesh", "dominic")):
        sim = SimCfg(terrain_collision=collision)
        cfg = LocalNavEnvCfg(num_envs=4, terrain=terrain, terrain_rows=2, terrain_cols=2, sim=sim)
        env = LocalNavEnv(cfg, device="cpu")
        bt.bench_env_step(env, 2, "cpu")
        bt.bench_ceiling(env, 1)
    for cmd in runs:
        argv = shlex.split(cmd)
        saved = sys.argv
        sys.argv = argv
        try:
            runpy.run_path(argv[0], run_name="__main__")
        except SystemExit:
            pass
        finally:
            sys.argv = saved


@contextlib.contextmanager
def tiled_block_dims():
    """While active, record the block_dim each ``wp.launch_tiled`` asks for, per module: {module: {block_dim}}."""
    from warp._src import context  # launch_tiled calls the module's own name, so both bindings are wrapped

    asked: dict = {}
    original = context.launch_tiled

    def launch_tiled(*args, **kwargs):
        kernel = kwargs.get("kernel", args[0] if args else None)
        block_dim = kwargs.get("block_dim")
        if kernel is not None and block_dim is not None:
            asked.setdefault(kernel.module, set()).add(int(block_dim))
        return original(*args, **kwargs)

    wp.launch_tiled = context.launch_tiled = launch_tiled
    try:
        yield asked
    finally:
        wp.launch_tiled = context.launch_tiled = original


def loaded_modules():
    """Every Warp module that has been loaded on some device in this process."""
    from warp._src import context  # the module registry has no public accessor

    return [m for m in list(context.user_modules.values()) if m.execs]


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="kernel cache directory to fill (WARP_CACHE_PATH on the GPU host)")
    p.add_argument("--arch", type=int, default=90, help="SM architecture, e.g. 90 for H100/H200, 89 for Ada")
    p.add_argument("--run", action="append", default=[], help='also exercise a script in-process: "path args"')
    a = p.parse_args()
    if not 50 <= a.arch <= 130:
        raise SystemExit(f"--arch: {a.arch} is not an SM architecture (50..130)")
    wp.config.log_level = wp.LOG_WARNING
    t0 = time.perf_counter()
    with tiled_block_dims() as asked:
        exercise(a.run)
    mods = loaded_modules()
    variants = [(m, b) for m, dims in asked.items() for b in sorted(dims) if b != m.options["block_dim"]]
    print(f"exercised in {time.perf_counter() - t0:.0f} s: {len(mods)} modules, {len(variants)} block_dim variants")
    t0 = time.perf_counter()
    done = failed = 0
    root = os.path.join(a.out, wp.config.version)
    for m in mods:
        ident = m.get_module_identifier()
        try:
            wp.compile_aot_module(m, arch=a.arch, module_dir=os.path.join(root, ident), use_ptx=False)
            done += 1
        except Exception as e:  # a module that cannot be compiled ahead of time simply compiles on the GPU host
            failed += 1
            print(f"  skipped {m.name}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
    for m, block_dim in variants:  # compile_aot_module builds the default block_dim only
        ident = m.get_module_identifier(block_dim)
        try:
            options = m.resolve_options(wp.config, block_dim)
            m._compile(None, os.path.join(root, ident), output_arch=a.arch, use_ptx=False, options=options)
            done += 1
        except Exception as e:
            failed += 1
            print(f"  skipped {m.name} (block_dim {block_dim}): {type(e).__name__}")
    print(f"compiled {done} modules for sm_{a.arch} in {time.perf_counter() - t0:.0f} s into {root}; {failed} skipped")


if __name__ == "__main__":
    main()
