"""Throughput of dominic_newton against Newton's raw simulation ceiling, in one process on one device.

For each world count it measures, as env-steps (policy steps x worlds) per second:
  (a) ceiling: the same Solo12 worlds and terrain, PD torques towards targets that move every policy step, decimation
      physics substeps (collide + MuJoCo Warp), nothing else; recorded in one CUDA graph on GPUs;
  (b) env.step: LocalNavEnv with random actions (physics + observations, height scan, rewards, resets);
  (c) training: full DOMiNiC iterations (48-step rollout with the masked policy, then the PPO / SF / multiplier update);
and prints a table with each as a ratio to (a), plus peak GPU memory, and writes JSON with the device's name.

With ``--population P ...`` it measures instead, for each total world count, DOMiNiC populations of P members
(``dominic_newton.population``: one shared sim, total / P worlds per member, one learner with the members stacked along
a leading axis) as env-steps/s over whole diversity-phase iterations (the median), with the ratio to P = 1 (the
goal: 12 x 512 at >= 70 % of one run at 6144).

    python benchmarks/bench_throughput.py                      # GPU: 1024 4096 8192 worlds; CPU: 16 64
    python benchmarks/bench_throughput.py --worlds 4096 --terrain boxes --out bench.json
    python benchmarks/bench_throughput.py --worlds 4096 --terrain-collision mesh boxes heightfield   # all, same call
    python benchmarks/bench_throughput.py --worlds 4096 --terrain-collision boxes --box-pair-columns all  # every box
    python benchmarks/bench_throughput.py --population 1 4 12 36 --worlds 6144 --out population.json
    python benchmarks/bench_throughput.py --worlds 4096 --terrain-collision boxes --ls-iterations 10 20 50

Beside the rates, each row gives the share of env.step's world-steps in which the solver or its line search stopped at
its iteration limit (``limit %``, MuJoCo Warp's "iterations limit reached" warnings) and that dropped a contact or a
constraint row (``dropped %``: 0 unless a buffer is too small).

With ``--update-only`` it times the learner's update alone (no env: a synthetic rollout of random observations, rewards,
features and dones), for each world count and each ``--population`` size (1: a single run, without the member axis),
as the median over ``--iterations`` updates in the diversity phase, in wall-clock and in the process's CPU seconds:

    python benchmarks/bench_throughput.py --update-only --device cpu --worlds 32 --population 1 4 --iterations 7
    python benchmarks/bench_throughput.py --update-only --worlds 4096 --weight-grad-splits 1 32 \
        --update-precision float32 tfloat32   # each setting on a learner of its own, the same synthetic data
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import statistics
import sys
import time

import numpy as np
import torch
import warp as wp

from dominic_newton.config import check_fields, resolve_device
from dominic_newton.env import LocalNavEnv, LocalNavEnvCfg
from dominic_newton.kernels import control as kcontrol
from dominic_newton.sim_cfg import TERRAIN_COLLISIONS, SimCfg
from dominic_newton.train_cfg import PPOCfg


@wp.kernel
def _moving_targets_kernel(default_q: wp.array[float], tick: wp.array[wp.int32], target: wp.array2d[float]):
    w, j = wp.tid()
    t = float(tick[0]) * 0.02
    target[w, j] = default_q[j] + 0.3 * wp.sin(6.0 * t + float(w * 12 + j) * 0.7)


@wp.kernel
def _tick_kernel(tick: wp.array[wp.int32]):
    tick[0] = tick[0] + 1


def sync(device: str):
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    wp.synchronize()


def bench_ceiling(env: LocalNavEnv, steps: int) -> float:
    """The raw simulation of env's own worlds (its sim object), PD towards moving targets, as env-steps/s."""
    sim, N, rc = env.sim, env.num_envs, env.cfg.robot
    dev = env.wp_device
    with wp.ScopedDevice(dev):
        tick = wp.zeros(1, dtype=wp.int32)
        target = wp.zeros((N, 12), dtype=float)
        default_q = wp.array(np.array(env.robot.default_q, np.float32))
        torque_sq = wp.zeros(N, dtype=float)
        control = kcontrol.ControlParams()  # PD without the actuator delay: the raw simulation
        control.action_scale, control.action_clip, control.delay_substeps = rc.action_scale, 100.0, 0
        control.kp, control.kd, control.torque_limit = rc.kp, rc.kd, rc.torque_limit
        control = wp.array([control], dtype=kcontrol.ControlParams)

        def policy_step():
            wp.launch(_moving_targets_kernel, dim=(N, 12), inputs=[default_q, tick, target])
            wp.launch(_tick_kernel, dim=1, inputs=[tick])
            for s in range(env.cfg.decimation):
                wp.launch(
                    kcontrol.pd_torque_kernel,
                    dim=(N, 12),
                    inputs=[
                        sim.state_0.joint_q.reshape((N, -1)),
                        sim.state_0.joint_qd.reshape((N, -1)),
                        target,
                        target,
                        s,
                        control,
                    ],
                    outputs=[sim.control.joint_f.reshape((N, -1)), torque_sq],
                )
                sim.substep()

        policy_step()
        graph = None
        if dev.is_cuda:
            with wp.ScopedCapture() as cap:
                policy_step()
            graph = cap.graph
        wp.synchronize()
        t0 = time.perf_counter()
        for _ in range(steps):
            if graph is not None:
                wp.capture_launch(graph)
            else:
                policy_step()
        wp.synchronize()
        return N * steps / (time.perf_counter() - t0)


def bench_env_step(env: LocalNavEnv, steps: int, device: str) -> dict:
    """env.step with random actions: env-steps/s, and the shares of the timed world-steps that stopped the solver at
    its iteration limit (``solver_limit``) and that dropped contacts (``contact_overflow``), counted on the device."""
    env.reset()
    gen = torch.Generator(device=device).manual_seed(0)
    for _ in range(3):  # warm-up: the first step runs eagerly, the second records the graph
        env.step(torch.randn(env.num_envs, 12, device=device, generator=gen))
    limited = torch.zeros((), device=device)
    dropped = torch.zeros((), device=device)
    sync(device)
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, _, info = env.step(torch.randn(env.num_envs, 12, device=device, generator=gen))
        limited += info["solver_limit"].sum()
        dropped += info["contact_overflow"].sum()
    sync(device)
    world_steps = env.num_envs * steps
    return {
        "env_step": world_steps / (time.perf_counter() - t0),
        "solver_limit_share": limited.item() / world_steps,
        "dropped_share": dropped.item() / world_steps,
    }


def bench_training(env: LocalNavEnv, iterations: int, device: str, num_steps: int, profile: str | None = None):
    """Full DOMiNiC iterations in the diversity phase: env-steps/s, plus the seconds per iteration of the rollout
    (policy + env.step + storage, and the returns) and of the update, timed apart with a sync between them."""
    from dominic_newton.algo.ppo import DominicPPO
    from dominic_newton.train_cfg import DominicCfg, NetworkCfg

    alg = DominicPPO.for_env(env, dominic=DominicCfg(), ppo=PPOCfg(), network=NetworkCfg(), num_steps=num_steps)
    alg.phase = "diversity"  # the most expensive phase: every stream, SFs and multipliers

    def rollout(obs):
        for _ in range(num_steps):
            actions = alg.act(obs)
            obs, rewards, dones, info = env.step(actions)
            alg.process_env_step(rewards, dones, info)
        alg.compute_returns(obs)
        return obs

    obs = rollout(env.reset())  # warm-up (graph capture, allocator)
    alg.update()
    sync(device)
    t_roll = t_upd = 0.0
    for _ in range(iterations):
        t0 = time.perf_counter()
        obs = rollout(obs)
        sync(device)
        t1 = time.perf_counter()
        alg.update()
        sync(device)
        t_roll += t1 - t0
        t_upd += time.perf_counter() - t1
    out = {
        "training": env.num_envs * num_steps * iterations / (t_roll + t_upd),
        "rollout_s": t_roll / iterations,
        "update_s": t_upd / iterations,
    }
    if device.startswith("cuda"):
        out.update(rollout_variants(alg, env, rollout, obs, device, iterations))
        out.update(update_variants(alg, device, iterations))
    if profile:
        out["profile"] = profile_iteration(alg, rollout, obs, device, profile)
    return out


LAUNCHES = {"cudaLaunchKernel", "cudaLaunchKernelExC", "cuLaunchKernel", "cuLaunchKernelEx", "cudaGraphLaunch"}
LAUNCHES |= {"cudaMemcpyAsync", "cudaMemsetAsync"}  # what starts device work from the host


def learner_launches(alg, env, obs) -> int:
    """The launches (kernels, copies, memsets, graph launches: CUDA runtime and driver calls, by torch.profiler) of
    the learner's part of one rollout step: ``act`` and ``process_env_step``, the env step between them not counted."""
    from torch.profiler import ProfilerActivity, profile

    count = 0
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        alg.act(obs)
    count += sum(e.name in LAUNCHES for e in prof.events())
    obs, rewards, dones, info = env.step(alg.storage.actions.select(alg.storage.time_dim, 0))
    with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
        alg.process_env_step(rewards, dones, info)
    count += sum(e.name in LAUNCHES for e in prof.events())
    alg.storage.clear()
    return count


def rollout_variants(alg, env, rollout, obs, device: str, repeats: int) -> dict:
    """Seconds per rollout and the launches of the learner's part of one step, with the learner's step recorded as
    CUDA graphs (``ppo.rollout_cuda_graph``, as configured) and eagerly, to see what the recording is worth."""
    recorded = (alg._act_step, alg._store_step)
    out = {}
    for name, steps in (("graph", recorded), ("eager", (None, None))):
        if name == "graph" and recorded[0] is None:
            continue
        alg._act_step, alg._store_step = steps
        obs = rollout(obs)  # warm-up (and the recording)
        alg.storage.clear()
        sync(device)
        t0 = time.perf_counter()
        for _ in range(repeats):
            obs = rollout(obs)
            alg.storage.clear()
        sync(device)
        out[f"rollout_s_{name}"] = (time.perf_counter() - t0) / repeats
        out[f"learner_launches_{name}"] = learner_launches(alg, env, obs)
    alg._act_step, alg._store_step = recorded
    return out


def update_variants(alg, device: str, repeats: int) -> dict:
    """Seconds per update on the last rollout's data (update() leaves the buffers as they are): again as configured,
    eagerly (ppo.cuda_graph off), to see what the recorded minibatch graph is worth, with ``ppo.update_precision``
    tfloat32 and bfloat16 (TF32 or bf16 matrix products; fp32 weights, gradients and Adam), to see what those levers
    are worth in time (their effect on the learning is not measured here), and with ``ppo.weight_grad_splits`` 1 (each
    weight gradient one reduction over the minibatch, where the default on CUDA sums 32 partial sums: the same
    gradient in another order), to see what the split is worth."""
    import dataclasses

    def timed() -> float:
        alg.update()  # warm-up (and, for the graph, the capture)
        sync(device)
        t0 = time.perf_counter()
        for _ in range(repeats):
            alg.update()
        sync(device)
        return (time.perf_counter() - t0) / repeats

    out = {"update_s_again": timed()}
    cfg = alg.pcfg
    alg.pcfg = dataclasses.replace(cfg, cuda_graph=not cfg.cuda_graph)
    out["update_s_graph" if alg.pcfg.cuda_graph else "update_s_eager"] = timed()
    for precision, key in (("tfloat32", "update_s_tf32"), ("bfloat16", "update_s_bf16")):
        alg.pcfg = dataclasses.replace(cfg, update_precision=precision)
        alg._update_step.drop()
        try:
            out[key] = timed()
        except RuntimeError as e:
            out[key] = f"failed: {e}"[:200]
    alg.pcfg = dataclasses.replace(cfg, weight_grad_splits=1)
    alg._update_step.drop()
    out["update_s_one_reduction"] = timed()
    alg.pcfg = cfg
    alg._update_step.drop()
    return out


def bench_population(
    worlds: int, size: int, iterations: int, device: str, terrain: str, sim: SimCfg, num_steps: int
) -> float:
    """env-steps/s of a population of ``size`` members sharing ``worlds`` worlds on ``sim``'s solver and collision
    settings, as the single runs' rows: the median over the diversity iterations after the first (which records the
    update's CUDA graph; the last one if ``iterations`` is 1), after one expert iteration whose v* they start from; run
    dirs in a temporary folder."""
    import tempfile

    from dominic_newton.population import Population
    from dominic_newton.presets import paper_cfg
    from dominic_newton.train_cfg import ScheduleCfg

    if worlds % size:
        raise SystemExit(f"--population: {size} does not divide --worlds {worlds}")
    with tempfile.TemporaryDirectory() as tmp:
        cfgs = []
        for k in range(size):
            cfg = paper_cfg()
            cfg.device, cfg.run_dir = device, f"{tmp}/member{k}"
            cfg.env = LocalNavEnvCfg(num_envs=worlds // size, terrain=terrain, sim=sim)
            cfg.schedule = ScheduleCfg(
                num_steps_per_env=num_steps, expert_iterations=1, warm_start_iterations=0,
                diversity_iterations=iterations, save_interval=10**6,
            )  # fmt: skip
            cfgs.append(cfg)
        rates = []  # per iteration: the expert's, then the diversity iterations'
        pop = Population(cfgs, device=device, log=False, on_iteration=lambda p, _: rates.append(p.env_steps_per_s))
        pop.learn()
        return statistics.median(rates[2:] or rates[-1:])


def bench_update(
    worlds: int, size: int, repeats: int, device: str, num_steps: int, **ppo: object
) -> tuple[float, float]:
    """Median seconds of one update, wall-clock and this process's CPU time (on a shared CPU the steadier of the
    two), in the diversity phase (every stream, the SFs and the multipliers), of a learner of ``size`` members (1: a
    single run, no member axis) on ``worlds // size`` worlds each, the paper preset's PPO (with the ``ppo`` fields
    given) and network settings, over a synthetic rollout (drawn from a generator of its own, so every learner sees
    the same data); ``repeats`` timed updates after one warm-up."""
    from dominic_newton.algo.ppo import DominicPPO
    from dominic_newton.kernels.observations import OBS_DIM
    from dominic_newton.train_cfg import DominicCfg, NetworkCfg

    if worlds % size:
        raise SystemExit(f"--population: {size} does not divide --worlds {worlds}")
    n, one, m, d = worlds // size, size == 1, 3, 3
    alg = DominicPPO(
        num_obs=OBS_DIM, num_actions=12, num_groups=m, feature_dim=d, num_envs=n, num_steps=num_steps,
        dominic=DominicCfg() if one else [DominicCfg()] * size, ppo=PPOCfg(**ppo), network=NetworkCfg(), device=device,
        seed=0 if one else list(range(size)),
    )  # fmt: skip
    gen = torch.Generator(device=device).manual_seed(0)
    lead = alg.members

    def draw(*shape):
        return torch.randn(*lead, n, *shape, generator=gen, device=device)

    def rollout():
        for _ in range(num_steps):
            alg.act(draw(OBS_DIM))
            dones = torch.rand(*lead, n, generator=gen, device=device) < 0.02
            alg.process_env_step(draw(m).abs(), dones, {"features": draw(d)})
        alg.compute_returns(draw(OBS_DIM))

    alg.finish_expert()
    alg.phase = "diversity"
    wall, cpu = [], []
    for _ in range(repeats + 1):
        rollout()
        sync(device)
        t0, c0 = time.perf_counter(), time.process_time()
        alg.update()
        sync(device)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall[1:]), statistics.median(cpu[1:])


def profile_iteration(alg, rollout, obs, device: str, path: str) -> str:
    """One more iteration under torch.profiler; the kernels by total GPU (CPU) time go to a text table at ``path``."""
    from torch.profiler import ProfilerActivity, profile

    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.startswith("cuda") else [])
    with profile(activities=acts) as prof:
        with torch.profiler.record_function("rollout"):
            rollout(obs)
            sync(device)
        with torch.profiler.record_function("update"):
            alg.update()
            sync(device)
    key = "cuda_time_total" if device.startswith("cuda") else "cpu_time_total"
    with open(path, "w") as f:
        f.write(prof.key_averages().table(sort_by=key, row_limit=40, max_name_column_width=70))
    return path


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return f"{line.split(':', 1)[1].strip()} x {os.cpu_count()}"
    except OSError:
        pass
    return platform.processor() or "cpu"


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None, help="cuda:0 where there is one, else cpu")
    p.add_argument("--worlds", type=int, nargs="+", default=None, help="world counts (GPU 1024 4096 8192, CPU 16 64)")
    p.add_argument("--terrain", default="boxes", help="terrain kind of LocalNavEnvCfg")
    p.add_argument("--steps", type=int, default=None, help="policy steps timed for (a) and (b)")
    p.add_argument("--iterations", type=int, default=None, help="training iterations timed for (c)")
    p.add_argument("--num-steps-per-env", type=int, default=48)
    p.add_argument("--contact-gap", type=float, default=None, help="SimCfg.contact_gap [m] (default: its default)")
    p.add_argument(
        "--terrain-collision",
        nargs="+",
        default=["mesh"],
        choices=TERRAIN_COLLISIONS,
        help="SimCfg.terrain_collision values, each timed at every world count",
    )
    p.add_argument("--heightfield-resolution", type=float, default=None, help="SimCfg.heightfield_resolution [m]")
    p.add_argument(
        "--ls-iterations",
        type=int,
        nargs="+",
        default=[SimCfg.ls_iterations],
        help="SimCfg.ls_iterations values (line-search iterations of the solver), each timed at every world count",
    )
    p.add_argument(
        "--solver-iterations", type=int, default=None, help="SimCfg.solver_iterations (default: its default)"
    )
    p.add_argument(
        "--contacts-per-world", type=int, default=None, help="SimCfg.contacts_per_world (default: its default)"
    )
    p.add_argument(
        "--constraints-per-world", type=int, default=None, help="SimCfg.constraints_per_world (default: its default)"
    )
    p.add_argument(
        "--box-pair-columns",
        default=None,
        help="SimCfg.box_pair_columns (default: its default): an integer, or 'all' (every collider with every box)",
    )
    p.add_argument("--skip-training", action="store_true")
    p.add_argument("--update-only", action="store_true", help="time the learner's update alone, on synthetic data")
    p.add_argument("--population", type=int, nargs="+", default=None, help="population sizes P over --worlds")
    p.add_argument(
        "--weight-grad-splits",
        type=lambda v: None if v == "default" else int(v),
        nargs="+",
        default=[None],
        help="with --update-only: PPOCfg.weight_grad_splits values to time, 'default' for its default",
    )
    p.add_argument(
        "--update-precision",
        nargs="+",
        default=["float32"],
        choices=["float32", "tfloat32", "bfloat16"],
        help="with --update-only: PPOCfg.update_precision values to time",
    )
    p.add_argument("--out", default=None, help="write the results as JSON here")
    p.add_argument(
        "--profile", default=None, help="profile one more training iteration: table to PROFILE.<worlds>.<collision>.txt"
    )
    a = p.parse_args()
    if not a.update_only and (a.weight_grad_splits != [None] or a.update_precision != ["float32"]):
        raise SystemExit(
            "--weight-grad-splits / --update-precision: settings for --update-only (the full benchmark times its own:"
            " update_s_one_reduction, update_s_tf32, update_s_bf16)"
        )
    for splits, precision in itertools.product(a.weight_grad_splits, a.update_precision):
        try:  # PPOCfg's bounds, before anything is timed: --weight-grad-splits: got 0, allowed: ...
            check_fields(PPOCfg(weight_grad_splits=splits, update_precision=precision))
        except ValueError as e:
            raise SystemExit(str(e)) from None
    device = resolve_device(a.device)
    cuda = device.startswith("cuda")
    worlds = a.worlds or ([1024, 4096, 8192] if cuda else [16, 64])
    steps = a.steps or (300 if cuda else 20)
    iterations = a.iterations or (5 if cuda else 1)
    name = torch.cuda.get_device_name(device) if cuda else cpu_name()
    sim_overrides = {
        k: v
        for k, v in (
            ("contact_gap", a.contact_gap),
            ("heightfield_resolution", a.heightfield_resolution),
            ("solver_iterations", a.solver_iterations),
            ("contacts_per_world", a.contacts_per_world),
            ("constraints_per_world", a.constraints_per_world),
        )
        if v is not None
    }
    if a.box_pair_columns is not None:
        sim_overrides["box_pair_columns"] = None if a.box_pair_columns == "all" else int(a.box_pair_columns)
    rows = []

    def keep(r: dict) -> None:
        """A measured row: printed, and the JSON rewritten (a setting that fails later keeps the rows before it)."""
        rows.append(r)
        print(json.dumps(r), flush=True)
        write_json(a.out, device, name, rows)

    if a.update_only:
        repeats = a.iterations or 7
        grid = itertools.product(worlds, a.population or [1], a.weight_grad_splits, a.update_precision)
        for n, size, splits, precision in grid:
            r = {"worlds": n, "population": size, "member_worlds": n // size, "repeats": repeats}
            r.update(weight_grad_splits=splits, update_precision=precision)
            r["update_s"], r["update_cpu_s"] = bench_update(
                n, size, repeats, device, a.num_steps_per_env, weight_grad_splits=splits, update_precision=precision
            )
            keep(r)
        print(f"\n{name} ({device}), torch {torch.__version__}: one update (diversity phase), median of {repeats}")
        print(f"{'worlds':>7} {'P':>4} {'worlds/P':>9} {'splits':>7} {'precision':>9} {'update s':>9} {'CPU s':>7}")
        for r in rows:
            line = f"{r['worlds']:>7} {r['population']:>4} {r['member_worlds']:>9}"
            line += f" {str(r['weight_grad_splits'] or 'default'):>7} {r['update_precision']:>9}"
            print(f"{line} {r['update_s']:>9.3f} {r['update_cpu_s']:>7.3f}")
        return
    if a.population:
        for n, collision, ls, size in itertools.product(worlds, a.terrain_collision, a.ls_iterations, a.population):
            sim = SimCfg(terrain_collision=collision, ls_iterations=ls, **sim_overrides)
            r = {"worlds": n, "population": size, "member_worlds": n // size, "terrain": a.terrain}
            r.update(terrain_collision=collision, ls_iterations=ls)
            r["training"] = bench_population(n, size, iterations, device, a.terrain, sim, a.num_steps_per_env)
            keep(r)
        print(f"\n{name} ({device}), terrain {a.terrain}: DOMiNiC populations, env-steps/s (ratio to P = 1)")
        print(f"{'worlds':>7} {'collision':>9} {'ls':>3} {'P':>4} {'worlds/P':>9} {'training':>18}")
        same = ("worlds", "terrain_collision", "ls_iterations")
        for r in rows:
            base = next((b["training"] for b in rows if b["population"] == 1 and all(b[k] == r[k] for k in same)), None)
            ratio = f"({r['training'] / base:4.0%})" if base else ""
            line = f"{r['worlds']:>7} {r['terrain_collision']:>9} {r['ls_iterations']:>3} {r['population']:>4}"
            print(f"{line} {r['member_worlds']:>9} {r['training']:>10.0f} {ratio}")
        return
    for n, collision, ls in itertools.product(worlds, a.terrain_collision, a.ls_iterations):
        t0 = time.perf_counter()
        sim = SimCfg(terrain_collision=collision, ls_iterations=ls, **sim_overrides)
        env = LocalNavEnv(LocalNavEnvCfg(num_envs=n, terrain=a.terrain, sim=sim), device=device)
        build_s = time.perf_counter() - t0
        if cuda:
            torch.cuda.reset_peak_memory_stats(device)
        r = {"worlds": n, "terrain": a.terrain, "contact_gap": sim.contact_gap, "build_s": round(build_s, 1)}
        r["terrain_collision"] = collision
        r["solver_iterations"], r["ls_iterations"] = sim.solver_iterations, ls
        r["contacts_per_world"], r["constraints_per_world"] = sim.capacity
        if collision == "heightfield":
            r["heightfield_resolution"] = sim.heightfield_resolution
        if collision == "boxes":
            r["box_pair_columns"] = sim.box_pair_columns
            r["shape_pairs"] = env.sim.collision.shape_pairs_max
        r.update(bench_env_step(env, steps, device))
        r["ceiling"] = bench_ceiling(env, steps)
        if not a.skip_training:
            prof = f"{a.profile}.{n}.{collision}.ls{ls}.txt" if a.profile else None
            r.update(bench_training(env, iterations, device, a.num_steps_per_env, prof))
        if cuda:
            r["peak_torch_mem_gb"] = torch.cuda.max_memory_allocated(device) / 1e9
            free, total = torch.cuda.mem_get_info(device)
            r["device_mem_used_gb"] = (total - free) / 1e9
        keep(r)
        del env
    gap = rows[0]["contact_gap"] if rows else None
    print(f"\n{name} ({device}), terrain {a.terrain}, contact gap {gap} m, env-steps/s (ratio to the raw ceiling)")
    head = (
        ("worlds", 7),
        ("collision", 17),
        ("ceiling", 12),
        ("env.step", 18),
        ("training", 18),
        ("mem GB", 8),
        ("rollout s", 10),
        ("update s", 9),
        ("ls", 4),
    )
    print(" ".join(f"{h:>{w}}" for h, w in (*head, ("limit %", 8), ("dropped %", 9))))
    for r in rows:
        c = r["ceiling"]
        tr = f"{r['training']:>10.0f} ({r['training'] / c:4.0%})" if "training" in r else f"{'-':>18}"
        mem = f"{r.get('device_mem_used_gb', float('nan')):8.2f}"
        split = f"{r['rollout_s']:10.3f} {r['update_s']:9.3f}" if "training" in r else ""
        kind = r["terrain_collision"] + (f" {r['heightfield_resolution']:g}" if "heightfield_resolution" in r else "")
        if "box_pair_columns" in r:  # the boxes: how many columns either side the pairs reach
            kind += f" {'all' if r['box_pair_columns'] is None else r['box_pair_columns']}"
        step = f"{r['env_step']:>10.0f} ({r['env_step'] / c:4.0%})"
        split = split or f"{'-':>10} {'-':>9}"
        physics = f"{r['ls_iterations']:>4} {100 * r['solver_limit_share']:8.3f} {100 * r['dropped_share']:9.3f}"
        print(f"{r['worlds']:>7} {kind:>17} {c:>12.0f} {step} {tr} {mem} {split} {physics}")
    learner = [r for r in rows if "rollout_s_eager" in r]
    if learner:
        print("\nthe learner's rollout step: launches per step and seconds per rollout, recorded / eager")
        for r in learner:
            graph = (
                "not recorded"
                if "rollout_s_graph" not in r
                else (f"{r['learner_launches_graph']:>4} launches {r['rollout_s_graph']:.3f} s")
            )
            print(f"{r['worlds']:>7} {graph} / {r['learner_launches_eager']:>4} launches {r['rollout_s_eager']:.3f} s")


def write_json(path: str | None, device: str, name: str, rows: list[dict]) -> None:
    if path:
        with open(path, "w") as f:
            json.dump({"device": device, "name": name, "python": sys.version.split()[0], "results": rows}, f, indent=1)


if __name__ == "__main__":
    main()
