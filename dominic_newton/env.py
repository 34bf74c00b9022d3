"""Solo12 position-based local navigation (Rudin et al. 2022; the paper's task) as a batched Newton simulation.

``LocalNavEnv`` owns the task: actions to PD torques with the actuator delay, the reward groups, terminations,
masked resets, the curriculum, domain randomisation and the observation, all as Warp kernels on the sim's device.
Torch sees every buffer through zero-copy views made once; ``step`` copies the actions in, runs one recorded
sequence of launches (a CUDA graph on GPUs) and copies the outputs out, with no host synchronisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
import torch
import warp as wp

from dominic_newton.kernels import control as kcontrol
from dominic_newton.kernels import features as kfeatures
from dominic_newton.kernels import observations as kobs
from dominic_newton.kernels import resets as kresets
from dominic_newton.kernels import rewards as krewards
from dominic_newton.terrains import TERRAIN_KINDS, Terrain, build_terrain, make_terrain_cfg
from dominic_newton.terrains.curriculum import CURRICULUM_DOWN_DISTANCE, CURRICULUM_UP_DISTANCE

from .robot import Solo12, Solo12Cfg
from .sim import Solo12Sim

__all__ = ["FEATURE_KINDS", "LocalNavEnv", "LocalNavEnvCfg", "resolve_device"]

FEATURE_KINDS = tuple(kfeatures.FEATURE_DIMS)
SCAN_POINTS_PER_SIDE = 11
SCAN_SPACING = 0.1


@dataclass(kw_only=True)
class LocalNavEnvCfg:
    """The local-navigation task (SPEC.md, "Task"). Units SI; times in seconds."""

    num_envs: int = 4096
    """Number of simulated worlds (one robot each), >= 1."""
    terrain: str = "boxes"
    """Terrain kind: flat, barrier, boxes, mixed (barrier and box columns) or eval_box (the 1.4 m evaluation box)."""
    terrain_rows: int | None = None
    """Difficulty rows of the tile grid; None takes the kind's preset (20, or 1 for flat / eval_box)."""
    terrain_cols: int | None = None
    """Columns (tile types) of the grid; None takes the kind's preset (5, or 1 for flat / eval_box)."""
    terrain_seed: int = 0
    """Seed of the terrain generator, >= 0."""
    features: str = "velocity_direction"
    """Diversity features phi(s): velocity_direction (3) or velocity_joints (15)."""
    seed: int = 0
    """Seed of resets, noise, pushes and domain randomisation, >= 0."""
    sim_dt: float = 0.005
    """Physics step [s], in (0, 0.02]."""
    decimation: int = 4
    """Physics steps per policy step, an even number in [2, 16] (even: the state double buffer ends where it began)."""
    episode_length_s: float = 6.0
    """Fixed episode length [s] (300 policy steps at 50 Hz)."""
    task_window_s: float = 1.0
    """The task reward is given only during the last task_window_s of the episode [s]."""
    random_episode_start: bool = True
    """Spread the first episodes over the horizon (random initial clock) so a batch mixes episode phases."""
    robot: Solo12Cfg = field(default_factory=Solo12Cfg)
    """Solo12's physical parameters."""

    observation_noise: bool = True
    """Add uniform sensor noise to the observation."""
    noise_lin_vel: float = 0.2
    """Noise half-width on the base linear velocity [m/s]."""
    noise_ang_vel: float = 0.2
    """Noise half-width on the base angular velocity [rad/s]."""
    noise_joint_pos: float = 0.05
    """Noise half-width on joint positions [rad]."""
    noise_joint_vel: float = 0.5
    """Noise half-width on joint velocities [rad/s]."""
    noise_gravity: float = 0.1
    """Noise half-width on the projected gravity."""
    noise_heights: float = 0.02
    """Noise half-width on the height scan [m]."""
    noise_command: float = 0.05
    """Noise half-width on the target position and yaw error."""
    obs_clip: float = 100.0
    """Observations are clipped to +-obs_clip."""
    action_clip: float = 100.0
    """Actions are clipped to +-action_clip before scaling."""

    friction_range: tuple[float, float] = (0.5, 1.5)
    """Friction coefficient of each world's robot, drawn once per world from U[lo, hi]."""
    added_mass_range: tuple[float, float] = (-0.5, 0.5)
    """Mass added to each world's base [kg], drawn once per world from U[lo, hi]."""
    push_interval_s: float = 2.0
    """Random base velocity kick every push_interval_s of an episode [s]; 0 disables pushes."""
    push_lin_vel: float = 0.5
    """Push half-width on the planar base velocity [m/s]."""
    push_ang_vel: float = 0.5
    """Push half-width on the base angular velocity [rad/s]."""

    spawn_xy: float = 2.0
    """Spawn square half-width around the tile centre [m]."""
    joint_pos_noise: float = 0.5
    """Joint angles at reset: default +- this [rad]."""
    joint_vel_noise: float = 0.5
    """Joint velocities at reset: +- this [rad/s]."""
    target_radius: tuple[float, float] = (1.0, 4.0)
    """The target lies on a ring of these radii around the spawn [m]."""
    target_height: float = 0.25
    """Target height above the terrain [m]: Solo12's nominal base height, so |x*_b| measures a reachable pose."""
    min_base_height: float = 0.1
    """Termination: base lower than terrain + this [m]."""
    max_base_speed: float = 50.0
    """A base faster than this [m/s] counts as a physics blow-up and is reset."""
    curriculum: bool = True
    """Move a robot one difficulty row up (final distance < 0.25 m) or down (> 2 m) at each episode end."""

    sigma_action_rate: float = 1.0
    """Regulariser: sigma of the action rate |a_t - a_(t-1)|."""
    sigma_contact: float = 1.0
    """Regulariser: sigma of the number of non-foot colliders in contact."""
    sigma_foot_force: float = 1.0
    """Regulariser: sigma of the horizontal foot force over the robot's weight."""
    sigma_gravity: float = 1.0
    """Regulariser: sigma of |g_b - g_w| (roll and pitch)."""
    sigma_torque: float = 300.0
    """Regulariser: sigma of the sum over substeps of sum_j tau_j^2 [N^2 m^2]."""
    sigma_stall: float = 0.1
    """Regulariser: sigma of max(stall_speed - |v_xy|, 0) while the target is far [m/s]."""
    stall_speed: float = 0.3
    """Regulariser: the minimum planar speed while the target is far [m/s]."""
    sigma_joint_default: float = 5.0
    """Style: sigma of |q - q0| [rad]."""
    joint_default_cap: float = 0.9
    """Style: r_q = min(exp(-(|q - q0| / sigma)^2), cap) / cap, in (0, 1]."""
    reach_radius: float = 0.25
    """The target counts as reached within this distance [m] (yaw reward, stall, success)."""
    contact_threshold: float = 0.1
    """A collider is in contact when its contact force exceeds this [N]."""

    def __post_init__(self):
        """Check every field: ValueError("LocalNavEnvCfg.<field>=<value>: must be ...") for the first bad one."""
        _check_int(self, "num_envs", 1, 1 << 20)
        _check_choice(self, "terrain", TERRAIN_KINDS)
        for name in ("terrain_rows", "terrain_cols"):
            if getattr(self, name) is not None:
                _check_int(self, name, 1, 1000)
        _check_int(self, "terrain_seed", 0, 2**31 - 1)
        _check_choice(self, "features", FEATURE_KINDS)
        _check_int(self, "seed", 0, 2**31 - 1)
        _check_float(self, "sim_dt", 1e-4, 0.02)
        _check_int(self, "decimation", 2, 16)
        if self.decimation % 2:
            raise ValueError(f"LocalNavEnvCfg.decimation={self.decimation!r}: must be an even integer in [2, 16]")
        if not isinstance(self.robot, Solo12Cfg):
            raise ValueError(f"LocalNavEnvCfg.robot={self.robot!r}: must be a Solo12Cfg")
        if self.robot.actuator_delay_substeps > self.decimation:
            raise ValueError(
                f"LocalNavEnvCfg.decimation={self.decimation!r}: must be >= "
                f"Solo12Cfg.actuator_delay_substeps={self.robot.actuator_delay_substeps} (the delay fits in one step)"
            )
        _check_float(self, "episode_length_s", 2 * self.sim_dt * self.decimation, 3600.0)
        _check_float(self, "task_window_s", 0.0, self.episode_length_s)
        for name in ("random_episode_start", "observation_noise", "curriculum"):
            _check_bool(self, name)
        for name in (
            "noise_lin_vel",
            "noise_ang_vel",
            "noise_joint_pos",
            "noise_joint_vel",
            "noise_gravity",
            "noise_heights",
            "noise_command",
            "push_interval_s",
            "push_lin_vel",
            "push_ang_vel",
            "spawn_xy",
            "joint_pos_noise",
            "joint_vel_noise",
            "target_height",
        ):
            _check_float(self, name, 0.0, 1e3)
        for name in ("obs_clip", "action_clip", "max_base_speed"):
            _check_float(self, name, 1e-3, 1e6)
        _check_float(self, "min_base_height", 0.0, 1.0)
        _check_range(self, "friction_range", 0.0, 10.0)
        _check_range(self, "added_mass_range", -2.0, 10.0)
        _check_range(self, "target_radius", 0.0, 100.0)
        for f in fields(self):
            if f.name.startswith("sigma_"):
                _check_float(self, f.name, 1e-6, 1e9, open_low=True)
        _check_float(self, "stall_speed", 0.0, 10.0)
        _check_float(self, "joint_default_cap", 1e-6, 1.0)
        _check_float(self, "reach_radius", 1e-3, 10.0)
        _check_float(self, "contact_threshold", 0.0, 1e3)

    @property
    def step_dt(self) -> float:
        """Policy step [s]."""
        return self.sim_dt * self.decimation

    @property
    def max_episode_length(self) -> int:
        """Episode length in policy steps."""
        return int(round(self.episode_length_s / self.step_dt))


def _check_int(cfg, name, lo, hi):
    v = getattr(cfg, name)
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ValueError(f"{type(cfg).__name__}.{name}={v!r}: must be an integer in [{lo}, {hi}]")


def _is_real(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_))


def _check_float(cfg, name, lo, hi, open_low=False):
    v = getattr(cfg, name)
    ok = _is_real(v) and math.isfinite(v)
    ok = ok and (v > lo if open_low else v >= lo) and v <= hi
    if not ok:
        raise ValueError(
            f"{type(cfg).__name__}.{name}={v!r}: must be a finite number in {'(' if open_low else '['}{lo}, {hi}]"
        )


def _check_range(cfg, name, lo, hi):
    v = getattr(cfg, name)
    ok = isinstance(v, (tuple, list)) and len(v) == 2
    ok = ok and all(_is_real(x) and math.isfinite(x) for x in v)
    if not ok or not lo <= v[0] <= v[1] <= hi:
        raise ValueError(f"{type(cfg).__name__}.{name}={v!r}: must be a pair lo <= hi within [{lo}, {hi}]")


def _check_bool(cfg, name):
    v = getattr(cfg, name)
    if not isinstance(v, bool):
        raise ValueError(f"{type(cfg).__name__}.{name}={v!r}: must be True or False")


def _check_choice(cfg, name, choices):
    v = getattr(cfg, name)
    if not isinstance(v, str) or v not in choices:
        raise ValueError(f"{type(cfg).__name__}.{name}={v!r}: allowed {', '.join(choices)}")


def resolve_device(device: str | torch.device | None) -> str:
    """'cpu' or 'cuda:N' (None: cuda:0 where there is a GPU, else cpu); a clear error for anything else."""
    if device is None:
        return "cuda:0" if torch.cuda.is_available() else "cpu"
    name = str(device)
    if name == "cpu":
        return name
    if name == "cuda":
        name = "cuda:0"
    if name.startswith("cuda:") and name[5:].isdigit():
        if not torch.cuda.is_available():
            raise ValueError(f"device={name!r}: no CUDA device is available here (allowed: cpu)")
        count = torch.cuda.device_count()
        if int(name[5:]) >= count:
            raise ValueError(f"device={name!r}: allowed cpu or cuda:0 .. cuda:{count - 1}")
        return name
    raise ValueError(f"device={name!r}: allowed 'cpu' or 'cuda:N'")


class LocalNavEnv:
    """Batched Solo12 local navigation. See the module docstring and ``LocalNavEnvCfg``.

    ``step(actions [N, 12]) -> (obs [N, 171], rewards [N, 3], dones [N], info)``; observations are those after the
    automatic reset of the worlds that are done. ``info`` holds ``time_outs [N]`` (bool), ``features [N, d]``
    (phi of the state each transition ended in, before any reset), ``reward_terms`` (name -> [N]),
    ``target_distance [N]`` [m] and ``nonfinite [N]`` (worlds reset after a physics blow-up). Returned tensors
    are fresh copies; the read-only views (``base_pos_w``, ...) follow the simulation.
    """

    reward_group_names = krewards.GROUP_NAMES
    reward_term_names = krewards.TERM_NAMES

    def __init__(self, cfg: LocalNavEnvCfg, device: str | torch.device | None = None):
        if not isinstance(cfg, LocalNavEnvCfg):
            raise TypeError(f"cfg: expected LocalNavEnvCfg, got {type(cfg).__name__}")
        self.cfg = cfg
        device = resolve_device(device)
        # Warp 1.19 reports every module load at INFO; keep a training log readable (compilation still warns)
        if wp.config.log_level < wp.LOG_WARNING:
            wp.config.log_level = wp.LOG_WARNING
        wp.init()
        self.wp_device = wp.get_device(device)
        self.device = torch.device(device)
        if self.wp_device.is_cuda:
            # one stream for Torch and Warp: Torch's work (the learner, the action copy, the output clones) is ordered
            # with the recorded env step without any event or host synchronisation. Warp's device stream is not the
            # legacy default stream, so the step can be captured in a CUDA graph on it.
            torch.cuda.set_stream(wp.stream_to_torch(self.wp_device.stream))
        self.robot = Solo12(cfg.robot)
        overrides = {"seed": cfg.terrain_seed}
        if cfg.terrain_rows is not None:
            overrides["rows"] = cfg.terrain_rows
        if cfg.terrain_cols is not None:
            overrides["cols"] = cfg.terrain_cols
        self.terrain: Terrain = build_terrain(make_terrain_cfg(cfg.terrain, **overrides))

        N = self.num_envs = cfg.num_envs
        self.num_obs = kobs.OBS_DIM
        self.num_actions = kcontrol.NUM_JOINTS
        self.num_reward_groups = len(krewards.GROUP_NAMES)
        self.feature_dim = kfeatures.FEATURE_DIMS[cfg.features]
        self.max_episode_length = cfg.max_episode_length
        self.step_dt = cfg.step_dt
        rng = np.random.default_rng(cfg.seed)
        with wp.ScopedDevice(self.wp_device):
            self.sim = Solo12Sim(
                self.robot,
                self.terrain.vertices,
                self.terrain.faces,
                world_count=N,
                device=device,
                sim_dt=cfg.sim_dt,
                friction=rng.uniform(*cfg.friction_range, N),
                added_base_mass=rng.uniform(*cfg.added_mass_range, N),
            )
            self._allocate(rng)
        self.body_names = self.sim.body_names
        self._graph = None
        self._first_reset = True

    # ------------------------------------------------------------------ buffers
    def _allocate(self, rng: np.random.Generator):
        cfg, N, t = self.cfg, self.num_envs, self.terrain
        f32 = wp.float32
        self._mesh = wp.Mesh(
            points=wp.array(t.vertices, dtype=wp.vec3), indices=wp.array(t.faces.flatten(), dtype=wp.int32)
        )
        self._z_top = float(t.max_height) + 10.0
        (xmin, ymin), (xmax, ymax) = t.bounds
        self._bounds_lo = wp.vec2(xmin, ymin)
        self._bounds_hi = wp.vec2(xmax, ymax)
        self._tile_origins = wp.array(t.tile_origins.astype(np.float32), dtype=wp.vec3)
        self._default_q = wp.array(np.array(self.robot.default_q, np.float32), dtype=f32)
        self._target_clamp = wp.array(np.array(self.robot.target_clamp, np.float32), dtype=f32)
        offs = (np.arange(SCAN_POINTS_PER_SIDE) - (SCAN_POINTS_PER_SIDE - 1) / 2) * SCAN_SPACING
        gx, gy = np.meshgrid(offs, offs, indexing="ij")
        self._scan_offsets = wp.array(np.stack([gx.ravel(), gy.ravel()], 1).astype(np.float32), dtype=wp.vec2)
        self._shape_is_foot = wp.array(np.array(self.sim.robot_shape_is_foot, np.int32), dtype=wp.int32)
        self._n_robot_shapes = len(self.sim.robot_shape_is_foot)

        self._reward_params = wp.zeros(krewards.PARAM_COUNT, dtype=f32)
        self._reset_params = wp.zeros(kresets.RESET_PARAM_COUNT, dtype=f32)
        self._noise = wp.zeros(kobs.NOISE_COUNT, dtype=f32)
        self.apply_cfg()

        self._seed = wp.array([cfg.seed * 1000003 % (2**31 - 1)], dtype=wp.int32)
        self._actions_in = wp.zeros((N, 12), dtype=f32)
        self._actions = wp.zeros((N, 12), dtype=f32)
        self._last_actions = wp.zeros((N, 12), dtype=f32)
        self._target_prev = wp.zeros((N, 12), dtype=f32)
        self._target_curr = wp.zeros((N, 12), dtype=f32)
        self._torque_sq = wp.zeros(N, dtype=f32)
        self._obs = wp.zeros((N, self.num_obs), dtype=f32)
        self._terms = wp.zeros((N, krewards.TERM_COUNT), dtype=f32)
        self._groups = wp.zeros((N, self.num_reward_groups), dtype=f32)
        self._phi = wp.zeros((N, self.feature_dim), dtype=f32)
        self._target_distance = wp.zeros(N, dtype=f32)
        self._target_pos = wp.zeros(N, dtype=wp.vec3)
        self._target_yaw = wp.zeros(N, dtype=f32)
        self._episode_step = wp.zeros(N, dtype=wp.int32)
        self._valid = wp.ones(N, dtype=wp.bool)
        self._terminated = wp.zeros(N, dtype=wp.bool)
        self._time_outs = wp.zeros(N, dtype=wp.bool)
        self._nonfinite = wp.zeros(N, dtype=wp.bool)
        self._dones = wp.zeros(N, dtype=wp.bool)
        self._reset_mask = wp.zeros(N, dtype=wp.bool)
        self._env_col = wp.array((np.arange(N) % t.cols).astype(np.int32), dtype=wp.int32)
        self._env_row = wp.zeros(N, dtype=wp.int32)
        self._place_pos = wp.zeros(N, dtype=wp.vec3)
        self._place_yaw = wp.zeros(N, dtype=f32)
        self._place_target = wp.zeros(N, dtype=wp.vec3)
        self._place_target_yaw = wp.zeros(N, dtype=f32)

        tt = wp.to_torch
        self._actions_in_t = tt(self._actions_in)
        self._obs_t = tt(self._obs)
        self._groups_t = tt(self._groups)
        self._terms_t = tt(self._terms)
        self._phi_t = tt(self._phi)
        self._dones_t = tt(self._dones)
        self._time_outs_t = tt(self._time_outs)
        self._nonfinite_t = tt(self._nonfinite)
        self._target_distance_t = tt(self._target_distance)
        self._reset_mask_t = tt(self._reset_mask)
        self._env_row_t = tt(self._env_row)
        # read-only views of the simulation (state_0 is the same object after every policy step: even decimation)
        jq = tt(self.sim.state_0.joint_q).view(N, -1)
        self.base_pos_w = jq[:, 0:3]
        self.base_quat_w = jq[:, 3:7]
        self.joint_pos = jq[:, 7:19]
        self.base_vel_w = tt(self.sim.state_0.joint_qd).view(N, -1)[:, 0:3]
        self.body_q = tt(self.sim.state_0.body_q).view(N, self.sim.bodies_per_world, 7)
        self.target_pos_w = tt(self._target_pos).view(N, 3)
        self.target_yaw = tt(self._target_yaw)
        self.episode_step = tt(self._episode_step)
        self.terrain_row = self._env_row_t

    def apply_cfg(self):
        """(Re)write the reward, reset and noise parameters from ``self.cfg`` to the device (no recompilation)."""
        cfg = self.cfg
        rp = np.zeros(krewards.PARAM_COUNT, np.float32)
        rp[krewards.P_SIGMA_ACTION_RATE] = cfg.sigma_action_rate
        rp[krewards.P_SIGMA_CONTACT] = cfg.sigma_contact
        rp[krewards.P_SIGMA_FOOT_FORCE] = cfg.sigma_foot_force
        rp[krewards.P_SIGMA_GRAVITY] = cfg.sigma_gravity
        rp[krewards.P_SIGMA_TORQUE] = cfg.sigma_torque
        rp[krewards.P_SIGMA_STALL] = cfg.sigma_stall
        rp[krewards.P_SIGMA_JOINT_DEFAULT] = cfg.sigma_joint_default
        rp[krewards.P_JOINT_DEFAULT_CAP] = cfg.joint_default_cap
        rp[krewards.P_STALL_SPEED] = cfg.stall_speed
        rp[krewards.P_REACH_RADIUS] = cfg.reach_radius
        rp[krewards.P_CONTACT_THRESHOLD] = cfg.contact_threshold
        rp[krewards.P_WEIGHT] = self.sim.robot_mass * 9.81
        self._reward_params.assign(rp)
        sp = np.zeros(kresets.RESET_PARAM_COUNT, np.float32)
        sp[kresets.R_SPAWN_XY] = cfg.spawn_xy
        sp[kresets.R_SPAWN_HEIGHT] = cfg.robot.spawn_height
        sp[kresets.R_JOINT_POS] = cfg.joint_pos_noise
        sp[kresets.R_JOINT_VEL] = cfg.joint_vel_noise
        sp[kresets.R_TARGET_MIN], sp[kresets.R_TARGET_MAX] = cfg.target_radius
        sp[kresets.R_TARGET_HEIGHT] = cfg.target_height
        sp[kresets.R_MIN_HEIGHT] = cfg.min_base_height
        sp[kresets.R_UP_DISTANCE] = CURRICULUM_UP_DISTANCE
        sp[kresets.R_DOWN_DISTANCE] = CURRICULUM_DOWN_DISTANCE
        sp[kresets.R_MAX_SPEED] = cfg.max_base_speed
        sp[kresets.R_PUSH_LIN] = cfg.push_lin_vel
        sp[kresets.R_PUSH_ANG] = cfg.push_ang_vel
        self._reset_params.assign(sp)
        nz = np.zeros(kobs.NOISE_COUNT, np.float32)
        if cfg.observation_noise:
            nz[kobs.N_LIN_VEL] = cfg.noise_lin_vel
            nz[kobs.N_ANG_VEL] = cfg.noise_ang_vel
            nz[kobs.N_JOINT_POS] = cfg.noise_joint_pos
            nz[kobs.N_JOINT_VEL] = cfg.noise_joint_vel
            nz[kobs.N_GRAVITY] = cfg.noise_gravity
            nz[kobs.N_HEIGHTS] = cfg.noise_heights
            nz[kobs.N_COMMAND] = cfg.noise_command
        self._noise.assign(nz)

    # ------------------------------------------------------------------ kernels
    def _q2(self):
        return self.sim.state_0.joint_q.reshape((self.num_envs, -1))

    def _qd2(self):
        return self.sim.state_0.joint_qd.reshape((self.num_envs, -1))

    def _launch_reset(self, mask: wp.array, salt: int, random_start: bool):
        wp.launch(
            kresets.reset_kernel,
            dim=self.num_envs,
            inputs=[
                mask,
                self._seed,
                salt,
                self._mesh.id,
                self._z_top,
                self._tile_origins,
                self._env_row,
                self._env_col,
                self._default_q,
                self._reset_params,
                int(random_start),
                self.max_episode_length,
            ],
            outputs=[
                self._q2(),
                self._qd2(),
                self._target_pos,
                self._target_yaw,
                self._episode_step,
                self._last_actions,
                self._target_prev,
                self._target_curr,
            ],
        )
        self.sim.refresh_kinematics(mask)

    def _launch_observations(self):
        wp.launch(kobs.advance_seed_kernel, dim=1, inputs=[self._seed])
        q2, qd2 = self._q2(), self._qd2()
        wp.launch(
            kobs.observation_kernel,
            dim=self.num_envs,
            inputs=[
                q2,
                qd2,
                self._default_q,
                self._last_actions,
                self._target_pos,
                self._target_yaw,
                self._episode_step,
                self.max_episode_length,
                self._noise,
                self._seed,
                self.cfg.obs_clip,
            ],
            outputs=[self._obs],
        )
        wp.launch(
            kobs.scan_kernel,
            dim=(self.num_envs, kobs.SCAN_POINTS),
            inputs=[
                self._mesh.id,
                q2,
                self._scan_offsets,
                self._z_top,
                self._noise,
                self._seed,
                self.cfg.obs_clip,
            ],
            outputs=[self._obs],
        )

    def _step_launches(self):
        """Everything one policy step does, as launches only (recorded once into a CUDA graph on GPUs)."""
        cfg, N, rc = self.cfg, self.num_envs, self.cfg.robot
        wp.launch(
            kcontrol.action_kernel,
            dim=(N, 12),
            inputs=[
                self._actions_in,
                self._default_q,
                self._target_clamp,
                rc.action_scale,
                cfg.action_clip,
            ],
            outputs=[self._target_prev, self._target_curr, self._actions],
        )
        push_interval = int(round(cfg.push_interval_s / self.step_dt)) if cfg.push_interval_s > 0 else 0
        wp.launch(
            kresets.push_kernel,
            dim=N,
            inputs=[self._episode_step, push_interval, self._seed, self._reset_params],
            outputs=[self._qd2()],
        )
        self._torque_sq.zero_()
        for s in range(cfg.decimation):
            wp.launch(
                kcontrol.pd_torque_kernel,
                dim=(N, 12),
                inputs=[
                    self._q2(),
                    self._qd2(),
                    self._target_prev,
                    self._target_curr,
                    s,
                    rc.actuator_delay_substeps,
                    rc.kp,
                    rc.kd,
                    rc.torque_limit,
                ],
                outputs=[self.sim.control.joint_f.reshape((N, -1)), self._torque_sq],
            )
            self.sim.substep(sense_contacts=s == cfg.decimation - 1)
        q2, qd2 = self._q2(), self._qd2()
        wp.launch(
            kresets.termination_kernel,
            dim=N,
            inputs=[
                q2,
                qd2,
                self._mesh.id,
                self._z_top,
                self._bounds_lo,
                self._bounds_hi,
                self.max_episode_length,
                self._reset_params,
            ],
            outputs=[
                self._episode_step,
                self._valid,
                self._terminated,
                self._time_outs,
                self._nonfinite,
                self._dones,
            ],
        )
        wp.launch(
            krewards.reward_kernel,
            dim=N,
            inputs=[
                q2,
                qd2,
                self._default_q,
                self._actions,
                self._last_actions,
                self._torque_sq,
                self.sim.shape_force.reshape((N, self._n_robot_shapes)),
                self._shape_is_foot,
                self._target_pos,
                self._target_yaw,
                self._episode_step,
                self.max_episode_length,
                int(round(cfg.task_window_s / self.step_dt)),
                self._reward_params,
                self._valid,
            ],
            outputs=[self._terms, self._groups, self._target_distance],
        )
        wp.launch(
            kfeatures.features_kernel,
            dim=N,
            inputs=[q2, qd2, self._default_q, kfeatures.FEATURE_IDS[cfg.features], self._valid],
            outputs=[self._phi],
        )
        wp.copy(self._last_actions, self._actions)
        wp.launch(
            kresets.curriculum_kernel,
            dim=N,
            inputs=[
                self._dones,
                self._valid,
                self._target_distance,
                self.terrain.rows,
                self._reset_params,
                int(cfg.curriculum),
            ],
            outputs=[self._env_row],
        )
        self._launch_reset(self._dones, salt=1, random_start=False)
        self._launch_observations()

    # ------------------------------------------------------------------ public API
    def reset(self) -> torch.Tensor:
        """Reset every world; returns the observation [N, 171]."""
        with wp.ScopedDevice(self.wp_device):
            self._reset_mask.fill_(True)
            wp.launch(kobs.advance_seed_kernel, dim=1, inputs=[self._seed])
            self._launch_reset(
                self._reset_mask, salt=0, random_start=self.cfg.random_episode_start and self._first_reset
            )
            self._first_reset = False
            self._launch_observations()
        return self._obs_t.clone()

    def reset_to(
        self,
        base_pos_w: torch.Tensor,
        base_yaw: torch.Tensor,
        target_pos_w: torch.Tensor,
        target_yaw: torch.Tensor,
    ) -> torch.Tensor:
        """Place every world (evaluation): base position [N, 3] [m] and yaw [N] [rad], target [N, 3] and yaw [N].

        Joints start in the default pose at rest and the episode clock at 0. Returns the observation.
        """
        N = self.num_envs
        for name, value, shape in (
            ("base_pos_w", base_pos_w, (N, 3)),
            ("base_yaw", base_yaw, (N,)),
            ("target_pos_w", target_pos_w, (N, 3)),
            ("target_yaw", target_yaw, (N,)),
        ):
            if tuple(value.shape) != shape:
                raise ValueError(f"reset_to: {name} has shape {tuple(value.shape)}, expected {shape}")
        tt = wp.to_torch
        tt(self._place_pos).view(N, 3).copy_(base_pos_w)
        tt(self._place_yaw).copy_(base_yaw)
        tt(self._place_target).view(N, 3).copy_(target_pos_w)
        tt(self._place_target_yaw).copy_(target_yaw)
        with wp.ScopedDevice(self.wp_device):
            wp.launch(
                kresets.place_kernel,
                dim=N,
                inputs=[self._place_pos, self._place_yaw, self._place_target, self._place_target_yaw, self._default_q],
                outputs=[
                    self._q2(),
                    self._qd2(),
                    self._target_pos,
                    self._target_yaw,
                    self._episode_step,
                    self._last_actions,
                    self._target_prev,
                    self._target_curr,
                ],
            )
            self._reset_mask.fill_(True)
            self.sim.refresh_kinematics(self._reset_mask)
            self._first_reset = False
            self._launch_observations()
        return self._obs_t.clone()

    # ------------------------------------------------------------------ checkpoints
    _SOLVER_STATE = ("qacc_warmstart", "cqacc_warmstart", "qacc", "qpos", "qvel", "act", "time")

    def _state_arrays(self) -> dict[str, wp.array]:
        s, c = self.sim.state_0, self.sim.control
        arrays = {
            "joint_q": s.joint_q,
            "joint_qd": s.joint_qd,
            "body_q": s.body_q,
            "body_qd": s.body_qd,
            "joint_f": c.joint_f,
            "seed": self._seed,
            "last_actions": self._last_actions,
            "target_prev": self._target_prev,
            "target_curr": self._target_curr,
            "target_pos": self._target_pos,
            "target_yaw": self._target_yaw,
            "episode_step": self._episode_step,
            "env_row": self._env_row,
            "obs": self._obs,
        }
        # MuJoCo Warp's data carries its solver warm start between steps; saved too, so nothing the solver keeps is lost
        data = self.sim.solver.mjw_data
        for name in self._SOLVER_STATE:
            value = getattr(data, name, None)
            if isinstance(value, wp.array):
                arrays[f"solver.{name}"] = value
        return arrays

    def state_dict(self) -> dict:
        """Everything that evolves during a run (robots, targets, clocks, curriculum rows, noise seed, the solver's
        warm start, the last observation), copied to host tensors: ``load_state_dict`` continues bit for bit."""
        out = {name: wp.to_torch(a).detach().cpu().clone() for name, a in self._state_arrays().items()}
        out["num_envs"] = self.num_envs
        out["first_reset"] = self._first_reset
        return out

    def load_state_dict(self, state: dict) -> torch.Tensor:
        """Restore ``state_dict()``; returns the observation the saved run would have acted on next."""
        if state.get("num_envs") != self.num_envs:
            raise ValueError(f"env state: saved for num_envs={state.get('num_envs')}, this env has {self.num_envs}")
        arrays = self._state_arrays()
        missing = [k for k in arrays if k not in state]
        if missing:
            raise ValueError(f"env state: missing entries {missing}")
        for name, a in arrays.items():
            dst = wp.to_torch(a)
            src = state[name]
            if tuple(src.shape) != tuple(dst.shape):
                raise ValueError(f"env state: {name} has shape {tuple(src.shape)}, this env expects {tuple(dst.shape)}")
            dst.copy_(src.to(dst.device))
        self._first_reset = bool(state["first_reset"])
        return self._obs_t.clone()

    def step(self, actions: torch.Tensor):
        """Advance one policy step (decimation physics steps). See the class docstring for the outputs."""
        self._actions_in_t.copy_(actions)
        with wp.ScopedDevice(self.wp_device):
            if self._graph is not None:
                wp.capture_launch(self._graph)
            elif self.wp_device.is_cuda and self._graph_ready:
                with wp.ScopedCapture() as capture:
                    self._step_launches()
                self._graph = capture.graph
                wp.capture_launch(self._graph)
            else:
                self._step_launches()
                self._graph_ready = self.wp_device.is_cuda
        terms = self._terms_t.clone()
        info = {
            "time_outs": self._time_outs_t.clone(),
            "features": self._phi_t.clone(),
            "reward_terms": {name: terms[:, k] for k, name in enumerate(krewards.TERM_NAMES)},
            "target_distance": self._target_distance_t.clone(),
            "nonfinite": self._nonfinite_t.clone(),
        }
        return self._obs_t.clone(), self._groups_t.clone(), self._dones_t.clone(), info

    _graph_ready = False
