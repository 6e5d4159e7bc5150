# Augmented random search from scratch on the env's allocation action (agents/ars.py; Mania et al. 2018, V2-t):
# no baseline inside the action. The env runs in its shares_ccl mode (apc_env/envs/allocation.py): the action is
# one logit per turbine, the env splits the next set point plus the paper's CCL correction by their softmax,
# capped at each turbine's estimated available power. One tanh network (16 units, 529 weights) shared by every
# turbine, from its 31 `relative` features (its own measurements, the farm's, and its thrust, available power,
# power, wind estimate, pitch and rotor speed minus the farm mean), outputs its logit; its output layer starts at
# zero (the uniform split), and it learns the balancing from the env's default reward alone. Step 0.01, and the
# model kept is the best evaluation on validation: at step 0.02 the network reached 137.4 at 3.3 M farm steps
# and fell to 122.3 at 5.0 M (seed 1). A linear map (32 weights, step 0.02) went 127.7, 129.3, 128.9, 130.9 and
# 139.4 at 1.7 to 8.3 M (one seed, stopped there; models/README.md); the network was chosen over it before its
# last evaluation was read. An iteration runs 2 x 16 perturbed networks on 6 episodes each (two per training
# scenario, the same seeds for all): 832,000 farm steps. Timesteps count farm control steps (0.1 s each). Every
# field of agents.ars.Args is required; see its docstrings.
version: 1
algo: ars
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 9984000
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
  eval_every: 1664000
  checkpoint_every: 1664000
  keep_checkpoints: 1
  n_directions: 16
  top_directions: 8
  step_size: 0.01
  noise_std: 0.03
  use_positions: false
  final_model: best_validation
