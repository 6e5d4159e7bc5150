# Parameter-shared PPO (agents/ppo_ma.py): one network is every turbine's policy, acting from its local
# observation, residual on teq_ccl (at most 0.02 P_rated per turbine); it acts on any layout. Every
# field of agents.ppo_ma.Args is required. Timesteps count agent transitions (9 per farm step of the
# 3 x 3 farm): 552,960 of them are 61,440 farm steps.
# 64 farms a vector step (the two scenarios as one batch) x 16 steps: the same 1,024 farm steps (9,216 agent
# transitions) a rollout as the 16 x 64 that trained the shipped models (each model's config.yaml records its own).
version: 1
algo: ppo-ma
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 552960
  torch_threads: 1
  torch_deterministic: true
  scenario: [train_3x3_short, train_field]
  scenario_overrides: {}
  num_envs: 64
  env_action_mode: demand
  action_mode: residual_teq_ccl
  residual_scale: 0.02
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
  eval_every: 276480
  checkpoint_every: 1125000
  keep_checkpoints: 1
  learning_rate: 0.0003
  n_steps: 16
  batch_size: 2304
  n_epochs: 5
  gamma: 0.98
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  log_std_init: -1.5
  target_kl: null
  local_thrust_weight: 0.0
  use_positions: false
