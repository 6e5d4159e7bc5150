# Augmented random search (agents/ars.py; Mania et al. 2018, V2-t) residual on teq_ccl_ff with a bound wide
# enough for thrust feedback: one network shared by every turbine corrects its turbine's demand by at most
# 0.08 P_rated (400 kW). On the validation scenarios a fixed 40 W/N feedback on the measured thrusts
# (base_i + g (mean F - F_i)) asks for 86 / 78 kW (median) and 320 / 365 kW (95th percentile) in the easy and
# ccl_saturates tiers; 20 W/N asks for 52-55 kW and 192-281 kW in the three laminar tiers (models/README.md):
# the shipped bound 0.02 P_rated (100 kW) cuts a fifth to a half of those steps. Against the shipped config's drift
# after its validation peak: a smaller step (0.01) and the update along the 8 best of 32 directions (b = N/4,
# against 16 of 32). An iteration runs 2 x 32 perturbed networks
# on 6 episodes each (two per training scenario): 1,664,000 farm steps. Every field of agents.ars.Args is
# required; see its docstrings.
version: 1
algo: ars
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 19968000
  torch_threads: 1
  torch_deterministic: true
  scenario: [train_3x3_short, train_waked, train_field]
  scenario_overrides: {}
  num_envs: 6
  env_action_mode: demand
  action_mode: residual_teq_ccl_ff
  residual_scale: 0.08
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
