# The paper's protocol with an adaptive soak: the soak ends when the DUT's own temperature output
# (filtered) has stayed within ±0.1 °C with a slope under 0.02 °C/min for 5 minutes, and a
# first-order fit of its response predicts less than 0.2 °C still to go; never less than 5 min,
# never more than 3 h (a slow mount waits as long as it needs).
# Why these bounds: the fits use each dwell's measured DUT temperature, so a soak ended early costs
# only the drift still to come and a thermal-lag error of τ_lag·dT/dt; at 0.02 °C/min and a
# one-minute lag that is 0.02 °C, about 12 ppm of the scale factor.
# The DUT is powered during the soak so that it reaches its self-heated equilibrium; the hour's
# stand after each sweep is dropped, since the next soak watches the DUT settle anyway.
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
  band_c: 0.1
  slope_c_per_min: 0.02
  window: 5 min
  residual_c: 0.2
  min: 5 min
  max: 3 h
sweep:
  rates_dps:
    range: {start: -48, stop: 48, step: 3}
  settle: 30 s
  dwell: 5 min
after_sweep:
  stand: 0 s
