version: 1
algo: sac
apc_env/WakedFarm-v1:
  seed: 2001
  total_timesteps: 400000
  torch_threads: 1
  torch_deterministic: true
  scenario: [train_3x3_short, train_field]
  scenario_overrides: {}
  num_envs: 4
  env_action_mode: shares_ccl
  action_mode: absolute
  residual_scale: 0.02
  obs_features: relative
  frame_stack: 1
  reward_transform: env
  reward_scale_pct: 0.01
  norm_obs: true
  norm_reward: true
  clip_obs: 10.0
  net_arch: [64, 64]
  eval_scenarios: [val_easy, val_ccl_saturates, val_tcl_saturates, val_field]
  eval_overrides: {}
  eval_seeds: [10000, 10001, 10002]
  eval_every: 100000
  checkpoint_every: 100000
  keep_checkpoints: 1
  learning_rate: 0.0003
  buffer_size: 200000
  learning_starts: 5000
  batch_size: 256
  tau: 0.005
  gamma: 0.95
  train_freq: 1
  gradient_steps: 1
  ent_coef: auto
