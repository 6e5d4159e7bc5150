# Training scenario. Held-out data: training AGC windows stay within the
# first 1400 s of the 2400 s record (offset + signal duration <= 1400 s) and
# synthetic seeds within [0, 999999]; the test_* scenarios use AGC offsets
# from 1400 s on and synthetic seeds from 1000000 on.
version: 1
group: train
name: train_waked_laminar
description: >-
  Training, the waked near-rated band under laminar inflow: train_waked (the
  paper's 3 x 3 farm at 5 D, mean wind 11.6 to 13.2 m/s, direction 266 to
  274 deg, ambient turbulence 6 to 10 %, reference base 0.4 to 0.6 and
  amplitude 0.1 to 0.25, an AGC segment from the first 1400 s of the record
  or a seeded synthetic RegA/RegD-like signal) with its inflow fluctuations
  narrowed to 0 to 2 %, so that a training mix can weigh the laminar,
  aligned-wake band that the other training scenarios draw rarely and where
  the balancing that lowers the thrust spread under fluctuating inflow
  raises it (models/README.md). Short episodes for RL: 300 s, signal from
  60 s.
layout:
  rows: 3
  cols: 3
  spacing_d: 5.0
wind:                       # nominal values; draw() replaces the randomised ones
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
  wind_speed_m_s: [11.6, 13.2]
  wind_direction_deg: [266.0, 274.0]
  turbulence_intensity: [0.06, 0.10]
  fluctuation_intensity: [0.0, 0.02]
  base_fraction: [0.4, 0.6]
  amplitude_fraction: [0.1, 0.25]
  signal:
    kinds: [agc, synthetic]
    agc_offset_s: [0.0, 1160.0]     # 1160.0 + 240 s of signal = 1400 s
    synthetic_styles: [fast, slow]
    synthetic_seed: [0, 999999]
