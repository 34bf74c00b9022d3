"""How Newton simulates the task's worlds, ``SimCfg``: the ``--env.sim.*`` flags of ``train_solo.py``.

The contact detection distance and what the collision pipeline collides the robots with. They say how contacts are
computed, not what the robot or the task is, so they sit beside the robot's description (``Solo12Cfg``) rather than
in it; ``Solo12Sim`` reads them. Every field is ``FIXED``: it is built into the Newton model and its collision pipeline.

The physics step and the decimation stay on ``LocalNavEnvCfg`` (``sim_dt``, ``decimation``): they are the task's clock
(the 50 Hz policy step, the episode length in steps, the actuator delay in substeps), which the exported policy keeps
and a sim-to-sim evaluation replays. This module imports no Warp.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from .config import FIXED, Check, check_fields

__all__ = ["CONTACT_CAPACITY", "TERRAIN_COLLISIONS", "SimCfg"]

TERRAIN_COLLISIONS = ("mesh", "heightfield", "boxes")
"""Allowed values of :attr:`SimCfg.terrain_collision`."""

# MuJoCo Warp's (nconmax, njmax) per world for each terrain representation. A foot sphere on the mesh meets one or two
# large triangles and keeps 1-2 contacts; on a height field it overlaps several small cells and Newton's per-pair
# reduction keeps 6-14 (eval box, standing, 0.1-0.02 m cells: 24-74 contacts per world against 9 on the mesh; box
# terrain, random actions: 27-93 against 7.5, benchmarks/contact_counts.py), which overflowed 32 / 64 and let the
# solver drop contacts.
# The boxes give about the mesh's contacts (box terrain, hardest row, random actions, 256 worlds: 8.1 per world against
# 7.8, at most 23 in one world and 28 of its 64 constraint rows; benchmarks/contact_counts.py): the mesh's capacity.
CONTACT_CAPACITY = {"mesh": (32, 64), "heightfield": (128, 512), "boxes": (32, 64)}
"""(contacts, constraint rows) per world of each terrain representation, where ``SimCfg`` leaves them None."""


@dataclass(frozen=True, kw_only=True)
class SimCfg:
    """Contact detection and the terrain's collision representation (docs/performance.md, "Terrain collision
    paths")."""

    contact_gap: Annotated[float, Check(gt=0.0, le=0.2), FIXED] = 0.02
    """Contact detection distance [m] of every collider and of the terrain, in (0, 0.2]: shape pairs closer than this
    become (speculative) contacts for the solver. Newton's default, 0.1 m, doubles the collision work with the
    capsules' and the base's speculative contacts (H100, 4096 worlds: 322 ms against 162 ms of collision kernels per
    48-step rollout, docs/performance.md); 2 cm still covers 4 m/s of approach within one 5 ms substep."""
    terrain_collision: Annotated[Literal[TERRAIN_COLLISIONS], FIXED] = "mesh"
    """What Newton's collision pipeline collides the colliders with: ``"mesh"``, the terrain's trimesh (a BVH query
    over all of its triangles per collider), ``"heightfield"``, a ``newton.Heightfield`` ray-cast from that trimesh
    every ``heightfield_resolution`` metres (a grid-cell lookup; a box edge becomes a slope one cell wide), or
    ``"boxes"``, the boxes the trimesh is built from as static box primitives on a ground plane (analytic or GJK
    contacts, no triangles; the broad phase tests each collider against the boxes of ``box_pair_columns``). The height
    scan, the viewer and the evaluation always use the trimesh."""
    box_pair_columns: Annotated[int | None, Check(ge=0, le=1000), FIXED] = None
    """With ``terrain_collision="boxes"``: the broad phase pairs a world's colliders with the ground plane and with the
    boxes of the tile columns at most this many columns from its own, not with every box (None). Only where a world
    keeps its column for the whole run (``curriculum_finish="clamp"``), so that one column either side leaves out only
    boxes more than 1.5 tiles (12 m) sideways from its column's centre: a robot spawned within 2 m of a tile centre
    would need more than 1.6 m/s sideways for all of a 6 s episode to reach them. Same contacts while no robot travels
    that far; 52 % of the pair tests on the box terrain of 5 columns."""
    heightfield_resolution: Annotated[float, Check(ge=0.005, le=0.5), FIXED] = 0.05
    """Grid spacing of the ``"heightfield"`` terrain [m]: box edges are this sharp, and a finer grid
    gives each foot more contacts (box terrain: 27, 49, 93 per world at 0.1, 0.05, 0.02 m against 7.5 on the mesh)."""

    contacts_per_world: Annotated[int | None, Check(ge=1, le=4096), FIXED] = None
    """Rigid contacts each world may hold in one substep, in [1, 4096], or None for the terrain representation's
    capacity (``CONTACT_CAPACITY``: 32 on the mesh and the boxes, 128 on the height field). It sizes both Newton's
    contact buffer (``CollisionPipeline(rigid_contact_max=)``, this times the worlds) and MuJoCo Warp's
    (``SolverMuJoCo(nconmax=)``). A contact beyond it is dropped and counted in the metrics' ``contact_overflows``."""
    constraints_per_world: Annotated[int | None, Check(ge=1, le=16384), FIXED] = None
    """MuJoCo Warp's constraint rows per world (``SolverMuJoCo(njmax=)``), in [1, 16384], or None for the terrain
    representation's capacity (``CONTACT_CAPACITY``: 64 on the mesh and the boxes, 512 on the height field); a
    pyramidal contact takes 4 rows, a joint limit 1. An overflow is counted in ``contact_overflows``."""
    triangle_pairs_per_collider: Annotated[int | None, Check(ge=1, le=4096), FIXED] = None
    """Triangle pairs Newton's narrow phase may keep per robot collider and world in one substep on the mesh and the
    height field, in [1, 4096] (``CollisionPipeline(max_triangle_pairs=)`` is this times the colliders and worlds), or
    None for Newton's estimate (128, and at least 1 M pairs in all: 6.8 M and 474 MiB at 4096 worlds). On the
    hardest box tiles under random actions the 104 colliders of 8 worlds used at most 1.4 each, and 2 gave Newton's
    estimate's contacts to the bit (1 did not). An overflow makes Newton print "Triangle pair buffer overflowed". The
    boxes use none: Newton allocates no such buffer for them, and None gives them 1 instead of its estimate."""
    solver_iterations: Annotated[int, Check(ge=1, le=1000), FIXED] = 10
    """Iterations of MuJoCo Warp's Newton solver per substep (``SolverMuJoCo(iterations=)``), in [1, 1000]."""
    ls_iterations: Annotated[int, Check(ge=1, le=1000), FIXED] = 10
    """Line-search iterations per solver iteration (``SolverMuJoCo(ls_iterations=)``), in [1, 1000]. When a world
    needs more, MuJoCo Warp prints "linesearch iterations limit reached" and that step's solve stops early (MuJoCo's
    default is 50)."""

    def __post_init__(self):
        check_fields(self, "env.sim.")

    @property
    def capacity(self) -> tuple[int, int]:
        """(contacts, constraint rows) per world: the flags, or the terrain representation's capacity."""
        contacts, rows = CONTACT_CAPACITY[self.terrain_collision]
        return (self.contacts_per_world or contacts, self.constraints_per_world or rows)
