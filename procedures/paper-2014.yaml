# The reference paper's protocol (Liu, Wang, Tang 2014, §3.2), exactly:
# keep the chamber at each temperature for an hour after it reaches the setpoint, power the gyro,
# sweep −48…+48 °/s in 3 °/s steps collecting 5 minutes at each rate, stop the table, power off,
# stand an hour; then the next temperature, −20…50 °C in 10 °C steps.
procedure: paper-2014
description: Soak-then-sweep scale-factor calibration, −20…50 °C × −48…+48 °/s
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
