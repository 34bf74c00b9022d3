"""DOMiNiC on NVIDIA Newton: diverse near-optimal locomotion skills for Solo12.

Sub-packages:
  - ``dominic_newton.kernels``: Warp kernels (observations, rewards, features, resets, height scan).
  - ``dominic_newton.terrains``: procedural trimesh terrains (barrier, boxes, evaluation box).
  - ``dominic_newton.algo``: the learner (masked networks, PPO, DOMiNiC math), Torch only.
  - ``dominic_newton.viz``: Rerun recordings (imported lazily, never by env or learner code).
"""

__version__ = "0.1.0"
