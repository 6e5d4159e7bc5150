# ARS V2-t from scratch on the env's shares_ccl allocation action (agents/ars.py), with more episodes per
# direction and a decaying step: the configuration of configs/agents/ars_shares.yaml (the same 16-unit tanh network
# shared by every turbine on its 31 `relative` features, 16 directions, the update along the best 8, noise 0.03, the
# env's default reward) with 12 training episodes per policy instead of 6 (4 of each of train_3x3_short,
# train_waked, train_field: 1,664,000 farm steps an iteration) and the step decaying linearly over the run's 8
# iterations from 0.02 to 0.0025 (step_schedule: linear), 13,312,000 farm steps; every iteration is evaluated, and
# the model kept is the best evaluation on the validation scenarios (final_model: best_validation). Why
# (models/README.md): at a constant step ars_shares.yaml walks through its validation peak and on (138.2 at 6.66 M,
# 132.6 at 9.98 M over 3 seeds), and a decaying step alone (6 episodes, seed 1: 136.9 at 3.3 M, 134.4 at 6.7 M)
# or the score's spread weight in the reward as well (teq_spread: 136.5, 133.3) did not stop it: both took the
# same path, set by the iteration's draws; with 6 episodes the directions are ranked on 2 of each scenario.
# Timesteps count farm control steps (0.1 s each).
version: 1
algo: ars
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 13312000
  torch_threads: 1
  torch_deterministic: true
  scenario: [train_3x3_short, train_waked, train_field]
  scenario_overrides: {}
  num_envs: 12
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
  eval_every: 1664000
  checkpoint_every: 1664000
  keep_checkpoints: 1
  n_directions: 16
  top_directions: 8
  step_size: 0.02
  noise_std: 0.03
  use_positions: false
  final_model: best_validation
  step_schedule: linear
