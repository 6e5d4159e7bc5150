version: 1
algo: ars
apc_env/WakedFarm-v1:
  seed: 2001
  total_timesteps: 19968000
  torch_threads: 1
  torch_deterministic: true
  scenario: [train_3x3_short, train_waked, train_field]
  scenario_overrides: {}
  num_envs: 6
  env_action_mode: shares_ccl
  action_mode: absolute
  residual_scale: 0.02
  obs_features: relative
  frame_stack: 1
  reward_transform: env
  reward_scale_pct: 0.01
  norm_obs: true
  norm_reward: false
  clip_obs: 10.0
  net_arch: [16]
  eval_scenarios: [val_easy, val_ccl_saturates, val_tcl_saturates, val_field]
  eval_overrides: {}
  eval_seeds: [10000, 10001, 10002]
  eval_every: 3328000
  checkpoint_every: 3328000
  keep_checkpoints: 1
  n_directions: 32
  top_directions: 8
  step_size: 0.01
  noise_std: 0.03
  use_positions: false
  final_model: best_validation
  step_schedule: constant
