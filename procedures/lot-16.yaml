# A production lot: the reference paper's protocol (procedures/paper-2014.yaml) run on a fixture of
# 16 DUTs at once, one per DAQ channel, each named by its serial number. `bench report` writes one
# calibration report per DUT (a folder per serial) and the lot summary (lot.html): coefficients,
# PASS/FAIL, distributions and outliers (docs/report.md, "A lot of DUTs").
procedure: lot-16
description: Soak-then-sweep calibration of a 16-DUT lot, −20…50 °C × −48…+48 °/s
sample_rate_hz: 10
dut:
  channels:
    - {channel: 1, serial: GX-24-0001}
    - {channel: 2, serial: GX-24-0002}
    - {channel: 3, serial: GX-24-0003}
    - {channel: 4, serial: GX-24-0004}
    - {channel: 5, serial: GX-24-0005}
    - {channel: 6, serial: GX-24-0006}
    - {channel: 7, serial: GX-24-0007}
    - {channel: 8, serial: GX-24-0008}
    - {channel: 9, serial: GX-24-0009}
    - {channel: 10, serial: GX-24-0010}
    - {channel: 11, serial: GX-24-0011}
    - {channel: 12, serial: GX-24-0012}
    - {channel: 13, serial: GX-24-0013}
    - {channel: 14, serial: GX-24-0014}
    - {channel: 15, serial: GX-24-0015}
    - {channel: 16, serial: GX-24-0016}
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
  duration: 60 min
sweep:
  rates_dps:
    range: {start: -48, stop: 48, step: 3}
  settle: 30 s
  dwell: 5 min
  record: true
after_sweep:
  stand: 60 min
policy:
  max_lost_frames_per_dwell: 5
  remeasure_attempts: 2
  interlock_action: abort
