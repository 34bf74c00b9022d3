"""Solo12: the robot description (URDF, joints, default pose, colliders, PD gains).

The URDF comes from the installed ``example-robot-data`` package (never a copied file). Newton loads it for
simulation, with the STL collision meshes replaced by primitives (``Solo12.colliders``, docs/method.md);
yourdfpy parses it for its joints (``Solo12.urdf``), the viewer for its visual meshes
(``dominic_newton.viz.recording.load_robot_visuals``).
"""

from __future__ import annotations

import math
import pathlib
import sys
from dataclasses import dataclass, field
from typing import Annotated, Literal

from .config import FIXED, Check, bad, check_fields

__all__ = ["SOLO12_URDF_RELPATH", "Collider", "Solo12", "Solo12Cfg", "find_solo12_urdf"]

SOLO12_URDF_RELPATH = "cmeel.prefix/share/example-robot-data/robots/solo_description/robots/solo12.urdf"
LEGS = ("FL", "FR", "HL", "HR")
JOINT_KINDS = ("HAA", "HFE", "KFE")


def find_solo12_urdf() -> pathlib.Path:
    """Path of ``solo12.urdf`` inside the installed example-robot-data package.

    Raises:
        FileNotFoundError: when example-robot-data is not installed.
    """
    for entry in sys.path:
        candidate = pathlib.Path(entry, SOLO12_URDF_RELPATH)
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(
        "robot.urdf: solo12.urdf was not found in any sys.path entry under "
        f"'{SOLO12_URDF_RELPATH}'; install it with `pip install example-robot-data` or pass Solo12Cfg(urdf=PATH)"
    )


POSITIVE = Check(gt=0.0)


@dataclass(frozen=True, kw_only=True)
class Solo12Cfg:
    """Physical parameters of Solo12 (docs/method.md, "Task"); the ``--env.robot.*`` flags of ``train_solo.py``."""

    urdf: Annotated[str | None, FIXED] = None
    """Path of solo12.urdf; None finds it in the installed example-robot-data package."""
    kp: Annotated[float, POSITIVE] = 2.5
    """PD stiffness [N m / rad]."""
    kd: Annotated[float, POSITIVE] = 0.1
    """PD damping [N m s / rad]."""
    torque_limit: Annotated[float, POSITIVE] = 2.5
    """Symmetric joint torque limit [N m]."""
    action_scale: Annotated[float, POSITIVE] = 0.25
    """Joint target = default pose + action_scale * action [rad]."""
    actuator_delay_substeps: Annotated[int, Check(ge=0, le=16)] = 3
    """Actuator delay in physics substeps (3 x 5 ms = 15 ms); at most the decimation."""
    armature: Annotated[float, Check(ge=0.0, le=10.0), FIXED] = 0.01
    """Joint armature [kg m^2] (rotor inertia), keeps the light legs numerically stiff-safe."""
    hip_clamp: Annotated[float, Check(gt=0.0, le=2 * math.pi)] = 0.9
    """|HAA target| limit [rad]."""
    thigh_clamp: Annotated[float, Check(gt=0.0, le=2 * math.pi)] = math.pi / 2
    """|HFE target| limit [rad]."""
    knee_clamp: Annotated[float, Check(gt=0.0, le=2 * math.pi)] = math.pi
    """|KFE target| limit [rad]."""
    spawn_height: Annotated[float, POSITIVE] = 0.4
    """Base height above the terrain at spawn [m] (training resets and evaluation placements)."""
    base_box: Annotated[tuple[float, float, float], Check(gt=0.0, le=2.0), FIXED] = (0.45, 0.10, 0.04)
    """Base collider extents [m]."""
    foot_radius: Annotated[float, POSITIVE, FIXED] = 0.0175
    """Foot sphere radius [m]."""
    foot_offset_z: Annotated[float, Check(ge=-1.0, le=1.0), FIXED] = -0.16
    """Foot sphere centre below the knee, in the lower-leg frame [m]."""
    leg_capsule_radius: Annotated[float, POSITIVE, FIXED] = 0.012
    """Radius of the thigh and shank capsules [m] (their contacts are penalised)."""

    def __post_init__(self):
        check_fields(self, "env.robot.")

    def _check_relations(self, prefix: str) -> None:
        if self.urdf is not None and not pathlib.Path(self.urdf).is_file():
            bad(f"{prefix}urdf", self.urdf, "an existing solo12.urdf file, or None (the installed example-robot-data)")


def default_joint_angle(joint_name: str) -> float:
    """The default pose (docs/method.md): HAA 0, HFE +pi/4 front / -pi/4 hind, KFE -pi/2 front / +pi/2 hind [rad]."""
    leg, kind = joint_name.split("_")
    sign = 1.0 if leg.startswith("F") else -1.0
    return {"HAA": 0.0, "HFE": sign * math.pi / 4, "KFE": -sign * math.pi / 2}[kind]


@dataclass(frozen=True, kw_only=True)
class Collider:
    """One primitive collider, in its link's frame (no rotation: capsules lie along the link's z axis).

    ``size`` follows MuJoCo's geom sizes [m]: box (hx, hy, hz) half extents, capsule (radius, half length of the
    cylinder part), sphere (radius,)."""

    label: str
    link: str
    kind: Literal["box", "capsule", "sphere"]
    pos: tuple[float, float, float]
    size: tuple[float, ...]


@dataclass
class Solo12:
    """What the framework knows of Solo12: its URDF, joint order, default pose and target clamps.

    Attributes:
        cfg: the physical parameters.
        urdf_path: the URDF file.
        joint_names: the 12 actuated joints, leg-major (FL, FR, HL, HR) and HAA, HFE, KFE within a leg.
        default_q: default joint angles [rad], same order.
        target_clamp: |target| limit per joint [rad], same order.
    """

    cfg: Solo12Cfg = field(default_factory=Solo12Cfg)
    urdf_path: pathlib.Path = field(init=False)
    joint_names: list[str] = field(init=False)
    default_q: list[float] = field(init=False)
    target_clamp: list[float] = field(init=False)

    def __post_init__(self):
        self.urdf_path = pathlib.Path(self.cfg.urdf) if self.cfg.urdf else find_solo12_urdf()
        self.joint_names = [f"{leg}_{kind}" for leg in LEGS for kind in JOINT_KINDS]
        self.default_q = [default_joint_angle(n) for n in self.joint_names]
        clamp = {"HAA": self.cfg.hip_clamp, "HFE": self.cfg.thigh_clamp, "KFE": self.cfg.knee_clamp}
        self.target_clamp = [clamp[n.split("_")[1]] for n in self.joint_names]
        self._urdf = None

    @property
    def urdf(self):
        """The yourdfpy model (parsed lazily, without meshes; its joints are checked against Solo12's 12)."""
        if self._urdf is None:
            import yourdfpy

            self._urdf = yourdfpy.URDF.load(
                str(self.urdf_path), load_meshes=False, build_scene_graph=False, filename_handler=self._mesh_path
            )
            actuated = [j.name for j in self._urdf.robot.joints if j.type == "revolute"]
            if sorted(actuated) != sorted(self.joint_names):
                raise ValueError(f"robot.urdf={self.urdf_path}: expected Solo12's 12 joints, found {actuated}")
        return self._urdf

    def colliders(self) -> list[Collider]:
        """Primitive colliders for the STL meshes (docs/method.md), in simulation order: the base box, then per
        leg (FL, FR, HL, HR) the thigh capsule, the shank capsule and the foot sphere. Newton's ``Solo12Sim`` and the
        MuJoCo scene of ``dominic_newton.sim2sim`` are both built from this list."""
        cfg = self.cfg
        r = cfg.leg_capsule_radius
        out = [
            Collider(
                label="base_collider",
                link="base_link",
                kind="box",
                pos=(0.0, 0.0, 0.0),
                size=tuple(0.5 * e for e in cfg.base_box),
            )
        ]
        for leg in LEGS:
            side = 1.0 if leg[1] == "L" else -1.0
            # thigh: along -z of the HFE frame towards the knee (0.16 m), shank: from the knee towards the foot
            out += [
                Collider(
                    label=f"{leg}_thigh_collider",
                    link=f"{leg}_UPPER_LEG",
                    kind="capsule",
                    pos=(0.0, side * 0.02, -0.08),
                    size=(r, 0.05),
                ),
                Collider(
                    label=f"{leg}_shank_collider",
                    link=f"{leg}_LOWER_LEG",
                    kind="capsule",
                    pos=(0.0, side * 0.008, -0.075),
                    size=(r, 0.045),
                ),
                Collider(
                    label=f"{leg}_foot_collider",
                    link=f"{leg}_LOWER_LEG",
                    kind="sphere",
                    pos=(0.0, side * 0.008, cfg.foot_offset_z),
                    size=(cfg.foot_radius,),
                ),
            ]
        return out

    def fused_inertias(self) -> dict[str, list[list[float]]]:
        """Inertia tensors [kg m^2] about the merged centre of mass, in the link frame, of every link that absorbs a
        fixed child (Solo12: each lower leg and its foot), by the parallel-axis sum of the URDF's inertials:
        I = sum_i R_i I_i R_i^T + m_i (|d_i|^2 E - d_i d_i^T), d_i = c_i - c, c the merged centre of mass.

        Newton 1.8's ``collapse_fixed_joints`` shifts the child's inertia to the parent frame's origin instead and
        keeps the parent's own tensor about its own centre of mass: about twice the lower legs' inertia (2.99e-4
        against 1.49e-4 kg m^2); ``Solo12Sim`` writes these values over it."""
        import numpy as np

        links = {link.name: link for link in self.urdf.robot.links}

        def inertial(link, to_parent: np.ndarray):
            """(mass, centre of mass, inertia about it) in the parent frame, for a link placed by ``to_parent``."""
            it = link.inertial
            pose = to_parent @ (it.origin if it.origin is not None else np.eye(4))
            rot = pose[:3, :3]
            return float(it.mass), pose[:3, 3], rot @ np.asarray(it.inertia) @ rot.T

        out = {}
        for joint in self.urdf.robot.joints:
            child = links[joint.child]
            if joint.type != "fixed" or child.inertial is None:
                continue
            parts = [inertial(links[joint.parent], np.eye(4)), inertial(child, np.asarray(joint.origin))]
            mass = sum(m for m, _, _ in parts)
            com = sum(m * c for m, c, _ in parts) / mass
            total = np.zeros((3, 3))
            for m, c, inertia in parts:
                d = c - com
                total += inertia + m * (d @ d * np.eye(3) - np.outer(d, d))
            out[joint.parent] = total.tolist()
        return out

    def _mesh_path(self, fname: str) -> str:
        # package://example-robot-data/robots/... -> <share>/example-robot-data/robots/...
        if fname.startswith("package://"):
            share = self.urdf_path.parents[3]
            return str(share / fname[len("package://") :])
        return str(self.urdf_path.parent / fname)
