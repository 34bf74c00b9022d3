"""The local-navigation task's configuration, ``LocalNavEnvCfg``: the ``--env.*`` flags of ``train_solo.py``.

Frozen and checked on construction (``dominic_newton.config``): a ``LocalNavEnvCfg`` that exists is valid, and a
change is a new config (``dataclasses.replace``), which a built env takes through ``LocalNavEnv.set_cfg``. Fields
marked ``FIXED`` are built into the simulation, the terrain or the recorded step; the others live in device arrays
and change on a built env without recompiling or re-recording anything. This module imports no Warp, so the
training configuration (and the learner) can hold it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal

from .config import FIXED, Check, bad, check_fields
from .robot import Solo12Cfg
from .sim_cfg import SimCfg
from .terrains import TERRAIN_KINDS, TerrainCfg, make_terrain_cfg

__all__ = ["FEATURE_KINDS", "LocalNavEnvCfg"]

FEATURE_KINDS = ("velocity_direction", "velocity_joints")
"""Diversity feature maps phi(s) (``dominic_newton.kernels.features`` computes them)."""

NOISE = Check(ge=0.0, le=1e3)
SIGMA = Check(gt=1e-6, le=1e9)
SEED = Check(ge=0, le=2**31 - 1)


@dataclass(frozen=True, kw_only=True)
class LocalNavEnvCfg:
    """The local-navigation task (docs/method.md, "Task"). Units SI; times in seconds."""

    num_envs: Annotated[int, Check(ge=1, le=2**20), FIXED] = 4096
    """Number of simulated worlds (one robot each)."""
    terrain: Annotated[Literal[TERRAIN_KINDS], FIXED] = "boxes"
    """Terrain kind: dominic (the authors' training terrain: ring-platform and box-field columns), flat, barrier,
    boxes, mixed (thin barrier rings and random box columns) or eval_box (the 1.4 m evaluation box)."""
    terrain_rows: Annotated[int | None, Check(ge=1, le=1000), FIXED] = None
    """Difficulty rows of the tile grid; None takes the kind's preset (5 for dominic, 1 for flat / eval_box, else
    20)."""
    terrain_cols: Annotated[int | None, Check(ge=1, le=1000), FIXED] = None
    """Columns (tile types) of the grid; None takes the kind's preset (20 for dominic, 1 for flat / eval_box, else
    5)."""
    terrain_seed: Annotated[int, SEED, FIXED] = 0
    """Seed of the terrain generator."""
    terrain_box_height_max: Annotated[float | None, Check(ge=0.0, le=1.0), FIXED] = None
    """Height of the highest random box of the box tiles [m], in the hardest row (a tile of difficulty d draws heights
    U[0, d * max]); None takes the terrain's (0.2, the paper's; the original implementation's was 0.245)."""
    terrain_eval_box_height: Annotated[float | None, Check(gt=0.0, le=1.0), FIXED] = None
    """Height of the evaluation box [m] (terrain eval_box); None takes the terrain's (0.2, the paper's simulation; its
    hardware box was 0.18)."""
    features: Annotated[Literal[FEATURE_KINDS], FIXED] = "velocity_direction"
    """Diversity features phi(s): velocity_direction (3) or velocity_joints (15, the controllability study)."""
    seed: Annotated[int, SEED, FIXED] = 0
    """Seed of resets, noise, pushes and domain randomisation."""
    member_worlds: Annotated[int | None, Check(ge=1, le=2**20), FIXED] = None
    """Worlds per population member (``dominic_newton.population``): world w draws its resets, noise, pushes, domain
    randomisation and tile column as world w % member_worlds would in an env of member_worlds worlds, so each
    member's contiguous slice of worlds replays a single run's. None: num_envs (every world its own stream)."""
    sim_dt: Annotated[float, Check(ge=1e-4, le=0.02), FIXED] = 0.005
    """Physics step [s]."""
    decimation: Annotated[int, Check(ge=2, le=16), FIXED] = 4
    """Physics steps per policy step, an even number (the state double buffer ends where it began) and at least the
    actuator delay."""
    episode_length_s: Annotated[float, Check(gt=0.0, le=3600.0), FIXED] = 6.0
    """Fixed episode length [s] (300 policy steps at 50 Hz), at least two policy steps."""
    task_window_s: Annotated[float, Check(ge=0.0)] = 1.0
    """The task reward is given only during the last task_window_s of the episode [s] (at most the episode)."""
    random_episode_start: bool = True
    """Spread the first episodes over the horizon (random initial clock) so a batch mixes episode phases."""
    robot: Solo12Cfg = field(default_factory=Solo12Cfg)
    """Solo12's physical parameters."""
    sim: SimCfg = field(default_factory=SimCfg)
    """How Newton computes the contacts: the detection distance and the terrain's collision representation."""

    observation_noise: bool = True
    """Add uniform sensor noise to the observation."""
    noise_lin_vel: Annotated[float, NOISE] = 0.2
    """Noise half-width on the base linear velocity [m/s]."""
    noise_ang_vel: Annotated[float, NOISE] = 0.2
    """Noise half-width on the base angular velocity [rad/s]."""
    noise_joint_pos: Annotated[float, NOISE] = 0.05
    """Noise half-width on joint positions [rad]."""
    noise_joint_vel: Annotated[float, NOISE] = 0.5
    """Noise half-width on joint velocities [rad/s]."""
    noise_gravity: Annotated[float, NOISE] = 0.1
    """Noise half-width on the projected gravity."""
    noise_heights: Annotated[float, NOISE] = 0.02
    """Noise half-width on the height scan [m]."""
    noise_command: Annotated[float, NOISE] = 0.05
    """Noise half-width on the target position and yaw error."""
    obs_clip: Annotated[float, Check(ge=1e-3, le=1e6)] = 100.0
    """Observations are clipped to +-obs_clip."""
    action_clip: Annotated[float, Check(ge=1e-3, le=1e6)] = 100.0
    """Actions are clipped to +-action_clip before scaling."""

    friction_range: Annotated[tuple[float, float], Check(ge=0.0, le=10.0, ordered=True), FIXED] = (0.5, 1.5)
    """Friction coefficient of each world's robot, drawn once per world from U[lo, hi]."""
    added_mass_range: Annotated[tuple[float, float], Check(ge=-2.0, le=10.0, ordered=True), FIXED] = (-0.5, 0.5)
    """Mass added to each world's base [kg], drawn once per world from U[lo, hi]."""
    push_interval_s: Annotated[float, NOISE] = 2.0
    """Random base velocity kick every push_interval_s of an episode [s]; 0 disables pushes."""
    push_lin_vel: Annotated[float, NOISE] = 0.5
    """Push half-width on the planar base velocity [m/s]."""
    push_ang_vel: Annotated[float, NOISE] = 0.5
    """Push half-width on the base angular velocity [rad/s]."""

    spawn_xy: Annotated[float, NOISE, FIXED] = 2.0
    """Spawn square half-width around the tile centre [m] (also what the barrier ring must clear)."""
    joint_pos_noise: Annotated[float, NOISE] = 0.5
    """Joint angles at reset: default +- this [rad]."""
    joint_vel_noise: Annotated[float, NOISE] = 0.0
    """Joint velocities at reset: +- this [rad/s] (the authors': 0)."""
    base_vel_noise: Annotated[float, NOISE] = 0.5
    """Base linear and angular velocities at reset: U[-this, this] on each axis [m/s, rad/s] (the authors': 0.5)."""
    target_radius: Annotated[tuple[float, float], Check(ge=0.0, le=100.0, ordered=True)] = (1.0, 4.0)
    """The target lies on a ring of these radii around the spawn [m]."""
    target_sampling: Literal["area", "radius"] = "area"
    """How the target's distance on that ring is drawn: 'area', uniform in the ring's area (r = sqrt(U[r0^2, r1^2]),
    the authors'), or 'radius', uniform in r (half the targets within 2.5 m)."""
    terrain_probe: Literal["3x3", "centre"] = "3x3"
    """The terrain height under the base for the spawn and the fall test: '3x3', the authors' (spawn above the
    highest, fall below the lowest of 3 x 3 points 0.1 m apart around the base, so a base over a box edge does not
    count as fallen), or 'centre', the point under the base centre."""
    target_height: Annotated[float, NOISE] = 0.25
    """Target height above the terrain [m]: Solo12's nominal base height, so |x*_b| measures a reachable pose."""
    min_base_height: Annotated[float, Check(ge=0.0, le=1.0)] = 0.1
    """Termination: base lower than terrain + this [m]."""
    max_base_speed: Annotated[float, Check(ge=1e-3, le=1e6)] = 50.0
    """A base faster than this [m/s] counts as a physics blow-up and is reset."""
    curriculum: bool = True
    """Move a robot one difficulty row up (final distance < reach_radius) or down (> 2 m) at each episode end."""
    curriculum_finish: Annotated[Literal["spread", "clamp"], FIXED] = "spread"
    """What happens past the last difficulty row: 'spread', the authors' (the robot is finished and from then on
    every reset puts it on a random row and column, so it sees every tile type and never stays at one level), or
    'clamp' (it stays on the last row; each world keeps its column for the whole run). Robots start on row 0 of the
    terrain's start columns (the ring columns of 'dominic', every column otherwise)."""

    action_rate_of: Literal["joint_targets", "actions"] = "joint_targets"
    """Regulariser: what the action rate measures. 'joint_targets': x = |q*_t - q*_(t-1)| = robot.action_scale
    |a_t - a_(t-1)| [rad], the change of the joint targets the policy commands (before the joint clamps). 'actions':
    x = |a_t - a_(t-1)| of the raw policy outputs, 4x larger: at the initial action std of 1, x ~ sqrt(24) and
    r = exp(-24) ~ 0, so the regulariser group (a product) is 0 whatever the policy does and has no gradient to
    leave 0 by (docs/results.md measures it). The paper does not define the scale; the authors' sigma is 1.0
    (docs/method.md)."""
    sigma_action_rate: Annotated[float, SIGMA] = 1.0
    """Regulariser: sigma of the action rate x (see action_rate_of)."""
    sigma_contact: Annotated[float, SIGMA] = 1.0
    """Regulariser: sigma of the number of non-foot colliders in contact."""
    sigma_foot_force: Annotated[float, SIGMA] = 1.0
    """Regulariser: sigma of the horizontal foot force over the robot's weight."""
    sigma_gravity: Annotated[float, SIGMA] = 1.0
    """Regulariser: sigma of |g_b - g_w| (roll and pitch)."""
    sigma_torque: Annotated[float, SIGMA] = 300.0
    """Regulariser: sigma of the sum over substeps of sum_j tau_j^2 [N^2 m^2]."""
    sigma_stall: Annotated[float, SIGMA] = 0.1
    """Regulariser: sigma of max(stall_speed - |v_xy|, 0) while the target is far [m/s]."""
    stall_speed: Annotated[float, Check(ge=0.0, le=10.0)] = 0.3
    """Regulariser: the minimum planar speed while the target is far [m/s]."""
    sigma_joint_default: Annotated[float, SIGMA] = 5.0
    """Style: sigma of |q - q0| [rad]."""
    joint_default_cap: Annotated[float, Check(ge=1e-6, le=1.0)] = 0.9
    """Style: r_q = min(exp(-(|q - q0| / sigma)^2), cap) / cap."""
    reach_radius: Annotated[float, Check(ge=1e-3, le=10.0)] = 0.25
    """The target counts as reached within this distance [m]: the yaw reward, the stall and alignment terms, a success
    in the training statistics and the evaluation, and a curriculum row up."""
    contact_threshold: Annotated[float, Check(ge=0.0, le=1e3)] = 0.1
    """A collider is in contact when its contact force exceeds this [N]."""

    def __post_init__(self):
        check_fields(self, "env.")

    def _check_relations(self, prefix: str) -> None:
        if self.member_worlds is not None and self.num_envs % self.member_worlds:
            bad(f"{prefix}member-worlds", self.member_worlds, f"a divisor of --{prefix}num-envs ({self.num_envs})")
        if self.decimation % 2:
            bad(
                f"{prefix}decimation",
                self.decimation,
                "an even integer in [2, 16] (the state buffers swap per substep)",
            )
        delay = self.robot.actuator_delay_substeps
        if self.decimation < delay:
            bad(f"{prefix}decimation", self.decimation, f">= --{prefix}robot.actuator-delay-substeps ({delay})")
        if self.episode_length_s < 2 * self.step_dt:
            bad(f"{prefix}episode-length-s", self.episode_length_s, f">= two policy steps ({2 * self.step_dt:g} s)")
        if self.task_window_s > self.episode_length_s:
            bad(
                f"{prefix}task-window-s", self.task_window_s, f"<= --{prefix}episode-length-s ({self.episode_length_s})"
            )
        culled = self.sim.terrain_collision == "boxes" and self.sim.box_pair_columns is not None
        if culled and self.curriculum and self.curriculum_finish == "spread":
            bad(
                f"{prefix}sim.box-pair-columns",
                self.sim.box_pair_columns,
                f"None with --{prefix}curriculum-finish spread (finished robots move to any column)",
            )
        limit = TerrainCfg.barrier_radius / math.sqrt(2.0)  # the ring's inner radius over the spawn square's corner
        if self.terrain in ("barrier", "mixed") and self.spawn_xy >= limit:
            bad(
                f"{prefix}spawn-xy",
                self.spawn_xy,
                f"< {limit:.4f} on '{self.terrain}' (the barrier ring must clear it)",
            )

    def terrain_cfg(self) -> TerrainCfg:
        """The terrain this config builds: the kind's preset with these rows, columns, seed, spawn square and box
        heights."""
        kw = dict(seed=self.terrain_seed, spawn_half_extent=self.spawn_xy)
        if self.terrain_rows is not None:
            kw["rows"] = self.terrain_rows
        if self.terrain_cols is not None:
            kw["cols"] = self.terrain_cols
        if self.terrain_box_height_max is not None:
            kw["box_height_range"] = (TerrainCfg.box_height_range[0], self.terrain_box_height_max)
        if self.terrain_eval_box_height is not None:
            kw["eval_box_height"] = self.terrain_eval_box_height
        return make_terrain_cfg(self.terrain, **kw)

    @property
    def step_dt(self) -> float:
        """Policy step [s]."""
        return self.sim_dt * self.decimation

    @property
    def max_episode_length(self) -> int:
        """Episode length in policy steps."""
        return int(round(self.episode_length_s / self.step_dt))
