# Augmented random search (agents/ars.py; Mania et al. 2018, V2-t) residual on teq_tfb, the best non-learned
# baseline: one network shared by every turbine outputs a correction c_i in [-1, 1] of its turbine's demand, and the
# farm's corrections, less their mean over the turbines that can follow a raise (none for the others), are added
# to teq_tfb's demands, worth 0.02 P_rated (100 kW) per unit of c (zero_sum_residual_teq_tfb: the agent moves load
# between turbines, the farm total stays teq_tfb's; a plain residual lost 1.4-3.7 validation points to teq_tfb in
# its first four iterations, all of it tracking error, its loads unchanged; one zero-sum over every turbine in
# service lost 0.3-0.7 in val_tcl_saturates: models/README.md). teq_tfb is told the demands applied
# (agents/wrappers.py), so its SCADA-delay identification and thrust feedback keep working under the residual.
# The bound: teq_tfb's own loop runs near its gain limit; an extra fixed feedback g (mean F - F_i) on the measured
# thrusts is stable at 5 W/N (|residual| median 5-7 kW, 95th percentile 30-112 kW in the laminar validation tiers)
# and unstable at 10 W/N and above (MW tails in every tier; `python -m apc_env.app.agents_report feedback-residual
# --base teq_tfb`, models/README.md): 100 kW holds the stable extra feedback and bounds the damage of an unstable
# one. Against ARS's drift after its
# validation peak: the update along the 8 best of 32 directions (b = N/4), an evaluation after every iteration and
# the model kept the best on validation (the zero network, evaluated first, is teq_tfb itself). An iteration runs
# 2 x 32 perturbed networks on 12 episodes (four per training scenario): 3,328,000 farm steps. The budget,
# 4 iterations: the 6-iteration pilot peaked on validation at the 4th (models/README.md). Every field of
# agents.ars.Args is required; see its docstrings.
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
  env_action_mode: demand
  action_mode: zero_sum_residual_teq_tfb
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
  eval_every: 3328000
  checkpoint_every: 3328000
  keep_checkpoints: 1
  n_directions: 32
  top_directions: 8
  step_size: 0.02
  noise_std: 0.03
  use_positions: false
  final_model: best_validation
