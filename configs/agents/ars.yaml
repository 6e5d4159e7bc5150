# Augmented random search (agents/ars.py; Mania et al. 2018, V2-t): one network shared by every turbine
# corrects teq_ccl_ff's demand of its turbine by at most 0.02 P_rated, searched on whole-episode returns of the
# env's default reward (the primary score's per-step form) over the training scenarios (train_waked weighs the
# waked near-rated band). Each iteration runs 2 x n_directions perturbed networks on num_envs episodes each
# (the same seeds for all of them), split over the scenarios: 3,328,000 farm steps. The budget, 5 iterations,
# is where the validation score peaked in 66,560,000-step runs (models/README.md); the search drifts after.
# Timesteps count farm control steps (0.1 s each). Every field of agents.ars.Args is required; see its
# docstrings.
version: 1
algo: ars
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 16640000
  torch_threads: 1
  torch_deterministic: true
  scenario: [train_3x3_short, train_waked, train_field]
  scenario_overrides: {}
  num_envs: 12
  env_action_mode: demand
  action_mode: residual_teq_ccl_ff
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
  eval_every: 6656000
  checkpoint_every: 6656000
  keep_checkpoints: 1
  n_directions: 32
  top_directions: 16
  step_size: 0.02
  noise_std: 0.03
  use_positions: false
  final_model: last
