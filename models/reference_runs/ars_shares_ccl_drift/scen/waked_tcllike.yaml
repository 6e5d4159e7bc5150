version: 1
group: train
name: waked_tcllike
description: 'Training, the waked near-rated band: the paper''s 3 x 3 farm at 5 D
  with randomised mean wind (11.6 to 13.2 m/s, where the rows saturate under ccl_tcl),
  direction (266 to 274 deg, the wakes aligned with the rows), ambient turbulence
  (6 to 10 %), inflow fluctuations (0 to 5 %), reference base (0.4 to 0.6) and amplitude
  (0.1 to 0.25), and signal: an AGC segment from the first 1400 s of the record or
  a seeded synthetic RegA/RegD-like signal. The training distribution (train_3x3_short)
  narrowed to the band where thrust balance and saturation decide the score, so that
  a training mix can weigh it. Short episodes for RL: 300 s, signal from 60 s.'
layout:
  rows: 3
  cols: 3
  spacing_d: 5.0
wind:
  wind_speed_m_s: 13.0
  wind_direction_deg: 270.0
  turbulence_intensity: 0.08
  fluctuation_intensity: 0.0
reference:
  initial_fraction: 0.5
  signal_start_s: 60.0
  base_fraction: 0.5
  amplitude_fraction: 0.2
  signal:
    kind: agc
    offset_s: 0.0
episode_s: 300.0
eval_start_s: 60.0
control_dt_s: 0.1
randomize:
  wind_speed_m_s:
  - 11.9
  - 12.2
  wind_direction_deg:
  - 268.0
  - 272.0
  turbulence_intensity:
  - 0.07
  - 0.09
  fluctuation_intensity:
  - 0.0
  - 0.02
  base_fraction:
  - 0.5
  - 0.5
  amplitude_fraction:
  - 0.2
  - 0.2
  signal:
    kinds:
    - agc
    - synthetic
    agc_offset_s:
    - 0.0
    - 1160.0
    synthetic_styles:
    - fast
    - slow
    synthetic_seed:
    - 0
    - 999999
