# The grid teq_tfb's parameters were tuned on (python -m apc_env.app.tune_baselines configs/tuning/teq_tfb.yaml).
# Objective: the primary score minus teq_ccl_ff's on the same scenario and seed, averaged over seeds, then over
# the scenarios (every tier weighs the same). Validation scenarios only; the test scenarios are never run here.
# val_field_exact is val_field with current turbine measurements: val_field's 1 s SCADA delay switches the
# feedback off (delay margin), and five of the six field-tier test scenarios have no SCADA delay, so without it
# the field conditions (turbulence to 8 %, a turn, an outage) would never be seen by the search.
version: 1
baseline: teq_tfb
reference: teq_ccl_ff
seeds: [10000, 10001, 10002, 10003, 10004]
scenarios:
  - val_easy
  - val_ccl_saturates
  - val_tcl_saturates
  - val_field
  - scenario: val_field
    name: val_field_exact
    measurement: {setpoint_period_s: 2.0, scada_delay_s: 0.0, scada_noise: 0.0}
base: {loop_gain: 2.0, lead_zero_rad_s: 0.5, lead_pole_rad_s: 3.0, rate_fraction: 0.9, cap_fraction: 0.97,
       headroom_w: 0.0, min_slope_n_per_w: 0.05, delay_margin_s: 1.0}
batch: 6
stages:
  # the loop: gain and lead
  # (a first pass over loop_gain 1-3, lead_zero_rad_s 0.35-0.7 and lead_pole_rad_s 2-4.5 peaked at 2, 0.35, 4.5:
  # the grid's corner, so the search goes on from there)
  - params: {loop_gain: [1.0, 1.5, 2.0, 2.5], lead_zero_rad_s: [0.2, 0.25, 0.35, 0.5], lead_pole_rad_s: [4.5, 6.0, 8.0, 12.0]}
  # the limits: the rate band and the cap on available power
  - params: {rate_fraction: [0.7, 0.8, 0.9, 1.0], cap_fraction: [0.9, 0.95, 0.97, 1.0]}
  # the schedules: headroom taper and the dF/dP floor
  - params: {headroom_w: [0.0, 250000.0, 500000.0, 1000000.0], min_slope_n_per_w: [0.03, 0.05, 0.08]}
  # the delay margin, on val_easy with SCADA delays of 0.2 and 0.5 s (no noise) and on val_field (1 s, 1 % noise)
  - params: {delay_margin_s: [0.6, 0.8, 1.0, 1.3]}
    scenarios:
      - scenario: val_easy
        name: val_easy_delay_0.2
        measurement: {setpoint_period_s: 0.0, scada_delay_s: 0.2, scada_noise: 0.0}
      - scenario: val_easy
        name: val_easy_delay_0.5
        measurement: {setpoint_period_s: 0.0, scada_delay_s: 0.5, scada_noise: 0.0}
      - val_field
