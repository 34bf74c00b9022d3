"""Rerun recordings, figures and the paper's evaluation of skills (``dominic_newton.viz``).

Modules (import them explicitly; this package imports nothing, so env and learner code never pull in rerun):
  - ``colors``: the skill palette shared by every view.
  - ``evaluation``: pure NumPy: box side (over / left / right), success, returns, psi diversity, the table.
  - ``plot``: the paper's top-down figure with matplotlib.
  - ``recording``: Rerun recordings (top-down 2D, 3D robot and terrain, time series) and their blueprint.
  - ``rollout``: evaluation scenarios (the box, random tiles) and skill rollouts copied to the host once.
  - ``training``: the training logger plugged into the runner (``make_training_logger``).
"""
