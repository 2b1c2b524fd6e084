# The paper's protocol with an adaptive soak: the soak ends when the DUT's own temperature output
# (filtered) has stayed within a band with a small slope, and a first-order fit of its response
# predicts a residual error below 0.05 °C; never less than 10 min, never more than 3 h.
# The DUT is powered during the soak so that it reaches its self-heated equilibrium.
procedure: paper-2014-adaptive
description: Paper protocol with a DUT-temperature adaptive soak and no fixed stand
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
  mode: adaptive
  signal: dut
  band_c: 0.05
  slope_c_per_min: 0.005
  window: 10 min
  residual_c: 0.05
  min: 10 min
  max: 3 h
sweep:
  rates_dps:
    range: {start: -48, stop: 48, step: 3}
  settle: 30 s
  dwell: 5 min
after_sweep:
  stand: 0 s
