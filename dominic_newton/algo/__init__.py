"""The DOMiNiC learner (Torch only: never imports newton or warp).

- ``dominic``: the paper's math as pure functions (aggregate advantage, Lagrange loss, intrinsic rewards,
  diversity, GAE).
- ``networks``: skill-masked policy, critics and successor features.
- ``normalizer``: empirical observation normalisation.
- ``storage``: [T, N, ...] rollout buffers and the initial-state ring buffer.
- ``ppo``: the learner ``DominicPPO`` (act / process_env_step / compute_returns / update), of one run or of a
  population's members stacked along a leading axis.
- ``members``: what stays per member where one tensor holds them all (configs and the settings members may differ
  in, draws, gradient clips, state slices).
"""
