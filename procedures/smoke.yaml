# A quick end-to-end check of the bench: two temperatures, five rates, short dwells.
procedure: smoke
description: Two temperatures, five rates, 20 s dwells
sample_rate_hz: 10
dut:
  channels: [1]
table:
  acceleration_dps2: 20
chamber:
  tolerance_c: 0.5
  reach_timeout: 1 h
temperatures_c: [25, 30]
soak:
  mode: fixed
  duration: 2 min
sweep:
  rates_dps: [-30, -10, 0, 10, 30]
  settle: 5 s
  dwell: 20 s
after_sweep:
  stand: 1 min
return_to_c: 25
