# The paper's protocol shortened the way a bench short of time would shorten it: the same
# temperatures (−20…50 °C in 10 °C steps, rising) and rate span (±48 °/s), but every second rate
# (6 °/s steps), 2.5-min dwells, 30-min soaks and 30-min stands. The campaign takes about 16 h
# instead of 42 h and holds about a quarter of the paper's settled samples; with the shorter soak
# the DUT's package is still settling (≈ 3 package time constants) when its sweep starts, so the
# DUT temperature drifts during the first dwells. Used by benchmarks/diagnosis_fuzz.py as a third
# design, beside the paper's and the separating one: less data, and temperature moving in-sweep.
procedure: paper-2014-short
description: Paper protocol shortened, −20…50 °C × ±48 °/s in 6 °/s steps, 2.5-min dwells, 30-min soaks
sample_rate_hz: 10
dut:
  channels: [1]
table:
  acceleration_dps2: 10
  rate_tolerance_dps: 0.05
chamber:
  tolerance_c: 0.5
  reach_timeout: 3 h
temperatures_c:
  range: {start: -20, stop: 50, step: 10}
soak:
  mode: fixed
  duration: 30 min
sweep:
  rates_dps:
    range: {start: -48, stop: 48, step: 6}
  settle: 30 s
  dwell: 150 s
  record: true
after_sweep:
  stand: 30 min
policy:
  max_lost_frames_per_dwell: 5
  remeasure_attempts: 2
  interlock_action: abort
