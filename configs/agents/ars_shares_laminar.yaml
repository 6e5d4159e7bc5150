# Augmented random search from scratch on shares_ccl (agents/ars.py): ars_shares.yaml's run with a fourth training
# scenario, train_waked_laminar (train_waked with its inflow fluctuations narrowed to 0-2 %), two episodes of it per
# direction like the other three; 8 episodes, 1,024,000 farm steps per iteration, 12 iterations, evaluated every
# second one. Not shipped: the networks it keeps score 139.67, 138.68, 136.72 on validation (seeds 1, 1001, 2001),
# mean 138.35, -0.39 [-1.85, +1.02] against teq_ccl (138.75): ars_shares.yaml's level (-0.56). Why it was tried:
# ars_shares.yaml's validation score peaks at 6.7 M farm steps and falls after it in every seed, the laminar tiers
# down and val_field up. At its seed-1 kept network, the next update (the run's own directions and episodes) raises
# the return on 16 fresh train_waked episodes with inflow fluctuations of 3-5 % (+155, 15 of 16) and lowers it with
# 0-2 % (-25, 6 of 16; -153, 3 of 16 in the tcl tier's band), and the training mix draws little laminar inflow. The
# fourth scenario did not stop the fall (nor did 6 of 12 episodes of it). On 2 x 16 fresh episodes of each validation
# scenario (seeds 20000-20015, 30000-30015) the trade after the peak is there too (val_field up, val_tcl_saturates
# down) but its net effect is -0.5 to +2.5 points, where the 3 validation episodes per scenario say -1.4 to -5.6;
# there this config's last networks are +2.41 [+1.73, +3.09] above teq_ccl, the shipped ars_shares_ccl +1.34
# [+0.86, +1.87] (models/README.md, "The fall after the peak"). Timesteps count farm control steps (0.1 s each).
# Every field of agents.ars.Args is required except step_schedule; see its docstrings.
version: 1
algo: ars
apc_env/WakedFarm-v1:
  seed: 1
  total_timesteps: 12288000
  torch_threads: 1
  torch_deterministic: true
  scenario: [train_3x3_short, train_waked, train_field, train_waked_laminar]
  scenario_overrides: {}
  num_envs: 8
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
  eval_every: 2048000
  checkpoint_every: 2048000
  keep_checkpoints: 1
  n_directions: 16
  top_directions: 8
  step_size: 0.01
  noise_std: 0.03
  use_positions: false
  final_model: best_validation
