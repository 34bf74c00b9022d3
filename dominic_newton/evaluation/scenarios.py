"""Evaluation scenes: the run's environment configuration moved to the scene (:func:`evaluation_env_cfg`: a run is
evaluated in the env it trained in, whatever today's defaults are) and where every world starts and aims
(:class:`EvalScenario`: :func:`eval_box_scenario`, the 1.4 m box between spawn and target;
:func:`random_tile_scenario`). NumPy only; the box geometry is ``dominic_newton.terrains.geometry``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from dominic_newton.terrains.geometry import as_boxes

EVAL_TERRAINS: tuple[str, ...] = ("eval_box", "boxes")
"""Evaluation scenes: ``eval_box``, the 1.4 m box between spawn and target (:func:`eval_box_scenario`); ``boxes``,
random tiles of a 4 x 4 grid of box tiles (:func:`random_tile_scenario`)."""


def evaluation_env_cfg(
    run_env_cfg, num_worlds: int, *, terrain: str = "eval_box", pushes: bool = False, seed=None, **fields
):
    """The run's environment configuration moved to the evaluation scene: ``num_worlds`` worlds on ``terrain`` (one
    of :data:`EVAL_TERRAINS`), the clock starting at 0, no curriculum and (unless ``pushes``) no pushes; ``seed``
    (None: the run's) seeds the noise and the domain randomisation; ``fields`` are further ``LocalNavEnvCfg`` fields
    the scene sets. Every other field (rewards, noise, robot, ...) is the run's."""
    if terrain not in EVAL_TERRAINS:
        raise ValueError(f"terrain: got {terrain!r}, allowed: one of {', '.join(EVAL_TERRAINS)}")
    grid = dict(terrain_rows=4, terrain_cols=4) if terrain == "boxes" else dict(terrain_rows=None, terrain_cols=None)
    overrides = dict(num_envs=num_worlds, terrain=terrain, **grid, random_episode_start=False, curriculum=False)
    if not pushes:
        overrides["push_interval_s"] = 0.0
    if seed is not None:
        overrides["seed"] = seed
    return dataclasses.replace(run_env_cfg, **{**overrides, **fields})


@dataclass(kw_only=True)
class EvalScenario:
    """Where every world starts and where its target is."""

    num_skills: int
    """S."""
    num_seeds: int
    """E (episodes per skill)."""
    start_pos_w: np.ndarray
    """[S * E, 3] base spawn positions (m), world frame."""
    start_yaw: np.ndarray
    """[S * E] base yaw at spawn (rad)."""
    target_pos_w: np.ndarray
    """[S * E, 3] target positions (m)."""
    target_yaw: np.ndarray
    """[S * E] target yaw (rad)."""
    boxes: np.ndarray | None
    """[S * E, 7] the obstacle each world must get past (cx, cy, cz, sx, sy, sz, yaw), or None when the scenario
    has no single obstacle (random tiles)."""

    @property
    def skills(self) -> np.ndarray:
        """[S * E] skill of each world."""
        return np.repeat(np.arange(self.num_skills), self.num_seeds)

    @property
    def num_worlds(self) -> int:
        return self.num_skills * self.num_seeds


def check_counts(num_skills: int, num_seeds: int) -> None:
    """ValueError unless there is at least one skill (S) and one seed (E)."""
    if num_skills < 1:
        raise ValueError(f"num_skills must be >= 1, got {num_skills}")
    if num_seeds < 1:
        raise ValueError(f"num_seeds must be >= 1, got {num_seeds}")


def eval_box_scenario(
    terrain,
    *,
    num_skills: int,
    num_seeds: int,
    distance: float = 3.5,
    spawn_height: float,
    target_height: float,
    lateral_jitter: float = 0.1,
    yaw_jitter: float = 0.1,
    seed: int = 0,
) -> EvalScenario:
    """The paper's test: start in front of the evaluation box, target behind it, facing it.

    The box is the terrain's obstacle nearest the origin (the ``eval_box`` terrain has one, centred at the origin).
    Travel is along +x: start ``(cx - distance / 2, cy + dy)``, target ``(cx + distance / 2, cy)``, target yaw 0.
    Seed 0 of every skill starts exactly on the axis facing the target; other seeds add ``dy ~ U(+-lateral_jitter)``
    and a yaw offset ``U(+-yaw_jitter)`` drawn from ``seed`` (the same offsets for every skill; seed e's are the same
    whatever ``num_seeds``: more seeds add episodes).

    Args:
        terrain: a ``dominic_newton.terrains.Terrain`` (``boxes``, ``height_at``).
        num_skills: S.
        num_seeds: E.
        distance: start-to-target distance (m); must clear the box (> its side length).
        spawn_height: base height above the terrain at the start (m; the env's ``robot.spawn_height``).
        target_height: target height above the terrain (m; the env's ``target_height``).
        lateral_jitter: half-range of the lateral start offset (m, >= 0).
        yaw_jitter: half-range of the start yaw offset (rad, >= 0).
        seed: seed of the offsets.
    """
    check_counts(num_skills, num_seeds)
    boxes = as_boxes(terrain.boxes)
    if len(boxes) == 0:
        raise ValueError("terrain has no box: eval_box_scenario needs the 'eval_box' terrain (or any with a box)")
    box = boxes[np.argmin(np.linalg.norm(boxes[:, :2], axis=1))]
    if not distance > max(box[3], box[4]):
        raise ValueError(f"distance must exceed the box side {max(box[3], box[4]):.2f} m, got {distance}")
    if lateral_jitter < 0 or yaw_jitter < 0:
        raise ValueError(f"jitters must be >= 0, got lateral_jitter={lateral_jitter}, yaw_jitter={yaw_jitter}")
    u = np.random.default_rng(seed).uniform(-1.0, 1.0, (num_seeds, 2))  # row e: seed e's draws, whatever num_seeds
    dy, dyaw = lateral_jitter * u[:, 0], yaw_jitter * u[:, 1]
    dy[0], dyaw[0] = 0.0, 0.0
    n = num_skills * num_seeds
    start = np.zeros((n, 3))
    start[:, 0] = box[0] - 0.5 * distance
    start[:, 1] = box[1] + np.tile(dy, num_skills)
    target = np.zeros((n, 3))
    target[:, 0] = box[0] + 0.5 * distance
    target[:, 1] = box[1]
    yaw = np.tile(dyaw, num_skills)
    heights = (spawn_height, target_height)
    return _finish(terrain, num_skills, num_seeds, start, yaw, target, np.zeros(n), heights, boxes=box)


def random_tile_scenario(
    terrain,
    *,
    num_skills: int,
    num_seeds: int,
    distance: float = 3.5,
    spawn_height: float,
    target_height: float,
    seed: int = 0,
) -> EvalScenario:
    """Start at random tile centres, target ``distance`` away in a random direction, facing the target.

    Seed ``e`` uses the same tile, direction and target for every skill, so skills are compared on equal terms, and
    the same whatever ``num_seeds``.
    ``spawn_height`` and ``target_height``: base and target heights above the terrain (m; the env's
    ``robot.spawn_height`` and ``target_height``).
    """
    check_counts(num_skills, num_seeds)
    if not distance > 0:
        raise ValueError(f"distance must be > 0, got {distance}")
    origins = np.asarray(terrain.tile_origins, dtype=np.float64).reshape(-1, 3)
    u = np.random.default_rng(seed).random((num_seeds, 2))  # row e: seed e's draws, whatever num_seeds
    tiles = np.minimum((u[:, 0] * len(origins)).astype(np.int64), len(origins) - 1)
    heading = np.pi * (2.0 * u[:, 1] - 1.0)
    start_e = origins[tiles] - 0.5 * distance * np.stack([np.cos(heading), np.sin(heading), 0 * heading], axis=1)
    target_e = start_e + distance * np.stack([np.cos(heading), np.sin(heading), 0 * heading], axis=1)
    start = np.tile(start_e, (num_skills, 1))
    target = np.tile(target_e, (num_skills, 1))
    yaw = np.tile(heading, num_skills)
    heights = (spawn_height, target_height)
    return _finish(terrain, num_skills, num_seeds, start, yaw, target, yaw.copy(), heights, boxes=None)


def _finish(terrain, num_skills, num_seeds, start, start_yaw, target, target_yaw, heights, *, boxes) -> EvalScenario:
    start = start.copy()
    target = target.copy()
    start[:, 2] = terrain.height_at(start[:, :2]) + heights[0]
    target[:, 2] = terrain.height_at(target[:, :2]) + heights[1]
    n = num_skills * num_seeds
    return EvalScenario(
        num_skills=num_skills,
        num_seeds=num_seeds,
        start_pos_w=start.astype(np.float32),
        start_yaw=np.asarray(start_yaw, dtype=np.float32),
        target_pos_w=target.astype(np.float32),
        target_yaw=np.asarray(target_yaw, dtype=np.float32),
        boxes=None if boxes is None else np.tile(np.asarray(boxes, dtype=np.float32), (n, 1)),
    )
