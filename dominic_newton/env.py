"""Solo12 position-based local navigation (Rudin et al. 2022; the paper's task) as a batched Newton simulation.

``LocalNavEnv`` owns the task: actions to PD torques with the actuator delay, the reward groups, terminations,
masked resets, the curriculum, domain randomisation and the observation, all as Warp kernels on the sim's device.
Torch sees every buffer through zero-copy views made once; ``step`` copies the actions in, runs one recorded
sequence of launches (a CUDA graph on GPUs) and copies the outputs out, with no host synchronisation. The config's
scalars reach the kernels as parameter structs in device memory, each field filled from the config field of its name
(``kernel_params``); ``set_cfg`` rewrites them on a built env.
"""

from __future__ import annotations

import ctypes
import numbers
import os
import sys
import tempfile

import numpy as np
import torch
import warp as wp

from dominic_newton.kernels import control as kcontrol
from dominic_newton.kernels import features as kfeatures
from dominic_newton.kernels import observations as kobs
from dominic_newton.kernels import resets as kresets
from dominic_newton.kernels import rewards as krewards
from dominic_newton.kernels.height_scan import scan_offsets, terrain_wp_mesh
from dominic_newton.terrains import Terrain, build_terrain
from dominic_newton.terrains.curriculum import CURRICULUM_DOWN_DISTANCE

from .config import bad, changed_fixed_fields, resolve_device
from .env_cfg import FEATURE_KINDS, LocalNavEnvCfg
from .robot import Solo12
from .sim import SOLVER_LIMIT_BITS, Solo12Sim

__all__ = ["FEATURE_KINDS", "LocalNavEnv", "LocalNavEnvCfg", "kernel_params"]

_NO_DRIVER = "Could not find or load the NVIDIA CUDA driver"


def _init_warp() -> None:
    """``wp.init()``, without the line Warp's native library prints on every start where no CUDA driver is installed
    ("Could not find or load the NVIDIA CUDA driver"); everything else it writes to stderr is passed through."""
    if wp.config.log_level < wp.LOG_WARNING:
        wp.config.log_level = wp.LOG_WARNING  # Warp 1.19 reports every module load at INFO (compilation still warns)
    names = ("nvcuda.dll",) if sys.platform == "win32" else ("libcuda.so", "libcuda.so.1")
    for name in names:
        try:
            ctypes.CDLL(name)
            wp.init()  # a driver is there: nothing to hide
            return
        except OSError:
            pass
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            wp.init()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        captured.seek(0)
        text = captured.read().decode(errors="replace")
    sys.stderr.write("".join(line for line in text.splitlines(keepends=True) if _NO_DRIVER not in line))


_PARAM_KINDS = {wp.float32: numbers.Real, wp.int32: numbers.Integral}
"""The field types of the kernels' parameter structs, and the Python numbers each takes (never a bool)."""


def kernel_params(struct, *cfgs, **derived):
    """An instance of the Warp struct ``struct`` (``RewardParams``, ...) with every field set: a field named in
    ``derived`` takes that value (a unit conversion, a switch, a duration in steps), every other field the same-named
    field of the one config in ``cfgs`` that has it.

    TypeError, naming the field, for one that neither gives (it would stay 0 unseen), that more than one config has,
    that ``derived`` names but the struct lacks, or whose value is not of its type (a bool for an int field, say:
    such a conversion is written out in ``derived``)."""
    unknown = sorted(set(derived) - set(struct.vars))
    if unknown:
        raise TypeError(f"{struct.key}: has no fields {unknown}")
    out = struct()
    for name, var in struct.vars.items():
        if name in derived:
            value = derived[name]
        else:
            sources = [cfg for cfg in cfgs if hasattr(cfg, name)]
            if len(sources) != 1:
                raise TypeError(
                    f"{struct.key}.{name}: {len(sources)} of the configs have a field of that name; "
                    "pass its value as a derived one"
                )
            value = getattr(sources[0], name)
        kind = _PARAM_KINDS.get(var.type)
        if kind is None or isinstance(value, bool) or not isinstance(value, kind):
            raise TypeError(f"{struct.key}.{name} ({var.type.__name__}): got {value!r}")
        setattr(out, name, value)
    return out


class LocalNavEnv:
    """Batched Solo12 local navigation. See the module docstring and ``LocalNavEnvCfg``.

    ``step(actions [N, 12]) -> (obs [N, 171], rewards [N, 3], dones [N], info)``; observations are those after the
    automatic reset of the worlds that are done. ``info`` holds ``time_outs [N]`` (bool), ``features [N, d]``
    (phi of the state each transition ended in, before any reset), ``reward_terms`` (name -> [N]),
    ``target_distance [N]`` [m], ``nonfinite [N]`` (worlds reset after a physics blow-up), ``contact_overflow [N]``
    (worlds whose step dropped a contact or a constraint row: ``SimCfg.contacts_per_world``) and ``solver_limit [N]``
    (worlds whose solver or line search stopped at its iteration limit), both of the step's last substep. Returned
    tensors are fresh copies; the read-only views (``base_pos_w``, ...) follow the simulation.

    ``shard=(rank, ranks)``: this env is one data-parallel rank's share of a run of ``ranks * cfg.num_envs`` worlds
    (``dominic_newton.distributed``): its world w is the run's world ``rank * cfg.num_envs + w``, with that world's
    random streams, tile column, friction and added mass, so the ranks' envs together simulate the worlds of the one
    env of all of them. ``(0, 1)``: the whole run.

    ``streams`` [N] (int, >= 0): world w draws its resets, noise and pushes from random stream ``streams[w]``, and
    its friction and added mass from that stream's own generator (``numpy.random.default_rng((cfg.seed, stream))``),
    so that what a world draws depends on its stream alone, not on the number of worlds (the evaluation's nested
    episodes, ``dominic_newton.evaluation.SkillEvaluator``). None: the streams above.
    """

    reward_group_names = krewards.GROUP_NAMES
    reward_term_names = krewards.TERM_NAMES

    def __init__(
        self,
        cfg: LocalNavEnvCfg,
        device: str | torch.device | None = None,
        *,
        shard: tuple[int, int] = (0, 1),
        streams: np.ndarray | None = None,
    ):
        if not isinstance(cfg, LocalNavEnvCfg):
            raise TypeError(f"cfg: expected LocalNavEnvCfg, got {type(cfg).__name__}")
        rank, ranks = shard
        if not 0 <= rank < ranks:
            raise ValueError(f"shard: got {shard}, allowed: (rank, ranks) with 0 <= rank < ranks")
        self.cfg = cfg
        device = resolve_device(device)
        _init_warp()
        self.wp_device = wp.get_device(device)
        self.device = torch.device(device)
        if self.wp_device.is_cuda:
            # one stream for Torch and Warp: Torch's work (the learner, the action copy, the output clones) is ordered
            # with the recorded env step without any event or host synchronisation. Warp's device stream is not the
            # legacy default stream, so the step can be captured in a CUDA graph on it.
            torch.cuda.set_stream(wp.stream_to_torch(self.wp_device.stream))
        self.robot = Solo12(cfg.robot)
        self.terrain: Terrain = build_terrain(cfg.terrain_cfg())

        N = self.num_envs = cfg.num_envs
        self.num_obs = kobs.OBS_DIM
        self.num_actions = kcontrol.NUM_JOINTS
        self.num_reward_groups = len(krewards.GROUP_NAMES)
        self.feature_dim = kfeatures.FEATURE_DIMS[cfg.features]
        self.max_episode_length = cfg.max_episode_length
        self.step_dt = cfg.step_dt
        # World w is world rank N + w of the run (a data-parallel rank's share, ``shard``) and takes the random stream
        # of that world modulo member_worlds (a population member's slice replays a single run of member_worlds
        # worlds; cfg.member_worlds): resets, noise, pushes, tile column, friction and added mass.
        if streams is None:
            period = cfg.member_worlds or N * ranks
            rng_world = (rank * N + np.arange(N)) % period
            rng = np.random.default_rng(cfg.seed)
            friction = rng.uniform(*cfg.friction_range, period)[rng_world]
            added_mass = rng.uniform(*cfg.added_mass_range, period)[rng_world]
        else:
            rng_world = np.asarray(streams, dtype=np.int64)
            if rng_world.shape != (N,) or (rng_world < 0).any() or (rng_world >= 2**24).any():
                raise ValueError(f"streams: got shape {rng_world.shape}, allowed: [{N}] integers in [0, 2**24)")
            own = [np.random.default_rng((cfg.seed, int(k))) for k in rng_world]
            friction = np.array([g.uniform(*cfg.friction_range) for g in own])
            added_mass = np.array([g.uniform(*cfg.added_mass_range) for g in own])
        columns = rng_world % self.terrain.start_columns  # each world's first tile column
        with wp.ScopedDevice(self.wp_device):
            self.sim = Solo12Sim(
                self.robot,
                self.terrain,
                cfg.sim,
                world_count=N,
                device=device,
                sim_dt=cfg.sim_dt,
                friction=friction,
                added_base_mass=added_mass,
                world_columns=columns,
            )
            self._allocate(rng_world, columns)
        self.body_names = self.sim.body_names
        self._graph = None
        self._first_reset = True

    # ------------------------------------------------------------------ buffers
    def _allocate(self, rng_world: np.ndarray, columns: np.ndarray):
        cfg, N, t = self.cfg, self.num_envs, self.terrain
        f32 = wp.float32
        self._mesh = terrain_wp_mesh(t.vertices, t.faces)  # the height scan's and the resets' ray casts
        self._z_top = float(t.max_height) + 10.0
        (xmin, ymin), (xmax, ymax) = t.bounds
        self._bounds_lo = wp.vec2(xmin, ymin)
        self._bounds_hi = wp.vec2(xmax, ymax)
        self._tile_origins = wp.array(t.tile_origins.astype(np.float32), dtype=wp.vec3)
        self._default_q = wp.array(np.array(self.robot.default_q, np.float32), dtype=f32)
        self._target_clamp = wp.zeros(kcontrol.NUM_JOINTS, dtype=f32)
        self._scan_offsets = wp.array(scan_offsets(), dtype=wp.vec2)  # the observation's grid
        self._shape_is_foot = wp.array(np.array(self.sim.robot_shape_is_foot, np.int32), dtype=wp.int32)
        self._n_robot_shapes = len(self.sim.robot_shape_is_foot)

        # the config's scalars, one struct per kernel family in device memory: what a recorded graph reads
        self._reward_params = wp.zeros(1, dtype=krewards.RewardParams)
        self._reset_params = wp.zeros(1, dtype=kresets.ResetParams)
        self._obs_params = wp.zeros(1, dtype=kobs.ObsParams)
        self._control_params = wp.zeros(1, dtype=kcontrol.ControlParams)
        self._write_params()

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
        self._time_outs = wp.zeros(N, dtype=wp.bool)
        self._nonfinite = wp.zeros(N, dtype=wp.bool)
        self._dones = wp.zeros(N, dtype=wp.bool)
        self._reset_mask = wp.zeros(N, dtype=wp.bool)
        self._rng_world = wp.array(rng_world.astype(np.int32), dtype=wp.int32)
        self._env_col = wp.array(columns.astype(np.int32), dtype=wp.int32)
        self._env_row = wp.zeros(N, dtype=wp.int32)
        self._env_finished = wp.zeros(N, dtype=wp.bool)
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
        self._overflow_t = tt(self.sim.overflow)
        self._target_distance_t = tt(self._target_distance)
        self._reset_mask_t = tt(self._reset_mask)
        self._env_row_t = tt(self._env_row)
        # read-only views of the simulation (state_0 is the same object after every policy step: even decimation)
        jq = tt(self.sim.state_0.joint_q).view(N, -1)
        self.base_pos_w = jq[:, 0:3]
        self.base_quat_w = jq[:, 3:7]
        self.joint_pos = jq[:, 7:19]
        self.body_q = tt(self.sim.state_0.body_q).view(N, self.sim.bodies_per_world, 7)
        self.target_pos_w = tt(self._target_pos).view(N, 3)
        self.target_yaw = tt(self._target_yaw)
        self.episode_step = tt(self._episode_step)
        self.terrain_row = self._env_row_t  # each world's curriculum row, column and finished flag
        self.terrain_col = tt(self._env_col)
        self.terrain_finished = tt(self._env_finished)

    def set_cfg(self, cfg: LocalNavEnvCfg) -> None:
        """Take a new configuration on this built env (e.g. ``dataclasses.replace(env.cfg, sigma_torque=200.0)``).

        Rewards, observation noise and clip, resets, pushes, the curriculum and the control read their parameters
        from device arrays, rewritten here: the next step uses the new values, on the CPU and in a recorded CUDA graph
        alike, without recompiling anything. A new value of a ``FIXED`` field (worlds, terrain, features, seed,
        physics step, decimation, episode length, domain randomisation, spawn square, the robot's geometry, the
        collision settings) is refused with a one-line ValueError naming the flag: that needs a new ``LocalNavEnv``."""
        if not isinstance(cfg, LocalNavEnvCfg):
            raise TypeError(f"cfg: expected LocalNavEnvCfg, got {type(cfg).__name__}")
        for flag, old, new in changed_fixed_fields(self.cfg, cfg, "env."):
            bad(flag, new, f"{old!r} on a built env (it is fixed when the env is built: build a new LocalNavEnv)")
        self.cfg = cfg
        self.robot = Solo12(cfg.robot)  # same URDF and joints (FIXED); gains and clamps follow the config
        with wp.ScopedDevice(self.wp_device):
            self._write_params()

    def _write_params(self):
        """Write the config's scalars to the device (host -> device copies on the env's stream, between steps): each
        struct field takes the config field of its name (``kernel_params``); the values derived from the config are
        the keywords below."""
        cfg, rc = self.cfg, self.cfg.robot
        reward = kernel_params(
            krewards.RewardParams,
            cfg,
            action_rate_scale=rc.action_scale if cfg.action_rate_of == "joint_targets" else 1.0,
            weight=self.sim.robot_mass * 9.81,
            task_window=self._steps(cfg.task_window_s),
        )
        reset = kernel_params(
            kresets.ResetParams,
            cfg,
            rc,
            target_area_uniform=int(cfg.target_sampling == "area"),
            terrain_probe_3x3=int(cfg.terrain_probe == "3x3"),
            target_radius_min=cfg.target_radius[0],
            target_radius_max=cfg.target_radius[1],
            curriculum=int(cfg.curriculum),
            curriculum_spread=int(cfg.curriculum_finish == "spread"),
            curriculum_up_distance=cfg.reach_radius,
            curriculum_down_distance=CURRICULUM_DOWN_DISTANCE,
            push_interval=self._steps(cfg.push_interval_s) if cfg.push_interval_s > 0 else 0,
        )
        noise_off = {} if cfg.observation_noise else {f: 0.0 for f in kobs.ObsParams.vars if f.startswith("noise_")}
        obs = kernel_params(kobs.ObsParams, cfg, **noise_off)
        control = kernel_params(kcontrol.ControlParams, cfg, rc, delay_substeps=rc.actuator_delay_substeps)
        self._reward_params.assign([reward])
        self._reset_params.assign([reset])
        self._obs_params.assign([obs])
        self._control_params.assign([control])
        self._target_clamp.assign(np.array(self.robot.target_clamp, np.float32))

    def _steps(self, seconds: float) -> int:
        """A duration [s] in policy steps, rounded."""
        return int(round(seconds / self.step_dt))

    # ------------------------------------------------------------------ kernels
    def _q2(self):
        return self.sim.state_0.joint_q.reshape((self.num_envs, -1))

    def _qd2(self):
        return self.sim.state_0.joint_qd.reshape((self.num_envs, -1))

    def _placement_outputs(self) -> list:
        """What a reset or a placement writes (``kresets.reset_kernel``'s and ``place_kernel``'s outputs): the joint
        coordinates and velocities, the target, the episode step, the last actions and the PD targets."""
        return [
            self._q2(),
            self._qd2(),
            self._target_pos,
            self._target_yaw,
            self._episode_step,
            self._last_actions,
            self._target_prev,
            self._target_curr,
        ]

    def _launch_reset(self, mask: wp.array, salt: int, random_start: bool):
        wp.launch(
            kresets.reset_kernel,
            dim=self.num_envs,
            inputs=[
                mask,
                self._seed,
                self._rng_world,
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
            outputs=self._placement_outputs(),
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
                self._obs_params,
                self._seed,
                self._rng_world,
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
                self._obs_params,
                self._seed,
                self._rng_world,
            ],
            outputs=[self._obs],
        )

    def _step_launches(self):
        """Everything one policy step does, as launches only (recorded once into a CUDA graph on GPUs)."""
        # Only FIXED fields of the config are read here (decimation, features); every other scalar comes from the
        # parameter structs in device memory, so a recorded graph holds no value that set_cfg could change.
        cfg, N = self.cfg, self.num_envs
        wp.launch(
            kcontrol.action_kernel,
            dim=(N, 12),
            inputs=[self._actions_in, self._default_q, self._target_clamp, self._control_params],
            outputs=[self._target_prev, self._target_curr, self._actions],
        )
        wp.launch(
            kresets.push_kernel,
            dim=N,
            inputs=[self._episode_step, self._seed, self._rng_world, self._reset_params],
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
                    self._control_params,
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
                self.terrain.cols,
                self._seed,
                self._rng_world,
                self._reset_params,
            ],
            outputs=[self._env_row, self._env_col, self._env_finished],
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
                outputs=self._placement_outputs(),
            )
            self._reset_mask.fill_(True)
            self.sim.refresh_kinematics(self._reset_mask)
            self._first_reset = False
            self._launch_observations()
        return self._obs_t.clone()

    # ------------------------------------------------------------------ checkpoints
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
            "env_col": self._env_col,
            "env_finished": self._env_finished,
            "obs": self._obs,
        }
        # the solver's warm start and clock too, so that nothing the solver keeps between steps is lost
        arrays.update({f"solver.{name}": a for name, a in self.sim.solver_state_arrays().items()})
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
            "contact_overflow": (self._overflow_t & ~SOLVER_LIMIT_BITS) != 0,
            "solver_limit": (self._overflow_t & SOLVER_LIMIT_BITS) != 0,
        }
        return self._obs_t.clone(), self._groups_t.clone(), self._dones_t.clone(), info

    _graph_ready = False
