"""The paper's evaluation of skills, one job a module: ``examples/play_skills.py``, ``examples/sim2sim.py`` and the
training viewer evaluate through :class:`SkillEvaluator`; ``dominic_newton.viz`` only draws what it returns.

- ``scenarios``: the evaluation env (the run's own configuration with the scene's overrides on top,
  :func:`evaluation_env_cfg`) and where every world starts and aims (:func:`eval_box_scenario`,
  :func:`random_tile_scenario`).
- ``rollouts``: one episode of every world, copied to the host once (:func:`rollout_skills`).
- ``summaries``: NumPy on those host arrays: success, outcomes, the side of the box, values, psi diversity.
- ``reports``: the summaries as plain text (:func:`format_summary`, :func:`format_outcomes`, :func:`text_table`).
- ``evaluator``: one scene, every skill (:class:`SkillEvaluator`, :class:`RunnerEvaluator`).

Conventions: positions in metres in the world frame, yaw in radians, ``S`` skills, ``E`` seeds (episodes per skill),
``T`` policy steps, ``G`` reward groups, ``D`` successor-feature dimension. World ``w = z * E + e`` of a scenario runs
skill ``z`` from seed ``e``. Torch and the env are imported inside the functions that need them.
"""

from .evaluator import RunnerEvaluator, SkillEvaluation, SkillEvaluator
from .reports import fit_lines, format_outcomes, format_summary, text_table
from .rollouts import SkillRollouts, assemble_rollouts, rollout_skills, rotate_by_quat_xyzw, yaw_from_quat_xyzw
from .scenarios import EVAL_TERRAINS, EvalScenario, eval_box_scenario, evaluation_env_cfg, random_tile_scenario
from .summaries import (
    EpisodeOutcomes,
    SkillSummary,
    box_sides,
    discounted_return_to_go,
    episode_outcomes,
    monte_carlo_psi,
    psi_diversity,
    success,
    summarize_skills,
)

__all__ = [
    "EVAL_TERRAINS",
    "EpisodeOutcomes",
    "EvalScenario",
    "RunnerEvaluator",
    "SkillEvaluation",
    "SkillEvaluator",
    "SkillRollouts",
    "SkillSummary",
    "assemble_rollouts",
    "box_sides",
    "discounted_return_to_go",
    "episode_outcomes",
    "eval_box_scenario",
    "evaluation_env_cfg",
    "fit_lines",
    "format_outcomes",
    "format_summary",
    "monte_carlo_psi",
    "psi_diversity",
    "random_tile_scenario",
    "rollout_skills",
    "rotate_by_quat_xyzw",
    "success",
    "summarize_skills",
    "text_table",
    "yaw_from_quat_xyzw",
]
