"""The training logger: curves every iteration and, every K iterations, an evaluation of every skill, into
``<run-dir>/skills.rrd`` (and a live viewer with ``--viz spawn`` / ``--viz web``).

The runner calls ``logger(runner, iteration, metrics)`` after each iteration (``on_iteration``). The logger only
draws: the evaluation is the ``evaluate(runner)`` it is given (:class:`dominic_newton.evaluation.RunnerEvaluator`),
and it logs the :class:`~dominic_newton.evaluation.SkillEvaluation` that comes back. Device-to-host copies happen
only in these calls: the metrics of the iteration (once, :func:`flatten_metrics`) and, every ``every_k``
iterations, the evaluation's rollout (once, :func:`dominic_newton.evaluation.rollout_skills`).
"""

from __future__ import annotations

import atexit
import numbers
from pathlib import Path

import numpy as np

TRAINING_VIZ_MODES: tuple[str, ...] = ("none", "save", "spawn", "web")
"""``none``: no logger; ``save``: write skills.rrd only; ``spawn`` / ``web``: also stream it to a viewer."""

RECORDING_NAME = "skills.rrd"
"""File name of the training recording inside the run directory."""


def make_training_logger(
    run_dir: str | Path | None,
    mode: str,
    every_k: int = 50,
    *,
    evaluate=None,
    viewer_port: int = 9876,
    web_port: int = 9090,
):
    """The ``on_iteration`` callback of the runner, or None for ``mode="none"`` (nothing is imported then).

    Args:
        run_dir: the run directory; the recording is ``<run_dir>/skills.rrd``, opened at the first call (the
            blueprint needs the env's reward groups). None: the runner's ``run_dir``.
        mode: one of :data:`TRAINING_VIZ_MODES` (``--viz``).
        every_k: log ``evaluate(runner)`` every this many iterations (>= 1), starting at iteration 0.
        evaluate: ``evaluate(runner) -> SkillEvaluation`` (``dominic_newton.evaluation.RunnerEvaluator``), or None
            for curves only. Its rollouts carry the links' transforms for the 3D robot if it recorded them.
        viewer_port: gRPC port of the viewer (``spawn`` / ``web``).
        web_port: HTTP port of the web viewer (``web``).
    """
    if mode not in TRAINING_VIZ_MODES:
        raise ValueError(f"mode must be one of {TRAINING_VIZ_MODES}, got {mode!r}")
    if mode == "none":
        return None
    return TrainingLogger(
        run_dir=None if run_dir is None else Path(run_dir),
        mode=mode,
        every_k=every_k,
        evaluate=evaluate,
        viewer_port=viewer_port,
        web_port=web_port,
    )


def make_on_iteration(mode: str, cfg, evaluate):
    """``make_training_logger`` for a ``TrainCfg`` (what ``train_solo.py --viz`` calls): the run directory is the
    runner's; ``evaluate`` every ``every_k = clip(total_iterations // 20, 1, 100)`` iterations (about 20 per run,
    every 100 in the paper's 3000-iteration schedule)."""
    every_k = int(np.clip(cfg.schedule.total_iterations // 20, 1, 100))
    return make_training_logger(cfg.run_dir, mode, every_k, evaluate=evaluate)


def flatten_metrics(metrics: dict, group_names: tuple[str, ...] = ()) -> dict[str, float]:
    """Scalars per name from a metrics dict: numbers, 0-d to 2-d arrays / lists / tensors (a vector of one entry per
    reward group becomes ``name/{group}``, any other vector ``name/{i}``, a matrix ``name/skill_{z}/{i}``), nested
    dicts (``outer/inner``); None, strings and booleans are skipped."""
    out: dict[str, float] = {}
    for name, value in metrics.items():
        if isinstance(value, dict):
            out.update({f"{name}/{k}": v for k, v in flatten_metrics(value, group_names).items()})
            continue
        if isinstance(value, (bool, str)) or value is None:
            continue
        if isinstance(value, numbers.Number):
            out[name] = float(value)
            continue
        if hasattr(value, "detach"):  # a torch tensor: read once per iteration (logging), never in the hot path
            value = value.detach().cpu().numpy()
        try:
            arr = np.asarray(value, dtype=np.float64)  # None entries (e.g. non-finite values) become NaN
        except (TypeError, ValueError):
            continue
        if arr.ndim == 0:
            out[name] = float(arr)
        elif arr.ndim == 1:
            labels = group_names if len(group_names) == len(arr) else [str(i) for i in range(len(arr))]
            out.update({f"{name}/{label}": float(v) for label, v in zip(labels, arr, strict=True)})
        elif arr.ndim == 2:  # e.g. psi [S, d] -> psi/skill_z/i
            out.update(
                {f"{name}/skill_{z}/{i}": float(arr[z, i]) for z in range(arr.shape[0]) for i in range(arr.shape[1])}
            )
    return out


class TrainingLogger:
    """See :func:`make_training_logger`. Call it as ``logger(runner, iteration, metrics)``; ``close()`` at the end
    (also registered with ``atexit``)."""

    def __init__(self, *, run_dir: Path | None, mode: str, every_k: int, evaluate, viewer_port: int, web_port: int):
        if every_k < 1:
            raise ValueError(f"every_k must be >= 1, got {every_k}")
        self.run_dir = run_dir
        self.mode = mode
        self.viewer_port, self.web_port = viewer_port, web_port
        self.every_k = every_k
        self.evaluate = evaluate
        self.rec = None
        self.path: Path | None = None
        self._visuals = None
        self._scene_logged = False
        self._closed = False
        atexit.register(self.close)

    def _open(self, run_dir: Path, group_names: tuple[str, ...]) -> None:
        from . import recording

        self.path = Path(run_dir) / RECORDING_NAME
        self.rec = recording.open_recording(
            self.path,
            mode=self.mode,
            blueprint=recording.make_blueprint(group_names=group_names, training=True),
            viewer_port=self.viewer_port,
            web_port=self.web_port,
        )

    def __call__(self, runner, iteration: int, metrics: dict) -> None:
        if self._closed:
            return
        from . import recording

        group_names = tuple(runner.env.reward_group_names)
        if self.rec is None:
            self._open(Path(self.run_dir or runner.run_dir), group_names)
        recording.log_training_metrics(self.rec, iteration, flatten_metrics(metrics, group_names))
        if self.evaluate is not None and iteration % self.every_k == 0:
            self.log_evaluation(self.evaluate(runner), iteration, group_names, gamma_sf=runner.alg.dcfg.gamma_sf)

    def log_evaluation(self, evaluation, iteration: int, group_names: tuple[str, ...], *, gamma_sf: float) -> None:
        """Log a ``SkillEvaluation`` at ``iteration``: its scene (terrain, link meshes) the first time, the rollouts
        and its ``eval/...`` scalars (``SkillEvaluation.scalars(gamma_sf)``)."""
        from . import recording

        r = evaluation.rollouts
        if not self._scene_logged:
            terrain = evaluation.terrain
            recording.log_terrain(self.rec, terrain.vertices, terrain.faces, terrain.boxes)
            if r.body_q is not None:
                self._visuals = recording.load_robot_visuals(evaluation.urdf_path, evaluation.body_names)
        recording.log_skill_rollouts(
            self.rec,
            r,
            group_names=group_names,
            visuals=self._visuals,
            iteration=iteration,
            log_meshes=not self._scene_logged,
        )
        self._scene_logged = True
        scalars = evaluation.scalars(gamma_sf)
        recording.log_training_metrics(self.rec, iteration, {f"eval/{k}": v for k, v in scalars.items()})

    def close(self) -> None:
        """Flush and close the recording (idempotent)."""
        if self._closed:
            return
        from . import recording

        self._closed = True
        if self.rec is not None:
            recording.close_recording(self.rec)
