version: 1
algo: rllib-ppo-ma
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 1152
  torch_threads: 1
  torch_deterministic: true
  scenario: train_3x3_short
  scenario_overrides: {episode_s: 30.0, signal_start_s: 5.0, eval_start_s: 5.0}
  num_envs: 2
  env_action_mode: demand
  action_mode: residual_teq_ccl
  residual_scale: 0.02
  obs_features: tracking
  frame_stack: 1
  reward_transform: env
  reward_scale_pct: 0.01
  norm_obs: true
  norm_reward: false
  clip_obs: 10.0
  net_arch: [16, 16]
  eval_scenarios: [val_easy]
  eval_overrides: {episode_s: 30.0, signal_start_s: 5.0, eval_start_s: 5.0}
  eval_seeds: [10000]
  eval_every: 1152
  checkpoint_every: 512
  keep_checkpoints: 3
  policies: shared
  learning_rate: 0.0003
  n_steps: 32
  batch_size: 64
  n_epochs: 2
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  vf_clip: 10.0
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  log_std_init: -1.5
  local_thrust_weight: 0.0
  use_positions: false
