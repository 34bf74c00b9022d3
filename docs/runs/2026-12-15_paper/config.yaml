preset: paper
device: null
seed: 0
run_dir: /tmp/run
resume: null
expert: null
viz: none
torch_threads: null
log_interval: 1
env:
  num_envs: 4096
  terrain: mixed
  terrain_rows: null
  terrain_cols: null
  terrain_seed: 0
  features: velocity_direction
  seed: 0
  member_worlds: null
  sim_dt: 0.005
  decimation: 4
  episode_length_s: 6.0
  task_window_s: 1.0
  random_episode_start: true
  robot:
    urdf: null
    kp: 2.5
    kd: 0.1
    torque_limit: 2.5
    action_scale: 0.25
    actuator_delay_substeps: 3
    armature: 0.01
    hip_clamp: 0.9
    thigh_clamp: 1.5707963267948966
    knee_clamp: 3.141592653589793
    spawn_height: 0.4
    base_box:
    - 0.45
    - 0.1
    - 0.04
    foot_radius: 0.0175
    foot_offset_z: -0.16
    leg_capsule_radius: 0.012
    contact_gap: 0.02
    terrain_collision: mesh
    heightfield_resolution: 0.05
  observation_noise: true
  noise_lin_vel: 0.2
  noise_ang_vel: 0.2
  noise_joint_pos: 0.05
  noise_joint_vel: 0.5
  noise_gravity: 0.1
  noise_heights: 0.02
  noise_command: 0.05
  obs_clip: 100.0
  action_clip: 100.0
  friction_range:
  - 0.5
  - 1.5
  added_mass_range:
  - -0.5
  - 0.5
  push_interval_s: 2.0
  push_lin_vel: 0.5
  push_ang_vel: 0.5
  spawn_xy: 2.0
  joint_pos_noise: 0.5
  joint_vel_noise: 0.5
  target_radius:
  - 1.0
  - 4.0
  target_height: 0.25
  min_base_height: 0.1
  max_base_speed: 50.0
  curriculum: true
  action_rate_of: joint_targets
  sigma_action_rate: 1.0
  sigma_contact: 1.0
  sigma_foot_force: 1.0
  sigma_gravity: 1.0
  sigma_torque: 300.0
  sigma_stall: 0.1
  stall_speed: 0.3
  sigma_joint_default: 5.0
  joint_default_cap: 0.9
  reach_radius: 0.25
  contact_threshold: 0.1
dominic:
  num_skills: 8
  alpha:
  - 0.9
  - 0.8
  - 0.7
  l0: 2.0
  intrinsic: vdw
  mask_keep_prob: 0.9
  mask_seed: 0
  skill_assignment: fixed
  lagrange_lr: 0.005
  mu_clamp: 3.0
  mu_init: 0.0
  value_avg_decay: 0.99
  gamma_sf: 0.95
  sf_lr: 0.001
  group_weights:
  - 3.0
  - 1.5
  - 1.0
  intrinsic_weight: 10.0
  initial_state_buffer: 8192
ppo:
  num_epochs: 5
  num_minibatches: 4
  clip_coef: 0.2
  entropy_coef: 0.03
  value_coef: 1.0
  learning_rate: 0.001
  gamma: 0.99
  gae_lambda: 0.95
  max_grad_norm: 1.0
  use_clipped_value_loss: true
  cuda_graph: true
network:
  hidden:
  - 256
  - 128
  init_log_std: 0.0
schedule:
  num_steps_per_env: 48
  expert_iterations: 1000
  warm_start_iterations: 800
  diversity_iterations: 1200
  reinit_after_expert: false
  save_interval: 50
