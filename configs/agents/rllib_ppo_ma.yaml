# RLlib multi-agent PPO (agents/rllib_ppo_ma.py; the [ray] extra): every turbine an agent of the PettingZoo env,
# acting from its local observation, residual on teq_ccl (at most 0.02 P_rated per turbine), as ppo-ma.
# policies: shared (one policy, acts on any layout) or per_turbine (one policy per turbine, its layout only).
# Every field of agents.rllib_ppo_ma.Args is required. Timesteps count agent transitions (9 per farm step of the
# 3 x 3 farm); an iteration samples n_steps steps of each of the num_envs farms (1,024 farm steps, 9,216
# timesteps), so 552,960 timesteps are 60 iterations. batch_size counts rows of each module per minibatch (the
# shared module: 9,216 rows per iteration, 9 minibatches; a per-turbine module: 1,024, one). checkpoint_every
# and keep_checkpoints are not used (runs cannot be resumed: RLlib's checkpoints are pickled); norm_reward
# must be false (RLlib has no VecNormalize): the env's reward trains unscaled (RLlib standardises each module's
# advantages).
version: 1
algo: rllib-ppo-ma
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 552960
  torch_threads: 1
  torch_deterministic: true
  scenario: [train_3x3_short, train_field]
  scenario_overrides: {}
  num_envs: 16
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
  net_arch: [64, 64]
  eval_scenarios: [val_easy, val_ccl_saturates, val_tcl_saturates, val_field]
  eval_overrides: {}
  eval_seeds: [10000, 10001, 10002]
  eval_every: 276480
  checkpoint_every: 1125000
  keep_checkpoints: 1
  policies: shared
  learning_rate: 0.0003
  n_steps: 64
  batch_size: 1024
  n_epochs: 5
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
