"""Sim-to-sim: the same Solo12, task and policy in MuJoCo C (the ``mujoco`` package) beside Newton (MuJoCo Warp).

The MuJoCo scene is built from the same URDF by MuJoCo's own URDF importer (``MjSpec``; visuals and STL colliders
dropped, fixed joints fused, a free joint on the base), with the colliders of ``Solo12.colliders()``, the joint
armature of ``Solo12Cfg`` and the terrain's ground and boxes as MuJoCo primitives (a plane and boxes: the evaluation
terrain is exactly that). Solver settings mirror ``Solo12Sim``'s ``SolverMuJoCo`` (Newton solver, implicitfast, the
run's solver and line-search iterations from its ``SimCfg``, pyramidal cone) and its contact parameters (solref 0.02
1, the default solimp, friction 1 / 0.005 / 0.0001, contacts from zero distance on).

``MujocoSolo12`` runs N independent worlds (one ``MjData`` each) behind the part of ``LocalNavEnv``'s interface that
the evaluation rollouts use (``reset_to``, ``step``, ``base_pos_w``, ``base_quat_w``), so one
``dominic_newton.evaluation.SkillEvaluator`` drives both simulators with the same code (``evaluate(env=...)``).
Control and observation are written out again here in NumPy, from the same constants: target = clamp(q0 + 0.25 a),
the 15 ms (3 physics steps) actuator delay, PD torques tau = clamp(kp (q* - q) - kd qd, +-2.5) applied as joint
forces every 5 ms, and the 171 observation entries including the 11 x 11 height scan (``mj_ray`` against the
terrain geoms). No observation noise and no rewards: the comparison is of motion, between deterministic runs.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import torch

from dominic_newton.evaluation.reports import text_table
from dominic_newton.kernels.height_scan import OFF_TERRAIN_HEIGHT, scan_offsets
from dominic_newton.kernels.observations import OBS_DIM, OBS_SLICES
from dominic_newton.terrains.geometry import BOX_SIDES, side_counts

__all__ = ["SIM2SIM_SCENE", "SIMULATORS", "MujocoSolo12", "format_comparison", "solo12_mjspec"]

TERRAIN_GROUP = 2
"""MuJoCo geom group of the terrain (the height scan's rays see this group only)."""
ROBOT_GROUP = 3
"""MuJoCo geom group of the robot's colliders."""

# contact parameters of Newton's SolverMuJoCo for these shapes (its converted model's geom_* values)
CONTACT_SOLREF = (0.02, 1.0)
CONTACT_SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)
CONTACT_FRICTION_TORSION_ROLL = (0.005, 0.0001)


SIM2SIM_SCENE = dict(observation_noise=False, friction_range=(1.0, 1.0), added_mass_range=(0.0, 0.0))
"""``LocalNavEnvCfg`` fields of the Newton side of the comparison, on top of the evaluation scene
(``dominic_newton.evaluation.evaluation_env_cfg``): no observation noise and no domain randomisation (friction 1, no
added mass), as the MuJoCo scene is."""

SIMULATORS: dict[str, str] = {"mujoco": "MuJoCo", "newton": "Newton"}
"""The compared simulators: report key -> name in the table."""


def _urdf_without_meshes(urdf_path) -> str:
    """The URDF's text without visuals and collision meshes, with MuJoCo's compiler options for it."""
    root = ET.parse(urdf_path).getroot()
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    mj = ET.SubElement(root, "mujoco")
    # fusestatic: the feet (fixed joints) join the lower legs, as Newton's collapse_fixed_joints does
    ET.SubElement(mj, "compiler", fusestatic="true", discardvisual="true", balanceinertia="false")
    return ET.tostring(root, encoding="unicode")


def solo12_mjspec(
    robot, terrain, *, sim_dt: float, solver_iterations: int, ls_iterations: int, friction: float = 1.0
) -> mujoco.MjSpec:
    """The MuJoCo scene: Solo12 from its URDF with ``robot.colliders()``, on ``terrain``'s ground and boxes.

    Args:
        robot: the ``Solo12`` (URDF, colliders, armature).
        terrain: a ``Terrain`` made of a flat ground at z = 0 and ``terrain.boxes`` (all terrains here are).
        sim_dt: physics step [s].
        solver_iterations: Newton solver iterations per step (``SimCfg.solver_iterations``).
        ls_iterations: line-search iterations per solver iteration (``SimCfg.ls_iterations``).
        friction: sliding friction of every collider (MuJoCo takes the larger of the two geoms').
    """
    spec = mujoco.MjSpec.from_string(_urdf_without_meshes(robot.urdf_path))
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE  # the URDF's inertials only
    opt = spec.option
    opt.timestep = sim_dt
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    opt.iterations = solver_iterations
    opt.ls_iterations = ls_iterations
    opt.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    opt.impratio = 1.0
    base = spec.body("base_link")
    base.add_freejoint()
    for name in robot.joint_names:
        spec.joint(name).armature = robot.cfg.armature
    kinds = {"box": mujoco.mjtGeom.mjGEOM_BOX, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE}
    contact = dict(
        condim=3,
        solref=CONTACT_SOLREF,
        solimp=CONTACT_SOLIMP,
        friction=(friction, *CONTACT_FRICTION_TORSION_ROLL),
        margin=0.0,
        gap=0.0,
    )
    for c in robot.colliders():
        size = list(c.size) + [0.0] * (3 - len(c.size))
        spec.body(c.link).add_geom(
            name=c.label,
            type=kinds.get(c.kind, mujoco.mjtGeom.mjGEOM_SPHERE),
            size=size,
            pos=c.pos,
            group=ROBOT_GROUP,
            contype=1,
            conaffinity=0,  # colliders meet the terrain only (robot-robot pairs need conaffinity on one side)
            **contact,
        )
    (xmin, ymin), (xmax, ymax) = terrain.bounds
    terrain_geom = dict(group=TERRAIN_GROUP, contype=0, conaffinity=1, **contact)
    spec.worldbody.add_geom(
        name="ground",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[0.5 * (xmax - xmin), 0.5 * (ymax - ymin), 1.0],
        pos=[0.5 * (xmin + xmax), 0.5 * (ymin + ymax), 0.0],
        **terrain_geom,
    )
    for k, (cx, cy, cz, sx, sy, sz, yaw) in enumerate(np.asarray(terrain.boxes, np.float64)):
        spec.worldbody.add_geom(
            name=f"box_{k}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5 * sx, 0.5 * sy, 0.5 * sz],
            pos=[cx, cy, cz],
            quat=[math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)],
            **terrain_geom,
        )
    return spec


class MujocoSolo12:
    """N Solo12 worlds in MuJoCo C with LocalNavEnv's control, timing and observation (module docstring).

    ``reset_to`` and ``step`` take and return CPU torch tensors like ``LocalNavEnv``'s; ``step`` returns
    ``(obs [N, 171], rewards [N, 0], dones [N], info)`` with ``info["target_distance"] [N]`` [m],
    ``info["time_outs"]`` and ``info["features"] [N, 0]``. A world that is done is not reset (rollouts end there).

    Args:
        env_cfg: the ``LocalNavEnvCfg`` whose control, timing, clips and termination to follow (its noise is not
            applied).
        robot: the ``Solo12``.
        terrain: the ``Terrain`` (ground and boxes).
        num_worlds: N.
        friction: sliding friction of the colliders.
    """

    num_reward_groups = 0
    feature_dim = 0

    def __init__(self, env_cfg, robot, terrain, *, num_worlds: int, friction: float = 1.0):
        if not (isinstance(num_worlds, int) and num_worlds >= 1):
            raise ValueError(f"num_worlds={num_worlds!r}: allowed an integer >= 1")
        self.cfg = env_cfg
        self.robot = robot
        self.terrain = terrain
        sim = env_cfg.sim
        self.spec = solo12_mjspec(
            robot,
            terrain,
            sim_dt=env_cfg.sim_dt,
            solver_iterations=sim.solver_iterations,
            ls_iterations=sim.ls_iterations,
            friction=friction,
        )
        self.model = self.spec.compile()
        self.data = [mujoco.MjData(self.model) for _ in range(num_worlds)]
        self.num_envs = num_worlds
        self.num_obs = OBS_DIM
        self.num_actions = len(robot.joint_names)
        self.max_episode_length = env_cfg.max_episode_length
        self.step_dt = env_cfg.step_dt
        self.device = torch.device("cpu")
        m = self.model
        self.base_body = m.body("base_link").id
        self.body_names = [m.body(i).name for i in range(1, m.nbody)]
        self._qadr = np.array([m.jnt_qposadr[m.joint(n).id] for n in robot.joint_names])
        self._dadr = np.array([m.jnt_dofadr[m.joint(n).id] for n in robot.joint_names])
        self._q0 = np.array(robot.default_q)
        self._clamp = np.array(robot.target_clamp)
        self._offsets = scan_offsets().astype(np.float64)  # the env's grid
        self._z_top = float(terrain.max_height) + 10.0  # as the env's ray casts
        self._groups = np.zeros(6, np.uint8)
        self._groups[TERRAIN_GROUP] = 1
        self._geomid = np.zeros(1, np.int32)
        n, j = num_worlds, self.num_actions
        self._target_prev = np.tile(self._q0, (n, 1))
        self._target_curr = np.tile(self._q0, (n, 1))
        self._last_actions = np.zeros((n, j))
        self._target_pos = np.zeros((n, 3))
        self._target_yaw = np.zeros(n)
        self._episode_step = np.zeros(n, np.int64)

    def mjcf(self) -> str:
        """The scene as MJCF text (MuJoCo's own writer)."""
        return self.spec.to_xml()

    # -- the LocalNavEnv interface of the rollouts ---------------------------------------------------------------
    @property
    def base_pos_w(self) -> torch.Tensor:
        """[N, 3] base positions [m]."""
        return torch.tensor(np.stack([d.qpos[0:3] for d in self.data]), dtype=torch.float32)

    @property
    def base_quat_w(self) -> torch.Tensor:
        """[N, 4] base orientations, (x, y, z, w) as in Newton."""
        return torch.tensor(np.stack([d.qpos[[4, 5, 6, 3]] for d in self.data]), dtype=torch.float32)

    def reset_to(self, base_pos_w, base_yaw, target_pos_w, target_yaw) -> torch.Tensor:
        """Place every world as ``LocalNavEnv.reset_to`` does: level base at rest with the given yaw, default joints
        at rest, no previous action, clock 0. Returns the observation [N, 171]."""
        pos, yaw = np.asarray(base_pos_w, np.float64), np.asarray(base_yaw, np.float64)
        self._target_pos[:] = np.asarray(target_pos_w, np.float64)
        self._target_yaw[:] = np.asarray(target_yaw, np.float64)
        for w, d in enumerate(self.data):
            mujoco.mj_resetData(self.model, d)
            d.qpos[0:3] = pos[w]
            d.qpos[3:7] = (math.cos(0.5 * yaw[w]), 0.0, 0.0, math.sin(0.5 * yaw[w]))
            d.qpos[self._qadr] = self._q0
            mujoco.mj_forward(self.model, d)
        self._target_prev[:] = self._q0
        self._target_curr[:] = self._q0
        self._last_actions[:] = 0.0
        self._episode_step[:] = 0
        return self._observations()

    def step(self, actions: torch.Tensor):
        """One policy step: decimation physics steps of PD control with the actuator delay (module docstring)."""
        cfg, rc = self.cfg, self.cfg.robot
        a = np.asarray(actions.detach().cpu(), np.float64)
        a = np.clip(np.where(np.isfinite(a), a, 0.0), -cfg.action_clip, cfg.action_clip)
        self._last_actions[:] = a
        self._target_prev[:] = self._target_curr
        self._target_curr[:] = np.clip(self._q0 + rc.action_scale * a, -self._clamp, self._clamp)
        for w, d in enumerate(self.data):
            for s in range(cfg.decimation):
                # the new target acts from physics step actuator_delay_substeps on, the previous one before
                q_star = self._target_prev[w] if s < rc.actuator_delay_substeps else self._target_curr[w]
                tau = rc.kp * (q_star - d.qpos[self._qadr]) - rc.kd * d.qvel[self._dadr]
                d.qfrc_applied[self._dadr] = np.clip(tau, -rc.torque_limit, rc.torque_limit)
                mujoco.mj_step(self.model, d)
        self._episode_step += 1
        pos = np.stack([d.qpos[0:3] for d in self.data])
        finite = np.array([np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() for d in self.data])
        ground = np.array([self._terrain_height(p[0], p[1], d) for p, d in zip(pos, self.data, strict=True)])
        fell = ~finite | (pos[:, 2] < ground + cfg.min_base_height)
        time_outs = (self._episode_step >= self.max_episode_length) & ~fell
        info = dict(
            target_distance=torch.tensor(np.linalg.norm(self._target_pos - pos, axis=1), dtype=torch.float32),
            time_outs=torch.tensor(time_outs),
            features=torch.zeros(self.num_envs, 0),
        )
        dones = torch.tensor(fell | time_outs)
        return self._observations(), torch.zeros(self.num_envs, 0), dones, info

    # -- observation -----------------------------------------------------------------------------------------
    def _terrain_height(self, x: float, y: float, d) -> float:
        """Height of the terrain's top below (x, y): a ray cast straight down from z_top onto the terrain geoms."""
        dist = mujoco.mj_ray(
            self.model, d, np.array([x, y, self._z_top]), np.array([0.0, 0.0, -1.0]), self._groups, 1, -1, self._geomid
        )
        return self._z_top - dist if dist >= 0.0 else OFF_TERRAIN_HEIGHT

    def _observations(self) -> torch.Tensor:
        out = np.zeros((self.num_envs, OBS_DIM))
        s = OBS_SLICES
        T = float(self.max_episode_length)
        for w, d in enumerate(self.data):
            o = out[w]
            R = d.xmat[self.base_body].reshape(3, 3)  # base to world
            p = d.qpos[0:3]
            qw, qx, qy, qz = d.qpos[3:7]
            yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            o[slice(*s["base_lin_vel"])] = R.T @ d.qvel[0:3]  # MuJoCo: world-frame velocity of the base origin (= COM)
            o[slice(*s["base_ang_vel"])] = d.qvel[3:6]  # MuJoCo: already in the base frame
            o[slice(*s["joint_pos"])] = d.qpos[self._qadr] - self._q0
            o[slice(*s["joint_vel"])] = d.qvel[self._dadr]
            o[slice(*s["projected_gravity"])] = R.T @ np.array([0.0, 0.0, -1.0])
            c, sn = math.cos(yaw), math.sin(yaw)
            xs = p[0] + c * self._offsets[:, 0] - sn * self._offsets[:, 1]
            ys = p[1] + sn * self._offsets[:, 0] + c * self._offsets[:, 1]
            o[slice(*s["height_scan"])] = [self._terrain_height(x, y, d) - p[2] for x, y in zip(xs, ys, strict=True)]
            o[slice(*s["last_actions"])] = self._last_actions[w]
            dx = self._target_pos[w] - p
            o[slice(*s["target_pos"])] = (c * dx[0] + sn * dx[1], -sn * dx[0] + c * dx[1], dx[2])
            err = self._target_yaw[w] - yaw
            o[slice(*s["yaw_error"])] = math.atan2(math.sin(err), math.cos(err))
            o[slice(*s["remaining_time"])] = (T - self._episode_step[w]) / T
        return torch.tensor(np.clip(out, -self.cfg.obs_clip, self.cfg.obs_clip), dtype=torch.float32)


def format_comparison(skills: list[dict]) -> str:
    """The comparison as a plain text table (``evaluation.text_table``), one line per skill and simulator and one per
    simulator for all skills. ``skills``: the report's rows, ``{"skill": z, "max_path_gap": [m], <sim>:
    {"success_rate", "final_distance" [m], "falls", "sides": [E] box sides}}`` for every key of :data:`SIMULATORS`.
    Columns: ``success`` (share of the episodes that ended within the reach radius), ``dist`` (mean final distance
    [m]), ``falls`` (episodes that ended early), the episodes that passed the box ``over`` / ``left`` / ``right`` /
    ``none``, ``gap`` (the largest distance between the two simulators' base paths [m], on the skill's first line)."""
    header = ["skill", "sim", "success", "dist", "falls", *BOX_SIDES, "gap"]

    def cells(name: str, sim: str, success: float, dist: float, falls: int, sides: dict, gap: str) -> list[str]:
        return [name, sim, f"{100 * success:.0f}%", f"{dist:.2f}", str(falls), *map(str, sides.values()), gap]

    rows, footer = [], []
    for row in skills:
        for k, (key, sim) in enumerate(SIMULATORS.items()):
            r = row[key]
            gap = f"{row['max_path_gap']:.3f}" if k == 0 else ""
            sides = side_counts(r["sides"])
            rows.append(cells(str(row["skill"]), sim, r["success_rate"], r["final_distance"], r["falls"], sides, gap))
    for k, (key, sim) in enumerate(SIMULATORS.items()):
        r = [row[key] for row in skills]
        gap = f"{max(row['max_path_gap'] for row in skills):.3f}" if k == 0 else ""
        success, dist = np.mean([x["success_rate"] for x in r]), np.mean([x["final_distance"] for x in r])
        sides = side_counts(s for x in r for s in x["sides"])
        footer.append(cells("all", sim, success, dist, sum(x["falls"] for x in r), sides, gap))
    tight = range(5, 5 + len(BOX_SIDES))
    return text_table(header, rows, footer=footer, tight=tight, labels=2)
