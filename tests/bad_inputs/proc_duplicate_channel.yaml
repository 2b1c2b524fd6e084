procedure: x
dut:
  channels:
    - 1
    - 1
temperatures_c: [25]
soak: {duration: 1 min}
sweep: {rates_dps: [1], dwell: 1 min}
