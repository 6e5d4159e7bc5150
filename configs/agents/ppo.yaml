# Residual PPO on teq_ccl (agents/ppo.py; the strongest non-learned baseline when the shipped agents were
# trained: teq_ccl_ff is stronger now, action_mode residual_teq_ccl_ff corrects it): one agent corrects
# the demands of all turbines by at most 0.02 P_rated each, trained on the env's default reward (the
# primary score's per-step form) over the 3 x 3 training scenarios. Every field of agents.ppo.Args is
# required; see its docstrings. Timesteps count farm control steps (0.1 s each).
# 64 farms a vector step (the two scenarios as one batch) x 64 steps: the same 4,096-step rollout as the
# 16 x 256 that trained the shipped models (each model's config.yaml records its own).
version: 1
algo: ppo
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 131072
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
  eval_every: 65536
  checkpoint_every: 131072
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
  log_std_init: -1.5
  target_kl: null
