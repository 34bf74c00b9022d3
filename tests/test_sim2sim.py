"""Sim-to-sim (``dominic_newton.sim2sim``, ``examples/sim2sim.py``): MuJoCo C against Newton on the evaluation box."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

from dominic_newton.env import LocalNavEnvCfg
from dominic_newton.evaluation import evaluation_env_cfg, yaw_from_quat_xyzw
from dominic_newton.kernels.observations import OBS_SLICES
from dominic_newton.sim2sim import SIM2SIM_SCENE, MujocoSolo12, format_comparison
from dominic_newton.terrains.geometry import BOX_SIDES

ROOT = Path(__file__).resolve().parents[1]
# two worlds near the box, one head-on, one yawed so that its scan covers the box's corner and the ground
PLACEMENT = (
    torch.tensor([[-1.75, 0.0, 0.4], [-1.0, 0.5, 0.4]]),
    torch.tensor([0.0, 0.7]),
    torch.tensor([[1.75, 0.0, 0.25], [1.75, 0.0, 0.25]]),
    torch.tensor([0.0, 0.0]),
)

# the open-loop test: both worlds on open ground in front of the box, facing it
OPEN_LOOP_PLACEMENT = (
    torch.tensor([[-1.75, 0.0, 0.4], [-1.75, 1.0, 0.4]]),
    torch.tensor([0.0, 0.0]),
    PLACEMENT[2],
    PLACEMENT[3],
)


@pytest.fixture(scope="module")
def sims():
    """(Newton env, MuJoCo worlds) of the same 2-world evaluation scene."""
    from dominic_newton.env import LocalNavEnv

    cfg = evaluation_env_cfg(LocalNavEnvCfg(), 2, **SIM2SIM_SCENE)
    newton = LocalNavEnv(cfg, device="cpu")
    return newton, MujocoSolo12(cfg, newton.robot, newton.terrain, num_worlds=2)


def test_mujoco_scene_matches_newtons_mujoco_model(sims):
    """Our MJCF against the MuJoCo model Newton's SolverMuJoCo converts its own model into (same bodies, joints,
    colliders, contact and solver parameters, inertias)."""
    newton, mj = sims
    ours, theirs = mj.model, newton.sim.solver.mj_model
    names = [ours.body(i).name for i in range(1, ours.nbody)]
    assert names == [theirs.body(i).name.removeprefix("solo_") for i in range(1, theirs.nbody)]
    np.testing.assert_allclose(ours.body_mass, theirs.body_mass, rtol=1e-6)
    np.testing.assert_allclose(ours.body_mass.sum(), newton.sim.robot_mass, rtol=1e-6)
    np.testing.assert_allclose(ours.body_pos, theirs.body_pos, atol=1e-6)
    np.testing.assert_allclose(ours.body_ipos, theirs.body_ipos, atol=1e-6)
    np.testing.assert_allclose(ours.dof_armature, theirs.dof_armature, atol=1e-7)
    np.testing.assert_allclose(ours.jnt_axis, theirs.jnt_axis, atol=1e-7)
    legs = [i for i, n in enumerate(names, start=1) if n.endswith("LOWER_LEG")]
    # base_link's principal axes come out in another order; the rest match axis for axis
    np.testing.assert_allclose(np.sort(ours.body_inertia), np.sort(theirs.body_inertia), rtol=1e-5)
    # The lower legs carry the fixed foot link. MuJoCo fuses it about the merged COM, as the parallel-axis sum here
    # does (1.49e-4 kg m^2 about the leg's long axes). Newton 1.8's collapse_fixed_joints alone keeps the leg's own
    # tensor and adds the foot's shifted to the lower-leg frame origin (the knee), not to the merged COM: 1.20e-4 +
    # 1.78e-4 = 2.99e-4 (the pattern a review of newton PR #2692 points out); Solo12Sim writes the fused values over it.
    m1, c1 = 0.03070001, np.array([0.0, 0.00787644, -0.08928215])
    i1 = np.array([[1.2024e-4, 0.0, 0.0], [0.0, 1.2029e-4, 3.05e-6], [0.0, 3.05e-6, 2.16e-6]])
    m2, c2, i2 = 0.00693606, np.array([0.0, 0.008, -0.16 + 0.00035767]), np.diag([5.7e-7, 8.4e-7, 5.3e-7])
    c = (m1 * c1 + m2 * c2) / (m1 + m2)
    shift = lambda m, d: m * (d @ d * np.eye(3) - np.outer(d, d))  # noqa: E731
    fused = np.linalg.eigvalsh(i1 + shift(m1, c1 - c) + i2 + shift(m2, c2 - c))
    for i in legs:
        np.testing.assert_allclose(np.sort(ours.body_inertia[i]), fused, rtol=1e-5)
        np.testing.assert_allclose(np.sort(theirs.body_inertia[i]), fused, rtol=1e-5)
    robot = lambda m: [g for g in range(m.ngeom) if m.geom_bodyid[g] > 0]  # noqa: E731
    g_ours, g_theirs = robot(ours), robot(theirs)
    assert len(g_ours) == len(g_theirs) == 13
    np.testing.assert_array_equal(ours.geom_type[g_ours], theirs.geom_type[g_theirs])
    used = {
        int(mujoco.mjtGeom.mjGEOM_BOX): 3,
        int(mujoco.mjtGeom.mjGEOM_CAPSULE): 2,
        int(mujoco.mjtGeom.mjGEOM_SPHERE): 1,
    }
    for a, b in zip(g_ours, g_theirs, strict=True):  # the size entries a geom type reads
        k = used[int(ours.geom_type[a])]
        np.testing.assert_allclose(ours.geom_size[a, :k], theirs.geom_size[b, :k], atol=1e-7)
    np.testing.assert_allclose(ours.geom_pos[g_ours], theirs.geom_pos[g_theirs], atol=1e-7)
    np.testing.assert_allclose(ours.geom_friction[g_ours], theirs.geom_friction[g_theirs], rtol=1e-6)
    np.testing.assert_allclose(ours.geom_solref[g_ours], theirs.geom_solref[g_theirs], rtol=1e-6)
    np.testing.assert_allclose(ours.geom_solimp[g_ours], theirs.geom_solimp[g_theirs], rtol=1e-6)
    for field in ("integrator", "solver", "iterations", "ls_iterations", "cone", "impratio"):
        assert getattr(ours.opt, field) == getattr(theirs.opt, field), field
    assert ours.opt.timestep == newton.cfg.sim_dt


def test_mujoco_scene_takes_the_runs_solver_iterations(sims):
    """A run trained with other solver settings (``--env.sim.solver-iterations``, ``--env.sim.ls-iterations``) is
    replayed in MuJoCo with its own, not the defaults: the iterations reach ``mjOption`` as they reach
    ``SolverMuJoCo``."""
    newton, _ = sims
    sim = dataclasses.replace(newton.cfg.sim, solver_iterations=20, ls_iterations=50)
    cfg = dataclasses.replace(newton.cfg, sim=sim)
    opt = MujocoSolo12(cfg, newton.robot, newton.terrain, num_worlds=1).model.opt
    assert (opt.iterations, opt.ls_iterations) == (20, 50)


def test_observation_matches_newton_after_placement(sims):
    newton, mj = sims
    obs_n, obs_m = newton.reset_to(*PLACEMENT), mj.reset_to(*PLACEMENT)
    torch.testing.assert_close(obs_m, obs_n, atol=1e-5, rtol=0)
    # not a vacuous match: world 1's scan sees the box top (0.2 m) and the ground, world 0's the ground only
    h0, h1 = OBS_SLICES["height_scan"]
    heights = obs_m[:, h0:h1] + 0.4
    assert torch.allclose(heights[0], torch.zeros(121), atol=1e-5)
    assert {round(h, 3) for h in heights[1].tolist()} == {0.0, 0.2}
    yaw = OBS_SLICES["yaw_error"][0]
    assert obs_m[1, yaw] == pytest.approx(-0.7, abs=1e-6)


def trot(steps: int, dt: float) -> torch.Tensor:
    """A 2 Hz open-loop trot [steps, 12]: the diagonal pairs (FL, HR) and (FR, HL) swing the thighs (HFE, +-1) in
    antiphase and lift the knees (KFE) during the forward half of their swing."""
    t = torch.arange(steps, dtype=torch.float32) * dt
    a = torch.zeros(steps, 12)
    for leg in range(4):  # FL, FR, HL, HR
        phase = 2 * math.pi * 2.0 * t + (0.0 if leg in (0, 3) else math.pi)
        a[:, 3 * leg + 1] = torch.sin(phase)
        a[:, 3 * leg + 2] = 1.5 * torch.cos(phase).clamp(min=0.0) * (1.0 if leg < 2 else -1.0)
    return a


def base_trajectory(env, actions: torch.Tensor, placement: tuple) -> tuple[np.ndarray, np.ndarray]:
    """Open loop: place every world (``placement`` = ``reset_to``'s four arguments), apply ``actions [T, N, 12]``
    and return the base positions [T + 1, N, 3] [m] and yaws [T + 1, N] [rad] (the placement first). Works on a
    ``LocalNavEnv`` and on a ``MujocoSolo12`` alike."""
    env.reset_to(*placement)
    pos, quat = [env.base_pos_w.clone()], [env.base_quat_w.clone()]
    for a in actions:
        env.step(a)
        pos.append(env.base_pos_w.clone())
        quat.append(env.base_quat_w.clone())
    pos_np = torch.stack(pos).cpu().numpy().astype(np.float64)
    return pos_np, yaw_from_quat_xyzw(torch.stack(quat).cpu().numpy().astype(np.float64))


def test_open_loop_base_trajectory_matches_newton(sims):
    """2 s of the same actions after a drop from 0.4 m: world 0 holds the default pose, world 1 trots in place
    (``trot``) and turns by up to 0.15 rad. Tolerance over the whole 2 s: 2 cm on the base position, 0.05 rad on the
    yaw. Measured here: 0.7 mm (standing) and 4.0 mm, 12 mrad (trot; 5.4 mm and 19 mrad with Newton's lower legs at
    twice their inertia, see the scene test). The gap grows with the gait's vigour (with that inertia: a 3 Hz
    trot 2.4 cm, 42 mrad; a violent one 20 cm after 2 s): open-loop contact sequences diverge. Its sources, as far as
    found: the contact models (Newton's collision pipeline against the terrain mesh, MuJoCo's native sphere / capsule
    / box against a plane and a box) and float32 against float64."""
    newton, mj = sims
    steps = 100
    actions = torch.zeros(steps, 2, 12)
    actions[:, 1] = trot(steps, newton.step_dt)
    pos_n, yaw_n = base_trajectory(newton, actions, OPEN_LOOP_PLACEMENT)
    pos_m, yaw_m = base_trajectory(mj, actions, OPEN_LOOP_PLACEMENT)
    gap = np.linalg.norm(pos_n - pos_m, axis=-1)
    assert gap.max() < 0.02, f"base position gap {gap.max(axis=0)} m"
    assert np.abs(yaw_n - yaw_m).max() < 0.05, f"yaw gap {np.abs(yaw_n - yaw_m).max(axis=0)} rad"
    # what is compared moved: both fell about 0.2 m onto their feet, world 1 stepped about and turned
    assert np.all(pos_m[0, :, 2] - pos_m[:, :, 2].min(axis=0) > 0.18)
    assert np.linalg.norm(np.diff(pos_m[:, 1, :2], axis=0), axis=-1).sum() > 0.05
    assert np.abs(yaw_m[:, 1] - yaw_m[0, 1]).max() > 0.08


def test_sim2sim_script_on_a_smoke_run(smoke_run, tmp_path):
    script = ROOT / "examples" / "sim2sim.py"
    out = tmp_path / "s2s"
    env = {**os.environ, "COLUMNS": "200"}
    cmd = [sys.executable, str(script), str(smoke_run), "--steps", "20", "--out-dir", str(out)]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    lines = res.stdout.splitlines()
    header = next(line for line in lines if line.startswith("skill "))
    assert header.split() == ["skill", "sim", "success", "dist", "falls", *BOX_SIDES, "gap"]
    table = lines[lines.index(header) : lines.index(header) + 1 + 4 + 1 + 2]  # header, 2 skills x 2 sims, rule, all
    labels = [line.split()[:2] for line in table[1:5] + table[6:]]
    assert labels == [[z, sim] for z in ("0", "1", "all") for sim in ("MuJoCo", "Newton")]
    assert table[5] == "-" * len(header)
    assert max(len(line) for line in table) <= 80
    report = json.loads((out / "sim2sim.json").read_text())
    assert report["steps"] == 20 and len(report["skills"]) == 2
    for row in report["skills"]:
        for sim in ("mujoco", "newton"):
            assert row[sim]["final_distance"] == pytest.approx(3.5, abs=0.3)  # a smoke policy stands about
        assert row["max_path_gap"] < 0.05
    model = mujoco.MjModel.from_xml_string((out / "scene.xml").read_text())
    assert model.nbody == 14 and model.nu == 0 and model.opt.timestep == 0.005
    verify = subprocess.run(
        [Path(sys.executable).with_name("rerun"), "rrd", "verify", out / "sim2sim.rrd"], capture_output=True
    )
    assert verify.returncode == 0, verify.stderr
    bad = subprocess.run(cmd[:3] + ["--steps", "0"], capture_output=True, text=True, timeout=600, env=env)
    assert bad.returncode == 2
    assert bad.stderr.strip() == "sim2sim.py: error: --steps: got 0, allowed: an integer in [1, 300]"


def test_comparison_table_is_plain_text_and_cuts_nothing():
    """12 seeds per skill (two-digit counts), every side taken: each cell whole, within 80 columns."""
    sides = ["over"] * 5 + ["left"] * 4 + ["right"] * 2 + ["none"]
    skills = [
        {
            "skill": z,
            "max_path_gap": 0.5 + z,
            "mujoco": dict(success_rate=1.0, final_distance=12.345, falls=12, sides=sides),
            "newton": dict(success_rate=0.25, final_distance=0.1, falls=0, sides=sides[::-1]),
        }
        for z in range(10)
    ]
    lines = format_comparison(skills).splitlines()
    assert len(lines) == 1 + 20 + 1 + 2 and max(len(line) for line in lines) <= 80
    assert lines[0].split() == ["skill", "sim", "success", "dist", "falls", *BOX_SIDES, "gap"]
    assert lines[1].split() == ["0", "MuJoCo", "100%", "12.35", "12", "5", "4", "2", "1", "0.500"]
    assert lines[2].split() == ["0", "Newton", "25%", "0.10", "0", "5", "4", "2", "1"]  # the gap once per skill
    assert lines[-2].split() == ["all", "MuJoCo", "100%", "12.35", "120", "50", "40", "20", "10", "9.500"]
    assert lines[-1].split() == ["all", "Newton", "25%", "0.10", "0", "50", "40", "20", "10"]
