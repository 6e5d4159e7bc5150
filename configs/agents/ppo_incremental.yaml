# From scratch: PPO with incremental dispatch (agents/wrappers.py): each step the agent changes each
# turbine's demand by at most 0.003 P_rated (15 kW; 150 kW/s), starting from the demands of the
# reset; no controller underneath. The reference learning curve of an agent that must learn the
# whole task. Every field of agents.ppo.Args is required. Timesteps count farm control steps.
# 64 farms a vector step (the two scenarios as one batch) x 64 steps: the same 4,096-step rollout as 16 x 256.
version: 1
algo: ppo
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 983040
  torch_threads: 1
  torch_deterministic: true
  scenario: [train_3x3_short, train_field]
  scenario_overrides: {}
  num_envs: 64
  env_action_mode: demand
  action_mode: incremental
  residual_scale: 0.003
  obs_features: tracking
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
  eval_every: 131072
  checkpoint_every: 983040
  keep_checkpoints: 1
  learning_rate: 0.0003
  n_steps: 64
  batch_size: 2048
  n_epochs: 5
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  log_std_init: -0.5
  target_kl: null
