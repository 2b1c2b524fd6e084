# The paper protocol rearranged so that effects the paper's order confounds can be told apart.
# It applies every procedure change of the confounding table in docs/effects.md, checked before it
# runs by `bench plan procedures/paper-2014-separating.yaml --separability`:
# - temperatures in an interleaved order (40, 30, −10, 0, 50, 20, −20, 10 °C): hot and cold stages
#   alternate in pairs, so neither temperature nor the half of the range follows campaign time (a
#   change at any stage boundary is no bias against temperature), and both the cold and the hot
#   half are visited twice on the heating and twice on the cooling branch, with steps of different
#   sizes (−40 … +50 °C);
# - the sweep direction alternates, and half the sweeps start at zero rate (0 → ±48, then the other
#   sign), so the transient after power-on meets both signs and small as well as large rates;
# - the DUT is powered before the soak at four temperatures (soak.power_dut), a 30-min soak: there
#   the warm-up is over before the sweep while the DUT is still settling to the chamber, so dT/dt
#   occurs away from power-on. Which stages are powered (two heating, two cooling), which start at
#   zero and which are on the cooling branch are balanced against each other;
# - dwells beyond the calibrated range (±60 °/s) at four temperatures (two hot, two cold), so
#   compression tied to the output voltage separates from a rate polynomial.
# Same dwell, settle and stand as procedures/paper-2014.yaml, and its hour's soak where the DUT is powered after it.
procedure: paper-2014-separating
description: Paper protocol, non-monotonic temperatures on both branches, zero-rate start, alternating sweeps, powered soaks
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
  - temperature_c: 40
    soak: {mode: fixed, duration: 30 min, power_dut: true}
    sweep: {rates_dps: [0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 33, 36, 39, 42, 45, 48, -3, -6, -9, -12, -15, -18, -21, -24, -27, -30, -33, -36, -39, -42, -45, -48], settle: 30 s, dwell: 5 min}
  - temperature_c: 30
    sweep: {rates_dps: [48, 45, 42, 39, 36, 33, 30, 27, 24, 21, 18, 15, 12, 9, 6, 3, 0, -3, -6, -9, -12, -15, -18, -21, -24, -27, -30, -33, -36, -39, -42, -45, -48, 60, -60], settle: 30 s, dwell: 5 min}
  - temperature_c: -10
    soak: {mode: fixed, duration: 30 min, power_dut: true}
    sweep: {rates_dps: [0, -3, -6, -9, -12, -15, -18, -21, -24, -27, -30, -33, -36, -39, -42, -45, -48, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 33, 36, 39, 42, 45, 48, 60, -60], settle: 30 s, dwell: 5 min}
  - temperature_c: 0
    sweep: {rates_dps: [-48, -45, -42, -39, -36, -33, -30, -27, -24, -21, -18, -15, -12, -9, -6, -3, 0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 33, 36, 39, 42, 45, 48], settle: 30 s, dwell: 5 min}
  - temperature_c: 50
    sweep: {rates_dps: [0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 33, 36, 39, 42, 45, 48, -3, -6, -9, -12, -15, -18, -21, -24, -27, -30, -33, -36, -39, -42, -45, -48, 60, -60], settle: 30 s, dwell: 5 min}
  - temperature_c: 20
    soak: {mode: fixed, duration: 30 min, power_dut: true}
    sweep: {rates_dps: [48, 45, 42, 39, 36, 33, 30, 27, 24, 21, 18, 15, 12, 9, 6, 3, 0, -3, -6, -9, -12, -15, -18, -21, -24, -27, -30, -33, -36, -39, -42, -45, -48], settle: 30 s, dwell: 5 min}
  - temperature_c: -20
    sweep: {rates_dps: [0, -3, -6, -9, -12, -15, -18, -21, -24, -27, -30, -33, -36, -39, -42, -45, -48, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 33, 36, 39, 42, 45, 48], settle: 30 s, dwell: 5 min}
  - temperature_c: 10
    soak: {mode: fixed, duration: 30 min, power_dut: true}
    sweep: {rates_dps: [-48, -45, -42, -39, -36, -33, -30, -27, -24, -21, -18, -15, -12, -9, -6, -3, 0, 3, 6, 9, 12, 15, 18, 21, 24, 27, 30, 33, 36, 39, 42, 45, 48, 60, -60], settle: 30 s, dwell: 5 min}
policy:
  max_lost_frames_per_dwell: 5
  remeasure_attempts: 2
  interlock_action: abort
