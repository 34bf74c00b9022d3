"""The evaluator: one scene, every skill. :class:`SkillEvaluator` builds the scene's env and scenario once and plays
a policy there (the rollout, its box sides and outcomes: a :class:`SkillEvaluation`); :class:`RunnerEvaluator` is
the training viewer's. The env is imported inside :class:`SkillEvaluator`, which builds one.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .rollouts import SkillRollouts, rollout_skills
from .scenarios import check_counts, eval_box_scenario, evaluation_env_cfg, random_tile_scenario
from .summaries import EpisodeOutcomes, box_sides, episode_outcomes, monte_carlo_psi, psi_diversity

if TYPE_CHECKING:
    from dominic_newton.terrains import Terrain


@dataclass(kw_only=True)
class SkillEvaluation:
    """One evaluation of every skill on the host: what happened, and the scene it happened in (for the viewers)."""

    rollouts: SkillRollouts
    sides: list[list[str]] | None
    """[S][E] the side of the box each episode took (:func:`box_sides`), or None without a box."""
    outcomes: EpisodeOutcomes
    terrain: Terrain
    """The scene's terrain (mesh and boxes)."""
    urdf_path: Path
    """The robot's URDF (its link meshes for the 3D view)."""
    body_names: list[str]
    """Names of the links of ``rollouts.body_q``, in its order."""

    def scalars(self, gamma_sf: float) -> dict[str, float]:
        """The training view's numbers: ``success_rate`` and ``final_distance`` (mean over episodes), the share of
        episodes that passed the box ``over`` / ``left`` / ``right`` (none without a box) and, with two skills or
        more, ``diversity_mc_psi`` (:func:`psi_diversity` of :func:`monte_carlo_psi` with ``gamma_sf``)."""
        r = self.rollouts
        out = {"success_rate": float(self.outcomes.reached.mean()), "final_distance": float(r.final_distance.mean())}
        if self.sides is not None:
            for side in ("over", "left", "right"):
                out[side] = float(np.mean([s == side for row in self.sides for s in row]))
        if r.final_distance.shape[0] >= 2:
            out["diversity_mc_psi"] = psi_diversity(monte_carlo_psi(r, gamma_sf))[0]
        return out


class SkillEvaluator:
    """Every skill of a run, ``num_seeds`` episodes each, in one evaluation scene: the run's env configuration moved
    there (:func:`evaluation_env_cfg`), its ``LocalNavEnv`` and the start placements of its scenario, built once.
    Episode e of skill z (its start, noise and domain randomisation) is the same whatever ``num_seeds``: an
    evaluation of 8 seeds holds the 4 of one of 4 seeds.
    :meth:`evaluate` plays a policy there, as often as wanted (``reset_to`` restarts every episode at t = 0), also in
    another simulator behind the same interface (sim2sim's MuJoCo worlds).

    Args:
        run_env_cfg: the run's ``LocalNavEnvCfg`` (``TrainCfg.env``).
        num_skills: S (>= 1).
        num_seeds: E (>= 1).
        terrain: one of :data:`EVAL_TERRAINS`; it picks the scenario too.
        distance: start-to-target distance [m].
        seed: seeds the start offsets and the env's noise and domain randomisation; None: offsets from seed 0, the
            env the run's seed.
        pushes: keep the training pushes.
        device: torch / Warp device of the env.
        fields: further ``LocalNavEnvCfg`` fields of the scene (``evaluation_env_cfg``).

    Attributes:
        cfg: the evaluation env configuration.
        env: the ``LocalNavEnv`` of ``S * E`` worlds.
        scenario: the :class:`EvalScenario`.
    """

    def __init__(
        self,
        run_env_cfg,
        *,
        num_skills: int,
        num_seeds: int,
        terrain: str = "eval_box",
        distance: float = 3.5,
        seed: int | None = None,
        pushes: bool = False,
        device="cpu",
        **fields,
    ):
        from dominic_newton.env import LocalNavEnv

        check_counts(num_skills, num_seeds)
        self.cfg = evaluation_env_cfg(
            run_env_cfg, num_skills * num_seeds, terrain=terrain, pushes=pushes, seed=seed, **fields
        )
        # World z E + e (skill z, seed e) draws from stream e S + z: episode e of skill z is the same whatever E.
        z, e = np.divmod(np.arange(num_skills * num_seeds), num_seeds)
        self.env = LocalNavEnv(self.cfg, device=device, streams=e * num_skills + z)
        make_scenario = eval_box_scenario if terrain == "eval_box" else random_tile_scenario
        self.scenario = make_scenario(
            self.env.terrain,
            num_skills=num_skills,
            num_seeds=num_seeds,
            distance=distance,
            spawn_height=self.cfg.robot.spawn_height,
            target_height=self.cfg.target_height,
            seed=0 if seed is None else seed,
        )

    def evaluate(
        self, act: Callable, *, env=None, num_steps: int | None = None, record_bodies: bool = True
    ) -> SkillEvaluation:
        """One episode of every world with ``act`` (:func:`rollout_skills`), its box sides and outcomes: a
        :class:`SkillEvaluation`. ``env``: another simulator of the same scene (default: :attr:`env`)."""
        env = self.env if env is None else env
        r = rollout_skills(env, act, self.scenario, num_steps=num_steps, record_bodies=record_bodies)
        return SkillEvaluation(
            rollouts=r,
            sides=box_sides(r, self.scenario),
            outcomes=episode_outcomes(r, self.env.terrain, radius=self.cfg.reach_radius),
            terrain=self.env.terrain,
            urdf_path=env.robot.urdf_path,
            body_names=list(env.body_names),
        )


class RunnerEvaluator:
    """``evaluate(runner) -> SkillEvaluation``: the runner's learner (its deterministic policy) on the evaluation
    box, every skill ``num_seeds`` times for ``num_steps`` steps (None: the whole episode), the links recorded for the
    3D view if ``record_bodies``. The :class:`SkillEvaluator` is built at the first call, from the runner's env
    configuration on its device; the training viewer calls this every K iterations."""

    def __init__(self, *, num_seeds: int = 1, num_steps: int | None = None, record_bodies: bool = True):
        if num_seeds < 1:
            raise ValueError(f"num_seeds must be >= 1, got {num_seeds}")
        if num_steps is not None and num_steps < 1:
            raise ValueError(f"num_steps must be >= 1 or None, got {num_steps}")
        self.num_seeds = num_seeds
        self.num_steps = num_steps
        self.record_bodies = record_bodies
        self.evaluator: SkillEvaluator | None = None

    def __call__(self, runner) -> SkillEvaluation:
        algo = runner.alg
        if self.evaluator is None:
            self.evaluator = SkillEvaluator(
                runner.env.cfg, num_skills=int(algo.num_skills), num_seeds=self.num_seeds, device=runner.env.device
            )
        return self.evaluator.evaluate(algo.act_inference, num_steps=self.num_steps, record_bodies=self.record_bodies)
