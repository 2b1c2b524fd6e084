# The paper protocol rearranged so that effects the paper's order confounds can be told apart
# (what `bench diagnose` proposes when it reports a confounded pair):
# - temperatures in a non-monotonic order, so temperature and campaign time do not rise together
#   and every temperature region is visited on both the heating and the cooling branch;
# - the sweep direction alternates between temperatures, so the transient after power-on meets
#   both signs of rate (thermal lag, which is odd in rate, separates from bias effects).
# Same dwells, soak and stand as procedures/paper-2014.yaml, so the same campaign length.
procedure: paper-2014-separating
description: Paper protocol, non-monotonic temperatures, alternating sweep direction
sample_rate_hz: 10
dut:
  channels: [1]
table:
  acceleration_dps2: 10
  rate_tolerance_dps: 0.05
chamber:
  tolerance_c: 0.5
  reach_timeout: 3 h
soak:
  mode: fixed
  duration: 60 min
sweep:
  rates_dps:
    range: {start: -48, stop: 48, step: 3}
  settle: 30 s
  dwell: 5 min
after_sweep:
  stand: 60 min
stages:
  - temperature_c: 20
  - temperature_c: -20
    sweep: {rates_dps: {range: {start: 48, stop: -48, step: -3}}, settle: 30 s, dwell: 5 min}
  - temperature_c: 50
  - temperature_c: 0
    sweep: {rates_dps: {range: {start: 48, stop: -48, step: -3}}, settle: 30 s, dwell: 5 min}
  - temperature_c: 40
  - temperature_c: -10
    sweep: {rates_dps: {range: {start: 48, stop: -48, step: -3}}, settle: 30 s, dwell: 5 min}
  - temperature_c: 30
  - temperature_c: 10
    sweep: {rates_dps: {range: {start: 48, stop: -48, step: -3}}, settle: 30 s, dwell: 5 min}
policy:
  max_lost_frames_per_dwell: 5
  remeasure_attempts: 2
  interlock_action: abort
