"""Rerun recordings and figures of skills (``dominic_newton.viz``): it draws, the evaluation itself is
``dominic_newton.evaluation``.

Modules (import them explicitly; this package imports nothing, so env and learner code never pull in rerun):
  - ``colors``: the skill palette shared by every view.
  - ``plot``: the paper's top-down figure with matplotlib.
  - ``recording``: Rerun recordings (top-down 2D, 3D robot and terrain, time series) and their blueprint.
  - ``training``: the training logger plugged into the runner (``make_training_logger``): curves, including the
    reward terms, and every K iterations the evaluation it is given (``dominic_newton.evaluation.RunnerEvaluator``).
"""
