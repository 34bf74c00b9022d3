"""The one module that knows Newton's simulation API.

``Solo12Sim`` builds ``world_count`` Solo12 worlds from one robot builder (``ModelBuilder.replicate`` with zero
spacing: worlds never collide with each other, so robots may overlap in space), one global static terrain (the
trimesh, a height field sampled from it, or the boxes it is built from: ``SimCfg.terrain_collision``), Newton's
``CollisionPipeline`` (MuJoCo would treat a concave mesh as its convex hull) and ``SolverMuJoCo`` (MuJoCo Warp). The
env drives it one physics substep at a time and writes joint torques itself (PD in a Warp kernel, which makes the
actuator delay and the torque penalty explicit); MuJoCo's own actuators are off.
"""

from __future__ import annotations

import mujoco_warp
import newton
import numpy as np
import warp as wp

from dominic_newton.terrains import Terrain

from .robot import Solo12
from .sim_cfg import SimCfg

__all__ = ["SOLVER_LIMIT_BITS", "Solo12Sim"]

SOLVER_LIMIT_BITS = int(mujoco_warp.OverflowType.ITERATIONS | mujoco_warp.OverflowType.LS_ITERATIONS)
"""The bits of ``Solo12Sim.overflow`` that say the solver or its line search stopped at its iteration limit
(``SimCfg.solver_iterations``, ``ls_iterations``): that substep's solve is less converged. Every other bit is a
buffer that did not fit (``SolverMuJoCo.OverflowBits``: a contact or a constraint row dropped)."""

# The fields of MuJoCo Warp's data that outlive a step (Solo12Sim.solver_state_arrays)
_SOLVER_STATE = ("qacc_warmstart", "cqacc_warmstart", "qacc", "qpos", "qvel", "act", "time")


@wp.kernel
def _contact_force_per_shape_kernel(
    contact_count: wp.array[wp.int32],
    shape0: wp.array[wp.int32],
    shape1: wp.array[wp.int32],
    contact_f: wp.array[wp.spatial_vector],
    shape_slot: wp.array[wp.int32],
    # output: accumulated contact force on each robot collider [world_count * robot_shape_count]
    shape_force: wp.array[wp.vec3],
):
    tid = wp.tid()
    if tid >= contact_count[0]:
        return
    f = wp.spatial_top(contact_f[tid])
    s0 = shape_slot[shape0[tid]]
    s1 = shape_slot[shape1[tid]]
    # the solver reports the force on shape0; shape1 receives the opposite
    if s0 >= 0:
        wp.atomic_add(shape_force, s0, f)
    if s1 >= 0:
        wp.atomic_add(shape_force, s1, -f)


class Solo12Sim:
    """Batched Solo12 worlds on one static terrain.

    Args:
        robot: the robot description.
        terrain: the built terrain (world frame [m]): its trimesh (``vertices``, ``faces``) and the boxes it is made of
            on the ground (``boxes``, ``bounds``); ``cfg.terrain_collision`` says which the collision pipeline gets.
        cfg: the contact detection distance and the terrain's collision representation.
        world_count: number of worlds (one robot each).
        device: Warp device string ("cpu", "cuda:0").
        sim_dt: physics step [s].
        friction: float [world_count] friction coefficient of each world's robot shapes.
        added_base_mass: float [world_count] mass added to each world's base [kg].
        world_columns: int [world_count] the terrain's tile column of each world (``cfg.box_pair_columns`` pairs its
            colliders with the boxes near that column).

    Layout facts for the env (all per world, identical across worlds):
        ``coords_per_world`` (7 free-joint coordinates + 12 joints), ``dofs_per_world`` (6 + 12),
        ``bodies_per_world``, ``base_body`` (local index of base_link), ``robot_shape_labels`` and
        ``robot_shape_is_foot`` (the colliders whose contact forces are sensed), ``joint_coord_index`` (local
        coordinate index of each of the robot's 12 joints in ``Solo12.joint_names`` order) and ``joint_dof_index``.
        ``terrain_shapes`` are the terrain's static shape indices (one for the mesh or the height field; the ground
        plane, then one box per row of ``terrain.boxes``, for the boxes); ``heightfield`` the ``newton.Heightfield``
        it collides as, or None.
    """

    def __init__(
        self,
        robot: Solo12,
        terrain: Terrain,
        cfg: SimCfg,
        *,
        world_count: int,
        device: str,
        sim_dt: float,
        friction: np.ndarray,
        added_base_mass: np.ndarray,
        world_columns: np.ndarray,
    ):
        self.robot = robot
        self.cfg = cfg
        self.world_count = world_count
        self.device = wp.get_device(device)
        self.sim_dt = sim_dt
        with wp.ScopedDevice(self.device):
            self._build(terrain, friction, added_base_mass, world_columns)

    # ------------------------------------------------------------------ construction
    def _robot_builder(self) -> newton.ModelBuilder:
        robot_cfg = self.robot.cfg
        b = newton.ModelBuilder()
        b.rigid_gap = self.cfg.contact_gap
        newton.solvers.SolverMuJoCo.register_custom_attributes(b)
        b.add_urdf(
            str(self.robot.urdf_path),
            xform=wp.transform(wp.vec3(0.0, 0.0, robot_cfg.spawn_height), wp.quat_identity()),
            floating=True,
            enable_self_collisions=False,
            collapse_fixed_joints=True,
            hide_visuals=True,
        )
        # the STL collision meshes stay out of the simulation: primitives below replace them
        for i in range(b.shape_count):
            b.shape_flags[i] = int(b.shape_flags[i]) & ~int(newton.ShapeFlags.COLLIDE_SHAPES)
        first_robot_shape = b.shape_count
        body_names = [label.split("/")[-1] for label in b.body_label]
        self.body_names = body_names
        # the links that absorbed a fixed child (the lower legs and their feet): the parallel-axis inertia, in place of
        # Newton's (Solo12.fused_inertias says what Newton 1.8 gets wrong)
        for link, inertia in self.robot.fused_inertias().items():
            b.body_inertia[body_names.index(link)] = wp.mat33(*[x for row in inertia for x in row])
        base = body_names.index("base_link")
        # massless colliders: the URDF's inertials already carry the robot's 2.5 kg
        shape_cfg = newton.ModelBuilder.ShapeConfig(density=0.0)
        for c in self.robot.colliders():
            body = body_names.index(c.link)
            xform = wp.transform(wp.vec3(*c.pos), wp.quat_identity())
            if c.kind == "box":
                hx, hy, hz = c.size
                b.add_shape_box(body, xform=xform, hx=hx, hy=hy, hz=hz, cfg=shape_cfg, label=c.label)
            elif c.kind == "capsule":
                radius, half_height = c.size
                b.add_shape_capsule(
                    body, xform=xform, radius=radius, half_height=half_height, cfg=shape_cfg, label=c.label
                )
            else:
                b.add_shape_sphere(body, xform=xform, radius=c.size[0], cfg=shape_cfg, label=c.label)
        robot_shapes = list(range(first_robot_shape, b.shape_count))
        # a robot never collides with itself (as in the original): only with the terrain
        for i, a in enumerate(robot_shapes):
            for c in robot_shapes[i + 1 :]:
                b.add_shape_collision_filter_pair(a, c)
        self.shapes_per_world = b.shape_count
        self._robot_shapes = robot_shapes
        self.robot_shape_labels = [b.shape_label[s].split("/")[-1] for s in robot_shapes]
        self.robot_shape_is_foot = [label.endswith("_foot_collider") for label in self.robot_shape_labels]

        joint_names = [label.split("/")[-1] for label in b.joint_label]
        self.joint_coord_index = [b.joint_q_start[joint_names.index(n)] for n in self.robot.joint_names]
        self.joint_dof_index = [b.joint_qd_start[joint_names.index(n)] for n in self.robot.joint_names]
        for name, q0 in zip(self.robot.joint_names, self.robot.default_q, strict=True):
            b.joint_q[b.joint_q_start[joint_names.index(name)]] = q0
        # torques come from our PD kernel through control.joint_f: no MuJoCo actuators
        for i in range(len(b.joint_target_ke)):
            b.joint_target_ke[i] = 0.0
            b.joint_target_kd[i] = 0.0
            b.joint_armature[i] = robot_cfg.armature
        for i in range(len(b.joint_target_mode)):
            b.joint_target_mode[i] = int(newton.JointTargetMode.NONE)
        self.coords_per_world = b.joint_coord_count
        self.dofs_per_world = b.joint_dof_count
        self.bodies_per_world = b.body_count
        self.base_body = base
        self.robot_mass = float(sum(b.body_mass))
        return b

    def _add_terrain(self, main: newton.ModelBuilder, terrain: Terrain) -> list[int]:
        """The static terrain shapes of ``SimCfg.terrain_collision`` on body -1; returns their shape indices.

        ``"mesh"``: the trimesh. ``"heightfield"``: a height field whose node (row, col) is a downward ray cast onto the
        trimesh at x = x_min + col * res, y = y_min + row * res (Newton's rasteriser; heights are linear inside a cell,
        so a box edge is a one-cell slope). ``"boxes"``: the rows of ``terrain.boxes`` that the trimesh is built from,
        one box primitive each, on a ground plane at z = 0 over ``terrain.bounds`` (the slab's top face)."""
        cfg = self.cfg
        self.heightfield = None
        if cfg.terrain_collision == "boxes":
            return self._add_terrain_boxes(main, terrain)
        vertices = np.asarray(terrain.vertices, np.float32)
        faces = np.asarray(terrain.faces, np.int32)
        if cfg.terrain_collision == "mesh":
            return [main.add_shape_mesh(-1, mesh=newton.Mesh(vertices, faces.flatten()), label="terrain")]
        mesh = wp.Mesh(points=wp.array(vertices, dtype=wp.vec3), indices=wp.array(faces.flatten(), dtype=wp.int32))
        span = float((vertices[:, :2].max(axis=0) - vertices[:, :2].min(axis=0)).max())
        cells = int(np.ceil(span / cfg.heightfield_resolution)) + 2  # no cap: the resolution is what was asked
        heightfield, xform = newton.Heightfield.create_from_mesh(
            mesh, cfg.heightfield_resolution, max_cells_per_axis=cells
        )
        self.heightfield = heightfield
        return [main.add_shape_heightfield(xform=xform, heightfield=heightfield, label="terrain")]

    @staticmethod
    def _add_terrain_boxes(main: newton.ModelBuilder, terrain: Terrain) -> list[int]:
        """The ground as a plane of the terrain's extent and every obstacle as a box primitive.

        The ground slab's top (z = 0 over ``bounds``) is a plane of that width and length: its contacts with spheres,
        capsules and boxes are analytic (a box slab's with capsules and boxes would go through GJK/MPR), and its
        finite extent bounds its AABB to the terrain, so that a collider off the terrain or above the ground is culled
        by the broad phase as with the slab. Box k is row k of ``terrain.boxes``: centre, half the side lengths, yaw
        about z. The boxes stand on the plane and overlap each other; static-static pairs never collide."""
        (xmin, ymin), (xmax, ymax) = terrain.bounds
        centre = wp.vec3(0.5 * (xmin + xmax), 0.5 * (ymin + ymax), 0.0)
        shapes = [
            main.add_shape_plane(
                xform=wp.transform(centre, wp.quat_identity()),
                width=xmax - xmin,
                length=ymax - ymin,
                label="terrain_ground",
            )
        ]
        z = wp.vec3(0.0, 0.0, 1.0)
        for k, (cx, cy, cz, sx, sy, sz, yaw) in enumerate(np.asarray(terrain.boxes, np.float64)):
            xform = wp.transform(wp.vec3(cx, cy, cz), wp.quat_from_axis_angle(z, float(yaw)))
            shapes.append(
                main.add_shape_box(-1, xform=xform, hx=0.5 * sx, hy=0.5 * sy, hz=0.5 * sz, label=f"terrain_box_{k}")
            )
        return shapes

    def _nearby_box_pairs(self, terrain: Terrain, world_columns: np.ndarray, reach: int) -> wp.array:
        """The model's contact pairs less those of a world's collider with a box more than ``reach`` tile columns
        from the world's column (``SimCfg.box_pair_columns``); the ground plane's pairs all stay, in order."""
        m = self.model
        pairs = m.shape_contact_pairs.numpy().reshape(-1, 2)
        column = np.full(m.shape_count, -1)  # the tile column of each terrain box, -1 for every other shape
        column[self.terrain_shapes[1:]] = terrain.box_tile[:, 1]
        world = m.shape_world.numpy()  # -1 for the terrain's shapes
        box_column = column[pairs].max(axis=1)  # a pair holds one static shape: a box, or the plane (-1)
        pair_world = world[pairs].max(axis=1)
        keep = (box_column < 0) | (np.abs(box_column - world_columns[pair_world]) <= reach)
        return wp.array(pairs[keep].astype(np.int32), dtype=wp.vec2i)

    def _triangle_pairs(self, kind: str) -> int | None:
        """``CollisionPipeline(max_triangle_pairs=)``: the flag's pairs per collider and world, else Newton's estimate
        (None) on the mesh and the height field. The boxes route no pair through the triangle-pair buffer, which Newton
        then does not allocate, but its estimate still cost 0.87 s of building 4096 worlds (2-core CPU) and warned of
        779 MiB at 6144 worlds: they get one pair per collider and world."""
        per_collider = self.cfg.triangle_pairs_per_collider
        if per_collider is None and kind == "boxes":
            per_collider = 1
        return None if per_collider is None else per_collider * len(self._robot_shapes) * self.world_count

    def _build(self, terrain, friction, added_base_mass, world_columns):
        robot_builder = self._robot_builder()
        main = newton.ModelBuilder()
        main.rigid_gap = self.cfg.contact_gap  # the terrain's
        newton.solvers.SolverMuJoCo.register_custom_attributes(main)
        main.replicate(robot_builder, self.world_count, spacing=(0.0, 0.0, 0.0))
        self.terrain_shapes = self._add_terrain(main, terrain)
        self.model = main.finalize()
        m = self.model

        # domain randomisation, fixed per world for the whole run: friction and added base mass
        n_shapes = self.shapes_per_world
        mu = m.shape_material_mu.numpy()
        slot = np.full(m.shape_count, -1, np.int32)
        n_robot = len(self._robot_shapes)
        for w in range(self.world_count):
            for k, s in enumerate(self._robot_shapes):
                mu[w * n_shapes + s] = friction[w]
                slot[w * n_shapes + s] = w * n_robot + k
        m.shape_material_mu.assign(mu)
        mass = m.body_mass.numpy()
        inertia = m.body_inertia.numpy()
        base_idx = np.arange(self.world_count) * self.bodies_per_world + self.base_body
        scale = (mass[base_idx] + added_base_mass) / mass[base_idx]
        mass[base_idx] *= scale
        inertia[base_idx] *= scale[:, None, None]
        m.body_mass.assign(mass)
        m.body_inv_mass.assign(np.where(mass > 0, 1.0 / np.maximum(mass, 1e-12), 0.0).astype(np.float32))
        m.body_inertia.assign(inertia)
        m.body_inv_inertia.assign(np.linalg.inv(inertia.astype(np.float64)).astype(np.float32))
        self.shape_slot = wp.array(slot, dtype=wp.int32)

        self.state_0 = m.state()
        self.state_1 = m.state()
        self.control = m.control()
        newton.eval_fk(m, self.state_0.joint_q, self.state_0.joint_qd, self.state_0)
        kind = self.cfg.terrain_collision
        nconmax, njmax = self.cfg.capacity
        # The explicit broad phase (Newton's default, named here because the boxes depend on it) tests a fixed list of
        # pairs, every robot collider with every static terrain shape: 13 (K + 1) per world for K boxes (mixed
        # terrain, 4096 worlds: 68.5 M AABB tests per substep in one launch with no sort; the pair lists and, on CUDA,
        # the GJK/MPR buffers of the capsule- and base-box pairs take about 4 GB), or with the boxes near the world's
        # tile column (box_pair_columns: about half of them on 5 columns). SAP and NxN pay for the static
        # shapes in every world instead: Newton appends the global shapes to each world's segment, so SAP sorts
        # 13 + K + 1 keys per world per substep and its sweep visits every overlap of two static AABBs along its fixed
        # axis before discarding it (27 k visits per world on the mixed terrain against 16.7 k explicit tests; Warp
        # CPU, 64 worlds: 58.5 ms per collide against 12.6 ms), and NxN tests (13 + K + 1)^2 / 2 pairs per world.
        # The capacity: the height field's contacts overflow the pipeline's own estimate (65 per world here), and the
        # boxes' estimate is thousands per world (5 per candidate pair): give both the solver's. The mesh keeps
        # Newton's estimate unless the flag names one.
        reach = self.cfg.box_pair_columns
        self.collision = newton.CollisionPipeline(
            m,
            broad_phase="explicit",
            shape_pairs_filtered=self._nearby_box_pairs(terrain, world_columns, reach)
            if kind == "boxes" and reach is not None
            else None,
            rigid_contact_max=None
            if kind == "mesh" and self.cfg.contacts_per_world is None
            else nconmax * self.world_count,
            max_triangle_pairs=self._triangle_pairs(kind),
        )
        self.contacts = self.collision.contacts()
        self.solver = newton.solvers.SolverMuJoCo(
            m,
            use_mujoco_contacts=False,
            solver="newton",
            integrator="implicitfast",
            iterations=self.cfg.solver_iterations,
            ls_iterations=self.cfg.ls_iterations,
            njmax=njmax,
            nconmax=nconmax,
            cone="pyramidal",
        )
        self.solver.notify_model_changed(
            newton.ModelFlags.BODY_INERTIAL_PROPERTIES | newton.ModelFlags.SHAPE_PROPERTIES
        )
        kinds = self.solver.ObservableKind
        self.observables = self.solver.observables({kinds.CONTACT_F, kinds.OVERFLOW}, contacts=self.contacts)
        self.overflow = self.observables.overflow
        self.shape_force = wp.zeros(self.world_count * len(self._robot_shapes), dtype=wp.vec3)
        self.articulation_mask = wp.zeros(m.articulation_count, dtype=wp.bool)

    # ------------------------------------------------------------------ stepping
    def substep(self, *, sense_contacts: bool = False):
        """One physics step of ``sim_dt``: collide, integrate, swap states.

        With ``sense_contacts`` the solver exports contact forces and ``shape_force`` receives the total contact
        force [N] on every robot collider, world frame, shape [world_count * robot_shape_count], in the order of
        ``robot_shape_labels`` (base, then per leg thigh, shank, foot), and
        ``overflow`` [world_count] each world's ``SolverMuJoCo.OverflowBits`` of the step: a buffer that did not fit
        (a contact or a constraint row dropped) or, in ``SOLVER_LIMIT_BITS``, a solve stopped at its iteration limit.
        Asking for them adds Newton's own launches to the solver step, so the env asks once per policy step, on its
        last substep: a buffer too small for the contacts overflows on consecutive substeps, so the sample finds it.
        """
        self.state_0.clear_forces()
        self.collision.collide(self.state_0, self.contacts)
        self.solver.step(
            self.state_0,
            self.state_1,
            self.control,
            self.contacts,
            self.sim_dt,
            observables=self.observables if sense_contacts else None,
        )
        self.state_0, self.state_1 = self.state_1, self.state_0
        if sense_contacts:
            self.shape_force.zero_()
            c = self.contacts
            wp.launch(
                _contact_force_per_shape_kernel,
                dim=c.rigid_contact_max,
                inputs=[
                    c.rigid_contact_count,
                    c.rigid_contact_shape0,
                    c.rigid_contact_shape1,
                    self.observables.contact_f,
                    self.shape_slot,
                ],
                outputs=[self.shape_force],
            )

    def solver_state_arrays(self) -> dict[str, wp.array]:
        """What the solver carries from one step to the next, by name: MuJoCo Warp's warm start (``qacc_warmstart``,
        ...), its own copies of the state and its clock. Saved and restored with the Newton state, a run continues bit
        for bit (``LocalNavEnv.state_dict``)."""
        data = self.solver.mjw_data
        return {name: getattr(data, name) for name in _SOLVER_STATE}

    def refresh_kinematics(self, world_mask: wp.array):
        """Recompute body poses of the masked worlds from their joint coordinates (after a reset)."""
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0, mask=world_mask)
